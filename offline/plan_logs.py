"""``cellctl plan logs``: optimise the grasps of every log ahead of production.

Paper 000 plans each log's grasp before fabrication, from its scan. This command builds
each log's ``planning.log_model.LogModel`` from its scanned mesh, runs the MOEA/D grasp
optimisation (``planning.log_grasp.plan_log_grasps``) with a progress bar, and stores
the serialised model and the ranked candidates in the run's job store, keyed by
``log_id`` (``JobStore.store_log_plan``). Logs that already have a plan are skipped
unless ``--all``.

Where the logs come from (the *catalogue*):

- simulation (default, or ``--sim``): the logs of the scene the sim cell builds from
  ``[sim]`` — ``drivers.sim.scenes.generate_scene("logs", sim.scenario, seed)`` with
  ``sim.n_objects`` logs, as ``drivers.sim.host`` does; each scene object's ``seed``
  regenerates its log (``drivers.sim.logs.generate_log``), whose ``scanned_mesh`` is
  what planning reads;
- a real cell (``--scans-dir DIR``): one mesh per log (``<log_id>.ply|.stl|.obj|.off|
  .glb``, metres, log frame: x along the log from its first end) and
  ``design_joints.json``::

      {"<log_id>": {"species": "spruce",
                    "joints": [{"s_m": 0.4, "angle_rad": 0.0, "depth_m": 0.04,
                                "width_m": 0.1, "length_m": 0.15}, ...]}, ...}

  ``species`` is a name of ``planning.log_model.SPECIES`` or a table with the
  ``Species`` fields.

Config: ``[planning.log_grasp]`` (``weights``, ``n_candidates``, ``check_reach``) and
``[planning.log_grasp.moead]`` (the ``planning.moead.MOEADConfig`` fields), all optional.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import structlog

from cells.log_localiser import LogSource
from common.errors import ConfigError, PlanningError
from common.progress import progress_bar
from controller.config import CellConfig, load_section
from controller.jobs import JobStore
from planning.log_grasp import (
    N_OBJ,
    LogGraspConfig,
    candidates_to_json,
    plan_log_grasps,
)
from planning.log_model import (
    MAX_JOINT_DEPTH_M,
    SPECIES,
    HalfLapJoint,
    LogModel,
    Species,
    log_model_from_mesh,
)
from planning.moead import MOEADConfig, Progress, VectorisedMOEAD

log = structlog.get_logger()

DESIGN_FILE = "design_joints.json"
MESH_SUFFIXES = (".ply", ".stl", ".obj", ".off", ".glb")
_MAX_LOG_EXTENT_M = 20.0  # a scan larger than this is in millimetres


# --- config -------------------------------------------------------------------------------


@dataclass(frozen=True)
class LogGraspSection:
    """``[planning.log_grasp]``: ranking weights ω1…ω6, candidates kept, reach check, MOEA/D."""

    weights: tuple[float, ...] = (1.0,) * N_OBJ
    n_candidates: int = field(default=10, metadata={"min": 1, "max": 1000})
    check_reach: bool = True
    moead: MOEADConfig = field(default_factory=MOEADConfig)

    def __post_init__(self) -> None:
        if len(self.weights) != N_OBJ or any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
            raise ValueError(f"weights: {N_OBJ} non-negative numbers, not all zero")

    def grasp_config(self) -> LogGraspConfig:
        """The optimiser's config (gripper, station and loads at their defaults)."""
        w = self.weights
        return LogGraspConfig(
            weights=(w[0], w[1], w[2], w[3], w[4], w[5]),
            moead=self.moead,
            n_candidates=self.n_candidates,
            check_reach=self.check_reach,
        )


def log_grasp_config(cfg: CellConfig) -> LogGraspConfig:
    """``[planning.log_grasp]`` of ``cfg`` (defaults when absent); ``ConfigError`` if bad."""
    sec = load_section(cfg, "planning", LogGraspSection, "log_grasp") or LogGraspSection()
    m = sec.moead
    file = s.file if (s := cfg.section("planning")) is not None else cfg.source_file
    for name in ("n_gen", "n_partitions", "n_neighbors", "max_replacements"):
        if getattr(m, name) < 1:
            raise ConfigError(file, f"planning.log_grasp.moead.{name}", "expected ≥ 1")
    try:
        VectorisedMOEAD(N_OBJ, m)
    except PlanningError as exc:
        raise ConfigError(file, "planning.log_grasp.moead", str(exc)) from None
    return sec.grasp_config()


# --- catalogues ---------------------------------------------------------------------------


def _species(value: Any, file: str, key: str) -> Species:
    if isinstance(value, str):
        if value not in SPECIES:
            raise ConfigError(file, key, f"one of {', '.join(sorted(SPECIES))}, got {value!r}")
        return SPECIES[value]
    if isinstance(value, dict):
        try:
            return Species(**value)
        except TypeError as exc:
            raise ConfigError(
                file, key, f"a species table with the Species fields ({exc})"
            ) from None
    raise ConfigError(file, key, "a species name or table")


