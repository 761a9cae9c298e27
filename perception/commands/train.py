"""`sp-motion train`: train a saliency model (hybrid loss, checkpoints, --resume).

Data-parallel training (DistributedDataParallel, one process per GPU or several CPU processes):

* ``torchrun --nproc-per-node K -m perception.segmentation.train ARGS`` (or ``torchrun ...
  $(which sp-motion) train ARGS``): every worker sees torchrun's RANK / WORLD_SIZE /
  MASTER_ADDR / MASTER_PORT and joins that group; ``--ddp`` is implied.
* ``sp-motion train --ddp [--nproc-per-node K] ARGS`` outside torchrun: starts K local worker
  processes itself (torch.multiprocessing, spawn; 127.0.0.1 and a free port) that do the same.
  Inside torchrun, ``--ddp`` only joins torchrun's group (``--nproc-per-node`` is torchrun's).
"""

from __future__ import annotations

import json
from pathlib import Path


def add_arguments(p) -> None:
    p.add_argument("--model", default="specnet_lite", help="registry name (specnet, specnet_lite, basnet, unet_eca)")
    p.add_argument("--width", type=float, default=None, help="channel width multiplier (model default if omitted)")
    p.add_argument("--model-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="model constructor option, repeatable (e.g. max_channels=64, stem_stride=2)")
    p.add_argument("--data", required=True,
                   help="training folder: scenes (rgb/+mask/), images/+masks/, or Labelme JSONs")
    p.add_argument("--val", default=None, help="validation folder (default: --val-fraction of --data)")
    p.add_argument("--val-fraction", type=float, default=0.1)
    p.add_argument("--format", default="auto", choices=["auto", "scenes", "folders", "labelme"])
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--out", required=True, help="run folder (checkpoints, history.json, curves.png)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--init", default=None, metavar="CKPT",
                   help="start from this checkpoint's weights (fine-tuning; same model, new optimizer and schedule)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=int, default=224, help="training crop size (default 224)")
    p.add_argument("--resize", type=int, default=None, help="resize before cropping (default size*8/7: 256 for 224)")
    p.add_argument("--eval-size", type=int, default=None, help="validation/inference input size (default --resize)")
    p.add_argument("--batch-size", type=int, default=8,
                   help="images per step per process: under DDP the global batch is batch-size x world size "
                        "(e.g. 8 x 2 processes = 16 per optimizer step; scale --lr yourself if you want)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lr-schedule", default="constant", choices=["constant", "cosine"])
    p.add_argument("--optimizer", default="adam", choices=["adam", "adamw"])
    p.add_argument("--weight-decay", type=float, default=0.0)
    p.add_argument("--temp-epochs", type=int, default=10, help="epochs to anneal dynamic-conv temperature 30 -> 1")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads per process (torch.set_num_threads; default 2, under DDP "
                        "cores / processes per node)")
    p.add_argument("--device", default=None, help="cpu / cuda (default: cuda when available)")
    p.add_argument("--time-limit", type=float, default=None,
                   help="wall-clock budget in minutes: no epoch is started that would end after it")
    p.add_argument("--no-progress", action="store_true")
    g = p.add_argument_group("data-parallel training (DDP)")
    g.add_argument("--ddp", action="store_true",
                   help="train with DistributedDataParallel: join torchrun's process group when its environment "
                        "is set (implied then), else start --nproc-per-node local processes (gloo on CPU, nccl on "
                        "CUDA, one GPU per process); rank 0 alone writes checkpoints, history and plots")
    g.add_argument("--nproc-per-node", type=int, default=None, metavar="K",
                   help="--ddp outside torchrun: number of local processes (default: GPUs when --device is "
                        "cuda or CUDA is available, else 2)")
    g.add_argument("--no-sync-bn", action="store_true",
                   help="under DDP keep per-process BatchNorm statistics (default: synchronised over all "
                        "processes, so a run matches a single process on the global batch)")


def parse_model_options(items: list[str]) -> dict:
    """``["max_channels=64", "refine_dynamic=false"]`` -> ``{"max_channels": 64, "refine_dynamic": False}``."""
    from sp_motion.errors import InputError

    out: dict = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.isidentifier():
            raise InputError(f"--model-opt {item!r}: expected KEY=VALUE")
        low = raw.lower()
        if low in ("true", "false"):
            value = low == "true"
        elif low in ("none", "null"):
            value = None
        else:
            try:
                value = int(raw)
            except ValueError:
                try:
                    value = float(raw)
                except ValueError:
                    value = raw
        out[key] = value
    return out


def run(args) -> int:
    from perception.segmentation import distributed as dist

    if getattr(args, "ddp", False) or dist.launched_by_torchrun():
        if dist.launched_by_torchrun():
            return _train(args, ddp=True)
        if args.nproc_per_node is None:
            import torch

            use_cuda = args.device != "cpu" and torch.cuda.is_available()
            args.nproc_per_node = torch.cuda.device_count() if use_cuda else 2
        print(f"starting {args.nproc_per_node} local DDP processes", flush=True)
        dist.spawn(_spawned_worker, args.nproc_per_node, _picklable(args))
        return 0
    return _train(args, ddp=False)


def _picklable(args):
    import argparse

    return argparse.Namespace(**{k: v for k, v in vars(args).items() if k != "_run"})


def _spawned_worker(args) -> None:
    """One process of `sp-motion train --ddp` (the environment is set by distributed.spawn)."""
    rc = _train(args, ddp=True)
    if rc:
        raise SystemExit(rc)


def _train(args, ddp: bool) -> int:
    import os

    from perception.segmentation import data as D
    from perception.segmentation.train import TrainConfig, Trainer

    ctx = None
    threads = args.threads
    if ddp:
        from perception.segmentation import distributed as dist

        ctx = dist.init_from_env(args.device)
        if threads is None:
            threads = max(1, (os.cpu_count() or 1) // ctx.local_world_size)
    threads = 2 if threads is None else threads
    samples = D.discover(args.data, args.format)
    if args.val:
        train, val = samples, D.discover(args.val, args.format)
    else:
        train, val = D.split(samples, args.val_fraction, seed=args.seed)
    resize = args.resize or int(round(args.size * 8 / 7))
    cfg = TrainConfig(model=args.model, width=args.width, model_kwargs=parse_model_options(args.model_opt),
                      epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, lr_schedule=args.lr_schedule,
                      optimizer=args.optimizer, weight_decay=args.weight_decay, size=args.size, resize=resize,
                      eval_size=args.eval_size, seed=args.seed, temp_epochs=args.temp_epochs, threads=threads,
                      time_limit_s=args.time_limit * 60 if args.time_limit else None, init=args.init)
    try:
        trainer = Trainer(cfg, train, val, args.out, device=args.device, progress=not args.no_progress,
                          dist=ctx, sync_bn=not getattr(args, "no_sync_bn", False))
        if trainer.is_main:
            where = f"device {trainer.device}"
            if ctx is not None:
                where = (f"DDP {ctx.world_size} processes ({ctx.backend}), rank 0 on {trainer.device}, global batch "
                         f"{cfg.batch_size} x {ctx.world_size} = {cfg.batch_size * ctx.world_size}, "
                         f"{trainer.sync_bn_layers} BatchNorm layers synchronised")
            print(f"training {args.model} on {len(train)} images ({len(val)} validation), {where}", flush=True)
        history = trainer.fit(resume=args.resume)
    finally:
        if ctx is not None:
            dist.shutdown()
    last = history[-1] if history else {}
    if ctx is None or ctx.is_main:
        print(json.dumps({"epochs": len(history), "last": last.get("val"), "out": str(Path(args.out))}))
    return 0
