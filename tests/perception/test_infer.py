"""Tests of inference: NMS against brute force, weights files, mask decoding, Detector."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from common.errors import PerceptionError
from perception.augment import letterbox
from perception.infer import (
    Detection2D,
    Detector,
    WeightsMeta,
    batched_nms,
    decode_masks,
    load_weights,
    nms,
    save_weights,
)
from perception.model import build_model

torch.set_num_threads(1)


def _iou(a: list[float], b: list[float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0


def _reference_nms(
    boxes: list[list[float]], scores: list[float], classes: list[int], thr: float
) -> list[int]:
    """Textbook greedy NMS in pure Python, per class."""
    order = sorted(range(len(scores)), key=lambda i: -scores[i])
    kept: list[int] = []
    for i in order:
        if all(classes[k] != classes[i] or _iou(boxes[i], boxes[k]) <= thr for k in kept):
            kept.append(i)
    return kept


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_batched_nms_matches_brute_force(seed: int) -> None:
    """Class-aware torch NMS keeps exactly the boxes a brute-force greedy NMS keeps."""
    rng = np.random.default_rng(seed)
    n = 120
    xy = rng.uniform(0, 200, (n, 2))
    wh = rng.uniform(10, 60, (n, 2))
    boxes = np.concatenate((xy, xy + wh), 1)
    scores = rng.permutation(n) / n + 0.001  # distinct scores, no ties
    classes = rng.integers(0, 3, n)
    got = batched_nms(
        torch.tensor(boxes), torch.tensor(scores), torch.tensor(classes), 0.5
    ).tolist()
    want = _reference_nms(boxes.tolist(), scores.tolist(), classes.tolist(), 0.5)
    assert got == want


def test_nms_suppresses_overlap_but_not_other_classes() -> None:
    """Two overlapping boxes of one class collapse to one; of two classes both stay."""
    boxes = torch.tensor([[0.0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert nms(boxes, scores, 0.5).tolist() == [0, 2]
    assert sorted(batched_nms(boxes, scores, torch.tensor([0, 1, 0]), 0.5).tolist()) == [0, 1, 2]


def test_decode_masks_crops_to_boxes() -> None:
    """Decoded masks are the sigmoid of protos x coefficients, zero outside the box."""
    protos = torch.ones(32, 4, 4)
    coefs = torch.full((1, 32), 0.1)  # logit 3.2 everywhere
    m = decode_masks(protos, coefs, torch.tensor([[0.0, 0.0, 8.0, 8.0]]), (16, 16))
    assert m.shape == (1, 16, 16)
    assert float(m[0, 4, 4]) == pytest.approx(torch.sigmoid(torch.tensor(3.2)).item(), abs=1e-5)
    assert float(m[0, 12, 12]) == 0.0


def test_letterbox_keeps_aspect_and_centres() -> None:
    """A 100x200 image into 64x64 is scaled by 0.32 and padded top and bottom."""
    img = np.zeros((100, 200, 3), np.uint8)
    out, gain, (px, py) = letterbox(img, (64, 64))
    assert out.shape == (64, 64, 3)
    assert gain == pytest.approx(0.32)
    assert px == 0.0
    assert py == 16.0


def _meta(name: str, names: tuple[str, ...], imgsz: int = 64) -> WeightsMeta:
    return WeightsMeta(name, "cbam" if name.startswith("ra-") else "none", names, imgsz, "pytest")


def test_weights_round_trip_with_weights_only(tmp_path: Path) -> None:
    """A saved weights file reloads with torch.load(weights_only=True) into the same outputs."""
    torch.manual_seed(0)
    model = build_model("ra-yolo-n", 2).eval()
    path = save_weights(tmp_path / "w.pt", model, _meta("ra-yolo-n", ("a", "b")))
    blob = torch.load(path, weights_only=True)
    assert blob["model_name"] == "ra-yolo-n"
    assert blob["class_names"] == ["a", "b"]
    loaded, meta, _ = load_weights(path)
    assert meta.attention == "cbam"
    x = torch.rand(1, 3, 64, 64)
    assert torch.allclose(model.predict(x)[0], loaded.predict(x)[0])


def test_load_rejects_foreign_files(tmp_path: Path) -> None:
    """A .pt without our format tag, or a missing file, raises PerceptionError."""
    torch.save({"state_dict": {}}, tmp_path / "x.pt")
    with pytest.raises(PerceptionError, match="not a"):
        load_weights(tmp_path / "x.pt")
    with pytest.raises(PerceptionError, match="not found"):
        load_weights(tmp_path / "missing.pt")


def _confident_model(name: str, nc: int) -> torch.nn.Module:
    """A model whose class logits are pushed high so it always reports detections."""
    torch.manual_seed(0)
    model = build_model(name, nc).eval()
    with torch.no_grad():
        for seq in model.detect.cv3:
            seq[-1].bias.fill_(4.0)
    return model


def test_detector_returns_boxes_in_image_pixels(tmp_path: Path) -> None:
    """Detector.detect on a 120x200 RGB image gives Detection2D boxes inside that image."""
    model = _confident_model("ra-yolo-n", 2)
    path = save_weights(tmp_path / "d.pt", model, _meta("ra-yolo-n", ("drill", "hammer")))  # type: ignore[arg-type]
    det = Detector.load(path, threads=1)
    rgb = np.random.default_rng(0).integers(0, 255, (120, 200, 3), dtype=np.uint8)
    out = det.detect(rgb)
    assert out
    assert all(isinstance(d, Detection2D) for d in out)
    for d in out:
        x1, y1, x2, y2 = d.box_xyxy_px
        assert 0 <= x1 <= x2 <= 200
        assert 0 <= y1 <= y2 <= 120
        assert d.class_name == ("drill", "hammer")[d.class_id]
        assert d.score >= 0.25
        assert d.mask is None


def test_seg_detector_returns_full_size_masks(tmp_path: Path) -> None:
    """A -seg detector gives one read-only (H, W) bool mask per detection."""
    model = _confident_model("yolov8n-seg", 1)
    path = save_weights(tmp_path / "s.pt", model, _meta("yolov8n-seg", ("log",)))  # type: ignore[arg-type]
    for flip_tta in (False, True):  # the mirrored look's grid is the image's (any size)
        det = Detector.load(path, threads=1, flip_tta=flip_tta)
        out = det.detect(np.full((90, 130, 3), 127, np.uint8))
        assert out
        for d in out:
            assert d.mask is not None
            assert d.mask.shape == (90, 130)
            assert d.mask.dtype == np.bool_
            assert not d.mask.flags.writeable


def test_detect_rejects_wrong_images(tmp_path: Path) -> None:
    """A grey or float image breaks detect's contract."""
    path = save_weights(tmp_path / "d.pt", build_model("yolov8n", 1), _meta("yolov8n", ("x",)))
    det = Detector.load(path, threads=1)
    with pytest.raises(PerceptionError):
        det.detect(np.zeros((64, 64), np.uint8))
    with pytest.raises(PerceptionError):
        det.detect(np.zeros((64, 64, 3), np.float32))  # type: ignore[arg-type]


