"""AUBO link benchmark: the driver against the ARCS emulator (child process) on loopback.

For each link (vendor SDK, in-house codec) it measures the request round trip
(``getJointPositions``), how much a second Python thread gets to run while requests are
in flight (the SDK holds the GIL during a call), the servo stream's late cycles and the
time from ``stop_now()`` to ``move_path`` returning STOPPED.

Run it: ``python -m bench.aubo --calls 2000 --servo-s 2``.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from dataclasses import replace

import numpy as np

from drivers.aubo.config import AuboConfig
from drivers.aubo.driver import AuboArm
from drivers.base import JointPath


def _spin(stop: threading.Event, counter: list[int]) -> None:
    while not stop.is_set():
        counter[0] += 1
        time.sleep(0.0005)


def bench_link(link: str, calls: int, servo_s: float) -> dict[str, float | int | str]:
    """Round trip, GIL share, servo lateness and stop latency for one link."""
    from drivers.sim.aubo_emulator import AuboEmulatorProcess

    with AuboEmulatorProcess() as emu:
        cfg = AuboConfig(host="127.0.0.1", port=emu.port, link=link, timeout_s=1.0)  # type: ignore[arg-type]
        out: dict[str, float | int | str] = {"link": link}
        with AuboArm(cfg) as arm:
            arm.connect(timeout_s=10.0)
            stop, counter = threading.Event(), [0]
            spinner = threading.Thread(target=_spin, args=(stop, counter))
            spinner.start()
            times = np.empty(calls)
            start_all = time.perf_counter()
            for i in range(calls):
                t0 = time.perf_counter()
                arm.joint_positions_rad()
                times[i] = time.perf_counter() - t0
            elapsed = time.perf_counter() - start_all
            stop.set()
            spinner.join()
            out["rtt_median_us"] = round(float(np.median(times)) * 1e6, 1)
            out["rtt_p99_us"] = round(float(np.percentile(times, 99)) * 1e6, 1)
            out["spinner_iterations_per_s"] = round(counter[0] / elapsed, 1)
        with AuboArm(replace(cfg, use_servo=True)) as arm:
            arm.connect(timeout_s=10.0)
            sign, streamed = 1.0, 0.0
            t0 = time.perf_counter()
            while streamed < servo_s:
                target = (sign * 0.3,) * 6
                result = arm.move_path(JointPath((target,)), timeout_s=30.0)
                streamed = time.perf_counter() - t0
                sign = -sign
            out["servo_moves_ok"] = int(result.ok)
            servo_calls = int(emu.control("calls").get("MotionControl.servoJoint", 0))
            out["servo_joint_calls"] = servo_calls
            out["servo_period_s"] = cfg.servo_period_s
            out["servo_effective_period_ms"] = round(1e3 * streamed / max(servo_calls, 1), 3)
        with AuboArm(cfg) as arm:
            arm.connect(timeout_s=10.0)
            fired: list[float] = []

            def fire() -> None:
                fired.append(time.perf_counter())
                arm.stop_now()

            timer = threading.Timer(0.3, fire)
            timer.start()
            result = arm.move_path(JointPath(((2.5,) * 6,)), timeout_s=30.0)
            done = time.perf_counter()
            timer.join()
            out["stop_outcome"] = result.outcome.value
            out["stop_to_return_ms"] = round((done - fired[0]) * 1e3, 1)
    return out


def main() -> None:
    """Print one JSON line per link."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--servo-s", type=float, default=2.0)
    args = parser.parse_args()
    for link in ("sdk", "codec"):
        print(json.dumps(bench_link(link, args.calls, args.servo_s)))


if __name__ == "__main__":
    main()
