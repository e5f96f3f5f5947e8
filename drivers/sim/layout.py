"""Cell layouts for the simulated world: where robots, furniture, bins and cameras stand.

Frozen values; the controller's config fills them, the defaults here are a sensible
cell. All poses are in the cell's base frame (the tool cell: the AUBO base; the log cell:
KUKA #1's base), z up, metres and radians. Camera poses use the OpenCV camera frame
(x right, y down, z along the optical axis), as ``T_base_cam`` everywhere else.

Tool cell: the AUBO stands on a table whose top is level with the ballast bed (z = 0),
the bed in front (+x), five bins (one per class) behind it, a D435i above the bed. Paper
001 prints its hand-eye result with the signs lost (a rotation about 14° off an
axis-aligned one, translation 303.6 / 361.0 / 373.1 mm); the default camera keeps that
14° tilt off vertical and looks down at the bed centre from 0.85 m.

Log cell: KUKA #1 (dual gripper) at the origin, the infeed floor area in front (+x) where
logs lie, the milling station to its right (−y) where it presents the log to KUKA #2
(spindle), which faces it, the outfeed table behind (−x), a D435i over the infeed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from drivers.base import CameraIntrinsics

Vec3 = tuple[float, float, float]

TOOL_CLASSES = ("drill", "hammer", "pliers", "screwdriver", "wrench")

# Paper 001 §3.2.1: Zhang calibration of the D435i colour stream (640 x 480).
PAPER001_INTRINSICS = CameraIntrinsics(
    width_px=640, height_px=480, fx_px=637.504, fy_px=637.963, cx_px=318.102, cy_px=214.713
)


@dataclass(frozen=True)
class Pose:
    """A pose as position and roll-pitch-yaw (fixed axes x, y, z)."""

    xyz_m: Vec3 = (0.0, 0.0, 0.0)
    rpy_rad: Vec3 = (0.0, 0.0, 0.0)

    def matrix(self) -> NDArray[np.float64]:
        """4x4 transform (parent ← this frame)."""
        r, p, y = self.rpy_rad
        cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                                  math.cos(y), math.sin(y))  # fmt: skip
        T = np.eye(4)
        T[:3, :3] = np.array(
            [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ]
        )
        T[:3, 3] = self.xyz_m
        return T


@dataclass(frozen=True)
class BoxSpec:
    """A static box of furniture: full extents, the pose of its centre, colour, friction."""

    name: str
    size_m: Vec3
    pose: Pose
    rgba: tuple[float, float, float, float] = (0.55, 0.55, 0.55, 1.0)
    friction: float = 0.8


@dataclass(frozen=True)
class BinSpec:
    """An open bin for one tool class: outer extents, pose of the floor centre, wall."""

    class_name: str
    size_m: Vec3 = (0.26, 0.20, 0.12)
    pose: Pose = Pose()
    wall_m: float = 0.008
    # A solid base under the floor: the bin's stand. A thin tool dropped in falls ~9 mm a
    # physics step (1/240 s) where it meets the floor, and passes through an 8 mm floor
    # now and then: 13 of 3,000 wrenches dropped from the release height, none through
    # 48 mm (B22gt, B31, B39, B46 and B49gt each had a delivered wrench under its bin).
    base_m: float = 0.04

    def parts(self) -> tuple[tuple[str, Vec3, Vec3], ...]:
        """The bin's boxes: (name, full extents, centre) in its frame (floor centre at the
        origin, the floor's top at ``wall_m``, the base under it)."""
        x, y, z = self.size_m
        w, b = self.wall_m, self.base_m
        return (
            ("floor", (x, y, w + b), (0.0, 0.0, (w - b) / 2)),
            ("wall_xm", (w, y, z), (-(x - w) / 2, 0.0, z / 2)),
            ("wall_xp", (w, y, z), ((x - w) / 2, 0.0, z / 2)),
            ("wall_ym", (x, w, z), (0.0, -(y - w) / 2, z / 2)),
            ("wall_yp", (x, w, z), (0.0, (y - w) / 2, z / 2)),
        )

    def drop_point_m(self) -> Vec3:
        """A point above the bin's middle to release a tool at."""
        x, y, z = self.pose.xyz_m
        return (x, y, z + self.size_m[2] + 0.10)


