"""``cellctl bench cell``: scoring from the world, the job ledger, and a short real run."""

from __future__ import annotations

import json
import subprocess
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import CELLCTL, ENV

from bench.score import (
    aggregate,
    format_cell_bench,
    job_ledger,
    log_ledger,
    per_log,
    score_log_jobs,
    score_tool_scene,
)
from states.faults import LEFT_WITH_PICK, UNNAMED_LOAD

ROOT = Path(__file__).resolve().parents[2]

BINS = {
    "drill": {"pose": {"xyz_m": [-0.3, 0.5, 0.0], "rpy_rad": [0.0, 0.0, 0.0]},
              "size_m": [0.26, 0.20, 0.12]},
    "wrench": {"pose": {"xyz_m": [-0.3, -0.5, 0.0], "rpy_rad": [0.0, 0.0, 1.5708]},
               "size_m": [0.26, 0.20, 0.12]},
}  # fmt: skip


def _T(x: float, y: float, z: float = 0.02) -> list[list[float]]:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T.tolist()


def _job(i: int, label: str, status: str, p: tuple[float, float], fault: str | None = None,
         cycle: float | None = 12.0) -> dict[str, Any]:  # fmt: skip
    return {
        "id": i, "label": label, "status": status, "last_fault": fault,
        "cycle_time_s": cycle if status == "done" else None,
        "hint": {"p_base_m": [p[0], p[1], 0.02]},
    }  # fmt: skip


def test_tool_scene_verdicts_come_from_where_each_tool_ended() -> None:
    initial = {
        "labels": {"1": "drill", "2": "wrench", "3": "drill", "4": "wrench", "5": "drill"},
        "poses": {"1": _T(0.5, 0.0), "2": _T(0.5, 0.3), "3": _T(0.3, -0.2),
                  "4": _T(0.6, -0.3), "5": _T(0.7, 0.2),
                  "1001": _T(0.51, 0.0, 0.01)},  # a ballast stone: no label, no trial
    }  # fmt: skip
    final = {
        "poses": {
            "1": _T(-0.3, 0.5, 0.05),  # in its bin
            "2": _T(-0.3, 0.5, 0.05),  # a wrench in the drill bin: misclassified
            "3": _T(0.3, -0.2),  # never picked: its job slipped
            "4": _T(0.6, -0.3),  # never detected
            "5": _T(0.9, 0.9),  # lies off the bed: dropped in transfer
        },
        "hold_events": [["held", "aubo", 1], ["released", "aubo", 1], ["held", "aubo", 5],
                        ["dropped", "aubo", 5]],
    }  # fmt: skip
    jobs = [
        _job(1, "drill", "done", (0.51, 0.01)),
        _job(2, "drill", "done", (0.49, 0.31)),
        _job(3, "drill", "skipped", (0.31, -0.19), "coordinate_drift in Grasp_Verify: x"),
        _job(4, "drill", "skipped", (0.70, 0.21), "perception_miss in Perceive: gone"),
    ]
    faults = {1: Counter(), 2: Counter(), 3: Counter({"coordinate_drift": 3}),
              4: Counter({"slip": 1, "perception_miss": 2})}  # fmt: skip
    rows = score_tool_scene(initial, final, BINS, jobs, faults)
    by = {r["instance"]: r for r in rows}
    assert by[1]["success"]
    assert by[1]["tct_s"] == 12.0
    assert not by[1]["recovered"]
    assert not by[2]["success"]
    assert by[2]["failure"] == "perception interference"
    assert by[2]["landed_in"] == "drill"
    assert by[3]["failure"] == "coordinate drift"
    assert by[4]["failure"] == "perception interference"
    assert by[4]["jobs"] == 0
    assert by[5]["failure"] == "dynamic slippage"
    ledger = job_ledger(rows, jobs, final["hold_events"])
    assert ledger == {
        "lost": 0,
        "duplicated": 0,
        "open": 0,
        "unbooked": 0,
        "done_on_other": 0,
        "weighed": 0,
        "done_off_bin": 0,
    }


