"""Straight TCP lines (approach, lift, retreat) as joint waypoints, by IK along the line.

The line from ``T_start`` to ``T_end`` is p(s) = p0 + s (p1 − p0), R(s) = R0 exp(s log(R0ᵀ R1)),
s ∈ [0, 1]. Waypoints are solved in order, each seeded with the previous solution and without a
posture pull, so every step is the minimum-norm joint motion (no branch flip); a step larger
than ``max_joint_step`` is refused. The timed trajectory interpolates between waypoints in joint
space, so each interval is checked at its joint-space midpoint and split until the TCP there is
within ``line_tolerance`` of the line: the timed motion then stays well inside 1 mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import CartesianPathError
from .ik import IKSolver

#: At most this many interval splits per line (guards against a singular stretch).
MAX_SPLITS = 64


@dataclass
class CartesianPath:
    """Joint waypoints ``q`` (N, nq) of a straight TCP line, the TCP target positions ``points``
    (N, 3, base frame), the line parameters ``s`` (N,), and the largest measured distance of the
    TCP from the line at the waypoints and interval midpoints (``max_deviation``, m)."""

    q: np.ndarray
    points: np.ndarray
    s: np.ndarray
    start: pin.SE3
    end: pin.SE3
    max_deviation: float

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.end.translation - self.start.translation))


def line_pose(T0: pin.SE3, T1: pin.SE3, s: float) -> pin.SE3:
    """The pose at parameter ``s`` ∈ [0, 1] on the straight line T0 → T1 (slerp orientation)."""
    R = T0.rotation @ pin.exp3(s * pin.log3(T0.rotation.T @ T1.rotation))
    return pin.SE3(R, (1.0 - s) * T0.translation + s * T1.translation)


def distance_to_segment(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (m) of ``points`` (..., 3) to the segment a–b."""
    ab = b - a
    L2 = float(ab @ ab)
    p = np.asarray(points, dtype=float)
    if L2 < 1e-18:
        return np.linalg.norm(p - a, axis=-1)
    t = np.clip(((p - a) @ ab) / L2, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def cartesian_line(ik: IKSolver, q_start, T_start: pin.SE3, T_end: pin.SE3, *, step: float = 0.02,
                   max_joint_step: float = 0.3, line_tolerance: float = 5e-4,
                   what: str = "line") -> CartesianPath:
    """Joint waypoints along the straight TCP line ``T_start`` → ``T_end`` starting at ``q_start``
    (which must already reach ``T_start``). Raises CartesianPathError (IK fails on the line,
    joint jump, or no convergence to the line)."""
    robot = ik.robot
    model, data, fid = robot.model, robot.data(), robot.tcp_frame_id

    def tcp_position(q: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(model, data, q)
        return data.oMf[fid].translation

    q0 = np.asarray(q_start, dtype=float)
    length = float(np.linalg.norm(T_end.translation - T_start.translation))
    angle = float(np.linalg.norm(pin.log3(T_start.rotation.T @ T_end.rotation)))
    n = max(1, int(np.ceil(max(length / step, angle / 0.1))))
    s_list = list(np.linspace(0.0, 1.0, n + 1))
    qs = [q0]
    a, b = T_start.translation, T_end.translation
    max_dev = float(distance_to_segment(tcp_position(q0), a, b))
    i, splits = 1, 0
    while i < len(s_list):
        s = s_list[i]
        res = ik.solve(line_pose(T_start, T_end, s), qs[-1], posture_iters=0, max_iters=20)
        if not res.converged:
            raise CartesianPathError(
                f"{what}: IK fails at {s * length * 1e3:.0f} of {length * 1e3:.0f} mm "
                f"(residual {res.position_error * 1e3:.2f} mm)")
        jump = float(np.max(np.abs(res.q - qs[-1])))
        mid_dev = float(distance_to_segment(tcp_position(0.5 * (res.q + qs[-1])), a, b))
        if jump > max_joint_step or mid_dev > line_tolerance:
            if splits >= MAX_SPLITS or s - s_list[i - 1] < 1e-4:
                raise CartesianPathError(
                    f"{what}: joint step {jump:.3f} rad / deviation {mid_dev * 1e3:.2f} mm between "
                    f"waypoints cannot be reduced (singularity or branch change)")
            s_list.insert(i, 0.5 * (s_list[i - 1] + s))
            splits += 1
            continue
        qs.append(res.q)
        max_dev = max(max_dev, mid_dev, res.position_error)
        i += 1
    s_arr = np.asarray(s_list)
    points = a + s_arr[:, None] * (b - a)
    return CartesianPath(np.asarray(qs), points, s_arr, T_start, T_end, max_dev)
