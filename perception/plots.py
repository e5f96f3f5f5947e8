"""Records and plots of training and evaluation: the per-epoch results CSV and PNGs.

Plots use matplotlib on the Agg backend (no display needed), imported lazily.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from perception.metrics import ApResult, EvalResult


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (imported lazily; it is slow to import)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_results(csv_path: Path, out_png: Path) -> Path:
    """One panel per numeric column of the per-epoch CSV (losses, metrics, lr) against epoch."""
    with csv_path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return out_png
    cols = [c for c in rows[0] if c != "epoch"]
    epochs = [int(r["epoch"]) for r in rows]
    plt = _pyplot()
    n = len(cols)
    ncol = min(4, n)
    nrow = (n + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
    for ax, col in zip(axes.flat, cols, strict=False):
        ax.plot(epochs, [float(r[col]) for r in rows], marker=".", linewidth=1.5)
        ax.set_title(col, fontsize=9)
        ax.set_xlabel("epoch", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def plot_pr_curves(result: ApResult, names: tuple[str, ...], out_png: Path) -> Path:
    """Precision-recall curve per class at IoU 0.5, AP in the legend."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 5))
    for i, (rec, prec) in enumerate(result.pr_curves):
        if rec.size:
            ax.plot(rec, prec, linewidth=1.2, label=f"{names[i]} {result.ap[i, 0]:.3f}")
    valid = result.instances > 0
    mean = float(result.ap[valid, 0].mean()) if valid.any() else 0.0
    ax.set_title(f"PR curve (IoU 0.5), mAP@0.5 = {mean:.3f}")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def plot_confusion(matrix: NDArray[np.int64], names: tuple[str, ...], out_png: Path) -> Path:
    """Confusion matrix, rows predicted and columns true, normalised per true class."""
    plt = _pyplot()
    labels = [*names, "background"]
    col_sum = matrix.sum(0, keepdims=True).clip(min=1)
    norm = matrix / col_sum
    fig, ax = plt.subplots(figsize=(1.0 + 0.7 * len(labels), 0.8 + 0.6 * len(labels)))
    im = ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.set_xlabel("true")
    ax.set_ylabel("predicted")
    for (r, c), v in np.ndenumerate(matrix):
        if v:
            ax.text(c, r, str(v), ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def results_row(
    epoch: int, loss_names: list[str], losses: list[float], val: EvalResult, lrs: list[float]
) -> dict[str, float]:
    """One results.csv row: train losses, val box (and mask) metrics, learning rates."""
    row: dict[str, float] = {"epoch": float(epoch)}
    row.update({f"train/{n}": v for n, v in zip(loss_names, losses, strict=True)})
    s = val.summary(val.box)
    row.update(
        {
            "metrics/precision(B)": s["precision"],
            "metrics/recall(B)": s["recall"],
            "metrics/f1(B)": s["f1"],
            "metrics/mAP50(B)": s["map50"],
            "metrics/mAP50-95(B)": s["map50_95"],
        }
    )
    if val.mask is not None:
        m = val.summary(val.mask)
        row.update({"metrics/mAP50(M)": m["map50"], "metrics/mAP50-95(M)": m["map50_95"]})
    row.update({f"lr/pg{j}": lr for j, lr in enumerate(lrs)})
    return row


def append_results_csv(path: Path, row: dict[str, float]) -> None:
    """Append a row, writing the header when the file is new."""
    new = not path.is_file()
    with path.open("a", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow({k: (int(v) if k == "epoch" else f"{v:.6g}") for k, v in row.items()})
