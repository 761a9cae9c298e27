"""Collision-free joint-space transfer between two configurations: the straight joint line when
it is free, else a path through one via point (:data:`VIA_LIFTS`: the joint-space midpoint with
the second joint — the shoulder — turned by a few fixed angles, which lifts the arm over what
blocked the line), else OMPL's RRTConnect around the obstacles.

Every edge is checked continuously, not at samples. The straight line, every motion the
planner tries and every segment of the returned polyline go through
:meth:`sp_motion.collision.CollisionChecker.check_motion` (conservative advancement on the
hulls' distances: a segment it accepts keeps every pair's margin *all along*, not only at
checked points — see :mod:`sp_motion.collision`). Route: OMPL's Python bindings (``ompl==2.0.1``,
nanobind) let a Python class derive from ``ompl.base.MotionValidator``, so ``check_motion`` *is*
OMPL's motion validator (``si.setMotionValidator``) — OMPL's default discrete validator, which
only checks states ``longestValidSegmentFraction`` apart, is never used, and no state
resolution bound is needed. The state validity checker is ``not checker.in_collision(q)``.
After the simplification (OMPL's ``PathSimplifier`` vertex reduction and collapse, then
greedy shortcuts and corner cuts, all through the same validator) duplicate points are
dropped and every final segment is checked once more with ``check_motion``, exactly as
returned (motions already proven are remembered, so this is free for them). A segment that
does not pass (not expected: only if the bindings call the validator in an unforeseen way)
makes it fall back to the unsimplified RRT path, checked the same way, else a
:class:`CollisionError`: a returned :class:`TransferPath` is always continuously free.

Determinism: with ``TransferConfig.seed`` set, OMPL's global seed
(``ompl.util.RNG.setSeed``) is reset before each query and every OMPL object is built afresh,
so the same query on the same machine gives the same waypoints — as long as the planner and
the simplifier finish within their time limits (RRTConnect stops at its first solution; the
simplifier converges in a few ms on these paths, far under ``simplify_time``).

The waypoints are a polyline through straight joint segments: time them with
:func:`sp_motion.timing.time_path`, whose spline passes through the waypoints but rounds
their corners — check the timed path (``check_motion`` takes a ``TimedPath``) or time each
segment rest-to-rest where the corners matter.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field

from .collision import RESOLUTION, CollisionChecker
from .config import ConfigModel, NonNegative, Positive
from .errors import CollisionError, InputError, TransferTimeoutError

#: Joint values closer than this (rad, every joint) are the same waypoint.
DUPLICATE_TOL = 1e-12
#: Corner cutting after the vertex reduction: rounds, and the fractions of the adjacent segments
#: tried (widest first) for the chord that replaces a corner.
CORNER_ROUNDS = 2
CORNER_CUTS = (0.8, 0.4)
#: Slack (rad) on the joint limits for the start and goal (IK solutions sit on them).
LIMIT_TOL = 1e-9
#: Via points tried before OMPL, in order: the midpoint of the two ends with the second joint
#: (index 1, the shoulder of the arms here) moved by these angles (rad), clipped into the limits.
#: Measured on 30 generated pick-and-place scenes (FR3): each of the 12 legs that needed OMPL
#: (42-112 ms of OMPL each) was free through the first of them, checked in 2-7 ms.
VIA_LIFTS = (-0.3, 0.3, -0.6, 0.6)


class TransferConfig(ConfigModel):
    """Parameters of :func:`plan_transfer`.

    ``timeout`` (s): OMPL's solve time limit; ``simplify_time`` (s): OMPL's
    ``simplifySolution`` limit (0 = no simplification); ``planner``: "RRTConnect";
    ``range`` (rad, RRTConnect's maximum edge length in joint space; None = OMPL's default,
    0.2 × the joint box's diagonal); ``seed``: OMPL's RNG seed for reproducible answers (None =
    OMPL's own random seed); ``resolution`` (rad): :meth:`CollisionChecker.check_motion`'s
    resolution (a stretch shorter than this whose clearance cannot be proven is a collision).
    """

    what: ClassVar[str] = "transfer config"

    timeout: Positive = 1.0
    via: bool = True
    simplify_time: NonNegative = 0.2
    planner: Literal["RRTConnect"] = "RRTConnect"
    range: Positive | None = None
    seed: Annotated[int, Field(ge=0, lt=2**32 - 1)] | None = 0
    resolution: Positive = RESOLUTION


@dataclass
class TransferPath:
    """A transfer: ``waypoints`` (N ≥ 2, nq) from q_start to q_goal joined by straight joint
    segments, each checked continuously; ``method`` "direct" (the straight line, N = 2), "via"
    (through one :data:`VIA_LIFTS` via point, N = 3) or "ompl"; ``planning_ms`` the whole call,
    ``ompl_ms`` OMPL's solve + simplify (0 unless "ompl")."""

    waypoints: np.ndarray
    method: Literal["direct", "via", "ompl"]
    planning_ms: float
    ompl_ms: float

    @property
    def joint_length(self) -> float:
        """Sum of the segments' Euclidean joint-space lengths (rad)."""
        return float(np.sum(np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)))


def plan_transfer(checker: CollisionChecker, q_start, q_goal, config: TransferConfig | None = None, *,
                  what: str = "transfer", fingers_in_soil: bool = False) -> TransferPath:
    """A continuously collision-free joint path ``q_start`` → ``q_goal`` (see the module docstring).

    Raises :class:`CollisionError` if the start or the goal collides (naming which, with the
    contacts), :class:`TransferTimeoutError` if OMPL finds no path within ``config.timeout``
    (naming ``what`` and the limit), :class:`InputError` for a malformed or out-of-limits end.
    """
    t0 = time.perf_counter()
    cfg = TransferConfig() if config is None else config
    robot = checker.robot
    lo, hi = robot.limits.q_min, robot.limits.q_max
    ends = []
    for name, q in (("start", q_start), ("goal", q_goal)):
        q = robot.check_q(q, f"{what} {name}").copy()
        if np.any(q < lo - LIMIT_TOL) or np.any(q > hi + LIMIT_TOL):
            j = int(np.argmax(np.maximum(lo - q, q - hi)))
            raise InputError(f"{what}: {name} outside the joint limits ({robot.joint_names[j]} = {q[j]:.4f} "
                             f"not in [{lo[j]:.4f}, {hi[j]:.4f}])")
        if checker.in_collision(q, fingers_in_soil):
            contacts = checker.contacts(q, fingers_in_soil)
            listed = ", ".join(str(c) for c in contacts[:3]) or "within the margin"
            raise CollisionError(f"{what}: {name} in collision: {listed}")
        ends.append(np.clip(q, lo, hi))
    qa, qb = ends
    direct = np.array([qa, qb])
    if checker.check_motion(direct, fingers_in_soil, resolution=cfg.resolution) is None:
        return TransferPath(direct, "direct", (time.perf_counter() - t0) * 1e3, 0.0)
    if cfg.via:
        for via in via_points(robot, qa, qb):
            path = np.array([qa, via, qb])
            if (not checker.in_collision(via, fingers_in_soil)
                    and checker.check_motion(path, fingers_in_soil, resolution=cfg.resolution) is None):
                return TransferPath(path, "via", (time.perf_counter() - t0) * 1e3, 0.0)

    t1 = time.perf_counter()
    waypoints = _plan_ompl(checker, qa, qb, cfg, what, fingers_in_soil)
    t2 = time.perf_counter()
    return TransferPath(waypoints, "ompl", (t2 - t0) * 1e3, (t2 - t1) * 1e3)


def via_points(robot, qa: np.ndarray, qb: np.ndarray) -> list[np.ndarray]:
    """The via points tried between ``qa`` and ``qb`` (see :data:`VIA_LIFTS`), distinct from
    both ends and from each other."""
    lo, hi = robot.limits.q_min, robot.limits.q_max
    out: list[np.ndarray] = []
    for lift in VIA_LIFTS:
        v = 0.5 * (qa + qb)
        v[min(1, robot.nq - 1)] += lift
        v = np.clip(v, lo, hi)
        if all(np.max(np.abs(v - w)) > DUPLICATE_TOL for w in (qa, qb, *out)):
            out.append(v)
    return out


class _Checks:
    """The collision callbacks OMPL calls (thousands of times: kept cheap), with a record of the
    segments ``check_motion`` accepted (exact bytes of both ends, in that order)."""

    def __init__(self, checker: CollisionChecker, nq: int, fingers_in_soil: bool, resolution: float):
        self.checker, self.nq = checker, nq
        self.soil, self.resolution = fingers_in_soil, resolution
        self.proven: set[bytes] = set()
        self.error: BaseException | None = None
        self.unforeseen = 0  # validator calls with OMPL's lastValid argument (answered False)

    def q(self, state) -> np.ndarray:
        return np.array([state[i] for i in range(self.nq)])

    def valid(self, state) -> bool:
        if self.error is not None:
            return False
        try:
            return not self.checker.in_collision(self.q(state), self.soil)
        except BaseException as exc:  # never let an exception cross into C++
            self.error = exc
            return False

    def segment(self, a: np.ndarray, b: np.ndarray) -> bool:
        key = a.tobytes() + b.tobytes()
        if key in self.proven:
            return True
        ok = self.checker.check_motion(np.array([a, b]), self.soil, resolution=self.resolution) is None
        if ok:
            self.proven.add(key)
        return ok

    def motion(self, s1, s2) -> bool:
        if self.error is not None:
            return False
        try:
            return self.segment(self.q(s1), self.q(s2))
        except BaseException as exc:
            self.error = exc
            return False


def _validator_class():
    from ompl import base as ob

    class ContinuousMotionValidator(ob.MotionValidator):
        """OMPL motion validator = :meth:`CollisionChecker.check_motion` on the straight segment."""

        def __init__(self, si, checks: _Checks):
            super().__init__(si)
            self.checks = checks

        def checkMotion(self, s1, s2, *last_valid) -> bool:  # noqa: N802 (OMPL's name)
            if last_valid:  # the overload reporting the last valid state: not answered here
                self.checks.unforeseen += 1
                return False
            return self.checks.motion(s1, s2)

    return ContinuousMotionValidator


_VALIDATOR = None


def _plan_ompl(checker: CollisionChecker, qa: np.ndarray, qb: np.ndarray, cfg: TransferConfig,
               what: str, fingers_in_soil: bool) -> np.ndarray:
    global _VALIDATOR
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    if _VALIDATOR is None:
        _VALIDATOR = _validator_class()
    robot = checker.robot
    nq = robot.nq
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)  # OMPL logs "already started" on every reseed, and its timeouts
    try:
        if cfg.seed is not None:
            ou.RNG.setSeed(int(cfg.seed) + 1)  # OMPL ignores a seed of 0
        space = ob.RealVectorStateSpace(nq)
        bounds = ob.RealVectorBounds(nq)
        for j in range(nq):
            bounds.setLow(j, float(robot.limits.q_min[j]))
            bounds.setHigh(j, float(robot.limits.q_max[j]))
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        checks = _Checks(checker, nq, fingers_in_soil, cfg.resolution)
        si.setStateValidityChecker(checks.valid)
        validator = _VALIDATOR(si, checks)
        si.setMotionValidator(validator)
        si.setup()
        ss = og.SimpleSetup(si)
        start, goal = space.allocState(), space.allocState()
        for j in range(nq):
            start[j], goal[j] = float(qa[j]), float(qb[j])
        ss.setStartAndGoalStates(start, goal)
        planner = og.RRTConnect(si)
        if cfg.range is not None:
            planner.setRange(float(cfg.range))
        ss.setPlanner(planner)
        ss.setup()
        ss.solve(float(cfg.timeout))
        if checks.error is not None:
            raise checks.error
        if not ss.haveExactSolutionPath():
            raise TransferTimeoutError(f"{what}: no collision-free joint path found within the "
                                       f"{cfg.timeout:g} s time limit (OMPL {cfg.planner})")
        path = ss.getSolutionPath()
        raw = _states(path, nq)
        simplified = raw
        if cfg.simplify_time > 0 and len(raw) > 2:
            simplified = _simplify(og.PathSimplifier(si), path, checks, time.perf_counter() + cfg.simplify_time)
    finally:
        ou.setLogLevel(level)
    for path in (simplified, raw):
        path = _dedupe(path, qa, qb)
        if all(checks.segment(path[k], path[k + 1]) for k in range(len(path) - 1)):
            return path
    raise CollisionError(f"{what}: the planned path failed its continuous re-check")  # pragma: no cover


