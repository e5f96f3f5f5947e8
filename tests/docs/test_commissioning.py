"""docs/commissioning.md: every command of the guide is one of the steps checked here, and
each step, run with ``--sim`` against the emulators, succeeds."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import CELLCTL, ENV, REPO, SMALL_BUDGET

GUIDE = REPO / "docs" / "commissioning.md"

# The guide's commands, in its order. Each runs with --sim (and --json) in a copy of config/.
STEPS = (
    "cellctl selfcheck --config config/tool_sorting.toml",
    "cellctl device aubo status --config config/tool_sorting.toml",
    "cellctl device aubo move-joints --deg 10,-20,60,10,80,0 --speed-scale 0.1 "
    "--config config/tool_sorting.toml",
    "cellctl device finray open --width-mm 80 --config config/tool_sorting.toml",
    "cellctl device finray close --force-n 10 --config config/tool_sorting.toml",
    "cellctl device kuka_handling status --config config/log_milling.toml",
    "cellctl calibrate intrinsics --config config/tool_sorting.toml",
    "cellctl calibrate handeye --config config/tool_sorting.toml",
    "cellctl plan logs --config config/log_milling.toml --logs 1",
    "cellctl run --config config/tool_sorting.toml --max-jobs 1",
)  # fmt: skip


def _guide_commands() -> list[str]:
    """The ``cellctl`` lines of the guide's plain code blocks, in order."""
    blocks = re.findall(r"^```\n(.*?)^```", GUIDE.read_text(), re.S | re.M)
    return [ln.strip() for b in blocks for ln in b.splitlines() if ln.startswith("cellctl ")]


def test_every_command_of_the_guide_is_a_checked_step() -> None:
    """The guide's commands are exactly the steps below, in order; the README links it."""
    assert _guide_commands() == list(STEPS)
    readme = (REPO / "README.md").read_text()
    assert "(docs/commissioning.md)" in readme


def test_guide_covers_keys_robot_side_and_safety() -> None:
    """The guide names robot_host, the RSI configuration, the AUBO side and estop's limits."""
    text = GUIDE.read_text()
    for needle in ("robot_host", "<SENTYPE>ImFree</SENTYPE>", "AXISCORR", "AUBO controller",
                   "dialout", "is not an emergency stop", "safety chain"):  # fmt: skip
        assert needle in text


@pytest.fixture(scope="module")
def cell_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A working folder with a private copy of config/ (calibrate rewrites a file there)."""
    root = tmp_path_factory.mktemp("commission")
    shutil.copytree(REPO / "config", root / "config")
    logs = root / "config" / "log_milling.toml"
    logs.write_text(logs.read_text() + SMALL_BUDGET)
    return root


@pytest.mark.slow
@pytest.mark.parametrize("step", STEPS)
def test_step_runs_against_the_emulators(cell_dir: Path, step: str) -> None:
    """The step's command with ``--sim --json`` exits 0 and reports ok."""
    args = [*step.split()[1:], "--sim", "--json"]
    p = subprocess.run(
        [CELLCTL, *args], cwd=cell_dir, capture_output=True, text=True, timeout=300, env=ENV,
        check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    if "ok" in res:
        assert res["ok"] is True
    if step.startswith("cellctl run"):
        # The guide's run step works one job to its end and stops: that job is closed.
        # Whether its pick succeeds is the bench's to measure, not this guide's: the first
        # drill of the default scene carries near its grip's limit and, with the real-time
        # simulation's timing, slipped in the carry in 5 of the 13 runs whose outcome was
        # seen (2026-12-24).
        assert res["final_state"] == "Done"
        assert res["closed_this_run"] == 1
        assert res["done"] + res["skipped"] + res["failed"] == 1
