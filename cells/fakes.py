"""In-process fakes of the devices, perception and planning, for tests of states.

Not a simulator: no physics and no protocol. The fake world (objects on the bed, what
the gripper holds, what went into which bin) persists in ``fake_world.json`` in the run
directory, written atomically, because the physical world outlives a controller crash
— the crash tests rely on that. Motions take ``motion_time_s`` and are interruptible.
Faults can be injected at random (``fault_rate``) or on demand (``inject``), and the
process can be made to kill itself at named moments of the carry and release
(``crash_plan.json`` in the run directory, see ``CrashPlan``), for the kill tests.
"""

from __future__ import annotations

import json
import os
import random
import signal
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.errors import DriverError, DriverTimeout
from drivers.base import (
    HALT_DETAIL,
    HALT_LATCHED_DETAIL,
    ArmStatus,
    CameraIntrinsics,
    GripperStatus,
    GripResult,
    JointPath,
    MotionOutcome,
    MotionResult,
    RGBDFrame,
)
from states.faults import FaultCause
from states.services import (
    NOTHING_DONE,
    CellPlan,
    DeviceCheck,
    GraspSpec,
    MillStep,
    Percept,
    Segment,
    Target,
    WorkDone,
)
from states.table import CellKind

TOOL_CLASSES = ("drill", "hammer", "pliers", "screwdriver", "wrench")
TOOL_WIDTH_M = {
    "drill": 0.060,
    "hammer": 0.035,
    "pliers": 0.025,
    "screwdriver": 0.022,
    "wrench": 0.018,
}


