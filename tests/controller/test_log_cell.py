"""The emulated log cell: the log planner's plans (feed, spacing, AXISCORR) and one log
taken through Mill and Transfer by ``run_cell`` over the real KUKA RSI and rail drivers."""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.config import load_config
from controller.jobs import JobStore
from controller.log_cell import LogPlanner, corners, feed_speed_scale, sim_instances
from controller.runner import RunOptions, run_cell
from controller.simcell import (
    _entries,
    _robots,
    build_emulated_services,
    log_planner_config,
    sim_layout,
)
from drivers.sim.scenes import default_config, generate_scene
from states.services import Target

ROOT = Path(__file__).resolve().parents[2]


def log_config(tmp_path: Path) -> Path:
    """A copy of ``config/log_milling.toml`` whose includes point into the repository."""
    text = (ROOT / "config" / "log_milling.toml").read_text()
    text = re.sub(r'"(robots|calibration)/', lambda m: f'"{ROOT}/config/{m.group(1)}/', text)
    path = tmp_path / "log_milling.toml"
    path.write_text(text)
    return path


def test_feed_speed_scale_makes_the_joint_path_take_the_feed_time() -> None:
    """At the returned scale the slowest joint's time equals the tip path's time at feed."""
    q = np.array([[0.0] * 6, [0.1, 0, 0, 0, 0, 0], [0.1, 0.05, 0, 0, 0, 0]])
    path = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]])
    vmax = np.ones(6)
    s = feed_speed_scale(q, path, 0.001, vmax)  # 20 s at feed; 0.15 s at full speed
    assert s == pytest.approx(0.15 / 20.0)
    assert feed_speed_scale(q, path, 10.0, vmax) == 1.0  # never above the limits


def test_corners_keep_the_turns_of_a_zig_zag() -> None:
    """A zig-zag of straight passes keeps its ends and the rows where it turns."""
    x = np.linspace(0.0, 0.1, 11)
    path = np.vstack([np.column_stack([x, np.zeros(11), np.zeros(11)]),
                      np.column_stack([x[::-1], np.full(11, 0.01), np.zeros(11)])])  # fmt: skip
    q = np.column_stack([path, np.zeros((22, 3))])
    rows = corners(path, q)
    assert [tuple(r[:2]) for r in rows] == [(0.0, 0.0), (0.1, 0.0), (0.1, 0.01), (0.0, 0.01)]


def _plans(tmp_path: Path, **kw: Any) -> tuple[Any, list[Any]]:
    cfg = load_config(log_config(tmp_path))
    pcfg = replace(log_planner_config(cfg, _entries(cfg)), **kw)
    inst = sim_instances(cfg)
    planner = LogPlanner(pcfg, {c.log_id: c for c in inst.values()})
    n = int(cfg.sim.n_objects)
    spec = generate_scene("logs", cfg.sim.scenario, cfg.sim.seed,
                          replace(default_config("logs"), logs=(n, n)))  # fmt: skip
    plans = []
    for obj in spec.objects:
        if obj.instance_id in inst:
            t = Target(str(obj.instance_id), inst[obj.instance_id].log_id, 1.0,
                       obj.T_base_obj, (1.0, 0.1, 0.1))  # fmt: skip
            plans.append(planner.plan(t, {pcfg.handling_role: pcfg.handling_home_rad}))
    return cfg, plans