def test_a_tool_the_arm_held_was_seen_though_no_job_is_bound_to_it() -> None:
    """A drill picked, dropped off the bed in the carry, and its job gone on to the drill
    beside it: the dropped one was detected and gripped, so it failed by slipping, not
    as one never seen (B53 scene 20505); a tool nobody held and no job names was."""
    initial = {"labels": {"1": "drill", "2": "drill", "3": "drill"},
               "poses": {"1": _T(0.5, 0.0), "2": _T(0.5, 0.1), "3": _T(0.7, 0.3)}}  # fmt: skip
    final = {
        "poses": {"1": _T(-0.3, 0.5, 0.05), "2": _T(0.2, 0.9, -0.7), "3": _T(0.7, 0.3)},
        "hold_events": [["held", "aubo", 2], ["dropped", "aubo", 2], ["held", "aubo", 1],
                        ["released", "aubo", 1]],
    }  # fmt: skip
    jobs = [_job(1, "drill", "done", (0.5, 0.01))]
    by = {r["instance"]: r for r in score_tool_scene(initial, final, BINS, jobs, {})}
    assert by[1]["success"]
    assert (by[2]["jobs"], by[2]["failure"]) == (0, "dynamic slippage")
    assert (by[3]["jobs"], by[3]["failure"]) == (0, "perception interference")


def test_ledger_counts_duplicates_open_jobs_and_unbooked_tools() -> None:
    initial = {"labels": {"1": "drill", "2": "wrench"},
               "poses": {"1": _T(0.5, 0.0), "2": _T(0.5, 0.3)}}  # fmt: skip
    final = {"poses": {"1": _T(-0.3, 0.5, 0.05), "2": _T(-0.3, -0.5, 0.05)}, "hold_events": []}
    jobs = [
        _job(1, "drill", "done", (0.5, 0.0)),
        _job(2, "drill", "done", (0.52, 0.02)),  # the same drill booked twice
        _job(3, "wrench", "active", (0.8, 0.8)),  # far from every tool, left open
    ]
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    assert [r["done_jobs"] for r in rows] == [2, 0]
    # the drill picked twice: a duplicate; the wrench lies in its bin with no job for it:
    # lost; the active job stays open
    twice = [["held", "aubo", 1], ["released", "aubo", 1], ["held", "aubo", 1],
             ["released", "aubo", 1], ["held", "aubo", 2], ["released", "aubo", 2]]  # fmt: skip
    ledger = job_ledger(rows, jobs, twice)
    assert ledger == {
        "lost": 1,
        "duplicated": 1,
        "open": 1,
        "unbooked": 0,
        "done_on_other": 0,
        "weighed": 0,
        "done_off_bin": 0,
    }
    # picked once, booked twice: the second job carried something else, not the drill
    once = [e for k, e in enumerate(twice) if k not in (2, 3)]
    ledger = job_ledger(rows, jobs, once)
    assert (ledger["duplicated"], ledger["done_on_other"]) == (0, 1)


def test_a_tool_booked_under_another_class_is_not_lost() -> None:
    """Pliers taken for a screwdriver, its job opened 0.2 m from where it lay: no tool
    claims the done job, and the pliers in the screwdriver bin have no job. That job is
    theirs: nothing was lost (the trial still fails, as perception interference)."""
    bins = {**BINS, "screwdriver": {"pose": {"xyz_m": [-0.6, 0.0, 0.0],
                                            "rpy_rad": [0.0, 0.0, 0.0]},
                                   "size_m": [0.26, 0.20, 0.12]}}  # fmt: skip
    initial = {"labels": {"1": "pliers"}, "poses": {"1": _T(0.5, 0.0)}}
    final = {"poses": {"1": _T(-0.6, 0.0, 0.05)}, "hold_events": [["held", "aubo", 1]]}
    jobs = [_job(1, "screwdriver", "done", (0.5, 0.2))]
    rows = score_tool_scene(initial, final, bins, jobs, {})
    assert rows[0]["failure"] == "perception interference"
    assert job_ledger(rows, jobs, final["hold_events"])["lost"] == 0
    assert job_ledger(rows, [], final["hold_events"])["lost"] == 1


