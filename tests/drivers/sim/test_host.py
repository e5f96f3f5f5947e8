"""The sim host's state file across a controller restart: the log cell held mid-milling."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation
from structlog.testing import capture_logs

from drivers.gripper.config import SerialLineConfig
from drivers.gripper.rail import RAIL_SPACING_SCALE, RailDualGripper, RailDualGripperConfig
from drivers.kuka_rsi.protocol import parse_rob
from drivers.sim.host import RsiRobotSpec, SimHost, SimHostConfig, SpindleSpec, _Host
from drivers.sim.layout import default_log_cell
from drivers.sim.physics_plants import CutInput

G = 9.81
HANDLING, MILLING = "kuka_handling", "kuka_milling"
SPACING_M, THETA_RAD = 0.55, 0.15  # away from the world's built 0.6 m, 0 rad
MOVES_RAD = {"kuka1": (0.15, -0.1, 0.1, 0.0, 0.1, 0.0), "kuka2": (-0.1, 0.05, 0.0, 0.0, 0.0, 0.1)}
# One count of the spacing axis's position byte (3.1 mm): the rail driver's resolution.
RAIL_STEP_M = (RAIL_SPACING_SCALE.width_max_m - RAIL_SPACING_SCALE.width_min_m) / 255
WAIT_S = 60.0  # a generous bound on a loaded machine; never what a check measures


def _config(state_file: Path) -> SimHostConfig:
    """A one-log cell with both KUKAs on RSI and the spindle on the milling robot's output."""
    lim = (-5.0,) * 6, (5.0,) * 6
    return SimHostConfig(
        "logs",
        seed=4,
        n_objects=1,
        rsi=(RsiRobotSpec(HANDLING, "kuka1", *lim, 0.012),
             RsiRobotSpec(MILLING, "kuka2", *lim, 0.012, output_names=("spindle",))),
        spindle=SpindleSpec(MILLING, "spindle"),
        state_file=str(state_file),
        state_period_s=0.1,
    )  # fmt: skip


def _T_tcp_obj(world: Any, body: int) -> NDArray[np.float64]:
    return np.asarray(np.linalg.inv(world.tcp_pose("kuka1")) @ world.object_pose(body))


def _into_the_jaws(world: Any, body: int, spacing_m: float) -> None:
    """Put a scene log (a chain of convex slices along its frame's x) with its centre
    line through both open jaws of kuka1's rail gripper: the slices' centres at the
    jaws, ``spacing_m`` apart, on the TCP's x axis (the rail) about the TCP."""
    c = world.client
    T_obj = world.object_pose(body)
    coms = [c.getBasePositionAndOrientation(body)[0]]
    coms += [c.getLinkState(body, k)[0] for k in range(c.getNumJoints(body))]
    p_obj = (np.linalg.inv(T_obj) @ np.array([[*p, 1.0] for p in coms]).T)[:3].T
    p_obj = p_obj[np.argsort(p_obj[:, 0])]
    mid = 0.5 * (p_obj[0, 0] + p_obj[-1, 0])
    a, b = (
        np.array([np.interp(x, p_obj[:, 0], p_obj[:, i]) for i in range(3)])
        for x in (mid - spacing_m / 2, mid + spacing_m / 2)
    )
    x = (b - a) / np.linalg.norm(b - a)  # the jaws' frame in the log's frame
    z = np.cross(x, [0.0, 1.0, 0.0])
    z /= np.linalg.norm(z)
    F = np.eye(4)
    F[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    F[:3, 3] = 0.5 * (a + b)
    T_new = world.tcp_pose("kuka1") @ np.linalg.inv(F)
    pos, orn = c.getBasePositionAndOrientation(body)
    T_com = np.eye(4)
    T_com[:3, :3] = Rotation.from_quat(orn).as_matrix()
    T_com[:3, 3] = pos
    T_new_com = T_new @ np.linalg.inv(T_obj) @ T_com
    quat = Rotation.from_matrix(T_new_com[:3, :3]).as_quat().tolist()
    c.resetBasePositionAndOrientation(body, T_new_com[:3, 3].tolist(), quat)
    c.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])


