"""E-stop benchmark: operator ``estop`` on the real socket to each arm's commanded standstill.

One KUKA (``KukaRsiDriver`` against the RSI emulator, UDP, its own process) and one AUBO
i5 (``AuboArm`` over the vendor SDK against the ARCS emulator, TCP, its own process)
move at once; a ``ControlServer`` on a temporary run directory answers ``estop`` by
calling ``halt_now()`` on both, as ``CellMachine.request`` does through
``devices.halt_all_now()``. As the baseline, in the same run, it answers ``stop`` with
the controlled stop ``stop_now()`` on both (what ``estop`` did before the halt; here
only: the controller's ``stop`` finishes the job). ``trials`` e-stops and as many
controlled stops alternate, which goes first alternating too. Per trial:

1. both arms start a long joint move, all six axes toward the far end of their range
   (RSI: ±18 deg from the start pose at half speed; AUBO: ±2.5 rad at full speed);
2. after a seeded random wait in ``[wait_min_s, wait_max_s]`` (both arms still moving),
   ``send_command(run_dir, "estop" or "stop")``, with ``time.monotonic_ns`` read just
   before sending; after a halt both arms are released (``release_halt``, as the
   operator's ``reset`` does) before the next trial;
3. RSI: the first ``<Sen>`` the robot read after that moment whose AK equals the one
   before it (zero commanded velocity: at once after a halt, at the end of the brake
   ramp after a stop), by the emulator's own time stamps, from the command's send and
   from the handler's receipt; AUBO: when the stop request (``stopMove`` quick for a
   halt, ``stopJoint`` for a stop) reached the controller and when the motion it
   interrupted came to rest (commanded velocity zero, on the emulator's 4 ms tick).

Both sides stamp ``time.monotonic_ns`` (CLOCK_MONOTONIC, system-wide on Linux), so the
differences across processes are meaningful. The braking ramps are part of the stop's
figure: RSI brakes with the responder's ruckig limits, AUBO at
``stop_deceleration_rad_s2``. Reported: p50 / p99 / max per arm and per kind in ms (RSI
also in cycles), the socket-to-handler time, and the load average before and after.

Run it: ``cellctl bench estop --trials 100 --seed 0 [--json]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing as mp
import os
import random
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from controller.control import ControlServer, send_command
from drivers.base import Arm, JointPath, MotionOutcome, MotionResult

if TYPE_CHECKING:  # the drivers load ruckig and the SDK: imported when the bench runs
    from drivers.aubo.driver import AuboArm
    from drivers.kuka_rsi.driver import KukaRsiDriver
    from drivers.sim.aubo_emulator import StopRecord
    from drivers.sim.rsi_emulator import RsiEmulatorConfig

_RSI_TARGET_DEG = 18.0  # inside the bench config's ±20 deg AXISCORR
_RSI_SPEED_SCALE = 0.5  # 30 deg/s: at the longest wait the arm is moving, not yet braking
_AUBO_TARGET_RAD = 2.5  # inside the i5's ±3.05 rad
_MOVE_TIMEOUT_S = 30.0
_CONNECT_TIMEOUT_S = 30.0
_TRIAL_S = 4.0  # generous upper bound of one trial, for the robot's run time and records
_PCTS = (50.0, 99.0, 100.0)
_HALT, _STOP = "halt", "stop"
_COMMANDS = {"estop": _HALT, "stop": _STOP}  # socket command -> what the handler does
_Joints = Sequence[float] | NDArray[np.float64]
_NEVER_NS = 2**63 - 1


@dataclass(frozen=True)
class EstopTrial:
    """One trial's stamps (``time.monotonic_ns``) and outcomes; ``None``: not found."""

    kind: str  # _HALT or _STOP
    wait_s: float
    sent_ns: int
    handled_ns: int | None
    replied_ns: int
    rsi_outcome: MotionOutcome
    aubo_outcome: MotionOutcome
    rsi_moving_at_estop: bool
    rsi_rest_ns: int | None
    aubo_request_ns: int | None
    aubo_rest_ns: int | None