def _write_json_atomic(path: Path, data: object) -> None:
    """Temp file, fsync, rename: a kill leaves the old file or the new one, never half."""
    tmp = path.with_suffix(".tmp")
    with tmp.open("w") as f:
        json.dump(data, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class FakeWorld:
    """Objects, the gripper's hold and the bins, persisted across controller restarts."""

    FILE = "fake_world.json"

    def __init__(self, run_dir: Path, cell: CellKind, n_objects: int, seed: int) -> None:
        self.path = run_dir / self.FILE
        self._lock = threading.RLock()
        if self.path.exists():
            self.data: dict[str, Any] = json.loads(self.path.read_text())
        else:
            rng = random.Random(seed)
            objects = []
            for i in range(n_objects):
                label = TOOL_CLASSES[i % 5] if cell == "tools" else f"log{i:03d}"
                width = TOOL_WIDTH_M[label] if cell == "tools" else 0.10
                objects.append(
                    {
                        "key": f"obj{i:03d}",
                        "label": label,
                        "p_base_m": [rng.uniform(0.3, 0.6), rng.uniform(-0.3, 0.3), 0.02],
                        "width_m": width,
                        "state": "scene",  # scene | held | binned
                        "drops": 0,
                    }
                )
            self.data = {"cell": cell, "objects": objects, "held": None}
            self.save()

    def save(self) -> None:
        """Write atomically (temp file, fsync, rename)."""
        with self._lock:
            _write_json_atomic(self.path, self.data)

    def visible(self) -> list[dict[str, Any]]:
        """Objects lying in the scene."""
        with self._lock:
            return [o for o in self.data["objects"] if o["state"] == "scene"]

    def find(self, key: str) -> dict[str, Any] | None:
        """The object with ``key``."""
        with self._lock:
            return next((o for o in self.data["objects"] if o["key"] == key), None)

    def grab(self, key: str) -> dict[str, Any] | None:
        """Take the object into the gripper if it is in the scene."""
        with self._lock:
            obj = self.find(key)
            if obj is None or obj["state"] != "scene":
                return None
            obj["state"] = "held"
            self.data["held"] = key
            self.save()
            return obj

    def release(self, into_bin: bool) -> str | None:
        """Let go of the held object, into its bin or back onto the bed."""
        with self._lock:
            key = self.data["held"]
            if key is None:
                return None
            obj = self.find(key)
            assert obj is not None
            obj["state"] = "binned" if into_bin else "scene"
            if into_bin:
                obj["drops"] += 1
            self.data["held"] = None
            self.save()
            return str(key)

    def held(self) -> dict[str, Any] | None:
        """The held object, if any."""
        with self._lock:
            key = self.data["held"]
            return self.find(key) if key else None


CRASH_POINTS = ("carry", "carry_end", "release_open", "release_opened", "after_release")


class CrashPlan:
    """SIGKILL this process at the next moments named in ``crash_plan.json`` (a list, in
    order: ``carry`` while carrying to a bin, ``carry_end`` at the hold check over it,
    ``release_open`` just before the jaws open, ``release_opened`` just after the tool fell
    into the bin, ``after_release`` as the arm leaves the bin). The point is struck off the
    file (written atomically) before the kill, so the next process goes on to the next."""

    FILE = "crash_plan.json"

    def __init__(self, run_dir: Path) -> None:
        self.path = run_dir / self.FILE
        self._points: list[str] = []
        if self.path.exists():
            self._points = [str(p) for p in json.loads(self.path.read_text())]

    def at(self, point: str) -> None:
        """Die here if ``point`` is next in the plan."""
        if not self._points or self._points[0] != point:
            return
        self._points.pop(0)
        _write_json_atomic(self.path, self._points)
        os.kill(os.getpid(), signal.SIGKILL)


class FaultInjector:
    """Random faults at ``rate`` per opportunity plus ones queued by a test."""

    def __init__(self, rate: float, seed: int, crash: CrashPlan | None = None) -> None:
        self.crash = crash
        self.rate = rate
        self._rng = random.Random(seed)
        self._queued: dict[str, int] = {}
        self._lock = threading.Lock()
        self.injected: list[str] = []

    def inject(self, where: str, times: int = 1) -> None:
        """Make the next ``times`` opportunities at ``where`` fail."""
        with self._lock:
            self._queued[where] = self._queued.get(where, 0) + times

    def fires(self, where: str) -> bool:
        """Should the operation at ``where`` fail now?"""
        with self._lock:
            n = self._queued.get(where, 0)
            if n > 0:
                self._queued[where] = n - 1
                self.injected.append(where)
                return True
            if self.rate > 0 and self._rng.random() < self.rate:
                self.injected.append(where)
                return True
            return False

    def crash_point(self, point: str) -> None:
        """Where a kill test may stop the process (see ``CrashPlan``)."""
        if self.crash is not None:
            self.crash.at(point)


class FakeArm:
    """An arm that takes ``motion_time_s`` per segment and knows where it went."""

    def __init__(self, name: str, motion_time_s: float, faults: FaultInjector) -> None:
        self.name = name
        self._motion_time_s = motion_time_s
        self._faults = faults
        self._stop = threading.Event()
        self._halted = threading.Event()
        self._q = np.zeros(6)
        self.location = "home"
        self.connected = False

    def connect(self, timeout_s: float) -> None:
        """Connect (refused when a fault is injected at ``connect:<name>``)."""
        if self._faults.fires(f"connect:{self.name}"):
            raise DriverError("connection refused", self.name)
        self.connected = True

    def close(self) -> None:
        """Disconnect."""
        self.connected = False

    def status(self) -> ArmStatus:
        """Always healthy unless a fault is injected."""
        return ArmStatus(self.connected, True, tuple(self._q))

    def joint_positions_rad(self) -> NDArray[np.float64]:
        """Current joints."""
        return self._q.copy()

    def move_path(self, path: JointPath, timeout_s: float) -> MotionResult:
        """Take ``motion_time_s``; interruptible by ``stop_now`` and ``halt_now``."""
        start = time.monotonic()
        self._stop.clear()
        if self._halted.is_set():  # after the clear: halt_now sets the latch first
            return MotionResult(MotionOutcome.STOPPED, tuple(self._q), 0.0, HALT_LATCHED_DETAIL)
        if self._faults.fires(f"move:{self.name}:{path.label.split(':')[0]}"):
            return MotionResult(MotionOutcome.FAULT, tuple(self._q), 0.0, "drive fault")
        if path.label.startswith("bin:"):
            self._faults.crash_point("carry")
        elif self.location.startswith("bin:"):
            self._faults.crash_point("after_release")
        if self._motion_time_s > timeout_s:
            self._stop.wait(timeout_s)
            raise DriverTimeout("motion did not finish", self.name, timeout_s)
        if self._stop.wait(self._motion_time_s):
            detail = HALT_DETAIL if self._halted.is_set() else ""
            return MotionResult(
                MotionOutcome.STOPPED, tuple(self._q), time.monotonic() - start, detail
            )
        gate = path.then_gate if path.then is not None else None
        if gate is not None and not gate.wait(max(timeout_s - (time.monotonic() - start), 0)):
            raise DriverTimeout("the path's gate was never set", self.name, timeout_s)
        if path.waypoints_rad:
            self._q = np.asarray(path.final_rad, dtype=np.float64)
        self.location = path.label
        return MotionResult(MotionOutcome.FINISHED, tuple(self._q), time.monotonic() - start)

    def stop_now(self) -> None:
        """Interrupt the current motion."""
        self._stop.set()

    def halt_now(self) -> None:
        """Interrupt the current motion and refuse the next ones until ``release_halt``."""
        self._halted.set()
        self._stop.set()

    def release_halt(self) -> None:
        """Let motions run again."""
        self._halted.clear()


class FakeGripper:
    """Jaws that hold whatever object the picker arm was sent to."""

    def __init__(self, name: str, world: FakeWorld, arm: FakeArm, faults: FaultInjector) -> None:
        self.name = name
        self._world = world
        self._arm = arm
        self._faults = faults
        self._width_m = 0.12
        self.connected = False

    def connect(self, timeout_s: float) -> None:
        """Connect."""
        if self._faults.fires(f"connect:{self.name}"):
            raise DriverError("no response on the serial line", self.name)
        self.connected = True

    def close(self) -> None:
        """Disconnect."""
        self.connected = False

    def status(self) -> GripperStatus:
        """Contact while the world says we hold something."""
        if self._faults.fires(f"status:{self.name}"):
            raise DriverTimeout("no response", self.name, 0.1)
        held = self._world.held()
        if held is not None and self._arm.location.startswith("bin:"):
            self._faults.crash_point("carry_end")
        airborne = self._arm.location.startswith(("lift:", "bin:", "present:"))
        if held is not None and airborne and self._faults.fires("slip"):
            self._world.release(into_bin=False)
            held = None
        return GripperStatus(True, held is not None, self._width_m)

    def open(self, width_m: float, timeout_s: float) -> GripResult:
        """Open; over a bin the held object lands in it."""
        if self._faults.fires(f"open:{self.name}"):
            raise DriverTimeout("no response", self.name, timeout_s)
        over_bin = self._arm.location.startswith("bin:")
        if over_bin and self._world.held() is not None:
            self._faults.crash_point("release_open")
        if self._world.release(into_bin=over_bin) is not None and over_bin:
            self._faults.crash_point("release_opened")
        self._width_m = width_m
        return GripResult(False, width_m, 0.0)

    def grip(
        self, width_m: float, force_n: float, speed_m_s: float, timeout_s: float
    ) -> GripResult:
        """Close; grab the object the arm approached, if it is still there."""
        if self._faults.fires(f"grip:{self.name}"):
            raise DriverTimeout("no response", self.name, timeout_s)
        loc = self._arm.location
        key = loc.split(":", 1)[1] if loc.startswith("approach:") else None
        obj = self._world.grab(key) if key else None
        if obj is None:
            self._width_m = width_m
            return GripResult(False, width_m, 0.0)
        self._width_m = float(obj["width_m"])
        return GripResult(True, self._width_m, force_n)

    def stop_now(self) -> None:
        """Nothing moves long enough to stop."""


class FakeCamera:
    """A blank 64×48 frame."""

    name = "camera"

    def __init__(self, faults: FaultInjector) -> None:
        self._faults = faults
        self._n = 0

    def connect(self, timeout_s: float) -> None:
        """Connect."""
        if self._faults.fires("connect:camera"):
            raise DriverError("no RealSense device found", "camera")

    def close(self) -> None:
        """Disconnect."""

    def intrinsics(self) -> CameraIntrinsics:
        """Small intrinsics."""
        return CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)

    def capture(self, timeout_s: float) -> RGBDFrame:
        """One frame, or a timeout when a frame drop is injected."""
        if self._faults.fires("frame"):
            raise DriverTimeout("no frame", "camera", timeout_s)
        self._n += 1
        return RGBDFrame(
            np.zeros((48, 64, 3), np.uint8),
            np.ones((48, 64), np.float32),
            self.intrinsics(),
            time.time(),
            self._n,
        )


