"""The e-stop benchmark runs both arms against their emulators and reports (never judges)."""

from __future__ import annotations

import math

from bench.estop import format_estop_bench, run_estop_bench
from controller.cli import build_parser

TIMED = tuple(
    f"{prefix}_{p}_{unit}"
    for prefix, unit in (
        ("rsi_stop", "ms"),
        ("rsi_stop", "cycles"),
        ("aubo_stop", "ms"),
        ("aubo_stop_request", "ms"),
        ("socket_to_handler", "ms"),
        ("command_reply", "ms"),
    )
    for p in ("p50", "p99", "max")
)


def test_short_run_finds_a_stop_on_each_arm_in_every_trial() -> None:
    """Five trials report every documented field, finite and positive, with both arms'
    standstill found in each trial (the latencies themselves are not asserted)."""
    d = run_estop_bench(trials=5, seed=3)
    assert d["trials"] == 5
    assert d["cycle_ms"] == 4
    assert d["rsi_stops_found"] == 5
    assert d["aubo_stops_found"] == 5
    for key in (*TIMED, "load_1m", "load_5m", "load_15m"):
        value = float(d[key])
        assert math.isfinite(value), key
        assert value >= 0.0 if key.startswith("load") else value > 0.0, key
    for prefix in ("rsi_stop", "aubo_stop"):
        assert float(d[f"{prefix}_p50_ms"]) <= float(d[f"{prefix}_max_ms"])
    text = format_estop_bench(d)
    assert "KUKA RSI first zero-velocity AK" in text
    assert "stops found: RSI 5/5, AUBO 5/5" in text


def test_cellctl_bench_estop_is_registered() -> None:
    """``cellctl bench estop --trials N --seed S --json`` parses to the benchmark's handler."""
    args = build_parser().parse_args(["bench", "estop", "--trials", "7", "--seed", "2", "--json"])
    assert (args.trials, args.seed, args.json) == (7, 2, True)
    assert args.func.__name__ == "cmd_bench_estop"
