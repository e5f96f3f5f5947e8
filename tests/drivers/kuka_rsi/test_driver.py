"""The RSI driver against the robot emulator on loopback: contract, motion, stop, outputs.

Every test that runs the emulator checks at its end that every ``<Sen>`` the robot
received lay inside the AXISCORR limits (``_assert_axiscorr_kept``).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from rsiconfig import loopback_rsi_config

from common.errors import ConfigError, DriverError, DriverTimeout
from drivers.base import Arm, DigitalOut, JointPath, MotionOutcome
from drivers.kuka_rsi import KukaRsiDriver, RsiConfig
from drivers.sim.plants import KinematicJointPlant
from drivers.sim.rsi_emulator import RsiEmulator, axiscorr_ok, emulator_config_for

Q0 = (0.1, -math.pi / 2, math.pi / 2, 0.0, math.pi / 4, -0.2)
LIMIT_DEG = 15.0


def _config(**kw: Any) -> RsiConfig:
    return loopback_rsi_config(
        "kuka_handling", LIMIT_DEG, **{"digital_outputs": ("SpindleOn", "Feed"), **kw}
    )


def _assert_axiscorr_kept(emu: RsiEmulator, cfg: RsiConfig) -> None:
    stats = emu.stats()
    ak = emu.corrections_deg()
    assert stats.axiscorr_violations == 0
    assert len(ak) == stats.corrections_received
    assert axiscorr_ok(ak, cfg.axiscorr_min_deg, cfg.axiscorr_max_deg)


@pytest.fixture
def rig() -> Iterator[
    tuple[KukaRsiDriver, RsiEmulator, KinematicJointPlant, list[tuple[str, str]]]
]:
    faults: list[tuple[str, str]] = []
    cfg = _config()
    drv = KukaRsiDriver(cfg, on_fault=lambda c, d: faults.append((c, d)))
    port = drv.listen(timeout_s=20.0)
    plant = KinematicJointPlant(Q0)
    emu = RsiEmulator(emulator_config_for(cfg, port, late_limit=250), plant)
    emu.start()
    drv.connect(timeout_s=10.0)
    yield drv, emu, plant, faults
    drv.close()
    emu.stop()
    _assert_axiscorr_kept(emu, cfg)


def _offset(deg: float, axes: tuple[int, ...] = (0, 1, 2, 3, 4, 5)) -> tuple[float, ...]:
    return tuple(q + (math.radians(deg) if i in axes else 0.0) for i, q in enumerate(Q0))


def test_driver_satisfies_arm_and_digital_out_protocols() -> None:
    """KukaRsiDriver is an Arm and a DigitalOut, and touches nothing before connect."""
    drv = KukaRsiDriver(_config())
    assert isinstance(drv, Arm)
    assert isinstance(drv, DigitalOut)
    assert drv.name == "kuka_handling"
    status = drv.status()
    assert not status.connected
    assert not status.enabled
    with pytest.raises(DriverError, match="not connected"):
        drv.joint_positions_rad()
    with pytest.raises(DriverError, match="not connected"):
        drv.move_path(JointPath((Q0,)), timeout_s=1.0)
    drv.stop_now()
    drv.close()
    drv.close()


def test_connect_without_robot_times_out_and_cleans_up() -> None:
    """connect() with no robot sending raises DriverTimeout and leaves nothing running."""
    drv = KukaRsiDriver(_config())
    with pytest.raises(DriverTimeout) as info:
        drv.connect(timeout_s=1.5)
    assert info.value.timeout_s == 1.5
    assert drv.port is None
    assert not drv.status().connected


def test_connect_reads_start_pose(rig: Any) -> None:
    """After connect the status and measured joints equal the robot's start pose."""
    drv, _, _, faults = rig
    status = drv.status()
    assert status.connected
    assert status.enabled
    assert np.allclose(drv.joint_positions_rad(), Q0, atol=1e-6)
    assert np.allclose(drv.start_pose_rad, Q0, atol=1e-6)
    assert faults == []


def test_move_path_reaches_target_through_waypoints(rig: Any) -> None:
    """move_path through two waypoints finishes with AIPos at the target within 1e-4 rad."""
    drv, emu, plant, faults = rig
    path = JointPath((_offset(5.0, (0, 2)), _offset(-8.0)), label="test")
    result = drv.move_path(path, timeout_s=20.0)
    assert result.outcome is MotionOutcome.FINISHED
    assert result.ok
    assert len(result.q_rad) == 6
    assert result.duration_s > 0.0
    assert np.allclose(plant.joint_positions_rad(), _offset(-8.0), atol=1e-4)
    time.sleep(0.05)
    assert np.allclose(drv.joint_positions_rad(), _offset(-8.0), atol=1e-4)
    stats = drv.stats()
    assert stats.packets > 10
    assert stats.answered == stats.packets
    assert stats.foreign == stats.malformed == stats.duplicate == 0
    assert emu.running
    assert faults == []