class FakeOutputs:
    """Digital outputs held in a dict."""

    def __init__(self) -> None:
        self._values: dict[str, bool] = {"spindle_on": False}

    def set_output(self, name: str, value: bool) -> None:
        """Set one output."""
        self._values[name] = value

    def outputs(self) -> dict[str, bool]:
        """All outputs."""
        return dict(self._values)


@dataclass(frozen=True)
class FakeCellSpec:
    """Roles of a fake cell."""

    arm_roles: tuple[str, ...]
    gripper_role: str


SPECS: Mapping[str, FakeCellSpec] = {
    "tools": FakeCellSpec(("picker",), "finray"),
    "logs": FakeCellSpec(("handling", "milling"), "rail"),
}


class FakeDevices:
    """The ``Devices`` service over fake arms, gripper and camera."""

    def __init__(
        self, cell: CellKind, world: FakeWorld, motion_time_s: float, faults: FaultInjector
    ) -> None:
        spec = SPECS[cell]
        self.faults = faults
        self.world = world
        self.arms = {r: FakeArm(r, motion_time_s, faults) for r in spec.arm_roles}
        picker = self.arms[spec.arm_roles[0]]
        self.grippers = {spec.gripper_role: FakeGripper(spec.gripper_role, world, picker, faults)}
        self.cam = FakeCamera(faults)
        self.outs = FakeOutputs() if cell == "logs" else None
        self._stop = threading.Event()

    def connect_all(self, timeout_s: float) -> list[DeviceCheck]:
        """Connect every fake device."""
        checks = []
        devices: list[Any] = [*self.arms.values(), *self.grippers.values(), self.cam]
        for d in devices:
            try:
                d.connect(timeout_s)
                checks.append(DeviceCheck(d.name, True, "connected"))
            except DriverError as exc:
                checks.append(DeviceCheck(d.name, False, str(exc)))
        return checks

    def self_check(self, timeout_s: float) -> list[DeviceCheck]:
        """Arm status, gripper open-close, one frame."""
        checks = [
            DeviceCheck(a.name, a.status().connected, "arm ready") for a in self.arms.values()
        ]
        for g in self.grippers.values():
            try:
                if self.world.held() is None:
                    g.grip(0.01, 5.0, 0.05, timeout_s)
                    g.open(0.12, timeout_s)
                checks.append(DeviceCheck(g.name, True, "open-close ok"))
            except DriverError as exc:
                checks.append(DeviceCheck(g.name, False, str(exc)))
        try:
            self.cam.capture(timeout_s)
            checks.append(DeviceCheck("camera", True, "frame ok"))
        except DriverError as exc:
            checks.append(DeviceCheck("camera", False, str(exc)))
        return checks

    def arm(self, role: str) -> FakeArm:
        """Arm by role."""
        return self.arms[role]

    def gripper(self, role: str) -> FakeGripper:
        """Gripper by role."""
        return self.grippers[role]

    def camera(self) -> FakeCamera:
        """The camera."""
        return self.cam

    def outputs(self) -> FakeOutputs | None:
        """Spindle output on the log cell."""
        return self.outs

    def hold(self, gripper_role: str, duration_s: float) -> bool:
        """Wait, interruptibly; True while still holding."""
        self._stop.clear()
        self._stop.wait(duration_s)
        return self.grippers[gripper_role].status().object_detected

    def stop_all_now(self) -> None:
        """Stop every arm."""
        self._stop.set()
        for a in self.arms.values():
            a.stop_now()

    def halt_all_now(self) -> None:
        """Halt every arm (latched until ``release_halt_all``)."""
        self._stop.set()
        for a in self.arms.values():
            a.halt_now()

    def release_halt_all(self) -> None:
        """Let every arm move again."""
        for a in self.arms.values():
            a.release_halt()

    def close_all(self) -> None:
        """Disconnect all."""
        for a in self.arms.values():
            a.close()


