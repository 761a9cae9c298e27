"""coal collision checks: self, ground plane (fingers allowed into the soil), scene objects."""

import numpy as np
import pinocchio as pin
import pytest

from sp_motion.collision import CollisionChecker, interpolate_joint_path
from sp_motion.errors import InputError
from sp_motion.ik import solve_ik
from sp_motion.robot import load_robot

DOWN = np.diag([1.0, -1.0, -1.0])


@pytest.mark.parametrize("name", ["fr3", "panda", "ur5"])
def test_home_is_free_and_meshes_are_convex(name):
    r = load_robot(name)
    c = CollisionChecker(r)
    assert not c.in_collision(r.q_home)
    assert c.contacts(r.q_home) == []
    assert c.min_distance(r.q_home).distance > 0
    assert all(type(go.geometry).__name__ != "BVHModelOBBRSS" for go in c.geom_model.geometryObjects)


@pytest.mark.parametrize("name", ["fr3", "panda", "ur5"])
def test_ground_and_finger_depth(name):
    """TCP at a grasp 3 cm above the soil: free. TCP 5 cm *below* the soil: near the grasp the
    fingers may be there (soil depth 10 cm) but the hand / wrist may not; away from the grasp
    (fingers_in_soil=False) the fingers keep the margin to the ground too."""
    r = load_robot(name)
    c = CollisionChecker(r, margin=0.01, finger_soil_depth=0.10)
    q_ok = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, 0.03])))
    assert not c.in_collision(q_ok, fingers_in_soil=True), c.contacts(q_ok, True)
    q_deep = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, -0.05])), q_seed=q_ok)
    finger_geoms = {c.geom_model.geometryObjects[i].name for i in c._finger_geoms}
    assert finger_geoms
    soil = c.contacts(q_deep, fingers_in_soil=True)
    assert soil and all(k.second == "ground" for k in soil), soil
    assert not any(k.first in finger_geoms for k in soil)
    strict = c.contacts(q_deep)
    assert any(k.first in finger_geoms and k.second == "ground" for k in strict)
    assert c.in_collision(q_deep) and c.in_collision(q_deep, fingers_in_soil=True)
    # fingers are still stopped by the deeper floor
    shallow = CollisionChecker(r, margin=0.01, finger_soil_depth=0.0)
    assert any(k.first in finger_geoms and k.second == "soil_floor"
               for k in shallow.contacts(q_deep, fingers_in_soil=True))
    # a lower ground plane makes the same posture free
    c.set_ground(-0.3)
    assert not c.in_collision(q_deep) and not c.in_collision(q_deep, fingers_in_soil=True)


def test_self_collision_detected():
    """Folding the Franka elbow/wrist onto the upper arm collides; its own links never do at home."""
    r = load_robot("panda")
    c = CollisionChecker(r, ground_z=None)
    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(300):
        q = rng.uniform(r.limits.q_min, r.limits.q_max)
        cs = c.contacts(q)
        assert bool(cs) == c.in_collision(q)
        hits += bool(cs)
    assert 0 < hits < 300  # some random postures collide with the arm itself, not all


def test_scene_objects_and_allowed_links():
    r = load_robot("fr3")
    c = CollisionChecker(r)
    q = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, 0.03])))
    tcp = r.fk(q).translation
    n0 = c.n_pairs
    c.add_box("bin_wall", [0.02, 0.3, 0.3], pin.SE3(np.eye(3), tcp + [0.0, 0.0, 0.15]))
    assert c.n_pairs > n0 and "bin_wall" in c.objects
    assert c.in_collision(q)
    c.remove_object("bin_wall")
    assert not c.in_collision(q) and c.n_pairs == n0
    # the tuber being picked sits between the (open) fingers, close to their pads
    c.add_sphere("tuber", 0.035, tcp, allowed_links=[*r.gripper.finger_links, "fr3_hand"])
    assert not c.in_collision(q)
    c.add_sphere("tuber", 0.035, tcp)  # replaces it, now checked against the hand too
    assert any(k.second == "tuber" for k in c.contacts(q))
    c.add_convex("stone", np.array([[0.8, 0.3, 0.0], [0.85, 0.3, 0.0], [0.8, 0.35, 0.0], [0.8, 0.3, 0.05]]))
    with pytest.raises(InputError):
        c.add_box("ground", [1, 1, 1])
    with pytest.raises(InputError):
        c.add_sphere("x", 0.01, [0, 0, 0], allowed_links=["no_such_link"])


