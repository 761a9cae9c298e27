"""Parameter sweeps over physics pick trials: every grid point runs the same trial seeds.

A grid (``GRID.yaml``) maps dotted field names to lists of values; the sweep runs trials
``seed`` .. ``seed + n - 1`` (:func:`sp_motion.sim.trial.run_trial`) at every point of their
cartesian product (last field fastest). Field names:

- ``plan.<field>``: any :class:`sp_motion.plan.PlanConfig` field (``plan.approach_distance``);
  the base is ``--config`` or, without it, what a trial plans with by default
  (:func:`sp_motion.sim.trial.trial_plan_config`);
- ``policy.<field>`` / ``policy.classes.<A|B|C|unclassified|*>.<field>``: the grasp policy
  (:class:`sp_motion.grasp_policy.GraspPolicy`, ``ClassGrasp``; ``*`` sets every class);
- ``physics.<field>``: :class:`sp_motion.sim.model.PhysicsConfig` (``physics.gripper_force``);
- ``sequence.<field>``: the trial's :class:`sp_motion.sequence.SequenceConfig` (``sequence.order``);
- ``cell.place.<field>``: the cell's place policy (:class:`sp_motion.cell.PlacePolicy`).

Every name and every point is validated against those models before a trial runs (one line,
``GRID.yaml: <name>: <problem>``).

Results per trial are kept in ``DIR/points/<id>.partial/<seed>.json`` as they arrive and, once
a point has all its seeds, in ``DIR/points/<id>.json`` (``sp_motion.sweep_point/1``; ``id``
hashes the point's whole effective config: trial config, plan config, cell), each written
atomically, so an interrupted sweep resumes from ``DIR`` without rerunning a finished trial.
Trials run seed-major (every point of seed s, then seed s + 1): a worker keeps the settled
scene and the perception of its last seeds (:func:`shared_scenes`), so points that differ only
in plan / policy / gripper force fields share them; the reuse gives the same results as a fresh
trial, bit for bit, and the results do not depend on the worker count (only ``planning_ms``, a
wall-clock time, differs between runs).
"""

from __future__ import annotations

import contextlib
import copy
import csv
import difflib
import hashlib
import io
import itertools
import json
import math
import os
import statistics
import tempfile
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import ConfigModel
from ..errors import InputError

SCHEMA = "sp_motion.sweep/1"
POINT_SCHEMA = "sp_motion.sweep_point/1"
NAMESPACES = ("plan.", "policy.", "physics.", "sequence.", "cell.place.")
OUTPUTS = ("sweep.json", "sweep.csv", "heatmap.png", "best.yaml", "best_trial.yaml", "best_cell.yaml")
#: Physics fields the engine alone reads (the cell model is built and settled without them).
_ENGINE_ONLY_PHYSICS = ("gripper_force", "gripper_speed")
#: Trial config fields read after the camera image (the policy, the sequence planner's config,
#: perception's method: the perception key holds perceive's arguments).
_PLANNING_ONLY = ("policy", "sequence", "detect_method")
_CACHE_SIZE = 4


# --- the grid ----------------------------------------------------------------------------
@dataclass
class Base:
    """What every point starts from: the trial config, the plan config (None: the sequence
    planner's defaults) and the cell (read from ``trial.cell``)."""

    trial: Any
    plan: Any = None
    cell: Any = None

    def __post_init__(self):
        from ..cell import load_cell

        if self.cell is None:
            self.cell = load_cell(self.trial.cell)


@dataclass
class Point:
    """One grid point: its swept ``params`` and the configs they give."""

    params: dict[str, Any]
    trial: Any
    plan: Any
    cell: Any
    cell_changed: bool
    id: str = ""
    trials: dict[int, dict] = field(default_factory=dict)  # seed -> TrialResult.to_dict()

    def identity(self) -> dict[str, Any]:
        from .trials import _config_dict

        return {"trial": _config_dict(self.trial), "plan": _config_dict(self.plan),
                "cell": _config_dict(self.cell)}


def _suggest(name: str, options) -> str:
    close = difflib.get_close_matches(name, list(options), n=1)
    return f"; did you mean {close[0]!r}?" if close else f"; one of: {', '.join(options)}"


