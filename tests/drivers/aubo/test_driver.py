"""Tests of the AUBO driver against the ARCS emulator, through the SDK and the codec link."""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from common.errors import DeviceUnavailable, DriverError, DriverProtocolError, DriverTimeout
from drivers.aubo import protocol as p
from drivers.aubo.config import AuboConfig
from drivers.aubo.driver import AuboArm
from drivers.base import HALT_DETAIL, HALT_LATCHED_DETAIL, JointPath, MotionOutcome
from drivers.sim.aubo_emulator import AuboEmulator, AuboEmulatorConfig, AuboEmulatorProcess
from drivers.sim.plants import KinematicJointPlant

PATH = JointPath(
    waypoints_rad=(
        (0.2, 0.0, 0.0, 0.0, 0.0, 0.0),
        (0.2, -0.2, 0.25, 0.0, 0.0, 0.0),
        (0.0, 0.05, 0.1, 0.15, 0.2, 0.25),
    ),
    label="three_waypoints",
)
FAR = JointPath(waypoints_rad=((2.0, 1.0, 1.0, 1.0, 1.0, 1.0),), label="far")


def _eventually(cond: Callable[[], bool], limit_s: float = 5.0) -> bool:
    """Poll ``cond`` until it holds or ``limit_s`` passes."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


class Rig:
    """An emulator (in this process for the codec link, in a child for the SDK) and a config."""

    def __init__(self, link: str, emu_config: AuboEmulatorConfig) -> None:
        self.link = link
        self._local: AuboEmulator | None = None
        self._child: AuboEmulatorProcess | None = None
        if link == "codec":
            self._local = AuboEmulator(KinematicJointPlant([0.0] * 6), emu_config)
            self._local.start()
            self.port = self._local.port
        else:
            self._child = AuboEmulatorProcess(emu_config)
            self._child.start()
            self.port = self._child.port
        self.config = AuboConfig(
            host="127.0.0.1",
            port=self.port,
            link=link,  # type: ignore[arg-type]
            timeout_s=0.5,
            digital_outputs=(("valve", 3), ("spindle", 0)),
            max_acceleration_rad_s2=(15.0,) * 6,
            max_jerk_rad_s3=(300.0,) * 6,
        )

    def ctl(self, name: str, *args: Any) -> Any:
        """Call an emulator method (fault injection) or read a counter."""
        if self._local is not None:
            attr = getattr(self._local, name)
            return attr(*args) if callable(attr) else attr
        assert self._child is not None
        value = self._child.control(name, *args)
        return collections.Counter(value) if name == "calls" else value

    def stop(self) -> None:
        """Stop the emulator."""
        if self._local is not None:
            self._local.stop()
        if self._child is not None:
            self._child.stop()


def _rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    rig = Rig(request.param, AuboEmulatorConfig())
    yield rig
    rig.stop()


@pytest.fixture(scope="module", params=["codec", "sdk"])
def shared_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    """One emulator per link for the whole module."""
    yield from _rig(request)


@pytest.fixture
def rig(shared_rig: Rig) -> Rig:
    """The shared emulator, reset to a fresh controller with the arm at zero."""
    shared_rig.ctl("reset", (0.0,) * 6)
    return shared_rig


@pytest.fixture(params=["codec"])
def codec_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    """An in-process emulator of its own for codec-only scenarios."""
    yield from _rig(request)


@pytest.fixture
def arm(rig: Rig) -> Iterator[AuboArm]:
    """A connected driver."""
    with AuboArm(rig.config) as driver:
        driver.connect(timeout_s=5.0)
        yield driver


def test_move_path_through_three_waypoints(arm: AuboArm) -> None:
    """A three-waypoint path finishes with the joints at the last waypoint."""
    status = arm.status()
    assert status.connected
    assert status.enabled
    result = arm.move_path(PATH, timeout_s=15.0)
    assert result.outcome is MotionOutcome.FINISHED
    np.testing.assert_allclose(result.q_rad, PATH.waypoints_rad[-1], atol=2e-3)
    np.testing.assert_allclose(arm.joint_positions_rad(), PATH.waypoints_rad[-1], atol=2e-3)


def test_stop_now_interrupts_a_move(arm: AuboArm, rig: Rig) -> None:
    """stop_now from another thread ends the move STOPPED, short of its goal, via stopJoint."""
    timer = threading.Timer(0.3, arm.stop_now)
    timer.start()
    result = arm.move_path(FAR, timeout_s=15.0)
    timer.join()
    assert result.outcome is MotionOutcome.STOPPED
    assert 0.0 < result.q_rad[0] < 1.9
    assert rig.ctl("calls")["MotionControl.stopJoint"] == 1
    assert arm.move_path(PATH, timeout_s=15.0).ok  # a new move after a stop runs


def test_halt_now_quick_stops_a_move_and_latches_until_release(arm: AuboArm, rig: Rig) -> None:
    """halt_now from another thread ends the move STOPPED / halt_now short of its goal
    with the SDK's quick stop (stopMove, no stopJoint); while halted a move sends nothing
    and the arm stays put; after release_halt a move runs."""
    timer = threading.Timer(0.3, arm.halt_now)
    timer.start()
    result = arm.move_path(FAR, timeout_s=15.0)
    timer.join()
    assert result.outcome is MotionOutcome.STOPPED
    assert result.detail == HALT_DETAIL
    assert 0.0 < result.q_rad[0] < 1.9
    calls = rig.ctl("calls")
    assert calls["MotionControl.stopMove"] >= 1
    assert calls["MotionControl.stopJoint"] == 0
    q = arm.joint_positions_rad()
    refused = arm.move_path(PATH, timeout_s=15.0)
    assert refused.outcome is MotionOutcome.STOPPED
    assert refused.detail == HALT_LATCHED_DETAIL
    assert rig.ctl("calls")["MotionControl.moveJoint"] == calls["MotionControl.moveJoint"]
    np.testing.assert_array_equal(arm.joint_positions_rad(), q)
    arm.release_halt()
    assert arm.move_path(PATH, timeout_s=15.0).ok


def test_servo_streaming_reaches_the_goal(rig: Rig) -> None:
    """With use_servo the path is streamed as servoJoint targets and ends at the goal;
    the move's log line sets the planned time (targets x period) beside the measured
    (the stream ends once the arm is within tolerance, the last targets still buffered)."""
    from structlog.testing import capture_logs

    with AuboArm(replace(rig.config, use_servo=True)) as arm, capture_logs() as logs:
        arm.connect(timeout_s=5.0)
        result = arm.move_path(PATH, timeout_s=15.0)
    assert result.outcome is MotionOutcome.FINISHED
    np.testing.assert_allclose(result.q_rad, PATH.waypoints_rad[-1], atol=2e-3)
    sent = rig.ctl("calls")["MotionControl.servoJoint"]
    assert sent > 100
    assert rig.ctl("calls")["MotionControl.moveJoint"] == 0
    done = next(e for e in logs if e["event"] == "aubo_move_done")
    # Every target is sent once at least (a full buffer's are sent again).
    assert 0.0 < done["planned_s"] <= sent * rig.config.servo_period_s
    assert done["planned_s"] == pytest.approx(done["duration_s"], rel=0.5)


def test_servo_stream_stops_on_stop_now(rig: Rig) -> None:
    """stop_now ends a servo stream STOPPED and leaves servo mode."""
    with AuboArm(replace(rig.config, use_servo=True)) as arm:
        arm.connect(timeout_s=5.0)
        timer = threading.Timer(0.3, arm.stop_now)
        timer.start()
        result = arm.move_path(FAR, timeout_s=15.0)
        timer.join()
    assert result.outcome is MotionOutcome.STOPPED
    assert rig.ctl("_servo_enabled") is False


_JOIN = (0.3, -0.2, 0.3, 0.1, 0.0, 0.0)
_LINE_END = (0.3, -0.3, 0.5, 0.2, 0.0, 0.0)


def _through(gate: threading.Event | None = None) -> JointPath:
    """A free move to ``_JOIN`` that runs on into a straight joint line to ``_LINE_END``."""
    line = tuple(tuple(map(float, q)) for q in np.linspace(_JOIN, _LINE_END, 9)[1:])
    then = JointPath(line, 0.5, "grasp")
    return JointPath((_JOIN,), 1.0, "pregrasp", free=True, then=then, then_gate=gate)


def _on_the_line(q: Any) -> float:
    """How far along the join-to-end line ``q`` lies (0 at the join), checking it is on it."""
    a, b = np.asarray(_JOIN), np.asarray(_LINE_END)
    t = float(np.dot(np.asarray(q) - a, b - a) / np.dot(b - a, b - a))
    assert np.linalg.norm(np.asarray(q) - (a + t * (b - a))) < 5e-3
    return t


def _planned_s(logs: list[dict[str, Any]]) -> list[float]:
    return [e["planned_s"] for e in logs if e["event"] == "aubo_move_done"]


def test_a_servo_path_runs_on_into_its_line_without_stopping(rig: Rig) -> None:
    """``JointPath.then``: the free move and the line are streamed as one motion that
    ends at the line's end, in less time than the two moves stopping at the join."""
    from structlog.testing import capture_logs

    path = _through()
    assert path.then is not None
    with AuboArm(replace(rig.config, use_servo=True)) as arm, capture_logs() as logs:
        arm.connect(timeout_s=5.0)
        result = arm.move_path(path, timeout_s=15.0)
        rig.ctl("reset", (0.0,) * 6)
        assert arm.move_path(replace(path, then=None), timeout_s=15.0).ok
        assert arm.move_path(path.then, timeout_s=15.0).ok
    assert result.outcome is MotionOutcome.FINISHED
    np.testing.assert_allclose(result.q_rad, _LINE_END, atol=2e-3)
    through_s, free_s, line_s = _planned_s(logs)
    assert through_s < free_s + line_s - 0.05
    assert not [e for e in logs if e["event"] == "aubo_braked_at_join"]


