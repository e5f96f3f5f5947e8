"""``Perceive`` in a heap: top first, a tool with no clear grasp waits, an empty bed is
empty; over a real job store (SQLite in a temporary run directory)."""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np
import pytest

from controller.jobbook import JobBook
from controller.jobs import JobStore
from states.base import RunState, StepContext, UnnamedLoad
from states.faults import (
    LEFT_WITH_PICK,
    RELEASED_AS_ANOTHER,
    UNNAMED_LOAD,
    Fault,
    FaultCause,
    RecoveryAction,
)
from states.perceive import Perceive, pick_order
from states.services import (
    JobStatus,
    LoadChange,
    LoadCheck,
    Percept,
    RecoveryPolicy,
    Seen,
    Target,
)
from states.table import Event


def tool(
    key: str,
    label: str,
    z_m: float,
    under: tuple[str, ...] = (),
    x_m: float = 0.5,
    score: float = 0.9,
) -> Target:
    T = np.eye(4)
    T[:3, 3] = (x_m, 0.0, z_m)
    return Target(key, label, score, T, (0.2, 0.03, 0.02), Seen(under=under))


class _Perception:
    source = "test"

    def __init__(
        self,
        targets: tuple[Target, ...],
        unrecognised: tuple[str, ...] = (),
        relief_base_m: np.ndarray | None = None,
        unknown: tuple[Target, ...] = (),
    ) -> None:
        stable = relief_base_m is None  # a detector's per-frame keys come with the relief
        self.percept = Percept(targets, True, 1, "test", keys_stable=stable,
                               unrecognised=unrecognised, relief_base_m=relief_base_m,
                               unknown=unknown)  # fmt: skip

    def perceive(self, cell: str, timeout_s: float) -> Percept:
        return self.percept


class _Planner:
    """Each target's jaws blocked as ``blocked`` says ("... (N points)"), at N points
    (0: clear); those in ``no_station`` have no grasp to check."""

    def __init__(self, blocked: dict[str, str], no_station: tuple[str, ...] = ()) -> None:
        self.blocked, self.no_station = blocked, no_station

    def grasp_blocked(self, target: Target) -> str:
        return self.blocked.get(target.key, "")

    def blocked_points(self, target: Target) -> int | None:
        if target.key in self.no_station:
            return None
        met = re.search(r"\((\d+) points\)", self.blocked.get(target.key, ""))
        return int(met.group(1)) if met else 0


@pytest.fixture
def book(tmp_path: Path) -> Iterator[JobBook]:
    store = JobStore(tmp_path).open()
    try:
        yield JobBook(store, "tools")
    finally:
        store.close()


class _Weights:
    """Paper 001 Table 17's masses (``states.services.LoadModel``, without the arm)."""

    MASS_KG: ClassVar[dict[str, float]] = {
        "drill": 1.8,
        "hammer": 1.25,
        "pliers": 0.62,
        "screwdriver": 0.35,
        "wrench": 0.5,
    }

    def class_mass_kg(self, label: str) -> float | None:
        return self.MASS_KG.get(label)

    def label_by_mass(self, mass_kg: float) -> str:
        return min(self.MASS_KG, key=lambda c: abs(self.MASS_KG[c] - mass_kg))

    def load_left(self, *_: Any) -> LoadChange:
        raise AssertionError("Perceive does not weigh")


def ctx(
    book: JobBook,
    perception: _Perception,
    blocked: dict[str, str] | None = None,
    sure_score: float = 0.0,
    no_station: tuple[str, ...] = (),
) -> StepContext:
    policy = RecoveryPolicy(dict.fromkeys(FaultCause, RecoveryAction.RETRY_PERCEIVE), 3, "skip_job")
    services: Any = SimpleNamespace(
        perception=perception, planner=_Planner(blocked or {}, no_station), jobs=book,
        policy=policy,
        max_jobs=None, sure_score=sure_score, load_check=LoadCheck(_Weights()),
    )  # fmt: skip
    return StepContext("tools", services, RunState(), time.monotonic() + 5.0)


def test_pick_order_takes_what_nothing_lies_on_first_then_the_highest() -> None:
    """A high tool something lies on comes after a lower free one."""
    a = tool("a", "wrench", 0.05, under=("hammer c",))
    b = tool("b", "pliers", 0.01)
    c = tool("c", "hammer", 0.03)
    assert [t.key for t in pick_order((a, b, c))] == ["c", "b", "a"]


def test_pick_order_leaves_an_unsure_class_for_later_but_not_under_a_covered_one() -> None:
    """Under ``sure_score`` a free tool comes after the surer free ones, however high it
    lies, and still before any tool something lies on; at 0 the score only breaks ties."""
    high_unsure = tool("a", "screwdriver", 0.06, score=0.41)
    low_sure = tool("b", "wrench", 0.01, score=0.82)
    covered = tool("c", "hammer", 0.03, under=("screwdriver a",), score=0.95)
    order = pick_order((high_unsure, low_sure, covered), sure_score=0.5)
    assert [t.key for t in order] == ["b", "a", "c"]
    assert [t.key for t in pick_order((high_unsure, low_sure, covered))] == ["a", "b", "c"]


def test_an_unsure_tool_is_taken_once_no_surer_one_has_a_clear_grasp(book: JobBook) -> None:
    """The sure tool's jaws are blocked: the unsure one is bound, not a stop."""
    targets = (tool("a", "pliers", 0.05, score=0.35), tool("b", "drill", 0.01, score=0.9))
    c = ctx(book, _Perception(targets), sure_score=0.5)
    assert Perceive().on_enter(c).event == Event.TARGET_FOUND
    assert c.run.target is not None
    assert c.run.target.key == "b"
    c = ctx(book, _Perception(targets), {"b": "finger_path: pliers a (40 points)"}, 0.5)
    book.finish(book.active().id, JobStatus.DONE, 1.0, "", "")  # type: ignore[union-attr]
    assert Perceive().on_enter(c).event == Event.TARGET_FOUND
    assert c.run.target is not None
    assert c.run.target.key == "a"


