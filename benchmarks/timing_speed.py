"""Speed and quality of sp_motion.timing.time_path (toppra, seidel, ParametrizeConstAccel).

Prints a table: case, waypoints N, gridpoints (requested -> used), wall ms median / p95 per
call and the median process CPU ms (less sensitive to other jobs on a shared machine),
max |qd|/limit and |qdd|/limit at 1 kHz, and duration relative to a reference:
  * straight lines: the analytic time-optimal trapezoid (with the same safety factor);
  * curved paths: the same path timed with 2000 gridpoints.
Also the cost of 1 kHz validation. Limits: the FR3 datasheet limits from robots/fr3.yaml.

    .venv/bin/python benchmarks/timing_speed.py [--repeats 40]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from sp_motion.limits import JointLimits
from sp_motion.timing import straight_line_duration, time_path
from sp_motion.trajectory import Trajectory
from sp_motion.validate import validate_trajectory


def cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def fr3_limits() -> JointLimits:
    try:
        from sp_motion import load_robot

        return load_robot("fr3").limits
    except Exception:  # robot models unavailable: FR3 datasheet values
        return JointLimits([-2.74, -1.78, -2.90, -3.04, -2.81, 0.54, -3.02],
                           [2.74, 1.78, 2.90, -0.15, 2.81, 4.52, 3.02],
                           [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26],
                           [10.0] * 7, [5000.0] * 7)


def random_q(rng, lim, margin=0.15):
    span = lim.q_max - lim.q_min
    return rng.uniform(lim.q_min + margin * span, lim.q_max - margin * span)


def smooth_path(rng, lim, n):
    """A smooth joint curve through n waypoints (like IK along a Cartesian line, but curvier)."""
    q0, q1 = random_q(rng, lim), random_q(rng, lim)
    q1 = q0 + 0.3 * (q1 - q0)
    tau = np.linspace(0.0, 1.0, n)[:, None]
    bend = 0.05 * (lim.q_max - lim.q_min) * rng.uniform(-1, 1, lim.nq)
    return q0 + tau * (q1 - q0) + bend * np.sin(np.pi * tau)


def ratios(piece, lim):
    t = np.append(np.arange(0.0, piece.duration, 1e-3), piece.duration)
    _, qd, qdd = piece.sample(t)
    return float(np.max(np.abs(qd) / lim.qd_max)), float(np.max(np.abs(qdd) / lim.qdd_max))


def bench(paths, lim, gridpoints, reference):
    times, cpu, rv, ra, rel, used = [], [], [], [], [], []
    for wp in paths:
        time_path(wp, lim, gridpoints=gridpoints)  # warm (constraint cache)
        t0, c0 = time.perf_counter(), time.process_time()
        piece = time_path(wp, lim, gridpoints=gridpoints)
        cpu.append(time.process_time() - c0)
        times.append(time.perf_counter() - t0)
        a, b = ratios(piece, lim)
        rv.append(a)
        ra.append(b)
        rel.append(piece.duration / reference(wp))
        used.append(len(piece.gridpoints))
    return (np.median(times) * 1e3, np.percentile(times, 95) * 1e3, max(rv), max(ra),
            np.max(np.abs(np.array(rel) - 1.0)), int(np.median(used)), np.median(cpu) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=40, help="random paths per row")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    lim = fr3_limits()
    time_path(np.array([random_q(rng, lim), random_q(rng, lim)]), lim)  # import toppra once

    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; "
          f"python {platform.python_version()}; limits: FR3; safety 0.98")
    head = (f"{'case':<16}{'N':>4}{'grid':>6}{'used':>6}{'ms med':>9}{'ms p95':>9}{'cpu med':>9}"
            f"{'qd/lim':>8}{'qdd/lim':>9}  {'|T/Tref-1| max':>15}  reference")
    print(head)
    print("-" * len(head))

    lines = [np.array([random_q(rng, lim), random_q(rng, lim)]) for _ in range(args.repeats)]
    analytic = lambda wp: straight_line_duration(wp[0], wp[1], lim, safety=0.98)  # noqa: E731
    for grid in (None, 30, 100):
        r = bench(lines, lim, grid, analytic)
        print(f"{'straight line':<16}{2:>4}{str(grid or 'auto'):>6}{r[5]:>6}{r[0]:>9.2f}{r[1]:>9.2f}"
              f"{r[6]:>9.2f}{r[2]:>8.3f}{r[3]:>9.3f}  {r[4]:>15.2e}  analytic trapezoid")

    for n in (5, 10, 20, 50):
        paths = [smooth_path(rng, lim, n) for _ in range(max(10, args.repeats // 2))]
        ref_cache = {id(wp): time_path(wp, lim, gridpoints=2000).duration for wp in paths}
        ref = lambda wp: ref_cache[id(wp)]  # noqa: E731
        for grid in (None, 100, 300):
            r = bench(paths, lim, grid, ref)
            print(f"{'smooth curve':<16}{n:>4}{str(grid or 'auto'):>6}{r[5]:>6}{r[0]:>9.2f}"
                  f"{r[1]:>9.2f}{r[6]:>9.2f}{r[2]:>8.3f}{r[3]:>9.3f}  {r[4]:>15.2e}  toppra, 2000 gridpoints")

    # validation of a 3-piece plan at 1 kHz
    pieces = [(f"p{k}", time_path(smooth_path(rng, lim, 10), lim)) for k in range(3)]
    # chain them: re-time each piece from the previous end
    q = pieces[0][1].q_end
    chained = [pieces[0]]
    for name, p in pieces[1:]:
        wp = p.waypoints - p.waypoints[0] + q
        wp = np.clip(wp, lim.q_min, lim.q_max)
        chained.append((name, time_path(wp, lim)))
        q = chained[-1][1].q_end
    traj = Trajectory.from_pieces(chained)
    ts = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        validate_trajectory(traj, lim)
        ts.append(time.perf_counter() - t0)
    print(f"\nvalidate_trajectory at 1 kHz, {traj.duration:.2f} s plan "
          f"({int(np.ceil(traj.duration * 1e3)) + 1} samples x {lim.nq} joints): "
          f"median {np.median(ts) * 1e3:.2f} ms, p95 {np.percentile(ts, 95) * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