def test_interpolate_joint_path():
    q0, q1 = np.zeros(3), np.array([0.35, -0.1, 0.0])
    qs = interpolate_joint_path(q0, q1, 0.1)
    assert len(qs) == 5
    np.testing.assert_allclose(qs[0], q0)
    np.testing.assert_allclose(qs[-1], q1)
    assert np.max(np.abs(np.diff(qs, axis=0))) <= 0.1


@pytest.mark.parametrize("name", ["fr3", "panda", "ur5"])
def test_lever_arm_bounds_hold(name):
    """The two ingredients of the continuous check, measured: (1) no geometry point moves
    further than ``swept_bound`` along a straight joint motion (hull vertices / primitive
    centres tracked by forward kinematics at 200 samples); (2) no pair's distance changes
    faster than its weight row W allows (|d(q) − d(q0)| ≤ W·|q − q0|)."""
    r = load_robot(name)
    c = CollisionChecker(r)
    rng = np.random.default_rng(4)
    gm, data = c.geom_model, r.model.createData()
    gd = pin.GeometryData(gm)
    n_robot = c._lever.shape[1]
    pts = []
    for go in list(gm.geometryObjects)[:n_robot]:
        try:
            pts.append(np.asarray(go.geometry.points()))
        except AttributeError:
            pts.append(np.zeros((1, 3)))
    for _ in range(15):
        q0 = rng.uniform(r.limits.q_min, r.limits.q_max)
        q1 = q0 + rng.uniform(-0.3, 0.3, r.nq)
        bound = c.swept_bound(q0, q1)
        start = None
        moved = 0.0
        for s in np.linspace(0, 1, 200):
            pin.updateGeometryPlacements(r.model, data, gm, gd, q0 + s * (q1 - q0))
            world = [p @ gd.oMg[i].rotation.T + gd.oMg[i].translation for i, p in enumerate(pts)]
            if start is None:
                start = world
            moved = max(moved, max(float(np.max(np.linalg.norm(w - w0, axis=1)))
                                   for w, w0 in zip(world, start)))
        assert moved <= bound + 1e-9, (moved, bound)
        assert moved > 0.05 * bound  # the bound is not vacuous
        d0 = c._distances(q0)
        for s in (0.1, 0.5, 1.0):
            q = q0 + s * (q1 - q0)
            d = c._distances(q)
            finite = np.isfinite(d0) & np.isfinite(d)
            change = np.abs(d[finite] - d0[finite])
            allowed = (c._pair_weights @ np.abs(q - q0))[finite]
            assert np.all(change <= allowed + 3e-5), np.max(change - allowed)


@pytest.mark.parametrize("name", ["fr3", "ur5"])
def test_check_motion_is_conservative(name):
    """Random straight motions between free configurations: every one accepted keeps every
    margin at 1 mrad samples; motions whose midpoint collides are all refused, at a place that is
    within its margin (to the resolution)."""
    r = load_robot(name)
    c = CollisionChecker(r)
    rng = np.random.default_rng(9)
    accepted = refused = 0
    for _ in range(400):
        q0 = rng.uniform(r.limits.q_min, r.limits.q_max)
        q1 = np.clip(q0 + rng.uniform(-2.0, 2.0, r.nq), r.limits.q_min, r.limits.q_max)
        if c.in_collision(q0) or c.in_collision(q1):
            continue
        hit = c.check_motion(np.array([q0, q1]))
        if hit is None and accepted < 12:
            accepted += 1
            slack = min(float(np.min(c._distances(q) - c._pair_margins))
                        for q in interpolate_joint_path(q0, q1, 1e-3))
            assert slack >= -1e-9
        if accepted >= 12:
            break
    # through a colliding configuration: from it, step both ways until both ends are free
    while refused < 4:
        qm = rng.uniform(r.limits.q_min, r.limits.q_max)
        if not c.in_collision(qm):
            continue
        v = rng.normal(size=r.nq)
        for step in (0.2, 0.4, 0.8, 1.2):
            q0 = np.clip(qm - step * v, r.limits.q_min, r.limits.q_max)
            q1 = np.clip(qm + step * v, r.limits.q_min, r.limits.q_max)
            if not (c.in_collision(q0) or c.in_collision(q1)):
                break
        else:
            continue
        path = np.array([q0, qm, q1])
        hit = c.check_motion(path)
        assert hit is not None and 0.0 < hit.s < 1.0 and hit.contacts
        # the reported place is (to the resolution) where some pair first reaches its margin
        assert min(k.distance for k in hit.contacts) < c._pair_margins.max() + 1e-3
        refused += 1
    assert accepted >= 12, accepted


