"""The tool cell's planner behind ``states.services.Planner``.

``ToolPlanner``: ``planning.tool_grasp`` from a ``Target`` to a ``CellPlan``: the approach
to the pregrasp, the descent ``Grasp_Open`` runs once the jaws are open, the lift, and the
carry and release over the class's bin, with the grasp force from the Fin Ray force plan;
``retreat`` goes straight up, ``home`` to the configured home joints;
``resume_transfer`` carries a tool held at start-up on to its bin.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import PlanningError
from common.frames import rot_z
from drivers.base import JointPath
from perception.heap import HeapConfig
from planning.finray import GripForceReason
from planning.payload import GravityModel
from planning.tool_clearance import (
    FinRayJaws,
    JawCheck,
    jaw_clearance,
    owner_indices,
    sweep_clearance,
)
from planning.tool_grasp import (
    GraspStation,
    ToolGraspReason,
    ToolTarget,
    station_candidates,
    station_points,
    top_down_tcp,
)
from planning.trajectory import AUBO_I5_MOTION_LIMITS, MotionLimits
from states.faults import FaultCause
from states.services import (
    NOTHING_DONE,
    UNKNOWN_LABEL,
    CellPlan,
    EmptyArmFit,
    GraspSpec,
    LoadChange,
    Outline,
    Segment,
    Target,
    WorkDone,
)

log = structlog.get_logger()

# What the empty picker holds, learnt by ``SelfCheck``: kept in the run directory.
EMPTY_ARM_FILE = "empty_arm.json"

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LoadedTiming:
    """How fast a loaded move goes: ``JointPath``'s speed and acceleration scales, and the
    TCP's peak acceleration (m/s²) the move then has as planned (NaN: not timed)."""

    speed_scale: float
    accel_scale: float
    peak_tcp_accel_m_s2: float


@dataclass(frozen=True)
class _StationsChecked:
    """A target's stations checked against its neighbours (``ToolPlanner._clear_station``)."""

    clear: tuple[GraspStation, float] | None  # the first clear station and opening
    fewest: tuple[GraspStation, float]  # the one whose jaws meet the fewest points
    fewest_points: int  # how many (0 when one is clear)
    why: str  # what blocked the preferred station ("" when one is clear)


