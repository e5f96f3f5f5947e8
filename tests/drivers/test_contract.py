"""One contract suite for every implementation of the device Protocols of drivers.base.

Arms: the in-process fake, the AUBO driver against its emulator (codec link), the KUKA
RSI driver against its robot emulator. Grippers: the fake, the Fin Ray driver and a rail
jaw against the Modbus emulator on a pty. Cameras: the fake and the simulated D435i.
Each implementation is held to the same behaviour, not only the same signatures.
"""

from __future__ import annotations

import inspect
import math
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cells.fakes import FakeArm, FakeCamera, FakeGripper, FakeWorld, FaultInjector
from drivers.base import (
    HALT_DETAIL,
    HALT_LATCHED_DETAIL,
    Arm,
    Camera,
    Gripper,
    GripperStatus,
    GripResult,
    JointPath,
    MotionOutcome,
    RGBDFrame,
)

# -- arms ------------------------------------------------------------------------------

Q_KUKA = (0.1, -math.pi / 2, math.pi / 2, 0.0, math.pi / 4, -0.2)


def _fake_arm(stack: ExitStack) -> tuple[Any, float]:
    return FakeArm("picker", 0.3, FaultInjector(0.0, 0)), 0.0


def _aubo(stack: ExitStack) -> tuple[Any, float]:
    from drivers.aubo.config import AuboConfig
    from drivers.aubo.driver import AuboArm
    from drivers.sim.aubo_emulator import AuboEmulator
    from drivers.sim.plants import KinematicJointPlant

    emu = AuboEmulator(KinematicJointPlant([0.0] * 6))
    emu.start()
    stack.callback(emu.stop)
    arm = AuboArm(AuboConfig(host="127.0.0.1", port=emu.port, link="codec", timeout_s=0.5))
    stack.callback(arm.close)
    return arm, 2e-3


def _kuka(stack: ExitStack) -> tuple[Any, float]:
    from drivers.kuka_rsi import KukaRsiDriver, RsiConfig
    from drivers.sim.plants import KinematicJointPlant
    from drivers.sim.rsi_emulator import RsiEmulator, emulator_config_for

    cfg = RsiConfig(
        name="kuka_handling",
        listen_host="127.0.0.1",
        listen_port=0,
        robot_host="127.0.0.1",
        cycle_s=0.004,
        sentype="ImFree",
        axiscorr_min_deg=(-15.0,) * 6,
        axiscorr_max_deg=(15.0,) * 6,
        max_velocity_deg_s=(60.0,) * 6,
        max_acceleration_deg_s2=(400.0,) * 6,
        max_jerk_deg_s3=(4000.0,) * 6,
        silent_cycles_fault=100,
    )
    drv = KukaRsiDriver(cfg)
    stack.callback(drv.close)
    port = drv.listen(timeout_s=20.0)
    emu = RsiEmulator(emulator_config_for(cfg, port, late_limit=250), KinematicJointPlant(Q_KUKA))
    emu.start()
    stack.callback(emu.stop)
    return drv, 1e-3


ARMS: dict[str, Callable[[ExitStack], tuple[Any, float]]] = {
    "fake": _fake_arm,
    "aubo_codec_vs_emulator": _aubo,
    "kuka_rsi_vs_emulator": _kuka,
}


@pytest.fixture(params=sorted(ARMS))
def arm_case(request: pytest.FixtureRequest) -> Iterator[tuple[Any, float]]:
    """A built (not yet connected) arm and its position tolerance (rad)."""
    with ExitStack() as stack:
        yield ARMS[request.param](stack)


def _same_signatures(obj: object, proto: type, methods: tuple[str, ...]) -> None:
    for m in methods:
        want = list(inspect.signature(getattr(proto, m)).parameters)[1:]
        have = list(inspect.signature(getattr(obj, m)).parameters)
        assert have == want, m


def test_arm_is_an_arm_before_connect(arm_case: tuple[Any, float]) -> None:
    """Every arm satisfies the Protocol, and building it touched no device."""
    arm, _ = arm_case
    assert isinstance(arm, Arm)
    assert isinstance(arm.name, str)
    methods = ("connect", "status", "move_path", "stop_now", "halt_now", "release_halt", "close")
    _same_signatures(arm, Arm, methods)


def test_arm_moves_and_reports_where_it_is(arm_case: tuple[Any, float]) -> None:
    """connect, status, joint positions, a small move through two waypoints, close twice."""
    arm, tol = arm_case
    arm.connect(timeout_s=20.0)
    st = arm.status()
    assert st.connected
    q0 = np.asarray(arm.joint_positions_rad(), dtype=np.float64)
    assert q0.shape == (6,)
    mid = tuple(float(v) + 0.02 for v in q0)
    end = tuple(float(v) + 0.04 for v in q0)
    res = arm.move_path(JointPath((mid, end), 1.0, "contract"), timeout_s=20.0)
    assert res.outcome is MotionOutcome.FINISHED, res.detail
    np.testing.assert_allclose(res.q_rad, end, atol=tol)
    np.testing.assert_allclose(arm.joint_positions_rad(), end, atol=tol)
    arm.close()
    arm.close()


