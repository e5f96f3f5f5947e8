"""``cellctl bench render``: what a frame of the simulated D435i costs."""

from __future__ import annotations

import time

import numpy as np

from drivers.sim.camera import SimCamera, SimCameraConfig


def bench_render(
    n_frames: int = 20, resolution: tuple[int, int] = (640, 480), seed: int = 7, scenario: str = "B"
) -> dict[str, float]:
    """Mean and spread of ``capture`` time (ms per frame, wall and process CPU) for a tools scene.

    Run: ``python -c "from bench.render import bench_render; print(bench_render(20))"``.
    """
    import pybullet as pb

    from drivers.sim.scenes import build_scene, generate_scene

    client = int(pb.connect(pb.DIRECT))
    try:
        spec = generate_scene("tools", scenario, seed)
        bodies = build_scene(client, spec)
        cam = SimCamera(
            SimCameraConfig(width_px=resolution[0], height_px=resolution[1]), client, spec, bodies
        )
        cam.connect(timeout_s=1.0)
        cam.capture(timeout_s=60.0)  # warm-up
        times, cpu = [], []
        for _ in range(n_frames):
            t0, c0 = time.perf_counter(), time.process_time()
            cam.capture(timeout_s=60.0)
            times.append((time.perf_counter() - t0) * 1000.0)
            cpu.append((time.process_time() - c0) * 1000.0)
        arr = np.asarray(times)
        return {
            "cpu_ms_per_frame_mean": float(np.mean(cpu)),  # robust to a busy machine
            "n_frames": float(n_frames),
            "width_px": float(resolution[0]),
            "height_px": float(resolution[1]),
            "n_bodies": float(len(bodies)),
            "ms_per_frame_mean": float(arr.mean()),
            "ms_per_frame_std": float(arr.std()),
            "ms_per_frame_max": float(arr.max()),
        }
    finally:
        pb.disconnect(physicsClientId=client)
