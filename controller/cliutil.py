"""What every ``cellctl`` subcommand shares: the run directory and log location rules,
``--json`` output, and the options that say them.

One rule for the run directory, used by every command that reads or writes one:
``--run-dir`` if given, else ``run.run_dir`` of ``--config`` (default
``config/tool_sorting.toml``), else ``runs/default`` when there is no such file. The logs
of a run are always ``RUN_DIR/<logging.dir>`` (``logging.dir`` is relative to the run
directory, default ``logs``), so ``cellctl run``, ``tail``, ``selfcheck`` and ``report``
meet in the same place.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from controller.config import CellConfig, load_config

DEFAULT_CONFIG = Path("config/tool_sorting.toml")
DEFAULT_RUN_DIR = Path("runs/default")


def add_config_option(p: argparse.ArgumentParser, required: bool = False) -> None:
    """``--config FILE``."""
    if required:
        p.add_argument("--config", required=True, help="cell config (TOML)")
    else:
        p.add_argument(
            "--config",
            default=None,
            help=f"cell config (TOML; default {DEFAULT_CONFIG})",
        )


def add_run_dir_option(p: argparse.ArgumentParser) -> None:
    """``--run-dir DIR`` with the one rule's help text."""
    p.add_argument(
        "--run-dir",
        default=None,
        help="run directory (default: run.run_dir of --config, else runs/default)",
    )


def add_json_option(p: argparse.ArgumentParser | argparse._MutuallyExclusiveGroup) -> None:
    """``--json``: the command's result as one JSON object on the last line."""
    p.add_argument("--json", action="store_true", help="last line: the result as JSON")


def config_path(args: argparse.Namespace) -> Path:
    """The config the command names, or the default one."""
    given = getattr(args, "config", None)
    return Path(given) if given else DEFAULT_CONFIG


def load_args_config(args: argparse.Namespace) -> CellConfig:
    """The parsed config of ``--config`` (or the default)."""
    return load_config(config_path(args))


def run_dir_of(args: argparse.Namespace, cfg: CellConfig | None = None) -> Path:
    """The run directory by the one rule (see the module docstring)."""
    given = getattr(args, "run_dir", None)
    if given:
        return Path(given)
    if cfg is not None:
        return cfg.run.run_dir
    path = config_path(args)
    if getattr(args, "config", None) or path.exists():
        return load_config(path).run.run_dir
    return DEFAULT_RUN_DIR


def log_dir_of(run_dir: Path, cfg: CellConfig | None = None) -> Path:
    """Where the logs of ``run_dir`` are: ``RUN_DIR/<logging.dir>`` (``RUN_DIR/logs``)."""
    sub = cfg.logging.dir if cfg is not None else Path("logs")
    return run_dir / sub


def print_result(result: dict[str, Any], as_json: bool, text: str | None = None) -> None:
    """Print ``text`` for people, then with ``as_json`` the result as one JSON line."""
    if text:
        print(text)
    if as_json:
        print(json.dumps(result, sort_keys=True, default=str))
