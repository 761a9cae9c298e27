"""Time-optimal, rest-to-rest timing of a joint path with toppra (TOPP-RA).

:func:`time_path` interpolates joint waypoints by a cubic spline ``q(s)`` over the cumulative
joint-space distance ``s`` (rad), lets toppra's reachability analysis (seidel LP solver) find
the fastest path speed ``sd(s)`` with ``sd = 0`` at both ends under per-joint velocity and
acceleration limits (and an optional Cartesian TCP speed cap), and returns a
:class:`~sp_motion.trajectory.TimedPath` that follows toppra's constant-acceleration
parametrization (``ParametrizeConstAccel``; the default spline re-fit overshoots the
acceleration limit by ~10 %).

toppra enforces the constraints at the gridpoints only.  So the limits handed to it are scaled
by ``safety`` and the result is checked densely (CHECK_SAMPLES per grid interval) against
``1 - (1 - safety)/2`` of the true limits; offending grid intervals are split (MAX_REFINEMENTS
rounds), and if the check still fails the piece is slowed down uniformly (exact: scaling the
path speed by λ scales qd by λ and qdd by λ²).  Straight 2-waypoint lines get the analytic
trapezoid switch points as gridpoints, which makes them exactly time-optimal.  toppra has no
jerk limits: with ``limit_jerk`` the time law is then averaged over a short window (see
:class:`~sp_motion.trajectory.TimedPath`), which makes the acceleration continuous and bounds
the jerk at the cost of that window (~4 ms for FR3) per piece.
toppra is imported on first use (it pulls matplotlib, ~0.8 s).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from .errors import TimingError
from .limits import JointLimits
from .trajectory import TimedPath, hold

#: Consecutive waypoints closer than this (rad, max-norm) are duplicates and dropped.
DUPLICATE_TOL = 1e-9
#: Default number of gridpoints, and the minimum per waypoint interval.
DEFAULT_GRIDPOINTS = 60
MIN_POINTS_PER_INTERVAL = 2
#: Rounds of splitting the grid intervals that fail the dense check.
MAX_REFINEMENTS = 2
#: Rounds of slowing down / widening the smoothing window after the refinements.
MAX_SMOOTHING_ROUNDS = 8
#: Fraction of the dense-check target used for the jerk (its check is coarser).
JERK_MARGIN = 0.95
#: Shortest moving-average window (s) of the jerk-limited time law.
MIN_JERK_WINDOW = 1e-4
#: Samples per grid interval in the dense post-check.
CHECK_SAMPLES = 4

_toppra = None  # lazily imported modules + our constraint class
_constraint_cache: dict = {}


def _lazy_toppra():
    """Import toppra once and define the Cartesian speed constraint on its base class."""
    global _toppra
    if _toppra is None:
        import logging

        import toppra
        import toppra.constraint as tc
        from toppra.constants import JVEL_MAXSD
        from toppra.solverwrapper.cy_seidel_solverwrapper import seidelWrapper

        # toppra logs a warning per failed forward step; our TimingError carries the message.
        logging.getLogger("toppra").setLevel(logging.ERROR)

        class PathSpeedConstraint(tc.LinearConstraint):
            """TCP speed cap |dc/dt| = |c'(s)| sd <= v_max, where c(s) is the TCP arc length.

            It is a pure bound on x = sd^2 at each gridpoint (like toppra's joint velocity
            constraint), so it only needs ``xbound``; written here because toppra has joint-space
            constraints only and an extra path coordinate would also need a dummy acceleration
            limit.
            """

            def __init__(self, arc_spline, v_max: float):
                super().__init__()
                self._darc = arc_spline.derivative(1)
                self.v_max = float(v_max)
                self.dof = None  # any path dof

            def get_dof(self):
                return self.dof

            def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
                dc = np.abs(self._darc(gridpoints))
                with np.errstate(divide="ignore"):
                    sd_max = np.where(dc > 1e-12, self.v_max / dc, JVEL_MAXSD)
                xbound = np.zeros((len(gridpoints), 2))
                xbound[:, 1] = np.minimum(sd_max, JVEL_MAXSD) ** 2
                return None, None, None, None, None, None, xbound

        _toppra = SimpleNamespace(toppra=toppra, constraint=tc, seidel=seidelWrapper,
                                  PathSpeedConstraint=PathSpeedConstraint)
    return _toppra


def _joint_constraints(limits: JointLimits, safety: float):
    """toppra joint velocity/acceleration constraints, cached (their __init__ formats strings)."""
    key = (limits.qd_max.tobytes(), limits.qdd_max.tobytes(), float(safety))
    cons = _constraint_cache.get(key)
    if cons is None:
        tc = _lazy_toppra().constraint
        vel = tc.JointVelocityConstraint(limits.qd_max * safety)
        acc = tc.JointAccelerationConstraint(
            limits.qdd_max * safety, discretization_scheme=tc.DiscretizationType.Interpolation)
        if len(_constraint_cache) > 32:
            _constraint_cache.clear()
        cons = _constraint_cache[key] = (vel, acc)
    return cons


def _dedupe(waypoints: np.ndarray, path_points: np.ndarray | None):
    """Drop waypoints within DUPLICATE_TOL of the last kept one (toppra's spline needs strictly
    increasing s); the first and the last waypoint are always kept exactly."""
    step = np.max(np.abs(np.diff(waypoints, axis=0)), axis=1)
    if np.all(step > DUPLICATE_TOL):  # the usual case: nothing to drop
        return waypoints, path_points
    keep = [0]
    for i in range(1, len(waypoints)):
        if np.max(np.abs(waypoints[i] - waypoints[keep[-1]])) > DUPLICATE_TOL:
            keep.append(i)
    if keep[-1] != len(waypoints) - 1:
        if len(keep) > 1:
            keep[-1] = len(waypoints) - 1  # the end duplicates the last kept point: use the end
        # else: the whole path is within the tolerance of its start -> zero length
    wp = waypoints[keep]
    pp = None if path_points is None else path_points[keep]
    return wp, pp


def _grid(s_knots: np.ndarray, n: int) -> np.ndarray:
    """~n gridpoints on [0, L], at least MIN_POINTS_PER_INTERVAL per knot interval, knots included."""
    lengths = np.diff(s_knots)
    per = np.maximum(MIN_POINTS_PER_INTERVAL,
                     np.ceil((n - 1) * lengths / s_knots[-1]).astype(int))
    parts = [s_knots[:1]]
    for a, b, k in zip(s_knots[:-1], s_knots[1:], per):
        parts.append(np.linspace(a, b, k + 1)[1:])
    grid = np.concatenate(parts)
    grid[-1] = s_knots[-1]
    return grid


def _line_grid(wp, length, limits, safety, pp, path_speed_max) -> np.ndarray:
    """Gridpoints [0, s_acc, L - s_acc, L] of the trapezoidal optimum on a straight line."""
    u = np.abs(wp[1] - wp[0]) / length  # |dq/ds|, constant on the line
    moving = u > 0
    v = float(np.min(limits.qd_max[moving] * safety / u[moving]))
    a = float(np.min(limits.qdd_max[moving] * safety / u[moving]))
    if path_speed_max is not None:
        chord = float(np.linalg.norm(pp[1] - pp[0])) / length
        if chord > 0:
            v = min(v, float(path_speed_max) * safety / chord)
    s_acc = 0.5 * v * v / a
    if 2.0 * s_acc >= length:
        return np.array([0.0, 0.5 * length, length])
    return np.array([0.0, s_acc, length - s_acc, length])


def _check_inputs(waypoints, limits, path_points, path_speed_max, gridpoints, safety):
    if not isinstance(limits, JointLimits):
        raise TimingError(f"limits must be a JointLimits, got {type(limits).__name__}")
    try:
        wp = np.array(waypoints, dtype=float)
    except (TypeError, ValueError):
        raise TimingError("waypoints must be a numeric (N, nq) array") from None
    if wp.ndim == 1:
        wp = wp.reshape(1, -1)
    if wp.ndim != 2 or wp.shape[0] < 1 or wp.shape[1] != limits.nq:
        raise TimingError(f"waypoints must have shape (N, {limits.nq}), got {wp.shape}")
    if not np.all(np.isfinite(wp)):
        bad = np.argwhere(~np.isfinite(wp))[0]
        raise TimingError(f"waypoint {bad[0]} joint {bad[1]} is not finite ({wp[tuple(bad)]})")
    outside = ~limits.within(wp, tol=1e-9)
    if outside.any():
        i, j = np.argwhere(outside)[0]
        raise TimingError(f"waypoint {i} joint {j} = {wp[i, j]:.6f} rad is outside "
                          f"[{limits.q_min[j]:.6f}, {limits.q_max[j]:.6f}]")
    pp = None
    if path_points is not None:
        pp = np.array(path_points, dtype=float)
        if pp.shape != (wp.shape[0], 3):
            raise TimingError(f"path_points must have shape ({wp.shape[0]}, 3), got {pp.shape}")
        if not np.all(np.isfinite(pp)):
            raise TimingError("path_points contain NaN or inf")
    if path_speed_max is not None:
        v = float(path_speed_max)
        if not (np.isfinite(v) and v > 0):
            raise TimingError(f"path_speed_max must be a positive number, got {path_speed_max}")
        if pp is None:
            raise TimingError("path_speed_max needs path_points (the TCP positions of the waypoints)")
    if not (0.0 < float(safety) <= 1.0):
        raise TimingError(f"safety must be in (0, 1], got {safety}")
    if gridpoints is not None and (int(gridpoints) != gridpoints or gridpoints < 2):
        raise TimingError(f"gridpoints must be an integer >= 2, got {gridpoints}")
    return wp, pp


def time_path(waypoints, limits: JointLimits, *, path_points=None, path_speed_max=None,
              gridpoints=None, safety: float = 0.98, limit_jerk: bool = True) -> TimedPath:
    """Time-optimal rest-to-rest timing of the joint path through ``waypoints`` (N, nq) rad.

    ``path_points`` (N, 3) are the TCP positions (m) at the waypoints; with
    ``path_speed_max`` (m/s) the TCP speed along the path is capped.  ``gridpoints`` is
    toppra's discretisation size (default ~60, waypoints always included).  ``safety``
    scales the velocity/acceleration limits given to toppra (the returned piece is verified
    against the unscaled limits).  With ``limit_jerk`` the time law is smoothed by a moving
    average (window ``qdd_max/qddd_max``, widened as needed) so that the acceleration is
    continuous and the joint jerk stays within ``limits.qddd_max``; this adds the window
    (a few ms) to the duration.  Duplicate consecutive waypoints are dropped; a path of zero
    length gives a zero-duration piece.  Raises :class:`TimingError`.
    """
    wp, pp = _check_inputs(waypoints, limits, path_points, path_speed_max, gridpoints, safety)
    wp, pp = _dedupe(wp, pp)
    if len(wp) < 2:
        return hold(wp[0], 0.0)
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))))

    T = _lazy_toppra()
    path = T.toppra.SplineInterpolator(s, wp)
    constraints = list(_joint_constraints(limits, safety))
    arc = None
    if path_speed_max is not None:
        from scipy.interpolate import CubicSpline

        # TCP arc length c(s) (chord lengths between the TCP points), splined over the same s
        c = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pp, axis=0), axis=1))))
        arc = CubicSpline(s, c) if c[-1] > 0 else None
        if arc is not None:
            constraints.append(T.PathSpeedConstraint(arc, float(path_speed_max) * safety))

    if len(wp) == 2:
        # Straight joint-space line: q'' = 0, so the time-optimal profile is a trapezoid whose
        # switch points are known; with them as gridpoints the constant-acceleration
        # parametrization represents the optimum exactly (a uniform grid loses ~Δs per switch).
        grid = _line_grid(wp, s[-1], limits, safety, pp, path_speed_max)
        if gridpoints is not None:
            grid = np.union1d(grid, np.linspace(0.0, s[-1], int(gridpoints)))
    else:
        n = int(gridpoints) if gridpoints is not None else DEFAULT_GRIDPOINTS
        grid = _grid(s, n)
    # Target for the dense check against the *true* limits: halfway between the scaled limits
    # and the limits, so the 1 kHz samples between check points keep a margin.
    target = 1.0 - 0.5 * (1.0 - float(safety))
    check = _Checker(limits, arc, path_speed_max, target)
    for attempt in range(MAX_REFINEMENTS + 1):
        base = _solve(constraints, path, wp, s, grid)
        piece = base
        if limit_jerk:
            piece = base.with_time_law(smoothing=_jerk_window(base, limits, check.targets[3]))
        peaks, s_over = check(piece)
        if s_over is None:
            return piece
        if attempt < MAX_REFINEMENTS and s_over.size:
            # split the grid intervals where vel/acc/TCP limits are exceeded (toppra only
            # enforces them at the gridpoints)
            k = np.unique(np.clip(np.searchsorted(grid, s_over) - 1, 0, grid.size - 2))
            a, b = grid[k], grid[k + 1]
            grid = np.union1d(grid, (a[:, None] + (b - a)[:, None] * (np.arange(1, 4) / 4.0)).ravel())
        else:
            break
    # Still over: slow the unsmoothed law down uniformly (scaling the gridpoint speeds by lam
    # scales qd and the TCP speed by lam, qdd by lam^2, jerk by lam^3) and widen the smoothing
    # window when the jerk is over (its dominant term scales with 1/w).
    w = piece.smoothing
    for _ in range(MAX_SMOOTHING_ROUNDS):
        if max(peaks[0], peaks[1], peaks[2]) > target:
            # aim 1% under: a wider window raises the speed averaged into corners
            base = base.with_time_law(sd=base.sd * _slowdown(peaks[:3], 0.99 * target))
        if peaks[3] > check.targets[3]:
            w *= peaks[3] / check.targets[3] * 1.02
        piece = base.with_time_law(smoothing=w)
        peaks, s_over = check(piece)
        if s_over is None:
            return piece
    raise TimingError(f"could not time the path within the limits (peak ratios vel {peaks[0]:.3f}, "
                      f"acc {peaks[1]:.3f}, TCP {peaks[2]:.3f}, jerk {peaks[3]:.3f})")


def _slowdown(r, target: float) -> float:
    """Uniform path-speed factor bringing ratios r = (vel, acc, tcp) under target."""
    return min(1.0, target / max(r[0], r[2], 1e-300), np.sqrt(target / max(r[1], 1e-300)))


def _jerk_window(base: TimedPath, limits: JointLimits, target: float) -> float:
    """Moving-average window (s) that keeps the jerk of ``base``'s law within qddd_max.

    Averaging over w makes the path jerk (sdd(t) - sdd(t - w))/w; its joint-space term
    |dq/ds|·|sdd(t) - sdd(t - w)|/w dominates.  Start from qdd_max/qddd_max (what a trapezoid,
    whose sdd steps by one acceleration, needs), evaluate that term on the unsmoothed law and
    scale w in proportion: wider for bang-bang switches (two accelerations), narrower where
    the accelerations used are small.
    """
    w = float(np.max(limits.qdd_max / limits.qddd_max))
    bp = np.union1d(base.t_grid, base.t_grid + w)[:-1]  # sdd is constant between these
    s1, _, u1, _ = base._base(bp)
    u0 = base._base(bp - w)[2]
    dom = np.max(np.abs(base._dq(s1) * ((u1 - u0) / w)[:, None]) / limits.qddd_max)
    return max(MIN_JERK_WINDOW, w * dom / target * 1.01)


class _Checker:
    """Dense check of a piece against the true limits (CHECK_SAMPLES between breakpoints).

    Returns (peaks, s_over): peak ratios (vel, acc, TCP speed, jerk) and either None (all
    within ``target``) or the path coordinates of the samples over in vel/acc/TCP (empty if
    only the jerk is over).  Raises TimingError if the path leaves the position limits.
    """

    def __init__(self, limits: JointLimits, arc, path_speed_max, target: float):
        self.limits, self.arc, self.target = limits, arc, target
        # the jerk also varies between the check samples (the smoothed law crosses spline
        # knots between breakpoints): keep JERK_MARGIN in hand
        self.targets = np.array([target, target, target, target * JERK_MARGIN])
        self.cap = None if path_speed_max is None else float(path_speed_max)

    def __call__(self, piece: TimedPath):
        lim = self.limits
        bp = piece.breakpoints
        n = CHECK_SAMPLES
        frac = np.arange(n + 1) / (n + 1)
        t = np.append((bp[:-1, None] + np.diff(bp)[:, None] * frac).ravel(), bp[-1] * (1 - 1e-12))
        jerk = piece.smoothing > 0.0
        law = piece._law(t)
        s, sd = law[0], law[1]
        out = piece._kinematics(t, jerk, law)
        q, qd, qdd = out[:3]
        bad = ~lim.within(q, tol=1e-9)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise TimingError(f"the interpolated path leaves the position limits between "
                              f"waypoints (joint {j} reaches {q[i, j]:.6f} rad)")
        rv = np.max(np.abs(qd) / lim.qd_max, axis=1)
        ra = np.max(np.abs(qdd) / lim.qdd_max, axis=1)
        rc = np.abs(self.arc(s, 1)) * sd / self.cap if self.arc is not None else np.zeros(1)
        peaks = np.array([rv.max(), ra.max(), rc.max(),
                          np.max(np.abs(out[3]) / lim.qddd_max) if jerk else 0.0])
        if np.all(peaks <= self.targets):
            return peaks, None
        r = np.maximum(rv, ra) if self.arc is None else np.maximum(np.maximum(rv, ra), rc)
        return peaks, s[r > self.target]


def _solve(constraints, path, wp, s, grid) -> TimedPath:
    """One TOPP-RA run on ``grid``: rest-to-rest path speeds -> TimedPath."""
    solver = _lazy_toppra().seidel(constraints, path, grid, solve_lp1d=True)
    sd = _topp_ra_passes(solver, len(grid) - 1)
    if sd is None:
        raise TimingError(f"toppra could not time the path ({len(wp)} waypoints, length "
                          f"{s[-1]:.4g} rad): not controllable or numerically ill-conditioned")
    sd[0] = sd[-1] = 0.0
    try:
        return TimedPath(wp, s, path.cspl, grid, sd, derivatives=(path.cspld, path.cspldd))
    except Exception as exc:  # degenerate time law
        raise TimingError(f"toppra returned an unusable time law: {exc}") from None


def _topp_ra_passes(solver, n: int) -> np.ndarray | None:
    """TOPP-RA's backward (controllable sets) and greedy forward pass with sd = 0 at both ends.

    Same algorithm, same seidel LPs and same numerical safeguards (0.9999 back-off, up to
    MAX_TRIES retries) as toppra's ``TOPPRA.compute_parameterization`` -- a test checks the
    result is identical -- but without its per-stage array allocations and logging, which cost
    ~2.5x the LP solves themselves.  Returns path speeds sd (n+1,) or None if infeasible.
    """
    from toppra.constants import MAX_TRIES, TINY

    nan = float("nan")
    deltas = solver.get_deltas()
    solve = solver.solve_stagewise_optim
    K = np.zeros((n + 1, 2))  # controllable sets of x = sd^2; K[n] = [0, 0] (rest at the end)
    g_up = np.array([1e-9, -1.0])
    g_lo = -g_up
    solver.setup_solver()
    try:
        for i in range(n - 1, -1, -1):
            lo, hi = K[i + 1, 0], K[i + 1, 1]
            x_up = solve(i, None, g_up, nan, nan, lo, hi)[1]
            x_lo = solve(i, None, g_lo, nan, nan, lo, hi)[1]
            if not (x_up == x_up and x_lo == x_lo):  # NaN: uncontrollable
                return None
            K[i, 0] = x_lo if x_lo > 0.0 else 0.0
            K[i, 1] = x_up
        if K[0, 0] > 1e-5:  # cannot start at rest (toppra's SMALL)
            return None
        x = np.zeros(n + 1)
        g = np.array([0.0, -1.0])
        i = tries = 0
        while i < n:
            g[0] = -2.0 * deltas[i]
            u = solve(i, None, g, x[i], x[i], K[i + 1, 0], K[i + 1, 1])[0]
            if u != u:
                if tries >= MAX_TRIES:
                    return None
                x[i] = max(x[i] - TINY, 0.999 * x[i])
                tries += 1
                continue
            tries = 0
            x_next = x[i] + 2.0 * deltas[i] * u
            x_next = max(x_next - TINY, 0.9999 * x_next)
            x[i + 1] = min(K[i + 1, 1], max(K[i + 1, 0], x_next))
            i += 1
    finally:
        solver.close_solver()
    return np.sqrt(np.maximum(x, 0.0))


def trapezoid_duration(distance: float, v_max: float, a_max: float) -> float:
    """Time-optimal rest-to-rest duration (s) over ``distance`` with speed/acceleration caps.

    Reference for a straight joint-space line (used by the tests and the benchmark).
    """
    d, v, a = abs(float(distance)), float(v_max), float(a_max)
    if d == 0.0:
        return 0.0
    if d <= v * v / a:  # triangle: never reaches v_max
        return 2.0 * np.sqrt(d / a)
    return d / v + v / a


def straight_line_duration(q0, q1, limits: JointLimits, safety: float = 1.0) -> float:
    """Analytic time-optimal duration of the straight joint-space line q0 -> q1 (s).

    On a straight line all joints move in proportion, so the path speed is capped by the
    tightest joint: v = min_j qd_max_j / |dq_j|, a = min_j qdd_max_j / |dq_j| (per unit s).
    """
    dq = np.abs(np.asarray(q1, float) - np.asarray(q0, float))
    moving = dq > 0
    if not moving.any():
        return 0.0
    v = np.min(limits.qd_max[moving] * safety / dq[moving])
    a = np.min(limits.qdd_max[moving] * safety / dq[moving])
    return trapezoid_duration(1.0, v, a)