def test_check_motion_reports_the_first_collision():
    """A lowering motion through the ground: reported where the hand first reaches the margin,
    not at a later sample."""
    r = load_robot("fr3")
    c = CollisionChecker(r, margin=0.01)
    q_hi = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, 0.30])))
    q_lo = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, -0.20])), q_seed=q_hi)
    hit = c.check_motion(np.array([q_hi, q_lo]))
    assert hit is not None and hit.contacts
    assert not c.in_collision(q_hi + (hit.s - 0.01) * (q_lo - q_hi))
    assert min(k.distance for k in hit.contacts) < 0.0101
    assert c.first_collision(np.array([q_hi, q_lo])) == (0, hit.contacts)


def test_attached_object_rides_with_the_tcp():
    """A capsule carried in the TCP frame: allowed into the soil near the grasp like the
    fingers, kept off the ground afterwards, checked against scene objects, its placement follows
    forward kinematics, and adding / removing objects again and again does not grow the model."""
    import coal

    r = load_robot("fr3")
    c = CollisionChecker(r, margin=0.01)
    q = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, 0.03])))
    q_up = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, 0.25])), q_seed=q)
    along_x = pin.SE3(pin.utils.rotate("y", np.pi / 2), np.zeros(3))  # capsule axis = tool x
    c.attach("tuber", coal.Capsule(0.025, 0.12), along_x)
    assert c.attached == ["tuber"]
    # 3 cm grasp height - 2.5 cm radius: 5 mm above the soil, inside the 1 cm margin
    assert not c.in_collision(q, fingers_in_soil=True)
    assert [k.second for k in c.contacts(q)] == ["attached:tuber"] and c.in_collision(q)
    assert not c.in_collision(q_up)
    # it moves with the TCP: its world placement is world_T_tcp * tcp_T_object
    gd = pin.GeometryData(c.geom_model)
    data = r.model.createData()
    pin.updateGeometryPlacements(r.model, data, c.geom_model, gd, q_up)
    gid = c.geom_model.getGeometryId("attached:tuber")
    np.testing.assert_allclose(gd.oMg[gid].homogeneous, (r.fk(q_up) * along_x).homogeneous, atol=1e-12)
    # a box 5 cm beside the capsule's end (the hand and fingers are narrower than the tuber)
    end = (r.fk(q_up) * along_x).act(np.array([0.0, 0.0, 0.085]))
    c.add_box("stone", [0.03, 0.03, 0.03], pin.SE3(np.eye(3), end))
    hit = c.contacts(q_up)
    assert hit and {k.first for k in hit} | {k.second for k in hit} >= {"attached:tuber", "stone"}
    assert all("attached:tuber" in (k.first, k.second) for k in hit)  # nothing else touches it
    lift = c.check_motion(np.array([q, q_up]), fingers_in_soil=True)
    assert lift is not None and "stone" in (lift.contacts[0].first, lift.contacts[0].second)
    c.detach("tuber")
    assert not c.in_collision(q_up) and c.attached == []
    n = len(c.geom_model.geometryObjects)
    with c.batch():
        for _ in range(10):
            c.remove_object("stone")
            c.add_box("stone", [0.03, 0.03, 0.03], pin.SE3(np.eye(3), end))
            c.attach("tuber", coal.Capsule(0.025, 0.12), along_x)
            c.detach("tuber")
    assert len(c.geom_model.geometryObjects) == n
    with pytest.raises(InputError):
        c.attach("stone", coal.Sphere(0.01))  # the name of a scene object


