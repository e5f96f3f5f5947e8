"""The emulated log cell: the log planner's plans (feed, spacing, AXISCORR, grasps from
straight above, presentations in turn), the log localiser, and two logs of a three-log
scene taken through Mill and Transfer by ``run_cell`` over the real KUKA RSI and rail
drivers."""

from __future__ import annotations

import itertools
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

from cells.log_localiser import CatalogueLog, LogLocaliser
from cells.log_planner import LogPlanner, corners, feed_speed_scale
from controller.config import load_config
from controller.jobs import JobStore
from controller.runner import RunOptions, run_cell
from controller.simwiring import (
    build_emulated_services,
    log_planner_config,
    sim_instances,
    sim_layout,
)
from controller.wiring import device_entries as _entries
from controller.wiring import robots_table as _robots
from drivers.base import CameraIntrinsics, RGBDFrame
from drivers.sim.scenes import default_config, generate_scene
from states.services import Seen, Target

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


def _settled_plans(tmp_path: Path) -> tuple[Any, list[Any]]:
    """Plans for the scene's logs as they come to rest on the infeed (rolled by up to a
    third of a turn), each with the other logs' surface points as obstacles."""
    from drivers.sim.logs import generate_log
    from drivers.sim.scenes import build_scene, rest_poses
    from drivers.sim.world import SimWorld, WorldConfig

    cfg = load_config(log_config(tmp_path))
    pcfg = log_planner_config(cfg, _entries(cfg))
    inst = sim_instances(cfg)
    n = int(cfg.sim.n_objects)
    spec = generate_scene("logs", cfg.sim.scenario, cfg.sim.seed,
                          replace(default_config("logs"), logs=(n, n)))  # fmt: skip
    with SimWorld(sim_layout(cfg), WorldConfig(real_time=False)) as world, world.lock:
        poses = rest_poses(world.client, build_scene(world.client, spec))
    surface = {
        o.instance_id: np.asarray(generate_log(o.seed).mesh.vertices)
        @ poses[o.instance_id][:3, :3].T
        + poses[o.instance_id][:3, 3]
        for o in spec.objects
        if o.instance_id in inst
    }
    planner = LogPlanner(pcfg, {c.log_id: c for c in inst.values()})
    plans = []
    for iid in surface:
        others = np.concatenate([v for j, v in surface.items() if j != iid])
        t = Target(str(iid), inst[iid].log_id, 1.0, poses[iid], (1.0, 0.1, 0.1),
                   Seen(obstacles_base_m=others))  # fmt: skip
        plans.append(planner.plan(t, {pcfg.handling_role: pcfg.handling_home_rad}))
    return cfg, plans


def test_log_plans_stay_in_axiscorr_and_carry_the_jaw_spacing(tmp_path: Path) -> None:
    """Every waypoint of a planned log lies inside its robot's AXISCORR box around home
    and inside its joint range, the grasp asks for the candidate's jaw distance, and each
    joint has a cut."""
    cfg, plans = _plans(tmp_path)
    ok = [p for p in plans if p.ok]
    assert ok, [p.reason for p in plans]
    robots = _robots(cfg)
    box = {}
    for e in _entries(cfg):
        if e.kind == "kuka_rsi":
            r = robots[e.name]
            home = np.radians(r["home_deg"])
            box[e.role] = (
                np.maximum(home + np.radians(r["axiscorr_min_deg"]),
                           np.radians(r["joint_min_deg"])),
                np.minimum(home + np.radians(r["axiscorr_max_deg"]),
                           np.radians(r["joint_max_deg"])),
            )  # fmt: skip
    for p in ok:
        segs = [*p.approach, *p.descend, *p.lift, *p.carry]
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


