"""Pick-and-place sequences: every detected tuber picked, carried and placed in the crate.

For each tuber, in the order of :class:`SequenceConfig.order`:

  pick      the single-pick planner (:class:`~sp_motion.plan.PickPlanner`: candidates, IK,
            straight approach and lift), its transfer planned by :func:`~sp_motion.transfer.plan_transfer`
            (the straight joint line when free, else OMPL) among the crate, the other tubers
            (still lying on the bed) and the clutter; the fingers and the hand may touch the
            target tuber only
  carry     from the grasp on, the tuber (its capsule or hull, fixed in the TCP frame) rides with
            the gripper (:meth:`~sp_motion.collision.CollisionChecker.attach`) and is checked
            against the crate, the other tubers and the soil
  place     transfer to above a drop point of the crate (``transfer_place``), a straight line down
            (``place``), open (``release``), a straight line back up (``retreat``); the tuber then
            lies in the crate and is an obstacle for the picks after it

then the next pick starts where the retreat ended, and a last transfer goes home. Every piece is
timed rest-to-rest by toppra and checked continuously; the whole sequence is validated at 1 kHz
(:func:`~sp_motion.validate.validate_trajectory`) before it is returned. A tuber whose pick or place
fails is skipped with its reason and, with ``retry_skipped``, tried once more at the end (the bed
has changed by then); every tuber ends ``picked`` or ``skipped``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, get_args

import numpy as np
import pinocchio as pin
from pydantic import Field

from .cartesian import cartesian_line
from .cell import WorkCell, load_cell
from .collision import CollisionChecker
from .config import ConfigModel, NonNegative, Positive
from .errors import InputError, PlanningError, SpMotionError
from .grasp import Grasp
from .ik import validate_start
from .plan import VALIDATION_DT, PickPlan, PickPlanner, PlanConfig, time_polyline
from .push import (
    PUSH_SEGMENTS,
    PushConfig,
    PushPlan,
    along_distance,
    axis_point,
    axis_points,
    body_distance,
    horizontal_axis,
    push_direction,
    push_rotation,
)
from .robot import Robot, load_robot
from .trajectory import GripperEvent, Segment, TimedPath, Trajectory, hold
from .transfer import TransferConfig, plan_transfer

#: How the tubers are ordered (see :class:`SequenceConfig`).
OrderStrategy = Literal["top_first", "score", "nearest"]
ORDER_STRATEGIES: tuple[str, ...] = get_args(OrderStrategy)
#: What became of a tuber.
PickStatus = Literal["picked", "skipped"]
ReleaseAboveWalls = Literal["partly_seen", "always", "never"]
TuberBody = Literal["capsule", "auto"]
#: The single-pick parameters :class:`SequencePlanner` uses when it is given no PlanConfig.
SEQUENCE_PLAN_DEFAULTS: dict[str, Any] = {"yaw_offsets_deg": [25.0, -25.0, 50.0, -50.0],
                                         "slide_offsets_m": [0.02, -0.02, 0.04, -0.04, 0.06, -0.06],
                                         "yawed_slide_max_m": 0.02}
#: Pieces of one pick-and-place, in order.
SEQUENCE_SEGMENTS = ("transfer", "approach", "grasp", "lift", "transfer_place", "place", "release",
                     "retreat")


class SequenceConfig(ConfigModel):
    """Parameters of :func:`plan_sequence` (the single pick's are a :class:`PlanConfig`).

    ``order``: "top_first" (tubers lying on others first — the bottom of a tuber, its visible top
    minus its width, more than ``on_top_height`` above the soil — then by score), "score"
    (detection score) or "nearest" (greedy: the tuber whose pre-grasp is the shortest joint-space
    move from where the arm is). ``retry_skipped``: try skipped tubers once more at the end.
    ``obstacle_margin`` (m): clearance of the robot from the other tubers and the clutter (their
    bodies are already fitted around the points seen, with padding; the crate uses
    ``PlanConfig.collision_margin``). ``carry_margin`` (m): clearance of the carried tuber from
    everything, from the lift on. ``max_tuber_length`` (m), ``min_whole_width`` (m): what is
    carried may be more than was seen — where an end of a tuber's outline may hide its
    continuation (:func:`perception.obstacles.open_ends`: something raised lies beyond it, or the
    image border), its carried body is lengthened there by the raised run beyond that end (+1
    cm; unbounded at the image border), by at most what would make it ``max_tuber_length`` long;
    one thinner than ``min_whole_width`` (a sliver of a tuber) by that much at both ends.
    ``release_clearance`` (m): the carried tuber's bottom is this far above the crate
    floor when it is released. ``release_above_walls``: "partly_seen" (default) releases a tuber
    that may be longer than was seen — its outline is no whole tuber's shape (``unclassified``:
    a piece, or cut by the image border), it has an open end, or it is a sliver — with its
    carried body's bottom ``release_clearance`` above the crate walls instead, so that what is
    not seen of it cannot meet a wall on the way down (it falls the rest of the way); "always" does that
    for every tuber, "never" for none. Why: on 50 generated scenes, 12 of 80 picked tubers had
    ground-truth mesh more than 9 mm outside the carried body (up to 22 cm; 11 unclassified),
    and three of them met a crate wall on the place line; what was outside never lay lower than
    the body's bottom (the hidden part of a tuber lying on the soil lies on it too).
    ``release_above_walls_slide`` (m; None: never): a tuber grasped farther than this from the
    middle seen (the chosen candidate's slide) is released above the walls too: held 6 cm off
    its middle a long tuber pitched 15-20° in the fingers in the physics trials and its low end
    met the crate floor on the place line.
    ``push`` (None: off): after the picks, push the first skipped tuber that lies against
    another away from it (:mod:`sp_motion.push`), to be picked once the camera has looked again;
    off by default because a plan from one image cannot use what the push freed — the
    closed-loop physics trials turn it on.
    ``tuber_body``: the collision body of each detected tuber built from the depth
    (:func:`perception.obstacles.tuber_obstacle`): "capsule", or "auto" — the capsule, or for
    a bent tuber the hull of three capsules along it, which keeps its height (a straight capsule
    grows by the bend in every direction).
    ``return_home``: end at the cell's home posture. ``transfer``: the
    transfer planner's parameters.
    """

    what: ClassVar[str] = "sequence config"

    order: OrderStrategy = "top_first"
    retry_skipped: bool = True
    on_top_height: NonNegative = 0.015
    obstacle_margin: NonNegative = 0.0
    carry_margin: Positive = 0.005  # > 0: the lift's conservative advancement steps by margin / 2 at least
    max_tuber_length: NonNegative = 0.30
    min_whole_width: NonNegative = 0.03
    release_clearance: NonNegative = 0.01
    release_above_walls: ReleaseAboveWalls = "partly_seen"
    release_above_walls_slide: NonNegative | None = 0.05
    push: PushConfig | None = None
    tuber_body: TuberBody = "auto"
    return_home: bool = True
    transfer: TransferConfig = Field(default_factory=TransferConfig)


@dataclass(kw_only=True)
class PickRecord:
    """One tuber of the sequence: ``tuber`` (index into the detections), ``status`` and
    ``reason``; for a picked one its ``grasp``, single ``plan`` (pick part), ``place`` index and
    TCP release position, the times (s) it starts and ends in the sequence trajectory, its
    ``segments`` (absolute times), the transfer methods and planning time per stage (ms)."""

    tuber: int
    status: PickStatus
    reason: str = ""
    shape_class: str | None = None
    grasp: Grasp | None = None
    plan: PickPlan | None = None
    place: int | None = None
    release_point: np.ndarray | None = None
    t_start: float = 0.0
    t_end: float = 0.0
    segments: list[Segment] = field(default_factory=list)
    transfers: dict[str, str] = field(default_factory=dict)
    timing_ms: dict[str, float] = field(default_factory=dict)
    retry: bool = True  # whether a later try could succeed (not for a tuber wider than the gripper)
    crate_body: Any = None  # CrateBody: where the planner expects it in the crate (picked ones)
    push: PushPlan | None = None  # a skipped tuber pushed away from its neighbour (SequenceConfig.push)

    @property
    def planning_ms(self) -> float:
        return float(sum(self.timing_ms.values()))

    @property
    def motion_s(self) -> float:
        return float(self.t_end - self.t_start)


@dataclass(frozen=True)
class CrateBody:
    """A tuber in the crate as the planner models it where it landed: collision geometry and
    world pose, and its points (world, m) with their radius for the stacking rule."""

    geometry: Any
    pose: pin.SE3
    points: np.ndarray
    radius: float


@dataclass(kw_only=True)
class SequencePlan:
    """A validated, timed pick-and-place sequence: one continuous ``trajectory`` from ``q_start``
    (segments named as in :data:`SEQUENCE_SEGMENTS`, a push's as in
    :data:`sp_motion.push.PUSH_SEGMENTS`, plus a final ``home``), its gripper events,
    ``picks`` in the order planned (skipped ones included), the ``obstacles`` used and the cell."""

    robot: Robot
    cell: WorkCell
    config: SequenceConfig
    plan_config: PlanConfig
    q_start: np.ndarray
    trajectory: Trajectory
    segment_picks: list[int]  # per trajectory segment: the index into ``picks`` (-1: home)
    gripper: list[GripperEvent]
    picks: list[PickRecord]
    obstacles: list[Any]
    timing_ms: dict[str, float]
    validation: Any = None
    # What is in the crate at the end (earlier sequences' tubers included): pass it as
    # ``plan(..., crate=...)`` to plan the next sequence into the same crate.
    crate: list[CrateBody] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return float(self.trajectory.duration)

    @property
    def picked(self) -> list[PickRecord]:
        return [p for p in self.picks if p.status == "picked"]

    @property
    def skipped(self) -> list[PickRecord]:
        return [p for p in self.picks if p.status == "skipped"]

    def to_json(self, path, dt: float | None = None):
        """Write ``sp_motion.sequence/1`` JSON atomically (:func:`sp_motion.sequence_io.write_sequence_json`)."""
        from .sequence_io import write_sequence_json

        return write_sequence_json(self, path, dt)

    def to_csv(self, path, dt: float | None = None):
        """Write the samples as CSV atomically (:func:`sp_motion.sequence_io.write_sequence_csv`)."""
        from .sequence_io import write_sequence_csv

        return write_sequence_csv(self, path, dt)

    def summary(self) -> str:
        """A table for humans: one row per tuber, then the totals."""
        rows = [f"{'tuber':>5} {'class':>5} {'status':>8} {'plan ms':>8} {'motion s':>8}  reason"]
        for p in self.picks:
            rows.append(f"{p.tuber:>5} {p.shape_class or '-':>5} {p.status:>8} {p.planning_ms:8.1f} "
                        f"{p.motion_s:8.2f}  {p.reason}")
        rows.append(f"{len(self.picked)} of {len(self.picks)} tubers picked and placed, "
                    f"motion {self.duration:.2f} s, planning {self.timing_ms.get('total', 0.0):.0f} ms")
        return "\n".join(rows)


# --- ordering ---------------------------------------------------------------------------------
def _elevation(det, ground_z: float) -> float:
    """Height (m) of a tuber's bottom above the soil: its visible top minus its width."""
    if det.point_base is None:
        return 0.0
    return float(det.point_base[2] - (det.width_m or 0.0) - ground_z)


def order_tubers(detections, strategy: OrderStrategy, *, ground_z: float = 0.0,
                 on_top_height: float = 0.015) -> list[int]:
    """Detection indices in picking order for "top_first" or "score" ("nearest" is decided pick
    by pick by the planner, from where the arm is; here it falls back to "score")."""
    idx = list(range(len(detections)))
    by_score = sorted(idx, key=lambda i: -float(detections[i].score))
    if strategy == "top_first":
        top = [i for i in by_score if _elevation(detections[i], ground_z) > on_top_height]
        top.sort(key=lambda i: -_elevation(detections[i], ground_z))
        return top + [i for i in by_score if i not in top]
    return by_score


# --- the planner --------------------------------------------------------------------------------
class SequencePlanner:
    """Plans pick-and-place sequences for one robot in one work cell (reusable: the single-pick
    planner, its IK solver and its collision checker are kept between sequences)."""

    def __init__(self, robot: Robot | str, cell: WorkCell | str, config: SequenceConfig | None = None,
                 plan_config: PlanConfig | None = None):
        self.robot = load_robot(robot)
        self.cell = load_cell(cell)
        self.config = config or SequenceConfig()
        # in a bed of touching tubers the nominal closing direction often puts a finger on a
        # neighbour: by default also try grasps turned about the approach (measured on 6 generated
        # scenes: 6 -> 8 tubers picked, 25 % more planning time)
        pc = plan_config or PlanConfig(**SEQUENCE_PLAN_DEFAULTS)
        if pc.ground_z != self.cell.ground_z:
            pc = PlanConfig.from_dict({**pc.to_dict(), "ground_z": self.cell.ground_z})
        if not pc.check_collisions:
            raise InputError("plan config check_collisions must be true for a pick sequence")
        self.plan_config = pc
        self.picker = PickPlanner(self.robot, pc)
        self.checker: CollisionChecker = self.picker.collision
        self.picker.transfer_planner = self._transfer_waypoints
        self.q_home = self.cell.q_home(self.robot)
        self.crate = self.cell.add_to(self.checker, margin=pc.collision_margin)
        self._transfers: dict[str, str] = {}
        self._ompl_ms = 0.0
        self._placed: list[tuple[np.ndarray, float]] = []  # tubers in the crate: (points, radius)
        self._crate_bodies: list[CrateBody] = []
        self._open_view = None  # this frame's camera, depth, soil plane and beside-masks (open ends)
        self._ends: dict[int, tuple] = {}  # id(detection) -> (detection, its open ends), per plan
        self._tuber_bodies: dict[str, Any] = {}  # scene tuber name -> its Obstacle
        self._bottom: dict[str, float] = {}  # tuber name -> its bottom's height above the soil (m)
        self._bodies: dict[str, tuple] = {}

    @property
    def _elevated(self) -> set[str]:
        """The tubers lying on something (the ``top_first`` rule: bottom above ``on_top_height``)."""
        return {n for n, e in self._bottom.items() if e > self.config.on_top_height}

    # --- pieces ----------------------------------------------------------------------------
    def _transfer_waypoints(self, checker, q0, q1, what: str, fingers_in_soil: bool = False) -> np.ndarray:
        tp = plan_transfer(checker, q0, q1, self.config.transfer, what=what, fingers_in_soil=fingers_in_soil)
        self._transfers[what] = tp.method
        self._ompl_ms += tp.ompl_ms
        return tp.waypoints

    def _timed_transfer(self, q0, q1, what: str) -> list[TimedPath]:
        wp = self._transfer_waypoints(self.checker, q0, q1, what)
        c = self.plan_config
        return time_polyline(wp, self.picker.timing_limits, self.checker, gridpoints=c.timing_gridpoints,
                             safety=c.timing_safety)

    def _line(self, q0, T0: pin.SE3, T1: pin.SE3, what: str) -> TimedPath:
        """A straight TCP line, timed under the Cartesian speed cap and checked continuously."""
        from .timing import time_path

        c = self.plan_config
        line = cartesian_line(self.picker.ik, q0, T0, T1, what=what, step=c.cartesian_step,
                              max_joint_step=c.max_joint_step, line_tolerance=c.line_tolerance)
        piece = time_path(line.q, self.picker.timing_limits, path_points=line.points,
                          path_speed_max=c.cartesian_speed, gridpoints=c.line_gridpoints, safety=c.timing_safety)
        self.picker._collision_free(piece, what)
        return piece

    def _place_rotations(self) -> list[np.ndarray]:
        """Top-down tool rotations at the crate, best first: the tuber (tool x) along the crate's
        longer inner side, then across it; each also turned by 180° about the vertical."""
        M = self.cell.crate_pose().rotation
        sx, sy = self.cell.crate.inner_size[:2]
        axes = [M[:, 0], M[:, 1]] if sx >= sy else [M[:, 1], M[:, 0]]
        z = np.array([0.0, 0.0, -1.0])
        out = []
        for a in axes:
            for s in (1.0, -1.0):
                x = s * a
                out.append(np.column_stack([x, np.cross(z, x), z]))
        return out

    def _fit_in_crate(self, xy: np.ndarray, R: np.ndarray, body) -> np.ndarray:
        """Drop point ``xy`` (world) moved, if needed, so that the carried body's footprint
        (``body`` = (points (N, 3) in the TCP frame, radius)) lies inside the crate's inner floor
        with 1 cm to spare; unchanged when it fits already or cannot fit at all
        (:meth:`_fits_in_crate` tells)."""
        if body is None:
            return xy
        pts, radius = body
        M = self.cell.crate_pose()
        half = np.asarray(self.cell.crate.inner_size[:2]) / 2 - 0.01 - radius
        local_R = M.rotation.T @ R  # tool axes in the crate frame
        c = M.rotation.T @ (np.array([xy[0], xy[1], M.translation[2]]) - M.translation)
        foot = (pts @ local_R.T)[:, :2] + c[:2]  # body points in the crate frame at this drop point
        lo, hi = foot.min(axis=0), foot.max(axis=0)
        shift = np.zeros(2)
        for a in range(2):
            if hi[a] - lo[a] > 2 * half[a]:
                continue  # too long for this side: leave it to the collision check
            shift[a] = max(0.0, -half[a] - lo[a]) - max(0.0, hi[a] - half[a])
        moved = c[:2] + shift
        return (M.rotation @ np.array([moved[0], moved[1], 0.0]) + M.translation)[:2]

    def _fits_in_crate(self, xy: np.ndarray, R: np.ndarray, body) -> bool:
        """Whether the carried body's footprint at drop point ``xy`` with tool rotation ``R``
        lies over the crate's inner floor (a body hanging out over a wall would be released
        half outside the crate, even where it clears the wall's top)."""
        if body is None:
            return True
        pts, radius = _world_points(body, pin.SE3(R, np.array([xy[0], xy[1], 0.0])))
        M = self.cell.crate_pose()
        local = (pts - M.translation) @ M.rotation  # body points in the crate frame
        half = np.asarray(self.cell.crate.inner_size[:2]) / 2
        return bool(np.all(np.abs(_densify(local)[:, :2]) + radius <= half + 1e-9))

    def _stack_top(self, body, R: np.ndarray, drop_xy: np.ndarray) -> float:
        """Highest top (m, world z) of the tubers already in the crate under the carried body's
        footprint at this drop point (the floor's height when none is)."""
        floor = float(self.cell.crate_pose().translation[2])
        if body is None or not self._placed:
            return floor
        pts, radius = _world_points(body, pin.SE3(R, np.array([drop_xy[0], drop_xy[1], 0.0])))
        return self._support(pts, radius)

    def _support(self, pts: np.ndarray, radius: float) -> float:
        """Height (world z) a body with these world points would come to rest on: the top of the
        highest tuber in the crate under it, else the crate floor."""
        top = float(self.cell.crate_pose().translation[2])
        mine = _footprint(pts)
        for other, r in self._placed:
            # horizontal clearance of the two bodies: their footprints (a capsule's segment, a
            # hull's outline seen from above) apart by more than both radii and the margin
            if _footprint_gap(mine, _footprint(other)) < radius + r + self.config.carry_margin:
                top = max(top, float(np.max(other[:, 2])) + r)
        return top

    def _place(self, q_lift: np.ndarray, k: int, carried_height: float,
               body=None, above_walls: bool = False) -> tuple[list, np.ndarray, np.ndarray]:
        """transfer_place and the place line for drop point ``k`` with the tuber attached (its
        ``body`` for :meth:`_fit_in_crate`); returns (pieces, q at the release, TCP position).
        ``above_walls``: release with the body's bottom above the walls (``release_above_walls``)."""
        cell = self.cell
        floor_z = float(self.cell.crate_pose().translation[2])
        wall_top = float(cell.crate.inner_size[2])
        lowest = floor_z + (wall_top if above_walls else 0.0)  # the body's bottom at the release, at least
        release_z = max(float(cell.release_point(k)[2]), lowest + carried_height + self.config.release_clearance)
        drop0 = cell.drop_point(k)
        drop_z = max(float(drop0[2]), release_z + 0.03)
        last: SpMotionError | None = None
        rotations = list(enumerate(self._place_rotations()))
        # along the crate's long side first (tubers then lie side by side), then across it: the
        # second pair's IK is only solved when neither of the first pair works
        for group in sorted({n_rot // 2 for n_rot, _ in rotations}):
            ranked = []
            for n_rot, R in rotations:
                if n_rot // 2 != group:
                    continue
                drop = self._fit_in_crate(drop0[:2], R, body)
                if not self._fits_in_crate(drop, R, body):
                    last = PlanningError(f"the tuber ({_body_length(body) * 1e3:.0f} mm as carried) does not fit "
                                         f"in the crate turned this way at drop point {k}")
                    continue
                # on top of the tubers already there: release with the carried body clear of them
                top = self._stack_top(body, R, drop)
                rz = max(release_z, top + carried_height + self.config.release_clearance)
                # it would not land inside the walls (dropped from above them: it comes to rest on top)
                if (top if above_walls else rz - carried_height) > floor_z + wall_top - 0.01:
                    last = PlanningError(f"the crate is full at drop point {k} (tubers stacked to "
                                         f"{(top - floor_z) * 1e3:.0f} mm)")
                    continue
                T_drop = pin.SE3(R, np.array([drop[0], drop[1], max(drop_z, rz + 0.03)]))
                try:
                    q_drop = self.picker.ik.solve_many(T_drop, [q_lift, self.q_home], posture=q_lift,
                                                       what="place").q
                except PlanningError as exc:
                    last = exc
                    continue
                # the cheaper turn first
                ranked.append((float(np.max(np.abs(q_drop - q_lift) / self.picker.timing_limits.qd_max)),
                               n_rot, R, q_drop, drop, rz))
            ranked.sort(key=lambda r: r[:2])
            for _, _, R, q_drop, drop, rz in ranked:
                T_drop = pin.SE3(R, np.array([drop[0], drop[1], max(drop_z, rz + 0.03)]))
                T_rel = pin.SE3(R, np.array([drop[0], drop[1], rz]))
                try:
                    contacts = self.checker.contacts(q_drop)
                    if contacts:
                        raise PlanningError(f"drop pose collides: {contacts[0]}")
                    pieces = [("transfer_place", p) for p in self._timed_transfer(q_lift, q_drop, "transfer_place")]
                    down = self._line(q_drop, T_drop, T_rel, "place")
                    return pieces + [("place", down)], down.q_end, T_rel.translation.copy()
                except SpMotionError as exc:
                    last = exc
        raise PlanningError(f"no place at drop point {k}: {last}" if last else f"no place at drop point {k}")

    # --- main --------------------------------------------------------------------------------
    def plan(self, detections, q_start=None, *, obstacles=None, depth=None, crate=(), no_push=()) -> SequencePlan:
        """Plan the sequence for ``detections`` (a :class:`perception.detect.DetectionResult` or
        a list of detections with base-frame points).

        ``obstacles``: the bodies around (a list of :class:`perception.obstacles.Obstacle`, each
        tuber's ``detection_index`` set); None builds them from the detections and, given the
        aligned ``depth`` image, the clutter seen in it (:func:`perception.obstacles.scene_obstacles`).
        ``crate``: tubers already in the crate (an earlier plan's ``SequencePlan.crate``, e.g. when
        the bed is looked at and planned again after every pick): obstacles for every link and the
        carried tuber, and supports for the stacking rule. ``no_push``: base-frame points; a
        tuber whose grasp point lies within ``SequenceConfig.push.touch_gap`` + 2 cm of one is not
        pushed (e.g. one pushed before without being freed).
        """
        t_all = time.perf_counter()
        robot, cfg = self.robot, self.config
        dets = list(getattr(detections, "detections", detections))
        for i, d in enumerate(dets):
            if getattr(d, "point_base", None) is None:
                raise InputError(f"detection {i} has no base-frame point: the camera needs T_base_camera")
        if obstacles is None:
            obstacles = self._obstacles(detections, depth)
        tubers = {o.detection_index: o for o in obstacles if o.kind == "tuber" and o.detection_index is not None}
        self._tuber_bodies = {_tuber_name(i): o for i, o in tubers.items()}
        others = [o for o in obstacles if not (o.kind == "tuber" and o.detection_index is not None)]
        q0 = validate_start(robot, self.q_home if q_start is None else q_start)
        self._setup_scene(tubers, others)
        self._bottom = {_tuber_name(i): _elevation(d, self.cell.ground_z) for i, d in enumerate(dets)}
        self._open_view = self._open_end_view(detections, dets, depth)
        self._ends = {}  # id(detection) -> (detection, its open ends): asked twice per pick
        self._placed = []
        self._crate_bodies = list(crate)
        with self.checker.batch():
            for j, cb in enumerate(self._crate_bodies):
                self.checker.add_object(f"crate_content:{j}", cb.geometry, cb.pose, margin=0.0)
                self._placed.append((cb.points, cb.radius))
        self._ompl_ms = 0.0  # this sequence's own (the planner is reused)
        self.picker.check_start(q0)

        order = order_tubers(dets, cfg.order, ground_z=self.cell.ground_z, on_top_height=cfg.on_top_height)
        pieces: list[tuple[str, TimedPath]] = []
        owners: list[int] = []  # per piece: index into records
        events: list[GripperEvent] = []
        records: list[PickRecord] = []
        q_now, todo, retried = q0, list(order), {}  # retried: tuber -> picks done when skipped
        first_try: dict[int, PickRecord] = {}
        while todo:
            i = self._next(todo, dets, q_now) if cfg.order == "nearest" else todo[0]
            todo.remove(i)
            placed = sum(r.status == "picked" for r in records)
            if i in retried and retried[i] == placed:  # the scene is as it was: same answer
                rec = first_try[i]
                rec.reason += " (not tried again: nothing was picked after it)"
                records.append(rec)
                continue
            rec, new_pieces, new_events, q_end = self._one(i, dets[i], tubers, q_now, placed)
            first_try.setdefault(i, rec)
            if rec.status == "skipped" and cfg.retry_skipped and i not in retried and rec.retry:
                retried[i] = placed
                todo.append(i)  # once more at the end: the bed will have changed by then
                continue
            if i in retried and rec.status == "skipped":
                rec.reason += " (also when tried again at the end)"
            records.append(rec)
            if rec.status == "picked":
                t0 = _duration(pieces)
                rec.t_start = t0
                for name, p in new_pieces:
                    pieces.append((name, p))
                    owners.append(len(records) - 1)
                rec.t_end = _duration(pieces)
                events += [GripperEvent(e.t + t0, e.action, e.width) for e in new_events]
                q_now = q_end
        if cfg.push is not None:
            q_now = self._push_one(records, dets, tubers, q_now, pieces, owners, events, no_push)
        if cfg.return_home and np.max(np.abs(q_now - self.q_home)) > 1e-9:
            for p in self._timed_transfer(q_now, self.q_home, "home"):
                pieces.append(("home", p))
                owners.append(-1)
        if not pieces:  # nothing picked and already home: a short rest, still a valid sequence
            pieces = [("home", hold(q0, 0.1))]
            owners = [-1]
        traj = Trajectory.from_pieces(pieces)
        self._segment_times(records, traj, owners)
        for rec in records:
            if rec.push is not None:
                rec.push.segments = [sg for sg in rec.segments if sg.name in PUSH_SEGMENTS]
                rec.push.t_start, rec.push.t_end = rec.segments[0].t_start, rec.segments[-1].t_end
        from .validate import validate_trajectory

        t_val = time.perf_counter()
        # raises ValidationError (never returned) on any limit violation or inconsistency
        report = validate_trajectory(traj, robot.limits, dt=min(self.plan_config.dt, VALIDATION_DT))
        timing = {"validation": (time.perf_counter() - t_val) * 1e3, "ompl": self._ompl_ms,
                  "total": (time.perf_counter() - t_all) * 1e3}
        return SequencePlan(robot=robot, cell=self.cell, config=cfg, plan_config=self.plan_config, q_start=q0,
                            trajectory=traj, segment_picks=owners, gripper=events, picks=records,
                            obstacles=list(obstacles), timing_ms=timing, validation=report,
                            crate=list(self._crate_bodies))

    def _open_end_view(self, result, dets, depth):
        """What :meth:`_open_ends` needs from this frame — (camera, depth, soil plane, the masks
        that cannot hide a tuber) — or None without the depth image and the camera."""
        camera = getattr(result, "camera", None)
        if depth is None or camera is None or not getattr(camera, "has_extrinsics", False):
            return None
        from perception.obstacles import SoilPlane

        plane = SoilPlane(np.array([0.0, 0.0, 1.0]), float(self.cell.ground_z))
        shape = np.asarray(depth).shape[:2]
        # a tuber lying on the soil beside an end does not hide anything there (one lying on
        # something, top_first's rule, may lie over it); a tuber's own mask is never in its ring
        beside = np.zeros(shape, bool)
        for i, d in enumerate(dets):
            if getattr(d, "instance", None) is not None and _tuber_name(i) not in self._elevated:
                beside |= d.instance.full_mask(shape)
        return camera, depth, plane, beside

    def _open_ends(self, det) -> list:
        """The ends of a detection's outline that may hide more of it
        (:class:`perception.obstacles.OpenEnd`; none known without the depth image and camera).
        Asked only for a tuber whose pick was planned: most detections never get that far."""
        if self._open_view is None or getattr(det, "instance", None) is None:
            return []
        from perception.obstacles import open_ends

        key = id(det)
        if key not in self._ends:
            camera, depth, plane, beside = self._open_view
            self._ends[key] = (det, open_ends(det, camera, depth, plane, beside=beside))
        return self._ends[key][1]

    def _may_be_longer(self, det) -> bool:
        """Whether the tuber may be longer than was seen (see ``release_above_walls``)."""
        mode = self.config.release_above_walls
        if mode != "partly_seen":
            return mode == "always"
        width = getattr(det, "width_m", None)
        return (getattr(det, "shape_class", None) == "unclassified" or bool(self._open_ends(det))
                or (width is not None and width < self.config.min_whole_width))

    def _carried_obstacle(self, i: int, obstacle, det):
        """The body carried from the lift on: tuber ``i``'s obstacle, lengthened at each end that
        may hide more of it (see :class:`SequenceConfig`) by what may be hidden there (the raised
        run beyond it, :class:`perception.obstacles.OpenEnd`, plus 1 cm), each end by at most
        what would make it ``max_tuber_length`` long (so a tuber open at both ends, or a sliver,
        may come out longer: either end may hide the rest; most such bodies then do not fit the
        crate and are skipped). Each end moves horizontally along the tuber's axis (keeping its
        height: the hidden part lies on the soil like the rest). A capsule's radius grows by the
        old segment's distance from the new one, so the new capsule holds the old; a hull (a bent
        tuber) becomes the hull of its points and of their copies moved to either new end — the
        body swept along the axis, which holds the old one and what may be hidden."""
        import dataclasses

        cfg = self.config
        if obstacle is None:
            return obstacle
        capsule = obstacle.shape == "capsule"
        axis = obstacle.axis if capsule else getattr(det, "axis_base", None)
        if axis is None:  # a hull without the detection's axis: its points' main horizontal direction
            Q = np.asarray(obstacle.points, dtype=float)[:, :2]
            Q = Q - Q.mean(axis=0)
            axis = np.append(np.linalg.eigh(Q.T @ Q)[1][:, 1], 0.0)
        # what is hidden lies on, in or under the soil like the rest: lengthen horizontally
        h = np.array([axis[0], axis[1], 0.0])
        if np.linalg.norm(h) < 1e-6:  # standing on end: nothing to lengthen along the soil
            return obstacle
        h /= np.linalg.norm(h)
        if capsule:
            p0, p1 = obstacle.segment()
            size = obstacle.length + 2 * obstacle.radius
        else:
            P = np.asarray(obstacle.points, dtype=float)
            s = P @ h
            p0, p1 = P[np.argmin(s)], P[np.argmax(s)]
            size = float(s.max() - s.min())
        grow = cfg.max_tuber_length - size
        if grow <= 0:
            return obstacle
        ext = [0.0, 0.0]  # lengthening at p0, p1 (m)
        if det.width_m is not None and det.width_m < cfg.min_whole_width:
            ext = [grow, grow]
        for e in self._open_ends(det):
            k = int(np.linalg.norm(e.point - p1) < np.linalg.norm(e.point - p0))
            ext[k] = max(ext[k], grow if e.hidden is None else min(grow, e.hidden + 0.01))
        if not any(ext):
            return obstacle
        if not capsule:
            moved = [P] + [P + sign * e * h for sign, e in ((-1.0, ext[0]), (1.0, ext[1])) if e > 0]
            Q = np.concatenate(moved)
            from scipy.spatial import ConvexHull

            return dataclasses.replace(obstacle, points=Q[ConvexHull(Q).vertices])
        q0, q1 = p0 - h * ext[0], p1 + h * ext[1]
        d = q1 - q0
        length = float(np.linalg.norm(d))

        def off(p):  # distance of p from the segment q0-q1
            u = np.clip((p - q0) @ d / (length * length), 0.0, 1.0)
            return float(np.linalg.norm(p - q0 - u * d))

        return dataclasses.replace(obstacle, centre=(q0 + q1) / 2, axis=d / length, length=length,
                                   radius=obstacle.radius + max(off(p0), off(p1)))

    def _obstacles(self, result, depth) -> list:
        from perception.obstacles import scene_obstacles

        if depth is None or not hasattr(result, "detections"):
            raise InputError("plan_sequence needs obstacles= or the depth image (depth=) to build them")
        return scene_obstacles(result, depth, shape=self.config.tuber_body)

    def _setup_scene(self, tubers: dict, others: list) -> None:
        """The checker's scene: the crate (already), every tuber on the bed and the clutter."""
        m = self.config.obstacle_margin
        with self.checker.batch():
            for name in list(self.checker.objects):
                if name not in ("ground", "soil_floor") and name not in self.crate:
                    self.checker.remove_object(name)
            for name in self.checker.attached:
                self.checker.detach(name)
            self._bodies = {}  # scene object name -> (coal geometry, world pose): tubers and clutter
            for i, o in tubers.items():
                self._bodies[_tuber_name(i)] = o.geometry()
            for o in others:
                self._bodies[f"clutter:{o.name}"] = o.geometry()
            for name, (geom, M) in self._bodies.items():
                self.checker.add_object(name, geom, M, margin=m)

    def _next(self, todo: list[int], dets, q_now: np.ndarray) -> int:
        """"nearest": the tuber whose nominal top-down pre-grasp is the shortest move from q_now."""
        from .targets import grasp_candidates, pick_poses

        best, best_cost = todo[0], math.inf
        for i in todo:
            g = dets[i].grasp
            if g is None:
                continue
            try:
                cand = grasp_candidates(g)[0]
                pre = pick_poses(cand, self.plan_config.approach_distance, self.plan_config.lift_height).pregrasp
                qp = self.picker.ik.solve_many(pre, [q_now, self.q_home], posture=q_now, what="pre-grasp").q
            except (PlanningError, InputError):
                continue
            cost = self.picker._cost(q_now, qp)
            if cost < best_cost:
                best, best_cost = i, cost
        return best

    def _one(self, i: int, det, tubers: dict, q_now: np.ndarray, placed: int):
        """Pick tuber ``i`` and place it: (record, pieces relative to t=0, events, q at the end)."""
        rec = PickRecord(tuber=i, status="skipped", shape_class=getattr(det, "shape_class", None),
                         grasp=getattr(det, "grasp", None))
        timing: dict[str, float] = {}
        self._transfers = {}
        checker, cell = self.checker, self.cell
        name = _tuber_name(i)
        grasp = rec.grasp
        if grasp is None:
            rec.reason = "no grasp for this detection"
            return rec, [], [], q_now
        if not cell.pick_region.contains(grasp.point[:2]):
            rec.reason = (f"outside the pick region (grasp at {grasp.point[0]:.3f}, {grasp.point[1]:.3f} m)")
            rec.retry = False  # the bed changing does not bring it into the region
            return rec, [], [], q_now
        obstacle = tubers.get(i)
        t = time.perf_counter()
        try:
            self.picker.check_grasp(grasp)  # e.g. wider than the gripper: before the scene is touched
        except InputError as exc:
            rec.reason = f"{type(exc).__name__}: {exc}"
            rec.retry = False  # never pickable
            rec.timing_ms = {"pick": (time.perf_counter() - t) * 1e3}
            return rec, [], [], q_now
        try:
            # the gripper may touch its own tuber only: re-add it with the gripper's links allowed
            if obstacle is not None:
                geom, M = obstacle.geometry()
                checker.add_object(name, geom, M, margin=0.0, allowed_links=self._gripper_links())
            plan = self.picker.plan(grasp, q_now)
        except SpMotionError as exc:
            self._restore(i, tubers)
            rec.reason = f"{type(exc).__name__}: {exc}"
            rec.retry = not isinstance(exc, InputError)  # e.g. wider than the gripper: never pickable
            rec.timing_ms = {"pick": (time.perf_counter() - t) * 1e3}
            return rec, [], [], q_now
        timing["pick"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        T_grasp = plan.poses["grasp"]
        obstacle = self._carried_obstacle(i, obstacle, det)  # from here on: what is carried
        carried = 2 * (obstacle.radius if obstacle is not None and obstacle.shape == "capsule"
                       else (det.width_m or 0.05) / 2)
        body = None  # the carried body's footprint in the TCP frame, for fitting it in the crate
        if obstacle is not None:
            to_tcp = T_grasp.inverse()
            if obstacle.shape == "capsule":
                body = (np.array([to_tcp.act(p) for p in obstacle.segment()]), obstacle.radius)
            else:
                body = (np.asarray(obstacle.points) @ to_tcp.rotation.T + to_tcp.translation, 0.0)
            # with the tool z pointing down at the crate, the body's lowest point is this far below the TCP
            carried = float(np.max(body[0][:, 2]) + body[1])
        stage = "lift"
        try:
            with checker.batch():
                checker.remove_object(name)
                if obstacle is not None:
                    geom, M = obstacle.geometry()
                    checker.attach(name, geom, T_grasp.inverse() * M, margin=self.config.carry_margin,
                                   object_margin=self.config.carry_margin)
            if obstacle is not None:
                self._check_carried_lift(plan, name, T_grasp.inverse() * M, det)
            stage = "place"
            # drop points where the crate is lowest first (an empty spot before one on top of a
            # tuber), in grid order among equals
            n = self.cell.n_places
            R0 = self._place_rotations()[0]

            def height(k: int) -> float:
                xy = self._fit_in_crate(self.cell.drop_point(k)[:2], R0, body)
                return round(self._stack_top(body, R0, xy), 3)

            points = sorted((k % n for k in range(placed, placed + n)), key=height)
            far = self.config.release_above_walls_slide
            above_walls = self._may_be_longer(det) or (far is not None and abs(plan.candidate.slide) > far + 1e-9)
            last_exc: SpMotionError | None = None
            for k in points:
                try:
                    place_pieces, q_rel, p_rel = self._place(plan.trajectory.q_end, k, carried, body,
                                                             above_walls=above_walls)
                    break
                except SpMotionError as exc:
                    last_exc = exc
            else:
                assert last_exc is not None
                raise last_exc
            placed = k
            open_w = self.picker._open_width(grasp, plan.candidate)
            release = hold(q_rel, max(0.1, self.robot.gripper.close_duration(open_w, 0.0)))
            # the tuber stays in the crate: an obstacle from now on (the gripper leaves it first)
            T_rel = self.robot.fk(q_rel)
            with checker.batch():
                checker.detach(name)
                if obstacle is not None:
                    geom, M = obstacle.geometry()
                    world_obj = T_rel * (T_grasp.inverse() * M)
                    checker.add_object(f"placed:{i}", geom, world_obj, margin=0.0,
                                       allowed_links=self._gripper_links())
            up = T_rel.translation.copy()
            up[2] = max(float(cell.drop_point(placed)[2]), up[2] + 0.03)
            if body is not None:  # the fingers (above the TCP) leave the released body entirely
                pts, r = _world_points(body, T_rel)
                up[2] = max(up[2], float(np.max(pts[:, 2])) + r + self.plan_config.collision_margin)
            retreat = self._line(q_rel, T_rel, pin.SE3(T_rel.rotation, up), "retreat")
            if obstacle is not None:  # the picks after it keep off it with every link, where it lands
                pts, r = _world_points(body, T_rel)
                fall = float(np.min(pts[:, 2])) - r - self._support(pts, r)
                landed = pin.SE3(world_obj.rotation, world_obj.translation - np.array([0.0, 0.0, max(fall, 0.0)]))
                checker.add_object(f"placed:{i}", geom, landed, margin=0.0)
                contacts = checker.contacts(retreat.q_end)
                if contacts:
                    raise PlanningError(f"the retreat from the release ends in collision: {contacts[0]}")
                self._placed.append((pts - np.array([0.0, 0.0, max(fall, 0.0)]), r))
                rec.crate_body = CrateBody(geom, landed, self._placed[-1][0], r)
                self._crate_bodies.append(rec.crate_body)
        except SpMotionError as exc:
            with checker.batch():
                checker.detach(name)
                checker.remove_object(f"placed:{i}")
            self._restore(i, tubers)
            rec.reason = f"{stage}: {type(exc).__name__}: {exc}"
            rec.timing_ms = {**timing, "place": (time.perf_counter() - t) * 1e3}
            return rec, [], [], q_now
        timing["place"] = (time.perf_counter() - t) * 1e3
        pieces = list(plan.trajectory.pieces) + place_pieces + [("release", release), ("retreat", retreat)]
        t_release = _duration(pieces[:-2])
        events = list(plan.gripper) + [GripperEvent(t_release, "open", open_w)]
        rec.status, rec.reason, rec.plan = "picked", "", plan
        rec.place, rec.release_point = placed, p_rel
        rec.transfers = dict(self._transfers)
        rec.timing_ms = timing
        return rec, pieces, events, retreat.q_end

    # --- singulation push -------------------------------------------------------------------
    def _push_one(self, records: list[PickRecord], dets, tubers: dict, q_now: np.ndarray, pieces: list,
                  owners: list[int], events: list[GripperEvent], no_push=()) -> np.ndarray:
        """Plan a push for the first skipped tuber that has no feasible pick and lies against
        another (appended to ``pieces`` / ``owners`` / ``events``); the arm's configuration after it."""
        avoid = np.asarray(no_push, dtype=float).reshape(-1, 3)
        near = self.config.push.touch_gap + 0.02
        for n, rec in enumerate(records):
            if rec.status != "skipped" or not rec.reason.startswith("NoFeasibleCandidateError") \
                    or rec.tuber not in tubers:
                continue
            if len(avoid) and rec.grasp is not None and \
                    np.min(np.linalg.norm(avoid[:, :2] - rec.grasp.point[:2], axis=1)) <= near:
                continue
            t = time.perf_counter()
            try:
                push, new_pieces, q_end = self._push(rec.tuber, dets[rec.tuber], tubers, q_now)
            except SpMotionError as exc:
                rec.reason += f"; no push: {exc}"
                rec.timing_ms["push"] = (time.perf_counter() - t) * 1e3
                continue
            rec.timing_ms["push"] = (time.perf_counter() - t) * 1e3
            t0 = _duration(pieces)
            for item in new_pieces:
                pieces.append(item)
                owners.append(n)
            # the model's fingers are open as far as they go: so are the real ones from here on
            events.append(GripperEvent(t0, "open", float(self.robot.gripper.max_opening)))
            rec.push = push
            rec.reason += f"; pushed {push.distance * 100:.0f} cm away from tuber {push.neighbour}: look again"
            # what is planned after it (the way home) keeps off the tuber where the push leaves it
            # too (where it was stays an obstacle: how far it rolls is not known)
            geom, M = tubers[rec.tuber].geometry()
            self.checker.add_object(f"pushed:{rec.tuber}", geom, pin.SE3(np.eye(3), push.distance * push.direction) * M,
                                    margin=self.config.obstacle_margin)
            return q_end
        return q_now

    def _fingertip_box(self) -> tuple[float, float, float]:
        """(m) The open fingers in the TCP frame: how far from the TCP their inner faces are
        across the closing axis, how far below the TCP their lowest points are, and how far
        from the TCP the outer face of the lowest finger geometry (the fingertip) is."""
        inner, depth, outer = math.inf, 0.0, 0.0
        links = set(self.robot.gripper.finger_links)
        gos = self.checker.geom_model.geometryObjects
        for k, M in self.checker._tcp_rigid().items():
            if self.checker._link_of[k] not in links:
                continue
            g = gos[k].geometry
            g.computeLocalAABB()
            lo, hi = np.asarray(g.aabb_local.min_), np.asarray(g.aabb_local.max_)
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            P = corners @ M.rotation.T + M.translation
            inner = min(inner, float(np.min(np.abs(P[:, 1]))))
            low = float(np.max(P[:, 2]))  # tool z points down
            if low > depth + 1e-9:
                depth, outer = low, float(np.max(np.abs(P[:, 1])))
            elif low > depth - 1e-9:
                outer = max(outer, float(np.max(np.abs(P[:, 1]))))
        return inner, depth, outer

    def _push(self, i: int, det, tubers: dict, q_now: np.ndarray):
        """Plan the push of tuber ``i`` away from its nearest neighbour (see :mod:`sp_motion.push`):
        across its axis, else (``PushConfig.along``) along it; (PushPlan, pieces, q at the end);
        PlanningError when there is none."""
        pc: PushConfig = self.config.push
        target = tubers[i]
        if target.shape != "capsule":
            raise PlanningError("only a tuber fitted with a capsule is pushed")
        others = [(body_distance(target, o), j) for j, o in tubers.items()
                  if j != i and _tuber_name(j) in self.checker.objects]
        if not others:
            raise PlanningError("no other tuber on the bed")
        (gap, _, _), j = min(others, key=lambda x: x[0][0])
        if gap > pc.touch_gap:
            raise PlanningError(f"the nearest tuber ({j}) is {gap * 1e3:.0f} mm away: not what blocks the pick")
        errors: list[str] = []
        for kind in ("across", "along") if pc.along else ("across",):
            how = self._push_across if kind == "across" else self._push_along
            why: list[str] = []
            try:
                candidates = how(i, det, target, j, tubers[j], gap)
            except PlanningError as exc:
                candidates, why = [], [str(exc)]
            for T0, d, distance, above, travel in candidates:  # the first whose motion is feasible
                try:
                    pieces, q_end = self._push_motion(i, target, tubers, q_now, T0, d, travel)
                except PlanningError as exc:
                    why.append(str(exc))
                    continue
                plan = PushPlan(tuber=i, neighbour=j, direction=d, distance=distance, start=T0,
                                end=pin.SE3(T0.rotation, T0.translation + travel * d),
                                height_above_axis=float(above), kind=kind)
                return plan, pieces, q_end
            msg = " / ".join(dict.fromkeys(why))
            errors.append(f"{kind}: {msg}" if pc.along else msg)
        raise PlanningError("; ".join(errors))

    def _push_across(self, i: int, det, target, j: int, neighbour, gap: float):
        """Where and how far to push tuber ``i`` across its axis, away from tuber ``j``: a list of
        one (TCP pose at the push start, direction, distance, fingertip above the axis, TCP
        travel); PlanningError when there is none."""
        from perception.obstacles import EDGE_PAD_M, POINT_TOLERANCE_M

        pc: PushConfig = self.config.push
        d = push_direction(target, *axis_points(target, neighbour))
        if d is None:
            raise PlanningError("the tuber's axis is vertical")
        R = push_rotation(target, d)
        inner, depth, _ = self._fingertip_box()
        r = float(target.radius)
        seen = self._visible_points(det)
        half_width = 0.5 * float(det.width_m) if getattr(det, "width_m", None) else r
        best = None
        half = 0.5 * float(target.length)
        # the middle first: a push there rolls it without turning it; towards the ends (``span``)
        # the bodies' round caps may leave a deeper V
        ground = float(self.cell.ground_z)
        z_low = ground + self.plan_config.collision_margin + 0.002
        searched = False  # whether any place along it left heights between the two bounds
        for u in sorted(np.linspace(-pc.span, pc.span, 9) * (half + 0.5 * r), key=abs):
            p = axis_point(target, u)
            top = math.inf  # the highest point seen of the tuber about here
            if seen is not None:
                near = seen[np.abs((seen - target.centre) @ target.axis - u) <= pc.pad]
                top = float(np.max(near[:, 2])) if len(near) else -math.inf
            # the fingertip's lowest point (world z): from the body's axis (and min_rise of the
            # tuber's seen height) up to min_depth below its seen top
            z = p[2] if not math.isfinite(top) else max(p[2], ground + pc.min_rise * (top - ground))
            z = max(z, z_low)  # the push lines keep the ground margin
            z_max = min(p[2] + pc.max_height * r, top - pc.min_depth * half_width)
            searched = searched or z <= z_max + 1e-12
            while z <= z_max + 1e-12 and (best is None or z - p[2] < best[0] - 1e-12):
                above = z - p[2]  # compared across the places along it: lowest on the body wins
                w = math.sqrt(max(r * r - above * above, 0.0))  # the body's half width there
                s = inner - w - pc.clearance  # the inner fingertip just off the body
                T = pin.SE3(R, np.array([p[0], p[1], z + depth]) + s * d)
                if not self.checker.tcp_contacts(T, slack=-0.001):  # 1 mm more: the IK's tolerance
                    best = (above, T)
                    break
                z += pc.height_step
        if best is None and not searched:
            raise PlanningError("a fingertip low enough to meet it would be within the ground margin "
                                f"({self.plan_config.collision_margin * 1e3:.0f} mm): it lies too low")
        if best is None:
            raise PlanningError(f"no room for a fingertip between it and tuber {j} low enough to "
                                f"meet it ({pc.min_depth:g} of its half width below its top)")
        above, T0 = best
        want = float(np.clip(pc.gap - gap, pc.min_distance, pc.max_distance))
        last: PlanningError | None = None
        for distance in [want, *np.arange(np.floor(want * 100 - 1e-6) / 100, pc.min_distance - 1e-9, -0.01)]:
            try:
                self._check_sweep(i, target, d, distance, j, neighbour, gap)
                self._check_region(det, d, distance)
                break
            except PlanningError as exc:
                last = exc
        else:
            assert last is not None
            raise last
        distance = float(distance)
        # the fingertip first crosses the clearance and the body's padding to meet the tuber itself
        return [(T0, d, distance, above, distance + pc.clearance + EDGE_PAD_M + POINT_TOLERANCE_M)]

    def _push_along(self, i: int, det, target, j: int, neighbour, gap: float):
        """Where and how far to push tuber ``i`` along its axis so that it sticks out past tuber
        ``j`` (see :mod:`sp_motion.push`), best first — the shorter push first, each way with
        the hand as found and turned by π: a list of (TCP pose at the push start, direction,
        distance, fingertip above the axis at the end, TCP travel); PlanningError when none."""
        from perception.obstacles import EDGE_PAD_M, POINT_TOLERANCE_M

        from .targets import slide_distances

        pc: PushConfig = self.config.push
        a = horizontal_axis(target)
        if a is None:
            raise PlanningError("the tuber's axis is vertical")
        length = float(getattr(det, "length_m", None) or target.length)
        # the farthest slide the planner will try, as far as it goes horizontally
        slide_max = max((abs(x) for x in slide_distances(self.plan_config.slide_offsets_m, length)), default=0.0)
        slide_max *= float(np.linalg.norm(target.axis[:2]) / np.linalg.norm(target.axis))
        # the slides start from the detection's grasp point, which need not be the body's middle
        origin = target.centre if getattr(det, "grasp", None) is None else np.asarray(det.grasp.point, dtype=float)
        _, depth, outer = self._fingertip_box()
        r = float(target.radius)
        # the fingertips' lowest point clear of the ground by the margin the push lines keep
        z_low = float(self.cell.ground_z) + self.plan_config.collision_margin + 0.002
        why: list[str] = []
        out = []
        pushes = sorted(((along_distance(origin, neighbour, v, slide_max, pc.along_clear), v) for v in (a, -a)),
                        key=lambda x: x[0])
        for distance, d in pushes:
            if distance <= 0:
                why.append(f"a grasp point slid {slide_max * 100:.0f} cm already lies past tuber {j}'s end: "
                           "what blocks the pick is not beside it")
                continue
            if distance > pc.along_max_distance:
                why.append(f"it would have to be pushed {distance * 1e3:.0f} mm along its axis to stick out "
                           f"past tuber {j} (at most {pc.along_max_distance * 1e3:.0f} mm)")
                continue
            try:
                self._check_sweep(i, target, d, distance, j, neighbour, gap)
                self._check_region(det, d, distance)
            except PlanningError as exc:
                why.append(str(exc))
                continue
            # the end of the body's axis segment behind (on the -d side)
            e = target.centre - 0.5 * float(target.length) * np.sign(float(target.axis @ d)) * target.axis
            z_tcp = max(float(e[2]), z_low + depth)  # the fingertip's middle about the axis' height
            hit = None
            # tool y along d (the front finger's outer face pushes), and the hand turned by π
            # about the vertical (the other finger pushes; the arm's last links sit elsewhere)
            for R in (push_rotation(target, d), push_rotation(target, d) @ np.diag([-1.0, -1.0, 1.0])):
                # back off from the body's end until the hand is clear of everything (the target too)
                start = outer + r + pc.clearance
                for s in np.arange(start, start + 0.06, 0.002):
                    T = pin.SE3(R, np.array([e[0], e[1], z_tcp]) - s * d)
                    contacts = self.checker.tcp_contacts(T, slack=-0.001)
                    if not contacts:
                        # the gripper first crosses the gap to the body (whichever part of it
                        # meets it first: higher up the finger reaches farther forward) and the
                        # body's padding to meet the tuber itself
                        gap_in = self._gap_along(T, d, target, reach=s - outer)
                        travel = distance + gap_in + EDGE_PAD_M + POINT_TOLERANCE_M
                        out.append((T, d, float(distance), z_tcp - depth - float(e[2]), float(travel)))
                        break
                    hit = contacts[0]
                else:
                    why.append(f"no room for the fingers beyond its end ({hit})")
        if not out:
            raise PlanningError(" / ".join(dict.fromkeys(why)))
        return out

    def _gap_along(self, T: pin.SE3, d: np.ndarray, body, reach: float) -> float:
        """How far (m) the hand and fingers at TCP pose ``T`` move along the horizontal unit
        ``d`` before one of their geometries meets ``body`` (an obstacle): scanned in 1 mm steps
        (every part is thicker than that along ``d``) up to ``reach``, then bisected to 0.1 mm;
        ``reach`` when none meets it by then."""
        import coal

        gos = self.checker.geom_model.geometryObjects
        parts = [(gos[k].geometry, M) for k, M in self.checker._tcp_rigid().items()]
        gb, Mb = body.geometry()
        tb = coal.Transform3s(Mb.rotation, Mb.translation)
        req = coal.DistanceRequest()

        def clear(t: float) -> bool:
            Tt = pin.SE3(T.rotation, T.translation + t * d)
            return all(coal.distance(g, coal.Transform3s((Tt * M).rotation, (Tt * M).translation), gb, tb, req,
                                     coal.DistanceResult()) > 0 for g, M in parts)

        lo = 0.0
        for hi in np.arange(0.001, reach + 1e-9, 0.001):
            if not clear(hi):
                while hi - lo > 1e-4:
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if clear(mid) else (lo, mid)
                return float(lo)
            lo = float(hi)
        return float(reach)

    def _check_region(self, det, d: np.ndarray, distance: float) -> None:
        """PlanningError when the tuber's grasp point, pushed ``distance`` (m) along ``d``,
        would leave the pick region."""
        if det.grasp is not None and not self.cell.pick_region.contains((det.grasp.point + distance * d)[:2]):
            raise PlanningError(f"pushed {distance * 100:.0f} cm, it would leave the pick region")

    def _push_motion(self, i: int, target, tubers: dict, q_now: np.ndarray, T0: pin.SE3, d: np.ndarray,
                     travel: float):
        """The push's pieces from ``q_now``: transfer above ``T0``, straight down to it, the TCP
        ``travel`` (m) along ``d``, straight up; (pieces, q at the end)."""
        pc: PushConfig = self.config.push
        R = T0.rotation
        T1 = pin.SE3(R, T0.translation + travel * d)
        up = np.array([0.0, 0.0, pc.approach])
        T_pre, T_post = pin.SE3(R, T0.translation + up), pin.SE3(R, T1.translation + up)
        name = _tuber_name(i)
        q_pre = self.picker.ik.solve_many(T_pre, [q_now, self.q_home], posture=q_now, what="push pre-pose").q
        self._transfers = {}
        pieces = [("transfer", p) for p in self._timed_transfer(q_now, q_pre, "transfer")]
        # the fingers open all the way from the start of the transfer (the model's are open): wait
        # above the tuber for what the transfer leaves of the time they take from closed
        wait = self.robot.gripper.close_duration(self.robot.gripper.max_opening) - _duration(pieces)
        if wait > 0:
            pieces.append(("transfer", hold(q_pre, wait)))
        down = self._line(q_pre, T_pre, T0, "push_approach")
        geom, M = target.geometry()
        try:  # the fingers may touch the pushed tuber from the push on (it has moved from there on)
            self.checker.add_object(name, geom, M, margin=0.0, allowed_links=self._gripper_links())
            push = self._line(down.q_end, T0, T1, "push")
            back = self._line(push.q_end, T1, T_post, "push_retreat")
        finally:
            self._restore(i, tubers)
        pieces += [("push_approach", down), ("push", push), ("push_retreat", back)]
        return pieces, back.q_end

    def _check_sweep(self, i: int, target, d: np.ndarray, distance: float, j: int, neighbour, gap: float) -> None:
        """The pushed body, moved along ``d`` (world) in steps of half the ``sweep_clearance`` up
        to ``distance`` (m), keeps ``sweep_clearance`` from every other body (so nothing lies
        unseen between two steps) and never comes nearer to the ``neighbour`` (tuber ``j``, its
        bodies ``gap`` m apart) than it was."""
        import coal

        clear = self.config.push.sweep_clearance
        geom, M0 = target.geometry()
        g_n, M_n = neighbour.geometry()
        gos = self.checker.geom_model.geometryObjects
        req = coal.DistanceRequest()
        others = [(name, gos[g].geometry, gos[g].placement) for name in self.checker.objects
                  if name not in ("ground", "soil_floor", _tuber_name(i), _tuber_name(j))
                  for g in self.checker._objects[name][0]]
        others.append((_tuber_name(j), g_n, M_n))
        n = max(1, int(np.ceil(distance / (0.5 * clear)))) if clear > 0 else 1
        for s in np.linspace(distance / n, distance, n):
            M = pin.SE3(np.eye(3), s * d) * M0
            tf = coal.Transform3s(M.rotation, M.translation)
            for name, g, Mg in others:
                dist = coal.distance(geom, tf, g, coal.Transform3s(Mg.rotation, Mg.translation), req,
                                     coal.DistanceResult())
                if dist < (gap - 1e-4 if name == _tuber_name(j) else clear):
                    raise PlanningError(f"pushed {distance * 100:.0f} cm it would come "
                                        f"within {max(dist, 0.0) * 1e3:.0f} mm of {name}")

    def _check_carried_lift(self, plan: PickPlan, name: str, tcp_T_body: pin.SE3, det=None) -> None:
        """The pick's lift with the tuber in the hand (attached already as ``name``, its body at
        ``tcp_T_body``): its body keeps ``carry_margin`` from the other tubers, the clutter, the
        crate and what is in it — except from the tubers and clutter it touches where it lies
        (within twice ``carry_margin``), and from the soil it comes out of: a tuber lying there lies on
        the soil or on what it touches, and the straight lift up leaves what lies beside it or
        under it. A touching tuber that itself lies on something (its bottom, the visible top
        minus its width, more than ``on_top_height`` above the soil: the ``top_first`` rule)
        and lies higher than this one (its bottom more than ``on_top_height`` above this one's)
        would be lifted with it — if it also comes within twice ``carry_margin`` of a point seen
        on this one (detection ``det``'s deprojected mask, when the images are known; the fitted
        body of a bent tuber is much larger than the tuber and reaches neighbours that lie beside
        it); two lying side by side on a third are left apart like two on the soil. Raises
        PlanningError (the retry at the end finds that one gone when it was picked). The robot's
        own links were checked along the lift by the picker."""
        import coal

        cfg = self.config
        lift = next(p for n, p in plan.trajectory.pieces if n == "lift")
        geom = self.checker.geom_model.geometryObjects[
            self.checker.geom_model.getGeometryId(f"attached:{name}")].geometry
        T0 = self.robot.fk(lift.q_start) * tcp_T_body
        rise = self.robot.fk(lift.q_end).translation - self.robot.fk(lift.q_start).translation
        length = float(np.linalg.norm(rise))
        req, res = coal.DistanceRequest(), coal.DistanceResult()

        def distance(h: float, g2, M2: pin.SE3) -> float:
            p = T0.translation + rise * (h / max(length, 1e-12))
            res.clear()
            return float(coal.distance(geom, coal.Transform3s(T0.rotation, p), g2,
                                       coal.Transform3s(M2.rotation, M2.translation), req, res))

        present = set(self.checker.objects)
        scene = {n: b for n, b in self._bodies.items() if n in present}
        touching = {n for n, (g2, M2) in scene.items() if distance(0.0, g2, M2) < 2 * cfg.carry_margin}
        mine = self._bottom.get(name, 0.0)
        on_it = sorted(n for n in touching & self._elevated if self._bottom[n] > mine + cfg.on_top_height)
        seen = self._visible_points(det) if on_it and det is not None else None  # only when asked
        if seen is not None:
            on_it = [n for n in on_it if self._gap_to_points(n, seen) < 2 * cfg.carry_margin]
        if on_it:
            raise PlanningError(f"{on_it[0]} lies on it (it would be lifted with it)")
        others = [(n, b) for n, b in scene.items() if n not in touching]
        others += [(n, (coal.Box(*size), M)) for n, size, M in self.cell.crate_boxes()]
        others += [(f"crate_content:{j}", (cb.geometry, cb.pose)) for j, cb in enumerate(self._crate_bodies)]
        # The lift is a straight TCP line (within line_tolerance, 0.5 mm; orientation held), so
        # the body translates along ``rise``: conservative advancement by hand (coal's distance
        # is 1-Lipschitz in a translation; no coal call takes a swept translation of a capsule
        # against a mesh or hull): steps of d - margin/2 keep it ≥ margin/2 in between.
        for n, (g2, M2) in others:
            h = 0.0
            while True:
                d = distance(h, g2, M2)
                if not np.isfinite(d) or d < cfg.carry_margin:
                    raise PlanningError(f"the carried tuber meets {n} {h * 1e3:.0f} mm up the lift "
                                        f"({d * 1e3:+.1f} mm)")
                if h >= length:
                    break
                h = min(length, h + d - 0.5 * cfg.carry_margin)

    def _visible_points(self, det) -> np.ndarray | None:
        """The tuber's deprojected mask points (base frame), or None without the images."""
        if self._open_view is None or getattr(det, "instance", None) is None:
            return None
        from perception.obstacles import tuber_points

        camera, depth = self._open_view[:2]
        P = tuber_points(det, camera, depth)
        return P if len(P) else None

    def _gap_to_points(self, name: str, points: np.ndarray) -> float:
        """Smallest distance (m, < 0 inside) from the scene tuber ``name``'s fitted body to
        ``points`` (for a hull a lower bound: :meth:`perception.obstacles.Obstacle.gap`); -inf
        when the body is unknown (taken as touching)."""
        o = self._tuber_bodies.get(name)
        if o is None:
            return -np.inf
        return float(np.min(o.gap(points)))

    def _restore(self, i: int, tubers: dict) -> None:
        """Put tuber ``i`` back as a plain obstacle (after a failed try)."""
        o = tubers.get(i)
        if o is not None:
            geom, M = o.geometry()
            self.checker.add_object(_tuber_name(i), geom, M, margin=self.config.obstacle_margin)

    def _gripper_links(self) -> list[str]:
        """The links rigidly fixed to the TCP (hand and fingers) that have collision geometry."""
        model = self.robot.model
        joint = model.frames[self.robot.tcp_frame_id].parentJoint
        gos = self.checker.geom_model.geometryObjects
        n = len(self.checker._link_of)
        return sorted({self.checker._link_of[k] for k in range(n) if gos[k].parentJoint == joint})

    @staticmethod
    def _segment_times(records: list[PickRecord], traj: Trajectory, owners: list[int]) -> None:
        for rec in records:
            rec.segments = []
        for seg, owner in zip(traj.segments, owners):
            if owner >= 0:
                records[owner].segments.append(seg)


def _world_points(body, T: pin.SE3) -> tuple[np.ndarray, float]:
    """A carried body (points in the TCP frame, radius) with the TCP at ``T``: (points in the
    world, radius)."""
    pts, radius = body
    return np.asarray(pts) @ T.rotation.T + T.translation, float(radius)


def _body_length(body) -> float:
    """Overall length (m) of a carried body (points in the TCP frame, radius)."""
    pts, radius = body
    return float(np.max(np.linalg.norm(pts[:, None] - pts[None], axis=2)) + 2 * radius)


def _densify(pts: np.ndarray, n: int = 12) -> np.ndarray:
    """A capsule's two axis end points as ``n`` points along the segment (hull points as given)."""
    if len(pts) != 2:
        return pts
    s = np.linspace(0.0, 1.0, n)[:, None]
    return pts[0] + s * (pts[1] - pts[0])


def _footprint(pts: np.ndarray) -> np.ndarray:
    """A body's points (N, 3, world) seen from above: the vertices (k, 2) of their convex
    outline in order — one or two points for a capsule's axis end points (or collinear ones)."""
    xy = np.asarray(pts, dtype=float)[:, :2]
    if len(xy) > 2:
        from scipy.spatial import ConvexHull, QhullError

        try:
            return xy[ConvexHull(xy).vertices]
        except QhullError:  # all on one line: its two extreme points
            d = xy - xy.mean(axis=0)
            u = np.linalg.svd(d, full_matrices=False)[2][0]
            s = d @ u
            return xy[[int(np.argmin(s)), int(np.argmax(s))]]
    return xy


def _edges(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of a convex outline's edges: a point's is itself, a segment's one edge."""
    if len(P) <= 2:
        return P[:1], P[-1:]
    return P, np.roll(P, -1, axis=0)


def _vertex_edge_gap(P: np.ndarray, E0: np.ndarray, E1: np.ndarray) -> float:
    """Smallest distance from the points P (n, 2) to the segments E0-E1 (m, 2)."""
    d = E1 - E0
    n = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    rel = P[:, None, :] - E0[None]
    u = np.clip(np.einsum("nmk,mk->nm", rel, d) / n, 0.0, 1.0)
    return float(np.min(np.linalg.norm(rel - u[..., None] * d[None], axis=2)))


def _footprint_gap(A: np.ndarray, B: np.ndarray) -> float:
    """Distance (m) between two convex outlines (:func:`_footprint`: polygons, segments or
    points); 0 where they overlap. By hand: scipy and coal have no 2D polygon distance (coal's
    convex bodies must not be flat). Overlap by separating axes — every edge's normal, and a
    segment's own direction (a degenerate polygon's end edges) —; apart, the nearest pair is a
    vertex of one and an edge of the other."""
    axes = []
    for P in (A, B):
        E0, E1 = _edges(P)
        d = E1 - E0
        d = d[np.einsum("ij,ij->i", d, d) > 1e-18]
        axes.append(np.column_stack([-d[:, 1], d[:, 0]]))
        if len(P) == 2:
            axes.append(d)
    N = np.concatenate(axes)
    if len(N):
        pa, pb = A @ N.T, B @ N.T
        if np.all((pa.max(axis=0) >= pb.min(axis=0)) & (pb.max(axis=0) >= pa.min(axis=0))):
            return 0.0
    return min(_vertex_edge_gap(A, *_edges(B)), _vertex_edge_gap(B, *_edges(A)))


def _tuber_name(i: int) -> str:
    return f"tuber:{i}"


def _duration(pieces) -> float:
    return float(sum(p.duration for _, p in pieces))


def plan_sequence(robot: Robot | str, detections, cell: WorkCell | str, q_start=None,
                  config: SequenceConfig | None = None, *, plan_config: PlanConfig | None = None,
                  obstacles=None, depth=None, crate=(), no_push=()) -> SequencePlan:
    """Plan picking every detected tuber and placing it in the cell's crate (see the module
    docstring and :meth:`SequencePlanner.plan`)."""
    return SequencePlanner(robot, cell, config, plan_config).plan(detections, q_start, obstacles=obstacles,
                                                                  depth=depth, crate=crate, no_push=no_push)
