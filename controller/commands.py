"""``cellctl`` subcommands beyond the controller core: sim, dataset, train, eval, export,
bench.

Each handler imports its service lazily, so ``cellctl status`` never pays for torch or
pybullet. Handlers return an exit status; user mistakes raise ``CellError`` subclasses,
which ``controller.cli.main`` prints as one line.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from common.errors import CellError, PerceptionError, UsageError
from controller.cliutil import add_json_option, print_result


def _print(result: dict[str, Any], as_json: bool, text: str) -> None:
    print_result(result, as_json, text)


# -- sim / dataset / train / eval -------------------------------------------------


def cmd_sim_scene(args: argparse.Namespace) -> int:
    """Write one rendered scene with ground truth."""
    from controller.simwiring import write_sim_scene

    return write_sim_scene(args.cell, args.scenario, args.seed, Path(args.out))


def cmd_sim_urdf(args: argparse.Namespace) -> int:
    """Write the robot and cell URDFs with meshes."""
    from controller.simwiring import write_sim_urdf

    robots, cell, n_meshes = write_sim_urdf(args.robot, Path(args.out))
    res = {"robots": [str(r) for r in robots], "cell": str(cell), "meshes": n_meshes}
    text = "\n".join([*(f"robot URDF: {r}" for r in robots), f"cell URDF:  {cell}"])
    print_result(res, args.json, f"{text}\nmeshes: {n_meshes} STL files under {args.out}/meshes")
    return 0


def cmd_dataset_synth(args: argparse.Namespace) -> int:
    """Render a YOLO-layout dataset from the simulated cell."""
    from perception.synth import synth_main

    try:
        w, h = (int(v) for v in args.imgsz.lower().split("x"))
    except ValueError:
        raise UsageError(
            "--imgsz", f"expected WIDTHxHEIGHT, e.g. 640x480, got {args.imgsz!r}"
        ) from None
    if not 0.0 <= args.b_share <= 1.0:
        raise UsageError("--b-share", f"a share between 0 and 1, got {args.b_share}")
    if args.workers < 0:
        raise UsageError("--workers", f"0 (this process) or more, got {args.workers}")
    from perception.synth import SynthConfig

    data = synth_main(
        args.cell, args.n, args.seed, Path(args.out), (w, h), progress=not args.no_progress,
        labels=args.labels, workers=args.workers,
        config=SynthConfig(scenario_b_share=args.b_share),
    )  # fmt: skip
    res = {"data": str(data), "cell": args.cell, "n": args.n, "seed": args.seed}
    print_result(res, args.json, f"dataset written: {data}")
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
        progress=not args.no_progress,
        roi=args.roi,
        checkpoint=Path(args.checkpoint) if args.checkpoint else None,
        init=Path(args.init) if args.init else None,
    )
    res = {"best_weights": str(best), "data": args.data, "model": args.model, "epochs": args.epochs}
    print_result(res, args.json, f"best weights: {best}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    """Evaluate weights on a dataset split."""
    from perception.evaluate import eval_main

    weights = Path(args.weights)
    out = Path(args.out) if args.out else default_eval_dir(weights, args.split)
    res = eval_main(
        weights, Path(args.data), args.split, args.json, out_dir=out, imgsz=args.imgsz,
        flip_tta=args.flip_tta,
    )  # fmt: skip
    print_result(res, args.json, f"eval written: {out}")
    return 0


def default_eval_dir(weights: Path, split: str) -> Path:
    """Where ``cellctl eval`` writes without ``--out``: ``runs/eval/<weights>-<split>``,
    never beside the weights (the shipped ones live in the installed package)."""
    return Path("runs") / "eval" / f"{weights.stem}-{split}"


def cmd_export(args: argparse.Namespace) -> int:
    """Export weights for another runtime (ONNX, for ONNX Runtime)."""
    from perception.onnxrt import export_onnx

    weights = Path(args.weights)
    if not weights.is_file():
        raise UsageError("--weights", f"no such file: {weights}")
    out = Path(args.out) if args.out else default_export_path(weights, args.format)
    try:
        res = export_onnx(weights, out)
    except PerceptionError as exc:  # not a cellctl-yolo/1 file, or a broken one
        raise UsageError("--weights", str(exc)) from None
    m = res.meta
    info = {
        "onnx": str(res.path), "weights": str(weights), "model": m.weights.model_name,
        "input_shape": [1, 3, *m.input_hw_px], "frame_hw_px": list(m.frame_hw_px),
        "outputs": list(res.outputs), "source_sha256": m.source_sha256,
        "export_s": round(res.export_s, 3), "checker": "passed",
    }  # fmt: skip
    text = (
        f"ONNX written: {res.path} ({m.weights.model_name}, input 1x3x{m.input_hw_px[0]}x"
        f"{m.input_hw_px[1]} for {m.frame_hw_px[1]}x{m.frame_hw_px[0]} frames, outputs "
        f"{', '.join(res.outputs)}; onnx.checker passed)"
    )
    print_result(info, args.json, text)
    return 0


def default_export_path(weights: Path, fmt: str) -> Path:
    """Where ``cellctl export`` writes without ``--out``: ``runs/export/<weights>.<fmt>``,
    never beside the weights (the shipped ones live in the installed package)."""
    return Path("runs") / "export" / f"{weights.stem}.{fmt}"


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
    """Shipped models' ms per frame: torch, ONNX Runtime and the unoptimised network."""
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


