"""The door to the simulator: the ``--sim`` wiring, and all the controller takes from
``drivers.sim`` (import-linter allows no other module of ``controller``, ``cells``,
``states``, ``offline`` or ``report`` to import it).

``sim_factory`` wires a ``--sim`` run: the in-process fakes for ``sim.backend =
"fakes"``, else ``build_emulated_services(cfg, run_dir, max_jobs)``, the real drivers
against the emulators and the pybullet world. That starts the sim host
(``drivers.sim.host``: world, scene, emulators in their own process), builds
``CellDevices`` from the config's ``[devices.*]`` tables with the emulators' addresses
put in (the AUBO over the codec link, the grippers on the host's pty, each KUKA's RSI
program started when its driver listens), a ``HostCamera`` that asks the host for
frames rendered from the world's current state, and the perception, planning and
milling services of ``cells``. It returns the same ``Wiring`` as the fakes; its closers
release the drivers, then stop the host.

Besides: the simulated layout (``sim_layout``, ``sim_bin_tops``) and the simulated logs'
catalogue (``sim_instances`` for the localiser, ``sim_catalogue`` for ``cellctl plan
logs``), regenerated from ``[sim]`` as the host builds the scene.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from cells.devices import CellDevices, DeviceEntry, DeviceOverrides, rsi_config
from cells.log_localiser import CatalogueLog, LogLocaliser, LogSource
from cells.log_planner import LogPlanner, LogPlannerConfig
from cells.milling import HostMilling
from cells.perception import CellPerception, ToolPerceptionConfig
from cells.tool_planner import EMPTY_ARM_FILE, ToolPlanner
from common.errors import DeviceUnavailable
from controller.config import CellConfig
from controller.config_loader import load_dataclass
from controller.jobs import JobStore
from controller.wiring import (
    NOT_WIRED,
    T_base_cam_from,
    Wiring,
    build_fake_services,
    device_entries,
    load_detector,
    perception_source,
    policy,
    quiet,
    raw_section,
    robots_table,
    tool_perception_config,
    tool_planner_config,
    tool_services,
)
from drivers.base import CameraIntrinsics, RGBDFrame
from drivers.camera import RealSenseConfig
from drivers.sim.host import RsiRobotSpec, SimHost, SimHostConfig, SpindleSpec
from drivers.sim.layout import LogCellLayout, ToolCellLayout
from planning.tool_grasp import TOOL_CLASSES
from states.services import Services

log = structlog.get_logger()

_RENDER_MARGIN_S = 10.0
SIM_SETTLE_S = 3.0
SIM_RSI_SETTLE_S = 6.0
# 6 s at 12 ms: pybullet holds the GIL while it renders a frame, and on a loaded machine
# one frame has kept both emulated KUKAs silent for 1.45 s (the driver then faults for good).
SIM_RSI_SILENT_CYCLES = 500
SIM_MODBUS_LINE = {"timeout_s": 1.0, "retries": 2}  # the emulated grippers' serial line
SIM_STATE_FILE = "sim_world.json"  # the objects' poses and the robots, kept by the sim host
FINAL_STATE_WAIT_S = 2.0  # a tool let go over its bin is still falling when the run ends


class HostCamera:
    """A ``Camera`` whose frames the sim host renders from the world as it is now."""

    def __init__(self, host: SimHost, name: str = "camera") -> None:
        self.name = name
        self._host = host
        self._K: CameraIntrinsics | None = None

    def connect(self, timeout_s: float) -> None:
        """Check the host answers and read the intrinsics."""
        self._K = self._host.request("camera_intrinsics", timeout_s=max(timeout_s, 1.0))

    def close(self) -> None:
        """Nothing to release: the host owns the renderer."""

    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics of the rendered colour stream."""
        if self._K is None:
            raise DeviceUnavailable("camera not connected", self.name)
        return self._K

    def capture(self, timeout_s: float) -> RGBDFrame:
        """One frame of the world now; ``DriverTimeout`` when rendering is too slow."""
        frame: RGBDFrame = self._host.request(
            "render", timeout_s + _RENDER_MARGIN_S, timeout_s=timeout_s + _RENDER_MARGIN_S
        )
        return frame


