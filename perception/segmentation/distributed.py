"""Data-parallel training on several processes / GPUs (``torch.distributed``).

The trainer (:class:`perception.segmentation.train.Trainer`) takes a :class:`DistContext`; with
one, it wraps the model in ``DistributedDataParallel``, feeds each rank its share of every
batch through a ``DistributedSampler`` (``set_epoch`` per epoch) and lets rank 0 alone write
checkpoints, ``history.json`` and ``curves.png``.

How a process group comes to be:

* **torchrun** (``torchrun --nproc-per-node K -m perception.segmentation.train ...``) sets
  ``RANK``, ``LOCAL_RANK``, ``WORLD_SIZE``, ``LOCAL_WORLD_SIZE``, ``MASTER_ADDR`` and
  ``MASTER_PORT`` in every worker; :func:`init_from_env` joins that group (``env://``).
* **sp-motion train --ddp** without that environment starts ``--nproc-per-node`` local workers
  itself (:func:`spawn`, ``torch.multiprocessing`` with the *spawn* start method,
  ``MASTER_ADDR=127.0.0.1`` and a free port), each of which sets the same variables and calls
  :func:`init_from_env`. One machine only; use torchrun for several.

Backend: ``nccl`` when the rank's device is CUDA (one GPU per rank, ``cuda:LOCAL_RANK``),
``gloo`` on CPU.

BatchNorm: each rank sees only its per-rank batch, so plain BatchNorm would normalise with
per-rank statistics and the run would differ from a single-process run on the global batch
(and the ranks' running statistics would drift apart, hidden by DDP broadcasting rank 0's
buffers). By default the BatchNorm layers are synchronised: ``torch.nn.SyncBatchNorm`` on CUDA;
on CPU, where torch's SyncBatchNorm refuses to run, :class:`SyncBatchNorm2dCPU` (the batch
mean and variance from an autograd-aware all-reduce of per-rank sums in float64, on a process
group of its own). With it, a DDP run matches a single-process run on the same global batch up
to floating-point summation order (tests/test_train_ddp.py).
"""

from __future__ import annotations

import datetime
import os
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

from sp_motion.errors import InputError, SpMotionError

ENV_KEYS = ("RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")


class DistributedError(SpMotionError):
    """A distributed run could not start or one of its workers failed."""


@dataclass
class DistContext:
    """Where this process sits in the process group."""

    rank: int
    local_rank: int
    world_size: int
    local_world_size: int
    device: torch.device
    backend: str
    bn_group: Any = None  # gloo group of its own for SyncBatchNorm2dCPU

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def launched_by_torchrun(env=None) -> bool:
    """True when the torchrun / ``env://`` variables are set (RANK, WORLD_SIZE, MASTER_*)."""
    env = os.environ if env is None else env
    return all(k in env for k in ENV_KEYS)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (bind to 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def init_from_env(device: str | None = None, timeout_s: float = 600.0) -> DistContext:
    """Join the process group described by the environment (torchrun's variables).

    ``device``: ``cpu`` or ``cuda`` (default: CUDA when available). On CUDA each rank takes
    ``cuda:LOCAL_RANK`` and the backend is nccl; on CPU gloo.
    """
    if not launched_by_torchrun():
        missing = [k for k in ENV_KEYS if k not in os.environ]
        raise DistributedError(f"no process group in the environment (missing {', '.join(missing)}): "
                               "start with torchrun or sp-motion train --ddp")
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local_rank = int(os.environ.get("LOCAL_RANK", rank))
    local_world = int(os.environ.get("LOCAL_WORLD_SIZE", world))
    kind = device or ("cuda" if torch.cuda.is_available() else "cpu")
    if kind.startswith("cuda"):
        if not torch.cuda.is_available():
            raise InputError("--device cuda but CUDA is not available")
        if local_rank >= torch.cuda.device_count():
            raise DistributedError(f"local rank {local_rank} but only {torch.cuda.device_count()} GPUs "
                                   "(one process per GPU)")
        dev = torch.device("cuda", local_rank)
        torch.cuda.set_device(dev)
        backend = "nccl"
    elif kind == "cpu":
        dev, backend = torch.device("cpu"), "gloo"
    else:
        raise InputError(f"device {device!r} under DDP: cpu or cuda")
    if not dist.is_initialized():
        kwargs = {"device_id": dev} if backend == "nccl" else {}
        dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world,
                                timeout=datetime.timedelta(seconds=timeout_s), **kwargs)
    bn_group = dist.new_group(backend="gloo") if backend == "gloo" and world > 1 else None
    return DistContext(rank, local_rank, world, local_world, dev, backend, bn_group)


def shutdown() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


# --- BatchNorm --------------------------------------------------------------------------


class _AllReduceSum(torch.autograd.Function):
    """Sum over ranks; its gradient is the sum over ranks of the incoming gradients."""

    @staticmethod
    def forward(ctx, tensor, group):
        ctx.group = group
        out = tensor.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(out, group=group)
        return out

    @staticmethod
    def backward(ctx, grad):
        grad = grad.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(grad, group=ctx.group)
        return grad, None