def cmd_bench_opcua(args: argparse.Namespace) -> int:
    """Machine transition → OPC UA client notification latency."""
    from bench.opcua import bench_opcua, format_opcua_bench

    res = bench_opcua(args.jobs, args.motion_time_s, args.poll_period_s, args.publishing_ms)
    _print(res, args.json, format_opcua_bench(res))
    return 0


def _add_bench(sub: Any) -> None:
    b = sub.add_parser("bench", help="benchmarks (numbers, never pass/fail)")
    bs = b.add_subparsers(dest="bench", required=True, metavar="BENCH")

    from bench.cell import add_parser as add_cell_bench

    add_cell_bench(bs)
    from bench.estop import add_parser as add_estop_bench

    add_estop_bench(bs)
    seed_help = "random seed"
    p = bs.add_parser("rsi", help="RSI response latency against the emulator")
    p.add_argument("--seconds", type=float, default=60.0, help="how long to run (s)")
    p.add_argument(
        "--cycle-ms", type=int, choices=(4, 12), default=4, help="RSI cycle (IPO or IPO_FAST)"
    )
    p.add_argument(
        "--load", choices=("perception",), default=None, help="run detector inference alongside"
    )
    p.add_argument("--weights", default=None, help="--load's weights (default: shipped tools)")
    add_json_option(p)
    p.set_defaults(func=cmd_bench_rsi)

    p = bs.add_parser("trajectory", help="ruckig vs quintic")
    p.add_argument("--moves", type=int, default=1000, help="random moves to time")
    p.add_argument("--seed", type=int, default=0, help=seed_help)
    add_json_option(p)
    p.set_defaults(func=cmd_bench_trajectory)

    p = bs.add_parser("grasp-logs", help="MOEA/D vs NSGA-II on generated logs")
    p.add_argument("--logs", type=int, default=10, help="generated logs to plan")
    p.add_argument("--seed", type=int, default=0, help=seed_help)
    add_json_option(p)
    p.set_defaults(func=cmd_bench_grasp_logs)

    p = bs.add_parser("perception", help="detector/segmenter ms per frame and FPS")
    p.add_argument("--weights", nargs="*", default=None, help="default: the shipped models")
    p.add_argument("--frames", type=int, default=20, help="frames to time per model")
    p.add_argument("--threads", type=int, default=2, help="CPU threads (torch and ONNX Runtime)")
    p.add_argument("--frames-dir", default=None, help="images to run on (default: noise)")
    add_json_option(p)
    p.set_defaults(func=cmd_bench_perception)

    p = bs.add_parser("localize", help="tool localisation error after calibration")
    p.add_argument("--points", type=int, default=50, help="targets to localise")
    p.add_argument("--seed", type=int, default=0, help=seed_help)
    add_json_option(p)
    p.set_defaults(func=cmd_bench_localize)

    p = bs.add_parser("registration", help="log registration error on generated logs")
    p.add_argument("--logs", type=int, default=20, help="generated logs to register")
    p.add_argument("--seed", type=int, default=0, help=seed_help)
    add_json_option(p)
    p.set_defaults(func=cmd_bench_registration)

    p = bs.add_parser("physics", help="physics steps per second")
    p.add_argument("--cell", choices=("tools", "logs"), default="tools", help="which cell")
    p.add_argument("--seconds", type=float, default=5.0, help="how long to step (s)")
    add_json_option(p)
    p.set_defaults(func=cmd_bench_physics)

    p = bs.add_parser("opcua", help="machine transition → OPC UA client notification latency")
    p.add_argument("--jobs", type=int, default=20, help="fake jobs to run")
    p.add_argument("--motion-time-s", type=float, default=0.05, help="fake motion per step (s)")
    p.add_argument("--poll-period-s", type=float, default=0.01, help="server's poll period (s)")
    p.add_argument("--publishing-ms", type=float, default=10.0, help="subscription interval")
    add_json_option(p)
    p.set_defaults(func=cmd_bench_opcua)

    p = bs.add_parser("render", help="camera render ms per frame at 640x480")
    p.add_argument("--frames", type=int, default=20, help="frames to render")
    add_json_option(p)
    p.set_defaults(func=cmd_bench_render)


