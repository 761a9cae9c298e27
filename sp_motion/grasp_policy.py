"""Per-shape-class grasp policy: how deep below the seen surface the fingers close, with what force.

Perception hands over the grasp point D on the tuber's visible top surface (seed 000). A
parallel gripper closing there pinches only the crown of the tuber; its pads must close around
the widest section, about half the tuber's height lower. The policy moves the tool centre point
(fingertip centre) down to ``height_fraction`` of the seen top's height above the soil (0.5: the
middle of a tuber lying on the soil), never so far that the fingertips come closer than
``tip_clearance`` to the soil (the pads reach ``finger_below_tcp`` past the tool centre point on
the Franka hand), nor so far that the palm (``palm_above_tcp`` above the tool centre point)
comes within ``palm_clearance`` of the seen top — the highest seen top within ``palm_reach``
along the tuber's axis when the depth image is given, as the palm spans ±3.2 cm along it and
the sequence planner slides the grasp point by 2-6 cm (the reach covers a 4 cm slide): a tuber
lying on another rises towards one end, and on trial seed 35 the palm came down on such a rise
7 mm above the top at the grasp point —; it may also set the gripper force per class. Where even a grasp at the
seen top leaves the palm too close, ``meta["palm_clear"]`` is False.
Lowering by a fraction of the measured width was tried first: a tuber resting on its bent back
is taller than it is wide. Values are data (YAML, ``GraspPolicy.from_yaml``) so trials and
sweeps can tune them.
"""

from __future__ import annotations

import copy
from typing import ClassVar

import numpy as np
from pydantic import Field

from .config import ConfigModel, Fraction, NonNegative
from .errors import InputError

SHAPE_CLASSES = ("A", "B", "C", "unclassified")
#: :meth:`GraspPolicy.top_near` needs at least this many seen points under the palm's reach.
MIN_TOP_POINTS = 30


class ClassGrasp(ConfigModel):
    """One class's grasp: ``height_fraction`` (tool centre point height above the soil, as a
    fraction of the seen top's), ``force`` (N per finger; None = the robot's / the trial's)."""

    what: ClassVar[str] = "class grasp"

    height_fraction: Fraction = 0.5
    force: NonNegative | None = None


def _default_classes() -> dict[str, ClassGrasp]:
    return {k: ClassGrasp() for k in SHAPE_CLASSES}


class GraspPolicy(ConfigModel):
    """Grasp policy per shape class (see the module docstring); lengths in metres."""

    what: ClassVar[str] = "grasp policy"

    classes: dict[str, ClassGrasp] = Field(default_factory=_default_classes)
    tip_clearance: NonNegative = 0.004
    finger_below_tcp: NonNegative = 0.009
    palm_above_tcp: NonNegative = 0.045
    palm_clearance: NonNegative = 0.015
    # ±3.2 cm of palm + a 4 cm slide. 10 cm (a 6 cm slide) was measured too: on trial seeds 0-39
    # 72.8 % against 73.8 %, collisions 3 -> 5 (shallower grasps where a tuber rises further off).
    palm_reach: NonNegative = 0.08

    def for_class(self, shape_class: str | None) -> ClassGrasp:
        return self.classes.get(shape_class or "unclassified") or self.classes.get("unclassified") or ClassGrasp()

    def depth(self, grasp, ground_z: float, top_near: float | None = None) -> float:
        """How far (m) below ``grasp.point`` (base frame, z up) the tool centre point goes;
        ``top_near`` (base z, m): the highest seen top under the palm's reach, if known."""
        c = self.for_class(grasp.shape_class)
        top = float(grasp.point[2]) - ground_z
        rise = max(0.0, float(top_near) - float(grasp.point[2])) if top_near is not None else 0.0
        room = min(top - self.tip_clearance - self.finger_below_tcp,
                   self.palm_above_tcp - self.palm_clearance - rise)
        return float(np.clip((1.0 - c.height_fraction) * top, 0.0, max(room, 0.0)))

    def top_near(self, grasp, points: np.ndarray) -> float | None:
        """The highest (97th percentile: the depth noise) of the seen ``points`` (N, 3 base
        frame, m) within ``palm_reach`` of ``grasp.point`` along its axis; None with fewer than
        ``MIN_TOP_POINTS`` there."""
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3:
            raise InputError(f"grasp policy: points must be (N, 3), got shape {P.shape}")
        s = (P - grasp.point) @ grasp.axis
        near = P[np.abs(s) <= self.palm_reach, 2]
        # fewer points than this and the 97th percentile is one flying pixel
        return float(np.percentile(near, 97)) if len(near) >= MIN_TOP_POINTS else None

    def apply(self, grasp, ground_z: float = 0.0, points: np.ndarray | None = None):
        """A copy of ``grasp`` (a base-frame :class:`sp_motion.grasp.Grasp`) with its point
        lowered by :meth:`depth` (``points``: the tuber's seen surface, base frame, for the palm's
        clearance); ``meta["grasp_depth"]`` (m), ``meta["top_near_m"]`` and
        ``meta["grasp_force"]`` record what was applied."""
        if grasp.frame != "base":
            return grasp
        g = copy.copy(grasp)
        top_near = self.top_near(grasp, points) if points is not None else None
        dz = self.depth(grasp, ground_z, top_near)
        g.point = grasp.point - np.array([0.0, 0.0, dz])
        g.meta = dict(grasp.meta)
        g.meta["grasp_depth"] = dz
        if top_near is not None:
            g.meta["top_near_m"] = top_near
            g.meta["palm_clear"] = bool(g.point[2] + self.palm_above_tcp - top_near >= self.palm_clearance - 1e-9)
        force = self.for_class(grasp.shape_class).force
        if force is not None:
            g.meta["grasp_force"] = float(force)
        return g

    def apply_to(self, result, ground_z: float = 0.0, depth: np.ndarray | None = None):
        """Apply to every accepted detection of a :class:`perception.detect.DetectionResult`
        (in place: each ``detection.grasp`` is replaced); ``depth``: the frame's depth image,
        whose points on each tuber keep the palm clear of it (camera with extrinsics only);
        returns ``result``."""
        from perception.obstacles import tuber_points

        use_depth = depth is not None and getattr(result.camera, "has_extrinsics", False)
        for det in result.detections:
            if det.grasp is not None:
                pts = tuber_points(det, result.camera, depth) if use_depth and det.grasp.frame == "base" else None
                det.grasp = self.apply(det.grasp, ground_z, pts)
        return result
