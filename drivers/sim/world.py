"""The pybullet world of one simulated run: robots, cell furniture, objects, physics.

One DIRECT client per ``SimWorld`` (never GUI). Every access to the client goes through
``world.lock`` (an ``RLock``); the physics thread (``start()``/``stop()``) takes it for
each fixed step of ``dt_s``. Scene builders may use ``world.client`` while they hold
``world.lock``, or call ``add_object``.

Holding is a rule, not emergent friction: when a closing jaw touches one object with
both fingers, the world checks ``μ Σ F_n ≥ m (g + a)`` (``physics_plants``) at the
commanded finger force and the TCP acceleration ``a`` (second finite difference of the
TCP position over ``accel_window_steps`` steps). If it holds, a fixed constraint joins
the object to the TCP; it is removed when the jaws open (``released``) or the condition
fails, e.g. during a fast transfer (``dropped``): the fingers then stop colliding with
the object, which falls, until the jaws open again. ``cut`` loads a held log with a
cutting force, displaces it by the clamp deflection and reports the milling error.
"""

from __future__ import annotations

import collections
import hashlib
import itertools
import math
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as pb
import structlog
import trimesh
from numpy.typing import NDArray
from pybullet_utils.bullet_client import BulletClient
from scipy.spatial.transform import Rotation

from common.errors import DriverError
from drivers.sim import urdf
from drivers.sim.layout import BinSpec, BoxSpec, LogCellLayout, Pose, ToolCellLayout
from drivers.sim.physics_plants import (
    SPECIES,
    CutInput,
    CutResult,
    clamp_deflection_m,
    cutting_force_n,
    hold_capacity_n,
    hold_required_n,
)
from drivers.sim.plants import RobotWorld

log = structlog.get_logger()

Layout = ToolCellLayout | LogCellLayout
MeshInput = trimesh.Trimesh | Sequence[trimesh.Trimesh] | str | Path
_DEVICE = "sim_world"
DUAL_JAW_PAD_M = urdf.DUAL_PAD_SIZE_M[0]  # a dual-gripper pad's length along the log
DUAL_AXES = ("spacing", "theta")  # the dual gripper's axes besides its jaws
# How the world drives a dual-gripper axis that no one commands (force N, speed m/s or
# rad/s): where it is built, and where a restart puts it back.
_AXIS_HOLD = {"spacing": (2000.0, 0.2), "theta": (1000.0, 1.0)}
CUTTER_LINK = "cutter"  # the spindle's milling cutter (drivers/sim/urdf.spindle)
# A physics thread held up (the camera's render holds the GIL and the world's lock for
# ~80 ms; a loaded CPU) steps at CATCH_UP_RATE times real time until the world's time is
# the wall clock's again: an emulated controller paces its buffered targets by the world's
# time, so a hold-up no longer lengthens every move it falls in (A25: carries with the
# look at the bin in them ran 0.26 s past their plan on average), and the arm's motion in
# the world's time is unchanged. Behind by more than CATCH_UP_MAX_S (a CPU too loaded to
# keep up), the lag is given up instead.
CATCH_UP_RATE = 2.0
CATCH_UP_MAX_S = 0.5


@dataclass(frozen=True)
class HoldConfig:
    """Parameters of the grasp-holding rule and the log clamp."""

    accel_window_steps: int = 12  # finite-difference window of the TCP acceleration
    pad_friction: float = 1.0  # pybullet multiplies it with the object's μ
    release_margin_m: float = 0.002  # opening beyond the grasp width that releases
    clamp_stiffness_n_m: float = 2.0e5  # each dual-gripper jaw, across the log


@dataclass(frozen=True)
class WorldConfig:
    """How the world steps and what it builds."""

    dt_s: float = 1.0 / 240.0
    gravity_m_s2: float = 9.81
    solver_iterations: int = 50
    real_time: bool = True  # the thread paces steps to the wall clock
    furniture: bool = True  # floor, table, bed, bins / infeed, stations
    cache_dir: Path | None = None  # URDF and mesh cache; None: a temp dir per world
    joint_position_gain: float = 0.2
    max_hull_vertices: int = 64  # collision hulls are cut down to this many (speed)
    hold: HoldConfig = HoldConfig()


@dataclass(frozen=True)
class HoldEvent:
    """A grasp changed: ``held``, ``slipped`` (too weak to pick), ``dropped``, ``released``."""

    time_s: float
    robot: str
    body: int
    kind: str
    required_n: float
    available_n: float
    accel_m_s2: float
    # Over the whole hold, on the events that end one (released, dropped): the TCP's
    # peak acceleration (m/s², the holding rule's finite differences) and the grip's
    # peak load, required / available force (1: the grip's limit in the world).
    peak_accel_m_s2: float = 0.0
    peak_load: float = 0.0


@dataclass(frozen=True)
class RobotSnapshot:
    """A robot's hardware state, to carry over a controller restart: the arm stays where
    its brakes hold it, a powered gripper keeps its axes, its jaws and its grip.

    ``T_tcp_obj`` is where the held object hangs in the jaws, without a cut's elastic
    displacement of the log (the load ends with the spindle). ``spacing_m`` and
    ``theta_rad`` are the dual gripper's jaw spacing L and angle θ; None: not saved (a
    robot without them, or a snapshot from before they were kept), the axis is left as
    the world built it.
    """

    q_rad: tuple[float, ...]  # the controller's joint convention
    jaws: tuple[tuple[float, float, float, float], ...]  # (target m, force N, speed m/s, width m)
    held_body: int | None = None
    T_tcp_obj: tuple[float, ...] | None = None  # 16 values, row-major
    hold_widths_m: tuple[tuple[int, float], ...] = ()  # (jaw, width it closed at)
    spacing_m: float | None = None
    theta_rad: float | None = None


@dataclass
class _Jaw:
    model: urdf.JawModel
    fingers: tuple[int, int]
    target_m: float
    force_n: float = 0.0
    speed_m_s: float = 0.05


