"""``Perceive``: find the next object and bind it to a job.

A pending job (requeued after a fault or a crash) is served first: perception must find
its object again (same key, or same label near its last position), else the attempt is
a ``perception_miss``. Otherwise the best target becomes a new job: one nothing lies on
(a heap is cleared from the top), the highest first, whose open jaws clear every other
object's measured points; a tool with no clear grasp waits, with the reason logged.
No target, no pending job and no unrecognised tool-sized relief: the bed is empty and
the run is done. Objects left that were given up end the run in ``Failed``, not
``Done``: the operator must clear them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from common.errors import DriverError, DriverTimeout, PerceptionError
from states.base import Outcome, State, StepContext
from states.faults import (
    LEFT_WITH_PICK,
    LOST_IN_TRANSFER,
    RIDER_SET_DOWN,
    UNNAMED_LOAD,
    FaultCause,
)
from states.services import UNKNOWN_LABEL, JobInfo, JobStatus, Percept, Target
from states.table import Event

MATCH_RADIUS_M = 0.10
# A detection of another class this close to where the job's object was last seen is that
# object with its class flipped (a detector's near-tie; a push by a failed grasp turns it).
MATCH_RADIUS_ANY_LABEL_M = 0.04
# A skipped or failed job's object, seen again, is this close to where it was last seen;
# another tool of its class further away is new work (in a heap, tools lie 5-10 cm apart).
GIVEN_UP_RADIUS_M = 0.04
# A job whose work this many controller restarts cut short is given up: the restarts
# are not its failures (they leave its attempt budget alone), but a job that keeps the
# controller from finishing it must not hold the cell for ever.
CRASH_RECOVERIES_MAX = 10


def fell_while_carried(job: JobInfo) -> bool:
    """True when the job's last fault was a slip after the lift: where its object lies
    now is not where it was seen."""
    state = job.last_fault_state
    return job.last_cause is FaultCause.SLIP and (
        state == "Grasp_Lift" or state.startswith("Work_")
    )


def lost_in_transfer(job: JobInfo) -> bool:
    """True when the job's last fault was a slip in the transfer (the carry or the
    release, away from its bin): its object flew on with the arm and came down far from
    where it was seen, in another bin or out of the cell as often as on the bed."""
    return job.last_cause is FaultCause.SLIP and job.last_fault_state.startswith("Work_")


# A tool counts as still lying where it was seen while this share of its last silhouette
# points has measured relief within STANDS_RADIUS_M (xy) of it, standing no more than
# STANDS_DROP_M lower than the silhouette's plane (half the tool's top over the bed): a
# pair of pliers lying on the picked drill that rose with it leaves the wrench under it
# standing where it lay, 13 mm high where the pliers' plane was at 43 mm (B51 scene
# 19907: the pliers went into the drill bin, and no job said so).
STANDS_SHARE = 0.3
STANDS_RADIUS_M = 0.008
STANDS_DROP_M = 0.02
# A tool gone from where it lay, when a tool of its class that no tool of the last look is
# lies this near now and the release weighed no more than the picked tool, was pushed by
# the pick, not carried off (B71gt scenes 25305 and 25308: a screwdriver dragged 12-20 cm
# across the bed was booked "left the bed", and then picked under a second job).
PUSHED_RADIUS_M = 0.25


def _still_detected(seen_before: Target, targets: tuple[Target, ...]) -> bool:
    """Whether a target now is the one seen before, by ``match_target``'s position rule."""
    probe = JobInfo(0, seen_before.label, None, 0, {"p_base_m": list(seen_before.p_base_m)})
    return match_target(probe, targets, False) is not None


def _seen_again(
    before: Mapping[str, Target], targets: tuple[Target, ...]
) -> tuple[set[str], set[int]]:
    """The keys of ``before`` that a target now is, one each, and the indices of those
    targets: pairs that ``_still_detected`` allows, nearest first, each target taken
    once. Two tools of a class lying 3 cm apart, one gone with the pick of a third: the
    one left is not both (B29 scene 12701: a pair of pliers lying on the picked drill
    went into the drill bin, its vanished pose matched to the other pliers, and no job
    said so)."""
    pairs = []
    for key, b in before.items():
        for i, t in enumerate(targets):
            if _still_detected(b, (t,)):
                pairs.append((float(np.linalg.norm(t.p_base_m - b.p_base_m)), key, i))
    seen: set[str] = set()
    taken: set[int] = set()
    for _, key, i in sorted(pairs):
        if key not in seen and i not in taken:
            seen.add(key)
            taken.add(i)
    return seen, taken


