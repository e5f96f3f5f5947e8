"""URDF text for the simulated robots, generated from ``planning.robots``.

Nothing here restates a published length: the arm chains are built from
``AUBO_I5_GEOMETRY`` and ``KR270_R2700_OPW``, the limits from the matching
``JointLimits``. Collision shapes are boxes and cylinders (fast in pybullet); masses are
plausible figures, inertias follow from the shapes. The output is deterministic text
(fixed float format, fixed order), written to a cache directory under a content hash.

Conventions of the generated models:

- AUBO i5: the vendor's frame layout (every joint turns about its local z); URDF joint
  angles are the controller's joint angles.
- KR 270 R2700: every frame is parallel to the base at the zero pose (arm stretched
  forward along +x); A1 turns about +z, A2/A3/A5 about +y, A4/A6 about +x, and
  ``q_urdf = sign * q_kuka`` with the signs of ``KR270_R2700_OPW.joint_signs``.
- ``flange`` is the mounting face (z out of the face), ``tcp`` the tool centre point.
- A finger joint's value is the distance of its pad from the jaw centre line, so a jaw's
  opening is the sum of its two finger joints.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from planning.robots import (
    AUBO_I5_GEOMETRY,
    AUBO_I5_LIMITS,
    KR270_R2700_LIMITS,
    KR270_R2700_OPW,
)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Shape:
    """A box (``size`` = x, y, z extents) or a cylinder (``size`` = radius, length)."""

    kind: str
    size: tuple[float, ...]
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)

    def volume_m3(self) -> float:
        """Volume of the solid."""
        if self.kind == "box":
            return self.size[0] * self.size[1] * self.size[2]
        return math.pi * self.size[0] ** 2 * self.size[1]

    def inertia_own(self, mass_kg: float) -> np.ndarray:
        """Inertia tensor about the shape's centre, in the shape's own axes."""
        if self.kind == "box":
            x, y, z = self.size
            return np.diag([y * y + z * z, x * x + z * z, x * x + y * y]) * mass_kg / 12.0
        r, h = self.size
        side = mass_kg * (3.0 * r * r + h * h) / 12.0
        return np.diag([side, side, mass_kg * r * r / 2.0])


@dataclass(frozen=True)
class LinkSpec:
    """A rigid link: its mass spread uniformly over ``shapes`` (visual = collision)."""

    name: str
    mass_kg: float
    shapes: tuple[Shape, ...]
    rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)


@dataclass(frozen=True)
class JointSpec:
    """A joint from ``parent`` to ``child`` at ``xyz``/``rpy`` in the parent frame."""

    name: str
    kind: str  # revolute, continuous, prismatic, fixed
    parent: str
    child: str
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3 = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    velocity: float = 0.0


@dataclass(frozen=True)
class JawModel:
    """One jaw: two finger joints closing toward the centre line; opening limits (m)."""

    name: str
    finger_joints: tuple[str, str]
    finger_links: tuple[str, str]
    min_width_m: float
    max_width_m: float
    pads_per_finger: int


@dataclass(frozen=True)
class RobotModel:
    """A generated robot: URDF text plus the joint names a plant needs."""

    name: str
    urdf: str
    arm_joints: tuple[str, ...]
    joint_signs: tuple[int, ...]  # q_urdf = sign * q_controller
    flange_link: str
    tcp_link: str
    jaws: tuple[JawModel, ...] = ()
    extra_joints: tuple[str, ...] = field(default=())  # theta, slides, spindle

    def write(self, cache_dir: Path) -> Path:
        """Write the URDF into ``cache_dir`` under a content-hashed name; return the path."""
        digest = hashlib.sha256(self.urdf.encode()).hexdigest()[:12]
        cache_dir.mkdir(parents=True, exist_ok=True)
        path = cache_dir / f"{self.name}_{digest}.urdf"
        if not path.exists():
            tmp = path.with_suffix(".tmp")
            tmp.write_text(self.urdf)
            tmp.replace(path)
        return path


def _f(x: float) -> str:
    text = f"{x:.12g}"
    return "0" if text in ("-0", "0") else text


def _v(values: Sequence[float] | NDArray[np.float64]) -> str:
    return " ".join(_f(float(v)) for v in values)


def _rpy_matrix(rpy: Sequence[float]) -> NDArray[np.float64]:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return np.asarray(rz @ ry @ rx, dtype=np.float64)


def _inertial(link: LinkSpec) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass and inertia about it (link frame) of uniformly dense shapes."""
    vols = np.array([s.volume_m3() for s in link.shapes])
    masses = link.mass_kg * vols / vols.sum()
    centres = np.array([s.xyz for s in link.shapes], dtype=np.float64)
    com = (masses[:, None] * centres).sum(axis=0) / link.mass_kg
    inertia = np.zeros((3, 3))
    for shape, m, c in zip(link.shapes, masses, centres, strict=True):
        rot = _rpy_matrix(shape.rpy)
        d = c - com
        inertia += rot @ shape.inertia_own(float(m)) @ rot.T
        inertia += m * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return com, inertia


