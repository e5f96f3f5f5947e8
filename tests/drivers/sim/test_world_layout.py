"""Cell layouts: one bin per tool class, cameras that look at their work areas."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
import trimesh

from common.errors import ConfigError, DriverError
from controller.config_loader import load_dataclass
from drivers.sim.layout import (
    TOOL_CLASSES,
    BinSpec,
    LogCellLayout,
    Pose,
    ToolCellLayout,
    default_log_cell,
    default_tool_cell,
    look_at,
)
from drivers.sim.world import SimWorld, WorldConfig


def test_tool_cell_has_a_bin_per_class_within_reach() -> None:
    """Five bins, one per tool class, each within the AUBO's 0.886 m reach."""
    lay = default_tool_cell()
    assert sorted(b.class_name for b in lay.bins) == sorted(TOOL_CLASSES)
    for name in TOOL_CLASSES:
        x, y, z = lay.bin_for(name).drop_point_m()
        assert math.dist((x, y, z), (0.0, 0.0, 0.122)) < 0.886
    with pytest.raises(KeyError):
        lay.bin_for("saw")


def test_tool_camera_looks_down_at_the_bed_with_paper_tilt() -> None:
    """The D435i looks at the bed centre, 14° off vertical, with a proper rotation."""
    T = default_tool_cell().camera.T_base_cam()
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert math.degrees(math.acos(-R[2, 2])) == pytest.approx(14.0)
    ray = np.array([0.45, 0.0, 0.0]) - T[:3, 3]
    np.testing.assert_allclose(ray / np.linalg.norm(ray), R[:, 2], atol=1e-12)


def test_look_at_rejects_up_along_the_view() -> None:
    """An up vector parallel to the viewing direction is refused."""
    with pytest.raises(ValueError, match="parallel"):
        look_at((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0))


def test_log_cell_robots_face_each_other_across_the_milling_point() -> None:
    """KUKA #2 faces KUKA #1 and both reach the milling point (2.7 m reach)."""
    lay: LogCellLayout = default_log_cell()
    T2 = lay.spindle_robot_base.matrix()
    to_k1 = -T2[:3, 3] / np.linalg.norm(T2[:3, 3])
    np.testing.assert_allclose(T2[:3, 0], to_k1, atol=1e-12)
    p = np.array(lay.milling_point_m)
    assert np.linalg.norm(p - lay.gripper_robot_base.matrix()[:3, 3]) < 2.7
    assert np.linalg.norm(p - T2[:3, 3]) < 2.7
    cam = lay.camera.T_base_cam()
    assert cam[2, 2] == pytest.approx(-1.0)


def test_pose_matrix_matches_rpy_convention() -> None:
    """Pose.matrix() turns yaw about z after pitch about y after roll about x."""
    T = Pose((1.0, 2.0, 3.0), (0.0, 0.0, math.pi / 2)).matrix()
    np.testing.assert_allclose(T[:3, 0], [0.0, 1.0, 0.0], atol=1e-12)
    T = Pose(rpy_rad=(0.0, math.pi / 2, 0.0)).matrix()
    np.testing.assert_allclose(T[:3, 2], [1.0, 0.0, 0.0], atol=1e-12)


def test_world_builds_the_furniture_it_names() -> None:
    """The tool cell's bed, table and bins are bodies; the bed's top is the z = 0 ground."""
    with SimWorld(default_tool_cell(), WorldConfig(real_time=False)) as world:
        bed = world.furniture_body("ballast_bed")
        with world.lock:
            _, hi = world.client.getAABB(bed)
        assert hi[2] == pytest.approx(0.0, abs=1e-3)
        for name in TOOL_CLASSES:
            assert world.furniture_body(f"bin_{name}") != bed
        with pytest.raises(DriverError):
            world.furniture_body("sofa")


def test_controller_config_loader_fills_a_layout() -> None:
    """A ``[layout]`` TOML table loads into ``ToolCellLayout`` with the controller's loader."""
    text = """
    home_q_rad = [0.0, -0.3, 1.7, 0.4, 1.57, 0.0]
    [ballast_bed]
    name = "ballast_bed"
    size_m = [0.9, 1.1, 0.75]
    pose = { xyz_m = [0.65, 0.0, -0.375] }
    [camera]
    eye_m = [0.3, 0.0, 0.9]
    target_m = [0.5, 0.0, 0.0]
    [[bins]]
    class_name = "drill"
    pose = { xyz_m = [-0.4, 0.2, 0.0], rpy_rad = [0.0, 0.0, 2.6] }
    """
    lay = load_dataclass(ToolCellLayout, tomllib.loads(text), "tool_sorting.toml", "layout")
    assert lay.ballast_bed.size_m == (0.9, 1.1, 0.75)
    assert lay.bins[0].pose.rpy_rad[2] == pytest.approx(2.6)
    assert lay.camera.T_base_cam()[2, 3] == pytest.approx(0.9)
    assert lay.table == default_tool_cell().table
    with pytest.raises(ConfigError, match=r"layout\.camera\.eye_mm"):
        load_dataclass(ToolCellLayout, {"camera": {"eye_mm": [0, 0, 1], "target_m": [0, 0, 0]}},
                       "tool_sorting.toml", "layout")  # fmt: skip