def test_a_done_job_is_the_tool_its_pick_held_in_the_worlds_order() -> None:
    """A wrench taken for a drill next to a drill (B38 scene 15503, a screwdriver taken
    for pliers): both drill jobs were last seen nearer the real drill, so by place the
    drill had two done jobs (one "on something else") and the wrench, in the drill bin,
    none ("lost"). The world's holds say the first pick held the wrench and the second
    the drill: each job is the tool it held, nothing lost, nothing done twice; the
    wrench still fails, as perception interference. Where the counts of done jobs and
    delivering holds disagree, the binding by place stands."""
    initial = {"labels": {"1": "drill", "2": "wrench"},
               "poses": {"1": _T(0.5, 0.0), "2": _T(0.5, 0.09)}}  # fmt: skip
    holds = [["held", "aubo", 2, 10.0], ["released", "aubo", 2, 17.0],
             ["held", "aubo", 1, 20.0], ["released", "aubo", 1, 27.0]]  # fmt: skip
    final = {"poses": {"1": _T(-0.3, 0.5, 0.05), "2": _T(-0.32, 0.52, 0.05)},
             "hold_events": holds}  # fmt: skip
    jobs = [
        {**_job(1, "drill", "done", (0.5, 0.03)), "object_key": "f1d0", "finished_ts": 100.0},
        {**_job(2, "drill", "done", (0.5, 0.01)), "object_key": "f2d0", "finished_ts": 110.0},
    ]
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    by = {r["instance"]: r for r in rows}
    assert (by[1]["job_ids"], by[2]["job_ids"]) == ([2], [1])
    assert by[1]["success"]
    assert by[2]["failure"] == "perception interference"
    assert job_ledger(rows, jobs, holds) == {"lost": 0, "duplicated": 0, "open": 0,
                                             "unbooked": 0, "done_on_other": 0,
                                             "weighed": 0, "done_off_bin": 0}  # fmt: skip
    one_hold = {**final, "hold_events": holds[2:]}
    rows = score_tool_scene(initial, one_hold, BINS, jobs, {})
    assert job_ledger(rows, jobs, holds[2:])["lost"] == 1  # by place, as before


def test_a_done_job_opened_after_its_tool_moved_is_matched_by_its_bin() -> None:
    """The job's first position is 0.3 m from where the drill lay (pushed first): the
    drill in the drill bin with no done job of its own is that job's."""
    initial = {"labels": {"1": "drill"}, "poses": {"1": _T(0.5, 0.0)}}
    final = {"poses": {"1": _T(-0.3, 0.5, 0.05)}, "hold_events": []}
    jobs = [_job(1, "drill", "done", (0.5, 0.3))]
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    assert rows[0]["success"]
    assert job_ledger(rows, jobs)["lost"] == 0


def test_a_done_job_is_the_tools_it_delivered_not_the_one_that_started_near_it() -> None:
    """A drill dropped back by a slip came to rest where a wrench had started; the drill
    job that then delivered it is bound by position to the wrench. The drill lies in the
    drill bin with no done job and the wrench lies on the bed: the job was the drill's
    (found in scene 9711 of a fault run: the ledger had called it unbooked)."""
    initial = {"labels": {"1": "wrench", "2": "drill"},
               "poses": {"1": _T(0.5, -0.2), "2": _T(0.5, 0.3)}}  # fmt: skip
    final = {"poses": {"1": _T(0.5, -0.2), "2": _T(-0.3, 0.5, 0.05)}, "hold_events": []}
    jobs = [
        _job(1, "drill", "skipped", (0.5, 0.3), "slip in Work_Transfer_Carry: lost"),
        _job(2, "drill", "done", (0.5, -0.21)),
    ]
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    by = {r["instance"]: r for r in rows}
    assert by[2]["success"]
    assert by[2]["job_ids"] == [1, 2]
    assert by[1]["job_ids"] == []
    assert job_ledger(rows, jobs)["unbooked"] == 0