@dataclass(frozen=True)
class BedTray:
    """The ballast bed's tray: four low walls round the part of the bed the cell works,
    sized so the fixed camera sees all of it (walls included). A tool the arm pushes stops
    at a wall where the camera sees it; without the walls the bed ran on past the view
    (x 0.80 to 1.0 m) and a tool pushed there lay where no look could find it (B80 27509,
    B82 27902: runs that ended in ``Done`` with tools on the bed).

    ``inner_xy_m`` is the inside of the walls in the base frame: x_min, x_max, y_min,
    y_max (m); the walls stand on the bed's top (z = 0). The calibrated camera
    (config/calibration/tool_cell.toml) sees x 0.12..0.78 m and y +-0.45 m 40 mm over the
    bed: the default tray leaves it 3 to 7 cm, for a camera mounted within about a degree.
    """

    inner_xy_m: tuple[float, float, float, float] = (0.19, 0.75, -0.40, 0.40)
    wall_height_m: float = 0.04
    wall_thickness_m: float = 0.02
    rgba: tuple[float, float, float, float] = (0.36, 0.36, 0.38, 1.0)
    friction: float = 0.6

    def __post_init__(self) -> None:
        x0, x1, y0, y1 = self.inner_xy_m
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"inner_xy_m {self.inner_xy_m}: x_min < x_max and y_min < y_max")
        if self.wall_height_m <= 0.0 or self.wall_thickness_m <= 0.0:
            raise ValueError("wall_height_m and wall_thickness_m must be > 0")

    def walls(self) -> tuple[BoxSpec, ...]:
        """The four walls as furniture boxes (the x walls run the full outer width)."""
        x0, x1, y0, y1 = self.inner_xy_m
        t, h = self.wall_thickness_m, self.wall_height_m
        outer_w = y1 - y0 + 2 * t
        cy, cx = (y0 + y1) / 2, (x0 + x1) / 2
        z = h / 2
        rgba, mu = self.rgba, self.friction
        return (
            BoxSpec("tray_near", (t, outer_w, h), Pose((x0 - t / 2, cy, z)), rgba, mu),
            BoxSpec("tray_far", (t, outer_w, h), Pose((x1 + t / 2, cy, z)), rgba, mu),
            BoxSpec("tray_right", (x1 - x0, t, h), Pose((cx, y0 - t / 2, z)), rgba, mu),
            BoxSpec("tray_left", (x1 - x0, t, h), Pose((cx, y1 + t / 2, z)), rgba, mu),
        )