def _start_move(arm: Arm, path: JointPath) -> Callable[[], MotionResult]:
    """Run ``arm.move_path`` on its own thread; the returned call waits for its result
    (and re-raises what it raised)."""
    result: list[MotionResult] = []
    error: list[BaseException] = []

    def run() -> None:
        try:
            result.append(arm.move_path(path, timeout_s=_MOVE_TIMEOUT_S))
        except BaseException as exc:  # handed to the caller by join()
            error.append(exc)

    thread = threading.Thread(target=run, name=f"estop-bench-{arm.name}", daemon=True)
    thread.start()

    def join() -> MotionResult:
        thread.join(_MOVE_TIMEOUT_S + 10.0)
        if error:
            raise error[0]
        if not result:
            raise TimeoutError(f"{arm.name}: move_path did not return")
        return result[0]

    return join


def _far_end(q_rad: _Joints, centre_rad: _Joints, half_rad: float, speed_scale: float) -> JointPath:
    """All axes toward the end of ``centre ± half`` away from where axis 1 is now."""
    sign = -1.0 if q_rad[0] > centre_rad[0] else 1.0
    target = tuple(float(c) + sign * half_rad for c in centre_rad)
    return JointPath((target,), max_speed_scale=speed_scale, label="estop_bench")


def _first_between(stamps_ns: Sequence[int], after_ns: int, before_ns: int) -> int | None:
    return next((s for s in stamps_ns if after_ns < s < before_ns), None)


def _rsi_rest(
    ak_deg: NDArray[np.float64], t_ns: NDArray[np.int64], sent_ns: int
) -> tuple[bool, int | None]:
    """(moving when the command left, time of the first unchanged AK read after it)."""
    i = int(np.searchsorted(t_ns, sent_ns, side="right"))  # first record after the send
    if i < 2 or i >= len(t_ns):
        return False, None
    moving = not np.array_equal(ak_deg[i - 1], ak_deg[i - 2])
    same = np.all(ak_deg[i:] == ak_deg[i - 1 : -1], axis=1)
    hits = np.flatnonzero(same)
    return moving, (int(t_ns[i + hits[0]]) if hits.size else None)


def _percentiles(values: Sequence[float], prefix: str, unit: str) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    p = np.percentile(v, _PCTS) if v.size else np.full(3, math.nan)
    return {
        f"{prefix}_{name}_{unit}": float(x)
        for name, x in zip(("p50", "p99", "max"), p, strict=True)
    }


