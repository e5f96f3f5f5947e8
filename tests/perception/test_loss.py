"""Tests of box geometry, the task-aligned assigner and the loss terms."""

from __future__ import annotations

import math

import pytest
import torch

from perception.assigner import (
    TaskAlignedAssigner,
    bbox2dist,
    bbox_ciou,
    box_iou,
    dist2bbox,
    make_anchors,
)
from perception.loss import build_targets, dfl_loss

torch.set_num_threads(1)


def test_box_iou_by_hand() -> None:
    """Two 2x2 boxes overlapping in a 1x2 strip have IoU 2 / 6."""
    a = torch.tensor([[0.0, 0, 2, 2]])
    b = torch.tensor([[1.0, 0, 3, 2]])
    assert float(box_iou(a, b)[0, 0]) == pytest.approx(2 / 6, abs=1e-6)


def test_ciou_penalises_distance_and_aspect() -> None:
    """CIoU is 1 for equal boxes, IoU minus the centre term for shifted same-shape boxes."""
    a = torch.tensor([0.0, 0, 2, 2])
    assert float(bbox_ciou(a, a)) == pytest.approx(1.0, abs=1e-6)
    b = torch.tensor([1.0, 0, 3, 2])
    # IoU 1/3; centres 1 apart; enclosing box 3x2 -> diagonal^2 13; same aspect -> v = 0.
    assert float(bbox_ciou(a, b)) == pytest.approx(1 / 3 - 1 / 13, abs=1e-5)


def test_anchor_grid_and_distance_round_trip() -> None:
    """Anchors sit at cell centres per level; box -> distances -> box is the identity."""
    feats = [torch.zeros(1, 1, 2, 3), torch.zeros(1, 1, 1, 2)]
    pts, strides = make_anchors(feats, (8, 16))
    assert pts.shape == (8, 2)
    assert pts[0].tolist() == [0.5, 0.5]
    assert pts[5].tolist() == [2.5, 1.5]
    assert strides[:, 0].tolist() == [8.0] * 6 + [16.0] * 2
    box = torch.tensor([[0.0, 0.0, 3.0, 2.0]]).expand(8, 4)
    d = bbox2dist(pts, box, 15)
    inside = (pts[:, 0] < 3) & (pts[:, 1] < 2)
    assert torch.allclose(dist2bbox(d, pts)[inside], box[inside], atol=1e-6)


def test_dfl_loss_is_lowest_for_the_two_neighbouring_bins() -> None:
    """A target of 2.25 bins is best fit by weights 0.75 / 0.25 on bins 2 and 3."""
    target = torch.full((1, 4), 2.25)
    good = torch.full((1, 4, 16), -10.0)
    good[..., 2] = math.log(0.75)
    good[..., 3] = math.log(0.25)
    bad = torch.zeros((1, 4, 16))
    assert float(dfl_loss(good, target)) < float(dfl_loss(bad, target))
    # The minimum equals the entropy of (0.75, 0.25).
    h = -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    assert float(dfl_loss(good, target)) == pytest.approx(h, abs=1e-3)


def test_build_targets_pads_per_image() -> None:
    """Targets of images 0, 0, 2 become a (3, 2, ...) padded batch with a validity mask."""
    t = torch.tensor(
        [[0, 1, 0.5, 0.5, 0.5, 0.5], [2, 0, 0.25, 0.25, 0.5, 0.5], [0, 2, 0.5, 0.5, 0.1, 0.1]]
    )
    labels, boxes, mask = build_targets(t, 3, (100, 200))
    assert labels.shape == (3, 2, 1)
    assert mask[:, :, 0].tolist() == [[True, True], [False, False], [True, False]]
    assert labels[0, :, 0].tolist() == [1.0, 2.0]
    assert boxes[0, 0].tolist() == pytest.approx([50.0, 25.0, 150.0, 75.0])
    assert boxes[2, 0].tolist() == pytest.approx([0.0, 0.0, 100.0, 50.0])


def _grid(n: int, stride: float) -> torch.Tensor:
    xs = (torch.arange(n, dtype=torch.float32) + 0.5) * stride
    yy, xx = torch.meshgrid(xs, xs, indexing="ij")
    return torch.stack((xx, yy), -1).view(-1, 2)


def test_assigner_picks_topk_inside_box_with_soft_scores() -> None:
    """Only anchors inside the GT are positive, at most top-k, with targets in (0, IoU]."""
    anchors = _grid(8, 8.0)  # 64 anchors at 4, 12, ..., 60 px
    a = anchors.shape[0]
    gt = torch.tensor([[[8.0, 8.0, 40.0, 40.0]]])
    # Predicted boxes: each anchor predicts a 32x32 box around itself; the class score is 0.5.
    pd = torch.cat((anchors - 16, anchors + 16), 1)[None]
    scores = torch.full((1, a, 2), 0.5)
    res = TaskAlignedAssigner(2, topk=10)(
        scores,
        pd,
        anchors,
        gt_labels=torch.tensor([[[1.0]]]),
        gt_bboxes=gt,
        mask_gt=torch.ones(1, 1, 1),
    )
    fg = res.fg_mask[0]
    assert 0 < int(fg.sum()) <= 10
    inside = (anchors[:, 0] > 8) & (anchors[:, 0] < 40) & (anchors[:, 1] > 8) & (anchors[:, 1] < 40)
    assert bool(inside[fg].all())
    assert bool((res.target_labels[0][fg] == 1).all())
    assert bool((res.target_labels[0][~fg] == 2).all())  # background label = num_classes
    ts = res.target_scores[0]
    assert float(ts[~fg].abs().sum()) == 0.0
    assert float(ts[fg, 0].abs().sum()) == 0.0
    assert float(ts[fg, 1].max()) == pytest.approx(
        float(bbox_ciou(gt[0, 0], pd[0][fg]).max()), abs=1e-5
    )


def test_assigner_gives_shared_anchor_to_best_iou_box() -> None:
    """An anchor inside two boxes goes to the one its prediction overlaps more."""
    anchors = torch.tensor([[20.0, 20.0]])
    pd = torch.tensor([[[10.0, 10.0, 30.0, 30.0]]])
    gt = torch.tensor([[[0.0, 0.0, 60.0, 60.0], [11.0, 11.0, 31.0, 31.0]]])
    res = TaskAlignedAssigner(1, topk=10)(
        torch.full((1, 1, 1), 0.9),
        pd,
        anchors,
        gt_labels=torch.zeros(1, 2, 1),
        gt_bboxes=gt,
        mask_gt=torch.ones(1, 2, 1),
    )
    assert bool(res.fg_mask[0, 0])
    assert int(res.target_gt_idx[0, 0]) == 1
    assert res.target_bboxes[0, 0].tolist() == [11.0, 11.0, 31.0, 31.0]


def test_assigner_without_objects_is_all_background() -> None:
    """With no GT boxes every anchor is background with zero score targets."""
    res = TaskAlignedAssigner(3)(
        torch.rand(2, 5, 3),
        torch.rand(2, 5, 4),
        torch.rand(5, 2),
        gt_labels=torch.zeros(2, 0, 1),
        gt_bboxes=torch.zeros(2, 0, 4),
        mask_gt=torch.zeros(2, 0, 1),
    )
    assert not bool(res.fg_mask.any())
    assert float(res.target_scores.sum()) == 0.0
