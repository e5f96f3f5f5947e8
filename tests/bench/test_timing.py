"""Tests of the per-state times and the two task times read from a run's log."""

from __future__ import annotations

from typing import Any

import pytest

from bench.timing import job_timings, timing_summary, trial_timing


def _line(t_s: float, event: str, state: str, job: int | None = None, **kw: Any) -> dict[str, Any]:
    sec = f"{t_s:09.6f}"
    return {"event": event, "state": state, "job": job, "ts": f"2026-12-23T10:00:{sec}Z", **kw}


def _log() -> list[dict[str, Any]]:
    """Job 1 fails its first attempt (a slip in the lift) and is delivered in its second;
    job 2 follows."""
    return [
        _line(0.0, "state_entered", "Perceive"),
        _line(1.0, "job_started", "Perceive", job_id=1),
        _line(1.0, "target_chosen", "Perceive"),
        _line(1.0, "state_entered", "Approach", 1),
        _line(3.0, "state_entered", "Grasp_Lift", 1),
        _line(4.0, "state_entered", "Recover_Rehome", 1),
        _line(6.0, "state_entered", "Perceive"),
        _line(7.0, "job_started", "Perceive", job_id=1),
        _line(7.5, "target_chosen", "Perceive"),
        _line(7.5, "state_entered", "Approach", 1),
        _line(9.0, "state_entered", "Grasp_Lift", 1),
        _line(15.0, "tool_held", "Grasp_Lift", 1, held_s=5.0),
        _line(16.0, "state_entered", "Work_Transfer_Carry", 1),
        _line(19.0, "state_entered", "Work_Transfer_Release", 1),
        _line(19.5, "gripper_opened", "Work_Transfer_Release", 1),
        _line(20.0, "state_entered", "Perceive"),
        _line(21.0, "job_started", "Perceive", job_id=2),
        _line(21.0, "target_chosen", "Perceive"),
        _line(21.0, "state_entered", "Approach", 2),
        _line(23.0, "state_entered", "Done"),
    ]


def test_task_times_are_the_last_attempts_and_leave_out_the_hold() -> None:
    """Paper 001's time runs from the last attempt's target choice to the release, less
    the hold (19.5 - 7.5 - 5 s); the whole cycle from that Perceive to the next, less
    the hold too (20 - 6 - 5 s)."""
    t = job_timings(_log())
    assert t[1].tct_paper_s == pytest.approx(7.0)
    assert t[1].cycle_s == pytest.approx(9.0)
    assert t[1].hold_s == pytest.approx(5.0)
    assert t[2].tct_paper_s is None  # never released


def test_every_stay_is_counted_for_its_job_perceive_included() -> None:
    """Both attempts' stays add up per state; each Perceive counts for the job it opened."""
    t = job_timings(_log())
    assert t[1].states_s == {
        "Perceive": pytest.approx(1.0 + 1.5),
        "Approach": pytest.approx(2.0 + 1.5),
        "Grasp_Lift": pytest.approx(1.0 + 7.0),
        "Recover_Rehome": pytest.approx(2.0),
        "Work_Transfer_Carry": pytest.approx(3.0),
        "Work_Transfer_Release": pytest.approx(1.0),
    }
    assert t[2].states_s == {"Perceive": pytest.approx(1.0), "Approach": pytest.approx(2.0)}


def test_a_trial_sums_its_jobs_and_the_summary_takes_the_successful_ones() -> None:
    """A tool's row sums its jobs' states; the medians come from successful trials only."""
    t = job_timings(_log())
    row = {"success": True, **trial_timing([1, 2], t)}
    assert row["tct_paper_s"] == pytest.approx(7.0)
    assert row["states_s"]["Approach"] == pytest.approx(5.5)
    failed = {"success": False, "tct_paper_s": 99.0, "cycle_s": 99.0, "states_s": {"Plan": 9.0}}
    s = timing_summary([row, failed])
    assert s["tct_paper_median_s"] == pytest.approx(7.0)
    assert s["cycle_median_s"] == pytest.approx(9.0)
    assert "Plan" not in s["state_mean_s"]
    assert next(iter(s["state_mean_s"])) == "Grasp_Lift"  # the longest first


def test_the_release_is_when_the_jaws_let_go_not_when_their_opening_ends() -> None:
    """A tool cell's release logs ``tool_let_go`` and leaves the jaws opening; their
    ``gripper_opened`` comes later, in the next job's Approach, and is not the release."""
    log = [ln for ln in _log() if ln["event"] != "gripper_opened"]
    at = next(i for i, ln in enumerate(log) if ln["state"] == "Work_Transfer_Release")
    log.insert(at + 1, _line(19.2, "tool_let_go", "Work_Transfer_Release", 1))
    log.insert(-1, _line(22.0, "gripper_opened", "Approach", 2))
    t = job_timings(log)
    assert t[1].tct_paper_s == pytest.approx(19.2 - 7.5 - 5.0)
    assert t[2].tct_paper_s is None


def test_move_pacing_reads_finished_moves_and_late_refills_and_sums_scenes() -> None:
    """Only finished moves count (a stopped carry's time says nothing of the pacing); the
    late refills are summed over a run's reports and over the scenes; the bench line says
    both."""
    from bench.score import aggregate, format_cell_bench
    from bench.timing import move_pacing, pacing_summary

    lines = [
        _line(1.0, "aubo_move_done", "Approach", 1, outcome="finished", duration_s=1.8,
              planned_s=2.0),
        _line(2.0, "aubo_servo_cycles_late", "Work_Transfer_Carry", 1, late_cycles=2),
        _line(3.0, "aubo_move_done", "Work_Transfer_Carry", 1, outcome="finished",
              duration_s=1.2, planned_s=1.0),
        _line(4.0, "aubo_move_done", "Work_Transfer_Carry", 1, outcome="stopped",
              duration_s=0.3, planned_s=1.0),
        _line(5.0, "aubo_move_done", "Plan", 1, outcome="finished", duration_s=0.0,
              planned_s=0.0),
        _line(6.0, "aubo_servo_cycles_late", "Approach", 2, late_cycles=1),
    ]  # fmt: skip
    pacing = move_pacing(lines)
    assert pacing == {"move_time_ratios": [0.9, 1.2], "servo_late_cycles": 3}
    two = pacing_summary([{"pacing": pacing}, {"pacing": move_pacing(lines[:2])}, {}])
    assert two["moves_timed"] == 3
    assert two["move_time_ratio_median"] == pytest.approx(0.9)
    assert two["servo_late_cycles"] == 5
    assert pacing_summary([])["move_time_ratio_median"] is None
    trial = {"class": "drill", "success": True, "failure": "", "tct_s": 10.0, "faults": {}}
    res = aggregate("tools", [{"seed": 1, "trials": [trial], "pacing": pacing, "wall_s": 1.0}])
    text = format_cell_bench(res, "B")
    assert "2 moves took median 1.05 x their planned time" in text
    assert "3 servo refills late" in text
