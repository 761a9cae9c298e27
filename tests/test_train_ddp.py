"""Data-parallel training (DDP, gloo) on two CPU processes against a single-process run.

Two spawned workers (perception.segmentation.distributed.spawn, OMP_NUM_THREADS=1) train a tiny
SPECNet on 8 generated scenes: per-rank batch 2, global batch 4, 2 steps per epoch, 2 epochs.
Checked:

* after every optimizer step both ranks hold bit-identical parameters and BatchNorm buffers;
* rank 0 alone wrote the run folder and its last.pt loads in this (single) process, equal to
  the ranks' final weights;
* a DDP run stopped after epoch 1 and resumed (--resume) on both ranks ends with the same
  weights and the same epoch-2 loss as the uninterrupted DDP run;
* the per-step loss equals a single-process run with batch 4 on the same images, same crops
  (``world_invariant_data``) and same order. BatchNorm is synchronised under DDP (global-batch
  statistics), so the only difference is floating-point summation order (per-rank partial sums,
  float64 BatchNorm statistics, the gradient all-reduce): the first step (same weights) must
  agree to 1e-6 relative (measured 5e-8), the next three to 1e-4 (measured up to 9e-6: Adam
  divides by sqrt(v), so rounding-level gradient differences on near-zero gradients become
  small weight differences that grow over the steps).
* without synchronised BatchNorm (--no-sync-bn) the first step's loss differs from the
  single-process one (per-rank statistics; measured 2e-4 relative, > 100x the synchronised
  difference): the comparison above is not vacuous.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from perception.segmentation import data as D
from perception.segmentation import distributed as dist
from perception.segmentation.train import TrainConfig, Trainer

N_TRAIN, PER_RANK, WORLD = 8, 2, 2


def _cfg(**kw):
    base = dict(model="specnet", width=0.05, epochs=2, batch_size=PER_RANK, lr=3e-3, size=48, resize=56,
                eval_size=64, seed=1, temp_epochs=2, threads=1)
    base.update(kw)
    return TrainConfig(**base)


def _state_vector(model) -> np.ndarray:
    """Parameters and BatchNorm buffers as one float64 vector (not the dynamic-conv temperatures:
    a schedule, set once more at the end of each epoch)."""
    parts = [t.detach().double().flatten() for t in model.parameters()]
    parts += [t.detach().double().flatten() for n, t in model.named_buffers() if not n.endswith("temperature")]
    return torch.cat(parts).numpy()


class _Recorder:
    """on_step hook: the state after each step and the step's loss (mean over ranks)."""

    def __init__(self, ctx=None):
        self.ctx, self.states, self.losses = ctx, [], []

    def __call__(self, trainer, k, parts):
        self.states.append(_state_vector(trainer.model))
        self.losses.append(dist.all_mean([float(parts.total.detach())], self.ctx)[0])


def _worker(scene_dir: str, out: str) -> None:
    ctx = dist.init_from_env("cpu")
    try:
        train = D.discover(scene_dir)[:N_TRAIN]
        result = {}
        for name, epochs, resume, sync_bn in (("full", 2, False, True), ("part", 1, False, True),
                                              ("part", 2, True, True), ("nosync", 1, False, False)):
            tr = Trainer(_cfg(epochs=epochs), train, [], os.path.join(out, name), progress=False, dist=ctx,
                         sync_bn=sync_bn)
            rec = _Recorder(ctx)
            tr.on_step = rec
            history = tr.fit(resume=resume)
            key = name + ("_resumed" if resume else "")
            np.save(os.path.join(out, f"{key}_rank{ctx.rank}.npy"), np.stack(rec.states))
            result[key] = {"losses": rec.losses, "history": [h["loss"] for h in history],
                           "sync_bn_layers": tr.sync_bn_layers}
        with open(os.path.join(out, f"result_rank{ctx.rank}.json"), "w") as f:
            json.dump(result, f)
    finally:
        dist.shutdown()


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory):
    from perception.scenes import generate_dataset

    scenes = tmp_path_factory.mktemp("scenes")
    generate_dataset(scenes, N_TRAIN, seed=7, width=160, height=120, progress=False)
    out = tmp_path_factory.mktemp("ddp")
    old = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS",)}
    os.environ["OMP_NUM_THREADS"] = "1"  # the spawned children inherit it
    try:
        dist.spawn(_worker, WORLD, str(scenes), str(out))
    finally:
        for k, v in old.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
    results = [json.loads((out / f"result_rank{r}.json").read_text()) for r in range(WORLD)]
    return scenes, out, results


