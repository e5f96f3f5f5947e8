"""``cellctl bench physics``: physics steps per second of the simulated cells.

Run: ``python -m bench.physics [tools|logs] [seconds]``.
"""

from __future__ import annotations

import time

import numpy as np

from drivers.sim.layout import default_log_cell, default_tool_cell
from drivers.sim.world import SimWorld, WorldConfig, convex_slices


def bench_physics(cell: str, seconds: float) -> dict[str, float]:
    """Physics steps per second of a cell: ``"tools"`` with 10 tools, ``"logs"`` with 3 logs.

    Objects come from the project's generators (``drivers.sim.tools`` / ``logs``); the
    robots hold their home poses. Steps run unpaced for ``seconds`` of wall time.
    """
    if cell not in ("tools", "logs"):
        raise ValueError(f"unknown cell {cell!r}; expected 'tools' or 'logs'")
    layout = default_tool_cell() if cell == "tools" else default_log_cell()
    config = WorldConfig(real_time=False)
    with SimWorld(layout, config) as world:
        rng = np.random.default_rng(0)
        if cell == "tools":
            from drivers.sim.tools import CLASS_NAMES, generate_tool

            for i in range(10):
                tool = generate_tool(CLASS_NAMES[i % len(CLASS_NAMES)], seed=i)
                T = np.eye(4)
                T[:3, 3] = [rng.uniform(0.3, 0.7), rng.uniform(-0.3, 0.3), 0.05 + 0.04 * i]
                world.add_object(tool.mesh, tool.mass_kg, tool.com_m, tool.friction, T)
        else:
            from drivers.sim.logs import generate_log

            for i in range(3):
                lg = generate_log(seed=i)
                T = np.eye(4)
                T[:3, 3] = [1.8, -0.6 + 0.6 * i, 0.2]
                parts = convex_slices(lg.mesh, 6)
                world.add_object(parts, lg.mass_kg, np.asarray(lg.com_m), 0.7, T)
        world.step(240)  # let the drops settle before timing
        n = 0
        t0, c0 = time.perf_counter(), time.process_time()
        while time.perf_counter() - t0 < seconds:
            world.step(24)
            n += 24
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rate = n / wall
    # steps_per_cpu_s: less sensitive to other processes sharing the machine.
    return {
        "steps": float(n),
        "wall_s": wall,
        "steps_per_s": rate,
        "steps_per_cpu_s": n / max(cpu, 1e-9),
        "real_time_factor": rate * config.dt_s,
    }


if __name__ == "__main__":  # python -m bench.physics [tools|logs] [seconds]
    import json
    import sys

    cell_arg = sys.argv[1] if len(sys.argv) > 1 else "tools"
    secs = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0
    print(json.dumps({"cell": cell_arg, **bench_physics(cell_arg, secs)}))
