"""Cycle timing of the 1 kHz libfranka stream against franky-sim, and fault detection latency.

Streams a 10 s FR3 joint plan (rest-to-rest moves of all joints) through FrankaDriver to a
franky-sim started on a free loopback address, and prints the cycle period statistics (wall
time between consecutive robot states), missed cycles, tracking and final errors and the max
commanded jerk. Then kills / freezes the simulator mid-stream a few times and prints how long
the driver took to raise its typed error.

    .venv/bin/python benchmarks/stream_timing.py [--runs 1] [--faults 3]

Note: franky-sim's 1 kHz loop is Python; on a loaded machine it runs slower than real time and
stalls (the numbers then describe the simulator as much as the driver). The load average is
printed with the machine.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "benchmarks"))

from franky_sim_server import FrankySim, joint_plan_dict, write_json  # noqa: E402
from plan_latency import machine  # noqa: E402  (CPU model, cores, load average)

from sp_motion.drivers import ExecutionOptions, FrankaDriver  # noqa: E402
from sp_motion.drivers.franka_worker import C_CYCLE  # noqa: E402
from sp_motion.errors import RobotConnectionError  # noqa: E402


def ten_second_plan(q0: np.ndarray, tmp: Path) -> Path:
    amp = np.array([0.5, 0.3, 0.4, 0.4, 0.5, 0.4, 0.6])
    pts = [q0]
    for k in range(12):
        pts.append(q0 + amp * (0.5 if k % 2 == 0 else -0.5) * (1 - 0.05 * k))
    pts.append(q0)
    d = joint_plan_dict(pts, velocity_scaling=0.3, names=[f"move{i}" for i in range(len(pts) - 1)])
    return write_json(d, tmp / "ten_seconds.json")


def bare_loop(host: str, q_cmd: np.ndarray) -> np.ndarray:
    """Baseline: the same commands through a bare pylibfranka loop in this process (no checks,
    no helper process, no log); returns the wall periods (ms)."""
    import pylibfranka as pf

    robot = pf.Robot(host, pf.RealtimeConfig.kIgnore)
    ctl = robot.start_joint_position_control(pf.ControllerMode.JointImpedance)
    stamps, i = [], 0
    while True:
        _, period = ctl.readOnce()
        stamps.append(time.perf_counter())
        i = min(i + int(round(period.to_sec() * 1e3)), len(q_cmd) - 1)
        cmd = pf.JointPositions(list(q_cmd[i]))
        cmd.motion_finished = i == len(q_cmd) - 1
        ctl.writeOnce(cmd)
        if cmd.motion_finished:
            break
    del ctl, robot
    return np.diff(stamps) * 1e3


def timing_run(tmp: Path, watchdog: float):
    with FrankySim() as sim:
        with FrankaDriver(sim.host, gripper=False) as d:
            path = ten_second_plan(d.state().q, tmp)
            program = d.prepare(path)
        base = bare_loop(sim.host, program.q)
        time.sleep(1.0)     # let the simulated arm settle back at the start
        with FrankaDriver(sim.host, gripper=False) as d:
            t0 = time.perf_counter()
            rep = d.execute(path, ExecutionOptions(watchdog_timeout=watchdog, max_tracking_error=0.5, settle_time=0.2,
                                                   start_tolerance=0.01, log_path=str(tmp / "stream.csv")))
            wall = time.perf_counter() - t0
    periods = np.diff(rep.log[:, 0]) * 1e3
    return rep, periods, wall, base


def fault_latency(tmp: Path, how: str) -> tuple[float, str]:
    with FrankySim() as sim, FrankaDriver(sim.host, gripper=False) as d:
        q0 = d.state().q
        path = write_json(joint_plan_dict([q0, q0 + 0.3, q0], velocity_scaling=0.3), tmp / "f.json")
        at = {}

        def interrupt():
            while d._ctrl is not None and d._ctrl[C_CYCLE] < 300:
                time.sleep(0.0005)
            at["t"] = time.monotonic()
            os.killpg(sim.proc.pid, signal.SIGKILL if how == "kill" else signal.SIGSTOP)

        th = threading.Thread(target=interrupt, daemon=True)
        th.start()
        try:
            d.execute(path, ExecutionOptions())
            return float("nan"), "no error"
        except RobotConnectionError as exc:
            return time.monotonic() - at.get("t", np.nan), type(exc).__name__
        finally:
            th.join(1.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--faults", type=int, default=3)
    ap.add_argument("--watchdog", type=float, default=1.0,
                    help="watchdog for the timing runs (s; lenient so a stall shows up in the statistics)")
    a = ap.parse_args()
    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        print("\n10 s FR3 joint plan streamed at 1 kHz to franky-sim (FrankaDriver, JointImpedance)")
        print("(bare = the same commands through a bare pylibfranka loop, same simulator, same run)")
        print(f"{'run':>3} {'loop':>7} {'cycles':>7} {'wall s':>7} {'mean ms':>8} {'p50 ms':>7} "
              f"{'p99 ms':>7} {'max ms':>7} {'>2 ms %':>8} {'missed':>6} {'track max mrad':>14} "
              f"{'final mrad':>10} {'jerk max':>9}")
        for r in range(a.runs):
            rep, per, wall, base = timing_run(tmp, a.watchdog)
            print(f"{r:>3} {'bare':>7} {len(base) + 1:>7} {base.sum() / 1e3:>7.2f} {base.mean():>8.3f} "
                  f"{np.median(base):>7.3f} {np.percentile(base, 99):>7.3f} {base.max():>7.1f} "
                  f"{100 * np.mean(base > 2.0):>8.2f} {'':>6} {'':>14} {'':>10} {'':>9}")
            print(f"{r:>3} {'driver':>7} {rep.n_cycles:>7} {wall:>7.2f} {per.mean():>8.3f} "
                  f"{np.median(per):>7.3f} {np.percentile(per, 99):>7.3f} {per.max():>7.1f} "
                  f"{100 * np.mean(per > 2.0):>8.2f} {rep.missed_cycles:>6} {rep.max_tracking_error * 1e3:>14.1f} "
                  f"{rep.final_error_max * 1e3:>10.2f} {np.max(rep.max_sent_jerk):>9.0f}")
            print(f"    commanded duration {rep.commanded_duration:.3f} s (plan + {rep.smoothing_window * 1e3:.0f} ms "
                  f"filter per piece), jerk = max sent (rad/s³)")
        if a.faults:
            print("\nfault detection latency (default watchdog 50 ms; simulator interrupted after 300 cycles)")
            print(f"{'fault':>8} {'try':>3} {'latency ms':>10}  error")
            for how in ("kill", "freeze"):
                for k in range(a.faults):
                    lat, kind = fault_latency(tmp, how)
                    print(f"{how:>8} {k:>3} {lat * 1e3:>10.1f}  {kind}")


if __name__ == "__main__":
    main()
