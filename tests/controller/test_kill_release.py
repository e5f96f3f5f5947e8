"""SIGKILL the controller at every step of the carry and the release, over and over:
every tool ends in its bin booked done exactly once (none lost, none twice, none skipped
after it was delivered)."""

from __future__ import annotations

import json
import random
from collections import Counter
from pathlib import Path

import pytest
from ctlproc import start_controller

from cells.fakes import CRASH_POINTS, CrashPlan
from controller.jobs import JobStore

KILLS = 100


@pytest.mark.slow
def test_kills_at_every_step_of_carry_and_release_book_each_tool_once(sock_dir: Path) -> None:
    """100 kills, the five moments in turn (shuffled each round), then a clean run."""
    rng = random.Random(20261221)
    cfg = {"n_objects": 45, "motion_time_s": 0.0, "max_attempts": 50}
    kills: Counter[str] = Counter()
    order: list[str] = []
    while sum(kills.values()) < KILLS:
        if not order:
            order = rng.sample(CRASH_POINTS, len(CRASH_POINTS))
        point = order.pop()
        (sock_dir / CrashPlan.FILE).write_text(json.dumps([point]))
        proc = start_controller(sock_dir, **cfg)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == -9, f"{point}: exited {proc.returncode} unkilled: {err[-400:]}"
        kills[point] += 1
    (sock_dir / CrashPlan.FILE).write_text("[]")
    final = start_controller(sock_dir, **cfg)
    out, err = final.communicate(timeout=120)
    assert final.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1])["final_state"] == "Done"
    assert all(kills[p] >= KILLS // len(CRASH_POINTS) for p in CRASH_POINTS), kills

    world = json.loads((sock_dir / "fake_world.json").read_text())
    with JobStore(sock_dir) as store:
        assert store.integrity_ok()
        jobs = store.all()
        counts = store.counts()
    assert counts["pending"] == counts["active"] == 0
    assert counts["skipped"] == counts["failed"] == 0, [j.last_fault for j in jobs]
    done = Counter(j.object_key for j in jobs if j.status == "done")
    for obj in world["objects"]:
        assert obj["state"] == "binned", obj  # nothing lost on the bed or in the jaws
        assert obj["drops"] == 1, obj  # into its bin once
        assert done[obj["key"]] == 1, (obj["key"], done[obj["key"]])  # booked done once
    assert len(done) == len(world["objects"])
    assert any(j.crash_recoveries for j in jobs)
