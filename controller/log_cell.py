"""The log cell's perception and planning services (paper 000) behind the state Protocols.

- ``LogLocaliser``: the instance masks of a frame and its *measured* depth, registered
  against each log's scanned mesh (``perception.localize.localize_log``) → one
  ``Target`` per log (key = instance id, label = log id, ``T_base_obj = T_base_log``).
  Which log an instance is comes from the catalogue (the simulated scene regenerated
  from ``[sim]``: instance id → the log's seed → ``generate_log(seed)``), exactly the
  scan a real cell would have; the pose comes only from the registration. A poor fit
  is left out (and reported in the percept's ``detail``).
- ``LogPlanner``: the log's ranked grasp candidates from the job store (``cellctl plan
  logs``) or, when absent, from a small on-the-fly MOEA/D run (stored for the next
  attempt); ``planning.log_select.select_log_grasp`` for the log as seen, then
  ``planning.milling.plan_log_milling``. The plan: handling robot approach (pregrasp,
  grasp), lift (back to the pregrasp), per joint present (handling) / cut and retract
  (milling), carry to over the outfeed. ``GraspSpec.spacing_m`` carries the chosen jaw
  distance L; the rail gripper applies it before it opens.
- ``feed_speed_scale``: how fast the driver may run a cut path so that the cutter tip
  keeps the plan's feed (times ``feed_scale``, which only the simulated cell sets > 1).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import PlanningError
from drivers.base import JointPath, RGBDFrame
from states.faults import FaultCause
from states.services import CellPlan, GraspSpec, MillStep, Segment, Target

log = structlog.get_logger()
FloatArray = NDArray[np.float64]


# ------------------------------------------------------------------------------ perception


@dataclass(frozen=True)
class CatalogueLog:
    """A log the cell may see: its id, scanned mesh, species and design joints."""

    log_id: str
    scanned_mesh: Any
    species: Any
    design_joints: tuple[Any, ...]


def sim_instances(cfg: Any) -> dict[int, CatalogueLog]:
    """Instance id → catalogue log of the simulated scene of ``cfg`` (as the host builds it)."""
    from drivers.sim.logs import generate_log
    from drivers.sim.scenes import ObjectKind, default_config, generate_scene

    n = max(int(cfg.sim.n_objects), 1)
    scfg = replace(default_config("logs"), logs=(n, n))
    spec = generate_scene("logs", cfg.sim.scenario, cfg.sim.seed, scfg)
    out: dict[int, CatalogueLog] = {}
    for obj in spec.objects:
        if obj.kind is ObjectKind.LOG:
            g = generate_log(obj.seed)
            out[obj.instance_id] = CatalogueLog(
                g.log_id, g.scanned_mesh, g.species, tuple(g.design_joints)
            )
    return out


class LogLocaliser:
    """``CellPerception``'s log localiser: masks + depth + scanned mesh → targets."""

    def __init__(self, catalogue: Mapping[int, CatalogueLog], model_points: int = 6000) -> None:
        self._catalogue = dict(catalogue)
        self._n = model_points
        self._models: dict[int, Any] = {}
        self.last_detail = ""

    def _model(self, iid: int) -> Any:
        from perception.registration import ModelCloud

        if iid not in self._models:
            self._models[iid] = ModelCloud.from_mesh(
                self._catalogue[iid].scanned_mesh, self._n, seed=iid
            )
        return self._models[iid]

    def __call__(self, frame: RGBDFrame, T_base_cam: FloatArray) -> tuple[list[Target], str]:
        """Targets of the well-fitted logs and a note of the poor fits ("" when none)."""
        from perception.localize import localize_log

        inst = frame.instance_mask
        if inst is None:
            raise PlanningError("log perception needs a camera that renders instance masks")
        targets, poor = [], []
        for iid in sorted(int(v) for v in np.unique(inst) if int(v) in self._catalogue):
            entry = self._catalogue[iid]
            loc = localize_log(
                inst == iid, frame.depth_m, frame.intrinsics, T_base_cam, self._model(iid),
                entry.log_id,
            )  # fmt: skip
            if not loc.quality_ok:
                poor.append(f"{entry.log_id}: {loc.reason}")
                continue
            ext = self._model(iid).extent_m
            targets.append(
                Target(
                    key=str(iid),
                    label=entry.log_id,
                    score=float(loc.fitness),
                    T_base_obj=np.asarray(loc.T_base_log, dtype=np.float64),
                    extent_m=(float(ext[0]), float(ext[1]), float(ext[2])),
                    data={"rmse_m": float(loc.rmse_m), "n_points": int(loc.n_points)},
                )
            )
        self.last_detail = "; ".join(poor)
        return targets, self.last_detail


# -------------------------------------------------------------------------------- planning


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
    release_above_m: float = 0.30  # log axis over the outfeed top at release
    carry_above_m: float = 0.60  # the carry's waypoint over the outfeed
    gripper_theta_rad: tuple[float, ...] = (0.0,)  # the rail driver has no θ axis
    open_width_m: float = 0.20
    grasp_width_m: float = 0.04
    force_n: float = 600.0
    grip_speed_m_s: float = 0.03
    width_tolerance_m: float = 0.04
    # The jaws close this far above the log axis (along the grasp z): centred on the
    # axis, the fingertips of the simulated gripper reach the infeed under a lying log.
    grasp_raise_m: float = 0.03
    approach_speed_scale: float = 0.5
    descend_speed_scale: float = 0.2
    present_speed_scale: float = 0.3  # the log swings 1-2 m: go gently
    tolerance_m: float = 0.002  # milling error allowed per joint
    feed_scale: float = 1.0  # > 1 only in simulation: the cutter runs this much faster
    n_candidates: int = 10
    moead_n_gen: int = 8
    moead_n_partitions: int = 2


