"""``cellctl report RUN_DIR``: an HTML report with plots of what a run left behind.

A run directory that is missing or holds nothing to report on is one line on stderr and
exit status 2; the report's pieces live in ``controller.report`` (numbers) and
``controller.report_plots`` (plots and page).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from controller.cli import register


def cmd_report(args: argparse.Namespace) -> int:
    """Write the report of a run directory."""
    from controller.report import ReportConfig, ReportError, build_report, readme_results_table

    cfg = ReportConfig(
        log_dir=Path(args.log_dir) if args.log_dir else None,
        weights_dir=Path(args.weights_dir) if args.weights_dir else None,
        timeline_jobs=args.last,
    )
    try:
        index = build_report(Path(args.run_dir), Path(args.out) if args.out else None, cfg)
    except ReportError as exc:
        print(f"cellctl report: {exc}", file=sys.stderr)
        return 2
    print(f"report written: {index}")
    if args.readme:
        summary = json.loads((index.parent / "summary.json").read_text(encoding="utf-8"))
        print(readme_results_table(summary), end="")
    return 0


def _add(sub: Any) -> None:
    p = sub.add_parser("report", help="HTML report with plots of a run directory")
    p.add_argument("run_dir", help="the run directory (jobs.sqlite, logs/)")
    p.add_argument("--out", default=None, help="output folder (default RUN_DIR/report)")
    p.add_argument("--log-dir", default=None, help="JSON-lines logs (default RUN_DIR/logs)")
    p.add_argument("--weights-dir", default=None, help="PR curves / metrics JSON folder")
    p.add_argument("--last", type=int, default=12, help="jobs on the state timeline")
    p.add_argument("--readme", action="store_true", help="also print the README results table")
    p.set_defaults(func=cmd_report)


register(_add)
