"""How to add a benchmark (copy this file; add ``cellctl bench <name>`` in
``controller/commands.py`` and a test in ``tests/bench/`` that it runs and counts).

A benchmark measures and never asserts: it returns a flat dict of numbers with units in
the keys, and measures its baseline in the same run so that the ratio means something on
a shared machine (report process CPU time beside wall time). Bounded in count and time;
traffic only to loopback. The CLI prints it as text or, with ``--json``, as one line.
"""

from __future__ import annotations

import time
from collections.abc import Callable


def _per_call_s(fn: Callable[[], object], n: int) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n, (time.process_time() - c0) / n


def bench_example(n: int = 1000) -> dict[str, float]:
    """Seconds per call of the candidate and of its baseline, and their ratio."""
    wall_new, cpu_new = _per_call_s(lambda: sorted(range(100)), n)
    wall_base, cpu_base = _per_call_s(lambda: sorted(range(100), key=lambda v: -v), n)
    return {
        "n": float(n),
        "candidate_s_per_call": wall_new,
        "baseline_s_per_call": wall_base,
        "candidate_cpu_s_per_call": cpu_new,
        "baseline_cpu_s_per_call": cpu_base,
        "speedup_cpu": cpu_base / max(cpu_new, 1e-12),
    }
