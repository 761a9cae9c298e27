"""Trainer for the saliency models: hybrid loss, per-epoch validation, checkpoints, resume.

Defaults follow BASNet / SPECNet (seed 000 §4.2): Adam (lr 1e-3, betas (0.9, 0.999), no weight
decay; ``optimizer="adamw"`` optional), resize 256 -> random crop 224 + flips, hybrid loss on all
side outputs. Dynamic-conv temperatures are annealed linearly from ``temp_start`` (30) to
``temp_end`` (1) over the first ``temp_epochs`` epochs (Chen et al. 2020), per iteration.

Output folder::

    OUT/last.pt          model checkpoint (perception.models.save_checkpoint) of the last epoch
    OUT/best.pt          the epoch with the best validation max-F (ties: lower MAE)
    OUT/train_state.pt   optimizer / scheduler / RNG state for --resume
    OUT/history.json     per-epoch losses, validation scores, lr, temperature, wall time
    OUT/curves.png       loss and validation metric curves (written at the end)

Data-parallel (``dist=DistContext``, see :mod:`perception.segmentation.distributed`): the
model is wrapped in DistributedDataParallel (BatchNorm synchronised unless ``sync_bn=False``),
a DistributedSampler gives each rank ``batch_size`` images of each global batch of
``batch_size × world_size`` (one permutation per epoch, whatever the world size), augmentation
is drawn per image (:meth:`SaliencyDataset.reseed_per_index`), so a one-process run with
``world_invariant_data=True`` and the global batch sees the same batches; the logged
losses are means over ranks, rank 0 alone validates and writes the files above, and every
rank resumes from the same ``last.pt`` / ``train_state.pt``.

``python -m perception.segmentation.train ARGS`` is ``sp-motion train ARGS`` (what torchrun
starts: ``torchrun --nproc-per-node K -m perception.segmentation.train ARGS``).
"""

from __future__ import annotations

import json
import math
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from perception.errors import CheckpointError
from sp_motion.errors import InputError

from . import data as D
from .inference import saliency, to_uint8
from .losses import HybridLoss
from .metrics import SODEvaluator


@dataclass
class TrainConfig:
    """Everything that defines a training run (stored in checkpoints and history)."""

    model: str = "specnet_lite"
    width: float | None = None
    model_kwargs: dict = field(default_factory=dict)
    epochs: int = 30
    batch_size: int = 8
    lr: float = 1e-3
    lr_schedule: str = "constant"  # or "cosine" (to lr * 0.01 at the last epoch)
    optimizer: str = "adam"  # or "adamw"
    weight_decay: float = 0.0
    size: int = 224  # training crop
    resize: int = 256  # resize before cropping
    eval_size: int | None = None  # inference / validation input size; None -> resize
    seed: int = 0
    temp_start: float = 30.0
    temp_end: float = 1.0
    temp_epochs: int = 10
    threads: int = 2
    amp: bool = True  # used on CUDA only
    time_limit_s: float | None = None  # stop when the next epoch would end past this (wall s)
    init: str | None = None  # checkpoint whose weights start the run (fine-tuning); None = random
    # data independent of the process count: crops/flips from (epoch seed, image index) and the
    # image order from DistributedSampler's permutation; DDP runs force it on
    world_invariant_data: bool = False

    @property
    def infer_size(self) -> int:
        return int(self.eval_size or self.resize)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def pick_device(device: str | None = None) -> torch.device:
    """``device`` if given, else CUDA when available, else CPU."""
    if device:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def evaluate_model(model, samples: list[D.Sample], size: int, device=None, progress: bool = False) -> dict:
    """SOD scores of ``model`` on full-resolution samples (predict at ``size``, compare at H×W)."""
    ev = SODEvaluator()
    it = samples
    if progress:
        from tqdm import tqdm

        it = tqdm(samples, desc="val", leave=False, dynamic_ncols=True)
    for s in it:
        rgb, mask = D.load_sample(s)
        ev.add(to_uint8(saliency(model, rgb, size, device)), (mask > 0.5))
    return ev.result().to_dict()