def test_a_held_log_is_planned_on_from_its_kept_grasp_less_the_joints_booked(
    tmp_path: Path,
) -> None:
    """The plan keeps its grasp (``hold``); from it, with the first joint booked and KUKA
    #1 where it presented that joint, ``resume_transfer`` plans the other joints (the same
    cuts as the full plan) and the carry; ``plan`` leaves booked joints out too; without
    a kept grasp there is no resume plan."""
    from cells.log_planner import LogPlanner
    from states.services import WorkDone

    cfg, plans = _plans(tmp_path)
    full = next(p for p in plans if p.ok and len(p.mill) >= 2)
    assert full.hold["spacing_m"] == pytest.approx(full.grasp.spacing_m)
    pcfg = log_planner_config(cfg, _entries(cfg))
    inst = sim_instances(cfg)
    planner = LogPlanner(pcfg, {c.log_id: c for c in inst.values()})
    log_id = full.carry[0].path.label.split(":", 1)[1]
    label = next(c.log_id for i, c in inst.items() if str(i) == log_id)
    first = full.mill[0]
    q_at_first = {pcfg.handling_role: first.present[-1].path.waypoints_rad[-1]}
    done = WorkDone((first.joint_id,), dict(full.hold))
    rest = planner.resume_transfer(label, q_at_first, done)
    assert rest.ok, rest.reason
    assert [m.joint_id for m in rest.mill] == [m.joint_id for m in full.mill[1:]]
    for a, b in zip(rest.mill, full.mill[1:], strict=True):
        np.testing.assert_allclose(a.cut[-1].path.waypoints_rad, b.cut[-1].path.waypoints_rad,
                                   atol=1e-6)  # fmt: skip
    assert rest.carry
    assert not rest.approach
    assert rest.grasp is not None
    assert rest.grasp.spacing_m == pytest.approx(full.grasp.spacing_m)
    everything = WorkDone(tuple(m.joint_id for m in full.mill), dict(full.hold))
    assert planner.resume_transfer(label, q_at_first, everything).mill == ()
    assert not planner.resume_transfer(label, q_at_first, WorkDone((first.joint_id,))).ok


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


def test_moving_from_one_pocket_to_the_next_does_not_swing_the_arm(tmp_path: Path) -> None:
    """Between two presentations KUKA #1 turns its wrist, not its arm: A1-A3 change by
    less than 90° (each solved from home, a log of this scene at rest swung A1 by 154°
    and A3 by 238° with the log in the jaws)."""
    _, plans = _settled_plans(tmp_path)
    ok = [p for p in plans if p.ok]
    assert len(ok) == len(plans), [p.reason for p in plans]
    for p in ok:
        q = [np.asarray(m.present[-1].path.waypoints_rad[-1]) for m in p.mill]
        for a, b in itertools.pairwise(q):
            assert np.degrees(np.abs(b - a)[:3]).max() < 90.0, np.degrees(b - a)


def test_the_opened_jaws_of_every_plan_stay_clear_of_the_infeed(tmp_path: Path) -> None:
    """At each planned grasp (FK of the planned joints) the opened gripper's lowest point
    is at least the planner's clearance above the infeed top, so the rail hangs nearly
    straight over the log (tilted by 30-40° as before, a pad reached 3-5 cm into the
    infeed and the jaw jammed)."""
    from planning.kinematics import KR270
    from planning.log_grasp import DualGripperGeometry
    from planning.log_select import gripper_boxes

    cfg, plans = _settled_plans(tmp_path)
    pcfg = log_planner_config(cfg, _entries(cfg))
    g = DualGripperGeometry()
    for p in plans:
        assert p.ok, p.reason
        assert p.grasp is not None
        T_flange = KR270.fk(np.asarray(p.descend[-1].path.waypoints_rad[-1]))
        T_grasp = T_flange @ np.linalg.inv(g.T_grasp_flange(0.0))
        centres, halves = gripper_boxes(g, p.grasp.spacing_m or 0.0, p.grasp.open_width_m)
        R, t = T_grasp[:3, :3], T_grasp[:3, 3]
        lowest = float((centres @ R[2] + t[2] - np.abs(R[2]) @ halves.T).min())
        assert pcfg.floor_z_m is not None
        assert lowest >= pcfg.floor_z_m + pcfg.jaw_clearance_m - 1e-6, p.meta
        assert T_grasp[2, 2] > np.cos(np.radians(15.0)), p.meta


def _frame(inst: np.ndarray) -> RGBDFrame:
    h, w = inst.shape
    K = CameraIntrinsics(w, h, 100.0, 100.0, w / 2, h / 2)
    depth = np.full((h, w), 2.0, dtype=np.float32)
    return RGBDFrame(np.zeros((h, w, 3), np.uint8), depth, K, 0.0, 0, inst.astype(np.int32))


