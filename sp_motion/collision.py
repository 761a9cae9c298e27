"""Collision checks of a robot with itself, the ground and scene objects (coal via pinocchio).

Geometry (``geometry="hull"``, the default): every collision mesh of the robot's URDF is
replaced by its true convex hull (``coal.Convex.convexHull``, qhull). A hull contains its mesh,
so a hull that keeps its distance keeps the mesh's distance too: the check is conservative
(it may refuse a posture the exact meshes allow, never the other way round). Primitive shapes
(boxes, spheres, cylinders) are used as they are. ``geometry="mesh"`` checks the meshes
themselves (coal BVH): exact, but 35–80× slower per query (``benchmarks/collision_speed.py``:
FR3 85 µs vs 2.9 ms for all 67 pairs, UR5 67 µs vs 5.3 ms for its 39), so no pair uses it by
default.
(coal's ``BVHModel.buildConvexRepresentation`` is *not* a hull — it keeps the non-convex vertex
set, and GJK's hill-climbing support search over it misses penetrations and depends on the
previous query's warm start; that was the cause of both wrong and history-dependent answers.)

Self-collision pairs: all pairs minus the SRDF's ``disable_collisions`` (adjacent /
never-colliding links) and pairs on the same joint. The ground is the half-space z ≤ ``ground_z``
(world = base frame), checked against every link not fixed to the base. The fingers may go as low
as the grasp needs: near the grasp (``fingers_in_soil=True``, used for the approach / grasp / lift
lines) they are checked against a second, deeper floor at ``ground_z − finger_soil_depth`` with
no margin; everywhere else (start, transfer) against the ground with the margin like every link.

Motions (:meth:`CollisionChecker.check_motion`) are checked continuously, not at samples. The
guarantee: a point of link ``i`` at distance at most ``R[j, i]`` from joint ``j``'s axis
moves at most ``R[j, i] · |Δq_j|`` when joint ``j`` turns by ``Δq_j``; so along any joint path
whose per-joint travel is at most ``Δ``, the distance of a pair (i, k) changes by at most
``W_ik · Δ`` (``W`` sums those lever arms over the joints that move one link relative to the
other; shared joints move both rigidly). A stretch between two checked configurations a, b is
accepted for a pair only if ``(d_a − m) + (d_b − m) ≥ W · Δ_ab`` (d the hull distance, m the
pair's margin): then the distance stays ≥ m everywhere between them. Stretches that do not
pass are bisected (adaptive conservative advancement); a pair that cannot be proven clear by
the time the stretch is shorter than ``resolution`` rad counts as a collision. ``R`` is a
configuration-independent bound: the sum of the joint-to-joint offsets down the chain plus the
farthest point of the link's geometry from its own joint.

Scene objects (other tubers, a bin) are added with :meth:`CollisionChecker.add_object` (or the
box/sphere/cylinder/convex helpers); ``allowed_links`` lets e.g. the fingers touch the tuber being
picked. Every query computes from the configuration alone (each pair's GJK restarts from one
fixed guess, never the previous run's), so the same query gives bit-identical answers whatever
came before.

Speed (a pick-and-place sequence makes thousands of queries and a few scene changes per pick):
a broad phase (a bounding sphere per moving geometry against each object's world AABB or the
soil plane) gives far pairs a lower bound of their distance instead of a GJK run, every pair
within its margin plus :data:`BROAD_PHASE_GAP` gets its exact distance, and a motion check
computes only the pairs not yet proven on each stretch; the answers (clear or not, where, which
contacts) are those of computing every pair exactly. A scene change builds pinocchio's collision
data anew only for a new slot, a new shape or a pair it does not hold; otherwise only the pair
tables change.
"""

from __future__ import annotations

import bisect
import contextlib
import threading
from collections import OrderedDict
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from .errors import InputError
from .robot import Robot

#: Collision geometry kinds (see the module docstring).
GEOMETRY_KINDS = ("hull", "mesh")


@dataclass(frozen=True)
class Contact:
    """A pair closer than its margin: geometry names, their links (or scene object names), and
    their distance (m, < 0 = penetration)."""

    first: str
    second: str
    distance: float
    first_link: str = ""
    second_link: str = ""

    def __str__(self) -> str:
        return f"{self.first} ↔ {self.second} ({self.distance * 1e3:+.1f} mm)"

    @property
    def links(self) -> str:
        """``"link_a ↔ link_b"`` (scene objects by their name)."""
        return f"{self.first_link or self.first} ↔ {self.second_link or self.second}"


@dataclass(frozen=True)
class MotionCollision:
    """Where a checked motion is (or cannot be proven not to be) closer than a margin: the path
    parameter ``s`` in [0, 1] (fraction of the motion), the configuration ``q`` and its
    ``contacts`` (the pairs within their margin there, or those that reach it within
    ``resolution`` of ``q``)."""

    s: float
    q: np.ndarray
    contacts: list[Contact]

    def __str__(self) -> str:
        worst = self.contacts[0] if self.contacts else "within the margin"
        return f"at {self.s * 100:.0f} % of the motion: {worst}"


def _vertices(g) -> np.ndarray | None:
    """Vertices (N, 3) of a mesh or convex geometry in its own frame, else None."""
    if isinstance(g, coal.BVHModelBase):
        return np.asarray(g.vertices(), dtype=float).reshape(-1, 3)
    if isinstance(g, coal.ConvexBase):
        return np.asarray(g.points(), dtype=float).reshape(-1, 3)
    return None


def _bounding_sphere(g) -> tuple[np.ndarray, float]:
    """(centre in the geometry's frame, radius) of a sphere holding geometry ``g``; an infinite
    radius for a shape it does not know (never skipped by a broad phase)."""
    v = _vertices(g)
    if v is not None and len(v):
        c = 0.5 * (v.min(axis=0) + v.max(axis=0))
        return c, float(np.max(np.linalg.norm(v - c, axis=1)))
    if isinstance(g, coal.Sphere):
        return np.zeros(3), float(g.radius)
    if isinstance(g, coal.Box):
        return np.zeros(3), float(np.linalg.norm(g.halfSide))
    if isinstance(g, coal.Capsule):
        return np.zeros(3), float(g.radius + g.halfLength)
    if isinstance(g, coal.Cylinder):
        return np.zeros(3), float(np.hypot(g.radius, g.halfLength))
    return np.zeros(3), np.inf


#: Hulls built by :func:`convex_hull`, by their points (most recently used last): a pick sequence
#: asks for the same tuber's hull several times (on the bed, carried, placed, put back), ~1 ms
#: of qhull each.
_HULLS: OrderedDict[bytes, coal.ConvexBase] = OrderedDict()
_HULL_CACHE_SIZE = 256
_HULLS_LOCK = threading.Lock()


