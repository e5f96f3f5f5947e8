"""The log cell's planner (paper 000) behind the state Protocols.

- ``LogPlanner``: the log's ranked grasp candidates from the job store (``cellctl plan
  logs``) or, when absent, from a small on-the-fly MOEA/D run (stored for the next
  attempt), followed by their upright variants (``planning.log_select.upright_variants``:
  θ turned so the rail stands straight above the log as it lies);
  ``planning.log_select.select_log_grasp`` for the log as seen, in its scene (the
  surface it lies on, ``floor_z_m``, and the other objects' points), then
  ``planning.milling.plan_joint_milling`` per joint (of the two presentations, the one
  KUKA #1 reaches with the least travel from the previous one). The plan: handling
  robot approach (pregrasp), descent (grasp, once the jaws are open), lift (back to
  the pregrasp), per joint present
  (handling) / cut and retract (milling), carry to over the outfeed.
  ``GraspSpec.spacing_m`` carries the chosen jaw distance L; the rail gripper applies
  it before it opens.
- ``feed_speed_scale``: how fast the driver may run a cut path so that the cutter tip
  keeps the plan's feed (times ``feed_scale``, which only the simulated cell sets > 1).
- ``load_log_plan``: a log's stored model and ranked grasps from the job store.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
import structlog
from numpy.typing import NDArray

from cells.log_localiser import CatalogueLog
from common.errors import PlanningError
from drivers.base import JointPath
from states.faults import FaultCause
from states.services import NOTHING_DONE, CellPlan, GraspSpec, MillStep, Segment, Target, WorkDone

log = structlog.get_logger()
FloatArray = NDArray[np.float64]


def _deg(v: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(math.radians(x) for x in v)


@dataclass(frozen=True)
class LogPlannerConfig:
    """Roles, homes, the outfeed, speeds and the grasp of the log planner."""

    handling_role: str = "handling"
    milling_role: str = "milling"
    gripper_role: str = "rail"
    spindle_output: str = "spindle_on"
    handling_home_rad: tuple[float, ...] = _deg((0.0, -90.0, 90.0, 0.0, 90.0, 0.0))
    milling_home_rad: tuple[float, ...] = _deg((0.0, -90.0, 90.0, 0.0, 90.0, 0.0))
    outfeed_top_m: tuple[float, float, float] = (-1.8, 0.0, 0.5)
    floor_z_m: float | None = 0.0  # top of the infeed the logs lie on (None: not checked)
    release_above_m: float = 0.30  # log axis over the outfeed top at release
    carry_above_m: float = 0.60  # the carry's waypoint over the outfeed
    gripper_theta_rad: tuple[float, ...] = (0.0,)  # the rail driver has no θ axis
    open_width_m: float = 0.20
    jaw_clearance_m: float = 0.01  # least gap of the opened jaws to the scene on the way down
    grasp_width_m: float = 0.04
    force_n: float = 600.0
    grip_speed_m_s: float = 0.03
    width_tolerance_m: float = 0.04
    # The jaws close this far above the log axis (along the grasp z): centred on the
    # axis, the fingertips of the simulated gripper reach the infeed under a lying log;
    # over a thin part of a log up to grasp_raise_max_m (planning.log_select).
    grasp_raise_m: float = 0.03
    grasp_raise_max_m: float = 0.045
    approach_speed_scale: float = 0.5
    descend_speed_scale: float = 0.2
    present_speed_scale: float = 0.3  # the log swings 1-2 m: go gently
    tolerance_m: float = 0.002  # milling error allowed per joint
    feed_scale: float = 1.0  # > 1 only in simulation: the cutter runs this much faster
    n_candidates: int = 10
    moead_n_gen: int = 8
    moead_n_partitions: int = 2


def joint_id(joint: Any) -> str:
    """A design joint's id in plans and bookings: ``s<station along the log, m>``."""
    return f"s{joint.s_m:.3f}"