def test_a_servo_path_waits_on_its_line_for_its_gate_then_goes_on(rig: Rig) -> None:
    """With the gate not yet set at the join, the arm brakes on the line (within its
    first half) and waits there; once the gate is set it follows the rest of the line."""
    from structlog.testing import capture_logs

    gate = threading.Event()
    waited_at: list[Any] = []
    with AuboArm(replace(rig.config, use_servo=True)) as arm, capture_logs() as logs:
        arm.connect(timeout_s=5.0)

        def open_gate() -> None:
            waited_at.append(arm.joint_positions_rad())
            gate.set()

        timer = threading.Timer(1.5, open_gate)
        timer.start()
        result = arm.move_path(_through(gate), timeout_s=15.0)
        timer.join()
    assert result.outcome is MotionOutcome.FINISHED
    assert result.duration_s > 1.5
    np.testing.assert_allclose(result.q_rad, _LINE_END, atol=2e-3)
    assert 0.0 < _on_the_line(waited_at[0]) < 0.5
    assert [e for e in logs if e["event"] == "aubo_braked_at_join"]


def test_a_stop_while_a_servo_path_waits_for_its_gate_ends_it_stopped(rig: Rig) -> None:
    """``stop_now`` during the wait at the join ends the move STOPPED, on the line."""
    with AuboArm(replace(rig.config, use_servo=True)) as arm:
        arm.connect(timeout_s=5.0)
        timer = threading.Timer(1.5, arm.stop_now)
        timer.start()
        result = arm.move_path(_through(threading.Event()), timeout_s=15.0)
        timer.join()
    assert result.outcome is MotionOutcome.STOPPED
    assert 0.0 < _on_the_line(result.q_rad) < 0.5


