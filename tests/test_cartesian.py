"""Straight TCP lines: waypoints on the line, bounded joint steps, and ≤ 1 mm at 1 kHz once timed."""

import numpy as np
import pinocchio as pin
import pytest

from sp_motion.cartesian import cartesian_line, distance_to_segment, line_pose
from sp_motion.errors import CartesianPathError
from sp_motion.ik import IKSolver
from sp_motion.robot import load_robot
from sp_motion.timing import time_path

DOWN = np.diag([1.0, -1.0, -1.0])


def _line(name, p0, p1, R=DOWN, **kw):
    r = load_robot(name)
    ik = IKSolver(r)
    T0, T1 = pin.SE3(R, np.asarray(p0, float)), pin.SE3(R, np.asarray(p1, float))
    q0 = ik.solve_many(T0, [r.q_home]).q
    return r, cartesian_line(ik, q0, T0, T1, **kw)


@pytest.mark.parametrize("name", ["fr3", "panda", "ur5"])
def test_timed_line_stays_within_1mm_at_1khz(name):
    """Approach-like (down 10 cm) and lift-like (up 15 cm) lines, timed by toppra, sampled at
    1 kHz: every TCP sample lies within 1 mm of the straight segment, orientation within 0.1°."""
    for p0, p1 in (([0.5, 0.1, 0.13], [0.5, 0.1, 0.03]), ([0.45, -0.15, 0.03], [0.45, -0.15, 0.18])):
        r, line = _line(name, p0, p1)
        assert line.max_deviation < 1e-3
        piece = time_path(line.q, r.limits, path_points=line.points, path_speed_max=0.25)
        t = np.arange(0.0, piece.duration, 1e-3)
        q, _, _ = piece.sample(t)
        data = r.data()
        pts, rot_err = [], []
        for qk in q:
            pin.framesForwardKinematics(r.model, data, qk)
            M = data.oMf[r.tcp_frame_id]
            pts.append(M.translation.copy())
            rot_err.append(np.linalg.norm(pin.log3(M.rotation.T @ DOWN)))
        dev = distance_to_segment(np.array(pts), np.array(p0), np.array(p1))
        assert dev.max() <= 1e-3, f"{name}: {dev.max() * 1e3:.3f} mm"
        assert np.degrees(max(rot_err)) <= 0.1
        # and the TCP really travels the whole line
        np.testing.assert_allclose(pts[0], p0, atol=1e-4)
        np.testing.assert_allclose(r.fk(piece.sample(piece.duration)[0]).translation, p1, atol=1e-4)


def test_waypoints_continuous_and_on_line():
    r, line = _line("fr3", [0.4, 0.0, 0.25], [0.6, 0.1, 0.05], step=0.02, max_joint_step=0.1)
    assert len(line.q) >= 15  # 0.3 m at ≤ 2 cm
    assert np.max(np.abs(np.diff(line.q, axis=0))) <= 0.1 + 1e-12
    for q, p in zip(line.q, line.points):
        assert np.linalg.norm(r.fk(q).translation - p) <= 1e-4
    assert np.all(r.limits.within(line.q))


def test_line_pose_interpolates():
    T0 = pin.SE3(DOWN, np.array([0.5, 0.0, 0.1]))
    T1 = pin.SE3(pin.utils.rotate("z", 0.4) @ DOWN, np.array([0.5, 0.2, 0.1]))
    M = line_pose(T0, T1, 0.5)
    np.testing.assert_allclose(M.translation, [0.5, 0.1, 0.1])
    assert np.linalg.norm(pin.log3(T0.rotation.T @ M.rotation)) == pytest.approx(0.2)


def test_line_out_of_reach_raises():
    with pytest.raises(CartesianPathError, match="IK fails"):
        _line("panda", [0.5, 0.0, 0.1], [1.4, 0.0, 0.1])