def test_move_to_axiscorr_edge_is_sent_exactly_at_the_limit(rig: Any) -> None:
    """A target on the AXISCORR edge is reached and no AK beyond the edge is sent."""
    drv, emu, _, _ = rig
    result = drv.move_path(JointPath((_offset(LIMIT_DEG),)), timeout_s=20.0)
    assert result.ok
    ak = emu.corrections_deg()
    assert np.isclose(ak[:, 0].max(), LIMIT_DEG, atol=1e-6)
    assert ak.max() <= LIMIT_DEG


def test_target_outside_axiscorr_is_refused(rig: Any) -> None:
    """A waypoint beyond the AXISCORR box raises DriverError and nothing moves."""
    drv, _, plant, _ = rig
    with pytest.raises(DriverError, match="AXISCORR"):
        drv.move_path(JointPath((_offset(3.0), _offset(LIMIT_DEG + 0.5, (3,)))), timeout_s=5.0)
    with pytest.raises(DriverError, match="shape"):
        drv.move_path(JointPath(((0.0,) * 5,)), timeout_s=5.0)
    assert np.allclose(plant.joint_positions_rad(), Q0, atol=1e-9)


def test_target_outside_the_joint_range_is_refused_inside_axiscorr() -> None:
    """With a joint range configured, a waypoint inside the AXISCORR box but beyond the
    range (a start pose near a joint's end) is refused and nothing moves; one inside it
    is reached. The range must be given whole (both ends, min < max)."""
    q0_deg = math.degrees(Q0[0])
    cfg = _config(joint_min_deg=(-170.0,) * 6, joint_max_deg=(q0_deg + 5.0,) + (170.0,) * 5)
    drv = KukaRsiDriver(cfg)
    port = drv.listen(timeout_s=20.0)
    plant = KinematicJointPlant(Q0)
    emu = RsiEmulator(emulator_config_for(cfg, port, late_limit=250), plant)
    emu.start()
    try:
        drv.connect(timeout_s=10.0)
        with pytest.raises(DriverError, match="joint range"):
            drv.move_path(JointPath((_offset(8.0, (0,)),)), timeout_s=5.0)
        assert np.allclose(plant.joint_positions_rad(), Q0, atol=1e-9)
        assert drv.move_path(JointPath((_offset(4.0, (0,)),)), timeout_s=20.0).ok
    finally:
        drv.close()
        emu.stop()
    with pytest.raises(ConfigError, match="both or neither"):
        _config(joint_min_deg=(-170.0,) * 6)
    with pytest.raises(ConfigError, match="min < max"):
        _config(joint_min_deg=(10.0,) * 6, joint_max_deg=(0.0,) * 6)


def test_stop_now_from_another_thread_stops_the_motion(rig: Any) -> None:
    """stop_now() from another thread brakes to rest short of the target: STOPPED."""
    drv, _, plant, _ = rig
    timer = threading.Timer(0.15, drv.stop_now)
    timer.start()
    result = drv.move_path(JointPath((_offset(-14.0),), max_speed_scale=0.3), timeout_s=20.0)
    timer.join()
    assert result.outcome is MotionOutcome.STOPPED
    q = plant.joint_positions_rad()
    assert not np.allclose(q, _offset(-14.0), atol=1e-3)
    time.sleep(0.1)
    assert np.allclose(plant.joint_positions_rad(), q, atol=1e-9)  # at rest
    again = drv.move_path(JointPath((Q0,)), timeout_s=20.0)
    assert again.ok


def test_digital_outputs_reach_the_robot(rig: Any) -> None:
    """set_output() appears as the configured <Sen> element from the next cycles on."""
    drv, emu, _, _ = rig
    drv.set_output("SpindleOn", True)
    deadline = time.monotonic() + 5.0
    while emu.outputs().get("SpindleOn") != 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert emu.outputs() == {"SpindleOn": 1, "Feed": 0}
    assert drv.outputs() == {"SpindleOn": True, "Feed": False}
    with pytest.raises(DriverError, match="no digital output"):
        drv.set_output("Coolant", True)


