"""Where a tool job's time went, from the run's log (``state_entered`` and a few events).

Two task times, as the README defines them:

- ``tct_paper_s`` (paper 001's task completion time): from the target's choice in the
  ``Perceive`` of the job's last attempt (the frame it was detected in) to the jaws
  letting the tool go over its bin (``tool_let_go``; ``gripper_opened`` in the release
  in logs without it), less the hold of the success test (``tool_held``), which the
  paper's time does not have;
- ``cycle_s`` (the whole cycle): from entering that ``Perceive`` to entering the next one,
  after the release, less the same hold (a production cycle has no success test).

``states_s`` sums every stay of the job's states and substates over all its attempts; a
``Perceive`` stay counts for the job it opened or took up (``job_started``). A stay cut
by a controller restart ends where the next line of the new process begins, so fault
runs give no honest timings; the bench reports them anyway, as measured.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

RELEASE_STATE = "Work_Transfer_Release"
# The tool cell's release logs this when the jaws have let the tool go (the opening then
# runs on); a log without it (the log cell, older runs) has the jaws' ``gripper_opened``.
RELEASE_EVENT = "tool_let_go"


@dataclass(frozen=True)
class JobTiming:
    """One job's time in each state and its two task times (s)."""

    job_id: int
    states_s: Mapping[str, float] = field(default_factory=dict)
    tct_paper_s: float | None = None
    cycle_s: float | None = None
    hold_s: float = 0.0


def _ts(line: Mapping[str, Any]) -> float | None:
    raw = line.get("ts")
    if not isinstance(raw, str):
        return None
    try:
        return datetime.fromisoformat(raw).timestamp()
    except ValueError:
        return None