class FakePerception:
    """Targets straight from the fake world."""

    source = "fake"

    def __init__(self, world: FakeWorld, camera: FakeCamera, faults: FaultInjector) -> None:
        self._world = world
        self._camera = camera
        self._faults = faults

    def perceive(self, cell: CellKind, timeout_s: float) -> Percept:
        """Every object lying in the scene, unless a miss is injected."""
        self._camera.capture(timeout_s)
        if self._faults.fires("perception_miss"):
            return Percept((), False, 1, self.source, "injected miss")
        targets = []
        for o in self._world.visible():
            T = np.eye(4)
            T[:3, 3] = o["p_base_m"]
            targets.append(Target(o["key"], o["label"], 0.9, T, (0.2, float(o["width_m"]), 0.03)))
        return Percept(tuple(targets), True, 1, self.source, keys_stable=True)


def _seg(role: str, label: str, q: tuple[float, ...] = (0.0,) * 6) -> Segment:
    return Segment(role, JointPath((q,), 1.0, label))


class FakePlanner:
    """Plans whose segments are labelled with where they go; two joints per log."""

    source = "fake"

    def __init__(self, cell: CellKind, faults: FaultInjector) -> None:
        self.cell = cell
        self._faults = faults
        self._spec = SPECS[cell]

    def plan(
        self,
        target: Target,
        q_by_role: Mapping[str, tuple[float, ...]],
        done: WorkDone = NOTHING_DONE,
    ) -> CellPlan:
        """A plan (a log's joints not in ``done``), or an injected IK or collision failure."""
        if self._faults.fires("ik_unreachable"):
            return CellPlan(False, FaultCause.IK_UNREACHABLE, "injected: no IK solution")
        if self._faults.fires("collision_risk"):
            return CellPlan(False, FaultCause.COLLISION_RISK, "injected: path too close")
        picker = self._spec.arm_roles[0]
        width = target.extent_m[1]
        grasp = GraspSpec(
            self._spec.gripper_role, width + 0.03, max(width - 0.01, 0.0), 20.0, 0.05, width, 0.005
        )
        mill = self._mill(done) if self.cell == "logs" else ()
        bin_label = target.label if self.cell == "tools" else "outfeed"
        return CellPlan(
            ok=True,
            grasp_label="top_center",
            approach=(_seg(picker, f"approach:{target.key}"),),
            grasp=grasp,
            lift=(_seg(picker, f"lift:{target.key}"),),
            mill=mill,
            carry=(_seg(picker, f"bin:{bin_label}"),),
            release_width_m=width + 0.03,
            hold={"key": target.key} if self.cell == "logs" else {},
        )

    @staticmethod
    def _mill(done: WorkDone) -> tuple[MillStep, ...]:
        """Two joints per log, less those ``done`` holds."""
        return tuple(
            MillStep(
                f"J{j}",
                (_seg("handling", f"present:J{j}"),),
                (_seg("milling", f"cut:J{j}"),),
                (_seg("milling", f"retract:J{j}"),),
                "spindle_on",
                0.45 / 60.0,
                0.5e-3,
            )
            for j in range(2)
            if f"J{j}" not in done.joints
        )

    def resume_transfer(
        self,
        label: str,
        q_by_role: Mapping[str, tuple[float, ...]],
        done: WorkDone = NOTHING_DONE,
    ) -> CellPlan:
        """A tool: carry to ``label``'s bin and release. A log: its joints not in ``done``,
        then the outfeed (refused when its grasp was not kept)."""
        picker = self._spec.arm_roles[0]
        grasp = GraspSpec(self._spec.gripper_role, 0.12, 0.0, 0.0, 0.05, 0.0, 0.0)
        if self.cell == "logs":
            if not done.grasp:
                return CellPlan(False, FaultCause.IK_UNREACHABLE, f"{label}: no grasp kept")
            return CellPlan(ok=True, grasp_label="resumed", grasp=grasp, mill=self._mill(done),
                            carry=(_seg(picker, "bin:outfeed"),), release_width_m=0.12,
                            hold=done.grasp)  # fmt: skip
        return CellPlan(ok=True, grasp_label="resumed", grasp=grasp,
                        carry=(_seg(picker, f"bin:{label}"),), release_width_m=0.12)  # fmt: skip

    def grasp_blocked(self, target: Target) -> str:
        """Never: the fakes' objects have no neighbours."""
        return ""

    def blocked_points(self, target: Target) -> int | None:
        """None met: the fakes' objects have no neighbours."""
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
        """Never: the fakes have no kinematics (their carry is not watched)."""
        return False

    def retreat(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """Straight up."""
        return (_seg(role, "retreat"),)

    def home(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """Home."""
        return (_seg(role, "home"),)


class FakeMilling:
    """Joint errors well inside tolerance, unless a test sets one."""

    def __init__(self, faults: FaultInjector) -> None:
        self._faults = faults

    def joint_error_m(self, joint_id: str) -> float:
        """0.1 mm, or 2 mm when a milling error is injected."""
        return 2e-3 if self._faults.fires("milling_error") else 1e-4
