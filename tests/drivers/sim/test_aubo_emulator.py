"""Tests of the AUBO ARCS emulator: the vendor SDK's session, the queue, faults, IO."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from common.errors import DriverProtocolError
from drivers.aubo import protocol as p
from drivers.aubo.link import CodecLink
from drivers.sim.aubo_emulator import AuboEmulator, AuboEmulatorConfig, AuboEmulatorProcess
from drivers.sim.plants import KinematicJointPlant

Q_GOAL = [0.4, -0.3, 0.2, 0.1, 0.0, -0.2]


def _move(q: list[float], v: float = 2.0, a: float = 5.0) -> dict[str, Any]:
    return {"q": q, "a": a, "v": v, "blend_radius": 0.0, "duration": 0.0}


def _wait_idle(link: CodecLink, limit_s: float = 10.0) -> None:
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if link.call("MotionControl", "getExecId", {}) == -1 and not link.call(
            "MotionControl", "getQueueSize", {}
        ):
            return
        time.sleep(0.01)
    raise AssertionError("emulator never went idle")


@pytest.fixture
def plant() -> KinematicJointPlant:
    """A kinematic arm at zero."""
    return KinematicJointPlant([0.0] * 6)


@pytest.fixture
def emulator(plant: KinematicJointPlant) -> Iterator[AuboEmulator]:
    """An in-process emulator with a small queue, on a free port."""
    emu = AuboEmulator(plant, AuboEmulatorConfig(queue_capacity=3))
    emu.start()
    yield emu
    emu.stop()


def _client(emu: AuboEmulator, timeout_s: float = 1.0) -> CodecLink:
    link = CodecLink("test")
    link.connect("127.0.0.1", emu.port, timeout_s)
    link.login("aubo", "123456")
    return link


@pytest.fixture
def link(emulator: AuboEmulator) -> Iterator[CodecLink]:
    """A logged-in codec session with the emulator."""
    client = _client(emulator)
    yield client
    client.close()


def test_vendor_sdk_logs_in_reads_joints_and_moves() -> None:
    """pyaubo_sdk.RpcClient logs in, reads joints, queues moveJoint and polls until done."""
    import pyaubo_sdk

    with AuboEmulatorProcess() as emu:
        client = pyaubo_sdk.RpcClient()
        client.setRequestTimeout(1000)
        assert client.connect("127.0.0.1", emu.port) == 0
        assert client.login("aubo", "123456") == 0
        assert client.hasLogined()
        robot = client.getRobotInterface(client.getRobotNames()[0])
        state, motion = robot.getRobotState(), robot.getMotionControl()
        assert state.getJointPositions() == [0.0] * 6
        assert state.getRobotModeType() == pyaubo_sdk.RobotModeType.Running
        assert state.getSafetyModeType() == pyaubo_sdk.SafetyModeType.Normal
        assert motion.moveJoint(Q_GOAL, 5.0, 2.0, 0.0, 0.0) == 0
        seen: set[int] = set()
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            exec_id = motion.getExecId()
            seen.add(exec_id)
            if exec_id == -1 and motion.getQueueSize() == 0 and len(seen) > 1:
                break
            time.sleep(0.01)
        assert 1 in seen
        np.testing.assert_allclose(state.getJointPositions(), Q_GOAL, atol=1e-9)
        assert robot.getIoControl().setStandardDigitalOutput(2, True) == 0
        assert robot.getIoControl().getStandardDigitalOutputs() == 4
        client.disconnect()
        assert emu.control("calls")["MotionControl.moveJoint"] == 1


def test_vendor_sdk_wrong_password_is_closed() -> None:
    """A login with the wrong password is answered 'login failed' and the link closed."""
    import pyaubo_sdk

    with AuboEmulatorProcess() as emu:
        client = pyaubo_sdk.RpcClient()
        client.setRequestTimeout(300)
        assert client.connect("127.0.0.1", emu.port) == 0
        with pytest.raises(pyaubo_sdk.AuboException):
            client.login("aubo", "wrong")
        assert not client.hasConnected()


def test_queued_motion_runs_over_time_with_exec_ids(
    link: CodecLink, plant: KinematicJointPlant
) -> None:
    """Two queued moves get ids 1 and 2, run in turn and end exactly at the second goal."""
    assert link.call("MotionControl", "moveJoint", _move(Q_GOAL)) == 0
    assert link.call("MotionControl", "moveJoint", _move([0.0] * 6)) == 0
    ids: set[int] = set()
    midway = False
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        exec_id = link.call("MotionControl", "getExecId", {})
        ids.add(exec_id)
        q = plant.joint_positions_rad()
        midway = midway or 0.05 < q[0] < 0.35
        if exec_id == -1 and len(ids) > 2:
            break
        time.sleep(0.005)
    assert {1, 2} <= ids
    assert midway
    np.testing.assert_allclose(plant.joint_positions_rad(), 0.0, atol=1e-12)


def test_queue_full_is_reported(link: CodecLink) -> None:
    """Past the configured capacity, moveJoint answers QUEUE_FULL (2). The first move
    takes 40 s (0.4 rad at 0.01 rad/s), so the queue cannot drain while the six calls
    go out, however slowly a loaded machine answers them (at 0.1 rad/s it once did)."""
    codes = [link.call("MotionControl", "moveJoint", _move(Q_GOAL, v=0.01)) for _ in range(6)]
    assert codes[-1] == p.ReturnCode.QUEUE_FULL
    assert codes.count(0) in (3, 4)  # the first may already be executing
    assert link.call("MotionControl", "stopJoint", {"acc": 100.0}) == 0
    assert link.call("MotionControl", "getQueueSize", {}) == 0


def test_stop_joint_halts_short_of_the_goal(link: CodecLink, plant: KinematicJointPlant) -> None:
    """stopJoint decelerates the running motion and drops the queue."""
    link.call("MotionControl", "moveJoint", _move([2.0] * 6, v=1.0))
    link.call("MotionControl", "moveJoint", _move([0.0] * 6))
    time.sleep(0.2)
    assert link.call("MotionControl", "stopJoint", {"acc": 20.0}) == 0
    _wait_idle(link)
    q = plant.joint_positions_rad()
    assert 0.0 < q[0] < 1.5
    assert (
        link.call("MotionControl", "stopJoint", {"acc": -1.0}) == p.ReturnCode.NEG_INVALID_ARGUMENT
    )


def test_stop_record_stamps_each_request_and_the_rest_it_led_to(
    emulator: AuboEmulator, link: CodecLink
) -> None:
    """A stop of a running move records its arrival and, later, the rest; one of an idle
    arm records only the request (all on time.monotonic_ns)."""
    t0_ns = time.monotonic_ns()
    link.call("MotionControl", "moveJoint", _move([2.0] * 6, v=1.0))
    time.sleep(0.2)
    assert link.call("MotionControl", "stopJoint", {"acc": 20.0}) == 0
    _wait_idle(link)
    assert link.call("MotionControl", "stopJoint", {"acc": 20.0}) == 0
    record = emulator.stop_record()
    assert len(record.requested_ns) == 2
    assert len(record.rest_ns) == 1
    first, second = record.requested_ns
    assert t0_ns < first <= record.rest_ns[0] <= second <= time.monotonic_ns()


def test_protective_stop_halts_and_refuses_motion(emulator: AuboEmulator, link: CodecLink) -> None:
    """A forced protective stop halts the arm; moveJoint answers BAD_STATE until unlocked."""
    link.call("MotionControl", "moveJoint", _move([2.0] * 6, v=1.0))
    time.sleep(0.05)
    emulator.set_safety_mode(p.SafetyMode.PROTECTIVE_STOP)
    assert link.call("MotionControl", "getExecId", {}) == -1
    assert link.call("RobotState", "getSafetyModeType", {}) == "ProtectiveStop"
    assert link.call("MotionControl", "moveJoint", _move(Q_GOAL)) == p.ReturnCode.BAD_STATE
    assert link.call("RobotManage", "setUnlockProtectiveStop", {}) == 0
    assert link.call("RobotState", "getSafetyModeType", {}) == "Normal"


def test_power_cycle_modes(link: CodecLink) -> None:
    """poweroff refuses motion (-1); poweron gives Idle and startup gives Running."""
    assert link.call("RobotManage", "poweroff", {}) == 0
    assert link.call("RobotState", "isPowerOn", {}) is False
    assert link.call("MotionControl", "moveJoint", _move(Q_GOAL)) == p.ReturnCode.NOT_RUNNING
    assert link.call("RobotManage", "startup", {}) == p.ReturnCode.NOT_RUNNING
    assert link.call("RobotManage", "poweron", {}) == 0
    assert link.call("RobotState", "getRobotModeType", {}) == "Idle"
    assert link.call("RobotManage", "startup", {}) == 0
    assert link.call("RobotState", "getRobotModeType", {}) == "Running"


def test_servo_joint_tracks_targets(link: CodecLink, plant: KinematicJointPlant) -> None:
    """servoJoint is refused outside servo mode and tracked inside it."""
    servo = {"q": Q_GOAL, "a": 0.0, "v": 0.0, "t": 0.005, "lookahead_time": 0.05, "gain": 200.0}
    assert link.call("MotionControl", "servoJoint", servo) == p.ReturnCode.NOT_RUNNING
    assert link.call("MotionControl", "setServoMode", {"enable": True}) == 0
    assert link.call("MotionControl", "isServoModeEnabled", {}) is True
    assert link.call("MotionControl", "moveJoint", _move(Q_GOAL)) == p.ReturnCode.BUSY
    assert link.call("MotionControl", "servoJoint", servo) == 0
    end = time.monotonic() + 5.0
    while time.monotonic() < end and not np.allclose(plant.joint_positions_rad(), Q_GOAL):
        time.sleep(0.01)
    np.testing.assert_allclose(plant.joint_positions_rad(), Q_GOAL, atol=1e-9)


def test_servo_targets_are_buffered_and_played_each_over_its_own_time(
    link: CodecLink, plant: KinematicJointPlant
) -> None:
    """Targets sent at once are played one after another, each over its t on the plant's
    clock (not as fast as they came); a full buffer answers QUEUE_FULL (send it again)."""
    assert link.call("MotionControl", "setServoMode", {"enable": True}) == 0
    q0 = np.asarray(plant.joint_positions_rad())
    goal = np.asarray(Q_GOAL)
    n = AuboEmulatorConfig().servo_buffer
    sent, full = 0, False
    for k in range(1, n + 5):
        q = (q0 + (goal - q0) * min(k / (n + 1), 1.0)).tolist()
        servo = {"q": q, "a": 0.0, "v": 0.0, "t": 0.02, "lookahead_time": 0.05, "gain": 200.0}
        code = link.call("MotionControl", "servoJoint", servo)
        if code == p.ReturnCode.QUEUE_FULL:
            full = True
            break
        assert code == 0
        sent += 1
        last = np.asarray(q)
    assert full  # the buffer holds servo_buffer targets waiting (one more is being played)
    assert n <= sent <= n + 2
    t0 = time.monotonic()
    time.sleep(0.3)
    q_mid = np.asarray(plant.joint_positions_rad())
    assert not np.allclose(q_mid, last, atol=1e-3)  # 50 x 20 ms take about 1 s
    end = t0 + 5.0
    while time.monotonic() < end and not np.allclose(plant.joint_positions_rad(), last):
        time.sleep(0.01)
    np.testing.assert_allclose(plant.joint_positions_rad(), last, atol=1e-9)
    assert time.monotonic() - t0 > 0.5 * n * 0.02


def test_digital_io(emulator: AuboEmulator, link: CodecLink) -> None:
    """Outputs set and read back, inputs follow the test hook, bad indices are refused."""
    assert link.call("IoControl", "setStandardDigitalOutput", {"index": 5, "value": True}) == 0
    assert link.call("IoControl", "getStandardDigitalOutput", {"index": 5}) is True
    assert link.call("IoControl", "getStandardDigitalOutputs", {}) == 1 << 5
    assert emulator.digital_outputs[5]
    bad = {"index": 99, "value": True}
    assert (
        link.call("IoControl", "setStandardDigitalOutput", bad) == p.ReturnCode.NEG_INVALID_ARGUMENT
    )
    emulator.set_digital_input(1, True)
    assert link.call("IoControl", "getStandardDigitalInput", {"index": 1}) is True
    with pytest.raises(DriverProtocolError, match="-32602"):
        link.call("IoControl", "getStandardDigitalInput", {"index": 42})


def test_invalid_move_arguments_are_refused(link: CodecLink) -> None:
    """Wrong length, out-of-range joints and a zero speed answer -AUBO_INVL_ARGUMENT."""
    for params in (_move([0.0] * 5), _move([9.0] * 6), _move(Q_GOAL, v=0.0)):
        assert link.call("MotionControl", "moveJoint", params) == p.ReturnCode.NEG_INVALID_ARGUMENT


def test_unknown_method_and_missing_login(emulator: AuboEmulator, link: CodecLink) -> None:
    """Unknown methods answer -32601; requests before login answer -32000."""
    with pytest.raises(DriverProtocolError, match="-32601"):
        link.call("MotionControl", "teleport", {})
    raw = socket.create_connection(("127.0.0.1", emulator.port), timeout=1.0)
    with raw:
        raw.sendall(p.encode_frame(p.build_request("z", "rob1.RobotState.getJointPositions", None)))
        (answer,) = p.FrameDecoder().feed(raw.recv(4096))
    assert p.parse_response(answer).error_code == p.RPC_NOT_LOGGED_IN


def test_malformed_frame_closes_only_that_client(emulator: AuboEmulator, link: CodecLink) -> None:
    """A garbage frame closes its connection and is counted; other clients keep working."""
    raw = socket.create_connection(("127.0.0.1", emulator.port), timeout=1.0)
    with raw:
        raw.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        assert raw.recv(100) == b""
    raw2 = socket.create_connection(("127.0.0.1", emulator.port), timeout=1.0)
    with raw2:
        raw2.sendall(p.encode_frame(b"{not json"))
        assert raw2.recv(100) == b""
    assert emulator.malformed_frames == 2
    assert link.call("RobotState", "getJointPositions", {}) == [0.0] * 6


def test_several_clients_are_served_at_once(emulator: AuboEmulator) -> None:
    """Four sessions interleave requests and each gets its own answers."""
    clients = [_client(emulator) for _ in range(4)]
    try:
        for i, client in enumerate(clients):
            client.call("IoControl", "setStandardDigitalOutput", {"index": i, "value": True})
        for client in clients:
            assert client.call("IoControl", "getStandardDigitalOutputs", {}) == 0b1111
    finally:
        for client in clients:
            client.close()
    assert emulator.connections_accepted == 4


def test_refused_connections_and_recovery(emulator: AuboEmulator) -> None:
    """With refusal injected the port refuses; lifted, new sessions log in again."""
    emulator.refuse_connections(True)
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", emulator.port), timeout=1.0)
    emulator.refuse_connections(False)
    client = _client(emulator)
    assert client.robot == "rob1"
    client.close()


def test_silent_emulator_does_not_answer(emulator: AuboEmulator, link: CodecLink) -> None:
    """While silent, requests get no answer; afterwards answers resume."""
    emulator.set_silent(True)
    raw = socket.create_connection(("127.0.0.1", emulator.port), timeout=0.2)
    with raw:
        raw.sendall(
            p.encode_frame(p.build_request("s", "SystemInfo.getInterfaceVersionCode", None))
        )
        with pytest.raises(TimeoutError):
            raw.recv(100)
    emulator.set_silent(False)
    assert link.call("RobotState", "getRobotModeType", {}) == "Running"


def test_injected_results_and_errors(emulator: AuboEmulator, link: CodecLink) -> None:
    """Injected answers replace the next calls only, then real handling resumes."""
    emulator.inject_result("MotionControl.moveJoint", 2, count=2)
    assert link.call("MotionControl", "moveJoint", _move(Q_GOAL)) == 2
    assert link.call("MotionControl", "moveJoint", _move(Q_GOAL)) == 2
    assert link.call("MotionControl", "moveJoint", _move(Q_GOAL)) == 0
    emulator.inject_rpc_error("RobotState.getJointPositions", -32603, "encoder fault")
    with pytest.raises(DriverProtocolError, match="encoder fault"):
        link.call("RobotState", "getJointPositions", {})
    assert len(link.call("RobotState", "getJointPositions", {})) == 6