@dataclass(frozen=True)
class ToolPlannerConfig:
    """What the tool planner adds to ``planning.tool_grasp``."""

    picker_role: str = "picker"
    gripper_role: str = "finray"
    # The park pose out of the fixed camera's view (``drivers.sim.layout.PARK_Q_RAD``): the
    # arm goes here to rehome, and a Perceive from here sees the whole bed.
    home_rad: tuple[float, ...] = (-1.57, 0.3, 1.9, 0.0, 1.57, 0.0)
    # The arm over the bed's middle, facing it: the IK branch of every pick is the one
    # nearest this, not the one nearest wherever the arm is. From the park pose the
    # nearest branch reached over the shoulder (A1 -160°) and its upper arm hit the tools.
    work_reference_rad: tuple[float, ...] = (0.0, -0.26, 1.74, 0.43, 1.57, 0.0)
    tcp_depth_m: float = 0.14  # flange to the point between the fingertip pads
    pad_below_tcp_m: float = 0.03  # the pads reach this far past the TCP
    bed_clearance_m: float = 0.004  # fingertips stay this high over the bed
    bed_z_m: float = 0.0
    release_width_m: float = 0.12  # the widest opening (and a resumed tool's release)
    # Over the bin the jaws open this far past what they hold (twice the let-go's 8 mm):
    # wider, the next grasp's opening had to come back the way (A24: 10 of 68 approaches
    # waited on the descent's line for jaws opened to 0.12 m after a drill and closing
    # again to the next tool's 60-80 mm).
    release_clearance_m: float = 0.016
    grip_speed_m_s: float = 0.05
    width_tolerance_m: float = 0.015  # depth misses the rounded flanks of a tool
    width_range_m: tuple[float, float] = (0.012, 0.095)  # leaves 12 mm a side when open
    relief_width_max_m: float = 0.11  # a relief outline's station, when none is in range
    retreat_m: float = 0.10
    carry_height_m: float = 0.25  # over the bin's top edge
    # The jaws open where the carry ends: a 2 cm straight descent after it (0.23 m) cost
    # 0.8-1.7 s, a second stop, for a 2 cm shorter fall; lower, the upper arm meets the
    # bin walls.
    release_height_m: float = 0.25
    # The move to the pregrasp runs on into the descent once the jaws are open
    # (``planning.tool_grasp.ToolGraspConfig.pass_pregrasp``; the Approach gates it).
    pass_pregrasp: bool = True
    # The move to the pregrasp comes down over the bed as it swings in (no via point:
    # ``low_transit_heights_m``; a via 0.16 m high was never clear where this was not,
    # in 34 blocked approaches of B43 and B44gt) where the gripper's envelope, its jaws
    # at any opening up to release_width_m, keeps approach_margin_m from every
    # measured point of the heap (the target's top included) and, beyond
    # known_radius_m of the target (the heap's points are kept that near it), stays
    # above approach_floor_m (over the bins' 0.12 m walls and the tallest tool on
    # another); else it goes through the transit pose 0.25 m over the pregrasp, 0.44 s
    # slower from the side bins (at the arm's limits, on 40 random targets).
    low_approach: bool = True
    low_transit_heights_m: tuple[float, ...] = (0.0,)
    approach_margin_m: float = 0.01
    approach_floor_m: float = 0.14
    known_radius_m: float = field(default_factory=lambda: HeapConfig().neighbourhood_m)
    a_max_m_s2: float = 2.0  # the least TCP acceleration a grip is planned to hold
    # Grip for the first of these accelerations the fingers can press hard enough for,
    # else for a_max_m_s2; the loaded moves are then timed to what the grip holds.
    a_margins_m_s2: tuple[float, ...] = (12.0, 8.0, 6.0, 4.0)
    # The arm's rated limits (``[robots.aubo]``, which the driver streams inside): the
    # planner times each loaded move (lift, carry, release) as the driver will and slows
    # it, uniformly in time, until the TCP's peak acceleration (centripetal part
    # included) is below what the grip holds, 4 μ F_n / m - g (paper 001 Eq. 9) over
    # hold_margin; never slower than sqrt(min_accel_scale) of the speed.
    max_velocity_rad_s: tuple[float, ...] = AUBO_I5_MOTION_LIMITS.max_velocity_rad_s
    max_acceleration_rad_s2: tuple[float, ...] = AUBO_I5_MOTION_LIMITS.max_acceleration_rad_s2
    max_jerk_rad_s3: tuple[float, ...] = AUBO_I5_MOTION_LIMITS.max_jerk_rad_s3
    # The simulated arm, measured in the world (``bench cell``'s hold peaks): its TCP
    # peaks at the planned acceleration for light tools and above it with the heaviest (a
    # 1.8 kg drill: the joints lag under the load, then catch up): 1.33 x on dev scene 1,
    # where at 1.3 the drill dropped at 1.0009 of its grip; in heaps 1.63 x (B25 scene
    # 11608) and 1.73 x (B28gt scene 12502), both drills dropped at the end of the carry
    # (1.0005 and 1.024 of the grip) with the margin at 1.6.
    hold_margin: float = 2.0
    # And the grip's force at the planned peak stays this far under what it holds,
    # gravity counted: (4 μ F_n / m) / hold_force_margin - g. Over acceleration alone,
    # the margin of a heavy tool is thin where gravity takes most of its grip: the drill
    # at 15 N carried at 0.81 of its grip at the planned peak, and the arm's lag under
    # it then peaked at 2.2-2.8 x plan (6-7.8 m/s²) and dropped it mid-carry (B64 23705,
    # 23708, B66gt 24104, with no late servo refill). Only the drill is slowed by it.
    hold_force_margin: float = 1.35
    min_accel_scale: float = 0.1
    bins_base_m: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)
    # A tool let go with the TCP over its bin's opening falls into it: each bin's opening
    # as (half its radial length, half its width, its yaw), and the TCP this far inside
    # the walls at least (a tool hangs off centre from the grasp). Without an opening, a
    # TCP this close (xy) to the bin's centre: the narrowest bin (pliers, 0.16 m inside)
    # leaves 3 cm for the grasp offset.
    bin_openings_m: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)
    drop_margin_m: float = 0.03
    drop_radius_m: float = 0.05
    # In a heap: the open jaws' way down, their closing sweep and the gripper body keep
    # this far from every other object's measured points (``planning.tool_clearance``);
    # fewer than ``heap_min_points`` points inside a volume are depth noise.
    heap_margin_m: float = 0.005
    heap_min_points: int = 3
    # The jaws open as wide as the neighbours allow, from the measured width plus
    # open_margin_m (release_width_m at most) where nothing is near, narrower in
    # open_step_m steps, down to the measured width plus open_clearance_min_m. The margin
    # takes the localisation error (0.8 mm mean, `bench localize`) and the width the
    # masks miss, 15 mm a side; wider only costs closing time (the Fin Ray closes at
    # 50 mm/s: a 0.12 m opening on a 25 mm tool took 1.9 s; at a 50 mm margin, A21's
    # closes took 1.25 s of paper 001's task time).
    open_margin_m: float = 0.03
    open_clearance_min_m: float = 0.02
    open_step_m: float = 0.01
    # A tool lying on another is gripped above it: the pads' lower edge stays heap_margin_m
    # over the top of what it lies on (``top_of_what_it_lies_on``), and still bites at
    # least this far into the tool's own side.
    min_bite_m: float = 0.006
    # At every station the pads reach at least this far below the tool's own top there
    # (its measured points within station_window_m along its axis): a tool's centre height
    # is no grip at a station 5-14 cm from its middle, where a drill's handle or a tool
    # lying on the heap stands lower (B21, the model's masks and the simulator's: 40 and
    # 28 closes on nothing in dense heaps).
    grip_depth_m: float = 0.015
    station_window_m: float = 0.012
    # A retried job grips at least this far (xy) from where its earlier attempts failed
    # first, where another station of the tool clears its neighbours.
    retry_gap_m: float = 0.03
    # No grasp nearer the arm's base (xy) than this: the robot's table ends and the bed
    # begins 0.2 m out (``drivers.sim.layout``), and the arm reaches in with its elbow
    # folded past 150°. In every bench up to B45, each of the 3 grasps under 0.2 m failed
    # (two closed on nothing; in B43 a lift stopped 0.45 rad short and the run ended in
    # ``Failed``); a tool lying there is given up, not tried three times.
    min_reach_m: float = 0.2
    # Where ``SelfCheck`` reads the empty arm at rest to learn what it holds itself
    # (``planning.payload.fit_gravity``), so a lifted tool can be weighed where the arm
    # was never read empty: the TCP over a grid of the bed (x, y, base frame) at each of
    # these heights over it, closing across and along the radius by turns. Over the
    # bed only: nothing there stands as high, and lifts stand there.
    tare_bed_xy_m: tuple[tuple[float, float], ...] = (
        (0.3, -0.35), (0.3, 0.35), (0.55, -0.3), (0.55, 0.3), (0.7, -0.25), (0.7, 0.25),
    )  # fmt: skip
    tare_heights_m: tuple[float, ...] = (0.2, 0.35)
    # The learnt empty arm is used where its fit leaves under this rms on its own reads
    # and a pose's torques lie inside what the learning poses told apart (to this share).
    tare_rms_max_nm: float = 0.3
    tare_unidentified_max: float = 1e-3
    # An empty arm a run learnt is kept for the next where it explains the arm's read at
    # home (the last tare pose) to this, on every joint; else it is learnt again.
    tare_check_nm: float = 0.3


def top_of_what_it_lies_on(target: Target, min_points: int = 3) -> float | None:
    """The top of the objects ``target`` lies on (``Seen.under``): the height with fewer
    than ``min_points`` of their measured points above it (the jaw check's noise rule);
    None when it lies on nothing or their points are not known."""
    seen = target.seen
    if not seen.under or seen.obstacles_base_m is None or seen.obstacle_ids is None:
        return None
    ids = [i for i, n in enumerate(seen.obstacle_names) if n in seen.under]
    sel = np.isin(seen.obstacle_ids, ids)
    if not sel.any():
        return None
    z = np.sort(np.asarray(seen.obstacles_base_m)[sel, 2])
    return float(z[-min(max(min_points, 1), z.size)])


