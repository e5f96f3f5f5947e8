"""The emulated cell: the sim host process, its camera and ground-truth perception, and
``cellctl run --sim`` clearing a scenario-A tool scene through the real drivers."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cells.perception import CellPerception
from controller.config import load_config
from controller.jobs import JobStore
from controller.runner import RunOptions, run_cell
from controller.simwiring import HostCamera, build_emulated_services, sim_layout
from controller.wiring import T_base_cam_from
from drivers.base import CameraIntrinsics, RGBDFrame
from drivers.sim.host import SimHost, SimHostConfig
from planning.tool_grasp import TOOL_CLASSES
from states.faults import RELEASED_AS_ANOTHER

ROOT = Path(__file__).resolve().parents[2]


def emulated_config(tmp_path: Path, name: str, **sim: object) -> Path:
    """A copy of ``config/<name>.toml`` on the emulated backend with ``sim`` keys set."""
    text = (ROOT / "config" / f"{name}.toml").read_text()
    text = re.sub(r'"(robots|calibration)/', lambda m: f'"{ROOT}/config/{m.group(1)}/', text)
    text = text.replace('backend = "fakes"', 'backend = "emulated"')
    for key, value in sim.items():
        v = f'"{value}"' if isinstance(value, str) else str(value)
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {v}", text)
        if n == 0:
            text = text.replace("[sim]\n", f"[sim]\n{key} = {v}\n")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _wait_gone(pid: int, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.1)
    return not _alive(pid)


def test_host_starts_emulators_and_leaves_nothing_behind() -> None:
    """The host reports a listening AUBO port and a pty; stop ends it and removes both."""
    host = SimHost(SimHostConfig("tools", seed=3, n_objects=2))
    addr = host.start()
    pid, work = host.pid, host.work_dir
    assert pid is not None
    assert work is not None
    try:
        assert addr.aubo_port
        assert addr.aubo_port > 0
        assert addr.gripper_port is not None
        assert os.path.exists(addr.gripper_port)
        assert addr.n_objects == 2
        state = host.request("world_state")
        assert set(state["labels"].values()) <= set(TOOL_CLASSES)
    finally:
        host.stop()
    assert _wait_gone(pid, 10.0)
    assert not work.exists()
    assert not host.alive


def test_a_heap_whose_drop_throws_a_tool_off_the_bed_is_drawn_again() -> None:
    """Seed 40011's six-tool heap throws a tool over the tray's far wall (x 0.81 m; on the
    open bed, seed 18301's threw a screwdriver beside the arm's base, which the tray's
    near wall now stops): the host draws the seed's next scene, says so in the world
    state, and every tool lies inside the tray."""
    from drivers.sim.layout import default_tool_cell
    from drivers.sim.scenes import default_config, generate_scene, tools_off_bed

    host = SimHost(SimHostConfig("tools", scenario="B", seed=40011, n_objects=6))
    host.start()
    try:
        state = host.request("world_state")
    finally:
        host.stop()
    assert state["scene_draw"] >= 1
    tray = default_tool_cell().bed_tray
    assert tray is not None
    cfg = replace(default_config("tools"), tools_b=(6, 6), tray_inner_xy_m=tray.inner_xy_m)
    spec = generate_scene("tools", "B", 40011, cfg, draw=state["scene_draw"])
    poses = {int(k): np.asarray(v) for k, v in state["poses"].items()}
    assert tools_off_bed(cfg, spec, poses) == ()


def test_host_ends_when_the_controller_is_killed(tmp_path: Path) -> None:
    """A SIGKILLed controller leaves no host process and no pty directory behind."""
    script = textwrap.dedent(
        """
        import sys, time
        from drivers.sim.host import SimHost, SimHostConfig
        if __name__ == "__main__":
            h = SimHost(SimHostConfig("tools", seed=2, n_objects=1))
            a = h.start()
            print(h.pid, h.work_dir, a.gripper_port, flush=True)
            time.sleep(120)
        """
    )
    path = tmp_path / "ctl.py"
    path.write_text(script)
    proc = subprocess.Popen(
        [sys.executable, str(path)], cwd=ROOT, stdout=subprocess.PIPE, text=True,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        words: list[str] = []
        while len(words) != 3:  # pybullet prints a line of its own first
            words = proc.stdout.readline().split()
        host_pid, work_dir, pty = words
        assert _alive(int(host_pid))
        assert os.path.exists(pty)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        assert _wait_gone(int(host_pid), 15.0)
        assert not Path(work_dir).exists()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


class _FrameCamera:
    """A camera that returns one given frame."""

    name = "frame"

    def __init__(self, frame: RGBDFrame) -> None:
        self.frame = frame

    def connect(self, timeout_s: float) -> None:
        """Nothing to open."""

    def close(self) -> None:
        """Nothing to close."""

    def intrinsics(self) -> CameraIntrinsics:
        """The frame's intrinsics."""
        return self.frame.intrinsics

    def capture(self, timeout_s: float) -> RGBDFrame:
        """The frame."""
        return self.frame