def _camera_size(entries: list[DeviceEntry]) -> tuple[int, int]:
    for e in entries:
        if e.kind == "realsense":  # checked when read (cells.devices.parse_entries)
            cam = RealSenseConfig.from_table(e.table, e.file, f"devices.{e.name}")
            return cam.width_px, cam.height_px
    return 640, 480


def _rsi_specs(cfg: CellConfig, entries: list[DeviceEntry]) -> tuple[RsiRobotSpec, ...]:
    """One emulated robot per ``kuka_rsi`` device: handling -> kuka1, milling -> kuka2."""
    robots = robots_table(cfg)
    outputs = _rsi_outputs(entries)
    specs = []
    for e in entries:
        if e.kind != "kuka_rsi":
            continue
        rc = rsi_config(e, robots, _rsi_sim_overrides(e.name, outputs))
        specs.append(
            RsiRobotSpec(
                device=e.name,
                robot=SIM_ROBOT_OF_ROLE.get(e.role, "kuka1"),
                axiscorr_min_deg=tuple(rc.axiscorr_min_deg),
                axiscorr_max_deg=tuple(rc.axiscorr_max_deg),
                cycle_s=rc.cycle_s,
                output_names=tuple(rc.digital_outputs),
            )
        )
    return tuple(specs)


def _rsi_outputs(entries: list[DeviceEntry]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for e in entries:
        if e.kind == "rsi_output":
            out.setdefault(str(e.table.get("robot", "")), []).append(
                str(e.table.get("element", e.role))
            )
    return out


def _rsi_sim_overrides(name: str, outputs: Mapping[str, list[str]]) -> dict[str, Any]:
    # An OS-assigned port (no clash with another run), the 12 ms cycle and a longer
    # silence allowance: the host renders frames in the process that plays the robots.
    # The world's joint motors under a held log (or jaws brushing it) sit a few hundredths
    # of a degree off the setpoint: settling allows 0.1 deg (the real robot's 0.01 deg
    # stays the driver default), and SIM_RSI_SETTLE_S: on a loaded machine the world's
    # physics falls behind the wall clock the RSI cycle runs on, and a long move (the log
    # turned from one pocket to the next) ends tens of degrees behind its setpoint.
    return {
        "settle_tolerance_deg": 0.1,
        "settle_timeout_s": SIM_RSI_SETTLE_S,
        "listen_host": "127.0.0.1",
        "listen_port": 0,
        "robot_host": "127.0.0.1",
        "cycle_s": 0.012,
        "silent_cycles_fault": SIM_RSI_SILENT_CYCLES,
        "rt_priority": 0,
        "digital_outputs": outputs.get(name, []),
    }


SIM_ROBOT_OF_ROLE = {"handling": "kuka1", "milling": "kuka2"}


def start_sim_devices(
    cfg: CellConfig,
    state_file: Path | None = None,
) -> tuple[CellDevices, SimHost, HostCamera]:
    """Start the sim host for ``cfg``'s cell and build ``CellDevices`` on its emulators.

    ``state_file``: where the host keeps the objects' poses and each robot's joints,
    gripper axes and held object, so that a controller that is killed and restarted on
    the same run directory finds the cell as it left it.
    """
    entries = device_entries(cfg)
    T_base_cam = T_base_cam_from(cfg)
    w, h = _camera_size(entries)
    cell = cfg.cell.kind
    finray = next((e for e in entries if e.kind == "finray"), None)
    spindle = next((e for e in entries if e.kind == "rsi_output"), None)
    host_cfg = SimHostConfig(
        cell=cell,
        scenario=cfg.sim.scenario,
        seed=cfg.sim.seed,
        n_objects=cfg.sim.n_objects,
        finray_slave_id=int(finray.table.get("slave_id", 9)) if finray else 9,
        rsi=_rsi_specs(cfg, entries) if cell == "logs" else (),
        spindle=SpindleSpec(str(spindle.table.get("robot")), str(spindle.table.get("element")))
        if spindle is not None
        else None,
        camera_width_px=w,
        camera_height_px=h,
        T_base_cam=tuple(float(v) for v in T_base_cam.reshape(-1)),
        layout=sim_layout(cfg),
        state_file=None if state_file is None else str(state_file),
    )
    host = SimHost(host_cfg)
    addr = host.start()
    try:
        camera = HostCamera(host)
        outputs = _rsi_outputs(entries)
        tables: dict[str, dict[str, Any]] = {}
        for e in entries:
            if e.kind == "aubo":
                # The codec link (the SDK holds the GIL); the world's physics may lag the
                # wall clock on a loaded machine, so the arm gets longer to settle.
                tables[e.name] = {
                    "host": "127.0.0.1",
                    "port": addr.aubo_port,
                    "link": "codec",
                    "settle_s": SIM_SETTLE_S,
                }
            elif e.kind in ("finray", "rail"):
                # The emulated slaves answer from a Python thread in the sim host: on a
                # loaded machine an answer can take longer than a real slave's few ms.
                tables[e.name] = {"port": addr.gripper_port, **SIM_MODBUS_LINE}
            elif e.kind == "kuka_rsi":
                tables[e.name] = _rsi_sim_overrides(e.name, outputs)

        def rsi_listening(device: str, port: int) -> None:
            host.request("start_rsi", device, port)

        devices = CellDevices(
            entries,
            robots_table(cfg),
            DeviceOverrides(tables, camera, rsi_listening),
        )
    except Exception:
        host.stop()
        raise
    return devices, host, camera


def build_emulated_services(
    cfg: CellConfig,
    run_dir: Path,
    max_jobs: int | None,
    final_state: dict[str, Any] | None = None,
    on_host: Callable[[SimHost], None] | None = None,
) -> Wiring:
    """The ``Wiring`` of an emulated run (see the module docstring).

    ``final_state``: filled with the host's ``world_state`` just before it stops (tests,
    and whoever wants to know where the objects ended up). ``on_host``: called with the
    started sim host (the cell benchmark reads the scene and injects faults through it).
    """
    entries = device_entries(cfg)
    T_base_cam = T_base_cam_from(cfg)
    if cfg.cell.kind != "tools":
        return build_log_cell(cfg, run_dir, max_jobs, entries, T_base_cam, final_state, on_host)
    layout = sim_tool_layout(cfg)
    openings = {b.class_name: (b.size_m[0] / 2, b.size_m[1] / 2, b.pose.rpy_rad[2])
                for b in layout.bins}  # fmt: skip
    pcfg = tool_planner_config(cfg, entries, sim_bin_tops(cfg), openings)
    devices, host, camera = start_sim_devices(
        cfg,
        state_file=run_dir / SIM_STATE_FILE,
    )
    try:
        if on_host is not None:
            on_host(host)
        source = perception_source(cfg)
        planner = ToolPlanner(pcfg, run_dir / EMPTY_ARM_FILE)
        detector = load_detector(cfg, run_dir) if source == "model" else None
        perception = CellPerception(
            camera, T_base_cam, source, TOOL_CLASSES, _sim_tool_perception(cfg, layout),
            detector,
        )  # fmt: skip
        services = tool_services(cfg, devices, perception, planner, max_jobs)
    except Exception:
        devices.close_all()
        host.stop()
        raise
    sources = {
        "devices": f"real drivers on emulators (sim host pid {host.pid})",
        "perception": f"{source}: masks + measured depth via T_base_cam",
        "planning": planner.source,
    }

    def snapshot() -> None:
        if final_state is not None:
            final_state.update(host.request("world_state", FINAL_STATE_WAIT_S))

    return Wiring(services, sources, [quiet(devices.close_all), snapshot, host.stop])


def sim_layout(cfg: CellConfig) -> ToolCellLayout | LogCellLayout:
    """The simulated cell's layout: ``[layout]`` read as ``drivers.sim.layout``'s
    ``ToolCellLayout`` / ``LogCellLayout`` (defaults for keys not given)."""
    return sim_tool_layout(cfg) if cfg.cell.kind == "tools" else sim_log_layout(cfg)


def sim_tool_layout(cfg: CellConfig) -> ToolCellLayout:
    """``[layout]`` of a tool cell as ``ToolCellLayout``."""
    data, file = raw_section(cfg, "layout")
    return load_dataclass(ToolCellLayout, dict(data), file, "layout")


def _sim_tool_perception(cfg: CellConfig, layout: ToolCellLayout) -> ToolPerceptionConfig:
    """``tool_perception_config`` with the bed of the tray the simulated world builds (the
    layout's default tray where ``[layout]`` names none)."""
    from perception.heap import TrayWalls

    pcfg = tool_perception_config(cfg)
    t = layout.bed_tray
    walls = None if t is None else TrayWalls(t.inner_xy_m, t.wall_height_m, t.wall_thickness_m)
    return replace(pcfg, tray=walls)


def sim_log_layout(cfg: CellConfig) -> LogCellLayout:
    """``[layout]`` of a log cell as ``LogCellLayout``."""
    data, file = raw_section(cfg, "layout")
    return load_dataclass(LogCellLayout, dict(data), file, "layout")


def build_log_cell(
    cfg: CellConfig,
    run_dir: Path,
    max_jobs: int | None,
    entries: list[DeviceEntry],
    T_base_cam: NDArray[np.float64],
    final_state: dict[str, Any] | None = None,
    on_host: Callable[[SimHost], None] | None = None,
) -> Wiring:
    """The emulated log cell: both KUKAs over RSI on their emulators, the rail gripper on
    its pty, ground-truth masks + measured depth registered against the scans, the log
    planner (``cells.log_planner``) and the host's milling error."""

    source = perception_source(cfg)
    detector = load_detector(cfg, run_dir) if source == "model" else None
    pcfg = log_planner_config(cfg, entries)
    catalogue = sim_instances(cfg)
    devices, host, camera = start_sim_devices(
        cfg,
        state_file=run_dir / SIM_STATE_FILE,
    )
    store = JobStore(run_dir).open()
    try:
        if on_host is not None:
            on_host(host)
        rail = devices.grippers.get(pcfg.gripper_role)

        def apply_spacing(plan: Any) -> None:
            if rail is not None and plan.grasp is not None:
                rail.request_spacing_m(plan.grasp.spacing_m)

        planner = LogPlanner(pcfg, {c.log_id: c for c in catalogue.values()}, store, apply_spacing)
        localiser = LogLocaliser(catalogue, detector=detector, min_score=cfg.perception.min_score)
        perception = CellPerception(camera, T_base_cam, source, (), None, detector, localiser)
        services = Services(
            devices=devices,
            perception=perception,
            planner=planner,
            jobs=NOT_WIRED,
            policy=policy(cfg),
            arm_roles=(pcfg.handling_role, pcfg.milling_role),
            gripper_role=pcfg.gripper_role,
            milling=HostMilling(lambda: float(host.request("milling_error")[0])),
            hold_s=cfg.run.hold_s,
            max_jobs=max_jobs,
        )
    except Exception:
        store.close()
        devices.close_all()
        host.stop()
        raise
    sources = {
        "devices": f"real drivers on emulators (sim host pid {host.pid})",
        "perception": f"{source}: masks + measured depth registered to the scanned mesh"
        + (" (each mask named by the scan that fits it)" if detector is not None else ""),
        "planning": planner.source,
        "milling": "sim host clamp deflection"
        + (
            f"; sim cutting feed scaled x{cfg.sim.milling_feed_scale:g} (plans keep the real feed)"
            if cfg.sim.milling_feed_scale != 1.0
            else ""
        ),
    }

    def snapshot() -> None:
        if final_state is not None:
            final_state.update(host.request("world_state", FINAL_STATE_WAIT_S))

    return Wiring(services, sources, [quiet(devices.close_all), store.close, snapshot, host.stop])


def log_planner_config(cfg: CellConfig, entries: list[DeviceEntry]) -> LogPlannerConfig:
    """``LogPlannerConfig`` from the devices (roles, spindle output), robots (homes),
    layout (outfeed; the infeed's top, which the opened jaws must clear) and
    ``[sim] milling_feed_scale``."""
    robots = robots_table(cfg)
    kw: dict[str, Any] = {"feed_scale": float(cfg.sim.milling_feed_scale)}
    for e in entries:
        if e.kind == "kuka_rsi" and e.role in ("handling", "milling"):
            kw[f"{e.role}_role"] = e.role
            home = robots.get(e.name, {}).get("home_deg")
            if home is not None:
                kw[f"{e.role}_home_rad"] = tuple(math.radians(float(v)) for v in home)
        elif e.kind == "rail":
            kw["gripper_role"] = e.role
        elif e.kind == "rsi_output":
            kw["spindle_output"] = str(e.table.get("element", e.role))
    lay = sim_log_layout(cfg)
    box = lay.outfeed
    kw["outfeed_top_m"] = (
        box.pose.xyz_m[0],
        box.pose.xyz_m[1],
        box.pose.xyz_m[2] + box.size_m[2] / 2,
    )
    kw["floor_z_m"] = lay.infeed.pose.xyz_m[2] + lay.infeed.size_m[2] / 2
    return LogPlannerConfig(**kw)


def sim_bin_tops(cfg: CellConfig) -> dict[str, tuple[float, float, float]]:
    """Class → the top centre of its bin in the simulated layout (``[layout]`` with the
    simulator's defaults for the keys not given)."""
    layout = sim_tool_layout(cfg)
    return {
        b.class_name: (b.pose.xyz_m[0], b.pose.xyz_m[1], b.pose.xyz_m[2] + b.size_m[2])
        for b in layout.bins
    }


def sim_factory(cfg: CellConfig, run_dir: Path, max_jobs: int | None) -> Wiring:
    """The ``--sim`` wiring: the in-process fakes for ``sim.backend = "fakes"``, else the
    real drivers on the emulators (``build_emulated_services``)."""
    if cfg.sim.backend == "fakes":
        return build_fake_services(cfg, run_dir, max_jobs)
    return build_emulated_services(cfg, run_dir, max_jobs)


# --------------------------------------------------------------------- the simulated logs


def sim_instances(cfg: CellConfig) -> dict[int, CatalogueLog]:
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


def sim_catalogue(cfg: CellConfig, seed: int | None = None) -> list[LogSource]:
    """The logs of the simulated scene of ``cfg`` (``sim.scenario``, ``sim.n_objects``)."""
    from drivers.sim.logs import GeneratedLog, generate_log
    from drivers.sim.scenes import ObjectKind, default_config, generate_scene
    from planning.log_model import LogModel, log_model_from_mesh

    scene_seed = cfg.sim.seed if seed is None else seed
    cache: dict[int, GeneratedLog] = {}

    def factory(s: int) -> GeneratedLog:
        if s not in cache:
            cache[s] = generate_log(s)
        return cache[s]

    n = max(int(cfg.sim.n_objects), 1)  # as drivers.sim.host builds the scene
    scfg = replace(default_config("logs"), logs=(n, n))
    spec = generate_scene("logs", cfg.sim.scenario, scene_seed, scfg, log_factory=factory)
    out: list[LogSource] = []
    for obj in spec.objects:
        if obj.kind is not ObjectKind.LOG:
            continue
        g = factory(obj.seed)
        if any(s.log_id == g.log_id for s in out):
            continue

        def build(g: GeneratedLog = g) -> LogModel:
            return log_model_from_mesh(g.log_id, g.scanned_mesh, g.species, g.design_joints)

        origin = f"sim scene seed {scene_seed} instance {obj.instance_id} log seed {obj.seed}"
        out.append(LogSource(g.log_id, origin, build))
    return out


def write_sim_scene(cell: str, scenario: str, seed: int, out: Path) -> int:
    """``cellctl sim scene``: one rendered scene with its ground truth under ``out``."""
    from drivers.sim.scene_io import sim_scene_main

    return sim_scene_main(cell, scenario, seed, out)


def write_sim_urdf(robot: str, out: Path) -> tuple[list[Path], Path, int]:
    """``cellctl sim urdf``: the robot's URDF(s) with meshes and its cell's URDF in ``out``;
    the robot files, the cell file and the number of meshes."""
    from drivers.sim.urdf_export import export_robot

    res = export_robot(robot, out)
    return list(res.robots), res.cell, len(res.meshes)
