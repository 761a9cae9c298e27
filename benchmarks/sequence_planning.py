"""Pick-and-place sequences on generated cluttered scenes, re-checked independently (issue 13).

N generated scenes (``SceneConfig(n_tubers=(5, 9))``, the generator's default clutter: stones,
clods, leaves, vines, straw at density 0.4-1.6; tuber meshes written) are perceived (``--perception
mask``: the scene's ground-truth mask through ``sp_motion.pipeline.perceive(..., mask=)``;
``model``: the shipped SPECNet) and planned with ``plan_sequence(robot, result, cell,
depth=data.depth_m)``. Measured:

(a) **planned fraction**: ground-truth tubers that are *visible and graspable* — ``visible_px > 0``
    and ``visible_fraction >= 0.5``, ``width_m <=`` the gripper's max opening (0.08 m for the FR3),
    and the gt ``point_base`` inside the cell's pick region — of which a picked detection matched
    them. A detection matches the gt tuber whose mesh (any vertex) is nearest to the detection's
    base-frame grasp point, if within ``--match-radius`` (3 cm). Also given for those at least
    5 mm narrower than the opening (``SPARE_M``), without the pick-region condition, and for
    every visible tuber.
(b) **independent dense check** of every returned sequence at ``--rate`` Hz (1 kHz default; every
    segment end too): the robot vs itself and the ground on its exact meshes
    (``tests/exact_check.py``'s ``ExactChecker``, contact margin 0, the soil allowance near the
    grasp); every robot geometry (exact meshes) vs every other tuber's ground-truth mesh (coal
    BVH from the OBJ) and the crate boxes; the carried tuber — its own ground-truth mesh, rigidly
    with the TCP from its lift start (placement ``fk(q) * fk(q_lift_start)^-1``) to the end of
    the release — against the other tubers' meshes and the crate boxes. Tubers whose meshes its
    mesh already meets where it lay ("rest contacts", counted) are left out of that until the TCP
    has risen by its gt width: a tuber beside it is left behind by then, one lying on it is not.
    The generator does not know the cell: a tuber whose mesh lies through the crate's floor or
    under a wall (no real one can) is not judged against the crate (counted). The planner's own
    bodies are not used here. A picked tuber's mesh is gone from the bed from its lift start on
    (a later pick matched to it — a piece of the same tuber seen as a detection of its own —
    carries nothing; counted);
    during its own pick the hand and fingers may touch it (the arm links may not). A bounding sphere vs
    AABB broad phase selects the pairs handed to ``coal.collide``. Counted as samples in
    collision (and events: runs of them).
(c) **limit violations**: ``sp_motion.validate.validate_trajectory(traj, limits, dt=1e-3)`` again.
(d) **planning time per pick**: ``PickRecord.timing_ms`` summed (the record of a tuber retried at
    the end holds its last try only); median / p95 over picked tubers and over all records; the
    transfer legs through one fixed via point (``"via"``, tried before OMPL), the legs that needed
    OMPL (``transfers`` value ``"ompl"``) and OMPL's own time
    (``SequencePlan.timing_ms["ompl"]``, failed tries included).
(e) **skip reasons**: histogram of the first 40 characters.

Run: ``.venv/bin/python benchmarks/sequence_planning.py [--scenes 50] [--seed 0] [--robot fr3]
[--cell fr3_bed] [--perception mask|model] [--method centroid-thickest|centroid|auto|...] [--data DIR]
[--rate 1000]``. Generation costs about
0.5 s per scene; ``--data DIR`` generates into DIR once and reuses it afterwards.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
from benchinfo import machine_line  # noqa: E402  (benchmarks/ is on sys.path)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

N_TUBERS = (5, 9)
MIN_VISIBLE_FRACTION = 0.5
REASON_CHARS = 40
#: A second count of the graspable tubers: those that leave the open gripper at least this much
#: (m) to spare. "Graspable" counts every tuber up to the opening itself; on the 50 default
#: scenes 7 of the 29 it did not plan were single tubers 78-80 mm wide for the 80 mm Franka hand
#: (measured 80-88 mm: "object width exceeds the gripper's max opening"), which no real grasp takes.
SPARE_M = 0.005
SPARE_KEY = "graspable, in pick region, >= 5 mm to spare in the opening"


def reason_key(reason: str) -> str:
    """A skip reason's first 40 characters, numbers replaced by '#' (so equal causes group)."""
    import re

    return re.sub(r"-?\d+(\.\d+)?", "#", reason)[:REASON_CHARS]


