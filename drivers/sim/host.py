"""The simulated cell's hardware in its own process: the pybullet world and the emulators.

``SimHost.start()`` spawns one child process (``spawn`` context) that builds the world
(``drivers.sim.world``) for the cell's layout, loads the seeded scene (scenario, seed,
object count), starts the physics thread and the device emulators on loopback and a
pseudo-terminal:

- tools: the AUBO ARCS emulator (TCP) on the world's AUBO, the Fin Ray gripper's Modbus
  RTU slave (pty) on the world's jaw;
- logs: one RSI robot emulator (UDP) per KUKA, started when its driver listens (as the
  robot program would be started by the operator), the rail dual gripper's three slaves
  (spacing, jaw A, jaw B) on one pty; while the milling robot's spindle output is on,
  the host applies the cut at the cutter tip each ``cut_period_s`` and keeps the largest
  clamp deflection of the cut (the milling error).

With a ``state_file`` the host keeps the cell's state there and puts it back when it
starts on an existing file (a controller killed and restarted on its run directory):
the objects' poses, and in both cells the robots as a real cell keeps them over a
controller restart (``SimWorld.snapshot_robot``): the arms where their brakes hold them,
the gripper's axes (the rail's jaw spacing L and θ) and jaws, a held tool or log in the
jaws at the same pose relative to the TCP. The emulators then start on that state: the
RSI emulators report the restored joints, a gripper that holds starts powered and in
contact (the rail's spacing axis and both jaws activated, the jaws squeezing with the
force they held), so the driver's reconnect does not home it open. The spindle is off:
its output belongs to the new controller's RSI, and a cut that loaded the log at the
kill is not carried over.

The controller process talks to it over one ``Pipe`` (``request``): camera frames are
rendered in the host from the world's current state (``render``: ~0.5 s per 640x480
frame; the pickled frame, ~5 MB, crosses the pipe in a few ms), RSI start/stop, milling
error, and a world snapshot for tests. The child ends when asked, when the pipe closes
(the controller died), or on its own error; ``stop()`` then kills it if needed and
removes the temporary directory that holds the pty link and the URDF cache, so nothing
is left behind.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import structlog

from common.errors import DeviceUnavailable, DriverError, DriverTimeout
from common.quiet import silence_c_stdout

log = structlog.get_logger()

_DEVICE = "sim_host"
RAIL_ROBOT = "kuka1"  # the log cell's handling robot, the rail dual gripper's


@dataclass(frozen=True)
class RsiRobotSpec:
    """One emulated KUKA: the device name, the world robot, its RSI context."""

    device: str
    robot: str  # "kuka1" | "kuka2"
    axiscorr_min_deg: tuple[float, ...]
    axiscorr_max_deg: tuple[float, ...]
    cycle_s: float
    output_names: tuple[str, ...] = ()
    late_limit: int = 250


@dataclass(frozen=True)
class SpindleSpec:
    """The spindle: which RSI output switches it, who holds the log, what is cut."""

    device: str  # the RSI device whose output it is
    element: str
    gripper_robot: str = "kuka1"
    spindle_robot: str = "kuka2"
    feed_m_s: float = 450.0 / 60000.0
    depth_m: float = 0.004  # radial engagement of one pass
    log_diameter_m: float = 0.10
    species: str = "pine"
    cut_period_s: float = 0.05


@dataclass(frozen=True)
class SimHostConfig:
    """What the host builds: cell, scene, emulator addresses and the camera."""

    cell: str  # "tools" | "logs"
    scenario: str = "A"
    seed: int = 1
    n_objects: int = 5
    real_time: bool = True
    aubo_port: int = 0  # 0: a free port, reported back
    finray_slave_id: int = 9
    rail_slave_ids: tuple[int, int, int] = (1, 2, 3)  # spacing, jaw A, jaw B
    rsi: tuple[RsiRobotSpec, ...] = ()
    spindle: SpindleSpec | None = None
    camera_width_px: int = 640
    camera_height_px: int = 480
    T_base_cam: tuple[float, ...] | None = None  # 16 floats row-major; None: the scene's
    startup_timeout_s: float = 120.0
    log_level: str = "warning"  # the host process's own lines, to stderr
    layout: Any = None  # a drivers.sim.layout cell layout; None: the default of the cell
    # Where the host keeps the objects' poses (every ``state_period_s``), the robots'
    # joints, the gripper's axes and its grip; when the file exists at start it puts them
    # back: a controller killed and restarted finds the cell as it left it (tools in their
    # bins stay there, the arms where they stopped, a held tool or a log held mid-milling
    # still in the jaws, the rail's jaw spacing as it was), as a real cell would be.
    state_file: str | None = None
    state_period_s: float = 0.5
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class HostAddresses:
    """Where the drivers find the emulators."""

    aubo_port: int | None
    gripper_port: str | None
    n_objects: int
    instance_labels: Mapping[int, str]


class SimHost:
    """Parent side of the host process: ``start``, ``request``, ``stop``; a context manager."""

    def __init__(self, config: SimHostConfig) -> None:
        self.config = config
        self._proc: Any = None
        self._conn: Any = None
        self._lock = threading.Lock()
        self._dir: Path | None = None
        self.addresses: HostAddresses | None = None

    def __enter__(self) -> SimHost:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def pid(self) -> int | None:
        """The child's process id while it runs."""
        return None if self._proc is None else int(self._proc.pid)

    @property
    def alive(self) -> bool:
        """True while the child runs."""
        return self._proc is not None and bool(self._proc.is_alive())

    @property
    def work_dir(self) -> Path | None:
        """The temporary directory of the pty link and the URDF cache."""
        return self._dir

    def start(self) -> HostAddresses:
        """Spawn the host and wait until the world and the emulators are up."""
        if self.addresses is not None:
            return self.addresses
        t0 = time.monotonic()
        self._dir = Path(tempfile.mkdtemp(prefix="cellctl-simhost-"))
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_child_main, args=(child, self.config, str(self._dir)), name="cellctl-sim-host"
        )
        self._proc.daemon = True
        self._proc.start()
        child.close()
        self._conn = parent
        try:
            if not parent.poll(self.config.startup_timeout_s):
                raise DriverTimeout(
                    "sim host did not start", _DEVICE, self.config.startup_timeout_s
                )
            ok, value = parent.recv()
        except (EOFError, OSError) as exc:
            self.stop()
            raise DeviceUnavailable(f"sim host died while starting: {exc}", _DEVICE) from exc
        except DriverTimeout:
            self.stop()
            raise
        if not ok:
            self.stop()
            raise DeviceUnavailable(f"sim host failed to start: {value}", _DEVICE)
        self.addresses = addr = value if isinstance(value, HostAddresses) else None
        if addr is None:
            self.stop()
            raise DeviceUnavailable(f"sim host answered {value!r}", _DEVICE)
        log.info(
            "sim_host_started",
            pid=self.pid,
            cell=self.config.cell,
            n_objects=addr.n_objects,
            startup_s=round(time.monotonic() - t0, 3),
        )
        return addr

    def request(self, name: str, *args: Any, timeout_s: float = 30.0) -> Any:
        """Ask the host; its errors come back as ``DriverError``, no answer as a timeout."""
        with self._lock:
            conn = self._conn
            if conn is None or not self.alive:
                raise DeviceUnavailable("sim host is not running", _DEVICE)
            try:
                conn.send((name, args))
                if not conn.poll(timeout_s):
                    raise DriverTimeout(f"sim host did not answer {name}", _DEVICE, timeout_s)
                ok, value = conn.recv()
            except (EOFError, OSError, BrokenPipeError) as exc:
                raise DeviceUnavailable(f"sim host link lost: {exc}", _DEVICE) from exc
        if not ok:
            raise DriverError(f"sim host {name} failed: {value}", _DEVICE)
        return value

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the child (kill it if it does not end), remove the work dir; idempotent."""
        proc, conn = self._proc, self._conn
        if proc is not None:
            with self._lock:
                if conn is not None and proc.is_alive():
                    with contextlib.suppress(OSError, ValueError, BrokenPipeError):
                        conn.send(("__stop__", ()))
                proc.join(timeout_s)
                if proc.is_alive():
                    proc.kill()
                    proc.join(5.0)
                if conn is not None:
                    conn.close()
                self._proc = self._conn = None
            log.info("sim_host_stopped", exitcode=proc.exitcode)
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None
        self.addresses = None


# ---------------------------------------------------------------------------- the child


class _BurstLoss:
    """An RSI datagram filter that loses the next ``n`` datagrams once armed."""

    def __init__(self) -> None:
        self._left = 0
        self._lock = threading.Lock()

    def arm(self, n: int) -> None:
        with self._lock:
            self._left += max(int(n), 0)

    def __call__(self, k: int, data: bytes) -> list[bytes]:
        with self._lock:
            if self._left > 0:
                self._left -= 1
                return []
        return [data]


class _Host:
    """Child side: the world, the scene, the emulators (host process only)."""

    def __init__(self, config: SimHostConfig, work_dir: Path) -> None:
        self.cfg = config
        self.dir = work_dir
        self.world: Any = None
        self.camera: Any = None
        self.bodies: dict[int, int] = {}
        self.labels: dict[int, str] = {}
        self.aubo: Any = None
        self.gripper: Any = None
        self.rsi: dict[str, Any] = {}
        self._stop = threading.Event()
        self._cut_thread: threading.Thread | None = None
        self._cut_lock = threading.Lock()
        self.cut_max_m = 0.0
        self.cut_count = 0
        self.cutting = False
        self._state_thread: threading.Thread | None = None
        self._camera_drops = 0
        self._rsi_drops: dict[str, _BurstLoss] = {}
        self.injected: dict[str, int] = {}
        # Carried over from the state file: robot -> {jaw: the force it holds with (N)},
        # and the robots put back (their gripper kept power over the restart).
        self._restored_grip: dict[str, dict[int, float]] = {}
        self._restored: set[str] = set()
        self.scene_draw = 0

    def open(self) -> HostAddresses:
        from drivers.sim.camera import SimCamera, SimCameraConfig
        from drivers.sim.layout import ToolCellLayout, default_log_cell, default_tool_cell
        from drivers.sim.scenes import (
            SCENE_DRAWS_MAX,
            as_client,
            build_scene,
            default_config,
            generate_scene,
            rest_poses,
            tools_off_bed,
        )
        from drivers.sim.world import SimWorld, WorldConfig

        cfg = self.cfg
        layout = cfg.layout
        if layout is None:
            layout = default_tool_cell() if cfg.cell == "tools" else default_log_cell()
        wcfg = WorldConfig(real_time=cfg.real_time, cache_dir=self.dir / "urdf")
        self.world = SimWorld(layout, wcfg)
        self.world.open()
        n = max(int(cfg.n_objects), 1)
        scfg = default_config(cfg.cell)
        scfg = (
            replace(scfg, tools_a=(n, n), tools_b=(n, n))
            if cfg.cell == "tools"
            else replace(scfg, logs=(n, n))
        )
        if isinstance(layout, ToolCellLayout) and layout.bed_tray is not None:
            # the scene keeps inside the world's tray
            scfg = replace(scfg, tray_inner_xy_m=layout.bed_tray.inner_xy_m)
        spec = generate_scene(cfg.cell, cfg.scenario, cfg.seed, scfg)
        for draw in range(1, SCENE_DRAWS_MAX + 1):
            with self.world.lock:
                self.bodies = build_scene(self.world.client, spec)
                poses = rest_poses(self.world.client, self.bodies)
            off = tools_off_bed(scfg, spec, poses) if cfg.cell == "tools" else ()
            if not off or draw == SCENE_DRAWS_MAX:
                break
            log.info("scene_redrawn", seed=cfg.seed, draw=draw, off_bed=list(off))
            with self.world.lock:
                c = as_client(self.world.client)
                for body in self.bodies.values():
                    c.removeBody(body)
            spec = generate_scene(cfg.cell, cfg.scenario, cfg.seed, scfg, draw=draw)
        self.scene_draw = int(spec.extras.get("draw", 0))  # type: ignore[call-overload]
        self.labels = {o.instance_id: o.class_name for o in spec.objects}
        cam_cfg = SimCameraConfig(
            width_px=cfg.camera_width_px,
            height_px=cfg.camera_height_px,
            T_base_cam=cfg.T_base_cam,
            seed=cfg.seed,
        )
        self.camera = SimCamera(
            cam_cfg, self.world.client, spec, self.bodies, world_lock=self.world.lock
        )
        self.camera.connect(1.0)
        if cfg.state_file is not None:
            self._restore_state(Path(cfg.state_file))
        self.world.start()
        if cfg.state_file is not None:
            self._state_thread = threading.Thread(
                target=self._keep_state, args=(Path(cfg.state_file),), daemon=True
            )
            self._state_thread.start()
        aubo_port = None
        gripper_port = None
        if cfg.cell == "tools":
            aubo_port = self._start_aubo()
            gripper_port = self._start_finray()
        else:
            gripper_port = self._start_rail()
            if cfg.spindle is not None:
                self._cut_thread = threading.Thread(target=self._cut_loop, daemon=True)
                self._cut_thread.start()
        return HostAddresses(aubo_port, gripper_port, len(spec.objects), dict(self.labels))

    def _start_aubo(self) -> int:
        from drivers.sim.aubo_emulator import AuboEmulator, AuboEmulatorConfig
        from drivers.sim.physics_plants import WorldJointPlant

        emu = AuboEmulator(
            WorldJointPlant(self.world, "aubo"),
            # Two controller ticks per physics step: setpoints that beat against the
            # step show up as acceleration spikes in the holding rule.
            AuboEmulatorConfig(port=self.cfg.aubo_port, tick_s=self.world.config.dt_s / 2.0),
        )
        emu.start()
        self.aubo = emu
        return int(emu.port)

    def _start_finray(self) -> str:
        from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
        from drivers.sim.physics_plants import WorldJawPlant

        held = self._restored_grip.get("aubo", {}).get(0)
        axis = EmulatedAxis(
            self.cfg.finray_slave_id,
            WorldJawPlant(self.world, "aubo", 0),
            powered_holding=held is not None,
            holding_force_n=held or 0.0,
        )
        emu = GripperEmulator([axis], link_dir=self.dir)
        emu.start()
        self.gripper = emu
        return str(emu.port)

    def _start_rail(self) -> str:
        from drivers.gripper.rail import RAIL_JAW_SCALE, RAIL_SPACING_SCALE
        from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
        from drivers.sim.physics_plants import WorldAxisPlant, WorldJawPlant

        s, a, b = self.cfg.rail_slave_ids
        robot = RAIL_ROBOT
        # Restored from the state file: the drives kept power (activated where they stand,
        # the spacing at its restored L), the jaws that held squeeze on with their force.
        powered = robot in self._restored
        grip = self._restored_grip.get(robot, {})
        axes = [
            EmulatedAxis(s, WorldAxisPlant(self.world, robot, "spacing"),
                         scale=RAIL_SPACING_SCALE, calibration=None, powered=powered),
            *(EmulatedAxis(sid, WorldJawPlant(self.world, robot, k),
                           scale=RAIL_JAW_SCALE, calibration=None, powered=powered,
                           powered_holding=k in grip, holding_force_n=grip.get(k, 0.0))
              for k, sid in enumerate((a, b))),
        ]  # fmt: skip
        emu = GripperEmulator(axes, link_dir=self.dir)
        emu.start()
        self.gripper = emu
        return str(emu.port)

    # -- requests ------------------------------------------------------------------------
    def handle(self, name: str, args: tuple[Any, ...]) -> Any:
        fn = getattr(self, f"do_{name}", None)
        if fn is None:
            raise ValueError(f"unknown sim host request {name!r}")
        return fn(*args)

    def do_ping(self) -> float:
        return float(self.world.sim_time_s)

    def do_render(self, timeout_s: float) -> Any:
        if self._camera_drops > 0:
            self._camera_drops -= 1
            raise TimeoutError("injected fault: camera frame dropped")
        # The camera holds the world's lock only while its frame reads the world: physics
        # steps on while the frame is developed (a real camera does not stop the arm).
        return self.camera.capture(timeout_s)

    def do_camera_intrinsics(self) -> Any:
        return self.camera.intrinsics()

    def do_start_rsi(self, device: str, driver_port: int) -> tuple[str, int]:
        from drivers.sim.physics_plants import WorldJointPlant
        from drivers.sim.rsi_emulator import RsiEmulator, RsiEmulatorConfig

        spec = next((r for r in self.cfg.rsi if r.device == device), None)
        if spec is None:
            raise ValueError(f"no emulated RSI robot {device!r}")
        old = self.rsi.pop(device, None)
        if old is not None:
            old.stop()
        emu = RsiEmulator(
            RsiEmulatorConfig(
                driver_host="127.0.0.1",
                driver_port=int(driver_port),
                axiscorr_min_deg=spec.axiscorr_min_deg,
                axiscorr_max_deg=spec.axiscorr_max_deg,
                cycle_s=spec.cycle_s,
                late_limit=spec.late_limit,
                output_names=spec.output_names,
            ),
            WorldJointPlant(self.world, spec.robot),
            datagram_filter=self._rsi_drops.setdefault(device, _BurstLoss()),
        )
        emu.start()
        self.rsi[device] = emu
        return emu.local_address

    # -- fault injection (``cellctl bench cell --faults``) -------------------------------
    def do_inject(self, kind: str, *args: Any) -> bool:
        """Put one fault on the cell; False when it does not apply now (nothing held,
        no such device). ``camera_drop n``: the next n frames are lost;
        ``gripper_mute s``: the gripper's Modbus slaves stop answering for s seconds;
        ``slip robot``: the held object slips out of the robot's gripper;
        ``rsi_burst device n``: the next n ``<Rob>`` datagrams of that robot are lost."""
        from drivers.sim.gripper_emulator import LinkFault

        applied = False
        if kind == "camera_drop":
            self._camera_drops += int(args[0]) if args else 1
            applied = True
        elif kind == "gripper_mute" and self.gripper is not None:
            self.gripper.set_link_fault(LinkFault.SILENT)
            timer = threading.Timer(
                float(args[0]) if args else 2.0, self.gripper.set_link_fault, (LinkFault.NONE,)
            )
            timer.daemon = True
            timer.start()
            applied = True
        elif kind == "slip":
            applied = bool(self.world.inject_slip(str(args[0])))
        elif kind == "rsi_burst":
            loss = self._rsi_drops.get(str(args[0]))
            if loss is not None and str(args[0]) in self.rsi:
                loss.arm(int(args[1]) if len(args) > 1 else 25)
                applied = True
        else:
            raise ValueError(f"unknown fault {kind!r}")
        if applied:
            self.injected[kind] = self.injected.get(kind, 0) + 1
        return applied

    # -- the cell's state across a controller restart -----------------------------------
    def _object_states(self) -> dict[str, Any]:
        c = self.world.client
        with self.world.lock:
            return {
                str(i): [list(p) for p in c.getBasePositionAndOrientation(b)]
                for i, b in self.bodies.items()
                if i
            }

    def _robot_states(self) -> dict[str, Any]:
        """Every robot's arm, gripper axes and jaws (``SimWorld.snapshot_robot``), the
        held object by instance id: the tool cell's AUBO, and the log cell's KUKAs (a log
        held mid-milling stays in the rail gripper's jaws, the spacing as it was)."""
        inst_of_body = {b: i for i, b in self.bodies.items()}
        with self.world.lock:
            out = {}
            for r in self.world.robots:
                s = self.world.snapshot_robot(r)
                d = asdict(s)
                d["held_body"] = None if s.held_body is None else inst_of_body.get(s.held_body)
                out[r] = d
            return out

    def _keep_state(self, path: Path) -> None:
        import json
        import os

        tmp = path.with_name(path.name + ".tmp")
        while not self._stop.wait(self.cfg.state_period_s):
            try:
                with self.world.lock:  # objects and robots from the same instant
                    state = {"objects": self._object_states(), "robots": self._robot_states()}
                tmp.write_text(json.dumps(state))
                os.replace(tmp, path)
            except (OSError, ValueError) as exc:  # a full disk must not stop the cell
                log.warning("sim_state_not_saved", file=str(path), error=str(exc))

    def _restore_state(self, path: Path) -> None:
        import json

        if not path.exists():
            return
        try:
            state = json.loads(path.read_text())
            saved, robots = state["objects"], state.get("robots", {})
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            log.warning("sim_state_unreadable", file=str(path), error=str(exc))
            return
        c = self.world.client
        with self.world.lock:
            for i, b in self.bodies.items():
                pose = saved.get(str(i))
                if pose is not None:
                    c.resetBasePositionAndOrientation(b, pose[0], pose[1])
                    c.resetBaseVelocity(b, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        log.warning("sim_state_restored", file=str(path), objects=len(saved))
        try:
            self._restore_robots(robots)
        except (ValueError, KeyError, TypeError, DriverError) as exc:
            log.warning("sim_robots_not_restored", file=str(path), error=str(exc))

    def _restore_robots(self, saved: dict[str, Any]) -> None:
        from drivers.sim.world import RobotSnapshot

        for name, d in saved.items():
            inst = d.get("held_body")
            body = None if inst is None else self.bodies.get(int(inst))
            snap = RobotSnapshot(
                tuple(float(v) for v in d["q_rad"]),
                tuple(tuple(float(v) for v in j) for j in d["jaws"]),  # type: ignore[misc]
                body,
                None if d.get("T_tcp_obj") is None else tuple(float(v) for v in d["T_tcp_obj"]),
                tuple((int(k), float(w)) for k, w in d.get("hold_widths_m", ())),
                # Missing in state files from before the axes were kept: not restored.
                _optional_float(d.get("spacing_m")),
                _optional_float(d.get("theta_rad")),
            )
            self.world.restore_robot(name, snap)
            self._restored.add(name)
            if body is not None and snap.hold_widths_m:
                self._restored_grip[name] = {k: snap.jaws[k][1] for k, _ in snap.hold_widths_m}
            log.warning("sim_robot_restored", robot=name, held=inst,
                        q_rad=[round(v, 3) for v in snap.q_rad],
                        spacing_m=snap.spacing_m, theta_rad=snap.theta_rad)  # fmt: skip

    def do_stop_rsi(self, device: str) -> str:
        emu = self.rsi.pop(device, None)
        if emu is None:
            return "not running"
        emu.stop()
        return str(emu.stop_reason)

    def do_rsi_outputs(self, device: str) -> dict[str, int]:
        emu = self.rsi.get(device)
        return {} if emu is None else dict(emu.outputs())

    def do_milling_error(self) -> tuple[float, int]:
        with self._cut_lock:
            return float(self.cut_max_m), int(self.cut_count)

    def do_injected(self) -> dict[str, int]:
        return dict(self.injected)

    def do_world_state(self, wait_s: float = 0.0) -> dict[str, Any]:
        if wait_s > 0:  # let what is falling land first (the physics thread runs on)
            time.sleep(wait_s)
        with self.world.lock:
            poses = {i: self.world.object_pose(b).tolist() for i, b in self.bodies.items() if i}
            robots = {r: self.world.joint_positions_rad(r).tolist() for r in self.world.robots}
            tcp = {r: self.world.tcp_pose(r).tolist() for r in self.world.robots}
            axes = {r: self.world.axis_values(r) for r in self.world.robots}
            held = {r: self.world.held_body(r) for r in self.world.robots}
            raw_events = self.world.hold_events()
        inst_of_body = {b: i for i, b in self.bodies.items()}
        # (kind, robot, instance id, sim time s, required N, available N, TCP accel m/s²,
        #  over the hold an event ends: peak TCP accel m/s², peak required / available)
        events = [
            (e.kind, e.robot, inst_of_body.get(e.body), round(e.time_s, 3),
             round(e.required_n, 3), round(e.available_n, 3), round(e.accel_m_s2, 3),
             round(e.peak_accel_m_s2, 3), round(e.peak_load, 4))
            for e in raw_events
        ]  # fmt: skip
        return {
            "poses": poses,
            "labels": dict(self.labels),
            "robots": robots,
            "tcp_poses": tcp,  # T_base_tcp per robot, 4x4
            "axes": axes,  # per robot: the gripper's axes ("spacing" m, "theta" rad)
            "held": {r: inst_of_body.get(b) if b is not None else None for r, b in held.items()},
            "hold_events": events,
            "sim_time_s": self.world.sim_time_s,
            "scene_draw": self.scene_draw,  # 0: the seed's scene; k: its k-th redraw
        }

    # -- spindle -------------------------------------------------------------------------
    def _cut_loop(self) -> None:
        sp = self.cfg.spindle
        assert sp is not None
        while not self._stop.wait(sp.cut_period_s):
            emu = self.rsi.get(sp.device)
            on = emu is not None and bool(emu.outputs().get(sp.element, 0))
            if on and not self.cutting:
                with self._cut_lock:
                    self.cut_max_m, self.cut_count = 0.0, 0
            self.cutting = on
            if not on:
                continue
            try:
                res = self.world.spindle_cut(
                    sp.gripper_robot, sp.spindle_robot, sp.feed_m_s, sp.depth_m,
                    sp.log_diameter_m, sp.species,
                )  # fmt: skip
            except DriverError as exc:
                log.warning("sim_cut_failed", error=str(exc))
                continue
            with self._cut_lock:
                self.cut_max_m = max(self.cut_max_m, float(res.deflection_m))
                self.cut_count += 1

    def close(self) -> None:
        self._stop.set()
        for t in (self._cut_thread, self._state_thread):
            if t is not None:
                t.join(2.0)
        for emu in self.rsi.values():
            with contextlib.suppress(Exception):
                emu.stop()
        for emu in (self.aubo, self.gripper):
            if emu is not None:
                with contextlib.suppress(Exception):
                    emu.stop()
        if self.world is not None:
            with contextlib.suppress(Exception):
                self.world.close()


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def _quiet_logging(level: str) -> None:
    """The host's own log lines: ``level`` and above, to stderr (the controller's file
    and console stay the controller's)."""
    import logging
    import sys

    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True, key="ts"),
            structlog.processors.JSONRenderer(),
        ],
        wrapper_class=structlog.make_filtering_bound_logger(
            getattr(logging, level.upper(), logging.WARNING)
        ),
        logger_factory=structlog.PrintLoggerFactory(sys.stderr),
    )


def _child_main(conn: Any, config: SimHostConfig, work_dir: str) -> None:
    """Host process entry point: build, report the addresses, serve until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the controller decides when we stop
    silence_c_stdout()  # pybullet's prints never reach the operator's console
    _quiet_logging(config.log_level)
    host = _Host(config, Path(work_dir))
    try:
        try:
            addresses = host.open()
        except Exception as exc:  # reported to the parent, which raises
            conn.send((False, f"{type(exc).__name__}: {exc}"))
            return
        conn.send((True, addresses))
        while True:
            try:
                name, args = conn.recv()
            except (EOFError, OSError):
                return  # the controller is gone: shut down, leave nothing behind
            if name == "__stop__":
                return
            try:
                conn.send((True, host.handle(name, args)))
            except Exception as exc:  # one failed request; the host keeps serving
                conn.send((False, f"{type(exc).__name__}: {exc}"))
    finally:
        host.close()
        shutil.rmtree(work_dir, ignore_errors=True)  # also when the controller died
        with contextlib.suppress(OSError):
            conn.close()
