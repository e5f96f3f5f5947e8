"""The job store: one SQLite file (WAL) under the run directory.

A job is one object to handle (a tool, a log) and moves ``pending → active →
done | skipped | failed``. Every status change is one transaction guarded by the
expected previous status, so a crash at any instant leaves each job in exactly one
state; after a crash ``recover_after_crash`` returns ``active`` jobs to ``pending``
(their attempt was counted when they became active). Logs planned ahead of production
(``cellctl plan logs``) keep their model and ranked grasps in ``log_plans``, by log id.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.errors import JobStoreError
from states.faults import Fault, FaultCause, fault_origin, fault_text
from states.services import JobStatus

TERMINAL: tuple[JobStatus, ...] = (JobStatus.DONE, JobStatus.SKIPPED, JobStatus.FAILED)

SCHEMA_VERSION = 4
# v1 kept a job's last fault as text only; v2 adds its cause and state as columns (and the
# cause of each fault event), so nothing reads a cause back from text. A v1 store is
# migrated when it is opened: the columns are added and filled from the v1 text once.
_V1_TO_V2 = (
    "ALTER TABLE jobs ADD COLUMN last_cause TEXT",
    "ALTER TABLE jobs ADD COLUMN last_fault_state TEXT NOT NULL DEFAULT ''",
    "ALTER TABLE job_events ADD COLUMN cause TEXT",
)
# v3 adds the release intent: when the jaws were told to open over the job's bin. It is
# committed before they open and cleared in the transaction that books the job, so a
# restart between the two knows the tool may have left the jaws (the gripper then says).
_V2_TO_V3 = ("ALTER TABLE jobs ADD COLUMN release_started_ts REAL",)
# v4 lets the log cell resume a log held at a restart: the grasp its jaws closed with (what
# the planner needs to plan the rest) and, in ``pockets``, each joint booked as it is cut.
_V3_TO_V4 = ("ALTER TABLE jobs ADD COLUMN held_grasp_json TEXT",)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    cell TEXT NOT NULL,
    label TEXT NOT NULL,
    object_key TEXT,
    status TEXT NOT NULL
        CHECK (status IN ('pending', 'active', 'done', 'skipped', 'failed')),
    attempts INTEGER NOT NULL DEFAULT 0,
    crash_recoveries INTEGER NOT NULL DEFAULT 0,
    last_fault TEXT,
    last_cause TEXT,
    last_fault_state TEXT NOT NULL DEFAULT '',
    release_started_ts REAL,
    held_grasp_json TEXT,
    created_ts REAL NOT NULL,
    started_ts REAL,
    finished_ts REAL,
    cycle_time_s REAL,
    grasp_used TEXT,
    hint_json TEXT NOT NULL DEFAULT '{}',
    result_json TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status, id);
CREATE TABLE IF NOT EXISTS job_events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id INTEGER NOT NULL REFERENCES jobs (id),
    ts REAL NOT NULL,
    event TEXT NOT NULL,
    detail TEXT NOT NULL DEFAULT '',
    cause TEXT
);
CREATE TABLE IF NOT EXISTS grasp_candidates (
    job_id INTEGER NOT NULL REFERENCES jobs (id),
    rank INTEGER NOT NULL,
    candidate_json TEXT NOT NULL,
    PRIMARY KEY (job_id, rank)
);
CREATE TABLE IF NOT EXISTS pockets (
    job_id INTEGER NOT NULL REFERENCES jobs (id),
    joint_id TEXT NOT NULL,
    error_m REAL,
    cut_ts REAL NOT NULL,
    PRIMARY KEY (job_id, joint_id)
);
CREATE TABLE IF NOT EXISTS log_plans (
    log_id TEXT PRIMARY KEY,
    model_json TEXT NOT NULL,
    candidates_json TEXT NOT NULL,
    created_ts REAL NOT NULL
);
"""


@dataclass(frozen=True)
class JobRecord:
    """One job as stored."""

    id: int
    cell: str
    label: str
    object_key: str | None
    status: JobStatus
    attempts: int
    crash_recoveries: int
    last_fault: str | None
    last_cause: FaultCause | None
    last_fault_state: str
    created_ts: float
    started_ts: float | None
    finished_ts: float | None
    cycle_time_s: float | None
    grasp_used: str | None
    hint: Mapping[str, Any]
    result: Mapping[str, Any]
    release_started_ts: float | None = None  # the jaws were told to open over its bin
    held_grasp: Mapping[str, Any] | None = None  # the grasp its object is held with (logs)

    def as_dict(self) -> dict[str, Any]:
        """Plain dict for JSON output."""
        d = dict(self.__dict__)
        d["hint"] = dict(self.hint)
        d["result"] = dict(self.result)
        return d


