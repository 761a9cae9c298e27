"""Collision obstacles from one RGB-D frame: the detected tubers and the stones / clods around them.

Everything is in the robot base frame (metres) and needs a camera with ``T_base_camera``.

**Tubers** (:func:`tuber_obstacle`): one capsule per detection, fitted to the deprojected
points of its instance mask (depth → camera frame → base frame) and the measured W and axis:

- axis: ``det.axis_base`` (the detector's centre-line fit), else a PCA of the points;
- the camera sees the top half of a tuber lying on the soil, so the capsule's line sits about
  W/2 (the detection's width) below the visible top, laterally in the middle of the points;
- its cylinder spans the points' extent along the axis less one radius at each end (the
  hemispherical caps reach the tips);
- conservative: the radius is at least W/2 and grows until every visible surface point lies
  within ``POINT_TOLERANCE_M`` (depth noise, flying pixels) of the capsule; where the soil
  plane is known and the capsule stops short of it, the line is lowered (and the radius grown)
  until the capsule reaches the soil — a tuber lies *on* the soil, nothing fits under it.

Why a capsule and not a convex hull (``shape="hull"`` builds one: the points plus their
projection onto the soil plane, so the hull reaches the ground): a capsule is two numbers
around a segment, so coal's GJK distance to it is exact and cheap, it is smooth (no facets
for the conservative-advancement bound to snag on) and it is the same shape the attached-object
and viewer code can carry around without a mesh. It also covers the *unseen* lower half, which
a hull of the visible points does not (a hull extruded vertically to the soil misses the
bulge under the silhouette when the camera looks obliquely). A hull is tighter around a bent
tuber, where a straight capsule has to grow by about the bend's sagitta. Measured on the demo
scene and generated scenes (seed 77, scenes 0-7; gt masks, the PNG depth with its noise),
against the ground-truth meshes' vertices above the soil (below z = 0 is the ground):

- capsule (chosen): holds >= 0.93 of the vertices of every fully visible tuber (median 1.00;
  ``tests/test_obstacles.py`` asserts >= 0.90 on 15 of them); volume 1.6-3.7x the mesh's
  hull for straight tubers (median 2.3), 6-8x for strongly bent ones (curvature >= 1.4) and for
  one resting across another (it is stretched down to the soil);
- hull of the visible points + their soil projection: 0.97-1.10x the volume of the mesh's
  above-soil hull, but holds only 0.60-0.88 of the vertices (the flanks below the silhouette
  and the tips are not seen) — it would need padding to be conservative.

**Bent tubers** (``shape="auto"``, :func:`fit_bent_body`): the straight capsule of a strongly
bent tuber grows by the bend's sagitta in every direction, upwards too, and hides the way down
beside its neighbours. "auto" fits one capsule to each third of the points along the axis and
takes the convex hull of the three when it is at most ``BENT_VOLUME_RATIO`` of the one capsule's
volume — never for a straight tuber (there the three short capsules' hull is 0.9-2x the one).
On 17 bent tubers of the physics trials' settled scenes: a median 0.4 of the volume, its top
15 mm (at most 42 mm) above the mesh's against 35-60 mm for the capsule, and more of the mesh
inside (median 0.97 of its vertices against 0.88).

Soil plane: within 0.2 mm of z = 0 over the bed (RMS of the inliers 1.0-1.6 mm, the sensor
noise). Every stone / clod >= 15 mm high and visible was inside a clutter hull (within 5 mm).
Cost on 2 cores: tubers 30-160 ms per frame, clutter 40-380 ms (all pixels deprojected).

**Stones and clods** (:func:`clutter_obstacles`): the soil plane is fitted (:func:`fit_soil_plane`:
RANSAC over the valid depth points outside all tuber masks, then least squares on its inliers;
numpy only — open3d would do the same but is not a dependency), points higher than
``min_height`` above it and outside the tuber masks (dilated by a few pixels, so tuber edges
and flying pixels do not become clutter) are grouped into 8-connected image components
(``cv2.connectedComponents``), and each component with at least ``min_points`` pixels becomes
one convex hull of its points plus their projection onto the soil plane (so the hull reaches
the ground). They are all ``kind="clutter"``: depth alone does not tell a stone from a clod.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from sp_motion.errors import InputError

from .camera import Camera
from .deproject import depth_to_metres

#: Visible surface points may lie this far outside a tuber capsule (depth noise, flying pixels).
POINT_TOLERANCE_M = 0.002

#: The mask's outline lies 1–2 px (≈ 1.2 mm each at 0.7 m) beyond the last valid depth (the
#: eroded edge, holes and flying pixels at depth edges): a tuber body is padded by this much.
EDGE_PAD_M = 0.003

#: Percentile of the points' height above the axis taken as the tuber's top (the maximum would
#: follow the depth noise, σ ≈ 1.5 mm at 0.7 m, up by 2–3 σ).
TOP_PERCENTILE = 97

#: ``shape="auto"`` takes the hull of three capsules for a tuber when that hull's volume is at most
#: this fraction of the one capsule's (a bent tuber: see :func:`fit_bent_body`).
BENT_VOLUME_RATIO = 0.7

Kind = Literal["tuber", "stone", "clod", "clutter"]
Shape = Literal["capsule", "hull"]
#: What :func:`tuber_obstacle` may be asked to build: an :class:`Obstacle` shape, or "auto".
BodyShape = Literal["capsule", "hull", "auto"]
KINDS = ("tuber", "stone", "clod", "clutter")
SHAPES = ("capsule", "hull")
BODY_SHAPES = ("capsule", "hull", "auto")


def _vec(v: Any, n: int, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be {n} finite numbers, got {v!r}")
    return a


@dataclass(frozen=True)
class Obstacle:
    """A collision body in the base frame (metres).

    ``shape="capsule"``: ``centre`` (3,), unit ``axis`` (3,), ``length`` of the cylinder part
    (the caps add ``radius`` at each end), ``radius``. ``shape="hull"``: ``points`` (N, 3), whose
    convex hull is the body. ``detection_index`` indexes ``DetectionResult.detections`` (tubers).
    """

    name: str
    kind: Kind
    shape: Shape
    centre: np.ndarray | None = None
    axis: np.ndarray | None = None
    length: float = 0.0
    radius: float = 0.0
    points: np.ndarray | None = None
    detection_index: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"obstacle name must be a non-empty string, got {self.name!r}")
        if self.kind not in KINDS:
            raise InputError(f"obstacle {self.name}: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.shape == "capsule":
            c = _vec(self.centre, 3, f"obstacle {self.name}: centre")
            a = _vec(self.axis, 3, f"obstacle {self.name}: axis")
            n = float(np.linalg.norm(a))
            if n < 1e-9:
                raise InputError(f"obstacle {self.name}: axis must not be zero")
            if not (np.isfinite(self.length) and self.length >= 0):
                raise InputError(f"obstacle {self.name}: length must be >= 0, got {self.length}")
            if not (np.isfinite(self.radius) and self.radius > 0):
                raise InputError(f"obstacle {self.name}: radius must be > 0, got {self.radius}")
            object.__setattr__(self, "centre", c)
            object.__setattr__(self, "axis", a / n)
            object.__setattr__(self, "length", float(self.length))
            object.__setattr__(self, "radius", float(self.radius))
        elif self.shape == "hull":
            p = np.asarray(self.points, dtype=float)
            if p.ndim != 2 or p.shape[1] != 3 or len(p) < 4 or not np.all(np.isfinite(p)):
                raise InputError(f"obstacle {self.name}: a hull needs at least 4 finite points (N, 3)")
            object.__setattr__(self, "points", p)
        else:
            raise InputError(f"obstacle {self.name}: shape must be capsule or hull, got {self.shape!r}")

    # --- geometry ------------------------------------------------------------------------
    def segment(self) -> tuple[np.ndarray, np.ndarray]:
        """End points of a capsule's axis segment (base frame)."""
        h = 0.5 * self.length * self.axis
        return self.centre - h, self.centre + h

    def geometry(self):
        """(coal geometry, ``world_T_object`` pinocchio.SE3) for
        :meth:`sp_motion.collision.CollisionChecker.add_object`. A capsule is coal's (along its
        local z); a hull is a true convex hull (qhull) of the points, at the identity."""
        import coal
        import pinocchio as pin

        if self.shape == "hull":
            from sp_motion.collision import convex_hull

            return convex_hull(self.points), pin.SE3.Identity()
        z = self.axis
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        return coal.Capsule(self.radius, self.length), pin.SE3(R, self.centre.copy())

    def volume(self) -> float:
        """Volume (m³) of the body."""
        if self.shape == "capsule":
            return float(np.pi * self.radius ** 2 * self.length + 4.0 / 3.0 * np.pi * self.radius ** 3)
        from scipy.spatial import ConvexHull

        return float(ConvexHull(self.points).volume)

    def contains(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Bool (N,): which base-frame points lie inside the body (within ``tol``)."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        if self.shape == "capsule":
            return self.distance_to_axis(P) <= self.radius + tol
        from scipy.spatial import ConvexHull

        hull = ConvexHull(self.points)
        return np.all(P @ hull.equations[:, :3].T + hull.equations[:, 3] <= tol, axis=1)

    def gap(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (N,) of base-frame points from the body's surface (m, < 0 inside): exact
        for a capsule; for a hull the largest of the distances to its face planes — exact inside,
        a lower bound outside (near an edge or a vertex the point is farther than that)."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        if self.shape == "capsule":
            return self.distance_to_axis(P) - self.radius
        from scipy.spatial import ConvexHull

        eq = ConvexHull(self.points).equations
        return np.max(P @ eq[:, :3].T + eq[:, 3], axis=1)

    def distance_to_axis(self, points: np.ndarray) -> np.ndarray:
        """Distance (N,) of points from a capsule's axis segment."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        s = np.clip((P - self.centre) @ self.axis, -self.length / 2, self.length / 2)
        return np.linalg.norm(P - (self.centre + s[:, None] * self.axis), axis=1)

    # --- files ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (the sequence file and the viewer): lists of floats, metres."""
        d: dict[str, Any] = {"name": self.name, "kind": self.kind, "shape": self.shape,
                             "detection_index": self.detection_index}
        if self.shape == "capsule":
            d.update(centre=[float(v) for v in self.centre], axis=[float(v) for v in self.axis],
                     length=float(self.length), radius=float(self.radius))
        else:
            d["points"] = [[float(v) for v in p] for p in self.points]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Obstacle:
        """Inverse of :meth:`to_dict`; InputError for a malformed entry."""
        if not isinstance(d, dict):
            raise InputError(f"an obstacle must be a mapping, got {type(d).__name__}")
        unknown = set(d) - {"name", "kind", "shape", "detection_index", "centre", "axis", "length",
                            "radius", "points"}
        if unknown:
            raise InputError(f"obstacle {d.get('name')!r}: unknown keys {sorted(unknown)}")
        idx = d.get("detection_index")
        if idx is not None and (isinstance(idx, bool) or not isinstance(idx, int) or idx < 0):
            raise InputError(f"obstacle {d.get('name')!r}: detection_index must be an integer >= 0 or null")
        kw: dict[str, Any] = {"name": d.get("name"), "kind": d.get("kind"), "shape": d.get("shape"),
                              "detection_index": idx}
        try:
            if d.get("shape") == "capsule":
                kw.update(centre=d["centre"], axis=d["axis"], length=float(d["length"]),
                          radius=float(d["radius"]))
            elif d.get("shape") == "hull":
                kw["points"] = np.asarray(d["points"], dtype=float)
        except KeyError as exc:
            raise InputError(f"obstacle {d.get('name')!r}: missing key {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise InputError(f"obstacle {d.get('name')!r}: {exc}") from None
        return cls(**kw)


@dataclass(frozen=True)
class SoilPlane:
    """The plane ``normal · p = offset`` (unit normal pointing up, base frame), its inlier
    count and the RMS distance of the inliers (m)."""

    normal: np.ndarray
    offset: float
    inliers: int = 0
    rms: float = 0.0

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed height (N,) of base-frame points above the plane."""
        return np.asarray(points, dtype=float).reshape(-1, 3) @ self.normal - self.offset

    def project(self, points: np.ndarray) -> np.ndarray:
        """Points moved along the normal onto the plane."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        return P - self.height(P)[:, None] * self.normal

    def z_at(self, xy: np.ndarray) -> np.ndarray:
        """Plane height z at base-frame (x, y) (…×2)."""
        q = np.asarray(xy, dtype=float)
        n = self.normal
        return (self.offset - q[..., 0] * n[0] - q[..., 1] * n[1]) / n[2]


def _require_extrinsics(camera: Camera) -> None:
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a perception.Camera, got {type(camera).__name__}")
    if not camera.has_extrinsics:
        raise InputError("obstacles need base-frame points: the camera has no T_base_camera")


def _depth_m(depth: np.ndarray, camera: Camera) -> np.ndarray:
    d = np.asarray(depth)
    if d.shape[:2] != (camera.height, camera.width):
        raise InputError(f"depth is {d.shape[1] if d.ndim > 1 else '?'}x{d.shape[0]} but the camera is "
                         f"{camera.width}x{camera.height}")
    if np.issubdtype(d.dtype, np.floating):
        d = np.where(np.isfinite(d) & (d > 0), d, np.nan).astype(np.float32)
        return depth_to_metres(d, camera)
    return depth_to_metres(d, camera)


def _pixels_to_base(camera: Camera, depth_m: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    uv = np.stack([cols, rows], axis=1).astype(float)
    return camera.to_base(camera.deproject(uv, depth_m[rows, cols].astype(float)))


def _instance_pixels(det, shape: tuple[int, int], erode: int = 1) -> tuple[np.ndarray, np.ndarray]:
    m = det.instance.full_mask(shape, raw=True).astype(np.uint8)
    if erode > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode + 1, 2 * erode + 1))
        e = cv2.erode(m, k)
        if e.sum() >= max(10, 0.3 * m.sum()):  # a thin instance keeps all its pixels
            m = e
    return np.nonzero(m)


def _up_frame(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit e1 (horizontal, ⟂ a) and e2 (as close to +z as possible, ⟂ a)."""
    z = np.array([0.0, 0.0, 1.0])
    e2 = z - (z @ a) * a
    if np.linalg.norm(e2) < 1e-6:  # a vertical axis: any perpendicular will do
        e2 = np.array([1.0, 0.0, 0.0]) - a[0] * a
    e2 /= np.linalg.norm(e2)
    return np.cross(e2, a), e2


def tuber_points(det, camera: Camera, depth: np.ndarray, erode: int = 1) -> np.ndarray:
    """Base-frame points (N, 3) of a detection's instance pixels with valid depth (edges
    eroded by ``erode`` px: flying pixels mix the tuber with the soil there)."""
    _require_extrinsics(camera)
    depth_m = _depth_m(depth, camera)
    rows, cols = _instance_pixels(det, depth_m.shape, erode)
    ok = np.isfinite(depth_m[rows, cols])
    return _pixels_to_base(camera, depth_m, rows[ok], cols[ok])


#: Something at least this high above the soil just beyond an end of a tuber's outline may hide
#: its continuation (a tuber, a leaf or straw lying over it: an occluder is at least as high as
#: the tuber surface under it; bare soil beyond a real tip is at the soil's height).
OPEN_END_HEIGHT_M = 0.010
#: Fraction of the outline ring beyond an end that must be that high for the end to be open.
OPEN_END_FRACTION = 0.25
#: Beyond an open end the tuber may go on until the soil itself is seen: a point at most this
#: high (the depth noise is about 1.5 mm at 0.7 m; a leaf over a sunk tuber's tip lies lower
#: than OPEN_END_HEIGHT_M).
SOIL_SEEN_HEIGHT_M = 0.004


@dataclass(frozen=True)
class OpenEnd:
    """An end of a tuber's outline beyond which it may go on unseen: ``point`` (base frame, m)
    at the extreme mask pixels, and ``hidden`` (m), how far it may go on — the run of raised
    pixels beyond it along the image axis, until the soil is seen (a tuber there would be
    seen) — or None where that run reaches the image border (unbounded)."""

    point: np.ndarray
    hidden: float | None


def _hidden_run(camera: Camera, depth_m: np.ndarray, plane, height: float, own: np.ndarray,
                start: np.ndarray, direction: np.ndarray, max_px: int) -> int | None:
    """Pixels walked from ``start`` along ``direction`` while what is seen is raised above the
    soil (or has no depth); None when the walk leaves the image first. (A tuber lying there is
    walked over too: a tuber split in two by a leaf or straw across it is seen as two pieces,
    and the hidden part goes on under that one's outline.)"""
    h, w = depth_m.shape
    k = np.arange(1, max_px + 1)
    u, v = np.rint(start[:, None] + direction[:, None] * k).astype(int)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    n_in = int(np.argmin(inside)) if not inside.all() else k.size  # steps before it leaves the image
    u, v = u[:n_in], v[:n_in]
    cand = np.flatnonzero(~own[v, u] & np.isfinite(depth_m[v, u]))
    if cand.size:
        P = _pixels_to_base(camera, depth_m, v[cand], u[cand])
        up = plane.height(P) if plane is not None else P[:, 2]
        soil = cand[up <= height]
        if soil.size:
            return int(soil[0])  # the soil is seen at step soil[0] + 1
    return None if n_in < k.size else max_px


def open_ends(det, camera: Camera, depth: np.ndarray, plane: SoilPlane | None = None, *, ring_px: int = 3,
              height: float = OPEN_END_HEIGHT_M, fraction: float = OPEN_END_FRACTION,
              beside: np.ndarray | None = None, max_hidden: float = 0.30) -> list[OpenEnd]:
    """Ends of a detection's outline beyond which the tuber may go on unseen (0, 1 or 2
    :class:`OpenEnd`, at the extreme mask pixels along the image axis).

    An end is open when it touches the image border (``hidden`` None), or when at least
    ``fraction`` of the ``ring_px`` ring just outside the mask, within 0.3 W of that end along
    the axis, lies more than ``height`` above the soil ``plane`` (z = 0 without one); then
    ``hidden`` is the longest run beyond it along the axis, on five lines across its width,
    until the soil is seen (across other tubers too), at most ``max_hidden``. ``beside`` (H×W
    bool): pixels that cannot hide it — e.g. the masks of the other tubers that lie on the soil
    themselves (one touching a tip lies beside it, not over it). Measured on 25 generated
    scenes (gt masks): the detections whose capsule holds under 60 % of the real tuber (the rest
    hidden by a neighbour, a leaf or straw) mostly have such an end; those of whole tubers mostly
    have none.
    """
    _require_extrinsics(camera)
    depth_m = _depth_m(depth, camera)
    m = det.instance.full_mask(depth_m.shape, raw=False).astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px + 1, 2 * ring_px + 1))
    ring = (cv2.dilate(m, k) > 0) & (m == 0)
    if beside is not None:
        ring &= ~np.asarray(beside, dtype=bool)
    ax = np.asarray(det.instance.axis, dtype=float)
    rows, cols = np.nonzero(m)
    if rows.size == 0:
        return []
    s = cols * ax[0] + rows * ax[1]
    rr, rc = np.nonzero(ring)
    sr = rc * ax[0] + rr * ax[1]
    band = 0.3 * float(det.instance.width_px)
    h, w = depth_m.shape
    out = []
    for end, near in ((s.min(), lambda x, e: x < e + band), (s.max(), lambda x, e: x > e - band)):
        tip = np.abs(s - end) <= 2.0
        tr, tc = rows[tip], cols[tip]
        border = bool(np.any((tr <= 0) | (tc <= 0) | (tr >= h - 1) | (tc >= w - 1)))
        sel = near(sr, end) & np.isfinite(depth_m[rr, rc])
        raised = 0.0
        if sel.any():
            P = _pixels_to_base(camera, depth_m, rr[sel], rc[sel])
            up = plane.height(P) if plane is not None else P[:, 2]
            raised = float(np.mean(up > height))
        if not (border or raised >= fraction):
            continue
        ok = np.isfinite(depth_m[tr, tc])
        if not ok.any():  # no depth at the tip itself: the nearest mask pixels with depth
            order = np.argsort(np.abs(s - end))
            order = order[np.isfinite(depth_m[rows[order], cols[order]])][:20]
            tr, tc, ok = rows[order], cols[order], np.ones(order.size, bool)
        if not ok.any():
            continue
        point = np.median(_pixels_to_base(camera, depth_m, tr[ok], tc[ok]), axis=0)
        if border:
            out.append(OpenEnd(point, None))
            continue
        z = float(np.median(depth_m[tr[ok], tc[ok]]))
        metres_per_px = z / float(camera.fx)
        sign = 1.0 if end == s.max() else -1.0
        start = np.array([np.mean(tc), np.mean(tr)], dtype=float)
        perp = np.array([-ax[1], ax[0]])
        # five lines across the tuber's width: the occluder need not lie on its axis line
        runs = [_hidden_run(camera, depth_m, plane, SOIL_SEEN_HEIGHT_M, m > 0, start + o * perp, sign * ax,
                            int(np.ceil(max_hidden / metres_per_px)))
                for o in np.linspace(-0.5, 0.5, 5) * float(det.instance.width_px)]
        out.append(OpenEnd(point, None if any(r is None for r in runs) else max(runs) * metres_per_px))
    return out


def fit_capsule(points: np.ndarray, axis: np.ndarray | None = None, width: float | None = None,
                plane: SoilPlane | None = None, tol: float = POINT_TOLERANCE_M,
                inflate: float = 0.0, pad: float | None = None) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(centre, axis, cylinder length, radius) of a conservative capsule around a tuber's
    visible top surface points (see the module docstring)."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    pad = EDGE_PAD_M if pad is None else float(pad)
    if len(P) < 10:
        raise InputError(f"a tuber capsule needs at least 10 points with depth, got {len(P)}")
    c0 = np.median(P, axis=0)
    if axis is None or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
        Q = P - P.mean(axis=0)
        a = np.linalg.eigh(Q.T @ Q)[1][:, 2]
    else:
        a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    e1, e2 = _up_frame(a)
    s, x, y = (P - c0) @ a, (P - c0) @ e1, (P - c0) @ e2
    lo, hi = np.percentile(x, [1, 99])
    r = 0.5 * float(width) if width and np.isfinite(width) and width > 0 else 0.5 * float(hi - lo)
    top = float(np.percentile(y, TOP_PERCENTILE))
    xc, yc = 0.5 * (lo + hi), top - r
    r = max(r, 0.5 * float(hi - lo))  # a bent tuber bows sideways: its width grows by the bow
    centre = c0 + xc * e1 + yc * e2
    if plane is not None:  # reach down to the soil: lower the line, grow the radius to keep the top
        gap = float(plane.height((centre + float(np.median(s)) * a)[None])[0]) - r  # bottom above the soil
        if gap > 0:
            centre = centre - 0.5 * gap * plane.normal
            r += 0.5 * gap
    # Radius: every point within r + tol of the line; the cylinder then just long enough that
    # the caps reach every point (tubers stay fat close to their tips: the caps alone would not).
    Q = P - centre
    sa = Q @ a
    d = np.linalg.norm(Q - sa[:, None] * a, axis=1)
    r = max(r, float(d.max()) - tol)
    reach = np.sqrt(np.maximum((r + tol) ** 2 - d ** 2, 0.0))
    s_lo, s_hi = float(np.min(sa + reach)), float(np.max(sa - reach))
    s_lo, s_hi = min(s_lo, s_hi), max(s_lo, s_hi)
    centre = centre + 0.5 * (s_lo + s_hi) * a
    half = 0.5 * (s_hi - s_lo) + pad
    return centre, a, 2 * half, r + pad + float(inflate)


def _sphere_cover(n: int = 64) -> np.ndarray:
    """Points (n, 3) whose convex hull holds the unit sphere: a Fibonacci sphere pushed out by
    its hull's inradius (every face plane at distance >= 1 from the centre)."""
    from scipy.spatial import ConvexHull

    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5 ** 0.5) * k
    r = np.sqrt(1.0 - z * z)
    U = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    inradius = float(np.min(-ConvexHull(U).equations[:, 3]))
    return U / inradius


