"""sp_motion.transfer: straight joint line when free, OMPL RRTConnect around obstacles, every
segment continuously collision-free (re-checked here densely and independently)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from sp_motion.collision import CollisionChecker
from sp_motion.errors import CollisionError, PlanningError, TransferTimeoutError
from sp_motion.ik import solve_ik
from sp_motion.robot import load_robot
from sp_motion.transfer import TransferConfig, TransferPath, plan_transfer

TOP_DOWN = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def fr3():
    return load_robot("fr3")


@pytest.fixture(scope="module")
def ends(fr3):
    qa = solve_ik(fr3, pin.SE3(TOP_DOWN, np.array([0.5, 0.25, 0.1])))
    qb = solve_ik(fr3, pin.SE3(TOP_DOWN, np.array([0.5, -0.25, 0.1])))
    return qa, qb


def _walled(robot, size=(0.05, 0.05, 0.3), center=(0.5, 0.0, 0.15)) -> CollisionChecker:
    c = CollisionChecker(robot)
    c.add_box("wall", list(size), pin.SE3(np.eye(3), np.array(center)))
    return c


def _dense_free(checker: CollisionChecker, waypoints: np.ndarray, step: float = 1e-3) -> list[str]:
    """Every segment sampled at most ``step`` rad apart (largest joint): colliding samples."""
    bad = []
    for k in range(len(waypoints) - 1):
        a, b = waypoints[k], waypoints[k + 1]
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        for s in np.linspace(0.0, 1.0, n + 1):
            if checker.in_collision(a + s * (b - a)):
                bad.append(f"segment {k} at {s:.4f}")
    return bad


def test_free_straight_line_is_direct(fr3, ends):
    c = CollisionChecker(fr3)
    p = plan_transfer(c, *ends)
    assert isinstance(p, TransferPath)
    assert p.method == "direct" and p.waypoints.shape == (2, fr3.nq) and p.ompl_ms == 0.0
    assert np.array_equal(p.waypoints[0], ends[0]) and np.array_equal(p.waypoints[1], ends[1])
    assert p.planning_ms > 0


def test_wall_needs_ompl_and_the_path_is_free(fr3, ends):
    from sp_motion.timing import time_path

    c = _walled(fr3)
    qa, qb = ends
    assert c.check_motion(np.array([qa, qb])) is not None, "the wall must block the straight line"
    p = plan_transfer(c, qa, qb, TransferConfig(via=False))  # OMPL itself (no via points first)
    assert p.method == "ompl" and len(p.waypoints) >= 3 and p.ompl_ms > 0
    assert p.planning_ms >= p.ompl_ms
    assert np.array_equal(p.waypoints[0], qa) and np.array_equal(p.waypoints[-1], qb)
    assert np.all(np.max(np.abs(np.diff(p.waypoints, axis=0)), axis=1) > 1e-12), "duplicate waypoints"
    lim = fr3.limits
    assert np.all(p.waypoints >= lim.q_min) and np.all(p.waypoints <= lim.q_max)
    for k in range(len(p.waypoints) - 1):
        assert c.check_motion(p.waypoints[k:k + 2]) is None, f"segment {k}"
    assert _dense_free(c, p.waypoints) == []
    # the exact meshes (an independent geometry) agree on self and ground at the waypoints
    from exact_check import ExactChecker

    exact = ExactChecker(fr3)
    for q in p.waypoints:
        assert exact.self_contacts(q) == []
    # timed with the existing toppra timing, and validated at 1 kHz (raises on a violation)
    from sp_motion.trajectory import Trajectory
    from sp_motion.validate import validate_trajectory

    traj = Trajectory.from_pieces([("transfer", time_path(p.waypoints, lim))])
    report = validate_trajectory(traj, lim)
    assert traj.duration > 0 and report.n_samples > 100


def test_same_seed_same_answer(fr3, ends):
    c = _walled(fr3)
    a = plan_transfer(c, *ends, TransferConfig(seed=3, via=False))
    b = plan_transfer(c, *ends, TransferConfig(seed=3, via=False))
    assert a.method == b.method == "ompl"
    assert np.array_equal(a.waypoints, b.waypoints)


def test_goal_in_the_box_is_refused(fr3, ends):
    qa, qb = ends
    c = CollisionChecker(fr3)
    c.add_box("crate", [0.3, 0.3, 0.3], pin.SE3(np.eye(3), np.array([0.5, -0.25, 0.15])))
    with pytest.raises(CollisionError, match=r"place: goal in collision: .*crate"):
        plan_transfer(c, qa, qb, what="place")
    with pytest.raises(CollisionError, match=r"transfer: start in collision"):
        plan_transfer(c, qb, qa)


def test_timeout_is_typed_and_names_the_leg(fr3, ends):
    c = _walled(fr3, size=(0.6, 0.05, 0.5), center=(0.6, 0.0, 0.25))
    with pytest.raises(TransferTimeoutError, match=r"transfer to the crate: .*0\.01 s") as info:
        plan_transfer(c, *ends, TransferConfig(timeout=0.01, via=False), what="transfer to the crate")
    assert isinstance(info.value, PlanningError)


def test_a_via_point_before_ompl(fr3, ends):
    """A wall the straight line meets: one of the fixed via points (the midpoint with the shoulder
    turned) gets over it before OMPL is asked; the path is checked continuously, densely free and
    inside the limits. (A tall wide wall blocks every via path: that is OMPL's case.)"""
    from sp_motion.transfer import via_points

    qa, qb = ends
    c = _walled(fr3, size=(0.05, 0.05, 0.2), center=(0.5, 0.0, 0.1))
    assert c.check_motion(np.array([qa, qb])) is not None, "the wall must block the straight line"
    p = plan_transfer(c, qa, qb)
    assert p.method == "via" and p.ompl_ms == 0.0 and p.waypoints.shape == (3, fr3.nq)
    assert any(np.array_equal(p.waypoints[1], v) for v in via_points(fr3, qa, qb))
    assert np.array_equal(p.waypoints[0], qa) and np.array_equal(p.waypoints[-1], qb)
    assert c.check_motion(p.waypoints) is None and _dense_free(c, p.waypoints) == []
    lim = fr3.limits
    assert np.all(p.waypoints >= lim.q_min) and np.all(p.waypoints <= lim.q_max)
    # a tall wide wall: no via point clears it
    tall = _walled(fr3, size=(0.6, 0.05, 0.9), center=(0.6, 0.0, 0.45))
    assert all(tall.check_motion(np.array([qa, v, qb])) is not None for v in via_points(fr3, qa, qb))


def test_config_is_validated():
    from sp_motion.errors import InputError

    with pytest.raises(InputError, match="timeout"):
        TransferConfig(timeout=0)
    with pytest.raises(InputError, match="planner"):
        TransferConfig(planner="PRM")
    assert TransferConfig(range=0.5, seed=None).range == 0.5