def _geometry_xml(shape: Shape) -> str:
    if shape.kind == "box":
        return f'<box size="{_v(shape.size)}"/>'
    return f'<cylinder radius="{_f(shape.size[0])}" length="{_f(shape.size[1])}"/>'


def _link_xml(link: LinkSpec) -> str:
    lines = [f'  <link name="{link.name}">']
    if link.mass_kg <= 0.0 or not link.shapes:
        # A frame without a body: pybullet would give a bare link 1 kg, so weigh 1 g.
        lines.append(
            '    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.001"/>'
            '<inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/></inertial>'
        )
    else:
        com, inertia = _inertial(link)
        lines += [
            "    <inertial>",
            f'      <origin xyz="{_v(com)}" rpy="0 0 0"/>',
            f'      <mass value="{_f(link.mass_kg)}"/>',
            f'      <inertia ixx="{_f(inertia[0, 0])}" ixy="{_f(inertia[0, 1])}" '
            f'ixz="{_f(inertia[0, 2])}" iyy="{_f(inertia[1, 1])}" '
            f'iyz="{_f(inertia[1, 2])}" izz="{_f(inertia[2, 2])}"/>',
            "    </inertial>",
        ]
    for shape in link.shapes:
        origin = f'<origin xyz="{_v(shape.xyz)}" rpy="{_v(shape.rpy)}"/>'
        geom = _geometry_xml(shape)
        lines += [
            f"    <visual>{origin}<geometry>{geom}</geometry>"
            f'<material name="{link.name}_mat"><color rgba="{_v(link.rgba)}"/></material>'
            "</visual>",
            f"    <collision>{origin}<geometry>{geom}</geometry></collision>",
        ]
    lines.append("  </link>")
    return "\n".join(lines)


def _joint_xml(joint: JointSpec) -> str:
    lines = [
        f'  <joint name="{joint.name}" type="{joint.kind}">',
        f'    <parent link="{joint.parent}"/>',
        f'    <child link="{joint.child}"/>',
        f'    <origin xyz="{_v(joint.xyz)}" rpy="{_v(joint.rpy)}"/>',
    ]
    if joint.kind != "fixed":
        lines.append(f'    <axis xyz="{_v(joint.axis)}"/>')
        lines.append(
            f'    <limit lower="{_f(joint.lower)}" upper="{_f(joint.upper)}" '
            f'effort="{_f(joint.effort)}" velocity="{_f(joint.velocity)}"/>'
        )
        lines.append('    <dynamics damping="0.0" friction="0.0"/>')
    lines.append("  </joint>")
    return "\n".join(lines)


def urdf_text(name: str, links: Sequence[LinkSpec], joints: Sequence[JointSpec]) -> str:
    """Serialise links and joints as a URDF document."""
    body = [_link_xml(link) for link in links] + [_joint_xml(j) for j in joints]
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n' + "\n".join(body) + "\n</robot>\n"


def segment(radius_m: float, end: Sequence[float], start: Sequence[float] = (0, 0, 0)) -> Shape:
    """A cylinder from ``start`` to ``end`` (link frame)."""
    a = np.asarray(start, dtype=np.float64)
    b = np.asarray(end, dtype=np.float64)
    d = b - a
    length = float(np.linalg.norm(d))
    u = d / length
    pitch = math.acos(max(-1.0, min(1.0, float(u[2]))))
    yaw = math.atan2(float(u[1]), float(u[0])) if math.hypot(u[0], u[1]) > 1e-12 else 0.0
    mid = (a + b) / 2.0
    return Shape(
        "cylinder",
        (radius_m, length),
        (float(mid[0]), float(mid[1]), float(mid[2])),
        (0.0, pitch, yaw),
    )


