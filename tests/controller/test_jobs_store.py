"""The SQLite job store keeps each job in exactly one lifecycle state."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import pytest

from common.errors import JobStoreError
from controller.jobs import JobStore
from states.services import JobStatus, Target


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


def test_a_record_of_what_no_look_named_is_failed_from_its_first_row(tmp_path: Path) -> None:
    """``add_failed``: created and failed in one transaction, with its note and hint; it
    is never pending (no pick is made for it) and takes no further transition."""
    with JobStore(tmp_path) as store:
        job = store.add_failed("tools", "wrench", {"into_bin": "wrench"}, "went in unbidden")
        assert (job.status, job.object_key, job.attempts) == ("failed", None, 0)
        assert job.last_fault == "went in unbidden"
        assert job.hint == {"into_bin": "wrench"}
        assert job.finished_ts is not None
        assert [e for _, e, _ in store.events(job.id)] == ["created", "failed"]
        assert store.by_status(JobStatus.PENDING) == []
        with pytest.raises(JobStoreError):
            store.activate(job.id)


def test_an_active_job_is_relabelled_with_its_reason_and_nothing_else_is(
    tmp_path: Path,
) -> None:
    """``relabel``: an active job's class changes, its history says from what and why;
    a job not active, or no label, is refused and changes nothing."""
    with JobStore(tmp_path) as store:
        job = store.add("tools", "hammer", "obj1", {})
        with pytest.raises(JobStoreError, match="cannot go pending"):
            store.relabel(job.id, "pliers", "weighed")
        store.activate(job.id)
        with pytest.raises(JobStoreError, match="no label"):
            store.relabel(job.id, "", "weighed")
        job = store.relabel(job.id, "pliers", "lifted, it weighed 0.61 kg")
        assert (job.label, job.status) == ("pliers", "active")
        events = store.events(job.id)
        assert events[-1][1:] == ("relabelled", "hammer -> pliers: lifted, it weighed 0.61 kg")
        assert store.get(job.id).label == "pliers"
        assert store.integrity_ok()


def test_a_pending_job_follows_its_pushed_object_and_the_class_it_is_seen_as(
    tmp_path: Path,
) -> None:
    """``follow``: a pending job is bound to the key and place its object is seen at now;
    given the class it is seen as there, its label follows and the event says from what.
    The same class leaves the label; a job not pending is refused and changes nothing."""
    with JobStore(tmp_path) as store:
        job = store.add("tools", "drill", "f3d0", {"p_base_m": [0.4, 0.0, 0.05]})
        job = store.follow(job.id, "f4d1", {"p_base_m": [0.5, 0.1, 0.03]}, "drill")
        assert (job.label, job.object_key, job.status) == ("drill", "f4d1", "pending")
        job = store.follow(job.id, "f5d2", {"p_base_m": [0.55, 0.1, 0.03]}, "hammer")
        assert (job.label, job.object_key, job.hint["p_base_m"][0]) == ("hammer", "f5d2", 0.55)
        assert [e[1:] for e in store.events(job.id)][-2:] == [
            ("followed", "f4d1"),
            ("followed", "f5d2 (drill -> hammer)"),
        ]
        assert job.attempts == 0
        store.activate(job.id)
        with pytest.raises(JobStoreError, match="cannot go active"):
            store.follow(job.id, "f6d0", {}, "pliers")
        assert store.get(job.id).label == "hammer"
        assert store.integrity_ok()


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


def _target_at(key: str, label: str, x_m: float, extent_m: tuple[float, float, float]) -> Target:
    """A target of ``label`` at x = ``x_m`` on the base's x axis."""
    import numpy as np

    T = np.eye(4)
    T[0, 3] = x_m
    return Target(key, label, 1.0, T, extent_m)


def test_given_up_counts_a_done_object_only_where_keys_hold(tmp_path: Path) -> None:
    """A log named by its scan whose job is done is not new work when seen again (on the
    outfeed); a tool (per-frame keys) at another place with the same label still is."""
    from controller.jobbook import JobBook

    def target(key: str, label: str, x: float) -> Target:
        return _target_at(key, label, x, (0.1, 0.03, 0.02))

    with JobStore(tmp_path) as store:
        book = JobBook(store, "logs")
        job = book.create(target("3", "log-7-pine", 0.5))
        book.activate(job.id, target("3", "log-7-pine", 0.5))
        book.finish(job.id, "done", 90.0, "g0", "")
        assert book.given_up(target("3", "log-7-pine", -1.8), keys_stable=True)
        assert not book.given_up(target("4", "log-9-oak", 0.5), keys_stable=True)
        assert not book.given_up(target("f9d0", "log-7-pine", 0.5), keys_stable=False)