def check_name(name: Any, source: str = "grid") -> tuple[str, ...]:
    """``name`` split into its path; InputError naming it when no config has that field."""
    from ..cell import PlacePolicy
    from ..grasp_policy import SHAPE_CLASSES, ClassGrasp, GraspPolicy
    from ..plan import PlanConfig
    from .model import PhysicsConfig
    from .trial import TrialConfig

    if not isinstance(name, str) or not name:
        raise InputError(f"{source}: {name!r}: a field name must be a dotted string such as plan.approach_distance")
    parts = tuple(name.split("."))
    head = parts[0]
    if head == "plan" and len(parts) == 2:
        fields = PlanConfig.model_fields
    elif head == "physics" and len(parts) == 2:
        fields = PhysicsConfig.model_fields
    elif head == "sequence" and len(parts) == 2 and "sequence" in TrialConfig.model_fields:
        fields = TrialConfig.model_fields["sequence"].annotation.model_fields
    elif head == "cell" and len(parts) == 3 and parts[1] == "place":
        fields = PlacePolicy.model_fields
    elif head == "policy" and len(parts) == 4 and parts[1] == "classes":
        if parts[2] not in (*SHAPE_CLASSES, "*"):
            raise InputError(f"{source}: {name}: unknown shape class {parts[2]!r}; one of: "
                             f"{', '.join(SHAPE_CLASSES)}, * (every class)")
        fields = ClassGrasp.model_fields
    elif head == "policy" and len(parts) == 2 and parts[1] != "classes":
        fields = {k: v for k, v in GraspPolicy.model_fields.items() if k != "classes"}
    else:
        raise InputError(f"{source}: {name}: unknown field (names are plan.<field>, policy.<field>, "
                         "policy.classes.<class>.<field>, physics.<field>, sequence.<field> or "
                         "cell.place.<field>)")
    if parts[-1] not in fields:
        what = {"plan": "PlanConfig", "physics": "PhysicsConfig", "cell": "cell place policy",
                "sequence": "SequenceConfig",
                "policy": "ClassGrasp" if len(parts) == 4 else "GraspPolicy"}[head]
        raise InputError(f"{source}: {name}: unknown {what} field {parts[-1]!r}{_suggest(parts[-1], fields)}")
    return parts


def _apply(base: Base, params: dict[str, Any], source: str) -> Point:
    """The configs of one point (each validated as a whole; InputError naming the point)."""
    from ..cell import WorkCell
    from ..plan import PlanConfig
    from .trial import TrialConfig, trial_plan_config

    trial = base.trial.to_dict()
    plan = base.plan.to_dict() if base.plan is not None else None
    cell = base.cell.to_dict()
    plan_set = cell_set = False
    for name, value in params.items():
        parts = name.split(".")
        if parts[0] == "plan":
            if plan is None:
                plan = trial_plan_config().to_dict()
            plan[parts[1]] = value
            plan_set = True
        elif parts[0] in ("physics", "sequence"):
            trial[parts[0]][parts[1]] = value
        elif parts[0] == "cell":
            cell["place"][parts[2]] = value
            cell_set = True
        elif len(parts) == 2:
            trial["policy"][parts[1]] = value
        else:
            classes = trial["policy"]["classes"]
            for c in (list(classes) if parts[2] == "*" else [parts[2]]):
                classes.setdefault(c, {})[parts[3]] = value
    where = f"{source}: point {', '.join(f'{k}={_show(v)}' for k, v in params.items())}"
    trial_cfg = TrialConfig.from_dict(trial, where)
    plan_cfg = PlanConfig.from_dict(plan, where) if plan_set or base.plan is not None else None
    cell_cfg = WorkCell.from_dict(cell, where) if cell_set else base.cell
    if cell_set:
        cell_cfg._source = getattr(base.cell, "_source", None)
    return Point(dict(params), trial_cfg, plan_cfg, cell_cfg, cell_set)


def _show(v: Any) -> str:
    return json.dumps(v) if not isinstance(v, str) else v