def run_estop_bench(
    trials: int = 100,
    seed: int = 0,
    cycle_ms: int = 4,
    wait_min_s: float = 0.1,
    wait_max_s: float = 0.5,
) -> dict[str, float | int]:
    """``trials`` e-stops (halts) and ``trials`` controlled stops of both arms against
    their emulators, alternating; numbers, never a verdict.

    Keys: ``trials, seed, cycle_ms, wait_min_s, wait_max_s``; ``load_1m, load_5m,
    load_15m`` (``os.getloadavg()`` at the start) and ``load_end_1m, load_end_5m,
    load_end_15m`` (at the end); per kind ``k`` in ``halt`` (``estop``: ``halt_now``) and
    ``stop`` (the baseline: ``stop_now``), ``rsi_<k>s_found, aubo_<k>s_found`` (trials
    whose arm was moving at the command, ended STOPPED and reached rest before the next
    trial) and ``<what>_{p50,p99,max}_ms`` from the command's send for ``rsi_<k>`` (also
    ``_cycles``), ``aubo_<k>`` (commanded velocity zero), ``aubo_<k>_request`` (the
    stop request at the controller), and from the handler's receipt for
    ``rsi_<k>_from_handler`` (also ``_cycles``); over all trials ``socket_to_handler``
    and ``command_reply``.
    """
    from bench.rsi import _config  # the RSI bench's driver settings
    from drivers.aubo.config import AuboConfig
    from drivers.aubo.driver import AuboArm
    from drivers.kuka_rsi.driver import KukaRsiDriver
    from drivers.sim.aubo_emulator import AuboEmulatorProcess
    from drivers.sim.rsi_emulator import emulator_config_for

    if trials < 1 or not 0.0 < wait_min_s <= wait_max_s:
        raise ValueError("trials >= 1 and 0 < wait_min_s <= wait_max_s needed")
    load_1m, load_5m, load_15m = os.getloadavg()
    rng = random.Random(seed)
    rsi_cfg = _config(cycle_ms)
    robot_s = 2 * trials * _TRIAL_S + 60.0
    out: list[EstopTrial] = []
    with (
        tempfile.TemporaryDirectory(prefix="estop") as run_dir,
        AuboEmulatorProcess(q0_rad=(0.0,) * 6) as aubo_emu,
        KukaRsiDriver(rsi_cfg) as rsi,
    ):
        port = rsi.listen(timeout_s=_CONNECT_TIMEOUT_S)
        emu_cfg = emulator_config_for(
            rsi_cfg,
            port,
            late_limit=10_000,  # a loaded machine must not end RSI mid-benchmark
            rt_priority=30,
            record_capacity=max(1 << 17, math.ceil(robot_s / rsi_cfg.cycle_s)),
        )
        aubo_cfg = AuboConfig(name="aubo_bench", host="127.0.0.1", port=aubo_emu.port)
        with _rsi_robot(emu_cfg, robot_s) as robot, AuboArm(aubo_cfg) as aubo:
            rsi.connect(timeout_s=_CONNECT_TIMEOUT_S)
            aubo.connect(timeout_s=_CONNECT_TIMEOUT_S)
            handled: list[int] = []

            def handler(cmd: str) -> dict[str, Any]:
                kind = _COMMANDS.get(cmd)
                if kind is None:
                    return {"ok": False, "detail": "the e-stop bench serves estop and stop"}
                handled.append(time.monotonic_ns())
                for arm in (rsi, aubo):  # as Devices.halt_all_now: each, never blocking
                    if kind == _HALT:
                        arm.halt_now()
                    else:
                        arm.stop_now()
                return {"ok": True, "detail": "arms halted" if kind == _HALT else "arms braking"}

            server = ControlServer(Path(run_dir), handler)
            server.start()
            try:
                for kind in _kinds(trials):
                    wait_s = rng.uniform(wait_min_s, wait_max_s)
                    out.append(_trial(rsi, aubo, Path(run_dir), kind, wait_s, handled))
                record: StopRecord = aubo_emu.control("stop_record")
            finally:
                server.stop()
            rsi.close()  # Stop=1: the robot leaves RSI and sends its records
            if not robot.poll(5.0):
                robot.send("stop")
            _stats, _periods, ak_deg, ak_ns = robot.recv()
    # A trial's stops must land before the next trial's command, or they are not its own.
    ends_ns = [t.sent_ns for t in out[1:]] + [_NEVER_NS]
    rows = [_score(t, end, ak_deg, ak_ns, record) for t, end in zip(out, ends_ns, strict=True)]
    loads = ((load_1m, load_5m, load_15m), os.getloadavg())
    return _summary(rows, seed, cycle_ms, loads, wait_min_s, wait_max_s)


def _kinds(trials: int) -> Iterator[str]:
    """``trials`` halts and ``trials`` stops in pairs, which goes first alternating."""
    for i in range(trials):
        yield from (_HALT, _STOP) if i % 2 == 0 else (_STOP, _HALT)


@contextlib.contextmanager
def _rsi_robot(config: RsiEmulatorConfig, seconds: float) -> Iterator[Connection]:
    """The RSI emulator in its own process (as ``bench.rsi``); yields its pipe, and on
    the way out makes sure the process has ended."""
    from bench.rsi import _Q0_RAD
    from drivers.sim.rsi_emulator import run_emulator_process

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(
        target=run_emulator_process, args=(config, _Q0_RAD, seconds, child), daemon=True
    )
    proc.start()
    child.close()
    try:
        yield parent
    finally:
        if proc.is_alive():
            with contextlib.suppress(OSError):
                parent.send("stop")
            proc.join(10.0)
        if proc.is_alive():
            proc.terminate()
            proc.join(5.0)
        parent.close()