def test_digital_outputs(arm: AuboArm, rig: Rig) -> None:
    """Named outputs map to their standard DO indices and read back."""
    arm.set_output("valve", True)
    assert arm.outputs() == {"valve": True, "spindle": False}
    assert rig.ctl("digital_outputs")[3] is True
    arm.set_output("valve", False)
    assert arm.outputs()["valve"] is False
    with pytest.raises(DriverError, match="no digital output"):
        arm.set_output("coffee", True)


def test_connection_refused_is_device_unavailable(rig: Rig) -> None:
    """A refused port raises DeviceUnavailable from connect."""
    rig.ctl("refuse_connections", True)
    with pytest.raises(DeviceUnavailable):
        AuboArm(rig.config).connect(timeout_s=2.0)


def test_silent_controller_is_a_timeout(rig: Rig) -> None:
    """A controller that stops answering makes connect raise DriverTimeout."""
    rig.ctl("set_silent", True)
    with pytest.raises(DriverTimeout):
        AuboArm(replace(rig.config, timeout_s=0.2)).connect(timeout_s=2.0)


def test_silence_mid_move_is_a_timeout(arm: AuboArm, rig: Rig) -> None:
    """A controller going silent during a move makes move_path raise DriverTimeout."""
    timer = threading.Timer(0.2, rig.ctl, args=("set_silent", True))
    timer.start()
    with pytest.raises(DriverTimeout):
        arm.move_path(FAR, timeout_s=15.0)
    timer.join()
    status = arm.status()
    assert not status.enabled
    assert "timeout" in status.fault.lower() or "no answer" in status.fault


