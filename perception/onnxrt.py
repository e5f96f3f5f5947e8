"""The ONNX path: ``cellctl export --format onnx`` and the ONNX Runtime ``Backend``.

- ``export_onnx(weights, out)``: the network before NMS (``YOLOModel.predict``: decoded
  predictions, and the mask prototypes of a -seg model), Conv+BN folded, traced at the
  one input shape a ``frame_hw_px`` frame letterboxes to (``infer.input_shape_for``:
  256x192 for a 640x480 frame at imgsz 256; the crop's, for weights with a region of
  interest), checked with ``onnx.checker``. The ``cellctl-yolo/1`` metadata (the region
  too) and the source file's sha256 go into the model's ``metadata_props``, so an
  ``.onnx`` says what it is without its ``.pt``.
- ``OnnxBackend``: one ONNX Runtime CPU session (``ORT_ENABLE_ALL``, ``threads`` intra-op
  threads, no spinning); ``load_onnx_detector`` wraps it in the same ``Detector`` the
  torch model runs in.
- ``cached_export(weights, cache_dir)``: the export of ``weights`` in ``cache_dir``, made
  on first use and remade when the weights change (the file name carries their sha256).

The exporter is torch's TorchScript-based one (``dynamo=False``): it is in torch 2.13,
needs no ``onnxscript``, and traces this fixed-shape network exactly. Only the export
imports ``onnx``; running needs ``onnxruntime`` alone.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import structlog
import torch

from common.errors import PerceptionError
from perception.infer import WEIGHTS_FORMAT, Detector, WeightsMeta, input_shape_for, load_weights
from perception.model import YOLOModel
from perception.roi import parse_roi

log = structlog.get_logger()

OPSET = 17
FRAME_HW_PX = (480, 640)  # the cell camera's frame (RealSense D435 colour, 640x480)
INPUT_NAME = "images"
# Keys every cellctl .onnx carries in metadata_props (all strings; lists as JSON).
META_KEYS = (
    "format", "model_name", "attention", "class_names", "imgsz", "train_command",
    "source_sha256", "frame_hw_px", "input_hw_px",
)  # fmt: skip


@dataclass(frozen=True)
class OnnxMeta:
    """What a cellctl ``.onnx`` says about itself (its ``metadata_props``)."""

    weights: WeightsMeta
    source_sha256: str  # of the .pt it was exported from
    source_file: str  # that file's name, for the reader
    frame_hw_px: tuple[int, int]  # the frame size it was exported for
    input_hw_px: tuple[int, int]  # the network input that frame letterboxes to

    def props(self) -> dict[str, str]:
        """``metadata_props`` entries."""
        w = self.weights
        return {
            "format": WEIGHTS_FORMAT,
            "model_name": w.model_name,
            "attention": w.attention,
            "class_names": json.dumps(list(w.class_names)),
            "imgsz": str(w.imgsz),
            "train_command": w.train_command,
            "source_sha256": self.source_sha256,
            "source_file": self.source_file,
            "frame_hw_px": json.dumps(list(self.frame_hw_px)),
            "input_hw_px": json.dumps(list(self.input_hw_px)),
            "roi": w.roi.text() if w.roi is not None else "",
        }

    @classmethod
    def from_props(cls, props: dict[str, str], path: Path) -> OnnxMeta:
        """Parse ``metadata_props``; ``PerceptionError`` naming ``path`` when they are not
        a cellctl export's."""
        missing = [k for k in META_KEYS if k not in props]
        if missing or props["format"] != WEIGHTS_FORMAT:
            what = f"missing {', '.join(missing)}" if missing else f"format {props['format']!r}"
            msg = (
                f"{path}: not a cellctl ONNX export (metadata_props: {what}); make one with "
                "`cellctl export --weights W --format onnx`"
            )
            raise PerceptionError(msg)
        try:
            names = tuple(str(n) for n in json.loads(props["class_names"]))
            frame = json.loads(props["frame_hw_px"])
            inp = json.loads(props["input_hw_px"])
            roi = parse_roi(props["roi"]) if props.get("roi") else None
            meta = cls(
                WeightsMeta(
                    props["model_name"], props["attention"], names, int(props["imgsz"]),
                    props["train_command"], roi,
                ),
                props["source_sha256"], props.get("source_file", ""),
                (int(frame[0]), int(frame[1])), (int(inp[0]), int(inp[1])),
            )  # fmt: skip
        except (ValueError, TypeError, IndexError, KeyError, PerceptionError) as exc:
            msg = f"{path}: malformed cellctl metadata_props ({exc})"
            raise PerceptionError(msg) from None
        return meta


