"""``cellctl device``: one device driven by itself against the simulated cell's emulators."""

from __future__ import annotations

import subprocess

import pytest
from conftest import CELLCTL, ENV, REPO


def _device(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [CELLCTL, "device", *args, "--config", str(REPO / "config/tool_sorting.toml")],
        capture_output=True,
        text=True,
        timeout=180,
        env=ENV,
        check=False,
    )


@pytest.mark.slow
def test_move_joints_reaches_the_target_and_prints_the_joints() -> None:
    """move-joints on the AUBO through its emulator ends at the commanded angles."""
    p = _device("aubo", "move-joints", "--deg", "10,-20,60,10,80,0", "--sim")
    assert p.returncode == 0, p.stderr
    line = next(x for x in p.stdout.splitlines() if x.startswith("joints_deg:"))
    got = [float(v) for v in line.split(":", 1)[1].split(",")]
    assert got == pytest.approx([10, -20, 60, 10, 80, 0], abs=0.2)


@pytest.mark.slow
def test_gripper_status_and_open() -> None:
    """The Fin Ray gripper answers status and opens over its Modbus line."""
    p = _device("finray", "open", "--width-mm", "80", "--sim")
    assert p.returncode == 0, p.stderr
    assert "width_mm=80" in p.stdout or "width_mm=79" in p.stdout


def test_unknown_device_and_bad_angles_are_one_line() -> None:
    """An unknown device name or malformed --deg exits 2 with one line and no traceback."""
    p = _device("nope", "status")
    assert p.returncode == 2
    assert "devices.nope" in p.stderr
    assert "Traceback" not in p.stderr
    p = _device("aubo", "move-joints", "--deg", "1,2,3")
    assert p.returncode == 2
    assert "six angles" in p.stderr