def load_grid(grid, source: str | None = None) -> dict[str, list]:
    """A grid (a mapping, or a YAML path) checked: known field names, each a non-empty list of
    distinct values. Values are checked by :func:`expand_grid` (they need the base configs)."""
    from ..documents import load_yaml

    if isinstance(grid, (str, os.PathLike)):
        source = source or str(grid)
        grid = load_yaml(grid, "sweep grid")
    source = source or "grid"
    if not isinstance(grid, dict) or not grid:
        raise InputError(f"{source}: the document: must be a non-empty mapping of field names to value lists "
                         "(e.g. plan.approach_distance: [0.06, 0.10])")
    out: dict[str, list] = {}
    classes: dict[str, set] = {}
    for name, values in grid.items():
        parts = check_name(name, source)
        if not isinstance(values, list):
            raise InputError(f"{source}: {name}: must be a list of values, got {_show(values)}")
        if not values:
            raise InputError(f"{source}: {name}: the value list is empty")
        seen = [json.dumps(v, sort_keys=True) for v in values]
        dup = next((v for v, s in zip(values, seen, strict=True) if seen.count(s) > 1), None)
        if dup is not None:
            raise InputError(f"{source}: {name}: value {_show(dup)} is listed twice")
        if parts[0] == "policy" and len(parts) == 4:
            classes.setdefault(parts[3], set()).add(parts[2])
        out[name] = values
    for fld, cs in classes.items():
        if "*" in cs and len(cs) > 1:
            raise InputError(f"{source}: policy.classes.*.{fld} and policy.classes.<class>.{fld} both set "
                             f"{fld}: sweep one or the other")
    return out


def expand_grid(grid: dict[str, list], base: Base, source: str = "grid") -> list[Point]:
    """Every point of the cartesian product (last field fastest), each validated, with its id."""
    names = list(grid)
    points = []
    for combo in itertools.product(*(grid[n] for n in names)):
        p = _apply(base, dict(zip(names, combo, strict=True)), source)
        p.id = point_id(p)
        points.append(p)
    return points


