"""time_path: toppra timing within limits, time-optimal on straight lines, degenerate inputs."""

import subprocess
import sys

import numpy as np
import pytest

from sp_motion.errors import TimingError
from sp_motion.limits import JointLimits
from sp_motion.timing import straight_line_duration, time_path, trapezoid_duration
from sp_motion.trajectory import TimedPath, Trajectory
from sp_motion.validate import validate_trajectory

NQ = 7
FR3_QD = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
FR3_QDD = np.array([10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0])


def limits(qd=FR3_QD, qdd=FR3_QDD, q=2.8):
    n = len(qd)
    return JointLimits(np.full(n, -q), np.full(n, q), qd, qdd, np.full(n, 5000.0))


def random_limits(rng, n=NQ):
    return limits(rng.uniform(0.3, 3.0, n), rng.uniform(0.5, 20.0, n))


def random_path(rng, kind, n=NQ):
    N = int(rng.integers(3, 30))
    if kind == "walk":  # zig-zag: the hardest case for a spline between gridpoints
        return rng.uniform(-0.5, 0.5, n) + np.cumsum(rng.normal(0, 0.05, (N, n)), axis=0)
    tau = np.linspace(0.0, 1.0, N)[:, None]
    return (rng.uniform(-1, 1, n) + rng.uniform(-0.6, 0.6, n) * tau
            + rng.uniform(-0.2, 0.2, n) * np.sin(np.pi * tau * rng.uniform(0.5, 2.0, n)))


def dense_max_ratio(piece, lim, dt=1e-3):
    t = np.append(np.arange(0.0, piece.duration, dt), piece.duration)
    _, qd, qdd = piece.sample(t)
    return (np.max(np.abs(qd) / lim.qd_max), np.max(np.abs(qdd) / lim.qdd_max))


@pytest.mark.parametrize("kind", ["smooth", "walk"])
def test_random_paths_stay_within_limits_at_1khz(kind):
    rng = np.random.default_rng(11 if kind == "smooth" else 12)
    for _ in range(25):
        lim = random_limits(rng)
        wp = random_path(rng, kind)
        piece = time_path(wp, lim)
        rv, ra = dense_max_ratio(piece, lim)
        assert rv <= 1.0 and ra <= 1.0, (rv, ra)
        # and it is not needlessly slow: some joint uses most of a limit
        assert max(rv, ra) > 0.9
        q, qd, _ = piece.sample(np.array([0.0, piece.duration]))
        np.testing.assert_array_equal(q, wp[[0, -1]])
        assert np.all(qd == 0.0)
        validate_trajectory(Trajectory.from_pieces([("p", piece)]), lim)


@pytest.mark.parametrize("kind", ["smooth", "walk"])
def test_jerk_limited_timing_at_1khz(kind):
    """Continuous acceleration, finite-difference jerk within qddd_max, other limits kept."""
    rng = np.random.default_rng(21 if kind == "smooth" else 22)
    dt = 1e-3
    for _ in range(30):
        n = NQ
        lim = JointLimits(np.full(n, -2.8), np.full(n, 2.8), rng.uniform(0.3, 3.0, n),
                          rng.uniform(0.5, 20.0, n), rng.uniform(300.0, 8000.0, n))
        piece = time_path(random_path(rng, kind), lim)
        t = np.arange(0.0, piece.duration + dt, dt)
        _, qd, qdd = piece.sample(t)
        assert np.all(np.abs(qd) <= lim.qd_max) and np.all(np.abs(qdd) <= lim.qdd_max)
        fd_jerk = np.abs(np.diff(qdd, axis=0)) / dt
        assert np.all(fd_jerk <= lim.qddd_max), (fd_jerk / lim.qddd_max).max()
        assert not qdd[0].any() and not qdd[-1].any()  # starts and ends with zero acceleration
        # the analytic jerk agrees with the finite differences of qdd (mid-interval values)
        j = piece.sample_jerk(t[:-1] + dt / 2)
        # (they differ only in the few intervals that contain a jump of the jerk)
        err = np.abs(np.diff(qdd, axis=0) / dt - j) / lim.qddd_max
        assert np.median(err) < 1e-3 and np.mean(err > 0.01) < 0.05