def _arm_corners_in_view(world: SimWorld, q_rad: tuple[float, ...]) -> int:
    """How many corners of the AUBO's link boxes at ``q_rad`` project into the image."""
    from drivers.sim.camera import intrinsics_for

    K = intrinsics_for(640, 480)
    T_cam_base = np.linalg.inv(world.layout.camera.T_base_cam())
    world.command_joints_rad("aubo", q_rad)
    world.step(1500)
    body = world.robot_body("aubo")
    with world.lock:
        n = world.client.getNumJoints(body)
        boxes = [world.client.getAABB(body, i) for i in range(-1, n)]
    seen = 0
    for lo, hi in boxes:
        corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])  # fmt: skip
        p = (T_cam_base @ corners.T)[:3]
        ahead = p[2] > 0.05
        u = K.fx_px * p[0, ahead] / p[2, ahead] + K.cx_px
        v = K.fy_px * p[1, ahead] / p[2, ahead] + K.cy_px
        seen += int(np.sum((u >= 0) & (u < 640) & (v >= 0) & (v < 480)))
    return seen


def test_the_arm_parks_out_of_the_tool_cameras_view() -> None:
    """At its home (the park pose) no part of the AUBO or its gripper lies inside the fixed
    camera's image: a Perceive from home sees the whole bed. The old home over the bed hid
    a fifth of the image. The controller's home is the same pose."""
    from cells.tool_planner import ToolPlannerConfig
    from drivers.sim.layout import PARK_Q_RAD

    lay = default_tool_cell()
    assert lay.home_q_rad == PARK_Q_RAD == ToolPlannerConfig().home_rad
    from pathlib import Path

    with (Path(__file__).resolve().parents[3] / "config/robots/aubo_i5.toml").open("rb") as f:
        assert tuple(tomllib.load(f)["robots"]["aubo"]["home_rad"]) == PARK_Q_RAD
    with SimWorld(lay, WorldConfig(real_time=False)) as world:
        assert _arm_corners_in_view(world, PARK_Q_RAD) == 0
        assert _arm_corners_in_view(world, (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)) > 10


@pytest.mark.parametrize(("base_m", "through"), [(0.0, True), (BinSpec("wrench").base_m, False)])
def test_a_thin_tool_dropped_into_a_bin_stays_on_its_floor(base_m: float, through: bool) -> None:
    """A 5 mm bar falling flat at 2.1 m/s (a drop of 0.22 m, the release height over the
    floor) moves 9 mm in a physics step: it passes through a bare 8 mm floor (B49gt's
    wrench under its bin), not through one on the bin's solid base."""
    spec = BinSpec("wrench", (0.38, 0.14, 0.12), Pose((-0.3, -0.5, 0.0)), base_m=base_m)
    with SimWorld(ToolCellLayout(bins=(spec,)), WorldConfig(real_time=False)) as world:
        T = np.eye(4)
        T[:3, 3] = (-0.3, -0.5, spec.wall_m + 0.004 + 0.0025)  # 4 mm over the floor
        bar = world.add_object(trimesh.creation.box((0.25, 0.03, 0.005)), 0.3, None, 0.5, T)
        with world.lock:
            world.client.resetBaseVelocity(bar, [0.0, 0.0, -2.1], [0.0, 0.0, 0.0])
        world.step(120)
        with world.lock:
            (_, _, z), _ = world.client.getBasePositionAndOrientation(bar)
    assert (z < 0.0) is through
    if not through:
        assert z == pytest.approx(spec.wall_m + 0.0025, abs=2e-3)


@pytest.mark.parametrize("tray", [True, False])
def test_a_tool_pushed_across_the_bed_stops_at_the_trays_wall_in_view(tray: bool) -> None:
    """A bar sliding toward the bed's far edge at 3 m/s (an arm's push) stops against the
    tray's far wall, inside the camera's view (x 0.80 m at the bed); on the open bed it
    slid on past the view's far edge (B80 27509, B82 27902)."""
    lay = default_tool_cell() if tray else ToolCellLayout(bed_tray=None)
    with SimWorld(lay, WorldConfig(real_time=False)) as world:
        if tray:
            far = world.furniture_body("tray_far")
            with world.lock:
                lo, hi = world.client.getAABB(far)
            assert lo[0] == pytest.approx(0.75, abs=1e-3)
            assert hi[2] == pytest.approx(0.04, abs=1e-3)
        T = np.eye(4)
        T[:3, 3] = (0.55, 0.0, 0.0126)
        bar = world.add_object(trimesh.creation.box((0.20, 0.025, 0.025)), 0.4, None, 0.5, T)
        with world.lock:
            world.client.resetBaseVelocity(bar, [3.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        world.step(480)
        with world.lock:
            lo, hi = world.client.getAABB(bar)
    if tray:
        assert hi[0] < 0.755
    else:
        assert lo[0] > 0.80 or hi[2] < -0.1  # past the view, or off the bed's end


def test_the_tray_is_checked_when_a_layout_is_loaded() -> None:
    """``[layout.bed_tray]`` loads into the layout; an inside with no extent is a
    ``ConfigError`` naming the table."""
    data = {"bed_tray": {"inner_xy_m": [0.2, 0.7, -0.3, 0.3], "wall_height_m": 0.05}}
    lay = load_dataclass(ToolCellLayout, data, "tool_sorting.toml", "layout")
    assert lay.bed_tray is not None
    assert lay.bed_tray.inner_xy_m == (0.2, 0.7, -0.3, 0.3)
    assert {w.name for w in lay.bed_tray.walls()} == {
        "tray_near", "tray_far", "tray_left", "tray_right"
    }  # fmt: skip
    bad = {"bed_tray": {"inner_xy_m": [0.7, 0.2, -0.3, 0.3]}}
    with pytest.raises(ConfigError, match=r"layout"):
        load_dataclass(ToolCellLayout, bad, "tool_sorting.toml", "layout")
