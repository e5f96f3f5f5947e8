"""``cellctl`` operations commands: ``calibrate intrinsics|handeye`` and ``plan logs``.

Handlers import their services lazily (OpenCV, pymoo, trimesh) so other commands stay
quick; user mistakes raise ``CellError`` subclasses, which ``controller.cli.main`` prints
as one line (``ConfigError``: exit 2).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from controller.config import load_config


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Calibrate the camera (intrinsics or hand-eye) and rewrite the calibration file."""
    from offline.calibrate import calibrate_main, format_calibration

    cfg = load_config(Path(args.config))
    res = calibrate_main(
        cfg,
        args.action,
        sim=args.sim,
        views_dir=Path(args.views_dir) if args.views_dir else None,
        n_views=args.views,
        out=Path(args.out) if args.out else None,
        seed=args.seed if args.seed is not None else cfg.sim.seed,
    )
    print(format_calibration(res))
    if args.json:
        print(json.dumps(res.as_dict(), sort_keys=True))
    return 0


def cmd_plan_logs(args: argparse.Namespace) -> int:
    """Plan the grasps of every log in the catalogue and store them in the job store."""
    from offline.plan_logs import plan_logs_main

    cfg = load_config(Path(args.config))
    sim_sources = None
    if not args.scans_dir:
        from controller.simwiring import sim_catalogue

        sim_sources = sim_catalogue
    res = plan_logs_main(
        cfg,
        run_dir=Path(args.run_dir) if args.run_dir else None,
        scans_dir=Path(args.scans_dir) if args.scans_dir else None,
        replan_all=args.all,
        max_logs=args.logs,
        seed=args.seed,
        progress=not args.no_progress,
        sim_sources=sim_sources,
    )
    print(res.text())
    if args.json:
        print(json.dumps(res.as_dict(), sort_keys=True))
    return 0 if res.ok else 1


def add_ops_commands(sub: Any) -> None:
    """Register ``calibrate`` and ``plan``."""
    c = sub.add_parser("calibrate", help="camera calibration (Zhang, eye-to-hand)")
    c.add_argument(
        "action", choices=("intrinsics", "handeye"),
        help="intrinsics (Zhang, checkerboard views) or handeye (eye-to-hand)",
    )  # fmt: skip
    c.add_argument("--config", required=True, help="cell config (TOML)")
    c.add_argument("--sim", action="store_true", help="render the views in the simulated cell")
    c.add_argument(
        "--views-dir",
        default=None,
        help="view_XX.png + poses.json (with --sim: where the rendered views go)",
    )
    c.add_argument("--views", type=_positive, default=None, help="views to render / use")
    c.add_argument("--out", default=None, help="calibration file to write (default: the config's)")
    c.add_argument("--seed", type=int, default=None, help="--sim: scene seed (default sim.seed)")
    c.add_argument("--json", action="store_true", help="last line: the result as JSON")
    c.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("plan", help="planning ahead of production")
    ps = p.add_subparsers(dest="plan_cmd", required=True, metavar="PLAN")
    pl = ps.add_parser("logs", help="optimise the grasps of every log, store them by log_id")
    pl.add_argument("--config", required=True, help="cell config (TOML)")
    pl.add_argument("--run-dir", default=None, help="job store directory (default run.run_dir)")
    src = pl.add_mutually_exclusive_group()
    src.add_argument("--sim", action="store_true", help="the simulated scene's logs (default)")
    src.add_argument("--scans-dir", default=None, help="scanned meshes + design_joints.json")
    pl.add_argument("--all", action="store_true", help="re-plan logs that already have a plan")
    pl.add_argument("--logs", type=_positive, default=None, help="plan at most the first N")
    pl.add_argument("--seed", type=int, default=None, help="sim scene seed (default sim.seed)")
    pl.add_argument("--no-progress", action="store_true", help="no progress bar")
    pl.add_argument("--json", action="store_true", help="last line: the result as JSON")
    pl.set_defaults(func=cmd_plan_logs)