def test_passes_through_the_waypoints():
    rng = np.random.default_rng(3)
    lim = limits()
    wp = random_path(rng, "smooth")
    piece = time_path(wp, lim)
    # the time at which each waypoint's path coordinate is passed, by bisection on s(t)
    t = np.linspace(0.0, piece.duration, 200001)
    s, _, _ = piece.path_position(t)
    idx = np.searchsorted(s, piece.s_waypoints).clip(0, t.size - 1)
    q, _, _ = piece.sample(t[idx])
    np.testing.assert_allclose(q, wp, atol=1e-4)


@pytest.mark.parametrize("scale", [0.05, 0.4, 2.0])
def test_straight_line_matches_analytic_trapezoid(scale):
    rng = np.random.default_rng(int(scale * 100))
    for _ in range(5):
        lim = random_limits(rng)
        q0 = rng.uniform(-1.0, 1.0, NQ)
        q1 = np.clip(q0 + scale * rng.uniform(-1.0, 1.0, NQ), -2.7, 2.7)
        piece = time_path(np.array([q0, q1]), lim, safety=0.98, limit_jerk=False)
        expected = straight_line_duration(q0, q1, lim, safety=0.98)
        assert abs(piece.duration - expected) < 1e-3, (piece.duration, expected)
        assert piece.duration >= expected - 1e-9  # never faster than the optimum
        # jerk-limited: the same trapezoid, moving-averaged over the window -> exactly + w
        smooth = time_path(np.array([q0, q1]), lim, safety=0.98)
        assert smooth.smoothing > 0
        assert smooth.duration == pytest.approx(piece.duration + smooth.smoothing, abs=1e-12)


def test_trapezoid_reference_regimes():
    assert trapezoid_duration(1.0, 2.0, 1.0) == pytest.approx(2.0 * np.sqrt(1.0))  # triangle
    assert trapezoid_duration(10.0, 1.0, 1.0) == pytest.approx(11.0)  # cruise at v_max
    assert trapezoid_duration(0.0, 1.0, 1.0) == 0.0


def test_duplicate_waypoints_are_dropped():
    rng = np.random.default_rng(5)
    lim = limits()
    wp = random_path(rng, "smooth")
    dup = np.repeat(wp, 2, axis=0)  # every waypoint twice, incl. both ends
    a, b = time_path(wp, lim), time_path(dup, lim)
    assert b.duration == pytest.approx(a.duration, rel=1e-12)
    assert len(b.waypoints) == len(wp)
    np.testing.assert_array_equal(b.waypoints[[0, -1]], wp[[0, -1]])


@pytest.mark.parametrize("wp", [np.zeros((1, NQ)), np.full((5, NQ), 0.3)])
def test_zero_length_path_gives_zero_duration_piece(wp):
    piece = time_path(wp, limits())
    assert isinstance(piece, TimedPath) and piece.duration == 0.0
    q, qd, qdd = piece.sample(0.0)
    np.testing.assert_array_equal(q, wp[0])
    assert not qd.any() and not qdd.any()


def test_cartesian_speed_cap_on_a_straight_line():
    """TCP linear in q (p = A q): the TCP speed is |A qd| exactly, check it against the cap."""
    rng = np.random.default_rng(8)
    A = rng.normal(0, 0.3, (3, NQ))
    q0, q1 = np.zeros(NQ), rng.uniform(-0.5, 0.5, NQ)
    wp = q0 + np.linspace(0, 1, 12)[:, None] * (q1 - q0)
    pts = wp @ A.T
    length = np.linalg.norm(pts[-1] - pts[0])
    lim = limits()
    free = time_path(wp, lim, path_points=pts)
    cap = 0.3 * length / free.duration  # well below the uncapped mean speed
    capped = time_path(wp, lim, path_points=pts, path_speed_max=cap)
    t = np.append(np.arange(0.0, capped.duration, 1e-3), capped.duration)
    _, qd, _ = capped.sample(t)
    speed = np.linalg.norm(qd @ A.T, axis=1)
    assert speed.max() <= cap * (1 + 1e-9)
    assert speed.max() >= 0.95 * cap  # the cap, not the joints, is active
    assert capped.duration >= length / cap
    assert capped.duration > 2 * free.duration


def test_cartesian_cap_on_a_curved_path():
    rng = np.random.default_rng(9)
    A = rng.normal(0, 0.3, (3, NQ))
    wp = random_path(rng, "smooth")
    pts = wp @ A.T
    cap = 0.05
    piece = time_path(wp, limits(), path_points=pts, path_speed_max=cap)
    t = np.arange(0.0, piece.duration, 1e-3)
    _, qd, _ = piece.sample(t)
    # the cap acts on the chord-length spline of the TCP points, which approximates |A q'|
    assert np.linalg.norm(qd @ A.T, axis=1).max() <= cap * 1.01


