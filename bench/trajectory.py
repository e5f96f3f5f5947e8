"""Trajectory benchmark: ruckig against paper 001's quintic, and ruckig's per-cycle cost.

``bench_trajectory(moves, seed)`` draws random rest-to-rest moves inside each arm's
joint limits and reports the mean ruckig/quintic duration ratio at equal velocity,
acceleration and jerk limits, and the wall time of ``Ruckig.update`` in the online
loop at a 4 ms cycle (the RSI IPO_FAST rate), mean and 99th percentile, in µs. The
first update of each move (where ruckig computes the profile) is reported apart.

Run: ``.venv/bin/python -m bench.trajectory --moves 200 --seed 0``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import ruckig

from common.errors import PlanningError
from planning.kinematics import AUBO_I5, KR270, RobotKinematics
from planning.trajectory import (
    AUBO_I5_MOTION_LIMITS,
    KR270_MOTION_LIMITS,
    MotionLimits,
    plan_joint_motion,
    quintic_duration_s,
)

CYCLE_S = 0.004
_ARMS: tuple[tuple[str, RobotKinematics, MotionLimits], ...] = (
    ("aubo_i5", AUBO_I5, AUBO_I5_MOTION_LIMITS),
    ("kr270", KR270, KR270_MOTION_LIMITS),
)


def _online_update_times_us(
    q0: np.ndarray, q1: np.ndarray, limits: MotionLimits
) -> tuple[float, list[float]]:
    """Run the online loop to the target; (first update µs, later updates µs)."""
    dof = limits.dof
    otg = ruckig.Ruckig(dof, CYCLE_S)
    inp = ruckig.InputParameter(dof)
    out = ruckig.OutputParameter(dof)
    inp.current_position = q0.tolist()
    inp.current_velocity = [0.0] * dof
    inp.current_acceleration = [0.0] * dof
    inp.target_position = q1.tolist()
    inp.target_velocity = [0.0] * dof
    inp.target_acceleration = [0.0] * dof
    inp.max_velocity = list(limits.max_velocity_rad_s)
    inp.max_acceleration = list(limits.max_acceleration_rad_s2)
    inp.max_jerk = list(limits.max_jerk_rad_s3)
    times: list[float] = []
    result = ruckig.Result.Working
    while result == ruckig.Result.Working:
        t0 = time.perf_counter_ns()
        result = otg.update(inp, out)
        times.append((time.perf_counter_ns() - t0) / 1e3)
        out.pass_to_input(inp)
    if result != ruckig.Result.Finished:
        raise PlanningError(f"ruckig online loop ended with {result}")
    return times[0], times[1:]


def bench_trajectory(moves: int, seed: int) -> dict[str, float]:
    """Mean ruckig/quintic duration ratio per arm and ruckig update cost per 4 ms cycle."""
    rng = np.random.default_rng(seed)
    out: dict[str, float] = {"moves": float(moves), "seed": float(seed), "cycle_s": CYCLE_S}
    first_us: list[float] = []
    cycle_us: list[float] = []
    for name, robot, limits in _ARMS:
        lo = np.asarray(robot.limits.lower_rad)
        hi = np.asarray(robot.limits.upper_rad)
        ratios = []
        for _ in range(moves):
            q0, q1 = rng.uniform(lo, hi), rng.uniform(lo, hi)
            traj = plan_joint_motion(np.stack([q0, q1]), limits)
            ratios.append(traj.duration_s / quintic_duration_s(q0, q1, limits))
            first, rest = _online_update_times_us(q0, q1, limits)
            first_us.append(first)
            cycle_us.extend(rest)
        out[f"ratio_mean_{name}"] = float(np.mean(ratios))
        out[f"ratio_min_{name}"] = float(np.min(ratios))
        out[f"ratio_max_{name}"] = float(np.max(ratios))
    out["update_us_mean"] = float(np.mean(cycle_us))
    out["update_us_median"] = float(np.median(cycle_us))
    out["update_us_p99"] = float(np.percentile(cycle_us, 99))
    out["first_update_us_mean"] = float(np.mean(first_us))
    out["first_update_us_p99"] = float(np.percentile(first_us, 99))
    out["cycles"] = float(len(cycle_us))
    return out


def format_trajectory_bench(d: dict[str, float]) -> str:
    """A short human-readable report of bench_trajectory's numbers."""
    lines = [f"trajectory bench: {int(d['moves'])} random moves per arm, seed {int(d['seed'])}"]
    for name, _, _ in _ARMS:
        lines.append(
            f"  {name}: ruckig/quintic duration ratio mean {d[f'ratio_mean_{name}']:.3f} "
            f"(min {d[f'ratio_min_{name}']:.3f}, max {d[f'ratio_max_{name}']:.3f})"
        )
    lines.append(
        f"  Ruckig.update at {d['cycle_s'] * 1e3:.0f} ms cycle: mean {d['update_us_mean']:.2f} µs, "
        f"median {d['update_us_median']:.2f} µs, p99 {d['update_us_p99']:.2f} µs "
        f"over {int(d['cycles'])} cycles"
    )
    lines.append(
        f"  first update (profile calculation): mean {d['first_update_us_mean']:.1f} µs, "
        f"p99 {d['first_update_us_p99']:.1f} µs"
    )
    return "\n".join(lines)


def main() -> None:
    """Command-line entry: print the benchmark report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--moves", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(format_trajectory_bench(bench_trajectory(args.moves, args.seed)))


if __name__ == "__main__":
    main()