_SPHERE = _sphere_cover()


def capsules_hull_points(capsules) -> np.ndarray:
    """Points whose convex hull holds every capsule ``(centre, axis, length, radius)``: a
    capsule is the hull of the two spheres at its segment's ends, and each sphere is held by
    the hull of :func:`_sphere_cover`'s points scaled to it (its vertices 6.1 % of the radius out)."""
    out = []
    for c, a, length, r in capsules:
        for e in (-0.5, 0.5):
            out.append(np.asarray(c) + e * float(length) * np.asarray(a) + float(r) * _SPHERE)
    return np.concatenate(out)


def fit_bent_body(points: np.ndarray, axis: np.ndarray | None, width: float | None,
                  plane: SoilPlane | None, inflate: float = 0.0, parts: int = 3) -> np.ndarray | None:
    """Hull points (base frame) of a bent tuber's body: one conservative capsule
    (:func:`fit_capsule`) per ``parts`` equal shares of its points along ``axis``, and the hull
    of them (:func:`capsules_hull_points`); None when a share has too few points.

    Why: one straight capsule around a bent tuber grows by the bend's sagitta in every
    direction — upwards too, where it hides the fingertips' way down beside the neighbours (on
    the physics trials' scenes a 45-50 mm wide bent tuber got a radius of 62-86 mm, its top
    35-60 mm above the tuber's). Each share is nearly straight, so its capsule stays about as
    thick as the tuber; their hull fills the inside of the bend but keeps the height. On those
    17 bent tubers (``benchmarks/bent_tuber_bodies.py``) the hull of three takes a median 0.4 of
    the one capsule's volume, its top a median 15 mm (at most 42) above the mesh's, and holds
    more of the mesh (median 0.97 of its vertices against 0.88); two shares: top up to 85 mm
    above. A hull and not the capsules themselves: every stage already handles a hull body
    (collision, carrying, stacking in the crate, files, viewer) as one convex object."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    if axis is None or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
        Q = P - P.mean(axis=0)
        axis = np.linalg.eigh(Q.T @ Q)[1][:, 2]
    s = (P - P.mean(axis=0)) @ (np.asarray(axis, dtype=float) / np.linalg.norm(axis))
    edges = np.quantile(s, np.linspace(0.0, 1.0, int(parts) + 1))
    shares = [(s >= lo) & (s <= hi) for lo, hi in zip(edges[:-1], edges[1:])]
    if min(int(h.sum()) for h in shares) < 10:
        return None
    return capsules_hull_points([fit_capsule(P[h], width=width, plane=plane, inflate=inflate) for h in shares])


def fit_hull_points(points: np.ndarray, plane: SoilPlane | None, inflate: float = 0.0) -> np.ndarray:
    """Points of a hull body: the given points and their projection onto the soil plane
    (z = 0 when ``plane`` is None), pushed ``inflate`` outward from their centroid."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    if plane is None:
        plane = SoilPlane(np.array([0.0, 0.0, 1.0]), 0.0)
    Q = np.concatenate([P, plane.project(P)])
    if inflate > 0:
        c = Q.mean(axis=0)
        v = Q - c
        n = np.linalg.norm(v, axis=1, keepdims=True)
        Q = Q + inflate * v / np.maximum(n, 1e-9)
    try:
        from scipy.spatial import ConvexHull

        Q = Q[ConvexHull(Q).vertices]  # keep the hull's vertices only (small files, fast qhull)
    except Exception:  # flat or degenerate: keep every point, convex_hull() reports it
        pass
    return Q