def test_a_skipped_tool_is_known_by_where_it_lay_not_by_a_key_that_does_not_hold(
    tmp_path: Path,
) -> None:
    """Per-frame keys: a skipped tool's job gives up what lies where it lay (same label,
    within ``GIVEN_UP_RADIUS_M``), whatever its key; the same key elsewhere (a rendered
    instance knocked over and away, or a restarted controller's "f1d2") is new work."""
    from controller.jobbook import JobBook

    def target(key: str, label: str, x: float) -> Target:
        return _target_at(key, label, x, (0.29, 0.1, 0.07))

    with JobStore(tmp_path) as store:
        book = JobBook(store, "tools")
        job = book.create(target("4", "hammer", 0.40))
        book.activate(job.id, target("4", "hammer", 0.40))
        book.finish(job.id, JobStatus.SKIPPED, None, "", "perception_miss in Perceive")
        assert book.given_up(target("f9d1", "hammer", 0.41))  # where it lay
        assert book.given_up(target("4", "hammer", 0.42))
        assert not book.given_up(target("4", "hammer", 0.55))  # fell away: new work
        assert not book.given_up(target("4", "drill", 0.40))  # another tool there


def test_a_log_skipped_for_its_neighbours_is_tried_again_once_one_has_gone(
    tmp_path: Path,
) -> None:
    """A log whose every grasp hit a neighbour is skipped; once another log is done it
    is new work again (after each one that leaves), up to ``RETRY_BLOCKED_MAX`` skips; a
    log skipped for another reason stays given up."""
    import time

    import numpy as np

    from controller.jobbook import RETRY_BLOCKED_MAX, JobBook
    from states.faults import Fault, FaultCause
    from states.services import Target

    def log(key: str) -> Target:
        return Target(key, f"log-{key}", 1.0, np.eye(4), (1.0, 0.1, 0.1))

    blocked = Fault(
        FaultCause.IK_UNREACHABLE, "Plan", "log grasp: ik_unreachable (7 jaws_on_neighbour)"
    )
    with JobStore(tmp_path) as store:
        book = JobBook(store, "logs")

        def work(key: str, status: str, fault: Fault | str = "") -> None:
            job = book.create(log(key))
            book.activate(job.id, log(key))
            book.finish(job.id, status, 90.0 if status == "done" else None, "g0", fault)
            time.sleep(0.01)  # finished_ts orders the jobs

        work("1", "skipped", blocked)
        work("2", "skipped", Fault(FaultCause.COLLISION_RISK, "Approach", "jaws"))
        assert book.given_up(log("1"), keys_stable=True)  # nothing changed yet
        work("3", "done")
        assert not book.given_up(log("1"), keys_stable=True)  # a neighbour has gone
        assert book.given_up(log("2"), keys_stable=True)  # not a blocked grasp
        assert book.given_up(log("3"), keys_stable=True)  # done
        for k in range(RETRY_BLOCKED_MAX - 1):  # still blocked after each neighbour left
            work("1", "skipped", blocked)
            assert book.given_up(log("1"), keys_stable=True)
            work(f"n{k}", "done")
            assert not book.given_up(log("1"), keys_stable=True) or k == RETRY_BLOCKED_MAX - 2
        assert book.given_up(log("1"), keys_stable=True)  # skipped RETRY_BLOCKED_MAX times


def _tool(key: str, label: str, x_m: float, y_m: float = 0.0) -> Any:
    import numpy as np

    from states.services import Target

    T = np.eye(4)
    T[0, 3], T[1, 3] = x_m, y_m
    return Target(key, label, 0.8, T, (0.2, 0.03, 0.02))