def add_commands(sub: Any) -> None:
    """Register sim, dataset, train, eval, export and bench."""
    sim = sub.add_parser("sim", help="simulated cells")
    ss = sim.add_subparsers(dest="sim_cmd", required=True, metavar="SIM")
    sc = ss.add_parser("scene", help="render one scene with ground truth")
    sc.add_argument("--cell", choices=("tools", "logs"), required=True, help="which cell")
    sc.add_argument(
        "--scenario", choices=("A", "B"), default="A", help="A isolated, B cluttered (tools)"
    )
    sc.add_argument("--seed", type=int, default=0, help="scene seed")
    sc.add_argument("--out", required=True, help="output folder")
    sc.set_defaults(func=cmd_sim_scene)
    su = ss.add_parser("urdf", help="write the robot and cell URDFs with their meshes")
    su.add_argument(
        "--robot", choices=("aubo_i5", "kr270"), required=True,
        help="aubo_i5 (tool cell) or kr270 (both log-cell KUKAs: gripper and spindle)",
    )  # fmt: skip
    su.add_argument("--out", required=True, help="output folder (URDFs, meshes/)")
    add_json_option(su)
    su.set_defaults(func=cmd_sim_urdf)

    ds = sub.add_parser("dataset", help="datasets")
    dss = ds.add_subparsers(dest="dataset_cmd", required=True, metavar="DATASET")
    sy = dss.add_parser("synth", help="render a YOLO-layout dataset from the sim")
    sy.add_argument("--cell", choices=("tools", "logs"), required=True, help="which cell")
    sy.add_argument("--n", type=int, required=True, help="images to render")
    sy.add_argument("--seed", type=int, default=0, help="the first scene's seed")
    sy.add_argument("--out", required=True, help="dataset folder (data.yaml, images, labels)")
    sy.add_argument("--imgsz", default="640x480", help="WIDTHxHEIGHT")
    sy.add_argument(
        "--labels", choices=("boxes", "polygons"), default=None,
        help="label lines (default: boxes for tools, polygons for logs; -seg models want polygons)",
    )  # fmt: skip
    sy.add_argument("--workers", type=int, default=0, help="render processes (0: this one)")
    sy.add_argument(
        "--b-share", type=float, default=0.5, help="share of scenario-B (heap) scenes (tools)"
    )
    sy.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_json_option(sy)
    sy.set_defaults(func=cmd_dataset_synth)

    tr = sub.add_parser("train", help="train a detector / segmenter")
    tr.add_argument("--data", required=True, help="data.yaml (Ultralytics / CVAT layout)")
    tr.add_argument("--model", default="ra-yolo-n", help="ra-yolo-n|s (add -seg for masks)")
    tr.add_argument("--epochs", type=int, default=100, help="passes over the training split")
    tr.add_argument("--imgsz", type=int, default=640, help="network input side (px)")
    tr.add_argument("--batch", type=int, default=16, help="images per batch")
    tr.add_argument("--device", default="cpu", help="torch device (cpu, cuda:0)")
    tr.add_argument("--resume", action="store_true", help="go on from OUT's last checkpoint")
    tr.add_argument("--out", default="runs/train", help="where checkpoints and plots go")
    tr.add_argument(
        "--attention", default=None, choices=("none", "se", "eca", "ca", "cbam"),
        help="attention block (default: the model's)",
    )  # fmt: skip
    tr.add_argument("--no-mosaic", action="store_true", help="no mosaic augmentation")
    tr.add_argument("--seed", type=int, default=0, help="random seed")
    tr.add_argument("--workers", type=int, default=0, help="data loader processes")
    tr.add_argument(
        "--nominal-batch",
        type=int,
        default=None,
        help="accumulate gradients to this batch before a step (default 64)",
    )
    tr.add_argument(
        "--roi", default=None, metavar="X0,Y0,X1,Y1@WxH",
        help="train on this region of every frame (pixels; the cell crops the same)",
    )  # fmt: skip
    tr.add_argument(
        "--checkpoint", default=None,
        help="also keep a compact resume file here after each epoch (--resume reads it "
        "when OUT has no last.pt)",
    )  # fmt: skip
    tr.add_argument(
        "--init", default=None,
        help="start from this weights file where its tensors fit (e.g. a detector into its -seg)",
    )  # fmt: skip
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_json_option(tr)
    tr.set_defaults(func=cmd_train)

    ev = sub.add_parser("eval", help="evaluate weights on a dataset split")
    ev.add_argument("--weights", required=True, help="a .pt from `cellctl train`")
    ev.add_argument("--data", required=True, help="data.yaml")
    ev.add_argument("--split", default="test", help="train, val or test")
    ev.add_argument("--imgsz", type=int, default=None, help="input side (default: trained)")
    ev.add_argument(
        "--flip-tta",
        action="store_true",
        help="average each place with the mirrored image (perception.flip_tta)",
    )
    ev.add_argument(
        "--out", default=None,
        help="folder for the plots and eval_SPLIT.json (default runs/eval/WEIGHTS-SPLIT)",
    )  # fmt: skip
    ev.add_argument("--json", action="store_true", help="write eval_SPLIT.json; last line JSON")
    ev.set_defaults(func=cmd_eval)

    ex = sub.add_parser("export", help="export weights for ONNX Runtime")
    ex.add_argument("--weights", required=True, help="a .pt from `cellctl train`")
    ex.add_argument("--format", required=True, choices=("onnx",), help="what to write")
    ex.add_argument("--out", default=None, help="output file (default runs/export/WEIGHTS.onnx)")
    add_json_option(ex)
    ex.set_defaults(func=cmd_export)

    _add_bench(sub)