def point_id(p: Point) -> str:
    doc = json.dumps(p.identity(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


# --- shared scenes -----------------------------------------------------------------------
_SCENES: OrderedDict = OrderedDict()  # key -> (layout, cell model, scene, model copy, data copy)
_PERCEIVED: OrderedDict = OrderedDict()  # (id(rgb), kwargs) -> (rgb, DetectionResult before the policy)


def _scene_key(seed, cfg, cell) -> str:
    d = cfg.to_dict()
    for k in _PLANNING_ONLY:
        d.pop(k, None)
    for k in _ENGINE_ONLY_PHYSICS:
        d["physics"].pop(k)
    return json.dumps([int(seed), d, cell.to_dict()], sort_keys=True, default=str)


def _remember(cache: OrderedDict, key, value) -> None:
    cache[key] = value
    cache.move_to_end(key)
    while len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)


@contextlib.contextmanager
def shared_scenes():
    """Within the block, :func:`run_trial` reuses the settled scene and the perception of a
    trial seed it ran before with the same scene settings (trial config less the policy and the
    gripper force / speed, cell): the layout and the cell model come back as copies of what they
    were after settling (MuJoCo model and data included), the detections as a copy from before
    the grasp policy; the rendered scene itself is shared (read only).
    Not thread-safe (one trial at a time per process, as in a Ray worker)."""
    import mujoco  # noqa: F401  (the model / data copies below)

    from .. import pipeline
    from . import trial as trial_mod

    settled0, perceive0 = trial_mod.settled_scene, pipeline.perceive

    def settled(seed, cfg, cell, robot):
        key = _scene_key(seed, cfg, cell)
        hit = _SCENES.get(key)
        if hit is None:
            layout, cm, scene = settled0(seed, cfg, cell, robot)
            hit = (layout, cm, scene, copy.copy(cm.model), copy.copy(cm.data))
        _remember(_SCENES, key, hit)
        layout, cm, scene, model, data = hit
        # a trial moves the bodies (MuJoCo data), sets actuator gains (model) and writes the
        # poses back into the layout it renders again: each gets its own copies of those
        fresh = copy.copy(cm)
        fresh.model, fresh.data = copy.copy(model), copy.copy(data)
        fresh.layout, fresh.bodies = copy.deepcopy((layout, cm.bodies))
        return fresh.layout, fresh, scene

    def plain(v):  # a cache-key form of a perceive argument (None: not cacheable)
        if isinstance(v, (str, int, float, bool, type(None))):
            return v
        return v.model_dump_json() if isinstance(v, ConfigModel) else None

    def perceive(rgb, depth, camera, *args, **kwargs):
        keyed = {k: plain(v) for k, v in kwargs.items()}
        if (args or any(keyed[k] is None and v is not None for k, v in kwargs.items())
                or not any(hit[2].rgb is rgb for hit in _SCENES.values())):
            return perceive0(rgb, depth, camera, *args, **kwargs)  # not the first image of a kept scene
        key = (id(rgb), tuple(sorted(keyed.items())))
        hit = _PERCEIVED.get(key)
        if hit is None or hit[0] is not rgb:
            hit = (rgb, perceive0(rgb, depth, camera, **kwargs))
        _remember(_PERCEIVED, key, hit)
        return copy.deepcopy(hit[1])

    trial_mod.settled_scene, pipeline.perceive = settled, perceive
    try:
        yield
    finally:
        trial_mod.settled_scene, pipeline.perceive = settled0, perceive0


def clear_shared_scenes() -> None:
    _SCENES.clear()
    _PERCEIVED.clear()


_CELL_DIR: str | None = None


def _cell_file(cell_doc: dict) -> str:
    """A cell document written once per process (run_trial loads its cell from a file)."""
    global _CELL_DIR
    from ..fileio import atomic_write

    text = json.dumps(cell_doc, sort_keys=True)
    if _CELL_DIR is None or not Path(_CELL_DIR).is_dir():
        _CELL_DIR = tempfile.mkdtemp(prefix="sp_motion_sweep_cells_")
    path = Path(_CELL_DIR) / f"cell_{hashlib.sha256(text.encode()).hexdigest()[:16]}.yaml"
    if not path.is_file():
        atomic_write(path, text + "\n")  # JSON is YAML
    return str(path)


def sweep_trial(seed: int, trial_cfg, plan_cfg, cell_doc: dict | None) -> dict:
    """One trial of one point (``cell_doc``: the point's own cell, else ``trial_cfg.cell``), its
    ``TrialResult.to_dict()``; scenes and perception shared as in :func:`shared_scenes`."""
    from .trial import run_trial

    cfg = trial_cfg
    if cell_doc is not None:
        cfg = trial_cfg.model_copy(deep=True)
        cfg.cell = _cell_file(cell_doc)
    with shared_scenes():
        return run_trial(int(seed), cfg, plan_config=plan_cfg).to_dict()


def _sweep_task(seed, trial_cfg, plan_cfg, cell_doc):
    """:func:`sweep_trial` inside a Ray worker, single-threaded (workers share the CPUs)."""
    from .trials import _THREAD_VARS

    for var in _THREAD_VARS:
        os.environ[var] = "1"
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    return sweep_trial(seed, trial_cfg, plan_cfg, cell_doc)


# --- the folder --------------------------------------------------------------------------
def check_out_dir(out_dir, flag: str = "--out") -> Path:
    """Refuse, before any trial runs, a folder that cannot take the sweep files."""
    from ..fileio import check_output_folder

    return check_output_folder(out_dir, OUTPUTS, flag, "the sweep files", subfolder="points",
                               subfolder_what="the per-point results")


def _partial_dir(out: Path, p: Point) -> Path:
    return out / "points" / f"{p.id}.partial"


def load_finished(out: Path, points: list[Point]) -> None:
    """Fill ``point.trials`` from the point files and partial trial files in ``out``."""
    for p in points:
        done = out / "points" / f"{p.id}.json"
        if done.is_file():
            with contextlib.suppress(ValueError, OSError, KeyError, TypeError):
                doc = json.loads(done.read_text())
                if doc.get("schema") == POINT_SCHEMA and doc.get("id") == p.id:
                    p.trials.update({int(t["seed"]): t for t in doc["trials"]})
        part = _partial_dir(out, p)
        if part.is_dir():
            for f in part.glob("*.json"):
                with contextlib.suppress(ValueError, OSError, KeyError, TypeError):
                    t = json.loads(f.read_text())
                    if f.stem == str(t["seed"]):
                        p.trials.setdefault(int(t["seed"]), t)


def _save_trial(out: Path, p: Point, t: dict, seeds: list[int]) -> bool:
    """Keep one trial of ``p``; when ``p`` has every seed, its point file. True when complete."""
    from ..fileio import atomic_write, ensure_parent

    p.trials[int(t["seed"])] = t
    part = _partial_dir(out, p)
    if all(s in p.trials for s in seeds):
        doc = {"schema": POINT_SCHEMA, "id": p.id, "params": p.params, "config": p.identity(),
               "trials": [p.trials[s] for s in sorted(p.trials)]}
        path = ensure_parent(out / "points" / f"{p.id}.json")
        atomic_write(path, _json(doc))
        if part.is_dir():
            for f in part.glob("*.json"):
                f.unlink()
            with contextlib.suppress(OSError):
                part.rmdir()
        return True
    path = ensure_parent(part / f"{int(t['seed'])}.json")
    atomic_write(path, json.dumps(t) + "\n")
    return False


def _json(doc) -> str:
    return json.dumps(doc, indent=2) + "\n"


# --- running -----------------------------------------------------------------------------
def run_sweep(points: list[Point], n: int, seed: int, out_dir, *, workers: int = 1,
              ray_address: str | None = None, progress: bool = True) -> dict[str, Any]:
    """Run every missing trial of ``points`` (seeds ``seed`` .. ``seed + n - 1``), keeping each
    in ``out_dir`` as it arrives; returns ``{"ran": trials run now, "reused": trials found}``."""
    from .trials import _check_counts

    n, seed, workers = _check_counts(n, seed, workers)
    out = check_out_dir(out_dir)
    load_finished(out, points)
    seeds = list(range(seed, seed + n))
    reused = sum(s in p.trials for p in points for s in seeds)
    # a point complete from partial files alone gets its point file now
    for p in points:
        have = [s for s in seeds if s in p.trials]
        if len(have) == n and not (out / "points" / f"{p.id}.json").is_file():
            _save_trial(out, p, p.trials[have[-1]], seeds)
    todo = [(s, k) for s in seeds for k, p in enumerate(points) if s not in p.trials]  # seed-major
    bar = _Bar(len(points) * n, reused, progress)
    try:
        if not todo:
            return {"ran": 0, "reused": reused}
        if workers == 1 and ray_address is None:
            for s, k in todo:
                p = points[k]
                t = sweep_trial(s, p.trial, p.plan, _cell_doc(p))
                bar.update(t, _save_trial(out, p, t, seeds))
        else:
            _run_ray(todo, points, seeds, out, workers, ray_address, bar)
    finally:
        bar.close()
    return {"ran": len(todo), "reused": reused}


def _cell_doc(p: Point) -> dict | None:
    return p.cell.to_dict() if p.cell_changed else None


def _run_ray(todo, points, seeds, out, workers, address, bar) -> None:
    from .trials import _ray_init

    ray, owned = _ray_init(workers, address)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_sweep_task)
        refs_of = {}
        put: dict[int, tuple] = {}
        refs = []
        for s, k in todo:
            if k not in put:
                p = points[k]
                put[k] = (ray.put(p.trial), ray.put(p.plan), ray.put(_cell_doc(p)))
            ref = task.remote(s, *put[k])
            refs_of[ref] = k
            refs.append(ref)
        pending = refs
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    t = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = getattr(exc, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from None
                    raise
                p = points[refs_of[ref]]
                bar.update(t, _save_trial(out, p, t, seeds))
    finally:
        if owned:
            ray.shutdown()


class _Bar:
    """tqdm over every trial of the sweep (finished ones counted from the start)."""

    def __init__(self, total: int, initial: int, enabled: bool):
        self.bar, self.points = None, 0
        if enabled:
            import sys

            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, desc="sweep", unit="trial", file=sys.stderr,
                            dynamic_ncols=True)

    def update(self, trial: dict, point_done: bool) -> None:
        self.points += bool(point_done)
        if self.bar is not None:
            self.bar.set_postfix_str(f"{self.points} point(s) finished", refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --- results -----------------------------------------------------------------------------
def _result(d: dict):
    from .trial import TrialResult, TuberOutcome

    tubers = []
    for t in d["tubers"]:
        t = dict(t)
        t["shape_class"] = t.pop("class")
        tubers.append(TuberOutcome(**t))
    return TrialResult(d["seed"], d["engine"], tubers, d["cycle_time_s"], d["planning_ms"])


def point_summary(p: Point, seeds: list[int]) -> dict[str, Any]:
    """The sweep.json entry of a finished point."""
    from .trials import summarize

    results = [_result(p.trials[s]) for s in seeds]
    s = summarize(results)
    return {"id": p.id, "params": p.params, "n_trials": s["n_trials"], "n_tubers": s["n_tubers"],
            "success_rate": s["success_rate"], "ci95": s["success_ci95"], "placed_rate": s["placed_rate"],
            "by_class": s["by_class"], "failures": {k: v for k, v in s["failures"].items() if v},
            "mean_cycle_time_s": s["mean_cycle_time_s"],
            "median_planning_ms": round(statistics.median(r.planning_ms for r in results), 3)}


def best_index(rows: list[dict]) -> int:
    """Highest success rate, then shortest mean cycle time, then the first in grid order."""
    def key(i):
        r = rows[i]
        sr = r["success_rate"] if r["success_rate"] is not None else -1.0
        ct = r["mean_cycle_time_s"] if r["mean_cycle_time_s"] is not None else math.inf
        return (-sr, ct, i)

    return min(range(len(rows)), key=key)


def sweep_doc(grid: dict[str, list], points: list[Point], n: int, seed: int, base: Base) -> dict[str, Any]:
    from .trials import _config_dict

    seeds = list(range(seed, seed + n))
    rows = [point_summary(p, seeds) for p in points]
    return {"schema": SCHEMA, "grid": grid, "seed": seed, "trials": n,
            "base": {"trial": _config_dict(base.trial), "plan": _config_dict(base.plan),
                     "cell": getattr(base.cell, "_source", None) or base.trial.cell},
            "best": best_index(rows), "points": rows}


def sweep_csv(doc: dict[str, Any]) -> str:
    names = list(doc["grid"])
    classes = ("A", "B", "C", "unclassified")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["point", *names, "n_trials", "n_tubers", "success_rate", "ci95_low", "ci95_high",
                *(f"rate_{c}" for c in classes), "mean_cycle_time_s", "median_planning_ms", "id"])
    for i, r in enumerate(doc["points"]):
        ci = r["ci95"] or ["", ""]
        w.writerow([i, *(_show(r["params"][k]) for k in names), r["n_trials"], r["n_tubers"],
                    "" if r["success_rate"] is None else r["success_rate"], *ci,
                    *("" if r["by_class"][c]["rate"] is None else r["by_class"][c]["rate"] for c in classes),
                    r["mean_cycle_time_s"], r["median_planning_ms"], r["id"]])
    return buf.getvalue()


