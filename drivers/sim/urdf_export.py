"""``cellctl sim urdf``: the simulator's robots and cells as URDF files with meshes, for
the tools integrators already have (RViz, MoveIt, pybullet, Isaac).

The robot URDFs are the ones the simulated world loads (``drivers.sim.urdf``), with each
link's visual geometry written as an STL mesh beside them (``meshes/<robot>/<link>.stl``,
in the link's frame) and the primitive shapes kept for collision. A cell URDF places the
robots' bases and the furniture of the default layout (``drivers.sim.layout``) under one
``world`` link; the robots themselves are separate files, mounted at the base frames
the cell file names (``<robot>_base`` links).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from drivers.sim import urdf
from drivers.sim.layout import (
    BinSpec,
    BoxSpec,
    LogCellLayout,
    Pose,
    ToolCellLayout,
    default_log_cell,
    default_tool_cell,
)

ROBOTS = ("aubo_i5", "kr270")


@dataclass(frozen=True)
class UrdfExport:
    """What ``export_robot`` wrote: the URDF files (robots, then the cell) and the meshes."""

    robots: tuple[Path, ...]
    cell: Path
    meshes: tuple[Path, ...]


def _floats(text: str | None) -> tuple[float, ...]:
    return tuple(float(v) for v in (text or "").split())


def _vec3(text: str | None) -> tuple[float, float, float]:
    v = _floats(text) or (0.0, 0.0, 0.0)
    return (v[0], v[1], v[2])


def _visual_mesh(visual: ET.Element) -> trimesh.Trimesh | None:
    """The solid of one primitive ``<visual>`` (box or cylinder) in its link's frame."""
    geom = visual.find("geometry")
    if geom is None:
        return None
    box, cyl = geom.find("box"), geom.find("cylinder")
    if box is not None:
        mesh = trimesh.creation.box(extents=_floats(box.get("size")))
    elif cyl is not None:
        mesh = trimesh.creation.cylinder(
            radius=float(cyl.get("radius", "0")), height=float(cyl.get("length", "0")), sections=32
        )
    else:
        return None
    origin = visual.find("origin")
    xyz = _vec3(origin.get("xyz") if origin is not None else None)
    rpy = _vec3(origin.get("rpy") if origin is not None else None)
    mesh.apply_transform(Pose(xyz, rpy).matrix())
    solid: trimesh.Trimesh = mesh
    return solid


def _export(mesh: trimesh.Trimesh | trimesh.parent.Geometry, path: Path) -> None:
    mesh.export(path)


# Furniture and frames are static: mass 0 (pybullet's fixed body) with a token inertia.
_STATIC = (
    '    <inertial><mass value="0"/>'
    '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>\n'
)


def _models(robot: str) -> list[urdf.RobotModel]:
    if robot == "aubo_i5":
        return [urdf.aubo_i5()]
    return [
        urdf.kr270_r2700("dual_gripper", "kr270_gripper"),
        urdf.kr270_r2700("spindle", "kr270_spindle"),
    ]


