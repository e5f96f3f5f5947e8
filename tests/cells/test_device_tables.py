"""Every ``[devices.*]`` table is checked when it is read or when its device is built
(before anything connects or any emulator starts): unknown keys, wrong types and
impossible values name file, key and expectation; ``cellctl run`` on such a file exits 2
without a traceback."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import CELLCTL, ENV, REPO

from cells.devices import CellDevices
from common.errors import ConfigError
from controller.config import load_config
from controller.wiring import device_entries, robots_table

CAMERA = '[devices.camera]\nkind = "realsense"\nrole = "camera"\nwidth_px = 640\nheight_px = 480\n'
CASES = [
    ("camera_wrong_type", CAMERA.replace("width_px = 640", 'width_px = "abc"'),
     "devices.camera.width_px", "expected an integer"),
    ("camera_typo", CAMERA.replace("width_px", "widht_px"), "devices.camera.widht_px",
     "unknown key"),
    ("camera_mode", CAMERA.replace("height_px = 480", "height_px = 481"),
     "devices.camera.width_px", "a D435i mode"),
    ("camera_fps", CAMERA + "fps = 31\n", "devices.camera.fps", "one of"),
    ("camera_bool", CAMERA + "fps = true\n", "devices.camera.fps", "expected an integer"),
]  # fmt: skip


def _config_dir(tmp_path: Path, camera: str) -> Path:
    cfg_dir = tmp_path / "config"
    shutil.copytree(REPO / "config", cfg_dir)
    path = cfg_dir / "tool_sorting.toml"
    text = path.read_text()
    assert CAMERA in text
    path.write_text(text.replace(CAMERA, camera))
    return path


@pytest.mark.parametrize(("case", "camera", "key", "expected"), CASES, ids=[c[0] for c in CASES])
def test_bad_camera_table_is_a_config_error(
    tmp_path: Path, case: str, camera: str, key: str, expected: str
) -> None:
    """The RealSense table is validated like every other (it was ignored before)."""
    cfg = load_config(_config_dir(tmp_path, camera))
    with pytest.raises(ConfigError) as err:
        device_entries(cfg)
    assert err.value.key == key
    assert expected in err.value.expected
    assert err.value.file.endswith("tool_sorting.toml")


def test_the_shipped_camera_table_builds(tmp_path: Path) -> None:
    """The check above can pass: the shipped table builds its camera (nothing connects)."""
    cfg = load_config(_config_dir(tmp_path, CAMERA))
    devices = CellDevices(device_entries(cfg), robots_table(cfg))
    assert devices.camera().name == "camera"


def test_rsi_output_unknown_key(tmp_path: Path) -> None:
    """An output routed through RSI takes robot and element only."""
    cfg_dir = tmp_path / "config"
    shutil.copytree(REPO / "config", cfg_dir)
    path = cfg_dir / "log_milling.toml"
    path.write_text(
        path.read_text().replace('element = "spindle_on"', 'element = "spindle_on"\npin = 3')
    )
    cfg = load_config(path)
    with pytest.raises(ConfigError, match=r"devices\.spindle\.pin"):
        device_entries(cfg)


def test_cellctl_run_exits_2_on_a_bad_camera_table(tmp_path: Path) -> None:
    """The user sees one line with file and key, exit 2, no traceback."""
    path = _config_dir(tmp_path, CASES[0][1])
    proc = subprocess.run(
        [CELLCTL, "run", "--sim", "--config", str(path), "--run-dir", str(tmp_path / "run"),
         "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, timeout=120, env=ENV, check=False,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "devices.camera.width_px" in proc.stderr
    assert "tool_sorting.toml" in proc.stderr
    assert "Traceback" not in proc.stderr
