"""Grasp policy: how deep the fingers go below the seen top, within fingertip and palm clearances."""

import numpy as np
import pytest

from sp_motion.grasp import Grasp
from sp_motion.grasp_policy import ClassGrasp, GraspPolicy


def _grasp(top, shape_class="A"):
    return Grasp([0.5, 0.0, top], [1.0, 0.0, 0.0], width=0.05, length=0.2, shape_class=shape_class)


def test_the_fingers_close_at_half_the_height_within_the_clearances():
    pol = GraspPolicy()
    # a 60 mm tall tuber: half its height is 30 mm down, which is also where the palm keeps 15 mm
    g = pol.apply(_grasp(0.06))
    assert g.meta["grasp_depth"] == pytest.approx(0.03)
    assert g.point[2] + pol.palm_above_tcp - 0.06 >= pol.palm_clearance - 1e-12
    # a 20 mm tall one: the fingertips stay tip_clearance above the soil
    low = pol.apply(_grasp(0.02))
    assert low.point[2] - pol.finger_below_tcp == pytest.approx(pol.tip_clearance)
    # per class: class C at 0.7 of the height
    pol_c = GraspPolicy(classes={"C": ClassGrasp(height_fraction=0.7)})
    assert pol_c.apply(_grasp(0.06, "C")).meta["grasp_depth"] == pytest.approx(0.3 * 0.06)


def test_the_palm_keeps_its_clearance_from_a_tuber_rising_towards_one_end():
    """A tuber lying with one end on another: its seen top rises 10 mm within the palm's reach.
    With its seen points the policy grasps 10 mm higher, and the palm then clears every point
    within reach (checked on the points themselves); without them it would not."""
    pol = GraspPolicy()
    s = np.linspace(-0.12, 0.12, 241)
    top = 0.06 + 0.125 * np.clip(s, 0.0, None)  # flat, then rising: +10 mm at 8 cm
    pts = np.column_stack([0.5 + s, np.zeros_like(s), top])
    g0 = pol.apply(_grasp(0.06))
    g = pol.apply(_grasp(0.06), points=pts)
    near = pts[np.abs(s) <= pol.palm_reach]
    assert g.meta["top_near_m"] == pytest.approx(np.percentile(near[:, 2], 97))
    assert g.point[2] > g0.point[2] + 0.009
    assert g.point[2] + pol.palm_above_tcp - np.percentile(near[:, 2], 97) >= pol.palm_clearance - 1e-9
    assert g0.point[2] + pol.palm_above_tcp - near[:, 2].max() < pol.palm_clearance  # the old depth would not clear
    # points beyond the reach do not matter
    far = pts.copy()
    far[np.abs(s) > pol.palm_reach, 2] += 0.05
    assert pol.apply(_grasp(0.06), points=far).point[2] == pytest.approx(g.point[2])


def test_apply_to_a_perceived_bed_with_its_depth():
    from perception.obstacles import tuber_points
    from perception.scenes.io import DEMO_SCENE, load_scene
    from sp_motion.pipeline import perceive

    data = load_scene(DEMO_SCENE)
    res = perceive(data.rgb, data.depth_m, data.camera_model(), mask=data.mask)
    seen = {id(d): (d.grasp.point.copy(), tuber_points(d, res.camera, data.depth_m)) for d in res.detections}
    pol = GraspPolicy()
    pol.apply_to(res, 0.0, data.depth_m)
    assert res.detections
    for d in res.detections:
        p0, pts = seen[id(d)]
        near = pts[np.abs((pts - p0) @ d.grasp.axis) <= pol.palm_reach]
        assert d.grasp.meta["top_near_m"] == pytest.approx(np.percentile(near[:, 2], 97))
        assert d.grasp.point[2] <= p0[2]
        room = d.grasp.point[2] + pol.palm_above_tcp - d.grasp.meta["top_near_m"]
        assert room >= pol.palm_clearance - 1e-9 or d.grasp.meta["grasp_depth"] == 0.0
        assert d.grasp.meta["palm_clear"] == (room >= pol.palm_clearance - 1e-9)
    # the bed's tubers lie on the soil: every one is grasped below its top, the palm clear
    assert all(d.grasp.meta["grasp_depth"] > 0.01 and d.grasp.meta["palm_clear"] for d in res.detections)


def test_bad_points_are_one_clear_error():
    from sp_motion.errors import InputError

    with pytest.raises(InputError, match=r"points must be \(N, 3\)"):
        GraspPolicy().apply(_grasp(0.06), points=np.zeros((5, 2)))
    assert GraspPolicy().top_near(_grasp(0.06), np.zeros((5, 3))) is None  # too few to trust
