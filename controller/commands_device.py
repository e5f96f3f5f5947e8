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
from typing import Any

from common.errors import ConfigError
from controller.cliutil import add_config_option, add_json_option, load_args_config, print_result
from controller.config import CellConfig
from controller.exitcodes import ExitCode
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


def _degs(q_rad: Any) -> list[float]:
    return [round(math.degrees(float(v)), 4) for v in q_rad]


def device_main(args: argparse.Namespace) -> int:
    """Connect one device, do one action, print the result (``--json``: and as JSON)."""
    text, result, ok = _device_action(args)
    print_result({"device": args.name, "action": args.action, "ok": ok, **result}, args.json, text)
    return ExitCode.OK if ok else ExitCode.FAILED


def _device_action(args: argparse.Namespace) -> tuple[str, dict[str, Any], bool]:
    """The text, the JSON fields and whether it succeeded; raises for a user's mistake or
    an unreachable device."""
    cfg = load_args_config(args)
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
            devices.connect_one(arm, timeout_s)
            if args.action == "status":
                st = arm.status()
                q_deg = _degs(st.q_rad)
                text = (
                    f"{args.name}: connected={st.connected} enabled={st.enabled} "
                    f"fault={st.fault or '-'}\njoints_deg: {_deg(st.q_rad)}"
                )
                res = {"connected": st.connected, "enabled": st.enabled, "fault": st.fault}
                return text, {**res, "joints_deg": q_deg}, True
            if args.action != "move-joints":
                raise ConfigError("command line", args.action, f"not an action of an arm ({kind})")
            q = tuple(math.radians(v) for v in target_deg)
            mv = arm.move_path(JointPath((q,), args.speed_scale, "commissioning"), timeout_s)
            label = "AIPos_deg" if kind == "kuka_rsi" else "joints_deg"
            q_now = arm.joint_positions_rad()
            text = (
                f"{args.name}: {mv.outcome.value} in {mv.duration_s:.2f} s {mv.detail}\n"
                f"{label}: {_deg(q_now)}"
            )
            res = {"outcome": mv.outcome.value, "duration_s": mv.duration_s, "detail": mv.detail}
            return text, {**res, "joints_deg": _degs(q_now)}, mv.ok
        if kind in ("finray", "rail"):
            g = devices.grippers[role]
            devices.connect_one(g, timeout_s)
            if args.action == "status":
                gs = g.status()
                text = (
                    f"{args.name}: activated={gs.activated} object={gs.object_detected} "
                    f"width_mm={gs.width_m * 1e3:.1f} current_a={gs.current_a:.2f} "
                    f"fault={gs.fault or '-'}"
                )
                res = {
                    "activated": gs.activated,
                    "object_detected": gs.object_detected,
                    "width_mm": gs.width_m * 1e3,
                    "current_a": gs.current_a,
                    "fault": gs.fault,
                }
                return text, res, True
            if args.action == "open":
                gr = g.open(args.width_mm / 1e3 if args.width_mm else 0.12, timeout_s)
            elif args.action in ("close", "grip"):
                width = (args.width_mm or 0.0) / 1e3
                gr = g.grip(width, args.force_n, args.speed_m_s, timeout_s)
            else:
                raise ConfigError("command line", args.action, "not an action of a gripper")
            text = (
                f"{args.name}: object={gr.object_detected} width_mm={gr.width_m * 1e3:.1f} "
                f"force_n={gr.force_n:.2f}"
            )
            res = {
                "object_detected": gr.object_detected,
                "width_mm": gr.width_m * 1e3,
                "force_n": gr.force_n,
            }
            return text, res, True
        if kind == "realsense":
            cam = devices.camera()
            cam.connect(timeout_s=timeout_s)
            f = cam.capture(timeout_s)
            valid = float((f.depth_m > 0).mean())
            text = (
                f"{args.name}: frame {f.frame_index} {f.rgb.shape[1]}x{f.rgb.shape[0]}, "
                f"valid depth {valid:.1%}"
            )
            res = {
                "frame_index": f.frame_index,
                "width_px": int(f.rgb.shape[1]),
                "height_px": int(f.rgb.shape[0]),
                "valid_depth_fraction": valid,
            }
            return text, res, True
        raise ConfigError(
            cfg.source_file, f"devices.{args.name}.kind", f"cannot be driven alone ({kind})"
        )


def add_device_command(sub: Any) -> None:
    """Register ``cellctl device``."""
    p = sub.add_parser("device", help="drive one device by itself (commissioning)")
    p.add_argument("name", help="a [devices.NAME] of the config")
    p.add_argument(
        "action", choices=("status", "move-joints", "open", "close", "grip"),
        help="status (any); move-joints (arms); open, close, grip (grippers)",
    )  # fmt: skip
    add_config_option(p)
    p.add_argument("--sim", action="store_true", help="against the simulated cell's emulators")
    p.add_argument("--deg", default=None, help="move-joints target A1,…,A6 in degrees")
    p.add_argument(
        "--speed-scale", type=float, default=0.3, help="move-joints: fraction of the limits"
    )
    p.add_argument(
        "--width-mm", type=float, default=None, help="open: width (default 120); grip: target"
    )
    p.add_argument("--force-n", type=float, default=10.0, help="close/grip: force (N)")
    p.add_argument("--speed-m-s", type=float, default=0.05, help="close/grip: jaw speed (m/s)")
    p.add_argument("--timeout-s", type=float, default=30.0, help="per step (connect, action)")
    add_json_option(p)
    p.set_defaults(func=device_main)