def test_wrong_password_is_refused(rig: Rig) -> None:
    """A wrong password ends connect with DriverError and no session."""
    arm = AuboArm(replace(rig.config, password="wrong"))
    with pytest.raises(DriverError, match="refused"):
        arm.connect(timeout_s=2.0)
    assert not arm.status().connected


def test_queue_full_is_retried(arm: AuboArm, rig: Rig) -> None:
    """QUEUE_FULL answers are retried and the path still finishes."""
    rig.ctl("inject_result", "MotionControl.moveJoint", int(p.ReturnCode.QUEUE_FULL), 3)
    assert arm.move_path(PATH, timeout_s=15.0).ok
    assert rig.ctl("calls")["MotionControl.moveJoint"] == 3 + 3


def test_busy_is_retried(arm: AuboArm, rig: Rig) -> None:
    """BUSY answers are retried like a full queue."""
    rig.ctl("inject_result", "MotionControl.moveJoint", int(p.ReturnCode.BUSY), 2)
    assert arm.move_path(PATH, timeout_s=15.0).ok


def test_queue_full_forever_while_idle_is_an_error(codec_rig: Rig) -> None:
    """A queue that stays full while nothing runs ends in DriverError after the retries."""
    codec_rig.ctl("inject_result", "MotionControl.moveJoint", 2, None)
    with AuboArm(replace(codec_rig.config, busy_retries=5, poll_period_s=0.001)) as arm:
        arm.connect(timeout_s=5.0)
        with pytest.raises(DriverError, match="queue stays full"):
            arm.move_path(PATH, timeout_s=15.0)


@pytest.mark.parametrize(
    ("code", "error", "match"),
    [
        (p.ReturnCode.NOT_RUNNING, DriverError, "not running"),
        (p.ReturnCode.BAD_STATE, DriverError, "safety state"),
        (p.ReturnCode.TIMEOUT, DriverTimeout, "timed out"),
        (p.ReturnCode.NEG_INVALID_ARGUMENT, DriverError, "NEG_INVALID_ARGUMENT"),
        (77, DriverError, "code 77"),
    ],
)
def test_refusal_codes_map_to_errors(
    arm: AuboArm, rig: Rig, code: int, error: type[DriverError], match: str
) -> None:
    """Each documented moveJoint refusal code raises its documented error."""
    rig.ctl("inject_result", "MotionControl.moveJoint", int(code), 1)
    with pytest.raises(error, match=match):
        arm.move_path(PATH, timeout_s=15.0)
    assert _eventually(lambda: rig.ctl("calls")["MotionControl.stopJoint"] == 1)