def test_a_pending_tool_is_found_where_it_was_last_seen(tmp_path: Path) -> None:
    """The job's hint follows its object across attempts (a failed grasp pushes a tool),
    and a detection of another class right there is the same object, class flipped."""
    from controller.jobbook import JobBook
    from states.perceive import MATCH_RADIUS_ANY_LABEL_M, MATCH_RADIUS_M, match_target

    with JobStore(tmp_path) as store:
        book = JobBook(store, "tool_sorting")
        job = book.create(_tool("f1d0", "hammer", 0.50))
        book.activate(job.id, _tool("f1d0", "hammer", 0.50))
        book.requeue(job.id, "coordinate_drift")
        # Pushed 8 cm by the first attempt: found, and the hint moves with it.
        pushed = _tool("f2d3", "hammer", 0.58)
        first = book.next_pending()
        assert first is not None
        assert match_target(first, (pushed,)) is pushed
        book.activate(job.id, pushed)
        assert store.get(job.id).hint["p_base_m"][0] == pytest.approx(0.58)
        book.requeue(job.id, "coordinate_drift")
        # 8 cm further on from where it was last seen is still within reach of the match.
        again = _tool("f3d0", "hammer", 0.58 + 0.8 * MATCH_RADIUS_M)
        pending = book.next_pending()
        assert pending is not None
        assert match_target(pending, (again,)) is again
        # Seen as pliers 2 cm from the last place: the same object; at 6 cm it is not.
        flipped = _tool("f3d1", "pliers", 0.58, 0.02)
        assert match_target(pending, (flipped,)) is flipped
        far = _tool("f3d2", "pliers", 0.58, MATCH_RADIUS_ANY_LABEL_M + 0.02)
        assert match_target(pending, (far,)) is None
        # Its own class wins over a nearer detection of another class.
        assert match_target(pending, (flipped, again)) is again


def test_a_per_frame_key_is_never_matched_across_a_restart(tmp_path: Path) -> None:
    """A restarted controller counts its frames from one again: its "f1d0", a wrench
    0.3 m away, is not the hammer a job was opened on as "f1d0"; with stable keys (a
    rendered instance) the key alone decides."""
    from controller.jobbook import JobBook
    from states.perceive import match_target

    with JobStore(tmp_path) as store:
        book = JobBook(store, "tool_sorting")
        job = book.create(_tool("f1d0", "hammer", 0.50))
        book.activate(job.id, _tool("f1d0", "hammer", 0.50))
        book.requeue(job.id, "controller restarted")
        pending = book.next_pending()
        assert pending is not None
        assert match_target(pending, (_tool("f1d0", "wrench", 0.80),)) is None
        assert match_target(pending, (_tool("f1d0", "wrench", 0.80),), keys_stable=True)
        assert match_target(pending, (_tool("7", "hammer", 0.50),), keys_stable=True) is None


def test_a_tool_that_fell_while_carried_is_not_another_class_at_its_old_place(
    tmp_path: Path,
) -> None:
    """After a slip in the lift the job's object fell back near where it was seen: a tool
    of another class there is not it, one of its own class near it is. After a slip in
    the transfer it may lie anywhere (in another bin): neither is it (B63gt 23308)."""
    from controller.jobbook import JobBook
    from states.faults import Fault, FaultCause
    from states.perceive import match_target

    with JobStore(tmp_path) as store:
        book = JobBook(store, "tool_sorting")
        job = book.create(_tool("f1d0", "hammer", 0.50))
        book.activate(job.id, _tool("f1d0", "hammer", 0.50))
        book.requeue(job.id, Fault(FaultCause.SLIP, "Grasp_Lift", "slipped during the hold"))
        pending = book.next_pending()
        assert pending is not None
        wrench = _tool("f2d0", "wrench", 0.52)
        assert match_target(pending, (wrench,)) is None
        hammer = _tool("f2d1", "hammer", 0.56)
        assert match_target(pending, (wrench, hammer)) is hammer
        book.activate(job.id, hammer)
        book.requeue(
            job.id, Fault(FaultCause.SLIP, "Work_Transfer_Carry", "object lost in transfer")
        )
        pending = book.next_pending()
        assert pending is not None
        assert pending.last_fault.startswith("slip in Work_Transfer_Carry")
        assert match_target(pending, (wrench, hammer)) is None
        assert match_target(pending, (_tool("f2d1", "hammer", 0.56),), keys_stable=True)
        book.activate(job.id, hammer)
        book.requeue(job.id, "coordinate_drift in Grasp_Verify: jaws")
        pending = book.next_pending()
        assert pending is not None
        assert match_target(pending, (_tool("f3d0", "wrench", 0.57),)) is not None