def test_sampling_matches_toppra_const_accel_evaluator():
    """Our vectorised evaluation equals toppra's own ParametrizeConstAccel (Python loop)."""
    import toppra

    rng = np.random.default_rng(4)
    wp = random_path(rng, "smooth")
    piece = time_path(wp, limits(), limit_jerk=False)
    path = toppra.SplineInterpolator(piece.s_waypoints, piece.waypoints)
    ref = toppra.ParametrizeConstAccel(path, piece.gridpoints, piece.sd)
    assert ref.duration == pytest.approx(piece.duration, rel=1e-12)
    t = rng.uniform(0.0, piece.duration, 300)
    q, qd, qdd = piece.sample(t)
    np.testing.assert_allclose(q, ref(t, 0), atol=1e-12)
    np.testing.assert_allclose(qd, ref(t, 1), atol=1e-10)
    np.testing.assert_allclose(qdd, ref(t, 2), atol=1e-8)


def test_vectorised_and_scalar_sampling_agree():
    piece = time_path(random_path(np.random.default_rng(2), "smooth"), limits())
    t = np.linspace(-0.1, piece.duration + 0.1, 17)
    Q = piece.sample(t)
    for k, tk in enumerate(t):
        for a, b in zip(piece.sample(float(tk)), Q):
            np.testing.assert_array_equal(a, b[k])
    assert Q[0].shape == (17, NQ) and piece.sample(0.1)[0].shape == (NQ,)


@pytest.mark.parametrize("bad, match", [
    (np.array([[0.0] * NQ, [np.nan] + [0.0] * (NQ - 1)]), "not finite"),
    (np.zeros((3, NQ - 1)), "shape"),
    (np.array([[0.0] * NQ, [3.5] + [0.0] * (NQ - 1)]), "outside"),
    ("abc", "numeric"),
])
def test_bad_waypoints_raise_timing_error(bad, match):
    with pytest.raises(TimingError, match=match):
        time_path(bad, limits())


def test_bad_options_raise_timing_error():
    wp = np.array([np.zeros(NQ), np.full(NQ, 0.1)])
    with pytest.raises(TimingError, match="path_points"):
        time_path(wp, limits(), path_speed_max=0.1)
    with pytest.raises(TimingError, match="path_speed_max"):
        time_path(wp, limits(), path_points=np.zeros((2, 3)), path_speed_max=-1.0)
    with pytest.raises(TimingError, match="shape"):
        time_path(wp, limits(), path_points=np.zeros((3, 3)))
    with pytest.raises(TimingError, match="safety"):
        time_path(wp, limits(), safety=1.5)
    with pytest.raises(TimingError, match="gridpoints"):
        time_path(wp, limits(), gridpoints=1)


def test_importing_timing_does_not_import_toppra():
    code = "import sys, sp_motion.timing, sp_motion.trajectory; print('toppra' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_passes_equal_toppra_compute_parameterization():
    """Our lean driver of toppra's seidel LPs gives exactly toppra's own TOPPRA result."""
    import toppra
    import toppra.algorithm

    from sp_motion import timing

    rng = np.random.default_rng(6)
    lim = random_limits(rng)
    wp = random_path(rng, "smooth")
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))))
    path = toppra.SplineInterpolator(s, wp)
    grid = np.linspace(0.0, s[-1], 80)
    cons = list(timing._joint_constraints(lim, 0.98))
    inst = toppra.algorithm.TOPPRA(cons, path, gridpoints=grid, solver_wrapper="seidel",
                                   parametrizer="ParametrizeConstAccel")
    _, sd_ref, _ = inst.compute_parameterization(0.0, 0.0)
    solver = timing._lazy_toppra().seidel(cons, path, grid, solve_lp1d=True)
    sd = timing._topp_ra_passes(solver, len(grid) - 1)
    np.testing.assert_array_equal(sd, sd_ref)


def test_creeping_tiny_steps_are_not_all_dropped():
    """Many steps below the duplicate tolerance still add up to a real motion."""
    wp = np.zeros((2001, NQ))
    wp[:, 0] = np.linspace(0.0, 1e-6, 2001)  # 5e-10 rad per step
    piece = time_path(wp, limits())
    assert piece.duration > 0
    np.testing.assert_array_equal(piece.sample(piece.duration)[0], wp[-1])
