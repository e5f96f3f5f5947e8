"""``cellctl calibrate``: simulated views, the views-directory path, and its user errors."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from controller.config import load_config
from perception.calibration import read_calibration_toml
from perception.synth_calibration import tool_cell_camera_truth

REPO = Path(__file__).resolve().parents[2]
SEED = 3


@pytest.fixture
def cell(tmp_path: Path) -> Path:
    """A private copy of config/ (the calibration file gets rewritten)."""
    shutil.copytree(REPO / "config", tmp_path / "config")
    return tmp_path / "config" / "tool_sorting.toml"


@pytest.fixture(scope="module")
def sim_views(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A views directory rendered once by ``calibrate intrinsics --sim``."""
    root = tmp_path_factory.mktemp("calib")
    shutil.copytree(REPO / "config", root / "config")
    views = root / "views"
    rc = main(
        [
            "calibrate",
            "intrinsics",
            "--config",
            str(root / "config" / "tool_sorting.toml"),
            "--sim",
            "--seed",
            str(SEED),
            "--views-dir",
            str(views),
        ]
    )
    assert rc == 0
    return views


def _calib_file(cell: Path) -> Path:
    return cell.parent / "calibration" / "tool_cell.toml"


def _err_line(capsys: pytest.CaptureFixture[str]) -> str:
    """The one error line on stderr (warning log lines, ``[warning  ] ...``, may precede it)."""
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if not ln.startswith("[")]
    assert len(lines) == 1, err
    return lines[0]


def test_sim_views_dir_has_images_poses_and_truth(sim_views: Path) -> None:
    """The sim writes the integrator's format: view_XX.png, poses.json of 4x4 lists, truth."""
    pngs = sorted(sim_views.glob("view_*.png"))
    poses = json.loads((sim_views / "poses.json").read_text())
    assert len(pngs) == 18
    assert sorted(poses) == [p.name for p in pngs]
    assert np.asarray(poses["view_00.png"]).shape == (4, 4)
    assert (sim_views / "sim_truth.json").is_file()