class Trainer:
    """Fits one model on a training set, validating each epoch on ``val_samples``."""

    def __init__(self, config: TrainConfig, train_samples: list[D.Sample], val_samples: list[D.Sample],
                 out_dir: str | Path, device: str | None = None, progress: bool = True,
                 dist=None, sync_bn: bool = True):
        from perception import models

        if config.epochs < 1 or config.batch_size < 1 or not config.lr > 0:
            raise InputError("epochs and batch size must be >= 1 and lr > 0")
        if dist is not None and not config.world_invariant_data:
            from dataclasses import replace

            config = replace(config, world_invariant_data=True)
        self.dist = dist  # perception.segmentation.distributed.DistContext or None
        self.is_main = dist is None or dist.is_main
        self.cfg = config
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.device = dist.device if dist is not None else pick_device(device)
        self.progress = progress and self.is_main
        self.on_step = None  # optional callback(trainer, batch_index, LossParts) after each step
        if self.device.type == "cpu" and config.threads:
            torch.set_num_threads(int(config.threads))
        seed_everything(config.seed)
        self.model = models.create(config.model, width=config.width, **config.model_kwargs).to(self.device)
        if config.init:
            self._load_init(config.init)
        self.has_dynamic = models.set_temperature(self.model, config.temp_start) > 0
        self.net = self.model  # what the training step calls (the DDP wrapper under DDP)
        self.sync_bn_layers = 0
        if dist is not None:
            from torch.nn.parallel import DistributedDataParallel

            from .distributed import sync_batchnorm

            if sync_bn:
                self.model, self.sync_bn_layers = sync_batchnorm(self.model, dist)
            self.net = DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        self.train_set = D.SaliencyDataset(train_samples, config.size, config.resize, train=True, seed=config.seed)
        self.val_samples = list(val_samples)
        self.loss = HybridLoss().to(self.device)
        params = self.model.parameters()
        if config.optimizer == "adam":
            self.opt = torch.optim.Adam(params, lr=config.lr, betas=(0.9, 0.999), eps=1e-8,
                                        weight_decay=config.weight_decay)
        elif config.optimizer == "adamw":
            self.opt = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay or 1e-2)
        else:
            raise InputError(f"unknown optimizer {config.optimizer!r} (adam, adamw)")
        self.use_amp = bool(config.amp and self.device.type == "cuda")
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp)
        self.epoch = 0  # epochs completed
        self.history: list[dict] = []
        self.best: tuple[float, float] | None = None  # (maxF, -MAE) of best.pt

    def _load_init(self, path: str) -> None:
        """Start from the weights of checkpoint ``path`` (same architecture; fresh optimizer)."""
        from perception.models import load_checkpoint

        loaded, _ = load_checkpoint(path, expected_model=self.cfg.model, map_location=self.device)
        have, want = loaded.config(), self.model.config()
        if have != want:
            have_opts = {"width": have["width"], **have["kwargs"]}
            want_opts = {"width": want["width"], **want["kwargs"]}
            diff = ", ".join(f"{k} {have_opts.get(k)} != {v}" for k, v in want_opts.items() if have_opts.get(k) != v)
            raise CheckpointError(f"{path}: --init checkpoint does not fit the run's {want['model']}: {diff}")
        self.model.load_state_dict(loaded.state_dict())

    # --- schedules -------------------------------------------------------------------------
    def lr_at(self, epoch: int) -> float:
        c = self.cfg
        if c.lr_schedule == "constant" or c.epochs <= 1:
            return c.lr
        if c.lr_schedule == "cosine":
            t = epoch / (c.epochs - 1)
            return c.lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * t)))
        raise InputError(f"unknown lr schedule {c.lr_schedule!r} (constant, cosine)")

    def temperature_at(self, progress_epochs: float) -> float:
        c = self.cfg
        if c.temp_epochs <= 0:
            return c.temp_end
        f = min(1.0, progress_epochs / c.temp_epochs)
        return c.temp_start + (c.temp_end - c.temp_start) * f

    # --- checkpoints -----------------------------------------------------------------------
    def meta(self, scores: dict | None = None) -> dict:
        return {"train_config": asdict(self.cfg), "epoch": self.epoch, "input_size": self.cfg.infer_size,
                "val_scores": scores}

    def save(self, scores: dict | None) -> None:
        from perception.models import save_checkpoint
        from perception.models.checkpoint import torch_save
        from sp_motion.fileio import atomic_write

        save_checkpoint(self.model, self.out / "last.pt", meta=self.meta(scores))
        key = (scores["maxF"], -scores["MAE"]) if scores else None
        if key is not None and (self.best is None or key > self.best):
            self.best = key
            save_checkpoint(self.model, self.out / "best.pt", meta=self.meta(scores))
        state = {"epoch": self.epoch, "optimizer": self.opt.state_dict(), "scaler": self.scaler.state_dict(),
                 "history": self.history, "best": self.best, "config": asdict(self.cfg),
                 "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}}
        torch_save(state, self.out / "train_state.pt")  # atomic: a kill mid-save keeps the old state
        atomic_write(self.out / "history.json", json.dumps(self.history, indent=1))

    def resume(self) -> None:
        """Continue from ``OUT/last.pt`` + ``OUT/train_state.pt``."""
        from perception.models import load_checkpoint

        state_path = self.out / "train_state.pt"
        if not state_path.exists() or not (self.out / "last.pt").exists():
            raise CheckpointError(f"cannot resume: {state_path} or last.pt missing in {self.out}")
        try:
            state = torch.load(state_path, map_location=self.device, weights_only=False)
        except Exception as exc:  # torch raises many types for a damaged file
            raise CheckpointError(f"{state_path}: unreadable training state ({exc})") from None
        if state["config"]["model"] != self.cfg.model:
            raise CheckpointError(f"{state_path}: run was for model {state['config']['model']!r}, "
                                  f"not {self.cfg.model!r}")
        loaded, _ = load_checkpoint(self.out / "last.pt", expected_model=self.cfg.model, map_location=self.device)
        self.model.load_state_dict(loaded.state_dict())
        self.opt.load_state_dict(state["optimizer"])
        self.scaler.load_state_dict(state["scaler"])
        self.epoch, self.history, self.best = state["epoch"], state["history"], state["best"]
        self.best = tuple(self.best) if self.best is not None else None
        torch.set_rng_state(state["rng"]["torch"].cpu())
        np.random.set_state(state["rng"]["numpy"])
        random.setstate(state["rng"]["python"])

    # --- loop ------------------------------------------------------------------------------
    def train_epoch(self) -> dict:
        from perception.models import set_temperature

        c = self.cfg
        self.model.train()
        if c.world_invariant_data:
            self.train_set.reseed_per_index(c.seed * 100003 + self.epoch)
        else:
            self.train_set.reseed(c.seed * 100003 + self.epoch)
        if self.dist is None and not c.world_invariant_data:
            gen = torch.Generator().manual_seed(c.seed * 100003 + self.epoch)
            loader = DataLoader(self.train_set, batch_size=c.batch_size, shuffle=True, generator=gen,
                                drop_last=len(self.train_set) > c.batch_size, num_workers=0,
                                pin_memory=self.device.type == "cuda")
        else:
            from torch.utils.data.distributed import DistributedSampler

            world, rank = (1, 0) if self.dist is None else (self.dist.world_size, self.dist.rank)
            if self.dist is not None:
                # random ops in the model (dropout) draw per rank and per epoch, so they differ
                # between ranks and do not depend on the RNG state a resume restores
                torch.manual_seed((c.seed * 100003 + self.epoch) * 1009 + rank)
            # one permutation per epoch (seed + epoch) whatever the world size; rank r takes every
            # world-th index of it, so global batch k (batch_size x world images) is batch k of
            # a one-process run with batch_size x world
            sampler = DistributedSampler(self.train_set, num_replicas=world, rank=rank,
                                         shuffle=True, seed=c.seed * 100003, drop_last=False)
            sampler.set_epoch(self.epoch)
            loader = DataLoader(self.train_set, batch_size=c.batch_size, sampler=sampler,
                                drop_last=len(sampler) > c.batch_size, num_workers=0,
                                pin_memory=self.device.type == "cuda")
        lr = self.lr_at(self.epoch)
        for g in self.opt.param_groups:
            g["lr"] = lr
        sums = {"loss": 0.0, "bce": 0.0, "ssim": 0.0, "iou": 0.0}
        n = 0
        it = loader
        if self.progress:
            from tqdm import tqdm

            it = tqdm(loader, desc=f"epoch {self.epoch + 1}/{c.epochs}", dynamic_ncols=True)
        temp = None
        for k, (x, y) in enumerate(it):
            if self.has_dynamic:
                temp = self.temperature_at(self.epoch + k / max(1, len(loader)))
                set_temperature(self.model, temp)
            x, y = x.to(self.device, non_blocking=True), y.to(self.device, non_blocking=True)
            with torch.autocast(self.device.type, dtype=torch.float16, enabled=self.use_amp):
                outs = self.net(x)
            parts = self.loss(outs, y)
            if not torch.isfinite(parts.total):
                raise InputError(f"non-finite loss at epoch {self.epoch + 1}, batch {k}")
            self.opt.zero_grad(set_to_none=True)
            self.scaler.scale(parts.total).backward()
            self.scaler.step(self.opt)
            self.scaler.update()
            sums["loss"] += float(parts.total.detach())
            sums["bce"] += parts.bce
            sums["ssim"] += parts.ssim
            sums["iou"] += parts.iou
            n += 1
            if self.on_step is not None:
                self.on_step(self, k, parts)
            if self.progress:
                it.set_postfix(loss=f"{sums['loss'] / n:.3f}")
        if self.has_dynamic:
            temp = self.temperature_at(self.epoch + 1)
            set_temperature(self.model, temp)
        out = {k: v / max(n, 1) for k, v in sums.items()}
        if self.dist is not None:  # every rank ran n steps: the mean over ranks is the global mean
            from .distributed import all_mean

            out = dict(zip(out, all_mean(list(out.values()), self.dist)))
        out.update(lr=lr, temperature=temp)
        return out

    def fit(self, resume: bool = False) -> list[dict]:
        """Train up to ``config.epochs`` epochs (or the time limit); returns the history."""
        if resume:
            self.resume()
        t0 = time.time()
        while self.epoch < self.cfg.epochs:
            t_ep = time.time()
            row = {"epoch": self.epoch + 1, **self.train_epoch()}
            self.epoch += 1
            scores = None
            if self.dist is not None:
                row["world_size"] = self.dist.world_size
                row["global_batch"] = self.cfg.batch_size * self.dist.world_size
            if self.val_samples and self.is_main:
                scores = evaluate_model(self.model, self.val_samples, self.cfg.infer_size, self.device, self.progress)
                row["val"] = scores
            row["epoch_s"] = time.time() - t_ep
            row["wall_s"] = (self.history[-1]["wall_s"] if self.history else 0.0) + row["epoch_s"]
            # stop when another epoch like this one would end past the limit
            stop = bool(self.cfg.time_limit_s and time.time() - t0 + row["epoch_s"] > self.cfg.time_limit_s)
            if self.dist is not None:  # rank 0's row and decision, so every rank holds one history
                from .distributed import broadcast_object

                row, stop = broadcast_object((row, stop), self.dist)
            self.history.append(row)
            if self.is_main:
                self.save(row.get("val"))
            if self.progress:
                msg = f"epoch {self.epoch}: loss {row['loss']:.4f}"
                if scores:
                    msg += f"  val maxF {scores['maxF']:.4f} MAE {scores['MAE']:.4f} S {scores['S']:.4f}"
                print(msg, flush=True)
            if stop:
                break
        if self.is_main:
            plot_history(self.history, self.out / "curves.png")
        if self.dist is not None:  # the files are complete when any rank returns
            from .distributed import barrier

            barrier(self.dist)
        return self.history


def plot_history(history: list[dict], path: str | Path) -> None:
    """Loss terms and validation max-F / MAE / S per epoch, one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sp_motion.fileio import atomic_savefig

    if not history:
        return
    ep = [h["epoch"] for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for key in ("loss", "bce", "ssim", "iou"):
        a.plot(ep, [h[key] for h in history], marker=".", label=key)
    a.set_xlabel("epoch")
    a.set_ylabel("training loss (sum over outputs)")
    a.set_yscale("log")
    a.legend()
    a.grid(alpha=0.3)
    val = [(h["epoch"], h["val"]) for h in history if h.get("val")]
    if val:
        for key in ("maxF", "S", "maxE", "MAE"):
            b.plot([e for e, _ in val], [v[key] for _, v in val], marker=".", label=key)
        b.set_xlabel("epoch")
        b.set_ylabel("validation score")
        b.legend()
        b.grid(alpha=0.3)
    fig.tight_layout()
    try:
        atomic_savefig(fig, path, dpi=100)
    finally:
        plt.close(fig)


@torch.no_grad()
def recalibrate_batchnorm(model, samples: list[D.Sample], size: int, batch_size: int = 8, device=None) -> int:
    """Re-estimate every BatchNorm's running mean/var on full images resized to ``size``².

    Running statistics collected during training lag behind the weights (momentum 0.1, random
    crops); recomputing them as exact averages over the inference-time input distribution
    ("precise BN") often fixes eval-mode drift. Returns the number of BN layers updated.
    """
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not bns or not samples:
        return 0
    device = device or next(model.parameters()).device
    saved = [(m.momentum, m.training) for m in bns]
    ds = D.SaliencyDataset(samples, size=size, train=False, cache=False)
    was_training = model.training
    model.eval()
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
        m.train()
    try:
        for x, _ in DataLoader(ds, batch_size=batch_size, shuffle=False):
            model(x.to(device))
    finally:
        for m, (mom, tr) in zip(bns, saved):
            m.momentum = mom
            m.train(tr)
        model.train(was_training)
    return len(bns)


if __name__ == "__main__":  # python -m perception.segmentation.train ARGS == sp-motion train ARGS
    import sys

    from sp_motion.cli import main

    sys.exit(main(["train", *sys.argv[1:]]))
