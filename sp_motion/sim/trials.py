"""Batches of physics pick trials: run them (in-process or as Ray tasks), summarize, write.

:func:`run_trials` runs trial ``i`` as ``run_trial(seed + i, ...)``; with ``workers > 1`` the
trials are Ray tasks on a local Ray with that many CPUs, with ``ray_address`` on an existing
cluster. Every trial is seeded by its index alone and the results are put back in index order,
so the same ``seed`` gives the same results whatever the worker count or completion order.

:func:`summarize` aggregates over the *visible* tubers (see :mod:`sp_motion.sim.trial`):
success = ``picked`` or ``placed``, with Wilson 95 % score intervals per shape class;
``failures`` counts every reason of a visible tuber (``dropped`` included, although a dropped
tuber was picked and counts as a success).

:func:`write_trials` writes ``trials.json`` (``sp_motion.trials/1``), ``summary.json``,
``success_by_class.png`` (ours with intervals beside the seed's Table 5 field averages) and, for
trials run with ``replays=True``, ``failures/<seed>_<id>.html``: a meshcat replay of the trial's
*planned* sequence (collision geometry, 10 fps, ~1 MB, ~0.5 s) for each tuber whose executed
pick failed, captioned with the failure. All files of a call replace their old versions as one
group (:func:`sp_motion.fileio.atomic_files`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import socket
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError, SpMotionError
from .trial import REASONS, TrialConfig, TrialResult, run_trial

SCHEMA = "sp_motion.trials/1"
CLASSES = ("A", "B", "C", "unclassified")
SUCCESS = ("placed", "picked")
#: The seed's Table 5 (000_8fb9f443dab84800), "Average" row: field grasp success in %.
SEED_TABLE5 = {"overall": 78.0, "A": 90.0, "B": 16.0, "C": 40.0}
#: Reasons whose pick was executed (a replay shows something): not not_detected / no_plan.
REPLAY_REASONS = ("missed", "slipped", "collision", "wrong_tuber", "disturbed_other")
CONNECT_TIMEOUT_S = 3.0
GCS_PROBE_TIMEOUT_S = 8.0
_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


class RayConnectionError(SpMotionError, ConnectionError):
    """The Ray cluster named by ``ray_address`` cannot be reached or joined (one line)."""


@dataclass
class FailureReplay:
    """What a trial run with ``replays=True`` keeps (``TrialResult.artifacts``): the replay HTML
    of its sequence and the ids of the tubers whose executed pick failed."""

    html: bytes
    tubers: list[int]


# --- statistics ---------------------------------------------------------------------------
def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for ``k`` successes in ``n`` trials (default 95 %); n = 0 -> (0, 1)."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def _rate(k: int, n: int) -> dict[str, Any]:
    lo, hi = wilson_interval(k, n)
    return {"n": n, "success": k, "rate": round(k / n, 6) if n else None,
            "ci95": [round(lo, 6), round(hi, 6)] if n else None}


def summarize(results: list[TrialResult]) -> dict[str, Any]:
    """The summary of a batch (see the module docstring); rates and intervals are None for a
    class without visible tubers."""
    tubers = [t for r in results for t in r.tubers if t.visible]
    ok = [t.status in SUCCESS for t in tubers]
    by_class = {}
    for c in CLASSES:
        sel = [o for t, o in zip(tubers, ok, strict=True) if (t.shape_class or "unclassified") == c]
        by_class[c] = _rate(sum(sel), len(sel))
    failures = {r: 0 for r in REASONS}
    for t in tubers:
        if t.reason:
            failures[t.reason] = failures.get(t.reason, 0) + 1
    n = len(tubers)
    cycle = [r.cycle_time_s for r in results]
    return {"n_trials": len(results), "n_tubers": n,
            "success_rate": round(sum(ok) / n, 6) if n else None,
            "success_ci95": _rate(sum(ok), n)["ci95"],
            "placed_rate": round(sum(t.status == "placed" for t in tubers) / n, 6) if n else None,
            "by_class": by_class, "failures": failures,
            "mean_cycle_time_s": round(sum(cycle) / len(cycle), 6) if cycle else None}


def class_table(summary: dict[str, Any]) -> str:
    """The per-class table printed at the end of ``sp-motion trials`` (ours vs the seed)."""
    def pct(x):
        return "   -" if x is None else f"{100 * x:4.0f}"

    rows = [f"{'class':<13}{'n':>5}{'ok':>5}{'rate %':>8}{'95 % CI':>13}{'seed %':>8}"]
    overall = {"n": summary["n_tubers"], "success": sum(v["success"] for v in summary["by_class"].values()),
               "rate": summary["success_rate"], "ci95": summary.get("success_ci95")}
    for name, v in [*summary["by_class"].items(), ("overall", overall)]:
        ci = v["ci95"]
        ci_s = "-" if ci is None else f"{pct(ci[0]).strip()}-{pct(ci[1]).strip()}"
        seed = SEED_TABLE5.get(name)
        rows.append(f"{name:<13}{v['n']:>5}{v['success']:>5}{pct(v['rate']):>8}{ci_s:>13}"
                    f"{'-' if seed is None else f'{seed:.0f}':>8}")
    fails = ", ".join(f"{k} {v}" for k, v in summary["failures"].items() if v) or "none"
    return "\n".join(rows) + f"\nfailures: {fails}"


# --- running ------------------------------------------------------------------------------
def run_trials(n: int, seed: int, config: TrialConfig | None = None, *, plan_config=None, workers: int = 1,
               ray_address: str | None = None, progress: bool = True, replays: bool = False) -> list[TrialResult]:
    """Trials ``seed`` .. ``seed + n - 1`` (see the module docstring), in index order.

    ``workers == 1`` without ``ray_address`` runs them in this process; otherwise as Ray tasks
    (a local Ray with ``workers`` CPUs, or the cluster at ``ray_address``; an unreachable
    address is a :class:`RayConnectionError`). ``progress``: a bar on stderr. ``replays``:
    keep each failed trial's replay HTML in ``result.artifacts`` (:class:`FailureReplay`)."""
    n, seed, workers = _check_counts(n, seed, workers)
    cfg = config or TrialConfig()
    if workers == 1 and ray_address is None:
        bar = _Progress(n, progress)
        try:
            results = []
            for i in range(n):
                results.append(_one_trial(seed + i, cfg, plan_config, replays))
                bar.update(results[-1])
            return results
        finally:
            bar.close()
    return _run_ray(n, seed, cfg, plan_config, workers, ray_address, replays, progress)