def test_input_shape_pads_short_side_to_stride() -> None:
    """A 640x480 frame runs at 640x480; other frames pad their short side to a multiple of 32."""
    from perception.infer import input_shape_for

    assert input_shape_for(480, 640, 640) == (480, 640)
    assert input_shape_for(480, 640, 320) == (256, 320)
    assert input_shape_for(120, 200, 64) == (64, 64)


def test_detector_satisfies_the_protocol(tmp_path: Path) -> None:
    """Detector is an ObjectDetector, so states can take either it or a fake."""
    from perception.infer import ObjectDetector

    path = save_weights(tmp_path / "d.pt", build_model("yolov8n", 1), _meta("yolov8n", ("x",)))
    assert isinstance(Detector.load(path, threads=1), ObjectDetector)


def test_masks_in_image_removes_letterbox_padding_and_crops_to_box() -> None:
    """A prototype lit in the image's top half gives a top-half mask; boxes limit it."""
    from perception.infer import masks_in_image

    # A 32x64 image letterboxed into 64x64: gain 1, 16 px pad top and bottom.
    # Prototypes are at 1/4: 16x16, the image occupies rows 4..11.
    protos = torch.full((32, 16, 16), -1.0)
    protos[0, 4:8] = 1.0  # top half of the image area
    coefs = torch.zeros((2, 32))
    coefs[:, 0] = 1.0
    boxes = torch.tensor([[0.0, 0.0, 64.0, 32.0], [0.0, 0.0, 32.0, 8.0]])
    masks = masks_in_image(protos, coefs, boxes, (64, 64), 1.0, (0.0, 16.0), (32, 64))
    assert masks[0].shape == (32, 64)
    assert masks[0][:14].all()
    assert not masks[0][18:].any()
    assert masks[1][:8, :32].all()
    assert int(masks[1].sum()) == 8 * 32


