"""How far a carried tuber turns in the fingers (pitch about the closing axis) in the physics trials.

    .venv/bin/python benchmarks/carried_pitch.py [--seeds 0:40]

The planner carries a picked tuber as a rigid body in the tool frame. In MuJoCo the two pads hold
it at two small contacts, and a tuber held off its centre of mass turns about the line between
them. For every executed pick of trial seeds START..STOP-1 (``run_trial``, default
``TrialConfig``), the tuber's long axis (its mesh's principal axis, posed by the logged body
orientations, ``Execution.orientations``) is compared with where it pointed 0.3 s after the
fingers closed: the largest change of its elevation (degrees above the horizontal; the tool points
down, so this is the pitch in the fingers) from the end of the lift to the release, grouped by
the grasp's slide along the tuber (``PlanConfig.slide_offsets_m``). Tuning seeds only.

Measured on trial seeds 0-39 (161 executed picks; AMD EPYC, 2 cores): median 2.6°, p90 17.8°,
max 68°; grasps at the middle seen (131) median 2.2°, p90 5.5°; grasps slid 5-6 cm (15) median
17.8°, p90 38°. Most of it comes after the lift (at the lift's end p90 4°, at the release 13°).
3 of the 5 collided tubers had turned 28° or more.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchinfo import machine_line  # noqa: E402

BANDS = ((0.0, 0.001, "middle (no slide)"), (0.001, 0.03, "slid < 3 cm"), (0.03, 0.05, "slid 3-5 cm"),
         (0.05, 1.0, "slid >= 5 cm"))


def _elevation(quat: np.ndarray, axis_body: np.ndarray) -> float:
    """Elevation (degrees) above the horizontal of a body axis, the body at quaternion (w, x, y, z)."""
    import pinocchio as pin

    w, x, y, z = quat
    a = pin.Quaternion(w, x, y, z).toRotationMatrix() @ axis_body
    return float(np.degrees(np.arcsin(np.clip(a[2], -1.0, 1.0))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0:40", help="trial seeds START:STOP (tuning seeds)")
    a = ap.parse_args(argv)
    lo, hi = (int(v) for v in a.seeds.split(":"))

    from sp_motion.sim.trial import TrialConfig, run_trial

    rows = []  # (seed, tuber id, status, reason, |slide| m, pitch deg at lift end, max pitch deg to release)
    for seed in range(lo, hi):
        r = run_trial(seed, TrialConfig(), keep_artifacts=True)
        ex, cm = r.artifacts.execution, r.artifacts.cell_model
        axes = {}
        for k, b in enumerate(cm.bodies):
            mesh = getattr(getattr(b, "ref", None), "mesh", None)
            if mesh is not None:
                V = mesh.vertices - mesh.vertices.mean(axis=0)
                axes[k] = np.linalg.eigh(V.T @ V)[1][:, 2]
        outcome = {t.id: (t.status, t.reason) for t in r.tubers}
        for w in r.artifacts.windows:
            if w.kind != "pick" or w.k not in axes:
                continue
            i0, i1, i2 = ex.index(w.t_close + 0.3), ex.index(w.t_lift), ex.index(w.t_release)
            if i2 <= i1:
                continue
            e0 = _elevation(ex.orientations[i0, w.k], axes[w.k])
            turn = [abs(_elevation(ex.orientations[i, w.k], axes[w.k]) - e0) for i in range(i1, i2 + 1)]
            status, reason = outcome.get(w.gid, ("?", ""))
            rows.append((seed, w.gid, status, reason, abs(float(getattr(w.rec.plan.candidate, "slide", 0.0))),
                         turn[0], max(turn)))
    print(f"# carried tubers' pitch in the fingers: trial seeds {lo}..{hi - 1}, {len(rows)} executed picks\n")
    print(machine_line() + "\n")
    print("| grasp | picks | pitch at the lift's end: median / p90 (°) "
          "| largest to the release: median / p90 / max (°) | over 15° | collided |")
    print("|---|---|---|---|---|---|")
    for b0, b1, name in ((0.0, 1.0, "all"),) + BANDS:
        sel = [r for r in rows if b0 <= r[4] < b1]
        if not sel:
            continue
        at_lift, worst = np.array([r[5] for r in sel]), np.array([r[6] for r in sel])
        print(f"| {name} | {len(sel)} | {np.median(at_lift):.1f} / {np.percentile(at_lift, 90):.1f} | "
              f"{np.median(worst):.1f} / {np.percentile(worst, 90):.1f} / {worst.max():.0f} | "
              f"{int(np.sum(worst > 15))} | {sum(r[3] == 'collision' for r in sel)} |")
    collided = [f"{r[0]}/{r[1]}: {r[6]:.0f}°" for r in rows if r[3] == "collision"]
    print(f"\ncollided picks (seed/tuber: largest pitch): {', '.join(collided) or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