def test_a_tool_whose_jaws_would_meet_a_neighbour_waits_for_one_that_is_clear(
    book: JobBook,
) -> None:
    """The top tool is blocked: the next clear one is bound to a new job; the blocked one
    gets no job."""
    c = ctx(book, _Perception((tool("a", "drill", 0.05), tool("b", "wrench", 0.01))),
            {"a": "finger_path: wrench b (40 points)"})  # fmt: skip
    out = Perceive().on_enter(c)
    assert out.event == Event.TARGET_FOUND
    assert c.run.target is not None
    assert c.run.target.key == "b"
    assert [j.object_key for j in book.store.by_status(JobStatus.ACTIVE)] == ["b"]
    assert book.pending() == ()


def test_when_no_tool_is_clear_the_top_one_meeting_fewest_points_is_taken(
    book: JobBook,
) -> None:
    """Every tool's jaws are blocked (B70gt scene 25102 ended in ``Failed`` so, three
    tools on the bed): the top tool whose jaws meet the fewest of the neighbours' points
    is taken, flagged for the planner to grip where they do; one under another comes
    after every top one, however few it meets."""
    targets = (
        tool("a", "drill", 0.05),
        tool("b", "wrench", 0.01, ("drill a",)),
        tool("c", "hammer", 0.03, x_m=0.7),
    )
    blocked = {
        "a": "between_jaws: stone (40 points)",
        "b": "finger_path: drill a (3 points)",
        "c": "finger_path: drill a (12 points)",
    }
    c = ctx(book, _Perception(targets), blocked)
    assert Perceive().on_enter(c).event == Event.TARGET_FOUND
    assert c.run.target is not None
    assert c.run.target.key == "c"
    assert c.run.target.least_blocked
    assert [j.object_key for j in book.store.by_status(JobStatus.ACTIVE)] == ["c"]


def test_when_no_tool_is_clear_the_fault_lists_what_blocks_each(book: JobBook) -> None:
    """Every tool blocked or under another, and none has a grasp to check: a
    collision_risk fault with no job, naming the blockers of each."""
    c = ctx(book, _Perception((tool("a", "drill", 0.05), tool("b", "wrench", 0.01, ("drill a",)))),
            {"a": "between_jaws: stone (12 points)",
             "b": "finger_path: drill a (9 points)"}, no_station=("a", "b"))  # fmt: skip
    out = Perceive().on_enter(c)
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert out.fault.cause is FaultCause.COLLISION_RISK
    assert "drill a: between_jaws: stone (12 points)" in out.fault.detail
    assert "wrench b: lies under drill a" in out.fault.detail
    assert c.run.job is None
    assert book.store.counts()["active"] == 0


def test_with_nothing_free_and_clear_a_covered_tool_with_clear_jaws_is_taken(
    book: JobBook,
) -> None:
    """The top tool's jaws are blocked by a third object; the tool under it has clear
    jaws: rather than stop, that one is taken."""
    c = ctx(book, _Perception((tool("a", "drill", 0.05), tool("b", "wrench", 0.01, ("drill a",)))),
            {"a": "between_jaws: stone (12 points)"})  # fmt: skip
    assert Perceive().on_enter(c).event == Event.TARGET_FOUND
    assert c.run.target is not None
    assert c.run.target.key == "b"
    assert [j.object_key for j in book.store.by_status(JobStatus.ACTIVE)] == ["b"]


def test_a_pending_job_whose_tool_now_waits_stays_pending_and_keeps_its_attempts(
    book: JobBook,
) -> None:
    """A requeued job's tool is now covered: another tool is served and the job is left
    pending with its attempt count unchanged; once its tool is clear it is served first."""
    a, b = tool("a", "drill", 0.01, under=("hammer b",)), tool("b", "hammer", 0.04)
    job = book.create(a)
    book.activate(job.id, a)
    book.requeue(job.id, Fault(FaultCause.SLIP, "Grasp_Lift"))
    before = book.store.get(job.id).attempts
    c = ctx(book, _Perception((a, b)))
    assert Perceive().on_enter(c).event == Event.TARGET_FOUND
    assert c.run.target is not None
    assert c.run.target.key == "b"
    assert book.store.get(job.id).status is JobStatus.PENDING
    assert book.store.get(job.id).attempts == before
    c2 = ctx(book, _Perception((tool("a", "drill", 0.01),)))
    book.finish(c.run.job.id, JobStatus.DONE, 1.0, "top_com", "")  # type: ignore[union-attr]
    assert Perceive().on_enter(c2).event == Event.TARGET_FOUND
    assert c2.run.job is not None
    assert c2.run.job.id == job.id


def test_an_unrecognised_tool_sized_object_is_a_perception_miss(book: JobBook) -> None:
    """No target, but relief no mask explains: a perception_miss naming the region."""
    region = "0.19 x 0.03 m, 24 mm high, at (0.512, -0.104) m, pixels (301, 188)-(355, 240)"
    out = Perceive().on_enter(ctx(book, _Perception((), (region,))))
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert out.fault.cause is FaultCause.PERCEPTION_MISS
    assert region in out.fault.detail


@pytest.mark.parametrize("case", ["taken", "given up", "not weighed", "blocked"])
def test_an_unrecognised_object_left_alone_is_picked_to_be_weighed(
    book: JobBook, case: str
) -> None:
    """Nothing named left, and relief no detection names localised as an ``unknown``
    target: a job of that label is opened on it (its lift weighs it: ``Grasp_Lift``), and
    a pending one finds it again among the unknown. Given up at that place already, with
    no lift weighing, or with no clear grasp, it stays a perception_miss naming the
    region, as before."""
    from states.services import UNKNOWN_LABEL

    region = "0.19 x 0.03 m, 24 mm high, at (0.5, 0.0) m, pixels (301, 188)-(355, 240)"
    unknown = tool("f3r0", UNKNOWN_LABEL, 0.012, score=0.0)
    if case == "given up":
        old = book.create(unknown)
        book.activate(old.id, unknown)
        book.finish(old.id, JobStatus.FAILED, None, "", "set back down")
    blocked = {"f3r0": "finger_path: unrecognised (30 points)"} if case == "blocked" else {}
    relief = np.zeros((0, 3))
    c = ctx(book, _Perception((), (region,), relief, (unknown,)), blocked)
    if case == "not weighed":
        c.services.load_check = None  # type: ignore[misc]
    out = Perceive().on_enter(c)
    if case != "taken":
        assert out.fault is not None
        assert out.fault.cause is FaultCause.PERCEPTION_MISS
        assert region in out.fault.detail
        return
    assert out.event == Event.TARGET_FOUND
    assert c.run.job is not None
    assert c.run.job.label == UNKNOWN_LABEL
    job = c.run.job
    book.requeue(job.id, Fault(FaultCause.SLIP, "Grasp_Lift", "slipped during the hold"))
    moved = tool("f4r0", UNKNOWN_LABEL, 0.012, x_m=0.52, score=0.0)
    c2 = ctx(book, _Perception((), (region,), relief, (moved,)))
    assert Perceive().on_enter(c2).event == Event.TARGET_FOUND
    assert c2.run.job is not None
    assert c2.run.job.id == job.id
    assert c2.run.target is not None
    assert c2.run.target.key == "f4r0"