def tuber_obstacle(det, camera: Camera, depth: np.ndarray, index: int | None = None, inflate: float = 0.0,
                   *, shape: BodyShape = "capsule", plane: SoilPlane | None = None,
                   name: str | None = None) -> Obstacle:
    """The obstacle of one detected tuber (base frame): a capsule (default), a hull of its
    points, or ("auto") the capsule unless the hull of three capsules (:func:`fit_bent_body`)
    takes at most ``BENT_VOLUME_RATIO`` of its volume (a bent tuber), which is then a hull.

    ``depth``: the frame's depth (raw integer units or float metres). ``index`` is its index in
    ``DetectionResult.detections`` (the name is ``tuber_<index>`` unless ``name`` is given).
    ``inflate`` (m) grows the body (the radius, or the hull outward). ``plane``: the soil plane
    (:func:`fit_soil_plane`): the capsule reaches down to it; the hull is extruded to it
    (default z = 0 for a hull, none for a capsule).
    """
    if shape not in BODY_SHAPES:
        raise InputError(f"tuber obstacle shape must be one of {', '.join(BODY_SHAPES)}, got {shape!r}")
    if not (np.isfinite(inflate) and inflate >= 0):
        raise InputError(f"inflate must be a non-negative number, got {inflate}")
    P = tuber_points(det, camera, depth)
    name = name or f"tuber_{index if index is not None else det.instance.id}"
    if len(P) < 10:
        raise InputError(f"{name}: only {len(P)} pixels with depth, too few for an obstacle")
    if shape == "hull":
        return Obstacle(name, "tuber", "hull", points=fit_hull_points(P, plane, inflate), detection_index=index)
    centre, a, length, r = fit_capsule(P, det.axis_base, det.width_m, plane, inflate=inflate)
    capsule = Obstacle(name, "tuber", "capsule", centre=centre, axis=a, length=length, radius=r,
                       detection_index=index)
    if shape == "auto":
        H = fit_bent_body(P, det.axis_base, det.width_m, plane, inflate)
        if H is not None:
            from scipy.spatial import ConvexHull

            hull = ConvexHull(H)
            if hull.volume <= BENT_VOLUME_RATIO * capsule.volume():
                return Obstacle(name, "tuber", "hull", points=H[hull.vertices], detection_index=index)
    return capsule


