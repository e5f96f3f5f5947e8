"""Prior grasp optimisation for natural logs (paper 000), run ahead of production.

Variables: start point ``d`` (arc length of the first jaw), jaw distance ``L`` and jaw
angle ``θ`` (where the rail sits about the log axis, section-frame angle of
``planning.log_model``). Six objectives, all minimised (paper 000, Eq. 1–6):

- f1 = n / Σ AᵢBᵢ: inverse mean distance between the rail and the log (branches
  included), sampled every 15 cm along the rail between the jaws;
- f2 = 1 / Σ ωᵢ Fᵢ: inverse weighted node processability; Fᵢ ∈ (0, 1] falls as the
  gripper's blocked area (jaws; the rail over the pocket) nears the cutter's access
  to design joint i; ωᵢ ∝ the pocket's removed cross-section;
- f3 = mean over the jaws of 1 / |cos α| between the claw normal (the rail) and the
  local centre-line tangent;
- f4: dynamic displacement at the worst joint under the cutting force — the log as a
  beam clamped at the jaws (clamped–clamped between them, cantilever outside), static
  deflection times the amplification at the tooth-passing frequency;
- f5 = −min(R_g1, R_g2) per direction, normalised: grip-force uniformity of the two
  jaw reactions under weight and cutting force, averaged over the grasp frame axes;
- f6 = M_P + M_g + M_grip: milling-force torque and gravity torque about the grasp
  centre plus the jaws' clamping torque from misalignment (N·m).

Screening criteria as constraints (feasible where G ≤ 0): (1) rail, carriages and jaws
clear of the log surface and its knots/branch stubs and inside the log; (2) milling
tool clearance at every design joint (no jaw over a pocket, rail out of the spindle's
way); (3) every joint's milling pose reachable: KUKA #1 presents the log at the milling
station, KUKA #2's spindle reaches the pocket (``planning.kinematics.KR270``).

The grasp frame ``T_log_grasp`` matches the simulated dual gripper's ``dg_frame``
(``drivers/sim/urdf.py``): origin on the chord between the jaw centres, x along the
rail, z from the log axis toward the rail (and the flange).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from common.errors import PlanningError
from common.frames import invert_T, make_T, rot_x, rot_z
from planning.kinematics import KR270, RobotKinematics
from planning.log_model import LogModel
from planning.moead import MOEADConfig, Progress, VectorisedMOEAD, nondominated, violation

log = structlog.get_logger()
FloatArray = NDArray[np.float64]
GRAVITY_M_S2 = 9.81
N_OBJ = 6
CONSTRAINT_NAMES = (
    "surface_clearance",
    "jaw_knot_clearance",
    "jaws_inside_log",
    "jaw_joint_clearance",
    "tool_rail_clearance",
    "milling_reach",
)


@dataclass(frozen=True)
class DualGripperGeometry:
    """The rail-mounted dual gripper (numbers of ``drivers/sim/urdf.dual_gripper``)."""

    axis_depth_m: float = 0.55  # flange to the log axis
    rail_above_axis_m: float = 0.30
    rail_length_m: float = 1.2
    rail_half_width_m: float = 0.06
    rail_half_height_m: float = 0.04
    carriage_bottom_above_axis_m: float = 0.14
    carriage_half_width_m: float = 0.13
    carriage_half_length_m: float = 0.04
    carriage_half_height_m: float = 0.06
    jaw_distance_min_m: float = 0.20
    jaw_distance_max_m: float = 1.00
    pad_width_m: float = 0.06  # along the log
    pad_thickness_m: float = 0.03  # across the log, outward from the pad's gripping face
    pad_height_m: float = 0.22
    pad_centre_above_axis_m: float = 0.05  # a pad reaches 6 cm below the gripper's axis
    theta_joint_limit_rad: float = np.pi / 2
    clamp_force_n: float = 1500.0

    def T_grasp_flange(self, gripper_theta_rad: float = 0.0) -> FloatArray:
        """Flange pose in the grasp frame for the gripper's own θ joint value."""
        T_flange_grasp = make_T(np.eye(3), np.array([0.0, 0.0, self.axis_depth_m])) @ make_T(
            rot_x(np.pi) @ rot_x(gripper_theta_rad), np.zeros(3)
        )
        return invert_T(T_flange_grasp)


