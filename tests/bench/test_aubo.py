"""The AUBO link benchmark runs end to end at a small size (numbers are not asserted)."""

from __future__ import annotations

import pytest

from bench.aubo import bench_link


@pytest.mark.parametrize("link", ["sdk", "codec"])
def test_bench_link_runs(link: str) -> None:
    """bench_link reports round trips, servo calls and a stopped move for each link."""
    out = bench_link(link, calls=50, servo_s=0.1)
    assert out["link"] == link
    assert float(out["rtt_median_us"]) > 0.0
    assert int(out["servo_joint_calls"]) > 0
    assert out["servo_moves_ok"] == 1
    assert out["stop_outcome"] == "stopped"
