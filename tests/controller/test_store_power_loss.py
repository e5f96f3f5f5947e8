"""SIGKILL a process in the middle of its job-store writes, 200 times: the store always
opens, passes ``PRAGMA integrity_check`` and holds every job whose commit was reported."""

from __future__ import annotations

import os
import random
import select
import signal
import time
from pathlib import Path

import pytest

from controller.jobs import JobStore
from states.services import JobStatus

KILLS = 200
ALLOWED = {  # what a job reported at a step may be found as (recovery: active → pending)
    "added": {"pending", "active", "done"},
    "active": {"active", "pending", "done"},
    "done": {"done"},
}


def _writer(run_dir: Path, fd: int) -> None:
    """The forked child: add, activate, finish, each its own transaction, as fast as it
    can; after each commit one line on ``fd`` (so the parent knows what must survive)."""
    store = JobStore(run_dir).open()
    store.recover_after_crash()
    os.write(fd, b"ready\n")
    n = 0
    while True:
        j = store.add("tools", f"wrench-{n}", f"k{n}", {"x_m": n * 0.001})
        os.write(fd, f"added {j.id}\n".encode())
        store.activate(j.id)
        os.write(fd, f"active {j.id}\n".encode())
        store.finish(j.id, JobStatus.DONE, cycle_time_s=1.0, result={"pad": "x" * 2000})
        os.write(fd, f"done {j.id}\n".encode())
        n += 1


def _read(fd: int, until: float, stop_at: bytes = b"") -> bytes:
    """What the writer writes until ``until`` (or until ``stop_at`` has come)."""
    out = b""
    while time.monotonic() < until and not (stop_at and stop_at in out):
        ready, _, _ = select.select([fd], [], [], max(until - time.monotonic(), 0))
        if not ready:
            break
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        out += chunk
    return out


def _spawn(run_dir: Path) -> tuple[int, int]:
    """Fork a writer (the parent has everything imported: a start costs milliseconds)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never returns into pytest
        try:
            os.close(r)
            _writer(run_dir, w)
        finally:
            os._exit(1)
    os.close(w)
    return pid, r


@pytest.mark.slow
def test_sigkill_during_store_writes_never_loses_a_commit(tmp_path: Path) -> None:
    """200 kills at random moments of a writer's transactions (after it has started
    writing): every reported commit is there afterwards, with its status or a later one."""
    seed = random.SystemRandom().randrange(2**32)  # new moments each run
    print(f"power-loss seed {seed}")
    rng = random.Random(seed)
    committed: dict[int, str] = {}
    for _ in range(KILLS):
        pid, fd = _spawn(tmp_path)
        out = _read(fd, time.monotonic() + 30.0, stop_at=b"ready\n")
        assert b"ready\n" in out, "the writer did not start"
        out += _read(fd, time.monotonic() + rng.uniform(0.0, 0.03))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        out += _read(fd, time.monotonic() + 5.0)  # written before the kill
        os.close(fd)
        for line in out.decode().split("\n")[:-1]:  # whole lines only: each after a commit
            what, _, jid = line.partition(" ")
            if what in ALLOWED:
                committed[int(jid)] = what
        with JobStore(tmp_path) as store:
            assert store.integrity_ok()
            status = {j.id: str(j.status) for j in store.all()}
        for jid, what in committed.items():
            assert jid in status, f"job {jid} was committed ({what}) and is gone"
            assert status[jid] in ALLOWED[what], (jid, what, status[jid])
    assert len(committed) > KILLS  # the kills did land among writes
