"""pybullet without its banner: ``import_pybullet()`` imports it with the C-level stdout
and stderr sent to ``/dev/null`` (the extension prints ``pybullet build time: ...`` from C
on import, which no ``sys.stderr`` redirection catches), so the banner never reaches the
console.

Every module that uses pybullet takes it from here; the first import in a process is the
one that would print (a spawned sim host child included), later ones find it loaded.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
import threading
from collections.abc import Iterator
from types import ModuleType

_LOCK = threading.Lock()


@contextlib.contextmanager
def c_stdout_silenced() -> Iterator[None]:
    """File descriptors 1 and 2 point at ``/dev/null`` inside the block (Python's buffers
    are flushed first, so nothing printed before is lost; what C buffered inside is flushed
    into ``/dev/null`` before they are put back). pybullet writes its banner to stderr and
    ``argv[0]=`` to stdout, both from C."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    try:
        saved = (os.dup(1), os.dup(2))
    except OSError:  # no stdout or stderr at all: nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        _flush_c_stdio()
        for fd, copy in zip((1, 2), saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


def _flush_c_stdio() -> None:
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None).fflush(None)


def silence_c_stdout() -> None:
    """Point this process's file descriptor 1 at ``/dev/null`` for good: for the sim host
    and emulator children, whose pybullet prints (``argv[0]=``, the banner) would otherwise
    land on the operator's console; their log lines go through ``logging``, not stdout."""
    with contextlib.suppress(Exception):
        sys.stdout.flush()
    _flush_c_stdio()
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)


def import_pybullet() -> ModuleType:
    """The ``pybullet`` module, imported without its banner."""
    mod = sys.modules.get("pybullet")
    if mod is not None:
        return mod
    with _LOCK, c_stdout_silenced():
        return importlib.import_module("pybullet")
