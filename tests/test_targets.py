"""Grasp -> candidate TCP poses: closing ⟂ object axis, approach modes, flip, offsets, poses."""

import math

import numpy as np
import pinocchio as pin
import pytest

from sp_motion.errors import InputError
from sp_motion.grasp import Grasp
from sp_motion.targets import (
    approach_direction,
    approach_distances,
    closing_extent,
    grasp_candidates,
    grasp_frame,
    pick_poses,
)


def _random_grasps(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield Grasp(rng.uniform([0.3, -0.2, 0.0], [0.7, 0.2, 0.1]), rng.normal(size=3),
                    camera_origin=[0.5, 0.0, 0.7])


def _assert_rotation(R):
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("mode", ["top_down", "camera_ray", "vector"])
def test_closing_axis_perpendicular_to_object_axis(mode):
    for g in _random_grasps(50):
        cands = grasp_candidates(g, approach_mode=mode, approach_vector=[0.3, 0.1, -1.0],
                                 tilt_offsets=[math.radians(20), math.radians(-20)])
        assert len(cands) == 6
        for c in cands:
            R = c.pose.rotation
            _assert_rotation(R)
            assert abs(R[:, 1] @ g.axis) < 1e-9, c.name  # fingers close across the object
            np.testing.assert_allclose(c.pose.translation, g.point)
            np.testing.assert_allclose(np.cross(R[:, 1], R[:, 2]), R[:, 0], atol=1e-12)


def test_approach_modes():
    g = Grasp([0.5, 0.1, 0.03], [1, 0, 0], camera_origin=[0.5, 0.0, 0.7])
    np.testing.assert_allclose(approach_direction(g), [0, 0, -1])
    ray = g.point - g.camera_origin
    np.testing.assert_allclose(approach_direction(g, "camera_ray"), ray / np.linalg.norm(ray))
    np.testing.assert_allclose(approach_direction(g, "vector", [0, 0, -2]), [0, 0, -1])
    # tilt leans the approach about the object axis (x): it stays ⟂ x and is 30° off vertical
    a = approach_direction(g, tilt=math.radians(30))
    assert abs(a @ [1, 0, 0]) < 1e-12
    assert math.degrees(math.acos(-a[2])) == pytest.approx(30.0)
    with pytest.raises(InputError, match="camera_origin"):
        approach_direction(Grasp([0.5, 0, 0], [1, 0, 0]), "camera_ray")
    with pytest.raises(InputError, match="non-zero"):
        approach_direction(g, "vector", [0, 0, 0])
    with pytest.raises(InputError, match="approach mode"):
        approach_direction(g, "sideways")
    with pytest.raises(InputError, match="base frame"):
        approach_direction(Grasp([0.5, 0, 0.5], [1, 0, 0], frame="camera"))


def test_flip_is_half_turn_about_approach():
    g = Grasp([0.5, 0.0, 0.03], [1, 1, 0])
    nominal, flip = grasp_candidates(g)
    assert not nominal.flip and flip.flip
    np.testing.assert_allclose(flip.approach, nominal.approach, atol=1e-12)
    np.testing.assert_allclose(flip.closing, -nominal.closing, atol=1e-12)
    rel = nominal.pose.actInv(flip.pose)
    assert np.linalg.norm(pin.log3(rel.rotation)) == pytest.approx(math.pi)
    assert grasp_candidates(g, symmetric=False)[0].name == "nominal"
    assert len(grasp_candidates(g, symmetric=False)) == 1


def test_top_down_frame_for_horizontal_axis():
    T = grasp_frame([0.5, 0, 0.03], [1, 0, 0], [0, 0, -1])
    np.testing.assert_allclose(T.rotation[:, 2], [0, 0, -1])
    assert abs(T.rotation[:, 1] @ [1, 0, 0]) < 1e-12
    # object axis parallel to the approach: still a valid frame
    T2 = grasp_frame([0.5, 0, 0.03], [0, 0, 1], [0, 0, -1])
    _assert_rotation(T2.rotation)


def test_yaw_offsets_are_tier_2_and_rotate_about_approach():
    g = Grasp([0.5, 0.0, 0.03], [1, 0, 0])
    cands = grasp_candidates(g, yaw_offsets=[math.radians(10)])
    yaw = [c for c in cands if c.yaw]
    assert {c.tier for c in yaw} == {2}
    for c in yaw:
        assert math.degrees(math.asin(abs(c.closing @ g.axis))) == pytest.approx(10.0)
        np.testing.assert_allclose(c.approach, [0, 0, -1], atol=1e-12)


def _extent_by_sampling(width, length, yaw, pad, offset=0.0):
    """Independent re-check: points on the capsule's outline (circles along its axis segment,
    its middle ``offset`` along the axis from the tool centre point), in tool coordinates (x
    along the pads, y closing); the fingers close symmetrically about the tool centre point, so
    they open to twice the largest |y| among the points within the pads' band |x| <= pad / 2."""
    r, h = width / 2, max(0.0, (length or 0.0) / 2 - width / 2)
    u = np.array([math.cos(yaw), math.sin(yaw)])  # the object axis, yaw off tool x
    s = offset + np.linspace(-h, h, 801)[:, None, None]
    phi = np.linspace(0, 2 * np.pi, 20001)[None, :, None]
    P = s * u + r * np.concatenate([np.cos(phi), np.sin(phi)], axis=2)
    inside = np.abs(P[..., 0]) <= pad / 2 + 1e-12
    return 2 * np.abs(P[..., 1][inside]).max()


@pytest.mark.parametrize("width,length,yaw_deg,pad,offset", [
    (0.064, 0.233, 50, 0.002, 0.0), (0.064, 0.233, 25, 0.017, 0.0), (0.05, 0.07, 60, 0.017, 0.0),
    (0.06, 0.06, 40, 0.022, 0.0), (0.04, 0.30, 0, 0.017, 0.0), (0.05, 0.10, 89.9, 0.017, 0.0),
    (0.04, 0.09, 50, 0.03, 0.0), (0.05, 0.08, -50, 0.017, 0.02), (0.05, 0.10, 50, 0.017, -0.02),
    (0.06, 0.25, 25, 0.017, 0.06), (0.05, None, 30, 0.017, 0.0), (0.05, 0.04, 45, 0.2, 0.0),
    (0.05, 0.25, 0, 0.017, 0.06)])
def test_closing_extent_is_what_lies_between_the_pads(width, length, yaw_deg, pad, offset):
    got = closing_extent(width, length, math.radians(yaw_deg), pad, offset)
    assert got == pytest.approx(_extent_by_sampling(width, length, math.radians(yaw_deg), pad, offset), abs=1e-4)
    if not offset:
        assert got >= width - 1e-12


def test_candidates_carry_what_lies_between_the_fingers():
    g = Grasp([0.5, 0.0, 0.03], [1, 0, 0], width=0.064, length=0.233)
    cands = grasp_candidates(g, yaw_offsets=[math.radians(25), math.radians(50)], pad_width=0.017)
    across = {round(math.degrees(c.yaw)): c.across for c in cands}
    assert across[0] == pytest.approx(0.064)
    yaw = math.radians(25)
    assert across[25] == pytest.approx(0.064 / math.cos(yaw) + 0.017 * math.tan(yaw))
    assert across[50] > 0.08  # a 50° yaw would need more than a Franka hand opens
    assert all(c.across is None for c in grasp_candidates(Grasp([0.5, 0.0, 0.03], [1, 0, 0])))
    # slid off the middle of a short tuber, a turned grasp must open wider than at its middle
    short = Grasp([0.5, 0.0, 0.03], [1, 0, 0], width=0.05, length=0.08)
    slid = grasp_candidates(short, yaw_offsets=[math.radians(50)], slide_offsets=[0.02], pad_width=0.017)
    at = {(round(math.degrees(c.yaw)), round(c.slide, 3)): c.across for c in slid}
    assert at[(50, 0.02)] == pytest.approx(_extent_by_sampling(0.05, 0.08, math.radians(50), 0.017, 0.02), abs=1e-4)
    assert at[(50, 0.02)] > at[(50, 0.0)] + 0.01 and at[(50, 0.02)] > 0.08
    with pytest.raises(InputError, match="pad_width"):
        grasp_candidates(short, pad_width=-0.01)


def test_pick_poses():
    g = Grasp([0.5, 0.1, 0.03], [1, 0.5, 0])
    c = grasp_candidates(g, approach_mode="vector", approach_vector=[0.2, 0, -1])[0]
    poses = pick_poses(c, 0.1, 0.15, retreat=[0, 0.2, 0])
    np.testing.assert_allclose(poses.pregrasp.translation, g.point - 0.1 * c.approach)
    np.testing.assert_allclose(poses.lift.translation, g.point + [0, 0, 0.15])
    np.testing.assert_allclose(poses.retreat.translation, g.point + [0, 0.2, 0.15])
    for p in poses.as_dict().values():
        np.testing.assert_allclose(p.rotation, c.pose.rotation)


def test_approach_distances_min_max():
    assert approach_distances(0.1, 0.04, 3) == pytest.approx([0.1, 0.07, 0.04])
    assert approach_distances(0.1, 0.1) == [0.1]
    with pytest.raises(InputError):
        approach_distances(0.1, 0.2)
    with pytest.raises(InputError):
        approach_distances(float("nan"), 0.01)


def test_grasp_dict_round_trip():
    g = Grasp([0.5, 0.1, 0.03], [0.0, 2.0, 0.0], width=0.05, score=0.7, length=0.12, pixel=(320, 241),
              camera_origin=[0.5, 0.0, 0.7], shape_class="A", meta={"id": 3})
    back = Grasp.from_dict(g.to_dict())
    np.testing.assert_array_equal(back.point, g.point)
    np.testing.assert_array_equal(back.axis, [0.0, 1.0, 0.0])  # normalised
    assert (back.width, back.score, back.length, back.pixel, back.shape_class, back.meta) == \
        (0.05, 0.7, 0.12, (320.0, 241.0), "A", {"id": 3})


@pytest.mark.parametrize("d, match", [
    ({"point": [0.5, 0, 0]}, "missing axis"),
    ([0.5, 0, 0], "must be a mapping"),
    ({"point": [0.5, 0, 0], "axis": [1, 0, 0], "width": "wide"}, "width must be a number"),
    ({"point": [0.5, 0, 0], "axis": [1, 0, 0], "width": float("nan")}, "width must be finite"),
    ({"point": [0.5, 0, 0], "axis": [1, 0, 0], "length": -0.1}, "length must be a non-negative"),
    ({"point": [0.5, 0, 0], "axis": [1, 0, 0], "score": "high"}, "score must be a number"),
    ({"point": [0.5, 0, 0], "axis": [1, 0, 0], "score": float("inf")}, "score must be finite"),
    ({"point": [0.5, 0, 0], "axis": [1, 0, 0], "pixel": [3]}, "pixel must be \\(u, v\\)"),
])
def test_bad_grasp_dicts_are_input_errors(d, match):
    with pytest.raises(InputError, match=match):
        Grasp.from_dict(d)


def test_slide_offsets_move_the_point_along_the_axis_one_tier_per_distance():
    axis = np.array([1.0, 1.0, 0.2]) / np.linalg.norm([1.0, 1.0, 0.2])
    g = Grasp([0.5, 0.0, 0.03], axis, length=0.20)
    base = grasp_candidates(g, tilt_offsets=[math.radians(20)], yaw_offsets=[math.radians(25)])
    cands = grasp_candidates(g, tilt_offsets=[math.radians(20)], yaw_offsets=[math.radians(25)],
                             slide_offsets=[0.04, -0.02, 0.02, 0.07])  # 0.07 > 0.3 L: left out
    assert len(cands) == 4 * len(base)
    assert [c.name for c in cands[:len(base)]] == [c.name for c in base]
    by_slide = {}
    for c in cands[len(base):]:
        by_slide.setdefault(round(c.slide, 6), []).append(c)
    assert sorted(by_slide) == [-0.02, 0.02, 0.04]
    assert {c.tier for c in by_slide[0.02]} == {c.tier for c in by_slide[-0.02]} == {3}
    assert {c.tier for c in by_slide[0.04]} == {4}
    for s, group in by_slide.items():
        assert [c.name.split("_slide")[0] for c in group] == [c.name for c in base]
        for c, b in zip(group, base, strict=True):
            np.testing.assert_allclose(c.pose.translation, g.point + s * axis, atol=1e-12)
            np.testing.assert_allclose(c.pose.rotation, b.pose.rotation, atol=1e-12)
            assert f"_slide{s * 1e3:+.0f}mm" in c.name
    # without a length nothing may slide (the point could leave the tuber)
    assert len(grasp_candidates(Grasp([0.5, 0.0, 0.03], axis), slide_offsets=[0.02])) == 2


def test_yawed_candidates_slide_no_farther_than_the_limit():
    g = Grasp([0.5, 0.0, 0.03], [1, 0, 0], width=0.05, length=0.25)
    kw = dict(yaw_offsets=[math.radians(25)], slide_offsets=[0.02, -0.02, 0.04, -0.04])
    every = grasp_candidates(g, **kw)
    kept = grasp_candidates(g, yawed_slide_max=0.02, **kw)
    def key(c):
        return round(math.degrees(c.yaw)), round(c.slide, 3)

    assert {key(c) for c in every} - {key(c) for c in kept} == {(25, 0.04), (25, -0.04)}
    assert all(abs(c.slide) <= 0.02 + 1e-12 for c in kept if c.yaw)
    assert any(abs(c.slide) == pytest.approx(0.04) for c in kept if not c.yaw)