def test_localiser_keeps_an_ambiguous_fit_an_earlier_view_decided(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A fit flagged only as ambiguous is kept when an earlier unambiguous view gave the
    same pose, and left out when it does not agree; each target carries the other
    objects' measured points."""
    import trimesh

    from perception import localize
    from perception.localize import LogLocalization

    inst = np.zeros((40, 60), dtype=np.int32)
    inst[5:15, 5:25] = 1
    inst[25:35, 35:55] = 2
    mesh = trimesh.creation.cylinder(radius=0.05, height=1.0)
    cat = {i: CatalogueLog(f"log{i}", mesh, None, ()) for i in (1, 2)}
    T0 = np.eye(4)
    answers = {
        1: [(T0, True, ""), (T0 + _shift(0.002), False, "ambiguous_symmetry"),
            (T0 + _shift(0.05), False, "ambiguous_symmetry")],
        2: [(T0 + _shift(1.0), True, "")] * 3,
    }  # fmt: skip

    def fake(
        mask: Any, depth: Any, intr: Any, T: Any, model: Any, log_id: str, cfg: Any = None
    ) -> Any:
        pose, ok, reason = answers[int(log_id[-1])].pop(0)
        return LogLocalization(log_id, pose, 0.99, 0.005, ok, reason, 0.0, int(mask.sum()))

    monkeypatch.setattr(localize, "localize_log", fake)
    loc = LogLocaliser(cat, model_points=500)
    frame = _frame(inst)
    first, _ = loc(frame, np.eye(4))
    assert [t.key for t in first] == ["1", "2"]
    obst = first[0].seen.obstacles_base_m
    assert obst is not None
    u = obst[:, 0] / obst[:, 2] * 100.0 + 30.0  # back to pixel columns of instance 2
    assert len(obst) > 0
    assert np.all((u >= 34) & (u <= 56))
    second, _ = loc(frame, np.eye(4))
    assert [t.key for t in second] == ["1", "2"]
    assert second[0].seen.pose_from_earlier_view
    third, detail = loc(frame, np.eye(4))
    assert [t.key for t in third] == ["2"]
    assert "log1: ambiguous_symmetry" in detail


def _shift(dx_m: float) -> np.ndarray:
    T = np.zeros((4, 4))
    T[0, 3] = dx_m
    return T


def _on_outfeed(pose: list[list[float]], cfg: Any) -> bool:
    box = sim_layout(cfg).outfeed
    p = np.asarray(pose)[:3, 3] - np.asarray(box.pose.xyz_m)
    half = np.asarray(box.size_m) / 2.0
    return bool(np.all(np.abs(p[:2]) <= half[:2]) and half[2] - 0.01 < p[2] < half[2] + 0.3)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_run_sim_mills_two_logs_and_lays_them_on_the_outfeed(tmp_path: Path) -> None:
    """``run_cell`` on the emulated log cell (both KUKAs over RSI, rail gripper on its pty,
    registered ground-truth masks) takes two of the scene's three logs through (two,
    not three, to keep the suite's time: the third is the same work again): every job
    done, each log milled in every design joint and left on the outfeed; the summary
    says the sim's cutting feed is scaled."""
    cfg = load_config(log_config(tmp_path))
    final: dict[str, Any] = {}
    t0 = time.monotonic()
    summary = run_cell(
        cfg,
        RunOptions(tmp_path / "run", sim=True, max_jobs=2, log_dir=tmp_path / "logs"),
        wiring_factory=partial(build_emulated_services, final_state=final),
    )
    print(f"log run: {summary.done} done in {time.monotonic() - t0:.1f} s\n{summary.text()}")
    assert summary.done == 2, summary.text()
    assert summary.skipped == summary.failed == summary.pending == 0
    assert "feed scaled x200" in summary.sources["milling"]
    store = JobStore(tmp_path / "run").open()
    try:
        jobs = store.by_status("done")
    finally:
        store.close()
    events = [json.loads(line) for line in (tmp_path / "logs" / "cellctl.jsonl").open()]
    assert not [e for e in events if e["event"] == "fault_raised"
                and e.get("from_state", "").startswith("Grasp")]  # fmt: skip
    assert len({j.object_key for j in jobs}) == 2
    for job in jobs:
        plan = [e for e in events if e["event"] == "plan_made" and e.get("job") == job.id][-1]
        milled = [e for e in events if e["event"] == "joint_milled" and e.get("job") == job.id]
        assert len(milled) >= plan["n_joints"] >= 1
        assert all(math.isfinite(e["error_mm"]) for e in milled)
        assert job.object_key is not None
        assert _on_outfeed(final["poses"][int(job.object_key)], cfg), final["poses"]
