"""RSI timing benchmark: the real driver against the robot emulator on loopback.

The emulator runs in its own process (so its clock is not disturbed by the load), the
responder in its own, and the driver object plus ``load`` in the calling process, as in
the controller: a thread keeps the arm moving back and forth with ``move_path`` while
the calling thread calls ``load()`` (detector inference, or a matmul stand-in) in a loop.

Run it: ``python -m bench.rsi --seconds 60 --cycle-ms 4 --load matmul``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.base import JointPath
from drivers.kuka_rsi.config import RsiConfig
from drivers.kuka_rsi.driver import KukaRsiDriver

_Q0_RAD = (0.0, -math.pi / 2, math.pi / 2, 0.0, math.pi / 4, 0.0)
_AXISCORR_DEG = 20.0


def _config(cycle_ms: int) -> RsiConfig:
    return RsiConfig(
        name="bench",
        listen_host="127.0.0.1",
        listen_port=0,
        robot_host="127.0.0.1",
        cycle_s=cycle_ms / 1000.0,
        sentype="ImFree",
        axiscorr_min_deg=(-_AXISCORR_DEG,) * 6,
        axiscorr_max_deg=(_AXISCORR_DEG,) * 6,
        max_velocity_deg_s=(60.0,) * 6,
        max_acceleration_deg_s2=(300.0,) * 6,
        max_jerk_deg_s3=(3000.0,) * 6,
        silent_cycles_fault=max(25, round(0.5 / (cycle_ms / 1000.0))),
    )


def _longest_run(mask: np.ndarray[Any, np.dtype[np.bool_]]) -> int:
    best = run = 0
    for late in mask.tolist():
        run = run + 1 if late else 0
        best = max(best, run)
    return best


def _mover(drv: KukaRsiDriver, stop: threading.Event) -> None:
    sign = 1.0
    while not stop.is_set():
        target = tuple(q + sign * math.radians(10.0) for q in _Q0_RAD)
        result = drv.move_path(JointPath((target,)), timeout_s=30.0)
        if not result.ok:
            return
        sign = -sign


def run_rsi_bench(
    seconds: float, cycle_ms: int, load: Callable[[], None] | None = None
) -> dict[str, float | int | str]:
    """Driver vs emulator for ``seconds``; ``load`` runs repeatedly in this process."""
    from drivers.sim.rsi_emulator import RsiEmulatorConfig, run_emulator_process

    cfg = _config(cycle_ms)
    ctx = mp.get_context("spawn")
    with KukaRsiDriver(cfg) as drv:
        port = drv.listen(timeout_s=30.0)
        emu_cfg = RsiEmulatorConfig(
            driver_host="127.0.0.1",
            driver_port=port,
            axiscorr_min_deg=cfg.axiscorr_min_deg,
            axiscorr_max_deg=cfg.axiscorr_max_deg,
            cycle_s=cfg.cycle_s,
            late_limit=10_000,
            rt_priority=30,  # the robot's clock outranks everything, as on the controller
        )
        parent, child = ctx.Pipe()
        # The robot runs until the driver's close() answers Stop=1 (the upper bound is
        # only a safety net), so the run ends like a real one and without a fault.
        robot_s = seconds + 30.0
        proc = ctx.Process(target=run_emulator_process, args=(emu_cfg, _Q0_RAD, robot_s, child))
        proc.start()
        child.close()
        drv.connect(timeout_s=30.0)
        stop = threading.Event()
        mover = threading.Thread(target=_mover, args=(drv, stop), daemon=True)
        mover.start()
        t_end = time.monotonic() + seconds
        load_calls = 0
        while time.monotonic() < t_end and proc.is_alive():
            if load is None:
                time.sleep(0.05)
            else:
                load()
                load_calls += 1
        stop.set()
        drv.stop_now()
        mover.join(10.0)
        stats = drv.stats()
        lat_us = drv.latencies_ns() / 1e3
        drv.close()
        if not parent.poll(5.0):  # the robot did not see Stop=1 (e.g. a long stall)
            parent.send("stop")
        emu_stats, _periods_ns, corrections, _times_ns = parent.recv()
        proc.join(10.0)
    late_mask = lat_us > cycle_ms * 1e3
    pct = np.percentile(lat_us, [50, 99, 99.9]) if lat_us.size else np.zeros(3)
    sent = max(emu_stats.cycles_sent, 1)
    lo, hi = np.asarray(cfg.axiscorr_min_deg), np.asarray(cfg.axiscorr_max_deg)
    outside = int(np.sum(np.any((corrections < lo) | (corrections > hi), axis=1)))
    return {
        "seconds": seconds,
        "cycle_ms": cycle_ms,
        "load": "none" if load is None else getattr(load, "__name__", "callable"),
        "load_calls": load_calls,
        "rt_policy": stats.rt_policy,
        "answers": int(lat_us.size),
        "latency_p50_us": float(pct[0]),
        "latency_p99_us": float(pct[1]),
        "latency_p999_us": float(pct[2]),
        "latency_max_us": float(lat_us.max()) if lat_us.size else 0.0,
        "late_answers": int(late_mask.sum()),
        "late_fraction": float(late_mask.mean()) if lat_us.size else 0.0,
        "late_max_run": _longest_run(late_mask),
        "stale_skipped": stats.stale_skipped,
        "robot_cycles": emu_stats.cycles_sent,
        "robot_missed_answers": emu_stats.late,
        "robot_missed_fraction": emu_stats.late / sent,
        "robot_missed_max_run": emu_stats.max_late_run,
        "robot_overruns": emu_stats.overruns,
        "robot_stop_reason": emu_stats.stop_reason,
        "corrections_outside_axiscorr": outside,
        "emulator_jitter_p50_us": emu_stats.jitter_p50_us,
        "emulator_jitter_p99_us": emu_stats.jitter_p99_us,
        "emulator_jitter_max_us": emu_stats.jitter_max_us,
    }


def format_rsi_bench(d: dict[str, float | int | str]) -> str:
    """One readable block of the benchmark numbers."""
    return "\n".join(
        [
            f"RSI bench: {d['seconds']} s at {d['cycle_ms']} ms, load={d['load']} "
            f"({d['load_calls']} calls), responder priority {d['rt_policy']}",
            f"  response latency (recv->send) p50 {d['latency_p50_us']:.1f} us, "
            f"p99 {d['latency_p99_us']:.1f} us, p99.9 {d['latency_p999_us']:.1f} us, "
            f"max {d['latency_max_us']:.1f} us over {d['answers']} answers",
            f"  late answers (latency > cycle): {d['late_answers']} "
            f"({100 * float(d['late_fraction']):.3f} %), longest run {d['late_max_run']}; "
            f"{d['stale_skipped']} stale datagrams skipped for a newer one",
            f"  robot side: {d['robot_missed_answers']} of {d['robot_cycles']} cycles without "
            f"an in-time answer ({100 * float(d['robot_missed_fraction']):.3f} %), longest run "
            f"{d['robot_missed_max_run']}, emulator overruns {d['robot_overruns']}, "
            f"RSI ended by {d['robot_stop_reason']}",
            f"  emulator send jitter p50 {d['emulator_jitter_p50_us']:.1f} us, "
            f"p99 {d['emulator_jitter_p99_us']:.1f} us, max {d['emulator_jitter_max_us']:.1f} us",
            f"  corrections outside AXISCORR: {d['corrections_outside_axiscorr']}",
        ]
    )


def matmul_load(size: int = 256) -> Callable[[], None]:
    """A CPU-bound stand-in for detector inference (torch matmul, numpy if no torch)."""
    try:
        import torch

        a = torch.randn(size, size)

        def torch_matmul() -> None:
            for _ in range(8):
                a.matmul(a)

        return torch_matmul
    except ImportError:  # pragma: no cover - torch is a dependency
        b = np.random.default_rng(0).standard_normal((size, size))

        def numpy_matmul() -> None:
            for _ in range(8):
                b @ b

        return numpy_matmul


def main(argv: list[str] | None = None) -> None:
    """CLI: print the benchmark for the given duration, cycle and load."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--cycle-ms", type=int, default=4, choices=(4, 12))
    parser.add_argument("--load", choices=("none", "matmul"), default="none")
    args = parser.parse_args(argv)
    load = matmul_load() if args.load == "matmul" else None
    print(format_rsi_bench(run_rsi_bench(args.seconds, args.cycle_ms, load)))


if __name__ == "__main__":
    main()