# --- data ---------------------------------------------------------------------------------------
def scenes(data: Path | None, n: int, seed: int) -> tuple[Path, list[str]]:
    """The folder and its first n stems; generated (5-9 tubers, clutter on, meshes) when missing."""
    from perception.scenes.generate import SceneConfig, generate_dataset

    folder = data or Path(tempfile.mkdtemp(prefix="sequence_planning_"))
    index = folder / "index.json"
    if index.is_file():
        doc = json.loads(index.read_text())
        cfg = doc.get("config", {})
        if (doc.get("seed") == seed and doc.get("meshes") and list(cfg.get("n_tubers", [])) == list(N_TUBERS)
                and len(doc.get("stems", [])) >= n):
            return folder, sorted(doc["stems"])[:n]
    stems = generate_dataset(folder, n, seed=seed, meshes=True, progress=False,
                             config=SceneConfig(n_tubers=N_TUBERS))
    return folder, stems


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
    return np.array(verts), np.array(faces, dtype=int)


def bvh(V: np.ndarray, F: np.ndarray):
    import coal

    m = coal.BVHModelOBBRSS()
    m.beginModel(len(F), len(V))
    m.addVertices(V)
    m.addTriangles(F)
    m.endModel()
    return m


# --- bounding spheres (broad phase) ----------------------------------------------------------------
def local_sphere(g) -> tuple[np.ndarray, float]:
    """(centre in the geometry frame, radius) enclosing coal geometry ``g``."""
    import coal

    if isinstance(g, coal.BVHModelBase):
        v = np.asarray(g.vertices(), dtype=float).reshape(-1, 3)
        c = 0.5 * (v.min(0) + v.max(0))
        return c, float(np.max(np.linalg.norm(v - c, axis=1)))
    if isinstance(g, coal.ConvexBase):
        v = np.asarray(g.points(), dtype=float).reshape(-1, 3)
        c = 0.5 * (v.min(0) + v.max(0))
        return c, float(np.max(np.linalg.norm(v - c, axis=1)))
    if isinstance(g, coal.Box):
        return np.zeros(3), float(np.linalg.norm(g.halfSide))
    if isinstance(g, coal.Sphere):
        return np.zeros(3), float(g.radius)
    if isinstance(g, (coal.Capsule, coal.Cylinder)):
        return np.zeros(3), float(np.hypot(g.radius, g.halfLength) if isinstance(g, coal.Cylinder)
                                  else g.radius + g.halfLength)
    raise TypeError(f"no bounding sphere for {type(g).__name__}")


def mesh_sphere(mesh) -> tuple[np.ndarray, float]:
    """(centre, radius) enclosing a gt mesh entry (bvh, aabb lo, aabb hi) in its own frame."""
    _, lo, hi = mesh
    return 0.5 * (lo + hi), float(0.5 * np.linalg.norm(hi - lo))


