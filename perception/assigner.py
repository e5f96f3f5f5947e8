"""Box geometry and the task-aligned assigner (TAL, Feng et al. TOOD) for anchor-free heads.

Boxes are ``xyxy`` in pixels of the network input unless a name says otherwise. The
assigner scores each anchor for each ground-truth box by ``s**alpha * iou**beta`` (the
predicted score of the GT class and the CIoU of the predicted box), keeps the top-k anchors
whose centres lie inside the box, resolves anchors claimed by several boxes by the highest
IoU, and returns soft targets normalised by the best alignment per box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


def make_anchors(
    feats: list[torch.Tensor], strides: tuple[int, ...], offset: float = 0.5
) -> tuple[torch.Tensor, torch.Tensor]:
    """Anchor centres (A, 2) in grid units of their level and their strides (A, 1)."""
    points, stride_list = [], []
    for f, s in zip(feats, strides, strict=True):
        _, _, h, w = f.shape
        sx = torch.arange(w, device=f.device, dtype=f.dtype) + offset
        sy = torch.arange(h, device=f.device, dtype=f.dtype) + offset
        yy, xx = torch.meshgrid(sy, sx, indexing="ij")
        points.append(torch.stack((xx, yy), -1).view(-1, 2))
        stride_list.append(torch.full((h * w, 1), float(s), dtype=f.dtype, device=f.device))
    return torch.cat(points), torch.cat(stride_list)


def dist2bbox(distance: torch.Tensor, anchor_points: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """(left, top, right, bottom) distances from anchor points -> xyxy boxes."""
    lt, rb = distance.chunk(2, dim)
    return torch.cat((anchor_points - lt, anchor_points + rb), dim)


def bbox2dist(anchor_points: torch.Tensor, bbox: torch.Tensor, reg_max: float) -> torch.Tensor:
    """xyxy boxes -> (l, t, r, b) distances from anchors, clamped to [0, reg_max - 0.01]."""
    x1y1, x2y2 = bbox.chunk(2, -1)
    return torch.cat((anchor_points - x1y1, x2y2 - anchor_points), -1).clamp_(0, reg_max - 0.01)


def box_iou(box1: torch.Tensor, box2: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Pairwise IoU of (N, 4) and (M, 4) xyxy boxes -> (N, M)."""
    a1, a2 = box1[:, None, :2], box1[:, None, 2:]
    b1, b2 = box2[None, :, :2], box2[None, :, 2:]
    inter = (torch.min(a2, b2) - torch.max(a1, b1)).clamp(0).prod(2)
    area1 = (box1[:, 2:] - box1[:, :2]).clamp(0).prod(1)
    area2 = (box2[:, 2:] - box2[:, :2]).clamp(0).prod(1)
    return inter / (area1[:, None] + area2[None, :] - inter + eps)


