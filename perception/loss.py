"""Training loss of the anchor-free head: BCE classification, CIoU box, DFL (+ mask BCE).

Targets arrive as one (N, 6) tensor ``[image_index, class, cx, cy, w, h]`` normalised to
the input size, and for segmentation per-instance masks (N, H/4, W/4) in the same order.
Gains follow YOLOv8 (box 7.5, cls 0.5, dfl 1.5; the mask loss uses the box gain). The
returned total is multiplied by the batch size, as the optimizer's nominal batch expects.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as nnf

from perception.assigner import (
    TaskAlignedAssigner,
    bbox2dist,
    bbox_ciou,
    dist2bbox,
    make_anchors,
)
from perception.model import YOLOModel


@dataclass(frozen=True)
class LossGains:
    """Weights of the loss terms."""

    box: float = 7.5
    cls: float = 0.5
    dfl: float = 1.5


def dfl_loss(pred_dist: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Distribution focal loss: CE to the two integer bins around each target distance.

    ``pred_dist`` (n, 4, reg_max) logits; ``target`` (n, 4) in bins; returns (n, 1).
    """
    tl = target.long()
    tr = tl + 1
    wl = tr.float() - target
    wr = 1 - wl
    reg_max = pred_dist.shape[-1]
    flat = pred_dist.reshape(-1, reg_max)
    left = nnf.cross_entropy(flat, tl.view(-1), reduction="none").view(tl.shape) * wl
    right = nnf.cross_entropy(flat, tr.view(-1), reduction="none").view(tl.shape) * wr
    return (left + right).mean(-1, keepdim=True)


