"""``load_detector``'s runtimes: ``perception.runtime = "onnx"`` exports the configured
weights into the run directory on first use, or loads ``perception.onnx``; a missing or
mismatched file is an error that names it."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import torch
from conftest import cell_toml

from common.errors import ConfigError, PerceptionError
from controller.config import CellConfig, load_config
from controller.wiring import load_detector, tool_services
from perception.infer import WeightsMeta, save_weights
from perception.model import build_model
from perception.onnxrt import OnnxBackend, export_onnx


def _weights(path: Path, seed: int) -> Path:
    torch.manual_seed(seed)
    meta = WeightsMeta("yolov8n", "none", ("drill",), 128, f"seed {seed}")
    return save_weights(path, build_model("yolov8n", 1).eval(), meta)


def _config(tmp_path: Path, perception: str) -> CellConfig:
    p = tmp_path / "cell.toml"
    p.write_text(cell_toml(extra=f'\n[perception]\nsource = "model"\n{perception}'))
    return load_config(p)


def test_onnx_runtime_exports_the_weights_into_the_run_dir_once(tmp_path: Path) -> None:
    """Without ``perception.onnx`` the weights are exported into RUN_DIR/onnx/ and run in
    ONNX Runtime; the next load finds that export."""
    w = _weights(tmp_path / "w.pt", 0)
    cfg = _config(tmp_path, f'runtime = "onnx"\nweights = "{w}"\n')
    det = load_detector(cfg, tmp_path / "run")
    assert isinstance(det.backend, OnnxBackend)
    assert det.backend.path.parent == tmp_path / "run" / "onnx"
    assert det.class_names == ("drill",)
    mtime = det.backend.path.stat().st_mtime_ns
    assert load_detector(cfg, tmp_path / "run").backend.path.stat().st_mtime_ns == mtime


def test_a_configured_onnx_file_must_exist_and_match_the_weights(tmp_path: Path) -> None:
    """``perception.onnx`` that is not there is a ConfigError naming the key; one exported
    from other weights than ``perception.weights`` is a PerceptionError naming the file."""
    cfg = _config(tmp_path, f'runtime = "onnx"\nonnx = "{tmp_path / "none.onnx"}"\n')
    with pytest.raises(ConfigError, match=r"perception\.onnx.*not found: .*none\.onnx"):
        load_detector(cfg, tmp_path / "run")
    other = export_onnx(_weights(tmp_path / "other.pt", 1), tmp_path / "other.onnx").path
    w = _weights(tmp_path / "w.pt", 0)
    cfg = _config(tmp_path, f'runtime = "onnx"\nonnx = "{other}"\nweights = "{w}"\n')
    with pytest.raises(PerceptionError, match=r"other\.onnx: exported from other weights"):
        load_detector(cfg, tmp_path / "run")
    cfg = _config(tmp_path, f'runtime = "onnx"\nonnx = "{other}"\n')  # no .pt to check against
    assert isinstance(load_detector(cfg, tmp_path / "run").backend, OnnxBackend)


@pytest.mark.parametrize("runtime", ["torch", "onnx"])
def test_flip_tta_reaches_the_detector_of_either_runtime(tmp_path: Path, runtime: str) -> None:
    """``perception.flip_tta`` is the detector's, in torch and in ONNX Runtime; off by
    default."""
    w = _weights(tmp_path / "w.pt", 0)
    on = _config(tmp_path, f'runtime = "{runtime}"\nweights = "{w}"\nflip_tta = true\n')
    assert load_detector(on, tmp_path / "run").flip_tta
    off = _config(tmp_path, f'runtime = "{runtime}"\nweights = "{w}"\n')
    assert not load_detector(off, tmp_path / "run").flip_tta


def test_the_shipped_tool_config_leaves_unsure_tools_for_later(tmp_path: Path) -> None:
    """``config/tool_sorting.toml``'s ``sure_score`` reaches the services; a config
    without it keeps the score a tie-break only."""
    devices: Any = SimpleNamespace(arms={"picker": None}, grippers={"finray": None})
    perception: Any = object()
    shipped_cfg = load_config(Path(__file__).resolve().parents[2] / "config/tool_sorting.toml")
    shipped = tool_services(shipped_cfg, devices, perception, None, None)  # type: ignore[arg-type]
    assert shipped.sure_score == 0.5
    plain = tool_services(_config(tmp_path, ""), devices, perception, None, None)  # type: ignore[arg-type]
    assert plain.sure_score == 0.0