def test_a_second_done_job_on_one_tool_is_the_other_tool_of_its_class_in_the_bin() -> None:
    """Two drills in the drill bin; both drill jobs were last seen where drill 1 started
    (drill 2 had been pushed there): one of them delivered drill 2 (scene 9904 of a heap
    run: a pliers 'lost' and another booked twice)."""
    initial = {"labels": {"1": "drill", "2": "drill"},
               "poses": {"1": _T(0.5, -0.2), "2": _T(0.5, 0.3)}}  # fmt: skip
    final = {"poses": {"1": _T(-0.3, 0.5, 0.05), "2": _T(-0.32, 0.52, 0.05)}, "hold_events": []}
    jobs = [_job(1, "drill", "done", (0.5, -0.2)), _job(2, "drill", "done", (0.51, -0.21))]
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    assert [r["done_jobs"] for r in rows] == [1, 1]
    assert job_ledger(rows, jobs) == {"lost": 0, "duplicated": 0, "open": 0, "unbooked": 0,
                                      "done_on_other": 0, "weighed": 0,
                                      "done_off_bin": 0}  # fmt: skip


def test_a_done_job_whose_tool_lies_on_the_floor_is_counted_done_off_bin() -> None:
    """A screwdriver sent on to its bin bounced off the rim onto the floor, its job booked
    done (B79 27309): the ledger says so (done off bin), and the tool is no success."""
    initial = {"labels": {"1": "screwdriver", "2": "drill"},
               "poses": {"1": _T(0.5, -0.2), "2": _T(0.5, 0.3)}}  # fmt: skip
    final = {"poses": {"1": _T(0.16, -0.56, -0.75), "2": _T(-0.3, 0.5, 0.05)},
             "hold_events": [["held", "aubo", 1], ["released", "aubo", 1], ["held", "aubo", 2],
                             ["released", "aubo", 2]]}  # fmt: skip
    jobs = [_job(1, "screwdriver", "done", (0.5, -0.2)), _job(2, "drill", "done", (0.5, 0.3))]
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    by = {r["instance"]: r for r in rows}
    assert not by[1]["success"]
    assert by[2]["success"]
    ledger = job_ledger(rows, jobs, final["hold_events"])
    assert (ledger["done_off_bin"], ledger["lost"], ledger["duplicated"]) == (1, 0, 0)


def test_a_job_bound_to_the_wrong_tool_frees_that_tool_for_its_own_job() -> None:
    """A drill dropped back by a slip lay near where a wrench had started, and its
    delivering job was bound to the wrench; the wrench, dropped back too, was delivered
    by a job last seen too far from its start to be bound. Once the drill job goes to
    the drill in the drill bin, the wrench's own job is the wrench's (fault run F17g,
    scene 9874: the ledger had called the wrench unbooked)."""
    initial = {"labels": {"1": "wrench", "2": "drill"},
               "poses": {"1": _T(0.525, 0.253), "2": _T(0.507, -0.119)}}  # fmt: skip
    final = {"poses": {"1": _T(-0.3, -0.5, 0.05), "2": _T(-0.3, 0.5, 0.05)}, "hold_events": []}
    jobs = [
        _job(1, "drill", "skipped", (0.457, -0.180), "slip in Work_Transfer_Carry: lost"),
        _job(2, "drill", "done", (0.563, 0.166)),
        _job(5, "wrench", "skipped", (0.519, 0.255), "slip in Work_Transfer_Carry: lost"),
        _job(6, "wrench", "done", (0.574, 0.150)),
    ]
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    by = {r["instance"]: r for r in rows}
    assert by[1]["success"]
    assert by[2]["success"]
    assert sorted(by[1]["job_ids"]) == [5, 6]
    assert job_ledger(rows, jobs)["unbooked"] == 0