def test_intrinsics_then_handeye_recovers_the_sim_truth(
    cell: Path, sim_views: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Zhang then eye-to-hand on a views dir: sub-pixel RMS, T_base_cam within 3 mm."""
    args = ["--config", str(cell), "--views-dir", str(sim_views)]
    assert main(["calibrate", "intrinsics", *args]) == 0
    assert main(["calibrate", "handeye", *args, "--json"]) == 0
    out = capsys.readouterr().out
    assert "T_base_cam (m):" in out
    assert "reprojection error" in out
    result = json.loads(out.strip().splitlines()[-1])
    assert result["action"] == "handeye"
    load_config(cell)  # the rewritten include still loads
    cal = read_calibration_toml(_calib_file(cell))
    raw = tomllib.loads(_calib_file(cell).read_text())["calibration"]
    assert cal.reprojection_error_px < 0.5
    assert raw["hand_eye_reprojection_error_px"] < 0.5
    truth = tool_cell_camera_truth(SEED)
    assert np.linalg.norm(np.asarray(cal.T_base_cam)[:3, 3] - truth[:3, 3]) < 0.003
    assert abs(cal.intrinsics.fx_px - 616.0) < 5.0


def test_sim_handeye_reports_errors_against_the_truth(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``handeye --sim`` compares its T_base_cam with the simulated camera's true pose."""
    views = tmp_path / "v"
    base = ["--config", str(cell), "--sim", "--seed", "5", "--views-dir", str(views), "--json"]
    assert main(["calibrate", "intrinsics", *base]) == 0
    assert main(["calibrate", "handeye", *base]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["truth_errors"]["T_base_cam_translation_err_m"] < 0.003
    assert result["reprojection_error_px"] < 0.5


def test_too_few_views_is_one_line(
    cell: Path, sim_views: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A views dir with 14 views exits 2 with one line naming the 15 needed."""
    few = tmp_path / "few"
    few.mkdir()
    for p in sorted(sim_views.glob("view_*.png"))[:14]:
        shutil.copy(p, few / p.name)
    rc = main(["calibrate", "intrinsics", "--config", str(cell), "--views-dir", str(few)])
    assert rc == 2
    line = _err_line(capsys)
    assert "15" in line
    assert "found 14" in line


def test_missing_views_dir_and_missing_source_are_one_line(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """No such directory, or neither --views-dir nor --sim, exits 2 with one line."""
    rc = main(
        ["calibrate", "intrinsics", "--config", str(cell), "--views-dir", str(tmp_path / "x")]
    )
    assert rc == 2
    assert "--views-dir" in _err_line(capsys)
    assert main(["calibrate", "handeye", "--config", str(cell)]) == 2
    assert "--sim" in _err_line(capsys)


def _views_copy(sim_views: Path, dest: Path) -> Path:
    shutil.copytree(sim_views, dest)
    return dest


def test_poses_in_millimetres_are_refused(
    cell: Path, sim_views: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A flange pose with its translation in mm is named, one line, exit 2."""
    views = _views_copy(sim_views, tmp_path / "mm")
    poses = json.loads((views / "poses.json").read_text())
    T = np.asarray(poses["view_03.png"])
    T[:3, 3] *= 1000.0
    poses["view_03.png"] = T.tolist()
    (views / "poses.json").write_text(json.dumps(poses))
    rc = main(["calibrate", "handeye", "--config", str(cell), "--views-dir", str(views)])
    assert rc == 2
    line = _err_line(capsys)
    assert "view_03.png" in line
    assert "millimetres" in line


def test_handeye_needs_a_pose_per_view(
    cell: Path, sim_views: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without poses.json, or with a view's pose missing, hand-eye stops with one line."""
    views = _views_copy(sim_views, tmp_path / "np")
    poses = json.loads((views / "poses.json").read_text())
    del poses["view_07.png"]
    (views / "poses.json").write_text(json.dumps(poses))
    rc = main(["calibrate", "handeye", "--config", str(cell), "--views-dir", str(views)])
    assert rc == 2
    assert "view_07.png" in _err_line(capsys)
    (views / "poses.json").unlink()
    rc = main(["calibrate", "handeye", "--config", str(cell), "--views-dir", str(views)])
    assert rc == 2
    assert "poses.json" in _err_line(capsys)


def test_board_table_is_read_and_kept(cell: Path, sim_views: Path) -> None:
    """[calibration.board] is used (a wrong square size breaks the chain) and is kept."""
    f = _calib_file(cell)
    text = f.read_text()
    assert "square_m = 0.025" in text  # the shipped board table
    f.write_text(text.replace("square_m = 0.025", "square_m = 0.05"))
    args = ["calibrate", "handeye", "--config", str(cell), "--views-dir", str(sim_views)]
    assert main(args) == 0
    raw = tomllib.loads(f.read_text())["calibration"]
    assert raw["hand_eye_reprojection_error_px"] > 5.0
    f.write_text(f.read_text().replace("square_m = 0.05", "square_m = 0.025"))
    assert main(args) == 0
    raw = tomllib.loads(f.read_text())["calibration"]
    assert raw["board"] == {"squares_x": 10, "squares_y": 7, "square_m": 0.025, "margin_m": 0.02}
    assert raw["hand_eye_reprojection_error_px"] < 0.5


def test_bad_board_config_is_one_line(cell: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A symmetric board (both counts even) is a config error naming the table."""
    f = _calib_file(cell)
    f.write_text(f.read_text().replace("squares_y = 7", "squares_y = 8"))
    assert main(["calibrate", "intrinsics", "--config", str(cell), "--sim"]) == 2
    assert "calibration.board" in _err_line(capsys)


def test_out_writes_elsewhere(
    cell: Path, sim_views: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--out`` writes the result there and leaves the config's calibration file alone."""
    before = _calib_file(cell).read_text()
    out = tmp_path / "new_cal.toml"
    args = ["--config", str(cell), "--views-dir", str(sim_views), "--out", str(out)]
    assert main(["calibrate", "intrinsics", *args]) == 0
    assert _calib_file(cell).read_text() == before
    assert read_calibration_toml(out).reprojection_error_px < 0.5


def test_refuses_to_rewrite_a_cell_file(
    cell: Path, sim_views: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A [calibration] table inside the cell file itself is not rewritten (it holds more)."""
    inline = cell.parent / "inline.toml"
    text = cell.read_text().replace(', "calibration/tool_cell.toml"', "")
    inline.write_text(text + "\n" + _calib_file(cell).read_text().split("\n", 1)[1])
    load_config(inline)
    before = inline.read_text()
    rc = main(["calibrate", "intrinsics", "--config", str(inline), "--views-dir", str(sim_views)])
    assert rc == 2
    assert "--out" in _err_line(capsys)
    assert inline.read_text() == before


def test_sim_is_for_the_tool_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--sim`` on the log cell says to use a views directory instead."""
    shutil.copytree(REPO / "config", tmp_path / "config")
    cfg = tmp_path / "config" / "log_milling.toml"
    assert main(["calibrate", "intrinsics", "--config", str(cfg), "--sim"]) == 2
    assert "--views-dir" in _err_line(capsys)


def test_views_without_a_board_fail_with_one_line(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Fifteen images with no board in them: exit 1, one line saying how many were found."""
    import cv2

    views = tmp_path / "blank"
    views.mkdir()
    for i in range(15):
        cv2.imwrite(str(views / f"view_{i:02d}.png"), np.full((480, 640), 128, np.uint8))
    rc = main(["calibrate", "intrinsics", "--config", str(cell), "--views-dir", str(views)])
    assert rc == 1
    assert "found in 0 of 15 views" in _err_line(capsys)


def test_views_below_the_minimum_is_a_usage_error(
    cell: Path, sim_views: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--views 10`` is refused before anything runs: Zhang here needs 15."""
    args = ["calibrate", "intrinsics", "--config", str(cell), "--views-dir", str(sim_views)]
    assert main([*args, "--views", "10"]) == 2
    assert "--views" in _err_line(capsys)


def test_handeye_on_nominal_intrinsics_says_so(
    cell: Path, sim_views: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Hand-eye before any intrinsics calibration runs, and tells to calibrate K first."""
    args = ["calibrate", "handeye", "--config", str(cell), "--views-dir", str(sim_views)]
    assert main(args) == 0
    assert "K is nominal" in capsys.readouterr().out
