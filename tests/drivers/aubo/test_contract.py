"""Contract tests: AuboArm is an Arm and a DigitalOut, over both links, and keeps the
lifecycle rules of drivers.base (no hardware in __init__, close twice, stop_now non-blocking)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from drivers.aubo.config import AuboConfig
from drivers.aubo.driver import AuboArm
from drivers.base import Arm, DigitalOut, JointPath, MotionOutcome
from drivers.sim.aubo_emulator import AuboEmulator, AuboEmulatorProcess
from drivers.sim.plants import KinematicJointPlant


@pytest.fixture(scope="module", params=["codec", "sdk"])
def connected(request: pytest.FixtureRequest) -> Iterator[AuboArm]:
    """A driver connected to an emulator through each link."""
    emu: AuboEmulator | AuboEmulatorProcess
    if request.param == "codec":
        emu = AuboEmulator(KinematicJointPlant([0.0] * 6))
    else:
        emu = AuboEmulatorProcess()
    emu.start()
    cfg = AuboConfig(
        host="127.0.0.1",
        port=emu.port,
        link=request.param,
        timeout_s=0.5,
        digital_outputs=(("gripper_valve", 1),),
    )
    arm = AuboArm(cfg)
    arm.connect(timeout_s=5.0)
    yield arm
    arm.close()
    emu.stop()


def test_construction_touches_no_hardware() -> None:
    """A driver for an unreachable controller can be built, inspected and closed offline."""
    arm = AuboArm(AuboConfig(host="127.0.0.1", port=1))
    assert isinstance(arm, Arm)
    assert isinstance(arm, DigitalOut)
    assert arm.name == "aubo_i5"
    assert not arm.status().connected
    arm.stop_now()
    arm.close()
    arm.close()


def test_satisfies_the_arm_contract(connected: AuboArm) -> None:
    """status, joint_positions_rad and move_path return the Protocol's value types."""
    status = connected.status()
    assert status.connected
    assert len(status.q_rad) == 6
    q = connected.joint_positions_rad()
    assert q.shape == (6,)
    assert q.dtype == np.float64
    assert not q.flags.writeable
    target = tuple(float(x) + 0.05 for x in q)
    result = connected.move_path(JointPath((target,), max_speed_scale=0.5), timeout_s=10.0)
    assert result.outcome is MotionOutcome.FINISHED
    assert result.ok
    assert result.duration_s > 0.0
    np.testing.assert_allclose(result.q_rad, target, atol=2e-3)


def test_stop_now_returns_at_once_from_any_thread(connected: AuboArm) -> None:
    """stop_now called from several threads returns without waiting for the controller."""
    returned: list[float] = []

    def call() -> None:
        start = time.perf_counter()
        connected.stop_now()
        returned.append(time.perf_counter() - start)

    threads = [threading.Thread(target=call) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=5.0)
    assert len(returned) == 4
    assert connected.status().connected


def test_satisfies_the_digital_out_contract(connected: AuboArm) -> None:
    """set_output and outputs cover exactly the configured names."""
    connected.set_output("gripper_valve", True)
    assert connected.outputs() == {"gripper_valve": True}
    connected.set_output("gripper_valve", False)
    assert connected.outputs() == {"gripper_valve": False}


def test_close_is_idempotent_and_ends_the_session(connected: AuboArm) -> None:
    """After close (twice) the driver reports disconnected; connect opens it again."""
    connected.close()
    connected.close()
    assert not connected.status().connected
    connected.connect(timeout_s=5.0)
    assert connected.status().connected
