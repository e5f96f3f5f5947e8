"""Training of RA-YOLO / YOLOv8 (detect and seg) on a YOLO-layout dataset, single or DDP.

``train_main(...)`` is the entry the CLI calls (``cellctl train``); it returns the path of
``best.pt``. Under ``torchrun`` (``WORLD_SIZE`` > 1) it joins the process group from the
environment (gloo on CPU, nccl on CUDA), shards the data with ``DistributedSampler`` and
splits ``batch`` over the processes; only rank 0 validates and writes.

Recipe (paper 001 §3.1.1 and YOLOv8): SGD lr 0.01, momentum 0.937, Nesterov, weight decay
5e-4 scaled to a nominal batch of 64 with gradient accumulation, warm-up (lr from 0 and
bias lr from 0.1, momentum from 0.8), linear or cosine decay to lr * lrf, EMA of the
weights, Mosaic off for the last ``close_mosaic`` epochs, fitness 0.1 mAP50 + 0.9 mAP50-95.

Outputs in ``out_dir``: ``weights/last.pt`` (with optimizer state, for ``resume``),
``weights/best.pt`` (stripped), ``results.csv`` (one row per epoch), ``results.png``,
``PR_curve.png`` and ``confusion_matrix.png`` (best weights on the val split).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import shutil
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import structlog
import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, DistributedSampler

from common.errors import PerceptionError
from common.progress import progress_bar
from perception.augment import AugmentConfig
from perception.data import Batch, Sample, YoloDataset, collate, list_images, load_data_config
from perception.infer import WeightsMeta, save_blob, save_weights
from perception.loss import DetectionLoss
from perception.metrics import EvalResult, evaluate
from perception.model import YOLOModel, build_model, parse_model_name
from perception.plots import (
    append_results_csv,
    plot_confusion,
    plot_pr_curves,
    plot_results,
    results_row,
)
from perception.roi import parse_roi

log = structlog.get_logger()


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (defaults: YOLOv8 / paper 001)."""

    data: Path
    model: str
    epochs: int
    imgsz: int
    batch: int
    device: str
    out_dir: Path
    resume: bool = False
    attention: str | None = None
    mosaic: bool = True
    seed: int = 0
    workers: int = 0
    progress: bool = True  # one bar over the run on a terminal (cellctl train --no-progress)
    lr0: float = 0.01
    lrf: float = 0.01
    momentum: float = 0.937
    nesterov: bool = True
    weight_decay: float = 5e-4
    warmup_epochs: float = 3.0
    warmup_momentum: float = 0.8
    warmup_bias_lr: float = 0.1
    cos_lr: bool = False
    close_mosaic: int = 10
    nominal_batch: int = 64
    ema_decay: float = 0.9999
    ema_tau: float = 2000.0
    grad_clip_norm: float = 10.0
    val_conf: float = 0.001
    val_iou: float = 0.7
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    # ``X0,Y0,X1,Y1@WxH``: train on that region of every frame (``perception.roi``)
    roi: str | None = None
    # A compact resume file written after every epoch beside last.pt (float16, no optimiser
    # momentum: small enough to keep in git between sittings); ``resume`` reads it when
    # ``out_dir`` has no last.pt.
    checkpoint: Path | None = None
    # Start from another weights file's tensors where names and shapes match (a detector's
    # backbone, neck and box head into its -seg model); the rest starts fresh.
    init: Path | None = None


class ModelEMA:
    """Exponential moving average of weights with a warm-up ramp on the decay."""

    def __init__(self, model: YOLOModel, decay: float, tau: float, updates: int = 0) -> None:
        self.ema = copy.deepcopy(model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay = decay
        self.tau = tau
        self.updates = updates

    @torch.no_grad()
    def update(self, model: YOLOModel) -> None:
        """Blend the current weights into the average."""
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        msd = model.state_dict()
        for k, v in self.ema.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)


@dataclass(frozen=True)
class DistInfo:
    """Process-group facts of this process."""

    rank: int
    world: int
    local_rank: int
    device: torch.device

    @property
    def main(self) -> bool:
        """True on the process that validates and writes."""
        return self.rank == 0