def test_objects_given_up_on_end_the_run_in_failed_not_done(book: JobBook) -> None:
    """Only a skipped job's tool left: objects_left (to Failed), not scene_empty."""
    a = tool("a", "drill", 0.01)
    job = book.create(a)
    book.activate(job.id, a)
    book.finish(job.id, JobStatus.SKIPPED, None, "", "ik_unreachable in Plan")
    assert Perceive().on_enter(ctx(book, _Perception((a,)))).event == Event.OBJECTS_LEFT
    assert Perceive().on_enter(ctx(book, _Perception(()))).event == Event.SCENE_EMPTY


def test_a_tool_gone_with_another_ones_pick_is_booked_as_carried_along(book: JobBook) -> None:
    """Stable keys: the first look sees a, b and c, the cell picks a; the next look sees
    only c. b left the bed with a's pick: a failed job says so (a's own job is its pick's
    business); c is the next target."""
    a, b, c = tool("a", "drill", 0.05), tool("b", "wrench", 0.02), tool("c", "pliers", 0.01)
    first = ctx(book, _Perception((a, b, c)))
    assert Perceive().on_enter(first).event == Event.TARGET_FOUND
    assert first.run.target is not None
    assert first.run.target.key == "a"
    assert first.run.job is not None
    book.finish(first.run.job.id, JobStatus.DONE, 1.0, "top_com", "")
    second = ctx(book, _Perception((c,)))
    second.run.last_seen, second.run.last_picked_key = first.run.last_seen, "a"
    assert Perceive().on_enter(second).event == Event.TARGET_FOUND
    assert second.run.target is not None
    assert second.run.target.key == "c"
    failed = book.store.by_status(JobStatus.FAILED)
    assert [(j.object_key, j.label) for j in failed] == [("b", "wrench")]
    assert "carried along or dragged off" in (failed[0].last_fault or "")


def _look_after_release(
    book: JobBook,
    before: tuple[Target, ...],
    after: tuple[Target, ...],
    load: Callable[[int], UnnamedLoad],
    requeue: str = "",
) -> tuple[StepContext, int]:
    """Stable keys: the first look sees ``before`` and the cell picks ``before[0]``; its
    job is booked done, or put back to pending with ``requeue`` as its fault; the
    release weighed ``load(job id)``; the second look (``after``) has been taken.
    Returns it and the picked job's id."""
    first = ctx(book, _Perception(before))
    assert Perceive().on_enter(first).event == Event.TARGET_FOUND
    assert first.run.job is not None
    assert first.run.job.object_key == before[0].key
    job_id = first.run.job.id
    if requeue:
        book.requeue(job_id, Fault(FaultCause.COORDINATE_DRIFT, "Work_Transfer_Release", requeue))
    else:
        book.finish(job_id, JobStatus.DONE, 1.0, "top_com", "")
    second = ctx(book, _Perception(after))
    second.run.last_seen, second.run.last_picked_key = first.run.last_seen, before[0].key
    second.run.unnamed_load = load(job_id)
    assert Perceive().on_enter(second).event == Event.TARGET_FOUND
    return second, job_id


def _weighed_pick(book: JobBook, weighed_kg: float, after: tuple[Target, ...]) -> StepContext:
    """The first look sees a (a wrench), b (a wrench) and c, the cell picks a, its
    release weighs ``weighed_kg``; the second look (``after``) has been taken."""
    before = (
        tool("a", "wrench", 0.05),
        tool("b", "wrench", 0.02, x_m=0.6),
        tool("c", "pliers", 0.01, x_m=0.7),
    )
    second, _ = _look_after_release(
        book,
        before,
        after,
        lambda job_id: UnnamedLoad("a", job_id, "wrench", weighed_kg, 0.5, (0.5, 0.0, 0.05)),
    )
    return second


def test_a_release_heavier_than_its_tool_books_what_no_look_named(book: JobBook) -> None:
    """The wrench's release weighed 1.0 kg (a wrench weighs 0.5) and every tool the
    first look saw is still there: something no look named went into the wrench bin.
    A failed job says so, with the bin and the weight, bound to no object; the look
    goes on to its target, and the weighing is taken once."""
    b, c = tool("b", "wrench", 0.02, x_m=0.6), tool("c", "pliers", 0.01, x_m=0.7)
    second = _weighed_pick(book, 1.0, (b, c))
    failed = book.store.by_status(JobStatus.FAILED)
    assert len(failed) == 1
    rec = failed[0]
    assert rec.object_key is None
    assert (rec.last_fault or "").startswith(f"{UNNAMED_LOAD} wrench bin")
    assert rec.hint["into_bin"] == "wrench"
    assert rec.hint["mass_kg"] == pytest.approx(0.5, abs=1e-3)
    assert rec.label == "wrench"  # nearest by weight
    assert "p_base_m" not in rec.hint  # never taken for a tool lying there
    assert second.run.unnamed_load is None
    assert not book.given_up(b)


def test_a_release_heavier_by_a_tool_booked_gone_books_nothing_more(book: JobBook) -> None:
    """The same weighing, but the second look finds b (a wrench) gone with a's pick: b's
    weight explains the release, and b, of the bin's class, went into its own bin: its
    job is booked done, saying so, and nothing is failed."""
    c = tool("c", "pliers", 0.01, x_m=0.7)
    _weighed_pick(book, 1.0, (c,))
    assert book.store.by_status(JobStatus.FAILED) == []
    done = [j for j in book.store.by_status(JobStatus.DONE) if j.object_key == "b"]
    assert [j.label for j in done] == ["wrench"]
    assert "went into the wrench bin with the pick of job" in (done[0].last_fault or "")


