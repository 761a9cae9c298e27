"""Grasp -> end-effector SE(3) targets: grasp candidates, pre-grasp, lift and retreat poses.

All poses are ``world_T_tcp`` (world = robot base) with the tool convention
z = approach direction, y = finger closing direction, x = y × z.

For an object axis u and an approach direction a, the closing axis is y = (a × u)/|a × u|: it
is perpendicular to both, so the fingers close across the object. The axis' 180° symmetry gives
a second candidate, the frame turned by π about the approach (y → −y). Tilt offsets turn the
whole frame about the object axis (the approach leans sideways, y stays ⟂ u); yaw offsets turn it
about the approach (y leaves ⟂ u by that angle: an explicit relaxation, off by default). Slide
offsets move the grasp point along the object axis (every orientation again, one tier per
distance): where a neighbour lies against the tuber's middle, a finger may still fit beside it
nearer an end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
import pinocchio as pin

from .errors import InputError
from .grasp import Grasp

WORLD_DOWN = np.array([0.0, 0.0, -1.0])
#: How the approach direction (tool z) is chosen; see :func:`approach_direction`.
ApproachMode = Literal["top_down", "camera_ray", "vector"]
APPROACH_MODES: tuple[str, ...] = get_args(ApproachMode)


def _unit(v, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(3)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-9:
        raise InputError(f"{what} must be a finite non-zero vector, got {v.tolist()}")
    return v / n


def _cross(a, b) -> np.ndarray:
    # np.cross handles general broadcasting and costs ~10x more for one 3-vector pair
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    return pin.AngleAxis(float(angle), np.asarray(axis, dtype=float)).matrix()


def approach_direction(grasp: Grasp, mode: ApproachMode = "top_down", vector=None, tilt: float = 0.0) -> np.ndarray:
    """Unit approach direction (tool z) in the base frame.

    ``top_down``: world −z. ``camera_ray``: from ``grasp.camera_origin`` through the grasp point.
    ``vector``: the given ``vector``. ``tilt`` (rad) then leans it about the object axis.
    """
    if grasp.frame != "base":
        raise InputError("the planner needs a grasp in the robot base frame (grasp.frame == 'base')")
    if mode == "top_down":
        a = WORLD_DOWN.copy()
    elif mode == "camera_ray":
        if grasp.camera_origin is None:
            raise InputError("approach mode 'camera_ray' needs grasp.camera_origin")
        a = _unit(grasp.point - grasp.camera_origin, "camera ray (grasp point − camera origin)")
    elif mode == "vector":
        if vector is None:
            raise InputError("approach mode 'vector' needs an approach vector")
        a = _unit(vector, "approach vector")
    else:
        raise InputError(f"unknown approach mode {mode!r}; use one of {', '.join(APPROACH_MODES)}")
    if tilt:
        a = _rot(_tilt_axis(grasp.axis, a), tilt) @ a
    return a


def _tilt_axis(u: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The hinge of a tilt: the object axis (so the closing axis stays ⟂ to it); if the axis is
    parallel to the approach, any axis ⟂ to the approach."""
    if np.linalg.norm(_cross(u, a)) > 1e-6:
        return u / np.linalg.norm(u)
    h = _cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    return h / np.linalg.norm(h)


def grasp_frame(point, axis, approach) -> pin.SE3:
    """``world_T_tcp`` at ``point`` with tool z = ``approach`` and tool y ⟂ ``axis`` and z.

    If the object axis is (nearly) parallel to the approach, any closing direction is ⟂ to it;
    world x/y then fixes the choice.
    """
    z = _unit(approach, "approach direction")
    u = _unit(axis, "object axis")
    y = _cross(z, u)
    if np.linalg.norm(y) < 1e-6:
        y = _cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    y /= np.linalg.norm(y)
    x = _cross(y, z)
    return pin.SE3(np.column_stack([x, y, z]), np.asarray(point, dtype=float).reshape(3))


@dataclass(frozen=True)
class GraspCandidate:
    """One way to take the grasp: ``pose`` = ``world_T_tcp`` at the grasp point.

    ``flip``: turned by π about the approach (axis symmetry). ``tilt`` / ``yaw``: offsets in rad
    about the object axis / the approach. ``slide``: how far (m, base frame) the grasp point was
    moved along the object axis. ``tier``: candidates of a lower tier are preferred; the planner
    only evaluates a tier if every candidate of the tiers before it failed. ``across`` (m): how
    wide the fingers must open around the object at this candidate (:func:`closing_extent` of
    its yaw and slide; None when the grasp's width is unknown).
    """

    name: str
    pose: pin.SE3
    flip: bool = False
    tilt: float = 0.0
    yaw: float = 0.0
    tier: int = 0
    slide: float = 0.0
    across: float | None = None

    @property
    def approach(self) -> np.ndarray:
        """Unit approach direction (tool z) in the base frame."""
        return self.pose.rotation[:, 2].copy()

    @property
    def closing(self) -> np.ndarray:
        """Unit finger closing direction (tool y) in the base frame."""
        return self.pose.rotation[:, 1].copy()