def setup_distributed(device: str) -> DistInfo:
    """Join the process group described by torchrun's env vars, or run alone.

    ``device``: "cpu", "cuda", "cuda:N", "N" (GPU N) or "auto" (CUDA when present).
    Under torchrun each process takes GPU ``LOCAL_RANK``.
    """
    if device.isdigit():  # Ultralytics-style "0" means the first GPU
        device = f"cuda:{device}"
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    want_cuda = device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())
    if want_cuda and not torch.cuda.is_available():
        msg = f"device {device!r} asked for CUDA but torch sees no GPU"
        raise PerceptionError(msg)
    if want_cuda:
        index = local if world > 1 else (int(device.split(":")[1]) if ":" in device else 0)
        torch.cuda.set_device(index)
        dev = torch.device("cuda", index)
    else:
        dev = torch.device("cpu")
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
        if world > 1:
            torch.set_num_threads(max(1, (os.cpu_count() or 1) // local_world))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if want_cuda else "gloo", init_method="env://")
    return DistInfo(rank, world, local, dev)


def _optimizer(model: nn.Module, cfg: TrainConfig, accumulate: int, batch: int) -> torch.optim.SGD:
    """SGD with three groups: decayed weights, undecayed norm weights, undecayed biases."""
    decay, no_decay, biases = [], [], []
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            if name == "bias":
                biases.append(p)
            elif isinstance(module, nn.BatchNorm2d | nn.BatchNorm1d):
                no_decay.append(p)
            else:
                decay.append(p)
    wd = cfg.weight_decay * batch * accumulate / cfg.nominal_batch
    opt = torch.optim.SGD(biases, lr=cfg.lr0, momentum=cfg.momentum, nesterov=cfg.nesterov)
    opt.add_param_group({"params": decay, "weight_decay": wd})
    opt.add_param_group({"params": no_decay, "weight_decay": 0.0})
    return opt


def lr_lambda(cfg: TrainConfig) -> Any:
    """Epoch -> lr factor: linear or cosine from 1 to ``lrf``."""
    if cfg.cos_lr:
        return lambda x: ((1 - math.cos(x * math.pi / cfg.epochs)) / 2) * (cfg.lrf - 1) + 1
    return lambda x: max(1 - x / cfg.epochs, 0) * (1.0 - cfg.lrf) + cfg.lrf


def train_command_text(cfg: TrainConfig) -> str:
    """How these weights were made: argv plus the resolved train_main call."""
    args = ", ".join(
        f"{k}={getattr(cfg, k)!r}"
        for k in (
            "data",
            "model",
            "epochs",
            "imgsz",
            "batch",
            "device",
            "attention",
            "mosaic",
            "seed",
            "roi",
            "init",
        )
    )
    return f"argv: {' '.join(sys.argv)} | train_main({args})"


def _unwrap(model: nn.Module) -> YOLOModel:
    m = model.module if isinstance(model, DistributedDataParallel) else model
    assert isinstance(m, YOLOModel)
    return m


def _val_loader(ds: YoloDataset, batch: int, workers: int) -> DataLoader[Any]:
    return DataLoader(ds, batch_size=batch, shuffle=False, num_workers=workers, collate_fn=collate)


def train(cfg: TrainConfig) -> Path:
    """Run a training and return the path of the best weights."""
    di = setup_distributed(cfg.device)
    torch.manual_seed(cfg.seed + di.rank)
    data = load_data_config(cfg.data)
    model = build_model(cfg.model, data.num_classes, cfg.attention).to(di.device)
    if cfg.init is not None and not cfg.resume:
        init_from(model, cfg.init)
    spec = model.spec
    segment = spec.segment
    out_dir = Path(cfg.out_dir)
    wdir = out_dir / "weights"
    last_pt, best_pt = wdir / "last.pt", wdir / "best.pt"
    aug = cfg.augment if cfg.mosaic else replace(cfg.augment, mosaic=0.0)
    roi = parse_roi(cfg.roi) if cfg.roi else None
    train_ds = YoloDataset(
        list_images(data.splits["train"]),
        data.num_classes,
        cfg.imgsz,
        True,
        segment,
        cfg=aug,
        seed=cfg.seed,
        roi=roi,
    )
    val_ds = YoloDataset(
        list_images(data.splits["val"]), data.num_classes, cfg.imgsz, False, segment, roi=roi
    )
    if len(train_ds) == 0:
        raise PerceptionError(f"{data.splits['train']}: no training images")
    per_proc = max(1, cfg.batch // di.world)
    sampler: DistributedSampler[Sample] | None = (
        DistributedSampler(train_ds, di.world, di.rank, shuffle=True, seed=cfg.seed)
        if di.world > 1
        else None
    )
    gen = torch.Generator().manual_seed(cfg.seed)
    loader: DataLoader[Any] = DataLoader(
        train_ds,
        batch_size=per_proc,
        shuffle=sampler is None,
        sampler=sampler,
        num_workers=cfg.workers,
        collate_fn=collate,
        drop_last=False,
        generator=gen if sampler is None else None,
        pin_memory=di.device.type == "cuda",
        persistent_workers=False,
    )
    nb = len(loader)
    accumulate_target = max(round(cfg.nominal_batch / (per_proc * di.world)), 1)
    optimizer = _optimizer(model, cfg, accumulate_target, per_proc * di.world)
    lf = lr_lambda(cfg)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lr_lambda=lf)
    ema = ModelEMA(model, cfg.ema_decay, cfg.ema_tau)
    start_epoch, best_fitness = 0, -1.0
    if cfg.resume:
        src = last_pt
        if not last_pt.is_file() and cfg.checkpoint is not None and cfg.checkpoint.is_file():
            src = cfg.checkpoint  # a new sitting: the run folder is gone, the compact file kept
            kept_csv = cfg.checkpoint.with_suffix(".csv")
            if kept_csv.is_file() and not (out_dir / "results.csv").is_file():
                out_dir.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(kept_csv, out_dir / "results.csv")  # the run's history so far
        start_epoch, best_fitness = _resume(src, model, ema, optimizer, di.device)
        scheduler.last_epoch = start_epoch - 1
        # The schedule's rate for the epoch resumed (the scheduler sets it only at the end
        # of an epoch): a resume past the warm-up trained its first epoch at lr0 (seg run,
        # epoch 9 and 23: 0.01 where the schedule gave 0.0074 and 0.0027, its loss up).
        for g in optimizer.param_groups:
            g["lr"] = g["initial_lr"] * lf(start_epoch)
    meta = WeightsMeta(
        cfg.model, spec.attention, data.names, cfg.imgsz, train_command_text(cfg), roi
    )
    criterion = DetectionLoss(model)
    if di.world > 1:
        ddp: nn.Module = DistributedDataParallel(
            model, device_ids=[di.device.index] if di.device.type == "cuda" else None
        )
    else:
        ddp = model
    use_amp = di.device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    total_iters = nb * cfg.epochs
    nw = min(max(round(cfg.warmup_epochs * nb), 100), max(total_iters // 2, 1))
    close_mosaic = min(cfg.close_mosaic, cfg.epochs // 2)
    loss_names = ["box_loss", "cls_loss", "dfl_loss"] + (["seg_loss"] if segment else [])
    csv_path = out_dir / "results.csv"
    if di.main:
        wdir.mkdir(parents=True, exist_ok=True)
        log.info(
            "train_started",
            model=cfg.model,
            attention=spec.attention,
            classes=data.num_classes,
            train_images=len(train_ds),
            val_images=len(val_ds),
            epochs=cfg.epochs,
            imgsz_px=cfg.imgsz,
            batch=cfg.batch,
            world=di.world,
            device=str(di.device),
            start_epoch=start_epoch,
        )
    last_opt_step = -1
    # One bar over every batch of every epoch still to run: total and ETA for the whole run.
    bar = progress_bar(
        nb * (cfg.epochs - start_epoch), "train", "batch", enabled=di.main and cfg.progress
    )
    optimizer.zero_grad()
    for epoch in range(start_epoch, cfg.epochs):
        t0 = time.monotonic()
        if cfg.mosaic and epoch >= cfg.epochs - close_mosaic and train_ds.mosaic:
            train_ds.mosaic = False
            if di.main:
                log.info("mosaic_closed", epoch=epoch)
        train_ds.set_epoch(epoch)
        if sampler is not None:
            sampler.set_epoch(epoch)
        ddp.train()
        mean_items = torch.zeros(len(loss_names), device=di.device)
        bar.set_description(f"train (epoch {epoch + 1}/{cfg.epochs})")
        for i, batch in enumerate(loader):
            assert isinstance(batch, Batch)
            ni = i + nb * epoch
            accumulate = accumulate_target
            if ni <= nw:
                xi = [0, nw]
                accumulate = max(1, int(np.interp(ni, xi, [1, accumulate_target]).round()))
                for j, g in enumerate(optimizer.param_groups):
                    start_lr = cfg.warmup_bias_lr if j == 0 else 0.0
                    g["lr"] = float(np.interp(ni, xi, [start_lr, g["initial_lr"] * lf(epoch)]))
                    g["momentum"] = float(np.interp(ni, xi, [cfg.warmup_momentum, cfg.momentum]))
            imgs = batch.images.to(di.device, non_blocking=True).float() / 255.0
            targets = batch.targets.to(di.device)
            masks = batch.masks.to(di.device) if batch.masks is not None else None
            with torch.autocast(device_type=di.device.type, dtype=torch.float16, enabled=use_amp):
                outputs = ddp(imgs)
            loss, items = criterion(_float_outputs(outputs), targets, masks)
            if di.world > 1:
                loss = loss * di.world  # DDP averages gradients; keep the per-sample scale
            scaled: torch.Tensor = scaler.scale(loss)
            scaled.backward()  # type: ignore[no-untyped-call]
            if ni - last_opt_step >= accumulate:
                scaler.unscale_(optimizer)
                torch.nn.utils.clip_grad_norm_(ddp.parameters(), max_norm=cfg.grad_clip_norm)
                scaler.step(optimizer)
                scaler.update()
                optimizer.zero_grad()
                ema.update(_unwrap(ddp))
                last_opt_step = ni
            mean_items = (mean_items * i + items) / (i + 1)
            bar.update()
            if di.main:
                bar.set_postfix(
                    {n: f"{v:.3f}" for n, v in zip(loss_names, mean_items.tolist(), strict=True)}
                )
        lrs = [g["lr"] for g in optimizer.param_groups]
        with warnings.catch_warnings():
            # With accumulation to the nominal batch, a short epoch may hold no optimizer step.
            warnings.filterwarnings("ignore", message=r"Detected call of `lr_scheduler\.step\(\)`")
            scheduler.step()
        if di.main:
            val = evaluate(
                ema.ema,
                _val_loader(val_ds, per_proc * 2, cfg.workers),
                data.names,
                di.device,
                conf_thr=cfg.val_conf,
                iou_thr=cfg.val_iou,
            )
            fitness = val.fitness()
            row = results_row(epoch, loss_names, mean_items.tolist(), val, lrs)
            append_results_csv(csv_path, row)
            ckpt_extra = {
                "train_state": {
                    "epoch": epoch,
                    "best_fitness": max(best_fitness, fitness),
                    "model": _unwrap(ddp).state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "ema_updates": ema.updates,
                }
            }
            save_weights(last_pt, ema.ema, meta, ckpt_extra)
            if cfg.checkpoint is not None:
                save_compact_checkpoint(last_pt, cfg.checkpoint)
                shutil.copyfile(csv_path, cfg.checkpoint.with_suffix(".csv"))
            if fitness > best_fitness or not best_pt.is_file():
                best_fitness = max(fitness, best_fitness)
                save_weights(best_pt, ema.ema, meta, {"epoch": epoch, "fitness": fitness})
            plot_results(csv_path, out_dir / "results.png")
            log.info(
                "train_epoch_done",
                epoch=epoch,
                duration_s=round(time.monotonic() - t0, 2),
                fitness=round(fitness, 4),
                **{n: round(v, 4) for n, v in zip(loss_names, mean_items.tolist(), strict=True)},
                map50=round(row["metrics/mAP50(B)"], 4),
                map50_95=round(row["metrics/mAP50-95(B)"], 4),
            )
        if di.world > 1:
            dist.barrier()
    bar.close()
    if di.main:
        _final_report(
            best_pt,
            val_ds,
            data.names,
            di.device,
            batch=per_proc * 2,
            workers=cfg.workers,
            out_dir=out_dir,
        )
    if di.world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return best_pt


def _float_outputs(
    outputs: tuple[list[torch.Tensor], torch.Tensor | None, torch.Tensor | None],
) -> tuple[list[torch.Tensor], torch.Tensor | None, torch.Tensor | None]:
    """Loss runs in float32 even when the forward pass ran under autocast."""
    feats, coef, protos = outputs
    return (
        [f.float() for f in feats],
        None if coef is None else coef.float(),
        None if protos is None else protos.float(),
    )


def _resume(
    last_pt: Path, model: YOLOModel, ema: ModelEMA, opt: torch.optim.Optimizer, device: torch.device
) -> tuple[int, float]:
    """Restore model, EMA, optimizer from last.pt; returns (next epoch, best fitness)."""
    if not last_pt.is_file():
        raise PerceptionError(f"resume asked but {last_pt} does not exist")
    blob = torch.load(last_pt, map_location=device, weights_only=True)
    st = blob.get("train_state")
    if not isinstance(st, dict):
        raise PerceptionError(f"{last_pt} has no training state to resume from")
    saved = (
        parse_model_name(str(blob["model_name"]), str(blob["attention"])),
        len(blob["class_names"]),
    )
    if saved != (model.spec, model.nc):
        raise PerceptionError(
            f"{last_pt} holds {blob['model_name']} ({blob['attention']}, "
            f"{len(blob['class_names'])} classes), not {model.spec.name} "
            f"({model.spec.attention}, {model.nc} classes); use another out_dir"
        )
    model.load_state_dict({k: v.to(p.dtype) for (k, v), p in _pairs(st["model"], model)})
    ema.ema.load_state_dict({k: v.to(p.dtype) for (k, v), p in _pairs(blob["state_dict"], ema.ema)})
    ema.updates = int(st["ema_updates"])
    if "optimizer" in st:
        opt.load_state_dict(st["optimizer"])
    else:  # a compact checkpoint: momentum starts again from zero (it forgets in ~16 steps)
        log.info("train_momentum_reset", weights=str(last_pt))
    log.info("train_resumed", weights=str(last_pt), epoch=int(st["epoch"]) + 1)
    return int(st["epoch"]) + 1, float(st["best_fitness"])


def init_from(model: YOLOModel, weights: Path) -> int:
    """Copy ``weights``' tensors into ``model`` where name and shape match; returns how
    many. A file of another format, or one that matches nothing, is an error."""
    weights = Path(weights)
    if not weights.is_file():
        raise PerceptionError(f"--init weights not found: {weights}")
    blob = torch.load(weights, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or not isinstance(blob.get("state_dict"), dict):
        raise PerceptionError(f"{weights}: not a cellctl weights file")
    own = model.state_dict()
    hits = {
        k: v.to(own[k].dtype)
        for k, v in blob["state_dict"].items()
        if k in own and tuple(v.shape) == tuple(own[k].shape)
    }
    if not hits:
        raise PerceptionError(f"{weights}: no tensor matches {model.spec.name}'s")
    model.load_state_dict(hits, strict=False)
    log.info("train_initialised", weights=str(weights), tensors=len(hits), of=len(own))
    return len(hits)


def _pairs(
    state: dict[str, torch.Tensor], model: nn.Module
) -> list[tuple[tuple[str, torch.Tensor], torch.Tensor]]:
    """Saved tensors beside the model's own (for their dtype); a missing key is an error."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    if missing:
        raise PerceptionError(f"checkpoint lacks {len(missing)} tensors, e.g. {missing[0]}")
    return [((k, state[k]), own[k]) for k in own]


def save_compact_checkpoint(last_pt: Path, dst: Path) -> Path:
    """``last.pt`` as a small resume file: the EMA and the model in float16, the epoch, the
    EMA's counter and the best fitness; the optimiser's momentum is left out."""
    blob = torch.load(last_pt, map_location="cpu", weights_only=True)
    st = blob["train_state"]
    half = {k: v.half() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
    model_half = {k: v.half() if v.is_floating_point() else v for k, v in st["model"].items()}
    out = {k: v for k, v in blob.items() if k not in ("state_dict", "train_state")}
    out["state_dict"] = half
    out["train_state"] = {
        "epoch": st["epoch"],
        "best_fitness": st["best_fitness"],
        "model": model_half,
        "ema_updates": st["ema_updates"],
    }
    return save_blob(out, Path(dst))


def _final_report(
    best_pt: Path,
    val_ds: YoloDataset,
    names: tuple[str, ...],
    device: torch.device,
    *,
    batch: int,
    workers: int,
    out_dir: Path,
) -> None:
    """Evaluate the best weights on val: PR curve and confusion matrix PNGs."""
    from perception.infer import load_weights

    model, _, _ = load_weights(best_pt, str(device))
    res = evaluate(model, _val_loader(val_ds, batch, workers), names, device)
    plot_pr_curves(res.box, names, out_dir / "PR_curve.png")
    plot_confusion(res.confusion, names, out_dir / "confusion_matrix.png")
    s = EvalResult.summary(res.box)
    log.info(
        "train_done",
        weights=str(best_pt),
        map50=round(s["map50"], 4),
        map50_95=round(s["map50_95"], 4),
    )


def train_main(
    data: Path,
    model: str,
    epochs: int,
    imgsz: int,
    batch: int,
    device: str,
    resume: bool,
    out_dir: Path,
    attention: str | None = None,
    mosaic: bool = True,
    seed: int = 0,
    workers: int = 0,
    nominal_batch: int | None = None,
    progress: bool = True,
    roi: str | None = None,
    checkpoint: Path | None = None,
    init: Path | None = None,
) -> Path:
    """Train ``model`` on ``data`` and return the best weights path (see module docstring).

    ``nominal_batch`` (default 64) is the batch gradients are accumulated to before a step;
    small CPU runs set it to ``batch`` so that every batch is an optimiser step.
    """
    if epochs < 1 or batch < 1:
        raise PerceptionError(f"epochs and batch must be >= 1, got {epochs} and {batch}")
    cfg = TrainConfig(
        data=Path(data),
        model=model,
        epochs=epochs,
        imgsz=imgsz,
        batch=batch,
        device=device,
        out_dir=Path(out_dir),
        resume=resume,
        attention=attention,
        mosaic=mosaic,
        seed=seed,
        workers=workers,
        progress=progress,
        roi=roi,
        checkpoint=Path(checkpoint) if checkpoint else None,
        init=Path(init) if init else None,
    )
    if roi:
        parse_roi(roi)  # a malformed box fails before any data is read
    if nominal_batch is not None:
        cfg = dataclasses.replace(cfg, nominal_batch=nominal_batch)
    return train(cfg)


def config_dict(cfg: TrainConfig) -> dict[str, Any]:
    """A JSON-able view of a config (paths as strings)."""
    d = asdict(cfg)
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}


def main(argv: list[str] | None = None) -> int:
    """``python -m perception.train`` / ``torchrun -m perception.train``: the same arguments."""
    import argparse

    p = argparse.ArgumentParser(prog="perception.train", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="data.yaml / data.json or its folder")
    p.add_argument(
        "--model", default="ra-yolo-n", help="ra-yolo-{n,s,m}[-seg], yolov8{n,s,m}[-seg]"
    )
    p.add_argument("--epochs", type=int, default=120)
    p.add_argument("--imgsz", type=int, default=640, help="square input side, px (multiple of 32)")
    p.add_argument("--batch", type=int, default=16, help="total batch over all processes")
    p.add_argument("--device", default="auto", help="cpu, cuda, cuda:N, N or auto")
    p.add_argument("--out", type=Path, required=True, help="run folder (weights/, results.csv)")
    p.add_argument("--attention", default=None, help="none, se, eca, ca, cbam (default: by name)")
    p.add_argument("--no-mosaic", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=0, help="data-loader processes per rank")
    p.add_argument("--resume", action="store_true", help="continue from OUT/weights/last.pt")
    p.add_argument("--roi", default=None, help="X0,Y0,X1,Y1@WxH: train on this frame region")
    a = p.parse_args(argv)
    best = train_main(
        a.data, a.model, a.epochs, a.imgsz, a.batch, a.device, a.resume, a.out,
        attention=a.attention, mosaic=not a.no_mosaic, seed=a.seed, workers=a.workers,
        roi=a.roi,
    )  # fmt: skip
    if int(os.environ.get("RANK", "0")) == 0:
        print(best)
    return 0


def bench_train_step(
    model_name: str = "ra-yolo-n",
    imgsz: int = 320,
    batch: int = 8,
    n_steps: int = 3,
    threads: int = 2,
) -> dict[str, float]:
    """Seconds per SGD step (forward, loss, backward, update) on random images, CPU.

    Use it to size a training run: epoch time ≈ steps per epoch x this (plus data loading).
    """
    torch.set_num_threads(threads)
    model = build_model(model_name, 5)
    crit = DetectionLoss(model)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    x = torch.rand(batch, 3, imgsz, imgsz)
    t = torch.tensor([[i, i % 5, 0.5, 0.5, 0.2, 0.3] for i in range(batch)])
    times = []
    for _ in range(n_steps + 1):
        t0 = time.perf_counter()
        loss, _ = crit(model(x), t)
        opt.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
        times.append(time.perf_counter() - t0)
    arr = np.asarray(times[1:])  # the first step warms up the allocator
    return {
        "imgsz_px": float(imgsz),
        "batch": float(batch),
        "threads": float(threads),
        "s_per_step_mean": float(arr.mean()),
        "s_per_step_min": float(arr.min()),
        "s_per_image_min": float(arr.min() / batch),
    }


if __name__ == "__main__":
    raise SystemExit(main())