@dataclass(frozen=True)
class OnnxExport:
    """One ``export_onnx`` result."""

    path: Path
    meta: OnnxMeta
    outputs: tuple[str, ...]
    export_s: float


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class _Predict(torch.nn.Module):
    """``YOLOModel.predict`` as a module whose outputs are plain tensors (for tracing)."""

    def __init__(self, model: YOLOModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Decoded predictions [, prototypes]."""
        feats, coef, protos = self.model(x)
        preds = self.model.decode(feats, coef)
        return (preds,) if protos is None else (preds, protos)


def network_input_hw(meta: WeightsMeta, frame_hw_px: tuple[int, int]) -> tuple[int, int]:
    """The network input (h, w) a ``frame_hw_px`` frame becomes in ``Detector.detect``:
    the letterboxed frame, or its region of interest's crop (``PerceptionError`` when that
    region is for frames of another size)."""
    if meta.roi is None:
        return input_shape_for(frame_hw_px[0], frame_hw_px[1], meta.imgsz)
    meta.roi.check_frame(frame_hw_px[1], frame_hw_px[0], "the export's frame")
    return input_shape_for(meta.roi.h_px, meta.roi.w_px, meta.imgsz)


def export_onnx(
    weights_path: Path, out_path: Path, frame_hw_px: tuple[int, int] | None = None
) -> OnnxExport:
    """Export a ``cellctl-yolo/1`` weights file to ONNX (see the module docstring) for
    ``frame_hw_px`` frames (default: its region of interest's frame, else 640x480)."""
    import time

    import onnx

    t0 = time.perf_counter()
    weights_path, out_path = Path(weights_path), Path(out_path)
    model, wmeta, _ = load_weights(weights_path)  # PerceptionError: missing or not ours
    model.eval().fuse()
    if frame_hw_px is None:
        roi = wmeta.roi
        frame_hw_px = (roi.frame_h_px, roi.frame_w_px) if roi is not None else FRAME_HW_PX
    in_hw = network_input_hw(wmeta, frame_hw_px)
    meta = OnnxMeta(wmeta, file_sha256(weights_path), weights_path.name, frame_hw_px, in_hw)
    outputs = ("preds", "protos") if model.spec.segment else ("preds",)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(out_path.name + ".tmp")
    x = torch.zeros((1, 3, *in_hw), dtype=torch.float32)
    try:
        with warnings.catch_warnings(), torch.no_grad():
            # The TorchScript exporter announces its own deprecation; the dynamo one would
            # need onnxscript (the module docstring says why this one).
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(
                _Predict(model), (x,), str(tmp), dynamo=False, opset_version=OPSET,
                input_names=[INPUT_NAME], output_names=list(outputs),
            )  # fmt: skip
        proto = onnx.load(str(tmp))
        del proto.metadata_props[:]
        for k, v in meta.props().items():
            proto.metadata_props.add(key=k, value=v)
        proto.doc_string = f"cellctl {wmeta.model_name} exported from {weights_path.name}"
        onnx.checker.check_model(proto, full_check=True)
        onnx.save(proto, str(tmp))
        tmp.replace(out_path)
    finally:
        tmp.unlink(missing_ok=True)  # a failed export leaves no half-written file
    res = OnnxExport(out_path, meta, outputs, time.perf_counter() - t0)
    log.info(
        "onnx_exported", weights=str(weights_path), onnx=str(out_path), model=wmeta.model_name,
        input_hw_px=list(in_hw), export_s=round(res.export_s, 3),
    )  # fmt: skip
    return res


class OnnxBackend:
    """``Backend`` over one ONNX Runtime CPU session of a cellctl export."""

    runtime = "onnx"

    def __init__(self, session: Any, path: Path, meta: OnnxMeta) -> None:
        self._session = session
        self.path = path
        self.meta = meta
        self.input_shape = (1, 3, *meta.input_hw_px)
        self._outputs = [o.name for o in session.get_outputs()]

    def predict(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The session's outputs as torch tensors (no copy)."""
        if tuple(x.shape) != self.input_shape:
            msg = (
                f"{self.path}: exported for input {_shape(self.input_shape)} (frames of "
                f"{_hw(self.meta.frame_hw_px)} px), got {_shape(tuple(x.shape))}; export it "
                "for this frame size"
            )
            raise PerceptionError(msg)
        arr = x.detach().cpu().numpy().astype(np.float32, copy=False)
        outs = self._session.run(self._outputs, {INPUT_NAME: arr})
        preds = torch.from_numpy(outs[0])
        return preds, torch.from_numpy(outs[1]) if len(outs) > 1 else None


def _shape(s: tuple[int, ...]) -> str:
    return "x".join(str(v) for v in s)


def _hw(hw: tuple[int, int]) -> str:
    return f"{hw[1]}x{hw[0]}"


def session_options(threads: int) -> Any:
    """The session settings the cell and ``bench perception`` use: every graph
    optimisation, ``threads`` intra-op threads (one inter-op), and pool threads that
    sleep after a run instead of spinning (a spinning pool takes the cores the RSI loop
    and the rest of the cell need; measured slower here, too, on the loaded 2-core CPU)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.intra_op_num_threads = max(threads, 1)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.log_severity_level = 3  # errors only: ORT's warnings go to stderr, not our log
    return so


def load_onnx_backend(
    path: Path,
    threads: int = 2,
    frame_hw_px: tuple[int, int] = FRAME_HW_PX,
    expect_sha256: str | None = None,
) -> OnnxBackend:
    """An ``OnnxBackend`` for a cellctl export; ``PerceptionError`` naming the file when
    it is missing, not ONNX, has no cellctl metadata, was exported for another frame size
    or (``expect_sha256``) from other weights."""
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        msg = f"ONNX model not found: {path}"
        raise PerceptionError(msg)
    try:
        session = ort.InferenceSession(
            str(path), session_options(threads), providers=["CPUExecutionProvider"]
        )
    except Exception as exc:  # ORT raises its own pybind classes (InvalidProtobuf, Fail)
        msg = f"{path}: ONNX Runtime cannot load it ({exc.__class__.__name__}: {exc})"
        raise PerceptionError(msg) from None
    meta = OnnxMeta.from_props(dict(session.get_modelmeta().custom_metadata_map), path)
    try:
        want = network_input_hw(meta.weights, frame_hw_px)
    except PerceptionError as exc:  # a region of interest for frames of another size
        raise PerceptionError(f"{path}: {exc}") from None
    got = tuple(session.get_inputs()[0].shape)
    if got != (1, 3, *want):
        msg = (
            f"{path}: input {_shape(got)}, but {_hw(frame_hw_px)} px frames at imgsz "
            f"{meta.weights.imgsz} need 1x3x{want[0]}x{want[1]}; export it for this frame size"
        )
        raise PerceptionError(msg)
    n_out = 2 if meta.weights.model_name.endswith("-seg") else 1
    if len(session.get_outputs()) != n_out:
        got_out = len(session.get_outputs())
        msg = f"{path}: {got_out} outputs, a {meta.weights.model_name} has {n_out}"
        raise PerceptionError(msg)
    if expect_sha256 is not None and meta.source_sha256 != expect_sha256:
        msg = (
            f"{path}: exported from other weights (sha256 {meta.source_sha256[:12]}, "
            f"{meta.source_file}) than the configured ones ({expect_sha256[:12]}); re-export"
        )
        raise PerceptionError(msg)
    return OnnxBackend(session, path, meta)


def load_onnx_detector(
    path: Path,
    threads: int = 2,
    conf_thr: float = 0.25,
    iou_thr: float = 0.7,
    frame_hw_px: tuple[int, int] = FRAME_HW_PX,
    expect_sha256: str | None = None,
    flip_tta: bool = False,
) -> Detector:
    """``Detector`` running a cellctl ``.onnx`` in ONNX Runtime; torch (its letterbox,
    NMS and masks) keeps ``threads`` threads too. ``flip_tta``: as ``Detector.load``'s."""
    if threads > 0:
        torch.set_num_threads(threads)
    backend = load_onnx_backend(path, threads, frame_hw_px, expect_sha256)
    w = backend.meta.weights
    log.info(
        "detector_loaded", weights=str(path), model=w.model_name, classes=len(w.class_names),
        imgsz_px=w.imgsz, threads=threads, runtime="onnx", flip_tta=flip_tta,
    )  # fmt: skip
    return Detector(backend, w, "cpu", conf_thr, iou_thr, flip_tta)


def cached_export(
    weights_path: Path, cache_dir: Path, frame_hw_px: tuple[int, int] = FRAME_HW_PX
) -> Path:
    """``cache_dir/<stem>-<sha256[:12]>-<w>x<h>.onnx``, exported from ``weights_path``
    unless a valid one is there already (the .pt stays the source of truth)."""
    weights_path = Path(weights_path)
    if not weights_path.is_file():
        msg = f"weights file not found: {weights_path}"
        raise PerceptionError(msg)
    sha = file_sha256(weights_path)
    out = Path(cache_dir) / f"{weights_path.stem}-{sha[:12]}-{_hw(frame_hw_px)}.onnx"
    if out.is_file():
        try:
            load_onnx_backend(out, 1, frame_hw_px, sha)
        except PerceptionError as exc:
            log.warning("onnx_cache_stale", onnx=str(out), error=str(exc))
        else:
            return out
    return export_onnx(weights_path, out, frame_hw_px).path
