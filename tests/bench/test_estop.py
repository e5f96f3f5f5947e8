"""The e-stop benchmark runs both arms against their emulators and reports (never judges)."""

from __future__ import annotations

import math

from bench.estop import format_estop_bench, run_estop_bench
from controller.cli import build_parser

TIMED = tuple(
    f"{prefix}_{p}_{unit}"
    for kind in ("halt", "stop")
    for prefix, unit in (
        (f"rsi_{kind}", "ms"),
        (f"rsi_{kind}", "cycles"),
        (f"rsi_{kind}_from_handler", "ms"),
        (f"rsi_{kind}_from_handler", "cycles"),
        (f"aubo_{kind}", "ms"),
        (f"aubo_{kind}_request", "ms"),
    )
    for p in ("p50", "p99", "max")
) + tuple(
    f"{prefix}_{p}_ms"
    for prefix in ("socket_to_handler", "command_reply")
    for p in ("p50", "p99", "max")
)
LOADS = ("load_1m", "load_5m", "load_15m", "load_end_1m", "load_end_5m", "load_end_15m")


def test_short_run_finds_a_halt_and_a_stop_on_each_arm_in_every_trial() -> None:
    """Three e-stops and three controlled stops report every documented field, finite and
    positive, with both arms' standstill found in each trial (the latencies themselves
    are not asserted)."""
    d = run_estop_bench(trials=3, seed=3)
    assert d["trials"] == 3
    assert d["cycle_ms"] == 4
    for kind in ("halt", "stop"):
        assert d[f"rsi_{kind}s_found"] == 3, kind
        assert d[f"aubo_{kind}s_found"] == 3, kind
    for key in (*TIMED, *LOADS):
        value = float(d[key])
        assert math.isfinite(value), key
        assert value >= 0.0 if key.startswith("load") else value > 0.0, key
    for prefix in ("rsi_halt", "aubo_halt", "rsi_stop", "aubo_stop"):
        assert float(d[f"{prefix}_p50_ms"]) <= float(d[f"{prefix}_max_ms"])
    text = format_estop_bench(d)
    assert "KUKA RSI first zero-velocity AK" in text
    assert "AUBO stopMove(quick) at the controller" in text
    assert "found: halts RSI 3/3, AUBO 3/3; stops RSI 3/3, AUBO 3/3" in text


def test_cellctl_bench_estop_is_registered() -> None:
    """``cellctl bench estop --trials N --seed S --json`` parses to the benchmark's handler."""
    args = build_parser().parse_args(["bench", "estop", "--trials", "7", "--seed", "2", "--json"])
    assert (args.trials, args.seed, args.json) == (7, 2, True)
    assert args.func.__name__ == "cmd_bench_estop"
