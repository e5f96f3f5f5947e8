"""Inference: weights files, NMS in torch, mask decoding, and the ``Detector`` service.

A weights file is one ``torch.save`` of a plain dict (loadable with
``torch.load(weights_only=True)``): ``format`` (``cellctl-yolo/1``), ``model_name``,
``attention``, ``class_names``, ``imgsz``, ``train_command`` and ``state_dict``.

``Detector.load(path)`` builds the model, folds BN into the convs and limits torch to
``threads`` CPU threads; ``detect(rgb)`` letterboxes, runs, applies class-aware NMS and
returns ``Detection2D`` values in the input image's pixels (masks at full size). The
network runs behind ``Backend`` (the torch model itself, or ``perception.onnxrt``'s ONNX
Runtime session); everything before and after it is this module's one code path.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np
import structlog
import torch
import torch.nn.functional as nnf
from numpy.typing import NDArray

from common.errors import PerceptionError
from perception.assigner import box_iou
from perception.augment import letterbox
from perception.model import NUM_MASKS, STRIDES, YOLOModel, build_model
from perception.roi import ImageRoi, parse_roi

log = structlog.get_logger()

WEIGHTS_FORMAT = "cellctl-yolo/1"


@dataclass(frozen=True)
class Detection2D:
    """One detected object in image pixels; ``mask`` (H, W) bool for segmentation models."""

    class_id: int
    class_name: str
    score: float
    box_xyxy_px: tuple[float, float, float, float]
    mask: NDArray[np.bool_] | None = None


@runtime_checkable
class ObjectDetector(Protocol):
    """The seam states use: an RGB frame in, detections out (``Detector`` or a test fake)."""

    @property
    def class_names(self) -> tuple[str, ...]:
        """Class names in id order."""
        ...

    def detect(self, rgb: NDArray[np.uint8]) -> list[Detection2D]:
        """Detections in the frame's pixels, highest score first."""
        ...