_COLUMNS = (
    "id, cell, label, object_key, status, attempts, crash_recoveries, last_fault, created_ts, "
    "started_ts, finished_ts, cycle_time_s, grasp_used, hint_json, result_json, last_cause, "
    "last_fault_state, release_started_ts, held_grasp_json"
)


def _row_to_job(row: tuple[Any, ...]) -> JobRecord:
    (jid, cell, label, key, status, attempts, crashes, fault, c_ts, s_ts, f_ts, cyc, grasp) = row[
        :13
    ]
    return JobRecord(
        jid,
        cell,
        label,
        key,
        JobStatus(status),
        attempts,
        crashes,
        fault,
        None if row[15] is None else FaultCause(row[15]),
        str(row[16] or ""),
        c_ts,
        s_ts,
        f_ts,
        cyc,
        grasp,
        json.loads(row[13]),
        json.loads(row[14]),
        row[17],
        None if row[18] is None else json.loads(row[18]),
    )


def _fault_columns(fault: Fault | str) -> tuple[str, str | None, str]:
    """(text, cause, state) as stored: a ``Fault`` with its cause and state, a note alone."""
    if isinstance(fault, Fault):
        return fault_text(fault), fault.cause.value, fault.state
    return fault, None, ""


class JobStore:
    """Thread-safe access to the jobs database of one run directory."""

    FILE_NAME = "jobs.sqlite"

    def __init__(self, run_dir: Path) -> None:
        self.path = run_dir / self.FILE_NAME
        self._lock = threading.RLock()
        self._conn: sqlite3.Connection | None = None

    def open(self) -> JobStore:
        """Open (creating if needed) the database; raises ``JobStoreError`` if unusable."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            conn = sqlite3.connect(
                self.path, timeout=10.0, isolation_level=None, check_same_thread=False
            )
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA foreign_keys=ON")
            conn.executescript(_SCHEMA)
            row = conn.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            if row is None:
                conn.execute(
                    "INSERT INTO meta (key, value) VALUES ('schema_version', ?)",
                    (str(SCHEMA_VERSION),),
                )
            elif int(row[0]) in (1, 2, 3):
                self._migrate(conn, int(row[0]))
            elif int(row[0]) != SCHEMA_VERSION:
                raise JobStoreError(
                    f"{self.path}: schema version {row[0]}, this cellctl reads {SCHEMA_VERSION}"
                )
        except sqlite3.DatabaseError as exc:
            raise JobStoreError(f"{self.path}: cannot open job store ({exc})") from None
        except OSError as exc:
            raise JobStoreError(f"{self.path}: cannot create run directory ({exc})") from None
        self._conn = conn
        return self

    def _migrate(self, conn: sqlite3.Connection, version: int) -> None:
        """Bring a v1, v2 or v3 store to this version in one transaction: v2's cause
        columns filled from a v1 store's fault texts, v3's release intent column, v4's
        held grasp (its ``pockets`` table is created with the schema)."""
        conn.execute("BEGIN IMMEDIATE")
        try:
            if version == 1:
                self._v1_to_v2(conn)
            for stmt in (*(_V2_TO_V3 if version < 3 else ()), *_V3_TO_V4):
                conn.execute(stmt)
            conn.execute(
                "UPDATE meta SET value=? WHERE key='schema_version'", (str(SCHEMA_VERSION),)
            )
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def _v1_to_v2(self, conn: sqlite3.Connection) -> None:
        """Add v2's cause columns and fill them from the v1 fault texts."""
        for stmt in _V1_TO_V2:
            conn.execute(stmt)
        for jid, text in conn.execute("SELECT id, last_fault FROM jobs").fetchall():
            cause, state = fault_origin(text)
            conn.execute(
                "UPDATE jobs SET last_cause=?, last_fault_state=? WHERE id=?",
                (cause or None, state, jid),
            )
        rows = conn.execute("SELECT id, detail FROM job_events WHERE event='fault'").fetchall()
        for eid, text in rows:
            cause, _ = fault_origin(text)
            conn.execute("UPDATE job_events SET cause=? WHERE id=?", (cause or None, eid))

    def close(self) -> None:
        """Close the database; safe to call twice."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def __enter__(self) -> JobStore:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            if self._conn is None:
                raise JobStoreError(f"{self.path}: job store is not open")
            conn = self._conn
            conn.execute("BEGIN IMMEDIATE")
            try:
                yield conn
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            conn.execute("COMMIT")

    def _event(
        self,
        conn: sqlite3.Connection,
        job_id: int,
        event: str,
        detail: str = "",
        cause: FaultCause | None = None,
    ) -> None:
        conn.execute(
            "INSERT INTO job_events (job_id, ts, event, detail, cause) VALUES (?, ?, ?, ?, ?)",
            (job_id, time.time(), event, detail, None if cause is None else cause.value),
        )

    # -- creating and reading -------------------------------------------------

    def add(
        self,
        cell: str,
        label: str,
        object_key: str | None = None,
        hint: Mapping[str, Any] | None = None,
    ) -> JobRecord:
        """Create a pending job."""
        with self._tx() as conn:
            cur = conn.execute(
                "INSERT INTO jobs (cell, label, object_key, status, created_ts, hint_json) "
                "VALUES (?, ?, ?, 'pending', ?, ?)",
                (cell, label, object_key, time.time(), json.dumps(dict(hint or {}))),
            )
            job_id = int(cur.lastrowid or 0)
            self._event(conn, job_id, "created", label)
        return self.get(job_id)

    def add_failed(self, cell: str, label: str, hint: Mapping[str, Any], note: str) -> JobRecord:
        """Create a job already failed, in one transaction (``created`` then ``failed``):
        the record of something the cell did not set out to do (an object no look named
        went into a bin). No crash leaves it pending for a pick."""
        now = time.time()
        text, cause, state = _fault_columns(note)
        with self._tx() as conn:
            cur = conn.execute(
                "INSERT INTO jobs (cell, label, object_key, status, created_ts, finished_ts, "
                "hint_json, last_fault, last_cause, last_fault_state) "
                "VALUES (?, ?, NULL, 'failed', ?, ?, ?, ?, ?, ?)",
                (cell, label, now, now, json.dumps(dict(hint)), text, cause, state),
            )
            job_id = int(cur.lastrowid or 0)
            self._event(conn, job_id, "created", label)
            self._event(conn, job_id, JobStatus.FAILED, text or "")
        return self.get(job_id)

    def get(self, job_id: int) -> JobRecord:
        """One job by id."""
        with self._lock:
            conn = self._require()
            row = conn.execute(f"SELECT {_COLUMNS} FROM jobs WHERE id=?", (job_id,)).fetchone()
        if row is None:
            raise JobStoreError(f"{self.path}: no job {job_id}")
        return _row_to_job(row)

    def _require(self) -> sqlite3.Connection:
        if self._conn is None:
            raise JobStoreError(f"{self.path}: job store is not open")
        return self._conn

    def all(self) -> list[JobRecord]:
        """Every job, oldest first."""
        with self._lock:
            rows = self._require().execute(f"SELECT {_COLUMNS} FROM jobs ORDER BY id").fetchall()
        return [_row_to_job(r) for r in rows]

    def by_status(self, status: JobStatus) -> list[JobRecord]:
        """Jobs in one status, oldest first."""
        with self._lock:
            rows = (
                self._require()
                .execute(f"SELECT {_COLUMNS} FROM jobs WHERE status=? ORDER BY id", (status,))
                .fetchall()
            )
        return [_row_to_job(r) for r in rows]

    def counts(self) -> dict[str, int]:
        """Number of jobs per status (every status present)."""
        out = dict.fromkeys(("pending", "active", "done", "skipped", "failed"), 0)
        with self._lock:
            for status, n in self._require().execute(
                "SELECT status, COUNT(*) FROM jobs GROUP BY status"
            ):
                out[status] = int(n)
        return out

    def events(self, job_id: int) -> list[tuple[float, str, str]]:
        """History of one job: (ts, event, detail)."""
        with self._lock:
            rows = (
                self._require()
                .execute(
                    "SELECT ts, event, detail FROM job_events WHERE job_id=? ORDER BY id", (job_id,)
                )
                .fetchall()
            )
        return [(float(a), str(b), str(c)) for a, b, c in rows]

    def integrity_ok(self) -> bool:
        """``PRAGMA integrity_check`` says ok."""
        with self._lock:
            row = self._require().execute("PRAGMA integrity_check").fetchone()
        return bool(row and row[0] == "ok")

    # -- lifecycle -------------------------------------------------------------

    def _move(
        self,
        conn: sqlite3.Connection,
        job_id: int,
        expected: tuple[JobStatus, ...],
        new: JobStatus,
        sets: str = "",
        params: tuple[Any, ...] = (),
    ) -> None:
        marks = ",".join("?" * len(expected))
        cur = conn.execute(
            f"UPDATE jobs SET status=?{sets} WHERE id=? AND status IN ({marks})",
            (new, *params, job_id, *expected),
        )
        if cur.rowcount != 1:
            row = conn.execute("SELECT status FROM jobs WHERE id=?", (job_id,)).fetchone()
            now = row[0] if row else "missing"
            raise JobStoreError(f"job {job_id}: cannot go {now} → {new}")

    def activate(
        self, job_id: int, object_key: str | None = None, hint: Mapping[str, Any] | None = None
    ) -> JobRecord:
        """``pending → active``: one more attempt; the object it is bound to may change, and
        ``hint`` (where it was seen this time) replaces the last one."""
        with self._tx() as conn:
            self._move(
                conn,
                job_id,
                (JobStatus.PENDING,),
                JobStatus.ACTIVE,
                ", attempts=attempts+1, started_ts=COALESCE(started_ts, ?), "
                "object_key=COALESCE(?, object_key), hint_json=COALESCE(?, hint_json)",
                (time.time(), object_key, None if hint is None else json.dumps(dict(hint))),
            )
            self._event(conn, job_id, "activated", object_key or "")
        return self.get(job_id)

    def follow(
        self, job_id: int, object_key: str, hint: Mapping[str, Any], label: str | None = None
    ) -> JobRecord:
        """A pending job's object was pushed (seen elsewhere, not carried off): it is bound
        to ``object_key`` where ``hint`` says it lies now, and the move kept in its events;
        it stays pending, its attempts untouched. With ``label``, the class it is seen as
        there (a push with a class flip): the job's label follows, the change in the
        event."""
        with self._tx() as conn:
            row = conn.execute("SELECT label FROM jobs WHERE id=?", (job_id,)).fetchone()
            was = row[0] if row else None
            sets = ", object_key=?, hint_json=?"
            params: tuple[str, ...] = (object_key, json.dumps(dict(hint)))
            text = object_key
            if label and was is not None and label != was:
                sets, params = sets + ", label=?", (*params, label)
                text = f"{object_key} ({was} -> {label})"
            self._move(conn, job_id, (JobStatus.PENDING,), JobStatus.PENDING, sets, params)
            self._event(conn, job_id, "followed", text)
        return self.get(job_id)

    def requeue(self, job_id: int, fault: Fault | str) -> JobRecord:
        """``active → pending`` after a fault (or with a note), keeping the attempt."""
        text, cause, state = _fault_columns(fault)
        with self._tx() as conn:
            self._move(
                conn, job_id, (JobStatus.ACTIVE,), JobStatus.PENDING,
                ", last_fault=?, last_cause=?, last_fault_state=?, release_started_ts=NULL",
                (text, cause, state),
            )  # fmt: skip
            self._event(conn, job_id, "requeued", text)
        return self.get(job_id)

    def record_fault(self, job_id: int, fault: Fault) -> None:
        """Remember the last fault of an active job (it stays active, e.g. for a regrasp)."""
        text, cause, state = _fault_columns(fault)
        with self._tx() as conn:
            conn.execute(
                "UPDATE jobs SET last_fault=?, last_cause=?, last_fault_state=? WHERE id=?",
                (text, cause, state, job_id),
            )
            self._event(conn, job_id, "fault", text, fault.cause)

    def fault_causes(self, job_id: int) -> list[FaultCause]:
        """The cause of each fault recorded on a job, oldest first."""
        with self._lock:
            rows = (
                self._require()
                .execute(
                    "SELECT cause FROM job_events WHERE job_id=? AND event='fault' "
                    "AND cause IS NOT NULL ORDER BY id",
                    (job_id,),
                )
                .fetchall()
            )
        return [FaultCause(r[0]) for r in rows]

    def count_attempt(self, job_id: int) -> JobRecord:
        """An extra attempt on an active job (a regrasp without re-perceiving)."""
        with self._tx() as conn:
            self._move(conn, job_id, (JobStatus.ACTIVE,), JobStatus.ACTIVE, ", attempts=attempts+1")
            self._event(conn, job_id, "regrasp")
        return self.get(job_id)

    def finish(
        self,
        job_id: int,
        status: JobStatus,
        cycle_time_s: float | None = None,
        grasp_used: str | None = None,
        result: Mapping[str, Any] | None = None,
        fault: Fault | str | None = None,
    ) -> JobRecord:
        """``active | pending → done | skipped | failed``; done only from active. ``fault``:
        the fault that ended it, or a note ("attempt budget spent"); None keeps the last."""
        status = JobStatus(status)
        if not status.terminal:
            raise JobStoreError(f"job {job_id}: finish needs done, skipped or failed, not {status}")
        expected: tuple[JobStatus, ...] = (
            (JobStatus.ACTIVE,)
            if status is JobStatus.DONE
            else (JobStatus.ACTIVE, JobStatus.PENDING)
        )
        text, cause, state = _fault_columns(fault) if fault else (None, None, None)
        with self._tx() as conn:
            self._move(
                conn,
                job_id,
                expected,
                status,
                ", finished_ts=?, cycle_time_s=?, grasp_used=?, result_json=?, "
                "release_started_ts=NULL, "
                "last_fault=COALESCE(?, last_fault), last_cause=CASE WHEN ? IS NULL "
                "THEN last_cause ELSE ? END, last_fault_state=COALESCE(?, last_fault_state)",
                (time.time(), cycle_time_s, grasp_used, json.dumps(dict(result or {})), text,
                 text, cause, state),
            )  # fmt: skip
            self._event(conn, job_id, status, text or "")
        return self.get(job_id)

    def begin_release(self, job_id: int) -> JobRecord:
        """The release intent of an active job, committed before the jaws open over its bin:
        a restart before the job is booked then asks the gripper whether the tool left."""
        with self._tx() as conn:
            self._move(conn, job_id, (JobStatus.ACTIVE,), JobStatus.ACTIVE,
                       ", release_started_ts=?", (time.time(),))  # fmt: skip
            self._event(conn, job_id, "releasing")
        return self.get(job_id)

    def complete_release(self, job_id: int, note: str) -> JobRecord:
        """``done`` for a job whose release was begun (active, or pending again after a
        crash) and whose tool has left the jaws: the restart's half of the release. The
        ``note`` goes to the job's history; its last fault stays, as with ``finish``."""
        with self._tx() as conn:
            cur = conn.execute(
                "UPDATE jobs SET status='done', finished_ts=?, release_started_ts=NULL "
                "WHERE id=? AND status IN ('active', 'pending') "
                "AND release_started_ts IS NOT NULL",
                (time.time(), job_id),
            )
            if cur.rowcount != 1:
                raise JobStoreError(f"job {job_id}: no release begun to complete")
            self._event(conn, job_id, JobStatus.DONE, note)
        return self.get(job_id)

    def abandon_release(self, job_id: int) -> JobRecord:
        """Forget a begun release whose tool is still in the jaws (it is carried again)."""
        with self._tx() as conn:
            conn.execute("UPDATE jobs SET release_started_ts=NULL WHERE id=?", (job_id,))
            self._event(conn, job_id, "release_abandoned")
        return self.get(job_id)

    # -- a log's work as it is done (log cell) -----------------------------------

    def hold_grasp(self, job_id: int, grasp: Mapping[str, Any]) -> JobRecord:
        """Keep the grasp an active job's object is (about to be) held with: a restart
        that finds it in the jaws plans the rest of the work from it."""
        with self._tx() as conn:
            self._move(conn, job_id, (JobStatus.ACTIVE,), JobStatus.ACTIVE,
                       ", held_grasp_json=?", (json.dumps(dict(grasp)),))  # fmt: skip
        return self.get(job_id)

    def relabel(self, job_id: int, label: str, note: str) -> JobRecord:
        """An active job's object is of class ``label`` (it was weighed as that): the
        job's label is changed and the change kept in its events, in one transaction."""
        if not label:
            raise JobStoreError(f"job {job_id}: no label to relabel it with")
        with self._tx() as conn:
            row = conn.execute("SELECT label FROM jobs WHERE id=?", (job_id,)).fetchone()
            self._move(conn, job_id, (JobStatus.ACTIVE,), JobStatus.ACTIVE, ", label=?", (label,))
            self._event(conn, job_id, "relabelled", f"{row[0] if row else '?'} -> {label}: {note}")
        return self.get(job_id)

    def book_pocket(self, job_id: int, joint_id: str, error_m: float | None) -> None:
        """Book one joint of an active job cut (with its measured error); a joint is
        booked once: a second booking is a ``JobStoreError`` and changes nothing."""
        with self._tx() as conn:
            self._move(conn, job_id, (JobStatus.ACTIVE,), JobStatus.ACTIVE)
            try:
                conn.execute(
                    "INSERT INTO pockets (job_id, joint_id, error_m, cut_ts) VALUES (?, ?, ?, ?)",
                    (job_id, joint_id, error_m, time.time()),
                )
            except sqlite3.IntegrityError:
                raise JobStoreError(f"job {job_id}: joint {joint_id} is booked already") from None
            self._event(conn, job_id, "pocket_cut", joint_id)

    def pockets(self, job_id: int) -> dict[str, float | None]:
        """The joints of a job booked cut, in the order they were cut, with their errors."""
        with self._lock:
            rows = (
                self._require()
                .execute(
                    "SELECT joint_id, error_m FROM pockets WHERE job_id=? ORDER BY cut_ts, rowid",
                    (job_id,),
                )
                .fetchall()
            )
        return {str(j): (None if e is None else float(e)) for j, e in rows}

    def recover_after_crash(self) -> list[JobRecord]:
        """Return every ``active`` job to ``pending`` (called once at start-up)."""
        with self._tx() as conn:
            ids = [r[0] for r in conn.execute("SELECT id FROM jobs WHERE status='active'")]
            for job_id in ids:
                conn.execute(
                    "UPDATE jobs SET status='pending', crash_recoveries=crash_recoveries+1 "
                    "WHERE id=?",
                    (job_id,),
                )
                self._event(conn, job_id, "recovered_after_crash")
        return [self.get(i) for i in ids]

    # -- grasp candidates (log cell) -------------------------------------------

    def store_candidates(self, job_id: int, candidates: list[Mapping[str, Any]]) -> None:
        """Replace the ranked grasp candidates of a job."""
        with self._tx() as conn:
            conn.execute("DELETE FROM grasp_candidates WHERE job_id=?", (job_id,))
            conn.executemany(
                "INSERT INTO grasp_candidates (job_id, rank, candidate_json) VALUES (?, ?, ?)",
                [(job_id, i, json.dumps(dict(c))) for i, c in enumerate(candidates)],
            )

    def candidates(self, job_id: int) -> list[dict[str, Any]]:
        """Ranked grasp candidates of a job, best first."""
        with self._lock:
            rows = (
                self._require()
                .execute(
                    "SELECT candidate_json FROM grasp_candidates WHERE job_id=? ORDER BY rank",
                    (job_id,),
                )
                .fetchall()
            )
        return [json.loads(r[0]) for r in rows]

    # -- log plans (log cell, planned ahead of production) ----------------------

    def store_log_plan(self, log_id: str, model_json: str, candidates_json: str) -> None:
        """Store (or replace) the serialised log model and ranked grasps of one log."""
        with self._tx() as conn:
            conn.execute(
                "INSERT INTO log_plans (log_id, model_json, candidates_json, created_ts) "
                "VALUES (?, ?, ?, ?) ON CONFLICT (log_id) DO UPDATE SET "
                "model_json=excluded.model_json, candidates_json=excluded.candidates_json, "
                "created_ts=excluded.created_ts",
                (log_id, model_json, candidates_json, time.time()),
            )

    def log_plan(self, log_id: str) -> tuple[str, str] | None:
        """``(model_json, candidates_json)`` of a planned log, or ``None`` if unplanned."""
        with self._lock:
            row = (
                self._require()
                .execute(
                    "SELECT model_json, candidates_json FROM log_plans WHERE log_id=?", (log_id,)
                )
                .fetchone()
            )
        return None if row is None else (str(row[0]), str(row[1]))

    def log_plan_created_ts(self, log_id: str) -> float | None:
        """When the plan of a log was stored (UNIX seconds), or ``None`` if unplanned."""
        with self._lock:
            row = (
                self._require()
                .execute("SELECT created_ts FROM log_plans WHERE log_id=?", (log_id,))
                .fetchone()
            )
        return None if row is None else float(row[0])

    def log_plans(self) -> list[str]:
        """Ids of every planned log, sorted."""
        with self._lock:
            rows = (
                self._require().execute("SELECT log_id FROM log_plans ORDER BY log_id").fetchall()
            )
        return [str(r[0]) for r in rows]
