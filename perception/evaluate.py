"""``cellctl eval``: a weights file scored on a dataset split.

``eval_main(weights, data, split)`` evaluates with ``perception.metrics.evaluate``, writes
PR-curve and confusion-matrix PNGs (``perception.plots``) next to the weights and returns
a JSON-able dict.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import structlog
import torch
from torch.utils.data import DataLoader

from common.errors import DatasetError
from perception.data import (
    YoloDataset,
    collate,
    list_images,
    load_data_config,
)
from perception.infer import load_weights
from perception.metrics import by_condition, evaluate
from perception.plots import plot_confusion, plot_pr_curves

log = structlog.get_logger()


def eval_main(
    weights: Path,
    data: Path,
    split: str = "test",
    json_out: bool = False,
    *,
    batch: int = 8,
    device: str = "cpu",
    out_dir: Path | None = None,
    imgsz: int | None = None,
    flip_tta: bool = False,
) -> dict[str, Any]:
    """Evaluate a weights file on a split; returns the metrics as a JSON-able dict.

    ``imgsz``: the network's input side (default: the one it was trained at);
    ``flip_tta``: each place averaged with the mirrored image
    (``perception.infer.predict_boxes``).

    PR-curve and confusion-matrix PNGs (and with ``json_out`` the dict as
    ``eval_<split>.json``) go to ``out_dir``: by default beside the weights, or
    ``./runs/eval`` when that folder is not writable (installed package weights).
    """
    cfg = load_data_config(Path(data))
    if split not in cfg.splits:
        raise DatasetError(f"split {split!r} not in the data file", cfg.source)
    model, meta, _ = load_weights(Path(weights), device)
    if meta.class_names != cfg.names:
        log.warning("eval_class_names_differ", weights=list(meta.class_names), data=list(cfg.names))
    ds = YoloDataset(
        list_images(cfg.splits[split]),
        cfg.num_classes,
        imgsz or meta.imgsz,
        augment=False,
        segment=model.spec.segment,
        roi=meta.roi,
    )
    loader: DataLoader[Any] = DataLoader(ds, batch_size=batch, shuffle=False, collate_fn=collate)
    res = evaluate(model, loader, cfg.names, torch.device(device), flip_tta=flip_tta)
    if out_dir is None:
        out_dir = Path(weights).parent
        if not os.access(out_dir, os.W_OK):
            out_dir = Path.cwd() / "runs" / "eval"
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"eval_{split}"
    plot_pr_curves(res.box, cfg.names, out_dir / f"{stem}_PR_curve.png")
    plot_confusion(res.confusion, cfg.names, out_dir / f"{stem}_confusion_matrix.png")
    result = res.to_dict()
    result.update(
        {
            "weights": str(weights),
            "data": str(data),
            "split": split,
            "flip_tta": flip_tta,
            "model": meta.model_name,
            "plots_dir": str(out_dir),
        }
    )
    conditions = by_condition(res, cfg.root / "conditions.csv")
    if conditions:
        result["by_condition"] = conditions
    if json_out:
        (out_dir / f"{stem}.json").write_text(json.dumps(result, indent=2), encoding="utf-8")
    overall = result["box"]["overall"]
    log.info(
        "eval_done",
        split=split,
        images=res.images,
        map50=overall["map50"],
        map50_95=overall["map50_95"],
    )
    return result