def bbox_ciou(box1: torch.Tensor, box2: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Complete IoU of broadcastable (..., 4) xyxy boxes -> (...,)."""
    b1x1, b1y1, b1x2, b1y2 = box1.unbind(-1)
    b2x1, b2y1, b2x2, b2y2 = box2.unbind(-1)
    w1, h1 = b1x2 - b1x1, (b1y2 - b1y1).clamp(min=eps)
    w2, h2 = b2x2 - b2x1, (b2y2 - b2y1).clamp(min=eps)
    inter = (torch.min(b1x2, b2x2) - torch.max(b1x1, b2x1)).clamp(0) * (
        torch.min(b1y2, b2y2) - torch.max(b1y1, b2y1)
    ).clamp(0)
    union = w1 * h1 + w2 * h2 - inter + eps
    iou = inter / union
    cw = torch.max(b1x2, b2x2) - torch.min(b1x1, b2x1)
    ch = torch.max(b1y2, b2y2) - torch.min(b1y1, b2y1)
    c2 = cw**2 + ch**2 + eps
    rho2 = ((b2x1 + b2x2 - b1x1 - b1x2) ** 2 + (b2y1 + b2y2 - b1y1 - b1y2) ** 2) / 4
    v = (4 / math.pi**2) * (torch.atan(w2 / h2) - torch.atan(w1 / h1)).pow(2)
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (rho2 / c2 + v * alpha)


@dataclass(frozen=True)
class AssignResult:
    """Per-anchor targets: labels (b, A), boxes (b, A, 4), soft scores (b, A, nc), masks."""

    target_labels: torch.Tensor
    target_bboxes: torch.Tensor
    target_scores: torch.Tensor
    fg_mask: torch.Tensor
    target_gt_idx: torch.Tensor


class TaskAlignedAssigner:
    """TAL with ``topk`` candidates per box and alignment ``s**alpha * iou**beta``."""

    def __init__(
        self, num_classes: int, topk: int = 10, alpha: float = 0.5, beta: float = 6.0
    ) -> None:
        self.num_classes = num_classes
        self.topk = topk
        self.alpha = alpha
        self.beta = beta
        self.eps = 1e-9

    @torch.no_grad()
    def __call__(
        self,
        pd_scores: torch.Tensor,
        pd_bboxes: torch.Tensor,
        anc_points: torch.Tensor,
        *,
        gt_labels: torch.Tensor,
        gt_bboxes: torch.Tensor,
        mask_gt: torch.Tensor,
    ) -> AssignResult:
        """Assign (b, A, nc) scores and (b, A, 4) boxes to (b, n, 1) labels, (b, n, 4) GT.

        ``anc_points`` (A, 2) and all boxes are in input pixels; ``mask_gt`` (b, n, 1)
        marks real (non-padding) boxes.
        """
        b, a, nc = pd_scores.shape
        n = gt_bboxes.shape[1]
        device = pd_scores.device
        if n == 0:
            return AssignResult(
                torch.full((b, a), self.num_classes, device=device, dtype=torch.long),
                torch.zeros((b, a, 4), device=device),
                torch.zeros((b, a, nc), device=device),
                torch.zeros((b, a), device=device, dtype=torch.bool),
                torch.zeros((b, a), device=device, dtype=torch.long),
            )
        mask_in = self._in_boxes(anc_points, gt_bboxes)  # (b, n, A)
        mask_base = mask_in * mask_gt  # (b, n, A)
        labels = gt_labels.long().squeeze(-1).clamp(0, nc - 1)  # (b, n)
        # Score of each anchor's prediction for the GT class: (b, n, A).
        scores = pd_scores.permute(0, 2, 1).gather(1, labels.unsqueeze(-1).expand(b, n, a))
        overlaps = bbox_ciou(gt_bboxes.unsqueeze(2), pd_bboxes.unsqueeze(1)).clamp_(0)
        overlaps = overlaps * mask_base
        scores = scores * mask_base
        align = scores.pow(self.alpha) * overlaps.pow(self.beta)
        topk = min(self.topk, a)
        top_idx = torch.topk(align, topk, dim=-1, largest=True).indices  # (b, n, k)
        mask_topk = torch.zeros_like(align).scatter_(-1, top_idx, 1.0)
        mask_pos = mask_topk * mask_base
        # Resolve anchors claimed by more than one box: keep the box with the highest IoU.
        fg_count = mask_pos.sum(-2)  # (b, A)
        if bool((fg_count > 1).any()):
            multi = (fg_count.unsqueeze(1) > 1).expand(-1, n, -1)
            best = overlaps.argmax(1)  # (b, A)
            is_best = torch.zeros_like(mask_pos).scatter_(1, best.unsqueeze(1), 1.0)
            mask_pos = torch.where(multi, is_best, mask_pos)
            fg_count = mask_pos.sum(-2)
        target_gt_idx = mask_pos.argmax(-2)  # (b, A)
        fg_mask = fg_count > 0
        batch_ind = torch.arange(b, device=device).unsqueeze(-1)
        flat_idx = target_gt_idx + batch_ind * n
        target_labels = labels.flatten()[flat_idx]  # (b, A)
        target_bboxes = gt_bboxes.view(-1, 4)[flat_idx]  # (b, A, 4)
        target_scores = torch.nn.functional.one_hot(target_labels, nc).float()
        target_scores = target_scores * fg_mask.unsqueeze(-1)
        # Normalise: each anchor's score target is its alignment scaled so the best
        # anchor of its box reaches that box's best IoU.
        align = align * mask_pos
        pos_align = align.amax(dim=-1, keepdim=True)  # (b, n, 1)
        pos_overlaps = (overlaps * mask_pos).amax(dim=-1, keepdim=True)
        norm = (align * pos_overlaps / (pos_align + self.eps)).amax(-2).unsqueeze(-1)
        target_scores = target_scores * norm
        target_labels = torch.where(fg_mask, target_labels, self.num_classes)
        return AssignResult(target_labels, target_bboxes, target_scores, fg_mask, target_gt_idx)

    def _in_boxes(self, anc_points: torch.Tensor, gt_bboxes: torch.Tensor) -> torch.Tensor:
        """(b, n, A) float mask of anchor centres strictly inside each box."""
        b, n, _ = gt_bboxes.shape
        lt, rb = gt_bboxes.view(-1, 1, 4).chunk(2, 2)
        deltas = torch.cat((anc_points[None] - lt, rb - anc_points[None]), dim=2)
        return (deltas.amin(2) > self.eps).view(b, n, -1).float()
