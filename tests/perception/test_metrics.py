"""Tests of the detection metrics against hand-computed cases."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from perception.data import YoloDataset, collate, list_images, load_data_config
from perception.metrics import (
    ConfusionMatrix,
    EvalResult,
    ImageStats,
    ap_per_class,
    average_precision_101,
    by_condition,
    evaluate,
    match_predictions,
)
from perception.model import parse_model_name
from perception.synth import draw_shapes_dataset

torch.set_num_threads(1)


def test_ap_of_three_gt_four_predictions_by_hand() -> None:
    """3 GT, predictions scored 0.9 TP, 0.8 FP, 0.7 TP, 0.6 TP give AP 84.25/101.

    Cumulative recall 1/3, 1/3, 2/3, 1 and precision 1, 1/2, 2/3, 3/4. The precision
    envelope is 1, 3/4, 3/4, 3/4. Of the 101 recall levels 0.00..1.00, the 34 levels
    r <= 0.33 first reach recall at the first prediction (envelope 1); the other 67
    levels first reach it at or after the third (envelope 3/4):
    AP = (34 * 1 + 67 * 0.75) / 101 = 84.25 / 101 = 0.83416.
    """
    tp = np.array([[True], [False], [True], [True]])
    conf = np.array([0.9, 0.8, 0.7, 0.6])
    res = ap_per_class(tp, conf, np.zeros(4, np.int64), np.zeros(3, np.int64), nc=1)
    assert res.ap[0, 0] == pytest.approx(84.25 / 101, abs=1e-9)


def test_ap_ignores_input_order_and_sorts_by_score() -> None:
    """Shuffled predictions give the same AP as sorted ones."""
    tp = np.array([[True], [True], [False], [True]])
    conf = np.array([0.7, 0.6, 0.8, 0.9])
    res = ap_per_class(tp, conf, np.zeros(4, np.int64), np.zeros(3, np.int64), nc=1)
    assert res.ap[0, 0] == pytest.approx(84.25 / 101, abs=1e-9)


def test_perfect_and_empty_curves() -> None:
    """All-correct predictions give AP 1; no predictions give AP 0."""
    assert average_precision_101(np.array([0.5, 1.0]), np.array([1.0, 1.0])) == pytest.approx(1.0)
    assert average_precision_101(np.zeros(0), np.zeros(0)) == 0.0


def test_recall_ceiling_caps_ap() -> None:
    """One of two GT found, at precision 1: levels up to 0.50 count, AP = 51/101."""
    assert average_precision_101(np.array([0.5]), np.array([1.0])) == pytest.approx(51 / 101)


def test_matching_is_greedy_by_score_and_unique_per_gt() -> None:
    """Two predictions on one GT: the higher score is the TP, the other an FP, per threshold."""
    iou = np.array([[0.6], [0.9]])
    tp = match_predictions(iou, np.array([0, 0]), np.array([0]), np.array([0.95, 0.5]))
    # Threshold 0.50 and 0.55: the 0.95 prediction (IoU 0.6) takes the GT.
    assert tp[0, 0]
    assert not tp[1, 0]
    # Threshold 0.65 and up: the first cannot match, so the second (IoU 0.9) takes it up to 0.9.
    assert not tp[0, 3]
    assert tp[1, 3]
    assert tp[1, 8]
    assert not tp[1, 9]


def test_matching_requires_same_class() -> None:
    """A perfect box of the wrong class is never a true positive."""
    tp = match_predictions(np.array([[1.0]]), np.array([1]), np.array([0]), np.array([0.9]))
    assert not tp.any()


def test_precision_recall_f1_at_best_confidence() -> None:
    """Two TPs above an FP: best F1 stops before the FP, at P = 1 and R = 2/3."""
    tp = np.array([[True], [True], [False]])
    conf = np.array([0.9, 0.8, 0.3])
    res = ap_per_class(tp, conf, np.zeros(3, np.int64), np.zeros(3, np.int64), nc=1)
    assert res.precision[0] == pytest.approx(1.0)
    assert res.recall[0] == pytest.approx(2 / 3)
    assert res.f1[0] == pytest.approx(0.8)
    assert 0.3 < res.best_conf <= 0.8


def test_confusion_matrix_counts_hits_confusions_and_misses() -> None:
    """A right hit, a class confusion, a missed GT and a spurious box land in their cells."""
    cm = ConfusionMatrix(nc=2)
    iou = np.array([[0.9, 0.0, 0.0], [0.0, 0.8, 0.0], [0.0, 0.0, 0.0]])
    cm.update(iou, np.array([0, 0, 1]), np.array([0.9, 0.9, 0.9]), np.array([0, 1, 1]))
    m = cm.matrix
    assert m[0, 0] == 1  # predicted 0, true 0
    assert m[0, 1] == 1  # predicted 0, true 1
    assert m[2, 1] == 1  # missed true 1 (background row)
    assert m[1, 2] == 1  # spurious predicted 1 (background column)
    assert m.sum() == 4


def test_summary_means_over_classes_with_instances() -> None:
    """Overall mAP averages only classes that have ground truth."""
    tp = np.array([[True] * 10, [False] * 10])
    conf = np.array([0.9, 0.8])
    res = ap_per_class(tp, conf, np.array([0, 1]), np.array([0]), nc=2)
    s = EvalResult.summary(res)
    assert s["map50"] == pytest.approx(1.0)
    assert s["map50_95"] == pytest.approx(1.0)


def test_by_condition_scores_each_ballast_group(tmp_path: Path) -> None:
    """Per-condition rows of conditions.csv split the images; each group is scored alone."""
    names = ("tool",)
    hit = ImageStats(
        str((tmp_path / "images/test/a.jpg").resolve()),
        np.ones((1, 10), bool),
        np.array([0.9]),
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
    )
    miss = ImageStats(
        str((tmp_path / "images/test/b.jpg").resolve()),
        np.zeros((1, 10), bool),
        np.array([0.9]),
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
    )
    all_tp = np.concatenate([hit.tp, miss.tp])
    box = ap_per_class(
        all_tp, np.array([0.9, 0.9]), np.zeros(2, np.int64), np.zeros(2, np.int64), 1
    )
    res = EvalResult(names, box, np.zeros((2, 2), np.int64), 2, per_image=[hit, miss])
    (tmp_path / "conditions.csv").write_text(
        "image,split,ballast,lighting,scenario\n"
        "images/test/a.jpg,test,dry,sun,A\n"
        "images/test/b.jpg,test,wet,sun,A\n"
        "images/train/c.jpg,train,wet,sun,A\n",
        encoding="utf-8",
    )
    out = by_condition(res, tmp_path / "conditions.csv")
    assert out["ballast"]["dry"]["map50"] == pytest.approx(1.0)
    assert out["ballast"]["wet"]["map50"] == pytest.approx(0.0)
    assert out["ballast"]["wet"]["images"] == 1
    assert out["lighting"]["sun"]["images"] == 2
    assert by_condition(res, tmp_path / "missing.csv") == {}


def test_by_condition_gives_a_segmenters_mask_metrics_beside_its_boxes(tmp_path: Path) -> None:
    """With mask matches per image, each group has mask_* metrics too: here both boxes
    hit, and only image a's mask does, so scenario A scores box 1.0 and mask 0.0 (b's
    mask missed), B box 1.0 and mask 1.0."""
    names = ("tool",)

    def stats(name: str, mask_hit: bool) -> ImageStats:
        return ImageStats(
            str((tmp_path / f"images/test/{name}.jpg").resolve()),
            np.ones((1, 10), bool), np.array([0.9]), np.zeros(1, np.int64),
            np.zeros(1, np.int64), np.full((1, 10), mask_hit),
        )  # fmt: skip

    a, b = stats("a", True), stats("b", False)
    conf, cls = np.array([0.9, 0.9]), np.zeros(2, np.int64)
    box = ap_per_class(np.concatenate([a.tp, b.tp]), conf, cls, cls, 1)
    mask = ap_per_class(np.concatenate([a.tp_mask, b.tp_mask]), conf, cls, cls, 1)  # type: ignore[list-item]
    res = EvalResult(names, box, np.zeros((2, 2), np.int64), 2, mask, per_image=[a, b])
    (tmp_path / "conditions.csv").write_text(
        "image,split,ballast,lighting,scenario\n"
        "images/test/a.jpg,test,dry,sun,B\n"
        "images/test/b.jpg,test,dry,sun,A\n",
        encoding="utf-8",
    )
    out = by_condition(res, tmp_path / "conditions.csv")
    assert out["scenario"]["A"]["map50"] == pytest.approx(1.0)
    assert out["scenario"]["A"]["mask_map50"] == pytest.approx(0.0)
    assert out["scenario"]["B"]["mask_map50"] == pytest.approx(1.0)
    assert out["ballast"]["dry"]["mask_map50"] == pytest.approx(0.5, abs=0.01)
    assert "mask_images" not in out["scenario"]["A"]


class _OracleModel:
    """Predicts each image's ground truth exactly (score 0.9), in the decoded head layout."""

    def __init__(self, batches: list[Any], nc: int) -> None:
        self.nc = nc
        self.spec = parse_model_name("yolov8n")
        self._targets = [b.targets for b in batches]
        self._i = 0

    def eval(self) -> _OracleModel:
        return self

    def predict(self, imgs: torch.Tensor) -> tuple[torch.Tensor, None]:
        t = self._targets[self._i]
        self._i += 1
        b, _, h, w = imgs.shape
        n_max = max(int((t[:, 0] == i).sum()) for i in range(b))
        out = torch.zeros(b, 4 + self.nc, max(n_max, 1))
        for i in range(b):
            g = t[t[:, 0] == i]
            cxcy, wh = g[:, 2:4] * torch.tensor([w, h]), g[:, 4:6] * torch.tensor([w, h])
            out[i, :4, : len(g)] = torch.cat((cxcy - wh / 2, cxcy + wh / 2), 1).T
            out[i, 4 + g[:, 1].long(), torch.arange(len(g))] = 0.9
        return out, None