def build_targets(
    targets: torch.Tensor, batch_size: int, imgsz_hw: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(N, 6) normalised targets -> padded labels (b, n, 1), xyxy px (b, n, 4), mask (b, n, 1)."""
    device = targets.device
    if targets.shape[0] == 0:
        z = torch.zeros((batch_size, 0, 1), device=device)
        return z, torch.zeros((batch_size, 0, 4), device=device), z.bool()
    idx = targets[:, 0].long()
    counts = torch.bincount(idx, minlength=batch_size)
    n = int(counts.max().item())
    labels = torch.zeros((batch_size, n, 1), device=device)
    boxes = torch.zeros((batch_size, n, 4), device=device)
    mask = torch.zeros((batch_size, n, 1), device=device, dtype=torch.bool)
    h, w = imgsz_hw
    scale = torch.tensor([w, h, w, h], device=device, dtype=targets.dtype)
    cxcywh = targets[:, 2:6] * scale
    xyxy = torch.cat((cxcywh[:, :2] - cxcywh[:, 2:] / 2, cxcywh[:, :2] + cxcywh[:, 2:] / 2), 1)
    # Slot of each target inside its image.
    order = torch.argsort(idx, stable=True)
    sorted_idx = idx[order]
    starts = torch.cumsum(counts, 0) - counts
    slot_sorted = torch.arange(len(idx), device=device) - starts[sorted_idx]
    slot = torch.empty_like(slot_sorted)
    slot[order] = slot_sorted
    labels[idx, slot, 0] = targets[:, 1]
    boxes[idx, slot] = xyxy
    mask[idx, slot, 0] = True
    return labels, boxes, mask


class DetectionLoss:
    """YOLOv8 detection loss (and mask loss when the model has a mask head)."""

    def __init__(self, model: YOLOModel, gains: LossGains | None = None) -> None:
        self.model = model
        self.nc = model.nc
        self.reg_max = model.reg_max
        self.strides = model.strides
        self.gains = gains or LossGains()
        self.assigner = TaskAlignedAssigner(self.nc, topk=10, alpha=0.5, beta=6.0)
        self.segment = model.spec.segment

    def __call__(
        self,
        outputs: tuple[list[torch.Tensor], torch.Tensor | None, torch.Tensor | None],
        targets: torch.Tensor,
        masks: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Total loss (scalar, times batch size) and detached items [box, cls, dfl(, seg)]."""
        feats, coef, protos = outputs
        b = feats[0].shape[0]
        no = self.nc + 4 * self.reg_max
        cat = torch.cat([f.view(b, no, -1) for f in feats], 2)
        pred_distri, pred_scores = torch.split(cat, [4 * self.reg_max, self.nc], dim=1)
        pred_scores = pred_scores.permute(0, 2, 1).contiguous()  # (b, A, nc)
        pred_distri = pred_distri.permute(0, 2, 1).contiguous()  # (b, A, 4*reg_max)
        dtype = pred_scores.dtype
        imgsz_hw = (feats[0].shape[2] * self.strides[0], feats[0].shape[3] * self.strides[0])
        anchors, stride_t = make_anchors(feats, self.strides)
        gt_labels, gt_bboxes, mask_gt = build_targets(targets.to(dtype), b, imgsz_hw)

        proj = torch.arange(self.reg_max, device=cat.device, dtype=dtype)
        a = pred_distri.shape[1]
        dist = pred_distri.view(b, a, 4, self.reg_max).softmax(3).matmul(proj)
        pred_bboxes = dist2bbox(dist, anchors)  # grid units of each level
        assign = self.assigner(
            pred_scores.detach().sigmoid(),
            (pred_bboxes.detach() * stride_t).type(gt_bboxes.dtype),
            anchors * stride_t,
            gt_labels=gt_labels,
            gt_bboxes=gt_bboxes,
            mask_gt=mask_gt.float(),
        )
        target_scores_sum = max(float(assign.target_scores.sum().item()), 1.0)
        loss_cls = (
            nnf.binary_cross_entropy_with_logits(
                pred_scores, assign.target_scores.to(dtype), reduction="none"
            )
            .sum()
            .div(target_scores_sum)
        )
        # Zero terms stay attached to every branch, so DistributedDataParallel sees a
        # gradient for each parameter even when a replica's batch has no objects.
        loss_box = (pred_distri * 0.0).sum()
        loss_dfl = (pred_distri * 0.0).sum()
        loss_seg = torch.zeros((), device=cat.device)
        if coef is not None and protos is not None:
            loss_seg = (coef * 0.0).sum() + (protos * 0.0).sum()
        fg = assign.fg_mask
        if bool(fg.any()):
            target_bboxes = assign.target_bboxes / stride_t
            weight = assign.target_scores.sum(-1)[fg].unsqueeze(-1)
            iou = bbox_ciou(pred_bboxes[fg], target_bboxes[fg]).unsqueeze(-1)
            loss_box = ((1.0 - iou) * weight).sum() / target_scores_sum
            target_ltrb = bbox2dist(anchors, target_bboxes, self.reg_max - 1)
            loss_dfl = (
                dfl_loss(pred_distri[fg].view(-1, 4, self.reg_max), target_ltrb[fg]) * weight
            ).sum() / target_scores_sum
            if self.segment and coef is not None and protos is not None and masks is not None:
                loss_seg = loss_seg + self._mask_loss(
                    assign.target_gt_idx,
                    fg,
                    coef=coef,
                    protos=protos,
                    masks=masks,
                    targets=targets,
                    target_bboxes_px=assign.target_bboxes,
                    imgsz_hw=imgsz_hw,
                )
        g = self.gains
        parts = [loss_box * g.box, loss_cls * g.cls, loss_dfl * g.dfl]
        if self.segment:
            parts.append(loss_seg * g.box)
        stacked = torch.stack(parts)
        return stacked.sum() * b, stacked.detach()

    def _mask_loss(
        self,
        target_gt_idx: torch.Tensor,
        fg: torch.Tensor,
        *,
        coef: torch.Tensor,
        protos: torch.Tensor,
        masks: torch.Tensor,
        targets: torch.Tensor,
        target_bboxes_px: torch.Tensor,
        imgsz_hw: tuple[int, int],
    ) -> torch.Tensor:
        """Per-pixel BCE of prototype x coefficient masks inside the GT box, per box area."""
        b, _, mh, mw = protos.shape
        idx = targets[:, 0].long()
        counts = torch.bincount(idx, minlength=b)
        starts = torch.cumsum(counts, 0) - counts
        coef_t = coef.permute(0, 2, 1)  # (b, A, nm)
        total = torch.zeros((), device=protos.device)
        n_fg = 0
        sx, sy = mw / imgsz_hw[1], mh / imgsz_hw[0]
        scale = torch.tensor([sx, sy, sx, sy], device=protos.device)
        for i in range(b):
            fg_i = fg[i]
            if not bool(fg_i.any()):
                continue
            gt_rows = starts[i] + target_gt_idx[i][fg_i]
            gt_m = masks[gt_rows].to(protos.dtype)  # (k, mh, mw)
            pred = torch.einsum("kc,chw->khw", coef_t[i][fg_i], protos[i])
            loss = nnf.binary_cross_entropy_with_logits(pred, gt_m, reduction="none")
            boxes_m = target_bboxes_px[i][fg_i] * scale
            crop = crop_mask_region(boxes_m, mh, mw)
            area = ((boxes_m[:, 2] - boxes_m[:, 0]) * (boxes_m[:, 3] - boxes_m[:, 1])).clamp(
                min=1.0
            )
            total = total + ((loss * crop).sum((1, 2)) / area).sum()
            n_fg += int(fg_i.sum().item())
        return total / max(n_fg, 1)


def crop_mask_region(boxes: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(n, h, w) float mask that is 1 inside each xyxy box (in mask pixels)."""
    x1, y1, x2, y2 = (boxes[:, i, None, None] for i in range(4))
    cols = torch.arange(w, device=boxes.device, dtype=boxes.dtype)[None, None, :]
    rows = torch.arange(h, device=boxes.device, dtype=boxes.dtype)[None, :, None]
    return ((cols >= x1) & (cols < x2) & (rows >= y1) & (rows < y2)).to(boxes.dtype)