def test_close_sends_stop_and_robot_leaves_rsi(rig: Any) -> None:
    """close() answers Stop=1 so the robot program ends RSI (emulator: stop_requested)."""
    drv, emu, _, faults = rig
    drv.close()
    assert emu.wait_stopped(5.0)
    assert emu.stop_reason == "stop_requested"
    assert faults == []
    drv.close()


def test_timeout_stops_and_raises(rig: Any) -> None:
    """move_path past its timeout requests a stop and raises DriverTimeout."""
    drv, _, _, _ = rig
    with pytest.raises(DriverTimeout):
        drv.move_path(JointPath((_offset(-14.0),), max_speed_scale=0.05), timeout_s=0.3)
    assert drv.move_path(JointPath((Q0,)), timeout_s=20.0).ok


class _StuckAxisPlant(KinematicJointPlant):
    """A plant whose A1 follows only half of each commanded move (a blocked axis)."""

    def command_joint_positions_rad(self, q_rad: Any) -> None:
        q = np.asarray(q_rad, dtype=np.float64).copy()
        q[0] = Q0[0] + 0.5 * (q[0] - Q0[0])
        super().command_joint_positions_rad(q)


def test_axis_that_does_not_follow_ends_not_settled() -> None:
    """When AIPos never reaches the target, move_path ends FAULT not_settled, not FINISHED."""
    cfg = _config(settle_timeout_s=0.2)
    faults: list[tuple[str, str]] = []
    drv = KukaRsiDriver(cfg, on_fault=lambda c, d: faults.append((c, d)))
    plant = _StuckAxisPlant(Q0)
    emu = RsiEmulator(emulator_config_for(cfg, drv.listen(timeout_s=20.0), late_limit=250), plant)
    emu.start()
    try:
        drv.connect(timeout_s=10.0)
        result = drv.move_path(JointPath((_offset(4.0),)), timeout_s=20.0)
        assert result.outcome is MotionOutcome.FAULT
        assert "not_settled" in result.detail
        assert math.isclose(result.q_rad[0], Q0[0] + math.radians(2.0), abs_tol=1e-4)
        assert faults == []  # a motion fault, not a channel fault: the next move may run
        assert drv.move_path(JointPath((Q0,)), timeout_s=20.0).ok
    finally:
        drv.close()
        emu.stop()
    _assert_axiscorr_kept(emu, cfg)


def test_port_in_use_raises_driver_error() -> None:
    """A second driver on a port already bound fails listen() with DriverError, no fault event."""
    faults: list[tuple[str, str]] = []
    first = KukaRsiDriver(_config())
    try:
        port = first.listen(timeout_s=20.0)
        second = KukaRsiDriver(
            _config(name="kuka_milling", listen_port=port),
            on_fault=lambda c, d: faults.append((c, d)),
        )
        with pytest.raises(DriverError, match="in use"):
            second.listen(timeout_s=20.0)
        assert second.port is None
        time.sleep(0.1)
        assert faults == []
    finally:
        first.close()


def test_reconnect_after_close_gets_a_new_start_pose() -> None:
    """close() then connect() again works against a robot restarted at another pose."""
    cfg = _config()
    drv = KukaRsiDriver(cfg)
    for start in (Q0, _offset(3.0)):
        plant = KinematicJointPlant(start)
        emu = RsiEmulator(
            emulator_config_for(cfg, drv.listen(timeout_s=20.0), late_limit=250), plant
        )
        emu.start()
        try:
            drv.connect(timeout_s=10.0)
            assert np.allclose(drv.start_pose_rad, start, atol=1e-6)
            target = tuple(q + math.radians(1.0) for q in start)
            assert drv.move_path(JointPath((target,)), timeout_s=20.0).ok
        finally:
            drv.close()
            emu.stop()
        _assert_axiscorr_kept(emu, cfg)


def test_failing_fault_callback_does_not_break_the_driver() -> None:
    """An on_fault callback that raises is logged; the fault is still recorded."""

    def bad_callback(cause: str, detail: str) -> None:
        raise RuntimeError(cause)

    drv = KukaRsiDriver(_config(silent_cycles_fault=10), on_fault=bad_callback)
    plant = KinematicJointPlant(Q0)
    emu = RsiEmulator(emulator_config_for(_config(), drv.listen(timeout_s=20.0)), plant)
    emu.start()
    try:
        drv.connect(timeout_s=10.0)
        emu.stop()
        deadline = time.monotonic() + 10.0
        while not drv.status().fault and time.monotonic() < deadline:
            time.sleep(0.01)
        assert "robot_silent" in drv.status().fault
        assert drv.move_path(JointPath((Q0,)), timeout_s=5.0).outcome is MotionOutcome.FAULT
    finally:
        drv.close()
        emu.stop()