def _nearest_pushed(
    where_m: NDArray[np.float64], targets: Sequence[Target], accept: Callable[[Target], bool]
) -> tuple[float, int] | None:
    """Of ``targets`` that ``accept`` takes, the nearest within ``PUSHED_RADIUS_M`` (in xy)
    of ``where_m``, as (its distance, its index); None where there is none."""
    near = [
        (d, i)
        for i, t in enumerate(targets)
        if (d := float(np.linalg.norm(t.p_base_m[:2] - where_m[:2]))) <= PUSHED_RADIUS_M
        and accept(t)
    ]
    return min(near) if near else None


def _pushed_to(seen_before: Target, fresh: list[Target]) -> Target | None:
    """Of the targets now that no tool of the last look is (``fresh``), the nearest of
    ``seen_before``'s class within ``PUSHED_RADIUS_M`` of where it lay: where the pick
    pushed it."""
    near = _nearest_pushed(seen_before.p_base_m, fresh, lambda t: t.label == seen_before.label)
    return None if near is None else fresh[near[1]]


def _pushed_as_another(
    seen_before: Target,
    fresh: list[Target],
    picked_label: str | None,
    last_relief_base_m: NDArray[np.float64] | None,
) -> Target | None:
    """Of ``fresh``, the nearest within ``PUSHED_RADIUS_M`` of where ``seen_before`` lay
    that the detector names another class than it (nor the picked tool's, which may have
    fallen back) and that lies where the last look's relief stood nothing
    (``_still_stands``): moved there, so it is the tool that left its place with a class
    flip (B72 25503, 25504 and B73 25903: a hammer and a wrench seen as screwdrivers were
    pushed, booked "left the bed", then picked under their own class). A tool the pick
    uncovered lay under it, where the last look's relief stood higher; it is not taken.
    Its pending job, if it has one, follows it there as the class it is seen as now."""
    if last_relief_base_m is None:
        return None
    near = _nearest_pushed(
        seen_before.p_base_m,
        fresh,
        lambda t: (
            t.label not in (seen_before.label, picked_label)
            and not _still_stands(t, last_relief_base_m)
        ),
    )
    return None if near is None else fresh[near[1]]


def _still_stands(seen_before: Target, relief_base_m: NDArray[np.float64] | None) -> bool:
    """Whether the bed's relief now still stands under the points a target was seen at,
    and as high: within ``STANDS_DROP_M`` of each point's height (what lay under a tool
    that left stands lower)."""
    if relief_base_m is None:
        return True
    pts = seen_before.seen.points_base_m
    seen = np.asarray(pts if pts is not None and len(pts) else [seen_before.p_base_m])
    relief = np.asarray(relief_base_m, dtype=np.float64).reshape(-1, 3)
    if relief.shape[0] == 0:
        return False
    cell = STANDS_RADIUS_M
    top: dict[tuple[int, int], float] = {}  # each xy cell's highest relief
    for (i, j), z in zip(np.floor(relief[:, :2] / cell).astype(np.int64), relief[:, 2],
                         strict=True):  # fmt: skip
        key = (int(i), int(j))
        top[key] = max(top.get(key, -np.inf), float(z))
    cells = np.floor(seen[:, :2] / cell).astype(np.int64)
    near = sum(
        1 for (i, j), z in zip(cells, seen[:, 2], strict=True)
        if max(top.get((int(i) + di, int(j) + dj), -np.inf)
               for di in (-1, 0, 1) for dj in (-1, 0, 1)) >= float(z) - STANDS_DROP_M
    )  # fmt: skip
    return near >= STANDS_SHARE * len(cells)


def _is_job_of(job: JobInfo, t: Target, stable: bool) -> bool:
    """Whether pending ``job`` is the job of target ``t`` (by key, or by its class and
    position). Not a job of another class close by, which ``match_target`` allows to
    find a job's own tool again across a class flip: a tool gone from the bed never
    closes another tool's job (B31 scene 13309: a screwdriver dragged off by a failed
    grip on the wrench beside it closed the wrench's job as gone)."""
    if stable:
        return job.object_key == t.key
    return job.label == t.label and match_target(job, (t,), False) is t


