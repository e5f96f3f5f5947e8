"""``cellctl`` subcommands beyond the controller core: sim, dataset, train, eval, bench.

Each handler imports its service lazily, so ``cellctl status`` never pays for torch or
pybullet. Handlers return an exit status; user mistakes raise ``CellError`` subclasses,
which ``controller.cli.main`` prints as one line.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from common.errors import CellError


def _print(result: dict[str, Any], as_json: bool, text: str) -> None:
    print(text)
    if as_json:
        print(json.dumps(result, sort_keys=True, default=str))


# -- sim / dataset / train / eval -------------------------------------------------


def cmd_sim_scene(args: argparse.Namespace) -> int:
    """Write one rendered scene with ground truth."""
    from controller.simwiring import write_sim_scene

    return write_sim_scene(args.cell, args.scenario, args.seed, Path(args.out))


def cmd_dataset_synth(args: argparse.Namespace) -> int:
    """Render a YOLO-layout dataset from the simulated cell."""
    from perception.synth import synth_main

    w, h = (int(v) for v in args.imgsz.split("x"))
    data = synth_main(args.cell, args.n, args.seed, Path(args.out), (w, h))
    print(f"dataset written: {data}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    """Train a detector or segmenter."""
    from perception.train import train_main

    best = train_main(
        data=Path(args.data),
        model=args.model,
        epochs=args.epochs,
        imgsz=args.imgsz,
        batch=args.batch,
        device=args.device,
        resume=args.resume,
        out_dir=Path(args.out),
        attention=args.attention,
        mosaic=not args.no_mosaic,
        seed=args.seed,
        workers=args.workers,
        nominal_batch=args.nominal_batch,
    )
    print(f"best weights: {best}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    """Evaluate weights on a dataset split."""
    from perception.evaluate import eval_main

    res = eval_main(
        Path(args.weights), Path(args.data), args.split, args.json, imgsz=args.imgsz,
        flip_tta=args.flip_tta,
    )  # fmt: skip
    if args.json:
        print(json.dumps(res, sort_keys=True, default=str))
    return 0


# -- benchmarks ----------------------------------------------------------------------


def _perception_load(weights: Path | None) -> Callable[[], None]:
    """A callable running one detector inference at 640, for ``bench rsi --load``."""
    import numpy as np

    from perception.infer import Detector

    path = weights or _shipped_weights("tools")
    det = Detector.load(path, device="cpu", threads=2)
    img = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)

    def load() -> None:
        det.detect(img)

    return load


def _shipped_weights(cell: str) -> Path:
    here = Path(__file__).resolve().parents[1] / "perception" / "weights"
    matches = sorted(here.glob(f"*{cell}*.pt"))
    if not matches:
        raise CellError(f"no shipped {cell} weights in {here}; train them with `cellctl train`")
    return matches[0]


def _show(res: dict[str, Any], args: argparse.Namespace, fmt: Callable[[Any], str]) -> int:
    """Print a benchmark's result as text (or JSON with ``--json``); exit status 0."""
    _print(res, args.json, fmt(res))
    return 0


def _key_values(res: dict[str, Any]) -> str:
    return "  ".join(f"{k}={v}" for k, v in res.items())


def cmd_bench_rsi(args: argparse.Namespace) -> int:
    """RSI driver against the emulator: response latency and late answers."""
    from bench.rsi import format_rsi_bench, run_rsi_bench

    load = _perception_load(Path(args.weights) if args.weights else None) if args.load else None
    res = run_rsi_bench(args.seconds, args.cycle_ms, load)
    res = {**res, "load": args.load or "none"}
    _print(res, args.json, format_rsi_bench(res))
    return 0


def cmd_bench_trajectory(args: argparse.Namespace) -> int:
    """ruckig against the quintic baseline at equal limits."""
    from bench.trajectory import bench_trajectory, format_trajectory_bench

    return _show(bench_trajectory(args.moves, args.seed), args, format_trajectory_bench)


def cmd_bench_grasp_logs(args: argparse.Namespace) -> int:
    """MOEA/D log grasps: seconds per log and hypervolume against NSGA-II."""
    from bench.grasp_logs import bench_grasp_logs, format_grasp_bench

    return _show(bench_grasp_logs(args.logs, args.seed), args, format_grasp_bench)


def cmd_bench_physics(args: argparse.Namespace) -> int:
    """Physics steps per second of a simulated cell."""
    from bench.physics import bench_physics

    return _show(bench_physics(args.cell, args.seconds), args, _key_values)


def cmd_bench_render(args: argparse.Namespace) -> int:
    """Render milliseconds per frame of the simulated D435i."""
    from bench.render import bench_render

    return _show(bench_render(args.frames), args, _key_values)


def cmd_bench_localize(args: argparse.Namespace) -> int:
    """Calibrate from rendered views, then localise tools against ground truth."""
    from bench.geo import bench_localize, format_localize

    return _show(bench_localize(args.points, args.seed), args, format_localize)


def cmd_bench_registration(args: argparse.Namespace) -> int:
    """Register scanned log meshes to rendered scene clouds."""
    from bench.geo import bench_registration, format_registration

    return _show(bench_registration(args.logs, args.seed), args, format_registration)