def _hold_the_log_mid_milling(host: _Host) -> tuple[int, NDArray[np.float64]]:
    """Both arms moved, the rail gripper's θ and spacing set, the scene's log floated
    into its open jaws and held by both, then loaded by a cut; return the log's instance
    id and its unloaded pose relative to the TCP."""
    world = host.world
    world.stop()  # stepped by hand from here on
    for robot, dq in MOVES_RAD.items():
        world.command_joints_rad(robot, world.joint_positions_rad(robot) + dq)
    for jaw in (0, 1):  # open with force, as the rail driver opens: a tilted jaw holds
        world.command_jaw("kuka1", jaw, 1.0, 50.0, 0.05)
    world.command_axis("kuka1", "theta", THETA_RAD, 1000.0, 1.0)
    world.command_axis("kuka1", "spacing", SPACING_M, 2000.0, 1.0)
    world.step(720)
    inst, body = next((i, b) for i, b in host.bodies.items() if i)
    with world.lock:
        world.client.setGravity(0.0, 0.0, 0.0)
        _into_the_jaws(world, body, SPACING_M)
    for jaw in (0, 1):
        world.command_jaw("kuka1", jaw, 0.0, 400.0, 0.3)
    world.step(240)
    with world.lock:
        world.client.setGravity(0.0, 0.0, -G)
    world.step(60)
    assert world.held_body("kuka1") == body
    assert world.jaw_contact("kuka1", 0)
    assert world.jaw_contact("kuka1", 1)
    unloaded = _T_tcp_obj(world, body)
    p = tuple((world.tcp_pose("kuka1") @ np.array([0.5, 0.0, -0.05, 1.0]))[:3])
    cut = world.cut("kuka1", CutInput(p, (0.0, 0.0, -1.0), 0.45 / 60, 0.03, 0.1))
    world.step(30)
    loaded = _T_tcp_obj(world, body)
    assert np.linalg.norm(loaded[:3, 3] - unloaded[:3, 3]) > 0.5 * cut.deflection_m > 1e-4
    return inst, unloaded


def _wait_saved(host: _Host, path: Path) -> dict[str, Any]:
    """The state file once it holds the robots as they stand now (the world is still)."""
    with host.world.lock:
        want = json.loads(json.dumps(host._robot_states()))
    end = time.monotonic() + WAIT_S
    while time.monotonic() < end:
        try:
            saved: dict[str, Any] = json.loads(path.read_text())
        except (OSError, ValueError):
            saved = {}
        if saved.get("robots") == want:
            return saved
        time.sleep(0.05)
    raise AssertionError(f"{path} never held the robots as they stand")


