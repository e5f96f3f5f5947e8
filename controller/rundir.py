"""One process per run directory: an exclusive ``flock`` on ``cellctl.lock``.

The lock is taken before anything in the directory is read or written (the job store's
crash recovery included) and held until the process ends; the kernel drops it when the
process dies, so a killed controller never leaves a stale lock behind (the descriptor is
closed on exec and in forked children, which could otherwise outlive it holding it). The
lock file records the holder's pid and command, for the message a second process prints.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import sys
import weakref
from pathlib import Path

from common.errors import RunDirBusy

LOCK_NAME = "cellctl.lock"
_HELD: weakref.WeakSet[RunDirLock] = weakref.WeakSet()  # the locks this process holds


class RunDirLock:
    """``with RunDirLock(run_dir):`` holds the directory or raises ``RunDirBusy``."""

    def __init__(self, run_dir: Path, purpose: str = "") -> None:
        self.run_dir = run_dir
        self.path = run_dir / LOCK_NAME
        self.purpose = purpose or " ".join(["cellctl", *sys.argv[1:3]])
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """True while this object holds the lock."""
        return self._fd is not None

    def acquire(self) -> RunDirLock:
        """Take the lock (creating the directory); ``RunDirBusy`` if a live process has it."""
        if self._fd is not None:
            return self
        self.run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise RunDirBusy(self.run_dir, holder) from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}: {self.purpose}\n".encode(), 0)
        self._fd = fd
        _HELD.add(self)
        return self

    def _drop_in_child(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)  # the parent's lock stays: it holds its own reference

    def release(self) -> None:
        """Drop the lock (the file stays; an unlocked file means nobody holds it)."""
        _HELD.discard(self)
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            os.close(fd)

    def __enter__(self) -> RunDirLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _drop_all_in_child() -> None:
    """A forked child (a driver's helper process) keeps no copy of any held lock."""
    for lock in list(_HELD):
        lock._drop_in_child()
    _HELD.clear()


os.register_at_fork(after_in_child=_drop_all_in_child)


def _read_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    return text or "a process that has not yet written its name"