def convex_hull(points) -> coal.ConvexBase:
    """The true convex hull of ``points`` (N ≥ 4, 3) as a coal convex (qhull through coal).
    The same points give the same object (cached): treat it as read-only."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) < 4 or not np.all(np.isfinite(pts)):
        raise InputError("a convex hull needs at least 4 finite points")
    key = np.ascontiguousarray(pts).tobytes()
    with _HULLS_LOCK:  # (planners run in threads: see sp_motion.plan.plan_pick)
        hull = _HULLS.get(key)
        if hull is not None:
            _HULLS.move_to_end(key)
            return hull
    vec = coal.StdVec_Vec3s()
    for p in pts:
        vec.append(p)
    try:
        hull = coal.Convex.convexHull(vec, False, "")
    except Exception as exc:  # qhull refuses flat / degenerate sets
        raise InputError(f"cannot build a convex hull of {len(pts)} points: {exc}") from None
    with _HULLS_LOCK:
        _HULLS[key] = hull
        while len(_HULLS) > _HULL_CACHE_SIZE:
            _HULLS.popitem(last=False)
    return hull


def _prepare_geometry(gm: pin.GeometryModel, kind: str) -> None:
    """Replace each mesh by its hull (``hull``) or keep it as a BVH (``mesh``); merge capsules."""
    for go in gm.geometryObjects:
        g = go.geometry
        if isinstance(g, coal.BVHModelBase) and kind == "hull":
            go.geometry = convex_hull(_vertices(g))
    _merge_capsules(gm)


def _merge_capsules(gm: pin.GeometryModel) -> None:
    """A cylinder capped by two spheres of its radius at its end centres (how the Panda's
    collision URDF writes capsules) is exactly a capsule: one coal.Capsule instead of three
    shapes, so 9× fewer pairs between two such links and a cheaper distance."""
    gos = list(gm.geometryObjects)
    remove: list[str] = []
    for go in gos:
        c = go.geometry
        if not isinstance(c, coal.Cylinder):
            continue
        ends = [go.placement.act(np.array([0.0, 0.0, z])) for z in (c.halfLength, -c.halfLength)]
        caps = []
        for end in ends:
            for other in gos:
                g = other.geometry
                if (isinstance(g, coal.Sphere) and other.parentFrame == go.parentFrame
                        and other.parentJoint == go.parentJoint and other.name not in remove
                        and other.name not in caps and abs(g.radius - c.radius) < 1e-9
                        and np.linalg.norm(other.placement.translation - end) < 1e-9):
                    caps.append(other.name)
                    break
        if len(caps) == 2:
            go.geometry = coal.Capsule(c.radius, 2.0 * c.halfLength)
            remove += caps
    for name in remove:
        gm.removeGeometryObject(name)


def _geometry_radius(go: pin.GeometryObject) -> float:
    """Farthest point (m) of a geometry from its parent joint's origin."""
    g = go.geometry
    v = _vertices(g)
    M = go.placement
    if v is not None and len(v):
        return float(np.max(np.linalg.norm(v @ M.rotation.T + M.translation, axis=1)))
    g.computeLocalAABB()
    return float(np.linalg.norm(M.act(np.asarray(g.aabb_center, dtype=float))) + g.aabb_radius)


def lever_arms(robot: Robot, gm: pin.GeometryModel) -> np.ndarray:
    """``R`` (nq, n_geoms): bound on the distance (m) of any point of each geometry from each
    joint's axis, valid in every configuration (0 for joints that do not move it). For a
    prismatic joint the entry is 1 (its points move exactly as far as the joint)."""
    model = robot.model
    R = np.zeros((model.nv, len(gm.geometryObjects)))
    prismatic = [model.joints[j].shortname().startswith("JointModelP") for j in range(model.njoints)]
    hop = np.zeros(model.njoints)  # offset from the parent joint's origin to this joint's origin
    for j in range(1, model.njoints):
        hop[j] = np.linalg.norm(model.jointPlacements[j].translation)
        if prismatic[j]:
            k = j - 1
            hop[j] += max(abs(robot.limits.q_min[k]), abs(robot.limits.q_max[k]))
    for i, go in enumerate(gm.geometryObjects):
        if go.parentJoint == 0:
            continue
        chain = [j for j in model.supports[go.parentJoint] if j != 0]
        r = _geometry_radius(go)
        for a, j in enumerate(chain):
            R[model.joints[j].idx_v, i] = 1.0 if prismatic[j] else r + float(sum(hop[k] for k in chain[a + 1:]))
    return R


def _lever_of(robot: Robot, go: pin.GeometryObject) -> np.ndarray:
    """Lever arms (nv,) of one geometry object (see :func:`lever_arms`)."""
    gm = pin.GeometryModel()
    gm.addGeometryObject(go)
    return lever_arms(robot, gm)[:, 0]


#: Subtracted from every computed distance (m): GJK / EPA stop at ~1e-6 m; this keeps the
#: certificate of :meth:`CollisionChecker.check_motion` on the safe side of their tolerance.
DISTANCE_TOL = 1e-5
_GUESS = np.array([1.0, 0.0, 0.0])  # GJK's start: coal's default guess, every query
_HINT = np.zeros(2, dtype=np.int32)  # support search starts at vertex 0 of both shapes
#: Default resolution (rad, largest joint travel) below which an unproven stretch is a collision.
RESOLUTION = 1e-4
#: Broad phase (:meth:`CollisionChecker._bounds`): a pair whose bounding volumes (a sphere per
#: moving geometry, a world AABB per static object, the plane itself for a half-space) are
#: farther apart than its margin plus this (m) is not handed to GJK; the volumes' gap, a lower
#: bound of its distance, stands in for it. Most of the ~370 pairs of a cluttered bed are that far
#: at any configuration (typically < 20 are near), and GJK plus its per-pair guess reset cost
#: ~0.7 µs a pair from Python. A lower bound in place of the distance only makes a motion
#: certificate harder to pass, never easier; and since a far pair is at least this much clear of
#: its margin, it is proven along any stretch whose swept bound is below twice this, long before
#: the resolution: decisions and the contacts reported stay those of the exact distances.
BROAD_PHASE_GAP = 0.02
_FEW_PAIRS = 24  # a motion check's narrowed-down query up to this many pairs: all exact


