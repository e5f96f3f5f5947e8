"""``Perceive``: find the next object and bind it to a job.

A pending job (requeued after a fault or a crash) is served first: perception must find
its object again (same key, or same label near its last position), else the attempt is
a ``perception_miss``. With no pending job the best target becomes a new job — the
highest object first, so a stacked scene is cleared from the top. No target and no
pending job: the scene is empty and the run is done.
"""

from __future__ import annotations

import time

import numpy as np

from common.errors import DriverError, DriverTimeout, PerceptionError
from states.base import Outcome, State, StepContext
from states.faults import FaultCause
from states.services import JobInfo, JobStatus, Target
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


def match_target(
    job: JobInfo, targets: tuple[Target, ...], keys_stable: bool = False
) -> Target | None:
    """The target that is ``job``'s object: same key, else (when keys are per-frame
    detection indices) the same label nearest its last known position, else any label
    within ``MATCH_RADIUS_ANY_LABEL_M`` of it — unless the object fell while carried
    (its last place says nothing then: another tool lying there is not it)."""
    for t in targets:
        if job.object_key is not None and t.key == job.object_key:
            return t
    if keys_stable:
        return None
    hint = job.hint.get("p_base_m")
    if hint is None:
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


def pick_order(targets: tuple[Target, ...]) -> list[Target]:
    """Targets in picking order: highest first, then most confident."""
    return sorted(targets, key=lambda t: (-round(float(t.p_base_m[2]), 3), -t.score, t.key))


class Perceive(State):
    """Detect, localise, and choose the job to work on next."""

    path = "Perceive"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Serve a pending job or open a new one for the best target."""
        svc = ctx.services
        if ctx.stop_requested():
            return Outcome(Event.STOP_REQUESTED)
        if svc.max_jobs is not None and svc.jobs.finished_this_run() >= svc.max_jobs:
            return Outcome(Event.MAX_JOBS_REACHED)
        pending = self._next_within_budget(ctx)
        try:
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
        if pending is not None:
            target = (
                match_target(pending, percept.targets, percept.keys_stable)
                if percept.quality_ok
                else None
            )
            job = svc.jobs.activate(pending.id, target)
            ctx.run.job = job
            if target is None:
                return self.fail(
                    FaultCause.PERCEPTION_MISS, f"job {job.id} ({job.label}) not found in scene"
                )
            return self._bound(ctx, target)
        if not percept.quality_ok:
            return self.fail(FaultCause.PERCEPTION_MISS, percept.detail or "poor perception")
        todo = tuple(t for t in percept.targets if not svc.jobs.given_up(t, percept.keys_stable))
        if not todo:
            if percept.targets:
                self.log.info("only_given_up_objects_left", count=len(percept.targets))
            return Outcome(Event.SCENE_EMPTY)
        target = pick_order(todo)[0]
        created = svc.jobs.create(target)
        ctx.run.job = svc.jobs.activate(created.id, target)
        return self._bound(ctx, target)

    def _bound(self, ctx: StepContext, target: Target) -> Outcome:
        ctx.run.target = target
        ctx.run.cycle_start_mono_s = time.monotonic()
        self.log.info(
            "target_chosen",
            label=target.label,
            key=target.key,
            score=round(target.score, 3),
            p_base_m=[round(float(v), 4) for v in target.p_base_m],
        )
        return Outcome(Event.TARGET_FOUND)

    def _next_within_budget(self, ctx: StepContext) -> JobInfo | None:
        """The oldest pending job that still has attempts left; spent ones are closed."""
        svc = ctx.services
        while True:
            job = svc.jobs.next_pending()
            if job is None:
                return None
            crashes = job.crash_recoveries >= CRASH_RECOVERIES_MAX
            if job.spent_attempts < svc.policy.max_attempts_per_job and not crashes:
                return job
            status = (
                JobStatus.FAILED if svc.policy.on_budget_spent == "fail_job" else JobStatus.SKIPPED
            )
            why = (f"the controller restarted {job.crash_recoveries} times while working it"
                   if crashes else "attempt budget spent")  # fmt: skip
            svc.jobs.finish(job.id, status, None, "", why)
            self.log.warning("job_budget_spent", job_id=job.id, status=status, reason=why)