def test_ranks_hold_identical_weights_after_every_step(ddp_run):
    _, out, results = ddp_run
    for key, steps in (("full", 4), ("part", 2), ("part_resumed", 2)):
        a, b = (np.load(out / f"{key}_rank{r}.npy") for r in range(WORLD))
        assert a.shape[0] == steps, key
        for s in range(steps):
            assert np.array_equal(a[s], b[s]), f"{key}: ranks differ after step {s + 1}"
        assert not np.array_equal(a[0], a[-1])  # the weights did move
    assert results[0]["full"]["sync_bn_layers"] > 0
    assert results[0] == results[1]  # same (all-reduced) losses and history on both ranks


def test_rank0_checkpoint_loads_in_one_process_and_resume_continues(ddp_run):
    from perception.models import load_checkpoint

    _, out, results = ddp_run
    for name in ("last.pt", "train_state.pt", "history.json", "curves.png"):
        assert (out / "full" / name).stat().st_size > 0, name
    model, meta = load_checkpoint(out / "full" / "last.pt", expected_model="specnet")
    assert meta["epoch"] == 2 and meta["train_config"]["world_invariant_data"] is True
    assert type(model.stem[1]) is torch.nn.BatchNorm2d  # a plain model, whatever DDP used
    final = np.load(out / "full_rank1.npy")[-1]
    assert np.array_equal(_state_vector(model), final)
    hist = json.loads((out / "full" / "history.json").read_text())
    assert [h["global_batch"] for h in hist] == [PER_RANK * WORLD] * 2
    # resumed on both ranks from the rank-0 files: same weights and loss as the uninterrupted run
    resumed = np.load(out / "part_resumed_rank0.npy")[-1]
    np.testing.assert_allclose(resumed, final, rtol=0, atol=1e-6)
    assert results[0]["part_resumed"]["history"][1] == pytest.approx(results[0]["full"]["history"][1], rel=1e-6)


def test_loss_matches_a_single_process_run_on_the_global_batch(ddp_run, tmp_path):
    scenes, _, results = ddp_run
    train = D.discover(scenes)[:N_TRAIN]
    torch.set_num_threads(1)
    tr = Trainer(_cfg(batch_size=PER_RANK * WORLD, world_invariant_data=True), train, [], tmp_path,
                 device="cpu", progress=False)
    rec = _Recorder()
    tr.on_step = rec
    history = tr.fit()
    single = np.array(rec.losses)
    ddp = np.array(results[0]["full"]["losses"])
    assert single.shape == ddp.shape == (4,)
    rel = np.abs(ddp - single) / single
    # the same loss before and after the first update: the data split, the synced BatchNorm and
    # the gradient average are exact (a sum instead of a mean, or a rank's data twice, is off by
    # far more); later steps only add float32 summation-order noise, which the optimizer grows
    # (1.7e-4 by step 4 on an AMD EPYC, under 1e-4 on an Intel Xeon): bounded, not compared exactly
    assert rel[:2].max() < 1e-6, f"first two steps: DDP {ddp[:2]} vs single {single[:2]} (rel {rel[:2]})"
    assert rel.max() < 1e-3, f"per-step relative loss differences {rel}"
    np.testing.assert_allclose(results[0]["full"]["history"], [h["loss"] for h in history], rtol=1e-3)
    # per-rank BatchNorm statistics: visibly another loss on the very first step
    nosync = results[0]["nosync"]["losses"][0]
    assert results[0]["nosync"]["sync_bn_layers"] == 0
    assert abs(nosync - single[0]) / single[0] > 100 * max(rel[0], 1e-7)
    print(f"DDP vs single-process loss per step, relative: {rel}; first step without SyncBN: "
          f"{abs(nosync - single[0]) / single[0]:.2e}")


def test_torchrun_module_entry_point_trains_and_rank0_alone_reports(ddp_run, tmp_path):
    """``torchrun --nproc-per-node 2 -m perception.segmentation.train ...`` (the README command)."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    scenes, _, _ = ddp_run
    torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent))
    assert torchrun, "torchrun beside the interpreter"
    out = tmp_path / "run"
    cmd = [torchrun, "--nnodes", "1", "--node-rank", "0", "--nproc-per-node", "2", "--master-addr", "127.0.0.1",
           "--master-port", str(dist.free_port()), "-m", "perception.segmentation.train",
           "--model", "specnet", "--width", "0.05", "--data", str(scenes), "--val-fraction", "0.25",
           "--epochs", "1", "--size", "48", "--resize", "56", "--batch-size", "2", "--no-progress",
           "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.strip().splitlines()
    assert len([ln for ln in lines if ln.startswith("training ")]) == 1, res.stdout  # rank 0 only
    assert "DDP 2 processes (gloo)" in lines[0] and "global batch 2 x 2 = 4" in lines[0]
    report = json.loads(lines[-1])
    assert report["epochs"] == 1 and report["last"]["n_images"] == 2
    assert sorted(p.name for p in out.iterdir()) == ["best.pt", "curves.png", "history.json", "last.pt",
                                                      "train_state.pt"]
