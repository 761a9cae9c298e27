"""perception.obstacles: tuber capsules and clutter hulls from one RGB-D frame, checked against
the ground-truth meshes of the demo scene and of generated scenes (stones recorded while the
generator places them)."""

from __future__ import annotations

import json

import coal
import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial import ConvexHull

from perception.detect import detect
from perception.obstacles import (
    Obstacle,
    clutter_obstacles,
    fit_soil_plane,
    scene_obstacles,
    tuber_obstacle,
    tuber_obstacles,
)
from perception.scenes import clutter as clutter_mod
from perception.scenes import generate_dataset, load_scene
from perception.scenes.io import DEMO_SCENE
from sp_motion.errors import InputError

GEN_SEED, GEN_N = 77, 6  # scene 5 holds two bent tubers (curvature 1.45, 1.5)
MIN_COVERAGE = 0.90      # measured: >= 0.93 over fully visible tubers of these scenes
MAX_VOLUME_RATIO = 4.0   # capsule / hull of the gt mesh, straight tubers (measured <= 3.7)
MAX_PLANE_ERROR_M = 0.005


def _obj_vertices(path) -> np.ndarray:
    return np.array([[float(x) for x in line.split()[1:4]]
                     for line in path.read_text().splitlines() if line.startswith("v ")])


def _frame(folder, stem=None):
    """(scene data, depth as the uint16 PNG, camera, detection result with the gt mask)."""
    data = load_scene(folder, stem)
    cam = data.camera_model()
    depth = np.round(data.depth_m / cam.depth_scale).astype(np.uint16)
    res = detect(data.rgb, depth, cam, mask=data.mask, method="auto")
    return data, depth, cam, res


def _stone_items(items) -> list[np.ndarray]:
    """Base-frame vertices of the stones / clods the generator placed."""
    out = []
    for it in items:
        if it.kind not in ("stone", "clod") or it.vertices is None:
            continue
        w, x, y, z = it.quat
        R = pin.Quaternion(w, x, y, z).toRotationMatrix()
        out.append(it.vertices @ R.T + it.pos)
    return out


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """GEN_N generated scenes with meshes; the stones of each, recorded from the generator."""
    out = tmp_path_factory.mktemp("obstacle_scenes")
    recorded: list[list] = []
    original = clutter_mod.sample_clutter

    def record(*a, **kw):
        items = original(*a, **kw)
        recorded.append(items)
        return items

    mp = pytest.MonkeyPatch()
    mp.setattr(clutter_mod, "sample_clutter", record)
    try:
        stems = generate_dataset(out, GEN_N, seed=GEN_SEED, meshes=True, progress=False, clean_depth=True)
    finally:
        mp.undo()
    return [(out, stem, _stone_items(items)) for stem, items in zip(stems, recorded)]


def _frames(generated):
    yield "demo", (*_frame(DEMO_SCENE),)
    for out, stem, _ in generated:
        yield f"gen {stem}", (*_frame(out, stem),)


def _gt_id(det, instances) -> tuple[int, float]:
    """The gt tuber a detection covers most, and the fraction of that tuber's pixels it holds."""
    m = det.instance.full_mask(instances.shape)
    ids, counts = np.unique(instances[m], return_counts=True)
    ok = ids > 0
    if not ok.any():
        return 0, 0.0
    k = int(ids[ok][np.argmax(counts[ok])])
    return k, float(counts[ok].max() / np.count_nonzero(instances == k))