def look_at(eye_m: Vec3, target_m: Vec3, up: Vec3 = (0.0, 0.0, 1.0)) -> NDArray[np.float64]:
    """``T_base_cam`` (OpenCV axes) of a camera at ``eye_m`` looking at ``target_m``.

    ``up`` is the world direction the image's top edge should face (−y of the camera);
    for a camera looking straight down pass a horizontal ``up``.
    """
    eye = np.asarray(eye_m, dtype=np.float64)
    z = np.asarray(target_m, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


@dataclass(frozen=True)
class CameraMount:
    """A fixed D435i: where it looks from and at, and its colour intrinsics."""

    eye_m: Vec3
    target_m: Vec3
    up: Vec3 = (1.0, 0.0, 0.0)
    intrinsics: CameraIntrinsics = PAPER001_INTRINSICS
    near_m: float = 0.2
    far_m: float = 6.0

    def T_base_cam(self) -> NDArray[np.float64]:
        """The camera pose in the base frame (OpenCV axes)."""
        return look_at(self.eye_m, self.target_m, self.up)


def _tilted_eye(target: Vec3, distance_m: float, tilt_rad: float) -> Vec3:
    """A point ``distance_m`` from ``target``, ``tilt_rad`` off vertical toward −x."""
    return (
        target[0] - distance_m * math.sin(tilt_rad),
        target[1],
        target[2] + distance_m * math.cos(tilt_rad),
    )


# The AUBO's park pose: turned to -y, forearm folded, tool down. Every Perceive of the tool
# cell happens from here or from over a bin, so the camera sees the bed with no arm in it.
PARK_Q_RAD: tuple[float, ...] = (-1.57, 0.3, 1.9, 0.0, 1.57, 0.0)


def _default_bins() -> tuple[BinSpec, ...]:
    # Behind the robot (−x), on an arc of 0.5 m, each bin facing the base.
    bins = []
    for i, name in enumerate(TOOL_CLASSES):
        a = math.radians(120.0 + 30.0 * i)
        bins.append(BinSpec(name, pose=Pose((0.5 * math.cos(a), 0.5 * math.sin(a), 0.0),
                                            (0.0, 0.0, a))))  # fmt: skip
    return tuple(bins)


@dataclass(frozen=True)
class ToolCellLayout:
    """The tool-sorting cell (paper 001)."""

    robot_base: Pose = Pose()
    table: BoxSpec = BoxSpec("table", (0.4, 0.4, 0.75), Pose((0.0, 0.0, -0.375)),
                             (0.40, 0.32, 0.22, 1.0))  # fmt: skip
    # Top at z = 0 (the scene generator's ground), x 0.2..1.0 beside the table; the cell
    # works the part inside ``bed_tray``'s walls, which the camera sees.
    ballast_bed: BoxSpec = BoxSpec("ballast_bed", (0.8, 1.0, 0.75), Pose((0.6, 0.0, -0.375)),
                                   (0.42, 0.41, 0.39, 1.0), friction=1.0)  # fmt: skip
    floor_z_m: float = -0.75
    # The tray on the bed (``BedTray``); None: an open bed, as before the tray.
    bed_tray: BedTray | None = BedTray()
    bins: tuple[BinSpec, ...] = field(default_factory=_default_bins)
    camera: CameraMount = CameraMount(
        eye_m=_tilted_eye((0.45, 0.0, 0.0), 0.85, math.radians(14.0)), target_m=(0.45, 0.0, 0.0)
    )
    # Where the arm starts: the park pose beside the bed (TCP at -0.12, -0.35, 0.26 m,
    # between the bins and the table), out of the fixed camera's view. At the old home over
    # the bed the arm hid a fifth of the image, tools under it included.
    home_q_rad: tuple[float, ...] = PARK_Q_RAD

    def bin_for(self, class_name: str) -> BinSpec:
        """The bin of a tool class; ``KeyError`` for an unknown class."""
        for b in self.bins:
            if b.class_name == class_name:
                return b
        raise KeyError(class_name)


@dataclass(frozen=True)
class LogCellLayout:
    """The log-milling cell (paper 000): two KR 270 R2700 and the log stations."""

    gripper_robot_base: Pose = Pose()  # KUKA #1, dual gripper
    spindle_robot_base: Pose = Pose((0.0, -3.2, 0.0), (0.0, 0.0, math.pi / 2))  # KUKA #2
    infeed: BoxSpec = BoxSpec("infeed", (1.6, 2.4, 0.05), Pose((1.8, 0.0, -0.025)),
                              (0.46, 0.45, 0.43, 1.0), friction=1.0)  # fmt: skip
    milling_station: BoxSpec = BoxSpec("milling_station", (1.2, 0.8, 0.3),
                                       Pose((0.0, -1.6, 0.15)), (0.3, 0.3, 0.32, 1.0))  # fmt: skip
    milling_point_m: Vec3 = (0.0, -1.6, 1.3)  # where KUKA #1 presents the log
    outfeed: BoxSpec = BoxSpec("outfeed", (1.0, 1.6, 0.5), Pose((-1.8, 0.0, 0.25)),
                               (0.40, 0.32, 0.22, 1.0))  # fmt: skip
    camera: CameraMount = CameraMount(eye_m=(1.8, 0.0, 3.2), target_m=(1.8, 0.0, 0.0))
    floor_z_m: float = -0.002  # just under the infeed top, so the two share no plane
    gripper_home_q_rad: tuple[float, ...] = tuple(math.radians(v) for v in (0, -90, 90, 0, 90, 0))
    spindle_home_q_rad: tuple[float, ...] = tuple(math.radians(v) for v in (0, -90, 90, 0, 90, 0))


def default_tool_cell() -> ToolCellLayout:
    """The default tool-sorting cell."""
    return ToolCellLayout()


def default_log_cell() -> LogCellLayout:
    """The default log-milling cell."""
    return LogCellLayout()
