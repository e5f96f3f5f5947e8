"""Tests for the scene files of drivers.sim.scene_io."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.sim.scene_io import boxes_from_mask, sim_scene_main, write_scene
from drivers.sim.textures import Ballast, Lighting
from drivers.sim.tools import generate_tool


@pytest.fixture(scope="module")
def tools_b(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """The files of tools scene B, seed 7, written once for the module."""
    return write_scene("tools", "B", 7, tmp_path_factory.mktemp("b7"))


def test_same_seed_gives_byte_identical_files(tools_b: list[Path], tmp_path: Path) -> None:
    """Writing the same scene again gives the same five files, byte for byte."""
    again = write_scene("tools", "B", 7, tmp_path)
    assert [p.name for p in again] == [p.name for p in tools_b]
    for a, b in zip(tools_b, again, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name
    other = write_scene("tools", "B", 8, tmp_path)
    assert other[0].read_bytes() != tools_b[0].read_bytes()


def test_files_decode_to_the_documented_formats(tools_b: list[Path]) -> None:
    """RGB 8-bit, depth 16-bit mm, instances 16-bit, classes 8-bit, all one size."""
    by = {p.name.rsplit("_", 1)[1]: p for p in tools_b}
    assert set(by) == {"rgb.png", "depth.png", "instance.png", "class.png", "scene.json"}
    rgb = cv2.imread(str(by["rgb.png"]), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(by["depth.png"]), cv2.IMREAD_UNCHANGED)
    inst = cv2.imread(str(by["instance.png"]), cv2.IMREAD_UNCHANGED)
    cls = cv2.imread(str(by["class.png"]), cv2.IMREAD_UNCHANGED)
    assert rgb.shape == (480, 640, 3)
    assert rgb.dtype == np.uint8
    assert depth.dtype == np.uint16
    assert inst.dtype == np.uint16
    assert cls.dtype == np.uint8
    valid = depth[depth > 0]
    assert 600 < np.percentile(valid, 1) < np.percentile(valid, 99) < 1000  # mm
    doc = json.loads(by["scene.json"].read_text())
    assert doc["intrinsics"]["width_px"] == 640
    assert doc["depth_scale_m_per_unit"] == 0.001
    assert np.asarray(doc["T_base_cam"]).shape == (4, 4)
    for o in doc["objects"]:
        if o["kind"] == "tool" and o["visible_px"] > 0:
            assert np.all(cls[inst == o["instance_id"]] == o["class_id"] + 1)


def test_boxes_match_the_instance_masks_and_the_projected_tools(tools_b: list[Path]) -> None:
    """Each JSON box is its mask's extent and lies inside the projection of the posed tool."""
    by = {p.name.rsplit("_", 1)[1]: p for p in tools_b}
    inst = cv2.imread(str(by["instance.png"]), cv2.IMREAD_UNCHANGED).astype(np.int32)
    doc = json.loads(by["scene.json"].read_text())
    boxes = boxes_from_mask(inst)
    targets = {o["instance_id"] for o in doc["objects"] if o["kind"] in ("tool", "log")}
    assert set(boxes) <= targets  # stones and clutter are background in the masks
    K = doc["intrinsics"]
    T_cam_base = np.linalg.inv(np.asarray(doc["T_base_cam"]))
    tools = [o for o in doc["objects"] if o["kind"] == "tool"]
    assert len(tools) >= 5
    for o in tools:
        if o["box_xyxy_px"] is None:
            continue
        assert tuple(o["box_xyxy_px"]) == boxes[o["instance_id"]][:4]
        v = np.asarray(generate_tool(o["class_name"], o["seed"]).mesh.vertices)
        T = T_cam_base @ np.asarray(o["T_base_obj"])
        p = v @ T[:3, :3].T + T[:3, 3]
        u = K["fx_px"] * p[:, 0] / p[:, 2] + K["cx_px"]
        w = K["fy_px"] * p[:, 1] / p[:, 2] + K["cy_px"]
        x0, y0, x1, y1 = o["box_xyxy_px"]
        assert x0 >= np.floor(u.min()) - 2
        assert y0 >= np.floor(w.min()) - 2
        assert x1 <= np.ceil(u.max()) + 3
        assert y1 <= np.ceil(w.max()) + 3


def test_scenario_b_boxes_overlap(tools_b: list[Path]) -> None:
    """Cluttered scene B has tools whose boxes overlap (partial occlusion)."""
    doc = json.loads(next(p for p in tools_b if p.suffix == ".json").read_text())
    boxes = [o["box_xyxy_px"] for o in doc["objects"] if o.get("box_xyxy_px")]
    overlaps = 0
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            if min(a[2], b[2]) > max(a[0], b[0]) and min(a[3], b[3]) > max(a[1], b[1]):
                overlaps += 1
    assert overlaps >= 1
    occ = [o["occlusion"] for o in doc["objects"] if o.get("occlusion") is not None]
    assert all(0.0 <= x <= 1.0 for x in occ)
    assert max(occ) > 0.1  # some tool is partly hidden by another


def test_conditions_and_resolution_are_recorded(tmp_path: Path) -> None:
    """Given conditions and a resolution show up in the files and the JSON."""
    paths = write_scene("tools", "A", 3, tmp_path, (848, 480), ballast=Ballast.WET_OTHER,
                        lighting=Lighting.SHADOW)  # fmt: skip
    doc = json.loads(paths[-1].read_text())
    assert (doc["ballast"], doc["lighting"], doc["scenario"]) == ("wet_other", "shadow", "A")
    assert doc["intrinsics"]["width_px"] == 848
    tools = [o for o in doc["objects"] if o["kind"] == "tool" and o["visible_px"] > 0]
    assert tools
    assert all(o["occlusion"] < 0.02 for o in tools)  # scenario A: nothing hides a tool
    rgb = cv2.imread(str(paths[0]), cv2.IMREAD_UNCHANGED)
    assert rgb.shape == (480, 848, 3)


def test_log_scene_files(tmp_path: Path) -> None:
    """A log scene writes the same five files with one instance per visible log."""
    pytest.importorskip("drivers.sim.logs")
    paths = write_scene("logs", "B", 2, tmp_path)
    doc = json.loads(paths[-1].read_text())
    logs = [o for o in doc["objects"] if o["kind"] == "log"]
    assert 1 <= len(logs) <= 4
    assert all(o["class_id"] == 0 and o["visible_px"] > 100 for o in logs)


def test_sim_scene_main_writes_and_rejects_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The CLI entry prints the written paths and returns 0; bad input returns 2."""
    assert sim_scene_main("tools", "A", 1, tmp_path) == 0
    lines = capsys.readouterr().out.splitlines()  # structlog's default also prints here
    out = [ln for ln in lines if ln.startswith(str(tmp_path))]
    assert len(out) == 5
    assert all(Path(p).exists() for p in out)
    assert sim_scene_main("bricks", "A", 1, tmp_path) == 2
    assert sim_scene_main("tools", "C", 1, tmp_path) == 2
    assert "scenario" in capsys.readouterr().err


def test_sim_scene_main_rejects_an_unsupported_resolution(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A resolution the D435 does not offer is a config error, reported with exit code 2."""
    assert sim_scene_main("tools", "A", 1, tmp_path, (800, 600)) == 2
    assert "resolution" in capsys.readouterr().err