def _raised(cands: tuple[Any, ...], dz_m: float) -> tuple[Any, ...]:
    """The candidates with their grasp frames moved ``dz_m`` along their own z."""
    if dz_m == 0.0:
        return cands
    T_up = np.eye(4)
    T_up[2, 3] = dz_m
    return tuple(replace(c, T_log_grasp=np.asarray(c.T_log_grasp) @ T_up) for c in cands)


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
        store: Any = None,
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
        self._select_cfg = LogSelectConfig(station=station)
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
        from controller.plan_logs import load_log_plan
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

    def plan(self, target: Target, q_by_role: Mapping[str, tuple[float, ...]]) -> CellPlan:
        """Select a grasp for the log as seen, plan its joints, build the segments."""
        from planning.log_select import select_log_grasp
        from planning.milling import plan_log_milling

        cfg = self.config
        try:
            lp = self._log_plans(target.label)
        except PlanningError as exc:
            return CellPlan(False, FaultCause.IK_UNREACHABLE, f"log grasp: {exc}")
        T_base_log = np.asarray(target.T_base_obj, dtype=np.float64)
        q_hand = q_by_role.get(cfg.handling_role, cfg.handling_home_rad)
        sel = select_log_grasp(
            _raised(lp.candidates, cfg.grasp_raise_m), T_base_log, lp.model,
            self._select_cfg, q_hand,
        )  # fmt: skip
        meta: dict[str, Any] = {"candidates": len(lp.candidates), "plans": lp.source}
        if not sel.ok or sel.candidate is None:
            meta["rejections"] = [list(r) for r in sel.rejections[:10]]
            return CellPlan(False, FaultCause.IK_UNREACHABLE, f"log grasp: {sel.reason}",
                            meta=meta)  # fmt: skip
        cand = sel.candidate
        mills = plan_log_milling(lp.model, cand.T_log_grasp, self._mill_cfg)
        bad = [m for m in mills if not m.ok]
        if bad:
            return CellPlan(
                False, FaultCause.IK_UNREACHABLE,
                f"milling: {len(bad)} of {len(mills)} joints unreachable", meta=meta,
            )  # fmt: skip
        carry = self._carry(mills[-1].q_handling_rad if mills else sel.q_grasp_rad)
        if carry is None:
            return CellPlan(False, FaultCause.IK_UNREACHABLE, "outfeed out of reach", meta=meta)
        return self._cell_plan(target, lp.model, sel, mills, carry, meta)

    def _cell_plan(
        self, target: Target, model: Any, sel: Any, mills: Any, carry: list[FloatArray],
        meta: dict[str, Any],
    ) -> CellPlan:  # fmt: skip
        from planning.kinematics import KR270

        cfg = self.config
        key = target.key
        hr, mr = cfg.handling_role, cfg.milling_role

        def seg(role: str, qs: list[Any], scale: float, label: str) -> Segment:
            wps = tuple(tuple(float(v) for v in q) for q in qs)
            return Segment(role, JointPath(wps, scale, f"{label}:{key}"))

        vmax = np.asarray(KR270.limits.max_speed_rad_s, dtype=np.float64)
        steps = []
        cut_s = 0.0
        for m in mills:
            jid = f"s{m.joint.s_m:.3f}"
            feed = m.feed_m_s * cfg.feed_scale
            scale = feed_speed_scale(m.q_milling_rad, m.path_log_m, feed, vmax)
            cut_s += m.cut_time_s
            steps.append(
                MillStep(
                    joint_id=jid,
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
        cand = sel.candidate
        diam = 2.0 * float(np.mean(model.radius_at(np.array([cand.d_m, cand.d_m + cand.L_m]))))
        grasp = GraspSpec(
            gripper_role=cfg.gripper_role,
            open_width_m=cfg.open_width_m,
            grasp_width_m=cfg.grasp_width_m,
            force_n=cfg.force_n,
            speed_m_s=cfg.grip_speed_m_s,
            expected_width_m=diam,
            width_tolerance_m=cfg.width_tolerance_m,
            spacing_m=float(np.clip(cand.L_m, 0.2, 1.0)),
        )
        meta.update(
            index=sel.index, score=round(cand.score, 4), L_m=round(cand.L_m, 4),
            d_m=round(cand.d_m, 4), theta_rad=round(cand.theta_rad, 4),
            n_joints=len(steps), planned_cut_time_s=round(cut_s, 1), feed_scale=cfg.feed_scale,
        )  # fmt: skip
        plan = CellPlan(
            ok=True,
            grasp_label=f"moead#{sel.index}",
            approach=(seg(hr, [sel.q_pregrasp_rad], cfg.approach_speed_scale, "pregrasp"),
                      seg(hr, [sel.q_grasp_rad], cfg.descend_speed_scale, "grasp")),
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
