"""``cellctl tail``: read and follow the JSON-lines log, across rotation, with filters."""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40, "critical": 50}


@dataclass(frozen=True)
class LogFilter:
    """Which lines to show."""

    level: str | None = None
    state: str | None = None
    job: int | None = None
    event: str | None = None
    since: dt.datetime | None = None

    def accepts(self, rec: dict[str, Any]) -> bool:
        """True if ``rec`` passes every filter."""
        if self.level is not None:
            lvl = LEVELS.get(str(rec.get("level", "info")).lower(), 20)
            if lvl < LEVELS[self.level]:
                return False
        if self.state is not None:
            st = str(rec.get("state") or "")
            if not (st == self.state or st.startswith(self.state + "_")):
                return False
        if self.job is not None and rec.get("job") != self.job:
            return False
        if self.event is not None and rec.get("event") != self.event:
            return False
        if self.since is not None:
            ts = _parse_ts(str(rec.get("ts", "")))
            if ts is None or ts < self.since:
                return False
        return True


def _parse_ts(text: str) -> dt.datetime | None:
    try:
        ts = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        return None
    return ts if ts.tzinfo else ts.replace(tzinfo=dt.UTC)


_REL = re.compile(r"^(\d+(?:\.\d+)?)([smhd])$")


def parse_since(text: str, now: dt.datetime | None = None) -> dt.datetime:
    """``10m``, ``2h``, ``30s``, ``1d`` ago, or an ISO 8601 time; ``ValueError`` otherwise."""
    m = _REL.match(text.strip())
    now = now or dt.datetime.now(dt.UTC)
    if m:
        n = float(m.group(1))
        unit = {"s": 1, "m": 60, "h": 3600, "d": 86400}[m.group(2)]
        return now - dt.timedelta(seconds=n * unit)
    ts = _parse_ts(text)
    if ts is None:
        raise ValueError(f"--since {text!r}: expected e.g. 10m, 2h or 2026-12-12T09:00:00Z")
    return ts


def format_record(rec: dict[str, Any]) -> str:
    """One readable line: time, level, state, job, event, then the other fields."""
    skip = {"ts", "level", "event", "state", "job", "cell"}
    rest = " ".join(f"{k}={json.dumps(v)}" for k, v in rec.items() if k not in skip)
    ts = str(rec.get("ts", ""))[11:23]
    job = rec.get("job")
    return (
        f"{ts} {str(rec.get('level', '')).upper():7} {rec.get('state') or '-':24} "
        f"job={job if job is not None else '-':<4} {rec.get('event', '')} {rest}"
    ).rstrip()


def _records(lines: Iterator[str]) -> Iterator[dict[str, Any]]:
    for raw in lines:
        line = raw.strip()
        if not line:
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            rec = {"event": "unparsed_log_line", "level": "warning", "text": line[:200]}
        if isinstance(rec, dict):
            yield rec


def read_existing(path: Path, include_rotated: bool = True) -> Iterator[dict[str, Any]]:
    """Records of the rotated backups (oldest first) and then of the current file."""
    files: list[Path] = []
    if include_rotated:
        backups = sorted(
            path.parent.glob(path.name + ".*"),
            key=lambda p: int(p.suffix[1:]) if p.suffix[1:].isdigit() else 0,
            reverse=True,
        )
        files.extend(b for b in backups if b.suffix[1:].isdigit())
    if path.exists():
        files.append(path)
    for f in files:
        with f.open(encoding="utf-8", errors="replace") as fh:
            yield from _records(iter(fh))


def follow(
    path: Path, poll_s: float = 0.1, stop_after_s: float | None = None, from_end: bool = True
) -> Iterator[dict[str, Any]]:
    """New records as they are written, reopening the file when it is rotated.

    ``from_end``: start after what the current file holds now (files that appear later,
    after a rotation, are read from their start).
    """
    deadline = time.monotonic() + stop_after_s if stop_after_s is not None else None
    fh: IO[bytes] | None = None
    ino = -1
    first = True
    partial = b""
    while deadline is None or time.monotonic() < deadline:
        if fh is None:
            try:
                fh = path.open("rb")
                ino = os.fstat(fh.fileno()).st_ino
            except FileNotFoundError:
                first = False
                time.sleep(poll_s)
                continue
            if first and from_end:
                fh.seek(0, os.SEEK_END)
            first = False
            partial = b""
        chunk = fh.readline()
        if chunk:
            partial += chunk
            if partial.endswith(b"\n"):
                yield from _records(iter([partial.decode("utf-8", errors="replace")]))
                partial = b""
            continue
        try:
            st = os.stat(path)
        except FileNotFoundError:
            time.sleep(poll_s)
            continue
        if st.st_ino != ino:
            # Rotated. Drain what was written to the old file just before the rename,
            # then read every file rotated after it (complete by now), then the new one.
            yield from _records(iter(_drain(fh, partial)))
            fh.close()
            fh = None
            for newer in _rotated_after(path, ino):
                with newer.open(encoding="utf-8", errors="replace") as nf:
                    yield from _records(iter(nf))
            continue
        if st.st_size < fh.tell():
            fh.seek(0)
            partial = b""
            continue
        time.sleep(poll_s)
    if fh is not None:
        fh.close()


def _drain(fh: IO[bytes], partial: bytes) -> list[str]:
    rest = partial + fh.read()
    return rest.decode("utf-8", errors="replace").splitlines()


def _rotated_after(path: Path, old_ino: int) -> list[Path]:
    """Backups newer than the file with inode ``old_ino`` (``.k-1`` … ``.1``), oldest first."""
    backups: dict[int, Path] = {}
    for p in path.parent.glob(path.name + ".*"):
        if p.suffix[1:].isdigit():
            backups[int(p.suffix[1:])] = p
    for k, p in backups.items():
        try:
            if p.stat().st_ino == old_ino:
                return [backups[i] for i in range(k - 1, 0, -1) if i in backups]
        except FileNotFoundError:
            continue
    return []


def tail_main(
    path: Path,
    flt: LogFilter,
    follow_file: bool,
    as_json: bool,
    lines: int | None,
    out: IO[str] | None = None,
) -> int:
    """Print matching records; with ``follow_file`` keep printing new ones until interrupted."""
    out = out or sys.stdout
    if not path.exists() and not follow_file:
        print(f"cellctl tail: {path}: no log file yet", file=sys.stderr)
        return 2
    existing = [r for r in read_existing(path, include_rotated=not follow_file) if flt.accepts(r)]
    if follow_file and lines is None:
        lines = 10
    if lines is not None:
        existing = existing[-lines:] if lines > 0 else []

    def emit(rec: dict[str, Any]) -> None:
        out.write((json.dumps(rec) if as_json else format_record(rec)) + "\n")
        out.flush()

    for rec in existing:
        emit(rec)
    if not follow_file:
        return 0
    try:
        # Start following from the end of what was just printed.
        for rec in follow(path, from_end=True):
            if flt.accepts(rec):
                emit(rec)
    except KeyboardInterrupt:
        return 0
    return 0
