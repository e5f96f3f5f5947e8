"""Tests of the ONNX path: the export passes onnx.checker and describes itself, ONNX Runtime
agrees with torch on rendered frames, and every bad file is a PerceptionError naming it.

Tolerances (float32 both ways; the same fused weights): raw outputs within 1e-2 px for
boxes, 1e-4 for class probabilities and mask coefficients' products (prototypes 1e-3);
detections the same classes in the same order, boxes within 1 px, scores within 1e-3,
masks differing in at most 0.5 % of their pixels. Measured: boxes 7e-4 px, scores 1e-6.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
import torch
from numpy.typing import NDArray

from common.errors import PerceptionError
from perception.augment import letterbox
from perception.infer import Detector, WeightsMeta, input_shape_for, load_weights, save_weights
from perception.model import build_model
from perception.onnxrt import (
    META_KEYS,
    OnnxBackend,
    cached_export,
    export_onnx,
    file_sha256,
    load_onnx_backend,
    load_onnx_detector,
)

WEIGHTS = Path(__file__).resolve().parents[2] / "perception" / "weights"
# The shipped tool and log segmenters, and the box-only tool detector (the seg model's
# --init, and the ONNX path of a detection-only model).
SHIPPED = {
    "tools": WEIGHTS / "ra-yolo-n-seg-tools.pt",
    "logs": WEIGHTS / "ra-yolo-n-seg-logs.pt",
    "tools_box": WEIGHTS / "ra-yolo-n-tools.pt",
}
MODELS = list(SHIPPED)
SEGMENTS = {"tools": True, "logs": True, "tools_box": False}


def _frame(frames: dict[str, NDArray[np.uint8]], model: str) -> NDArray[np.uint8]:
    return frames["logs" if model == "logs" else "tools"]


torch.set_num_threads(1)


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> dict[str, NDArray[np.uint8]]:
    """One rendered 640x480 frame of each simulated cell (seed 7, scenario A)."""
    from drivers.sim.scene_io import sim_scene_main

    out = {}
    for cell in ("tools", "logs"):
        d = tmp_path_factory.mktemp(f"scene_{cell}")
        sim_scene_main(cell, "A", 7, d)
        bgr = cv2.imread(str(next(d.glob("*_rgb.png"))))
        out[cell] = np.ascontiguousarray(bgr[:, :, ::-1])
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The shipped models and the box-only tool detector exported to ONNX."""
    d = tmp_path_factory.mktemp("onnx")
    return {cell: export_onnx(pt, d / f"{pt.stem}.onnx").path for cell, pt in SHIPPED.items()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small random-weights detector (imgsz 128) whose exports take a fraction of a second."""
    d = tmp_path_factory.mktemp("tiny")
    torch.manual_seed(0)
    meta = WeightsMeta("yolov8n", "none", ("a", "b"), 128, "test")
    return save_weights(d / "tiny.pt", build_model("yolov8n", 2).eval(), meta)


@pytest.fixture(scope="module")
def tiny_onnx(tmp_path_factory: pytest.TempPathFactory, tiny: Path) -> Path:
    """``tiny`` exported for 640x480 frames (input 1x3x96x128)."""
    return export_onnx(tiny, tmp_path_factory.mktemp("tiny_onnx") / "t.onnx").path


@pytest.mark.parametrize("cell", MODELS)
def test_export_passes_the_checker_and_carries_the_weights_metadata(
    exported: dict[str, Path], cell: str
) -> None:
    """The .onnx passes onnx.checker (full check) and its metadata_props name the model,
    classes, imgsz, train command and the sha256 of the .pt it came from."""
    proto = onnx.load(str(exported[cell]))
    onnx.checker.check_model(proto, full_check=True)
    props = {p.key: p.value for p in proto.metadata_props}
    assert set(META_KEYS) <= set(props)
    _, meta, _ = load_weights(SHIPPED[cell])
    assert props["format"] == "cellctl-yolo/1"
    assert props["model_name"] == meta.model_name
    assert props["imgsz"] == str(meta.imgsz)
    assert props["train_command"] == meta.train_command
    assert props["source_sha256"] == file_sha256(SHIPPED[cell])
    h, w = input_shape_for(480, 640, meta.imgsz)
    dims = [d.dim_value for d in proto.graph.input[0].type.tensor_type.shape.dim]
    assert dims == [1, 3, h, w]
    assert len(proto.graph.output) == (2 if SEGMENTS[cell] else 1)


@pytest.mark.parametrize("cell", MODELS)
def test_raw_outputs_agree_with_torch(
    exported: dict[str, Path], frames: dict[str, NDArray[np.uint8]], cell: str
) -> None:
    """On a rendered frame the ONNX Runtime predictions (and prototypes) equal the fused
    torch model's within the stated tolerances."""
    model, meta, _ = load_weights(SHIPPED[cell])
    model.fuse()
    img, _, _ = letterbox(_frame(frames, cell), input_shape_for(480, 640, meta.imgsz))
    x = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None].float() / 255
    want, want_protos = model.predict(x)
    got, got_protos = load_onnx_backend(exported[cell], threads=1).predict(x)
    nc = len(meta.class_names)
    torch.testing.assert_close(got[:, :4], want[:, :4], atol=1e-2, rtol=0)
    torch.testing.assert_close(got[:, 4 : 4 + nc], want[:, 4 : 4 + nc], atol=1e-4, rtol=0)
    if SEGMENTS[cell]:
        assert got_protos is not None
        assert want_protos is not None
        torch.testing.assert_close(got[:, 4 + nc :], want[:, 4 + nc :], atol=1e-3, rtol=1e-3)
        torch.testing.assert_close(got_protos, want_protos, atol=1e-3, rtol=1e-3)
    else:
        assert got_protos is None


