"""Executing a plan in the physics cell: 1 kHz joint targets, joint impedance, force-limited hand.

The arm tracks the plan's samples (q, q̇, q̈ at the plan's dt, normally 1 ms) with a joint-
impedance law: the MJCF's position servos (franky-sim's gains Kp, Kv, clamped to the FR3 torque
limits 87 / 12 N·m) aimed at ``q_d + (Kv/Kp) q̇_d`` — so they act as ``Kp (q_d − q) + Kv (q̇_d − q̇)``
— plus a feed-forward ``M(q) q̈_d + c(q, q̇) + g(q)`` (MuJoCo's own mass matrix and bias forces).
MuJoCo integrates the servos implicitly (``implicitfast``),
which a hand-written ``qfrc_applied`` PD at these gains is not.

The hand is the Franka hand's behaviour, not its PD stand-in: a ``close`` event is a force-
controlled grasp — both fingers close at ``gripper_speed`` until they stall, then press with at
most ``gripper_force`` each (``0`` never closes) — and an ``open`` event moves them to the
event's width. Both act on the MJCF's finger tendon (tendon force = 2 × finger force).

Everything is stepped directly (no server, no real-time pacing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..errors import InputError

# Hand servo gains on the finger tendon (its length = one finger's travel = width / 2).
_OPEN_KP, _OPEN_KV = 2000.0, 100.0


@dataclass
class ContactEvent:
    """A contact the robot (or the carried tuber) was not allowed, above the force threshold."""

    t: float
    a: str  # robot geom, or the carried tuber's geom
    b: str  # what it touched
    force: float  # N, normal


@dataclass
class Execution:
    """What happened. Logs every ``log_dt`` s: ``t`` (s), ``positions`` (n, bodies, 3) of the
    loose bodies (base frame, m), ``width`` (n,) the finger opening (m), ``held`` (n,) the index
    of the loose body touching both fingers (-1: none), ``orientations`` (n, bodies, 4) their
    unit quaternions (w, x, y, z; base frame; None where an engine does not log them)."""

    t: np.ndarray
    positions: np.ndarray
    width: np.ndarray
    held: np.ndarray
    events: list[ContactEvent] = field(default_factory=list)
    tracking_error_max: float = 0.0  # rad, over the whole run
    sim_time: float = 0.0
    wall_time: float = 0.0
    orientations: np.ndarray | None = None

    def index(self, t: float) -> int:
        """Log index at or just before time ``t``."""
        return int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1))


class Engine:
    """Runs a sampled trajectory with gripper events in a :class:`~sp_motion.sim.model.CellModel`.

    ``contact_force`` (N): contacts of robot geoms with anything, and of the carried tuber with
    anything but the fingers, above this normal force are :class:`ContactEvent` s — except the
    fingers touching the tuber being picked (``allowed`` at that time)."""

    def __init__(self, cell_model, *, contact_force: float = 10.0, log_dt: float = 0.01, check_every: int = 2):
        self.cm = cell_model
        m = cell_model.model
        self.contact_force = float(contact_force)
        self.log_every = max(1, int(round(log_dt / m.opt.timestep)))
        self.check_every = int(check_every)
        self.hand = m.actuator("hand").id
        self.arm_act = np.array([m.actuator(f"fr3_joint{i}").id for i in range(1, 8)])
        m.actuator_ctrllimited[self.hand] = 0
        # Kv / Kp of the servos: the set-point lead that feeds q̇_d forward.
        self.lead = m.actuator_biasprm[self.arm_act, 2] / m.actuator_biasprm[self.arm_act, 1]
        self._force = np.zeros(6)
        self._closing: float | None = None
        self.set_hand("open", 0.08)

    # --- hand -----------------------------------------------------------------------------------
    def set_hand(self, action: str, width: float, force: float | None = None) -> None:
        m, d, c = self.cm.model, self.cm.data, self.cm.config
        a = self.hand
        f = c.gripper_force if force is None else float(force)
        if action == "close":
            # Force control without a clamp: each step the tendon stiffness is set so that it
            # pulls with exactly 2 f at the current opening (see _close_step), plus damping that
            # limits the closing speed to gripper_speed. Nothing saturates, so MuJoCo's implicit
            # integration sees the true force law (a clamped velocity servo chattered open).
            self._closing = f
            m.actuator_gainprm[a, :3] = [0.0, 0.0, 0.0]
            m.actuator_biasprm[a, :3] = [0.0, 0.0, -2 * f / c.gripper_speed]
            m.actuator_forcerange[a] = [-1e4, 1e4]
            d.ctrl[a] = 0.0
            self._close_step()
        elif action == "open":
            self._closing = None
            m.actuator_gainprm[a, :3] = [_OPEN_KP, 0.0, 0.0]
            m.actuator_biasprm[a, :3] = [0.0, -_OPEN_KP, -_OPEN_KV]
            m.actuator_forcerange[a] = [-140.0, 140.0]
            d.ctrl[a] = float(np.clip(width, 0.0, 0.08)) / 2
        else:
            raise InputError(f"unknown gripper action {action!r}")

    def _close_step(self) -> None:
        f = self._closing
        if f is not None:
            L = float(self.cm.data.actuator_length[self.hand])
            self.cm.model.actuator_biasprm[self.hand, 1] = -2 * f / max(L, 0.002)

    def width(self) -> float:
        return float(self.cm.data.qpos[self.cm.finger_qpos].sum())

    # --- running --------------------------------------------------------------------------------
    def run(self, t, q, qd, qdd, gripper=(), *, allowed=None, carried=None, hold_end: float = 0.3) -> Execution:
        """Track samples ``q``/``qd``/``qdd`` (n, 7) at times ``t`` (n,) from ``t[0]``, fire
        ``gripper`` events (objects with ``t``, ``action``, ``width``) at their times, then hold
        the last sample ``hold_end`` s. ``allowed(t)`` -> loose-body index the fingers may touch
        (or -1); ``carried(t)`` -> the loose-body index being carried (or -1)."""
        import time

        cm = self.cm
        m, d = cm.model, cm.data
        dt_sim = m.opt.timestep
        t = np.asarray(t, float)
        q, qd, qdd = (np.asarray(x, float) for x in (q, qd, qdd))
        if len(t) < 1 or q.shape != (len(t), 7):
            raise InputError("the trajectory to execute must be (n, 7) joint samples with n times")
        dt_plan = float(t[1] - t[0]) if len(t) > 1 else dt_sim
        if abs(dt_plan - dt_sim) > 1e-9:
            raise InputError(f"plan samples every {dt_plan * 1e3:.3g} ms; the physics steps every "
                             f"{dt_sim * 1e3:.3g} ms (resample the plan at the physics rate)")
        events = sorted(gripper, key=lambda e: e.t)
        n_hold = int(round(hold_end / dt_sim))
        n = len(t) + n_hold
        nb = len(cm.bodies)
        n_log = n // self.log_every + 1
        log_t = np.zeros(n_log)
        log_p = np.zeros((n_log, nb, 3))
        log_o = np.zeros((n_log, nb, 4))
        log_w = np.zeros(n_log)
        log_h = np.full(n_log, -1, int)
        out_events: list[ContactEvent] = []
        body_ids = np.array([b.body_id for b in cm.bodies], int)
        Mqdd = np.zeros(m.nv)
        acc = np.zeros(m.nv)
        err_max = 0.0
        ev_i = 0
        k_log = 0
        d.time = float(t[0])  # physics clock = plan clock (contacts and logs are in plan time)
        w0 = time.perf_counter()
        for k in range(n):
            i = min(k, len(t) - 1)
            tk = t[0] + k * dt_sim
            while ev_i < len(events) and events[ev_i].t <= tk + 1e-9:
                e = events[ev_i]
                self.set_hand(e.action, e.width, getattr(e, "force", None))
                ev_i += 1
            holding = k >= len(t)
            acc[:] = 0.0
            if not holding:
                acc[cm.arm_dof] = qdd[i]
            mujoco.mj_mulM(m, d, Mqdd, acc)
            # The velocity feed-forward goes into the servo's set point (q_d + Kv/Kp q̇_d), not into
            # qfrc_applied: the servo's output is clamped to the torque limits, and a damping term
            # outside that clamp would no longer cancel the one inside it.
            lead = 0.0 if holding else self.lead * qd[i]
            d.ctrl[self.arm_act] = q[i] + lead
            d.qfrc_applied[cm.arm_dof] = d.qfrc_bias[cm.arm_dof] + Mqdd[cm.arm_dof]
            self._close_step()
            mujoco.mj_step(m, d)
            err_max = max(err_max, float(np.abs(d.qpos[cm.arm_qpos] - q[i]).max()))
            if k % self.check_every == 0 and d.ncon:
                self._check(tk, allowed, carried, out_events)
            if k % self.log_every == 0:
                log_t[k_log] = tk
                log_p[k_log] = d.xpos[body_ids]
                log_o[k_log] = d.xquat[body_ids]
                log_w[k_log] = self.width()
                log_h[k_log] = self._held()
                k_log += 1
        return Execution(log_t[:k_log], log_p[:k_log], log_w[:k_log], log_h[:k_log], out_events, err_max,
                         n * dt_sim, time.perf_counter() - w0, log_o[:k_log])

    def _held(self) -> int:
        """The loose body touching both fingers (-1: none)."""
        cm, d = self.cm, self.cm.data
        if d.ncon == 0:
            return -1
        g = d.contact.geom[: d.ncon]
        bodies = cm.model.geom_bodyid[g]
        touch = [set(), set()]
        for side, fb in enumerate(cm.finger_body_ids):
            for col in (0, 1):
                sel = bodies[:, col] == fb
                for other in g[sel, 1 - col]:
                    k = cm.body_of_geom[other]
                    if k >= 0:
                        touch[side].add(int(k))
        both = touch[0] & touch[1]
        return min(both) if both else -1

    def _check(self, tk: float, allowed, carried, out: list[ContactEvent]) -> None:
        cm, m, d = self.cm, self.cm.model, self.cm.data
        g = d.contact.geom[: d.ncon]
        rob = cm.robot_geom[g]
        ok_body = -1 if allowed is None else allowed(tk)
        car = -1 if carried is None else carried(tk)
        bog = cm.body_of_geom[g]
        cand = rob[:, 0] ^ rob[:, 1]
        if car >= 0:
            cand |= ((bog[:, 0] == car) & ~cm.finger_geom[g[:, 1]]) | ((bog[:, 1] == car) & ~cm.finger_geom[g[:, 0]])
        for i in np.nonzero(cand)[0]:
            g1, g2 = int(g[i, 0]), int(g[i, 1])
            if rob[i, 0] and rob[i, 1]:
                continue
            if ok_body >= 0 and ((cm.finger_geom[g1] and bog[i, 1] == ok_body)
                                 or (cm.finger_geom[g2] and bog[i, 0] == ok_body)):
                continue
            mujoco.mj_contactForce(m, d, int(i), self._force)
            fn = abs(float(self._force[0]))
            if fn > self.contact_force:
                a, b = (g1, g2) if (rob[i, 0] or bog[i, 0] == car) else (g2, g1)
                out.append(ContactEvent(tk, _name(m, a), _name(m, b), fn))


def _name(m, g: int) -> str:
    nm = m.geom(g).name
    return nm or m.body(m.geom_bodyid[g]).name