def test_a_skipped_tool_blocks_only_its_own_place(tmp_path: Path) -> None:
    """After a job is skipped, the same class 2 cm away is that tool (given up); 6 cm
    away it is another one (new work), as in a heap of drills."""
    from controller.jobbook import JobBook
    from states.perceive import GIVEN_UP_RADIUS_M

    with JobStore(tmp_path) as store:
        book = JobBook(store, "tool_sorting")
        job = book.create(_tool("f1d0", "drill", 0.50))
        book.activate(job.id, _tool("f1d0", "drill", 0.50))
        book.finish(job.id, "skipped", None, "", "ik_unreachable")
        assert book.given_up(_tool("f2d0", "drill", 0.52))
        assert not book.given_up(_tool("f2d1", "drill", 0.50 + GIVEN_UP_RADIUS_M + 0.02))
        assert not book.given_up(_tool("f2d2", "hammer", 0.50))


def test_fault_text_round_trips_to_its_cause_and_state() -> None:
    """The text a job records for a fault gives back its cause and state; other notes
    give nothing."""
    from states.faults import Fault, FaultCause, fault_origin, fault_text

    f = Fault(FaultCause.SLIP, "Work_Transfer_Carry", "object lost in transfer: in the air")
    assert fault_origin(fault_text(f)) == ("slip", "Work_Transfer_Carry")
    assert fault_origin(fault_text(Fault(FaultCause.TIMEOUT, "Plan"))) == ("timeout", "Plan")
    assert fault_origin("attempt budget spent") == ("", "")
    assert fault_origin(None) == ("", "")


def test_a_fault_is_stored_with_its_cause_and_a_schema_1_store_is_migrated(
    tmp_path: Path,
) -> None:
    """The store keeps a fault's cause and state beside its text (nothing reads them back
    from the text); a store written by schema 1 (text only) gets them when it is opened."""
    import sqlite3

    from states.faults import Fault, FaultCause

    with JobStore(tmp_path) as store:
        job = store.add("tools", "hammer", "k1")
        store.activate(job.id)
        store.record_fault(job.id, Fault(FaultCause.COORDINATE_DRIFT, "Grasp_Verify", "wide"))
        store.requeue(job.id, Fault(FaultCause.SLIP, "Work_Transfer_Carry", "lost"))
        rec = store.get(job.id)
        assert (rec.last_cause, rec.last_fault_state) == (FaultCause.SLIP, "Work_Transfer_Carry")
        assert store.fault_causes(job.id) == [FaultCause.COORDINATE_DRIFT]
        store.activate(job.id)
        store.requeue(job.id, "controller stopped")  # a note, not a fault
        assert store.get(job.id).last_cause is None
        store.activate(job.id)
        store.requeue(job.id, Fault(FaultCause.SLIP, "Grasp_Lift"))
    conn = sqlite3.connect(tmp_path / JobStore.FILE_NAME)
    for stmt in (
        "ALTER TABLE jobs DROP COLUMN held_grasp_json",  # schema 4's
        "DROP TABLE pockets",
        "ALTER TABLE jobs DROP COLUMN release_started_ts",  # schema 3's
        "ALTER TABLE jobs DROP COLUMN last_cause",
        "ALTER TABLE jobs DROP COLUMN last_fault_state",
        "ALTER TABLE job_events DROP COLUMN cause",
        "UPDATE meta SET value='1' WHERE key='schema_version'",
    ):
        conn.execute(stmt)
    conn.commit()
    conn.close()
    with JobStore(tmp_path) as store:
        rec = store.get(job.id)
        assert (rec.last_cause, rec.last_fault_state) == (FaultCause.SLIP, "Grasp_Lift")
        assert store.fault_causes(job.id) == [FaultCause.COORDINATE_DRIFT]
        assert store.integrity_ok()