def test_in_collision_always_has_contacts():
    """A pair closer than the distance tolerance (inside 'touching' by less than DISTANCE_TOL):
    in_collision, check_motion and contacts agree, so a refused configuration always names its
    contacts (they used different comparisons, and the sequence planner read contacts()[0])."""
    from sp_motion.collision import DISTANCE_TOL

    r = load_robot("fr3")
    q = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, 0.30])))
    c = CollisionChecker(r, margin=0.01, ground_z=None)
    c.add_box("slab", [2.0, 2.0, 0.1], pin.SE3.Identity(), margin=0.0)
    gap = c.min_distance(q)
    assert "slab" in (gap.first, gap.second) and gap.distance > 0.05
    # raise the slab until the closest pair is DISTANCE_TOL / 2 apart
    c.add_box("slab", [2.0, 2.0, 0.1], pin.SE3(np.eye(3), np.array([0.0, 0.0, gap.distance - DISTANCE_TOL / 2])),
              margin=0.0)
    assert c.in_collision(q)
    assert c.contacts(q), "a refused configuration must name its contacts"
    hit = c.check_motion(np.array([q, q]))
    assert hit is not None and hit.contacts


def _cluttered_checker(r):
    """A checker with boxes, spheres, a capsule, a hull and a carried capsule around a grasp."""
    import coal

    c = CollisionChecker(r, margin=0.01)
    rng = np.random.default_rng(4)
    for k in range(6):
        at = np.r_[rng.uniform(0.3, 0.6), rng.uniform(-0.3, 0.3), 0.05]
        c.add_box(f"box{k}", rng.uniform(0.03, 0.2, 3), pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-1, 1, 3)), at))
    for k in range(4):
        c.add_sphere(f"ball{k}", 0.03, np.r_[rng.uniform(0.3, 0.6), rng.uniform(-0.3, 0.3), 0.03], margin=0.0)
    c.add_cylinder("post", 0.02, 0.3, pin.SE3(np.eye(3), np.array([0.45, 0.25, 0.15])))
    c.add_convex("rock", rng.uniform(-0.03, 0.03, (20, 3)) + np.array([0.5, -0.1, 0.03]))
    c.add_object("tuber", coal.Capsule(0.025, 0.06), pin.SE3(np.eye(3), np.array([0.5, 0.0, 0.03])),
                 margin=0.0, allowed_links=["fr3_hand", "fr3_leftfinger", "fr3_rightfinger"])
    c.attach("carried", coal.Capsule(0.02, 0.05), pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.02])))
    return c


def test_broad_phase_bounds_are_exact_near_and_lower_bounds_far():
    """The broad phase gives a pair's exact distance whenever it is within its margin plus
    BROAD_PHASE_GAP, else a lower bound above that: at random and near-grasp configurations,
    in both soil modes."""
    from sp_motion.collision import BROAD_PHASE_GAP

    r = load_robot("fr3")
    c = _cluttered_checker(r)
    rng = np.random.default_rng(2)
    q_low = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, 0.06])))
    qs = [rng.uniform(r.limits.q_min, r.limits.q_max) for _ in range(60)]
    qs += [q_low + rng.normal(scale=0.05, size=r.nq) for _ in range(60)]
    near_seen = far_seen = 0
    for soil in (False, True):
        c._set_mode(soil)
        for q in qs:
            exact, bound = c._distances(q), c._bounds(q)
            assert np.array_equal(np.isinf(exact), np.isinf(bound))
            near = bound < c._pair_margins + BROAD_PHASE_GAP
            assert np.array_equal(bound[near], exact[near])
            assert np.all(bound[~near] <= exact[~near])
            near_seen += int(np.sum(near & np.isfinite(bound)))
            far_seen += int(np.sum(~near))
            assert c.in_collision(q, soil) == bool(np.any(exact < c._pair_margins))
    assert near_seen > 0 and far_seen > near_seen


