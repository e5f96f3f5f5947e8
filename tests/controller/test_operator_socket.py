"""pause, resume, stop, estop, reset, skip and status through the socket of a real process."""

from __future__ import annotations

import json
import stat
import subprocess
import time
from pathlib import Path

import pytest
from conftest import CELLCTL, ENV
from ctlproc import ctl, start_controller, wait_for_socket, wait_state

from controller.jobs import JobStore


@pytest.mark.slow
def test_operator_commands_on_a_running_controller(sock_dir: Path) -> None:
    """Each operator command has its documented effect on a live controller process."""
    proc = start_controller(sock_dir, n_objects=40, motion_time_s=0.25)
    try:
        wait_for_socket(sock_dir, proc)
        sock = sock_dir / "control.sock"
        assert stat.S_IMODE(sock.stat().st_mode) == 0o600

        st = ctl(sock_dir, "status")
        assert {"state", "job", "counts", "uptime_s", "last_fault", "cell"} <= set(st)

        # pause: the machine holds in Paused and makes no progress.
        wait_state(sock_dir, lambda s: s["job"] is not None)
        assert ctl(sock_dir, "pause")["ok"]
        paused = wait_state(sock_dir, lambda s: s["state"] == "Paused")
        time.sleep(0.6)
        again = ctl(sock_dir, "status")
        assert again["state"] == "Paused"
        assert again["counts"] == paused["counts"]

        # resume: it goes on.
        assert ctl(sock_dir, "resume")["ok"]
        wait_state(sock_dir, lambda s: s["state"] != "Paused")

        # skip: the current job is skipped.
        wait_state(sock_dir, lambda s: s["job"] is not None and s["state"] in ("Plan", "Approach"))
        assert ctl(sock_dir, "skip")["ok"]
        wait_state(sock_dir, lambda s: s["counts"]["skipped"] == 1)

        # estop: EStop until reset; other commands cannot leave it.
        assert ctl(sock_dir, "estop")["ok"]
        wait_state(sock_dir, lambda s: s["state"] == "EStop")
        assert not ctl(sock_dir, "pause")["ok"]
        ctl(sock_dir, "resume")
        time.sleep(0.5)
        assert ctl(sock_dir, "status")["state"] == "EStop"
        assert ctl(sock_dir, "reset")["ok"]
        wait_state(sock_dir, lambda s: s["state"] not in ("EStop", "SelfCheck"))

        # reset outside EStop/Failed is refused.
        assert not ctl(sock_dir, "reset")["ok"]

        # stop: the current job finishes, then Done and the process exits.
        wait_state(sock_dir, lambda s: s["job"] is not None)
        assert ctl(sock_dir, "stop")["ok"]
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["final_state"] == "Done"
    assert summary["skipped"] == 1
    assert summary["pending"] == 0
    assert summary["visits"]["Paused"] == 1
    assert summary["visits"]["EStop"] == 1
    with JobStore(sock_dir) as store:
        assert store.counts()["active"] == 0
        assert store.integrity_ok()
    assert not (sock_dir / "control.sock").exists()


def test_commands_without_controller_are_one_line(tmp_path: Path) -> None:
    """With no controller running, ``cellctl status`` says so in one line and exits 1."""
    proc = subprocess.run(
        [CELLCTL, "status", "--run-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=30,
        env=ENV,
        check=False,
    )
    assert proc.returncode == 1
    assert "no controller running" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_stale_socket_is_replaced(sock_dir: Path) -> None:
    """A socket file left by a killed controller does not block the next start."""
    (sock_dir / "control.sock").write_text("")
    proc = start_controller(sock_dir, n_objects=1)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1])["done"] == 1
