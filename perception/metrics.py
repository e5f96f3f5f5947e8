"""Detection metrics: P, R, F1, mAP@0.5 and mAP@0.5:0.95 per class, confusion matrix, PR curves.

Matching is COCO-style greedy per IoU threshold (0.50:0.05:0.95): predictions in falling
score order each take the unmatched ground truth of their class with the highest IoU at
or above the threshold. AP is COCO's 101-point interpolation: the mean, over recall levels
0, 0.01, ..., 1, of the precision envelope at the first point reaching that recall.
P, R and F1 per class are read at the confidence that maximises the mean F1 over classes
(at IoU 0.5). Segmentation models are scored on boxes and, with mask IoU, on masks.

``perception.evaluate.eval_main`` runs these over a weights file and a dataset split.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import structlog
import torch
from numpy.typing import NDArray
from torch.utils.data import DataLoader

from perception.assigner import box_iou
from perception.data import (
    Batch,
)
from perception.infer import non_max_suppression, predict_boxes
from perception.loss import crop_mask_region
from perception.model import NUM_MASKS, YOLOModel

log = structlog.get_logger()

IOU_THRESHOLDS: NDArray[np.float64] = np.linspace(0.5, 0.95, 10)
RECALL_LEVELS: NDArray[np.float64] = np.linspace(0.0, 1.0, 101)
CONF_GRID: NDArray[np.float64] = np.linspace(0.0, 1.0, 1000)


def match_predictions(
    iou: NDArray[np.float64],
    pred_cls: NDArray[np.int64],
    gt_cls: NDArray[np.int64],
    pred_scores: NDArray[np.float64],
    thresholds: NDArray[np.float64] = IOU_THRESHOLDS,
) -> NDArray[np.bool_]:
    """(n_pred, n_thr) true-positive table from an (n_pred, n_gt) IoU matrix."""
    n_pred = iou.shape[0]
    tp = np.zeros((n_pred, len(thresholds)), dtype=bool)
    if n_pred == 0 or iou.shape[1] == 0:
        return tp
    same = pred_cls[:, None] == gt_cls[None, :]
    order = np.argsort(-pred_scores, kind="stable")
    for t, thr in enumerate(thresholds):
        taken = np.zeros(iou.shape[1], dtype=bool)
        for p in order:
            cand = np.where(same[p] & ~taken & (iou[p] >= thr - 1e-12), iou[p], -1.0)
            g = int(np.argmax(cand))
            if cand[g] >= 0:
                taken[g] = True
                tp[p, t] = True
    return tp


def average_precision_101(recall: NDArray[np.float64], precision: NDArray[np.float64]) -> float:
    """COCO 101-point interpolated AP of a PR curve given in falling-score order."""
    if recall.size == 0:
        return 0.0
    env = np.maximum.accumulate(precision[::-1])[::-1]
    idx = np.searchsorted(recall, RECALL_LEVELS, side="left")
    q = np.where(idx < len(env), env[np.minimum(idx, len(env) - 1)], 0.0)
    return float(q.mean())


@dataclass(frozen=True)
class ClassMetrics:
    """Scores of one class."""

    name: str
    instances: int
    precision: float
    recall: float
    f1: float
    map50: float
    map50_95: float


@dataclass(frozen=True)
class ApResult:
    """AP per class and threshold, P/R/F1 at the best confidence, PR curves at IoU 0.5."""

    ap: NDArray[np.float64]  # (nc, n_thr)
    precision: NDArray[np.float64]  # (nc,)
    recall: NDArray[np.float64]
    f1: NDArray[np.float64]
    best_conf: float
    pr_curves: list[tuple[NDArray[np.float64], NDArray[np.float64]]]
    instances: NDArray[np.int64]


def ap_per_class(
    tp: NDArray[np.bool_],
    conf: NDArray[np.float64],
    pred_cls: NDArray[np.int64],
    gt_cls: NDArray[np.int64],
    nc: int,
) -> ApResult:
    """AP for each class from the pooled true-positive table of a whole split."""
    order = np.argsort(-conf, kind="stable")
    tp, conf, pred_cls = tp[order], conf[order], pred_cls[order]
    n_thr = tp.shape[1]
    ap = np.zeros((nc, n_thr))
    p_curve = np.zeros((nc, len(CONF_GRID)))
    r_curve = np.zeros((nc, len(CONF_GRID)))
    curves: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    instances = np.bincount(gt_cls, minlength=nc)[:nc].astype(np.int64)
    for c in range(nc):
        sel = pred_cls == c
        n_gt = int(instances[c])
        tpc = tp[sel].astype(np.float64)
        if n_gt == 0 or tpc.shape[0] == 0:
            curves.append((np.zeros(0), np.zeros(0)))
            continue
        tp_cum = tpc.cumsum(0)
        fp_cum = (1 - tpc).cumsum(0)
        recall = tp_cum / n_gt
        precision = tp_cum / (tp_cum + fp_cum)
        for t in range(n_thr):
            ap[c, t] = average_precision_101(recall[:, t], precision[:, t])
        curves.append((recall[:, 0].copy(), precision[:, 0].copy()))
        # P and R as functions of a confidence threshold (IoU 0.5).
        cc = conf[sel]
        n_above = np.searchsorted(-cc, -CONF_GRID, side="right")
        tp_above = np.where(n_above > 0, tp_cum[np.maximum(n_above - 1, 0), 0], 0.0)
        p_curve[c] = np.where(n_above > 0, tp_above / np.maximum(n_above, 1), 1.0)
        r_curve[c] = tp_above / n_gt
    f1_curve = 2 * p_curve * r_curve / (p_curve + r_curve + 1e-16)
    valid = instances > 0
    mean_f1 = f1_curve[valid].mean(0) if valid.any() else np.zeros(len(CONF_GRID))
    best = int(np.argmax(mean_f1))
    return ApResult(
        ap,
        p_curve[:, best],
        r_curve[:, best],
        f1_curve[:, best],
        float(CONF_GRID[best]),
        curves,
        instances,
    )


class ConfusionMatrix:
    """(nc + 1)^2 counts, rows predicted, columns true; the last row/column is background."""

    def __init__(self, nc: int, conf_thr: float = 0.25, iou_thr: float = 0.45) -> None:
        self.nc = nc
        self.conf_thr = conf_thr
        self.iou_thr = iou_thr
        self.matrix = np.zeros((nc + 1, nc + 1), dtype=np.int64)

    def update(
        self,
        iou: NDArray[np.float64],
        pred_cls: NDArray[np.int64],
        pred_conf: NDArray[np.float64],
        gt_cls: NDArray[np.int64],
    ) -> None:
        """Add one image: unique pairs by falling IoU above the threshold, class-agnostic."""
        keep = pred_conf >= self.conf_thr
        iou, pred_cls = iou[keep], pred_cls[keep]
        matched_p = np.zeros(len(pred_cls), dtype=bool)
        matched_g = np.zeros(len(gt_cls), dtype=bool)
        if iou.size:
            pairs = np.argwhere(iou > self.iou_thr)
            pairs = pairs[np.argsort(-iou[pairs[:, 0], pairs[:, 1]], kind="stable")]
            for p, g in pairs:
                if not matched_p[p] and not matched_g[g]:
                    matched_p[p] = matched_g[g] = True
                    self.matrix[pred_cls[p], gt_cls[g]] += 1
        for g in np.where(~matched_g)[0]:
            self.matrix[self.nc, gt_cls[g]] += 1
        for p in np.where(~matched_p)[0]:
            self.matrix[pred_cls[p], self.nc] += 1


@dataclass(frozen=True)
class ImageStats:
    """Matching results of one image, kept so that subsets can be scored afterwards."""

    path: str
    tp: NDArray[np.bool_]
    conf: NDArray[np.float64]
    pred_cls: NDArray[np.int64]
    gt_cls: NDArray[np.int64]
    tp_mask: NDArray[np.bool_] | None = None  # a segmenter's matches by mask IoU


@dataclass
class EvalResult:
    """Metrics of one split; ``mask`` holds the mask-IoU scores of segmentation models."""

    names: tuple[str, ...]
    box: ApResult
    confusion: NDArray[np.int64]
    images: int
    mask: ApResult | None = None
    per_class: list[ClassMetrics] = field(default_factory=list)
    per_image: list[ImageStats] = field(default_factory=list)

    def subset(self, paths: set[str], masks: bool = False) -> dict[str, float]:
        """Overall box metrics (``masks``: mask metrics) over only the images whose path
        is in ``paths``."""
        sel = [s for s in self.per_image if s.path in paths]
        nc = len(self.names)
        if masks and any(s.tp_mask is None for s in sel):
            raise ValueError("mask metrics of a subset need every image's mask matches")
        if not sel:
            return self.summary(
                ap_per_class(
                    np.zeros((0, 10), bool),
                    np.zeros(0),
                    np.zeros(0, np.int64),
                    np.zeros(0, np.int64),
                    nc,
                )
            )
        tp = [s.tp_mask if masks and s.tp_mask is not None else s.tp for s in sel]
        r = ap_per_class(
            np.concatenate(tp),
            np.concatenate([s.conf for s in sel]),
            np.concatenate([s.pred_cls for s in sel]),
            np.concatenate([s.gt_cls for s in sel]),
            nc,
        )
        return {**self.summary(r), "images": float(len(sel))}

    @staticmethod
    def summary(r: ApResult) -> dict[str, float]:
        """Overall P, R, F1, mAP@0.5, mAP@0.5:0.95 over classes that have instances."""
        v = r.instances > 0
        if not v.any():
            return {"precision": 0.0, "recall": 0.0, "f1": 0.0, "map50": 0.0, "map50_95": 0.0}
        return {
            "precision": float(r.precision[v].mean()),
            "recall": float(r.recall[v].mean()),
            "f1": float(r.f1[v].mean()),
            "map50": float(r.ap[v, 0].mean()),
            "map50_95": float(r.ap[v].mean()),
        }

    def fitness(self) -> float:
        """0.1 mAP@0.5 + 0.9 mAP@0.5:0.95 (box, plus mask for segmentation)."""
        s = self.summary(self.box)
        f = 0.1 * s["map50"] + 0.9 * s["map50_95"]
        if self.mask is not None:
            m = self.summary(self.mask)
            f += 0.1 * m["map50"] + 0.9 * m["map50_95"]
        return f

    def to_dict(self) -> dict[str, Any]:
        """JSON-able view: overall, per class, confusion matrix."""

        def per_class(r: ApResult) -> list[dict[str, Any]]:
            return [
                {
                    "class": n,
                    "instances": int(r.instances[i]),
                    "precision": float(r.precision[i]),
                    "recall": float(r.recall[i]),
                    "f1": float(r.f1[i]),
                    "map50": float(r.ap[i, 0]),
                    "map50_95": float(r.ap[i].mean()),
                }
                for i, n in enumerate(self.names)
            ]

        out: dict[str, Any] = {
            "images": self.images,
            "box": {
                "overall": self.summary(self.box),
                "per_class": per_class(self.box),
                "best_conf": self.box.best_conf,
            },
            "confusion_matrix": {
                "labels": [*self.names, "background"],
                "rows_predicted_cols_true": self.confusion.tolist(),
            },
        }
        if self.mask is not None:
            out["mask"] = {
                "overall": self.summary(self.mask),
                "per_class": per_class(self.mask),
                "best_conf": self.mask.best_conf,
            }
        return out


def _mask_iou(pred: torch.Tensor, gt: torch.Tensor) -> NDArray[np.float64]:
    """Pairwise IoU of (n, h, w) and (m, h, w) binary masks."""
    p = pred.flatten(1).float()
    g = gt.flatten(1).float()
    inter = p @ g.t()
    union = p.sum(1)[:, None] + g.sum(1)[None, :] - inter
    return (inter / union.clamp(min=1e-9)).cpu().numpy().astype(np.float64)


@torch.no_grad()
def evaluate(
    model: YOLOModel,
    loader: DataLoader[Any],
    names: tuple[str, ...],
    device: torch.device,
    *,
    conf_thr: float = 0.001,
    iou_thr: float = 0.7,
    flip_tta: bool = False,
) -> EvalResult:
    """Run ``model`` over a loader of un-augmented batches and score it."""
    model.eval()
    nc = len(names)
    segment = model.spec.segment
    tps, tpm, confs, pcls, gcls = [], [], [], [], []
    cm = ConfusionMatrix(nc)
    n_images = 0
    per_image: list[ImageStats] = []
    for batch in loader:
        assert isinstance(batch, Batch)
        imgs = batch.images.to(device).float() / 255.0
        s_h, s_w = imgs.shape[2:]
        preds, protos = predict_boxes(model, imgs, flip_tta)
        dets = non_max_suppression(preds, nc, conf_thr, iou_thr)
        t = batch.targets.to(device)
        scale = torch.tensor([s_w, s_h, s_w, s_h], device=device, dtype=t.dtype)
        for i, det in enumerate(dets):
            n_images += 1
            sel = t[:, 0] == i
            g = t[sel]
            gxy = g[:, 2:6] * scale
            gt_boxes = torch.cat((gxy[:, :2] - gxy[:, 2:] / 2, gxy[:, :2] + gxy[:, 2:] / 2), 1)
            gc = g[:, 1].long().cpu().numpy()
            pc = det[:, 5].long().cpu().numpy()
            sc = det[:, 4].double().cpu().numpy()
            iou = box_iou(det[:, :4], gt_boxes).double().cpu().numpy()
            tps.append(match_predictions(iou, pc, gc, sc))
            cm.update(iou, pc, sc, gc)
            tp_mask = None
            if segment and protos is not None and batch.masks is not None:
                gt_m = batch.masks.to(device)[sel]
                mh, mw = protos.shape[2:]
                logits = (det[:, 6 : 6 + NUM_MASKS] @ protos[i].view(NUM_MASKS, -1)).view(
                    -1, mh, mw
                )
                crop = crop_mask_region(
                    det[:, :4] * torch.tensor([mw / s_w, mh / s_h] * 2, device=device), mh, mw
                )
                pm = (logits.sigmoid() * crop) > 0.5
                tp_mask = match_predictions(_mask_iou(pm, gt_m > 0), pc, gc, sc)
                tpm.append(tp_mask)
            per_image.append(
                ImageStats(
                    str(Path(batch.paths[i]).resolve()),
                    tps[-1],
                    sc,
                    pc.astype(np.int64),
                    gc.astype(np.int64),
                    tp_mask,
                )
            )
            confs.append(sc)
            pcls.append(pc)
            gcls.append(gc)
    tp = np.concatenate(tps) if tps else np.zeros((0, len(IOU_THRESHOLDS)), bool)
    conf = np.concatenate(confs) if confs else np.zeros(0)
    pc_all = np.concatenate(pcls).astype(np.int64) if pcls else np.zeros(0, np.int64)
    gc_all = np.concatenate(gcls).astype(np.int64) if gcls else np.zeros(0, np.int64)
    box = ap_per_class(tp, conf, pc_all, gc_all, nc)
    mask = ap_per_class(np.concatenate(tpm), conf, pc_all, gc_all, nc) if tpm else None
    res = EvalResult(names, box, cm.matrix, n_images, mask, per_image=per_image)
    res.per_class = [
        ClassMetrics(
            n,
            int(box.instances[i]),
            float(box.precision[i]),
            float(box.recall[i]),
            float(box.f1[i]),
            float(box.ap[i, 0]),
            float(box.ap[i].mean()),
        )
        for i, n in enumerate(names)
    ]
    return res


CONDITION_KEYS: tuple[str, ...] = ("ballast", "lighting", "scenario")


def by_condition(res: EvalResult, conditions_csv: Path) -> dict[str, dict[str, dict[str, float]]]:
    """Box metrics per ballast, lighting and scenario value (paper 001 Table 12 style);
    a segmenter's mask metrics beside them, as ``mask_map50`` and the like.

    ``conditions_csv`` is the synth generator's table (``image`` relative to the dataset
    root, one column per condition); an absent file gives an empty result.
    """
    if not conditions_csv.is_file():
        return {}
    root = conditions_csv.parent.resolve()
    with conditions_csv.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    out: dict[str, dict[str, dict[str, float]]] = {}
    for key in CONDITION_KEYS:
        groups: dict[str, set[str]] = {}
        for r in rows:
            if key in r and "image" in r:
                groups.setdefault(r[key], set()).add(str((root / r["image"]).resolve()))
        scored = {v: res.subset(paths) for v, paths in sorted(groups.items())}
        scored = {v: s for v, s in scored.items() if s.get("images", 0) > 0}
        if res.mask is not None and res.per_image:
            for v in scored:
                m = res.subset(groups[v], masks=True)
                scored[v].update({f"mask_{k}": x for k, x in m.items() if k != "images"})
        if scored:
            out[key] = scored
    return out
