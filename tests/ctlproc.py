"""Start and stop real controller processes for tests."""

from __future__ import annotations

import contextlib
import json
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from conftest import CELLCTL, ENV, cell_toml


def start_controller(run_dir: Path, **cfg: Any) -> subprocess.Popen[str]:
    """Start ``cellctl run --sim`` on a fake cell in ``run_dir``; returns the process."""
    extra = cfg.pop("extra_args", [])
    cfg_path = run_dir / "cell.toml"
    if not cfg_path.exists():
        cfg_path.write_text(cell_toml(**cfg))
    return subprocess.Popen(
        [
            CELLCTL,
            "run",
            "--sim",
            "--config",
            str(cfg_path),
            "--run-dir",
            str(run_dir),
            "--log-dir",
            str(run_dir / "logs"),
            "--json",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )


@contextlib.contextmanager
def live_controller(run_dir: Path, **cfg: Any) -> Iterator[subprocess.Popen[str]]:
    """``start_controller`` whose process is killed on the way out if still running."""
    proc = start_controller(run_dir, **cfg)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def wait_for_socket(run_dir: Path, proc: subprocess.Popen[str], timeout_s: float = 30.0) -> None:
    """Wait until the controller's control socket accepts a status command."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(
                f"controller exited early: {proc.stderr.read() if proc.stderr else ''}"
            )
        if (run_dir / "control.sock").exists():
            try:
                ctl(run_dir, "status")
                return
            except AssertionError:
                pass
        time.sleep(0.05)
    raise AssertionError("control socket never came up")


def ctl(run_dir: Path, cmd: str) -> dict[str, Any]:
    """Run ``cellctl <cmd> --run-dir D --json`` and return the reply."""
    proc = subprocess.run(
        [CELLCTL, cmd, "--run-dir", str(run_dir), "--json"],
        capture_output=True,
        text=True,
        timeout=30,
        env=ENV,
        check=False,
    )
    if not proc.stdout.strip():
        raise AssertionError(f"{cmd}: no reply ({proc.stderr.strip()})")
    reply: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return reply


def wait_state(run_dir: Path, pred: Any, timeout_s: float = 20.0) -> dict[str, Any]:
    """Poll status until ``pred(status)`` holds."""
    deadline = time.monotonic() + timeout_s
    st: dict[str, Any] = {}
    while time.monotonic() < deadline:
        st = ctl(run_dir, "status")
        if pred(st):
            return st
        time.sleep(0.05)
    raise AssertionError(f"status never matched; last: {st}")
