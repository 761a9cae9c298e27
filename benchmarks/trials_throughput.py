"""Physics-trial throughput: trials per second in-process (1 worker) and on a local Ray with 2.

    .venv/bin/python benchmarks/trials_throughput.py [--n 8] [--seed 100000] [--small]
        [--sweep-points 3]

Runs the same ``n`` trials (:func:`sp_motion.sim.trials.run_trials`) with 1 worker (in this
process) and with 2 (Ray tasks on a local Ray started beforehand; its start-up is printed
apart), then a sweep of ``--sweep-points`` plan points over ``n // 2`` seeds
(:mod:`sp_motion.sim.sweep`: the points share each seed's settled scene and perception) with 1
and 2 workers. Prints trials/s for each beside the machine line; checks the results agree.
``--small``: one or two tubers, 320 x 240 images (the test size). Each Ray worker loads the
segmentation model once (a few seconds, inside the 2-worker times).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchinfo import machine_line  # noqa: E402


def _strip(d: dict) -> dict:
    d = dict(d)
    d.pop("planning_ms")
    return d


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=8, help="trials per run (default 8)")
    ap.add_argument("--seed", type=int, default=100000)
    ap.add_argument("--small", action="store_true", help="1-2 tubers, 320 x 240 images")
    ap.add_argument("--sweep-points", type=int, default=3, help="plan points of the sweep runs (0: no sweep)")
    args = ap.parse_args()

    import sp_motion.sim  # noqa: F401  (MUJOCO_GL before mujoco)
    from sp_motion.sim import sweep as sw
    from sp_motion.sim.trial import TrialConfig, run_trial
    from sp_motion.sim.trials import _ray_init, run_trials

    cfg = TrialConfig(n_tubers=[1, 2], width=320, height=240) if args.small else TrialConfig()
    run_trial(args.seed, cfg)  # warm-up: model loads, caches (not timed)
    rows = []

    t0 = time.perf_counter()
    one = run_trials(args.n, args.seed, cfg, workers=1, progress=False)
    rows.append(("trials", 1, args.n, time.perf_counter() - t0))
    t0 = time.perf_counter()
    ray, _ = _ray_init(2, None)
    ray_start = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        two = run_trials(args.n, args.seed, cfg, workers=2, progress=False)
        rows.append(("trials", 2, args.n, time.perf_counter() - t0))
        same = [_strip(a.to_dict()) for a in one] == [_strip(b.to_dict()) for b in two]

        sweep_same = None
        if args.sweep_points > 0:
            grid = sw.load_grid({"plan.approach_distance": [round(0.06 + 0.02 * k, 3)
                                                            for k in range(args.sweep_points)]})
            docs = []
            for workers in (1, 2):
                base = sw.Base(cfg)
                points = sw.expand_grid(grid, base)
                sw.clear_shared_scenes()
                with tempfile.TemporaryDirectory() as tmp:
                    m = max(1, args.n // 2)
                    t0 = time.perf_counter()
                    sw.run_sweep(points, m, args.seed, tmp, workers=workers, progress=False)
                    rows.append((f"sweep {len(points)} points x {m} seeds", workers, len(points) * m,
                                 time.perf_counter() - t0))
                    doc = sw.sweep_doc(grid, points, m, args.seed, base)
                    for p in doc["points"]:
                        p.pop("median_planning_ms")
                    docs.append(json.dumps(doc, sort_keys=True))
            sweep_same = docs[0] == docs[1]
    finally:
        ray.shutdown()

    print(machine_line(f"local Ray start {ray_start:.1f} s (not in the times)"))
    print(f"trial config: {'small (1-2 tubers, 320x240)' if args.small else 'default (3-6 tubers, 640x480)'}, "
          f"seeds {args.seed}..{args.seed + args.n - 1}")
    print(f"{'run':<28}{'workers':>8}{'trials':>8}{'wall s':>9}{'trials/s':>10}{'speed-up':>10}")
    base_rate = {}
    for name, w, n, wall in rows:
        rate = n / wall
        base_rate.setdefault(name, rate)
        print(f"{name:<28}{w:>8}{n:>8}{wall:>9.1f}{rate:>10.3f}{rate / base_rate[name]:>9.2f}x")
    print(f"results equal across worker counts: trials {same}"
          + ("" if sweep_same is None else f", sweep {sweep_same}"))
    return 0 if same and sweep_same is not False else 1


if __name__ == "__main__":
    raise SystemExit(main())