def sphere_hits(c: np.ndarray, r: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Which AABBs (lo, hi: (K, 3)) the sphere (c, r) may touch."""
    d = np.maximum(0.0, np.maximum(lo - c, c - hi))
    return np.einsum("ij,ij->i", d, d) <= r * r


# --- the independent check -------------------------------------------------------------------------
class DenseCheck:
    def __init__(self, robot, cell):
        import coal
        import pinocchio as pin
        from exact_check import ExactChecker

        self.robot, self.cell = robot, cell
        self.exact = ExactChecker(robot, cell.ground_z)
        gos = self.exact.gm.geometryObjects
        self.gos = [go.geometry for go in gos]
        self.spheres = [local_sphere(g) for g in self.gos]
        tcp_joint = robot.model.frames[robot.tcp_frame_id].parentJoint
        fingers = set(robot.gripper.finger_links)
        self.gripper = np.array([go.parentJoint == tcp_joint or self.exact.link[k] in fingers
                                 for k, go in enumerate(gos)])
        self.crate = []
        for name, size, M in cell.crate_boxes():
            size = np.asarray(size, float)
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size / 2
            w = corners @ M.rotation.T + M.translation
            self.crate.append((name, coal.Box(*size), coal.Transform3s(M.rotation, M.translation),
                               w.min(0), w.max(0)))
        self.pin = pin
        self.coal = coal
        self.req = coal.CollisionRequest()
        self.rest_contacts = 0  # (carried, other) gt mesh pairs already meeting where the carried one lay
        self.through_crate = 0  # picked tubers whose gt mesh lies through the crate (a scene artefact)
        self.taken_again = 0  # picks of a gt tuber an earlier pick had taken already (a piece of it)

    def _collide(self, g1, T1, g2, T2) -> bool:
        res = self.coal.CollisionResult()
        return self.coal.collide(g1, T1, g2, T2, self.req, res) > 0

    def check(self, sp, data, target_of: dict[int, int | None], dt: float) -> list[tuple[str, str, float]]:
        """(kind, segment, t) for every colliding sample of sequence ``sp`` in scene ``data``."""
        coal = self.coal
        robot, cell, exact = self.robot, self.cell, self.exact
        cfg = sp.plan_config
        traj = sp.trajectory
        ends = [t for s in traj.segments for t in (s.t_start, s.t_end)]
        ts = np.unique(np.concatenate([np.arange(0.0, traj.duration, dt), ends, [traj.duration]]))
        q = traj.sample(ts)[0]
        owner = np.full(ts.size, -1)
        seg = np.array([""] * ts.size, dtype=object)
        for s, k in zip(traj.segments, sp.segment_picks):
            sel = (ts >= s.t_start - 1e-12) & (ts <= s.t_end + 1e-12)
            owner[sel & (seg == "")] = k
            seg[sel & (seg == "")] = s.name
        # gt meshes: id -> (bvh, identity transform, aabb)
        meshes = {}
        for p in data.meshes:
            V, F = read_obj(p)
            meshes[int(p.stem.split("_")[-1])] = (bvh(V, F), V.min(0), V.max(0))
        ident = coal.Transform3s(np.eye(3), np.zeros(3))
        ids = sorted(meshes)
        lo = np.array([meshes[i][1] for i in ids]).reshape(-1, 3)
        hi = np.array([meshes[i][2] for i in ids]).reshape(-1, 3)
        clo = np.array([c[3] for c in self.crate])
        chi = np.array([c[4] for c in self.crate])
        # when each picked tuber leaves the bed (its lift start)
        gone_at = {}
        for rec in sp.picked:
            gid = target_of.get(rec.tuber)
            lift = [s.t_start for s in rec.segments if s.name == "lift"]
            if gid is not None and lift:
                gone_at[gid] = min(gone_at.get(gid, np.inf), lift[0])
        widths = {int(t["id"]): float(t["width_m"]) for t in data.tubers}
        carried_cache = {}
        out = []
        for k in range(ts.size):
            t, name = float(ts[k]), seg[k]
            near = name in ("approach", "grasp", "lift")
            floor = cell.ground_z - cfg.finger_soil_depth if near else None
            if exact.violations(q[k], 0.0, floor):  # also updates the geometry placements
                out.append(("robot self/ground", name, t))
            rec = sp.picks[owner[k]] if owner[k] >= 0 else None
            target = target_of.get(rec.tuber) if rec is not None else None
            present = np.array([gone_at.get(i, np.inf) > t + 1e-12 for i in ids])
            hit_tuber = hit_crate = False
            for g, geom in enumerate(self.gos):
                Mg = exact.gd.oMg[g]
                c0, r = self.spheres[g]
                c = Mg.rotation @ c0 + Mg.translation
                Tg = None
                cand = sphere_hits(c, r, lo, hi) & present
                for j in np.flatnonzero(cand):
                    if hit_tuber:
                        break
                    if ids[j] == target and self.gripper[g]:
                        continue
                    Tg = Tg or coal.Transform3s(Mg.rotation, Mg.translation)
                    if self._collide(geom, Tg, meshes[ids[j]][0], ident):
                        hit_tuber = True
                if not hit_crate:
                    for j in np.flatnonzero(sphere_hits(c, r, clo, chi)):
                        Tg = Tg or coal.Transform3s(Mg.rotation, Mg.translation)
                        if self._collide(geom, Tg, self.crate[j][1], self.crate[j][2]):
                            hit_crate = True
                            break
            if hit_tuber:
                out.append(("robot vs other tuber", name, t))
            if hit_crate:
                out.append(("robot vs crate", name, t))
            # the carried tuber: its own ground-truth mesh, rigidly with the TCP from its lift on
            if rec is None or target is None or name not in ("lift", "transfer_place", "place", "release"):
                continue
            if rec.tuber not in carried_cache:
                t_lift = min(s.t_start for s in rec.segments if s.name == "lift")
                if gone_at.get(target, np.inf) < t_lift - 1e-9:
                    # an earlier pick took this tuber (this detection was a piece of it): the
                    # gripper closes on nothing here, and nothing is carried
                    carried_cache[rec.tuber] = None
                    self.taken_again += 1
                    continue
                k0 = int(np.searchsorted(ts, t_lift - 1e-12))
                T_rest = robot.fk(q[k0])
                carried_cache[rec.tuber] = (T_rest, set(), widths.get(target, 0.0))
                # tubers its mesh already meets where it lies: left out until the TCP has risen by
                # its width (one beside it is left behind by then, one lying on it is not)
                W = coal.Transform3s(np.eye(3), np.zeros(3))
                for j in np.flatnonzero(sphere_hits(*mesh_sphere(meshes[target]), lo, hi)):
                    if ids[j] != target and self._collide(meshes[target][0], W, meshes[ids[j]][0], ident):
                        carried_cache[rec.tuber][1].add(ids[j])
                self.rest_contacts += len(carried_cache[rec.tuber][1])
                # the generator does not know the cell: a tuber may lie through the crate's floor
                # or under a wall, which no real tuber does; its pick is not judged against the crate
                if any(self._collide(meshes[target][0], W, box, Tb) for _, box, Tb, _, _ in self.crate):
                    carried_cache[rec.tuber][1].add("crate")
                    self.through_crate += 1
            if carried_cache[rec.tuber] is None:
                continue
            T_rest, resting, width = carried_cache[rec.tuber]
            Tk = robot.fk(q[k])
            W = Tk * T_rest.inverse()
            Tw = coal.Transform3s(W.rotation, W.translation)
            c0, r = mesh_sphere(meshes[target])
            c = W.rotation @ c0 + W.translation
            risen = Tk.translation[2] - T_rest.translation[2] >= width or name != "lift"
            for j in np.flatnonzero(sphere_hits(c, r, lo, hi) & present):
                if ids[j] == target or (ids[j] in resting and not risen):
                    continue
                if self._collide(meshes[target][0], Tw, meshes[ids[j]][0], ident):
                    out.append(("carried vs other tuber", name, t))
                    break
            for j in np.flatnonzero(sphere_hits(c, r, clo, chi) if "crate" not in resting else []):
                if self._collide(meshes[target][0], Tw, self.crate[j][1], self.crate[j][2]):
                    out.append(("carried vs crate", name, t))
                    break
        return out


# --- matching and graspability ---------------------------------------------------------------------
def match(dets, data, radius: float) -> dict[int, int | None]:
    """Detection index -> gt tuber id (mesh nearest to the grasp point, within ``radius``)."""
    verts = {int(p.stem.split("_")[-1]): read_obj(p)[0] for p in data.meshes}
    out: dict[int, int | None] = {}
    for i, d in enumerate(dets):
        p = d.grasp.point if getattr(d, "grasp", None) is not None else d.point_base
        if p is None or not verts:
            out[i] = None
            continue
        dist = {tid: float(np.min(np.linalg.norm(V - np.asarray(p, float), axis=1))) for tid, V in verts.items()}
        tid = min(dist, key=dist.get)
        out[i] = tid if dist[tid] <= radius else None
    return out


def graspable(t: dict, max_open: float, region, in_region: bool = True) -> bool:
    if not t.get("visible_px") or t.get("visible_fraction", 0.0) < MIN_VISIBLE_FRACTION:
        return False
    if t["width_m"] > max_open:
        return False
    return not in_region or (t.get("point_base") is not None and region.contains(t["point_base"][:2]))


# --- main -----------------------------------------------------------------------------------------
def pct(xs, p):
    return float(np.percentile(xs, p)) if len(xs) else float("nan")


def main(argv=None) -> int:
    from perception.detect import METHODS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--robot", default="fr3")
    ap.add_argument("--cell", default="fr3_bed")
    ap.add_argument("--perception", choices=("mask", "model"), default="mask")
    ap.add_argument("--method", choices=METHODS, default="centroid-thickest",
                    help="grasp pixel method of perceive (default: pick-all's, centroid-thickest: the "
                         "thickest cross-section where a bent tuber's centroid is off its mask; centroid "
                         "rejects those)")
    ap.add_argument("--data", type=Path, default=None, help="scene folder: reused if it holds the scenes")
    ap.add_argument("--rate", type=float, default=1000.0, help="dense check sample rate (Hz)")
    ap.add_argument("--match-radius", type=float, default=0.03)
    ap.add_argument("--json", type=Path, default=None, help="also write per-scene results here")
    ap.add_argument("--tuber-body", choices=("capsule", "auto"), default=None,
                    help="SequenceConfig.tuber_body (default: the library's)")
    a = ap.parse_args(argv)

    from perception.scenes.io import load_scene
    from sp_motion.cell import load_cell
    from sp_motion.errors import SpMotionError
    from sp_motion.pipeline import perceive
    from sp_motion.robot import load_robot
    from sp_motion.sequence import SequenceConfig, plan_sequence
    from sp_motion.validate import validate_trajectory

    seq_config = SequenceConfig() if a.tuber_body is None else SequenceConfig(tuber_body=a.tuber_body)

    t_gen = time.perf_counter()
    folder, stems = scenes(a.data, a.scenes, a.seed)
    t_gen = time.perf_counter() - t_gen
    robot = load_robot(a.robot)
    cell = load_cell(a.cell)
    checker = DenseCheck(robot, cell)
    max_open = float(robot.gripper.max_opening)
    region = cell.pick_region
    dt = 1.0 / a.rate

    n_gt = Counter()
    n_planned = Counter()
    picked_ms, all_ms, reasons = [], [], Counter()
    legs, ompl_legs, picks_with_ompl, ompl_ms, via_legs = 0, 0, 0, [], 0
    coll_samples, coll_events, coll_seqs, coll_examples = Counter(), Counter(), 0, []
    events_by_seg, missed = Counter(), Counter()
    limit_fail, scene_errors, n_picked, n_records, n_dets = [], [], 0, 0, 0
    unmatched_picked, seq_s, plan_s, check_s = 0, [], [], []
    per_scene = []
    for stem in stems:
        data = load_scene(folder, stem)
        cam = data.camera_model()
        if a.perception == "mask":
            result = perceive(data.rgb, data.depth_m, cam, mask=data.mask, method=a.method)
        else:
            result = perceive(data.rgb, data.depth_m, cam, method=a.method)
        dets = result.detections
        n_dets += len(dets)
        t0 = time.perf_counter()
        try:
            sp = plan_sequence(robot, result, cell, depth=data.depth_m, config=seq_config)
        except SpMotionError as exc:
            scene_errors.append(f"{stem}: {type(exc).__name__}: {str(exc)[:120]}")
            sp = None
        except Exception as exc:  # noqa: BLE001 - an untyped crash is a finding, counted and reported
            import traceback

            where = traceback.extract_tb(exc.__traceback__)[-1]
            scene_errors.append(f"{stem}: CRASH {type(exc).__name__}: {exc} "
                                f"({Path(where.filename).name}:{where.lineno} {where.line})")
            sp = None
        plan_s.append(time.perf_counter() - t0)
        target_of = match(dets, data, a.match_radius)
        picked_gt = set()
        row = {"stem": stem, "detections": len(dets), "gt": len(data.tubers)}
        if sp is not None:
            for rec in sp.picks:
                n_records += 1
                all_ms.append(rec.planning_ms)
                if rec.status == "picked":
                    n_picked += 1
                    picked_ms.append(rec.planning_ms)
                    legs += len(rec.transfers)
                    k = sum(v == "ompl" for v in rec.transfers.values())
                    via_legs += sum(v == "via" for v in rec.transfers.values())
                    ompl_legs += k
                    picks_with_ompl += k > 0
                    if target_of.get(rec.tuber) is None:
                        unmatched_picked += 1
                    else:
                        picked_gt.add(target_of[rec.tuber])
                else:
                    reasons[reason_key(rec.reason)] += 1
            ompl_ms.append(float(sp.timing_ms.get("ompl", 0.0)))
            seq_s.append(sp.duration)
            try:
                validate_trajectory(sp.trajectory, robot.limits, dt=1e-3)
            except SpMotionError as exc:
                limit_fail.append(f"{stem}: {exc}")
            t0 = time.perf_counter()
            hits = checker.check(sp, data, target_of, dt)
            check_s.append(time.perf_counter() - t0)
            if hits:
                coll_seqs += 1
            last = {}
            for kind, seg, t in hits:
                coll_samples[kind] += 1
                if t - last.get(kind, -1.0) > 1.5 * dt:
                    coll_events[kind] += 1
                    events_by_seg[f"{kind} in {seg}"] += 1
                    if len(coll_examples) < 12:
                        coll_examples.append(f"{stem} t={t:.3f} s {seg}: {kind}")
                last[kind] = t
            row.update(picked=len(sp.picked), skipped=len(sp.skipped), collisions=len(hits),
                       ompl_ms=float(sp.timing_ms.get("ompl", 0.0)))
        why = {}  # gt id -> what became of the detection(s) matched to it
        for rec in (sp.picks if sp is not None else []):
            gid = target_of.get(rec.tuber)
            if gid is not None and rec.status == "skipped":
                why.setdefault(gid, reason_key(rec.reason))
        for t in data.tubers:
            if graspable(t, max_open, region) and t["id"] not in picked_gt:
                missed[why.get(t["id"], "plan_sequence raised" if sp is None else "no detection matched")] += 1
            for key, ok in (("graspable, in pick region", graspable(t, max_open, region)),
                            (SPARE_KEY, graspable(t, max_open - SPARE_M, region)),
                            ("graspable, anywhere in view", graspable(t, max_open, region, in_region=False)),
                            ("visible (visible_px > 0)", bool(t.get("visible_px")))):
                if ok:
                    n_gt[key] += 1
                    n_planned[key] += t["id"] in picked_gt
        per_scene.append(row)
        print(f"{stem}: {len(dets)} detections, "
              + (f"{len(sp.picked)} picked, {len(sp.skipped)} skipped" if sp is not None else "error")
              + f", plan {plan_s[-1]:.1f} s" + (f", check {check_s[-1]:.1f} s" if sp is not None else ""),
              file=sys.stderr, flush=True)

    cmd = "python benchmarks/sequence_planning.py " + " ".join(sys.argv[1:] if argv is None else argv)
    print(f"\n# sequence planning: {len(stems)} scenes ({N_TUBERS[0]}-{N_TUBERS[1]} tubers, clutter on), "
          f"robot {a.robot}, cell {a.cell}, perception {a.perception}, grasp method {a.method}")
    print(f"\n`{cmd}`  \ndata: {folder} (seed {a.seed}; ready in {t_gen:.0f} s)  \n{machine_line()}\n")
    print("| measure | value |\n|---|---|")

    def row(k, v):
        print(f"| {k} | {v} |")

    for key in ("graspable, in pick region", SPARE_KEY, "graspable, anywhere in view", "visible (visible_px > 0)"):
        n, m = n_gt[key], n_planned[key]
        row(f"gt tubers planned: {key}", f"{m} / {n} = {100 * m / max(n, 1):.1f} %")
    row("detections / sequence records / picked / skipped",
        f"{n_dets} / {n_records} / {n_picked} / {n_records - n_picked}")
    row("picked detections matching no gt tuber (> match radius)", unmatched_picked)
    row("scenes where plan_sequence raised", len(scene_errors))
    row(f"dense check @ {a.rate:.0f} Hz: colliding samples (events)",
        ", ".join(f"{k} {coll_samples[k]} ({coll_events[k]})" for k in (
            "robot self/ground", "robot vs other tuber", "robot vs crate", "carried vs other tuber",
            "carried vs crate")))
    row("sequences with any collision", f"{coll_seqs} / {len(seq_s)}")
    row("carried tuber's rest contacts (gt meshes meeting where it lay)", checker.rest_contacts)
    row("picked tubers lying through the crate (generator ignores the cell; not judged vs the crate)",
        checker.through_crate)
    row("picks of a gt tuber an earlier pick took already (a piece of it; nothing carried)", checker.taken_again)
    row("limit violations (validate_trajectory @ 1 kHz)", f"{len(limit_fail)} / {len(seq_s)} sequences")
    row("planning ms per pick, picked: median / p95 / max",
        f"{pct(picked_ms, 50):.1f} / {pct(picked_ms, 95):.1f} / {max(picked_ms, default=float('nan')):.1f}")
    row("planning ms per pick, all records: median / p95 / max",
        f"{pct(all_ms, 50):.1f} / {pct(all_ms, 95):.1f} / {max(all_ms, default=float('nan')):.1f}")
    row("legs through one via point (before OMPL)", f"{via_legs} of {legs} transfer legs")
    row("OMPL: legs / picks needing it", f"{ompl_legs} of {legs} transfer legs; {picks_with_ompl} of "
        f"{n_picked} picks")
    tot = float(sum(ompl_ms))
    row("OMPL own time: total / per OMPL leg / per scene median, max",
        f"{tot:.0f} ms / {tot / max(ompl_legs, 1):.1f} ms / {pct(ompl_ms, 50):.1f}, "
        f"{max(ompl_ms, default=float('nan')):.1f} ms")
    row("plan_sequence wall per scene: median / max (s)", f"{statistics.median(plan_s):.2f} / {max(plan_s):.2f}")
    if seq_s:
        row("motion per sequence: median (s)", f"{statistics.median(seq_s):.1f}")
        row("dense check per scene: median (s)", f"{statistics.median(check_s):.1f}")
    print("\n| collision events by kind and segment | count |\n|---|---|")
    for r, c in sorted(events_by_seg.items()):
        print(f"| {r} | {c} |")
    print("\n| graspable gt tubers (in pick region) not planned: why (40 chars, numbers as #) | count |\n|---|---|")
    for r, c in missed.most_common():
        print(f"| `{r}` | {c} |")
    print("\n| skip reason, all skipped records (first 40 chars, numbers as #) | count |\n|---|---|")
    for r, c in reasons.most_common():
        print(f"| `{r}` | {c} |")
    for title, items in (("collision examples", coll_examples), ("limit violations", limit_fail),
                         ("plan_sequence errors", scene_errors)):
        if items:
            print(f"\n{title}:")
            for s in items:
                print(f"- {s}")
    if a.json:
        a.json.write_text(json.dumps({"scenes": per_scene, "reasons": dict(reasons)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
