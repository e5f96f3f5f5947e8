"""Benchmarks of the Modbus gripper stack (run this file as a script to print numbers).

``python tests/drivers/test_gripper_bench.py`` prints the status round-trip latency over
the pty and the parser throughput; the test only checks the benchmarks run and count.
"""

from __future__ import annotations

import random
import statistics
import time

from drivers.gripper import FinRayGripper, FinRayGripperConfig
from drivers.gripper.config import AxisConfig
from drivers.gripper.framing import (
    READ_INPUT_REGISTERS,
    Request,
    Response,
    decode_response,
    encode_response,
)
from drivers.gripper.units import AxisScale
from drivers.sim.gripper_emulator import EmulatedAxis, GripperEmulator
from drivers.sim.plants import KinematicJawPlant

FAST = AxisScale(0.010, 0.120, speed_min_m_s=0.05, speed_max_m_s=1.0, force_max_n=15.47)


def bench_status_round_trip(n: int = 1000) -> dict[str, float]:
    """Latency of ``status()`` (one 0x04 transaction) from the driver to the emulator and back."""
    plant = KinematicJawPlant(0.119, 0.010, 0.120)
    with GripperEmulator([EmulatedAxis(9, plant, scale=FAST)]) as emu:
        cfg = FinRayGripperConfig(line=emu.line_config(0.2), axis=AxisConfig(scale=FAST))
        g = FinRayGripper(cfg)
        g.connect(timeout_s=5.0)
        times_s = []
        for _ in range(n):
            t0 = time.perf_counter()
            g.status()
            times_s.append(time.perf_counter() - t0)
        g.close()
    times_s.sort()
    return {
        "n": float(n),
        "median_ms": 1e3 * statistics.median(times_s),
        "p99_ms": 1e3 * times_s[int(0.99 * (n - 1))],
        "rate_hz": n / sum(times_s),
    }


def bench_response_parser(n: int = 20000) -> dict[str, float]:
    """Frames per second through ``decode_response`` (valid 3-register reads)."""
    rng = random.Random(0)
    req = Request(9, READ_INPUT_REGISTERS, 0x07D0, 3)
    frames = [
        encode_response(
            Response(
                9, READ_INPUT_REGISTERS, tuple(rng.randrange(65536) for _ in range(3)), 0x07D0, 3
            )
        )
        for _ in range(n)
    ]
    t0 = time.perf_counter()
    for f in frames:
        decode_response(f, req)
    dt_s = time.perf_counter() - t0
    return {"n": float(n), "frames_per_s": n / dt_s}


def test_benchmarks_run_and_count() -> None:
    """Each benchmark runs its iterations and reports positive figures."""
    rt = bench_status_round_trip(20)
    assert rt["n"] == 20
    assert rt["median_ms"] > 0.0
    assert rt["p99_ms"] >= rt["median_ms"]
    parser = bench_response_parser(200)
    assert parser["frames_per_s"] > 0.0


if __name__ == "__main__":
    print("status round trip:", bench_status_round_trip())
    print("response parser:", bench_response_parser())
