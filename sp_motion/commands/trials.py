"""`sp-motion trials`: closed-loop pick trials in physics, success by shape class.

Thin layer over :mod:`sp_motion.sim.trials`: every input is checked (cheapest first) before the
first trial runs, the trials run in this process or as Ray tasks (``--workers``,
``--ray-address``), then ``DIR/trials.json``, ``DIR/summary.json``, ``DIR/success_by_class.png``
and ``DIR/failures/<seed>_<id>.html`` are written as one group and a per-class table is printed.
Nothing is written (not even ``DIR``) when an input is bad or a trial raises.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def _count(lo: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    return parse


def _force(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a force in newtons, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite force >= 0 N, got {text}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..sim.trial import ENGINES

    p.add_argument("--n", required=True, type=_count(1), help="number of trials (>= 1)")
    p.add_argument("--seed", required=True, type=_count(0), help="first trial seed; trial i uses seed + i")
    p.add_argument("--robot", default=None,
                   help="robot name or YAML (default: the trial config's, or the cell's robot with --cell)")
    p.add_argument("--cell", default=None, help="work cell: bundled name or cell YAML (default <robot>_bed)")
    p.add_argument("--engine", choices=ENGINES, default=None, help="execution engine (default mujoco)")
    p.add_argument("--workers", type=_count(1), default=1,
                   help="parallel trials as Ray tasks on a local Ray with this many CPUs (default 1: in-process)")
    p.add_argument("--ray-address", default=None,
                   help="join an existing Ray cluster (host:port, ray://host:port or auto) instead")
    p.add_argument("--gripper-force", type=_force, default=None,
                   help="grasp force per finger in N for every class (overrides the trial config's)")
    p.add_argument("--config", default=None,
                   help="plan config YAML (sp_motion.PlanConfig fields; default: the sequence planner's "
                        "with finger_soil_depth 0, as the simulated soil is rigid)")
    p.add_argument("--trial-config", default=None, help="trial config YAML (sp_motion.sim.trial.TrialConfig)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--no-replays", action="store_true", help="skip the failures/*.html meshcat replays")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _abs_if_file(ref: str) -> str:
    """A reference that names an existing file, made absolute (Ray workers may run elsewhere)."""
    path = Path(ref).expanduser()
    return str(path.resolve()) if path.is_file() else ref


def _cell_robot(cell, bundled) -> str:
    """The cell's robot reference as run_trial can load it anywhere (a relative YAML path is
    relative to the cell file, as in :meth:`WorkCell.load_robot`)."""
    ref = cell.robot
    if ref in bundled:
        return ref
    path = Path(ref).expanduser()
    if not path.is_absolute() and cell.source and Path(cell.source).is_file():
        cand = Path(cell.source).parent / path
        if cand.is_file():
            return str(cand.resolve())
    return _abs_if_file(ref)


def build_config(args: argparse.Namespace):
    """(TrialConfig, PlanConfig | None) from the command line, every file read and checked."""
    from ..cell import load_cell
    from ..plan import PlanConfig
    from ..robot import available_robots, load_robot
    from ..sim.model import check_robot
    from ..sim.trial import TrialConfig

    cfg = TrialConfig.from_yaml(args.trial_config) if args.trial_config else TrialConfig()
    if args.engine is not None:
        cfg.engine = args.engine
    plan_config = PlanConfig.from_yaml(args.config) if args.config else None
    if args.cell is not None:
        cell = load_cell(args.cell)
        cfg.cell = _abs_if_file(args.cell)
        if args.robot is not None:
            cfg.robot = _abs_if_file(args.robot)
        else:
            cfg.robot = _cell_robot(cell, available_robots())
    else:
        if args.robot is not None:
            cfg.robot = _abs_if_file(args.robot)
            name = load_robot(cfg.robot).name
            cfg.cell = f"{name}_bed"
        cfg.cell = _abs_if_file(cfg.cell)
        cell = load_cell(cfg.cell)
    robot = load_robot(cfg.robot)
    check_robot(robot)  # the physics cell is an FR3: refuse another arm before anything runs
    cell.check_reach(robot)  # a crate out of reach: one line naming the cell file
    if args.gripper_force is not None:
        cfg.physics.gripper_force = args.gripper_force
        for c in cfg.policy.classes.values():
            c.force = None  # the per-class forces would override it
    return cfg, plan_config


def run(args: argparse.Namespace) -> int:
    from ..sim.trials import (
        check_out_dir,
        check_ray_address,
        class_table,
        run_trials,
        summarize,
        where_it_runs,
        write_trials,
    )

    out = check_out_dir(args.out)
    cfg, plan_config = build_config(args)
    if args.ray_address is not None:
        check_ray_address(args.ray_address)
    where = where_it_runs(args.workers, args.ray_address)
    print(f"{args.n} trial(s) from seed {args.seed}: robot {cfg.robot}, cell {cfg.cell}, engine {cfg.engine}, "
          f"gripper {cfg.physics.gripper_force:g} N, {where}", flush=True)
    results = run_trials(args.n, args.seed, cfg, plan_config=plan_config, workers=args.workers,
                         ray_address=args.ray_address, progress=not args.no_progress,
                         replays=not args.no_replays)
    summary = summarize(results)
    config = {"trial": cfg, "plan": plan_config, "seed": args.seed, "n": args.n}
    written = write_trials(out, results, summary, config=config)
    print(class_table(summary))
    n_replays = sum(p.suffix == ".html" for p in written)
    print(f"wrote {out / 'trials.json'}, {out / 'summary.json'}, {out / 'success_by_class.png'}"
          + (f", {n_replays} failure replay(s) in {out / 'failures'}" if n_replays else ""))
    return 0
