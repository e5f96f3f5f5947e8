"""One controller per run directory: the second one exits 2 and touches nothing."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from conftest import CELLCTL, ENV
from ctlproc import ctl, live_controller, wait_for_socket, wait_state

from common.errors import RunDirBusy
from controller.jobs import JobStore
from controller.rundir import LOCK_NAME, RunDirLock


def test_a_held_directory_is_refused_with_its_holder(tmp_path: Path) -> None:
    """flock conflicts between two opens even in one process; the message names the
    holder; once released the directory can be taken again."""
    first = RunDirLock(tmp_path, "cellctl run (first)").acquire()
    with pytest.raises(RunDirBusy) as err:
        RunDirLock(tmp_path, "cellctl run (second)").acquire()
    assert err.value.run_dir == tmp_path
    assert "cellctl run (first)" in err.value.holder
    assert "pid " in str(err.value)
    first.release()
    with RunDirLock(tmp_path) as again:
        assert again.held
    assert (tmp_path / LOCK_NAME).exists()  # an unlocked file blocks nobody


def _cellctl(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [CELLCTL, *argv], capture_output=True, text=True, timeout=60, env=ENV, check=False
    )


@pytest.mark.slow
def test_second_controller_exits_2_and_leaves_the_live_one_alone(sock_dir: Path) -> None:
    """A second ``cellctl run`` and a ``bench cell --rescore`` on a live run directory
    exit 2 with one clear line; the live controller's active job stays active and it
    books its jobs to the end."""
    with live_controller(sock_dir, n_objects=6, motion_time_s=0.25) as proc:
        wait_for_socket(sock_dir, proc)
        live = wait_state(sock_dir, lambda s: s["job"] is not None)
        assert ctl(sock_dir, "pause")["ok"]  # alive for the whole check, however slow
        wait_state(sock_dir, lambda s: s["state"] == "Paused")
        second = _cellctl(
            "run", "--sim", "--config", str(sock_dir / "cell.toml"),
            "--run-dir", str(sock_dir), "--log-dir", str(sock_dir / "logs2"),
        )  # fmt: skip
        assert second.returncode == 2, second.stderr
        assert "in use by another cellctl" in second.stderr
        assert "Traceback" not in second.stderr
        assert not (sock_dir / "logs2").exists()  # it stopped before touching anything
        rescore = _cellctl(
            "bench", "cell", "--cell", "tools", "--rescore", "--out", str(sock_dir), "--trials", "1"
        )
        assert rescore.returncode == 2, rescore.stderr
        assert "in use by another cellctl" in rescore.stderr
        with JobStore(sock_dir) as store:
            jobs = {j.id: j for j in store.all()}
        assert jobs[live["job"]].status in ("active", "done")  # not requeued under it
        assert all(j.attempts <= 1 for j in jobs.values())
        assert not [j for j in jobs.values() if j.last_fault]
        assert ctl(sock_dir, "status")["state"] not in ("Failed", "EStop")
        assert ctl(sock_dir, "resume")["ok"]
        out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["done"] == 6
    assert summary["failed"] == 0
    assert summary["skipped"] == 0
    assert summary["recovered_after_crash"] == 0
    with JobStore(sock_dir) as store:
        assert store.counts()["active"] == 0
        assert store.integrity_ok()


def test_a_killed_controller_leaves_no_stale_lock(sock_dir: Path) -> None:
    """The kernel drops the lock with its process: the next run takes the directory."""
    with live_controller(sock_dir, n_objects=40, motion_time_s=0.25) as proc:
        wait_for_socket(sock_dir, proc)
    with RunDirLock(sock_dir) as lock:
        assert lock.held


def test_a_forked_child_does_not_keep_the_lock(tmp_path: Path) -> None:
    """A child forked while the lock is held (a driver's helper) holds no reference to
    it: once the parent releases, the directory is free though the child still lives."""
    import os
    import signal

    lock = RunDirLock(tmp_path).acquire()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child waits until killed
        os.close(r)
        os.write(w, b"x")
        signal.pause()
        os._exit(0)
    os.close(w)
    try:
        assert os.read(r, 1) == b"x"
        lock.release()
        with RunDirLock(tmp_path) as again:
            assert again.held
    finally:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        os.close(r)
