"""``cellctl selfcheck``: connect every configured device and run only the self-check.

``cellctl selfcheck --config FILE [--sim] [--timeout-s S]`` prints one line per device,
``device | result | detail``: a device that cannot be reached (refused, no serial port,
no RealSense, a robot that sends nothing) is one line saying so, never a traceback.
With ``--sim`` the devices are the emulators of the sim host (``controller.simwiring``).
Exit status 0 when every device passed, 3 when one could not be connected, 1 when all
connected and one failed its check; ``--json`` adds the table as JSON.

``register_sim_commands(sub)`` adds the subcommand to ``cellctl``'s parser
(``controller.cli.build_parser`` calls it).
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path
from typing import Any

from cells.devices import CellDevices, parse_entries
from controller.cliutil import (
    add_config_option,
    add_json_option,
    add_run_dir_option,
    config_path,
    log_dir_of,
    print_result,
)
from controller.config import CellConfig, load_config
from controller.exitcodes import ExitCode
from controller.logs import configure_logging, shutdown_logging
from states.services import DeviceCheck


def run_selfcheck(
    config: Path, sim: bool, timeout_s: float, log_dir: Path | None = None
) -> tuple[list[DeviceCheck], float]:
    """Connect, self-check, close; the table rows and the seconds it took.

    Log lines go to ``selfcheck.jsonl`` in ``log_dir`` (default: the run directory's logs,
    ``RUN_DIR/logs``).
    """
    cfg = load_config(config)
    configure_logging(log_dir or log_dir_of(cfg.run.run_dir, cfg), "selfcheck.jsonl", console=False)
    try:
        return _selfcheck(cfg, sim, timeout_s)
    finally:
        shutdown_logging()


def _selfcheck(cfg: CellConfig, sim: bool, timeout_s: float) -> tuple[list[DeviceCheck], float]:
    t0 = time.monotonic()
    host: Any = None
    if sim:
        from controller.simwiring import start_sim_devices

        devices, host, _ = start_sim_devices(cfg)
    else:
        sec = cfg.section("devices")
        data = sec.data if sec is not None else {}
        robots = cfg.section("robots")
        devices = CellDevices(
            parse_entries(data, sec.file if sec else cfg.source_file),
            robots.data if robots is not None else {},
        )
    try:
        connected = devices.connect_all(timeout_s)
        failed = {c.device: c for c in connected if not c.ok}
        rows = list(failed.values())
        if len(failed) < len(connected):
            for c in devices.self_check(timeout_s):
                if c.device not in failed:
                    rows.append(c)
    finally:
        with contextlib.suppress(Exception):
            devices.close_all()
        if host is not None:
            host.stop()
    order = {d.name: i for i, d in enumerate(devices.entries)}
    rows.sort(key=lambda c: order.get(c.device, len(order)))
    return rows, time.monotonic() - t0


def format_table(rows: list[DeviceCheck]) -> str:
    """``device | result | detail`` lines with aligned columns."""
    width = max([len("device"), *(len(r.device) for r in rows)])
    lines = [f"{'device':<{width}} | result | detail"]
    lines += [f"{r.device:<{width}} | {'ok' if r.ok else 'FAIL':<6} | {r.detail}" for r in rows]
    return "\n".join(lines)


def cmd_selfcheck(args: argparse.Namespace) -> int:
    """The ``selfcheck`` subcommand."""
    if args.log_dir:
        log_dir: Path | None = Path(args.log_dir)
    elif args.run_dir:
        log_dir = log_dir_of(Path(args.run_dir))
    else:
        log_dir = None
    rows, took_s = run_selfcheck(config_path(args), args.sim, args.timeout_s, log_dir)
    bad = sum(not r.ok for r in rows)
    text = (
        f"{format_table(rows)}\n{len(rows) - bad} of {len(rows)} devices passed in {took_s:.1f} s"
    )
    unreachable = any(not r.reachable for r in rows)
    res = {
        "ok": bad == 0 and bool(rows),
        "took_s": round(took_s, 3),
        "devices": [
            {"device": r.device, "ok": r.ok, "reachable": r.reachable, "detail": r.detail}
            for r in rows
        ],
    }
    print_result(res, args.json, text)
    if bad == 0 and rows:
        return ExitCode.OK
    return ExitCode.UNREACHABLE if unreachable else ExitCode.FAILED


def register_sim_commands(sub: Any) -> None:
    """Add ``selfcheck`` to ``cellctl``'s subcommands."""
    p = sub.add_parser("selfcheck", help="connect the devices and run the self-check only")
    add_config_option(p)
    p.add_argument("--sim", action="store_true", help="the emulated devices of the sim host")
    p.add_argument("--timeout-s", type=float, default=10.0, help="per step (connect, check)")
    add_run_dir_option(p)
    p.add_argument(
        "--log-dir", default=None, help="where selfcheck.jsonl goes (default RUN_DIR/logs)"
    )
    add_json_option(p)
    p.set_defaults(func=cmd_selfcheck)
