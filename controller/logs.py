"""structlog configuration, done once here and nowhere else.

Every line is JSON with ``ts`` (UTC ISO 8601), ``level``, ``event``, ``cell``, ``state``
(full path) and ``job``. The cell context is read from ``CONTEXT`` by a processor, so
lines logged from driver threads carry the machine's current state too. Files rotate by
size; on a terminal a readable console rendering goes to stderr as well.
"""

from __future__ import annotations

import contextlib
import logging
import logging.handlers
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import structlog
from structlog.typing import EventDict, WrappedLogger


class CellContext:
    """The machine's current cell, state path and job, shared with every thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._values: dict[str, Any] = {"cell": None, "state": None, "job": None}

    def update(self, **values: Any) -> None:
        """Set some of ``cell``, ``state``, ``job``."""
        with self._lock:
            self._values.update(values)

    def snapshot(self) -> dict[str, Any]:
        """Current values."""
        with self._lock:
            return dict(self._values)


CONTEXT = CellContext()


def _add_cell_context(_logger: WrappedLogger, _name: str, event_dict: EventDict) -> EventDict:
    for k, v in CONTEXT.snapshot().items():
        event_dict.setdefault(k, v)
    return event_dict


_handlers: list[logging.Handler] = []


def configure_logging(
    log_dir: Path,
    file_name: str = "cellctl.jsonl",
    max_bytes: int = 5_000_000,
    backups: int = 5,
    level: str = "info",
    console: bool | None = None,
    extra: Sequence[logging.Handler] = (),
) -> Path:
    """Send structlog JSON lines to ``log_dir/file_name`` (rotated); returns the file path.

    ``console``: every line rendered on stderr too (default: when stderr is a terminal);
    ``extra``: further handlers (``cellctl run``'s ``controller.console.ConsoleHandler``).
    """
    log_dir.mkdir(parents=True, exist_ok=True)
    path = log_dir / file_name
    _drop_handlers()
    shared: list[Any] = [
        structlog.stdlib.add_log_level,
        _add_cell_context,
        structlog.processors.TimeStamper(fmt="iso", utc=True, key="ts"),
        structlog.processors.format_exc_info,
    ]
    file_handler = logging.handlers.RotatingFileHandler(
        path, maxBytes=max_bytes, backupCount=backups, encoding="utf-8"
    )
    file_handler.setFormatter(
        structlog.stdlib.ProcessorFormatter(
            processors=[
                structlog.stdlib.ProcessorFormatter.remove_processors_meta,
                structlog.processors.JSONRenderer(sort_keys=False),
            ],
            foreign_pre_chain=shared,
        )
    )
    _handlers.append(file_handler)
    if console if console is not None else sys.stderr.isatty():
        console_handler = logging.StreamHandler(sys.stderr)
        console_handler.setFormatter(_readable(shared))
        _handlers.append(console_handler)
    _handlers.extend(extra)
    _install(_handlers, shared, level)
    return path


def _drop_handlers() -> None:
    """Take this module's handlers off the ``cellctl`` logger and close them."""
    root = logging.getLogger("cellctl")
    for h in _handlers:
        root.removeHandler(h)
        h.close()
    _handlers.clear()


def _readable(shared: list[Any]) -> logging.Formatter:
    """Lines as a person reads them (structlog's console renderer, no colour)."""
    return structlog.stdlib.ProcessorFormatter(
        processors=[
            structlog.stdlib.ProcessorFormatter.remove_processors_meta,
            structlog.dev.ConsoleRenderer(colors=False),
        ],
        foreign_pre_chain=shared,
    )


def _install(handlers: Sequence[logging.Handler], shared: list[Any], level: str) -> None:
    """``handlers`` on the ``cellctl`` logger at ``level``, and structlog through it."""
    root = logging.getLogger("cellctl")
    for h in handlers:
        root.addHandler(h)
    root.setLevel(level.upper())
    root.propagate = False
    structlog.configure(
        processors=[
            structlog.stdlib.filter_by_level,
            *shared,
            structlog.stdlib.ProcessorFormatter.wrap_for_formatter,
        ],
        logger_factory=_CellLoggerFactory(),
        wrapper_class=structlog.stdlib.BoundLogger,
        cache_logger_on_first_use=False,
    )


class _CellLoggerFactory:
    """Every structlog logger writes through the ``cellctl`` stdlib logger."""

    def __call__(self, *args: Any) -> logging.Logger:
        return logging.getLogger("cellctl")


def shutdown_logging() -> None:
    """Flush and close the handlers."""
    root = logging.getLogger("cellctl")
    for h in _handlers:
        h.flush()
        root.removeHandler(h)
        h.close()
    _handlers.clear()


class _BarSafeHandler(logging.Handler):
    """Writes each line to stderr through ``tqdm.write``: above a progress bar, never
    through it."""

    def emit(self, record: logging.LogRecord) -> None:
        """Print one formatted line."""
        from common.progress import write_above

        with contextlib.suppress(OSError, ValueError):
            write_above(self.format(record))


def configure_command_logging(level: str = "warning") -> None:
    """The log of a command that keeps no log file (``dataset synth``, ``train``, ``bench``,
    ``plan logs``, ...): warnings and errors as readable lines on stderr, above any progress
    bar; nothing below ``level`` (structlog's unconfigured default would print every debug
    line on stdout). ``cellctl run`` and ``selfcheck`` replace it with ``configure_logging``.
    """
    _drop_handlers()
    shared: list[Any] = [
        structlog.stdlib.add_log_level,
        structlog.processors.TimeStamper(fmt="%H:%M:%S", utc=False, key="ts"),
        structlog.processors.format_exc_info,
    ]
    handler = _BarSafeHandler()
    handler.setFormatter(_readable(shared))
    _handlers.append(handler)
    _install(_handlers, shared, level)