def _job(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def job_timings(lines: Iterable[Mapping[str, Any]]) -> dict[int, JobTiming]:
    """Per job id, from a run's log lines in order (``bench.score.read_log_lines``)."""
    states: dict[int, dict[str, float]] = {}
    chosen_t: dict[int, float] = {}
    cycle_start: dict[int, float] = {}
    release_t: dict[int, float] = {}
    hold: dict[int, float] = {}
    cycle: dict[int, float] = {}
    stay: tuple[str, float, int | None] | None = None  # state, entered, its job
    perceive_job: int | None = None  # the job the current Perceive stay opened
    awaiting_cycle_end: int | None = None
    for line in lines:
        t = _ts(line)
        if t is None:
            continue
        event = line.get("event")
        if event == "state_entered":
            state = str(line.get("state", ""))
            if stay is not None:
                name, t0, job = stay
                owner = job if job is not None else perceive_job if name == "Perceive" else None
                if owner is not None:
                    per = states.setdefault(owner, {})
                    per[name] = per.get(name, 0.0) + max(t - t0, 0.0)
            if state == "Perceive":
                if awaiting_cycle_end is not None and awaiting_cycle_end in cycle_start:
                    cycle[awaiting_cycle_end] = t - cycle_start[awaiting_cycle_end]
                awaiting_cycle_end = None
                perceive_job = None
            stay = (state, t, _job(line.get("job")))
        elif event == "job_started":
            job_id = _job(line.get("job_id"))
            if job_id is not None and stay is not None and stay[0] == "Perceive":
                perceive_job = job_id
                cycle_start[job_id] = stay[1]
        elif event == "target_chosen" and perceive_job is not None:
            chosen_t[perceive_job] = t
            hold[perceive_job] = 0.0  # the last attempt's hold only
            release_t.pop(perceive_job, None)
        elif event == "tool_held":
            job_id = _job(line.get("job"))
            if job_id is not None:
                hold[job_id] = hold.get(job_id, 0.0) + float(line.get("held_s", 0.0))
        elif event == RELEASE_EVENT or (
            event == "gripper_opened" and line.get("state") == RELEASE_STATE
        ):
            job_id = _job(line.get("job"))
            if job_id is not None and job_id not in release_t:
                release_t[job_id] = t
                awaiting_cycle_end = job_id
    out = {}
    for job_id in sorted(set(states) | set(chosen_t)):
        tct = None
        if job_id in release_t and job_id in chosen_t and release_t[job_id] >= chosen_t[job_id]:
            tct = release_t[job_id] - chosen_t[job_id] - hold.get(job_id, 0.0)
        out[job_id] = JobTiming(
            job_id,
            {k: round(v, 3) for k, v in states.get(job_id, {}).items()},
            None if tct is None else round(tct, 3),
            round(cycle[job_id] - hold.get(job_id, 0.0), 3) if job_id in cycle else None,
            round(hold.get(job_id, 0.0), 3),
        )
    return out


def trial_timing(job_ids: Sequence[int], timings: Mapping[int, JobTiming]) -> dict[str, Any]:
    """A tool's row: the states of all its jobs summed; the task times of its last job
    that released it over a bin."""
    states: dict[str, float] = {}
    tct = cycle = None
    for j in job_ids:
        jt = timings.get(int(j))
        if jt is None:
            continue
        for k, v in jt.states_s.items():
            states[k] = round(states.get(k, 0.0) + v, 3)
        if jt.tct_paper_s is not None:
            tct, cycle = jt.tct_paper_s, jt.cycle_s
    return {"states_s": states, "tct_paper_s": tct, "cycle_s": cycle}


def timing_summary(trials: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Medians of both task times and the mean time per state over the successful trials."""
    ok = [t for t in trials if t.get("success")]
    tct = [float(t["tct_paper_s"]) for t in ok if t.get("tct_paper_s") is not None]
    cyc = [float(t["cycle_s"]) for t in ok if t.get("cycle_s") is not None]
    names = sorted({k for t in ok for k in t.get("states_s", {})})
    per_state = {
        k: round(statistics.fmean(float(t.get("states_s", {}).get(k, 0.0)) for t in ok), 3)
        for k in names
    }
    return {
        "tct_paper_s": tct,
        "tct_paper_median_s": statistics.median(tct) if tct else None,
        "tct_paper_mean_s": statistics.fmean(tct) if tct else None,
        "cycle_median_s": statistics.median(cyc) if cyc else None,
        "state_mean_s": dict(sorted(per_state.items(), key=lambda kv: -kv[1])),
    }


# The driver's move reports (``aubo_move_done``) and its late servo refills
# (``aubo_servo_cycles_late``: the streaming process was held up past two servo periods):
# how near real time the simulated arm ran. On a sim host short of CPU the physics falls
# behind the wall clock and catches up at twice its rate, and a held-up stream can let the
# controller's buffer run out: the arm stops and starts again with its load, the spikes
# that drop a heavy tool in the carry.
MOVE_EVENT = "aubo_move_done"
LATE_EVENT = "aubo_servo_cycles_late"


def move_pacing(lines: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Each finished arm move's duration over its planned time, and the late servo
    refills, from a run's log lines."""
    ratios: list[float] = []
    late = 0
    for line in lines:
        event = line.get("event")
        if event == MOVE_EVENT and line.get("outcome") == "finished":
            took, planned = line.get("duration_s"), line.get("planned_s")
            if (
                isinstance(took, (int, float))
                and isinstance(planned, (int, float))
                and (planned > 0.0)
            ):
                ratios.append(round(float(took) / float(planned), 4))
        elif event == LATE_EVENT and isinstance(line.get("late_cycles"), int):
            late += int(line["late_cycles"])
    return {"move_time_ratios": ratios, "servo_late_cycles": late}


def pacing_summary(scenes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The moves' time over plan (median, p90) and the late refills, over every scene."""
    ratios = sorted(r for s in scenes for r in s.get("pacing", {}).get("move_time_ratios", ()))
    return {
        "moves_timed": len(ratios),
        "move_time_ratio_median": statistics.median(ratios) if ratios else None,
        "move_time_ratio_p90": ratios[int(0.9 * (len(ratios) - 1))] if ratios else None,
        "servo_late_cycles": sum(
            int(s.get("pacing", {}).get("servo_late_cycles", 0)) for s in scenes
        ),
    }
