"""``cellctl bench perception``: ms per frame and FPS of the shipped models on this CPU.

Our inference path (Conv+BN folded, rectangular letterbox to a stride multiple — a
640×480 frame becomes 256×192 at imgsz 256, ``inference_mode``) beside the same network
and weights without those optimisations (BN kept, the frame padded to a square first as
a plain letterbox does), in the same process on the same frames, both with ``threads``
threads: batch 1, NMS and mask decoding included.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from perception.infer import Detector, load_weights


def _time(fn: Callable[[], object], n_frames: int) -> NDArray[np.float64]:
    fn()  # warm-up
    out = []
    for _ in range(n_frames):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return np.asarray(out)


def bench_model(
    weights: Path, frames: list[NDArray[np.uint8]], n_frames: int = 20, threads: int = 2
) -> dict[str, Any]:
    """Optimised and baseline timings of one weights file."""
    default_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    model, meta, _ = load_weights(weights)
    baseline = Detector(model, meta)  # not fused
    idx = {"i": 0}

    def frame() -> NDArray[np.uint8]:
        idx["i"] = (idx["i"] + 1) % len(frames)
        return frames[idx["i"]]

    def run_baseline() -> object:
        f = frame()
        h, w = f.shape[:2]
        side = max(h, w)
        square = np.full((side, side, 3), 114, dtype=np.uint8)
        square[(side - h) // 2 : (side - h) // 2 + h, (side - w) // 2 : (side - w) // 2 + w] = f
        return baseline.detect(square)

    base_ms = _time(run_baseline, n_frames)
    fast = Detector.load(weights, threads=threads)

    def run_fast() -> object:
        with torch.inference_mode():
            return fast.detect(frame())

    fast_ms = _time(run_fast, n_frames)
    torch.set_num_threads(default_threads)
    return {
        "weights": str(weights),
        "model": meta.model_name,
        "imgsz_px": meta.imgsz,
        "threads": threads,
        "ms_per_frame_mean": float(fast_ms.mean()),
        "ms_per_frame_p50": float(np.median(fast_ms)),
        "fps": float(1e3 / fast_ms.mean()),
        "baseline_ms_per_frame_mean": float(base_ms.mean()),
        "baseline_fps": float(1e3 / base_ms.mean()),
        "baseline_threads": threads,
        "speedup": float(base_ms.mean() / fast_ms.mean()),
    }


def bench_perception(
    weights: list[Path], n_frames: int = 20, threads: int = 2, frames_dir: Path | None = None
) -> dict[str, Any]:
    """Bench each weights file on rendered frames (``frames_dir``) or seeded noise frames."""
    frames: list[NDArray[np.uint8]] = []
    if frames_dir is not None:
        import cv2

        for p in sorted(frames_dir.glob("*.jpg"))[:10] + sorted(frames_dir.glob("*.png"))[:10]:
            img = cv2.imread(str(p))
            if img is not None:
                frames.append(np.ascontiguousarray(cv2.resize(img, (640, 480))[:, :, ::-1]))
    if not frames:
        rng = np.random.default_rng(0)
        frames = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(4)]
    return {"models": [bench_model(w, frames, n_frames, threads) for w in weights]}


def format_perception_bench(d: dict[str, Any]) -> str:
    """One line per model."""
    lines = []
    for m in d["models"]:
        lines.append(
            f"{Path(m['weights']).name}: {m['model']} @ {m['imgsz_px']} px, "
            f"{m['threads']} threads: "
            f"{m['ms_per_frame_mean']:.1f} ms/frame ({m['fps']:.1f} FPS); without our inference "
            f"optimisations (unfused, square letterbox): "
            f"{m['baseline_ms_per_frame_mean']:.1f} ms ({m['baseline_fps']:.1f} FPS); "
            f"speed-up {m['speedup']:.2f}x"
        )
    return "\n".join(lines)
