"""pybullet without its banner: ``import_pybullet()`` imports it with the C-level stdout
sent to ``/dev/null`` (the extension prints ``pybullet build time: ...`` from C on import,
which no ``sys.stdout`` redirection catches), so the banner never reaches the console.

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
    """File descriptor 1 points at ``/dev/null`` inside the block (Python's buffer is
    flushed first, so nothing printed before is lost)."""
    with contextlib.suppress(Exception):
        sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no stdout at all: nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def import_pybullet() -> ModuleType:
    """The ``pybullet`` module, imported without its banner."""
    mod = sys.modules.get("pybullet")
    if mod is not None:
        return mod
    with _LOCK, c_stdout_silenced():
        return importlib.import_module("pybullet")
