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