def test_a_job_closed_as_left_with_a_pick_is_the_tool_that_left() -> None:
    """Three wrenches in a heap: job 1 delivered wrench 3; wrench 1, lying under it,
    went along with job 2's pick of wrench 2 into the bin, and the next look closed job 3
    for it as gone with that pick. Job 3 last saw its wrench nearer where wrench 3 lay
    than wrench 1: it is wrench 1's, a failure the book records, not a tool lost in a
    bin with no job (scene 10600 of B18)."""
    initial = {"labels": {"1": "wrench", "2": "wrench", "3": "wrench"},
               "poses": {"1": _T(0.435, 0.074), "2": _T(0.428, 0.109),
                         "3": _T(0.453, 0.104)}}  # fmt: skip
    final = {"poses": {"1": _T(-0.30, -0.50, 0.05), "2": _T(-0.32, -0.48, 0.05),
                       "3": _T(-0.28, -0.52, 0.05)}, "hold_events": []}  # fmt: skip
    note = f"{LEFT_WITH_PICK} f5d0: carried along or dragged off"
    jobs = [
        _job(1, "wrench", "done", (0.458, 0.112)),
        _job(2, "wrench", "done", (0.429, 0.113)),
        _job(3, "wrench", "failed", (0.450, 0.111), note),
    ]
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    by = {r["instance"]: r for r in rows}
    assert by[1]["job_ids"] == [3]
    assert not by[1]["success"]
    assert job_ledger(rows, jobs)["lost"] == 0
    # A job that failed for another reason keeps the binding by position.
    jobs[2] = _job(3, "wrench", "failed", (0.450, 0.111), "slip in Grasp_Lift: slipped")
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    assert job_ledger(rows, jobs)["lost"] == 1


def _line(ts: float, job: int, event: str, **kw: Any) -> dict[str, Any]:
    from datetime import UTC, datetime

    iso = datetime.fromtimestamp(ts, UTC).isoformat().replace("+00:00", "Z")
    return {"ts": iso, "job": job, "event": event, **kw}


def test_log_jobs_stable_task_relevant_and_prep_time() -> None:
    lines = []
    for state, t in [("Perceive", 0), ("Plan", 2), ("Approach", 5), ("Grasp_Open", 9),
                     ("Grasp_Close", 10), ("Work_Mill_Present", 12), ("Work_Mill_Cut", 14),
                     ("Work_Transfer", 40), ("Done", 50)]:  # fmt: skip
        lines.append(_line(1000.0 + t, 1, "state_entered", state=state))
    lines += [_line(1020.0, 1, "joint_milled", error_mm=0.8),
              _line(1030.0, 1, "joint_milled", error_mm=1.4)]  # fmt: skip
    second = [("Perceive", 60), ("Plan", 61), ("Approach", 63), ("Grasp_Close", 66),
              ("Work_Mill_Present", 68), ("Work_Mill_Cut", 70), ("Recover_Halt", 80)]  # fmt: skip
    for state, t in second:
        lines.append(_line(1000.0 + t, 2, "state_entered", state=state))
    lines.append(_line(1079.0, 2, "joint_milled", error_mm=3.5))
    lines.append(_line(1080.0, 2, "fault_raised", cause="slip", from_state="Work_Mill_Cut"))
    jobs = [{"id": 1, "label": "log-1", "status": "done"},
            {"id": 2, "label": "log-2", "status": "skipped"}]  # fmt: skip
    rows = score_log_jobs(lines, jobs, tolerance_mm=2.0)
    assert rows[0]["stable_grasp"]
    assert rows[0]["task_relevant"]
    assert rows[0]["prep_s"] == pytest.approx(12.0)  # Perceive 2 + Plan 3 + Approach 4 + Grasp 3
    assert rows[0]["total_s"] == pytest.approx(50.0)
    assert not rows[1]["stable_grasp"]
    assert not rows[1]["task_relevant"]
    trials = per_log([*rows, {**rows[1], "job": 3, "status": "skipped"}], n_logs=3)
    assert [t["log"] for t in trials] == ["log-1", "log-2", "unrecognised-0"]
    res = aggregate("logs", [{"seed": 1, "trials": rows, "wall_s": 90.0}])
    assert res["stable_grasp_rate"] == 0.5
    assert res["task_relevant_rate"] == 0.5
    assert res["joint_error_max_mm"] == 3.5
    assert "stable grasp 50.0 %" in format_cell_bench(res, "A")