def _default_station() -> FloatArray:
    # drivers/sim/layout.LogCellLayout: KUKA #1 at the origin, KUKA #2 at (0, -3.2, 0)
    # facing +y, milling point (0, -1.6, 1.3). The pocket normal (z) points up and
    # toward KUKA #2 at 45° (a horizontal spindle would sit in KUKA #2's wrist
    # singularity), the log axis (x) along world x.
    z = np.array([0.0, -1.0, 1.0]) / np.sqrt(2.0)
    x = np.array([1.0, 0.0, 0.0])
    R = np.column_stack([x, np.cross(z, x), z])
    return make_T(R, np.array([0.0, -1.6, 1.3]))


def _default_milling_base() -> FloatArray:
    return make_T(rot_z(np.pi / 2), np.array([0.0, -3.2, 0.0]))


@dataclass(frozen=True)
class MillingStation:
    """Where the two robots stand and where KUKA #1 presents each joint to KUKA #2."""

    T_world_handling_base: FloatArray = field(default_factory=lambda: np.eye(4))
    T_world_milling_base: FloatArray = field(default_factory=_default_milling_base)
    T_world_station: FloatArray = field(default_factory=_default_station)
    spindle_tcp_offset_m: float = 0.43  # flange to the cutter tip along the flange z
    spindle_radius_m: float = 0.06
    cutter_radius_m: float = 0.01
    holder_radius_m: float = 0.02  # collet and nut just above the cutter, beside the jaws
    presentation_yaws_rad: tuple[float, ...] = (0.0, np.pi)
    gripper_theta_options_rad: tuple[float, ...] = (0.0, -np.pi / 3, np.pi / 3)

    @property
    def T_flange_spindle_tcp(self) -> FloatArray:
        """Cutter tip in the milling robot's flange frame."""
        return make_T(np.eye(3), np.array([0.0, 0.0, self.spindle_tcp_offset_m]))

    @property
    def g_station(self) -> FloatArray:
        """Gravity (m/s²) in the station frame."""
        g_world = np.array([0.0, 0.0, -GRAVITY_M_S2])
        return np.asarray(self.T_world_station[:3, :3].T @ g_world)


@dataclass(frozen=True)
class CuttingLoads:
    """Milling loads for f4–f6 (18,000 rpm spindle, paper 000)."""

    tangential_force_n: float = 200.0
    radial_ratio: float = 0.5  # radial / tangential cutting force
    spindle_rpm: float = 18000.0
    flutes: int = 2
    damping_ratio: float = 0.05


@dataclass(frozen=True)
class LogGraspConfig:
    """Optimiser, gripper, station, loads, thresholds, and the ranking weights ω1…ω6."""

    weights: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    moead: MOEADConfig = field(default_factory=MOEADConfig)
    gripper: DualGripperGeometry = field(default_factory=DualGripperGeometry)
    station: MillingStation = field(default_factory=MillingStation)
    loads: CuttingLoads = field(default_factory=CuttingLoads)
    rail_sample_spacing_m: float = 0.15  # f1, paper 000
    clearance_sample_spacing_m: float = 0.03
    surface_clearance_m: float = 0.02
    jaw_knot_clearance_m: float = 0.01
    jaw_joint_clearance_m: float = 0.01
    tool_clearance_m: float = 0.02
    end_margin_m: float = 0.02
    processability_sigma_m: float = 0.05
    check_reach: bool = True
    n_candidates: int = 10