def _trial(
    rsi: KukaRsiDriver, aubo: AuboArm, run_dir: Path, kind: str, wait_s: float, handled: list[int]
) -> EstopTrial:
    """Move both arms, halt or stop them through the socket after ``wait_s``, await both
    (after a halt release both, as the operator's reset does)."""
    n_handled = len(handled)
    half_rad = math.radians(_RSI_TARGET_DEG)
    q_rsi = rsi.joint_positions_rad()
    rsi_path = _far_end(q_rsi, rsi.start_pose_rad, half_rad, _RSI_SPEED_SCALE)
    aubo_path = _far_end(aubo.joint_positions_rad(), (0.0,) * 6, _AUBO_TARGET_RAD, 1.0)
    joins = (_start_move(rsi, rsi_path), _start_move(aubo, aubo_path))
    time.sleep(wait_s)
    sent_ns = time.monotonic_ns()
    reply = send_command(run_dir, "estop" if kind == _HALT else "stop")
    replied_ns = time.monotonic_ns()
    rsi_result, aubo_result = (join() for join in joins)
    if kind == _HALT:
        for arm in (rsi, aubo):
            arm.release_halt()
    return EstopTrial(
        kind=kind,
        wait_s=wait_s,
        sent_ns=sent_ns,
        handled_ns=handled[n_handled] if reply.get("ok") and len(handled) > n_handled else None,
        replied_ns=replied_ns,
        rsi_outcome=rsi_result.outcome,
        aubo_outcome=aubo_result.outcome,
        rsi_moving_at_estop=False,
        rsi_rest_ns=None,
        aubo_request_ns=None,
        aubo_rest_ns=None,
    )


def _score(
    t: EstopTrial,
    end_ns: int,
    ak_deg: NDArray[np.float64],
    ak_ns: NDArray[np.int64],
    record: StopRecord,
) -> EstopTrial:
    """Fill in the emulators' stamps of one trial (read after the run), up to ``end_ns``."""
    moving, rsi_rest = _rsi_rest(ak_deg, ak_ns, t.sent_ns)
    return replace(
        t,
        rsi_moving_at_estop=moving,
        rsi_rest_ns=rsi_rest if rsi_rest is not None and rsi_rest < end_ns else None,
        aubo_request_ns=_first_between(record.requested_ns, t.sent_ns, end_ns),
        aubo_rest_ns=_first_between(record.rest_ns, t.sent_ns, end_ns),
    )


def _ms(a_ns: int, b_ns: int | None) -> float | None:
    return None if b_ns is None else (b_ns - a_ns) / 1e6


def _kind_summary(rows: Sequence[EstopTrial], kind: str, cycle_ms: int) -> dict[str, float | int]:
    """The ``<arm>_<kind>`` figures of the trials of one kind."""

    def found(values: Sequence[float | None]) -> list[float]:
        return [v for v in values if v is not None]

    mine = [r for r in rows if r.kind == kind]
    rsi_ok = [r for r in mine if r.rsi_outcome is MotionOutcome.STOPPED and r.rsi_moving_at_estop]
    aubo_ok = [r for r in mine if r.aubo_outcome is MotionOutcome.STOPPED]
    rsi_ms = found([_ms(r.sent_ns, r.rsi_rest_ns) for r in rsi_ok])
    rsi_rx_ms = found(
        [_ms(r.handled_ns, r.rsi_rest_ns) for r in rsi_ok if r.handled_ns is not None]
    )
    aubo_ms = found([_ms(r.sent_ns, r.aubo_rest_ns) for r in aubo_ok])
    aubo_req_ms = found([_ms(r.sent_ns, r.aubo_request_ns) for r in aubo_ok])
    rsi, aubo = f"rsi_{kind}", f"aubo_{kind}"
    return {
        f"{rsi}s_found": len(rsi_ms),
        f"{aubo}s_found": len(aubo_ms),
        **_percentiles(rsi_ms, rsi, "ms"),
        **_percentiles([v / cycle_ms for v in rsi_ms], rsi, "cycles"),
        **_percentiles(rsi_rx_ms, f"{rsi}_from_handler", "ms"),
        **_percentiles([v / cycle_ms for v in rsi_rx_ms], f"{rsi}_from_handler", "cycles"),
        **_percentiles(aubo_ms, aubo, "ms"),
        **_percentiles(aubo_req_ms, f"{aubo}_request", "ms"),
    }


