"""``cellctl device NAME ACTION``: drive one device by itself, as an integrator commissions it.

Actions: ``status``; ``move-joints --deg A1,…,A6`` (arms: a jerk-limited move, then the
measured joints — for a KUKA the final AIPos — are printed); ``open``, ``close`` and
``grip --width-mm W --force-n F`` (grippers). ``--sim`` runs it against the emulators of
the simulated cell instead of the addresses in the config.
"""

from __future__ import annotations

import argparse
import contextlib
import math
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from controller.config import CellConfig, load_config
from drivers.base import JointPath


def _find(cfg: CellConfig, name: str) -> tuple[str, str]:
    sec = cfg.section("devices")
    if sec is None or name not in sec.data:
        known = ", ".join(sorted(sec.data)) if sec is not None else "none"
        file = sec.file if sec is not None else cfg.source_file
        raise ConfigError(file, f"devices.{name}", f"no such device (configured: {known})")
    table = sec.data[name]
    return str(table.get("kind", "")), str(table.get("role", name))


def _parse_deg(text: str | None) -> tuple[float, ...]:
    if not text:
        raise ConfigError("command line", "--deg", "six joint angles in degrees: A1,…,A6")
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(
            "command line", "--deg", f"numbers separated by commas, got {text!r}"
        ) from None
    if len(vals) != 6:
        raise ConfigError("command line", "--deg", f"six angles, got {len(vals)}")
    return vals


def _deg(q_rad: Any) -> str:
    return ", ".join(f"{math.degrees(float(v)):.3f}" for v in q_rad)


def device_main(args: argparse.Namespace) -> int:
    """Connect one device, do one action, print the result, release it."""
    cfg = load_config(Path(args.config))
    kind, role = _find(cfg, args.name)
    target_deg = _parse_deg(args.deg) if args.action == "move-joints" else ()
    with contextlib.ExitStack() as stack:
        if args.sim:
            from controller.simwiring import start_sim_devices

            devices, host, _ = start_sim_devices(cfg)
            stack.callback(host.stop)
        else:
            from cells.devices import CellDevices, parse_entries

            sec = cfg.section("devices")
            assert sec is not None
            robots = cfg.section("robots")
            devices = CellDevices(
                parse_entries(sec.data, sec.file), dict(robots.data) if robots else None
            )
        stack.callback(devices.close_all)
        timeout_s = float(args.timeout_s)
        if kind in ("aubo", "kuka_rsi"):
            arm = devices.arms[role]
            arm.connect(timeout_s=timeout_s)
            if args.action == "status":
                st = arm.status()
                print(
                    f"{args.name}: connected={st.connected} enabled={st.enabled} "
                    f"fault={st.fault or '-'}"
                )
                print(f"joints_deg: {_deg(st.q_rad)}")
                return 0
            if args.action != "move-joints":
                raise ConfigError("command line", args.action, f"not an action of an arm ({kind})")
            q = tuple(math.radians(v) for v in target_deg)
            res = arm.move_path(JointPath((q,), args.speed_scale, "commissioning"), timeout_s)
            label = "AIPos_deg" if kind == "kuka_rsi" else "joints_deg"
            print(f"{args.name}: {res.outcome.value} in {res.duration_s:.2f} s {res.detail}")
            print(f"{label}: {_deg(arm.joint_positions_rad())}")
            return 0 if res.ok else 1
        if kind in ("finray", "rail"):
            g = devices.grippers[role]
            g.connect(timeout_s=timeout_s)
            if args.action == "status":
                st = g.status()
                print(
                    f"{args.name}: activated={st.activated} object={st.object_detected} "
                    f"width_mm={st.width_m * 1e3:.1f} current_a={st.current_a:.2f} "
                    f"fault={st.fault or '-'}"
                )
                return 0
            if args.action == "open":
                res = g.open(args.width_mm / 1e3 if args.width_mm else 0.12, timeout_s)
            elif args.action in ("close", "grip"):
                width = (args.width_mm or 0.0) / 1e3
                res = g.grip(width, args.force_n, args.speed_m_s, timeout_s)
            else:
                raise ConfigError("command line", args.action, "not an action of a gripper")
            print(
                f"{args.name}: object={res.object_detected} width_mm={res.width_m * 1e3:.1f} "
                f"force_n={res.force_n:.2f}"
            )
            return 0
        if kind == "realsense":
            cam = devices.camera()
            cam.connect(timeout_s=timeout_s)
            f = cam.capture(timeout_s)
            valid = float((f.depth_m > 0).mean())
            print(
                f"{args.name}: frame {f.frame_index} {f.rgb.shape[1]}x{f.rgb.shape[0]}, "
                f"valid depth {valid:.1%}"
            )
            return 0
        raise ConfigError(
            cfg.source_file, f"devices.{args.name}.kind", f"cannot be driven alone ({kind})"
        )


def add_device_command(sub: Any) -> None:
    """Register ``cellctl device``."""
    p = sub.add_parser("device", help="drive one device by itself (commissioning)")
    p.add_argument("name", help="a [devices.NAME] of the config")
    p.add_argument("action", choices=("status", "move-joints", "open", "close", "grip"))
    p.add_argument("--config", default="config/tool_sorting.toml")
    p.add_argument("--sim", action="store_true", help="against the simulated cell's emulators")
    p.add_argument("--deg", default=None, help="move-joints target A1,…,A6 in degrees")
    p.add_argument("--speed-scale", type=float, default=0.3)
    p.add_argument("--width-mm", type=float, default=None)
    p.add_argument("--force-n", type=float, default=10.0)
    p.add_argument("--speed-m-s", type=float, default=0.05)
    p.add_argument("--timeout-s", type=float, default=30.0)
    p.set_defaults(func=device_main)