def test_a_release_heavier_by_a_tool_of_another_class_books_it_left_with_the_pick(
    book: JobBook,
) -> None:
    """The first look sees a (a wrench), s (a screwdriver) and c; a's release weighed
    0.85 kg over the wrench bin and s is gone: s's weight explains it, but a screwdriver
    in the wrench bin is not delivered: its job fails, left with the pick."""
    before = (
        tool("a", "wrench", 0.05),
        tool("s", "screwdriver", 0.02, x_m=0.6),
        tool("c", "pliers", 0.01, x_m=0.7),
    )
    _look_after_release(
        book,
        before,
        (tool("c", "pliers", 0.01, x_m=0.7),),
        lambda job_id: UnnamedLoad("a", job_id, "wrench", 0.85, 0.5, (0.5, 0.0, 0.05)),
    )
    failed = book.store.by_status(JobStatus.FAILED)
    assert [(j.object_key, j.label) for j in failed] == [("s", "screwdriver")]
    assert (failed[0].last_fault or "").startswith(LEFT_WITH_PICK)


def test_a_release_within_the_tolerance_books_nothing(book: JobBook) -> None:
    """0.65 kg for a 0.5 kg wrench is within 0.2 kg + 10 %: nothing is booked."""
    b, c = tool("b", "wrench", 0.02, x_m=0.6), tool("c", "pliers", 0.01, x_m=0.7)
    _weighed_pick(book, 0.65, (b, c))
    assert book.store.by_status(JobStatus.FAILED) == []


def _released_as_another(book: JobBook, after: tuple[Target, ...]) -> tuple[StepContext, int]:
    """The first look sees h (a hammer), w (a wrench) and c (pliers), the cell picks h;
    its release weighs 0.5 kg over the hammer bin, a wrench by its weight, so the
    release put h's job back to pending (``Work_Transfer_Release``). The second look
    (``after``) has been taken; returns it and h's job id."""
    before = (
        tool("h", "hammer", 0.05),
        tool("w", "wrench", 0.02, x_m=0.6),
        tool("c", "pliers", 0.01, x_m=0.7),
    )
    return _look_after_release(
        book,
        before,
        after,
        lambda job_id: UnnamedLoad(
            "h", job_id, "hammer", 0.5, 0.0, (0.5, 0.0, 0.05), job_requeued=True
        ),
        requeue=f"{RELEASED_AS_ANOTHER} into the hammer bin: 0.50 kg",
    )


def test_a_hammer_left_behind_is_picked_again_and_the_wrench_is_booked(book: JobBook) -> None:
    """The hammer still lies on the bed and the wrench is gone: the wrench went into the
    hammer bin with the pick (its job says so, and its weight explains the release), and
    the hammer's job, pending, is the next target: nothing is booked done."""
    h, c = tool("h", "hammer", 0.05), tool("c", "pliers", 0.01, x_m=0.7)
    second, job_id = _released_as_another(book, (h, c))
    assert second.run.job is not None
    assert second.run.job.id == job_id
    assert second.run.target is not None
    assert second.run.target.key == "h"
    assert book.store.by_status(JobStatus.DONE) == []
    failed = book.store.by_status(JobStatus.FAILED)
    assert [(j.object_key, j.label) for j in failed] == [("w", "wrench")]
    assert (failed[0].last_fault or "").startswith(LEFT_WITH_PICK)


def test_a_hammer_left_behind_beside_an_unseen_wrench_books_an_unnamed_one(
    book: JobBook,
) -> None:
    """The hammer is still there and every tool the first look saw too: what went into
    the hammer bin (0.5 kg) is an object no look named, a wrench by its weight, and the
    hammer is picked again."""
    h, w, c = (
        tool("h", "hammer", 0.05),
        tool("w", "wrench", 0.02, x_m=0.6),
        tool("c", "pliers", 0.01, x_m=0.7),
    )
    second, job_id = _released_as_another(book, (h, w, c))
    assert second.run.job is not None
    assert second.run.job.id == job_id
    failed = book.store.by_status(JobStatus.FAILED)
    assert len(failed) == 1
    assert failed[0].object_key is None
    assert (failed[0].last_fault or "").startswith(f"{UNNAMED_LOAD} hammer bin")
    assert failed[0].label == "wrench"
    assert failed[0].hint["mass_kg"] == pytest.approx(0.5, abs=1e-3)


def test_a_release_weighed_as_another_whose_tool_is_gone_was_that_tool(book: JobBook) -> None:
    """The hammer is gone from the bed and nothing else is: what went in was the tool
    itself, a wrench by its weight (the detector's class was wrong). Its job is
    relabelled wrench and failed, saying it went into the hammer bin; nothing is booked
    done, and nothing more is booked."""
    w, c = tool("w", "wrench", 0.02, x_m=0.6), tool("c", "pliers", 0.01, x_m=0.7)
    second, job_id = _released_as_another(book, (w, c))
    assert book.store.by_status(JobStatus.DONE) == []
    failed = book.store.by_status(JobStatus.FAILED)
    assert [(j.id, j.label) for j in failed] == [(job_id, "wrench")]
    assert "was that wrench, in the hammer bin" in (failed[0].last_fault or "")
    assert [e for _, e, _ in book.store.events(job_id)].count("relabelled") == 1
    assert second.run.target is not None
    assert second.run.target.key in ("w", "c")