def _rob_joints_rad(host: SimHost, device: str) -> NDArray[np.float64]:
    """The joints in the first ``<Rob>`` datagram of ``device``'s RSI emulator."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sensor:
        sensor.bind(("127.0.0.1", 0))
        sensor.settimeout(WAIT_S)
        host.request("start_rsi", device, sensor.getsockname()[1])
        try:
            frame = parse_rob(sensor.recvfrom(65536)[0])
        finally:
            host.request("stop_rsi", device)
    assert frame is not None
    return np.radians(frame.aipos_deg)


def _rot_deg(A: NDArray[np.float64], B: NDArray[np.float64]) -> float:
    return float(np.degrees(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()))


@pytest.mark.slow
def test_a_restarted_log_cell_finds_the_log_held_where_it_was(tmp_path: Path) -> None:
    """A log held in both rail jaws mid-milling, both KUKAs away from home, saved by the
    host; a new host on the same state file has both arms where they were (as its RSI
    emulators report), the rail's spacing and θ as saved, the log in both jaws at its
    unloaded pose relative to the TCP, the spindle off, and the rail driver, connecting
    over the pty, finds the gripper activated and holding without homing it open."""
    state_file = tmp_path / "sim_world.json"
    first = _Host(_config(state_file), tmp_path / "first")
    try:
        first.open()
        inst, T_tcp_log = _hold_the_log_mid_milling(first)
        saved = _wait_saved(first, state_file)
        q_rad = {r: first.world.joint_positions_rad(r) for r in MOVES_RAD}
        axes = first.world.axis_values("kuka1")
    finally:
        first.close()
    kuka1 = saved["robots"]["kuka1"]
    assert kuka1["held_body"] == inst
    assert kuka1["spacing_m"] == pytest.approx(SPACING_M, abs=1e-3)
    assert kuka1["theta_rad"] == pytest.approx(THETA_RAD, abs=1e-3)
    assert saved["robots"]["kuka2"]["spacing_m"] is None

    with SimHost(_config(state_file)) as host:
        addr = host.start()
        state = host.request("world_state")
        assert state["held"] == {"kuka1": inst, "kuka2": None}
        for robot, q in q_rad.items():
            np.testing.assert_allclose(state["robots"][robot], q, atol=2e-3)
        assert state["axes"]["kuka1"]["spacing"] == pytest.approx(axes["spacing"], abs=1e-3)
        assert state["axes"]["kuka1"]["theta"] == pytest.approx(axes["theta"], abs=1e-3)
        T_again = np.linalg.inv(state["tcp_poses"]["kuka1"]) @ np.asarray(state["poses"][inst])
        np.testing.assert_allclose(T_again[:3, 3], T_tcp_log[:3, 3], atol=5e-5)
        assert _rot_deg(T_again, T_tcp_log) < 0.01
        assert host.request("rsi_outputs", MILLING) == {}
        assert host.request("milling_error") == (0.0, 0)
        for device, robot in ((HANDLING, "kuka1"), (MILLING, "kuka2")):
            np.testing.assert_allclose(_rob_joints_rad(host, device), q_rad[robot], atol=2e-3)
        assert addr.gripper_port is not None
        line = SerialLineConfig(port=addr.gripper_port, timeout_s=1.0, retries=2)
        with RailDualGripper(RailDualGripperConfig(line=line)) as rail:
            rail.connect(WAIT_S)
            status = rail.status()
        assert status.activated
        assert status.fault == ""
        assert status.jaw_a.object_detected
        assert status.jaw_b.object_detected
        assert status.spacing_m == pytest.approx(axes["spacing"], abs=RAIL_STEP_M)
        after = host.request("world_state")
        assert after["held"]["kuka1"] == inst  # the reconnect opened nothing
        assert after["axes"]["kuka1"]["spacing"] == pytest.approx(axes["spacing"], abs=1e-3)


def test_an_old_state_file_without_the_axes_still_restores(tmp_path: Path) -> None:
    """A state file written before the axes were kept (no spacing_m, theta_rad) puts the
    arms back and leaves the rail gripper's axes unrestored, without an error."""
    lay = default_log_cell()
    home = {"kuka1": lay.gripper_home_q_rad, "kuka2": lay.spindle_home_q_rad}
    q_rad = {r: [h + d for h, d in zip(home[r], dq, strict=True)] for r, dq in MOVES_RAD.items()}
    old = {
        r: {"q_rad": q, "jaws": [[0.3, 0.0, 0.05, 0.3]] * n, "held_body": None,
            "T_tcp_obj": None, "hold_widths_m": []}
        for (r, q), n in zip(q_rad.items(), (2, 0), strict=True)
    }  # fmt: skip
    state_file = tmp_path / "sim_world.json"
    state_file.write_text(json.dumps({"objects": {}, "robots": old}))
    host = _Host(_config(state_file), tmp_path / "host")
    try:
        with capture_logs() as logs:
            host.open()
        host.world.stop()
        for robot, q in q_rad.items():
            np.testing.assert_allclose(host.world.joint_positions_rad(robot), q, atol=1e-3)
    finally:
        host.close()
    restored = {e["robot"]: e for e in logs if e["event"] == "sim_robot_restored"}
    assert set(restored) == {"kuka1", "kuka2"}
    assert restored["kuka1"]["spacing_m"] is None
    assert restored["kuka1"]["theta_rad"] is None
    assert not [e for e in logs if e["event"] == "sim_robots_not_restored"]