#: A slid grasp point stays within this fraction of the tuber's length from its middle, so
#: the fingers close on its body, not on a tapering tip.
MAX_SLIDE_FRACTION = 0.3


def slide_distances(slide_offsets, length: float | None) -> list[float]:
    """The non-zero ``slide_offsets`` (m along the object axis) a grasp of an object ``length``
    m long is tried at: those within ``MAX_SLIDE_FRACTION`` of its length from its middle (none
    when the length is unknown)."""
    limit = MAX_SLIDE_FRACTION * length if length else 0.0
    return [float(s) for s in slide_offsets if 1e-12 < abs(float(s)) <= limit + 1e-12]


def closing_extent(width: float, length: float | None, yaw: float, pad_width: float = 0.0,
                   offset: float = 0.0) -> float:
    """How wide (m) the fingers must open around an elongated object: flat fingertips
    ``pad_width`` wide (m, along tool x) close symmetrically about the tool centre point, on a
    line at ``yaw`` (rad) off the perpendicular to the object's axis, ``offset`` (m) along that
    axis from the object's middle (a slid grasp point).

    The object's footprint is taken as the capsule of its ``length`` × ``width`` (the shape the
    obstacles are fitted as; unknown length: a round object). At yaw 0 the extent is the width.
    Turned, the closing line crosses the capsule diagonally, and a pad's far edge meets the
    capsule further out still: the opening is twice the largest |tool y| the capsule reaches
    inside the band |tool x| ≤ ``pad_width`` / 2 — ``width / cos(yaw) + pad_width · tan(yaw)``
    while that point lies on the straight sides, less where it lies on a round end, more off the
    middle. On the trial seeds the fingers of 50° yaws, opened to the width + margin, landed on
    top of 60-70 mm tubers (90-100 mm across on that line) and the tuber slipped out (22 of 41
    such picks).
    """
    r = 0.5 * float(width)
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    h = max(0.0, 0.5 * float(length) - r) if length else 0.0  # half the straight part
    b = 0.5 * float(pad_width)
    o = abs(float(offset))
    if c < 1e-9:  # closing along the axis
        return 2.0 * (h + o + r)
    # A point at s along the axis (from the tool centre point; the segment spans o ± h) carries a
    # disc of radius r; inside the band it reaches y = s·sin + r while |s·cos| ≤ b, and
    # s·sin + sqrt(r² − (s·cos − b)²) beyond: rising up to s* = (b + r·sin)/cos (where the disc's
    # tangent meets the band's edge), falling after. The far side of the offset segment wins.
    s_best = min(max((b + r * s) / c, o - h), o + h)
    over = s_best * c - b
    if over >= r:  # the capsule does not reach the pads' band at all
        return 0.0
    reach = s_best * s + (r if over <= 0.0 else math.sqrt(r * r - over * over))
    return 2.0 * reach