def test_evaluate_scores_an_oracle_as_perfect(tmp_path: Path) -> None:
    """Predictions equal to the labels give P = R = mAP = 1 and a diagonal confusion matrix."""
    cfg = load_data_config(draw_shapes_dataset(tmp_path / "d", 12, seed=1, imgsz_hw=(64, 96)))
    ds = YoloDataset(list_images(cfg.splits["train"]), 3, 64, augment=False, segment=False)
    loader = DataLoader(ds, batch_size=4, shuffle=False, collate_fn=collate)
    oracle = _OracleModel(list(loader), 3)
    res = evaluate(oracle, loader, cfg.names, torch.device("cpu"))  # type: ignore[arg-type]
    s = EvalResult.summary(res.box)
    assert s["map50"] == pytest.approx(1.0)
    assert s["map50_95"] == pytest.approx(1.0)
    assert s["precision"] == pytest.approx(1.0)
    assert s["recall"] == pytest.approx(1.0)
    n_gt = int(res.box.instances.sum())
    assert int(np.trace(res.confusion)) == n_gt
    assert int(res.confusion.sum()) == n_gt
    json.dumps(res.to_dict())


def test_eval_main_writes_plots_to_an_explicit_out_dir(tmp_path: Path) -> None:
    """With out_dir given, the PNGs go there and not beside the weights."""
    from perception.evaluate import eval_main
    from perception.infer import WeightsMeta, save_weights
    from perception.model import build_model

    data = draw_shapes_dataset(tmp_path / "d", 6, seed=0, imgsz_hw=(64, 64))
    meta = WeightsMeta("yolov8n", "none", ("circle", "rectangle", "triangle"), 64, "test")
    weights = save_weights(tmp_path / "pkg" / "w.pt", build_model("yolov8n", 3), meta)
    res = eval_main(weights, data, split="val", out_dir=tmp_path / "plots")
    assert (tmp_path / "plots" / "eval_val_PR_curve.png").is_file()
    assert (tmp_path / "plots" / "eval_val_confusion_matrix.png").is_file()
    assert not list((tmp_path / "pkg").glob("*.png"))
    assert res["split"] == "val"
    assert res["images"] == 1