def cmd_bench_perception(args: argparse.Namespace) -> int:
    """Shipped models' ms per frame, ours beside the unoptimised network."""
    from bench.perception import bench_perception, format_perception_bench

    weights = (
        [Path(w) for w in args.weights]
        if args.weights
        else [
            _shipped_weights("tools"),
            _shipped_weights("logs"),
        ]
    )
    frames = Path(args.frames_dir) if args.frames_dir else None
    res = bench_perception(weights, args.frames, args.threads, frames)
    _print(res, args.json, format_perception_bench(res))
    return 0


def _add_bench(sub: Any) -> None:
    b = sub.add_parser("bench", help="benchmarks (numbers, never pass/fail)")
    bs = b.add_subparsers(dest="bench", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--json", action="store_true", help="last line: the result as JSON")

    from bench.cell import add_parser as add_cell_bench

    add_cell_bench(bs)
    from bench.estop import add_parser as add_estop_bench

    add_estop_bench(bs)
    p = bs.add_parser("rsi", help="RSI response latency against the emulator")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--cycle-ms", type=int, choices=(4, 12), default=4)
    p.add_argument("--load", choices=("perception",), default=None)
    p.add_argument("--weights", default=None)
    common(p)
    p.set_defaults(func=cmd_bench_rsi)

    p = bs.add_parser("trajectory", help="ruckig vs quintic")
    p.add_argument("--moves", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    common(p)
    p.set_defaults(func=cmd_bench_trajectory)

    p = bs.add_parser("grasp-logs", help="MOEA/D vs NSGA-II on generated logs")
    p.add_argument("--logs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    common(p)
    p.set_defaults(func=cmd_bench_grasp_logs)

    p = bs.add_parser("perception", help="detector/segmenter ms per frame and FPS")
    p.add_argument("--weights", nargs="*", default=None, help="default: the shipped models")
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--frames-dir", default=None, help="images to run on (default: noise)")
    common(p)
    p.set_defaults(func=cmd_bench_perception)

    p = bs.add_parser("localize", help="tool localisation error after calibration")
    p.add_argument("--points", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    common(p)
    p.set_defaults(func=cmd_bench_localize)

    p = bs.add_parser("registration", help="log registration error on generated logs")
    p.add_argument("--logs", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    common(p)
    p.set_defaults(func=cmd_bench_registration)

    p = bs.add_parser("physics", help="physics steps per second")
    p.add_argument("--cell", choices=("tools", "logs"), default="tools")
    p.add_argument("--seconds", type=float, default=5.0)
    common(p)
    p.set_defaults(func=cmd_bench_physics)

    p = bs.add_parser("render", help="camera render ms per frame at 640x480")
    p.add_argument("--frames", type=int, default=20)
    common(p)
    p.set_defaults(func=cmd_bench_render)


def add_commands(sub: Any) -> None:
    """Register sim, dataset, train, eval and bench."""
    sim = sub.add_parser("sim", help="simulated cells")
    ss = sim.add_subparsers(dest="sim_cmd", required=True)
    sc = ss.add_parser("scene", help="render one scene with ground truth")
    sc.add_argument("--cell", choices=("tools", "logs"), required=True)
    sc.add_argument("--scenario", choices=("A", "B"), default="A")
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument("--out", required=True)
    sc.set_defaults(func=cmd_sim_scene)

    ds = sub.add_parser("dataset", help="datasets")
    dss = ds.add_subparsers(dest="dataset_cmd", required=True)
    sy = dss.add_parser("synth", help="render a YOLO-layout dataset from the sim")
    sy.add_argument("--cell", choices=("tools", "logs"), required=True)
    sy.add_argument("--n", type=int, required=True)
    sy.add_argument("--seed", type=int, default=0)
    sy.add_argument("--out", required=True)
    sy.add_argument("--imgsz", default="640x480", help="WIDTHxHEIGHT")
    sy.set_defaults(func=cmd_dataset_synth)

    tr = sub.add_parser("train", help="train a detector / segmenter")
    tr.add_argument("--data", required=True)
    tr.add_argument("--model", default="ra-yolo-n")
    tr.add_argument("--epochs", type=int, default=100)
    tr.add_argument("--imgsz", type=int, default=640)
    tr.add_argument("--batch", type=int, default=16)
    tr.add_argument("--device", default="cpu")
    tr.add_argument("--resume", action="store_true")
    tr.add_argument("--out", default="runs/train")
    tr.add_argument("--attention", default=None, choices=("none", "se", "eca", "ca", "cbam"))
    tr.add_argument("--no-mosaic", action="store_true")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--workers", type=int, default=0, help="data loader processes")
    tr.add_argument(
        "--nominal-batch",
        type=int,
        default=None,
        help="accumulate gradients to this batch before a step (default 64)",
    )
    tr.set_defaults(func=cmd_train)

    ev = sub.add_parser("eval", help="evaluate weights on a dataset split")
    ev.add_argument("--weights", required=True)
    ev.add_argument("--data", required=True)
    ev.add_argument("--split", default="test")
    ev.add_argument("--imgsz", type=int, default=None, help="input side (default: trained)")
    ev.add_argument("--flip-tta", action="store_true", help="add the mirrored image's boxes")
    ev.add_argument("--json", action="store_true")
    ev.set_defaults(func=cmd_eval)

    _add_bench(sub)
