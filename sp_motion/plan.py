"""The pick planner: grasp -> candidates -> IK -> straight lines -> collision check -> toppra ->
validated :class:`PickPlan`.

Stages (each a module of its own):
  targets    grasp -> candidate TCP poses (nominal + 180° flip, optional tilt/yaw/slide offsets)
  ik         pre-grasp IK per candidate (placo QP, several seeds); rank by joint-space cost
  cartesian  approach (pre-grasp -> grasp) and lift (grasp -> +z) as straight TCP lines
  collision  self / ground (/ scene) checks along the transfer and the timed lines
  timing     toppra per segment, rest-to-rest: transfer, approach, grasp (hold), lift, retreat
  validate   1 kHz check of limits and consistency; a failing plan is never returned

Only the best-ranked candidate is carried through the later stages; the next one is tried if
it fails there. Candidates of tier 1/2 (tilt / yaw offsets) are only looked at when every
tier-0 candidate (nominal, flip) failed, and those of tiers 3+ (the grasp point slid along the
object axis, nearest first) when every one before them failed.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
import pinocchio as pin
from pydantic import Field, model_validator

from .cartesian import CartesianPath, cartesian_line
from .collision import CollisionChecker
from .config import ConfigModel, FieldError, Finite, Fraction, NonNegative, Positive, Vec3
from .errors import (
    CartesianPathError,
    CollisionError,
    InputError,
    NoFeasibleCandidateError,
    PlanningError,
    StartStateError,
    TimingError,
    UnreachableError,
    ValidationError,
)
from .grasp import Grasp
from .ik import IKSolver, seeds_for, validate_start
from .robot import Robot, load_robot
from .targets import ApproachMode, GraspCandidate, approach_distances, grasp_candidates, pick_poses, pregrasp_pose
from .trajectory import GripperEvent, Segment, SegmentName, Trajectory
from .validate import ValidationReport

#: the range of sample periods (s) plan files are written at (:attr:`PlanConfig.dt`, the writers'
#: ``dt`` argument)
DT_MIN, DT_MAX = 1e-4, 1e-2

#: Every plan is validated at (at least) 1 kHz, whatever the export sampling.
VALIDATION_DT = 1e-3
#: The gripper pre-check (:meth:`PickPlanner._gripper_precheck`) refuses a candidate only when a
#: pair is this much (m) inside its margin: more than the TCP error of the approach line as it is
#: followed (the IK's 1e-4 m and 0.1° over the hand's ~0.2 m, about 0.45 mm, plus the line's
#: ``line_tolerance``, 0.5 mm by default).
PRECHECK_SLACK = 1.5e-3


class PlanConfig(ConfigModel):
    """Tunable parameters of :func:`plan_pick` (SI units; angles in degrees for readability).

    Geometry: ``approach_distance`` (pre-grasp distance back along the approach, m), accepted
    down to ``min_approach_distance`` (tried in ``approach_distance_steps`` steps, like MoveIt
    Task Constructor's MoveRelative min/max), ``lift_height`` (m, world +z), ``retreat``
    (optional world offset after the lift, m).
    Approach: ``approach_mode`` "top_down" | "camera_ray" | "vector" (``approach_vector``),
    ``approach_tilt_deg``; candidates: ``symmetric`` (try the 180° flip), ``tilt_offsets_deg``
    (about the object axis), ``yaw_offsets_deg`` (about the approach; relaxes closing ⟂ axis),
    ``slide_offsets_m`` (the grasp point moved along the object axis, m; each tried with every
    orientation above, within 30 % of the tuber's length from its middle), ``yawed_slide_max_m``
    (m; None: no limit): a yawed candidate slides no farther than this. A yaw holds the tuber at
    the pads' edges, and held that way 4 cm from its middle a long tuber pitched in the fingers
    and swung into the crate (physics trials, seeds 0-39: 4 of 5 carried-tuber collisions).
    Speed: ``cartesian_speed`` (TCP cap on approach/lift/retreat, m/s), ``velocity_scaling`` /
    ``acceleration_scaling`` (fractions of the datasheet limits, (0, 1]).
    Collision: ``check_collisions``, ``collision_margin`` (m, robot vs ground/scene),
    ``self_collision_margin`` (m), ``ground_z`` (m), ``finger_soil_depth`` (m the fingers may
    reach below the ground).
    Gripper: ``gripper_open_margin`` (m added to the object width), ``gripper_close_duration``
    (s; None = from the gripper's speed), ``grip_width`` (commanded closed width, m; None =
    grasp width − ``grip_squeeze``), ``grip_squeeze``.
    Numerics: ``cartesian_step`` (m between line waypoints), ``max_joint_step`` (rad per line
    waypoint), ``line_tolerance`` (m, TCP deviation between waypoints), ``ik_random_seeds``,
    ``ik_position_tolerance`` (m) / ``ik_rotation_tolerance_deg`` / ``ik_max_iterations`` (the
    IK solver's convergence test and step budget per seed),
    ``collision_resolution`` (rad: every motion is checked continuously, and a stretch shorter
    than this whose clearance cannot be proven counts as a collision), ``timing_gridpoints``
    (toppra grid of the transfer; None = timing's default), ``line_gridpoints`` (grid of the
    short approach/lift/retreat lines: 25 costs 0.2 % of motion time against 60 and saves ~25 %
    of their timing; limits are verified densely either way), ``timing_safety``, ``dt``
    (export sampling, s; validation always samples at ≥ 1 kHz). The timing always smooths the
    time law to the datasheet jerk limits (validation checks jerk too).

    A pydantic model (:class:`sp_motion.config.ConfigModel`): a bad value is an InputError
    ``plan config: <field>: <problem>`` (``<file>: ...`` from :meth:`from_yaml`).
    """

    what: ClassVar[str] = "plan config"

    approach_distance: Positive = 0.10
    min_approach_distance: Positive = 0.04
    approach_distance_steps: Annotated[int, Field(ge=1)] = 3
    lift_height: Positive = 0.15
    retreat: Vec3 | None = None
    approach_mode: ApproachMode = "top_down"
    approach_vector: Vec3 | None = None
    approach_tilt_deg: Finite = 0.0
    symmetric: bool = True
    tilt_offsets_deg: list[Finite] = Field(default_factory=lambda: [20.0, -20.0])
    yaw_offsets_deg: list[Finite] = Field(default_factory=list)
    slide_offsets_m: list[Finite] = Field(default_factory=list)
    yawed_slide_max_m: NonNegative | None = None
    cartesian_speed: Positive = 0.25
    velocity_scaling: Fraction = 1.0
    acceleration_scaling: Fraction = 1.0
    check_collisions: bool = True
    collision_margin: NonNegative = 0.01
    self_collision_margin: NonNegative = 0.0
    ground_z: Finite = 0.0
    finger_soil_depth: NonNegative = 0.05
    gripper_open_margin: NonNegative = 0.02
    gripper_close_duration: NonNegative | None = None
    grip_width: NonNegative | None = None
    grip_squeeze: NonNegative = 0.005
    transfer_via_home: bool = True
    cartesian_step: Positive = 0.02
    max_joint_step: Positive = 0.3
    line_tolerance: Positive = 5e-4
    ik_random_seeds: Annotated[int, Field(ge=0)] = 3
    ik_position_tolerance: Positive = 1e-4
    ik_rotation_tolerance_deg: Positive = 0.1
    ik_max_iterations: Annotated[int, Field(ge=1)] = 40
    collision_resolution: Positive = 1e-4
    timing_gridpoints: Annotated[int, Field(ge=2)] | None = None
    line_gridpoints: Annotated[int, Field(ge=2)] | None = 25
    timing_safety: Fraction = 0.98
    #: sample period of the plan files (s): 0.1 ms .. 10 ms (a coarser file cannot hold the
    #: motion -- dt=10 gave 2 samples for a 2.3 s plan -- and a finer one does not fit in memory)
    dt: Annotated[float, Field(allow_inf_nan=False, ge=DT_MIN, le=DT_MAX)] = 1e-3

    @model_validator(mode="after")
    def _cross_field(self) -> PlanConfig:
        if self.min_approach_distance > self.approach_distance:
            raise FieldError("min_approach_distance", f"{self.min_approach_distance} exceeds "
                             f"approach_distance ({self.approach_distance})")
        if self.approach_mode == "vector" and self.approach_vector is None:
            raise FieldError("approach_vector", "required when approach_mode is vector")
        if self.approach_vector is not None and not np.linalg.norm(self.approach_vector) > 1e-9:
            raise FieldError("approach_vector", f"must be a non-zero vector, got {self.approach_vector}")
        return self

    def validate(self) -> PlanConfig:  # type: ignore[override]
        """The config itself: it was validated when built and on every assignment."""
        return self

    # --- files ---------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source=None) -> PlanConfig:
        d = dict(d) if isinstance(d, dict) else d
        if isinstance(d, dict) and "transfer_check_step" in d:
            # sampled transfer checks are gone: motions are checked continuously
            import warnings

            warnings.warn("plan config transfer_check_step is ignored: collisions are checked "
                          "continuously (see collision_resolution)", DeprecationWarning, stacklevel=2)
            d.pop("transfer_check_step")
        return super().from_dict(d, source)


#: What happened to a candidate (:attr:`CandidateOutcome.status`).
CandidateStatus = Literal["chosen", "feasible", "failed", "not evaluated"]


@dataclass
class CandidateOutcome:
    """What happened to one candidate: ``status`` "chosen" | "feasible" | "failed" |
    "not evaluated"; ``reason`` in words; ``cost`` (s: lower bound of the transfer time from
    the start to its pre-grasp, the slowest joint at full speed; lower = better);
    ``approach_distance`` (m) used; ``residual`` (m, rad) of a failed pre-grasp IK."""

    candidate: GraspCandidate
    status: CandidateStatus
    reason: str = ""
    cost: float | None = None
    approach_distance: float | None = None
    residual: tuple[float, float] | None = None

    @property
    def name(self) -> str:
        return self.candidate.name

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status, "reason": self.reason, "cost": self.cost,
                "approach_distance": self.approach_distance, "flip": self.candidate.flip,
                "tilt_deg": math.degrees(self.candidate.tilt), "yaw_deg": math.degrees(self.candidate.yaw),
                "slide_m": self.candidate.slide}


@dataclass(kw_only=True)
class PickPlan:
    """A validated, timed pick (built by keyword only). ``trajectory`` starts at ``q_start``
    and ends at rest after the lift (or retreat); ``segments`` name its parts; ``gripper``
    holds the open/close events; ``poses`` the key ``world_T_tcp`` (pregrasp, grasp, lift,
    retreat); ``waypoints`` the joint waypoints per part; ``timing_ms`` planning time per
    stage; ``validation`` the 1 kHz check it passed. Its file / streamable form is
    :meth:`sp_motion.export.PlanFile.from_plan`."""

    robot: Robot
    grasp: Grasp
    trajectory: Trajectory
    segments: list[Segment]
    gripper: list[GripperEvent]
    candidate: GraspCandidate
    candidates: list[CandidateOutcome]
    poses: dict[str, pin.SE3]
    timing_ms: dict[str, float]
    approach_distance_used: float
    config: PlanConfig
    q_start: np.ndarray
    waypoints: dict[str, np.ndarray]
    validation: ValidationReport

    @property
    def duration(self) -> float:
        return float(self.trajectory.duration)

    def segment(self, name: SegmentName) -> Segment:
        """The segment called ``name`` (KeyError if absent)."""
        for s in self.segments:
            if s.name == name:
                return s
        raise KeyError(name)

    def to_json(self, path, dt: float | None = None) -> None:
        """Write the ``sp_motion.plan/1`` JSON (samples every ``dt`` s, default config.dt)."""
        from .export import write_plan_json

        write_plan_json(self, path, dt=self.config.dt if dt is None else dt)

    def to_csv(self, path, dt: float | None = None) -> None:
        """Write the samples (t, q, qd, qdd) as CSV."""
        from .export import write_plan_csv

        write_plan_csv(self, path, dt=self.config.dt if dt is None else dt)

    def summary(self) -> str:
        """A few lines for humans: candidate, segments, planning time."""
        p = self.poses["grasp"].translation
        lines = [
            f"pick plan for {self.robot.name}: grasp at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, "
            f"candidate {self.candidate.name!r}, approach {self.approach_distance_used * 1e3:.0f} mm",
            "segments: " + ", ".join(f"{s.name} {s.t_end - s.t_start:.2f} s" for s in self.segments)
            + f"  (total {self.duration:.2f} s)",
            "gripper: " + ", ".join(f"{e.action} to {e.width * 1e3:.0f} mm at {e.t:.2f} s" for e in self.gripper),
        ]
        others = [c for c in self.candidates if c.status != "chosen"]
        shown = [c for c in others if c.status != "not evaluated"]
        if others:
            skipped = len(others) - len(shown)
            lines.append("other candidates: " + "; ".join(
                [f"{c.name}: {c.status}" + (f" ({c.reason})" if c.reason else "") for c in shown]
                + ([f"{skipped} offset candidates not evaluated"] if skipped else [])))
        lines.append(f"planning time {self.timing_ms.get('total', float('nan')):.1f} ms ("
                     + ", ".join(f"{k} {v:.1f}" for k, v in self.timing_ms.items() if k != "total") + ")")
        return "\n".join(lines)


class _Clock:
    """Accumulates wall time per stage (ms)."""

    def __init__(self):
        self.ms: dict[str, float] = {}
        self._t0 = time.perf_counter()

    def add(self, stage: str, t_start: float) -> None:
        self.ms[stage] = self.ms.get(stage, 0.0) + (time.perf_counter() - t_start) * 1e3

    def total(self) -> None:
        self.ms["total"] = (time.perf_counter() - self._t0) * 1e3


class PickPlanner:
    """Reusable planner for one robot and config: keeps the IK solver and collision checker
    (scene objects can be added to ``planner.collision``) between calls."""

    def __init__(self, robot: Robot | str, config: PlanConfig | None = None):
        self.robot = load_robot(robot)
        self.config = (config or PlanConfig()).validate()
        c = self.config
        self.ik = IKSolver(self.robot, pos_tol=c.ik_position_tolerance,
                           rot_tol=math.radians(c.ik_rotation_tolerance_deg), max_iters=c.ik_max_iterations)
        self.collision = CollisionChecker(
            self.robot, margin=c.collision_margin, self_margin=c.self_collision_margin,
            ground_z=c.ground_z, finger_soil_depth=c.finger_soil_depth) if c.check_collisions else None
        lim = self.robot.limits
        self.timing_limits = lim.scaled(c.velocity_scaling, c.acceleration_scaling)
        #: Optional transfer planner ``f(checker, q_from, q_to, what) -> (N, nq) waypoints`` whose
        #: straight joint segments are collision-free (e.g. sp_motion.transfer's OMPL planner, used
        #: by the pick sequence); None: the straight line, else via home.
        self.transfer_planner = None
        import toppra  # noqa: F401  (pay toppra's ~1 s import here, not in the first plan's timing)

    # --- helpers ---------------------------------------------------------------------------------
    def _cost(self, q_from: np.ndarray, q_to: np.ndarray) -> float:
        """Lower bound of the transfer time (s): the slowest joint at full speed."""
        return float(np.max(np.abs(q_to - q_from) / self.timing_limits.qd_max))

    def _collision_free(self, path, what: str, near_grasp: bool = False) -> None:
        """Raise CollisionError unless ``path`` (an (N, nq) polyline of straight joint segments
        or a TimedPath's spline) keeps every margin all along (continuous check)."""
        if self.collision is None:
            return
        hit = self.collision.check_motion(path, fingers_in_soil=near_grasp,
                                          resolution=self.config.collision_resolution)
        if hit is not None:
            exc = CollisionError(f"{what} collides {hit}")
            exc.what, exc.s = what, hit.s  # where: lets the caller skip tries that meet it again
            raise exc

    def _transfer(self, q_start: np.ndarray, q_pre: np.ndarray) -> list[np.ndarray]:
        """Joint-space transfer legs (each (2, nq), timed rest-to-rest): the straight line, or
        start → home → pre-grasp if the straight one collides. Each leg is checked
        continuously along the straight joint segment (which its timing follows exactly)."""
        if self.transfer_planner is not None and self.collision is not None:
            return [self.transfer_planner(self.collision, q_start, q_pre, "transfer")]
        try:
            self._collision_free(np.array([q_start, q_pre]), "transfer")
            return [np.array([q_start, q_pre])]
        except CollisionError as direct:
            if not self.config.transfer_via_home:
                raise
            home = self.robot.q_home
            try:
                self._collision_free(np.array([q_start, home]), "transfer to home")
                self._collision_free(np.array([home, q_pre]), "transfer from home")
            except CollisionError:
                raise direct from None
            return [np.array([q_start, home]), np.array([home, q_pre])]

    def _gripper_precheck(self, cand: GraspCandidate) -> str | None:
        """Why ``cand`` cannot work whatever the IK finds (the hand or a finger in a scene object
        at the grasp pose or on the last ``min_approach_distance`` of the approach, which every
        approach distance passes through), else None. Costs a few coal distance queries instead
        of IK, lines, timing and a motion check; ``PRECHECK_SLACK`` covers the IK's tolerance,
        so it refuses only what the full check would refuse too."""
        if self.collision is None:
            return None
        c = self.config
        g = cand.pose
        for back in (0.0, 0.5 * c.min_approach_distance, c.min_approach_distance):
            contacts = self.collision.tcp_contacts(pregrasp_pose(g, back) if back else g, slack=PRECHECK_SLACK)
            if contacts:
                where = "at the grasp pose" if not back else f"{back * 1e3:.0f} mm up the approach"
                return f"approach collides {where} (gripper pre-check): {contacts[0]}"
        return None

    def _candidate_ik(self, cand: GraspCandidate, q_start: np.ndarray, seeds) -> tuple[float, np.ndarray, float]:
        """Pre-grasp IK at the longest feasible approach distance: (distance, q_pre, cost)."""
        c = self.config
        last: PlanningError | None = None
        for d in approach_distances(c.approach_distance, c.min_approach_distance, c.approach_distance_steps):
            poses = pick_poses(cand, d, c.lift_height)
            try:
                res = self.ik.solve_many(poses.pregrasp, seeds, posture=q_start, what="pre-grasp")
            except UnreachableError as exc:
                last = exc
                continue
            if self.collision is not None and self.collision.in_collision(res.q):
                contacts = self.collision.contacts(res.q)
                last = CollisionError(f"pre-grasp in collision: {contacts[0] if contacts else 'margin'}")
                continue
            return d, res.q, self._cost(q_start, res.q)
        assert last is not None
        raise last

    def _complete(self, grasp: Grasp, cand: GraspCandidate, d: float, q_pre: np.ndarray,
                  q_start: np.ndarray, clock: _Clock):
        """Lines, collisions and timing for one candidate at approach distance ``d``."""
        c = self.config
        poses = pick_poses(cand, d, c.lift_height, c.retreat)
        t = time.perf_counter()
        lines: dict[str, CartesianPath] = {}
        kw = dict(step=c.cartesian_step, max_joint_step=c.max_joint_step, line_tolerance=c.line_tolerance)
        lines["approach"] = cartesian_line(self.ik, q_pre, poses.pregrasp, poses.grasp, what="approach", **kw)
        q_grasp = lines["approach"].q[-1]
        lines["lift"] = cartesian_line(self.ik, q_grasp, poses.grasp, poses.lift, what="lift", **kw)
        if poses.retreat is not None:
            lines["retreat"] = cartesian_line(self.ik, lines["lift"].q[-1], poses.lift, poses.retreat,
                                              what="retreat", **kw)
        clock.add("cartesian", t)

        from .timing import time_path
        from .trajectory import hold

        t = time.perf_counter()
        lim, gp, sf = self.timing_limits, c.timing_gridpoints, c.timing_safety

        def timed_line(line: CartesianPath):
            return time_path(line.q, lim, path_points=line.points, path_speed_max=c.cartesian_speed,
                             gridpoints=c.line_gridpoints, safety=sf)

        timed = {name: timed_line(line) for name, line in lines.items()}
        clock.add("timing", t)
        # the lines are followed along the timing spline between their waypoints: check that, and
        # before the transfer (a planned one costs more than the lines). Only approach and lift
        # touch the grasp: the retreat keeps the fingers out of the soil.
        t = time.perf_counter()
        for name, piece in timed.items():
            self._collision_free(piece, name, near_grasp=name in ("approach", "lift"))
        transfer = self._transfer(q_start, q_pre)  # straight legs: checked along their length
        clock.add("collision", t)

        t = time.perf_counter()
        open_w, grip_w = self._open_width(grasp, cand), self._grip_width(grasp)
        pieces = [("transfer", piece) for leg in transfer
                  for piece in time_polyline(leg, lim, self.collision, gridpoints=gp, safety=sf)]
        pieces.append(("approach", timed["approach"]))
        pieces.append(("grasp", hold(q_grasp, self._close_duration(open_w, grip_w))))
        pieces += [(name, timed[name]) for name in ("lift", "retreat") if name in timed]
        traj = Trajectory.from_pieces(pieces)
        clock.add("timing", t)
        seg = {s.name: s for s in traj.segments}
        events = [GripperEvent(0.0, "open", open_w), GripperEvent(seg["grasp"].t_start, "close", grip_w)]
        waypoints = {"transfer": np.vstack([transfer[0], *[leg[1:] for leg in transfer[1:]]]),
                     **{k: v.q for k, v in lines.items()}}
        return traj, events, poses, waypoints

    def _open_width(self, grasp: Grasp, cand: GraspCandidate | None = None) -> float:
        """Opening before the approach (m): what lies between the fingers (the object's width,
        or its extent along a yawed candidate's closing axis) + margin; fully open if unknown."""
        g = self.robot.gripper
        across = cand.across if cand is not None and cand.across is not None else grasp.width
        if across is None:
            return g.max_opening
        return min(g.max_opening, across + self.config.gripper_open_margin)

    def _too_wide(self, cand: GraspCandidate) -> str | None:
        """Why ``cand``'s fingers cannot close around the object (its extent along the closing
        axis is more than the opening: a yaw offset on an elongated tuber), else None. The
        collision model keeps the fingers fully open and lets them touch the object being
        picked, so only this check stops them landing on top of it. Like an unturned grasp of a
        tuber as wide as the opening, one that fits only just opens fully, using up the margin."""
        g = self.robot.gripper
        if cand.across is None or cand.across <= g.max_opening:
            return None
        return (f"the object is {cand.across * 1e3:.0f} mm across between the fingers at a "
                f"{math.degrees(cand.yaw):+.0f}° yaw; the gripper opens {g.max_opening * 1e3:.0f} mm")

    def _grip_width(self, grasp: Grasp) -> float:
        """Commanded closed width (m): slightly under the object width (force-limited grasp)."""
        if self.config.grip_width is not None:
            return float(self.config.grip_width)
        if grasp.width is None:
            return 0.0
        return max(0.0, grasp.width - self.config.grip_squeeze)

    def _close_duration(self, open_w: float, grip_w: float) -> float:
        """Seconds the arm rests at the grasp while the gripper closes (≥ 0.1 s)."""
        if self.config.gripper_close_duration is not None:
            return float(self.config.gripper_close_duration)
        return max(0.1, self.robot.gripper.close_duration(open_w, grip_w))

    def _complete_any_distance(self, grasp, cand, d, q_pre, q_start, clock, outcome):
        """Complete and validate ``cand`` at approach distance ``d``, else at the shorter ones
        (down to the minimum); None (reason in ``outcome``) if none works."""
        from .validate import validate_trajectory

        c = self.config
        dists = [x for x in approach_distances(c.approach_distance, c.min_approach_distance,
                                               c.approach_distance_steps) if x <= d + 1e-12]
        skip_below = math.inf  # shorter approaches from here on still pass a known collision
        for j, dist in enumerate(dists):
            if j > 0 and dist >= skip_below:
                if j == len(dists) - 1:
                    outcome.reason += f" (and at shorter approaches down to {dist * 1e3:.0f} mm)"
                continue
            try:
                if j > 0:  # a shorter approach: new pre-grasp, seeded by the previous one
                    t = time.perf_counter()
                    pre = pick_poses(cand, dist, c.lift_height).pregrasp
                    q_pre = self.ik.solve_many(pre, [q_pre, q_start], posture=q_start, what="pre-grasp").q
                    clock.add("ik", t)
                traj, events, poses, waypoints = self._complete(grasp, cand, dist, q_pre, q_start, clock)
                t = time.perf_counter()
                report = validate_trajectory(traj, self.robot.limits, dt=min(c.dt, VALIDATION_DT))
                clock.add("validation", t)
            except (UnreachableError, CartesianPathError, CollisionError, TimingError,
                    ValidationError) as exc:
                # ValidationError would be a timing bug; the plan is dropped, never returned.
                # Report why the full (longest) approach failed; note the shorter tries.
                if j == 0:
                    outcome.status, outcome.reason = "failed", str(exc)
                elif j == len(dists) - 1:
                    outcome.reason += f" (and at shorter approaches down to {dist * 1e3:.0f} mm)"
                # a shorter approach follows the same TCP line over its last ``dist'`` metres and
                # the same lift: it meets a collision there again (same seeds, nearly the same
                # joints), so it is not tried (the reason still says the shorter ones failed)
                where = getattr(exc, "what", None)
                if where == "lift":
                    skip_below = -math.inf
                elif where == "approach":
                    skip_below = min(skip_below, (1.0 - exc.s) * dist)
                continue
            outcome.approach_distance = dist
            return traj, events, poses, waypoints, report, dist
        return None

    def check_start(self, q_start) -> None:
        """Raise StartStateError naming the touching links if ``q_start`` collides with the
        robot itself or the ground / scene objects (within the margins)."""
        if self.collision is None:
            return
        contacts = self.collision.contacts(q_start)
        if contacts:
            shown = "; ".join(f"{k.links} ({k.distance * 1e3:+.1f} mm)" for k in contacts[:3])
            more = f" (+{len(contacts) - 3} more pairs)" if len(contacts) > 3 else ""
            raise StartStateError(f"start configuration is in collision: {shown}{more}")

    def check_grasp(self, grasp: Grasp) -> None:
        """The InputErrors of :meth:`plan` that the grasp alone decides (not a Grasp, not in the
        base frame, wider than the gripper, a grip width above the opening)."""
        robot, c = self.robot, self.config
        if not isinstance(grasp, Grasp):
            raise InputError(f"plan_pick needs a sp_motion.Grasp, got {type(grasp).__name__}")
        if grasp.frame != "base":
            raise InputError(f"the grasp is in the {grasp.frame} frame; the planner needs it in the robot "
                             "base frame (a camera without T_base_camera gives camera-frame grasps only)")
        if grasp.width is not None and grasp.width > robot.gripper.max_opening:
            raise InputError(f"object width {grasp.width * 1e3:.0f} mm exceeds the {robot.name} gripper's "
                             f"max opening {robot.gripper.max_opening * 1e3:.0f} mm")
        if c.grip_width is not None and c.grip_width > self._open_width(grasp):
            raise InputError(f"config grip_width {c.grip_width * 1e3:.0f} mm exceeds the opening before the "
                             f"grasp ({self._open_width(grasp) * 1e3:.0f} mm): the gripper would open to 'close'")

    # --- main ------------------------------------------------------------------------------------
    def plan(self, grasp: Grasp, q_start=None) -> PickPlan:
        """Plan a pick of ``grasp`` (base frame) from ``q_start`` (default: home).

        Raises StartStateError, InputError, NoFeasibleCandidateError (an UnreachableError, with
        every candidate's reason). A plan failing the 1 kHz validation is never returned.
        """
        clock = _Clock()
        robot, c = self.robot, self.config
        self.check_grasp(grasp)
        q_start = validate_start(robot, robot.q_home if q_start is None else q_start)
        if self.collision is not None:
            self.check_start(q_start)

        t = time.perf_counter()
        cands = grasp_candidates(
            grasp, approach_mode=c.approach_mode, approach_vector=c.approach_vector,
            approach_tilt=math.radians(c.approach_tilt_deg), symmetric=c.symmetric,
            tilt_offsets=[math.radians(a) for a in c.tilt_offsets_deg],
            yaw_offsets=[math.radians(a) for a in c.yaw_offsets_deg], slide_offsets=c.slide_offsets_m,
            yawed_slide_max=c.yawed_slide_max_m, pad_width=robot.gripper.pad_width)
        outcomes = {id(k): CandidateOutcome(k, "not evaluated", "an earlier tier succeeded") for k in cands}
        seeds = seeds_for(robot, q_start, n_random=c.ik_random_seeds, rng=0)
        clock.add("candidates", t)

        for tier in sorted({k.tier for k in cands}):
            t = time.perf_counter()
            ranked = []
            for k in (k for k in cands if k.tier == tier):
                o = outcomes[id(k)]
                wide = self._too_wide(k)
                if wide is not None:
                    o.status, o.reason = "failed", wide
                    continue
                hit = self._gripper_precheck(k)
                if hit is not None:
                    o.status, o.reason = "failed", hit
                    continue
                try:
                    d, q_pre, cost = self._candidate_ik(k, q_start, seeds)
                except PlanningError as exc:
                    o.status, o.reason = "failed", str(exc)
                    o.residual = getattr(exc, "residual", None)
                    continue
                o.status, o.reason, o.cost, o.approach_distance = "feasible", "", cost, d
                ranked.append((cost, k, d, q_pre))
            clock.add("ik", t)
            ranked.sort(key=lambda r: r[0])
            for i, (_, k, d, q_pre) in enumerate(ranked):
                o = outcomes[id(k)]
                result = self._complete_any_distance(grasp, k, d, q_pre, q_start, clock, o)
                if result is None:
                    continue
                traj, events, poses, waypoints, report, d = result
                o.status, o.reason = "chosen", ("lowest joint-space cost" if i == 0 else
                                                "best remaining after better-ranked candidates failed")
                for _, other, _, _ in ranked[i + 1:]:
                    outcomes[id(other)].reason = f"higher joint-space cost than {k.name}"
                clock.total()
                return PickPlan(robot=robot, grasp=grasp, trajectory=traj, segments=list(traj.segments),
                                gripper=events, candidate=k, candidates=[outcomes[id(x)] for x in cands],
                                poses=poses.as_dict(), timing_ms=dict(clock.ms), approach_distance_used=d,
                                config=c, q_start=q_start, waypoints=waypoints, validation=report)
        raise self._no_feasible_pick(grasp, [outcomes[id(x)] for x in cands if outcomes[id(x)].status == "failed"])

    def _no_feasible_pick(self, grasp: Grasp, failed: list[CandidateOutcome]) -> NoFeasibleCandidateError:
        """The error when every candidate failed: "unreachable" with the best IK residual if
        every failure was an IK one, else the tier-0 reasons (collision, line, timing)."""
        p, name = grasp.point, self.robot.name
        reasons = {o.name: o.reason for o in failed}
        residuals = [o.residual for o in failed if o.residual is not None]
        best = min(residuals, key=lambda r: r[0]) if residuals else None
        where = f"the grasp at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"
        if len(residuals) == len(failed) and best is not None:
            msg = (f"{where} is unreachable for {name}: best IK residual {best[0] * 1e3:.1f} mm / "
                   f"{math.degrees(best[1]):.2f}° over {len(failed)} candidates")
        else:
            shown = [o for o in failed if o.candidate.tier == 0] or failed[:2]
            msg = (f"no feasible pick for {where} with {name}: "
                   + "; ".join(f"{o.name}: {o.reason}" for o in shown)
                   + (f" (+{len(failed) - len(shown)} more candidates failed)" if len(failed) > len(shown) else ""))
        return NoFeasibleCandidateError(msg, reasons=reasons, residual=best)


#: Planners kept by :func:`plan_pick` (least recently used dropped first).
PLANNER_CACHE_SIZE = 8
_PLANNERS: OrderedDict[tuple, PickPlanner] = OrderedDict()
_PLANNERS_LOCK = threading.Lock()


def time_polyline(waypoints: np.ndarray, limits, checker: CollisionChecker | None = None, *,
                  fingers_in_soil: bool = False, **timing) -> list:
    """Time a joint polyline whose straight segments are collision-free: one piece through all
    waypoints (a spline, no stop at them) when that spline is also collision-free
    (:meth:`CollisionChecker.check_motion`), else one rest-to-rest piece per straight segment
    (each follows its segment exactly). Two waypoints are always one exact straight piece."""
    from .timing import time_path

    wp = np.asarray(waypoints, dtype=float)
    if len(wp) <= 2 or checker is None:
        return [time_path(wp, limits, **timing)]
    piece = time_path(wp, limits, **timing)
    if checker.check_motion(piece, fingers_in_soil=fingers_in_soil) is None:
        return [piece]
    return [time_path(wp[k:k + 2], limits, **timing) for k in range(len(wp) - 1)]


def plan_pick(robot: Robot | str, grasp: Grasp, q_start=None, config: PlanConfig | None = None) -> PickPlan:
    """Plan a validated, timed pick of ``grasp`` with ``robot`` from ``q_start`` (default home).

    Reuses a cached :class:`PickPlanner` per (robot, config, thread): a planner's IK solver
    and collision data are not thread-safe. See :class:`PickPlanner.plan`.
    """
    return cached_planner(robot, config).plan(grasp, q_start)


def cached_planner(robot: Robot | str, config: PlanConfig | None = None) -> PickPlanner:
    """The cached :class:`PickPlanner` of (robot, config) for this thread (see :func:`plan_pick`)."""
    robot = load_robot(robot)
    config = PlanConfig() if config is None else config
    key = (id(robot), repr(config.to_dict()), threading.get_ident())
    with _PLANNERS_LOCK:
        planner = _PLANNERS.get(key)
        if planner is not None and planner.robot is robot:
            _PLANNERS.move_to_end(key)
        else:
            planner = None
    if planner is None:
        planner = PickPlanner(robot, config)
        with _PLANNERS_LOCK:
            _PLANNERS[key] = planner
            while len(_PLANNERS) > PLANNER_CACHE_SIZE:
                _PLANNERS.popitem(last=False)  # its IK wrapper goes back to the pool
    return planner