def _joints(value: Any, file: str, key: str) -> tuple[HalfLapJoint, ...]:
    if not isinstance(value, list):
        raise ConfigError(file, key, "a list of half-lap joints")
    out = []
    for i, j in enumerate(value):
        try:
            joint = HalfLapJoint.from_dict(j)
        except (KeyError, TypeError, ValueError):
            fields = ", ".join(HalfLapJoint.__dataclass_fields__)
            raise ConfigError(file, f"{key}[{i}]", f"a joint with {fields} (SI)") from None
        if not 0.0 < joint.depth_m <= MAX_JOINT_DEPTH_M:
            raise ConfigError(file, f"{key}[{i}].depth_m", f"in (0, {MAX_JOINT_DEPTH_M}] m")
        out.append(joint)
    return tuple(out)


def _load_scan(path: Path) -> Any:
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many types on a bad file
        raise ConfigError(str(path), "", f"not a mesh trimesh can read ({exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) < 100:
        raise ConfigError(str(path), "", "a scanned log mesh with at least 100 vertices")
    extent = float(max(mesh.extents))
    if extent > _MAX_LOG_EXTENT_M:
        raise ConfigError(str(path), "", f"a mesh in metres; it is {extent:.0f} long (mm?)")
    return mesh


def scans_catalogue(directory: Path) -> list[LogSource]:
    """The logs of a scans directory (one mesh per log + ``design_joints.json``)."""
    if not directory.is_dir():
        raise ConfigError(str(directory), "--scans-dir", "a directory of scanned log meshes")
    meshes = sorted(p for p in directory.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not meshes:
        raise ConfigError(
            str(directory), "--scans-dir", f"one mesh per log ({', '.join(MESH_SUFFIXES)})"
        )
    design_path = directory / DESIGN_FILE
    file = str(design_path)
    try:
        design = json.loads(design_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(file, "", "file not found (design joints and species per log)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(file, "", f"not readable JSON ({exc})") from None
    if not isinstance(design, dict):
        raise ConfigError(file, "", "an object {log_id: {species, joints}}")
    ids = [p.stem for p in meshes]
    if len(set(ids)) != len(ids):
        raise ConfigError(str(directory), "--scans-dir", "one mesh per log id (duplicate names)")
    out: list[LogSource] = []
    for path in meshes:
        log_id = path.stem
        entry = design.get(log_id)
        if not isinstance(entry, dict):
            raise ConfigError(file, log_id, f"species and joints of the scanned log {path.name}")
        species = _species(entry.get("species"), file, f"{log_id}.species")
        joints = _joints(entry.get("joints", []), file, f"{log_id}.joints")

        def build(
            path: Path = path,
            log_id: str = log_id,
            species: Species = species,
            joints: tuple[HalfLapJoint, ...] = joints,
        ) -> LogModel:
            return log_model_from_mesh(log_id, _load_scan(path), species, joints)

        out.append(LogSource(log_id, str(path), build))
    return out


# --- planning -----------------------------------------------------------------------------


@dataclass(frozen=True)
class LogPlanRow:
    """What happened to one log."""

    log_id: str
    status: Literal["planned", "skipped", "failed"]
    duration_s: float = 0.0
    n_candidates: int = 0
    n_feasible: int = 0
    best_score: float | None = None
    reason: str = ""


@dataclass(frozen=True)
class PlanLogsResult:
    """Every log of one ``plan logs`` run."""

    source: str
    run_dir: Path
    rows: tuple[LogPlanRow, ...]

    @property
    def ok(self) -> bool:
        """No log failed."""
        return all(r.status != "failed" for r in self.rows)

    def count(self, status: str) -> int:
        """Number of rows with ``status``."""
        return sum(r.status == status for r in self.rows)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        planned = [r.duration_s for r in self.rows if r.status == "planned"]
        return {
            "source": self.source,
            "run_dir": str(self.run_dir),
            "planned": self.count("planned"),
            "skipped": self.count("skipped"),
            "failed": self.count("failed"),
            "mean_s_per_log": sum(planned) / len(planned) if planned else None,
            "logs": [r.__dict__ for r in self.rows],
        }

    def text(self) -> str:
        """One line per log and a summary."""
        lines = [f"logs from {self.source}; plans in {self.run_dir / JobStore.FILE_NAME}"]
        for r in self.rows:
            if r.status == "planned":
                best = f"{r.best_score:.4f}" if r.best_score is not None else "-"
                lines.append(
                    f"  {r.log_id:<28} planned  {r.duration_s:7.2f} s  {r.n_candidates:3d} "
                    f"candidates ({r.n_feasible} feasible)  best score {best}"
                )
            else:
                lines.append(f"  {r.log_id:<28} {r.status:<8} {r.reason}")
        d = self.as_dict()
        mean = f"{d['mean_s_per_log']:.2f} s per log" if d["mean_s_per_log"] is not None else ""
        lines.append(
            f"planned {d['planned']}  skipped {d['skipped']}  failed {d['failed']}  {mean}".rstrip()
        )
        return "\n".join(lines)


ProgressFactory = Callable[[str, int], tuple[Progress, Callable[[], None]]]


class OneBar:
    """One progress bar over every log's generations (``ProgressFactory``): total and ETA
    cover the whole catalogue, not one log at a time."""

    def __init__(self, n_logs: int, n_gen: int, enabled: bool = True) -> None:
        self.n_gen = n_gen
        self.bar = progress_bar(n_logs * n_gen, "plan logs", "gen", enabled=enabled)
        self._base = 0

    def __call__(self, log_id: str, n_gen: int) -> tuple[Progress, Callable[[], None]]:
        """The update callback of one log and what to call when it ends."""
        base = self._base
        self.bar.set_description(f"plan logs ({log_id})")

        def update(gen: int, total: int) -> None:
            self.bar.update(base + min(gen, self.n_gen) - self.bar.n)

        def close() -> None:
            self._base = base + self.n_gen
            self.bar.update(self._base - self.bar.n)

        return update, close

    def close(self) -> None:
        """Close the bar."""
        self.bar.close()


def plan_logs(
    sources: list[LogSource],
    store: JobStore,
    config: LogGraspConfig,
    replan_all: bool = False,
    progress: ProgressFactory | None = None,
) -> tuple[LogPlanRow, ...]:
    """Plan every log of ``sources`` not yet in ``store`` (all with ``replan_all``)."""
    done = set(store.log_plans())
    rows: list[LogPlanRow] = []
    for src in sources:
        if src.log_id in done and not replan_all:
            rows.append(
                LogPlanRow(src.log_id, "skipped", reason="already planned (--all re-plans)")
            )
            continue
        t0 = time.perf_counter()
        update, close = progress(src.log_id, config.moead.n_gen) if progress else (None, None)
        try:
            model = src.build_model()
            cands = plan_log_grasps(model, config, progress=update)
        except PlanningError as exc:
            log.warning("log_plan_failed", log_id=src.log_id, reason=str(exc))
            rows.append(LogPlanRow(src.log_id, "failed", time.perf_counter() - t0, reason=str(exc)))
            continue
        finally:
            if close is not None:
                close()
        if model.log_id != src.log_id:
            raise PlanningError(f"catalogue says {src.log_id}, the model says {model.log_id}")
        store.store_log_plan(src.log_id, model.to_json(), candidates_to_json(cands))
        dt = time.perf_counter() - t0
        n_feasible = sum(c.feasible for c in cands)
        log.info(
            "log_plan_stored",
            log_id=src.log_id,
            n_candidates=len(cands),
            n_feasible=n_feasible,
            duration_s=round(dt, 3),
        )
        best = cands[0].score if cands else None
        rows.append(LogPlanRow(src.log_id, "planned", dt, len(cands), n_feasible, best))
    return tuple(rows)


def plan_logs_main(
    cfg: CellConfig,
    *,
    run_dir: Path | None = None,
    scans_dir: Path | None = None,
    replan_all: bool = False,
    max_logs: int | None = None,
    seed: int | None = None,
    progress: bool = True,
    sim_sources: Callable[[CellConfig, int | None], list[LogSource]] | None = None,
) -> PlanLogsResult:
    """``cellctl plan logs``: catalogue, optimise, store; one row per log.

    ``sim_sources``: the simulated catalogue (``controller.simwiring.sim_catalogue``),
    which the command line hands in; without it a catalogue needs ``scans_dir``."""
    if cfg.cell.kind != "logs":
        raise ConfigError(cfg.source_file, "cell.kind", "'logs': plan logs is for the log cell")
    grasp_cfg = log_grasp_config(cfg)
    if scans_dir is not None:
        if seed is not None:
            raise ConfigError(str(scans_dir), "--seed", "only for the simulated catalogue")
        sources, what = scans_catalogue(scans_dir), f"scans in {scans_dir}"
    elif sim_sources is None:
        raise ConfigError(cfg.source_file, "--scans-dir", "a directory of scanned logs")
    else:
        sources = sim_sources(cfg, seed)
        s = cfg.sim.seed if seed is None else seed
        what = f"the simulated scene (seed {s}, scenario {cfg.sim.scenario})"
    sources = sources[:max_logs] if max_logs is not None else sources
    where = run_dir or cfg.run.run_dir
    with JobStore(where) as store:
        done = set() if replan_all else set(store.log_plans())
        todo = sum(1 for s in sources if s.log_id not in done)
        bar = OneBar(todo, grasp_cfg.moead.n_gen, enabled=progress)
        try:
            rows = plan_logs(sources, store, grasp_cfg, replan_all, bar)
        finally:
            bar.close()
    return PlanLogsResult(what, where, rows)
