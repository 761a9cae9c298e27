"""TimedPath / hold / Trajectory: concatenation, segments, sampling conventions."""

import numpy as np
import pytest

from sp_motion.errors import InputError
from sp_motion.limits import JointLimits
from sp_motion.timing import time_path
from sp_motion.trajectory import GripperEvent, Segment, Trajectory, hold

NQ = 6
LIM = JointLimits(np.full(NQ, -3.0), np.full(NQ, 3.0), np.full(NQ, 2.0), np.full(NQ, 8.0),
                  np.full(NQ, 5000.0))


def three_pieces():
    q0, q1, q2 = np.zeros(NQ), np.full(NQ, 0.4), np.linspace(-0.3, 0.3, NQ)
    a = time_path(np.array([q0, q1]), LIM)
    b = time_path(q1 + np.linspace(0, 1, 8)[:, None] * (q2 - q1)
                  + 0.05 * np.sin(np.linspace(0, np.pi, 8))[:, None], LIM)
    return [("transfer", a), ("grasp", hold(q1, 0.25)), ("empty", hold(q1, 0.0)),
            ("approach", b)], (q0, q1, q2)


def test_hold_is_at_rest():
    q = np.arange(NQ, dtype=float) * 0.1
    h = hold(q, 0.5)
    assert h.duration == 0.5 and h.nq == NQ
    Q, Qd, Qdd = h.sample(np.linspace(-1, 1, 11))
    assert np.all(Q == q) and not Qd.any() and not Qdd.any()
    with pytest.raises(InputError):
        hold(q, -1.0)
    with pytest.raises(InputError):
        hold([np.nan] * NQ, 1.0)


def test_segments_times_and_skipped_empty_pieces():
    pieces, _ = three_pieces()
    traj = Trajectory.from_pieces(pieces)
    names = [s.name for s in traj.segments]
    assert names == ["transfer", "grasp", "approach"]  # zero-duration piece skipped
    d = [p.duration for _, p in pieces]
    assert traj.duration == pytest.approx(sum(d), abs=1e-15)
    assert traj.segments[1] == Segment("grasp", d[0], d[0] + 0.25)
    for s0, s1 in zip(traj.segments, traj.segments[1:]):
        assert s0.t_end == s1.t_start
    assert traj.nq == NQ


def test_concatenation_is_continuous_and_at_rest_between_pieces():
    pieces, (q0, q1, q2) = three_pieces()
    traj = Trajectory.from_pieces(pieces)
    for seg in traj.segments:
        for t in (seg.t_start, seg.t_end):
            _, qd, _ = traj.sample(t)
            assert np.all(qd == 0.0)
    # q is continuous across every boundary
    eps = 1e-9
    for seg in traj.segments[1:]:
        qa, _, _ = traj.sample(seg.t_start - eps)
        qb, _, _ = traj.sample(seg.t_start)
        np.testing.assert_allclose(qa, qb, atol=1e-8)
    np.testing.assert_array_equal(traj.sample(0.0)[0], q0)
    np.testing.assert_array_equal(traj.sample(traj.duration)[0], pieces[-1][1].q_end)


def test_sample_outside_is_at_rest_at_the_ends():
    pieces, (q0, _, _) = three_pieces()
    traj = Trajectory.from_pieces(pieces)
    q, qd, qdd = traj.sample(np.array([-1.0, traj.duration + 1.0]))
    np.testing.assert_array_equal(q[0], q0)
    np.testing.assert_array_equal(q[1], traj.q_end)
    assert not qd.any() and not qdd.any()


def test_sample_matches_pieces():
    pieces, _ = three_pieces()
    traj = Trajectory.from_pieces(pieces)
    seg = traj.segments[2]
    t = np.linspace(seg.t_start, seg.t_end, 50, endpoint=False)
    for a, b in zip(traj.sample(t), pieces[3][1].sample(t - seg.t_start)):
        np.testing.assert_array_equal(a, b)


def test_sample_uniform_includes_the_final_time():
    pieces, _ = three_pieces()
    traj = Trajectory.from_pieces(pieces)
    t, q, qd, qdd = traj.sample_uniform(1e-3)
    assert t[0] == 0.0 and t[-1] >= traj.duration and t[-1] - traj.duration < 1e-3
    np.testing.assert_allclose(np.diff(t), 1e-3, atol=1e-12)
    assert q.shape == qd.shape == qdd.shape == (t.size, NQ)
    np.testing.assert_array_equal(q[-1], traj.q_end)
    assert not qd[-1].any()
    with pytest.raises(InputError):
        traj.sample_uniform(0.0)


def test_discontinuous_pieces_are_refused():
    a = hold(np.zeros(NQ), 0.1)
    b = hold(np.full(NQ, 0.01), 0.1)
    with pytest.raises(InputError, match="continuous"):
        Trajectory.from_pieces([("a", a), ("b", b)])
    with pytest.raises(InputError, match="joints"):
        Trajectory.from_pieces([("a", a), ("b", hold(np.zeros(3), 0.1))])
    with pytest.raises(InputError):
        Trajectory.from_pieces([])
    with pytest.raises(InputError, match="TimedPath"):
        Trajectory.from_pieces([("a", np.zeros(NQ))])


def test_gripper_event_checks():
    g = GripperEvent(0.5, "close", 0.03)
    assert g.to_dict() == {"t": 0.5, "action": "close", "width": 0.03}
    with pytest.raises(InputError):
        GripperEvent(0.5, "squeeze", 0.03)
    with pytest.raises(InputError):
        GripperEvent(float("nan"), "open", 0.03)


def test_unsorted_times_sample_like_sorted_ones():
    pieces, _ = three_pieces()
    traj = Trajectory.from_pieces(pieces)
    t = np.random.default_rng(0).uniform(-0.2, traj.duration + 0.2, 400)
    order = np.argsort(t)
    for a, b in zip(traj.sample(t), traj.sample(t[order])):
        np.testing.assert_array_equal(a[order], b)


def test_sample_path_follows_the_spline_not_the_polyline():
    q0, q1, q2 = np.zeros(NQ), np.full(NQ, 0.5), np.r_[1.0, np.zeros(NQ - 1)]
    piece = time_path(np.array([q0, q1, q2]), LIM)
    qs = piece.sample_path(step=0.01)
    np.testing.assert_array_equal(qs[[0, -1]], [q0, q2])
    assert np.max(np.linalg.norm(np.diff(qs, axis=0), axis=1)) <= 0.01 + 1e-12
    # every sampled configuration lies on the timed trajectory
    t = np.linspace(0.0, piece.duration, 20001)
    q_traj = piece.sample(t)[0]
    d = np.min(np.linalg.norm(qs[:, None, :] - q_traj[None, ::10, :], axis=2), axis=1)
    assert d.max() < 2e-3
    assert hold(q0, 1.0).sample_path().shape == (1, NQ)
