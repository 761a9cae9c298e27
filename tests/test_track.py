"""perception.track: earlier detections kept where the depth has not changed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from perception.camera import Camera
from perception.scenes.io import DEMO_SCENE, load_scene
from perception.track import Unchanged, carry_over, unchanged
from sp_motion.errors import InputError
from sp_motion.pipeline import perceive


@pytest.fixture(scope="module")
def demo():
    data = load_scene(DEMO_SCENE)
    result = perceive(data.rgb, data.depth_m, Camera.from_yaml(data.camera_path), mask=data.mask)
    assert len(result.detections) >= 2
    return data.depth_m.astype(float), result


def _noisy(depth, seed=0, sigma=0.001):
    """Another look at the same bed: fresh sensor noise (1 mm), the holes kept."""
    rng = np.random.default_rng(seed)
    return np.where(depth > 0, depth + rng.normal(0.0, sigma, depth.shape), 0.0)


def _removed(depth, det):
    """The tuber taken away: the soil's depth (the median just outside its mask) inside its mask."""
    import cv2

    m = det.instance.full_mask(depth.shape)
    ring = cv2.dilate(m.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool) & ~m & (depth > 0)
    out = depth.copy()
    out[m] = np.median(depth[ring]) + 0.005  # the soil lies below the tuber's surface everywhere
    return out


def test_unchanged_sees_noise_as_no_change_and_a_removed_or_moved_tuber_as_change(demo):
    depth, result = demo
    det = result.detections[0]
    assert unchanged(det, depth, _noisy(depth))
    assert not unchanged(det, depth, _removed(depth, det))
    shifted = np.roll(depth, 20, axis=1)  # the bed moved 20 px (~2 cm)
    assert not unchanged(det, depth, shifted)
    holes = depth.copy()
    holes[det.instance.full_mask(depth.shape)] = 0.0
    assert not unchanged(det, depth, holes)  # no depth: nothing is known
    with pytest.raises(InputError):
        unchanged(det, depth, depth[:-1])


def test_carry_over_keeps_only_what_the_new_look_misses_and_did_not_move(demo):
    depth, result = demo
    earlier = [(d, depth) for d in result.detections]
    lost = result.detections[0]
    now = dataclasses.replace(result, detections=list(result.detections[1:]))
    back = carry_over(earlier, now, _noisy(depth, 1))
    assert [id(d) for d in back] == [id(lost)]  # the others are covered by the new look
    # taken away in the meantime: not carried over
    assert carry_over(earlier, now, _removed(_noisy(depth, 2), lost)) == []
    # a weak detection is not carried over
    weak = dataclasses.replace(lost, score=0.5)
    assert carry_over([(weak, depth)], now, _noisy(depth, 3)) == []
    # a stricter rule refuses the noise itself
    assert carry_over(earlier, now, _noisy(depth, 4, 0.004), rule=Unchanged(median_m=0.001)) == []
