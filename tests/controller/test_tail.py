"""``cellctl tail`` follows a running controller across log rotation, and its filters work."""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import time
from pathlib import Path

import pytest
from conftest import CELLCTL, ENV
from ctlproc import start_controller

from controller.tail import LogFilter, parse_since, read_existing

SMALL_LOGS = '\n[logging]\nmax_bytes = 4000\nbackups = 100\nlevel = "info"\n'


def _all_records(log_dir: Path) -> list[dict[str, object]]:
    return list(read_existing(log_dir / "cellctl.jsonl"))


@pytest.mark.slow
def test_tail_follows_across_rotation(sock_dir: Path) -> None:
    """Every state_entered line written during a rotating run reaches ``tail -f``."""
    log_dir = sock_dir / "logs"
    log_dir.mkdir()
    (log_dir / "cellctl.jsonl").write_text("")
    tail = subprocess.Popen(
        [
            CELLCTL,
            "tail",
            "-f",
            "-n",
            "0",
            "--log-dir",
            str(log_dir),
            "--event",
            "state_entered",
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    time.sleep(1.0)  # let tail open the file before the controller writes
    ctl = start_controller(sock_dir, n_objects=8, motion_time_s=0.02, extra=SMALL_LOGS)
    _, err = ctl.communicate(timeout=120)
    assert ctl.returncode == 0, err
    time.sleep(1.5)
    tail.terminate()
    tail_out, tail_err = tail.communicate(timeout=10)
    rotated = sorted(log_dir.glob("cellctl.jsonl.*"))
    assert len(rotated) >= 3, "the run must have rotated the log several times"
    seen = [json.loads(line) for line in tail_out.splitlines() if line.strip()]
    assert seen, tail_err
    assert {r["event"] for r in seen} == {"state_entered"}
    written = [r for r in _all_records(log_dir) if r["event"] == "state_entered"]
    assert [r["ts"] for r in seen] == [r["ts"] for r in written]


def test_tail_filters(tmp_path: Path) -> None:
    """--level, --state (prefix), --job, --event and --since each select the right lines."""
    log = tmp_path / "cellctl.jsonl"
    recs = [
        {
            "ts": "2026-12-12T09:00:00Z",
            "level": "info",
            "event": "state_entered",
            "state": "Grasp_Close",
            "job": 1,
            "cell": "t",
        },
        {
            "ts": "2026-12-12T09:01:00Z",
            "level": "warning",
            "event": "fault_raised",
            "state": "Grasp_Lift",
            "job": 1,
            "cell": "t",
        },
        {
            "ts": "2026-12-12T09:02:00Z",
            "level": "info",
            "event": "state_entered",
            "state": "Perceive",
            "job": 2,
            "cell": "t",
        },
        {
            "ts": "2026-12-12T09:03:00Z",
            "level": "error",
            "event": "cell_failed",
            "state": "Failed",
            "job": None,
            "cell": "t",
        },
    ]
    log.write_text("".join(json.dumps(r) + "\n" for r in recs) + "not json\n")

    def run(*args: str) -> list[dict[str, object]]:
        p = subprocess.run(
            [CELLCTL, "tail", "--file", str(log), "--json", *args],
            capture_output=True,
            text=True,
            timeout=30,
            env=ENV,
            check=True,
        )
        return [json.loads(x) for x in p.stdout.splitlines()]

    assert [r["event"] for r in run("--level", "warning")] == [
        "fault_raised",
        "cell_failed",
        "unparsed_log_line",
    ]
    assert [r["state"] for r in run("--state", "Grasp")] == ["Grasp_Close", "Grasp_Lift"]
    assert [r["state"] for r in run("--state", "Grasp_Lift")] == ["Grasp_Lift"]
    assert [r["job"] for r in run("--job", "2")] == [2]
    assert len(run("--event", "state_entered")) == 2
    assert [r["event"] for r in run("--since", "2026-12-12T09:01:30Z")] == [
        "state_entered",
        "cell_failed",
    ]
    readable = subprocess.run(
        [CELLCTL, "tail", "--file", str(log), "--job", "1"],
        capture_output=True,
        text=True,
        timeout=30,
        env=ENV,
        check=True,
    )
    assert "Grasp_Close" in readable.stdout
    assert "fault_raised" in readable.stdout


def test_since_parsing() -> None:
    """Relative and absolute --since values parse; nonsense is a clear error."""
    now = dt.datetime(2026, 12, 12, 10, 0, tzinfo=dt.UTC)
    assert parse_since("10m", now) == now - dt.timedelta(minutes=10)
    assert parse_since("2h", now) == now - dt.timedelta(hours=2)
    assert parse_since("2026-12-12T09:00:00Z") == dt.datetime(2026, 12, 12, 9, tzinfo=dt.UTC)
    with pytest.raises(ValueError, match="expected"):
        parse_since("yesterday")
    assert LogFilter(level="warning").accepts({"level": "error"})
    assert not LogFilter(level="warning").accepts({"level": "info"})


def test_bad_since_exits_2(tmp_path: Path) -> None:
    """A bad --since is one line on stderr and exit status 2."""
    p = subprocess.run(
        [CELLCTL, "tail", "--file", str(tmp_path / "x"), "--since", "soon"],
        capture_output=True,
        text=True,
        timeout=30,
        env=ENV,
        check=False,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