def _housing(radius_m: float, length_m: float, axis: str = "z") -> Shape:
    rpy = {"x": (0.0, math.pi / 2, 0.0), "y": (math.pi / 2, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}[axis]
    return Shape("cylinder", (radius_m, length_m), (0.0, 0.0, 0.0), rpy)


# --------------------------------------------------------------------------- end effectors

FINRAY_BODY_LENGTH_M = 0.08
FINRAY_FINGER_LENGTH_M = 0.09
FINRAY_TCP_DEPTH_M = FINRAY_BODY_LENGTH_M + 0.06  # between the fingertips' pads
FINRAY_MIN_WIDTH_M = 0.010
FINRAY_MAX_WIDTH_M = 0.120


def _jaw_fingers(
    prefix: str,
    parent: str,
    *,
    z_m: float,
    pad: Vec3,
    min_width_m: float,
    max_width_m: float,
    finger_mass_kg: float,
    effort_n: float,
    speed_m_s: float,
    pads_per_finger: int,
) -> tuple[list[LinkSpec], list[JointSpec], JawModel]:
    """Two fingers closing along ±y at height ``z_m``; ``pad`` = finger box size."""
    links: list[LinkSpec] = []
    joints: list[JointSpec] = []
    names: list[str] = []
    link_names: list[str] = []
    for side, sign in (("a", 1.0), ("b", -1.0)):
        link = f"{prefix}_finger_{side}"
        joint = f"{prefix}_finger_{side}_joint"
        shape = Shape("box", pad, (0.0, sign * pad[1] / 2.0, 0.0))
        links.append(LinkSpec(link, finger_mass_kg, (shape,), (0.2, 0.2, 0.25, 1.0)))
        joints.append(
            JointSpec(
                joint,
                "prismatic",
                parent,
                link,
                (0.0, 0.0, z_m),
                axis=(0.0, sign, 0.0),
                lower=min_width_m / 2.0,
                upper=max_width_m / 2.0,
                effort=effort_n,
                velocity=speed_m_s,
            )
        )
        names.append(joint)
        link_names.append(link)
    jaw = JawModel(
        prefix,
        (names[0], names[1]),
        (link_names[0], link_names[1]),
        min_width_m,
        max_width_m,
        pads_per_finger,
    )
    return links, joints, jaw


def finray_gripper(parent: str) -> tuple[list[LinkSpec], list[JointSpec], JawModel]:
    """The two-finger Fin Ray gripper (10–120 mm) on ``parent``; fingers along ±y.

    Each Fin Ray finger touches with two pads (paper 001: four contacts in all).
    """
    body = LinkSpec(
        "gripper_body",
        0.8,
        (Shape("box", (0.06, 0.14, FINRAY_BODY_LENGTH_M), (0.0, 0.0, FINRAY_BODY_LENGTH_M / 2)),),
        (0.3, 0.3, 0.3, 1.0),
    )
    fix = JointSpec("gripper_mount", "fixed", parent, "gripper_body")
    pad = (0.02, 0.012, FINRAY_FINGER_LENGTH_M)
    flinks, fjoints, jaw = _jaw_fingers(
        "finray",
        "gripper_body",
        z_m=FINRAY_BODY_LENGTH_M + FINRAY_FINGER_LENGTH_M / 2,
        pad=pad,
        min_width_m=FINRAY_MIN_WIDTH_M,
        max_width_m=FINRAY_MAX_WIDTH_M,
        finger_mass_kg=0.06,
        effort_n=60.0,
        speed_m_s=0.1,
        pads_per_finger=2,
    )
    tcp = LinkSpec("tcp", 0.0, ())
    tcp_joint = JointSpec(
        "tcp_joint", "fixed", "gripper_body", "tcp", (0.0, 0.0, FINRAY_TCP_DEPTH_M)
    )
    return [body, *flinks, tcp], [fix, *fjoints, tcp_joint], jaw


DUAL_AXIS_DEPTH_M = 0.55  # flange to the log axis
DUAL_RAIL_ABOVE_AXIS_M = 0.30
DUAL_SLIDE_MIN_M = 0.10  # each jaw's distance from the rail centre: L = 2 * slide
DUAL_SLIDE_MAX_M = 0.50
DUAL_JAW_MIN_WIDTH_M = 0.04
DUAL_JAW_MAX_WIDTH_M = 0.30
DUAL_THETA_LIMIT_RAD = math.pi / 2
DUAL_PAD_SIZE_M = (0.06, 0.03, 0.22)  # along the log, pad thickness, height


def dual_gripper(parent: str) -> tuple[list[LinkSpec], list[JointSpec], list[JawModel], list[str]]:
    """The rail-mounted dual gripper: θ about the log axis, two sliding jaws, each closing.

    The log axis is the x axis of ``dg_frame``, ``DUAL_AXIS_DEPTH_M`` along the flange z.
    """
    links = [
        LinkSpec(
            "dg_adapter",
            15.0,
            (Shape("box", (0.2, 0.2, 0.12), (0.0, 0.0, 0.06)),),
            (0.35, 0.35, 0.4, 1.0),
        ),
        LinkSpec(
            "dg_frame",
            45.0,
            (
                Shape("box", (1.2, 0.12, 0.08), (0.0, 0.0, DUAL_RAIL_ABOVE_AXIS_M)),
                Shape("box", (0.14, 0.14, 0.12), (0.0, 0.0, DUAL_RAIL_ABOVE_AXIS_M + 0.10)),
            ),
            (0.5, 0.5, 0.55, 1.0),
        ),
    ]
    # The gripper hangs from the flange: dg_frame's +z points back at the flange.
    joints = [
        JointSpec("dg_mount", "fixed", parent, "dg_adapter"),
        JointSpec(
            "dg_theta",
            "revolute",
            "dg_adapter",
            "dg_frame",
            (0.0, 0.0, DUAL_AXIS_DEPTH_M),
            (math.pi, 0.0, 0.0),
            axis=(1.0, 0.0, 0.0),
            lower=-DUAL_THETA_LIMIT_RAD,
            upper=DUAL_THETA_LIMIT_RAD,
            effort=2000.0,
            velocity=1.0,
        ),
    ]
    jaws: list[JawModel] = []
    extra = ["dg_theta"]
    for i, sign in ((1, -1.0), (2, 1.0)):
        carriage = f"dg_carriage_{i}"
        links.append(
            LinkSpec(
                carriage,
                6.0,
                (Shape("box", (0.08, 0.26, 0.12), (0.0, 0.0, 0.20)),),
                (0.45, 0.45, 0.5, 1.0),
            )
        )
        lo, hi = (
            (-DUAL_SLIDE_MAX_M, -DUAL_SLIDE_MIN_M)
            if sign < 0
            else (DUAL_SLIDE_MIN_M, DUAL_SLIDE_MAX_M)
        )
        joints.append(
            JointSpec(
                f"dg_slide_{i}",
                "prismatic",
                "dg_frame",
                carriage,
                axis=(1.0, 0.0, 0.0),
                lower=lo,
                upper=hi,
                effort=5000.0,
                velocity=0.2,
            )
        )
        extra.append(f"dg_slide_{i}")
        flinks, fjoints, jaw = _jaw_fingers(
            f"dg_jaw{i}",
            carriage,
            z_m=0.05,
            pad=DUAL_PAD_SIZE_M,
            min_width_m=DUAL_JAW_MIN_WIDTH_M,
            max_width_m=DUAL_JAW_MAX_WIDTH_M,
            finger_mass_kg=1.5,
            effort_n=3000.0,
            speed_m_s=0.1,
            pads_per_finger=1,
        )
        links += flinks
        joints += fjoints
        jaws.append(jaw)
    links.append(LinkSpec("tcp", 0.0, ()))
    joints.append(JointSpec("tcp_joint", "fixed", "dg_frame", "tcp"))
    return links, joints, jaws, extra


SPINDLE_BODY_LENGTH_M = 0.35
CUTTER_LENGTH_M = 0.08
CUTTER_RADIUS_M = 0.01
SPINDLE_SPEED_RPM = 18000.0


def spindle(parent: str) -> tuple[list[LinkSpec], list[JointSpec], list[str]]:
    """An 18,000 rpm spindle with a milling cutter; ``tcp`` at the cutter tip."""
    links = [
        LinkSpec(
            "spindle_body",
            25.0,
            (
                Shape(
                    "cylinder", (0.06, SPINDLE_BODY_LENGTH_M), (0.0, 0.0, SPINDLE_BODY_LENGTH_M / 2)
                ),
            ),
            (0.85, 0.85, 0.9, 1.0),
        ),
        LinkSpec(
            "cutter",
            0.2,
            (
                Shape(
                    "cylinder", (CUTTER_RADIUS_M, CUTTER_LENGTH_M), (0.0, 0.0, CUTTER_LENGTH_M / 2)
                ),
            ),
            (0.7, 0.6, 0.2, 1.0),
        ),
        LinkSpec("tcp", 0.0, ()),
    ]
    joints = [
        JointSpec("spindle_mount", "fixed", parent, "spindle_body"),
        JointSpec(
            "spindle_joint",
            "continuous",
            "spindle_body",
            "cutter",
            (0.0, 0.0, SPINDLE_BODY_LENGTH_M),
            effort=20.0,
            velocity=SPINDLE_SPEED_RPM * 2.0 * math.pi / 60.0,
        ),
        JointSpec("tcp_joint", "fixed", "cutter", "tcp", (0.0, 0.0, CUTTER_LENGTH_M)),
    ]
    return links, joints, ["spindle_joint"]


# --------------------------------------------------------------------------------- arms

AUBO_JOINTS = (
    "shoulder_joint",
    "upperArm_joint",
    "foreArm_joint",
    "wrist1_joint",
    "wrist2_joint",
    "wrist3_joint",
)
KUKA_JOINTS = ("a1", "a2", "a3", "a4", "a5", "a6")


def aubo_i5(with_gripper: bool = True) -> RobotModel:
    """AUBO i5 (vendor frame layout) with the Fin Ray gripper on its flange."""
    g = AUBO_I5_GEOMETRY
    lim = AUBO_I5_LIMITS
    pi, h = math.pi, math.pi / 2
    # Joint origins in the parent frame: (xyz, rpy), all axes local z.
    origins: list[tuple[Vec3, Vec3]] = [
        ((0.0, 0.0, g.d1_m), (0.0, 0.0, pi)),
        ((0.0, g.shoulder_offset_m, 0.0), (-h, -h, 0.0)),
        ((g.a2_m, 0.0, 0.0), (-pi, 0.0, 0.0)),
        ((g.a3_m, 0.0, 0.0), (pi, 0.0, h)),
        ((0.0, g.d4_m, 0.0), (-h, 0.0, 0.0)),
        ((0.0, -g.d5_m, 0.0), (h, 0.0, 0.0)),
    ]
    names = ["base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist1_link",
             "wrist2_link", "wrist3_link"]  # fmt: skip
    masses = [1.5, 5.05, 11.0, 3.0, 1.2, 1.2, 0.3]
    radius = [0.07, 0.065, 0.055, 0.045, 0.04, 0.04, 0.035]
    links: list[LinkSpec] = []
    for i, name in enumerate(names):
        # Each link: a housing around its joint axis and a segment to the next joint.
        if i == 0:
            shapes = [Shape("cylinder", (0.075, g.d1_m), (0.0, 0.0, g.d1_m / 2))]
        elif i < 6:
            shapes = [_housing(radius[i], 0.12 if i < 3 else 0.09)]
            shapes.append(segment(radius[i] * 0.8, origins[i][0]))
        else:
            shapes = [Shape("cylinder", (0.035, 0.02), (0.0, 0.0, -0.01))]
        links.append(LinkSpec(name, masses[i], tuple(shapes), (0.75, 0.78, 0.8, 1.0)))
    joints = [
        JointSpec(
            AUBO_JOINTS[i],
            "revolute",
            names[i],
            names[i + 1],
            origins[i][0],
            origins[i][1],
            lower=lim.lower_rad[i],
            upper=lim.upper_rad[i],
            effort=[150.0, 150.0, 150.0, 28.0, 28.0, 28.0][i],
            velocity=lim.max_speed_rad_s[i],
        )
        for i in range(6)
    ]
    links.append(LinkSpec("flange", 0.0, ()))
    joints.append(JointSpec("flange_joint", "fixed", "wrist3_link", "flange"))
    jaws: tuple[JawModel, ...] = ()
    tcp = "flange"
    if with_gripper:
        glinks, gjoints, jaw = finray_gripper("flange")
        links += glinks
        joints += gjoints
        jaws = (jaw,)
        tcp = "tcp"
    return RobotModel(
        "aubo_i5", urdf_text("aubo_i5", links, joints), AUBO_JOINTS, (1,) * 6, "flange", tcp, jaws
    )


def kr270_r2700(tool: str = "none", name: str = "kr270_r2700") -> RobotModel:
    """KUKA KR 270 R2700 (frames parallel to the base at zero) with ``tool``.

    ``tool``: ``"none"``, ``"dual_gripper"`` (KUKA #1) or ``"spindle"`` (KUKA #2).
    """
    p = KR270_R2700_OPW
    lim = KR270_R2700_LIMITS
    wrist_roll_m = 0.3  # where the A4 housing sits along the forearm
    chain: list[tuple[str, Vec3, Vec3]] = [  # joint, origin in parent, axis
        ("a1", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
        ("a2", (p.a1_m, p.b_m, p.c1_m), (0.0, 1.0, 0.0)),
        ("a3", (p.c2_m, 0.0, 0.0), (0.0, 1.0, 0.0)),
        ("a4", (wrist_roll_m, 0.0, -p.a2_m), (1.0, 0.0, 0.0)),
        ("a5", (p.c3_m - wrist_roll_m, 0.0, 0.0), (0.0, 1.0, 0.0)),
        ("a6", (p.c4_m, 0.0, 0.0), (1.0, 0.0, 0.0)),
    ]
    names = ["base_link", "link1", "link2", "link3", "link4", "link5", "link6"]
    masses = [400.0, 350.0, 220.0, 180.0, 60.0, 30.0, 5.0]
    shapes: list[tuple[Shape, ...]] = [
        (Shape("cylinder", (0.35, p.c1_m * 0.5), (0.0, 0.0, p.c1_m * 0.25)),),
        (
            Shape("cylinder", (0.3, p.c1_m * 0.5), (0.0, 0.0, p.c1_m * 0.75)),
            segment(0.16, (p.a1_m, 0.0, p.c1_m), (0.0, 0.0, p.c1_m * 0.75)),
        ),
        (_housing(0.22, 0.4, "y"), segment(0.15, (p.c2_m, 0.0, 0.0))),
        (
            _housing(0.18, 0.36, "y"),
            segment(0.14, (wrist_roll_m, 0.0, -p.a2_m), (0.0, 0.0, -p.a2_m)),
        ),
        (segment(0.12, (p.c3_m - wrist_roll_m - 0.12, 0.0, 0.0)),),
        (_housing(0.1, 0.22, "y"), segment(0.08, (p.c4_m - 0.02, 0.0, 0.0))),
        (Shape("cylinder", (0.08, 0.02), (-0.01, 0.0, 0.0), (0.0, math.pi / 2, 0.0)),),
    ]
    links = [
        LinkSpec(n, m, s, (1.0, 0.45, 0.0, 1.0))
        for n, m, s in zip(names, masses, shapes, strict=True)
    ]
    effort = [25000.0, 30000.0, 20000.0, 3000.0, 3000.0, 2000.0]
    joints = [
        JointSpec(
            j,
            "revolute",
            names[i],
            names[i + 1],
            xyz,
            axis=axis,
            # URDF limits in URDF sign: a negated joint swaps and negates its range.
            lower=min(p.joint_signs[i] * lim.lower_rad[i], p.joint_signs[i] * lim.upper_rad[i]),
            upper=max(p.joint_signs[i] * lim.lower_rad[i], p.joint_signs[i] * lim.upper_rad[i]),
            effort=effort[i],
            velocity=lim.max_speed_rad_s[i],
        )
        for i, (j, xyz, axis) in enumerate(chain)
    ]
    links.append(LinkSpec("flange", 0.0, ()))
    joints.append(
        JointSpec("flange_joint", "fixed", "link6", "flange", rpy=(0.0, math.pi / 2, 0.0))
    )
    jaws: list[JawModel] = []
    extra: list[str] = []
    tcp = "flange"
    if tool == "dual_gripper":
        tl, tj, jaws, extra = dual_gripper("flange")
    elif tool == "spindle":
        tl, tj, extra = spindle("flange")
    elif tool == "none":
        tl, tj = [], []
    else:
        raise ValueError(f"unknown KUKA tool {tool!r}")
    if tl:
        links += tl
        joints += tj
        tcp = "tcp"
    return RobotModel(
        name,
        urdf_text(name, links, joints),
        KUKA_JOINTS,
        p.joint_signs,
        "flange",
        tcp,
        tuple(jaws),
        tuple(extra),
    )
