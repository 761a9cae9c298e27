"""Singulation pushes: a tuber lying against another is pushed away from it, to be picked after
the camera looks again.

Two tubers lying side by side leave no room for a finger between them, so neither can be picked
(on trial seeds 0-39, 29 of the 38 tubers with no feasible pick had another tuber within 5 mm).
A person clears such a pair by rolling one away with a finger; this module plans that motion:

  approach  the gripper, open as far as it goes, closing axis across the tuber and tool z down,
            comes straight down (``push_approach``) until one fingertip sits in the V between the
            two tubers' tops, just clear of the tuber to push — as low as the neighbour lets it
  push      a straight horizontal TCP line of ``distance`` + the start clearance, away from the
            neighbour and across the tuber's axis: the fingertip presses on the tuber's flank
            above its axis and rolls / slides it away (``push``)
  retreat   straight back up (``push_retreat``)

Where the V leaves no room (two round tubers touching: a 15 mm fingertip fits only near their
tops), the tuber is pushed **along** its own axis instead, from its end (``PushConfig.along``):

  approach  closing axis along the tuber's axis, both fingers beyond its end, the front
            finger's outer face just off the end's cap, its lowest point at the ground margin
            or a fingertip's half height below the axis there, whichever is higher
  push      a straight horizontal TCP line along the axis, far enough that the part of the tuber
            that then sticks out past the neighbour's end carries a grasp point the planner's
            slide offsets reach from the detection's grasp point (:func:`along_distance`): the
            tuber slides lengthwise past its neighbour, which neither finger comes near
  retreat   straight back up

The gripper may touch the pushed tuber during the push and the retreat only; the approach keeps
the same clearance from it as from everything else. The tuber's body moved by ``distance`` must
keep ``sweep_clearance`` from every other body (the other tubers, the clutter, the crate) and its
grasp point must stay in the pick region, so that a push never shoves it into something else.

:meth:`sp_motion.sequence.SequencePlanner.plan` plans at most one push per sequence, after every
pick, for the first tuber it skipped that lies against another (``SequenceConfig.push``); the
scene has changed after it, so what follows is to look again and plan again (what the closed-loop
physics trials do). Frames: the robot base (world), metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
import pinocchio as pin
from pydantic import Field

from .config import ConfigModel, NonNegative, Positive
from .trajectory import Segment

#: Segment names of a push, in order (the transfer to it is a ``transfer``).
PUSH_SEGMENTS = ("push_approach", "push", "push_retreat")


class PushConfig(ConfigModel):
    """Parameters of a singulation push (see the module docstring).

    ``gap`` (m): the push moves the tuber until its body and the neighbour's would be this far
    apart (room for a finger and its opening margin; more than ``min_distance`` only for bodies
    that overlap), by at least ``min_distance`` and at most ``max_distance`` (m).
    ``touch_gap`` (m): a tuber whose nearest neighbour's body is closer than this is one a push
    can free (farther apart, what blocks its pick is something else).
    ``clearance`` (m): the fingertip's gap to the tuber's body before the push. The push is made
    where the fingertip gets lowest within ``span`` of the tuber's middle (a fraction of its
    half length plus half its radius: 1 reaches into the body's round caps; the middle first
    among equals). ``max_height`` (fraction of the
    body's radius): the fingertip's lowest point at most this far above the body's axis.
    ``min_depth`` (fraction of the tuber's seen half width): the fingertip's lowest point at
    least this far below the highest point seen of the tuber within ``pad`` (m) of the push
    along its axis (its depth points), so that the finger meets the tuber itself and not only
    its padded body: in the physics trials a fingertip 1-6 mm below the seen top moved nothing,
    18 mm below it the tuber rolled 2 cm.
    ``min_rise`` (fraction of the tuber's seen height above the soil): the fingertip's lowest
    point at least this high. Measured in the physics trials: a fingertip low on a flat
    tuber's flank, or at a tapered end, can slide under it and flip it up (seed 18: 47 mm),
    but keeping it above 0.55 of the height and within the middle half (``span`` 0.5) left
    almost no push possible (tuning seeds 0-119: 388 picked of 541 against 393 with the
    defaults); a pushed flat tuber also rolls part of the way back once the finger has gone.
    ``height_step`` (m): resolution of the search for the lowest fingertip height.
    ``approach`` (m): the straight line down starts this far above the push height.
    ``sweep_clearance`` (m): the pushed body's clearance from every other body where it ends;
    where the full distance would bring it closer, the longest push (in 1 cm steps down to
    ``min_distance``) that keeps it is made.
    ``along``: where no push across is possible, push the tuber along its axis from one end
    (see the module docstring), by :func:`along_distance` with ``along_clear`` (m: how far
    past the neighbour's body end the farthest slid grasp point must then lie; the fingertips
    are 17.6 mm wide along the axis: half of that and 6 mm), at most ``along_max_distance`` (m).
    """

    what = "push config"

    gap: Positive = 0.03
    min_distance: Positive = 0.03
    max_distance: Positive = 0.08
    touch_gap: NonNegative = 0.02
    clearance: NonNegative = 0.003
    max_height: Positive = 0.85
    height_step: Positive = 0.002
    approach: Positive = 0.08
    sweep_clearance: NonNegative = 0.01
    min_depth: NonNegative = 0.35
    min_rise: NonNegative = 0.0
    span: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0
    pad: Positive = 0.02
    along: bool = True
    along_clear: NonNegative = 0.015
    along_max_distance: Positive = 0.12


@dataclass(kw_only=True)
class PushPlan:
    """A planned push of tuber ``tuber`` (detection index) away from ``neighbour``: ``kind``
    ("across" its axis, or "along" it), the horizontal unit ``direction`` (world), the
    ``distance`` (m) the tuber is pushed, the TCP poses (world) where the push starts and ends,
    the fingertip's lowest point above the tuber's axis (m; at its end for "along"), and the
    times (s, in the sequence trajectory) it starts and ends, with its segments."""

    tuber: int
    neighbour: int
    direction: np.ndarray
    distance: float
    start: pin.SE3
    end: pin.SE3
    height_above_axis: float
    kind: str = "across"
    t_start: float = 0.0
    t_end: float = 0.0
    segments: list[Segment] = field(default_factory=list)


def body_distance(a, b) -> tuple[float, np.ndarray, np.ndarray]:
    """Distance (m; negative when they overlap) between two obstacles' bodies
    (:class:`perception.obstacles.Obstacle`) and their nearest (witness) points (world)."""
    import coal

    ga, Ma = a.geometry()
    gb, Mb = b.geometry()
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    d = coal.distance(ga, coal.Transform3s(Ma.rotation, Ma.translation),
                      gb, coal.Transform3s(Mb.rotation, Mb.translation), req, res)
    return float(d), np.asarray(res.getNearestPoint1()).copy(), np.asarray(res.getNearestPoint2()).copy()


def axis_points(target, neighbour) -> tuple[np.ndarray, np.ndarray]:
    """The nearest points (world) of the capsule ``target``'s axis segment and the neighbour's
    (its axis segment, or a hull's centroid). Not the bodies' nearest points: two touching
    tubers' padded bodies overlap, and for overlapping bodies those lie on the wrong sides."""
    import dataclasses

    thin = dataclasses.replace(target, radius=1e-6)
    if neighbour.shape == "capsule":
        _, p_t, p_n = body_distance(thin, dataclasses.replace(neighbour, radius=1e-6))
        return p_t, p_n
    c = np.asarray(neighbour.points, dtype=float).mean(axis=0)
    s = float(np.clip((c - target.centre) @ target.axis, -target.length / 2, target.length / 2))
    return target.centre + s * target.axis, c


def push_direction(target, p_target: np.ndarray, p_neighbour: np.ndarray) -> np.ndarray | None:
    """The horizontal unit vector across ``target``'s axis pointing away from the neighbour,
    given the nearest points of the two axes (:func:`axis_points`); None when the axis is
    (nearly) vertical."""
    a = horizontal_axis(target)
    if a is None:
        return None
    n = np.array([-a[1], a[0], 0.0])
    away = np.asarray(p_target) - np.asarray(p_neighbour)
    if abs(float(n @ away)) < 1e-9:  # the axes cross: from the centres
        away = target.centre - np.asarray(p_neighbour)
    return n if float(n @ away) >= 0 else -n


def push_rotation(target, direction: np.ndarray) -> np.ndarray:
    """Top-down tool rotation (world) for a push: tool z down, tool y (the closing axis) along
    ``direction``, tool x along the tuber's horizontal axis."""
    z = np.array([0.0, 0.0, -1.0])
    y = np.asarray(direction, dtype=float)
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


def axis_point(target, u: float) -> np.ndarray:
    """The point of the capsule ``target``'s axis ``u`` (m) from its centre along its axis."""
    return target.centre + float(u) * target.axis


def horizontal_axis(target) -> np.ndarray | None:
    """The unit horizontal direction (world) of the capsule ``target``'s axis; None when the
    axis is (nearly) vertical."""
    a = np.array([target.axis[0], target.axis[1], 0.0])
    n = float(np.linalg.norm(a))
    return a / n if n > 1e-6 else None


def body_reach(body, origin: np.ndarray, direction: np.ndarray) -> float:
    """How far (m) ``body`` (an obstacle: capsule or hull) reaches from ``origin`` along the
    horizontal unit ``direction``: the largest projection of a point of it."""
    v = np.asarray(direction, dtype=float)
    o = np.asarray(origin, dtype=float)
    if body.shape == "capsule":
        ends = [body.centre + s * 0.5 * body.length * body.axis for s in (-1.0, 1.0)]
        return max(float((e - o) @ v) for e in ends) + float(body.radius)
    return float(np.max((np.asarray(body.points, dtype=float) - o) @ v))


def along_distance(origin: np.ndarray, neighbour, direction: np.ndarray, slide_max: float, clear: float) -> float:
    """How far (m) to push a tuber along ``direction`` (its horizontal axis, one way) so that a
    grasp point ``slide_max`` (m, horizontally) that way from ``origin`` (world: where its slides
    start, its grasp point) lies ``clear`` (m) past the farthest point of ``neighbour``'s body
    that way; ≤ 0 when it already does."""
    return body_reach(neighbour, origin, direction) + float(clear) - float(slide_max)