def test_a_release_is_one_intent_until_it_is_booked(tmp_path: Path) -> None:
    """``begin_release`` marks an active job; a crash returns it to pending with the mark;
    the restart completes it (done once) or abandons it (carried again); ``finish`` and
    ``requeue`` clear it; a job without a begun release cannot be completed."""
    with JobStore(tmp_path) as store:
        a, b = store.add("tools", "wrench", "k1"), store.add("tools", "drill", "k2")
        for j in (a, b):
            store.activate(j.id)
            assert store.begin_release(j.id).release_started_ts is not None
    with JobStore(tmp_path) as store:  # the restart
        assert [j.id for j in store.recover_after_crash()] == [a.id, b.id]
        assert all(j.release_started_ts is not None for j in store.all())
        done = store.complete_release(a.id, "released over its bin before the restart")
        assert (done.status, done.release_started_ts) == ("done", None)
        with pytest.raises(JobStoreError):
            store.complete_release(a.id, "twice")
        assert store.abandon_release(b.id).release_started_ts is None
        with pytest.raises(JobStoreError):
            store.complete_release(b.id, "no release begun")
        store.activate(b.id)
        store.begin_release(b.id)
        assert store.finish(b.id, JobStatus.DONE, 1.0).release_started_ts is None
        events = [e for _, e, _ in store.events(a.id)]
        assert events.count("done") == 1
        assert "releasing" in events


def test_a_schema_2_store_is_migrated_to_3(tmp_path: Path) -> None:
    """A store of schema 2 (no release intent) opens, gains the column and keeps its jobs."""
    with JobStore(tmp_path) as store:
        job = store.add("tools", "hammer", "k1")
        store.activate(job.id)
    conn = sqlite3.connect(tmp_path / JobStore.FILE_NAME)
    conn.execute("ALTER TABLE jobs DROP COLUMN held_grasp_json")
    conn.execute("DROP TABLE pockets")
    conn.execute("ALTER TABLE jobs DROP COLUMN release_started_ts")
    conn.execute("UPDATE meta SET value='2' WHERE key='schema_version'")
    conn.commit()
    conn.close()
    with JobStore(tmp_path) as store:
        assert store.get(job.id).status == "active"
        assert store.begin_release(job.id).release_started_ts is not None
        assert store.integrity_ok()


def test_a_schema_3_store_is_migrated_to_4(tmp_path: Path) -> None:
    """A store of schema 3 (no held grasp, no pockets) opens, gains both and keeps its
    jobs and their release intent."""
    with JobStore(tmp_path) as store:
        job = store.add("logs", "log-3", "log-3")
        store.activate(job.id)
        store.begin_release(job.id)
    conn = sqlite3.connect(tmp_path / JobStore.FILE_NAME)
    conn.execute("ALTER TABLE jobs DROP COLUMN held_grasp_json")
    conn.execute("DROP TABLE pockets")
    conn.execute("UPDATE meta SET value='3' WHERE key='schema_version'")
    conn.commit()
    conn.close()
    with JobStore(tmp_path) as store:
        rec = store.get(job.id)
        assert (rec.status, rec.held_grasp) == ("active", None)
        assert rec.release_started_ts is not None
        store.book_pocket(job.id, "s0.500", 1e-4)
        assert store.pockets(job.id) == {"s0.500": 1e-4}
        assert store.integrity_ok()


def test_pockets_are_booked_once_each_and_kept_over_a_crash(tmp_path: Path) -> None:
    """A log job's joints are booked as they are cut, in order, once each (a second booking
    is refused and changes nothing), only while the job is active; the held grasp and the
    pockets survive a crash (the job pending again) and a new attempt."""
    grasp = {"T_log_grasp": [[1.0, 0.0, 0.0, 0.1]], "spacing_m": 0.6}
    with JobStore(tmp_path) as store:
        job = store.add("logs", "log-1", "log-1")
        with pytest.raises(JobStoreError):
            store.book_pocket(job.id, "s0.300", 1e-4)  # pending: not being worked
        store.activate(job.id)
        assert store.hold_grasp(job.id, grasp).held_grasp == grasp
        store.book_pocket(job.id, "s0.900", 2e-4)
        store.book_pocket(job.id, "s0.300", None)
        with pytest.raises(JobStoreError, match="booked already"):
            store.book_pocket(job.id, "s0.900", 5e-4)
    with JobStore(tmp_path) as store:  # the restart
        store.recover_after_crash()
        rec = store.get(job.id)
        assert (rec.status, rec.held_grasp) == ("pending", grasp)
        assert store.pockets(job.id) == {"s0.900": 2e-4, "s0.300": None}
        store.activate(job.id)
        store.book_pocket(job.id, "s1.500", 1e-4)
        assert list(store.pockets(job.id)) == ["s0.900", "s0.300", "s1.500"]
        assert [e for _, e, _ in store.events(job.id)].count("pocket_cut") == 3