def test_every_visible_tuber_gets_a_conservative_capsule(generated):
    coverage, ratios, checked = [], [], 0
    for label, (data, depth, cam, res) in _frames(generated):
        plane = fit_soil_plane(res, depth)
        obs = tuber_obstacles(res, depth, plane=plane)
        assert [o.detection_index for o in obs] == list(range(len(res.detections))), label
        assert all(o.kind == "tuber" and o.shape == "capsule" for o in obs)
        meshes = {int(p.stem.split("_")[1]): _obj_vertices(p) for p in data.meshes}
        for o, det in zip(obs, res.detections):
            k, frac = _gt_id(det, data.instances)
            t = next((t for t in data.tubers if t["id"] == k), None)
            # a tuber seen whole and found as one detection (a split one is two partial ones)
            if t is None or not t["fully_visible"] or frac < 0.9:
                continue
            V = meshes[k]
            above = V[V[:, 2] >= 0]  # below z = 0 it is inside the ground, already an obstacle
            cov = float(o.contains(above).mean())
            ratio = o.volume() / ConvexHull(V).volume
            coverage.append(cov)
            checked += 1
            assert cov >= MIN_COVERAGE, f"{label} tuber {k}: capsule holds {cov:.3f} of its mesh"
            if t["curvature"] < 1.2:
                ratios.append(ratio)
                assert ratio <= MAX_VOLUME_RATIO, f"{label} tuber {k}: capsule {ratio:.2f}x the mesh hull"
            # its own visible points are inside (within the depth-noise tolerance)
            P = _points(det, cam, depth)
            assert np.mean(o.distance_to_axis(P) <= o.radius + 0.002) == 1.0
    assert checked >= 8
    print(f"\ncapsules: {checked} tubers, coverage min {min(coverage):.3f} median {np.median(coverage):.3f}; "
          f"volume / mesh hull (straight) max {max(ratios):.2f} median {np.median(ratios):.2f}")


def test_a_bent_tuber_gets_a_lower_tighter_hull_of_capsules(generated):
    """shape="auto": the bent tubers (curvature >= 1.4) get the hull of three capsules —
    smaller and lower than the one capsule, holding every visible point and (seen whole) as
    much of the mesh; straight ones (< 1.2) keep their capsule."""
    bent = straight = 0
    for label, (data, depth, cam, res) in _frames(generated):
        plane = fit_soil_plane(res, depth)
        meshes = {int(p.stem.split("_")[1]): _obj_vertices(p) for p in data.meshes}
        for i, det in enumerate(res.detections):
            k, frac = _gt_id(det, data.instances)
            t = next((t for t in data.tubers if t["id"] == k), None)
            if t is None or frac < 0.9:
                continue
            one = tuber_obstacle(det, cam, depth, i, plane=plane)
            auto = tuber_obstacle(det, cam, depth, i, plane=plane, shape="auto")
            if t["curvature"] < 1.2:
                straight += 1
                assert auto.shape == "capsule", f"{label} tuber {k}: a straight tuber got a hull"
                continue
            if t["curvature"] < 1.4 or auto.shape != "hull":
                continue
            bent += 1
            V = meshes[k]
            above = V[V[:, 2] >= 0]
            assert auto.volume() <= 0.7 * one.volume()
            top = lambda o: float(np.max(o.points[:, 2])) if o.shape == "hull" else \
                float(max(p[2] for p in o.segment()) + o.radius)  # noqa: E731
            # against the real mesh: the hull's top near the tuber's (measured 9-10 mm above it;
            # the one capsule's 42-51 mm), holding about as much of the mesh as the capsule
            mesh_top = float(above[:, 2].max())
            assert top(auto) - mesh_top < 0.025, f"{label} tuber {k}: hull top {top(auto) - mesh_top:+.3f} m"
            assert top(one) - top(auto) > 0.02, f"{label} tuber {k}: the hull is not lower"
            assert auto.contains(above).mean() >= one.contains(above).mean() - 0.03
            if t["fully_visible"]:  # the mesh of a partly hidden one reaches where nothing was seen
                assert auto.contains(above).mean() >= MIN_COVERAGE
            assert auto.contains(_points(det, cam, depth), tol=0.002).all()
    assert straight >= 4
    assert bent >= 2, "the two bent tubers of the generated scenes did not both get a hull"


