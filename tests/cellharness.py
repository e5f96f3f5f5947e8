"""Run a fake-backed cell in-process with hooks, for state-machine tests."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from conftest import cell_toml, run_with_deadline

from controller.config import load_config
from controller.machine import CellMachine
from controller.runner import RunOptions, RunSummary, run_cell
from controller.wiring import Wiring
from states.faults import Fault


@dataclass
class CellRun:
    """What one in-process run left behind."""

    summary: RunSummary
    machine: CellMachine
    wiring: Wiring
    run_dir: Path


def run_fake_cell(
    hook: Callable[[CellMachine, str], Fault | None] | None = None,
    max_jobs: int | None = None,
    setup: Callable[[CellMachine, Wiring], None] | None = None,
    timeout_s: float = 60.0,
    keep_dir: Path | None = None,
    **cfg: Any,
) -> CellRun:
    """Run a fake cell to ``Done``/``Failed``; ``hook(machine, path)`` runs before each step."""
    run_dir = keep_dir or Path(tempfile.mkdtemp(prefix="cc-", dir="/tmp"))
    cfg_path = run_dir / "cell.toml"
    cfg_path.write_text(cell_toml(**cfg))
    config = load_config(cfg_path)
    box: dict[str, Any] = {}

    def on_machine(machine: CellMachine, wiring: Wiring) -> None:
        box["machine"], box["wiring"] = machine, wiring
        if hook is not None:
            machine.before_step = lambda path: hook(machine, path)
        if setup is not None:
            setup(machine, wiring)

    opts = RunOptions(run_dir=run_dir, sim=True, max_jobs=max_jobs, log_dir=run_dir / "logs")
    try:
        summary = run_with_deadline(
            lambda: run_cell(config, opts, on_machine=on_machine), timeout_s
        )
    finally:
        if keep_dir is None:
            shutil.rmtree(run_dir, ignore_errors=True)
    assert isinstance(summary, RunSummary)
    return CellRun(summary, box["machine"], box["wiring"], run_dir)