def heatmap_png(doc: dict[str, Any], fields: tuple[str, str] | None = None) -> bytes:
    """Success rate and mean cycle time over two swept fields (default: the first two; one
    field: a single row); other swept fields are held at the best point's values."""
    import numpy as np
    from matplotlib.figure import Figure

    from ..fileio import figure_bytes

    names = list(doc["grid"])
    fx, fy = fields or (names[0], names[1] if len(names) > 1 else None)
    best = doc["points"][doc["best"]]["params"]
    xs = doc["grid"][fx]
    ys = doc["grid"][fy] if fy else [None]
    succ = np.full((len(ys), len(xs)), np.nan)
    cyc = np.full_like(succ, np.nan)
    for r in doc["points"]:
        pr = r["params"]
        if any(pr[k] != best[k] for k in names if k not in (fx, fy)):
            continue
        i = ys.index(pr[fy]) if fy else 0
        j = xs.index(pr[fx])
        succ[i, j] = np.nan if r["success_rate"] is None else 100 * r["success_rate"]
        cyc[i, j] = np.nan if r["mean_cycle_time_s"] is None else r["mean_cycle_time_s"]
    fig = Figure(figsize=(11.0, 4.2), dpi=100)
    for k, (data, title, cmap, fmt) in enumerate(((succ, "success (% of visible tubers)", "viridis", "{:.0f}"),
                                                  (cyc, "mean cycle time per trial (s)", "magma_r", "{:.2f}"))):
        ax = fig.add_subplot(1, 2, k + 1)
        finite = data[np.isfinite(data)]
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        if k == 0:
            lo, hi = 0.0, 100.0
        im = ax.imshow(data, cmap=cmap, vmin=lo, vmax=hi if hi > lo else lo + 1, aspect="auto", origin="lower")
        for i in range(data.shape[0]):
            for j in range(data.shape[1]):
                v = data[i, j]
                r, g, b, _ = im.cmap(im.norm(v)) if np.isfinite(v) else (1, 1, 1, 1)
                ax.text(j, i, "-" if not np.isfinite(v) else fmt.format(v), ha="center", va="center",
                        color="white" if 0.299 * r + 0.587 * g + 0.114 * b < 0.5 else "black", fontsize=9)
        ax.set_xticks(range(len(xs)), [_show(v) for v in xs])
        ax.set_xlabel(fx)
        ax.set_yticks(range(len(ys)), [_show(v) for v in ys] if fy else [""])
        ax.set_ylabel(fy or "")
        ax.set_title(title, fontsize=10)
        fig.colorbar(im, ax=ax, shrink=0.85)
    rest = [k for k in names if k not in (fx, fy)]
    sub = f"; others at the best point ({', '.join(f'{k}={_show(best[k])}' for k in rest)})" if rest else ""
    fig.suptitle(f"sweep: {doc['trials']} trials per point from seed {doc['seed']}{sub}", fontsize=10)
    fig.tight_layout()
    return figure_bytes(fig, "png", metadata={"Software": None})


