"""How well one straight capsule bounds a bent tuber, against two capsules and against the hull of
three (``perception.obstacles.fit_bent_body``: what ``tuber_obstacle(shape="auto")`` builds for
a bent tuber, the sequence's default body).

On the physics trials' settled scenes (``sp_motion.sim.trial.settled_scene``, the trials'
perception with ``detect_method="centroid-thickest"``), every detection whose centroid lies off
its outline (a bent tuber: ``Detection.method == "thickest"``) gets its deprojected points
fitted (the soil plane of the frame) as one capsule (``fit_capsule``), as two (the points split
at their median along the tuber's axis) and as the hull of three. Each is compared with the
tuber's ground-truth mesh in the physics (its vertices above the soil, posed by MuJoCo): volume
(cm³), the fraction of those vertices inside, and the body's top against the mesh's. On trial
seeds 40-119 (17 bent tubers; AMD EPYC, 2 cores) the one capsule of a 45-50 mm wide bent tuber
has a radius of 62-86 mm (it grows by the bend's sagitta), its top 35-60 mm above the mesh's,
and blocks the picks of its neighbours; two capsules take a median 0.36 of its volume and hold
as many of the real vertices (median 0.90 against 0.88); the hull of three takes 0.4, holds
0.97 (lowest 0.80), and its top is a median 15 mm (at most 42 mm) above the mesh's. None holds
all of every bent tuber: the camera does not see its underside.

Run: ``.venv/bin/python benchmarks/bent_tuber_bodies.py [--seeds 40:120]``.
"""

from __future__ import annotations

import argparse

import numpy as np
from benchinfo import machine_line  # noqa: E402  (benchmarks/ is on sys.path)


def _inside(P: np.ndarray, c, a, length: float, r: float) -> np.ndarray:
    Q = P - c
    s = np.clip(Q @ a, -length / 2, length / 2)
    return np.linalg.norm(Q - s[:, None] * a, axis=1) <= r


def _volume(length: float, r: float) -> float:
    return float(np.pi * r * r * length + 4.0 / 3.0 * np.pi * r ** 3)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="40:120", help="trial seeds as START:STOP (tuning seeds only)")
    a = ap.parse_args(argv)
    lo, hi = (int(x) for x in a.seeds.split(":"))

    from perception.camera import Camera
    from perception.obstacles import Obstacle, fit_bent_body, fit_capsule, fit_soil_plane, tuber_points
    from sp_motion.cell import load_cell
    from sp_motion.pipeline import perceive
    from sp_motion.robot import load_robot
    from sp_motion.sim.trial import TrialConfig, match_detections, settled_scene

    cfg = TrialConfig(detect_method="centroid-thickest")
    cell, robot = load_cell(cfg.cell), load_robot(cfg.robot)
    rows = []
    print("| seed | detection | gt tuber | one capsule: r mm, cm³, vertices inside, top mm | two capsules: r mm, "
          "cm³, inside | their hull (shape=auto): cm³, inside, top mm | mesh top mm |")
    print("|---|---|---|---|---|---|---|")
    for seed in range(lo, hi):
        _, cm, scene = settled_scene(seed, cfg, cell, robot)
        camera = Camera.from_dict(scene.camera)
        result = perceive(scene.rgb, scene.depth_m, camera, config=cfg.detect, method=cfg.detect_method)
        bent = [i for i, d in enumerate(result.detections) if d.method == "thickest"]
        if not bent:
            continue
        plane = fit_soil_plane(result, scene.depth_m)
        to_gt = match_detections(result, scene.instance)
        meshes = {}
        for b in cm.tubers():
            R, p = cm.data.xmat[b.body_id].reshape(3, 3), cm.data.xpos[b.body_id]
            V = b.ref.mesh.vertices @ R.T + p
            meshes[b.tuber_id] = V[V[:, 2] > 0.002]  # above the soil (below it is the ground)
        for i in bent:
            d = result.detections[i]
            gt = meshes.get(to_gt.get(i))
            if gt is None or not len(gt):
                continue
            P = tuber_points(d, camera, scene.depth_m)
            c, ax, length, r = fit_capsule(P, axis=d.axis_base, width=d.width_m, plane=plane)
            one = (r, _volume(length, r), float(_inside(gt, c, ax, length, r).mean()))
            s = (P - P.mean(axis=0)) @ ax
            parts = [fit_capsule(P[sel], width=d.width_m, plane=plane) for sel in (s <= np.median(s), s > np.median(s))]
            held = np.zeros(len(gt), dtype=bool)
            for part in parts:
                held |= _inside(gt, *part)
            two = ([q[3] for q in parts], sum(_volume(q[2], q[3]) for q in parts), float(held.mean()))
            hull = Obstacle("bent", "tuber", "hull", points=fit_bent_body(P, d.axis_base, d.width_m, plane))
            top_one = float(c[2] + abs(ax[2]) * length / 2 + r)
            three = (hull.volume(), float(hull.contains(gt).mean()), float(hull.points[:, 2].max()))
            rows.append((one, two, three))
            print(f"| {seed} | {i} | {to_gt.get(i)} | {one[0] * 1e3:.0f}, {one[1] * 1e6:.0f}, {one[2]:.2f}, "
                  f"{top_one * 1e3:.0f} | {'/'.join(f'{x * 1e3:.0f}' for x in two[0])}, {two[1] * 1e6:.0f}, "
                  f"{two[2]:.2f} | {three[0] * 1e6:.0f}, {three[1]:.2f}, {three[2] * 1e3:.0f} | "
                  f"{float(gt[:, 2].max()) * 1e3:.0f} |")
    print(f"\n{machine_line()}")
    if rows:
        ratio = np.median([t[1] / o[1] for o, t, _ in rows])
        hratio = np.median([h[0] / o[1] for o, _, h in rows])
        print(f"{len(rows)} bent tubers: volume two / one median {ratio:.2f}, their hull / one {hratio:.2f}; "
              f"vertices inside median {np.median([o[2] for o, _, _ in rows]):.2f} (one) / "
              f"{np.median([t[2] for _, t, _ in rows]):.2f} (two) / {np.median([h[1] for _, _, h in rows]):.2f} "
              f"(hull), lowest {min(o[2] for o, _, _ in rows):.2f} / {min(t[2] for _, t, _ in rows):.2f} / "
              f"{min(h[1] for _, _, h in rows):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
