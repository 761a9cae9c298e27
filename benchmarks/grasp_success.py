"""Grasp success in physics by shape class, against seed 000's Table 5 (field averages).

    .venv/bin/python benchmarks/grasp_success.py --n 30 --seed 100000 [--workers 2]
        [--friction-scale 1.0] [--max-width 0.07|none] [--json OUT.json]

Runs ``n`` closed-loop trials (:mod:`sp_motion.sim.trial`: settled scene, rendered camera, the
shipped SPECNet, plan_sequence, MuJoCo execution) and prints the machine, the success table with
Wilson 95 % intervals beside the seed's numbers, the failure reasons, the MuJoCo engine's
real-time factor (simulated seconds per wall second of execution) and the seconds per trial.
Tuning used trial seeds below 10000 only; report seeds from 100000 up.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchinfo import machine_line  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=100000)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--friction-scale", type=float, default=1.0)
    ap.add_argument("--max-width", default="0.07", help="widest tuber sampled (m), or 'none' for the full range")
    ap.add_argument("--json", type=Path, help="also write the summary and per-trial results here")
    args = ap.parse_args()

    from sp_motion.sim.model import PhysicsConfig
    from sp_motion.sim.trial import TrialConfig
    from sp_motion.sim.trials import class_table, run_trials, summarize

    mw = None if args.max_width.lower() == "none" else float(args.max_width)
    cfg = TrialConfig(physics=PhysicsConfig(friction_scale=args.friction_scale), max_tuber_width=mw)
    t0 = time.perf_counter()
    results = run_trials(args.n, args.seed, cfg, workers=args.workers, progress=False)
    wall = time.perf_counter() - t0
    s = summarize(results)
    sim_s = sum(r.cycle_time_s for r in results)
    ex_s = sum(r.timing_s.get("execution_s", 0.0) for r in results)
    stage = {k: sum(r.timing_s.get(k, 0.0) for r in results) / len(results)
             for k in ("scene_s", "perception_s", "planning_s", "execution_s")}

    print(machine_line(f"workers {args.workers}"))
    print(f"trials {s['n_trials']} (seeds {args.seed}..{args.seed + args.n - 1}), visible tubers {s['n_tubers']}, "
          f"friction x{args.friction_scale}, max tuber width {mw if mw else 'unlimited'}")
    print(class_table(s))
    print(f"placed rate {100 * s['placed_rate']:.1f} %, mean cycle {s['mean_cycle_time_s']:.1f} s")
    print(f"MuJoCo engine real-time factor {sim_s / ex_s:.2f} (simulated {sim_s:.0f} s in {ex_s:.0f} s of stepping)"
          if ex_s else "no execution ran")
    print(f"seconds per trial {wall / len(results):.1f} (wall {wall:.0f} s); per-stage mean s: "
          + ", ".join(f"{k[:-2]} {v:.2f}" for k, v in stage.items()))
    if args.json:
        args.json.write_text(json.dumps({"summary": s, "trials": [r.to_dict() for r in results]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
