"""``cellctl sim urdf``: the robots and cells as URDF files with STL meshes that pybullet
loads, joint for joint the models the simulated world uses."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pybullet as pb
import pytest
from conftest import CELLCTL, ENV

from drivers.sim import urdf
from drivers.sim.urdf_export import export_robot


def _load(path: Path) -> tuple[int, int]:
    """(joints, links with a mesh visual) of a URDF loaded into a fresh DIRECT client."""
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
        n = pb.getNumJoints(body, physicsClientId=cid)
        shapes = pb.getVisualShapeData(body, physicsClientId=cid)
        meshes = sum(1 for s in shapes if s[2] == pb.GEOM_MESH)
        return n, meshes
    finally:
        pb.disconnect(cid)


@pytest.mark.parametrize(
    ("robot", "models"),
    [("aubo_i5", [urdf.aubo_i5()]), ("kr270", [urdf.kr270_r2700("dual_gripper", "kr270_gripper"),
                                               urdf.kr270_r2700("spindle", "kr270_spindle")])],
)  # fmt: skip
def test_exported_robots_and_cell_load_in_pybullet(
    tmp_path: Path, robot: str, models: list[urdf.RobotModel]
) -> None:
    """Every exported robot has the simulator's joints and mesh visuals; the cell loads too."""
    res = export_robot(robot, tmp_path)
    assert [p.stem for p in res.robots] == [m.name for m in models]
    for path, model in zip(res.robots, models, strict=True):
        n_joints, n_meshes = _load(path)
        assert n_joints == model.urdf.count("<joint ")
        assert n_meshes > 0
    assert all(m.exists() and m.stat().st_size > 0 for m in res.meshes)
    n_joints, n_meshes = _load(res.cell)
    n_bases = len(models)  # one mounting frame per robot, no geometry
    assert res.cell.read_text().count('_base">') == n_bases
    assert n_joints > 3
    assert n_meshes == n_joints - n_bases  # every piece of furniture has its mesh


def test_cli_sim_urdf_writes_files_and_reports_json(tmp_path: Path) -> None:
    """``cellctl sim urdf --robot aubo_i5 --out DIR --json`` lists what it wrote."""
    p = subprocess.run(
        [CELLCTL, "sim", "urdf", "--robot", "aubo_i5", "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=120, env=ENV, check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.splitlines()[-1])
    assert Path(res["cell"]).name == "tool_cell.urdf"
    assert res["meshes"] > 5
    bad = subprocess.run(
        [CELLCTL, "sim", "urdf", "--robot", "ur5", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=60, env=ENV, check=False,
    )  # fmt: skip
    assert bad.returncode == 2