def test_broad_phase_leaves_motion_checks_unchanged(monkeypatch):
    """check_motion with the broad phase gives the same answers (place, configuration,
    contacts) as with every pair computed exactly (an infinite gap)."""
    import sp_motion.collision as collision

    r = load_robot("fr3")
    c = _cluttered_checker(r)
    rng = np.random.default_rng(5)
    q_low = solve_ik(r, pin.SE3(DOWN, np.array([0.5, 0.0, 0.06])))
    motions = []
    for _ in range(25):
        q0 = q_low + rng.normal(scale=0.3, size=r.nq)
        q1 = np.clip(q0 + rng.uniform(-1.0, 1.0, r.nq), r.limits.q_min, r.limits.q_max)
        motions.append(np.array([q0, 0.5 * (q0 + q1) + rng.normal(scale=0.1, size=r.nq), q1]))

    def answers():
        out = []
        for path in motions:
            for soil in (False, True):
                hit = c.check_motion(path, soil)
                out.append(None if hit is None else
                           (hit.s, hit.q.tobytes(), [(k.first, k.second, k.distance) for k in hit.contacts]))
        return out

    with_broad = answers()
    monkeypatch.setattr(collision, "BROAD_PHASE_GAP", np.inf)
    c._recent_bounds.clear()
    assert answers() == with_broad
    assert any(a is None for a in with_broad) and any(a is not None for a in with_broad)


def test_scene_changes_without_new_collision_data_answer_as_a_fresh_checker():
    """Re-adding an object with the same shape (other place, margin, allowed links), removing
    one, attaching and detaching: the checker keeps its collision data where it can, and answers
    exactly (same distances, bit for bit) as a checker built from scratch with that scene."""
    import coal

    r = load_robot("fr3")
    rng = np.random.default_rng(8)
    hull_pts = rng.uniform(-0.03, 0.03, (20, 3)) + np.array([0.5, -0.1, 0.03])
    fingers = ["fr3_hand", "fr3_leftfinger", "fr3_rightfinger"]

    def scene(c, step):
        c.add_box("wall", [0.02, 0.4, 0.2], pin.SE3(np.eye(3), np.array([0.6, 0.0, 0.1])))
        c.add_object("tuber", coal.Capsule(0.025, 0.06),
                     pin.SE3(np.eye(3), np.array([0.5, 0.0, 0.03 + 0.01 * step])),
                     margin=0.0 if step % 2 else 0.005, allowed_links=fingers if step % 2 else ())
        if step < 2:
            c.add_convex("rock", hull_pts)
        if step == 1:
            c.attach("carried", coal.Capsule(0.02, 0.05), pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.02])))

    c = CollisionChecker(r, margin=0.01)
    qs = [rng.uniform(r.limits.q_min, r.limits.q_max) for _ in range(20)]
    for step in range(4):
        with c.batch():
            scene(c, step)
            if step >= 2:
                c.remove_object("rock")
                c.detach("carried")
        fresh = CollisionChecker(r, margin=0.01)
        scene(fresh, step)
        assert c.n_pairs == fresh.n_pairs
        name = {tuple(p): k for k, p in enumerate(fresh._pairs)}
        live = [k for k in range(len(c._pairs)) if c._live[k]]
        to_fresh = [name[c._pairs[k]] for k in live]
        assert np.array_equal(c._pair_margins[live], fresh._pair_margins[to_fresh])
        for soil in (False, True):
            for q in qs:
                a, b = c._distances(q), fresh._distances(q)
                assert np.array_equal(a[live], b[to_fresh])
                assert np.all(np.isinf(np.delete(a, live)))
                assert c.in_collision(q, soil) == fresh.in_collision(q, soil)
    data = c.geom_data
    c.add_object("tuber", coal.Capsule(0.025, 0.06), pin.SE3(np.eye(3), np.array([0.4, 0.1, 0.03])), margin=0.0)
    c.remove_object("wall")
    assert c.geom_data is data  # no new collision data for these
    c.add_object("tuber", coal.Capsule(0.03, 0.06), pin.SE3(np.eye(3), np.array([0.4, 0.1, 0.03])))
    assert c.geom_data is not data  # another shape: new data
