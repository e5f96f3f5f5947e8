"""The SQLite job store keeps each job in exactly one lifecycle state."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from common.errors import JobStoreError
from controller.jobs import JobStore


def test_lifecycle_and_attempts(tmp_path: Path) -> None:
    """A job goes pending → active → done; each activation counts an attempt."""
    with JobStore(tmp_path) as store:
        job = store.add("tools", "hammer", "obj1", {"p_base_m": [0.1, 0.2, 0.0]})
        assert job.status == "pending"
        job = store.activate(job.id)
        assert (job.status, job.attempts) == ("active", 1)
        store.requeue(job.id, "slip in Grasp_Lift")
        job = store.activate(job.id)
        assert job.attempts == 2
        job = store.finish(job.id, "done", cycle_time_s=4.2, grasp_used="top")
        assert (job.status, job.cycle_time_s, job.grasp_used) == ("done", 4.2, "top")
        assert job.last_fault == "slip in Grasp_Lift"
        events = [e for _, e, _ in store.events(job.id)]
        assert events == ["created", "activated", "requeued", "activated", "done"]


def test_illegal_transitions_refused(tmp_path: Path) -> None:
    """Done only from active, no double activation, nothing after a terminal state."""
    with JobStore(tmp_path) as store:
        job = store.add("tools", "drill")
        with pytest.raises(JobStoreError, match="pending → done"):
            store.finish(job.id, "done")
        store.activate(job.id)
        with pytest.raises(JobStoreError, match="active → active"):
            store.activate(job.id)
        store.finish(job.id, "done")
        with pytest.raises(JobStoreError, match="done → pending"):
            store.requeue(job.id, "x")
        assert store.counts()["done"] == 1


def test_crash_recovery_returns_active_to_pending(tmp_path: Path) -> None:
    """After a crash every active job is pending again, its attempt kept."""
    store = JobStore(tmp_path).open()
    a = store.activate(store.add("tools", "drill").id)
    store.add("tools", "pliers")
    store.close()  # as if killed: nothing else happens to the file
    with JobStore(tmp_path) as store2:
        recovered = store2.recover_after_crash()
        assert [j.id for j in recovered] == [a.id]
        j = store2.get(a.id)
        assert (j.status, j.attempts, j.crash_recoveries) == ("pending", 1, 1)
        assert store2.integrity_ok()


def test_wal_mode_and_schema_check(tmp_path: Path) -> None:
    """The store runs in WAL mode and refuses a database of another schema version."""
    with JobStore(tmp_path) as store:
        store.add("logs", "log001")
    conn = sqlite3.connect(tmp_path / JobStore.FILE_NAME)
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    conn.execute("UPDATE meta SET value='99' WHERE key='schema_version'")
    conn.commit()
    conn.close()
    with pytest.raises(JobStoreError, match="schema version 99"):
        JobStore(tmp_path).open()


def test_not_a_database_is_a_clear_error(tmp_path: Path) -> None:
    """A file that is not SQLite gives JobStoreError, and is left as it was."""
    p = tmp_path / JobStore.FILE_NAME
    p.write_bytes(b"this is not a database" * 100)
    with pytest.raises(JobStoreError, match="cannot open job store"):
        JobStore(tmp_path).open()
    assert p.read_bytes().startswith(b"this is not a database")


def test_grasp_candidates_round_trip(tmp_path: Path) -> None:
    """Ranked grasp candidates are stored beside the job, best first."""
    with JobStore(tmp_path) as store:
        job = store.add("logs", "log7")
        store.store_candidates(job.id, [{"d_m": 0.3, "score": 0.9}, {"d_m": 0.5, "score": 0.7}])
        assert [c["d_m"] for c in store.candidates(job.id)] == [0.3, 0.5]


def test_given_up_counts_a_done_object_only_where_keys_hold(tmp_path: Path) -> None:
    """A log named by its scan whose job is done is not new work when seen again (on the
    outfeed); a tool (per-frame keys) at another place with the same label still is."""
    import numpy as np

    from controller.jobbook import JobBook
    from states.services import Target

    def target(key: str, label: str, x: float) -> Target:
        T = np.eye(4)
        T[0, 3] = x
        return Target(key, label, 1.0, T, (0.1, 0.03, 0.02), {})

    with JobStore(tmp_path) as store:
        book = JobBook(store, "logs")
        job = book.create(target("3", "log-7-pine", 0.5))
        book.activate(job.id, target("3", "log-7-pine", 0.5))
        book.finish(job.id, "done", 90.0, "g0", "")
        assert book.given_up(target("3", "log-7-pine", -1.8), keys_stable=True)
        assert not book.given_up(target("4", "log-9-oak", 0.5), keys_stable=True)
        assert not book.given_up(target("f9d0", "log-7-pine", 0.5), keys_stable=False)