class SyncBatchNorm2dCPU(nn.BatchNorm2d):
    """BatchNorm2d whose training-mode statistics are those of the global batch (all ranks).

    Same parameters, buffers and state-dict keys as ``nn.BatchNorm2d`` (checkpoints load into
    the plain model). Per forward one all-reduce of ``[sum x, sum x², count]`` per channel in
    float64, differentiable: the backward pass all-reduces the gradients of those sums, which
    gives the exact gradient of the global-batch loss once DDP averages the parameter gradients.
    Eval mode, or no process group: plain BatchNorm.
    """

    group: Any = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and dist.is_available() and dist.is_initialized()
                and dist.get_world_size(self.group) > 1):
            return super().forward(x)
        self._check_input_dim(x)
        xd = x.double()
        n_local = x.numel() // x.shape[1]
        stats = torch.cat([xd.sum((0, 2, 3)), (xd * xd).sum((0, 2, 3)),
                           xd.new_full((1,), float(n_local))])
        stats = _AllReduceSum.apply(stats, self.group)
        c = x.shape[1]
        n = stats[-1].detach()
        mean = stats[:c] / n
        var = (stats[c:2 * c] / n - mean * mean).clamp_min(0)  # biased, used to normalise
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                f = 1.0 / float(self.num_batches_tracked) if self.momentum is None else self.momentum
                unbiased = var * (n / (n - 1).clamp_min(1))
                self.running_mean.mul_(1 - f).add_(mean.to(self.running_mean.dtype), alpha=f)
                self.running_var.mul_(1 - f).add_(unbiased.to(self.running_var.dtype), alpha=f)
        inv = torch.rsqrt(var + self.eps).to(x.dtype)
        y = (x - mean.to(x.dtype)[None, :, None, None]) * inv[None, :, None, None]
        if self.affine:
            y = y * self.weight[None, :, None, None] + self.bias[None, :, None, None]
        return y


def convert_sync_batchnorm(model: nn.Module, ctx: DistContext) -> int:
    """Replace the model's BatchNorm2d layers in place by synchronised ones; returns how many.

    CUDA: ``torch.nn.SyncBatchNorm`` (returns a new module tree; use :func:`sync_batchnorm`).
    """
    n = 0
    for name, child in list(model.named_children()):
        if type(child) is nn.BatchNorm2d:
            new = SyncBatchNorm2dCPU(child.num_features, child.eps, child.momentum, child.affine,
                                     child.track_running_stats, device=child.weight.device
                                     if child.affine else None)
            new.load_state_dict(child.state_dict())
            new.group = ctx.bn_group
            new.train(child.training)
            setattr(model, name, new)
            n += 1
        else:
            n += convert_sync_batchnorm(child, ctx)
    return n


def sync_batchnorm(model: nn.Module, ctx: DistContext) -> tuple[nn.Module, int]:
    """The model with synchronised BatchNorm for ``ctx``'s backend, and the count converted."""
    if ctx.world_size <= 1:
        return model, 0
    if ctx.device.type == "cuda":
        n = sum(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules())
        return nn.SyncBatchNorm.convert_sync_batchnorm(model), n
    return model, convert_sync_batchnorm(model, ctx)


def all_mean(values: list[float], ctx: DistContext | None) -> list[float]:
    """Element-wise mean over ranks of a list of floats (identity without a group)."""
    if ctx is None or ctx.world_size <= 1:
        return list(values)
    t = torch.tensor(values, dtype=torch.float64,
                     device=ctx.device if ctx.backend == "nccl" else "cpu")
    dist.all_reduce(t)
    return (t / ctx.world_size).tolist()


def broadcast_object(obj: Any, ctx: DistContext | None) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if ctx is None or ctx.world_size <= 1:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0, device=ctx.device if ctx.backend == "nccl" else None)
    return box[0]


def barrier(ctx: DistContext | None) -> None:
    if ctx is not None and ctx.world_size > 1:
        dist.barrier(device_ids=[ctx.local_rank] if ctx.backend == "nccl" else None)


# --- local launcher ---------------------------------------------------------------------


def _spawned(local_rank: int, fn: Callable, nprocs: int, port: int, args: tuple) -> None:
    os.environ.update(RANK=str(local_rank), LOCAL_RANK=str(local_rank), WORLD_SIZE=str(nprocs),
                      LOCAL_WORLD_SIZE=str(nprocs), GROUP_RANK="0", MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    fn(*args)


def spawn(fn: Callable, nprocs: int, *args, port: int | None = None) -> None:
    """Run ``fn(*args)`` in ``nprocs`` fresh local processes that see torchrun's variables.

    ``fn`` must be importable (module level). A worker's exception is raised here as a
    :class:`DistributedError` naming the rank and the worker's last traceback line.
    """
    import torch.multiprocessing as mp

    if nprocs < 1:
        raise InputError(f"--nproc-per-node must be >= 1, got {nprocs}")
    port = port or free_port()
    try:
        mp.spawn(_spawned, args=(fn, nprocs, port, args), nprocs=nprocs, join=True)
    except mp.ProcessRaisedException as exc:
        lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
        raise DistributedError(f"DDP worker {exc.error_index} failed: {lines[-1] if lines else exc}") from None
    except mp.ProcessExitedException as exc:
        raise DistributedError(str(exc)) from None