@pytest.mark.parametrize("hammer_seen_again", [True, False])
def test_a_hammer_the_pick_stood_on_its_end_is_still_its_jobs_tool(
    book: JobBook, hammer_seen_again: bool
) -> None:
    """Per-frame keys (B92gt 30300): the hammer's grasp lifted the wrench under it, and
    its release weighed 0.5 kg over the hammer bin. The next look sees the hammer 6 cm
    over and 9 cm higher (stood on its end: out of ``match_target``'s 10 cm) and the
    wrench gone: the hammer's job follows the hammer and is picked again, and the wrench
    is booked as gone with the pick; the hammer's job is never booked as that wrench.
    With no hammer near, the job's tool was what went in, as before."""
    h = tool("f1d0", "hammer", 0.05)
    w, c = tool("f1d1", "wrench", 0.02, x_m=0.62), tool("f1d2", "pliers", 0.01, x_m=0.75)
    first = ctx(book, _Perception((h, w, c), relief_base_m=_relief_at(h, w, c)))
    assert Perceive().on_enter(first).event == Event.TARGET_FOUND
    assert first.run.job is not None
    job_id = first.run.job.id
    note = f"{RELEASED_AS_ANOTHER} into the hammer bin: 0.50 kg"
    book.requeue(job_id, Fault(FaultCause.COORDINATE_DRIFT, "Work_Transfer_Release", note))
    stood = tool("f2d0", "hammer", 0.14, x_m=0.44)
    c2 = tool("f2d1", "pliers", 0.01, x_m=0.75)
    after = (stood, c2) if hammer_seen_again else (c2,)
    second = ctx(book, _Perception(after, relief_base_m=_relief_at(*after)))
    second.run.last_seen, second.run.last_picked_key = first.run.last_seen, h.key
    second.run.last_relief_base_m = first.run.last_relief_base_m
    second.run.unnamed_load = UnnamedLoad(
        h.key, job_id, "hammer", 0.5, 0.0, (0.5, 0.0, 0.05), job_requeued=True
    )
    assert Perceive().on_enter(second).event == Event.TARGET_FOUND
    failed = book.store.by_status(JobStatus.FAILED)
    assert book.store.by_status(JobStatus.DONE) == []
    if hammer_seen_again:
        assert second.run.job is not None
        assert second.run.job.id == job_id
        assert second.run.job.label == "hammer"
        assert second.run.target is not None
        assert second.run.target.key == "f2d0"
        assert [j.label for j in failed] == ["wrench"]
        assert failed[0].id != job_id
        assert (failed[0].last_fault or "").startswith(LEFT_WITH_PICK)
    else:
        assert job_id in [j.id for j in failed]
        assert "was that wrench, in the hammer bin" in (book.store.get(job_id).last_fault or "")


def _relief_at(*targets: Target) -> np.ndarray:
    """Measured relief points around each target's position (a 3 cm patch)."""
    g = np.linspace(-0.015, 0.015, 7)
    patch = np.array([(x, y, 0.015) for x in g for y in g])
    return np.concatenate([patch + t.p_base_m * np.array([1.0, 1.0, 0.0]) for t in targets])


def _look_pick_look(
    book: JobBook,
    before: tuple[Target, ...],
    relief_before: np.ndarray,
    after: tuple[Target, ...],
    relief_after: np.ndarray,
    picked: str = "f1d0",
) -> StepContext:
    """The first look (per-frame keys) picks ``picked`` and books it done; the second
    look, which knows the first, is returned after its ``Perceive`` found a target."""
    first = ctx(book, _Perception(before, relief_base_m=relief_before))
    assert Perceive().on_enter(first).event == Event.TARGET_FOUND
    assert first.run.target is not None
    assert first.run.target.key == picked
    assert first.run.job is not None
    book.finish(first.run.job.id, JobStatus.DONE, 1.0, "top_com", "")
    second = ctx(book, _Perception(after, relief_base_m=relief_after))
    second.run.last_seen, second.run.last_picked_key = first.run.last_seen, picked
    second.run.last_relief_base_m = first.run.last_relief_base_m
    assert Perceive().on_enter(second).event == Event.TARGET_FOUND
    assert second.run.target is not None
    return second


@pytest.mark.parametrize(("relief_still_at_b", "booked"), [(False, True), (True, False)])
def test_with_per_frame_keys_the_relief_decides_whether_a_tool_left_the_bed(
    book: JobBook, relief_still_at_b: bool, booked: bool
) -> None:
    """A detector's keys (new each frame): the first look sees a, b and c, the cell picks
    a; the next look detects only c. Where b lay, the depth shows nothing now: b left
    with a's pick and a failed job says so. Where the depth still stands at b, the
    detector missed it in this frame: nothing is booked, b is picked later."""
    a = tool("f1d0", "drill", 0.05, x_m=0.3)
    b = tool("f1d1", "wrench", 0.02, x_m=0.5)
    c = tool("f1d2", "pliers", 0.01, x_m=0.7)
    c2 = tool("f2d0", "pliers", 0.01, x_m=0.7)
    relief = _relief_at(c2, b) if relief_still_at_b else _relief_at(c2)
    second = _look_pick_look(book, (a, b, c), _relief_at(a, b, c), (c2,), relief)
    assert second.run.target is not None
    assert second.run.target.key == "f2d0"
    failed = book.store.by_status(JobStatus.FAILED)
    if booked:
        assert [j.label for j in failed] == ["wrench"]
        assert "carried along or dragged off" in (failed[0].last_fault or "")
    else:
        assert failed == []


@pytest.mark.parametrize(("relief_z_m", "booked"), [(0.013, True), (0.035, False)])
def test_what_stands_under_a_tool_that_left_is_not_the_tool(
    book: JobBook, relief_z_m: float, booked: bool
) -> None:
    """Per-frame keys: a pair of pliers lies on a drill, over a wrench; the cell picks the
    drill and the next look detects only the wrench. Where the pliers lay, the depth now
    stands 13 mm high (the wrench), not at the pliers' 45 mm: they left with the drill's
    pick, and a failed job says so (B51 scene 19907: they went into the drill bin and
    no job said so). Standing within 2 cm of their height, they are still there, missed
    in this frame: nothing is booked."""
    drill = tool("f1d0", "drill", 0.05, x_m=0.40)  # the highest: picked first
    pliers = tool("f1d1", "pliers", 0.045, x_m=0.60)
    wrench = tool("f1d2", "wrench", 0.007, x_m=0.80)
    wrench2 = tool("f2d0", "wrench", 0.007, x_m=0.80)
    under = _relief_at(pliers) * np.array([1.0, 1.0, relief_z_m / 0.015])
    after = np.concatenate([_relief_at(wrench2), under])
    second = _look_pick_look(book, (drill, pliers, wrench), _relief_at(drill, pliers, wrench),
                             (wrench2,), after)  # fmt: skip
    assert second.run.target is not None
    assert second.run.target.key == "f2d0"
    failed = book.store.by_status(JobStatus.FAILED)
    assert [j.label for j in failed] == (["pliers"] if booked else [])


