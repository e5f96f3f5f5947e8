"""What ``cellctl run`` shows a person on the console while the JSON log goes to its file.

One line per state change and one per job (started, done, skipped, failed), with the
time, the job and the state; coloured on a terminal (``ConsoleMode.COLOR``), plain when
piped, nothing with ``--quiet``. The lines come from the same structlog events the file
gets, through a logging handler that keeps only the events listed in ``SHOWN``, so the
console never says anything the log does not.
"""

from __future__ import annotations

import enum
import logging
import sys
import time
from typing import Any, TextIO


class ConsoleMode(enum.Enum):
    """How ``cellctl run`` talks to the console."""

    QUIET = "quiet"  # nothing but errors (and the summary without --quiet)
    PLAIN = "plain"  # one line per state change and per job, no colour
    COLOR = "color"  # the same, coloured (a terminal)


_GREEN, _YELLOW, _RED, _CYAN, _DIM, _RESET = (
    "\x1b[32m",
    "\x1b[33m",
    "\x1b[31m",
    "\x1b[36m",
    "\x1b[2m",
    "\x1b[0m",
)


def _job_line(ev: dict[str, Any]) -> tuple[str, str] | None:
    event = ev.get("event")
    job = ev.get("job_id", ev.get("job"))
    label = ev.get("label") or ev.get("job_label") or ""
    who = f"job {job} {label}".rstrip()
    if event == "job_started":
        return f"{who} started", _CYAN
    if event == "job_finished":
        status = str(ev.get("status", ""))
        cyc = ev.get("cycle_time_s")
        took = f" in {float(cyc):.1f} s" if isinstance(cyc, int | float) else ""
        color = _GREEN if status == "done" else _YELLOW if status == "skipped" else _RED
        return f"{who} {status}{took}", color
    return None


def format_event(ev: dict[str, Any]) -> tuple[str, str] | None:
    """The console line and its colour for one log event, or None for events not shown."""
    event = ev.get("event")
    if event == "state_entered":
        state = ev.get("state_path") or ev.get("state")
        job = ev.get("job")
        tail = f"  (job {job})" if job is not None else ""
        color = _RED if state in ("Failed", "EStop") else _DIM if state == "Paused" else ""
        return f"{state}{tail}", color
    if event == "fault_raised":
        return f"fault {ev.get('cause')}: {ev.get('detail', '')}".rstrip(": "), _YELLOW
    if event == "run_started":
        return f"run started ({ev.get('cell')})", _CYAN
    return _job_line(ev)


class ConsoleHandler(logging.Handler):
    """A logging handler that prints the events ``format_event`` shows, one line each."""

    def __init__(self, mode: ConsoleMode, stream: TextIO | None = None) -> None:
        super().__init__(logging.INFO)
        self.mode = mode
        self.stream = stream if stream is not None else sys.stdout

    def emit(self, record: logging.LogRecord) -> None:
        """Print the record's line if it is one of the shown events."""
        if self.mode is ConsoleMode.QUIET:
            return
        ev = record.msg
        if not isinstance(ev, dict):
            return
        line = format_event(ev)
        if line is None:
            return
        text, color = line
        stamp = time.strftime("%H:%M:%S", time.localtime(record.created))
        if self.mode is ConsoleMode.COLOR and color:
            text = f"{color}{text}{_RESET}"
        try:
            self.stream.write(f"{stamp}  {text}\n")
            self.stream.flush()
        except (OSError, ValueError):  # a closed pipe: the console is not the log
            pass