@dataclass(frozen=True)
class LogGraspCandidate:
    """One ranked grasp: variables, objectives f1…f6, feasibility, score, grasp frame."""

    d_m: float
    L_m: float
    theta_rad: float
    objectives: FloatArray  # (6,)
    feasible: bool
    score: float  # Σ ωᵢ f̂ᵢ over normalised objectives; lower is better
    T_log_grasp: FloatArray  # (4, 4)
    violation: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "d_m": self.d_m,
            "L_m": self.L_m,
            "theta_rad": self.theta_rad,
            "objectives": self.objectives.tolist(),
            "feasible": self.feasible,
            "score": self.score,
            "T_log_grasp": self.T_log_grasp.tolist(),
            "violation": self.violation,
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> LogGraspCandidate:
        """Inverse of ``to_dict``; a malformed record raises ``PlanningError``."""
        try:
            obj = np.array(d["objectives"], dtype=np.float64)
            T = np.array(d["T_log_grasp"], dtype=np.float64)
            if obj.shape != (N_OBJ,) or T.shape != (4, 4):
                raise ValueError("bad shapes")
            obj.setflags(write=False)
            T.setflags(write=False)
            return LogGraspCandidate(
                d_m=float(d["d_m"]),
                L_m=float(d["L_m"]),
                theta_rad=float(d["theta_rad"]),
                objectives=obj,
                feasible=bool(d["feasible"]),
                score=float(d["score"]),
                T_log_grasp=T,
                violation=float(d.get("violation", 0.0)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise PlanningError(f"malformed grasp candidate: {exc}") from exc


def candidates_to_json(cands: Sequence[LogGraspCandidate]) -> str:
    """Serialise a ranked candidate list for the job store."""
    return json.dumps([c.to_dict() for c in cands], separators=(",", ":"))


def candidates_from_json(text: str) -> tuple[LogGraspCandidate, ...]:
    """Inverse of ``candidates_to_json``."""
    try:
        rows = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanningError(f"grasp candidates are not JSON: {exc}") from exc
    if not isinstance(rows, list):
        raise PlanningError("grasp candidates must be a JSON list")
    return tuple(LogGraspCandidate.from_dict(r) for r in rows)


def _rows_dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.asarray(np.sum(a * b, axis=-1))


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12))


