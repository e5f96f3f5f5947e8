"""``cellctl``: the command line. Every user mistake is one clear message, never a traceback.

Exit status: 0 ok, 1 the run or command failed, 2 bad usage, bad config or a run
directory in use by another live cellctl.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from common.errors import CellError, ConfigError, RunDirBusy
from controller.config import load_config
from controller.control import COMMANDS, send_command
from controller.jobs import JobStore
from controller.machine import mermaid
from controller.tail import LogFilter, parse_since, tail_main

DEFAULT_CONFIG = Path("config/tool_sorting.toml")

Handler = Callable[[argparse.Namespace], int]
Adder = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]


def _subcommand_adders() -> tuple[Adder, ...]:
    """The modules that add the further subcommands (sim, dataset, train, bench, ...)."""
    from controller import commands, commands_device, commands_ops, commands_report, commands_sim

    return (
        commands.add_commands,
        commands_ops.add_ops_commands,
        commands_report.add_report_command,
        commands_sim.register_sim_commands,
        commands_device.add_device_command,
    )


def _run_dir(args: argparse.Namespace, cfg_run_dir: Path | None = None) -> Path:
    if args.run_dir is not None:
        return Path(args.run_dir)
    return cfg_run_dir or Path("runs/default")


def cmd_run(args: argparse.Namespace) -> int:
    """Run the cell."""
    from controller.runner import RunOptions, run_cell

    cfg = load_config(Path(args.config))
    factory = None
    if args.sim and cfg.sim.backend != "fakes":  # the fakes need no simulator (runner's own)
        from controller.simwiring import sim_factory

        factory = sim_factory
    opts = RunOptions(
        run_dir=_run_dir(args, cfg.run.run_dir),
        sim=args.sim,
        max_jobs=args.max_jobs,
        log_dir=Path(args.log_dir) if args.log_dir else None,
    )
    summary = run_cell(cfg, opts, factory)
    print(summary.text())
    if args.json:
        print(json.dumps(summary.as_dict(), sort_keys=True))
    return 0 if summary.final_state == "Done" else 1


def cmd_control(args: argparse.Namespace) -> int:
    """Send an operator command to a running controller."""
    reply = send_command(_run_dir(args), args.command)
    if args.json or args.command == "status":
        if args.json:
            print(json.dumps(reply, sort_keys=True))
        else:
            _print_status(reply)
    else:
        print(reply.get("detail", ""))
    return 0 if reply.get("ok", True) else 1


def _print_status(st: dict[str, object]) -> None:
    fault = st.get("last_fault")
    print(f"cell      {st.get('cell')}")
    print(f"state     {st.get('state')}")
    print(f"job       {st.get('job')} {st.get('job_label') or ''}".rstrip())
    print(f"counts    {st.get('counts')}")
    print(f"uptime    {st.get('uptime_s')} s")
    print(f"fault     {fault if fault else '-'}")


def cmd_jobs(args: argparse.Namespace) -> int:
    """List the jobs of a run directory."""
    run_dir = _run_dir(args)
    if not (run_dir / JobStore.FILE_NAME).exists():
        print(f"cellctl jobs: no job store in {run_dir}", file=sys.stderr)
        return 2
    with JobStore(run_dir) as store:
        jobs = store.all()
        counts = store.counts()
    if args.json:
        print(json.dumps({"jobs": [j.as_dict() for j in jobs], "counts": counts}, sort_keys=True))
        return 0
    print(f"{'id':>4} {'label':14} {'status':8} {'att':>3} {'cycle_s':>8}  last_fault")
    for j in jobs:
        cyc = f"{j.cycle_time_s:.3f}" if j.cycle_time_s is not None else "-"
        print(f"{j.id:>4} {j.label:14} {j.status:8} {j.attempts:>3} {cyc:>8}  {j.last_fault or ''}")
    print(" ".join(f"{k}={v}" for k, v in counts.items()))
    return 0


def cmd_diagram(args: argparse.Namespace) -> int:
    """Print the machine as Mermaid."""
    cell = load_config(Path(args.config)).cell.kind if args.config else args.cell
    print(mermaid(cell), end="")
    return 0


def cmd_tail(args: argparse.Namespace) -> int:
    """Show and follow the log."""
    try:
        since = parse_since(args.since) if args.since else None
    except ValueError as exc:
        print(f"cellctl tail: {exc}", file=sys.stderr)
        return 2
    path = Path(args.file) if args.file else Path(args.log_dir) / "cellctl.jsonl"
    flt = LogFilter(level=args.level, state=args.state, job=args.job, event=args.event, since=since)
    return tail_main(path, flt, args.follow, args.json, args.lines)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    p = argparse.ArgumentParser(prog="cellctl", description="Controller for robot cells.")
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run a cell")
    r.add_argument("--config", default=str(DEFAULT_CONFIG))
    r.add_argument("--sim", action="store_true", help="simulated hardware")
    r.add_argument("--max-jobs", type=int, default=None)
    r.add_argument("--run-dir", default=None)
    r.add_argument("--log-dir", default=None)
    r.add_argument("--json", action="store_true", help="last line: the summary as JSON")
    r.set_defaults(func=cmd_run)

    for c in COMMANDS:
        cp = sub.add_parser(c, help=f"operator: {c}")
        cp.add_argument("--run-dir", default=None)
        cp.add_argument("--json", action="store_true")
        cp.set_defaults(func=cmd_control, command=c)

    j = sub.add_parser("jobs", help="list jobs")
    j.add_argument("--run-dir", default=None)
    j.add_argument("--json", action="store_true")
    j.set_defaults(func=cmd_jobs)

    d = sub.add_parser("diagram", help="print the state machine as Mermaid")
    d.add_argument("--config", default=None)
    d.add_argument("--cell", choices=("tools", "logs"), default="tools")
    d.set_defaults(func=cmd_diagram)

    t = sub.add_parser("tail", help="show and follow the log")
    t.add_argument("-f", "--follow", action="store_true")
    t.add_argument("--level", choices=("debug", "info", "warning", "error"), default=None)
    t.add_argument("--state", default=None, help="state path or prefix (Grasp, Grasp_Close)")
    t.add_argument("--job", type=int, default=None)
    t.add_argument("--event", default=None)
    t.add_argument("--since", default=None, help="10m, 2h, or an ISO 8601 time")
    t.add_argument("-n", "--lines", type=int, default=None)
    t.add_argument("--log-dir", default="logs")
    t.add_argument("--file", default=None)
    t.add_argument("--json", action="store_true", help="raw JSON lines")
    t.set_defaults(func=cmd_tail)

    for adder in _subcommand_adders():
        adder(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cellctl`` console script."""
    args = build_parser().parse_args(argv)
    func: Handler = args.func
    try:
        return func(args)
    except ConfigError as exc:
        print(f"cellctl: config error: {exc}", file=sys.stderr)
        return 2
    except RunDirBusy as exc:
        print(f"cellctl: {exc}", file=sys.stderr)
        return 2
    except CellError as exc:
        print(f"cellctl: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("cellctl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`cellctl tail | head`): stop quietly, as Unix tools do.
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
