"""Data-parallel training speed: images/s of `sp-motion train` steps for 1 and 2 CPU processes.

Usage::

    .venv/bin/python benchmarks/train_ddp_speed.py                      # CPU: 1 process, DDP 1 and 2
    .venv/bin/python benchmarks/train_ddp_speed.py --procs 1 2 4 --model specnet --width 0.25
    .venv/bin/python benchmarks/train_ddp_speed.py --device cuda         # one process per GPU

Each configuration trains ``--warmup + --steps`` steps of the real trainer
(perception.segmentation.train.Trainer: hybrid loss on all side outputs, Adam, random crops at
``--size``) on generated scenes, the per-process batch fixed at ``--batch-size`` (so the global
batch grows with the process count, as under torchrun), and reports global images per second
over the timed steps (rank 0's clock between the end of the warm-up and the last step), the
step time and the speed-up over one plain process. The configurations run ``--repeats`` times,
interleaved, and the best repeat is reported (the least disturbed on a shared machine; the
machine line gives the load average). "plain" is the single-process trainer without
torch.distributed; "DDP P" runs P processes started like ``sp-motion train --ddp --nproc-per-node
P`` (gloo, synchronised BatchNorm, ``torch.set_num_threads(cores // P)`` each). CUDA (``--device
cuda`` or when available): nccl, one process per GPU, mixed precision as in training; this path
exists but has not been measured (no GPU where it was written).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import benchinfo  # noqa: E402  (benchmarks/ is on sys.path)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _config(args, threads: int):
    from perception.segmentation.train import TrainConfig

    return TrainConfig(model=args.model, width=args.width, epochs=1, batch_size=args.batch_size,
                       size=args.size, resize=int(round(args.size * 8 / 7)), seed=0, threads=threads)


def _samples(args, world: int):
    from perception.segmentation import data as D

    base = D.discover(args.data)
    need = (args.warmup + args.steps) * args.batch_size * world
    return (base * (need // len(base) + 1))[:need]  # repeats: each index is cached once


def _time_epoch(trainer, args) -> dict:
    stamps: list[float] = []
    trainer.on_step = lambda tr, k, parts: stamps.append(time.perf_counter())
    trainer.train_epoch()
    timed = stamps[args.warmup - 1:] if args.warmup else stamps
    steps = [b - a for a, b in zip(timed, timed[1:])]
    return {"steps": len(steps), "seconds": timed[-1] - timed[0], "median_step_s": statistics.median(steps)}


def _plain(args, device: str) -> dict:
    from perception.segmentation.train import Trainer

    with tempfile.TemporaryDirectory() as out:
        tr = Trainer(_config(args, args.threads or os.cpu_count() or 1), _samples(args, 1), [], out,
                     device=device, progress=False)
        r = _time_epoch(tr, args)
    r.update(label="plain (no DDP)", world=1, images=r["steps"] * args.batch_size)
    return r


def _ddp_worker(args, device: str, result_path: str) -> None:
    from perception.segmentation import distributed as dist
    from perception.segmentation.train import Trainer

    ctx = dist.init_from_env(device)
    try:
        threads = args.threads or max(1, (os.cpu_count() or 1) // ctx.local_world_size)
        with tempfile.TemporaryDirectory() as out:
            tr = Trainer(_config(args, threads), _samples(args, ctx.world_size), [], out, progress=False, dist=ctx,
                         sync_bn=not args.no_sync_bn)
            r = _time_epoch(tr, args)
        if ctx.is_main:
            bn = ", no SyncBN" if args.no_sync_bn else ""
            r.update(label=f"DDP {ctx.world_size} ({ctx.backend}{bn})", world=ctx.world_size,
                     images=r["steps"] * args.batch_size * ctx.world_size, threads_per_process=threads,
                     sync_bn_layers=tr.sync_bn_layers)
            Path(result_path).write_text(json.dumps(r))
    finally:
        dist.shutdown()


def _ddp(args, device: str, procs: int) -> dict:
    from perception.segmentation import distributed as dist

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "result.json")
        dist.spawn(_ddp_worker, procs, args, device, path)
        return json.loads(Path(path).read_text())


def machine_line() -> str:
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    return benchinfo.machine_line(f"torch {torch.__version__}", f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}",
                                  f"GPU: {gpu}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="specnet_lite")
    p.add_argument("--width", type=float, default=None)
    p.add_argument("--size", type=int, default=160, help="training crop (default 160)")
    p.add_argument("--batch-size", type=int, default=4, help="per process (global = this x processes)")
    p.add_argument("--steps", type=int, default=6, help="timed steps per configuration")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--procs", type=int, nargs="+", default=[1, 2], help="CPU process counts")
    p.add_argument("--threads", type=int, default=None, help="threads per process (default cores / processes)")
    p.add_argument("--device", default=None, help="cpu / cuda (default: both, cuda when available)")
    p.add_argument("--data", default=None, help="scenes folder (default: 8 generated 320x240 scenes)")
    p.add_argument("--no-sync-bn", action="store_true", help="per-process BatchNorm (cost of the synchronisation)")
    p.add_argument("--repeats", type=int, default=2, help="interleaved repeats; the best is reported")
    p.add_argument("--json", default=None, help="also write the rows here")
    args = p.parse_args(argv)
    if args.warmup < 1 or args.steps < 2:
        p.error("--warmup >= 1 and --steps >= 2")

    import torch

    tmp = None
    if args.data is None:
        from perception.scenes import generate_dataset

        tmp = tempfile.TemporaryDirectory()
        generate_dataset(tmp.name, 8, seed=3, width=320, height=240, progress=False)
        args.data = tmp.name
    devices = [args.device] if args.device else ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    print(machine_line())
    print(f"model {args.model} width {args.width or 'default'}, crop {args.size}, per-process batch "
          f"{args.batch_size}, {args.warmup} warm-up + {args.steps} timed steps")
    rows = []
    for device in devices:
        procs = args.procs if device == "cpu" else sorted({1, torch.cuda.device_count()})
        tries: list[list[dict]] = [[] for _ in range(1 + len(procs))]
        for _ in range(max(1, args.repeats)):
            tries[0].append(_plain(args, device))
            for i, n in enumerate(procs):
                tries[i + 1].append(_ddp(args, device, n))
        runs = [min(t, key=lambda r: r["seconds"] / r["images"]) for t in tries]
        base = runs[0]["images"] / runs[0]["seconds"]
        print(f"\n{device}:\n{'config':<28}{'procs':>6}{'global batch':>14}{'step s':>9}{'images/s':>10}{'x plain':>9}")
        for r in runs:
            ips = r["images"] / r["seconds"]
            r.update(device=device, images_per_s=ips, speedup=ips / base)
            print(f"{r['label']:<28}{r['world']:>6}{args.batch_size * r['world']:>14}{r['median_step_s']:>9.3f}"
                  f"{ips:>10.1f}{ips / base:>9.2f}")
        rows += runs
    if "cuda" not in devices:
        print("\ncuda: not measured (no GPU on this machine)")
    if args.json:
        from sp_motion.fileio import atomic_write

        atomic_write(args.json, json.dumps({"machine": machine_line(), "rows": rows}, indent=1))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
