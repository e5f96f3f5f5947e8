"""The RSI benchmark runs driver against emulator and reports its numbers (not judged)."""

from __future__ import annotations

from bench.rsi import format_rsi_bench, run_rsi_bench


def test_short_bench_reports_every_number_and_keeps_axiscorr() -> None:
    """A 1.5 s run calls the load, answers the robot, ends cleanly and formats a report."""
    calls: list[int] = []

    def load() -> None:
        calls.append(sum(i * i for i in range(20_000)))

    d = run_rsi_bench(1.5, 4, load)
    assert d["load_calls"] == len(calls) > 0
    assert int(d["answers"]) > 50
    assert d["corrections_outside_axiscorr"] == 0
    assert d["robot_stop_reason"] in ("stop_requested", "stopped")  # never a robot-side stop
    assert int(d["robot_cycles"]) >= int(d["answers"]) - 1
    for key in ("latency_p50_us", "latency_p99_us", "latency_p999_us", "latency_max_us"):
        assert float(d[key]) > 0.0
    assert float(d["latency_p50_us"]) <= float(d["latency_max_us"])
    assert 0.0 <= float(d["late_fraction"]) <= 1.0
    text = format_rsi_bench(d)
    assert "late answers" in text
    assert "emulator send jitter" in text