def tuber_obstacles(result, depth: np.ndarray, inflate: float = 0.0, *, shape: BodyShape = "capsule",
                    plane: SoilPlane | None = None) -> list[Obstacle]:
    """One obstacle per accepted detection (``tuber_<i>``, ``detection_index`` i), in the order
    of ``result.detections``; a detection with too few depth points is left out."""
    _require_extrinsics(result.camera)
    out = []
    for i, det in enumerate(result.detections):
        try:
            out.append(tuber_obstacle(det, result.camera, depth, i, inflate, shape=shape, plane=plane))
        except InputError as exc:
            if "too few" not in str(exc):
                raise
    return out


def _tuber_mask(result, shape: tuple[int, int], dilate_px: int) -> np.ndarray:
    return _dilated((result.labels() > 0).astype(np.uint8), dilate_px)


def _instances_mask(instances, shape: tuple[int, int], dilate_px: int) -> np.ndarray:
    from perception.geometry import render_labels

    return _dilated((render_labels(list(instances), shape) > 0).astype(np.uint8), dilate_px)


def _dilated(m: np.ndarray, dilate_px: int) -> np.ndarray:
    if dilate_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
        m = cv2.dilate(m, k)
    return m > 0


def fit_soil_plane(result, depth: np.ndarray, *, dilate_px: int = 6, stride: int = 3,
                   threshold: float = 0.004, iterations: int = 200, seed: int = 0) -> SoilPlane:
    """Soil plane from the valid depth points outside every (dilated) tuber mask: RANSAC
    (``iterations`` three-point samples, inliers within ``threshold`` m), then a least-squares
    refit on the inliers (twice, the second time with the threshold around the refit)."""
    camera = result.camera
    _require_extrinsics(camera)
    depth_m = _depth_m(depth, camera)
    return _fit_plane(depth_m, camera, ~_tuber_mask(result, depth_m.shape, dilate_px), stride, threshold,
                      iterations, seed)