@pytest.mark.parametrize("cell", MODELS)
def test_detections_agree_with_torch(
    exported: dict[str, Path], frames: dict[str, NDArray[np.uint8]], cell: str
) -> None:
    """The same Detector path over either runtime finds the same objects on a rendered
    frame: classes, boxes within 1 px, scores within 1e-3, masks within 0.5 % of pixels."""
    frame = _frame(frames, cell)
    want = Detector.load(SHIPPED[cell], threads=1).detect(frame)
    det = load_onnx_detector(exported[cell], threads=1)
    assert isinstance(det.backend, OnnxBackend)
    got = det.detect(frame)
    assert want  # the frame has objects the shipped model finds
    assert [d.class_name for d in got] == [d.class_name for d in want]
    for g, w in zip(got, want, strict=True):
        assert np.allclose(g.box_xyxy_px, w.box_xyxy_px, atol=1.0)
        assert g.score == pytest.approx(w.score, abs=1e-3)
        assert (g.mask is None) == (w.mask is None) == (not SEGMENTS[cell])
        if g.mask is not None and w.mask is not None:
            assert np.count_nonzero(g.mask != w.mask) <= 0.005 * max(w.mask.sum(), 1)


def test_missing_and_non_onnx_files_name_the_file(tmp_path: Path) -> None:
    """A missing path or a file ONNX Runtime cannot parse is a PerceptionError naming it."""
    with pytest.raises(PerceptionError, match=r"not found: .*none\.onnx"):
        load_onnx_detector(tmp_path / "none.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a protobuf at all" * 10)
    with pytest.raises(PerceptionError, match=r"junk\.onnx: ONNX Runtime cannot load it"):
        load_onnx_detector(junk)


def test_an_onnx_without_our_metadata_is_refused(tmp_path: Path, tiny_onnx: Path) -> None:
    """An ONNX model whose metadata_props lack the cellctl-yolo/1 keys (any other export)
    is refused, naming the file and the missing keys."""
    path = tiny_onnx
    proto = onnx.load(str(path))
    del proto.metadata_props[:]
    proto.metadata_props.add(key="format", value="cellctl-yolo/1")
    bare = tmp_path / "bare.onnx"
    onnx.save(proto, str(bare))
    with pytest.raises(PerceptionError, match=r"bare\.onnx: not a cellctl ONNX export.*model_name"):
        load_onnx_detector(bare)


def test_another_frame_size_is_refused_at_load_and_at_detect(tiny_onnx: Path) -> None:
    """An export for 640x480 frames loaded for 1280x1024 ones, or handed a frame of another
    size, is a PerceptionError naming the file and both shapes."""
    path = tiny_onnx
    with pytest.raises(PerceptionError, match=r"t\.onnx: input 1x3x96x128, but 1280x1024"):
        load_onnx_detector(path, frame_hw_px=(1024, 1280))
    det = load_onnx_detector(path, threads=1)
    assert isinstance(det.detect(np.zeros((480, 640, 3), np.uint8)), list)
    with pytest.raises(PerceptionError, match=r"t\.onnx: exported for input 1x3x96x128"):
        det.detect(np.zeros((1024, 1280, 3), np.uint8))


