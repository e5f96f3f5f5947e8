"""pause, resume, stop, estop, reset, skip and status through the socket of a real process."""

from __future__ import annotations

import json
import socket
import stat
import subprocess
import time
from pathlib import Path

import pytest
from conftest import CELLCTL, ENV
from ctlproc import ctl, start_controller, wait_for_socket, wait_state

from controller.control import COMMANDS, ControlServer, send_command
from controller.jobs import JobStore
from states.services import JobStatus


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

        # skip: the job it names is skipped. Each ``cellctl`` call is a process of its
        # own, so on a loaded machine the job seen in Plan may have ended before the skip
        # is asked (refused: no job) or taken (dropped, the next job is not skipped):
        # then it is asked again of the next job.
        skipped_id = _skip_one_job(sock_dir)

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
        assert [r.id for r in store.by_status(JobStatus.SKIPPED)] == [skipped_id]
        assert store.integrity_ok()
    assert not (sock_dir / "control.sock").exists()


def _skip_one_job(sock_dir: Path, tries: int = 5) -> int:
    """Ask ``skip`` of a job in Plan or Approach until one is skipped (no other job is
    skipped on the way); returns the id the reply named."""
    for _ in range(tries):
        st = wait_state(
            sock_dir, lambda s: s["job"] is not None and s["state"] in ("Plan", "Approach")
        )
        assert st["counts"]["skipped"] == 0
        reply = ctl(sock_dir, "skip")
        if not reply["ok"]:
            assert reply["detail"] == "no active job to skip"
            continue
        named = int(reply["detail"].rsplit(" ", 1)[1])
        after = wait_state(
            sock_dir, lambda s, n=named: s["counts"]["skipped"] == 1 or s["job"] not in (None, n)
        )
        if after["counts"]["skipped"] == 1:
            return named
    pytest.fail(f"no job was skipped in {tries} tries")


def test_commands_without_controller_are_one_line(tmp_path: Path) -> None:
    """With no controller running, ``cellctl status`` says so in one line and exits 3
    (the controller unreachable)."""
    proc = subprocess.run(
        [CELLCTL, "status", "--run-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=30,
        env=ENV,
        check=False,
    )
    assert proc.returncode == 3
    assert "no controller running" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_stale_socket_is_replaced(sock_dir: Path) -> None:
    """A socket file left by a killed controller does not block the next start."""
    (sock_dir / "control.sock").write_text("")
    proc = start_controller(sock_dir, n_objects=1)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1])["done"] == 1


def _connect(run_dir: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(run_dir / "control.sock"))
    return s


def test_estop_does_not_wait_behind_a_silent_client(sock_dir: Path) -> None:
    """Two clients hold connections without finishing a request (one silent, one
    trickling half a line); an ``estop`` from a third is answered while both still wait,
    and each of them gets its own 'deadline' answer afterwards."""
    seen: list[str] = []
    server = ControlServer(sock_dir, lambda cmd: seen.append(cmd) or {"ok": True}, 5.0)
    server.start()
    silent, trickle = _connect(sock_dir), _connect(sock_dir)
    try:
        trickle.sendall(b'{"cmd": "sta')
        assert send_command(sock_dir, "estop", timeout_s=4.0) == {"ok": True}
        assert seen == ["estop"]
        for waiting in (silent, trickle):  # not answered yet: their deadline has not come
            waiting.setblocking(False)
            with pytest.raises(BlockingIOError):
                waiting.recv(1)
        for waiting in (silent, trickle):
            waiting.setblocking(True)
            waiting.settimeout(10.0)
            reply = json.loads(waiting.makefile().readline())
            assert reply["ok"] is False
            assert "deadline" in reply["detail"]
    finally:
        silent.close()
        trickle.close()
        server.stop()
    assert seen == ["estop"]


def test_several_clients_are_served_at_once(sock_dir: Path) -> None:
    """Eight clients at once, each with its own answer; a ninth beyond the limit of
    clients is told so at once instead of queueing."""
    import threading

    gate = threading.Event()

    def slow(cmd: str) -> dict[str, object]:
        gate.wait(10.0)
        return {"ok": True, "detail": cmd}

    server = ControlServer(sock_dir, slow, 5.0, max_clients=8)
    server.start()
    conns = [_connect(sock_dir) for _ in range(8)]
    try:
        for i, c in enumerate(conns):
            c.sendall(json.dumps({"cmd": COMMANDS[i % len(COMMANDS)]}).encode() + b"\n")
        extra = _connect(sock_dir)
        extra.settimeout(5.0)
        assert "too many" in json.loads(extra.makefile().readline())["detail"]
        extra.close()
        gate.set()
        for i, c in enumerate(conns):
            c.settimeout(10.0)
            assert json.loads(c.makefile().readline())["detail"] == COMMANDS[i % len(COMMANDS)]
    finally:
        gate.set()
        for c in conns:
            c.close()
        server.stop()


def test_a_run_dir_too_deep_for_a_unix_socket_still_gets_one(tmp_path: Path) -> None:
    """A run dir whose control.sock path passes the Unix-socket limit gets its socket in
    the temporary folder under a name both ends compute from the run dir: status works."""
    from controller.control import socket_path

    deep = tmp_path / ("d" * 60) / ("e" * 60)
    deep.mkdir(parents=True)
    path = socket_path(deep)
    assert path.parent != deep
    assert path == socket_path(deep / ".." / deep.name)  # the same run dir, spelled otherwise
    server = ControlServer(deep, lambda cmd: {"ok": True, "state": "Perceive", "cmd": cmd})
    server.start()
    try:
        assert send_command(deep, "status")["state"] == "Perceive"
    finally:
        server.stop()
    assert not path.exists()