def _simplify(ps, path, checks: _Checks, deadline: float) -> np.ndarray:
    """OMPL's vertex reduction and close-vertex collapse (random, from the seeded RNG) until
    they stop helping, then a greedy pass joining each kept vertex to the farthest one it sees
    directly, then corner cutting (a chord across each corner, widest that is free), greedy
    again — deterministic, bounded by ``deadline``. (OMPL's ``simplifySolution`` also
    subdivides and B-spline-smooths the path: with a continuous check of ~1–5 ms per motion
    that alone took ~250 ms for a 7-joint path.)"""
    for _ in range(5):
        if time.perf_counter() > deadline:
            break
        changed = ps.reduceVertices(path)
        changed = ps.collapseCloseVertices(path) or changed
        if checks.error is not None:
            raise checks.error
        if not changed or path.getStateCount() <= 2:
            break
    qs = _greedy(_states(path, checks.nq), checks, deadline)
    for _ in range(CORNER_ROUNDS):
        out, changed = [qs[0]], False
        for k in range(1, len(qs) - 1):
            prev, v, nxt = out[-1], qs[k], qs[k + 1]
            for t in CORNER_CUTS:  # replace the corner v by a chord across it, as wide as it goes
                if time.perf_counter() > deadline:
                    break
                a, b = v + t * (prev - v), v + t * (nxt - v)
                if checks.segment(a, b):
                    out += [a, b]
                    changed = True
                    break
            else:
                out.append(v)
        out.append(qs[-1])
        qs = _greedy(np.array(out), checks, deadline)
        if not changed:
            break
    return qs


def _greedy(qs: np.ndarray, checks: _Checks, deadline: float) -> np.ndarray:
    """Each kept vertex joined to the farthest later one it reaches on a free straight segment."""
    keep, i = [qs[0]], 0
    while i < len(qs) - 1:
        j = len(qs) - 1
        while j > i + 1 and (time.perf_counter() > deadline or not checks.segment(qs[i], qs[j])):
            j -= 1
        keep.append(qs[j])
        i = j
    return np.array(keep)


def _states(path, nq: int) -> np.ndarray:
    return np.array([[path.getState(i)[j] for j in range(nq)] for i in range(path.getStateCount())])


def _dedupe(path: np.ndarray, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Consecutive duplicates dropped; the ends exactly ``qa`` and ``qb``."""
    keep = [path[0]]
    for q in path[1:]:
        if np.max(np.abs(q - keep[-1])) > DUPLICATE_TOL:
            keep.append(q)
    if len(keep) == 1:
        keep.append(path[-1])
    out = np.array(keep)
    if not (np.array_equal(out[0], qa) and np.array_equal(out[-1], qb)):  # OMPL copies them as doubles
        raise CollisionError("transfer: the planned path does not join the start and the goal")  # pragma: no cover
    return out