def grasp_candidates(grasp: Grasp, *, approach_mode: ApproachMode = "top_down", approach_vector=None,
                     approach_tilt: float = 0.0, tilt_offsets=(), yaw_offsets=(), slide_offsets=(),
                     symmetric: bool = True, yawed_slide_max: float | None = None,
                     pad_width: float = 0.0) -> list[GraspCandidate]:
    """Candidate grasp poses: {nominal, flipped} × offsets, tier 0 = no offset.

    Angles in rad. ``tilt_offsets`` / ``yaw_offsets`` are extra angles (non-zero ones form tier 1,
    tilt first, then tier 2 for yaw); 0 is always included. ``slide_offsets`` (m along the
    object axis): each distance gives every candidate above again at the moved point, one tier
    per distance (nearest first, after tier 2); offsets beyond ``MAX_SLIDE_FRACTION`` of
    ``grasp.length`` from the middle, or any when the length is unknown, are left out.
    ``yawed_slide_max`` (m; None: no limit): yawed candidates slid farther are left out.
    ``pad_width`` (m): how wide the fingertips are, for each candidate's ``across``.
    """
    a0 = approach_direction(grasp, approach_mode, approach_vector, approach_tilt)
    base = grasp_frame(grasp.point, grasp.axis, a0)
    hinge = _tilt_axis(grasp.axis, a0)
    offsets = [(0.0, 0.0, 0)]
    offsets += [(float(t), 0.0, 1) for t in tilt_offsets if abs(float(t)) > 1e-12]
    offsets += [(0.0, float(y), 2) for y in yaw_offsets if abs(float(y)) > 1e-12]
    slides = slide_distances(slide_offsets, grasp.length)
    dist = sorted({round(abs(s), 9) for s in slides})
    points = [(0.0, 0)] + [(s, 3 + dist.index(round(abs(s), 9))) for s in slides]
    out: list[GraspCandidate] = []
    if not (np.isfinite(pad_width) and pad_width >= 0):
        raise InputError(f"pad_width must be >= 0 m, got {pad_width}")
    for slide, slide_tier in points:
        pose0 = base if not slide else pin.SE3(base.rotation, grasp.point + slide * grasp.axis)
        for tilt, yaw, tier in offsets:
            if yaw and yawed_slide_max is not None and abs(slide) > yawed_slide_max + 1e-12:
                continue
            across = (closing_extent(grasp.width, grasp.length, yaw, pad_width, slide)
                      if grasp.width is not None else None)  # the same for both flips and any tilt
            for flip in ((False, True) if symmetric else (False,)):
                R = pose0.rotation
                if tilt:
                    R = _rot(hinge, tilt) @ R
                turn = yaw + (math.pi if flip else 0.0)
                if turn:
                    R = R @ _rot([0.0, 0.0, 1.0], turn)  # about the tool's own z (approach)
                name = ("flip" if flip else "nominal")
                if tilt:
                    name += f"_tilt{math.degrees(tilt):+.0f}"
                if yaw:
                    name += f"_yaw{math.degrees(yaw):+.0f}"
                if slide:
                    name += f"_slide{slide * 1e3:+.0f}mm"
                out.append(GraspCandidate(name, pin.SE3(R, pose0.translation.copy()), flip, tilt, yaw,
                                          slide_tier or tier, slide, across))
    return out


def pregrasp_pose(grasp_pose: pin.SE3, distance: float) -> pin.SE3:
    """Pose ``distance`` metres back along the approach (−tool z) from the grasp."""
    return pin.SE3(grasp_pose.rotation, grasp_pose.translation - float(distance) * grasp_pose.rotation[:, 2])


def lift_pose(grasp_pose: pin.SE3, height: float) -> pin.SE3:
    """The grasp pose raised by ``height`` metres along world +z (orientation kept)."""
    return pin.SE3(grasp_pose.rotation, grasp_pose.translation + np.array([0.0, 0.0, float(height)]))


def retreat_pose(pose: pin.SE3, offset) -> pin.SE3:
    """``pose`` moved by the world-frame ``offset`` (m), orientation kept."""
    off = np.asarray(offset, dtype=float).reshape(3)
    if not np.all(np.isfinite(off)):
        raise InputError(f"retreat offset must be finite, got {off.tolist()}")
    return pin.SE3(pose.rotation, pose.translation + off)


def approach_distances(distance: float, min_distance: float, steps: int = 3) -> list[float]:
    """Distances to try, longest first: ``distance`` down to ``min_distance`` (MTC MoveRelative-like)."""
    distance, min_distance = float(distance), float(min_distance)
    if not (math.isfinite(distance) and distance > 0):
        raise InputError(f"approach distance must be a positive number of metres, got {distance}")
    if not (math.isfinite(min_distance) and 0 < min_distance <= distance):
        raise InputError(f"min approach distance must be in (0, approach distance], got {min_distance}")
    if min_distance == distance or steps <= 1:
        return [distance]
    return [float(d) for d in np.linspace(distance, min_distance, steps)]


@dataclass(frozen=True)
class PickPoses:
    """The key TCP poses of one pick (``world_T_tcp``)."""

    pregrasp: pin.SE3
    grasp: pin.SE3
    lift: pin.SE3
    retreat: pin.SE3 | None = None
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict[str, pin.SE3]:
        d = {"pregrasp": self.pregrasp, "grasp": self.grasp, "lift": self.lift}
        if self.retreat is not None:
            d["retreat"] = self.retreat
        return d


def pick_poses(candidate: GraspCandidate, approach_distance: float, lift_height: float,
               retreat=None) -> PickPoses:
    """Pre-grasp / grasp / lift (/ retreat = lift + ``retreat`` world offset) for a candidate."""
    g = candidate.pose
    lift = lift_pose(g, lift_height)
    return PickPoses(pregrasp_pose(g, approach_distance), g, lift,
                     None if retreat is None else retreat_pose(lift, retreat))
