"""Wiring a run: the ``Services`` the states are handed, from the config.

- ``Wiring``: the services of one run and what to release at its end.
- ``build_real_services``: a real tool cell — ``cells.devices.CellDevices`` at the
  configured addresses, ``model`` perception on the RealSense, the tool planner with the
  ``[[layout.bins]]`` of the config.
- ``build_fake_services``: the in-process fakes of ``cells.fakes`` (``sim.backend =
  "fakes"``), for the states' own tests.
- Helpers both wirings share (the calibration's ``T_base_cam``, the device entries, the
  shipped detector, the tool planner's config, the tool cell's ``Services``).

The emulated cell is wired by ``controller.simwiring``, the one door to ``drivers.sim``;
nothing here imports the simulator.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np
from numpy.typing import NDArray

from cells.devices import CellDevices, DeviceEntry, parse_entries
from cells.fakes import (
    SPECS,
    CrashPlan,
    FakeDevices,
    FakeMilling,
    FakePerception,
    FakePlanner,
    FakeWorld,
    FaultInjector,
)
from common.errors import CellError, ConfigError, DriverError
from controller.config import CellConfig
from states.services import LoadCheck, RecoveryPolicy, Services

if TYPE_CHECKING:
    from cells.perception import CellPerception, ToolPerceptionConfig
    from cells.tool_planner import ToolPlanner, ToolPlannerConfig
    from perception.heap import TrayWalls
    from perception.infer import Detector

# The model each cell loads when ``perception.weights`` is not set.
SHIPPED_WEIGHTS = {"tools": "ra-yolo-n-seg-tools.pt", "logs": "ra-yolo-n-seg-logs.pt"}
WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "perception" / "weights"


@dataclass
class Wiring:
    """The services of one run and what to release at the end."""

    services: Services
    sources: dict[str, str]
    closers: list[Callable[[], None]] = field(default_factory=list)
    injector: FaultInjector | None = None


WiringFactory = Callable[[CellConfig, Path, int | None], Wiring]


def policy(cfg: CellConfig) -> RecoveryPolicy:
    """The recovery policy table and attempt budget of ``cfg``."""
    return RecoveryPolicy(
        actions=cfg.recovery.policy,
        max_attempts_per_job=cfg.run.max_attempts_per_job,
        on_budget_spent=cfg.recovery.on_budget_spent,
    )


class _NotWired:
    """Stands for the job book until ``run_cell`` plugs the real one in."""

    def __getattr__(self, name: str) -> NoReturn:
        raise CellError(f"job book used before the run wired it ({name})")


NOT_WIRED: Any = _NotWired()


def build_fake_services(cfg: CellConfig, run_dir: Path, max_jobs: int | None) -> Wiring:
    """Services over the in-process fakes (``sim.backend = "fakes"``)."""
    cell = cfg.cell.kind
    faults = FaultInjector(
        cfg.sim.fault_rate, cfg.sim.seed * 7919 + os.getpid(), CrashPlan(run_dir)
    )
    world = FakeWorld(run_dir, cell, cfg.sim.n_objects, cfg.sim.seed)
    devices = FakeDevices(cell, world, cfg.sim.motion_time_s, faults)
    spec = SPECS[cell]
    services = Services(
        devices=devices,
        perception=FakePerception(world, devices.cam, faults),
        planner=FakePlanner(cell, faults),
        jobs=NOT_WIRED,
        policy=policy(cfg),
        arm_roles=spec.arm_roles,
        gripper_role=spec.gripper_role,
        milling=FakeMilling(faults) if cell == "logs" else None,
        hold_s=cfg.run.hold_s,
        max_jobs=max_jobs,
    )
    return Wiring(
        services,
        {"devices": "in-process fakes", "perception": "fake", "planning": "fake"},
        [devices.close_all],
        faults,
    )


def raw_section(cfg: CellConfig, name: str) -> tuple[Mapping[str, Any], str]:
    """The raw table ``[name]`` of ``cfg`` and the file it came from (empty if absent)."""
    sec = cfg.section(name)
    if sec is None:
        return {}, cfg.source_file
    return sec.data, sec.file


def T_base_cam_from(cfg: CellConfig) -> NDArray[np.float64]:
    """``[calibration].T_base_cam`` as a 4x4 array."""
    data, file = raw_section(cfg, "calibration")
    cal = data.get("calibration", data)
    try:
        T = np.asarray(cal["T_base_cam"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise ConfigError(file, "calibration.T_base_cam", "a 4x4 list of rows") from None
    if T.shape != (4, 4):
        raise ConfigError(file, "calibration.T_base_cam", "a 4x4 list of rows")
    return T


def device_entries(cfg: CellConfig) -> list[DeviceEntry]:
    """The ``[devices.*]`` tables of ``cfg``; ``ConfigError`` when there are none."""
    data, file = raw_section(cfg, "devices")
    if not data:
        raise ConfigError(cfg.source_file, "devices", "at least one [devices.<name>] table")
    return parse_entries(data, file)


def robots_table(cfg: CellConfig) -> Mapping[str, Any]:
    """The ``[robots.*]`` tables of ``cfg``."""
    data, _ = raw_section(cfg, "robots")
    return data


def load_detector(cfg: CellConfig, run_dir: Path | None = None) -> Detector:
    """``perception.infer.Detector`` from ``perception.weights`` (or the cell's shipped
    model in ``perception/weights/``); ``ConfigError`` when there is none.

    ``perception.runtime = "onnx"`` runs the network in ONNX Runtime: from
    ``perception.onnx`` (checked against ``perception.weights`` when both are set), else
    from the weights' export in ``run_dir/onnx/`` (default ``run.run_dir``), made on
    first use; the .pt stays the source of truth and nothing is downloaded.
    """
    p = cfg.perception
    path = p.weights
    if path is None:
        path = WEIGHTS_DIR / SHIPPED_WEIGHTS[cfg.cell.kind]
    if path is None or not Path(path).exists():
        raise ConfigError(
            cfg.source_file, "perception.weights",
            "a weights file (none given and none shipped in perception/weights/)",
        )  # fmt: skip
    if p.runtime == "torch":
        from perception.infer import Detector

        return Detector.load(Path(path), threads=p.threads, flip_tta=p.flip_tta)
    from perception.onnxrt import cached_export, file_sha256, load_onnx_detector

    if p.onnx is not None:
        if not Path(p.onnx).is_file():
            raise ConfigError(
                cfg.source_file, "perception.onnx",
                f"an ONNX file from `cellctl export --weights W --format onnx` "
                f"(not found: {p.onnx})",
            )  # fmt: skip
        expect = file_sha256(Path(path)) if p.weights is not None else None
        return load_onnx_detector(Path(p.onnx), threads=p.threads, expect_sha256=expect,
                                  flip_tta=p.flip_tta)  # fmt: skip
    cache = (run_dir if run_dir is not None else cfg.run.run_dir) / "onnx"
    return load_onnx_detector(cached_export(Path(path), cache), threads=p.threads,
                              flip_tta=p.flip_tta)  # fmt: skip


def perception_source(cfg: CellConfig) -> str:
    """The configured source; ``fake`` means ground truth on the emulated cell."""
    src = cfg.perception.source
    return "ground_truth" if src == "fake" else src


def _bin_tops(cfg: CellConfig) -> dict[str, tuple[float, float, float]]:
    """Class → the top centre of its bin (base frame, m), from ``[[layout.bins]]``."""
    data, file = raw_section(cfg, "layout")
    bins = data.get("bins")
    if not isinstance(bins, list) or not bins:
        raise ConfigError(file, "layout.bins", "one [[layout.bins]] table per tool class")
    out: dict[str, tuple[float, float, float]] = {}
    for i, b in enumerate(bins):
        key = f"layout.bins[{i}]"
        try:
            name = str(b["class_name"])
            x, y, z = (float(v) for v in b["pose"]["xyz_m"])
            height = float(b["size_m"][2])
        except (KeyError, TypeError, ValueError, IndexError):
            raise ConfigError(
                file, key, "class_name, size_m = [l, w, h] and pose = { xyz_m = [x, y, z] }"
            ) from None
        out[name] = (x, y, z + height)
    return out


def bed_tray(cfg: CellConfig) -> TrayWalls | None:
    """``[layout.bed_tray]``: the inside of the bed's tray walls (``inner_xy_m``: x_min,
    x_max, y_min, y_max, m), their height and thickness; None when the cell has no tray."""
    from perception.heap import TrayWalls

    data, file = raw_section(cfg, "layout")
    tray = data.get("bed_tray")
    if tray is None:
        return None
    try:
        x0, x1, y0, y1 = (float(v) for v in tray["inner_xy_m"])
        height = float(tray.get("wall_height_m", 0.04))
        thickness = float(tray.get("wall_thickness_m", 0.02))
    except (KeyError, TypeError, ValueError, AttributeError):
        raise ConfigError(file, "layout.bed_tray",
                          "inner_xy_m = [x_min, x_max, y_min, y_max], wall_height_m and "
                          "wall_thickness_m (m)") from None  # fmt: skip
    if not (x1 > x0 and y1 > y0) or height <= 0.0 or thickness <= 0.0:
        raise ConfigError(file, "layout.bed_tray",
                          "x_min < x_max, y_min < y_max, wall_height_m and wall_thickness_m "
                          "> 0")  # fmt: skip
    return TrayWalls((x0, x1, y0, y1), height, thickness)


def tool_perception_config(cfg: CellConfig) -> ToolPerceptionConfig:
    """The tool cell's perception config: ``[perception].min_score`` and the bed's tray
    from ``[layout.bed_tray]``."""
    from cells.perception import ToolPerceptionConfig

    return ToolPerceptionConfig(min_score=cfg.perception.min_score, tray=bed_tray(cfg))


def bin_openings(cfg: CellConfig) -> dict[str, tuple[float, float, float]]:
    """Class → its bin's opening from ``[[layout.bins]]``: (half the outer length, half the
    width, the yaw), for ``ToolPlannerConfig.bin_openings_m``; empty when a bin gives no
    size (the planner then drops within a radius of the centre)."""
    data, _ = raw_section(cfg, "layout")
    out: dict[str, tuple[float, float, float]] = {}
    for b in data.get("bins", []) if isinstance(data.get("bins"), list) else []:
        try:
            yaw = float(b.get("pose", {}).get("rpy_rad", [0.0, 0.0, 0.0])[2])
            out[str(b["class_name"])] = (float(b["size_m"][0]) / 2, float(b["size_m"][1]) / 2, yaw)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError):
            continue  # _bin_tops names a malformed bin
    return out


def tool_planner_config(
    cfg: CellConfig,
    entries: list[DeviceEntry],
    bins_base_m: Mapping[str, tuple[float, float, float]],
    openings_m: Mapping[str, tuple[float, float, float]] | None = None,
) -> ToolPlannerConfig:
    """``ToolPlannerConfig`` from the devices (roles), the robot's home, the bins and their
    openings (default: ``bin_openings`` of ``[[layout.bins]]``)."""
    from cells.tool_planner import ToolPlannerConfig

    robots = robots_table(cfg)
    picker = next((e for e in entries if e.kind == "aubo"), None)
    if picker is None:
        raise ConfigError(cfg.source_file, "devices", 'a [devices.<name>] of kind = "aubo"')
    gripper = next((e for e in entries if e.kind == "finray"), None)
    home = robots.get(picker.name, robots.get("aubo", {})).get("home_rad")
    kw: dict[str, Any] = {
        "picker_role": picker.role,
        "gripper_role": gripper.role if gripper else "finray",
        "bins_base_m": dict(bins_base_m),
        "bin_openings_m": dict(bin_openings(cfg) if openings_m is None else openings_m),
    }
    if home is not None:
        kw["home_rad"] = tuple(float(v) for v in home)
    # The planner times the loaded moves in the limits the driver streams inside: the
    # driver's own config, read as CellDevices reads it.
    from cells.devices import AUBO_LIMIT_KEYS, aubo_limits
    from drivers.aubo.config import AuboConfig

    table = {**aubo_limits(picker, robots), **picker.table}
    arm = AuboConfig.from_table(table, picker.file, prefix=f"devices.{picker.name}")
    kw.update({k: getattr(arm, k) for k in AUBO_LIMIT_KEYS})
    kw.update(heap_settings(cfg))
    kw.update(motion_settings(cfg))
    return ToolPlannerConfig(**kw)


# ``[planning.heap]``: key -> (type, least, most) of the tool planner's heap settings.
HEAP_KEYS: Mapping[str, tuple[type, float, float]] = {
    "margin_m": (float, 0.0, 0.05),
    "min_points": (int, 1, 1000),
    "open_clearance_min_m": (float, 0.0, 0.05),
    "min_bite_m": (float, 0.0, 0.05),
}


def _planning_table(cfg: CellConfig, name: str) -> tuple[Mapping[str, Any], Any]:
    """``[planning.<name>]`` (empty when absent) and the file it came from."""
    data, file = raw_section(cfg, "planning")
    table = data.get(name, {})
    if not isinstance(table, Mapping):
        raise ConfigError(file, f"planning.{name}", "a table")
    return table, file


def heap_settings(cfg: CellConfig) -> dict[str, Any]:
    """``[planning.heap]`` as ``ToolPlannerConfig`` fields (``margin_m`` is
    ``heap_margin_m``, ``min_points`` ``heap_min_points``); ``ConfigError`` naming the key
    for an unknown one, a wrong type or a value out of range."""
    heap, file = _planning_table(cfg, "heap")
    out: dict[str, Any] = {}
    for key, value in heap.items():
        where = f"planning.heap.{key}"
        if key not in HEAP_KEYS:
            raise ConfigError(file, where, f"one of {', '.join(HEAP_KEYS)}")
        kind, lo, hi = HEAP_KEYS[key]
        ok_type = isinstance(value, int | float) and not isinstance(value, bool)
        if kind is int and not isinstance(value, int):
            ok_type = False
        if not ok_type or not lo <= value <= hi:
            raise ConfigError(file, where, f"a {kind.__name__} in [{lo}, {hi}]")
        field_name = {"margin_m": "heap_margin_m", "min_points": "heap_min_points"}.get(
            str(key), str(key)
        )
        out[field_name] = kind(value)
    return out


# ``[planning.motion]``: the tool planner's boolean motion settings.
MOTION_KEYS = ("pass_pregrasp", "low_approach")


def motion_settings(cfg: CellConfig) -> dict[str, Any]:
    """``[planning.motion]`` as ``ToolPlannerConfig`` fields: ``pass_pregrasp`` (the move
    to the pregrasp runs on into the descent) and ``low_approach`` (it comes down over the
    bed as it swings in, where the heap's points clear the gripper), both true by
    default; ``ConfigError`` naming the key for an unknown one or a value that is not a
    boolean."""
    motion, file = _planning_table(cfg, "motion")
    out: dict[str, Any] = {}
    for key, value in motion.items():
        where = f"planning.motion.{key}"
        if key not in MOTION_KEYS:
            raise ConfigError(file, where, f"one of {', '.join(MOTION_KEYS)}")
        if not isinstance(value, bool):
            raise ConfigError(file, where, "true or false")
        out[str(key)] = value
    return out


def tool_services(
    cfg: CellConfig,
    devices: CellDevices,
    perception: CellPerception,
    planner: ToolPlanner,
    max_jobs: int | None,
) -> Services:
    """The tool cell's ``Services`` (emulated or real: the same arm, gripper and policy)."""
    return Services(
        devices=devices,
        perception=perception,
        planner=planner,
        jobs=NOT_WIRED,
        policy=policy(cfg),
        arm_roles=tuple(devices.arms),
        gripper_role=next(iter(devices.grippers)),
        milling=None,
        hold_s=cfg.run.hold_s,
        max_jobs=max_jobs,
        grip_watch_period_s=cfg.run.grip_watch_period_s,
        perceive_while_carrying=cfg.run.perceive_while_carrying,
        perceive_timeout_s=cfg.timeout_for("Perceive"),
        open_while_approaching=cfg.run.open_while_approaching,
        sure_score=cfg.run.sure_score,
        load_check=(
            LoadCheck(
                planner,
                cfg.run.load_tolerance_kg,
                cfg.run.load_tolerance_fraction,
                cfg.run.load_weigh_lift,
                cfg.run.load_redirect_tolerance_kg,
                cfg.run.load_rider_min_kg,
            )
            if cfg.run.load_check
            else None
        ),
    )


def quiet(fn: Callable[[], None]) -> Callable[[], None]:
    """``fn`` with a ``DriverError`` at release swallowed (the run is ending anyway)."""

    def call() -> None:
        with contextlib.suppress(DriverError):
            fn()

    return call


def build_real_services(cfg: CellConfig, run_dir: Path, max_jobs: int | None) -> Wiring:
    """The ``Wiring`` of a real tool cell: ``CellDevices`` at the configured addresses,
    ``model`` perception on the RealSense, the tool planner with the ``[layout]`` bins.

    The log cell is not wired (its planner is still landing); ``ground_truth`` needs the
    simulator's masks. Both are ``CellError`` / ``ConfigError`` before anything connects.
    """
    # The perception and planning stacks (OpenCV, trimesh, torch) load here, not when the
    # process starts: `cellctl status` and a fakes run stay quick to start.
    from cells.perception import CellPerception
    from cells.tool_planner import EMPTY_ARM_FILE, ToolPlanner
    from planning.tool_grasp import TOOL_CLASSES

    if cfg.cell.kind != "tools":
        raise CellError(f"{cfg.source_file}: the real log cell is not wired yet")
    if cfg.perception.source != "model":
        raise ConfigError(
            cfg.source_file, "perception.source",
            '"model" on a real cell (ground truth exists only in the simulator)',
        )  # fmt: skip
    entries = device_entries(cfg)
    T_base_cam = T_base_cam_from(cfg)
    detector = load_detector(cfg, run_dir)
    pcfg = tool_planner_config(cfg, entries, _bin_tops(cfg))
    devices = CellDevices(entries, robots_table(cfg))
    perception = CellPerception(
        devices.camera(), T_base_cam, "model", TOOL_CLASSES, tool_perception_config(cfg),
        detector,
    )  # fmt: skip
    planner = ToolPlanner(pcfg, run_dir / EMPTY_ARM_FILE)
    services = tool_services(cfg, devices, perception, planner, max_jobs)
    sources = {"devices": "real drivers", "perception": "model", "planning": planner.source}
    return Wiring(services, sources, [quiet(devices.close_all)])
