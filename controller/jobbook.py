"""The job book states see (``states.services.Jobs``), backed by the SQLite ``JobStore``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import structlog

from controller.jobs import JobRecord, JobStore
from states.faults import LEFT_WITH_PICK, LOST_IN_TRANSFER, Fault, FaultCause
from states.services import JobInfo, JobStatus, Target, WorkDone

log = structlog.get_logger()

RETRY_BLOCKED_MAX = 4  # skips of one log: it may take that many neighbours to clear


def _info(rec: JobRecord, joints_done: Sequence[str] = ()) -> JobInfo:
    return JobInfo(
        id=rec.id,
        label=rec.label,
        object_key=rec.object_key,
        attempts=rec.attempts,
        hint=rec.hint,
        last_fault=rec.last_fault or "",
        last_cause=rec.last_cause,
        last_fault_state=rec.last_fault_state,
        release_begun=rec.release_started_ts is not None,
        done=WorkDone(tuple(joints_done), dict(rec.held_grasp or {})),
        crash_recoveries=rec.crash_recoveries,
    )


def _hint(target: Target) -> dict[str, object]:
    return {
        "p_base_m": [round(float(v), 5) for v in target.p_base_m],
        "score": round(target.score, 4),
        "extent_m": [round(v, 5) for v in target.extent_m],
    }


class JobBook:
    """Jobs for one cell, with a count of jobs closed by this process."""

    def __init__(self, store: JobStore, cell: str, interrupted_ids: Sequence[int] = ()) -> None:
        self.store = store
        self.cell = cell
        self._finished = 0
        self._interrupted = tuple(interrupted_ids)  # ``JobStore.recover_after_crash``

    def _job(self, rec: JobRecord) -> JobInfo:
        """A state's view of ``rec``: a log job's with the joints booked cut."""
        return _info(rec, tuple(self.store.pockets(rec.id)) if rec.cell == "logs" else ())

    def active(self) -> JobInfo | None:
        """The active job, if any."""
        recs = self.store.by_status(JobStatus.ACTIVE)
        return self._job(recs[0]) if recs else None

    def next_pending(self) -> JobInfo | None:
        """The oldest pending job."""
        recs = self.store.by_status(JobStatus.PENDING)
        return self._job(recs[0]) if recs else None

    def pending(self) -> tuple[JobInfo, ...]:
        """Every pending job, oldest first."""
        return tuple(self._job(r) for r in self.store.by_status(JobStatus.PENDING))

    def interrupted(self) -> JobInfo | None:
        """The job a crash left active (returned to pending at start-up), while pending."""
        for job_id in self._interrupted:
            rec = self.store.get(job_id)
            if rec.status is JobStatus.PENDING:
                return self._job(rec)
        return None

    def create(self, target: Target) -> JobInfo:
        """A new pending job for ``target``."""
        return self._job(self.store.add(self.cell, target.label, target.key, _hint(target)))

    def activate(self, job_id: int, target: Target | None) -> JobInfo:
        """Make a pending job active, bound to ``target`` if found; the job's hint follows
        the object (a failed attempt may have pushed it)."""
        if target is None:
            job = self._job(self.store.activate(job_id, None))
        else:
            job = self._job(self.store.activate(job_id, target.key, _hint(target)))
        log.info("job_started", job_id=job.id, label=job.label, attempts=job.attempts)
        return job

    def follow(self, job_id: int, target: Target) -> JobInfo:
        """A pending job's object lies elsewhere now (pushed): bound to ``target``, and
        of the class that is seen as."""
        job = self._job(self.store.follow(job_id, target.key, _hint(target), target.label))
        log.info("job_followed", job_id=job.id, label=job.label, key=target.key)
        return job

    def finish(
        self,
        job_id: int,
        status: JobStatus,
        cycle_time_s: float | None,
        grasp_used: str,
        fault: Fault | str,
    ) -> None:
        """Close a job."""
        self.store.finish(
            job_id,
            status,
            cycle_time_s=cycle_time_s,
            grasp_used=grasp_used or None,
            fault=fault or None,
        )
        self._finished += 1
        self._log_finished(job_id)

    def begin_release(self, job_id: int) -> None:
        """The release intent, committed before the jaws open."""
        self.store.begin_release(job_id)

    def complete_release(self, job_id: int, note: str) -> None:
        """Book a begun release done (its tool has left the jaws)."""
        self.store.complete_release(job_id, note)
        self._finished += 1
        self._log_finished(job_id)

    def _log_finished(self, job_id: int) -> None:
        rec = self.store.get(job_id)
        log.info(
            "job_finished",
            job_id=job_id,
            label=rec.label,
            status=str(rec.status.value),
            cycle_time_s=rec.cycle_time_s,
        )

    def abandon_release(self, job_id: int) -> None:
        """Forget a begun release (the tool is still held)."""
        self.store.abandon_release(job_id)

    def hold_grasp(self, job_id: int, grasp: Mapping[str, Any]) -> None:
        """Keep the grasp an active job's object is held with."""
        self.store.hold_grasp(job_id, grasp)

    def relabel(self, job_id: int, label: str, note: str) -> JobInfo:
        """The active job's object is of class ``label`` from now on."""
        return self._job(self.store.relabel(job_id, label, note))

    def book_pocket(self, job_id: int, joint_id: str, error_m: float | None) -> None:
        """Book one joint of an active job cut."""
        self.store.book_pocket(job_id, joint_id, error_m)

    def requeue(self, job_id: int, fault: Fault | str) -> None:
        """Return an active job to pending."""
        self.store.requeue(job_id, fault)

    def record_fault(self, job_id: int, fault: Fault) -> None:
        """Note a fault on an active job."""
        self.store.record_fault(job_id, fault)

    def count_attempt(self, job_id: int) -> JobInfo:
        """Count a regrasp."""
        return self._job(self.store.count_attempt(job_id))

    def given_up(self, target: Target, keys_stable: bool = False) -> bool:
        """Same object as a skipped or failed job: with stable keys the same key, else
        the same label close by (not a job whose object left the bed with another's
        pick, or was lost in the transfer: it is not there). A key that does not hold
        across frames says nothing of which object it is: a restarted controller's
        "f1d2" is another detection, and a rendered instance's key (ground-truth masks,
        whose matching is the detector's) would give up for good a tool a failed grip
        knocked over and away, which the detector's run sees as a tool to pick (B34gt
        scene 14300: a standing hammer, skipped as "not found" after it fell, lay on two
        drills for the rest of the run).

        With stable keys (a log named by its scan) a done job's object counts too: a
        milled log seen again on the outfeed is not new work. And a log skipped because
        no grasp of it was clear of its neighbours (``ik_unreachable`` in ``Plan``) is
        tried again once another job has been done since (a neighbour may have left),
        ``RETRY_BLOCKED_MAX`` skips at most (one more neighbour gone before each try)."""
        from states.perceive import GIVEN_UP_RADIUS_M

        if keys_stable:
            return self._log_given_up(target.key)
        for rec in (
            *self.store.by_status(JobStatus.SKIPPED),
            *self.store.by_status(JobStatus.FAILED),
        ):
            if (rec.last_fault or "").startswith((LEFT_WITH_PICK, LOST_IN_TRANSFER)):
                continue  # gone from the bed: what lies near where it lay is another tool
            hint = rec.hint.get("p_base_m")
            if rec.label == target.label and hint is not None:
                d = sum((a - float(b)) ** 2 for a, b in zip(hint, target.p_base_m, strict=True))
                if d**0.5 <= GIVEN_UP_RADIUS_M:
                    return True
        return False

    def _log_given_up(self, key: str) -> bool:
        done = self.store.by_status(JobStatus.DONE)
        if any(r.object_key == key for r in done):
            return True
        if any(r.object_key == key for r in self.store.by_status(JobStatus.FAILED)):
            return True
        skipped = [r for r in self.store.by_status(JobStatus.SKIPPED) if r.object_key == key]
        if not skipped:
            return False
        last = max(skipped, key=lambda r: r.finished_ts or 0.0)
        blocked = last.last_cause is FaultCause.IK_UNREACHABLE and last.last_fault_state == "Plan"
        since = last.finished_ts or 0.0
        changed = any((r.finished_ts or 0.0) > since for r in done)
        return not (blocked and changed and len(skipped) < RETRY_BLOCKED_MAX)

    def book_unnamed(self, label: str, hint: Mapping[str, Any], note: str) -> JobInfo:
        """A failed job for an object no look named (``Jobs.book_unnamed``)."""
        rec = self.store.add_failed(self.cell, label, hint, note)
        self._finished += 1
        self._log_finished(rec.id)
        return self._job(rec)

    def finished_this_run(self) -> int:
        """Jobs closed since this process started."""
        return self._finished
