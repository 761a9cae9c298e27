"""Collision checks of a robot with itself, the ground and scene objects (coal via pinocchio).

Geometry: the robot's URDF collision model with every mesh replaced by its convex hull (coal's
GJK on convex shapes costs microseconds; mesh-mesh BVH distances cost ~100× more, and a hull is
conservative). Self-collision pairs: all pairs minus the SRDF's ``disable_collisions`` (adjacent /
never-colliding links) and pairs on the same joint. The ground is the half-space z ≤ ``ground_z``
(world = base frame), checked against every link not fixed to the base. The fingers may go as low
as the grasp needs: near the grasp (``fingers_in_soil=True``, used for the approach / grasp / lift
lines) they are checked against a second, deeper floor at ``ground_z − finger_soil_depth`` with
no margin; everywhere else (start, transfer) against the ground with the margin like every link.

Scene objects (other tubers, a bin) are added with :meth:`CollisionChecker.add_object` (or the
box/sphere/cylinder/convex helpers); ``allowed_links`` lets e.g. the fingers touch the tuber being
picked.
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from .errors import InputError
from .robot import Robot


@dataclass(frozen=True)
class Contact:
    """A pair closer than its margin: geometry names, and their distance (m, < 0 = penetration)."""

    first: str
    second: str
    distance: float

    def __str__(self) -> str:
        return f"{self.first} ↔ {self.second} ({self.distance * 1e3:+.1f} mm)"


def _convexify(gm: pin.GeometryModel) -> None:
    for go in gm.geometryObjects:
        g = go.geometry
        if isinstance(g, coal.BVHModelBase):
            g.buildConvexRepresentation(False)
            go.geometry = g.convex


class CollisionChecker:
    """Self / ground / scene collision checks for one robot.

    Args:
        margin: clearance (m) required between the robot and the ground / scene objects.
        self_margin: clearance (m) required between robot links (hulls are already conservative).
        ground_z: height of the soil plane in the base frame (None: no ground check).
        finger_soil_depth: how far (m) below ``ground_z`` the fingers may reach.
    """

    def __init__(self, robot: Robot, *, margin: float = 0.01, self_margin: float = 0.0,
                 ground_z: float | None = 0.0, finger_soil_depth: float = 0.05,
                 self_collision: bool = True):
        for name, v in (("margin", margin), ("self_margin", self_margin),
                        ("finger_soil_depth", finger_soil_depth)):
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"collision {name} must be a non-negative number of metres, got {v}")
        self.robot = robot
        self.margin, self.self_margin = float(margin), float(self_margin)
        self.finger_soil_depth = float(finger_soil_depth)
        gm = robot.collision_model.copy()
        _convexify(gm)
        self.geom_model = gm
        names = [go.name for go in gm.geometryObjects]
        frames = robot.model.frames
        link_of = [frames[go.parentFrame].name for go in gm.geometryObjects]
        self._link_of = link_of
        fingers = set(robot.gripper.finger_links)
        self._finger_geoms = [i for i, l in enumerate(link_of) if l in fingers]
        # geometries on the base (parent joint 0) never move: no ground or self checks needed
        self._moving = [i for i, go in enumerate(gm.geometryObjects) if go.parentJoint != 0]
        # a first joint turning about the vertical keeps its link's height: its geometry (often
        # modelled down to the mounting flange) is not checked against the ground
        self._height_fixed = [i for i in self._moving
                              if gm.geometryObjects[i].parentJoint == 1 and _first_joint_vertical(robot)]
        self._pair_margin: dict[tuple[int, int], float] = {}
        if self_collision:
            disabled = {frozenset(p) for p in robot.srdf_pairs}
            for i in range(len(names)):
                for j in range(i + 1, len(names)):
                    gi, gj = gm.geometryObjects[i], gm.geometryObjects[j]
                    if gi.parentJoint == gj.parentJoint:
                        continue
                    if frozenset((link_of[i], link_of[j])) in disabled or link_of[i] == link_of[j]:
                        continue
                    self._add_pair(i, j, self.self_margin)
        self._objects: dict[str, tuple[list[int], float]] = {}  # name -> (geom ids, margin)
        self.ground_z: float | None = None
        if ground_z is not None:
            self.set_ground(ground_z)
        self._rebuild()

    # --- scene --------------------------------------------------------------------------------
    def _add_pair(self, i: int, j: int, margin: float) -> None:
        self._pair_margin[(min(i, j), max(i, j))] = float(margin)

    def _rebuild(self) -> None:
        gm = self.geom_model
        gm.removeAllCollisionPairs()
        self._pairs = sorted(self._pair_margin)
        for i, j in self._pairs:
            gm.addCollisionPair(pin.CollisionPair(i, j))
        self.geom_data = pin.GeometryData(gm)
        self._data = self.robot.model.createData()
        for k, (i, j) in enumerate(self._pairs):
            m = self._pair_margin[(i, j)]
            self.geom_data.collisionRequests[k].security_margin = m
            self.geom_data.collisionRequests[k].enable_contact = False
        # finger-vs-ground pairs: "strict" (ground + margin) or "soil" (deeper floor, no margin)
        fingers = set(self._finger_geoms)
        ground = set(self._objects.get("ground", ([], 0))[0])
        floor = set(self._objects.get("soil_floor", ([], 0))[0])
        self._strict_pairs = [k for k, (i, j) in enumerate(self._pairs) if i in fingers and j in ground]
        self._soil_pairs = [k for k, (i, j) in enumerate(self._pairs) if i in fingers and j in floor]
        self._mode = None
        self._set_mode(False)

    def _set_mode(self, fingers_in_soil: bool) -> None:
        if self._mode is fingers_in_soil:
            return
        on, off = ((self._soil_pairs, self._strict_pairs) if fingers_in_soil
                   else (self._strict_pairs, self._soil_pairs))
        for k in on:
            self.geom_data.activateCollisionPair(k)
        for k in off:
            self.geom_data.deactivateCollisionPair(k)
        self._mode = fingers_in_soil

    def _add_static(self, name: str, geometry, placement: pin.SE3) -> int:
        go = pin.GeometryObject(name, 0, 0, placement, geometry)
        return self.geom_model.addGeometryObject(go)

    def set_ground(self, z: float) -> None:
        """(Re)place the soil plane at height ``z`` (m, base frame)."""
        z = float(z)
        if not np.isfinite(z):
            raise InputError(f"ground height must be finite, got {z}")
        self.remove_object("ground")
        self.remove_object("soil_floor")
        up = np.array([0.0, 0.0, 1.0])
        g = self._add_static("ground", coal.Halfspace(up, z), pin.SE3.Identity())
        for i in self._moving:
            if i not in self._height_fixed:
                self._add_pair(i, g, self.margin)
        self._objects["ground"] = ([g], self.margin)
        if self._finger_geoms:
            f = self._add_static("soil_floor", coal.Halfspace(up, z - self.finger_soil_depth),
                                 pin.SE3.Identity())
            for i in self._finger_geoms:
                self._add_pair(i, f, 0.0)
            self._objects["soil_floor"] = ([f], 0.0)
        self.ground_z = z
        self._rebuild()

    def add_object(self, name: str, geometry: coal.CollisionGeometry, placement: pin.SE3 | None = None,
                   *, margin: float | None = None, allowed_links=()) -> None:
        """Add a static scene object (coal geometry at ``placement`` = ``world_T_object``).

        Every robot link except ``allowed_links`` (link names) is checked against it with
        ``margin`` (default: the checker's margin). Replaces an object of the same name.
        """
        if not name or name in ("ground", "soil_floor"):
            raise InputError(f"invalid scene object name {name!r}")
        self.remove_object(name)
        m = self.margin if margin is None else float(margin)
        allowed = set(allowed_links)
        unknown = allowed - set(self._link_of)
        if unknown:
            raise InputError(f"allowed_links {sorted(unknown)} are not links with collision geometry")
        gid = self._add_static(name, geometry, pin.SE3.Identity() if placement is None else placement)
        for i in self._moving:
            if self._link_of[i] not in allowed:
                self._add_pair(i, gid, m)
        self._objects[name] = ([gid], m)
        self._rebuild()

    def add_box(self, name: str, size, placement: pin.SE3 | None = None, **kw) -> None:
        """Box of full extents ``size`` (m), centred at ``placement``."""
        sx, sy, sz = np.asarray(size, dtype=float).reshape(3)
        self.add_object(name, coal.Box(sx, sy, sz), placement, **kw)

    def add_sphere(self, name: str, radius: float, center, **kw) -> None:
        self.add_object(name, coal.Sphere(float(radius)),
                        pin.SE3(np.eye(3), np.asarray(center, dtype=float).reshape(3)), **kw)

    def add_cylinder(self, name: str, radius: float, length: float, placement: pin.SE3, **kw) -> None:
        """Cylinder along the placement's z axis."""
        self.add_object(name, coal.Cylinder(float(radius), float(length)), placement, **kw)

    def add_convex(self, name: str, points, **kw) -> None:
        """Convex hull of ``points`` (N, 3) in the base frame (e.g. a tuber mesh's vertices)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(pts) < 4:
            raise InputError("a convex scene object needs at least 4 points")
        vec = coal.StdVec_Vec3s()
        for p in pts:
            vec.append(p)
        hull = coal.Convex.convexHull(vec, False, "")
        self.add_object(name, hull, None, **kw)

    def remove_object(self, name: str) -> None:
        """Remove a scene object (no-op if absent). Its geometry slot is kept but unpaired."""
        if name not in self._objects:
            return
        ids, _ = self._objects.pop(name)
        for key in [k for k in self._pair_margin if k[0] in ids or k[1] in ids]:
            del self._pair_margin[key]
        self._rebuild()

    @property
    def objects(self) -> list[str]:
        return list(self._objects)

    @property
    def n_pairs(self) -> int:
        return len(self._pairs)

    # --- queries --------------------------------------------------------------------------------
    def in_collision(self, q, fingers_in_soil: bool = False) -> bool:
        """True if any checked pair is closer than its margin at ``q`` (stops at the first).

        ``fingers_in_soil``: let the fingers reach ``finger_soil_depth`` below the ground
        (near the grasp)."""
        self._set_mode(fingers_in_soil)
        return bool(pin.computeCollisions(self.robot.model, self._data, self.geom_model,
                                          self.geom_data, np.asarray(q, dtype=float), True))

    def contacts(self, q, fingers_in_soil: bool = False) -> list[Contact]:
        """Every checked pair closer than its margin at ``q``, with its distance."""
        self._set_mode(fingers_in_soil)
        pin.computeDistances(self.robot.model, self._data, self.geom_model, self.geom_data,
                             np.asarray(q, dtype=float))
        out = []
        names = [go.name for go in self.geom_model.geometryObjects]
        active = self.geom_data.activeCollisionPairs
        for k, (i, j) in enumerate(self._pairs):
            if not active[k]:
                continue
            d = self.geom_data.distanceResults[k].min_distance
            if d < self._pair_margin[(i, j)]:
                out.append(Contact(names[i], names[j], float(d)))
        return sorted(out, key=lambda c: c.distance)

    def min_distance(self, q, fingers_in_soil: bool = False) -> Contact:
        """The closest checked pair at ``q``."""
        self._set_mode(fingers_in_soil)
        pin.computeDistances(self.robot.model, self._data, self.geom_model, self.geom_data,
                             np.asarray(q, dtype=float))
        active = self.geom_data.activeCollisionPairs
        d = [r.min_distance if active[k] else np.inf
             for k, r in enumerate(self.geom_data.distanceResults)]
        k = int(np.argmin(d))
        i, j = self._pairs[k]
        gos = self.geom_model.geometryObjects
        return Contact(gos[i].name, gos[j].name, float(d[k]))

    def first_collision(self, qs, fingers_in_soil: bool = False) -> tuple[int, list[Contact]] | None:
        """First configuration of ``qs`` (N, nq) in collision and its contacts, or None."""
        for k, q in enumerate(np.asarray(qs, dtype=float).reshape(-1, self.robot.nq)):
            if self.in_collision(q, fingers_in_soil):
                return k, self.contacts(q, fingers_in_soil)
        return None


def _first_joint_vertical(robot: Robot) -> bool:
    """Whether joint 1 is a revolute joint about the world z axis (its link height is constant)."""
    model = robot.model
    j = model.joints[1]
    if not j.shortname().startswith("JointModelR"):
        return False
    data = model.createData()
    pin.computeJointJacobians(model, data, robot.q_home)
    axis_world = pin.getJointJacobian(model, data, 1, pin.ReferenceFrame.WORLD)[3:, 0]
    through_origin = np.linalg.norm(data.oMi[1].translation[:2]) < 1e-9
    return abs(abs(axis_world[2]) - 1.0) < 1e-9 and through_origin


def interpolate_joint_path(q0, q1, max_step: float = 0.1) -> np.ndarray:
    """Configurations on the joint-space segment q0 → q1, at most ``max_step`` rad apart (ends
    included) — what a joint-space transfer must be checked at."""
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    n = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / max_step)))
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    return q0 + s * (q1 - q0)