def match_target(
    job: JobInfo, targets: tuple[Target, ...], keys_stable: bool = False
) -> Target | None:
    """The target that is ``job``'s object: with stable keys (a rendered instance, a
    log's scan) the same key and nothing else; with per-frame detection keys the same
    label nearest its last known position, else any label within
    ``MATCH_RADIUS_ANY_LABEL_M`` of it — unless the object fell while carried (its last
    place says nothing then: another tool lying there is not it); lost in the transfer
    (``lost_in_transfer``), not even one of its class there is it (B63gt scene 23308: a
    pliers lost in the carry flew into the drill bin, and its job then took the pliers
    lying beside where it had been). A per-frame key is
    never matched: a restarted controller counts its frames from one again, and its
    "f1d2" is another detection than the "f1d2" a job was opened on (fault run F17e,
    scene 9801: a screwdriver's job bound to a wrench that way after a restart)."""
    if keys_stable:
        return next((t for t in targets if job.object_key is not None and t.key == job.object_key),
                    None)  # fmt: skip
    hint = job.hint.get("p_base_m")
    if hint is None or lost_in_transfer(job):
        return None
    p_hint = np.asarray(hint, dtype=np.float64)
    best: Target | None = None
    best_d = MATCH_RADIUS_M
    for t in targets:
        if t.label != job.label:
            continue
        d = float(np.linalg.norm(t.p_base_m - p_hint))
        if d <= best_d:
            best, best_d = t, d
    if best is not None or fell_while_carried(job):
        return best
    best_d = MATCH_RADIUS_ANY_LABEL_M
    for t in targets:
        d = float(np.linalg.norm(t.p_base_m - p_hint))
        if d <= best_d:
            best, best_d = t, d
    return best


def pick_order(targets: tuple[Target, ...], sure_score: float = 0.0) -> list[Target]:
    """Targets in picking order: those nothing lies on first (top first), then those the
    detector scored at least ``sure_score``, then the highest, then the most confident.

    A low score in a heap is mostly an unsure class, and a tool picked under the wrong
    class goes to the wrong bin: in the model benches B33-B47, 7 of the 45 picks scored
    under 0.5 were of a tool of another class, against 10 of the 388 scored higher. Left
    for later, such a tool is seen again with fewer neighbours round it."""
    return sorted(
        targets,
        key=lambda t: (
            bool(t.seen.under),
            t.score < sure_score,
            -round(float(t.p_base_m[2]), 3),
            -t.score,
            t.key,
        ),
    )


def _name(t: Target) -> str:
    return f"{t.label} {t.key}"