@runtime_checkable
class Backend(Protocol):
    """The network before NMS, in whichever runtime: ``YOLOModel`` is one, and
    ``perception.onnxrt.OnnxBackend`` runs its ONNX export in ONNX Runtime."""

    def predict(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(b, 3, h, w) float32 in [0, 1] -> decoded predictions (b, 4 + nc [+ 32], A):
        xyxy boxes in input pixels, class probabilities [, mask coefficients]; and the
        mask prototypes (b, 32, h / 4, w / 4) of a -seg model, else None."""
        ...


@dataclass(frozen=True)
class WeightsMeta:
    """What a weights file says about its model."""

    model_name: str
    attention: str
    class_names: tuple[str, ...]
    imgsz: int
    train_command: str
    # The frame's region the model was trained on and looks at (``perception.roi``);
    # None: the whole frame.
    roi: ImageRoi | None = None


def save_weights(
    path: Path, model: YOLOModel, meta: WeightsMeta, extra: dict[str, Any] | None = None
) -> Path:
    """Write the state dict (float32, CPU) and metadata in one .pt."""
    state = {
        k: v.detach().float().cpu() if v.is_floating_point() else v.detach().cpu()
        for k, v in model.state_dict().items()
    }
    blob: dict[str, Any] = {
        "format": WEIGHTS_FORMAT,
        "model_name": meta.model_name,
        "attention": meta.attention,
        "class_names": list(meta.class_names),
        "imgsz": int(meta.imgsz),
        "train_command": meta.train_command,
        "state_dict": state,
    }
    if meta.roi is not None:
        blob["roi"] = meta.roi.text()
    if extra:
        blob.update(extra)
    return save_blob(blob, path)


def save_blob(blob: dict[str, Any], path: Path) -> Path:
    """``torch.save`` to ``path`` whole or not at all (a temporary file, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    return path


def export_weights(src: Path, dst: Path, half: bool = True, note: str = "") -> Path:
    """Copy a weights file for shipping: float16 tensors (half the size) and a note.

    ``load_weights`` copies them back into float32 parameters, so inference is unchanged
    but for float16 rounding of the weights.
    """
    blob = torch.load(Path(src), map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
        raise PerceptionError(f"{src}: not a {WEIGHTS_FORMAT} weights file")
    state = blob["state_dict"]
    if half:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    out = {k: v for k, v in blob.items() if k in _SHIPPED_KEYS}
    out["state_dict"] = state
    if note:
        out["export_note"] = note
    return save_blob(out, Path(dst))


_SHIPPED_KEYS = (
    "format", "model_name", "attention", "class_names", "imgsz", "train_command", "roi",
)  # fmt: skip


def load_weights(path: Path, device: str = "cpu") -> tuple[YOLOModel, WeightsMeta, dict[str, Any]]:
    """Rebuild the model of a weights file (torch only, ``weights_only=True``)."""
    path = Path(path)
    if not path.is_file():
        msg = f"weights file not found: {path}"
        raise PerceptionError(msg)
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # pickle, zip and torch errors alike: the file is not ours
        msg = f"{path}: not a {WEIGHTS_FORMAT} weights file ({exc.__class__.__name__})"
        raise PerceptionError(msg) from None
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
        msg = f"{path}: not a {WEIGHTS_FORMAT} weights file"
        raise PerceptionError(msg)
    try:
        meta = WeightsMeta(
            model_name=str(blob["model_name"]),
            attention=str(blob["attention"]),
            class_names=tuple(str(n) for n in blob["class_names"]),
            imgsz=int(blob["imgsz"]),
            train_command=str(blob.get("train_command", "")),
            roi=parse_roi(str(blob["roi"])) if blob.get("roi") else None,
        )
        model = build_model(meta.model_name, len(meta.class_names), meta.attention)
        model.load_state_dict(blob["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        msg = f"{path}: a broken {WEIGHTS_FORMAT} weights file ({exc.__class__.__name__}: {exc})"
        raise PerceptionError(msg) from None
    return model.to(device).eval(), meta, blob


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_thr: float) -> torch.Tensor:
    """Greedy NMS: indices of kept boxes, highest score first."""
    order = scores.argsort(descending=True)
    if order.numel() == 0:
        return order
    sorted_boxes = boxes[order]
    over = (box_iou(sorted_boxes, sorted_boxes) > iou_thr).triu(1).cpu().numpy()
    keep = np.ones(order.numel(), dtype=bool)
    # Row i suppresses the later (lower-score) rows it overlaps, if i itself survived.
    for i in range(order.numel()):
        if keep[i]:
            keep &= ~over[i]
    return order[torch.from_numpy(keep).to(order.device)]


def batched_nms(
    boxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor, iou_thr: float
) -> torch.Tensor:
    """Class-aware NMS: boxes of different classes are shifted apart so they never compete."""
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    offset = classes.to(boxes.dtype)[:, None] * (boxes.max() + 1.0)
    return nms(boxes + offset, scores, iou_thr)


def predict_boxes(
    model: Backend, x: torch.Tensor, flip_tta: bool = False
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``model.predict``; with ``flip_tta`` each anchor's box and class scores are the
    mean of the image's and the mirrored image's at the same place (the mirrored
    batch's anchors mapped back, its boxes mirrored back). Mask coefficients stay the
    image's own, for its own prototypes. Needs an input whose width every stride
    divides (``input_shape_for`` makes one), so that the mirrored grid is the grid."""
    preds, protos = model.predict(x)
    if not flip_tta:
        return preds, protos
    mirrored, _ = model.predict(x.flip(-1))
    hw = (int(x.shape[-2]), int(x.shape[-1]))
    m = mirrored[:, :, mirrored_anchor_order(hw, int(preds.shape[2]))]
    nc = preds.shape[1] - 4 - (NUM_MASKS if protos is not None else 0)
    w = float(x.shape[-1])
    out = preds.clone()
    out[:, 0] = (preds[:, 0] + w - m[:, 2]) / 2
    out[:, 2] = (preds[:, 2] + w - m[:, 0]) / 2
    out[:, 1] = (preds[:, 1] + m[:, 1]) / 2
    out[:, 3] = (preds[:, 3] + m[:, 3]) / 2
    out[:, 4 : 4 + nc] = (preds[:, 4 : 4 + nc] + m[:, 4 : 4 + nc]) / 2
    return out, protos


def mirrored_anchor_order(
    input_hw: tuple[int, int], n_anchors: int, strides: tuple[int, ...] = STRIDES
) -> torch.Tensor:
    """For each anchor of an (h, w) input, the index of the anchor at its mirror image
    (x -> w - x): per stride level a row-major grid of (h / s, w / s) centres, its
    columns reversed. ``PerceptionError`` when the grids do not hold ``n_anchors``
    anchors or a stride does not divide the width (the mirror would fall between
    columns)."""
    h, w = input_hw
    order, base = [], 0
    for s in strides:
        hs, ws = -(-h // s), -(-w // s)
        grid = torch.arange(hs * ws).view(hs, ws).flip(-1).reshape(-1)
        order.append(grid + base)
        base += hs * ws
    misfit = [s for s in strides if w % s]
    if base != n_anchors or misfit:
        raise PerceptionError(
            f"flip TTA: a {h}x{w} input at strides {strides} gives {base} anchors, the "
            f"network gave {n_anchors}; strides that do not divide the width: {misfit}"
        )
    return torch.cat(order)


def non_max_suppression(
    preds: torch.Tensor,
    num_classes: int,
    conf_thr: float = 0.25,
    iou_thr: float = 0.7,
    *,
    max_det: int = 300,
    max_candidates: int = 3000,
) -> list[torch.Tensor]:
    """(b, 4 + nc [+ nm], A) -> per image (n, 6 [+ nm]): x1 y1 x2 y2 score class [coefs]."""
    out = []
    for p in preds.transpose(1, 2):  # (A, 4 + nc + nm)
        box, cls, extra = p[:, :4], p[:, 4 : 4 + num_classes], p[:, 4 + num_classes :]
        score, label = cls.max(1)
        keep = score > conf_thr
        box, score, label, extra = box[keep], score[keep], label[keep], extra[keep]
        if score.numel() > max_candidates:
            top = score.topk(max_candidates).indices
            box, score, label, extra = box[top], score[top], label[top], extra[top]
        idx = batched_nms(box, score, label, iou_thr)[:max_det]
        out.append(
            torch.cat((box[idx], score[idx, None], label[idx, None].to(box.dtype), extra[idx]), 1)
        )
    return out


def decode_masks(
    protos: torch.Tensor, coefs: torch.Tensor, boxes_px: torch.Tensor, input_hw: tuple[int, int]
) -> torch.Tensor:
    """Prototypes (nm, mh, mw) x coefficients (n, nm) -> (n, H, W) probabilities in boxes."""
    nm, mh, mw = protos.shape
    if coefs.shape[0] == 0:
        return torch.zeros((0, *input_hw), device=protos.device)
    logits = (coefs @ protos.view(nm, -1)).view(-1, mh, mw)
    up = nnf.interpolate(logits[None], size=input_hw, mode="bilinear", align_corners=False)[0]
    h, w = input_hw
    cols = torch.arange(w, device=up.device, dtype=up.dtype)[None, None, :]
    rows = torch.arange(h, device=up.device, dtype=up.dtype)[None, :, None]
    x1, y1, x2, y2 = (boxes_px[:, i, None, None] for i in range(4))
    inside = (cols >= x1) & (cols < x2) & (rows >= y1) & (rows < y2)
    return up.sigmoid() * inside


def masks_in_image(
    protos: torch.Tensor,
    coefs: torch.Tensor,
    boxes_img_px: torch.Tensor,
    input_hw: tuple[int, int],
    gain: float,
    pad_xy: tuple[float, float],
    image_hw: tuple[int, int],
) -> list[NDArray[np.bool_]]:
    """(H, W) bool masks in the original image for each detection.

    Logits are built at prototype resolution, the letterbox padding is cut away there, and
    each mask is resized straight to the image (logit > 0 is probability > 0.5), then
    limited to its box: no full-size float stack is ever held.
    """
    nm, mh, mw = protos.shape
    h0, w0 = image_hw
    logits = (coefs @ protos.view(nm, -1)).view(-1, mh, mw).float().cpu().numpy()
    sy, sx = mh / input_hw[0], mw / input_hw[1]
    top, left = round(pad_xy[1] * sy), round(pad_xy[0] * sx)
    nh, nw = max(1, round(h0 * gain * sy)), max(1, round(w0 * gain * sx))
    out = []
    for logit, box in zip(logits, boxes_img_px.cpu().tolist(), strict=True):
        full = cv2.resize(
            logit[top : top + nh, left : left + nw], (w0, h0), interpolation=cv2.INTER_LINEAR
        )
        mask = np.zeros((h0, w0), dtype=bool)
        x1, y1 = int(np.floor(box[0])), int(np.floor(box[1]))
        x2, y2 = int(np.ceil(box[2])), int(np.ceil(box[3]))
        mask[y1:y2, x1:x2] = full[y1:y2, x1:x2] > 0.0
        out.append(mask)
    return out


def input_shape_for(h: int, w: int, imgsz: int, stride: int = 32) -> tuple[int, int]:
    """Network input (h, w): long side ``imgsz``, short side padded up to a stride multiple."""
    gain = imgsz / max(h, w)
    return (
        int(np.ceil(round(h * gain) / stride) * stride),
        int(np.ceil(round(w * gain) / stride) * stride),
    )


class Detector:
    """The perception service the controller calls: weights in, ``Detection2D`` list out.

    ``backend`` runs the network (a ``YOLOModel``, moved to ``device`` and put in eval
    mode, or an ``OnnxBackend``); letterbox, NMS and masks are the same for both.
    """

    def __init__(
        self,
        backend: Backend,
        meta: WeightsMeta,
        device: str = "cpu",
        conf_thr: float = 0.25,
        iou_thr: float = 0.7,
        flip_tta: bool = False,
    ) -> None:
        if isinstance(backend, torch.nn.Module):
            backend.to(device).eval()
        self.backend = backend
        self.flip_tta = flip_tta
        self.meta = meta
        self.device = torch.device(device)
        self.conf_thr = conf_thr
        self.iou_thr = iou_thr
        self.imgsz = meta.imgsz

    @classmethod
    def load(
        cls,
        weights_path: Path,
        device: str = "cpu",
        threads: int = 2,
        conf_thr: float = 0.25,
        iou_thr: float = 0.7,
        flip_tta: bool = False,
    ) -> Detector:
        """Load a weights file, fuse Conv+BN, and cap torch's CPU threads at ``threads``;
        ``flip_tta``: each frame is looked at mirrored too (``predict_boxes``)."""
        if threads > 0:
            torch.set_num_threads(threads)
        model, meta, _ = load_weights(Path(weights_path), device)
        model.fuse()
        log.info(
            "detector_loaded",
            weights=str(weights_path),
            model=meta.model_name,
            classes=len(meta.class_names),
            imgsz_px=meta.imgsz,
            threads=threads,
            runtime="torch",
            flip_tta=flip_tta,
        )
        return cls(model, meta, device, conf_thr, iou_thr, flip_tta)

    @property
    def class_names(self) -> tuple[str, ...]:
        """Class names in id order."""
        return self.meta.class_names

    def detect(self, rgb: NDArray[np.uint8]) -> list[Detection2D]:
        """Detect objects in an (H, W, 3) uint8 RGB image; boxes and masks in its pixels."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            msg = f"detect expects an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}"
            raise PerceptionError(msg)
        roi = self.meta.roi
        if roi is not None:
            crop = np.ascontiguousarray(roi.crop(rgb, "camera frame"))
            return [_into_frame(d, roi) for d in self._detect_image(crop)]
        return self._detect_image(rgb)

    def _detect_image(self, rgb: NDArray[np.uint8]) -> list[Detection2D]:
        """Detections in an image the network looks at whole (the frame or its crop)."""
        h0, w0 = rgb.shape[:2]
        in_hw = input_shape_for(h0, w0, self.imgsz)
        img, gain, (px, py) = letterbox(rgb, in_hw)
        x = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).to(self.device)
        x = x[None].float() / 255.0
        preds, protos = predict_boxes(self.backend, x, self.flip_tta)
        nc = len(self.meta.class_names)
        det = non_max_suppression(preds, nc, self.conf_thr, self.iou_thr)[0]
        boxes = det[:, :4].clone()
        boxes[:, [0, 2]] = ((boxes[:, [0, 2]] - px) / gain).clamp(0, w0)
        boxes[:, [1, 3]] = ((boxes[:, [1, 3]] - py) / gain).clamp(0, h0)
        masks_full: list[NDArray[np.bool_] | None] = [None] * det.shape[0]
        if protos is not None and det.shape[0]:
            masks_full = list(
                masks_in_image(
                    protos[0], det[:, 6 : 6 + NUM_MASKS], boxes, in_hw, gain, (px, py), (h0, w0)
                )
            )
        out = []
        for i, row in enumerate(det.cpu()):
            cid = int(row[5].item())
            b = boxes[i].cpu().tolist()
            mask = masks_full[i]
            if mask is not None:
                mask.setflags(write=False)
            out.append(
                Detection2D(
                    cid,
                    self.meta.class_names[cid],
                    float(row[4].item()),
                    (b[0], b[1], b[2], b[3]),
                    mask,
                )
            )
        return out


def _into_frame(d: Detection2D, roi: ImageRoi) -> Detection2D:
    """A detection in the crop's pixels as one in the frame's."""
    b = roi.boxes_to_frame(np.array([d.box_xyxy_px]))[0]
    mask = None
    if d.mask is not None:
        mask = roi.mask_to_frame(d.mask)
        mask.setflags(write=False)
    box = (float(b[0]), float(b[1]), float(b[2]), float(b[3]))
    return Detection2D(d.class_id, d.class_name, d.score, box, mask)


def bench_inference(
    model_name: str = "ra-yolo-n",
    imgsz: int = 640,
    n_frames: int = 10,
    threads: int = 2,
    num_classes: int = 5,
) -> dict[str, float]:
    """Mean and spread of ``Detector.detect`` time (ms) on a random 640x480 RGB frame.

    Random weights (the speed does not depend on them); fused, CPU, ``threads`` threads.
    """
    import time

    torch.set_num_threads(threads)
    model = build_model(model_name, num_classes).eval().fuse()
    names = tuple(f"c{i}" for i in range(num_classes))
    det = Detector(model, WeightsMeta(model_name, model.spec.attention, names, imgsz, "bench"))
    rgb = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    det.detect(rgb)  # warm-up
    times = []
    for _ in range(n_frames):
        t0 = time.perf_counter()
        det.detect(rgb)
        times.append((time.perf_counter() - t0) * 1000.0)
    arr = np.asarray(times)
    return {
        "imgsz_px": float(imgsz),
        "threads": float(threads),
        "ms_per_frame_mean": float(arr.mean()),
        "ms_per_frame_std": float(arr.std()),
        "ms_per_frame_min": float(arr.min()),
    }