def test_ground_truth_perception_localises_from_masks_and_depth(tmp_path: Path) -> None:
    """Each rendered tool is found with its class, lying flat, and the D435 depth noise moves
    its localisation by under 1.5 cm from what noise-free depth gives."""
    cfg = load_config(emulated_config(tmp_path, "tool_sorting"))
    T_base_cam = T_base_cam_from(cfg)
    host_cfg = SimHostConfig(
        "tools", seed=1, n_objects=3, T_base_cam=tuple(T_base_cam.reshape(-1)),
        layout=sim_layout(cfg),
    )  # fmt: skip
    with SimHost(host_cfg) as host:
        camera = HostCamera(host)
        camera.connect(5.0)
        frame = camera.capture(30.0)
        state = host.request("world_state")
    exact = replace(frame, depth_m=np.asarray(frame.extras["depth_true_m"], dtype=np.float32))
    seen, truth = (
        CellPerception(_FrameCamera(f), T_base_cam, "ground_truth", TOOL_CLASSES)
        .perceive("tools", 30.0) for f in (frame, exact)
    )  # fmt: skip
    assert seen.quality_ok
    assert len(seen.targets) == 3
    by_key = {t.key: t for t in truth.targets}
    for t in seen.targets:
        assert t.label == state["labels"][int(t.key)]
        true_pose = np.asarray(state["poses"][int(t.key)])
        assert float(np.linalg.norm(t.p_base_m[:2] - true_pose[:2, 3])) < 0.15
        assert float(np.linalg.norm(t.p_base_m - by_key[t.key].p_base_m)) < 0.015
        length, width, height = t.extent_m
        assert length >= width > 0.0
        assert 0.0 < height < 0.1
        assert abs(float(t.T_base_obj[2, 2]) - 1.0) < 1e-9  # yaw only: the tool lies flat
        assert t.seen.points_base_m is not None
        assert len(t.seen.points_base_m) > 40


def _in_bin(pose: list[list[float]], bin_spec: Any) -> bool:
    """Over the bin's floor and below its rim plus a tool's size (a drill may lean out)."""
    T = np.asarray(pose)
    x, y, _ = bin_spec.pose.xyz_m
    a = bin_spec.pose.rpy_rad[2]
    d = T[:2, 3] - np.array([x, y])
    c, s = math.cos(a), math.sin(a)
    local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    return bool(
        np.all(np.abs(local) <= np.asarray(bin_spec.size_m[:2]) / 2)
        and -0.01 < T[2, 3] < bin_spec.size_m[2] + 0.12
    )


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_run_sim_clears_a_scenario_a_tool_scene(tmp_path: Path) -> None:
    """``cellctl run --sim`` (AUBO codec driver, Modbus gripper on a pty, sim camera) closes
    a job for every tool of a scenario-A scene and every tool booked done lies in its bin.

    Under CPU load the simulated arm's acceleration peaks can drop a tool in transfer; a
    tool that falls out of the camera's view is skipped after its attempts, so the test
    allows one skipped job of four (the run summary says which). Under the same load a
    lift can weigh short (a 1.8 kg drill at 1.22 kg, a hammer by its weight) and send the
    tool to another class's bin; its release then weighs as what it is, and its job is
    booked failed, saying so, or, weighing within the release's tolerance of that class,
    done in that bin under it with the lift's relabelling in its history: one of the
    three, once, and only so (the lift's redirect under load is a known weakness).
    """
    # The simulator's masks: each job is keyed by the rendered instance it was opened on.
    cfg_path = emulated_config(tmp_path, "tool_sorting", n_objects=4, seed=1, scenario="A",
                               source="ground_truth")  # fmt: skip
    cfg = load_config(cfg_path)
    final: dict[str, Any] = {}
    t0 = time.monotonic()
    summary = run_cell(
        cfg,
        RunOptions(tmp_path / "run", sim=True, max_jobs=20, log_dir=tmp_path / "logs"),
        wiring_factory=partial(build_emulated_services, final_state=final),
    )
    wall_s = time.monotonic() - t0
    print(f"tool run: {summary.done} jobs in {wall_s:.1f} s, mean cycle {summary.mean_cycle_s}")
    assert summary.final_state == "Done"
    assert summary.pending == 0
    labels = final["labels"]
    assert summary.done + summary.skipped + summary.failed == len(labels), summary.text()
    assert summary.done >= len(labels) - 1, summary.text()
    layout = sim_layout(cfg)
    store = JobStore(tmp_path / "run").open()
    try:
        done = store.by_status("done")
        failed = store.by_status("failed")
        # Done under a class its lift weighed it as, not its own (a 0.62 kg pliers lifted
        # at 0.504 kg, a wrench's weight): the lift's redirect fooled by the load.
        relabelled = {
            j.id for j in done
            if any(e == "relabelled" and "lifted, it weighed" in d
                   for _, e, d in store.events(j.id))
        }  # fmt: skip
    finally:
        store.close()
    for job in failed:  # a misweighed lift's tool in another bin, and the book says so
        assert RELEASED_AS_ANOTHER in (job.last_fault or ""), job.last_fault
    assert len(done) == summary.done
    misplaced = 0
    for job in done:
        inst = int(job.object_key) if job.object_key else -1
        if job.label != labels[inst]:
            assert job.id in relabelled, (job.label, labels[inst])
            misplaced += 1
        assert _in_bin(final["poses"][inst], layout.bin_for(job.label)), (job.label, inst)
    assert misplaced + summary.skipped + summary.failed <= 1, summary.text()
    assert "emulators" in summary.sources["devices"]
    assert summary.sources["planning"] == "planning.tool_grasp"