def top_at_station(
    target: Target, T_base_obj: FloatArray, x_obj_m: float, half_window_m: float
) -> float | None:
    """The top of ``target``'s own measured points within ``half_window_m`` of ``x_obj_m``
    along its axis (the 90th percentile of their heights); None with fewer than 8."""
    pts = target.seen.points_base_m
    if pts is None or len(pts) == 0:
        return None
    near = station_points(pts, T_base_obj, x_obj_m, half_window_m)
    return None if near is None else float(np.percentile(near[:, 2], 90.0))


# Why a tool gets no grasp at all (not a neighbour's fault): no station fits the jaws.
NO_STATION = "no station along the tool fits the gripper"
# Why a tool gets no grasp where it lies: every station inside the reach floor.
TOO_NEAR = "every station of the tool lies on the robot's table, inside the arm's reach floor"


class ToolPlanner:
    """``states.services.Planner`` for the tool cell over ``planning.tool_grasp``."""

    source = "planning.tool_grasp"

    def __init__(self, config: ToolPlannerConfig, empty_arm_file: Path | None = None) -> None:
        from drivers.gripper.units import PAPER_001_FINRAY
        from planning.kinematics import AUBO_I5
        from planning.tool_grasp import ToolGraspConfig, ToolGraspPlanner

        self.config = config
        T_ft = np.eye(4)  # planning's TCP closes along x; the gripper's fingers along y
        T_ft[:3, :3] = rot_z(math.pi / 2)
        T_ft[2, 3] = config.tcp_depth_m
        T_ft.setflags(write=False)
        kw: dict[str, Any] = {
            "T_flange_tcp": T_ft,
            "carry_height_m": config.carry_height_m,
            "release_height_m": config.release_height_m,
            "a_max_m_s2": config.a_max_m_s2,
            "pass_pregrasp": config.pass_pregrasp,
            "low_transit_heights_m": config.low_transit_heights_m if config.low_approach else (),
            "motion_limits": MotionLimits(
                config.max_velocity_rad_s, config.max_acceleration_rad_s2, config.max_jerk_rad_s3
            ),
        }
        if config.bins_base_m:
            kw["bins_base_m"] = dict(config.bins_base_m)
        self._grasp_cfg = ToolGraspConfig(**kw)
        self._planner = ToolGraspPlanner(self._grasp_cfg, AUBO_I5)
        self._firm = []
        for a in sorted((a for a in config.a_margins_m_s2 if a > config.a_max_m_s2), reverse=True):
            kw["a_max_m_s2"] = a
            self._firm.append(ToolGraspPlanner(ToolGraspConfig(**kw), AUBO_I5))
        self._robot = AUBO_I5
        self._T_ft = T_ft
        self._jaws = FinRayJaws(pad_below_tcp_m=config.pad_below_tcp_m)
        self._finray = PAPER_001_FINRAY
        # What the empty picker holds at any pose, once ``learn_empty_arm`` has fitted it;
        # kept in ``empty_arm_file`` (the run directory's) for the next start.
        self._empty_arm: GravityModel | None = None
        self._empty_arm_file = empty_arm_file

    def plan(
        self,
        target: Target,
        q_by_role: Mapping[str, tuple[float, ...]],
        done: WorkDone = NOTHING_DONE,
    ) -> CellPlan:
        """Grasp at the class's centre of mass, width measured there, lift, carry, release
        (a tool's job has no parts to leave out: ``done`` is not read)."""
        cfg = self.config
        q_ref = np.asarray(cfg.work_reference_rad, dtype=np.float64)
        T0 = np.asarray(target.T_base_obj, dtype=np.float64)
        relief = target.seen.outline is Outline.RELIEF
        chosen = self._clear_station(target)
        if isinstance(chosen, str):
            no_fit = chosen in (NO_STATION, TOO_NEAR)
            floor = f" ({cfg.min_reach_m:.2f} m)" if chosen == TOO_NEAR else ""
            return CellPlan(
                False, FaultCause.IK_UNREACHABLE if no_fit else FaultCause.COLLISION_RISK,
                f"tool grasp: {chosen}{floor}",
                meta={"extent_m": [round(v, 4) for v in target.extent_m]},
            )  # fmt: skip
        station, open_width_m = chosen
        width, x_grasp = station.width_m, station.x_obj_m
        p_grasp = self._grasp_point(station, T0, target)
        # An unrecognised object is gripped and carried as the heaviest class (its force
        # and its carry's timing hold any tool); its weight at the lift names it and
        # sends it to its bin (``Grasp_Lift``). No detector scored it: the gate on the
        # score does not apply.
        unknown = target.label == UNKNOWN_LABEL
        as_label = self._heaviest_class() if unknown else target.label
        tt = ToolTarget(
            as_label,
            1.0 if unknown else target.score,
            T0[:3, 3].copy(),
            math.atan2(T0[1, 0], T0[0, 0]),
            (target.extent_m[0], width, target.extent_m[2]),
            T0,
            p_grasp,
        )
        q_now = q_by_role.get(cfg.picker_role)
        ways: list[str] = []
        clear = self._approach_check(target, ways) if cfg.low_approach else None
        for planner in (*self._firm, self._planner):
            ways.clear()
            gp = planner.plan(tt, q_ref, q_now, clear)
            if gp.ok or gp.reason not in (GripForceReason.FORCE_RANGE, GripForceReason.TORQUE):
                break
        # Where the pads go, against the tool's own top there (the pads reach
        # pad_below_tcp_m under the TCP): what to read when a close finds nothing.
        local_top = top_at_station(target, T0, x_grasp, cfg.station_window_m)
        meta: dict[str, Any] = {"width_m": round(width, 4), "force_n": round(gp.force_n, 2),
                                "x_grasp_m": round(x_grasp, 4),
                                "open_width_m": round(open_width_m, 3),
                                "tcp_z_m": round(float(p_grasp[2]), 4),
                                "grasp_xy_m": [round(float(v), 4) for v in p_grasp[:2]],
                                "tried_elsewhere": len(target.tried_grasps_base_m),
                                "approach_checks": list(ways),
                                "local_top_m": None if local_top is None
                                else round(float(local_top), 4)}  # fmt: skip
        if not gp.ok:
            cause = (
                FaultCause.COLLISION_RISK if gp.reason is ToolGraspReason.COLLISION
                else FaultCause.IK_UNREACHABLE
            )  # fmt: skip
            return CellPlan(False, cause, f"tool grasp: {gp.reason}", meta=meta)
        seg = {s.name: s for s in gp.waypoints}
        pre = seg["pregrasp"].q_rad
        meta["approach_over_m"] = (  # the via point's height, None: straight in
            round(float((self._robot.fk(pre[0]) @ self._T_ft)[2, 3]), 3) if len(pre) > 1 else None
        )
        a_grip = self.grip_accel_bound_m_s2(as_label, gp.force_n)
        if unknown:
            meta["planned_as"] = as_label
        # Where the tool's centre sits in the jaws (TCP frame): a carry redirected to
        # another bin (``recarry``) puts it over that bin's centre, as this plan's does.
        R_tcp, p_tcp = gp.T_base_tcp_grasp[:3, :3], gp.T_base_tcp_grasp[:3, 3]
        meta["centre_tcp_m"] = [round(float(v), 4) for v in R_tcp.T @ (T0[:3, 3] - p_tcp)]
        # And its two ends along its length: a tool lost over its bin is in only when they
        # come down inside the opening too (``drops_into``).
        half = 0.5 * float(target.extent_m[0]) * T0[:3, 0]
        meta["ends_tcp_m"] = [[round(float(v), 4) for v in R_tcp.T @ (T0[:3, 3] + k * half - p_tcp)]
                              for k in (-1.0, 1.0)]  # fmt: skip
        meta["grip_accel_bound_m_s2"] = round(a_grip, 2) if math.isfinite(a_grip) else None
        q_before = {"lift": seg["grasp"].q_rad[-1], "carry": seg["lift"].q_rad[-1],
                    "release": seg["carry"].q_rad[-1]}  # fmt: skip
        placed = tuple(n for n in ("carry", "release") if n in seg)

        def path(name: str) -> Segment:
            s = seg[name]
            if name not in q_before:
                return self._segment(s, target.key)
            timed = self.loaded_timing(
                q_before[name], s.q_rad, s.max_speed_scale, a_grip, s.kind == "joint"
            )
            meta[f"{name}_speed_scale"] = round(timed.speed_scale, 3)
            meta[f"{name}_tcp_accel_m_s2"] = round(timed.peak_tcp_accel_m_s2, 2)
            return self._segment(s, target.key, timed)

        # The Fin Ray closes 2δ past contact; its position shows all of it when the fingers
        # deform, none when they stay rigid: expect anything in between (and the error of
        # the measured width).
        squeeze = self._finray.closing_past_contact_m(gp.force_n)
        expected_m = max(width - squeeze / 2.0, 0.0)
        tolerance_m = cfg.width_tolerance_m + squeeze / 2.0
        if relief:
            # A depth-relief outline bounds the width from above only: depth noise and a
            # stone touching the tool join its outline (measured: 36 mm wrenches seen 60-98
            # mm wide). Any held width from the gripper's smallest up to it is the tool.
            hi_m = expected_m + tolerance_m
            lo_m = min(cfg.width_range_m[0], hi_m)
            expected_m, tolerance_m = (hi_m + lo_m) / 2.0, (hi_m - lo_m) / 2.0
            meta["width_check"] = "relief_upper_bound"
        grasp = GraspSpec(
            gripper_role=cfg.gripper_role,
            open_width_m=open_width_m,
            grasp_width_m=0.0,
            force_n=gp.force_n,
            speed_m_s=cfg.grip_speed_m_s,
            expected_width_m=expected_m,
            width_tolerance_m=tolerance_m,
            squeeze_m=squeeze,
            release_clearance_m=cfg.release_clearance_m,
        )
        approach, descend = path("pregrasp"), path("grasp")
        if self._grasp_cfg.pass_pregrasp:  # the planner checked both as one motion
            approach = replace(approach, path=replace(approach.path, then=descend.path))
        return CellPlan(
            ok=True,
            grasp_label="top_com",
            approach=(approach,),
            descend=(descend,),
            grasp=grasp,
            lift=(path("lift"),),
            carry=tuple(path(n) for n in placed),
            # Over the bin the jaws open just past what they hold (the Release's own
            # clearance): the tool falls, and the next grasp's opening, wider or
            # narrower, starts from there.
            release_width_m=0.0,
            meta=meta,
        )

    def _approach_check(self, target: Target, outcomes: list[str]) -> Callable[[FloatArray], bool]:
        """Whether the gripper on a way to ``target``'s pregrasp (the arm's joints along
        it) clears the heap: ``sweep_clearance`` against the other objects' measured
        points and the target's own top, its jaws at any opening up to
        ``release_width_m`` (they open on the way from wherever the last release left
        them, to the grasp's opening, never wider); each outcome's text is appended to
        ``outcomes``."""
        cfg = self.config
        seen = target.seen
        T0 = np.asarray(target.T_base_obj, dtype=np.float64)
        names = (*seen.obstacle_names, f"{target.label} {target.key}")
        obs = (np.zeros((0, 3)) if seen.obstacles_base_m is None
               else np.asarray(seen.obstacles_base_m, dtype=np.float64).reshape(-1, 3))  # fmt: skip
        own = self._own_top(target, T0)
        pts = np.concatenate([obs, own])
        pid = np.concatenate([owner_indices(seen.obstacle_ids, len(obs)),
                              np.full(len(own), len(names) - 1)])  # fmt: skip

        def clear(q_way: FloatArray) -> bool:
            T = self._robot.fk_batch(np.asarray(q_way, dtype=np.float64)) @ self._T_ft
            check = sweep_clearance(T, cfg.release_width_m, pts, pid, names, self._jaws,
                                    cfg.approach_margin_m,
                                    cfg.heap_min_points, T0[:2, 3], cfg.known_radius_m,
                                    cfg.bed_z_m + cfg.approach_floor_m)  # fmt: skip
            outcomes.append(check.text())
            return check.clear

        return clear

    @staticmethod
    def _own_top(target: Target, T0: FloatArray) -> FloatArray:
        """Points over ``target``'s measured footprint at its top (its silhouette's xy
        at the box's top height), or a 1 cm grid over its box's top where none."""
        top = T0[2, 3] + target.extent_m[2] / 2.0
        pts = target.seen.points_base_m
        if pts is not None and len(pts):
            out = np.array(pts, dtype=np.float64).reshape(-1, 3)
            out[:, 2] = top
            return out
        n_l = max(2, math.ceil(target.extent_m[0] / 0.01) + 1)
        n_w = max(2, math.ceil(target.extent_m[1] / 0.01) + 1)
        u, v = np.meshgrid(np.linspace(-0.5, 0.5, n_l) * target.extent_m[0],
                           np.linspace(-0.5, 0.5, n_w) * target.extent_m[1])  # fmt: skip
        local = np.stack([u.ravel(), v.ravel(), np.full(u.size, target.extent_m[2] / 2.0)], 1)
        out_grid: FloatArray = local @ T0[:3, :3].T + T0[:3, 3]
        return out_grid

    def grasp_blocked(self, target: Target) -> str:
        """Why no station of ``target`` lets the open jaws clear its neighbours' measured
        points ("" when one does, or when the tool fits no station at all: ``plan`` says
        that)."""
        chosen = self._clear_station(target)
        return "" if not isinstance(chosen, str) or chosen in (NO_STATION, TOO_NEAR) else chosen

    def _grasp_point(self, station: GraspStation, T0: FloatArray, target: Target) -> FloatArray:
        """Where the TCP closes at ``station``: at the tool's centre height, but low enough
        that the pads reach ``grip_depth_m`` below the tool's own top at that station,
        and no lower than the fingertips' clearance over the bed allows; over a tool it
        lies on, high enough that the pads pass above that one (a screwdriver under a
        pair of pliers was gripped with them), as long as they still bite into this
        tool's side there."""
        cfg = self.config
        p = np.array(station.p_base_m)
        local_top = top_at_station(target, T0, station.x_obj_m, cfg.station_window_m)
        p[2] = T0[2, 3]
        if local_top is not None:
            p[2] = min(p[2], local_top + cfg.pad_below_tcp_m - cfg.grip_depth_m)
        p[2] = max(p[2], cfg.bed_z_m + cfg.pad_below_tcp_m + cfg.bed_clearance_m)
        below = top_of_what_it_lies_on(target, cfg.heap_min_points)
        if below is not None:
            over = below + cfg.heap_margin_m + cfg.pad_below_tcp_m + 0.001
            top = T0[2, 3] + target.extent_m[2] / 2.0 if local_top is None else local_top
            bite = top - cfg.min_bite_m + cfg.pad_below_tcp_m
            p[2] = max(p[2], min(over, bite))
        return p

    def _open_widths(self, width_m: float) -> list[float]:
        """Openings to try at a station ``width_m`` across, widest first."""
        cfg = self.config
        least = min(width_m + cfg.open_clearance_min_m, cfg.release_width_m)
        widest = max(min(width_m + cfg.open_margin_m, cfg.release_width_m), least)
        out = [widest]
        w = widest - cfg.open_step_m
        while w > least + 1e-9:
            out.append(w)
            w -= cfg.open_step_m
        if least < out[-1] - 1e-9:
            out.append(least)
        return out

    def _untried_first(
        self, stations: list[GraspStation], tried: tuple[tuple[float, float], ...]
    ) -> list[GraspStation]:
        """``stations`` in their order, those within ``retry_gap_m`` of a grasp point
        where this job failed before moved to the end: the same descent blocked by the
        same hidden neighbour, the same grip slipping in the hold, three times over, is
        no retry (B27 scene 12308)."""
        if not tried:
            return stations
        gap = self.config.retry_gap_m
        pts = np.asarray(tried, dtype=np.float64).reshape(-1, 2)

        def near(st: GraspStation) -> bool:
            d = np.linalg.norm(pts - np.asarray(st.p_base_m, dtype=np.float64)[:2], axis=1)
            return bool(np.min(d) < gap)

        return [s for s in stations if not near(s)] + [s for s in stations if near(s)]

    def blocked_points(self, target: Target) -> int | None:
        """The fewest of the neighbours' measured points the open jaws of any station of
        ``target`` meet (0: one is clear); None when the tool fits no station."""
        chosen = self._checked_stations(target)
        return None if isinstance(chosen, str) else chosen.fewest_points

    def _clear_station(self, target: Target) -> tuple[GraspStation, float] | str:
        """The first station (nearest the centre of mass) and the widest opening there
        whose jaws clear every other object's measured points; else why not: NO_STATION,
        or what blocked the preferred station at its narrowest opening. A target taken
        with its jaws blocked (``Target.least_blocked``: nothing in the heap is clear)
        gets the station and opening that meet the fewest points instead."""
        chosen = self._checked_stations(target)
        if isinstance(chosen, str):
            return chosen
        if chosen.clear is not None:
            return chosen.clear
        if target.least_blocked:
            return chosen.fewest
        return chosen.why

    def _checked_stations(self, target: Target) -> _StationsChecked | str:
        """Every station's openings checked against the neighbours (``_clear_station``),
        until one is clear; NO_STATION or TOO_NEAR when there is no station to check."""
        cfg = self.config
        params = self._grasp_cfg.classes.get(target.label)
        T0 = np.asarray(target.T_base_obj, dtype=np.float64)
        seen = target.seen
        relief = seen.outline is Outline.RELIEF
        stations = station_candidates(
            T0,
            target.extent_m,
            seen.points_base_m,
            seen.com_base_m,
            params.com_offset_m[0] if params is not None else 0.0,
            cfg.width_range_m,
            (cfg.width_range_m[0], cfg.relief_width_max_m) if relief else None,
        )
        if not stations:
            return NO_STATION
        stations = [s for s in stations if math.hypot(*s.p_base_m[:2]) >= cfg.min_reach_m]
        if not stations:
            return TOO_NEAR
        stations = self._untried_first(stations, target.tried_grasps_base_m)
        obstacles = seen.obstacles_base_m
        if obstacles is None or len(obstacles) == 0:
            widest = (stations[0], self._open_widths(stations[0].width_m)[0])
            return _StationsChecked(widest, widest, 0, "")
        yaw_close = math.atan2(T0[1, 0], T0[0, 0]) + math.pi / 2
        first: tuple[GraspStation, JawCheck] | None = None
        fewest: tuple[int, GraspStation, float] | None = None
        for station in stations:
            T_tcp = top_down_tcp(self._grasp_point(station, T0, target), yaw_close)
            for w_open in self._open_widths(station.width_m):
                check = jaw_clearance(T_tcp, w_open, obstacles, seen.obstacle_ids,
                                      seen.obstacle_names, self._jaws, cfg.heap_margin_m,
                                      cfg.heap_min_points)  # fmt: skip
                if check.clear:
                    return _StationsChecked((station, w_open), (station, w_open), 0, "")
                if station is stations[0]:  # the preferred station at its narrowest
                    first = (station, check)
                if fewest is None or check.points < fewest[0]:
                    fewest = (check.points, station, w_open)
        assert first is not None
        assert fewest is not None
        st, check = first
        why = (f"no station of {len(stations)} clears the neighbours; at x = "
               f"{st.x_obj_m:+.3f} m the jaws meet {check.text()}")  # fmt: skip
        return _StationsChecked(None, (fewest[1], fewest[2]), fewest[0], why)

    def resume_transfer(
        self,
        label: str,
        q_by_role: Mapping[str, tuple[float, ...]],
        done: WorkDone = NOTHING_DONE,
    ) -> CellPlan:
        """Straight up by ``retreat_m``, then carry and release into ``label``'s bin, for a
        tool already held at start-up. The grip force it was closed with is not known:
        the loaded moves go at the slowest acceleration (``min_accel_scale``)."""
        cfg = self.config
        role = cfg.picker_role
        q = q_by_role.get(role)
        if q is None or label not in self._grasp_cfg.bins_base_m:
            return CellPlan(False, FaultCause.IK_UNREACHABLE,
                            f"resume: no {role} joints or no bin for {label!r}")  # fmt: skip
        up = self.retreat(role, q)
        q_up = np.asarray(up[-1].path.waypoints_rad[-1] if up else q, dtype=np.float64)
        place = self._planner.place_segments(label, q_up)
        if place is None:
            return CellPlan(False, FaultCause.IK_UNREACHABLE, f"resume: {label}'s bin unreachable")
        a = cfg.min_accel_scale
        slow = LoadedTiming(math.sqrt(a), a, float("nan"))
        segs = tuple(self._segment(s, "resume", slow) for s in place)
        grasp = GraspSpec(
            gripper_role=cfg.gripper_role,
            open_width_m=cfg.release_width_m,
            grasp_width_m=0.0,
            force_n=0.0,
            speed_m_s=cfg.grip_speed_m_s,
            expected_width_m=0.0,
            width_tolerance_m=0.0,
            release_clearance_m=cfg.release_clearance_m,
        )
        return CellPlan(
            ok=True,
            grasp_label="resumed",
            grasp=grasp,
            carry=(*up, *segs),
            release_width_m=cfg.release_width_m,
            meta={"loaded_accel_scale": round(a, 3)},
        )

    def drops_into(
        self,
        label: str,
        role: str,
        q_rad: tuple[float, ...],
        qd_rad_s: tuple[float, ...] | None = None,
        centre_tcp_m: tuple[float, float, float] | None = None,
        ends_tcp_m: Sequence[tuple[float, float, float]] = (),
    ) -> bool:
        """True when a tool let go by the picker at ``q_rad`` lands in ``label``'s bin: the
        TCP above the bin, and where the tool's centre (``centre_tcp_m``, in the TCP frame;
        None: the TCP) comes down inside its opening by ``drop_margin_m``
        (``bin_openings_m``; else within ``drop_radius_m`` of its centre), and each of its
        ends (``ends_tcp_m``) inside the opening: a long tool whose end comes down on the
        rim tips out (B79 27303: a drill held 12 cm off its centre, lost 0.7 s before the
        carry's end, was booked done and lay on the floor). With the joints' speeds
        ``qd_rad_s`` (a tool lost while the arm moves flies on with the jaws) each point
        comes down where it flies to from there: ``p + v t`` with ``t = sqrt(2 h / g)``;
        without them, straight below where it is."""
        cfg = self.config
        centre = self._grasp_cfg.bins_base_m.get(label)
        if role != cfg.picker_role or centre is None or len(q_rad) != 6:
            return False
        q = np.asarray(q_rad, dtype=np.float64)
        T = self._robot.fk(q) @ self._T_ft
        if T[2, 3] <= centre[2]:
            return False
        T_next, dt = None, 1e-3
        if qd_rad_s is not None and len(qd_rad_s) == 6:
            T_next = self._robot.fk(q + dt * np.asarray(qd_rad_s, dtype=np.float64)) @ self._T_ft

        def lands(p_tcp: Any) -> tuple[float, float]:
            """Where a point of the held tool (TCP frame) comes down, off the bin's centre."""
            local = np.array([*p_tcp, 1.0], dtype=np.float64)
            p = (T @ local)[:3]
            if T_next is not None:
                v = ((T_next @ local)[:3] - p) / dt
                p = p + v * math.sqrt(2.0 * max(p[2] - centre[2], 0.0) / 9.81)
            return float(p[0] - centre[0]), float(p[1] - centre[1])

        dx, dy = lands(centre_tcp_m if centre_tcp_m is not None else (0.0, 0.0, 0.0))
        opening = cfg.bin_openings_m.get(label)
        if opening is None:
            return math.hypot(dx, dy) <= cfg.drop_radius_m
        half_l, half_w, yaw = opening
        c, s = math.cos(yaw), math.sin(yaw)

        def inside(x: float, y: float, margin: float) -> bool:
            along, across = c * x + s * y, -s * x + c * y
            return abs(along) <= half_l - margin and abs(across) <= half_w - margin

        return inside(dx, dy, cfg.drop_margin_m) and all(inside(*lands(e), 0.0) for e in ends_tcp_m)

    def _segment(self, s: Any, key: str, loaded: LoadedTiming | None = None) -> Segment:
        """A planned segment (``planning.tool_grasp.PlannedSegment``) as the picker's move;
        a loaded one at its ``loaded_timing``; a joint move's points are via points."""
        cfg = self.config
        free = s.kind == "joint"
        if loaded is None:
            return Segment(
                cfg.picker_role,
                JointPath(s.waypoints(), s.max_speed_scale, f"{s.name}:{key}", free=free),
            )
        return Segment(
            cfg.picker_role,
            JointPath(
                s.waypoints(), loaded.speed_scale, f"{s.name}:{key}", loaded.accel_scale, free
            ),
        )

    def grip_accel_bound_m_s2(
        self, label: str, force_n: float, mass_kg: float | None = None
    ) -> float:
        """The TCP acceleration a grip of ``force_n`` holds ``label``'s tool to, over
        ``hold_margin``: (4 μ F_n / m - g) / margin, paper 001's friction condition (Eq. 9)
        with the transfer acceleration counted, and its force under ``hold_force_margin``
        of what the grip holds, gravity counted; infinite for a class with no mass.
        ``mass_kg``: the load held, where it is not the class's (a rider with it)."""
        params = self._grasp_cfg.classes.get(label)
        if params is None:
            return math.inf
        m = params.mass_kg if mass_kg is None else mass_kg
        if m <= 0.0:
            return math.inf
        g = 9.81
        a_total = 4.0 * params.mu * force_n / m
        cfg = self.config
        return min((a_total - g) / cfg.hold_margin, a_total / cfg.hold_force_margin - g)

    def _heaviest_class(self) -> str:
        """The class that weighs most (paper 001 Table 17: the drill)."""
        classes = self._grasp_cfg.classes
        return max(classes, key=lambda c: classes[c].mass_kg)

    def class_mass_kg(self, label: str) -> float | None:
        """What a tool of ``label`` weighs (paper 001 Table 17); None for no such class."""
        params = self._grasp_cfg.classes.get(label)
        return None if params is None else float(params.mass_kg)

    def label_by_mass(self, mass_kg: float) -> str:
        """The class whose tool weighs nearest ``mass_kg``."""
        classes = self._grasp_cfg.classes
        return min(sorted(classes), key=lambda c: abs(classes[c].mass_kg - mass_kg))

    def load_left(
        self,
        role: str,
        q_rad: tuple[float, ...],
        torques_before_nm: tuple[float, ...],
        torques_after_nm: tuple[float, ...],
    ) -> LoadChange:
        """The load that left the picker's flange between two torque reads at ``q_rad``
        (``planning.payload``). Raises ``PlanningError`` for another arm's role."""
        from planning.payload import payload_change

        if role != self.config.picker_role:
            raise PlanningError(f"tool planner: no arm {role!r} to weigh with")
        change = payload_change(self._robot, q_rad, torques_before_nm, torques_after_nm)
        return LoadChange(change.mass_kg, change.residual_nm)

    def tare_poses(self, role: str) -> tuple[tuple[float, ...], ...]:
        """The picker's joints with the TCP over ``tare_bed_xy_m`` at ``tare_heights_m``
        over the bed (``LoadModel.tare_poses``), in the picks' IK branch; another role
        has none."""
        from planning.tool_grasp import top_down_tcp

        cfg = self.config
        if role != cfg.picker_role:
            return ()
        q_ref = np.asarray(cfg.work_reference_rad, dtype=np.float64)
        out: list[tuple[float, ...]] = []
        for k, (z, (x, y)) in enumerate(
            (z, xy) for z in cfg.tare_heights_m for xy in cfg.tare_bed_xy_m
        ):
            yaw = math.atan2(y, x) + (math.pi / 2 if k % 2 else 0.0)
            T = top_down_tcp(np.array([x, y, cfg.bed_z_m + z]), yaw)
            ik = self._robot.ik(T @ np.linalg.inv(self._T_ft), q_ref)
            if ik.ok:
                q_ref = ik.best_rad
                out.append(tuple(float(v) for v in ik.best_rad))
        return (*out, tuple(cfg.home_rad)) if out else ()

    def empty_arm_checks(
        self, role: str, q_rad: tuple[float, ...], torques_nm: tuple[float, ...]
    ) -> bool:
        """Whether the empty arm kept in ``empty_arm_file`` explains this read (to
        ``tare_check_nm``); one that does not, or cannot be read, is dropped."""
        from planning.payload import LinkFrames

        cfg, arm, path = self.config, self._robot, self._empty_arm_file
        if role != cfg.picker_role or path is None or not isinstance(arm, LinkFrames):
            return False
        if self._empty_arm is None:
            if not path.exists():
                return False
            try:
                self._empty_arm = GravityModel.from_dict(json.loads(path.read_text()))
            except (OSError, ValueError, PlanningError) as exc:
                log.warning("empty_arm_file_unreadable", path=str(path), reason=str(exc))
                return False
        model = self._empty_arm
        off = np.abs(np.subtract(model.torques_nm(arm, q_rad), torques_nm))
        if (model.unidentified(arm, q_rad) > cfg.tare_unidentified_max
                or float(off.max()) > cfg.tare_check_nm):  # fmt: skip
            log.warning("empty_arm_changed", path=str(path), off_nm=round(float(off.max()), 3))
            self._empty_arm = None
            return False
        return True

    def learn_empty_arm(
        self,
        role: str,
        q_rad: tuple[tuple[float, ...], ...],
        torques_nm: tuple[tuple[float, ...], ...],
    ) -> EmptyArmFit:
        """Fit what the empty picker holds (``planning.payload.fit_gravity``) and keep it
        for ``load_held`` when the fit is good (under ``tare_rms_max_nm``)."""
        from planning.payload import LinkFrames, fit_gravity

        arm = self._robot
        if role != self.config.picker_role or not isinstance(arm, LinkFrames):
            return EmptyArmFit(False, 0, math.nan, f"no arm {role!r} to learn")
        self._empty_arm = None
        try:
            model = fit_gravity(arm, q_rad, torques_nm)
        except PlanningError as exc:
            return EmptyArmFit(False, len(q_rad), math.nan, str(exc))
        if model.rms_nm > self.config.tare_rms_max_nm:
            return EmptyArmFit(
                False, model.poses, model.rms_nm,
                f"the reads leave {model.rms_nm:.2f} N m rms unexplained "
                f"(over {self.config.tare_rms_max_nm} N m)",
            )  # fmt: skip
        self._empty_arm = model
        if self._empty_arm_file is not None:
            tmp = self._empty_arm_file.with_suffix(".tmp")
            try:
                tmp.write_text(json.dumps(model.as_dict()))
                os.replace(tmp, self._empty_arm_file)
            except OSError as exc:  # learnt for this run all the same
                log.warning("empty_arm_not_kept", path=str(self._empty_arm_file), reason=str(exc))
        return EmptyArmFit(True, model.poses, model.rms_nm)

    def load_held(
        self, role: str, q_rad: tuple[float, ...], torques_nm: tuple[float, ...]
    ) -> LoadChange | None:
        """What the picker's flange holds at ``q_rad`` against the learnt empty arm there
        (``LoadModel.load_held``); None with nothing learnt or a pose it cannot tell."""
        from planning.payload import LinkFrames, payload_change

        model, arm = self._empty_arm, self._robot
        if role != self.config.picker_role or model is None or not isinstance(arm, LinkFrames):
            return None
        if model.unidentified(arm, q_rad) > self.config.tare_unidentified_max:
            return None
        empty = model.torques_nm(arm, q_rad)
        change = payload_change(self._robot, q_rad, torques_nm, empty)
        return LoadChange(change.mass_kg, change.residual_nm)

    def recarry(
        self,
        label: str,
        role: str,
        q_rad: tuple[float, ...],
        force_n: float,
        centre_tcp_m: tuple[float, float, float] | None = None,
        mass_kg: float | None = None,
    ) -> tuple[Segment, ...]:
        """Carry and release into ``label``'s bin from ``q_rad``, timed for a tool of
        ``label`` held with ``force_n`` (a load of ``mass_kg``, where given: a rider of
        its class with it), the tool's centre over the bin's as the plan's own carry puts
        it (``LoadModel.recarry``; B79 27309: a screwdriver gripped off its middle, sent
        on with the TCP over the bin's centre, landed on the rim and bounced out). None
        where the grip holds that load at no acceleration."""
        if role != self.config.picker_role or label not in self._grasp_cfg.bins_base_m:
            return ()
        q = np.asarray(q_rad, dtype=np.float64)
        a_grip = self.grip_accel_bound_m_s2(label, force_n, mass_kg)
        if a_grip <= 0.0:
            return ()
        place = self._planner.place_segments(label, q, centre_tcp_m)
        if place is None:
            return ()
        out: list[Segment] = []
        q_before = q
        for s in place:
            timed = self.loaded_timing(q_before, s.q_rad, s.max_speed_scale, a_grip,
                                       s.kind == "joint")  # fmt: skip
            out.append(self._segment(s, f"to-{label}", timed))
            q_before = s.q_rad[-1]
        return tuple(out)

    def loaded_timing(
        self,
        q_from: Any,
        q_path: Any,
        speed_scale: float,
        a_grip_m_s2: float,
        free: bool = False,
    ) -> LoadedTiming:
        """The speed and acceleration scales for a loaded move from ``q_from`` through
        ``q_path`` (rad; ``free``: via points) under which the TCP's peak acceleration,
        timed as the driver times it (``planning.trajectory.time_move`` in the rated
        limits), stays below
        ``a_grip_m_s2``: the move at ``speed_scale`` slowed uniformly in time by k (speed
        x k, acceleration x k², jerk x k³: every acceleration of it x k²)."""
        from planning.trajectory import tcp_acceleration_m_s2, time_move

        cfg = self.config
        rated = MotionLimits(  # the move at speed_scale; .scaled(k) slows it in time by k
            tuple(v * speed_scale for v in cfg.max_velocity_rad_s),
            cfg.max_acceleration_rad_s2,
            cfg.max_jerk_rad_s3,
        )
        path = np.vstack([np.asarray(q_from, dtype=np.float64), np.asarray(q_path)])
        k_min = math.sqrt(cfg.min_accel_scale)
        k, peak = 1.0, 0.0
        for _ in range(4):  # k² scales the acceleration exactly; re-time to confirm
            _, sampled = time_move(path, rated.scaled(k), 0.01, free=free)
            acc = tcp_acceleration_m_s2(self._robot, sampled, self._T_ft)
            peak = float(acc.max()) if acc.size else 0.0
            if peak <= a_grip_m_s2 * 1.001 or k <= k_min:
                break
            k = max(k * math.sqrt(max(a_grip_m_s2, 0.0) / peak) * 0.995, k_min)
        return LoadedTiming(speed_scale * k, k * k, peak)

    def retreat(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """Straight up by ``retreat_m``; nothing when even that is out of reach."""
        from planning.trajectory import plan_cartesian_line

        q = np.asarray(q_rad, dtype=np.float64)
        T = self._robot.fk(q) @ self._T_ft
        T[2, 3] += self.config.retreat_m
        line = plan_cartesian_line(self._robot, q, T, T_flange_tcp=self._T_ft, step_m=0.02)
        if not line.ok:
            log.warning("retreat_unplanned", role=role, reason=line.reason)
            return ()
        wps = tuple(tuple(float(v) for v in row) for row in line.q_rad[1:])
        return (Segment(role, JointPath(wps, 0.3, "retreat")),) if wps else ()

    def home(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """One joint move to the home configuration."""
        return (Segment(role, JointPath((tuple(self.config.home_rad),), 1.0, "home")),)
