"""placo QP IK: FK round trip, tolerance, limits, seeds, typed failures."""

import math

import numpy as np
import pinocchio as pin
import pytest

from sp_motion.errors import StartStateError, UnreachableError
from sp_motion.ik import IKSolver, pose_error, seeds_for, solve_ik, validate_start
from sp_motion.robot import load_robot


@pytest.mark.parametrize("name", ["fr3", "panda", "ur5"])
def test_fk_ik_round_trip_random_reachable_poses(name):
    """Poses made by FK of random in-limit q are solved back to ≤ 0.1 mm / 0.1°."""
    r = load_robot(name)
    ik = IKSolver(r)
    rng = np.random.default_rng(1)
    mid, half = (r.limits.q_min + r.limits.q_max) / 2, (r.limits.q_max - r.limits.q_min) / 2
    solved = 0
    for _ in range(20):
        q_true = mid + 0.6 * half * rng.uniform(-1, 1, r.nq)
        T = r.fk(q_true)
        seed = q_true + rng.normal(scale=0.3, size=r.nq)
        res = ik.solve_many(T, seeds_for(r, seed, n_random=4, rng=2))
        assert res.converged
        dp, dr = pose_error(r.fk(res.q), T)
        assert dp <= 1e-4 and dr <= math.radians(0.1)
        assert np.all(r.limits.within(res.q))
        solved += 1
    assert solved == 20


def test_solution_respects_hard_joint_limits():
    """A target just outside what joint 1's range allows is not reached by leaving the range."""
    r = load_robot("panda")
    ik = IKSolver(r)
    q = r.q_home.copy()
    q[0] = r.limits.q_max[0] - 1e-3
    T = r.fk(q)
    # rotate the target about the base z beyond joint 1's upper limit
    T_out = pin.SE3(pin.utils.rotate("z", 0.2), np.zeros(3)) * T
    res = ik.solve(T_out, q)
    assert np.all(r.limits.within(res.q))
    # the solver's margin (limit_margin inside the datasheet range) holds too, and joint 1 is
    # pushed onto that bound, not past it; the wrist/elbow redundancy may or may not reach it
    assert np.all(res.q >= ik.q_lower) and np.all(res.q <= ik.q_upper)
    assert res.q[0] == pytest.approx(ik.q_upper[0], abs=1e-9)


def test_unreachable_gives_typed_error_with_residual():
    r = load_robot("fr3")
    target = pin.SE3(np.diag([1.0, -1.0, -1.0]), np.array([1.5, 0.0, 0.2]))
    with pytest.raises(UnreachableError) as ei:
        solve_ik(r, target)
    pos, rot = ei.value.residual
    assert pos > 0.3  # ~0.6 m beyond the reach
    assert "unreachable" in str(ei.value) and "mm" in str(ei.value)


def test_start_state_validation():
    r = load_robot("panda")
    assert np.allclose(validate_start(r, r.q_home), r.q_home)
    with pytest.raises(StartStateError, match="panda_joint4"):
        validate_start(r, np.zeros(7))  # q = 0 violates joint 4 ([-3.07, -0.07])
    with pytest.raises(StartStateError, match="7 joint values"):
        validate_start(r, [0.0, 0.0])
    with pytest.raises(StartStateError, match="finite"):
        validate_start(r, [np.nan] * 7)
    # a measured state a hair past a limit (within tol) is put onto it; further is refused
    q = r.q_home.copy()
    q[0] = r.limits.q_max[0] + 5e-7
    assert validate_start(r, q)[0] == r.limits.q_max[0]
    q[0] = r.limits.q_max[0] + 1e-5
    with pytest.raises(StartStateError, match="panda_joint1"):
        validate_start(r, q)


def test_velocity_limited_steps_are_bounded():
    """With dt set, placo's velocity limits bound each QP step to qd_max·dt."""
    r = load_robot("fr3")
    dt = 0.01
    ik = IKSolver(r, dt=dt, max_iters=400)
    T = r.fk(r.q_home + np.array([0.5, 0.3, 0.0, 0.3, 0.0, 0.2, 0.4]))
    res = ik.solve(T, r.q_home, posture_iters=0, max_iters=1)
    assert np.all(np.abs(res.q - r.q_home) <= r.limits.qd_max * dt + 1e-9)
    res = ik.solve(T, r.q_home, posture_iters=0)
    assert res.converged and res.iterations > 10


def test_seeds_order_and_determinism():
    r = load_robot("ur5")
    a = seeds_for(r, r.q_home + 0.1, n_random=3, rng=0)
    b = seeds_for(r, r.q_home + 0.1, n_random=3, rng=0)
    assert len(a) == 5
    np.testing.assert_allclose(a[0], r.q_home + 0.1)
    np.testing.assert_allclose(a[1], r.q_home)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert all(np.all(r.limits.within(s)) for s in a[1:])
