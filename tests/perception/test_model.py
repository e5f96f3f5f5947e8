"""Tests of the RA-YOLO / YOLOv8 network: layout, scales, attention slot, seg head, BN fusion."""

from __future__ import annotations

import pytest
import torch

from common.errors import PerceptionError
from perception.attention import CBAM, ECA, SE, CoordAtt, make_attention
from perception.model import build_model, count_parameters, parse_model_name

torch.set_num_threads(1)


def test_yolov8n_matches_published_parameter_count() -> None:
    """yolov8n with 80 classes has the published 3.157 M parameters (Ultralytics: 3,157,200)."""
    n = count_parameters(build_model("yolov8n", 80))
    assert abs(n - 3_157_200) < 2_000


def test_scales_grow_and_follow_published_sizes() -> None:
    """The s and m scales land on the published 11.2 M and 25.9 M parameters."""
    s = count_parameters(build_model("yolov8s", 80))
    m = count_parameters(build_model("yolov8m", 80))
    assert 11.0e6 < s < 11.3e6
    assert 25.7e6 < m < 26.1e6


def test_names_select_attention_and_task() -> None:
    """ra-yolo names default to CBAM, yolov8 to none, -seg switches on masks, overrides win."""
    assert parse_model_name("ra-yolo-n").attention == "cbam"
    assert parse_model_name("yolov8s").attention == "none"
    assert parse_model_name("ra-yolo-m-seg").segment
    assert parse_model_name("yolov8n", attention="ECA").attention == "eca"
    model = build_model("ra-yolo-n", 5)
    assert isinstance(model.attention, CBAM)


def test_unknown_names_raise_perception_error() -> None:
    """A model or attention name outside the menu is a broken contract."""
    with pytest.raises(PerceptionError, match="unknown model"):
        build_model("yolov9n", 5)
    with pytest.raises(PerceptionError, match="unknown attention"):
        build_model("yolov8n", 5, attention="transformer")


@pytest.mark.parametrize(
    ("name", "cls"), [("se", SE), ("eca", ECA), ("ca", CoordAtt), ("cbam", CBAM)]
)
def test_attention_blocks_keep_shape_and_gate(name: str, cls: type) -> None:
    """Each attention block keeps the feature shape and actually changes the features."""
    block = make_attention(name, 64).eval()
    assert isinstance(block, cls)
    x = torch.randn(2, 64, 5, 7)
    y = block(x)
    assert y.shape == x.shape
    assert not torch.allclose(x, y)


def test_attention_parameters_add_to_the_p5_slot() -> None:
    """CBAM adds parameters over the plain yolov8n; ECA adds almost none (Table 10 order)."""
    base = count_parameters(build_model("yolov8n", 5))
    eca = count_parameters(build_model("yolov8n", 5, "eca"))
    cbam = count_parameters(build_model("yolov8n", 5, "cbam"))
    assert 0 < eca - base < 20
    assert cbam - base > 1000


def test_detect_outputs_per_stride_and_decodes_to_input_pixels() -> None:
    """Raw maps come at strides 8/16/32 and decoded boxes are xyxy in input pixels."""
    model = build_model("ra-yolo-n", 3).eval()
    x = torch.rand(1, 3, 96, 128)
    feats, coef, protos = model(x)
    assert coef is None
    assert protos is None
    assert [tuple(f.shape[2:]) for f in feats] == [(12, 16), (6, 8), (3, 4)]
    assert all(f.shape[1] == 3 + 64 for f in feats)
    dec = model.decode(feats)
    assert dec.shape == (1, 4 + 3, 12 * 16 + 6 * 8 + 3 * 4)
    boxes = dec[0, :4]
    assert bool((boxes[2] >= boxes[0]).all())
    assert bool((boxes[3] >= boxes[1]).all())
    assert bool(((dec[0, 4:] >= 0) & (dec[0, 4:] <= 1)).all())


def test_seg_model_returns_32_prototypes_at_quarter_size() -> None:
    """The -seg head gives 32 coefficients per anchor and 32 prototypes at stride 4."""
    model = build_model("ra-yolo-n-seg", 1).eval()
    feats, coef, protos = model(torch.rand(2, 3, 64, 64))
    assert coef is not None
    assert protos is not None
    assert coef.shape == (2, 32, 64 + 16 + 4)
    assert protos.shape == (2, 32, 16, 16)
    assert model.decode(feats, coef).shape == (2, 4 + 1 + 32, 84)


@pytest.mark.parametrize("name", ["ra-yolo-n", "yolov8n-seg"])
def test_fuse_matches_unfused_outputs(name: str) -> None:
    """Folding BN into the convs changes no decoded output by more than 1e-4."""
    torch.manual_seed(0)
    model = build_model(name, 4)
    # Give the norms non-trivial statistics so the fold has something to fold.
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.rand(2, 3, 64, 64))
    model.eval()
    x = torch.rand(1, 3, 64, 64)
    ref, ref_p = model.predict(x)
    model.fuse()
    assert all(bn is None for bn in _conv_norms(model))
    out, out_p = model.predict(x)
    assert torch.allclose(ref, out, atol=1e-4, rtol=0)
    if ref_p is not None:
        assert out_p is not None
        assert torch.allclose(ref_p, out_p, atol=1e-4, rtol=0)


def _conv_norms(model: torch.nn.Module) -> list[object]:
    from perception.blocks import Conv

    return [m.bn for m in model.modules() if isinstance(m, Conv)]