def corners(path_m: FloatArray, q_rad: FloatArray) -> list[FloatArray]:
    """The rows of ``q_rad`` where the tip path ``path_m`` turns (and its ends): the
    driver comes almost to rest at each waypoint, so a straight pass gets only its ends
    and runs joint-interpolated between them."""
    p = np.asarray(path_m, dtype=np.float64)
    q = np.asarray(q_rad, dtype=np.float64)
    if len(p) < 3:
        return list(q)
    d = np.diff(p, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    turn = np.nonzero(np.einsum("ij,ij->i", d[1:], d[:-1]) < 1.0 - 1e-6)[0] + 1
    keep = sorted({0, *turn.tolist(), len(q) - 1})
    return [q[i] for i in keep]


def feed_speed_scale(
    q_path_rad: FloatArray, path_m: FloatArray, feed_m_s: float, vmax_rad_s: FloatArray
) -> float:
    """Velocity scale (0, 1] at which joint-limited motion through ``q_path_rad`` takes as
    long as the tip path ``path_m`` takes at ``feed_m_s``."""
    q = np.asarray(q_path_rad, dtype=np.float64)
    if len(q) < 2:
        return 1.0
    t_feed = float(np.sum(np.linalg.norm(np.diff(path_m, axis=0), axis=1))) / feed_m_s
    t_fast = float(np.sum(np.max(np.abs(np.diff(q, axis=0)) / vmax_rad_s, axis=1)))
    return float(np.clip(t_fast / max(t_feed, 1e-9), 1e-3, 1.0))


class LogPlanStore(Protocol):
    """Where a log's model and ranked grasps are kept (``controller.jobs.JobStore``)."""

    def log_plan(self, log_id: str) -> tuple[str, str] | None:
        """The stored (model JSON, candidates JSON) of ``log_id``, or ``None``."""

    def store_log_plan(self, log_id: str, model_json: str, candidates_json: str) -> None:
        """Keep ``log_id``'s model and candidates."""


def load_log_plan(store: LogPlanStore, log_id: str) -> tuple[Any, tuple[Any, ...]] | None:
    """The stored model and ranked grasps of ``log_id`` (best first), or ``None``."""
    from planning.log_grasp import candidates_from_json
    from planning.log_model import LogModel

    plan = store.log_plan(log_id)
    if plan is None:
        return None
    return LogModel.from_json(plan[0]), candidates_from_json(plan[1])


@dataclass
class _LogPlans:
    model: Any
    candidates: tuple[Any, ...]
    source: str


class LogPlanner:
    """``states.services.Planner`` of the log cell (see the module docstring)."""

    def __init__(
        self,
        config: LogPlannerConfig,
        catalogue: Mapping[str, CatalogueLog],
        store: LogPlanStore | None = None,
        on_plan: Callable[[CellPlan], None] | None = None,
    ) -> None:
        from planning.log_grasp import LogGraspConfig, MillingStation
        from planning.log_select import LogSelectConfig
        from planning.milling import MillingConfig
        from planning.moead import MOEADConfig

        self.config = config
        self._catalogue = dict(catalogue)
        self._store = store
        self._on_plan = on_plan
        station = MillingStation(gripper_theta_options_rad=config.gripper_theta_rad)
        self._grasp_cfg = LogGraspConfig(
            station=station,
            n_candidates=config.n_candidates,
            moead=MOEADConfig(n_gen=config.moead_n_gen, n_partitions=config.moead_n_partitions,
                              n_neighbors=6),
        )  # fmt: skip
        self._select_cfg = LogSelectConfig(
            station=station, open_width_m=config.open_width_m,
            jaw_clearance_m=config.jaw_clearance_m, grasp_raise_m=config.grasp_raise_m,
            grasp_raise_max_m=config.grasp_raise_max_m,
        )  # fmt: skip
        self._mill_cfg = MillingConfig(station=station)
        self._plans: dict[str, _LogPlans] = {}
        self.sources_used: dict[str, str] = {}
        self.source = (
            "planning.log_grasp (stored plans, else MOEA/D on the fly: "
            f"{config.moead_n_gen} generations) + log_select + milling"
        )

    def _log_plans(self, log_id: str) -> _LogPlans:
        if log_id in self._plans:
            return self._plans[log_id]
        from planning.log_grasp import candidates_to_json, plan_log_grasps
        from planning.log_model import log_model_from_mesh

        stored = load_log_plan(self._store, log_id) if self._store is not None else None
        if stored is not None:
            lp = _LogPlans(stored[0], stored[1], "stored")
        else:
            entry = self._catalogue.get(log_id)
            if entry is None:
                raise PlanningError(f"log {log_id!r} is in no catalogue and has no stored plan")
            model = log_model_from_mesh(
                log_id, entry.scanned_mesh, entry.species, entry.design_joints
            )
            cands = plan_log_grasps(model, self._grasp_cfg)
            if self._store is not None:
                self._store.store_log_plan(log_id, model.to_json(), candidates_to_json(cands))
            lp = _LogPlans(model, cands, "on_the_fly")
        self._plans[log_id] = lp
        self.sources_used[log_id] = lp.source
        return lp

    def plan(
        self,
        target: Target,
        q_by_role: Mapping[str, tuple[float, ...]],
        done: WorkDone = NOTHING_DONE,
    ) -> CellPlan:
        """Select a grasp for the log as seen, plan its joints (those not in ``done``: a
        log put back with pockets cut keeps them), build the segments."""
        from planning.log_select import GraspScene, select_log_grasp, upright_variants

        cfg = self.config
        try:
            lp = self._log_plans(target.label)
        except PlanningError as exc:
            return CellPlan(False, FaultCause.IK_UNREACHABLE, f"log grasp: {exc}")
        T_base_log = np.asarray(target.T_base_obj, dtype=np.float64)
        q_hand = q_by_role.get(cfg.handling_role, cfg.handling_home_rad)
        upright = upright_variants(lp.candidates, T_base_log, lp.model, self._grasp_cfg,
                                   self._select_cfg.up_base)  # fmt: skip
        seen_obstacles = target.seen.obstacles_base_m
        obstacles = np.zeros((0, 3)) if seen_obstacles is None else np.asarray(seen_obstacles)
        scene = GraspScene(cfg.floor_z_m, obstacles.reshape(-1, 3))
        sel = select_log_grasp(
            (*lp.candidates, *upright), T_base_log, lp.model,
            self._select_cfg, q_hand, scene=scene,
        )  # fmt: skip
        meta: dict[str, Any] = {"candidates": len(lp.candidates), "plans": lp.source}
        if not sel.ok or sel.candidate is None:
            why = Counter(r for _, r in sel.rejections)
            meta["rejections"] = dict(why)
            told = ", ".join(f"{n} {r}" for r, n in why.most_common()) or "no candidates"
            return CellPlan(False, FaultCause.IK_UNREACHABLE,
                            f"log grasp: {sel.reason} ({told})", meta=meta)  # fmt: skip
        cand = sel.candidate
        rest = self._joints_then_carry(lp.model, cand.T_log_grasp, sel.q_pregrasp_rad,
                                       done.joints, sel.q_grasp_rad)  # fmt: skip
        if isinstance(rest, str):
            return CellPlan(False, FaultCause.IK_UNREACHABLE, rest, meta=meta)
        mills, carry = rest
        return self._cell_plan(target, lp.model, sel, mills, carry, meta)

    def _joints_then_carry(
        self, model: Any, T_log_grasp: FloatArray, q_from: FloatArray,
        done_joints: Collection[str], q_idle: FloatArray,
    ) -> tuple[tuple[Any, ...], list[FloatArray]] | str:  # fmt: skip
        """The milling plans of the joints not in ``done_joints`` (KUKA #1 from
        ``q_from``) and the carry to the outfeed after them (from ``q_idle`` when none is
        left), or why there are none."""
        mills = self._presented_in_turn(model, T_log_grasp, q_from, done_joints)
        bad = [m for m in mills if not m.ok]
        if bad:
            return f"milling: {len(bad)} of {len(mills)} joints unreachable"
        carry = self._carry(mills[-1].q_handling_rad if mills else q_idle)
        if carry is None:
            return "outfeed out of reach"
        return mills, carry

    def _grasp_spec(self, expected_width_m: float, spacing_m: float | None) -> GraspSpec:
        """The rail gripper's grasp: the configured width, force and speed."""
        cfg = self.config
        return GraspSpec(
            gripper_role=cfg.gripper_role,
            open_width_m=cfg.open_width_m,
            grasp_width_m=cfg.grasp_width_m,
            force_n=cfg.force_n,
            speed_m_s=cfg.grip_speed_m_s,
            expected_width_m=expected_width_m,
            width_tolerance_m=cfg.width_tolerance_m,
            spacing_m=spacing_m,
        )

    def _cell_plan(
        self, target: Target, model: Any, sel: Any, mills: Any, carry: list[FloatArray],
        meta: dict[str, Any],
    ) -> CellPlan:  # fmt: skip
        cfg = self.config
        key = target.key
        hr = cfg.handling_role

        def seg(role: str, qs: list[Any], scale: float, label: str) -> Segment:
            wps = tuple(tuple(float(v) for v in q) for q in qs)
            return Segment(role, JointPath(wps, scale, f"{label}:{key}"))

        steps = self._mill_steps(mills, key)
        cut_s = sum(m.cut_time_s for m in mills)
        cand = sel.candidate
        n_stored = int(meta["candidates"])
        label = (f"moead#{sel.index}" if sel.index < n_stored
                 else f"moead#{sel.index - n_stored}:upright")  # fmt: skip
        diam = 2.0 * float(np.mean(model.radius_at(np.array([cand.d_m, cand.d_m + cand.L_m]))))
        grasp = self._grasp_spec(diam, float(np.clip(cand.L_m, 0.2, 1.0)))
        meta.update(
            index=sel.index, upright=sel.index >= n_stored, score=round(cand.score, 4),
            L_m=round(cand.L_m, 4), d_m=round(cand.d_m, 4), theta_rad=round(cand.theta_rad, 4),
            n_joints=len(steps), planned_cut_time_s=round(cut_s, 1), feed_scale=cfg.feed_scale,
        )  # fmt: skip
        hold = {"T_log_grasp": np.asarray(cand.T_log_grasp).tolist(), "grasp_label": label,
                "expected_width_m": diam, "spacing_m": grasp.spacing_m}  # fmt: skip
        plan = CellPlan(
            ok=True,
            grasp_label=label,
            hold=hold,
            approach=(seg(hr, [sel.q_pregrasp_rad], cfg.approach_speed_scale, "pregrasp"),),
            descend=(seg(hr, [sel.q_grasp_rad], cfg.descend_speed_scale, "grasp"),),
            grasp=grasp,
            lift=(seg(hr, [sel.q_pregrasp_rad], cfg.descend_speed_scale, "lift"),),
            mill=tuple(steps),
            carry=(seg(hr, carry, cfg.present_speed_scale, "carry"),),
            release_width_m=cfg.open_width_m,
            meta=meta,
        )  # fmt: skip
        if self._on_plan is not None:
            self._on_plan(plan)
        return plan

    def _mill_steps(self, mills: Any, key: str) -> tuple[MillStep, ...]:
        """One ``MillStep`` per planned joint: present (KUKA #1), cut entry and the cut at
        the feed's speed, retract home (KUKA #2)."""
        from planning.kinematics import KR270

        cfg = self.config
        hr, mr = cfg.handling_role, cfg.milling_role

        def seg(role: str, qs: list[Any], scale: float, label: str) -> Segment:
            wps = tuple(tuple(float(v) for v in q) for q in qs)
            return Segment(role, JointPath(wps, scale, f"{label}:{key}"))

        vmax = np.asarray(KR270.limits.max_speed_rad_s, dtype=np.float64)
        steps = []
        for m in mills:
            feed = m.feed_m_s * cfg.feed_scale
            scale = feed_speed_scale(m.q_milling_rad, m.path_log_m, feed, vmax)
            steps.append(
                MillStep(
                    joint_id=joint_id(m.joint),
                    present=(seg(hr, [m.q_handling_rad], cfg.present_speed_scale, "present"),),
                    cut=(seg(mr, [m.q_milling_rad[0]], cfg.approach_speed_scale, "cut_entry"),
                         seg(mr, corners(m.path_log_m, m.q_milling_rad)[1:], scale, "cut")),
                    retract=(seg(mr, [cfg.milling_home_rad], cfg.approach_speed_scale,
                                 "retract"),),
                    spindle_output=cfg.spindle_output,
                    feed_m_s=m.feed_m_s,
                    tolerance_m=cfg.tolerance_m,
                )
            )  # fmt: skip
        return tuple(steps)

    def _presented_in_turn(
        self, model: Any, T_log_grasp: FloatArray, q_from: FloatArray, done: Collection[str] = ()
    ) -> tuple[Any, ...]:
        """One milling plan per design joint, KUKA #1 presenting them in turn: each joint's
        presentations (yaws) are offered to the milling planner nearest first (KUKA #1's
        joint travel from where it is), and the presenting joints are re-solved on the IK
        branch nearest that pose. The milling planner alone solves each joint from home,
        which can turn the whole arm by 150-240° with the log in the jaws between one
        pocket and the next (and the world's physics lags such moves on a loaded machine)."""
        from common.frames import make_T, rot_z
        from planning.kinematics import KR270
        from planning.milling import plan_joint_milling

        cfg, st, g = self._mill_cfg, self._mill_cfg.station, self._mill_cfg.gripper
        vmax = np.asarray(KR270.limits.max_speed_rad_s, dtype=np.float64)
        T_b1_world = np.linalg.inv(np.asarray(st.T_world_handling_base, dtype=np.float64))

        def flange(T_world_log: FloatArray, theta_rad: float) -> FloatArray:
            T: FloatArray = T_b1_world @ T_world_log @ T_log_grasp @ g.T_grasp_flange(theta_rad)
            return T

        def travel_s(yaw: float, joint: Any, q_prev: FloatArray) -> float:
            T_world_log = (
                st.T_world_station @ make_T(rot_z(yaw), np.zeros(3))
                @ np.linalg.inv(model.T_log_joint(joint))
            )  # fmt: skip
            for theta in st.gripper_theta_options_rad:
                r = KR270.ik(flange(T_world_log, theta), q_prev)
                if r.ok:
                    return float(np.max(np.abs(np.asarray(r.best_rad) - q_prev) / vmax))
            return math.inf

        out, q_prev = [], np.asarray(q_from, dtype=np.float64)
        for joint in model.design_joints:
            if joint_id(joint) in done:
                continue
            travel = {y: travel_s(y, joint, q_prev) for y in st.presentation_yaws_rad}
            yaws = sorted(st.presentation_yaws_rad, key=travel.__getitem__)
            ordered = replace(cfg, station=replace(st, presentation_yaws_rad=tuple(yaws)))
            m = plan_joint_milling(model, joint, T_log_grasp, ordered)
            if m.ok:
                r = KR270.ik(flange(m.T_world_log, m.gripper_theta_rad), q_prev)
                if r.ok:
                    q = np.asarray(r.best_rad, dtype=np.float64)
                    q.setflags(write=False)
                    m = replace(m, q_handling_rad=q)
                q_prev = np.asarray(m.q_handling_rad, dtype=np.float64)
            out.append(m)
        return tuple(out)

    def _carry(self, q_from: FloatArray) -> list[FloatArray] | None:
        """Flange joints over the outfeed (log axis along the outfeed's long side, y)."""
        from planning.kinematics import KR270

        cfg = self.config
        T_gf = self._select_cfg.gripper.T_grasp_flange(0.0)
        out = []
        q_ref = np.asarray(q_from, dtype=np.float64)
        R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        for above in (cfg.carry_above_m, cfg.release_above_m):
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = np.asarray(cfg.outfeed_top_m) + np.array([0.0, 0.0, above])
            r = KR270.ik(T @ T_gf, q_ref)
            if not r.ok:
                return None
            q_ref = np.asarray(r.best_rad)
            out.append(q_ref)
        return out

    def resume_transfer(
        self,
        label: str,
        q_by_role: Mapping[str, tuple[float, ...]],
        done: WorkDone = NOTHING_DONE,
    ) -> CellPlan:
        """The rest of a log held at start-up: the joints not in ``done``, planned from
        the grasp kept in ``done.grasp`` (where the log sits in the jaws) and KUKA #1's
        joints now, then the carry to the outfeed. No kept grasp: no plan."""
        cfg = self.config
        T = done.grasp.get("T_log_grasp")
        if T is None:
            return CellPlan(False, FaultCause.IK_UNREACHABLE,
                            f"{label}: held at start-up, but no grasp of it was kept")  # fmt: skip
        try:
            lp = self._log_plans(label)
            T_log_grasp = np.asarray(T, dtype=np.float64).reshape(4, 4)
        except (PlanningError, ValueError) as exc:
            return CellPlan(False, FaultCause.IK_UNREACHABLE, f"resume {label}: {exc}")
        q_hand = np.asarray(q_by_role.get(cfg.handling_role, cfg.handling_home_rad))
        rest = self._joints_then_carry(lp.model, T_log_grasp, q_hand, done.joints, q_hand)
        if isinstance(rest, str):
            return CellPlan(False, FaultCause.IK_UNREACHABLE, f"resume {label}: {rest}")
        mills, carry = rest
        wps = tuple(tuple(float(v) for v in q) for q in carry)
        carry_seg = Segment(cfg.handling_role,
                            JointPath(wps, cfg.present_speed_scale, f"carry:{label}"))  # fmt: skip
        grasp = self._grasp_spec(float(done.grasp.get("expected_width_m", 0.0)),
                                 float(done.grasp.get("spacing_m", 0.0)) or None)  # fmt: skip
        return CellPlan(
            ok=True,
            grasp_label="resumed",
            grasp=grasp,
            mill=self._mill_steps(mills, label),
            carry=(carry_seg,),
            release_width_m=cfg.open_width_m,
            hold=dict(done.grasp),
            meta={"n_joints": len(mills)},
        )

    def grasp_blocked(self, target: Target) -> str:
        """Never here: ``plan`` itself drops the grasps whose jaws meet a neighbour."""
        return ""

    def blocked_points(self, target: Target) -> int | None:
        """None met (``grasp_blocked``)."""
        return 0

    def drops_into(
        self,
        label: str,
        role: str,
        q_rad: tuple[float, ...],
        qd_rad_s: tuple[float, ...] | None = None,
        centre_tcp_m: tuple[float, float, float] | None = None,
        ends_tcp_m: Sequence[tuple[float, float, float]] = (),
    ) -> bool:
        """Never: a log that leaves the jaws on its way to the outfeed is not delivered."""
        return False

    def retreat(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """No straight retreat is planned for the KUKAs: recovery goes home directly."""
        return ()

    def home(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """One joint move to ``role``'s home; nothing when already there (a zero-length
        move trips ruckig inside the RSI responder)."""
        cfg = self.config
        q = cfg.milling_home_rad if role == cfg.milling_role else cfg.handling_home_rad
        if len(q_rad) == len(q) and np.max(np.abs(np.subtract(q_rad, q))) < 1e-3:
            return ()
        return (Segment(role, JointPath((tuple(q),), cfg.present_speed_scale, "home")),)