def test_capsules_hull_points_hold_the_capsules():
    """Every point of each capsule (sampled on its surface) is inside the hull, and the hull
    reaches at most 6.3 % of the radius beyond the capsules (exact capsule distances)."""
    from perception.obstacles import capsules_hull_points

    rng = np.random.default_rng(3)
    caps = [(np.array([0.0, 0.0, 0.02]), np.array([1.0, 0.0, 0.0]), 0.06, 0.025),
            (np.array([0.06, 0.03, 0.02]), np.array([0.6, 0.8, 0.0]), 0.05, 0.02)]
    H = capsules_hull_points(caps)
    hull = ConvexHull(H)
    for c, a, length, r in caps:
        u = rng.normal(size=(4000, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        s = rng.uniform(-0.5, 0.5, size=(4000, 1)) * length
        P = c + s * a + r * u  # on the capsule's surface (cylinder part and beyond into the caps)
        inside = np.all(P @ hull.equations[:, :3].T + hull.equations[:, 3] <= 1e-9, axis=1)
        assert inside.all()

    def excess(p):
        return min(float(np.linalg.norm(p - (c + np.clip((p - c) @ a, -length / 2, length / 2) * a))) - r
                   for c, a, length, r in caps)

    # the hull's vertices stick out past the capsules by the sphere cover only (the hull's
    # faces between the capsules fill the bend, farther from both)
    assert max(excess(v) for v in H[hull.vertices]) <= 0.063 * 0.025
    # Obstacle.gap of a hull: negative inside, and never more than coal's exact distance outside
    ob = Obstacle("bent", "tuber", "hull", points=H[hull.vertices])
    geom, M = ob.geometry()
    P = rng.uniform(-0.06, 0.12, size=(300, 3))
    gaps = ob.gap(P)
    inside = ob.contains(P)
    assert inside.any() and (~inside).any()
    assert np.all(gaps[inside] <= 0) and np.all(gaps[~inside] > 0)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    for p, g in zip(P[~inside], gaps[~inside]):
        res.clear()
        exact = coal.distance(coal.Sphere(1e-9), coal.Transform3s(np.eye(3), p), geom,
                              coal.Transform3s(M.rotation, M.translation), req, res)
        assert g <= exact + 1e-6


def _points(det, cam, depth):
    from perception.obstacles import tuber_points

    return tuber_points(det, cam, depth)


def test_soil_plane_is_the_ground(generated):
    errs = []
    for label, (data, depth, _, res) in _frames(generated):
        plane = fit_soil_plane(res, depth)
        bed = data.soil_bed
        c = np.asarray(bed["center"][:2])
        h = 0.25
        corners = c + np.array([[-h, -h], [h, -h], [h, h], [-h, h], [0, 0]])
        err = float(np.max(np.abs(plane.z_at(corners))))
        errs.append(err)
        assert err <= MAX_PLANE_ERROR_M, f"{label}: plane {err * 1e3:.2f} mm off z = 0"
        assert plane.rms < 0.003 and plane.normal[2] > 0.999
    print(f"\nsoil plane: max |z| over the bed {max(errs) * 1e3:.2f} mm")


def test_stones_become_clutter_obstacles_outside_the_tubers(generated):
    found = total = 0
    for out, stem, stones in generated:
        data, depth, cam, res = _frame(out, stem)
        plane = fit_soil_plane(res, depth)
        obs = clutter_obstacles(res, depth, plane=plane)
        assert all(o.kind == "clutter" and o.shape == "hull" for o in obs)
        labels = res.labels()
        T = cam.T_base_camera
        for o in obs:
            top = o.points[plane.height(o.points) > 0.01]
            assert len(top), f"{stem} {o.name}: nothing above the soil"
            uv = np.rint(cam.project((top - T.translation) @ T.rotation)).astype(int)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
            assert not np.any(labels[uv[inside, 1], uv[inside, 0]] > 0), f"{stem} {o.name} lies on a tuber"
            assert np.min(plane.height(o.points)) < 1e-6  # reaches the soil
        for V in stones:
            tip = V[np.argmax(V[:, 2])]
            if tip[2] < 0.015:  # too low to stand out of the depth noise + min_height
                continue
            pc = (tip - T.translation) @ T.rotation
            u, v = np.rint(cam.project(pc)).astype(int)
            if not (0 <= u < cam.width and 0 <= v < cam.height):
                continue
            z = data.depth_clean_m[v, u]
            if not z > pc[2] - 0.005 or labels[v, u] > 0:  # hidden (leaf, tuber in front) or a hole
                continue
            total += 1
            hit = any(o.contains(tip[None], tol=0.005)[0] for o in obs)
            found += hit
            assert hit, f"{stem}: stone top at {np.round(tip, 3)} is in no clutter obstacle"
    assert total >= 3
    print(f"\nclutter: {found}/{total} visible stones / clods >= 15 mm high are covered")


def test_obstacles_go_into_the_collision_checker():
    from sp_motion.collision import CollisionChecker
    from sp_motion.robot import load_robot

    data, depth, cam, res = _frame(DEMO_SCENE)
    obs = scene_obstacles(res, depth)
    assert any(o.kind == "tuber" for o in obs) and any(o.kind == "clutter" for o in obs)
    checker = CollisionChecker(load_robot("fr3"))
    n0 = checker.n_pairs
    for o in obs:
        geom, placement = o.geometry()
        checker.add_object(o.name, geom, placement)
    assert set(checker.objects) >= {o.name for o in obs} and checker.n_pairs > n0
    cap = next(o for o in obs if o.shape == "capsule")
    geom, M = cap.geometry()
    ball = coal.Sphere(0.005)
    end = cap.segment()[1]
    req, out = coal.CollisionRequest(), coal.CollisionResult()
    for p, hits in ((cap.centre, True), (end + 0.9 * cap.radius * cap.axis, True),
                    (end + (cap.radius + 0.02) * cap.axis, False)):
        out.clear()
        coal.collide(geom, coal.Transform3s(M.rotation, M.translation), ball,
                     coal.Transform3s(np.eye(3), p), req, out)
        assert out.isCollision() == hits, p
    dist = coal.distance(geom, coal.Transform3s(M.rotation, M.translation), ball,
                         coal.Transform3s(np.eye(3), end + (cap.radius + 0.02) * cap.axis),
                         coal.DistanceRequest(), coal.DistanceResult())
    assert dist == pytest.approx(0.015, abs=1e-6)


def test_dict_round_trip_and_bad_input():
    data, depth, cam, res = _frame(DEMO_SCENE)
    det = res.detections[0]
    for o in (tuber_obstacle(det, cam, depth, 0), tuber_obstacle(det, cam, depth, 0, shape="hull"),
              tuber_obstacle(det, cam, depth, 0, inflate=0.01)):
        back = Obstacle.from_dict(json.loads(json.dumps(o.to_dict())))
        assert back.to_dict() == o.to_dict()
        assert back.name == "tuber_0" and back.detection_index == 0
    a = tuber_obstacle(det, cam, depth, 0)
    assert tuber_obstacle(det, cam, depth, 0, inflate=0.01).radius == pytest.approx(a.radius + 0.01)
    with pytest.raises(InputError, match="radius"):
        Obstacle.from_dict({**a.to_dict(), "radius": -1})
    with pytest.raises(InputError, match="missing key"):
        Obstacle.from_dict({"name": "x", "kind": "stone", "shape": "capsule"})
    with pytest.raises(InputError, match="kind"):
        Obstacle("x", "rock", "hull", points=np.random.default_rng(0).random((8, 3)))
    with pytest.raises(InputError, match="unknown keys"):
        Obstacle.from_dict({**a.to_dict(), "colour": "red"})
    with pytest.raises(InputError, match="capsule, hull, auto"):
        tuber_obstacle(det, cam, depth, 0, shape="banana")
    from perception.camera import Camera

    no_ext = Camera.from_dict({k: v for k, v in cam.to_dict().items() if k != "T_base_camera"})
    with pytest.raises(InputError, match="T_base_camera"):
        tuber_obstacle(det, no_ext, depth, 0)


def test_an_instance_without_a_tuber_body_becomes_clutter():
    """Whatever stands above the soil gets a body: a detection moved to the rejected list (as a
    too small or too occluded instance would be) has no capsule, so its points become a clutter
    hull; with every detection covered, no clutter hull overlaps a tuber's points."""
    import dataclasses

    data, depth, cam, res = _frame(DEMO_SCENE)
    full = scene_obstacles(res, depth)
    assert len([o for o in full if o.kind == "tuber"]) == len(res.detections)
    lost = res.detections[0]
    pts = _points(lost, cam, depth)
    pts = pts[pts[:, 2] > 0.015]  # above the clutter height threshold
    assert len(pts) > 50

    def inside_any(obs) -> float:
        hulls = [ConvexHull(o.points) for o in obs if o.kind == "clutter"]
        inside = np.zeros(len(pts), bool)
        for h in hulls:
            inside |= np.all(pts @ h.equations[:, :3].T + h.equations[:, 3] <= 1e-6, axis=1)
        return float(inside.mean())

    assert inside_any(full) < 0.05
    partial = dataclasses.replace(res, detections=res.detections[1:], rejected=[*res.rejected, lost])
    obs = scene_obstacles(partial, depth)
    assert not any(o.detection_index is not None and o.kind == "tuber" and o.name == "tuber_0"
                   and np.allclose(o.centre, full[0].centre) for o in obs)
    assert inside_any(obs) > 0.9
