"""Validation of a timed trajectory at a fixed sampling rate (default 1 kHz).

Checks on the samples ``t_k, q_k, qd_k, qdd_k`` (rad, rad/s, rad/s²):

* all values finite, ``t`` uniformly spaced (the last step may be shorter);
* positions within ``[q_min, q_max]``, ``|qd| <= qd_max``, ``|qdd| <= qdd_max``;
* continuity: ``|q_{k+1} - q_k| <= dt · qd_max`` (no jumps);
* consistency with finite differences: over every sample interval the mean velocity
  ``(q_{k+1} - q_k)/dt`` must lie within the range spanned by ``qd_k`` and ``qd_{k+1}`` and the
  mean acceleration ``(qd_{k+1} - qd_k)/dt`` within the range of ``qdd_k, qdd_{k+1}``, up to a
  tolerance.  This bracket form is used instead of comparing ``qdd`` to a central difference
  because a time-optimal trajectory's acceleration jumps (bang-bang); the mean of a
  piecewise-smooth signal over an interval still lies between its end values up to the
  variation inside the interval;
* starts and ends at rest (``qd = 0``);
* jerk ``|qdd_{k+1} - qdd_k|/dt <= qddd_max`` (``check_jerk``; time_path's default
  ``limit_jerk`` time law satisfies it, a raw toppra law does not).

:func:`validate_trajectory` raises :class:`ValidationError` naming joint, time and value, and
returns a :class:`ValidationReport` with the largest ratio to each limit otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ValidationError
from .limits import JointLimits


@dataclass(frozen=True)
class Tolerances:
    """Tolerances of :func:`validate_trajectory`.

    ``q`` (rad) on position limits; ``rel`` relative slack on velocity/acceleration limits;
    ``fd_vel`` / ``fd_acc`` slack of the finite-difference brackets as fractions of qd_max /
    qdd_max (the velocity bracket also allows the qdd_max·dt/4 that a velocity peak inside an
    interval can add, and with ``check_jerk`` the acceleration bracket the qddd_max·dt/4 of an
    acceleration peak or dip); ``rest`` (fraction of qd_max) for "at rest" at both ends.
    """

    q: float = 1e-7
    rel: float = 1e-6
    fd_vel: float = 1e-3
    fd_acc: float = 0.1
    rest: float = 1e-6


@dataclass
class ValidationReport:
    """Outcome of a successful validation: ratios (1 = at the limit), per joint and overall."""

    n_samples: int
    dt: float
    duration: float
    q_ratio: np.ndarray       # (nq,) max |q - centre| / half range
    qd_ratio: np.ndarray      # (nq,) max |qd| / qd_max
    qdd_ratio: np.ndarray     # (nq,) max |qdd| / qdd_max
    qddd_ratio: np.ndarray    # (nq,) max |finite-difference jerk| / qddd_max
    fd_vel_error: float       # largest bracket excess of the mean velocity (rad/s)
    fd_acc_error: float       # largest bracket excess of the mean acceleration (rad/s²)
    joint_names: list[str] = field(default_factory=list)

    @property
    def max_ratios(self) -> dict[str, float]:
        return {"q": float(self.q_ratio.max()), "qd": float(self.qd_ratio.max()),
                "qdd": float(self.qdd_ratio.max()), "qddd": float(self.qddd_ratio.max())}

    def summary(self) -> str:
        r = self.max_ratios
        return (f"{self.n_samples} samples at {1 / self.dt:.0f} Hz over {self.duration:.3f} s: "
                f"max |qd|/limit {r['qd']:.3f}, |qdd|/limit {r['qdd']:.3f}, "
                f"position use {r['q']:.3f}")

    def to_dict(self) -> dict:
        return {"n_samples": self.n_samples, "dt": self.dt, "duration": self.duration,
                "max_ratios": self.max_ratios,
                "qd_ratio": self.qd_ratio.tolist(), "qdd_ratio": self.qdd_ratio.tolist(),
                "q_ratio": self.q_ratio.tolist(), "qddd_ratio": self.qddd_ratio.tolist()}


def _fail(what: str, j: int, t: float, value: float, limit: float, names, unit: str):
    joint = f"joint {j} ({names[j]})" if names and j < len(names) else f"joint {j}"
    raise ValidationError(f"{what} of {joint} at t={t:.4f} s is {value:.6g} {unit}, "
                          f"limit {limit:.6g} {unit}")


def _colmax(a: np.ndarray) -> np.ndarray:
    """Per-column max of an (M, nq) array; numpy's axis-0 reduce over a short inner axis is
    ~10x slower than reducing a contiguous transposed copy."""
    return np.ascontiguousarray(a.T).max(axis=1)


def _first(mask: np.ndarray):
    k, j = np.argwhere(mask)[0]
    return int(k), int(j)


def validate_samples(t, q, qd, qdd, limits: JointLimits, *, joint_names=None,
                     tol: Tolerances | None = None, check_jerk: bool = True) -> ValidationReport:
    """Validate uniformly sampled trajectory arrays (M,) and (M, nq); see the module doc."""
    tol = tol or Tolerances()
    t = np.asarray(t, dtype=float)
    q, qd, qdd = (np.asarray(a, dtype=float) for a in (q, qd, qdd))
    names = list(joint_names) if joint_names is not None else []
    nq = limits.nq
    if t.ndim != 1 or t.size < 1:
        raise ValidationError(f"need at least 1 sample, got t of shape {t.shape}")
    if t.size == 1:  # a zero-duration trajectory: checked as that state held for one step
        t = np.array([t[0], t[0] + 1e-3])
        q, qd, qdd = (np.repeat(np.atleast_2d(a), 2, axis=0) for a in (q, qd, qdd))
    for name, a in (("q", q), ("qd", qd), ("qdd", qdd)):
        if a.shape != (t.size, nq):
            raise ValidationError(f"{name} has shape {a.shape}, expected ({t.size}, {nq})")
        if not np.all(np.isfinite(a)):
            k, j = _first(~np.isfinite(a))
            raise ValidationError(f"{name} of joint {j} is not finite at t={t[k]:.4f} s")
    if not np.all(np.isfinite(t)):
        raise ValidationError("sample times are not finite")
    h = np.diff(t)
    dt = float(h[0])
    if dt <= 0 or np.any(np.abs(h[:-1] - dt) > 1e-9 + 1e-6 * dt) or not (0 < h[-1] <= dt * (1 + 1e-6) + 1e-9):
        raise ValidationError("sample times must be increasing and uniformly spaced")

    # Per-joint maxima first (one pass each, reused by the report); locate the first offending
    # sample only when a check fails.
    centre = 0.5 * (limits.q_max + limits.q_min)
    half = 0.5 * (limits.q_max - limits.q_min)
    q_ratio = _colmax(np.abs(q - centre)) / half
    if np.any(q_ratio > 1.0 + tol.q / half):
        lo, hi = limits.q_min - tol.q, limits.q_max + tol.q
        k, j = _first((q < lo) | (q > hi))
        lim = limits.q_min[j] if q[k, j] < lo[j] else limits.q_max[j]
        _fail("position", j, t[k], q[k, j], lim, names, "rad")
    qd_ratio = _colmax(np.abs(qd)) / limits.qd_max
    qdd_ratio = _colmax(np.abs(qdd)) / limits.qdd_max
    for what, a, ratio, lim, unit in (("velocity", qd, qd_ratio, limits.qd_max, "rad/s"),
                                      ("acceleration", qdd, qdd_ratio, limits.qdd_max, "rad/s²")):
        if np.any(ratio > 1.0 + tol.rel):
            k, j = _first(np.abs(a) > lim * (1 + tol.rel))
            _fail(what, j, t[k], a[k, j], lim[j], names, unit)

    # continuity
    dq = np.diff(q, axis=0)
    h_max = float(h.max())
    step_max = h_max * limits.qd_max * (1 + tol.rel) + tol.q
    if np.any(_colmax(np.abs(dq)) > step_max):
        k, j = _first(np.abs(dq) > step_max)
        _fail("position jump", j, t[k], dq[k, j], step_max[j], names, "rad")

    # finite-difference brackets
    def bracket_excess(delta, a):
        mean = delta / h[:, None]
        a0, a1 = a[:-1], a[1:]
        return np.maximum(mean - np.maximum(a0, a1), np.minimum(a0, a1) - mean)

    # qd may peak inside an interval: with |qdd| <= A the mean exceeds the end values by <= A·h/4
    tol_v = tol.fd_vel * limits.qd_max + 0.25 * h_max * limits.qdd_max * (1 + tol.rel)
    ev = bracket_excess(dq, qd)
    ev_max = _colmax(ev)
    if np.any(ev_max > tol_v):
        k, j = _first(ev > tol_v)
        _fail("velocity inconsistent with positions: mean velocity - qd", j, t[k],
              ev[k, j], tol_v[j], names, "rad/s")
    dqd = np.diff(qd, axis=0)
    ea = bracket_excess(dqd, qdd)
    ea_max = _colmax(ea)
    tol_a = tol.fd_acc * limits.qdd_max
    if check_jerk:
        # likewise qdd may dip inside an interval (a jerk-limited law coming to rest and starting
        # again within one sample step: a V with slopes ±qddd_max): the mean then leaves the end
        # values by <= qddd_max·h/4. Found at a rest-to-rest junction (transfer_place -> place,
        # FR3 joint 6 reversing, jerk 4.6e3 of 5e3 rad/s³): 1.10 rad/s² outside against 1.0.
        tol_a = tol_a + 0.25 * h_max * limits.qddd_max * (1 + tol.rel)
    if np.any(ea_max > tol_a):
        k, j = _first(ea > tol_a)
        _fail("acceleration inconsistent with velocities: mean acceleration - qdd", j, t[k],
              ea[k, j], tol_a[j], names, "rad/s²")

    # rest at both ends
    for k, where in ((0, "start"), (t.size - 1, "end")):
        bad = np.abs(qd[k]) > tol.rest * limits.qd_max
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            _fail(f"velocity at the {where} (must be at rest)", j, t[k], qd[k, j], 0.0, names,
                  "rad/s")

    # jerk: (qdd_{k+1} - qdd_k)/dt is the mean jerk over the interval, so it is <= the peak
    # jerk when qdd is continuous; a jump in qdd (unsmoothed toppra law) shows up as huge.
    dqdd = np.abs(np.diff(qdd, axis=0))
    jerk = _colmax(dqdd) / h_max
    if check_jerk and np.any(jerk > limits.qddd_max * (1 + tol.rel)):
        lim_step = h[:, None] * limits.qddd_max * (1 + tol.rel)
        k, j = _first(dqdd > lim_step)
        _fail("jerk", j, t[k], dqdd[k, j] / h[k], limits.qddd_max[j], names, "rad/s³")
    return ValidationReport(
        n_samples=int(t.size), dt=dt, duration=float(t[-1] - t[0]),
        q_ratio=q_ratio, qd_ratio=qd_ratio, qdd_ratio=qdd_ratio,
        qddd_ratio=jerk / limits.qddd_max,
        fd_vel_error=float(max(ev_max.max(), 0.0)), fd_acc_error=float(max(ea_max.max(), 0.0)),
        joint_names=names)


def validate_trajectory(traj, limits: JointLimits, dt: float = 1e-3, *, tol: Tolerances | None = None,
                        joint_names=None, check_jerk: bool = True) -> ValidationReport:
    """Sample ``traj`` every ``dt`` s and validate it against ``limits``.

    ``traj`` is a :class:`~sp_motion.trajectory.Trajectory` (or anything with
    ``sample_uniform(dt)``) or a :class:`~sp_motion.export.PlanFile`; a PlanFile stored at this
    ``dt`` is checked on its own samples (what a driver streams), otherwise it is resampled.
    """
    if limits.nq != traj.nq:
        raise ValidationError(f"trajectory has {traj.nq} joints, limits have {limits.nq}")
    if joint_names is None:
        joint_names = getattr(traj, "joint_names", None)
    stored = getattr(traj, "t", None)
    if stored is not None and abs(float(getattr(traj, "dt", -1.0)) - dt) <= 1e-12:
        t, q, qd, qdd = traj.t, traj.q, traj.qd, traj.qdd
    else:
        t, q, qd, qdd = traj.sample_uniform(dt)
    return validate_samples(t, q, qd, qdd, limits, joint_names=joint_names, tol=tol,
                            check_jerk=check_jerk)