def _with_meshes(model: urdf.RobotModel, out: Path) -> tuple[str, list[Path]]:
    """The model's URDF with one STL mesh visual per link in place of its primitive visuals
    (collision stays primitive: fast in every physics engine)."""
    root = ET.fromstring(model.urdf)
    written: list[Path] = []
    for link in root.findall("link"):
        visuals = link.findall("visual")
        solids = [m for m in (_visual_mesh(v) for v in visuals) if m is not None]
        if not solids:
            continue
        name = link.get("name", "")
        color = visuals[0].find("material/color")
        rgba = color.get("rgba", "0.8 0.8 0.8 1") if color is not None else "0.8 0.8 0.8 1"
        rel = Path("meshes") / model.name / f"{name}.stl"
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        _export(trimesh.util.concatenate(solids), out / rel)
        written.append(out / rel)
        for v in visuals:
            link.remove(v)
        visual = ET.Element("visual")
        ET.SubElement(visual, "origin", xyz="0 0 0", rpy="0 0 0")
        geom = ET.SubElement(visual, "geometry")
        ET.SubElement(geom, "mesh", filename=rel.as_posix(), scale="1 1 1")
        mat = ET.SubElement(visual, "material", name=f"{name}_mat")
        ET.SubElement(mat, "color", rgba=rgba)
        link.insert(1 if link.find("inertial") is not None else 0, visual)
    ET.indent(root, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n", written


def _box_link(
    name: str, size: Sequence[float], rgba: Sequence[float], out: Path, cell: str
) -> tuple[str, Path]:
    rel = Path("meshes") / cell / f"{name}.stl"
    (out / rel).parent.mkdir(parents=True, exist_ok=True)
    _export(trimesh.creation.box(extents=size), out / rel)
    s = " ".join(f"{v:.6g}" for v in size)
    c = " ".join(f"{v:.3f}" for v in rgba)
    text = (
        f'  <link name="{name}">\n{_STATIC}'
        f'    <visual><geometry><mesh filename="{rel.as_posix()}" scale="1 1 1"/></geometry>'
        f'<material name="{name}_mat"><color rgba="{c}"/></material></visual>\n'
        f'    <collision><geometry><box size="{s}"/></geometry></collision>\n'
        "  </link>"
    )
    return text, out / rel


def _fixed(name: str, parent: str, pose: Pose | NDArray[np.float64]) -> str:
    T = pose.matrix() if isinstance(pose, Pose) else pose
    xyz = " ".join(f"{v:.6g}" for v in T[:3, 3])
    R = T[:3, :3]
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return (
        f'  <joint name="{name}_joint" type="fixed"><parent link="{parent}"/>'
        f'<child link="{name}"/><origin xyz="{xyz}" rpy="{roll:.6g} {pitch:.6g} {yaw:.6g}"/>'
        "</joint>"
    )


def _bin_parts(b: BinSpec) -> list[tuple[str, tuple[float, float, float], NDArray[np.float64]]]:
    return [(f"bin_{b.class_name}_{part}", size, b.pose.matrix() @ Pose(xyz).matrix())
            for part, size, xyz in b.parts()]  # fmt: skip


def cell_urdf(layout: ToolCellLayout | LogCellLayout, out: Path) -> tuple[str, list[Path]]:
    """The cell's furniture and robot base frames under one ``world`` link."""
    cell = "tool_cell" if isinstance(layout, ToolCellLayout) else "log_cell"
    links = [f'  <link name="world">\n{_STATIC}  </link>']
    joints: list[str] = []
    meshes: list[Path] = []
    floor = BoxSpec("floor", (12.0, 12.0, 0.1), Pose((0.0, 0.0, layout.floor_z_m - 0.05)),
                    (0.3, 0.3, 0.3, 1.0))  # fmt: skip
    if isinstance(layout, ToolCellLayout):
        boxes = [floor, layout.table, layout.ballast_bed]
        if layout.bed_tray is not None:
            boxes += layout.bed_tray.walls()
        bases = {"aubo_i5_base": layout.robot_base}
    else:
        boxes = [floor, layout.infeed, layout.milling_station, layout.outfeed]
        bases = {
            "kr270_gripper_base": layout.gripper_robot_base,
            "kr270_spindle_base": layout.spindle_robot_base,
        }
    for spec in boxes:
        text, mesh = _box_link(spec.name, spec.size_m, spec.rgba, out, cell)
        links.append(text)
        meshes.append(mesh)
        joints.append(_fixed(spec.name, "world", spec.pose))
    if isinstance(layout, ToolCellLayout):
        for b in layout.bins:
            for name, size, T in _bin_parts(b):
                text, mesh = _box_link(name, size, (0.15, 0.35, 0.65, 1.0), out, cell)
                links.append(text)
                meshes.append(mesh)
                joints.append(_fixed(name, "world", T))
    for name, pose in bases.items():
        links.append(f'  <link name="{name}">\n{_STATIC}  </link>')
        joints.append(_fixed(name, "world", pose))
    body = "\n".join(links + joints)
    return f'<?xml version="1.0"?>\n<robot name="{cell}">\n{body}\n</robot>\n', meshes


def export_robot(robot: str, out: Path) -> UrdfExport:
    """Write ``robot``'s URDF(s) with meshes and its cell's URDF into ``out``."""
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; expected one of {', '.join(ROBOTS)}")
    out.mkdir(parents=True, exist_ok=True)
    robots: list[Path] = []
    meshes: list[Path] = []
    for model in _models(robot):
        text, written = _with_meshes(model, out)
        path = out / f"{model.name}.urdf"
        path.write_text(text, encoding="utf-8")
        robots.append(path)
        meshes += written
    layout = default_tool_cell() if robot == "aubo_i5" else default_log_cell()
    text, cell_meshes = cell_urdf(layout, out)
    cell = out / ("tool_cell.urdf" if robot == "aubo_i5" else "log_cell.urdf")
    cell.write_text(text, encoding="utf-8")
    return UrdfExport(tuple(robots), cell, tuple(meshes + cell_meshes))