def test_log_ledger_counts_joints_cut_twice_across_jobs_and_logs_done_twice() -> None:
    """A joint of one log cut by two of its jobs (a restart that re-milled it) counts once
    as cut twice; the same joint id on another log does not; a log done twice is a
    duplicate; a pending job is open."""
    lines = [_line(1.0, 1, "joint_milled", joint="s0.3", error_mm=0.1),
             _line(2.0, 1, "joint_milled", joint="s0.9", error_mm=0.1),
             _line(3.0, 2, "joint_milled", joint="s0.3", error_mm=0.1),
             _line(4.0, 3, "joint_milled", joint="s0.3", error_mm=0.1),
             _line(5.0, 4, "joint_milled", joint="s0.3", error_mm=0.1)]  # fmt: skip
    jobs = [{"id": 1, "label": "log-1", "status": "skipped"},
            {"id": 2, "label": "log-1", "status": "done"},
            {"id": 3, "label": "log-2", "status": "done"},
            {"id": 4, "label": "log-3", "status": "done"},
            {"id": 5, "label": "log-3", "status": "done"},
            {"id": 6, "label": "log-4", "status": "pending"}]  # fmt: skip
    led = log_ledger(lines, jobs)
    assert (led["pockets_cut_twice"], led["pockets_cut"]) == (1, 4)
    assert (led["duplicated"], led["open"]) == (1, 1)
    res = aggregate("logs", [{"seed": 1, "trials": [], "ledger": led, "wall_s": 1.0}])
    assert res["pockets_cut_twice"] == 1


def test_aggregate_tools_per_class_failures_and_recoveries() -> None:
    trials = [
        {"class": "drill", "success": True, "failure": "", "tct_s": 10.0, "faults": {"slip": 1}},
        {"class": "drill", "success": False, "failure": "dynamic slippage", "tct_s": None,
         "faults": {"slip": 2}},
        {"class": "hammer", "success": True, "failure": "", "tct_s": 14.0, "faults": {}},
    ]  # fmt: skip
    res = aggregate("tools", [{"seed": 1, "trials": trials, "injected": {"slip": 2},
                               "ledger": {"lost": 0, "duplicated": 0}, "wall_s": 5.0}])  # fmt: skip
    assert res["success_rate"] == pytest.approx(2 / 3)
    assert res["per_class"]["drill"]["success_rate"] == 0.5
    assert res["tct_median_s"] == 12.0
    assert res["failures"]["dynamic slippage"] == 1
    assert res["trials_with_recovery"] == 2
    assert res["recoveries_saved"] == 1
    assert res["injected_total"] == 2