def test_arm_stop_now_interrupts_a_motion(arm_case: tuple[Any, float]) -> None:
    """stop_now from another thread returns at once and the motion ends STOPPED."""
    arm, _ = arm_case
    arm.connect(timeout_s=20.0)
    q0 = np.asarray(arm.joint_positions_rad(), dtype=np.float64)
    far = tuple(float(v) + 0.25 for v in q0)
    took: list[float] = []

    def stopper() -> None:
        time.sleep(0.15)
        t = time.perf_counter()
        arm.stop_now()
        took.append(time.perf_counter() - t)

    th = threading.Thread(target=stopper)
    th.start()
    res = arm.move_path(JointPath((far,), 0.3, "contract_far"), timeout_s=30.0)
    th.join()
    assert res.outcome is MotionOutcome.STOPPED
    assert took[0] < 0.1
    assert not np.allclose(res.q_rad, far, atol=1e-3)


def test_arm_halt_now_ends_a_motion_and_latches_until_release(
    arm_case: tuple[Any, float],
) -> None:
    """halt_now from another thread ends the motion STOPPED (detail halt_now); while
    halted a move ends STOPPED and the arm stays; after release_halt a move finishes."""
    arm, tol = arm_case
    arm.connect(timeout_s=20.0)
    q0 = tuple(float(v) for v in arm.joint_positions_rad())
    far = tuple(v + 0.25 for v in q0)
    timer = threading.Timer(0.15, arm.halt_now)
    timer.start()
    res = arm.move_path(JointPath((far,), 0.3, "contract_far"), timeout_s=30.0)
    timer.join()
    assert res.outcome is MotionOutcome.STOPPED
    assert res.detail == HALT_DETAIL
    assert not np.allclose(res.q_rad, far, atol=1e-3)
    q_halt = np.asarray(arm.joint_positions_rad(), dtype=np.float64)
    back = JointPath((q0,), 1.0, "contract_back")
    refused = arm.move_path(back, timeout_s=30.0)
    assert refused.outcome is MotionOutcome.STOPPED
    assert refused.detail == HALT_LATCHED_DETAIL
    np.testing.assert_allclose(arm.joint_positions_rad(), q_halt, atol=tol)
    arm.release_halt()
    res = arm.move_path(back, timeout_s=30.0)
    assert res.outcome is MotionOutcome.FINISHED, res.detail
    np.testing.assert_allclose(res.q_rad, q0, atol=tol)


# -- grippers ------------------------------------------------------------------------


def _fake_gripper(stack: ExitStack) -> tuple[Any, Callable[[float | None], None], float]:
    d = Path(tempfile.mkdtemp(prefix="cc-"))
    world = FakeWorld(d, "tools", 1, 0)
    arm = FakeArm("picker", 0.0, FaultInjector(0.0, 0))
    g = FakeGripper("finray", world, arm, FaultInjector(0.0, 0))

    def put(width: float | None) -> None:
        arm.location = "approach:obj000" if width is not None else "home"

    return g, put, float(world.data["objects"][0]["width_m"])


def _finray(stack: ExitStack) -> tuple[Any, Callable[[float | None], None], float]:
    from drivers.gripper import FinRayGripper, FinRayGripperConfig
    from drivers.gripper.config import AxisConfig
    from drivers.gripper.units import AxisScale
    from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
    from drivers.sim.plants import KinematicJawPlant

    scale = AxisScale(0.010, 0.120, speed_min_m_s=0.05, speed_max_m_s=1.0, force_max_n=15.47)
    plant = KinematicJawPlant(0.119, 0.010, 0.120)
    emu = stack.enter_context(GripperEmulator([EmulatedAxis(9, plant, scale=scale)]))
    axis = AxisConfig(scale=scale, poll_period_s=0.005, open_speed_m_s=1.0)
    g = FinRayGripper(FinRayGripperConfig(line=emu.line_config(0.2, retries=1), axis=axis))
    stack.callback(g.close)

    def put(width: float | None) -> None:
        plant.object_width_m = width

    return g, put, 0.045


