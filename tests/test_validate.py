"""validate_trajectory: accepts timed plans, names joint/time/value of every kind of violation."""

import numpy as np
import pytest

from sp_motion.errors import ValidationError
from sp_motion.limits import JointLimits
from sp_motion.timing import time_path
from sp_motion.trajectory import Trajectory, hold
from sp_motion.validate import Tolerances, validate_samples, validate_trajectory

NQ = 3
LIM = JointLimits(np.full(NQ, -2.0), np.full(NQ, 2.0), np.array([1.0, 1.5, 2.0]),
                  np.array([5.0, 6.0, 7.0]), np.full(NQ, 1000.0))
NAMES = ["shoulder", "elbow", "wrist"]


def plan():
    q0, q1 = np.zeros(NQ), np.array([0.5, -0.4, 0.8])
    wp = q1 + np.linspace(0, 1, 6)[:, None] * (np.array([0.1, 0.2, 0.3]) - q1)
    return Trajectory.from_pieces([("transfer", time_path(np.array([q0, q1]), LIM)),
                                   ("grasp", hold(q1, 0.2)),
                                   ("lift", time_path(wp, LIM))])


def samples():
    return plan().sample_uniform(1e-3)


def test_valid_plan_passes_with_correct_ratios():
    traj = plan()
    rep = validate_trajectory(traj, LIM, joint_names=NAMES)
    t, q, qd, qdd = traj.sample_uniform(1e-3)
    np.testing.assert_allclose(rep.qd_ratio, np.abs(qd).max(0) / LIM.qd_max)
    np.testing.assert_allclose(rep.qdd_ratio, np.abs(qdd).max(0) / LIM.qdd_max)
    assert rep.max_ratios["qdd"] <= 1.0 and rep.max_ratios["qdd"] > 0.9
    assert rep.n_samples == t.size and rep.dt == pytest.approx(1e-3)
    assert "samples" in rep.summary()


def _expect(t, q, qd, qdd, match):
    with pytest.raises(ValidationError, match=match):
        validate_samples(t, q, qd, qdd, LIM, joint_names=NAMES)


def test_velocity_violation_names_joint_time_and_value():
    t, q, qd, qdd = samples()
    k = 400
    qd = qd.copy()
    qd[k, 1] = 1.7
    with pytest.raises(ValidationError) as e:
        validate_samples(t, q, qd, qdd, LIM, joint_names=NAMES)
    msg = str(e.value)
    assert "velocity" in msg and "elbow" in msg and f"t={t[k]:.4f}" in msg and "1.7" in msg


def test_acceleration_and_position_violations():
    t, q, qd, qdd = samples()
    bad = qdd.copy()
    bad[300, 2] = -7.5
    _expect(t, q, qd, bad, "acceleration of joint 2 \\(wrist\\)")
    bad = q.copy()
    bad[:, 0] += 1.7  # shifts the whole path beyond q_max = 2 somewhere
    _expect(t, bad, qd, qdd, "position of joint 0")


def test_jump_and_inconsistent_derivatives_are_caught():
    t, q, qd, qdd = samples()
    bad = q.copy()
    bad[500:, 0] += 0.01
    _expect(t, bad, qd, qdd, "position jump")
    _expect(t, q, qd * 0.8, qdd, "velocity inconsistent")
    _expect(t, q, qd, qdd * 0.5, "acceleration inconsistent")


def test_not_at_rest_and_non_finite():
    t, q, qd, qdd = samples()
    n = t.size // 3  # cut in the middle of the transfer
    _expect(t[:n], q[:n], qd[:n], qdd[:n], "at the end")
    bad = q.copy()
    bad[10, 1] = np.nan
    _expect(t, bad, qd, qdd, "not finite")
    with pytest.raises(ValidationError, match="uniform"):
        validate_samples(t[[0, 1, 3]], q[:3], qd[:3], qdd[:3], LIM)


def test_wrong_joint_count():
    lim4 = JointLimits(np.full(4, -1.0), np.full(4, 1.0), np.ones(4), np.ones(4), np.ones(4))
    with pytest.raises(ValidationError, match="joints"):
        validate_trajectory(plan(), lim4)


def test_tighter_limits_fail_and_tolerances_are_respected():
    traj = plan()
    with pytest.raises(ValidationError, match="acceleration"):
        validate_trajectory(traj, LIM.scaled(acceleration=0.9))
    # the same plan passes a check with the slack it needs
    validate_trajectory(traj, LIM.scaled(acceleration=0.9), tol=Tolerances(rel=0.2))


def test_jerk_is_checked():
    q0, q1 = np.zeros(NQ), np.array([0.5, -0.4, 0.8])
    raw = Trajectory.from_pieces([("t", time_path(np.array([q0, q1]), LIM, limit_jerk=False))])
    with pytest.raises(ValidationError, match="jerk of joint"):
        validate_trajectory(raw, LIM)  # bang-bang acceleration jumps
    rep = validate_trajectory(raw, LIM, check_jerk=False)
    assert rep.max_ratios["qddd"] > 1.0
    smooth = validate_trajectory(plan(), LIM)
    assert 0.5 < smooth.max_ratios["qddd"] <= 1.0


def test_zero_duration_trajectory_is_valid_at_rest():
    traj = Trajectory.from_pieces([("nothing", time_path(np.full((3, NQ), 0.2), LIM))])
    assert traj.duration == 0.0
    rep = validate_trajectory(traj, LIM)
    assert rep.max_ratios["qd"] == 0.0
    t, q, qd, qdd = traj.sample_uniform()
    qd = qd + 0.1
    with pytest.raises(ValidationError, match="rest|inconsistent"):
        validate_samples(t, q, qd, qdd, LIM)


def test_acceleration_dipping_to_zero_inside_a_sample_step_is_consistent():
    """Out and back, rest to rest: the jerk-limited acceleration ramps to 0 at the junction and
    away again (a V). Sampled so the junction lies mid-step, the mean acceleration over that
    step is half the end values' — outside their range by more than fd_acc·qdd_max, yet within
    the qddd_max·dt/4 that a jerk-limited law can dip. A real mismatch is still caught."""
    q0, q1 = np.zeros(NQ), np.array([0.5, -0.4, 0.8])
    traj = Trajectory.from_pieces([("out", time_path(np.array([q0, q1]), LIM)),
                                   ("back", time_path(np.array([q1, q0]), LIM))])
    junction = traj.segments[0].t_end
    dt = junction / (round(junction / 0.004) + 0.5)
    t, q, qd, qdd = traj.sample_uniform(dt)
    k = int(np.searchsorted(t, junction)) - 1
    mean = (qd[k + 1] - qd[k]) / dt
    outside = np.minimum(np.abs(qdd[k]), np.abs(qdd[k + 1])) - np.abs(mean)
    assert np.any(outside > Tolerances().fd_acc * LIM.qdd_max)  # the bracket alone would refuse it
    validate_samples(t, q, qd, qdd, LIM)
    _expect(t, q, qd, qdd * 0.5, "acceleration inconsistent")