def _summary(
    rows: Sequence[EstopTrial],
    seed: int,
    cycle_ms: int,
    loads: tuple[tuple[float, float, float], tuple[float, float, float]],
    wait_min_s: float,
    wait_max_s: float,
) -> dict[str, float | int]:
    handler_ms = [v for v in (_ms(r.sent_ns, r.handled_ns) for r in rows) if v is not None]
    reply_ms = [(r.replied_ns - r.sent_ns) / 1e6 for r in rows]
    (l1, l5, l15), (e1, e5, e15) = loads
    return {
        "trials": sum(r.kind == _HALT for r in rows),
        "seed": seed,
        "cycle_ms": cycle_ms,
        "wait_min_s": wait_min_s,
        "wait_max_s": wait_max_s,
        "load_1m": l1,
        "load_5m": l5,
        "load_15m": l15,
        "load_end_1m": e1,
        "load_end_5m": e5,
        "load_end_15m": e15,
        **_kind_summary(rows, _HALT, cycle_ms),
        **_kind_summary(rows, _STOP, cycle_ms),
        **_percentiles(handler_ms, "socket_to_handler", "ms"),
        **_percentiles(reply_ms, "command_reply", "ms"),
    }


def format_estop_bench(d: dict[str, float | int]) -> str:
    """The table: per arm p50 / p99 / max from the command to standstill, halt and stop."""

    def row(label: str, key: str, unit: str = "ms") -> str:
        cells = (f"{float(d[f'{key}_{p}_{unit}']):10.2f}" for p in ("p50", "p99", "max"))
        return f"    {label:<40}{''.join(cells)}  {unit}"

    def kind_rows(kind: str, request: str) -> list[str]:
        return [
            row("KUKA RSI first zero-velocity AK", f"rsi_{kind}"),
            row("", f"rsi_{kind}", "cycles"),
            row("KUKA RSI, from the handler's receipt", f"rsi_{kind}_from_handler"),
            row("", f"rsi_{kind}_from_handler", "cycles"),
            row("AUBO commanded velocity zero", f"aubo_{kind}"),
            row(f"AUBO {request} at the controller", f"aubo_{kind}_request"),
        ]

    n = d["trials"]
    return "\n".join(
        [
            f"E-stop bench: {n} e-stops (halt_now) and {n} controlled stops (stop_now), "
            f"alternating, seed {d['seed']}, wait {d['wait_min_s']}-{d['wait_max_s']} s, "
            f"RSI cycle {d['cycle_ms']} ms",
            f"  load (1/5/15 min): {d['load_1m']:.2f} {d['load_5m']:.2f} "
            f"{d['load_15m']:.2f} at the start, {d['load_end_1m']:.2f} {d['load_end_5m']:.2f} "
            f"{d['load_end_15m']:.2f} at the end",
            f"  {'from the command sent to':<42}{'p50':>10}{'p99':>10}{'max':>10}",
            "  `estop`: halt_now",
            *kind_rows(_HALT, "stopMove(quick)"),
            "  baseline `stop`: stop_now, the controlled stop",
            *kind_rows(_STOP, "stopJoint"),
            row("socket to handler (all trials)", "socket_to_handler"),
            row("command reply (all trials)", "command_reply"),
            f"  found: halts RSI {d['rsi_halts_found']}/{n}, AUBO {d['aubo_halts_found']}/{n}; "
            f"stops RSI {d['rsi_stops_found']}/{n}, AUBO {d['aubo_stops_found']}/{n}",
        ]
    )


def cmd_bench_estop(args: argparse.Namespace) -> int:
    """Run the benchmark; print the table (and with ``--json`` one JSON line)."""
    from controller.logs import configure_logging, shutdown_logging

    configure_logging(Path(args.log_dir), "bench_estop.jsonl", console=False)
    try:
        res = run_estop_bench(args.trials, args.seed)
    finally:
        shutdown_logging()
    print(format_estop_bench(res))
    if args.json:
        print(json.dumps(res, sort_keys=True))
    return 0


def add_parser(sub: Any) -> None:
    """``bench estop`` under ``cellctl bench``."""
    p = sub.add_parser(
        "estop", help="operator estop (halt) and controlled stop to each arm's standstill"
    )
    p.add_argument("--trials", type=int, default=100, help="e-stops (as many stops too)")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--log-dir", default="runs/bench/estop", help="the drivers' JSON logs")
    p.add_argument("--json", action="store_true", help="last line: the result as JSON")
    p.set_defaults(func=cmd_bench_estop)