def test_log_plans_stay_in_axiscorr_and_carry_the_jaw_spacing(tmp_path: Path) -> None:
    """Every waypoint of a planned log lies inside its robot's AXISCORR box around home,
    the grasp asks for the candidate's jaw distance, and each joint has a cut."""
    cfg, plans = _plans(tmp_path)
    ok = [p for p in plans if p.ok]
    assert ok, [p.reason for p in plans]
    robots = _robots(cfg)
    box = {}
    for e in _entries(cfg):
        if e.kind == "kuka_rsi":
            r = robots[e.name]
            home = np.radians(r["home_deg"])
            box[e.role] = (home + np.radians(r["axiscorr_min_deg"]),
                           home + np.radians(r["axiscorr_max_deg"]))  # fmt: skip
    for p in ok:
        segs = [*p.approach, *p.lift, *p.carry]
        for m in p.mill:
            segs += [*m.present, *m.cut, *m.retract]
            assert m.cut
            assert m.spindle_output == "spindle_on"
        for s in segs:
            lo, hi = box[s.role]
            q = np.asarray(s.path.waypoints_rad)
            assert np.all(q >= lo - 1e-9), s.path.label
            assert np.all(q <= hi + 1e-9), s.path.label
        assert p.grasp is not None
        assert p.grasp.spacing_m is not None
        assert p.grasp.spacing_m == pytest.approx(p.meta["L_m"], abs=1e-3)
        assert 0.2 <= p.grasp.spacing_m <= 1.0


def test_sim_feed_scale_speeds_the_cut_only(tmp_path: Path) -> None:
    """A feed scale runs the cut segment faster; the plan keeps the real feed."""
    _, slow = _plans(tmp_path, feed_scale=1.0)
    _, fast = _plans(tmp_path, feed_scale=10.0)
    a = next(p for p in slow if p.ok)
    b = next(p for p in fast if p.ok and p.meta["L_m"] == a.meta["L_m"])
    cut_a, cut_b = a.mill[0].cut[-1].path, b.mill[0].cut[-1].path
    assert cut_b.max_speed_scale == pytest.approx(min(10.0 * cut_a.max_speed_scale, 1.0))
    assert a.mill[0].feed_m_s == b.mill[0].feed_m_s
    assert 400.0 / 60000 <= a.mill[0].feed_m_s <= 500.0 / 60000
    assert a.approach[0].path.max_speed_scale == b.approach[0].path.max_speed_scale


def _on_outfeed(pose: list[list[float]], cfg: Any) -> bool:
    box = sim_layout(cfg).outfeed
    p = np.asarray(pose)[:3, 3] - np.asarray(box.pose.xyz_m)
    half = np.asarray(box.size_m) / 2.0
    return bool(np.all(np.abs(p[:2]) <= half[:2]) and half[2] - 0.01 < p[2] < half[2] + 0.3)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_run_sim_mills_one_log_and_lays_it_on_the_outfeed(tmp_path: Path) -> None:
    """``run_cell`` on the emulated log cell (both KUKAs over RSI, rail gripper on its pty,
    registered ground-truth masks) mills every design joint of a log and leaves it on the
    outfeed; the summary says the sim's cutting feed is scaled.

    Two jobs are allowed because a rail jaw can still land on a log's flank and the job is
    then skipped after its retries (an open problem of the sim grasp, see the issue note):
    at least one log must go all the way through, and every job must be accounted for.
    """
    cfg = load_config(log_config(tmp_path))
    final: dict[str, Any] = {}
    t0 = time.monotonic()
    summary = run_cell(
        cfg,
        RunOptions(tmp_path / "run", sim=True, max_jobs=2, log_dir=tmp_path / "logs"),
        wiring_factory=partial(build_emulated_services, final_state=final),
    )
    print(f"log run: {summary.done} done in {time.monotonic() - t0:.1f} s\n{summary.text()}")
    assert summary.done >= 1, summary.text()
    assert summary.pending == 0
    assert "feed scaled x200" in summary.sources["milling"]
    store = JobStore(tmp_path / "run").open()
    try:
        job = store.by_status("done")[0]
    finally:
        store.close()
    events = [json.loads(line) for line in (tmp_path / "logs" / "cellctl.jsonl").open()]
    plan = next(e for e in events if e["event"] == "plan_made" and e.get("job") == job.id)
    milled = [e for e in events if e["event"] == "joint_milled" and e.get("job") == job.id]
    assert len(milled) >= plan["n_joints"] >= 1
    assert all(math.isfinite(e["error_mm"]) for e in milled)
    assert job.object_key is not None
    assert _on_outfeed(final["poses"][int(job.object_key)], cfg), final["poses"]