class Perceive(State):
    """Detect, localise, and choose the job to work on next."""

    path = "Perceive"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Serve a pending job or open a new one for the best target whose grasp is clear.

        A target another lies on, or whose open jaws would meet a neighbour, waits (its
        job, if it has one, stays pending and keeps its attempts) while another can be
        picked. When none can, one another lies on whose jaws are clear is taken (the
        warning says so); when there is none of those either, the fault lists what
        blocks each."""
        svc = ctx.services
        if ctx.stop_requested():
            return Outcome(Event.STOP_REQUESTED)
        if svc.max_jobs is not None and svc.jobs.finished_this_run() >= svc.max_jobs:
            return Outcome(Event.MAX_JOBS_REACHED)
        pending = self._pending_within_budget(ctx)
        ahead, ctx.run.lookahead = ctx.run.lookahead, None
        if ahead is not None and not ahead.wait(ctx.remaining_s()):
            return self.fail(FaultCause.TIMEOUT, "the look begun during the carry did not end")
        try:
            if ahead is not None and ahead.usable():
                assert ahead.percept is not None
                percept = ahead.percept
                self.log.info("lookahead_taken", age_s=round(ahead.age_s(), 3))
            else:
                percept = svc.perception.perceive(ctx.cell, timeout_s=ctx.remaining_s())
        except DriverTimeout as exc:
            return self.fail(FaultCause.TIMEOUT, str(exc))
        except (DriverError, PerceptionError) as exc:
            return self.fail(FaultCause.DRIVER_FAULT, str(exc))
        self.log.info(
            "scene_perceived",
            targets=len(percept.targets),
            frames=percept.frames_used,
            source=percept.source,
            quality_ok=percept.quality_ok,
        )
        closed = self._book_vanished(ctx, percept, pending)
        closed |= self._book_lost_in_transfer(ctx, percept, pending)
        now_pending = {j.id: j for j in svc.jobs.pending()}  # as booked: followed, closed
        pending = tuple(
            now_pending[j.id] for j in pending if j.id not in closed and j.id in now_pending
        )
        pending = self._follow_set_down(ctx, percept, pending)
        if closed and svc.max_jobs is not None and svc.jobs.finished_this_run() >= svc.max_jobs:
            return Outcome(Event.MAX_JOBS_REACHED)  # the jobs this look closed count too
        waits: list[str] = []
        bound: set[int] = set()  # targets that are a pending job's object
        covered: list[tuple[JobInfo | None, Target]] = []  # jaws clear, but under another
        blocked: list[tuple[JobInfo | None, Target]] = []  # every target that waits
        deferred: list[tuple[JobInfo, Target]] = []  # set down with a rider: others first
        if pending:
            found = [
                (job, match_target(job, _pool(job, percept), percept.keys_stable)
                 if percept.quality_ok else None)
                for job in pending
            ]  # fmt: skip
            oldest, its_target = found[0]
            if its_target is None:
                job = svc.jobs.activate(oldest.id, None)
                ctx.run.job = job
                return self.fail(
                    FaultCause.PERCEPTION_MISS, f"job {job.id} ({job.label}) not found in scene"
                )
            for job, target in found:
                if target is None:
                    continue
                bound.add(id(target))
                why = self._waits(ctx, target)
                if not why and _set_down_with_rider(job):
                    why = "set back down with a rider at its last lift: its neighbours first"
                    deferred.append((job, target))
                if not why:
                    ctx.run.job = svc.jobs.activate(job.id, target)
                    return self._bound(ctx, target)
                self.log.info("target_waits", job_id=job.id, target=_name(target), why=why)
                waits.append(f"job {job.id} {_name(target)}: {why}")
                blocked.append((job, target))
                if target.seen.under and not self._jaws_blocked(ctx, target):
                    covered.append((job, target))
        elif not percept.quality_ok:
            return self.fail(FaultCause.PERCEPTION_MISS, percept.detail or "poor perception")
        todo = tuple(
            t for t in percept.targets
            if id(t) not in bound and not svc.jobs.given_up(t, percept.keys_stable)
        )  # fmt: skip
        if not todo and not waits:
            unknown = self._unknown_to_pick(ctx, percept)
            if unknown is not None:
                # Relief no detection named, and nothing else left: lifted, its weight
                # names it (``Grasp_Lift``), or it is set back down and reported.
                self.log.warning("unrecognised_object_taken", target=_name(unknown),
                                 regions=list(percept.unrecognised))  # fmt: skip
                ctx.run.job = svc.jobs.activate(svc.jobs.create(unknown).id, unknown)
                return self._bound(ctx, unknown)
            if percept.unrecognised:
                return self.fail(
                    FaultCause.PERCEPTION_MISS,
                    "no tool recognised, but the bed is not empty: "
                    + "; ".join(percept.unrecognised),
                )
            if percept.targets:
                left = ", ".join(_name(t) for t in percept.targets)
                self.log.warning("objects_left", count=len(percept.targets), objects=left)
                return Outcome(Event.OBJECTS_LEFT)
            return Outcome(Event.SCENE_EMPTY)
        for target in pick_order(todo, svc.sure_score):
            why = self._waits(ctx, target)
            if why:
                self.log.info("target_waits", target=_name(target), why=why)
                waits.append(f"{_name(target)}: {why}")
                blocked.append((None, target))
                if target.seen.under and not self._jaws_blocked(ctx, target):
                    covered.append((None, target))
                continue
            created = svc.jobs.create(target)
            ctx.run.job = svc.jobs.activate(created.id, target)
            return self._bound(ctx, target)
        if deferred:
            # Nothing else is clear: the tool set down with a rider is tried again (the
            # rider may have slid off it, and the grasp goes elsewhere on it first).
            job, target = deferred[0]
            self.log.info("rider_job_taken", job_id=job.id, target=_name(target))
            ctx.run.job = svc.jobs.activate(job.id, target)
            return self._bound(ctx, target)
        if covered:
            # Nothing free is clear, but the jaws clear a tool another lies on: better
            # that (its neighbour may ride along: the next look books it) than a stop.
            owner, target = covered[0]
            self.log.warning("covered_tool_taken", target=_name(target),
                             under=list(target.seen.under), waits="; ".join(waits))  # fmt: skip
            job_id = owner.id if owner is not None else svc.jobs.create(target).id
            ctx.run.job = svc.jobs.activate(job_id, target)
            return self._bound(ctx, target)
        crowded = self._least_blocked(ctx, blocked)
        if crowded is not None:
            # No grasp in the heap clears its neighbours (B70gt scene 25102: a hammer on
            # a wrench and a second wrench, each one's jaws meeting the others, and the
            # run ended in ``Failed`` with the three on the bed): the top tool whose jaws
            # meet the fewest of their points is tried, the fingers pushing past them.
            owner, target, points = crowded
            self.log.warning("crowded_tool_taken", target=_name(target), points_met=points,
                             waits="; ".join(waits))  # fmt: skip
            target = replace(target, least_blocked=True)
            job_id = owner.id if owner is not None else svc.jobs.create(target).id
            ctx.run.job = svc.jobs.activate(job_id, target)
            return self._bound(ctx, target)
        return self.fail(
            FaultCause.COLLISION_RISK, "no tool has a clear grasp: " + "; ".join(waits)
        )

    @staticmethod
    def _least_blocked(
        ctx: StepContext, blocked: list[tuple[JobInfo | None, Target]]
    ) -> tuple[JobInfo | None, Target, int] | None:
        """Of the targets that wait, the one whose best grasp's jaws meet the fewest of
        the neighbours' points: among those nothing lies on, unless something lies on
        every one; ties in picking order. None where no target has a grasp to check or
        the cell is not the tool cell."""
        if ctx.cell != "tools":
            return None
        order = {id(t): i for i, t in enumerate(pick_order(tuple(t for _, t in blocked)))}
        scored = []
        for owner, target in blocked:
            points = ctx.services.planner.blocked_points(target)
            if points is not None:
                scored.append((bool(target.seen.under), points, order[id(target)], owner, target))
        if not scored:
            return None
        _, points, _, owner, target = min(scored, key=lambda s: s[:3])
        return owner, target, points

    def _unknown_to_pick(self, ctx: StepContext, percept: Percept) -> Target | None:
        """The first unrecognised object (``Percept.unknown``) with a clear grasp that no
        failed or skipped job gave up, where a lift is weighed (the tool cell with a
        ``LoadCheck`` that weighs lifts); None otherwise."""
        check = ctx.services.load_check
        if ctx.cell != "tools" or check is None or not check.weigh_lift:
            return None
        for t in percept.unknown:
            if ctx.services.jobs.given_up(t, percept.keys_stable):
                continue
            why = self._waits(ctx, t)
            if not why:
                return t
            self.log.info("target_waits", target=_name(t), why=why)
        return None

    def _follow_set_down(
        self, ctx: StepContext, percept: Percept, pending: tuple[JobInfo, ...]
    ) -> tuple[JobInfo, ...]:
        """Pending jobs set back down with a rider (``_set_down_with_rider``) whose tool is
        not where it was picked follow the nearest tool of their class within
        ``PUSHED_RADIUS_M`` that no other pending job is: the rider, falling off as the
        jaws opened, pushed it (B73 scenes 25901 and 25904: a hammer set down was "not
        found in scene" twice and skipped, or booked as gone, and lay on the bed still).
        With stable keys its key finds it wherever it lies."""
        if percept.keys_stable or not percept.quality_ok:
            return pending
        targets = percept.targets
        claimed = {id(t) for j in pending if (t := match_target(j, targets)) is not None}
        out = []
        for job in pending:
            hint = job.hint.get("p_base_m")
            found = match_target(job, targets) is not None
            if found or hint is None or not _set_down_with_rider(job):
                out.append(job)
                continue

            def free_of_its_class(t: Target, label: str = job.label) -> bool:
                return t.label == label and id(t) not in claimed

            near = _nearest_pushed(np.asarray(hint, dtype=np.float64), targets, free_of_its_class)
            if near is None:
                out.append(job)
                continue
            moved_m, i = near
            claimed.add(id(targets[i]))
            self.log.info("set_down_tool_followed", job_id=job.id, now=_name(targets[i]),
                          moved_m=round(moved_m, 3))  # fmt: skip
            out.append(ctx.services.jobs.follow(job.id, targets[i]))
        return tuple(out)

    @staticmethod
    def _jaws_blocked(ctx: StepContext, target: Target) -> bool:
        return bool(ctx.services.planner.grasp_blocked(target))

    def _book_lost_in_transfer(
        self, ctx: StepContext, percept: Percept, pending: tuple[JobInfo, ...]
    ) -> set[int]:
        """Pending jobs whose tool was lost in the transfer and is not found (with
        per-frame keys never: ``match_target``) are failed, saying so; the tool, where it
        lies on the bed, is a new target. Returns their ids."""
        if not percept.quality_ok:
            return set()
        closed: set[int] = set()
        for job in pending:
            if not lost_in_transfer(job):
                continue
            if match_target(job, percept.targets, percept.keys_stable) is not None:
                continue
            why = f"{LOST_IN_TRANSFER} where it lay ({job.last_fault})"
            ctx.services.jobs.finish(job.id, JobStatus.FAILED, None, "", why)
            self.log.warning("lost_in_transfer_booked", job_id=job.id, label=job.label)
            closed.add(job.id)
        return closed

    def _book_vanished(
        self, ctx: StepContext, percept: Percept, pending: tuple[JobInfo, ...]
    ) -> set[int]:
        """Tools seen in the last look that are gone now and are not the one last picked
        left the bed with that pick: carried along in the jaws or dragged off. Each is
        booked as what it is, a failed job saying so (its pending job if it had one),
        never left for a bin to hold with no job. Returns the ids of the pending jobs so
        closed.

        Gone means, with stable keys (a rendered instance), its key is not seen; with a
        detector's per-frame keys, no target now is it (``match_target``'s rule) *and* the
        bed's measured relief no longer stands where it lay (a detector may miss a tool
        in one frame; the depth does not)."""
        run = ctx.run
        closed: set[int] = set()
        stable = percept.keys_stable
        if (
            ctx.cell != "tools"
            or not percept.quality_ok
            or (not stable and percept.relief_base_m is None)
        ):
            run.last_seen, run.last_relief_base_m = {}, None
            return self._book_unnamed_load(ctx, (), percept, pending)
        now = {t.key for t in percept.targets}
        picked = run.last_picked_key
        others = {k: t for k, t in run.last_seen.items() if k != picked}
        again, taken = (set(), set()) if stable else _seen_again(others, percept.targets)
        # Seen now, and no tool of the last look: a tool the pick uncovered, or pushed.
        fresh = [t for i, t in enumerate(percept.targets) if i not in taken]
        heavier = run.unnamed_load is not None  # the release weighed more than its tool
        # What the release weighed past its own tool, that a gone tool of the bin's class
        # explains: it went into that bin with the pick (two wrenches lifted together).
        load, check = run.unnamed_load, ctx.services.load_check
        extra_kg = (
            load.weighed_kg - load.expected_kg
            if load is not None and not load.job_requeued and check is not None
            else 0.0
        )
        gone: list[str] = []  # the labels of the tools booked gone with the pick
        jobs = ctx.services.jobs
        for key, t in others.items():
            if stable and key in now:
                continue
            if not stable and (key in again or _still_stands(t, percept.relief_base_m)):
                continue
            job = next((j for j in pending if _is_job_of(j, t, stable)), None)
            moved = None if stable or heavier else _pushed_to(t, fresh)
            if moved is None and not stable and not heavier:
                # Moved with a class flip: its job, if it has one, follows it as that class
                # (B76 26509: a hammer seen as a drill, pushed and seen as a hammer, its
                # job booked "left the bed" and the hammer picked under a second job).
                picked_label = run.last_seen[picked].label if picked in run.last_seen else None
                moved = _pushed_as_another(t, fresh, picked_label, run.last_relief_base_m)
            if moved is not None:
                fresh.remove(moved)
                if job is not None:
                    jobs.follow(job.id, moved)
                moved_m = float(np.linalg.norm(moved.p_base_m[:2] - t.p_base_m[:2]))
                self.log.info("object_pushed_by_pick", target=_name(t), now=_name(moved),
                              moved_m=round(moved_m, 3), with_pick_of=picked,
                              job_id=None if job is None else job.id)  # fmt: skip
                continue
            if job is None:
                job = jobs.create(t)
            closed.add(job.id)
            gone.append(t.label)
            mass = None if check is None else check.model.class_mass_kg(t.label)
            if (load is not None and check is not None and mass is not None
                    and not load.job_requeued and t.label == load.bin_label
                    and abs(extra_kg - mass) <= check.tolerance_for(mass)):  # fmt: skip
                extra_kg -= mass
                note = (f"went into the {load.bin_label} bin with the pick of job {load.job_id}:"
                        f" the release weighed it too ({load.weighed_kg:.2f} kg)")  # fmt: skip
                jobs.activate(job.id, None)
                jobs.finish(job.id, JobStatus.DONE, None, "", note)
                self.log.warning("object_delivered_with_pick", target=_name(t), job_id=job.id,
                                 with_pick_of=picked, into_bin=load.bin_label)  # fmt: skip
                continue
            why = f"{LEFT_WITH_PICK} {picked}: carried along or dragged off"
            jobs.finish(job.id, JobStatus.FAILED, None, "", why)
            self.log.warning("object_left_the_bed_unpicked", target=_name(t), job_id=job.id,
                             with_pick_of=picked)  # fmt: skip
        run.last_seen = {t.key: t for t in percept.targets}
        run.last_relief_base_m = percept.relief_base_m
        return closed | self._book_unnamed_load(ctx, tuple(gone), percept, pending)

    def _book_unnamed_load(
        self,
        ctx: StepContext,
        gone: tuple[str, ...],
        percept: Percept,
        pending: tuple[JobInfo, ...],
    ) -> set[int]:
        """The last release weighed more than its tool, or as another class
        (``RunState.unnamed_load``): what the tools booked gone with that pick (``gone``)
        weigh explains it; more than that by over the check's tolerance is an object no
        look named, and the book says which bin it went into. Taken once, by the first
        look after the release. Returns the ids of the pending jobs it closed.

        A release that weighed as another class put its job back to pending: its tool
        not on the bed now (``_is_job_of``: its key, or its class where it lay) was what
        went in, of the class it weighs as, and the job is relabelled that and failed (in
        another class's bin), saying so; its tool still there, the job is picked again
        and what went in is booked as above. A look that cannot tell (poor quality)
        leaves the job pending."""
        load, ctx.run.unnamed_load = ctx.run.unnamed_load, None
        check = ctx.services.load_check
        if load is None or check is None:
            return set()
        closed: set[int] = set()
        went_in = 0.0  # what of the load the job's own tool explains
        job = next((j for j in pending if j.id == load.job_id), None) if load.job_requeued else None
        if (
            job is not None
            and percept.quality_ok
            and not any(_is_job_of(job, t, percept.keys_stable) for t in percept.targets)
            and not self._own_tool_pushed(ctx, job, percept, pending)
        ):
            # What went in was the job's own tool, and its weight says it is another
            # class than the detector named (B73 scene 25906: a screwdriver seen as a
            # hammer went into the hammer bin): the job is that class's, failed, in the
            # wrong bin; never booked done.
            by_weight = check.model.label_by_mass(load.weighed_kg)
            note = (f"{job.last_fault}; not on the bed again: the {job.label} it was opened on"
                    f" was that {by_weight}, in the {load.bin_label} bin")  # fmt: skip
            jobs = ctx.services.jobs
            jobs.activate(job.id, None)
            jobs.relabel(job.id, by_weight, note)
            jobs.finish(job.id, JobStatus.FAILED, None, "", note)
            self.log.warning(
                "job_failed_weighed_as_another",
                job_id=job.id,
                label=job.label,
                by_weight=by_weight,
                into_bin=load.bin_label,
                mass_kg=round(load.weighed_kg, 3),
            )
            closed.add(job.id)
            went_in = load.weighed_kg
        masses = [check.model.class_mass_kg(label) for label in gone]
        expected = load.expected_kg + went_in + sum(m for m in masses if m is not None)
        extra = load.weighed_kg - expected
        if extra <= check.tolerance_for(expected):
            self.log.info(
                "release_weight_explained",
                job_id=load.job_id,
                gone=list(gone),
                weighed_kg=round(load.weighed_kg, 3),
                expected_kg=round(expected, 3),
            )
            return closed
        label = check.model.label_by_mass(extra)
        note = (
            f"{UNNAMED_LOAD} {load.bin_label} bin with the pick of job {load.job_id}: "
            f"{extra:.2f} kg more than the tools booked ({label} by its weight)"
        )
        hint = {
            "into_bin": load.bin_label,
            "mass_kg": round(extra, 3),
            "near_m": [round(v, 4) for v in load.near_p_base_m],
            "with_job": load.job_id,
        }
        booked = ctx.services.jobs.book_unnamed(label, hint, note)
        self.log.warning("unnamed_object_booked", job_id=booked.id, into_bin=load.bin_label,
                         mass_kg=round(extra, 3), label=label, with_job=load.job_id)  # fmt: skip
        return closed

    def _own_tool_pushed(
        self, ctx: StepContext, job: JobInfo, percept: Percept, pending: tuple[JobInfo, ...]
    ) -> bool:
        """Whether the tool of ``job``, put back to pending because its release weighed as
        another class, still lies on the bed, pushed or tipped by the pick that lifted the
        other: the nearest tool of its class within ``PUSHED_RADIUS_M`` (xy) of where it
        was seen that no other pending job is. The job follows it there (B92gt scene
        30300: a hammer's grasp lifted the wrench under it and stood the hammer on its
        end, 6 cm over and 8 cm higher, out of ``match_target``'s reach; the job was
        booked as that wrench, failed in the hammer bin, and the hammer picked under a
        second job). With stable keys the key alone says."""
        hint = job.hint.get("p_base_m")
        if percept.keys_stable or hint is None:
            return False
        targets = percept.targets
        claimed = {
            id(t) for j in pending if j.id != job.id and (t := match_target(j, targets)) is not None
        }
        near = _nearest_pushed(
            np.asarray(hint, dtype=np.float64),
            targets,
            lambda t: t.label == job.label and id(t) not in claimed,
        )
        if near is None:
            return False
        moved_m, i = near
        ctx.services.jobs.follow(job.id, targets[i])
        self.log.info("requeued_tool_pushed", job_id=job.id, now=_name(targets[i]),
                      moved_m=round(moved_m, 3))  # fmt: skip
        return True

    @staticmethod
    def _waits(ctx: StepContext, target: Target) -> str:
        """Why ``target`` is not to be picked now ("" when it may be): something lies on
        it, or no grasp of it clears its neighbours."""
        if target.seen.under:
            return "lies under " + ", ".join(target.seen.under)
        return ctx.services.planner.grasp_blocked(target)

    def _bound(self, ctx: StepContext, target: Target) -> Outcome:
        ctx.run.target = target
        ctx.run.last_picked_key = target.key
        ctx.run.cycle_start_mono_s = time.monotonic()
        self.log.info(
            "target_chosen",
            label=target.label,
            key=target.key,
            score=round(target.score, 3),
            p_base_m=[round(float(v), 4) for v in target.p_base_m],
            extent_m=[round(float(v), 4) for v in target.extent_m],  # what a class flip reads
        )
        return Outcome(Event.TARGET_FOUND)

    def _pending_within_budget(self, ctx: StepContext) -> tuple[JobInfo, ...]:
        """The pending jobs that still have attempts left, oldest first; spent ones are
        closed."""
        svc = ctx.services
        out = []
        for job in svc.jobs.pending():
            crashes = job.crash_recoveries >= CRASH_RECOVERIES_MAX
            if job.spent_attempts < svc.policy.max_attempts_per_job and not crashes:
                out.append(job)
                continue
            status = (
                JobStatus.FAILED if svc.policy.on_budget_spent == "fail_job" else JobStatus.SKIPPED
            )
            why = (f"the controller restarted {job.crash_recoveries} times while working it"
                   if crashes else "attempt budget spent")  # fmt: skip
            svc.jobs.finish(job.id, status, None, "", why)
            self.log.warning("job_budget_spent", job_id=job.id, status=status, reason=why)
        return tuple(out)


def _pool(job: JobInfo, percept: Percept) -> tuple[Target, ...]:
    """The targets ``job``'s object may be among: an unrecognised object's job among the
    unrecognised objects, every other among the named tools."""
    return percept.unknown if job.label == UNKNOWN_LABEL else percept.targets


def _set_down_with_rider(job: JobInfo) -> bool:
    """Whether ``job``'s last attempt set its tool back down because something rode on it
    (``Grasp_Lift``): a neighbour hooked on or gripped too. Picked at once again, the
    same grasp lifts the same rider (B67 scenes 24306 and 24309: three set-downs each,
    the job's budget spent and the tool left on the bed); once its neighbours have gone
    it lifts alone."""
    return job.last_cause is FaultCause.COORDINATE_DRIFT and RIDER_SET_DOWN in job.last_fault