def _fit_plane(depth_m, camera, allowed, stride, threshold, iterations, seed) -> SoilPlane:
    sel = allowed & np.isfinite(depth_m)
    sub = np.zeros_like(sel)
    sub[::stride, ::stride] = True
    rows, cols = np.nonzero(sel & sub)
    if rows.size < 50:
        raise InputError(f"too few soil pixels with depth ({rows.size}) to fit the soil plane")
    P = _pixels_to_base(camera, depth_m, rows, cols)
    rng = np.random.default_rng(seed)
    best, best_n = None, -1
    idx = rng.integers(0, len(P), size=(iterations, 3))
    for i, j, k in idx:
        n = np.cross(P[j] - P[i], P[k] - P[i])
        nn = np.linalg.norm(n)
        if nn < 1e-12:
            continue
        n /= nn
        if n[2] < 0:
            n = -n
        if n[2] < 0.5:  # the soil is roughly horizontal in the base frame; a wall is no soil
            continue
        cnt = int(np.count_nonzero(np.abs(P @ n - n @ P[i]) < threshold))
        if cnt > best_n:
            best, best_n = (n, float(n @ P[i])), cnt
    if best is None:
        raise InputError("no soil plane found in the depth image")
    n, off = best
    for _ in range(2):
        inl = P[np.abs(P @ n - off) < threshold]
        c = inl.mean(axis=0)
        w, v = np.linalg.eigh((inl - c).T @ (inl - c))
        n = v[:, 0] if v[2, 0] >= 0 else -v[:, 0]
        off = float(n @ c)
    d = P @ n - off
    inl = np.abs(d) < threshold
    return SoilPlane(n, off, int(inl.sum()), float(np.sqrt(np.mean(d[inl] ** 2))))