def _yaml(d: dict, header: list[str]) -> str:
    import yaml

    return "".join(f"# {h}\n" for h in header) + yaml.safe_dump(d, sort_keys=False, default_flow_style=None)


def best_files(doc: dict[str, Any], points: list[Point], out: Path) -> dict[str, str]:
    """The best point as config files: ``best.yaml`` (PlanConfig: ``plan --config``,
    ``pick-all --config``, ``trials --config``), ``best_trial.yaml`` (TrialConfig with the policy
    and physics: ``trials --trial-config``) and, when cell fields were swept, ``best_cell.yaml``
    (a cell: ``--cell`` of ``pick-all`` / ``trials``; best_trial.yaml names it)."""
    from .trial import trial_plan_config

    i = doc["best"]
    row, p = doc["points"][i], points[i]
    sr = "-" if row["success_rate"] is None else f"{100 * row['success_rate']:.1f} %"
    head = [f"sp-motion sweep best point {i} ({', '.join(f'{k}={_show(v)}' for k, v in row['params'].items())}): "
            f"success {sr} of {row['n_tubers']} visible tubers, mean cycle {row['mean_cycle_time_s']} s, "
            f"{doc['trials']} trials from seed {doc['seed']}"]
    plan = p.plan if p.plan is not None else trial_plan_config()
    files = {"best.yaml": _yaml(plan.to_dict(), [*head, "PlanConfig: plan / pick-all / trials --config"])}
    trial = p.trial.model_copy(deep=True)
    if p.cell_changed:
        cell_doc = p.cell.to_dict()
        files["best_cell.yaml"] = _yaml(cell_doc, [*head, "work cell: pick-all / trials --cell"])
        trial.cell = str((out / "best_cell.yaml").resolve())
    files["best_trial.yaml"] = _yaml(trial.to_dict(), [*head, "TrialConfig: trials --trial-config"])
    return files


def write_sweep(out_dir, grid: dict[str, list], points: list[Point], n: int, seed: int, base: Base,
                heatmap_fields: tuple[str, str] | None = None) -> tuple[dict[str, Any], list[Path]]:
    """sweep.json, sweep.csv, heatmap.png and the best_* config files, one atomic group (a stale
    best_cell.yaml of an earlier sweep is removed). Every point must be finished."""
    from ..fileio import atomic_files, ensure_parent

    out = Path(out_dir)
    doc = sweep_doc(grid, points, n, seed, base)
    texts = {"sweep.json": _json(doc), "sweep.csv": sweep_csv(doc), **best_files(doc, points, out)}
    png = heatmap_png(doc, heatmap_fields)
    ensure_parent(out / "sweep.json")
    written = []
    with atomic_files() as files:
        for name, text in texts.items():
            written.append(files.write(out / name, text))
        written.append(files.write(out / "heatmap.png", png))
    if "best_cell.yaml" not in texts and (out / "best_cell.yaml").is_file():
        (out / "best_cell.yaml").unlink()
    return doc, written