class CollisionChecker:
    """Self / ground / scene collision checks for one robot.

    Args:
        margin: clearance (m) required between the robot and the ground / scene objects.
        self_margin: clearance (m) required between robot links (hulls are already conservative).
        ground_z: height of the soil plane in the base frame (None: no ground check).
        finger_soil_depth: how far (m) below ``ground_z`` the fingers may reach.
        geometry: "hull" (convex hulls of the meshes, default) or "mesh" (the meshes, BVH).
    """

    def __init__(self, robot: Robot, *, margin: float = 0.01, self_margin: float = 0.0,
                 ground_z: float | None = 0.0, finger_soil_depth: float = 0.05,
                 self_collision: bool = True, geometry: str = "hull"):
        for name, v in (("margin", margin), ("self_margin", self_margin),
                        ("finger_soil_depth", finger_soil_depth)):
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"collision {name} must be a non-negative number of metres, got {v}")
        if geometry not in GEOMETRY_KINDS:
            raise InputError(f"collision geometry must be one of {', '.join(GEOMETRY_KINDS)}, got {geometry!r}")
        self.robot = robot
        self.geometry = geometry
        self.margin, self.self_margin = float(margin), float(self_margin)
        self.finger_soil_depth = float(finger_soil_depth)
        gm = robot.collision_model.copy()
        _prepare_geometry(gm, geometry)
        self.geom_model = gm
        names = [go.name for go in gm.geometryObjects]
        frames = robot.model.frames
        link_of = [frames[go.parentFrame].name for go in gm.geometryObjects]
        self._link_of = link_of
        self._lever = lever_arms(robot, gm)  # (nv, robot geometries); scene objects append zeros
        fingers = set(robot.gripper.finger_links)
        self._finger_geoms = [i for i, link in enumerate(link_of) if link in fingers]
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
        self._attached: dict[str, tuple[int, float]] = {}  # name -> (geom id, ground margin)
        self._attached_object_margin: dict[str, float | None] = {}
        self._lever_cache: dict[int, np.ndarray] = {}  # geom id -> its lever arms (nv,)
        self._slot_info: dict[int, tuple] = {}  # geom id -> _describe_slot (dropped when the slot changes)
        self._tcp_T: dict[int, pin.SE3] | None = None  # see _tcp_rigid
        self.geom_data = None  # pinocchio's collision data (see _new_collision_data)
        self._structural = True  # a slot was added or given another geometry since it was built
        self._pair_index: dict[tuple[int, int], int] = {}
        self._data = None
        self._chain_cache: dict[int, np.ndarray] = {}  # joint -> mask of the joints moving it
        self._defer, self._dirty = 0, False  # see batch()
        self._sphere_cache: dict[int, tuple] = {}  # id(geometry) -> (geometry, centre, radius)
        self._aabb_cache: dict[int, tuple] = {}  # id(geometry) -> (geometry, placement, world AABB)
        self.ground_z: float | None = None
        if ground_z is not None:
            self.set_ground(ground_z)
        self._rebuild()

    # --- scene --------------------------------------------------------------------------------
    def _add_pair(self, i: int, j: int, margin: float) -> None:
        self._pair_margin[(min(i, j), max(i, j))] = float(margin)

    @contextlib.contextmanager
    def batch(self):
        """Group scene changes (add / remove / attach / detach): the collision data is rebuilt
        once at the end instead of after each (~1 ms each)."""
        self._defer += 1
        try:
            yield self
        finally:
            self._defer -= 1
            if self._defer == 0 and self._dirty:
                self._rebuild()

    def _rebuild(self) -> None:
        """The pair tables after a scene change (a pick sequence makes ~6 per pick).

        pinocchio's collision data (one GJK functor per pair, holding pointers to the two
        geometries) is built anew only when it must be: a new geometry slot, a slot given a
        different geometry, or a pair it does not hold. Otherwise (an object re-added with the
        same shape, elsewhere or with other allowed links; one removed; a detach) only the
        tables over its pairs change: which pairs are live, their margins, the soil-mode masks,
        the lever-arm weights and the broad phase (~0.15 ms instead of ~0.6 ms). A pair that is
        not live is never computed and reads +inf, exactly like an absent one."""
        if self._defer:
            self._dirty = True
            return
        self._dirty = False
        if (self._structural or self.geom_data is None
                or any(p not in self._pair_index for p in self._pair_margin)):
            self._new_collision_data()
        pairs = self._pairs
        m = np.array([self._pair_margin.get(p, np.nan) for p in pairs], dtype=float).reshape(-1)
        live = ~np.isnan(m)
        m[~live] = 0.0
        self._pair_margins = m
        self._live = live
        ij = self._pair_ij
        # finger-vs-ground pairs: "strict" (ground + margin) or "soil" (deeper floor, no margin)
        n_geoms = len(self.geom_model.geometryObjects)

        def member(ids) -> np.ndarray:
            m = np.zeros(n_geoms, dtype=bool)
            m[list(ids)] = True
            return m

        fingers = member(set(self._finger_geoms) | self._attached_ids())
        ground = member(self._objects.get("ground", ([], 0))[0])
        floor = member(self._objects.get("soil_floor", ([], 0))[0])
        i, j = ij[:, 0], ij[:, 1]

        def between(a: np.ndarray, b: np.ndarray) -> list[int]:
            return np.flatnonzero(((a[i] & b[j]) | (a[j] & b[i])) & live).tolist()

        self._strict_pairs = between(fingers, ground)
        self._soil_pairs = between(fingers, floor)
        self._pair_weights = self._weights()
        self._active_mask = {}
        for soil in (False, True):
            mask = live.copy()
            mask[self._soil_pairs if not soil else self._strict_pairs] = False
            self._active_mask[soil] = mask
        self._active_list = {soil: m.tolist() for soil, m in self._active_mask.items()}
        self._recent: dict = {}  # (q bytes, mode) -> distances of every pair (see _distances)
        self._recent_bounds: dict = {}  # the same for _bounds
        self._tcp_pairs = None  # see tcp_contacts
        self._broad = None  # see _broad_table
        self._mode = None
        self._set_mode(False)

    def _new_collision_data(self) -> None:
        """pinocchio's pairs and collision data: the live pairs and every pair a moving geometry
        (a link, a carried object) could form with a scene object, so that re-adding an object
        with other allowed links or margins needs no new data."""
        gm = self.geom_model
        objects = sorted({j for ids, _ in self._objects.values() for j in ids})
        movers = list(self._moving) + [i for i, _ in self._attached.values()]
        extra = {(min(a, b), max(a, b)) for a in movers for b in objects if a != b}
        ij = np.array(sorted(set(self._pair_margin) | extra), dtype=int).reshape(-1, 2)
        self._pair_ij = ij
        self._pairs = list(map(tuple, ij.tolist()))
        self._pair_index = {p: k for k, p in enumerate(self._pairs)}
        # one call instead of one per pair; pinocchio lists an upper-triangular map row by row,
        # i.e. in the same (i, j) order as self._pairs (checked below)
        n_geoms = len(gm.geometryObjects)
        pair_map = np.zeros((n_geoms, n_geoms), dtype=bool)
        pair_map[ij[:, 0], ij[:, 1]] = True
        gm.setCollisionPairs(pair_map, True)
        if gm.collisionPairs and (len(gm.collisionPairs) != len(self._pairs)
                                  or (gm.collisionPairs[0].first, gm.collisionPairs[0].second) != self._pairs[0]
                                  or (gm.collisionPairs[-1].first, gm.collisionPairs[-1].second) != self._pairs[-1]):
            raise RuntimeError("pinocchio's collision pair order differs from the checker's")  # pragma: no cover
        self.geom_data = pin.GeometryData(gm)
        if self._data is None:
            self._data = self.robot.model.createData()
        # (only distances are computed, pair by pair: pinocchio's activation flags and the
        # collision requests are never read)
        # coal's GJK starts from the support vertex where the pair's previous run ended (its
        # solver keeps it even under DefaultGuess), and pinocchio writes each result's guess back
        # into the request: answers then differ by up to GJK's tolerance (observed 0.9 µm) with
        # what was asked before. So each query restarts every pair it computes from one fixed
        # guess (_reset_guess; the requests are switched to the cached guess there, as needed).
        self._dist_requests = self.geom_data.distanceRequests  # (indexing gives the element itself)
        self._guess_mode_set = [False] * len(ij)
        self._structural = False

    def _reset_guess(self, k: int) -> None:
        """Restart pair ``k``'s GJK from the fixed guess (see _rebuild)."""
        r = self._dist_requests[k]
        if not self._guess_mode_set[k]:
            r.gjk_initial_guess = coal.GJKInitialGuess.CachedGuess
            self._guess_mode_set[k] = True
        r.cached_gjk_guess = _GUESS
        r.cached_support_func_guess = _HINT

    def _weights(self) -> np.ndarray:
        """``W`` (n_pairs, nv): the pair's distance changes by at most ``W · |Δq|`` (see the
        module docstring); joints that carry both geometries do not change it."""
        model, gos = self.robot.model, self.geom_model.geometryObjects
        nv, n_robot = model.nv, self._lever.shape[1]
        lever = np.zeros((nv, len(gos)))
        lever[:, :n_robot] = self._lever
        for i, _ in self._attached.values():  # carried objects: lever arms of their own geometry
            if i not in self._lever_cache:
                self._lever_cache[i] = _lever_of(self.robot, gos[i])
            lever[:, i] = self._lever_cache[i]
        if not self._pairs:
            return np.zeros((0, nv))
        moved_by = np.array([self._moved_by(g) for g in range(len(gos))])  # the joints (v index) moving each
        i, j = self._pair_ij[:, 0], self._pair_ij[:, 1]
        shared = moved_by[i] & moved_by[j]
        return np.where(shared, 0.0, lever[:, i].T + lever[:, j].T)

    def _moved_by(self, g: int) -> np.ndarray:
        """Mask (nv,) of the joints that move geometry ``g`` (cached per slot; see _add_geometry)."""
        info = self._slot_info.get(g)
        if info is None:
            info = self._slot_info[g] = self._describe_slot(g)
        return info[0]

    def _describe_slot(self, g: int) -> tuple:
        """(mask of the joints moving it, broad-phase kind, parameters) of geometry slot ``g``:
        "sphere" (centre in its joint's frame, radius), "box" (world AABB lo, hi), "plane"
        (world normal, offset: points x with n·x ≤ d), or "none" (never bounded)."""
        model = self.robot.model
        go = self.geom_model.geometryObjects[g]
        nv = model.nv
        row = self._chain_cache.get(go.parentJoint)
        if row is None:
            row = np.zeros(nv, dtype=bool)
            for j in model.supports[go.parentJoint]:
                if j != 0:
                    row[model.joints[j].idx_v] = True
            self._chain_cache[go.parentJoint] = row
        if go.parentJoint != 0:
            c, r = self._sphere(go.geometry)
            if np.isfinite(r):
                return row, "sphere", (int(go.parentJoint), go.placement.act(c), float(r))
            return row, "none", ()
        if isinstance(go.geometry, coal.Halfspace):
            M = go.placement
            nw = M.rotation @ np.asarray(go.geometry.n, dtype=float)
            return row, "plane", (nw, float(go.geometry.d) + float(nw @ M.translation))
        box = self._world_aabb(go)
        return (row, "box", box) if box is not None else (row, "none", ())

    def _set_mode(self, fingers_in_soil: bool) -> None:
        """Which finger-vs-ground pairs count (see _active_mask): the strict ground or the soil
        floor."""
        self._mode = fingers_in_soil

    def _add_static(self, name: str, geometry, placement: pin.SE3) -> int:
        return self._add_geometry(name, geometry, 0, 0, placement)

    def _add_geometry(self, name: str, geometry, joint: int, frame: int, placement: pin.SE3) -> int:
        """Add a geometry, or reuse the slot a removed one of the same name left (a pick
        sequence adds and removes the same objects over and over: the model must not grow)."""
        gm = self.geom_model
        if gm.existGeometryName(name):
            i = gm.getGeometryId(name)
            if any(i in ids for ids, _ in self._objects.values()) or i in self._attached_ids():
                raise InputError(f"a collision object named {name!r} already exists")
            go = gm.geometryObjects[i]
            old = go.geometry
            # the same shape again (a tuber re-added, a body moved): keep the object the
            # collision data points to; only a different shape or joint needs new data
            same = type(old) is type(geometry) and int(go.parentJoint) == int(joint)
            if same:  # (coal's == also compares the cached local AABBs: have both computed)
                old.computeLocalAABB()
                geometry.computeLocalAABB()
                same = bool(old == geometry)
            if not same:
                go.geometry = geometry
                self._structural = True
            go.parentJoint, go.parentFrame, go.placement = joint, frame, placement
            self._lever_cache.pop(i, None)
            self._slot_info.pop(i, None)
            return i
        i = gm.addGeometryObject(pin.GeometryObject(name, joint, frame, placement, geometry))
        self._slot_info.pop(i, None)
        self._structural = True
        return i

    def _attached_ids(self) -> set[int]:
        return {i for i, _ in self._attached.values()}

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
        for i, m in self._attached.values():
            self._add_pair(i, g, m)
        soil = self._finger_geoms + [i for i, _ in self._attached.values()]
        if soil:
            f = self._add_static("soil_floor", coal.Halfspace(up, z - self.finger_soil_depth),
                                 pin.SE3.Identity())
            for i in soil:
                self._add_pair(i, f, 0.0)
            self._objects["soil_floor"] = ([f], 0.0)
        self.ground_z = z
        self._rebuild()

    def add_object(self, name: str, geometry: coal.CollisionGeometry, placement: pin.SE3 | None = None,
                   *, margin: float | None = None, allowed_links=()) -> None:
        """Add a static scene object (coal geometry at ``placement`` = ``world_T_object``).

        Every robot link except ``allowed_links`` (link names) is checked against it with
        ``margin`` (default: the checker's margin). Replaces an object of the same name. A mesh
        (BVH) is replaced by its convex hull under ``geometry="hull"``.
        """
        if not name or name in ("ground", "soil_floor"):
            raise InputError(f"invalid scene object name {name!r}")
        m, allowed, geometry = self._object_args(f"scene object {name!r}", margin, allowed_links, geometry)
        with self.batch():  # the replaced object's removal and the addition: one rebuild
            self.remove_object(name)
            gid = self._add_static(name, geometry, pin.SE3.Identity() if placement is None else placement)
            for i in self._moving:
                if self._link_of[i] not in allowed:
                    self._add_pair(i, gid, m)
            for a, (i, _) in self._attached.items():  # carried objects meet it like links do
                om = self._attached_object_margin.get(a)
                self._add_pair(i, gid, m if om is None else om)
            self._objects[name] = ([gid], m)
            self._rebuild()

    def _object_args(self, what: str, margin, allowed_links, geometry):
        """(margin, allowed link set, geometry as checked) of a new object, or an InputError."""
        m = self.margin if margin is None else float(margin)
        if not (np.isfinite(m) and m >= 0):
            raise InputError(f"margin of {what} must be a non-negative number, got {m}")
        allowed = set(allowed_links)
        unknown = allowed - set(self._link_of)
        if unknown:
            raise InputError(f"allowed_links {sorted(unknown)} are not links with collision geometry")
        if isinstance(geometry, coal.BVHModelBase) and self.geometry == "hull":
            geometry = convex_hull(_vertices(geometry))
        return m, allowed, geometry

    def add_box(self, name: str, size, placement: pin.SE3 | None = None, **kw) -> None:
        """Box of full extents ``size`` (m), centred at ``placement``."""
        sx, sy, sz = np.asarray(size, dtype=float).reshape(3)
        if not all(np.isfinite(v) and v > 0 for v in (sx, sy, sz)):
            raise InputError(f"box {name!r} needs three positive sizes, got {[sx, sy, sz]}")
        self.add_object(name, coal.Box(sx, sy, sz), placement, **kw)

    def add_sphere(self, name: str, radius: float, center, **kw) -> None:
        if not (np.isfinite(radius) and radius > 0):
            raise InputError(f"sphere {name!r} needs a positive radius, got {radius}")
        self.add_object(name, coal.Sphere(float(radius)),
                        pin.SE3(np.eye(3), np.asarray(center, dtype=float).reshape(3)), **kw)

    def add_cylinder(self, name: str, radius: float, length: float, placement: pin.SE3, **kw) -> None:
        """Cylinder along the placement's z axis."""
        if not (np.isfinite(radius) and radius > 0 and np.isfinite(length) and length > 0):
            raise InputError(f"cylinder {name!r} needs a positive radius and length, got {radius}, {length}")
        self.add_object(name, coal.Cylinder(float(radius), float(length)), placement, **kw)

    def add_convex(self, name: str, points, **kw) -> None:
        """Convex hull of ``points`` (N, 3) in the base frame (e.g. a tuber mesh's vertices)."""
        self.add_object(name, convex_hull(points), None, **kw)

    def remove_object(self, name: str) -> None:
        """Remove a scene object (no-op if absent). Its geometry slot is kept, unpaired, and
        reused by the next object of the same name."""
        if name not in self._objects:
            return
        ids, _ = self._objects.pop(name)
        for key in [k for k in self._pair_margin if k[0] in ids or k[1] in ids]:
            del self._pair_margin[key]
        self._rebuild()

    def attach(self, name: str, geometry: coal.CollisionGeometry, tcp_T_object: pin.SE3 | None = None,
               *, margin: float | None = None, object_margin: float | None = None, allowed_links=()) -> None:
        """Carry an object with the gripper (e.g. the picked tuber, ``tcp_T_object`` its pose in
        the TCP frame) until :meth:`detach`.

        It moves with the TCP and is checked like a link: against the ground (with ``margin``,
        default the checker's margin; near the grasp, ``fingers_in_soil=True``, against the
        finger floor like the fingers, so a tuber being pulled out of the soil is allowed), every
        scene object (with ``object_margin``, default that object's margin) and the robot's
        links (with the self margin),
        except ``allowed_links`` and the links rigidly fixed with it (those on the TCP's joint:
        the hand and the fingers, which hold it).
        """
        if not name or name in ("ground", "soil_floor") or name in self._objects:
            raise InputError(f"invalid attached object name {name!r}")
        m, allowed, geometry = self._object_args(f"attached object {name!r}", margin, allowed_links, geometry)
        with self.batch():  # the detach of a previous one and the attach: one rebuild
            self.detach(name)
            self._attach(name, geometry, tcp_T_object, m, allowed, object_margin)

    def _attach(self, name, geometry, tcp_T_object, m, allowed, object_margin) -> None:
        robot = self.robot
        frame = robot.model.frames[robot.tcp_frame_id]
        placement = frame.placement * (pin.SE3.Identity() if tcp_T_object is None else tcp_T_object)
        gid = self._add_geometry(f"attached:{name}", geometry, frame.parentJoint, robot.tcp_frame_id, placement)
        gos = self.geom_model.geometryObjects
        for i in self._moving:  # the robot's links
            if gos[i].parentJoint != frame.parentJoint and self._link_of[i] not in allowed:
                self._add_pair(i, gid, self.self_margin)
        for obj, (ids, om) in self._objects.items():
            for j in ids:
                if obj == "ground":
                    self._add_pair(gid, j, m)
                elif obj == "soil_floor":
                    self._add_pair(gid, j, 0.0)
                else:
                    self._add_pair(gid, j, om if object_margin is None else float(object_margin))
        self._attached[name] = (gid, m)
        self._attached_object_margin[name] = object_margin
        self._rebuild()

    def detach(self, name: str) -> None:
        """Stop carrying ``name`` (no-op if not attached)."""
        if name not in self._attached:
            return
        gid, _ = self._attached.pop(name)
        for key in [k for k in self._pair_margin if gid in k]:
            del self._pair_margin[key]
        self._rebuild()

    @property
    def attached(self) -> list[str]:
        """Names of the objects carried with the gripper."""
        return list(self._attached)

    @property
    def objects(self) -> list[str]:
        return list(self._objects)

    @property
    def n_pairs(self) -> int:
        """Number of pairs checked (the collision data may hold more, not live)."""
        return int(np.count_nonzero(self._live))

    # --- queries at one configuration ---------------------------------------------------------
    def in_collision(self, q, fingers_in_soil: bool = False) -> bool:
        """True if any checked pair is closer than its margin at ``q``.

        ``fingers_in_soil``: let the fingers reach ``finger_soil_depth`` below the ground
        (near the grasp). Same distances as :meth:`check_motion`, so the two never disagree."""
        self._set_mode(fingers_in_soil)
        return bool(np.any(self._bounds(self.robot.check_q(q)) < self._pair_margins))

    def _distances(self, q: np.ndarray, pairs: np.ndarray | None = None) -> np.ndarray:
        """Signed distance (m) of every pair at ``q``, less DISTANCE_TOL (inactive pairs: +inf).
        With ``pairs`` (indices), only those are computed (the others are +inf): a motion check
        narrows down to a few pairs, and one pair costs ~0.5 µs against ~0.4 µs × all pairs."""
        if pairs is None:
            # consecutive motions share their ends (transfer → approach → lift): keep a few
            key = (q.tobytes(), bool(self._mode))
            hit = self._recent.get(key)
            if hit is not None:
                return hit.copy()
            for k in range(len(self._pairs)):
                self._reset_guess(k)
            pin.computeDistances(self.robot.model, self._data, self.geom_model, self.geom_data, q)
            d = np.fromiter((r.min_distance for r in self.geom_data.distanceResults), dtype=float,
                            count=len(self._pairs)) - DISTANCE_TOL
            d[~self._active_mask[bool(self._mode)]] = np.inf
            if len(self._recent) >= 8:
                self._recent.pop(next(iter(self._recent)))
            self._recent[key] = d.copy()
            return d
        pin.updateGeometryPlacements(self.robot.model, self._data, self.geom_model, self.geom_data, q)
        d = np.full(len(self._pairs), np.inf)
        gm, gd = self.geom_model, self.geom_data
        for k in pairs:
            self._reset_guess(int(k))
            d[k] = pin.computeDistance(gm, gd, int(k)).min_distance - DISTANCE_TOL
        return d

    def _bounds(self, q: np.ndarray, pairs: np.ndarray | None = None) -> np.ndarray:
        """Like :meth:`_distances` (less DISTANCE_TOL, inactive or unrequested pairs +inf), but
        a pair whose broad-phase gap exceeds its margin by :data:`BROAD_PHASE_GAP` gets that gap
        (a lower bound of its distance) instead of a GJK run. Every pair closer than its margin
        plus the gap gets its exact distance, so comparisons with the margins decide as
        :meth:`_distances` does; a motion certificate is only more cautious (see the constant).
        A few ``pairs`` (a motion check narrowed down to them) are all computed exactly: the
        broad phase costs more than their GJK runs."""
        if pairs is None:
            key = (q.tobytes(), bool(self._mode))
            hit = self._recent_bounds.get(key)
            if hit is not None:
                return hit.copy()
        gm, gd = self.geom_model, self.geom_data
        pin.updateGeometryPlacements(self.robot.model, self._data, gm, gd, q)
        active = self._active_mask[bool(self._mode)]
        reset = self._reset_guess
        if pairs is not None and len(pairs) <= _FEW_PAIRS:
            d = np.full(len(self._pairs), np.inf)
            for k in pairs[active[pairs]].tolist():
                reset(k)
                d[k] = pin.computeDistance(gm, gd, k).min_distance - DISTANCE_TOL
            return d
        d = self._broad_gaps() - DISTANCE_TOL
        want = active
        if pairs is not None:
            want = np.zeros_like(active)
            want[pairs] = active[pairs]
        for k in np.flatnonzero(want & (d < self._pair_margins + BROAD_PHASE_GAP)).tolist():
            reset(k)
            d[k] = pin.computeDistance(gm, gd, k).min_distance - DISTANCE_TOL
        d[~want] = np.inf
        if pairs is None:
            if len(self._recent_bounds) >= 8:
                self._recent_bounds.pop(next(iter(self._recent_bounds)))
            self._recent_bounds[key] = d.copy()
        return d

    def _bounds_of(self, q: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        """``_bounds(q, pairs)[pairs]`` (inactive pairs +inf), without the full-length arrays
        when ``pairs`` are few (a narrowed-down motion check)."""
        if len(pairs) > _FEW_PAIRS:
            return self._bounds(q, pairs)[pairs]
        gm, gd = self.geom_model, self.geom_data
        pin.updateGeometryPlacements(self.robot.model, self._data, gm, gd, q)
        active = self._active_list[bool(self._mode)]
        out = np.full(len(pairs), np.inf)
        reqs, mode_set, distance = self._dist_requests, self._guess_mode_set, pin.computeDistance
        for n, k in enumerate(pairs.tolist()):  # (_reset_guess inlined: the hottest loop)
            if active[k]:
                r = reqs[k]
                if not mode_set[k]:
                    r.gjk_initial_guess = coal.GJKInitialGuess.CachedGuess
                    mode_set[k] = True
                r.cached_gjk_guess = _GUESS
                r.cached_support_func_guess = _HINT
                out[n] = distance(gm, gd, k).min_distance - DISTANCE_TOL
        return out

    def _broad_gaps(self) -> np.ndarray:
        """Per pair, a lower bound (m) of its distance at the placements last computed (the
        robot's joint placements in ``self._data``): the gap between the pair's bounding volumes
        when positive, else a non-positive number (never used as a distance)."""
        if self._broad is None:
            self._broad = self._broad_table()
        (joints, jidx, c_local, r_mov, lo, hi, k_box, flat_box, k_mm, a_mm, b_mm, r_mm,
         k_hs, a_hs, n_hs, d_hs) = self._broad
        lb = np.full(len(self._pairs), -np.inf)
        if not len(joints):
            return lb
        data = self._data
        H = np.array([data.oMi[j].homogeneous for j in joints])[jidx]
        c = np.einsum("kab,kb->ka", H[:, :3, :3], c_local) + H[:, :3, 3]  # sphere centres (world)
        if len(k_box):  # every moving sphere against every static box at once
            g = np.maximum(np.maximum(lo - c[:, None], c[:, None] - hi), 0.0)
            grid = np.sqrt(np.einsum("msk,msk->ms", g, g)) - r_mov[:, None]
            lb[k_box] = grid.ravel()[flat_box]
        if len(k_mm):
            v = c[a_mm] - c[b_mm]
            lb[k_mm] = np.sqrt(np.einsum("ij,ij->i", v, v)) - r_mm
        if len(k_hs):
            lb[k_hs] = np.einsum("ij,ij->i", c[a_hs], n_hs) - d_hs
        return lb

    def _broad_table(self):
        """The broad phase's constants for the current pairs (see _describe_slot): the moving
        geometries' bounding spheres in their joints' frames, the static ones' world AABBs, the
        half-spaces' planes, and which pair is which kind (others are always computed)."""
        n = len(self.geom_model.geometryObjects)
        for g in range(n):
            self._moved_by(g)  # fills _slot_info
        info = [self._slot_info[g] for g in range(n)]
        moving = [g for g in range(n) if info[g][1] == "sphere"]
        statics = [g for g in range(n) if info[g][1] == "box"]
        joints = sorted({info[g][2][0] for g in moving})
        jidx = np.array([joints.index(info[g][2][0]) for g in moving], dtype=int)
        c_local = np.array([info[g][2][1] for g in moving], dtype=float).reshape(-1, 3)
        r_mov = np.array([info[g][2][2] for g in moving], dtype=float)
        lo = np.array([info[g][2][0] for g in statics], dtype=float).reshape(-1, 3)
        hi = np.array([info[g][2][1] for g in statics], dtype=float).reshape(-1, 3)
        mi = np.full(n, -1)
        mi[moving] = np.arange(len(moving))
        bi = np.full(n, -1)
        bi[statics] = np.arange(len(statics))
        plane = np.array([info[g][1] == "plane" for g in range(n)], dtype=bool)
        normals = np.array([info[g][2][0] if plane[g] else np.zeros(3) for g in range(n)]).reshape(-1, 3)
        offsets = np.array([info[g][2][1] if plane[g] else 0.0 for g in range(n)])
        i, j = self._pair_ij[:, 0], self._pair_ij[:, 1]
        mm = (mi[i] >= 0) & (mi[j] >= 0)
        a = np.where(mi[i] >= 0, i, j)  # the moving one (if any) ...
        b = np.where(mi[i] >= 0, j, i)  # ... and the other
        one = (mi[a] >= 0) & ~mm
        k_box = np.flatnonzero(one & (bi[b] >= 0))
        k_hs = np.flatnonzero(one & plane[b])
        k_mm = np.flatnonzero(mm)
        a_mm, b_mm = mi[i[k_mm]], mi[j[k_mm]]
        a_hs = mi[a[k_hs]]
        return (joints, jidx, c_local, r_mov, lo, hi, k_box, mi[a[k_box]] * len(statics) + bi[b[k_box]],
                k_mm, a_mm, b_mm, r_mov[a_mm] + r_mov[b_mm], k_hs, a_hs, normals[b[k_hs]],
                offsets[b[k_hs]] + r_mov[a_hs])

    def _sphere(self, g) -> tuple[np.ndarray, float]:
        """(centre in the geometry's frame, radius) of a sphere holding geometry ``g`` (cached)."""
        cache = self._sphere_cache
        hit = cache.get(id(g))
        if hit is None or hit[0] is not g:  # keyed by identity, the geometry kept alive with it
            if len(cache) > 4 * len(self.geom_model.geometryObjects):
                cache.clear()
            hit = cache[id(g)] = (g, *_bounding_sphere(g))
        return hit[1], hit[2]

    def _world_aabb(self, go) -> tuple[np.ndarray, np.ndarray] | None:
        """World AABB (lo, hi) of a static geometry object (its vertices, else its local AABB's
        corners, moved by its placement); None if it has none (then never bounded)."""
        g, M = go.geometry, go.placement
        cache = self._aabb_cache
        hit = cache.get(id(g))
        if hit is not None and hit[0] is g and np.array_equal(hit[1], M.homogeneous):
            return hit[2]
        if len(cache) > 4 * len(self.geom_model.geometryObjects):
            cache.clear()
        v = _vertices(g)
        if v is None or not len(v):
            g.computeLocalAABB()
            a, b = np.asarray(g.aabb_local.min_, dtype=float), np.asarray(g.aabb_local.max_, dtype=float)
            v = np.array([[x, y, z] for x in (a[0], b[0]) for y in (a[1], b[1]) for z in (a[2], b[2])])
        w = v @ M.rotation.T + M.translation
        box = (w.min(axis=0), w.max(axis=0)) if np.all(np.isfinite(w)) else None
        cache[id(g)] = (g, M.homogeneous.copy(), box)
        return box

    def _contacts_from(self, d: np.ndarray, pairs=None) -> list[Contact]:
        """Contacts of the pairs closer than their margin (or of ``pairs``, pair indices); ``d``
        are :meth:`_distances` (less DISTANCE_TOL), compared exactly as :meth:`in_collision` and
        :meth:`check_motion` compare them, so a configuration they refuse always has contacts."""
        gos = self.geom_model.geometryObjects
        out = []
        for k in (np.flatnonzero(d < self._pair_margins) if pairs is None else pairs):
            i, j = self._pairs[k]
            out.append(Contact(gos[i].name, gos[j].name, float(d[k] + DISTANCE_TOL),
                               self._link_name(i), self._link_name(j)))
        return sorted(out, key=lambda c: c.distance)

    def _link_name(self, i: int) -> str:
        return self._link_of[i] if i < len(self._link_of) else self.geom_model.geometryObjects[i].name

    def contacts(self, q, fingers_in_soil: bool = False) -> list[Contact]:
        """Every checked pair closer than its margin at ``q``, with its distance (closest first)."""
        self._set_mode(fingers_in_soil)
        return self._contacts_from(self._bounds(self.robot.check_q(q)))

    def min_distance(self, q, fingers_in_soil: bool = False) -> Contact:
        """The closest checked pair at ``q``."""
        self._set_mode(fingers_in_soil)
        d = self._distances(self.robot.check_q(q))
        k = int(np.argmin(d))
        i, j = self._pairs[k]
        gos = self.geom_model.geometryObjects
        return Contact(gos[i].name, gos[j].name, float(d[k] + DISTANCE_TOL),
                       self._link_name(i), self._link_name(j))

    def tcp_contacts(self, T_tcp: pin.SE3, *, slack: float = 0.0) -> list[Contact]:
        """The robot geometries rigidly fixed to the TCP (hand, fingers) with the TCP at
        ``T_tcp`` (world), against the scene objects they are paired with (not the ground, not
        the soil floor, not the robot): every pair closer than its margin less ``slack`` (m),
        closest first. No joint configuration is needed, so a grasp pose whose fingers would
        sit in a neighbour can be refused before any IK; with ``slack`` covering the IK's
        tolerance it refuses only poses that :meth:`in_collision` would refuse at every IK
        solution of that pose. A cheap pre-filter, never a replacement for the full check."""
        if self._tcp_pairs is None:
            self._tcp_pairs = self._tcp_pair_table()
        ks, a_ids, b_ids, ca, ra, lo, hi = self._tcp_pairs
        if not len(ks):
            return []
        gos = self.geom_model.geometryObjects
        # broad phase: a TCP-rigid geometry's bounding sphere (moved with the pose) against the
        # object's world AABB; every pair it keeps gets the exact distance, so the answer is that
        # of computing them all
        c = ca @ T_tcp.rotation.T + T_tcp.translation
        g = np.maximum(np.maximum(lo - c, c - hi), 0.0)
        gap = np.sqrt(np.einsum("ij,ij->i", g, g)) - ra
        req = coal.DistanceRequest()
        out = []
        tcp_T = self._tcp_rigid()
        for n in np.flatnonzero(~(gap - DISTANCE_TOL >= self._pair_margins[ks] - slack)).tolist():
            k, a, b = int(ks[n]), int(a_ids[n]), int(b_ids[n])
            Ma = T_tcp * tcp_T[a]
            Mb = gos[b].placement
            res = coal.DistanceResult()
            d = coal.distance(gos[a].geometry, coal.Transform3s(Ma.rotation, Ma.translation),
                              gos[b].geometry, coal.Transform3s(Mb.rotation, Mb.translation), req, res)
            if d - DISTANCE_TOL < self._pair_margins[k] - slack:  # compared as in_collision compares
                out.append(Contact(gos[a].name, gos[b].name, float(d), self._link_name(a), self._link_name(b)))
        return sorted(out, key=lambda c: c.distance)

    def _tcp_rigid(self) -> dict[int, pin.SE3]:
        """The robot geometries on the TCP's joint (hand, fingers): id -> tcp_T_geometry."""
        if self._tcp_T is None:
            robot = self.robot
            frame = robot.model.frames[robot.tcp_frame_id]
            gos = self.geom_model.geometryObjects
            self._tcp_T = {i: frame.placement.inverse() * gos[i].placement for i in range(len(self._link_of))
                           if gos[i].parentJoint == frame.parentJoint and i in self._moving}
        return self._tcp_T

    def _tcp_pair_table(self):
        """The pairs :meth:`tcp_contacts` checks (in pair order), with what its broad phase needs:
        (pair indices, TCP-rigid geometry ids, static object ids, sphere centres of the former
        in the TCP frame, their radii, world AABBs lo / hi of the objects (unbounded: ±inf))."""
        gos = self.geom_model.geometryObjects
        statics = np.array(sorted({j for name, (ids, _) in self._objects.items()
                                   if name not in ("ground", "soil_floor") for j in ids}), dtype=int)
        tcp_T = self._tcp_rigid()
        rigid = np.array(sorted(tcp_T), dtype=int)
        i, j = self._pair_ij[:, 0], self._pair_ij[:, 1]
        fwd = np.isin(i, rigid) & np.isin(j, statics)
        rev = np.isin(j, rigid) & np.isin(i, statics)
        ks = np.flatnonzero((fwd | rev) & self._live)
        a_ids = np.where(fwd[ks], i[ks], j[ks])
        b_ids = np.where(fwd[ks], j[ks], i[ks])
        centre, radius = {}, {}
        for a in rigid.tolist():
            c, r = self._sphere(gos[a].geometry)
            centre[a], radius[a] = tcp_T[a].act(c), r
        ca = np.array([centre[a] for a in a_ids.tolist()], dtype=float).reshape(-1, 3)
        ra = np.array([radius[a] for a in a_ids.tolist()], dtype=float)
        lo, hi = np.full((len(ks), 3), -np.inf), np.full((len(ks), 3), np.inf)
        for n, b in enumerate(b_ids.tolist()):
            info = self._slot_info.get(b)
            if info is None:
                info = self._slot_info[b] = self._describe_slot(b)
            if info[1] == "box":
                lo[n], hi[n] = info[2]
        return ks, a_ids, b_ids, ca, ra, lo, hi

    # --- motions --------------------------------------------------------------------------------
    def swept_bound(self, q0, q1) -> float:
        """Bound (m) on how far any point of the robot's geometry moves along the straight joint
        motion q0 → q1 (the largest lever-arm sum over its geometries)."""
        dq = np.abs(self.robot.check_q(q1) - self.robot.check_q(q0))
        return float(np.max(dq @ self._lever)) if self._lever.size else 0.0

    def check_motion(self, path, fingers_in_soil: bool = False, *,
                     resolution: float = RESOLUTION) -> MotionCollision | None:
        """Continuous check of a motion: None if every pair keeps its margin all along, else
        the first place found where it does not (or cannot be proven to).

        ``path``: an (M, nq) array of configurations joined by straight joint-space segments,
        or a :class:`~sp_motion.trajectory.TimedPath` (its spline ``q(s)`` is what the robot
        follows whatever the time law). See the module docstring for the guarantee.
        """
        self._set_mode(fingers_in_soil)
        motion = _as_motion(path, self.robot.nq)
        W, margins = self._pair_weights, self._pair_margins
        u0, u1 = motion.domain
        span = max(u1 - u0, 1e-300)

        def found(u: float, q: np.ndarray, slack: np.ndarray) -> MotionCollision:
            return MotionCollision((u - u0) / span, q, self._contacts_from(slack + margins))

        q0 = motion.q(u0)
        d0 = self._bounds(q0) - margins
        self.last_evaluations = 1
        if np.any(d0 < 0):
            return found(u0, q0, d0)
        if u1 <= u0:
            return None
        q1 = motion.q(u1)
        d1 = self._bounds(q1) - margins
        self.last_evaluations = 2
        first = None if np.all(d1 >= 0) else found(u1, q1, d1)
        n = len(margins)

        def full(idx: np.ndarray, values: np.ndarray) -> np.ndarray:
            out = np.full(n, np.inf)
            out[idx] = values
            return out

        # depth-first, left half first: every stretch popped lies after all proven ones, so the
        # first collision found at a midpoint m is the earliest known; only [a, m] can hold an
        # earlier one, and the search goes on there alone. A stretch carries only the pairs not
        # yet proven (indices, their weights and their slack at both ends): after the first
        # split that is a handful, and the loop's cost is its numpy calls, not the pairs.
        idx0 = np.flatnonzero(np.isfinite(d0) & np.isfinite(d1))
        stack = [(u0, u1, idx0, W[idx0], margins[idx0], d0[idx0], d1[idx0])]
        travel_of, q_of, bounds_of = motion.travel, motion.q, self._bounds_of
        while stack:
            a, b, idx, Wi, mi, da, db = stack.pop()
            travel = travel_of(a, b)
            keep = da + db < Wi @ travel
            if not keep.any():
                continue
            if keep.all():  # (often: the few pairs left stay unproven together)
                left, Wl, ml = idx, Wi, mi
            else:
                left, Wl, ml, da, db = idx[keep], Wi[keep], mi[keep], da[keep], db[keep]
            m = 0.5 * (a + b)
            qm = q_of(m)
            dm = bounds_of(qm, left) - ml
            self.last_evaluations += 1
            collides = dm.min() < 0
            if travel.max() <= resolution:  # cannot be proven clear: a collision
                if collides:
                    return found(m, qm, full(left, dm))
                # at the margin here (not provably clear): report the pairs that are
                return MotionCollision((m - u0) / span, qm, self._contacts_from(full(left, dm + ml), left))
            if collides:
                first = found(m, qm, full(left, dm))
                stack = [(a, m, left, Wl, ml, da, dm)]
                continue
            stack.append((m, b, left, Wl, ml, dm, db))
            stack.append((a, m, left, Wl, ml, da, dm))
        return first

    def first_collision(self, qs, fingers_in_soil: bool = False) -> tuple[int, list[Contact]] | None:
        """The configurations ``qs`` (N, nq) joined by straight joint segments, checked
        continuously (:meth:`check_motion`): None if free, else (index of the segment start
        where the first collision was found, its contacts)."""
        qs = np.asarray(qs, dtype=float).reshape(-1, self.robot.nq)
        hit = self.check_motion(qs, fingers_in_soil)
        if hit is None:
            return None
        k = min(int(np.floor(hit.s * (len(qs) - 1) + 1e-9)), len(qs) - 1)
        return k, hit.contacts


class _Polyline:
    """Configurations joined by straight joint segments, parameter u ∈ [0, N − 1]."""

    def __init__(self, qs: np.ndarray):
        self.qs = qs
        steps = np.abs(np.diff(qs, axis=0))
        self.cum = np.vstack([np.zeros((1, qs.shape[1])), np.cumsum(steps, axis=0)])
        self.domain = (0.0, float(len(qs) - 1))

    def q(self, u: float) -> np.ndarray:
        k = min(int(u), len(self.qs) - 2) if len(self.qs) > 1 else 0
        if len(self.qs) == 1:
            return self.qs[0].copy()
        t = u - k
        return self.qs[k] + t * (self.qs[k + 1] - self.qs[k])

    def _c(self, u: float) -> np.ndarray:
        k = min(int(u), len(self.qs) - 2)
        return self.cum[k] + (u - k) * (self.cum[k + 1] - self.cum[k])

    def travel(self, a: float, b: float) -> np.ndarray:
        """Per-joint distance travelled between u = a and u = b (exact: total variation)."""
        return self._c(b) - self._c(a)


class _SplineMotion:
    """A TimedPath's spline q(s): travel bounded by (b − a) · max |dq/ds| over the pieces met.

    ``q(u)`` evaluates the spline's pieces itself: the same interval (closed on the right at
    the last knot) and the same operations in the same order as scipy's PPoly (``c3 + c2·t +
    c1·t² + c0·t³``, powers built up by products), so the same bits, without scipy's ~10 µs of
    call overhead per point (a motion check evaluates tens of them)."""

    def __init__(self, piece):
        self._spline = piece._q
        self.domain = (float(piece.gridpoints[0]), float(piece.gridpoints[-1]))
        x, c = self._spline.x, self._spline.c  # c: (4, pieces, nq), q = Σ c[m] (s − x)^(3 − m)
        h = np.diff(x)[:, None]
        a3, a2, a1 = 3.0 * c[0], 2.0 * c[1], c[2]  # dq/ds = a3 t² + a2 t + a1 on [0, h]
        cand = [np.abs(a1), np.abs(a3 * h * h + a2 * h + a1)]
        with np.errstate(divide="ignore", invalid="ignore"):
            tv = np.where(a3 != 0, -a2 / (2 * a3), 0.0)
        inside = (tv > 0) & (tv < h)
        cand.append(np.where(inside, np.abs(a3 * tv * tv + a2 * tv + a1), 0.0))
        self._max_speed = np.max(cand, axis=0)  # (pieces, nq): max |dq_j/ds| on each piece
        self._x = x
        self._xl = [float(v) for v in x]
        self._c = np.ascontiguousarray(c, dtype=float)
        self._plain = c.ndim == 3 and c.shape[0] == 4 and c.dtype == np.float64

    def q(self, u: float) -> np.ndarray:
        if not self._plain:  # pragma: no cover - every TimedPath spline is cubic
            return np.asarray(self._spline(u), dtype=float)
        x = self._xl
        u = float(u)
        if not (x[0] <= u <= x[-1]):  # outside (never asked): scipy's extrapolation
            return np.asarray(self._spline(u), dtype=float)
        i = min(bisect.bisect_right(x, u) - 1, len(x) - 2)
        t = u - x[i]
        c = self._c
        z = t
        res = 0.0 + c[3, i] * 1.0
        res = res + c[2, i] * z
        z = z * t
        res = res + c[1, i] * z
        z = z * t
        return res + c[0, i] * z

    def travel(self, a: float, b: float) -> np.ndarray:
        x = self._xl
        i = max(bisect.bisect_right(x, a) - 1, 0)
        j = min(bisect.bisect_left(x, b), len(x) - 1)
        j = max(j, i + 1)
        if j == i + 1:
            return (b - a) * self._max_speed[i]
        return (b - a) * np.max(self._max_speed[i:j], axis=0)


class _Point:
    """A single configuration (a hold)."""

    def __init__(self, q: np.ndarray):
        self._q = q
        self.domain = (0.0, 0.0)

    def q(self, u: float) -> np.ndarray:
        return self._q.copy()

    def travel(self, a: float, b: float) -> np.ndarray:
        return np.zeros_like(self._q)


def _as_motion(path, nq: int):
    if hasattr(path, "gridpoints") and hasattr(path, "waypoints"):  # a TimedPath
        if getattr(path, "_q", None) is None:
            return _Point(np.asarray(path.waypoints[0], dtype=float))
        return _SplineMotion(path)
    qs = np.asarray(path, dtype=float)
    if qs.ndim != 2 or qs.shape[1] != nq or len(qs) == 0 or not np.all(np.isfinite(qs)):
        raise InputError(f"a motion must be an (N, {nq}) array of finite configurations, got shape {qs.shape}")
    if len(qs) == 1:
        return _Point(qs[0])
    return _Polyline(qs)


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