def test_unknown_fault_kind_is_refused_with_exit_2(tmp_path: Path) -> None:
    r = subprocess.run(
        [CELLCTL, "bench", "cell", "--cell", "tools",
         "--fault-kinds", "rsi_burst", "--out", str(tmp_path)],
        check=False, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert "rsi_burst" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_config_that_cannot_load_is_one_clear_error_before_any_scene(tmp_path: Path) -> None:
    """A cell config copied away from the files it includes, or one of the other cell:
    exit 2 with the reason (the include looked for), no traceback, no scene run."""
    moved = tmp_path / "tools.toml"
    moved.write_text((ROOT / "config" / "tool_sorting.toml").read_text())
    for config, cell, needle in (
        (moved, "tools", "robots/aubo_i5.toml' not found"),
        (ROOT / "config" / "tool_sorting.toml", "logs", "configures the tools cell"),
    ):
        out = tmp_path / f"bench-{cell}"
        r = subprocess.run(
            [CELLCTL, "bench", "cell", "--cell", cell, "--config", str(config),
             "--out", str(out)],
            check=False, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert r.returncode == 2, r.stderr
        assert needle in r.stderr
        assert "Traceback" not in r.stderr + r.stdout
        assert not out.exists()


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_bench_cell_with_controller_kills_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    """Two tools, the shipped detector, and the controller SIGKILLed at 12 a minute (from
    the end of SelfCheck; P(no kill in the first 40 s) = e^-8) twice at most, restarted
    each time on the same run directory: every tool is accounted for, no job is lost or
    duplicated, and each kill was followed by a restart."""
    out = tmp_path / "bench"
    r = subprocess.run(
        [CELLCTL, "bench", "cell", "--cell", "tools",
         "--scenario", "A", "--trials", "2", "--per-scene", "2", "--seed", "31",
         "--faults", "12", "--fault-kinds", "controller_kill", "--max-kills", "2",
         "--hold-s", "1",
         "--out", str(out), "--json"],
        check=False, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=880,
    )  # fmt: skip
    assert r.returncode in (0, 1), r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    keys = ("trials", "success_rate", "injected_faults", "restarts", "lost_jobs",
            "duplicated_jobs")  # fmt: skip
    print(json.dumps({k: res[k] for k in keys}))
    assert res["scene_errors"] == []
    assert res["trials"] >= 2
    kills = res["injected_faults"].get("controller_kill", 0)
    assert kills >= 1, "no kill happened: the restart path went untested"
    assert res["restarts"] == kills
    assert res["lost_jobs"] == 0
    assert res["duplicated_jobs"] == 0
    scene = next(out.glob("scene-*"))
    assert (scene / "sim_world.json").exists()
    assert (out / "bench.json").exists()


def test_hold_peaks_are_the_worlds_measured_holds_and_sum_up() -> None:
    """Each hold the world ended gives its TCP peak acceleration and grip load; events
    that end no hold, and the host's older 7-field events, give none; the bench sums
    them: how many, how many dropped, median and max."""
    from bench.score import aggregate, hold_peaks

    events = [
        ["held", "aubo", 1, 1.0, 5.0, 20.0, 0.1, 0.0, 0.0],
        ["released", "aubo", 1, 3.0, 0.0, 0.0, 0.0, 4.2, 0.41],
        ["held", "aubo", 5, 4.0, 5.0, 9.0, 0.1, 0.0, 0.0],
        ["dropped", "aubo", 5, 5.0, 11.0, 9.0, 6.0, 6.0, 1.22],
        ["released", "aubo", 6, 6.0, 0.0, 0.0, 0.0],
    ]
    holds = hold_peaks(events)
    assert [(h["kind"], h["instance"]) for h in holds] == [("released", 1), ("dropped", 5)]
    assert holds[1]["peak_load"] == 1.22
    scene = {"trials": [], "holds": holds}
    out = aggregate("tools", [scene])
    assert out["holds"] == 2
    assert out["holds_dropped"] == 1
    assert out["hold_tcp_accel_max_m_s2"] == 6.0
    assert out["hold_load_max"] == 1.22
    assert out["hold_load_median"] == pytest.approx((0.41 + 1.22) / 2)


def test_scenes_side_by_side_share_the_cores_among_their_detectors(tmp_path: Path) -> None:
    """``--workers`` cells at once: each scene's detector gets its share of this
    machine's cores (one at least), and the scene's config carries it to the cell."""
    import argparse
    import os

    from bench.cell import detector_threads, scene_config, scene_spec

    cores = os.cpu_count() or 1
    assert detector_threads(1) == cores
    assert detector_threads(cores) == 1
    assert detector_threads(4 * cores) == 1
    args = argparse.Namespace(cell="tools", per_scene=0, scenario="A", config=None, seed=5,
                              hold_s=5.0, source="model", faults=0.0, fault_kinds="",
                              max_kills=0, workers=cores)  # fmt: skip
    spec = scene_spec(args, tmp_path, 0)
    assert spec.detector_threads == 1
    assert scene_config(spec).perception.threads == 1


@pytest.mark.parametrize(("into_bin", "lost"), [(None, 1), ("drill", 1), ("wrench", 0)])
def test_a_tool_carried_in_unseen_is_booked_by_the_weight_of_its_release(
    into_bin: str | None, lost: int
) -> None:
    """Wrench 2, never seen, rode into the wrench bin with wrench 1's pick (B52 scene
    20101). Booked only as an object no look named going into that bin (its release
    weighed more), it is not lost, though no success; a record for another bin, or none,
    leaves it lost."""
    initial = {"labels": {"1": "wrench", "2": "wrench"},
               "poses": {"1": _T(0.5, 0.0), "2": _T(0.55, 0.2)}}  # fmt: skip
    final = {"poses": {"1": _T(-0.3, -0.5, 0.05), "2": _T(-0.31, -0.48, 0.06)},
             "hold_events": [["held", "aubo", 1], ["released", "aubo", 1]]}  # fmt: skip
    jobs: list[dict[str, Any]] = [_job(1, "wrench", "done", (0.5, 0.0))]
    if into_bin is not None:
        jobs.append({"id": 2, "label": "wrench", "status": "failed", "cycle_time_s": None,
                     "last_fault": f"{UNNAMED_LOAD} {into_bin} bin with the pick of job 1",
                     "hint": {"into_bin": into_bin, "mass_kg": 0.5}})  # fmt: skip
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    by = {r["instance"]: r for r in rows}
    assert by[1]["success"]
    assert (by[2]["success"], by[2]["jobs"], by[2]["failure"]) == (
        False, 0, "perception interference",
    )  # fmt: skip
    ledger = job_ledger(rows, jobs, final["hold_events"])
    assert (ledger["lost"], ledger["weighed"]) == (lost, 1 - lost)


def test_a_tool_that_bounced_out_of_its_bin_keeps_its_own_done_job() -> None:
    """A wrench let go over its bin bounced out over the rim and fell out of the cell
    (B57 scene 21308): its done job stays its own (a failure, not in its bin), not a
    second done job on the drill whose place its job's first look shared."""
    initial = {"labels": {"1": "drill", "2": "wrench"},
               "poses": {"1": _T(0.45, 0.0), "2": _T(0.45, 0.05)}}  # fmt: skip
    final = {"poses": {"1": _T(-0.3, 0.5, 0.05), "2": _T(-0.16, -0.74, -0.74)},
             "hold_events": [["held", "aubo", 2], ["released", "aubo", 2],
                             ["held", "aubo", 1], ["released", "aubo", 1]]}  # fmt: skip
    jobs = [_job(1, "wrench", "done", (0.452, 0.0)), _job(2, "drill", "done", (0.45, 0.0))]
    for j, ts in zip(jobs, (1.0, 2.0), strict=True):
        j["finished_ts"] = ts
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    by = {r["instance"]: r for r in rows}
    assert (by[1]["success"], by[1]["job_ids"]) == (True, [2])
    assert (by[2]["success"], by[2]["job_ids"], by[2]["landed_in"]) == (False, [1], None)
    ledger = job_ledger(rows, jobs, final["hold_events"])
    assert (ledger["done_on_other"], ledger["duplicated"], ledger["lost"]) == (0, 0, 0)


def test_a_tool_dropped_out_of_the_cell_in_the_carry_is_no_delivery() -> None:
    """Drill 1 lost in the carry fell out of the cell (as in B59 scene 21902): it was no
    delivery. Drills 2 and 3, released into their bin, are the two done jobs in order,
    though both jobs were last seen where drill 3 lay (drill 2 had been pushed there)."""
    initial = {"labels": {"1": "drill", "2": "drill", "3": "drill"},
               "poses": {"1": _T(0.3, -0.3), "2": _T(0.7, 0.3), "3": _T(0.45, 0.05)}}  # fmt: skip
    final = {"poses": {"1": _T(0.2, 0.9, -0.75), "2": _T(-0.3, 0.5, 0.05),
                       "3": _T(-0.32, 0.52, 0.05)},
             "hold_events": [["held", "aubo", 1], ["dropped", "aubo", 1],
                             ["held", "aubo", 2], ["released", "aubo", 2],
                             ["held", "aubo", 3], ["released", "aubo", 3]]}  # fmt: skip
    jobs = [_job(1, "drill", "done", (0.45, 0.05)), _job(2, "drill", "done", (0.46, 0.05))]
    for j, ts in zip(jobs, (1.0, 2.0), strict=True):
        j["finished_ts"] = ts
    rows = score_tool_scene(initial, final, BINS, jobs, {})
    by = {r["instance"]: r for r in rows}
    assert [by[i]["job_ids"] for i in (1, 2, 3)] == [[], [1], [2]]
    assert job_ledger(rows, jobs, final["hold_events"])["lost"] == 0