def _check_counts(n, seed, workers) -> tuple[int, int, int]:
    for name, v, lo in (("n", n, 1), ("seed", seed, 0), ("workers", workers, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise InputError(f"{name} must be an integer >= {lo}, got {v!r}")
    return n, seed, workers


def _one_trial(seed: int, cfg: TrialConfig, plan_config, replays: bool) -> TrialResult:
    res = run_trial(seed, cfg, plan_config=plan_config, keep_artifacts=replays)
    art, res.artifacts = res.artifacts, None  # the MuJoCo model etc. never leave the worker
    if replays and art is not None:
        failed = [t.id for t in res.tubers if t.status == "failed" and t.reason in REPLAY_REASONS]
        if failed:
            res.artifacts = FailureReplay(replay_html(res, art, failed), failed)
    return res


def replay_html(res: TrialResult, art, failed: list[int]) -> bytes:
    """The meshcat replay (bytes of a static HTML) of a trial's planned sequence, its tubers as
    ellipsoids where they came to rest, captioned with the failed picks."""
    import numpy as np

    from perception.camera import Camera

    from ..viz import export_sequence_html
    from ..viz.scene import Scene, Tuber

    gt = art.scene.gt
    tubers = [Tuber(np.asarray(t["pose_base"])[:3, 3], t["axis_base"], t["length_m"],
                    t["width_m"], label=f"tuber_{t['id']}") for t in gt["tubers"] if t.get("length_m")]
    scene = Scene(camera=Camera.from_dict(art.scene.camera), tubers=tubers, name=f"trial_{res.seed}")
    bed = gt.get("soil_bed")
    if bed:
        scene.bed_center = (float(bed["center"][0]), float(bed["center"][1]))
        scene.bed_size = (2 * float(bed["half_size"][0]), 2 * float(bed["half_size"][1]))
        scene.ground_z = float(bed.get("plane_z", 0.0))
    what = {t.id: t for t in res.tubers}
    caption = f"trial seed {res.seed} ({res.engine}), planned sequence; failed: " + "; ".join(
        f"tuber {i} (class {what[i].shape_class}): {what[i].reason}" for i in failed)
    with tempfile.TemporaryDirectory(prefix="sp_motion_replay_") as tmp:
        path = export_sequence_html(art.sequence, scene, Path(tmp) / "replay.html", geometry="collision",
                                    fps=10.0, caption=caption)
        return Path(path).read_bytes()


def _trial_task(seed: int, cfg: TrialConfig, plan_config, replays: bool) -> TrialResult:
    """One trial inside a Ray worker, single-threaded (workers share the CPUs)."""
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass
    return _one_trial(seed, cfg, plan_config, replays)


def _worker_env() -> dict[str, str]:
    env = {var: "1" for var in _THREAD_VARS}
    env["MUJOCO_GL"] = os.environ.get("MUJOCO_GL", "egl")
    env["PYOPENGL_PLATFORM"] = os.environ.get("PYOPENGL_PLATFORM", env["MUJOCO_GL"])
    return env


def where_it_runs(workers: int, ray_address: str | None) -> str:
    """How a batch runs, for the commands' first line."""
    if ray_address:
        return f"Ray cluster {ray_address}"
    return f"local Ray, {workers} workers" if workers > 1 else "in-process"


def check_ray_address(address: str) -> None:
    """Refuse quickly (``CONNECT_TIMEOUT_S``) an address with nothing listening: ``host:port``
    (a cluster's GCS, ``ray start --head`` prints it) or ``ray://host:port`` (Ray Client);
    ``auto`` / ``local`` are left to Ray."""
    if address in ("auto", "local"):
        return
    m = re.fullmatch(r"(?:ray://)?\[?([^\[\]]+?)\]?:(\d{1,5})", address.strip())
    if m is None:
        raise RayConnectionError(f"--ray-address {address!r}: expected host:port, ray://host:port or auto")
    host, port = m.group(1), int(m.group(2))
    try:
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        reason = "timed out" if isinstance(exc, socket.timeout) else (exc.strerror or type(exc).__name__)
        raise RayConnectionError(f"--ray-address {address}: no Ray cluster reachable there ({reason} within "
                                 f"{CONNECT_TIMEOUT_S:g} s); start one with `ray start --head` or leave "
                                 "--ray-address out") from None
    if address.startswith("ray://"):
        return  # Ray Client: ray.init says what is wrong
    # Something listens: is it a Ray GCS? ray.init would retry for 20-40 s, logging from C++
    # to fd 2, so one GCS client call is made in a child process with a deadline.
    probe = ("import sys\nfrom ray._raylet import GcsClient\n"
             "try:\n    GcsClient(address=sys.argv[1]).cluster_id\n"
             "except Exception as e:\n"
             "    print((str(e).strip().splitlines() or [type(e).__name__])[0])\n"
             "    sys.exit(1)\n")
    try:
        run = subprocess.run([sys.executable, "-c", probe, f"{host}:{port}"], capture_output=True, text=True,
                             timeout=GCS_PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        why = f"no answer from a Ray GCS within {GCS_PROBE_TIMEOUT_S:g} s"
    else:
        if run.returncode == 0:
            return
        why = (run.stdout.strip().splitlines() or [f"probe exited {run.returncode}"])[-1]
        if "No module named" in run.stderr:
            return  # pragma: no cover - Ray moved GcsClient: ray.init decides
        if "authtoken" in why.lower().replace(" ", "") or "unauthenticated" in why.lower():
            raise RayConnectionError(f"--ray-address {address}: the Ray cluster there wants its auth token; set "
                                     "RAY_AUTH_MODE=token (the token from ~/.ray/auth_token or RAY_AUTH_TOKEN)")
    raise RayConnectionError(f"--ray-address {address}: something listens there but it is not a Ray cluster "
                             f"({why}); give the address `ray start --head` printed")


def _ray_init(workers: int, address: str | None):
    """``ray`` initialised (a new local instance, or the cluster); returns (ray, owned)."""
    try:
        import ray
    except ImportError:
        raise InputError("workers > 1 and --ray-address need Ray (pip install ray==2.60.0)") from None
    if ray.is_initialized() and address is None:
        return ray, False
    kw = dict(include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False,
              runtime_env={"env_vars": _worker_env()})
    if address is None:
        kw.update(address="local", num_cpus=workers)
    else:
        check_ray_address(address)
        kw.update(address=address)
    try:
        ray.init(**kw)
    except (ConnectionError, TimeoutError, RuntimeError, ValueError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        where = f"--ray-address {address}" if address else "local Ray"
        raise RayConnectionError(f"{where}: cannot start or join Ray ({first})") from None
    return ray, True


def _run_ray(n, seed, cfg, plan_config, workers, address, replays, progress) -> list[TrialResult]:
    ray, owned = _ray_init(workers, address)
    bar = _Progress(n, progress)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_trial_task)
        cfg_ref, plan_ref = ray.put(cfg), ray.put(plan_config)
        refs = [task.remote(seed + i, cfg_ref, plan_ref, replays) for i in range(n)]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[TrialResult | None] = [None] * n
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    results[index[ref]] = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = getattr(exc, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from None  # the trial's own error, not Ray's wrapper
                    raise
                bar.update(results[index[ref]])
        return results  # type: ignore[return-value]
    finally:
        bar.close()
        if owned:
            ray.shutdown()


class _Progress:
    """tqdm over trials (success so far in the postfix), or one stderr line per trial."""

    def __init__(self, n: int, enabled: bool):
        self.n, self.enabled, self.done, self.ok, self.vis = n, enabled, 0, 0, 0
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=n, desc="trials", unit="trial", file=sys.stderr, dynamic_ncols=True)
            except ImportError:  # pragma: no cover - tqdm is a dependency
                self.bar = None

    def update(self, res: TrialResult) -> None:
        self.done += 1
        vis = [t for t in res.tubers if t.visible]
        self.vis += len(vis)
        self.ok += sum(t.status in SUCCESS for t in vis)
        if not self.enabled:
            return
        rate = f"{100 * self.ok / self.vis:.0f}%" if self.vis else "-"
        if self.bar is not None:
            self.bar.set_postfix_str(f"picked {self.ok}/{self.vis} ({rate})", refresh=False)
            self.bar.update(1)
        else:
            print(f"trials {self.done}/{self.n}: picked {self.ok}/{self.vis} ({rate})", file=sys.stderr)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --- files --------------------------------------------------------------------------------
OUTPUTS = ("trials.json", "summary.json", "success_by_class.png")
_REPLAY_NAME = re.compile(r"\d+_\d+\.html")


def _config_dict(config) -> Any:
    """A config (pydantic model, or a dict of them) as JSON values."""
    if hasattr(config, "model_dump"):
        # warnings=False: an assignment stores a tuple field as a list (ConfigModel's before-
        # validator), which pydantic's serializer would warn about
        return config.model_dump(mode="json", warnings=False)
    if hasattr(config, "to_dict"):
        return config.to_dict()
    if isinstance(config, dict):
        return {k: _config_dict(v) for k, v in config.items()}
    return config


def trials_doc(results: list[TrialResult], config=None) -> dict[str, Any]:
    return {"schema": SCHEMA, "config": _config_dict(config), "trials": [r.to_dict() for r in results]}


def _json(doc) -> str:
    return json.dumps(doc, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)) + "\n"


def success_figure_png(summary: dict[str, Any]) -> bytes:
    """``success_by_class.png``: our success rate per class (Wilson 95 % bars) beside the seed's."""
    import numpy as np
    from matplotlib.figure import Figure

    from ..fileio import figure_bytes

    names = ["overall", "A", "B", "C"]
    vals = [summary["by_class"][c] for c in names[1:]]
    ours = [{"rate": summary["success_rate"], "ci95": summary.get("success_ci95"), "n": summary["n_tubers"]},
            *vals]
    x = np.arange(len(names))
    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    ax = fig.add_subplot()
    rate = np.array([100 * (v["rate"] or 0.0) for v in ours])
    lo = np.array([100 * (v["rate"] - v["ci95"][0]) if v["rate"] is not None else 0.0 for v in ours])
    hi = np.array([100 * (v["ci95"][1] - v["rate"]) if v["rate"] is not None else 0.0 for v in ours])
    ax.bar(x - 0.2, rate, 0.4, yerr=[lo, hi], capsize=4, color="#2a7ab9", label="ours (physics), Wilson 95 %")
    ax.bar(x + 0.2, [SEED_TABLE5[c] for c in names], 0.4, color="#b0b0b0", label="seed Table 5 (field average)")
    labels = [f"{c if c == 'overall' else 'type ' + c}\nn = {v['n']}" for c, v in zip(names, ours, strict=True)]
    ax.set_xticks(x, labels)
    ax.set_ylim(0, 119)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("grasp success (%)")
    ax.set_title(f"{summary['n_trials']} trials, {summary['n_tubers']} visible tubers")
    ax.legend(loc="upper center", ncol=2, fontsize=8, frameon=False)
    fig.tight_layout()
    return figure_bytes(fig, "png", metadata={"Software": None})


def check_out_dir(out_dir, flag: str = "--out") -> Path:
    """Refuse, before any trial runs, an output folder that cannot take the files."""
    from ..fileio import check_output_folder

    return check_output_folder(out_dir, OUTPUTS, flag, "the trial files", subfolder="failures",
                               subfolder_what="the failure replays")


def write_trials(out_dir, results: list[TrialResult], summary: dict[str, Any] | None = None, *,
                 config=None) -> list[Path]:
    """``trials.json``, ``summary.json``, ``success_by_class.png`` and the failure replays
    (``failures/<seed>_<id>.html`` of results carrying a :class:`FailureReplay`, or the full
    artifacts of ``run_trial(keep_artifacts=True)``) in ``out_dir``, as one atomic group; older
    ``failures/*.html`` that this batch did not write are removed. ``config``: a TrialConfig or a
    dict of configs, recorded in trials.json. Returns the paths written."""
    from ..fileio import atomic_files, ensure_parent
    from .trial import TrialArtifacts

    out = check_out_dir(out_dir)
    summary = summarize(results) if summary is None else summary
    replays = []
    for r in results:
        art = r.artifacts
        if isinstance(art, TrialArtifacts):
            failed = [t.id for t in r.tubers if t.status == "failed" and t.reason in REPLAY_REASONS]
            art = FailureReplay(replay_html(r, art, failed), failed) if failed else None
        if isinstance(art, FailureReplay):
            replays += [(out / "failures" / f"{r.seed}_{tid}.html", art.html) for tid in art.tubers]
    texts = {"trials.json": _json(trials_doc(results, config)), "summary.json": _json(summary)}
    png = success_figure_png(summary)
    ensure_parent(out / "trials.json")
    if replays:
        ensure_parent(replays[0][0])
    written = []
    with atomic_files() as files:
        for name, text in texts.items():
            written.append(files.write(out / name, text))
        written.append(files.write(out / "success_by_class.png", png))
        for path, data in replays:
            written.append(files.write(path, data))
    keep = {p.name for p, _ in replays}
    fail_dir = out / "failures"
    if fail_dir.is_dir():
        for old in fail_dir.iterdir():
            if _REPLAY_NAME.fullmatch(old.name) and old.name not in keep and old.is_file():
                old.unlink()
    return written