def test_one_tool_now_is_not_two_seen_before(book: JobBook) -> None:
    """Per-frame keys: the first look sees a drill and two pairs of pliers 3 cm apart;
    the cell picks the drill, which takes the nearer pair along. The next look detects
    one pair, where the other lay, and the depth stands only there: it is the pair that
    stayed, not both, and the other is booked as gone with the drill's pick (B29 scene
    12701: the vanished pair matched the one left, and no job said it had gone)."""
    drill = tool("f1d0", "drill", 0.08, x_m=0.40)
    taken = tool("f1d1", "pliers", 0.03, x_m=0.42)
    stays = tool("f1d2", "pliers", 0.02, x_m=0.45)
    left = tool("f2d0", "pliers", 0.02, x_m=0.45)
    before = (drill, taken, stays)
    second = _look_pick_look(book, before, _relief_at(drill, stays), (left,), _relief_at(left))
    assert second.run.target is not None
    assert second.run.target.key == "f2d0"  # the pair left is new work, not the gone one's
    failed = book.store.by_status(JobStatus.FAILED)
    assert [(j.object_key, j.label) for j in failed] == [("f1d1", "pliers")]
    assert "carried along or dragged off" in (failed[0].last_fault or "")


@pytest.mark.parametrize("had_job", [False, True])
def test_a_tool_the_pick_pushed_is_followed_not_booked_gone(book: JobBook, had_job: bool) -> None:
    """Per-frame keys: a screwdriver lies under a drill (its job, if it has one, waits);
    the drill's pick drags it 15 cm across the bed. The next look sees no screwdriver
    where it lay, but one that no tool of the first look is, 15 cm off, and the release
    weighed no more than the drill: it was pushed, not carried off. Nothing is booked
    gone; its pending job follows it there and is the next target (B71gt scenes 25305
    and 25308: a job failed as "left the bed", the tool then picked under a second)."""
    drill = tool("f1d0", "drill", 0.05, x_m=0.30)
    screwdriver = tool("f1d1", "screwdriver", 0.02, ("drill f1d0",), x_m=0.45)
    pliers = tool("f1d2", "pliers", 0.01, x_m=0.80)
    pushed = tool("f2d0", "screwdriver", 0.02, x_m=0.60)
    pliers2 = tool("f2d1", "pliers", 0.01, x_m=0.80)
    job = book.create(screwdriver) if had_job else None
    before = (drill, screwdriver, pliers)
    second = _look_pick_look(book, before, _relief_at(*before), (pushed, pliers2),
                             _relief_at(pushed, pliers2))  # fmt: skip
    assert book.store.by_status(JobStatus.FAILED) == []
    assert second.run.target is not None
    assert second.run.target.key == "f2d0"
    assert second.run.job is not None
    if job is not None:
        assert second.run.job.id == job.id  # followed, not a second job for it
        assert book.store.get(job.id).hint["p_base_m"][0] == pytest.approx(0.60)
        assert [e for _, e, _ in book.store.events(job.id)].count("followed") == 1
    assert len(book.store.all()) == 2  # the drill's and the screwdriver's


@pytest.mark.parametrize("had_job", [False, True])
@pytest.mark.parametrize(("now_x_m", "pushed"), [(0.62, True), (0.30, False)])
def test_a_tool_pushed_with_a_class_flip_is_not_booked_gone(
    book: JobBook, now_x_m: float, pushed: bool, had_job: bool
) -> None:
    """Per-frame keys: a tool the detector named a screwdriver lies under a drill (its job,
    if it has one, waits); the drill's pick pushes it 17 cm, and the next look names it a
    hammer. No screwdriver is seen, but a hammer no tool of the first look is lies where
    the first look's relief stood nothing: moved there, it is the screwdriver, and nothing
    is booked gone (B72 25503, 25504, B73 25903); its job follows it, as a hammer, and is
    the next target (B76 26509: the job was booked "left the bed" and the tool picked
    under a second). A hammer where the drill lay (uncovered: the relief stood there) is
    not it, and the screwdriver is booked as left with the pick."""
    drill = tool("f1d0", "drill", 0.05, x_m=0.30)
    flipped = tool("f1d1", "screwdriver", 0.02, ("drill f1d0",), x_m=0.45)
    pliers = tool("f1d2", "pliers", 0.01, x_m=0.80)
    hammer = tool("f2d0", "hammer", 0.02, x_m=now_x_m)
    pliers2 = tool("f2d1", "pliers", 0.01, x_m=0.80)
    job = book.create(flipped) if had_job else None
    before = (drill, flipped, pliers)
    second = _look_pick_look(book, before, _relief_at(*before), (hammer, pliers2),
                             _relief_at(hammer, pliers2))  # fmt: skip
    failed = book.store.by_status(JobStatus.FAILED)
    assert [(j.object_key, j.label) for j in failed] == (
        [] if pushed else [("f1d1", "screwdriver")]
    )
    assert second.run.target is not None
    assert second.run.target.key == "f2d0"
    assert second.run.job is not None
    if job is not None and pushed:
        assert second.run.job.id == job.id  # followed, not a second job for it
        assert second.run.job.label == "hammer"
        events = [(e, d) for _, e, d in book.store.events(job.id)]
        assert ("followed", "f2d0 (screwdriver -> hammer)") in events
    assert len(book.store.all()) == (2 if pushed else 3)
    assert np.asarray(second.run.last_relief_base_m).shape == _relief_at(hammer, pliers2).shape


