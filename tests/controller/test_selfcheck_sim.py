"""``cellctl selfcheck``: one row per device, emulated cells pass, missing hardware is one line."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from controller.commands_sim import format_table, run_selfcheck
from states.services import DeviceCheck

ROOT = Path(__file__).resolve().parents[2]


def _emulated(tmp_path: Path, name: str) -> Path:
    text = (ROOT / "config" / f"{name}.toml").read_text()
    text = re.sub(r'"(robots|calibration)/', lambda m: f'"{ROOT}/config/{m.group(1)}/', text)
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace('backend = "fakes"', 'backend = "emulated"'))
    return path


def _cellctl(*args: str) -> subprocess.CompletedProcess[str]:
    code = "import sys, controller.commands_sim; from controller.cli import main; "
    code += "sys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_table_has_one_aligned_row_per_device() -> None:
    """The table starts with the header and gives each device its result and detail."""
    text = format_table([DeviceCheck("aubo", True, "ready"), DeviceCheck("camera", False, "gone")])
    lines = text.splitlines()
    assert lines[0].split("|")[0].strip() == "device"
    assert lines[1].split("|")[1].strip() == "ok"
    assert lines[2].split("|")[1].strip() == "FAIL"
    assert lines[2].endswith("gone")


def test_real_cell_without_hardware_says_so_in_one_line_each(tmp_path: Path) -> None:
    """Without an arm, a serial port or a RealSense each device fails in one line, no
    traceback, and the exit status is 3 (a device unreachable)."""
    res = _cellctl("selfcheck", "--config", str(ROOT / "config" / "tool_sorting.toml"),
                   "--timeout-s", "2", "--log-dir", str(tmp_path))  # fmt: skip
    assert res.returncode == 3
    assert "Traceback" not in res.stdout + res.stderr
    rows = {ln.split("|")[0].strip(): ln for ln in res.stdout.splitlines() if "|" in ln}
    assert set(rows) == {"device", "aubo", "finray", "camera"}
    assert "no RealSense" in rows["camera"]
    assert "FAIL" in rows["camera"]
    assert "FAIL" in rows["aubo"]
    assert "FAIL" in rows["finray"]
    assert "/dev/ttyUSB0" in rows["finray"]
    assert "0 of 3 devices passed" in res.stdout


@pytest.mark.slow
def test_sim_tool_cell_passes(tmp_path: Path) -> None:
    """The emulated AUBO, Fin Ray gripper and camera all pass paper 001's S0."""
    rows, _ = run_selfcheck(_emulated(tmp_path, "tool_sorting"), True, 10.0, tmp_path)
    assert [r.device for r in rows] == ["aubo", "finray", "camera"]
    assert all(r.ok for r in rows), format_table(rows)
    assert "open-close ok" in rows[1].detail
    assert rows[2].detail.startswith("frame 640x480")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_sim_log_cell_passes(tmp_path: Path) -> None:
    """Both KUKAs over RSI, the rail gripper's three axes and the camera pass the self-check."""
    rows, _ = run_selfcheck(_emulated(tmp_path, "log_milling"), True, 20.0, tmp_path)
    assert [r.device for r in rows] == ["kuka_handling", "kuka_milling", "rail_gripper", "camera"]
    assert all(r.ok for r in rows), format_table(rows)
    assert rows[0].detail.startswith("ready")