def _rail_jaw(stack: ExitStack) -> tuple[Any, Callable[[float | None], None], float]:
    from drivers.gripper import RailDualGripper, RailDualGripperConfig
    from drivers.gripper.config import AxisConfig
    from drivers.gripper.units import AxisScale
    from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
    from drivers.sim.plants import KinematicJawPlant

    jaw = AxisScale(0.040, 0.200, speed_min_m_s=0.05, speed_max_m_s=1.0, force_max_n=800.0)
    spacing = AxisScale(0.20, 1.00, speed_min_m_s=0.05, speed_max_m_s=2.0, force_max_n=400.0)
    plant = KinematicJawPlant(0.199, 0.040, 0.200)
    axes = [
        EmulatedAxis(1, KinematicJawPlant(0.99, 0.20, 1.00), scale=spacing, calibration=None),
        EmulatedAxis(2, plant, scale=jaw, calibration=None),
        EmulatedAxis(3, KinematicJawPlant(0.199, 0.040, 0.200), scale=jaw, calibration=None),
    ]
    emu = stack.enter_context(GripperEmulator(axes))
    cfg = RailDualGripperConfig(
        line=emu.line_config(0.2, retries=1),
        spacing=AxisConfig(slave_id=1, scale=spacing, poll_period_s=0.005, open_force_n=100.0),
        jaw_a=AxisConfig(slave_id=2, scale=jaw, poll_period_s=0.005, open_speed_m_s=1.0),
        jaw_b=AxisConfig(slave_id=3, scale=jaw, poll_period_s=0.005, open_speed_m_s=1.0),
    )
    rail = RailDualGripper(cfg)
    stack.callback(rail.close)

    def put(width: float | None) -> None:
        plant.object_width_m = width

    return rail.jaw_a, put, 0.100


GRIPPERS = {"fake": _fake_gripper, "finray_vs_emulator": _finray, "rail_jaw_vs_emulator": _rail_jaw}


@pytest.fixture(params=sorted(GRIPPERS))
def gripper_case(request: pytest.FixtureRequest) -> Iterator[Any]:
    """A gripper, a way to put an object of a width between its jaws, and that width."""
    with ExitStack() as stack:
        yield GRIPPERS[request.param](stack)


def test_gripper_contract(gripper_case: Any) -> None:
    """Open to a width, grip on an object (detected at its width), status, close twice."""
    g, put, width_m = gripper_case
    assert isinstance(g, Gripper)
    _same_signatures(g, Gripper, ("connect", "status", "open", "grip", "stop_now", "close"))
    g.connect(timeout_s=5.0)
    opened = g.open(width_m + 0.010, timeout_s=5.0)
    assert isinstance(opened, GripResult)
    assert not opened.object_detected
    put(width_m)
    res = g.grip(0.0, 10.0, 1.0, timeout_s=5.0)
    assert res.object_detected
    assert res.width_m == pytest.approx(width_m, abs=1.5e-3)
    st = g.status()
    assert isinstance(st, GripperStatus)
    assert st.object_detected
    g.open(width_m + 0.010, timeout_s=5.0)
    put(None)
    assert not g.status().object_detected
    g.stop_now()
    g.close()
    g.close()


# -- cameras ---------------------------------------------------------------------------


def _fake_camera(stack: ExitStack) -> Any:
    return FakeCamera(FaultInjector(0.0, 0))


def _sim_camera(stack: ExitStack) -> Any:
    import pybullet as pb

    from drivers.sim.camera import SimCamera, SimCameraConfig
    from drivers.sim.scenes import build_scene, generate_scene

    cid = pb.connect(pb.DIRECT)
    stack.callback(pb.disconnect, cid)
    spec = generate_scene("tools", "A", 3)
    bodies = build_scene(cid, spec)
    cam = SimCamera(SimCameraConfig(), cid, spec, bodies)
    stack.callback(cam.close)
    return cam


CAMERAS = {"fake": _fake_camera, "sim_d435i": _sim_camera}


@pytest.fixture(params=sorted(CAMERAS))
def camera(request: pytest.FixtureRequest) -> Iterator[Any]:
    """A camera, built and not yet connected."""
    with ExitStack() as stack:
        yield CAMERAS[request.param](stack)


def test_camera_contract(camera: Any) -> None:
    """Frames are aligned colour + metric depth with the intrinsics and rising indices."""
    assert isinstance(camera, Camera)
    _same_signatures(camera, Camera, ("connect", "intrinsics", "capture", "close"))
    camera.connect(timeout_s=5.0)
    k = camera.intrinsics()
    f1 = camera.capture(timeout_s=5.0)
    f2 = camera.capture(timeout_s=5.0)
    for f in (f1, f2):
        assert isinstance(f, RGBDFrame)
        assert f.rgb.shape == (k.height_px, k.width_px, 3)
        assert f.rgb.dtype == np.uint8
        assert f.depth_m.shape == (k.height_px, k.width_px)
        assert np.all(f.depth_m >= 0.0)
        assert np.any(f.depth_m > 0.0)
    assert f2.frame_index > f1.frame_index
    camera.close()
    camera.close()