def test_a_tool_gone_when_the_release_weighed_more_is_booked_carried_along(
    book: JobBook,
) -> None:
    """The same look after the pick, but the release weighed the drill and a screwdriver:
    the screwdriver seen now is not taken for the one gone (it went into the bin), which
    is booked as left with the pick, its weight explaining the release."""
    drill = tool("f1d0", "drill", 0.05, x_m=0.30)
    screwdriver = tool("f1d1", "screwdriver", 0.02, ("drill f1d0",), x_m=0.45)
    other = tool("f2d0", "screwdriver", 0.02, x_m=0.60)
    first = ctx(
        book, _Perception((drill, screwdriver), relief_base_m=_relief_at(drill, screwdriver))
    )
    assert Perceive().on_enter(first).event == Event.TARGET_FOUND
    assert first.run.job is not None
    book.finish(first.run.job.id, JobStatus.DONE, 1.0, "top_com", "")
    second = ctx(book, _Perception((other,), relief_base_m=_relief_at(other)))
    second.run.last_seen, second.run.last_picked_key = first.run.last_seen, "f1d0"
    second.run.unnamed_load = UnnamedLoad(
        "f1d0", first.run.job.id, "drill", 2.15, 1.8, (0.30, 0.0, 0.05)
    )
    assert Perceive().on_enter(second).event == Event.TARGET_FOUND
    failed = book.store.by_status(JobStatus.FAILED)
    assert [(j.object_key, j.label) for j in failed] == [("f1d1", "screwdriver")]
    assert (failed[0].last_fault or "").startswith(LEFT_WITH_PICK)
    assert second.run.target is not None
    assert second.run.target.key == "f2d0"


@pytest.mark.parametrize(("weighed_kg", "delivered"), [(3.6, True), (1.8, False)])
def test_a_tool_of_the_bins_class_gone_when_the_release_weighed_it_too_is_booked_delivered(
    book: JobBook, weighed_kg: float, delivered: bool
) -> None:
    """A drill lay on a drill (its job waits); the cell picks the top one, and the other
    rides along. The release weighed 3.6 kg over the drill bin: the two. The next look
    sees no drill where the second lay: it went into its own bin with the pick, and its
    job is booked done, saying so; nothing is left for a bin to hold with no job, and
    nothing is booked failed (B82 27906: two wrenches lifted together were set down
    twice and left on the bed). Where the release weighed one drill, the gone drill
    left the bed some other way and is booked as before."""
    top = tool("f1d0", "drill", 0.08, x_m=0.40)
    under = tool("f1d1", "drill", 0.03, ("drill f1d0",), x_m=0.45)
    pliers = tool("f1d2", "pliers", 0.01, x_m=0.80)
    pliers2 = tool("f2d0", "pliers", 0.01, x_m=0.80)
    job = book.create(under)
    first = ctx(
        book, _Perception((top, under, pliers), relief_base_m=_relief_at(top, under, pliers))
    )
    assert Perceive().on_enter(first).event == Event.TARGET_FOUND
    assert first.run.job is not None
    assert first.run.target is not None
    assert first.run.target.key == "f1d0"
    book.finish(first.run.job.id, JobStatus.DONE, 1.0, "top_com", "")
    second = ctx(book, _Perception((pliers2,), relief_base_m=_relief_at(pliers2)))
    second.run.last_seen, second.run.last_picked_key = first.run.last_seen, "f1d0"
    second.run.last_relief_base_m = first.run.last_relief_base_m
    if weighed_kg > 2.0:
        second.run.unnamed_load = UnnamedLoad(
            "f1d0", first.run.job.id, "drill", weighed_kg, 1.8, (0.40, 0.0, 0.08)
        )
    assert Perceive().on_enter(second).event == Event.TARGET_FOUND
    rec = book.store.get(job.id)
    if delivered:
        assert rec.status is JobStatus.DONE
        assert "went into the drill bin with the pick of job" in (rec.last_fault or "")
        assert book.store.by_status(JobStatus.FAILED) == []
    else:
        assert rec.status is JobStatus.FAILED
        assert (rec.last_fault or "").startswith(LEFT_WITH_PICK)
    assert len(book.store.all()) == 3  # the two drills' and the pliers'


def test_a_tool_gone_never_closes_the_job_of_another_class_beside_it(book: JobBook) -> None:
    """Per-frame keys: a wrench is picked and its grip fails (the job is pending again);
    the failed grip drags the wrench 8 cm and the screwdriver that lay 2 cm from it off
    the bed. The next look sees the wrench where it was pushed and no screwdriver: a
    failed job of its own says the screwdriver left with the pick; the wrench's job stays
    pending and is the target again (B31 scene 13309: the screwdriver's leaving closed
    the wrench's job)."""
    wrench = tool("f1d0", "wrench", 0.05, x_m=0.50)
    screwdriver = tool("f1d1", "screwdriver", 0.02, x_m=0.52)
    first = ctx(book, _Perception((wrench, screwdriver), relief_base_m=_relief_at(wrench)))
    assert Perceive().on_enter(first).event == Event.TARGET_FOUND
    assert first.run.target is not None
    assert first.run.target.key == "f1d0"
    job = first.run.job
    assert job is not None
    book.requeue(job.id, Fault(FaultCause.COORDINATE_DRIFT, "Grasp_Verify", "held 65 mm"))
    again = tool("f2d0", "wrench", 0.05, x_m=0.58)
    second = ctx(book, _Perception((again,), relief_base_m=_relief_at(again)))
    second.run.last_seen, second.run.last_picked_key = first.run.last_seen, "f1d0"
    assert Perceive().on_enter(second).event == Event.TARGET_FOUND
    failed = book.store.by_status(JobStatus.FAILED)
    assert [(j.label, j.object_key) for j in failed] == [("screwdriver", "f1d1")]
    assert second.run.job is not None
    assert second.run.job.id == job.id
    assert second.run.target is not None
    assert second.run.target.key == "f2d0"