@dataclass
class _Hold:
    body: int
    constraint: int
    widths_m: dict[int, float]  # holding jaw -> its width when it closed on the object
    pivot_obj: NDArray[np.float64]  # a cut's displacement of the object, undone (``cut``)
    peak_accel_m_s2: float = 0.0  # while held: the TCP's peak acceleration
    peak_load: float = 0.0  # while held: the peak of required / available force


@dataclass
class _Robot:
    name: str
    model: urdf.RobotModel
    body: int
    index: dict[str, int]
    arm: list[int]
    signs: NDArray[np.float64]
    efforts: list[float]
    speeds: list[float]  # joint speed limits (URDF)
    tcp: int
    jaws: list[_Jaw]
    history: collections.deque[NDArray[np.float64]]
    accel_m_s2: float = 0.0
    hold: _Hold | None = None
    ghosts: dict[int, float] = field(default_factory=dict)  # body -> width at ghosting
    milling_error_m: float = 0.0


def _quat(T: NDArray[np.float64]) -> list[float]:
    return [float(v) for v in Rotation.from_matrix(T[:3, :3]).as_quat()]


def _matrix(pos: Sequence[float], orn: Sequence[float]) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(orn), (3, 3))
    T[:3, 3] = pos
    return T


class SimWorld:
    """The pybullet world of one run; a context manager (``open()`` / ``close()``)."""

    def __init__(self, layout: Layout, config: WorldConfig | None = None) -> None:
        self.layout = layout
        self.config = config or WorldConfig()
        self.lock = threading.RLock()
        self._client: BulletClient | None = None
        self._robots: dict[str, _Robot] = {}
        self._objects: dict[int, NDArray[np.float64]] = {}  # body -> com in object frame
        self._furniture: dict[str, int] = {}
        self._events: list[HoldEvent] = []
        self._hooks: list[Callable[[SimWorld], None]] = []
        self._steps = 0
        self._cache: Path | None = None
        self._own_cache = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Create the DIRECT client and build the cell: furniture and robots."""
        with self.lock:
            if self._client is not None:
                return
            if self.config.cache_dir is None:
                self._cache = Path(tempfile.mkdtemp(prefix="cellctl-sim-"))
                self._own_cache = True
            else:
                self._cache = self.config.cache_dir
                self._cache.mkdir(parents=True, exist_ok=True)
            c = BulletClient(connection_mode=pb.DIRECT)
            self._client = c
            c.setGravity(0.0, 0.0, -self.config.gravity_m_s2)
            c.setPhysicsEngineParameter(
                fixedTimeStep=self.config.dt_s, numSolverIterations=self.config.solver_iterations
            )
            if self.config.furniture:
                self._build_furniture()
            if isinstance(self.layout, ToolCellLayout):
                self._load_robot("aubo", urdf.aubo_i5(), self.layout.robot_base,
                                 self.layout.home_q_rad)  # fmt: skip
            else:
                lay = self.layout
                self._load_robot("kuka1", urdf.kr270_r2700("dual_gripper", "kr270_gripper"),
                                 lay.gripper_robot_base, lay.gripper_home_q_rad)  # fmt: skip
                self._load_robot("kuka2", urdf.kr270_r2700("spindle", "kr270_spindle"),
                                 lay.spindle_robot_base, lay.spindle_home_q_rad)  # fmt: skip
            log.info("sim_world_opened", robots=sorted(self._robots), dt_s=self.config.dt_s)

    def close(self) -> None:
        """Stop the thread, disconnect, delete an owned cache; safe to call twice."""
        self.stop()
        with self.lock:
            if self._client is not None:
                self._client.disconnect()
                self._client = None
            if self._own_cache and self._cache is not None:
                shutil.rmtree(self._cache, ignore_errors=True)
            self._robots.clear()
            self._objects.clear()
            self._furniture.clear()

    def __enter__(self) -> SimWorld:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def client(self) -> BulletClient:
        """The pybullet client; use it only while holding ``lock``."""
        if self._client is None:
            raise DriverError("world is not open", _DEVICE)
        return self._client

    @property
    def robots(self) -> tuple[str, ...]:
        """Names of the robots in this world."""
        return tuple(self._robots)

    @property
    def sim_time_s(self) -> float:
        """Simulated time since ``open()``."""
        return self._steps * self.config.dt_s

    def robot_body(self, robot: str) -> int:
        """The pybullet body id of a robot."""
        return self._robot(robot).body

    # ------------------------------------------------------------------ building

    def _box(self, spec: BoxSpec) -> int:
        c = self.client
        half = [s / 2 for s in spec.size_m]
        col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
        vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=list(spec.rgba))
        T = spec.pose.matrix()
        body = int(c.createMultiBody(0.0, col, vis, T[:3, 3].tolist(), _quat(T)))
        c.changeDynamics(body, -1, lateralFriction=spec.friction)
        return body

    def _bin(self, spec: BinSpec) -> int:
        c = self.client
        parts = spec.parts()
        halves = [[v / 2 for v in size] for _, size, _ in parts]
        pos = [list(centre) for _, _, centre in parts]
        kinds = [pb.GEOM_BOX] * len(parts)
        col = c.createCollisionShapeArray(kinds, halfExtents=halves, collisionFramePositions=pos)
        rgba = [[0.15, 0.35, 0.65, 1.0]] * len(parts)
        vis = c.createVisualShapeArray(kinds, halfExtents=halves, visualFramePositions=pos,
                                       rgbaColors=rgba)  # fmt: skip
        T = spec.pose.matrix()
        return int(c.createMultiBody(0.0, col, vis, T[:3, 3].tolist(), _quat(T)))

    def _build_furniture(self) -> None:
        lay = self.layout
        if isinstance(lay, ToolCellLayout):
            boxes = [lay.table, lay.ballast_bed]
            if lay.bed_tray is not None:
                boxes += lay.bed_tray.walls()
        else:
            boxes = [lay.infeed, lay.milling_station, lay.outfeed]
        floor = BoxSpec("floor", (12.0, 12.0, 0.1), Pose((0.0, 0.0, lay.floor_z_m - 0.05)),
                        (0.3, 0.3, 0.3, 1.0))  # fmt: skip
        for spec in [floor, *boxes]:
            self._furniture[spec.name] = self._box(spec)
        if isinstance(lay, ToolCellLayout):
            for b in lay.bins:
                self._furniture[f"bin_{b.class_name}"] = self._bin(b)

    def furniture_body(self, name: str) -> int:
        """Body id of a piece of furniture (``floor``, ``table``, ``ballast_bed``, the
        tray's ``tray_near``, ``tray_far``, ``tray_left``, ``tray_right``, ``bin_<class>``,
        ``infeed``, ``milling_station``, ``outfeed``), e.g. to texture it."""
        with self.lock:
            try:
                return self._furniture[name]
            except KeyError:
                raise DriverError(f"no furniture {name!r}; have {sorted(self._furniture)}",
                                  _DEVICE) from None  # fmt: skip

    def _load_robot(
        self, name: str, model: urdf.RobotModel, base: Pose, q_home: Sequence[float]
    ) -> None:
        c = self.client
        assert self._cache is not None
        T = base.matrix()
        body = int(c.loadURDF(str(model.write(self._cache)), T[:3, 3].tolist(), _quat(T),
                              useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE))  # fmt: skip
        index: dict[str, int] = {}
        efforts: dict[str, float] = {}
        speeds: dict[str, float] = {}
        for i in range(c.getNumJoints(body)):
            info = c.getJointInfo(body, i)
            index[info[1].decode()] = i
            index[info[12].decode()] = i
            efforts[info[1].decode()] = float(info[10])
            speeds[info[1].decode()] = float(info[11])
        jaws = []
        for jm in model.jaws:
            fingers = (index[jm.finger_links[0]], index[jm.finger_links[1]])
            for f in fingers:
                c.changeDynamics(body, f, lateralFriction=self.config.hold.pad_friction,
                                 collisionMargin=0.0002)  # fmt: skip
                c.resetJointState(body, f, jm.max_width_m / 2)
            jaws.append(_Jaw(jm, fingers, jm.max_width_m))
        w = self.config.hold.accel_window_steps
        robot = _Robot(
            name, model, body, index, [index[j] for j in model.arm_joints],
            np.asarray(model.joint_signs, dtype=np.float64),
            [efforts[j] for j in model.arm_joints], [speeds[j] for j in model.arm_joints],
            index[model.tcp_link], jaws,
            collections.deque(maxlen=2 * w + 1),
        )  # fmt: skip
        self._robots[name] = robot
        q_urdf = robot.signs * np.asarray(q_home, dtype=np.float64)
        for i, q in zip(robot.arm, q_urdf, strict=True):
            c.resetJointState(body, i, float(q))
        self._drive_arm(robot, q_urdf)
        for k in range(len(jaws)):
            self._drive_jaw(robot, k)
        if "dg_slide_1" in index:
            self._drive_axis(robot, "spacing", 0.6, *_AXIS_HOLD["spacing"])
            self._drive_axis(robot, "theta", 0.0, *_AXIS_HOLD["theta"])

    # ------------------------------------------------------------------ objects

    def _mesh_file(self, mesh: trimesh.Trimesh) -> str:
        assert self._cache is not None
        data = mesh.export(file_type="obj")
        text = data.decode() if isinstance(data, bytes) else str(data)
        path = self._cache / f"mesh_{hashlib.sha256(text.encode()).hexdigest()[:16]}.obj"
        if not path.exists():
            path.write_text(text)
        return str(path)

    def add_object(
        self,
        mesh_or_path: MeshInput,
        mass_kg: float,
        com_m: Sequence[float] | NDArray[np.float64] | None,
        friction: float,
        T_base_obj: NDArray[np.float64],
        *,
        rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0),
    ) -> int:
        """Add a rigid object; return its body id.

        ``mesh_or_path``: a mesh (collision: its convex hull), a sequence of meshes (a
        compound of their hulls; for non-convex objects such as curved logs) or a mesh
        file. ``com_m`` in the object frame (None: the mesh's centre of mass);
        ``friction`` is the pad-object μ of the holding rule.
        """
        if isinstance(mesh_or_path, str | Path):
            loaded = trimesh.load(str(mesh_or_path), force="mesh")
            if not isinstance(loaded, trimesh.Trimesh):
                raise DriverError(f"{mesh_or_path}: not a single mesh", _DEVICE)
            parts = [loaded]
        elif isinstance(mesh_or_path, trimesh.Trimesh):
            parts = [mesh_or_path]
        else:
            parts = list(mesh_or_path)
        if not parts or mass_kg <= 0.0:
            raise DriverError("add_object needs at least one mesh and a positive mass", _DEVICE)
        whole = parts[0] if len(parts) == 1 else trimesh.util.concatenate(parts)
        if not isinstance(whole, trimesh.Trimesh):
            raise DriverError("add_object: the parts do not form one mesh", _DEVICE)
        com = np.asarray(com_m if com_m is not None else whole.center_mass, dtype=np.float64)
        with self.lock:
            c = self.client
            hulls = [_reduced_hull(p, self.config.max_hull_vertices) for p in parts]
            if len(hulls) == 1:
                col = c.createCollisionShape(
                    pb.GEOM_MESH, vertices=(hulls[0].vertices - com).tolist()
                )
            else:
                files = [self._mesh_file(h) for h in hulls]
                col = c.createCollisionShapeArray(
                    [pb.GEOM_MESH] * len(files), fileNames=files,
                    collisionFramePositions=[(-com).tolist()] * len(files),
                )  # fmt: skip
            vis = c.createVisualShape(
                pb.GEOM_MESH, fileName=self._mesh_file(whole),
                visualFramePosition=(-com).tolist(), rgbaColor=list(rgba),
            )  # fmt: skip
            T = np.asarray(T_base_obj, dtype=np.float64)
            p = T[:3, :3] @ com + T[:3, 3]
            body = int(c.createMultiBody(mass_kg, col, vis, p.tolist(), _quat(T)))
            inertia = self._inertia_diag(whole, mass_kg)
            c.changeDynamics(body, -1, lateralFriction=friction, spinningFriction=0.002,
                             rollingFriction=0.0005, restitution=0.0, collisionMargin=0.0002,
                             localInertiaDiagonal=inertia)  # fmt: skip
            self._objects[body] = com
        return body

    @staticmethod
    def _inertia_diag(mesh: trimesh.Trimesh, mass_kg: float) -> list[float]:
        hull = mesh if mesh.is_volume else mesh.convex_hull
        tensor = np.asarray(hull.moment_inertia) * (mass_kg / max(float(hull.volume), 1e-12))
        return [max(float(v), 1e-7) for v in np.diag(tensor)]

    def remove_object(self, body: int) -> None:
        """Remove an object (releasing any grasp on it)."""
        with self.lock:
            for r in self._robots.values():
                if r.hold is not None and r.hold.body == body:
                    self._end_hold(r, "released", 0.0, 0.0)
                r.ghosts.pop(body, None)
            self.client.removeBody(body)
            self._objects.pop(body, None)

    def object_pose(self, body: int) -> NDArray[np.float64]:
        """``T_base_obj`` of an object (its object frame, not its inertial frame)."""
        with self.lock:
            pos, orn = self.client.getBasePositionAndOrientation(body)
            com = self._objects.get(body)
            if com is None:  # a body added by someone else: its inertial frame offset
                info = self.client.getDynamicsInfo(body, -1)
                T_obj_com = _matrix(info[3], info[4])
                return _matrix(pos, orn) @ np.linalg.inv(T_obj_com)
            T = _matrix(pos, orn)
            T[:3, 3] -= T[:3, :3] @ com
            return T

    # ------------------------------------------------------------------ robots

    def _robot(self, name: str) -> _Robot:
        try:
            return self._robots[name]
        except KeyError:
            raise DriverError(f"no robot {name!r}; have {sorted(self._robots)}", _DEVICE) from None

    def _drive_arm(self, r: _Robot, q_urdf: NDArray[np.float64]) -> None:
        gain = self.config.joint_position_gain
        for i, q, effort, speed in zip(r.arm, q_urdf, r.efforts, r.speeds, strict=True):
            self.client.setJointMotorControl2(
                r.body, i, pb.POSITION_CONTROL, targetPosition=float(q), force=effort,
                positionGain=gain, velocityGain=1.0, maxVelocity=speed,
            )  # fmt: skip

    def command_joints_rad(self, robot: str, q_rad: Sequence[float]) -> None:
        """Joint setpoint in the controller's convention; the motors track it."""
        with self.lock:
            r = self._robot(robot)
            q = np.asarray(q_rad, dtype=np.float64)
            if q.shape != (len(r.arm),):
                raise DriverError(f"{robot}: expected {len(r.arm)} joints, got {q.shape}", _DEVICE)
            self._drive_arm(r, r.signs * q)

    def joint_positions_rad(self, robot: str) -> NDArray[np.float64]:
        """Measured arm joints in the controller's convention."""
        with self.lock:
            r = self._robot(robot)
            states = self.client.getJointStates(r.body, r.arm)
            return r.signs * np.array([s[0] for s in states], dtype=np.float64)

    def joint_torques_nm(self, robot: str) -> NDArray[np.float64]:
        """The torques the arm's joint motors apply now (N m, the controller's signs):
        what holds the arm, its load and anything riding on it against gravity."""
        with self.lock:
            r = self._robot(robot)
            states = self.client.getJointStates(r.body, r.arm)
            return r.signs * np.array([s[3] for s in states], dtype=np.float64)

    def tcp_pose(self, robot: str) -> NDArray[np.float64]:
        """``T_base_tcp`` of a robot now."""
        with self.lock:
            r = self._robot(robot)
            st = self.client.getLinkState(r.body, r.tcp, computeForwardKinematics=True)
            return _matrix(st[4], st[5])

    def flange_pose(self, robot: str) -> NDArray[np.float64]:
        """``T_base_flange`` of a robot now (the cell base frame)."""
        with self.lock:
            r = self._robot(robot)
            link = r.index[r.model.flange_link]
            st = self.client.getLinkState(r.body, link, computeForwardKinematics=True)
            return _matrix(st[4], st[5])

    def tcp_accel_m_s2(self, robot: str) -> float:
        """The TCP acceleration magnitude the holding rule uses (finite differences)."""
        with self.lock:
            return self._robot(robot).accel_m_s2

    def _drive_jaw(self, r: _Robot, k: int) -> None:
        jaw = r.jaws[k]
        for f in jaw.fingers:
            self.client.setJointMotorControl2(
                r.body, f, pb.POSITION_CONTROL, targetPosition=jaw.target_m / 2,
                force=max(jaw.force_n, 1.0), maxVelocity=max(jaw.speed_m_s / 2, 1e-4),
            )  # fmt: skip

    def command_jaw(
        self, robot: str, jaw: int, width_m: float, force_n: float, speed_m_s: float
    ) -> None:
        """Drive a jaw toward ``width_m`` (clamped to its stroke), ``force_n`` per finger."""
        with self.lock:
            r = self._robot(robot)
            j = r.jaws[jaw]
            j.target_m = min(max(width_m, j.model.min_width_m), j.model.max_width_m)
            j.force_n = max(force_n, 0.0)
            j.speed_m_s = max(speed_m_s, 1e-4)
            if r.hold is None or jaw not in r.hold.widths_m:  # a held jaw stays put
                self._drive_jaw(r, jaw)

    def jaw_width_m(self, robot: str, jaw: int) -> float:
        """Opening between a jaw's pads."""
        with self.lock:
            r = self._robot(robot)
            return self._width(r, jaw)

    def _width(self, r: _Robot, k: int) -> float:
        states = self.client.getJointStates(r.body, list(r.jaws[k].fingers))
        return float(states[0][0] + states[1][0])

    def jaw_force_n(self, robot: str, jaw: int) -> float:
        """The commanded per-finger force of a jaw."""
        with self.lock:
            return self._robot(robot).jaws[jaw].force_n

    def jaw_contact(self, robot: str, jaw: int) -> bool:
        """True when a closing jaw touches one object with both fingers."""
        with self.lock:
            r = self._robot(robot)
            if r.hold is not None and jaw in r.hold.widths_m:
                return True
            return self._jaw_body(r, jaw) is not None

    def _jaw_body(self, r: _Robot, k: int) -> int | None:
        jaw = r.jaws[k]
        if jaw.target_m >= self._width(r, k) - 1e-4:
            return None
        touched = []
        for f in jaw.fingers:
            pts = self.client.getContactPoints(bodyA=r.body, linkIndexA=f)
            # Touching, not merely within pybullet's contact margin.
            touched.append({int(p[2]) for p in pts if int(p[2]) != r.body and p[8] < 5e-4})
        common = touched[0] & touched[1]
        return min(common) if common else None

    @staticmethod
    def _axis_joint_names(axis: str) -> list[str]:
        return ["dg_slide_1", "dg_slide_2"] if axis == "spacing" else ["dg_theta"]

    def _has_axis(self, r: _Robot, axis: str) -> bool:
        return all(n in r.index for n in self._axis_joint_names(axis))

    def _axis_joints(self, r: _Robot, axis: str) -> list[int]:
        if not self._has_axis(r, axis):
            raise DriverError(f"{r.name} has no {axis} axis", _DEVICE)
        return [r.index[n] for n in self._axis_joint_names(axis)]

    def _axis_targets(self, r: _Robot, axis: str, value: float) -> list[tuple[int, float]]:
        """The axis's joints and their positions for ``value``, within the joint limits."""
        joints = self._axis_joints(r, axis)
        targets = [-value / 2, value / 2] if axis == "spacing" else [value]
        out = []
        for j, t in zip(joints, targets, strict=True):
            lo, hi = self.client.getJointInfo(r.body, j)[8:10]
            out.append((j, min(max(t, lo), hi)))
        return out

    def _drive_axis(self, r: _Robot, axis: str, value: float, force: float, speed: float) -> None:
        targets = self._axis_targets(r, axis, value)
        for j, t in targets:
            self.client.setJointMotorControl2(
                r.body, j, pb.POSITION_CONTROL, targetPosition=t,
                force=max(force, 1.0), maxVelocity=max(speed / len(targets), 1e-4),
            )  # fmt: skip

    def command_axis(
        self, robot: str, axis: str, value: float, force_n: float, speed: float
    ) -> None:
        """Drive the dual gripper's ``"spacing"`` (L, m) or ``"theta"`` (rad) axis."""
        with self.lock:
            self._drive_axis(self._robot(robot), axis, value, force_n, speed)

    def axis_value(self, robot: str, axis: str) -> float:
        """Current jaw spacing L (m) or angle θ (rad)."""
        with self.lock:
            r = self._robot(robot)
            states = self.client.getJointStates(r.body, self._axis_joints(r, axis))
            if axis == "spacing":
                return float(states[1][0] - states[0][0])
            return float(states[0][0])

    def axis_values(self, robot: str) -> dict[str, float]:
        """The robot's gripper axes now, ``{"spacing": L m, "theta": θ rad}``; {} for a
        robot without a dual gripper."""
        with self.lock:
            r = self._robot(robot)
            return {a: self.axis_value(robot, a) for a in DUAL_AXES if self._has_axis(r, a)}

    def _restore_axis(self, r: _Robot, axis: str, value: float) -> None:
        """Put an axis at ``value`` now, driven to stay there."""
        for j, t in self._axis_targets(r, axis, value):
            self.client.resetJointState(r.body, j, t, 0.0)
        self._drive_axis(r, axis, value, *_AXIS_HOLD[axis])

    # ------------------------------------------------------------------ holding

    def held_body(self, robot: str) -> int | None:
        """The body a robot's gripper holds, if any."""
        with self.lock:
            h = self._robot(robot).hold
            return None if h is None else h.body

    def inject_slip(self, robot: str) -> bool:
        """Make the held object slip out of ``robot``'s gripper now (fault injection);
        False when it holds nothing."""
        with self.lock:
            r = self._robot(robot)
            if r.hold is None:
                return False
            self._end_hold(r, "dropped", 0.0, 0.0)
            return True

    def hold_events(self) -> list[HoldEvent]:
        """Every grasp change so far, oldest first."""
        with self.lock:
            return list(self._events)

    def _graspable(self, body: int) -> bool:
        """A free object: not furniture, not a robot, not static (a jaw can press on those)."""
        if body in self._furniture.values() or any(r.body == body for r in self._robots.values()):
            return False
        return self._mass_friction(body)[0] > 0.0

    def _mass_friction(self, body: int) -> tuple[float, float]:
        c = self.client
        mass = sum(c.getDynamicsInfo(body, i)[0] for i in range(-1, c.getNumJoints(body)))
        mu = float(c.getDynamicsInfo(body, -1)[1]) * self.config.hold.pad_friction
        return float(mass), mu

    def _capacity(self, r: _Robot, body: int, jaws: Sequence[int]) -> tuple[float, float]:
        mass, mu = self._mass_friction(body)
        forces = [
            r.jaws[k].force_n for k in jaws for _ in range(2 * r.jaws[k].model.pads_per_finger)
        ]
        required = hold_required_n(mass, r.accel_m_s2, self.config.gravity_m_s2)
        return hold_capacity_n(mu, forces), required

    def _event(
        self,
        r: _Robot,
        body: int,
        kind: str,
        required: float,
        available: float,
        peaks: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        ev = HoldEvent(
            self.sim_time_s, r.name, body, kind, required, available, r.accel_m_s2, *peaks
        )
        self._events.append(ev)
        log.info(f"grasp_{kind}", robot=r.name, body=body, required_n=round(required, 3),
                 available_n=round(available, 3), accel_m_s2=round(r.accel_m_s2, 3))  # fmt: skip

    def _ghost(self, r: _Robot, body: int, enable: bool, jaws: Sequence[int] | None = None) -> None:
        """Switch collisions between the fingers of ``jaws`` (None: all) and ``body``."""
        c = self.client
        for k in range(len(r.jaws)) if jaws is None else jaws:
            for f in r.jaws[k].fingers:
                for link in range(-1, c.getNumJoints(body)):
                    c.setCollisionFilterPair(r.body, body, f, link, int(enable))

    def _grip_jaw(self, r: _Robot, k: int, width_m: float) -> None:
        """Hold a jaw's fingers where they touched (the constraint carries the object)."""
        for f in r.jaws[k].fingers:
            self.client.setJointMotorControl2(r.body, f, pb.POSITION_CONTROL,
                                              targetPosition=width_m / 2,
                                              force=max(r.jaws[k].force_n, 1.0))  # fmt: skip

    def _end_hold(self, r: _Robot, kind: str, required: float, available: float) -> None:
        h = r.hold
        assert h is not None
        self.client.removeConstraint(h.constraint)
        r.hold = None
        if kind == "dropped":  # the fingers pass through it until the jaws open
            self._ghost(r, h.body, enable=False)
            r.ghosts[h.body] = max(h.widths_m.values())
        else:
            self._ghost(r, h.body, enable=True, jaws=list(h.widths_m))
        for k in h.widths_m:
            self._drive_jaw(r, k)
        self._event(r, h.body, kind, required, available, (h.peak_accel_m_s2, h.peak_load))

    def _update_accel(self, r: _Robot) -> None:
        st = self.client.getLinkState(r.body, r.tcp, computeForwardKinematics=True)
        r.history.append(np.asarray(st[4], dtype=np.float64))
        if len(r.history) == r.history.maxlen:
            w = self.config.hold.accel_window_steps
            h = w * self.config.dt_s
            p = r.history
            r.accel_m_s2 = float(np.linalg.norm(p[-1] - 2 * p[-1 - w] + p[0]) / (h * h))

    def _update_holds(self, r: _Robot) -> None:
        margin = self.config.hold.release_margin_m
        for body, width in list(r.ghosts.items()):
            if all(j.target_m > width + margin for j in r.jaws):
                self._ghost(r, body, enable=True)
                del r.ghosts[body]
        h = r.hold
        if h is not None:
            for k, width in list(h.widths_m.items()):
                if r.jaws[k].target_m > width + margin:  # this jaw opened: it lets go
                    del h.widths_m[k]
                    self._ghost(r, h.body, enable=True, jaws=[k])
                    self._drive_jaw(r, k)
            if not h.widths_m:
                self._end_hold(r, "released", 0.0, 0.0)
                return
            for k in range(len(r.jaws)):  # a further jaw closing on the held object joins
                if k not in h.widths_m and self._jaw_body(r, k) == h.body:
                    self._join_hold(r, h, k)
            available, required = self._capacity(r, h.body, list(h.widths_m))
            h.peak_accel_m_s2 = max(h.peak_accel_m_s2, r.accel_m_s2)
            h.peak_load = max(h.peak_load, required / available if available > 0 else math.inf)
            if available < required:
                self._end_hold(r, "dropped", required, available)
            return
        touching: dict[int, list[int]] = {}
        for k in range(len(r.jaws)):
            touched = self._jaw_body(r, k)
            if touched is not None and touched not in r.ghosts and self._graspable(touched):
                touching.setdefault(touched, []).append(k)
        for body, jaws in touching.items():
            available, required = self._capacity(r, body, jaws)
            if available < required:
                self._ghost(r, body, enable=False)
                r.ghosts[body] = max(self._width(r, k) for k in jaws)
                self._event(r, body, "slipped", required, available)
                continue
            self._start_hold(r, body, jaws, required, available)
            return

    def _join_hold(self, r: _Robot, h: _Hold, k: int) -> None:
        h.widths_m[k] = self._width(r, k)
        self._ghost(r, h.body, enable=False, jaws=[k])
        self._grip_jaw(r, k, h.widths_m[k])

    def _T_tcp_obj(self, r: _Robot, body: int) -> NDArray[np.float64]:
        c = self.client
        st = c.getLinkState(r.body, r.tcp, computeForwardKinematics=True)
        T_obj = _matrix(*c.getBasePositionAndOrientation(body))
        return np.asarray(np.linalg.inv(_matrix(st[4], st[5])) @ T_obj, dtype=np.float64)

    def _attach(self, r: _Robot, body: int) -> _Hold:
        """Fix ``body`` to the TCP where it is now: the constraint is the grasp (the
        fingers stop where they touched and no longer collide with the object, so
        contacts do not fight the constraint)."""
        T_tcp_obj = self._T_tcp_obj(r, body)
        cid = int(self.client.createConstraint(
            r.body, r.tcp, body, -1, pb.JOINT_FIXED, [0, 0, 0],
            T_tcp_obj[:3, 3].tolist(), [0, 0, 0], _quat(T_tcp_obj), [0, 0, 0, 1],
        ))  # fmt: skip
        self.client.changeConstraint(cid, maxForce=1e6)
        r.hold = _Hold(body, cid, {}, np.zeros(3))
        return r.hold

    def _start_hold(
        self, r: _Robot, body: int, jaws: list[int], required: float, available: float
    ) -> None:
        h = self._attach(r, body)
        for k in jaws:
            self._join_hold(r, h, k)
        self._event(r, body, "held", required, available)

    # ------------------------------------------------------------------ restarts

    def snapshot_robot(self, robot: str) -> RobotSnapshot:
        """``robot``'s joints, gripper axes, jaws and grip now (for ``restore_robot`` after
        a restart). The held object's pose is where it hangs in the jaws without the
        displacement of a cut that loads it at this instant: the load is not carried
        over (the spindle stops with the controller that switched it on)."""
        with self.lock:
            r = self._robot(robot)
            q = tuple(float(v) for v in self.joint_positions_rad(robot))
            jaws = tuple(
                (j.target_m, j.force_n, j.speed_m_s, self._width(r, k))
                for k, j in enumerate(r.jaws)
            )
            axes = self.axis_values(robot)
            spacing, theta = axes.get("spacing"), axes.get("theta")
            h = r.hold
            if h is None:
                return RobotSnapshot(q, jaws, spacing_m=spacing, theta_rad=theta)
            # Where the object hangs, less the cut's displacement: the constraint holds
            # the object's point ``pivot_obj`` at the grasp's origin.
            T = self._T_tcp_obj(r, h.body)
            T[:3, 3] = T[:3, :3] @ h.pivot_obj + T[:3, 3]
            return RobotSnapshot(
                q, jaws, h.body, tuple(float(v) for v in T.reshape(-1)),
                tuple(sorted(h.widths_m.items())), spacing, theta,
            )  # fmt: skip

    def restore_robot(self, robot: str, snap: RobotSnapshot) -> None:
        """Put ``robot`` back as ``snap`` found it, before the world runs: joints, gripper
        axes and jaws where they were, driven to stay there (a jaw holding nothing stops
        where it stood, a holding jaw keeps its target and force), and the held object
        (if any) in the jaws again at the same pose relative to the TCP. A restored grip is not a
        new pick (no ``held`` event); the arm stands still (no acceleration from the
        jump to the restored pose)."""
        with self.lock:
            r = self._robot(robot)
            c = self.client
            if len(snap.q_rad) != len(r.arm) or len(snap.jaws) != len(r.jaws):
                raise DriverError(f"{robot}: snapshot does not fit this robot", _DEVICE)
            axes = {"spacing": snap.spacing_m, "theta": snap.theta_rad}
            for axis, value in axes.items():
                if value is not None and not self._has_axis(r, axis):
                    raise DriverError(f"{robot}: snapshot has a {axis} axis, the robot not",
                                      _DEVICE)  # fmt: skip
            if r.hold is not None:
                self._end_hold(r, "released", 0.0, 0.0)
            q_urdf = r.signs * np.asarray(snap.q_rad, dtype=np.float64)
            for i, q in zip(r.arm, q_urdf, strict=True):
                c.resetJointState(r.body, i, float(q), 0.0)
            self._drive_arm(r, q_urdf)
            for axis, value in axes.items():  # θ turns the TCP: before the held object
                if value is not None:
                    self._restore_axis(r, axis, value)
            r.history.clear()
            r.accel_m_s2 = 0.0
            holding = {k for k, _ in snap.hold_widths_m} if snap.held_body is not None else set()
            for k, (target, force, speed, width) in enumerate(snap.jaws):
                j = r.jaws[k]
                # A holding jaw keeps its target (opening it releases); one that was on
                # its way stops where it stands, as its drive reports after the restart.
                j.target_m = target if k in holding else width
                j.force_n, j.speed_m_s = force, speed
                for f in j.fingers:
                    c.resetJointState(r.body, f, width / 2, 0.0)
                self._drive_jaw(r, k)
            if snap.held_body is None or snap.T_tcp_obj is None:
                return
            st = c.getLinkState(r.body, r.tcp, computeForwardKinematics=True)
            T_obj = _matrix(st[4], st[5]) @ np.asarray(snap.T_tcp_obj).reshape(4, 4)
            c.resetBasePositionAndOrientation(snap.held_body, T_obj[:3, 3].tolist(), _quat(T_obj))
            c.resetBaseVelocity(snap.held_body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
            h = self._attach(r, snap.held_body)
            for k, width in snap.hold_widths_m:
                h.widths_m[k] = width
                self._ghost(r, h.body, enable=False, jaws=[k])
                self._grip_jaw(r, k, width)

    # ------------------------------------------------------------------ milling

    def cut(self, robot: str, cut: CutInput) -> CutResult:
        """Load the log held by ``robot``'s dual gripper with one cut; return the error.

        The log is displaced by the deflection along ``cut.direction_base`` (the previous
        cut's displacement is undone first); ``milling_error_m(robot)`` keeps the value.
        """
        with self.lock:
            r = self._robot(robot)
            if len(r.jaws) < 2 or "dg_slide_1" not in r.index:
                raise DriverError(f"{robot} has no dual gripper to mill in", _DEVICE)
            force = cutting_force_n(cut)
            slides = self.client.getJointStates(r.body, self._axis_joints(r, "spacing"))
            x1, x2 = float(slides[0][0]), float(slides[1][0])
            if r.hold is not None and len(r.hold.widths_m) == 1:  # one jaw: a short clamp
                x = x1 if 0 in r.hold.widths_m else x2
                x1, x2 = x - DUAL_JAW_PAD_M / 2, x + DUAL_JAW_PAD_M / 2
            T_tcp = self.tcp_pose(robot)
            p_tcp = np.linalg.inv(T_tcp) @ np.array([*cut.p_base_m, 1.0])
            x = float(p_tcp[0])
            if r.hold is None:
                r.milling_error_m = math.inf
                return CutResult(False, force, math.inf, x2 - x1, x)
            sp = SPECIES[cut.species]
            defl = clamp_deflection_m(force, x, x1, x2, self.config.hold.clamp_stiffness_n_m,
                                      sp.youngs_modulus_pa, cut.log_diameter_m)  # fmt: skip
            d = np.asarray(cut.direction_base, dtype=np.float64)
            d /= np.linalg.norm(d)
            R_obj = _matrix(*self.client.getBasePositionAndOrientation(r.hold.body))[:3, :3]
            r.hold.pivot_obj = -R_obj.T @ (defl * d)
            pivot = r.hold.pivot_obj.tolist()
            self.client.changeConstraint(r.hold.constraint, jointChildPivot=pivot, maxForce=1e6)
            r.milling_error_m = defl
            log.debug("cut_applied", robot=robot, force_n=round(force, 2),
                      deflection_m=defl, position_m=x)  # fmt: skip
            return CutResult(True, force, defl, x2 - x1, x)

    def spindle_cut(
        self,
        gripper_robot: str,
        spindle_robot: str,
        feed_m_s: float,
        depth_m: float,
        log_diameter_m: float,
        species: str = "pine",
    ) -> CutResult:
        """``cut`` at the spindle robot's cutter tip, pushing along its motion (the feed).

        A cutter standing still pushes along its own axis (a plunge). A cutter that turns
        in the air (on its way to the pocket, or run out past the log's side) cuts
        nothing: the force is zero and the log springs back.
        """
        with self.lock:
            s = self._robot(spindle_robot)
            held = self._robot(gripper_robot).hold
            if held is not None and not self.cutter_in(spindle_robot, held.body):
                depth_m = 0.0
            T = self.tcp_pose(spindle_robot)
            p = s.history
            step = p[-1] - p[-2] if len(p) >= 2 else np.zeros(3)
            moving = np.linalg.norm(step) > 1e-3 * self.config.dt_s  # faster than 1 mm/s
            direction = step if moving else T[:3, 2]
            cut = CutInput(
                (float(T[0, 3]), float(T[1, 3]), float(T[2, 3])),
                (float(direction[0]), float(direction[1]), float(direction[2])),
                feed_m_s, depth_m, log_diameter_m, species,
            )  # fmt: skip
            return self.cut(gripper_robot, cut)

    def cutter_in(self, spindle_robot: str, body: int) -> bool:
        """True when the cutter of ``spindle_robot`` touches or is inside ``body``'s
        collision shape (a log's hull: wood already milled away still counts)."""
        with self.lock:
            s = self._robot(spindle_robot)
            link = s.index.get(CUTTER_LINK)
            if link is None:
                raise DriverError(f"{spindle_robot} has no {CUTTER_LINK!r} link", _DEVICE)
            pts = self.client.getClosestPoints(bodyA=body, bodyB=s.body, distance=0.0,
                                               linkIndexB=link)  # fmt: skip
            return any(float(c[8]) <= 0.0 for c in pts or ())

    def milling_error_m(self, robot: str) -> float:
        """Deflection of the held log at the last cut (inf if nothing held it)."""
        with self.lock:
            return self._robot(robot).milling_error_m

    # ------------------------------------------------------------------ stepping

    def add_step_hook(self, hook: Callable[[SimWorld], None]) -> None:
        """Call ``hook(world)`` after every step, with ``lock`` held (keep it short)."""
        with self.lock:
            self._hooks.append(hook)

    def _step_locked(self) -> None:
        self.client.stepSimulation()
        self._steps += 1
        for r in self._robots.values():
            self._update_accel(r)
            if r.jaws:
                self._update_holds(r)
        for hook in self._hooks:
            hook(self)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` fixed steps now (tests, scene settling); not while the thread runs."""
        if self.running:
            raise DriverError("the physics thread is stepping this world", _DEVICE)
        with self.lock:
            for _ in range(n):
                self._step_locked()

    @property
    def running(self) -> bool:
        """True while the physics thread steps the world."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Start the physics thread (fixed ``dt_s``; paced to the wall clock if real_time)."""
        with self.lock:
            self.client  # noqa: B018 - raises if the world is not open
            if self.running:
                return
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim-physics", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the physics thread and wait for it; safe to call twice."""
        thread = self._thread
        if thread is None:
            return
        self._stop.set()
        thread.join(timeout_s)
        if thread.is_alive():
            raise DriverError("physics thread did not stop", _DEVICE)
        self._thread = None

    def _run(self) -> None:
        dt = self.config.dt_s
        next_t = time.monotonic()
        while not self._stop.is_set():
            step_start = time.monotonic()
            with self.lock:
                self._step_locked()
            if not self.config.real_time:
                continue
            next_t, wait_s = pace_step(next_t + dt, time.monotonic(), step_start, dt)
            if wait_s > 0.0:
                self._stop.wait(wait_s)


def pace_step(due: float, now: float, step_start: float, dt: float) -> tuple[float, float]:
    """When the next physics step is due and how long to wait for it (both s, on one
    monotonic clock): ``due`` is when it falls due on the real-time grid, ``step_start``
    when the last step began. Ahead, it waits for ``due``; behind, it steps every
    ``dt / CATCH_UP_RATE`` (at once where a step takes longer) until caught up; behind by
    more than ``CATCH_UP_MAX_S``, the grid starts again from ``now``."""
    if due > now:
        return due, due - now
    if due < now - CATCH_UP_MAX_S:
        return now, 0.0
    return due, max(step_start + dt / CATCH_UP_RATE - now, 0.0)


def _reduced_hull(mesh: trimesh.Trimesh, max_vertices: int) -> trimesh.Trimesh:
    """The convex hull of at most ``max_vertices`` of the hull's vertices.

    Farthest-point sampling keeps the extremes, so the hull shrinks by little (about
    1 mm on a 10 cm log slice at 64 vertices) while contact tests get much cheaper.
    """
    hull: trimesh.Trimesh = mesh.convex_hull
    v = np.asarray(hull.vertices)
    if len(v) <= max_vertices:
        return hull
    chosen = [int(np.argmax(np.linalg.norm(v - v.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(v - v[chosen[0]], axis=1)
    for _ in range(max_vertices - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(v - v[chosen[-1]], axis=1))
    reduced: trimesh.Trimesh = trimesh.convex.convex_hull(v[chosen])
    return reduced


def convex_slices(mesh: trimesh.Trimesh, n: int) -> list[trimesh.Trimesh]:
    """Convex slices of a long mesh along its x axis (a compound for a curved log)."""
    v = np.asarray(mesh.vertices)
    edges = np.linspace(v[:, 0].min(), v[:, 0].max(), n + 1)
    out = []
    for a, b in itertools.pairwise(edges):
        sel = v[(v[:, 0] >= a - 1e-3) & (v[:, 0] <= b + 1e-3)]
        out.append(trimesh.convex.convex_hull(sel))
    return out


def _conforms(world: SimWorld) -> RobotWorld:
    """Never called: mypy checks here that ``SimWorld`` is the plants' ``RobotWorld``."""
    return world
