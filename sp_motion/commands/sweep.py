"""`sp-motion sweep`: physics trials at every point of a parameter grid, on the same scenes.

Thin layer over :mod:`sp_motion.sim.sweep`: every input (counts, the output folder, the grid
names and every grid point against the config models, the trial / plan configs, each cell
variant's reach, the Ray address) is checked before the first trial runs; the trials run in
this process or as Ray tasks, each kept in ``DIR/points/`` as it arrives (a rerun resumes), then
``DIR/sweep.json``, ``sweep.csv``, ``heatmap.png``, ``best.yaml``, ``best_trial.yaml`` (and
``best_cell.yaml`` when cell fields are swept) are written as one group.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .trials import _abs_if_file, _cell_robot, _count


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grid", required=True, help="grid YAML: dotted field names -> value lists "
                   "(plan.<f>, policy.<f>, policy.classes.<class|*>.<f>, physics.<f>, cell.place.<f>)")
    p.add_argument("--trials", required=True, type=_count(1), help="trials per grid point (>= 1)")
    p.add_argument("--seed", required=True, type=_count(0), help="first trial seed; every point runs seed..seed+N-1")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_count(1), default=1,
                       help="parallel trials as Ray tasks on a local Ray with this many CPUs (default 1: in-process)")
    where.add_argument("--ray-address", default=None,
                       help="run the trials on an existing Ray cluster (host:port, ray://host:port or auto)")
    p.add_argument("--trial-config", default=None, help="base trial config YAML (sp_motion.sim.trial.TrialConfig)")
    p.add_argument("--config", default=None, help="base plan config YAML (PlanConfig; default: the sequence "
                   "planner's defaults)")
    p.add_argument("--heatmap", nargs=2, metavar=("X", "Y"), default=None,
                   help="the two swept fields of heatmap.png (default: the grid's first two)")
    p.add_argument("--out", required=True, type=Path, help="output folder (an earlier sweep there is resumed)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build(args: argparse.Namespace):
    """(grid, base, points) from the command line, every file read and every point checked."""
    from ..cell import load_cell
    from ..errors import InputError
    from ..plan import PlanConfig
    from ..robot import available_robots, load_robot
    from ..sim.sweep import Base, expand_grid, load_grid
    from ..sim.trial import TrialConfig

    grid = load_grid(args.grid)
    if args.heatmap is not None:
        for f in args.heatmap:
            if f not in grid:
                raise InputError(f"--heatmap {f}: not a field of {args.grid} ({', '.join(grid)})")
        if args.heatmap[0] == args.heatmap[1]:
            raise InputError("--heatmap: give two different fields")
    cfg = TrialConfig.from_yaml(args.trial_config) if args.trial_config else TrialConfig()
    if cfg.engine != "mujoco":
        raise InputError(f"{args.trial_config}: engine: {cfg.engine} is not implemented yet (sweeps run 'mujoco')")
    cfg.cell = _abs_if_file(cfg.cell)
    cfg.robot = _abs_if_file(cfg.robot)
    cell = load_cell(cfg.cell)
    if cell.robot not in available_robots():
        cell.robot = _cell_robot(cell, available_robots())  # a point's own cell file lies elsewhere
    plan = PlanConfig.from_yaml(args.config) if args.config else None
    base = Base(cfg, plan, cell)
    points = expand_grid(grid, base, str(args.grid))
    robot = load_robot(cfg.robot)
    checked = set()
    for p in points:  # every cell variant's drop points reachable (one line naming the point)
        key = p.cell.model_dump_json()
        if key in checked:
            continue
        checked.add(key)
        try:
            p.cell.check_reach(robot)
        except InputError as exc:
            where = ", ".join(f"{k}={v}" for k, v in p.params.items() if k.startswith("cell."))
            raise type(exc)(f"{args.grid}: point {where}: {exc}") from None
    return grid, base, points


def run(args: argparse.Namespace) -> int:
    from ..sim.sweep import check_out_dir, run_sweep, write_sweep
    from ..sim.trials import check_ray_address, where_it_runs

    out = check_out_dir(args.out)
    grid, base, points = build(args)
    if args.ray_address is not None:
        check_ray_address(args.ray_address)
    where = where_it_runs(args.workers, args.ray_address)
    print(f"sweep: {len(points)} point(s) x {args.trials} trial(s) from seed {args.seed} "
          f"({' x '.join(f'{k} [{len(v)}]' for k, v in grid.items())}), {where}", flush=True)
    stats = run_sweep(points, args.trials, args.seed, out, workers=args.workers, ray_address=args.ray_address,
                      progress=not args.no_progress)
    doc, written = write_sweep(out, grid, points, args.trials, args.seed, base,
                               tuple(args.heatmap) if args.heatmap else None)
    best = doc["points"][doc["best"]]
    rate = "-" if best["success_rate"] is None else f"{100 * best['success_rate']:.1f} %"
    params = ", ".join(f"{k}={v}" for k, v in best["params"].items())
    print(f"{stats['ran']} trial(s) run, {stats['reused']} reused from {out / 'points'}")
    print(f"best: point {doc['best']} ({params}): success {rate} of {best['n_tubers']} visible tubers, "
          f"mean cycle {best['mean_cycle_time_s']} s")
    names = [p.name for p in written]
    cell = f" --cell {out / 'best_cell.yaml'}" if "best_cell.yaml" in names else ""
    print(f"wrote {', '.join(str(out / n) for n in names)}")
    print(f"use: sp-motion trials --config {out / 'best.yaml'} --trial-config {out / 'best_trial.yaml'}{cell} ...")
    return 0