@pytest.mark.parametrize("stable", [True, False])
def test_a_job_whose_tool_was_lost_in_the_carry_is_failed_not_bound_to_a_neighbour(
    book: JobBook, stable: bool
) -> None:
    """A pliers lost in the carry flew into another bin (B63gt scene 23308): the next
    look finds another pliers beside where it lay. That one is not the job's tool: the
    job is failed, saying so, and the pliers there gets a job of its own. With stable
    keys a tool the look finds under the job's own key is still its tool."""
    from states.faults import LOST_IN_TRANSFER

    lost = tool("p5", "pliers", 0.02)
    job = book.create(lost)
    book.activate(job.id, lost)
    book.requeue(job.id, Fault(FaultCause.SLIP, "Work_Transfer_Carry", "object lost in transfer"))
    beside = tool("p4", "pliers", 0.02, x_m=0.53)
    relief = None if stable else np.array([[0.53, 0.0, 0.02]])
    c = ctx(book, _Perception((beside,), relief_base_m=relief))
    assert Perceive().on_enter(c).event == Event.TARGET_FOUND
    rec = book.store.get(job.id)
    assert rec.status is JobStatus.FAILED
    assert rec.last_fault is not None
    assert LOST_IN_TRANSFER in rec.last_fault
    assert c.run.job is not None
    assert c.run.job.id != job.id
    assert c.run.target is not None
    assert c.run.target.key == "p4"
    if stable:  # found under its own key: still its job
        again = book.create(lost)
        book.activate(again.id, lost)
        book.requeue(again.id, Fault(FaultCause.SLIP, "Work_Transfer_Carry", "lost"))
        book.finish(c.run.job.id, JobStatus.DONE, 1.0, "top_com", "")
        c2 = ctx(book, _Perception((lost,)))
        assert Perceive().on_enter(c2).event == Event.TARGET_FOUND
        assert c2.run.job is not None
        assert c2.run.job.id == again.id


def test_a_job_this_look_closes_counts_toward_max_jobs(book: JobBook) -> None:
    """``--max-jobs 1``: the job a look fails as lost in the transfer is the run's one
    closed job; the look ends the run rather than open another (the guide's
    ``run --max-jobs 1`` when the first drill slipped in the carry)."""
    lost = tool("d1", "drill", 0.02)
    job = book.create(lost)
    book.activate(job.id, lost)
    book.requeue(job.id, Fault(FaultCause.SLIP, "Work_Transfer_Carry", "object lost in transfer"))
    c = ctx(book, _Perception((tool("d2", "drill", 0.02, x_m=0.3),)))
    c.services.max_jobs = 1  # type: ignore[misc]
    assert Perceive().on_enter(c).event == Event.MAX_JOBS_REACHED
    assert book.store.get(job.id).status is JobStatus.FAILED
    assert book.store.counts()["active"] == 0


def test_a_job_set_down_with_a_rider_waits_for_its_neighbours_then_is_taken(
    book: JobBook,
) -> None:
    """A pending job whose last lift was set back down with a rider (``Grasp_Lift``) lets
    another clear tool go first; with no other clear tool, it is taken again, not left
    waiting (the run never stalls on it)."""
    from states.faults import RIDER_SET_DOWN

    a, b = tool("a", "wrench", 0.01), tool("b", "pliers", 0.02, x_m=0.6)
    job = book.create(a)
    book.activate(job.id, a)
    why = f"the jaws lifted 1.105 kg: {RIDER_SET_DOWN} where it was picked"
    book.requeue(job.id, Fault(FaultCause.COORDINATE_DRIFT, "Grasp_Lift", why))
    c = ctx(book, _Perception((a, b)))
    assert Perceive().on_enter(c).event == Event.TARGET_FOUND
    assert c.run.target is not None
    assert c.run.target.key == "b"
    assert c.run.job is not None
    assert c.run.job.id != job.id
    book.finish(c.run.job.id, JobStatus.DONE, 1.0, "top_com", "")
    c2 = ctx(book, _Perception((a,)))
    assert Perceive().on_enter(c2).event == Event.TARGET_FOUND
    assert c2.run.job is not None
    assert c2.run.job.id == job.id
    book.finish(job.id, JobStatus.DONE, 1.0, "top_com", "")
    # Another fault in the lift (a slip) does not make a job wait.
    other = book.create(b)
    book.activate(other.id, b)
    book.requeue(other.id, Fault(FaultCause.SLIP, "Grasp_Lift", "slipped during the hold"))
    c3 = ctx(book, _Perception((b, tool("c", "hammer", 0.02, x_m=0.4))))
    assert Perceive().on_enter(c3).event == Event.TARGET_FOUND
    assert c3.run.job is not None
    assert c3.run.job.id == other.id


@pytest.mark.parametrize(
    ("fault_state", "why", "followed"),
    [
        ("Grasp_Lift", "the jaws lifted 1.905 kg: {rider} where it was picked", True),
        ("Grasp_Verify", "jaws closed on nothing", False),  # not set down: nothing to follow
    ],
)
def test_a_tool_set_down_with_a_rider_is_followed_where_the_rider_pushed_it(
    book: JobBook, fault_state: str, why: str, followed: bool
) -> None:
    """B73 25901: a hammer set back down with a rider lay 15 cm from where it was picked;
    its job, matched only within ``MATCH_RADIUS_M``, was "not found in scene" twice and
    skipped. Set down with a rider, the job follows the nearest tool of its class within
    ``PUSHED_RADIUS_M`` that no other pending job is; another pending job's tool is never
    taken."""
    from states.faults import RIDER_SET_DOWN

    hammer, other = tool("h1", "hammer", 0.03, x_m=0.5), tool("h2", "hammer", 0.02, x_m=0.35)
    job = book.create(hammer)
    book.activate(job.id, hammer)
    book.requeue(job.id, Fault(FaultCause.COORDINATE_DRIFT, fault_state,
                               why.format(rider=RIDER_SET_DOWN)))  # fmt: skip
    waiting = book.create(other)  # the other hammer's job, 15 cm the other way
    book.activate(waiting.id, other)
    book.requeue(waiting.id, Fault(FaultCause.SLIP, "Grasp_Lift", "slipped during the hold"))
    moved = tool("f2d1", "hammer", 0.02, x_m=0.65)
    relief = np.zeros((0, 3))  # a detector's per-frame keys: the job is matched by place
    c = ctx(
        book, _Perception((tool("f2d2", "hammer", 0.02, x_m=0.35), moved), relief_base_m=relief)
    )
    out = Perceive().on_enter(c)
    if not followed:
        assert out.fault is not None
        assert out.fault.cause is FaultCause.PERCEPTION_MISS
        assert f"job {job.id} (hammer) not found in scene" in out.fault.detail
        return
    assert out.event == Event.TARGET_FOUND
    record = book.store.get(job.id)
    assert record.object_key == "f2d1"
    assert record.hint["p_base_m"][0] == pytest.approx(0.65)
    assert book.store.get(waiting.id).hint["p_base_m"][0] == pytest.approx(0.35)  # its own
    assert c.run.job is not None
    assert c.run.job.id == waiting.id  # the set-down one waits for its neighbours
