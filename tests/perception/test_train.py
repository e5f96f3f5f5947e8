"""Tests of training: a 2-epoch CPU run with eval, resume, and a 2-process DDP run (gloo)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from common.errors import PerceptionError
from perception.assigner import box_iou
from perception.data import Batch, YoloDataset, collate, list_images, load_data_config
from perception.evaluate import eval_main
from perception.infer import Detector
from perception.loss import DetectionLoss
from perception.model import build_model
from perception.synth import draw_shapes_dataset
from perception.train import TrainConfig, train_main

torch.set_num_threads(2)
REPO = Path(__file__).resolve().parents[2]


def _rows(csv_path: Path) -> list[dict[str, str]]:
    with csv_path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _total(row: dict[str, str]) -> float:
    return sum(float(v) for k, v in row.items() if k.startswith("train/"))


@pytest.mark.slow
def test_head_overfits_one_batch_and_finds_its_boxes(tmp_path: Path) -> None:
    """Eighty Adam steps on one batch make the head find every GT box (IoU > 0.5, score > 0.5)."""
    s = 96
    data = load_data_config(draw_shapes_dataset(tmp_path / "d", 10, seed=3, imgsz_hw=(s, s)))
    ds = YoloDataset(list_images(data.splits["train"]), 3, s, augment=False, segment=False)
    batch = collate([ds[i] for i in range(2)])
    assert isinstance(batch, Batch)
    torch.manual_seed(0)
    model = build_model("yolov8n", 3)
    crit = DetectionLoss(model)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    x = batch.images.float() / 255
    losses = []
    for step in range(80):
        loss, _ = crit(model(x), batch.targets)
        opt.zero_grad()
        loss.backward()
        if step == 0:
            assert all(p.grad is not None for p in model.parameters())
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.7 * losses[0]
    # Train-mode forward: batch-norm statistics of this very batch (running stats lag).
    with torch.no_grad():
        dec = model.decode(model(x)[0])
    t = batch.targets
    for i in range(2):
        g = t[t[:, 0] == i]
        cxcy, wh = g[:, 2:4] * s, g[:, 4:6] * s
        gt = torch.cat((cxcy - wh / 2, cxcy + wh / 2), 1)
        for k in range(len(g)):
            iou = box_iou(gt[k : k + 1], dec[i, :4].T)[0]
            score = dec[i, 4 + int(g[k, 1])]
            assert bool(((iou > 0.5) & (score > 0.5)).any()), (i, k)


def test_seg_loss_trains_the_mask_head(tmp_path: Path) -> None:
    """With polygon labels the seg loss is positive and its gradient reaches the prototypes."""
    data = load_data_config(
        draw_shapes_dataset(tmp_path / "d", 6, seed=4, imgsz_hw=(64, 64), segment=True)
    )
    ds = YoloDataset(list_images(data.splits["train"]), 3, 64, augment=True, segment=True)
    batch = collate([ds[i] for i in range(2)])
    model = build_model("yolov8n-seg", 3)
    loss, items = DetectionLoss(model)(
        model(batch.images.float() / 255), batch.targets, batch.masks
    )
    assert items.shape == (4,)
    assert float(items[3]) > 0
    loss.backward()
    assert model.proto is not None
    assert model.proto.cv3.conv.weight.grad is not None
    assert float(model.proto.cv3.conv.weight.grad.abs().sum()) > 0


@pytest.mark.slow
def test_two_epoch_training_writes_outputs_and_evaluates(tmp_path: Path) -> None:
    """Two CPU epochs on 16 images at 160 px lower the loss and leave CSV, PNGs and weights."""
    data = draw_shapes_dataset(tmp_path / "data", 20, seed=0, imgsz_hw=(160, 160))
    out = tmp_path / "run"
    best = train_main(data, "ra-yolo-n", 2, 160, 4, "cpu", False, out, seed=0)
    assert best == out / "weights" / "best.pt"
    for name in (
        "results.csv",
        "results.png",
        "PR_curve.png",
        "confusion_matrix.png",
        "weights/last.pt",
    ):
        assert (out / name).is_file(), name
    rows = _rows(out / "results.csv")
    assert [r["epoch"] for r in rows] == ["0", "1"]
    assert _total(rows[1]) < _total(rows[0])
    blob = torch.load(best, weights_only=True)
    assert "train_state" not in blob
    assert "train_main(" in blob["train_command"]
    res = eval_main(best, data, split="test", json_out=True)
    assert set(res["box"]["overall"]) == {"precision", "recall", "f1", "map50", "map50_95"}
    assert [c["class"] for c in res["box"]["per_class"]] == ["circle", "rectangle", "triangle"]
    assert (out / "weights" / "eval_test_PR_curve.png").is_file()
    assert (out / "weights" / "eval_test.json").is_file()
    assert Detector.load(best, threads=1).class_names == ("circle", "rectangle", "triangle")
    # Resume from last.pt continues with the third epoch and appends to the CSV.
    train_main(data, "ra-yolo-n", 3, 160, 4, "cpu", True, out, seed=0)
    assert [r["epoch"] for r in _rows(out / "results.csv")] == ["0", "1", "2"]
    # Resuming another model from these checkpoints is refused.
    with pytest.raises(PerceptionError, match="use another out_dir"):
        train_main(data, "yolov8n", 4, 160, 4, "cpu", True, out)


@pytest.mark.slow
def test_two_process_ddp_epoch_on_cpu(tmp_path: Path) -> None:
    """torchrun -m perception.train with 2 gloo processes trains one epoch; only rank 0 writes."""
    data = draw_shapes_dataset(tmp_path / "data", 10, seed=1, imgsz_hw=(64, 64))
    out = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
        "-m", "perception.train", "--data", str(data), "--model", "yolov8n", "--epochs", "1",
        "--imgsz", "64", "--batch", "4", "--device", "cpu", "--out", str(out),
    ]  # fmt: skip
    proc = subprocess.run(
        cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=240, check=False
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    best = out / "weights" / "best.pt"
    assert proc.stdout.splitlines().count(str(best)) == 1  # printed by rank 0 only
    assert "world=2" in proc.stdout + proc.stderr
    assert len(_rows(out / "results.csv")) == 1
    assert best.is_file()


@pytest.mark.slow
def test_seg_training_epoch_and_mask_metrics(tmp_path: Path) -> None:
    """One seg epoch writes mask columns in the CSV, and eval reports box and mask scores."""
    data = draw_shapes_dataset(tmp_path / "data", 8, seed=2, imgsz_hw=(64, 64), segment=True)
    out = tmp_path / "run"
    best = train_main(data, "yolov8n-seg", 1, 64, 4, "cpu", False, out, mosaic=False)
    row = _rows(out / "results.csv")[0]
    assert float(row["train/seg_loss"]) > 0
    assert "metrics/mAP50(M)" in row
    res = eval_main(best, data, split="val")
    assert set(res["mask"]["overall"]) == {"precision", "recall", "f1", "map50", "map50_95"}
    det = Detector.load(best, threads=1)
    assert det.class_names == ("circle", "rectangle", "triangle")


@pytest.mark.slow
def test_roi_init_and_compact_checkpoint_carry_a_run_across_sittings(tmp_path: Path) -> None:
    """A seg run started from a detector's tensors on a frame region writes a compact resume
    file; a new sitting with no run folder goes on from it, and the weights keep the region."""
    data = draw_shapes_dataset(tmp_path / "data", 10, seed=4, imgsz_hw=(96, 128), segment=True)
    det = train_main(data, "yolov8n", 1, 64, 4, "cpu", False, tmp_path / "det", mosaic=False)
    ckpt = tmp_path / "keep" / "resume.pt"
    roi = "8,8,120,88@128x96"
    train_main(data, "yolov8n-seg", 1, 64, 4, "cpu", False, tmp_path / "s1", mosaic=False,
               roi=roi, checkpoint=ckpt, init=det)  # fmt: skip
    blob = torch.load(ckpt, weights_only=True)
    assert blob["roi"] == roi
    assert "optimizer" not in blob["train_state"]
    assert all(
        v.dtype == torch.float16 for v in blob["state_dict"].values() if v.is_floating_point()
    )
    size_full = (tmp_path / "s1" / "weights" / "last.pt").stat().st_size
    assert ckpt.stat().st_size < 0.4 * size_full
    best = train_main(data, "yolov8n-seg", 2, 64, 4, "cpu", True, tmp_path / "s2",
                      mosaic=False, roi=roi, checkpoint=ckpt)  # fmt: skip
    # The kept history came along: the new sitting's CSV holds epoch 0 and its own.
    assert [r["epoch"] for r in _rows(tmp_path / "s2" / "results.csv")] == ["0", "1"]
    assert [r["epoch"] for r in _rows(ckpt.with_suffix(".csv"))] == ["0", "1"]
    # Resumed past the warm-up (epoch 2 of 3), the first epoch trains at the schedule's
    # rate for it, not at lr0: linear from 1 to lrf, lr0 x (1/3 x 0.99 + 0.01).
    train_main(data, "yolov8n-seg", 3, 64, 4, "cpu", True, tmp_path / "s2",
               mosaic=False, roi=roi, checkpoint=ckpt)  # fmt: skip
    rows = _rows(tmp_path / "s2" / "results.csv")
    assert [r["epoch"] for r in rows] == ["0", "1", "2"]
    lr0 = TrainConfig.__dataclass_fields__["lr0"].default
    assert float(rows[2]["lr/pg1"]) == pytest.approx(lr0 * (0.99 / 3 + 0.01), rel=1e-3)
    d = Detector.load(best, threads=1)
    assert d.meta.roi is not None
    assert d.meta.roi.text() == roi
    with pytest.raises(PerceptionError, match="is for 128x96 frames"):
        d.detect(torch.zeros(480, 640, 3, dtype=torch.uint8).numpy())
    with pytest.raises(PerceptionError, match="X0,Y0,X1,Y1@WxH"):
        train_main(data, "yolov8n-seg", 1, 64, 4, "cpu", False, tmp_path / "s3", roi="8,8,120")
    with pytest.raises(PerceptionError, match="weights not found"):
        train_main(data, "yolov8n-seg", 1, 64, 4, "cpu", False, tmp_path / "s4",
                   init=tmp_path / "nope.pt")  # fmt: skip