class LogGraspProblem:
    """The vectorised problem: ``evaluate(X (n,3)) -> F (n,6), G (n,6)``."""

    def __init__(
        self,
        model: LogModel,
        config: LogGraspConfig | None = None,
        kinematics: RobotKinematics = KR270,
    ) -> None:
        self.model = model
        self.cfg = config or LogGraspConfig()
        self.kin = kinematics
        g = self.cfg.gripper
        if model.length_m < g.jaw_distance_min_m + 2 * self.cfg.end_margin_m + g.pad_width_m:
            raise PlanningError(f"log {model.log_id} too short for the dual gripper")
        self.xl = np.array([0.0, g.jaw_distance_min_m, -np.pi])
        self.xu = np.array(
            [
                model.length_m - g.jaw_distance_min_m,
                min(g.jaw_distance_max_m, model.length_m - 2 * self.cfg.end_margin_m),
                np.pi,
            ]
        )
        self.tree = cKDTree(model.surface_points_m)
        joints = model.design_joints
        self.T_log_joint = np.array([model.T_log_joint(j) for j in joints]).reshape(-1, 4, 4)
        self.joint_s = np.array([j.s_m for j in joints])
        self.joint_r = np.asarray(model.radius_at(self.joint_s), dtype=np.float64)
        self.joint_depth = np.array([j.depth_m for j in joints])
        self.joint_width = np.array([j.width_m for j in joints])
        self.joint_length = np.array([j.length_m for j in joints])
        area = self.joint_depth * self.joint_length
        self.joint_weight = area / area.sum() if len(joints) else area
        st = self.cfg.station
        # Gravity in the log frame while joint j is milled, log presented at yaw 0.
        self.g_log = np.array(
            [T[:3, :3] @ st.g_station for T in self.T_log_joint], dtype=np.float64
        ).reshape(-1, 3)
        self.spindle_ok = self._spindle_reach() if self.cfg.check_reach else None
        self.knot_pos = np.array([k.position_m for k in model.knots]).reshape(-1, 3)
        self.knot_r = np.array([k.radius_m for k in model.knots])

    # ------------------------------------------------------------------ geometry
    def grasp_frames(self, X: FloatArray) -> FloatArray:
        """``T_log_grasp`` (n, 4, 4) of each candidate row (d, L, θ)."""
        return self._frames(np.atleast_2d(X))[0]

    def _frames(self, X: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        m = self.model
        d, L, th = X[:, 0], X[:, 1], X[:, 2]
        p1, p2 = m.point_at(d), m.point_at(d + L)
        x = _unit(p2 - p1)
        c = 0.5 * (p1 + p2)
        _, n1, n2 = m.frame_at(d + 0.5 * L)
        u = np.cos(th)[:, None] * n1 + np.sin(th)[:, None] * n2
        z = _unit(u - _rows_dot(u, x)[:, None] * x)
        y = np.cross(z, x)
        T = np.zeros((len(X), 4, 4))
        T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, c
        T[:, 3, 3] = 1.0
        return T, p1, p2, np.linalg.norm(p2 - p1, axis=1)

    def _spindle_reach(self) -> NDArray[np.bool_]:
        """(J, n_yaw): can KUKA #2 reach the pocket's corners in each presentation."""
        st = self.cfg.station
        J, yaws = len(self.T_log_joint), st.presentation_yaws_rad
        ok = np.ones((J, len(yaws)), dtype=bool)
        T_b2_world = invert_T(st.T_world_milling_base)
        T_tcp_flange = invert_T(st.T_flange_spindle_tcp)
        R_tool = np.column_stack([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        for j in range(J):
            hw = 0.5 * self.joint_width[j]
            hl = 0.5 * self.joint_length[j]
            corners = [
                np.array([sx * hw, sy * hl, -self.joint_depth[j]])
                for sx in (-1, 1)
                for sy in (-1, 1)
            ] + [np.array([0.0, 0.0, 0.05])]
            for k, yaw in enumerate(yaws):
                T_world_joint = st.T_world_station @ make_T(rot_z(yaw), np.zeros(3))
                poses = np.array(
                    [T_b2_world @ T_world_joint @ make_T(R_tool, p) @ T_tcp_flange for p in corners]
                )
                ok[j, k] = all(r.ok for r in self.kin.ik_batch(poses))
        return ok

    # ---------------------------------------------------------------- evaluation
    def evaluate(self, X: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Objectives (n, 6) and constraints (n, 6) for candidates (n, 3)."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        cfg, g, m = self.cfg, self.cfg.gripper, self.model
        n = len(X)
        T, p1, p2, span = self._frames(X)
        x, y, z, c = T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3]
        d, L = X[:, 0], X[:, 1]
        F = np.zeros((n, N_OBJ))
        G = np.zeros((n, len(CONSTRAINT_NAMES)))

        # f1: rail-to-log distance every 15 cm between the jaws.
        k_max = int(np.ceil(g.jaw_distance_max_m / cfg.rail_sample_spacing_m)) + 1
        n_pts = np.floor(span / cfg.rail_sample_spacing_m).astype(int) + 1
        k = np.arange(k_max)[None, :]
        frac = np.where(n_pts[:, None] > 1, k / np.maximum(n_pts[:, None] - 1, 1), 0.5)
        valid = k < n_pts[:, None]
        t_along = (np.clip(frac, 0.0, 1.0) - 0.5) * span[:, None]
        A = c[:, None, :] + t_along[..., None] * x[:, None, :] + g.rail_above_axis_m * z[:, None, :]
        dist, _ = self.tree.query(A.reshape(-1, 3))
        dist = dist.reshape(n, k_max)
        mean_dist = np.sum(np.where(valid, dist, 0.0), axis=1) / n_pts
        F[:, 0] = 1.0 / np.maximum(mean_dist, 1e-6)

        # G1: rail underside and carriage bottoms clear of the surface (knots included).
        ts = np.arange(
            -0.5 * g.rail_length_m, 0.5 * g.rail_length_m + 1e-9, cfg.clearance_sample_spacing_m
        )
        rail_z = g.rail_above_axis_m - g.rail_half_height_m
        O_rail = np.array([(t, s * g.rail_half_width_m, rail_z) for t in ts for s in (-1, 0, 1)])
        # Carriage bottoms: a 3 x 3 grid under each jaw's carriage.
        grid = np.array(
            [
                (ax * g.carriage_half_length_m, lat * g.carriage_half_width_m)
                for ax in (-1, 0, 1)
                for lat in (-1, 0, 1)
            ]
        )
        jaw_side = np.repeat([-0.5, 0.5], len(grid))
        along = np.concatenate(
            [
                np.broadcast_to(O_rail[:, 0], (n, len(O_rail))),
                jaw_side[None, :] * span[:, None] + np.tile(grid[:, 0], 2)[None, :],
            ],
            axis=1,
        )
        lateral = np.concatenate([O_rail[:, 1], np.tile(grid[:, 1], 2)])
        height = np.concatenate(
            [O_rail[:, 2], np.full(2 * len(grid), g.carriage_bottom_above_axis_m)]
        )
        P = (
            c[:, None, :]
            + along[..., None] * x[:, None, :]
            + lateral[None, :, None] * y[:, None, :]
            + height[None, :, None] * z[:, None, :]
        )
        # Only nearness matters here: bounding the search keeps far points cheap.
        bound = 5.0 * cfg.surface_clearance_m
        cd, _ = self.tree.query(P.reshape(-1, 3), distance_upper_bound=bound)
        cd = np.minimum(cd, bound)
        G[:, 0] = cfg.surface_clearance_m - cd.reshape(n, -1).min(axis=1)

        # G1: no jaw pad on a knot or branch stub.
        jaws = np.stack([p1, p2], axis=1)  # (n, 2, 3)
        if len(self.knot_pos):
            rel = self.knot_pos[None, None, :, :] - jaws[:, :, None, :]
            gap = np.abs(np.sum(rel * x[:, None, None, :], axis=-1))
            gap = gap - 0.5 * g.pad_width_m - self.knot_r[None, None, :]
            G[:, 1] = cfg.jaw_knot_clearance_m - gap.reshape(n, -1).min(axis=1)
        else:
            G[:, 1] = -1.0
        lo = cfg.end_margin_m + 0.5 * g.pad_width_m
        G[:, 2] = np.maximum(lo - d, (d + L) - (m.length_m - lo))

        # Local tangents at the jaws: f3, and the gripper part of f6.
        t1, _, _ = m.frame_at(d)
        t2, _, _ = m.frame_at(d + L)
        cos_a = np.stack([np.abs(_rows_dot(t1, x)), np.abs(_rows_dot(t2, x))], axis=1)
        cos_a = np.clip(cos_a, 1e-3, 1.0)
        F[:, 2] = np.mean(1.0 / cos_a, axis=1)
        sin_a = np.sqrt(np.maximum(1.0 - cos_a**2, 0.0))
        r_jaw = np.stack([m.radius_at(d), m.radius_at(d + L)], axis=1)
        M_grip = np.sum(g.clamp_force_n * r_jaw * sin_a, axis=1)

        J = len(self.T_log_joint)
        if J == 0:
            F[:, 1] = 1.0
            F[:, 4] = -0.5
            F[:, 5] = M_grip
            G[:, 3:] = -1.0
            return F, G

        # Joints in the grasp frame.
        pj = self.T_log_joint[:, :3, 3]  # (J, 3) pocket top centre
        zj = self.T_log_joint[:, :3, 2]
        yj = self.T_log_joint[:, :3, 1]
        rel_c = pj[None, :, :] - c[:, None, :]  # (n, J, 3)
        xj = np.sum(rel_c * x[:, None, :], axis=-1)  # axial coordinate from the centre

        # G2 and f2: jaws off the pockets; the rail out of the spindle's way.
        st = cfg.station
        a_jaw = np.abs(xj[:, :, None] - np.array([-0.5, 0.5])[None, None, :] * span[:, None, None])
        a_jaw = a_jaw - 0.5 * g.pad_width_m - 0.5 * self.joint_width[None, :, None]
        a_jaw = a_jaw.min(axis=2) - st.holder_radius_m  # (n, J)
        G[:, 3] = cfg.jaw_joint_clearance_m - a_jaw.min(axis=1)
        zi = np.sum(z[:, None, :] * zj[None, :, :], axis=-1)  # cos Δ
        zy = np.sum(z[:, None, :] * yj[None, :, :], axis=-1)
        rho = np.hypot(g.rail_half_width_m, g.rail_half_height_m)
        half_strip = 0.5 * self.joint_length[None, :] + st.spindle_radius_m
        lateral_gap = np.abs(g.rail_above_axis_m * zy) - rho - half_strip
        floor = self.joint_r - self.joint_depth
        behind_gap = floor[None, :] - (g.rail_above_axis_m * zi + rho)
        tool_gap = np.maximum(lateral_gap, behind_gap)
        overlap = np.abs(xj) < (
            0.5 * g.rail_length_m + 0.5 * self.joint_width[None, :] + st.spindle_radius_m
        )
        G[:, 4] = np.max(np.where(overlap, cfg.tool_clearance_m - tool_gap, -1.0), axis=1)
        sig = cfg.processability_sigma_m
        F_jaw = 1.0 - np.exp(-((np.maximum(a_jaw, 0.0) / sig) ** 2))
        F_rail = np.where(overlap, 1.0 - np.exp(-((np.maximum(tool_gap, 0.0) / sig) ** 2)), 1.0)
        score = np.sum(self.joint_weight[None, :] * F_jaw * F_rail, axis=1)
        F[:, 1] = 1.0 / np.maximum(score, 1e-3)

        # Loads per joint: cutting force at the pocket, weight at the centre of mass.
        lo_ = cfg.loads
        Fcut = lo_.tangential_force_n * (yj - lo_.radial_ratio * zj)  # (J, 3)
        W = m.mass_kg * self.g_log  # (J, 3)
        a_cut = xj + 0.5 * span[:, None]  # from jaw 1, (n, J)
        a_com = np.sum((m.com_m[None, :] - c) * x, axis=1) + 0.5 * span  # (n,)

        # f4: beam between the jaws.
        E = m.species.youngs_modulus_pa
        s_cut = d[:, None] + a_cut  # arc-length estimate of the joint
        inside = (a_cut >= 0.0) & (a_cut <= span[:, None])
        seg_mid = np.where(
            inside, (d + 0.5 * L)[:, None], np.where(a_cut < 0, 0.5 * (d[:, None] + s_cut), 0.0)
        )
        seg_mid = np.where(a_cut > span[:, None], 0.5 * ((d + L)[:, None] + s_cut), seg_mid)
        r_seg = np.asarray(m.radius_at(seg_mid), dtype=np.float64)
        area_moment = np.pi * r_seg**4 / 4.0
        rhoA = m.species.density_kg_m3 * np.pi * r_seg**2
        EI = E * area_moment
        Fmag = float(np.linalg.norm(Fcut[0])) if J else 0.0
        Ls = span[:, None]
        a_in = np.clip(a_cut, 0.0, Ls)
        b_in = Ls - a_in
        delta_in = Fmag * a_in**3 * b_in**3 / (3.0 * EI * Ls**3)
        fn_in = 22.37 / (2 * np.pi * Ls**2) * np.sqrt(EI / rhoA)
        c_over = np.maximum(np.where(a_cut < 0, -a_cut, a_cut - Ls), 1e-3)
        delta_out = Fmag * c_over**3 / (3.0 * EI)
        fn_out = 3.516 / (2 * np.pi * c_over**2) * np.sqrt(EI / rhoA)
        delta = np.where(inside, delta_in, delta_out)
        fn = np.where(inside, fn_in, fn_out)
        f_exc = lo_.flutes * lo_.spindle_rpm / 60.0
        ratio = f_exc / fn
        amp = 1.0 / np.sqrt((1 - ratio**2) ** 2 + (2 * lo_.damping_ratio * ratio) ** 2)
        F[:, 3] = np.max(amp * delta, axis=1)

        # f5: jaw reactions (lever rule across the jaws, axial load shared).
        def reactions(Fv: FloatArray, a: FloatArray) -> tuple[FloatArray, FloatArray]:
            ax_comp = np.sum(Fv * x[:, None, :], axis=-1, keepdims=True) * x[:, None, :]
            lat = Fv - ax_comp
            w2 = (a / span[:, None])[..., None]
            return lat * (1 - w2) + 0.5 * ax_comp, lat * w2 + 0.5 * ax_comp

        Fc_n = np.broadcast_to(Fcut[None], (n, J, 3))
        W_n = np.broadcast_to(W[None], (n, J, 3))
        R1c, R2c = reactions(Fc_n, a_cut)
        R1w, R2w = reactions(W_n, np.broadcast_to(a_com[:, None], (n, J)))
        R1, R2 = R1c + R1w, R2c + R2w
        axes = np.stack([x, y, z], axis=1)  # (n, 3, 3)
        r1 = np.einsum("njk,nak->nja", R1, axes)
        r2 = np.einsum("njk,nak->nja", R2, axes)
        sgn = np.sign(r1 + r2)
        sgn = np.where(sgn == 0, 1.0, sgn)
        u = np.minimum(r1 * sgn, r2 * sgn) / (np.abs(r1) + np.abs(r2) + 1e-6 * Fmag + 1e-9)
        F[:, 4] = -np.mean(u, axis=(1, 2))

        # f6: system torque about the grasp centre.
        M_P = np.linalg.norm(np.cross(rel_c, Fc_n), axis=-1)
        M_g = np.linalg.norm(np.cross((m.com_m[None, :] - c)[:, None, :], W_n), axis=-1)
        F[:, 5] = np.mean(M_P + M_g, axis=1) + M_grip

        # G3: milling poses reachable by both robots.
        G[:, 5] = self.reach_violation(T) if cfg.check_reach else -1.0
        return F, G

    def reach_violation(self, T_log_grasp: FloatArray) -> FloatArray:
        """Number of joints without a reachable presentation, minus 0.5 (feasible < 0)."""
        st, g = self.cfg.station, self.cfg.gripper
        assert self.spindle_ok is not None
        n, J = len(T_log_grasp), len(self.T_log_joint)
        reached = np.zeros((n, J), dtype=bool)
        T_b1_world = invert_T(st.T_world_handling_base)
        T_joint_log = np.array([invert_T(T) for T in self.T_log_joint])
        for k, yaw in enumerate(st.presentation_yaws_rad):
            T_b1_log = T_b1_world @ st.T_world_station @ make_T(rot_z(yaw), np.zeros(3))
            for q_theta in st.gripper_theta_options_rad:
                todo = np.argwhere(~reached & self.spindle_ok[None, :, k])
                if len(todo) == 0:
                    break
                T_gf = g.T_grasp_flange(q_theta)
                poses = T_b1_log[None] @ T_joint_log[todo[:, 1]] @ T_log_grasp[todo[:, 0]] @ T_gf
                ok = np.array([r.ok for r in self.kin.ik_batch(poses)])
                hit = todo[ok]
                reached[hit[:, 0], hit[:, 1]] = True
        return np.asarray(np.sum(~reached, axis=1) - 0.5, dtype=np.float64)


def rank_candidates(
    problem: LogGraspProblem, X: FloatArray, F: FloatArray, G: FloatArray
) -> tuple[LogGraspCandidate, ...]:
    """Rank a final population: feasible Pareto set by Σ ωᵢ f̂ᵢ, else least violation."""
    cfg = problem.cfg
    CV = violation(G)
    _, keep = np.unique(np.round(X, 6), axis=0, return_index=True)
    keep = np.sort(keep)
    X, F, CV = X[keep], F[keep], CV[keep]
    feas = CV <= 0
    w = np.asarray(cfg.weights, dtype=np.float64)
    if w.shape != (N_OBJ,) or np.any(w < 0) or w.sum() <= 0:
        raise PlanningError(f"weights ω1…ω6 must be 6 non-negative numbers, got {cfg.weights}")
    w = w / w.sum()
    if feas.any():
        idx = np.nonzero(feas)[0]
        idx = idx[nondominated(F[idx])]
    else:
        idx = np.argsort(CV, kind="stable")[: cfg.n_candidates]
    Fi = F[idx]
    lo, hi = Fi.min(axis=0), Fi.max(axis=0)
    score = ((Fi - lo) / np.where(hi - lo > 1e-12, hi - lo, 1.0)) @ w
    order = np.lexsort((score, CV[idx]))[: cfg.n_candidates]
    T = problem.grasp_frames(X[idx[order]])
    out = []
    for r, i in enumerate(idx[order]):
        obj = F[i].copy()
        obj.setflags(write=False)
        Ti = T[r].copy()
        Ti.setflags(write=False)
        out.append(
            LogGraspCandidate(
                d_m=float(X[i, 0]),
                L_m=float(X[i, 1]),
                theta_rad=float(X[i, 2]),
                objectives=obj,
                feasible=bool(feas[i]),
                score=float(score[order[r]]),
                T_log_grasp=Ti,
                violation=float(CV[i]),
            )
        )
    return tuple(out)


def plan_log_grasps(
    model: LogModel,
    config: LogGraspConfig | None = None,
    progress: Progress | None = None,
    kinematics: RobotKinematics = KR270,
) -> tuple[LogGraspCandidate, ...]:
    """Optimise (d, L, θ) for one log with MOEA/D and return ranked candidates.

    ``progress(generation, n_generations)`` is called after each generation from this
    thread; it must not block.
    """
    cfg = config or LogGraspConfig()
    t0 = time.perf_counter()
    problem = LogGraspProblem(model, cfg, kinematics)
    algo = VectorisedMOEAD(N_OBJ, cfg.moead)
    res = algo.minimize(problem.evaluate, problem.xl, problem.xu, progress=progress)
    cands = rank_candidates(problem, res.X, res.F, res.G)
    log.info(
        "log_grasps_planned",
        log_id=model.log_id,
        n_eval=res.n_eval,
        n_feasible=int(res.feasible.sum()),
        n_candidates=len(cands),
        best_score=round(cands[0].score, 4) if cands else None,
        duration_s=round(time.perf_counter() - t0, 3),
    )
    return cands