def clutter_obstacles(result, depth: np.ndarray, *, min_height: float = 0.01, min_points: int = 30,
                      dilate_px: int = 4, plane: SoilPlane | None = None, inflate: float = 0.0,
                      max_obstacles: int = 200, covered: list[int] | None = None) -> list[Obstacle]:
    """Stones and clods: one convex hull (``clutter_<k>``, kind "clutter") per 8-connected
    image component of pixels higher than ``min_height`` (m) above the soil plane and outside
    the tuber masks dilated by ``dilate_px``; components of fewer than ``min_points`` pixels are
    ignored. Each hull holds the component's points and their projection onto the soil plane.
    ``plane``: the soil plane (default :func:`fit_soil_plane`); the largest ``max_obstacles``
    components are kept. ``covered``: indices of the detections that have a tuber obstacle of
    their own — then only their masks are left out, and whatever else stands above the soil (a
    rejected instance, a tuber too small or too occluded to detect, one without enough depth for
    a capsule) becomes clutter too, so nothing seen above the soil is left without a body.
    """
    camera = result.camera
    _require_extrinsics(camera)
    if not (np.isfinite(min_height) and min_height > 0):
        raise InputError(f"min_height must be a positive number (m), got {min_height}")
    if min_points < 4:
        raise InputError(f"min_points must be at least 4, got {min_points}")
    depth_m = _depth_m(depth, camera)
    if covered is None:
        tubers = _tuber_mask(result, depth_m.shape, dilate_px)
    else:
        tubers = _instances_mask([result.detections[i].instance for i in covered], depth_m.shape, dilate_px)
    if plane is None:
        plane = _fit_plane(depth_m, camera, ~_tuber_mask(result, depth_m.shape, dilate_px + 2), 3, 0.004, 200, 0)
    rows, cols = np.nonzero(np.isfinite(depth_m) & ~tubers)
    h = plane.height(_pixels_to_base(camera, depth_m, rows, cols))
    above = np.zeros(depth_m.shape, np.uint8)
    above[rows[h > min_height], cols[h > min_height]] = 1
    n, lab, stats, _ = cv2.connectedComponentsWithStats(above, connectivity=8)
    order = [k for k in np.argsort(-stats[:, cv2.CC_STAT_AREA]) if k != 0
             and stats[k, cv2.CC_STAT_AREA] >= min_points][:max_obstacles]
    out = []
    for k in sorted(order, key=lambda k: (stats[k, cv2.CC_STAT_TOP], stats[k, cv2.CC_STAT_LEFT])):
        rr, cc = np.nonzero(lab == k)
        P = _pixels_to_base(camera, depth_m, rr, cc)
        try:
            ob = Obstacle(f"clutter_{len(out) + 1}", "clutter", "hull", points=fit_hull_points(P, plane, inflate))
        except InputError:
            continue
        out.append(ob)
    return out


def scene_obstacles(result, depth: np.ndarray, *, inflate: float = 0.0, shape: BodyShape = "capsule",
                    plane: SoilPlane | None = None, **clutter_kw: Any) -> list[Obstacle]:
    """Tubers (:func:`tuber_obstacles`) then clutter (:func:`clutter_obstacles`, everything
    else above the soil: also the instances without a tuber obstacle), with one soil plane fitted
    once (unless ``plane`` is given) for both."""
    if plane is None:
        plane = fit_soil_plane(result, depth)
    tubers = tuber_obstacles(result, depth, inflate, shape=shape, plane=plane)
    covered = [o.detection_index for o in tubers if o.detection_index is not None]
    clutter_kw.setdefault("covered", covered)
    return tubers + clutter_obstacles(result, depth, plane=plane, inflate=inflate, **clutter_kw)