def test_an_export_of_other_weights_is_refused(tiny: Path, tiny_onnx: Path) -> None:
    """``expect_sha256`` (the configured .pt's) must be the one the export records."""
    path = tiny_onnx
    with pytest.raises(PerceptionError, match=r"t\.onnx: exported from other weights"):
        load_onnx_detector(path, expect_sha256="0" * 64)
    assert load_onnx_detector(path, expect_sha256=file_sha256(tiny)).class_names == ("a", "b")


def test_export_refuses_files_that_are_not_weights(tmp_path: Path) -> None:
    """A missing, non-torch or key-less weights file is a PerceptionError naming it."""
    out = tmp_path / "o.onnx"
    with pytest.raises(PerceptionError, match=r"not found: .*none\.pt"):
        export_onnx(tmp_path / "none.pt", out)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(PerceptionError, match=r"junk\.pt: not a cellctl-yolo/1 weights file"):
        export_onnx(junk, out)
    keyless = tmp_path / "keyless.pt"
    torch.save({"format": "cellctl-yolo/1"}, keyless)
    with pytest.raises(PerceptionError, match=r"keyless\.pt: a broken .*model_name"):
        export_onnx(keyless, out)
    assert not out.exists()


def test_cached_export_is_made_once_and_again_when_the_weights_change(
    tmp_path: Path, tiny: Path
) -> None:
    """The first call exports into the cache, the second reuses that file, and weights
    with new bytes get a new export (the file name carries their sha256)."""
    pt = tmp_path / "w.pt"
    shutil.copy(tiny, pt)
    first = cached_export(pt, tmp_path / "cache")
    mtime = first.stat().st_mtime_ns
    assert cached_export(pt, tmp_path / "cache") == first
    assert first.stat().st_mtime_ns == mtime
    torch.manual_seed(1)
    meta = WeightsMeta("yolov8n", "none", ("a", "b"), 128, "retrained")
    save_weights(pt, build_model("yolov8n", 2).eval(), meta)
    second = cached_export(pt, tmp_path / "cache")
    assert second != first
    assert load_onnx_backend(second).meta.weights.train_command == "retrained"


def test_weights_with_a_region_of_interest_export_at_the_crop_and_agree(tmp_path: Path) -> None:
    """A model trained on the bed's crop is exported at the crop's input and carries the
    region in its metadata; on the crop its outputs equal torch's, the ONNX detector's
    boxes come back in frame pixels inside the region, and frames of another size are
    refused at load. (Random weights tie hundreds of boxes, so detections are compared on
    the shipped models above.)"""
    from perception.roi import parse_roi

    torch.manual_seed(0)
    model = build_model("yolov8n", 2).eval()
    with torch.no_grad():
        for seq in model.detect.cv3:
            seq[-1].bias.fill_(4.0)  # confident: random weights still report boxes
    roi = parse_roi("100,80,420,400@640x480")
    meta = WeightsMeta("yolov8n", "none", ("a", "b"), 128, "test", roi)
    pt = save_weights(tmp_path / "roi.pt", model, meta)
    exp = export_onnx(pt, tmp_path / "roi.onnx")
    assert exp.meta.input_hw_px == (128, 128)  # the 320x320 crop, not the 640x480 frame
    assert exp.meta.weights.roi == roi
    rgb = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    img, _, _ = letterbox(roi.crop(rgb), (128, 128))
    x = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None].float() / 255
    det = load_onnx_detector(exp.path, threads=1)
    want, _ = model.fuse().predict(x)
    got, _ = det.backend.predict(x)
    torch.testing.assert_close(got, want, atol=1e-2, rtol=1e-4)
    found = det.detect(rgb)
    assert found
    for d in found:
        x1, y1, x2, y2 = d.box_xyxy_px
        assert 100 <= x1 <= x2 <= 420
        assert 80 <= y1 <= y2 <= 400
    with pytest.raises(PerceptionError, match=r"roi\.onnx: .*region of interest"):
        load_onnx_detector(exp.path, frame_hw_px=(1024, 1280))