def test_rpc_error_is_a_protocol_error(arm: AuboArm, rig: Rig) -> None:
    """A JSON-RPC error answer raises DriverProtocolError."""
    rig.ctl("inject_rpc_error", "RobotState.getJointPositions", -32603, "encoder fault")
    with pytest.raises(DriverProtocolError, match="encoder fault"):
        arm.joint_positions_rad()


def test_protective_stop_mid_move_is_a_fault(arm: AuboArm, rig: Rig) -> None:
    """A protective stop during a move returns FAULT naming the safety mode."""
    timer = threading.Timer(0.2, rig.ctl, args=("set_safety_mode", p.SafetyMode.PROTECTIVE_STOP))
    timer.start()
    result = arm.move_path(FAR, timeout_s=15.0)
    timer.join()
    assert result.outcome is MotionOutcome.FAULT
    assert "ProtectiveStop" in result.detail
    status = arm.status()
    assert not status.enabled
    assert "ProtectiveStop" in status.fault


def test_move_timeout_stops_the_arm(arm: AuboArm, rig: Rig) -> None:
    """A move that cannot finish in time raises DriverTimeout and sends stopJoint."""
    with pytest.raises(DriverTimeout):
        arm.move_path(FAR, timeout_s=0.2)
    assert _eventually(lambda: rig.ctl("calls")["MotionControl.stopJoint"] == 1)
    assert _eventually(lambda: not rig.ctl("busy"))


def test_link_loss_shows_in_status_and_moves(codec_rig: Rig) -> None:
    """After the controller drops the link, status is disconnected and moves raise."""
    with AuboArm(codec_rig.config) as arm:
        arm.connect(timeout_s=5.0)
        codec_rig.ctl("drop_clients")
        assert not arm.status().connected
        with pytest.raises(DeviceUnavailable):
            arm.move_path(PATH, timeout_s=5.0)


def test_startup_on_connect_brings_the_arm_up() -> None:
    """A powered-off arm is refused by default and powered up with startup_on_connect."""
    rig = Rig("codec", AuboEmulatorConfig(start_running=False))
    try:
        with pytest.raises(DriverError, match="PowerOff"):
            AuboArm(rig.config).connect(timeout_s=2.0)
        with AuboArm(replace(rig.config, startup_on_connect=True)) as arm:
            arm.connect(timeout_s=2.0)
            assert arm.status().enabled
        assert rig.ctl("robot_mode") is p.RobotMode.RUNNING
    finally:
        rig.stop()


def test_paths_outside_the_limits_are_refused_before_moving(arm: AuboArm, rig: Rig) -> None:
    """Waypoints past the joint limits, a bad shape or a bad speed scale raise DriverError."""
    for path in (
        JointPath(((4.0, 0.0, 0.0, 0.0, 0.0, 0.0),)),
        JointPath(((0.0, 0.0, 0.0),)),
        JointPath(((0.1,) * 6,), max_speed_scale=0.0),
    ):
        with pytest.raises(DriverError):
            arm.move_path(path, timeout_s=5.0)
    assert rig.ctl("calls")["MotionControl.moveJoint"] == 0


def test_joint_torques_are_the_currents_times_the_torque_constants(arm: AuboArm) -> None:
    """``getJointCurrents`` through either link: six torques, read-only. The kinematic
    plant loads no joint, so they are the current noise (0.01 A rms) times 4-12 N m/A."""
    tau = arm.joint_torques_nm()
    assert tau.shape == (6,)
    assert not tau.flags.writeable
    assert np.all(np.abs(tau) < 0.06 * np.asarray(arm.config.torque_per_amp_nm))


@pytest.mark.parametrize("answer", [[1.0, 2.0], "six amps", [0.1, 0.2, 0.3, 0.4, 0.5, True]])
def test_a_malformed_current_answer_is_a_protocol_error(
    arm: AuboArm, rig: Rig, answer: object
) -> None:
    """Currents that are not six numbers are refused, saying what came."""
    rig.ctl("inject_result", "RobotState.getJointCurrents", answer, 1)
    with pytest.raises(DriverProtocolError):
        arm.joint_torques_nm()
    assert arm.joint_torques_nm().shape == (6,)  # the next read is answered again
