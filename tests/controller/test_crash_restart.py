"""SIGKILL at random moments, restart each time: nothing lost, nothing done twice."""

from __future__ import annotations

import json
import random
import signal
import time
from collections import Counter
from pathlib import Path

import pytest
from ctlproc import start_controller

from controller.jobs import JobStore

KILLS = 22


@pytest.mark.slow
def test_sigkill_at_random_moments_loses_nothing(sock_dir: Path) -> None:
    """After 22 kills and a final clean run, every job is done once or accounted for."""
    rng = random.Random(20261212)
    cfg = {"n_objects": 70, "motion_time_s": 0.04, "max_attempts": 50}
    kills_hit = 0
    for _ in range(2 * KILLS):
        if kills_hit >= KILLS:
            break
        proc = start_controller(sock_dir, **cfg)
        time.sleep(rng.uniform(0.05, 1.5))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills_hit += 1
        proc.communicate(timeout=30)
    final = start_controller(sock_dir, **cfg)
    out, err = final.communicate(timeout=120)
    assert final.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["final_state"] == "Done"
    assert kills_hit >= 20
    assert summary["recovered_after_crash"] <= 1

    world = json.loads((sock_dir / "fake_world.json").read_text())
    objects = {o["key"]: o for o in world["objects"]}
    with JobStore(sock_dir) as store:
        assert store.integrity_ok()
        jobs = store.all()
        counts = store.counts()
        events = {j.id: [e for _, e, _ in store.events(j.id)] for j in jobs}
    assert counts["pending"] == 0
    assert counts["active"] == 0

    # No object went into a bin twice, and each done job's object is in its bin.
    assert all(o["drops"] <= 1 for o in objects.values())
    done_keys = Counter(j.object_key for j in jobs if j.status == "done")
    assert all(n == 1 for n in done_keys.values()), done_keys
    for key in done_keys:
        assert objects[str(key)]["drops"] == 1
    # A binned object always has its done job, even when its drop landed just before a
    # kill (the release is one intent in the store: the restart books it done).
    closed = {j.object_key: j.status for j in jobs}
    for key, o in objects.items():
        if o["drops"] == 1:
            assert done_keys[key] == 1, key
        if o["state"] == "scene":
            assert closed.get(key) in ("skipped", "failed"), key
    # Attempts are counted: one per activation, and crashes show as recoveries.
    for j in jobs:
        assert j.attempts == events[j.id].count("activated") + events[j.id].count("regrasp")
        assert j.crash_recoveries == events[j.id].count("recovered_after_crash")
    assert sum(j.crash_recoveries for j in jobs) >= 1
    assert len(objects) == sum(o["drops"] for o in objects.values()) + sum(
        1 for o in objects.values() if o["state"] == "scene"
    )