class _GridModel:
    """A stand-in network on a real anchor grid (strides 8, 16, 32): at each anchor a box
    one and a half strides wide, off its centre by a quarter stride to the right, and
    class 0 scored by ``score(x_centres, image)``."""

    def __init__(self, score: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]) -> None:
        self.score = score

    def predict(self, x: torch.Tensor) -> tuple[torch.Tensor, None]:
        h, w = x.shape[-2:]
        cols = []
        for s in (8, 16, 32):
            yy, xx = torch.meshgrid(torch.arange(h // s) * s + s / 2,
                                    torch.arange(w // s) * s + s / 2, indexing="ij")  # fmt: skip
            cx, cy = xx.reshape(-1), yy.reshape(-1)
            sc = self.score(cx, x[0])
            cols.append(torch.stack([cx - s / 2, cy - s / 2, cx + s, cy + s / 2, sc]))
        return torch.cat(cols, 1)[None], None


def test_flip_tta_averages_each_anchor_with_its_mirror_image() -> None:
    """With ``flip_tta`` each anchor's box and score are the mean of the image's and the
    mirrored image's at the same place: a network that favours the left half scores
    every anchor 0.5 (its bias cancels), and one that reads the image where the anchor
    is gives what it gives without."""
    from perception.infer import mirrored_anchor_order, predict_boxes

    x = torch.zeros((1, 3, 64, 128))
    x[..., 20:30] = 1.0
    left = _GridModel(lambda cx, img: (cx < img.shape[-1] / 2).float())
    plain, _ = predict_boxes(left, x)  # type: ignore[arg-type]
    both, _ = predict_boxes(left, x, flip_tta=True)  # type: ignore[arg-type]
    assert plain.shape == both.shape == (1, 5, 8 * 16 + 4 * 8 + 2 * 4)
    assert set(plain[0, 4].tolist()) == {0.0, 1.0}
    torch.testing.assert_close(both[0, 4], torch.full_like(both[0, 4], 0.5))
    # The box off its anchor by a quarter stride mirrors to one off by a quarter stride
    # the other way: the mean is as wide and centred on the anchor.
    width = plain[0, 2] - plain[0, 0]
    torch.testing.assert_close(both[0, 2] - both[0, 0], width)
    torch.testing.assert_close((both[0, 0] + both[0, 2]) / 2,
                               (plain[0, 0] + plain[0, 2]) / 2 - width / 6)  # fmt: skip
    torch.testing.assert_close(both[0, [1, 3]], plain[0, [1, 3]])
    # A network that reads the two pixels round each anchor centre sees, at the mirror
    # image of an anchor in the mirrored image, what it sees there: nothing changes.
    local = _GridModel(lambda cx, img: (img[0, 0, cx.long() - 1] + img[0, 0, cx.long()]) / 2)
    x = torch.zeros((1, 3, 64, 128))
    x[..., 4:12] = 1.0  # under the anchor centres x = 4, 8 and 12
    plain, _ = predict_boxes(local, x)  # type: ignore[arg-type]
    both, _ = predict_boxes(local, x, flip_tta=True)  # type: ignore[arg-type]
    assert plain[0, 4].max() == 1.0
    torch.testing.assert_close(both[0, 4], plain[0, 4])
    order = mirrored_anchor_order((64, 128), both.shape[2])
    assert sorted(order.tolist()) == list(range(both.shape[2]))
    assert order[0] == 15  # each level's rows reversed
    assert order[8 * 16] == 8 * 16 + 7
    with pytest.raises(PerceptionError, match="flip TTA"):
        mirrored_anchor_order((64, 100), 1000)
