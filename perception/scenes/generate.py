"""Scene sampling, rendering and ground truth for generated RGB-D sweet-potato beds.

Frames and units: base frame (= world), metres; soil surface = plane z = 0; camera optical
frame z forward, x right, y down; pixels (u, v) = (column, row), centres at integers.

Ground truth per tuber (``gt["tubers"]``, one dict per tuber, ``id`` = its value in the
instance PNG):

- ``pixel`` [u, v]: centroid (image moments m10/m00, m01/m00) of the tuber's exact visible
  instance mask (all its visible pixels, fragments included), float pixels.
- ``point_camera`` / ``point_base``: the visible surface point at ``pixel``, from the
  NOISE-FREE rendered depth z (bilinear over the 2x2 neighbours when all four belong to the
  tuber, else the depth of the rounded pixel), deprojected as ((u-cx) z/fx, (v-cy) z/fy, z).
- ``centroid_outside``: the rounded centroid pixel is not a pixel of this tuber (bent tubers).
  Then ``nearest_contour_pixel`` [u, v] (the tuber pixel nearest to the centroid; it lies on
  the contour) and ``point_nearest_camera`` / ``point_nearest_base`` (its surface point, same
  depth source) are given; they are null otherwise.
- ``axis_camera`` / ``axis_base``: unit true principal axis = the chord through the two
  centreline end points of the mesh (the tuber's local x). Its sign is arbitrary but
  canonical (``axis_camera`` x > 0, else y > 0): compare axes up to sign.
- ``length_m``: extent of the mesh along that axis; ``width_m``: largest cross-section
  diameter (perpendicular to the centreline); ``shape_class`` =
  ``perception.shape.classify_shape(length_m, width_m)``; ``curvature`` = centreline arc
  length / chord (1 = straight); ``sagitta_m`` = centreline bow height.
- ``buried_fraction``: fraction of the mesh surface area below the soil plane.
- ``unburied_px``: projected area of the above-soil surface (exact clipped triangles,
  including the part outside the image); ``occluded_px``: of it, pixels covered by other
  tubers or clutter; ``cut_px``: pixels outside the image; ``visible_px``: instance pixels.
  ``visible_fraction`` = visible / (visible + occluded + cut); ``projected_px``: the raw
  rasterized projected area (agrees with an unoccluded mask to ~1-2 %).
- ``touches_border``: the tuber's mask touches the image border or its projection leaves the
  image. ``fully_visible``: not touching the border and ``visible_fraction`` >= 0.95.
- ``adjacent_ids``: ids of tubers whose visible masks touch this one (8-neighbourhood);
  ``bbox`` [u0, v0, u1, v1] (inclusive) of the visible mask.
- ``pose_base``: 4x4 pose of the tuber's local frame (origin: midpoint of the chord between the
  centreline end points; x: chord axis, y: towards the bend, z: up when lying flat);
  ``placement``: free | touch | overlap (resting across another tuber).

Tubers with no visible pixel keep their entry (``visible_px`` 0, ``pixel`` and points null).

Scene level: ``soil`` (red | sandy), ``lighting`` (morning | noon | evening) with
``light`` (sun direction in the base frame, colours), ``n_tubers``, ``seed`` ([dataset seed,
index]), ``generator``, ``width`` / ``height``, ``camera_mode`` (mast | wrist), ``soil_bed``
(centre and half size of the textured soil plane z = 0, for viewers), ``clutter`` counts.

Images: rgb (sensor noise, auto exposure, slight blur), depth (uint16 mm with the D435-like
noise of :mod:`perception.scenes.noise`; 0 = hole), instance (uint16), mask (0/255 =
instance > 0). The noise-free depth is only in memory (``Scene.depth_clean_m``).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from perception.errors import SceneError
from sp_motion.errors import InputError
from sp_motion.fileio import atomic_imwrite, atomic_write

from . import clutter as clutter_mod
from .noise import DepthNoise, apply_color_noise, apply_depth_noise
from .render import (
    Lighting,
    MeshData,
    RenderObject,
    RenderOutput,
    SceneModel,
    fovy_for_focal,
    intrinsics,
    quat_from_matrix,
    render,
)
from .textures import SOILS, skin_texture, soil_texture
from .tuber import TuberMesh, sample_tuber

GENERATOR = "perception.scenes/1"
LIGHTINGS = ("morning", "noon", "evening")
FULLY_VISIBLE_FRACTION = 0.95


@dataclass
class SceneConfig:
    """Knobs of the scene sampler (defaults: D435i colour stream, mast camera over the bed)."""

    width: int = 640
    height: int = 480
    fx: float = 615.0  # at 640x480; scaled with the height for other sizes
    n_tubers: tuple[int, int] = (2, 6)  # inclusive
    camera_height: tuple[float, float] = (0.62, 0.78)
    camera_xy: tuple[float, float] = (0.5, 0.0)
    wrist_prob: float = 0.15  # closer, more tilted camera
    tuber_region: tuple[float, float, float, float] | None = None  # x0, x1, y0, y1; None: the view
    touch_prob: float = 0.25
    overlap_prob: float = 0.12
    clutter_density: tuple[float, float] = (0.4, 1.6)
    rim_prob: float = 0.4  # chance of soil crumbs along a deeply sunk tuber
    class_probs: dict[str, float] | None = None  # None: tuber.CLASS_PROBS
    banana_prob: float | None = None  # share of strongly bent class A tubers; None: tuber.BANANA_PROB
    max_tuber_width: float | None = None  # m; e.g. the gripper's opening (trials); None: no limit
    texture_size: int = 768
    bed_half: float = 0.55
    depth_noise: DepthNoise = field(default_factory=DepthNoise)

    def validate(self) -> None:
        if not (32 <= self.width <= 4096 and 32 <= self.height <= 4096):
            raise InputError(f"image size {self.width}x{self.height} out of range (32..4096)")
        lo, hi = self.n_tubers
        if not (1 <= lo <= hi <= 20):
            raise InputError(f"n_tubers range {self.n_tubers} invalid (1 <= lo <= hi <= 20)")


@dataclass
class Tuber:
    """A placed tuber: mesh (local frame), pose in the base frame, instance id."""

    id: int
    mesh: TuberMesh
    R: np.ndarray  # base <- local rotation
    t: np.ndarray  # local origin in base
    placement: str
    skin: np.ndarray | None = None  # texture

    @property
    def pose(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T

    def vertices_base(self) -> np.ndarray:
        return self.mesh.vertices @ self.R.T + self.t

    def centreline(self, n: int = 24):
        """Centreline samples in base (n, 3) and the horizontal radius there (n,)."""
        c, rad = self.mesh.centre, self.mesh.ring_radius
        idx = np.linspace(0, len(c) - 1, n).round().astype(int)
        return c[idx] @ self.R.T + self.t, rad[idx]


def _rot(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def _camera_pose(rng: np.random.Generator, cfg: SceneConfig) -> tuple[np.ndarray, str]:
    """T_base_camera of a mast camera (default) or a closer, tilted wrist camera."""
    # Default mounting: image right = base -y, image down = base -x, optical axis = base -z.
    R0 = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    wrist = rng.random() < cfg.wrist_prob
    if wrist:
        height = rng.uniform(0.42, 0.55)
        tilt = np.radians(rng.uniform(5, 15))
        roll = rng.uniform(-np.pi, np.pi)
    else:
        height = rng.uniform(*cfg.camera_height)
        tilt = np.radians(abs(rng.normal(0, 2.0)))
        roll = np.radians(rng.normal(0, 3.0))
    tilt_dir = rng.uniform(0, 2 * np.pi)
    axis = np.array([np.cos(tilt_dir), np.sin(tilt_dir), 0.0])
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R_tilt = np.eye(3) + np.sin(tilt) * K + (1 - np.cos(tilt)) * K @ K
    R = R_tilt @ R0 @ _rot(roll)  # roll about the optical axis, then tilt in the base frame
    # Look at a point near the bed centre: camera = target - z_opt * distance.
    target = np.array([cfg.camera_xy[0] + rng.normal(0, 0.02), cfg.camera_xy[1] + rng.normal(0, 0.02), 0.0])
    z_opt = R[:, 2]
    dist = height / -z_opt[2]
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = target - z_opt * dist
    return T, "wrist" if wrist else "mast"


def _footprint(T: np.ndarray, K: dict, w: int, h: int, inset_px: float = 0.0) -> np.ndarray:
    """Corners (4, 2) of the image on the soil plane z = 0 (base frame)."""
    pts = []
    for u, v in ((inset_px, inset_px), (w - 1 - inset_px, inset_px), (w - 1 - inset_px, h - 1 - inset_px),
                 (inset_px, h - 1 - inset_px)):
        ray = T[:3, :3] @ np.array([(u - K["cx"]) / K["fx"], (v - K["cy"]) / K["fy"], 1.0])
        s = -T[2, 3] / ray[2]
        pts.append((T[:3, 3] + s * ray)[:2])
    return np.array(pts)


def _lighting(rng: np.random.Generator, name: str) -> Lighting:
    if name == "morning":
        elev, colour, inten, amb = rng.uniform(16, 35), (1.0, 0.86, 0.72), rng.uniform(0.6, 0.8), (0.30, 0.30, 0.32)
    elif name == "noon":
        elev, colour, inten, amb = rng.uniform(58, 85), (1.0, 0.98, 0.94), rng.uniform(0.7, 0.9), (0.32, 0.32, 0.33)
    else:
        elev, colour, inten, amb = rng.uniform(10, 22), (1.0, 0.7, 0.48), rng.uniform(0.55, 0.75), (0.28, 0.245, 0.22)
    az = rng.uniform(0, 2 * np.pi)
    e = np.radians(elev)
    d = -np.array([np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.sin(e)])
    k = rng.uniform(0.85, 1.15)  # one factor: a per-channel jitter tints the whole bed
    amb = tuple(float(a * k) for a in amb)
    return Lighting(name, d, tuple(float(c * inten) for c in colour), amb)


class _Bed:
    """Tubers placed so far, with cheap 2D clearance queries on centreline capsules."""

    def __init__(self):
        self.tubers: list[Tuber] = []
        self._lines: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (xy, z, radius)

    def add(self, tb: Tuber):
        c, r = tb.centreline()
        self.tubers.append(tb)
        self._lines.append((c[:, :2], c[:, 2], r))

    def clearance(self, tb: Tuber, skip: tuple[int, ...] = ()) -> float:
        """Smallest horizontal gap between ``tb`` and the placed tubers (negative = overlap)."""
        c, r = tb.centreline()
        xy = c[:, :2]
        best = np.inf
        for i, (xy2, _, r2) in enumerate(self._lines):
            if i in skip:
                continue
            d = np.linalg.norm(xy[:, None] - xy2[None], axis=2) - r[:, None] - r2[None]
            best = min(best, float(d.min()))
        return best

    def free(self, x: float, y: float, rad: float) -> bool:
        for xy, _, r in self._lines:
            if np.min(np.hypot(xy[:, 0] - x, xy[:, 1] - y) - r) < rad + 0.003:
                return False
        return True

    def top_height(self, x: float, y: float) -> float:
        h = 0.0
        for tb, (xy, z, r) in zip(self.tubers, self._lines):
            d = np.hypot(xy[:, 0] - x, xy[:, 1] - y)
            inside = d < r
            if inside.any():
                fl = tb.mesh.spec.flatten
                h = max(h, float(np.max(z[inside] + fl * np.sqrt(r[inside] ** 2 - d[inside] ** 2))))
        return h


class _Region:
    """Where tuber centres go: a convex polygon on the soil (base x, y)."""

    def __init__(self, corners: np.ndarray):
        self.corners = np.asarray(corners, float)
        self.lo, self.hi = self.corners.min(0), self.corners.max(0)

    @classmethod
    def rect(cls, x0: float, x1: float, y0: float, y1: float) -> _Region:
        return cls(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))

    def contains(self, xy, margin: float = 0.0) -> bool:
        c = self.corners
        e = np.roll(c, -1, axis=0) - c
        cross = e[:, 0] * (xy[1] - c[:, 1]) - e[:, 1] * (xy[0] - c[:, 0])
        sign = np.sign(np.sum(e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)))
        dist = sign * cross / np.linalg.norm(e, axis=1)  # > 0 inside
        return bool(np.all(dist >= -margin))

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        for _ in range(100):
            xy = rng.uniform(self.lo, self.hi)
            if self.contains(xy):
                return xy
        return self.corners.mean(0)


def _lying_pitch(rng: np.random.Generator, hc: float, length: float) -> float:
    """Small tilt of a lying tuber that keeps both tips above the soil, so the visible length
    (and the shape class measured from the image) is the true one."""
    lim = min(0.08, float(np.arcsin(min(1.0, 0.8 * hc / (length / 2)))))
    return float(np.clip(rng.normal(0, 0.03), -lim, lim))


def _place(rng, bed: _Bed, mesh: TuberMesh, region: _Region, cfg: SceneConfig, tid: int) -> Tuber | None:
    r = mesh.spec.radius_m
    fl = mesh.spec.flatten
    mode = "free"
    if bed.tubers:
        u = rng.random()
        mode = "touch" if u < cfg.touch_prob else "overlap" if u < cfg.touch_prob + cfg.overlap_prob else "free"
    for attempt in range(60):
        if attempt == 30:
            mode = "free"  # no room to touch / overlap: lie alone
        roll = rng.normal(0, 0.1)
        if mode == "free":
            yaw = rng.uniform(-np.pi, np.pi)
            hc = r * rng.uniform(0.05, 0.8)  # centreline above the soil: the full width stays visible
            pitch = _lying_pitch(rng, hc, mesh.length_m)
            tb = Tuber(tid, mesh, _rot(yaw, pitch, roll), np.array([*region.sample(rng), hc]), mode)
            if bed.clearance(tb) > 0.004:
                return tb
        elif mode == "touch":
            j = int(rng.integers(len(bed.tubers)))
            other = bed.tubers[j]
            ax = other.R[:, 0]
            yaw = np.arctan2(ax[1], ax[0]) + rng.normal(0, 0.3) + (np.pi if rng.random() < 0.5 else 0)
            hc = r * rng.uniform(0.1, 0.8)
            pitch = _lying_pitch(rng, hc, mesh.length_m)
            side = np.array([-ax[1], ax[0]]) * (1 if rng.random() < 0.5 else -1)
            along = np.array([ax[0], ax[1]]) * rng.uniform(-0.4, 0.4) * other.mesh.length_m
            lo, hi = 0.0, r + other.mesh.spec.radius_m + 0.2
            R = _rot(yaw, pitch, roll)
            for _ in range(14):  # bisection on the sideways offset until the gap is ~0
                mid = (lo + hi) / 2
                xy = other.t[:2] + along + side * mid
                gap = bed.clearance(Tuber(tid, mesh, R, np.array([*xy, hc]), mode), skip=tuple(
                    i for i in range(len(bed.tubers)) if i != j))
                lo, hi = (mid, hi) if gap < 0 else (lo, mid)
            xy = other.t[:2] + along + side * hi
            tb = Tuber(tid, mesh, R, np.array([*xy, hc]), mode)
            if bed.clearance(tb, skip=(j,)) > 0.004 and region.contains(xy, margin=0.05):
                return tb
        else:  # overlap: rest across another tuber, one tip on the soil
            j = int(rng.integers(len(bed.tubers)))
            other = bed.tubers[j]
            c, rad = other.centreline()
            i = int(rng.integers(len(c) // 4, 3 * len(c) // 4))
            p = c[i]
            h1 = p[2] + other.mesh.spec.flatten * rad[i] + fl * r * 0.9
            ax = other.R[:, 0]
            yaw = np.arctan2(ax[1], ax[0]) + rng.choice([-1, 1]) * rng.uniform(0.6, 1.57)
            s = rng.uniform(-0.3, 0.3) * mesh.length_m
            a_far = mesh.length_m / 2 * (1 if s >= 0 else -1)
            a_p = -s
            slope = (0.006 - h1) / (a_far - a_p)
            hc = h1 - slope * a_p
            pitch = -np.arctan(slope)
            R = _rot(yaw, pitch, roll)
            xy = p[:2] + R[:2, 0] / np.linalg.norm(R[:2, 0]) * s * np.cos(pitch)
            tb = Tuber(tid, mesh, R, np.array([*xy, hc]), mode)
            if bed.clearance(tb, skip=(j,)) > 0.004:
                return tb
    return None


def _clip_triangles_above(V: np.ndarray, F: np.ndarray):
    """Mesh surface above z = 0 as polygon groups: whole triangles (n, 3, 3) and the clipped
    triangles crossing the plane, as triangles and quads (Sutherland-Hodgman on one plane)."""
    tri = V[F]
    below = tri[:, :, 2] < 0
    nb = below.sum(1)
    tris, quads = [tri[nb == 0]], []
    for t in tri[(nb == 1) | (nb == 2)]:
        poly = []
        for k in range(3):
            a, b = t[k], t[(k + 1) % 3]
            if a[2] >= 0:
                poly.append(a)
            if (a[2] >= 0) != (b[2] >= 0):
                s = a[2] / (a[2] - b[2])
                poly.append(a + s * (b - a))
        (tris if len(poly) == 3 else quads).append(np.array(poly)[None])
    out = [np.concatenate(tris)] if tris else []
    if quads:
        out.append(np.concatenate(quads))
    return out


def _silhouette(polys, T_cb: np.ndarray, K: dict, box: tuple[int, int, int, int]) -> np.ndarray:
    """Rasterized union of projected polygons over the pixel box (u0, v0, u1, v1), inclusive;
    the box may extend beyond the image.

    Rasterized at 2x and reduced by majority: OpenCV fills every pixel an edge touches, OpenGL
    only pixels whose centre is covered; the supersampling removes that half-pixel bias."""
    ss = 2
    u0, v0, u1, v1 = box
    H2, W2 = v1 - v0 + 1, u1 - u0 + 1
    canvas = np.zeros((H2 * ss, W2 * ss), np.uint8)
    shift = 3
    R, t = T_cb[:3, :3], T_cb[:3, 3]
    for group in polys:
        if not len(group):
            continue
        pc = group @ R.T + t  # (n, k, 3)
        pc = pc[np.all(pc[..., 2] > 1e-3, axis=1)]
        # Back faces of a closed (outward-wound) surface are hidden behind its front faces:
        # skip them (camera at the origin of the camera frame). Halves the raster work.
        n = np.cross(pc[:, 1] - pc[:, 0], pc[:, 2] - pc[:, 0])
        pc = pc[np.einsum("ij,ij->i", n, pc[:, 0]) < 0]
        # Sub-pixel j of pixel i has its centre at i - 1/4 + j/2, hence x_ss = 2 u + 1/2.
        uv = np.stack([K["fx"] * pc[..., 0] / pc[..., 2] + K["cx"] - u0,
                       K["fy"] * pc[..., 1] / pc[..., 2] + K["cy"] - v0], -1) * ss + (ss - 1) / 2
        pts = np.round(uv * (1 << shift)).astype(np.int32)
        for p in pts:
            cv2.fillConvexPoly(canvas, p, 1, lineType=cv2.LINE_8, shift=shift)
    return canvas.reshape(H2, ss, W2, ss).sum(axis=(1, 3)) >= (ss * ss) // 2 + 1


def _deproject(u: float, v: float, z: float, K: dict) -> np.ndarray:
    return np.array([(u - K["cx"]) * z / K["fx"], (v - K["cy"]) * z / K["fy"], z])


def _depth_at(depth: np.ndarray, inst: np.ndarray, k: int, u: float, v: float) -> float:
    h, w = depth.shape
    u0, v0 = int(np.floor(u)), int(np.floor(v))
    if 0 <= u0 < w - 1 and 0 <= v0 < h - 1 and np.all(inst[v0:v0 + 2, u0:u0 + 2] == k):
        a, b = u - u0, v - v0
        d = depth[v0:v0 + 2, u0:u0 + 2].astype(np.float64)
        return float((1 - a) * (1 - b) * d[0, 0] + a * (1 - b) * d[0, 1] + (1 - a) * b * d[1, 0] + a * b * d[1, 1])
    return float(depth[min(max(int(round(v)), 0), h - 1), min(max(int(round(u)), 0), w - 1)])


def _r(x, nd: int = 6):
    return [round(float(a), nd) for a in np.asarray(x).ravel()]


@dataclass
class Scene:
    """One generated scene in memory (arrays as written to the PNGs, plus noise-free depth)."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32, with sensor noise and holes (0)
    depth_clean_m: np.ndarray  # (H, W) float32, noise-free rendered depth
    instance: np.ndarray  # (H, W) uint16
    mask: np.ndarray  # (H, W) uint8 0/255
    camera: dict  # camera YAML content
    gt: dict
    meshes: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]  # id -> (V_base, F, uv)


def _rng(rng_or_seed) -> tuple[np.random.Generator, list]:
    """Generator and the seed to record (an int or tuple of ints >= 0; [] for a Generator)."""
    if isinstance(rng_or_seed, np.random.Generator):
        return rng_or_seed, []
    seq = [rng_or_seed] if isinstance(rng_or_seed, (int, np.integer)) else rng_or_seed
    if (not isinstance(seq, (tuple, list)) or not seq
            or not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x >= 0 for x in seq)):
        raise InputError(f"seed must be an int >= 0, a tuple of such ints or a numpy Generator, got {rng_or_seed!r}")
    seed = [int(x) for x in seq]
    return np.random.default_rng(np.random.SeedSequence(seed)), seed


def _config(config: SceneConfig | None, width: int | None, height: int | None) -> SceneConfig:
    """``config`` (default SceneConfig()) with the image size overridden where given."""
    cfg = config or SceneConfig()
    if width is not None or height is not None:
        cfg = SceneConfig(**{**cfg.__dict__, "width": width or cfg.width, "height": height or cfg.height})
    cfg.validate()
    return cfg


def _tuber_gt(tb: Tuber, out: RenderOutput, K: dict, T_bc: np.ndarray, occluder: np.ndarray) -> dict:
    """Ground truth of one tuber (gt/STEM.json entry) from the render ``out`` (pixels, camera
    and base frame, metres); ``occluder`` marks pixels showing anything but the soil."""
    inst = out.instance
    H, W = inst.shape
    T_cb = np.linalg.inv(T_bc)
    k = tb.id
    V = tb.vertices_base()
    F = tb.mesh.faces
    sel = inst == k
    vis = int(sel.sum())
    # Unburied projected area from the exact clipped mesh, on a padded canvas.
    polys = _clip_triangles_above(V, F)
    pc = V @ T_cb[:3, :3].T + T_cb[:3, 3]
    uu = K["fx"] * pc[:, 0] / pc[:, 2] + K["cx"]
    vv = K["fy"] * pc[:, 1] / pc[:, 2] + K["cy"]
    bu0, bv0 = int(np.floor(uu.min())) - 1, int(np.floor(vv.min())) - 1
    bu1, bv1 = int(np.ceil(uu.max())) + 1, int(np.ceil(vv.max())) + 1
    sil_box = _silhouette(polys, T_cb, K, (bu0, bv0, bu1, bv1))
    sil_in = np.zeros((H, W), bool)  # the part inside the image
    iu0, iv0, iu1, iv1 = max(bu0, 0), max(bv0, 0), min(bu1, W - 1), min(bv1, H - 1)
    if iu0 <= iu1 and iv0 <= iv1:
        sil_in[iv0:iv1 + 1, iu0:iu1 + 1] = sil_box[iv0 - bv0:iv1 - bv0 + 1, iu0 - bu0:iu1 - bu0 + 1]
    projected = int(sil_box.sum())
    cut = projected - int(sil_in.sum())
    # Pixels of the silhouette (shrunk by 1 px against rasterization differences) showing
    # another object in front.
    core = cv2.erode(sil_in.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    occ = int(np.sum(core & ~sel & occluder))
    on_border = bool(vis and (sel[0].any() or sel[-1].any() or sel[:, 0].any() or sel[:, -1].any()))
    touches_border = on_border or cut > 0
    denom = vis + occ + cut
    vis_frac = vis / denom if denom else 0.0
    tri = V[F]
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    buried = float(np.sum(areas * (tri[:, :, 2] < 0).mean(1)) / areas.sum())
    axis_b = tb.R[:, 0]
    axis_c = T_cb[:3, :3] @ axis_b
    if axis_c[0] < -1e-9 or (abs(axis_c[0]) <= 1e-9 and axis_c[1] < 0):
        axis_c, axis_b = -axis_c, -axis_b
    g = {"id": k, "visible_px": vis}
    if vis:
        mom = cv2.moments(sel.astype(np.uint8), binaryImage=True)
        u, v = mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]
        z = _depth_at(out.depth_m, inst, k, u, v)
        p_c = _deproject(u, v, z, K)
        ur, vr = min(max(int(round(u)), 0), W - 1), min(max(int(round(v)), 0), H - 1)
        outside = bool(inst[vr, ur] != k)
        g.update(pixel=_r([u, v], 4), point_camera=_r(p_c), point_base=_r(T_bc[:3, :3] @ p_c + T_bc[:3, 3]),
                 centroid_outside=outside, nearest_contour_pixel=None, point_nearest_camera=None,
                 point_nearest_base=None)
        if outside:
            ys, xs = np.nonzero(sel)
            i = int(np.argmin((xs - u) ** 2 + (ys - v) ** 2))
            pn = _deproject(xs[i], ys[i], float(out.depth_m[ys[i], xs[i]]), K)
            g.update(nearest_contour_pixel=[int(xs[i]), int(ys[i])], point_nearest_camera=_r(pn),
                     point_nearest_base=_r(T_bc[:3, :3] @ pn + T_bc[:3, 3]))
        ys, xs = np.nonzero(sel)
        g["bbox"] = [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())]
        ring = cv2.dilate(sel.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~sel
        g["adjacent_ids"] = sorted(int(a) for a in np.unique(inst[ring]) if a not in (0, k))
    else:
        g.update(pixel=None, point_camera=None, point_base=None, centroid_outside=False,
                 nearest_contour_pixel=None, point_nearest_camera=None, point_nearest_base=None,
                 bbox=None, adjacent_ids=[])
    m = tb.mesh
    g.update(
        axis_camera=_r(axis_c), axis_base=_r(axis_b), length_m=round(m.length_m, 6), width_m=round(m.width_m, 6),
        shape_class=m.shape_class, curvature=round(m.spec.curvature, 5),
        sagitta_m=round(m.sagitta_m, 6),
        visible_fraction=round(vis_frac, 4), buried_fraction=round(buried, 4), unburied_px=vis + occ + cut,
        projected_px=projected,
        occluded_px=occ, cut_px=cut, touches_border=touches_border,
        fully_visible=bool(not touches_border and vis_frac >= FULLY_VISIBLE_FRACTION),
        placement=tb.placement, pose_base=[_r(row, 9) for row in tb.pose],
    )
    return g


@dataclass
class SceneLayout:
    """A sampled scene before it is rendered: camera, light, soil, tubers and clutter, in the
    robot base frame (metres). A physics engine may move the tubers (``Tuber.R`` / ``t``) and
    clutter items (``pos`` / ``quat``) before :func:`render_layout` draws them, so the image
    shows where they came to rest (:mod:`sp_motion.sim`). ``rng`` is the scene's generator,
    partly consumed; :func:`render_layout` draws the sensor noise from it."""

    cfg: SceneConfig
    rng: np.random.Generator
    seed: list
    K: dict
    fovy: float
    T_bc: np.ndarray
    cam_mode: str
    soil: str
    light: Lighting
    tubers: list[Tuber]
    items: list
    soil_img: np.ndarray


def sample_layout(rng_or_seed=0, width: int | None = None, height: int | None = None,
                  config: SceneConfig | None = None) -> SceneLayout:
    """Sample one scene's layout (what :func:`generate_scene` renders), nothing rendered yet."""
    cfg = _config(config, width, height)
    rng, seed = _rng(rng_or_seed)
    W, H = cfg.width, cfg.height
    f = cfg.fx * H / 480.0
    fovy = fovy_for_focal(H, f)
    K = intrinsics(W, H, fovy)
    T_bc, cam_mode = _camera_pose(rng, cfg)
    soil = SOILS[int(rng.integers(2))]
    light = _lighting(rng, LIGHTINGS[int(rng.integers(3))])

    # Tubers.
    if cfg.tuber_region is not None:
        region = _Region.rect(*cfg.tuber_region)
    else:  # the camera's view of the soil, inset a little (tubers may still cross the border)
        region = _Region(_footprint(T_bc, K, W, H, inset_px=0.08 * min(W, H)))
    probs = cfg.class_probs
    names = list(probs) if probs else None
    bed = _Bed()
    n = int(rng.integers(cfg.n_tubers[0], cfg.n_tubers[1] + 1))
    for _ in range(1, n + 1):
        target = (names[rng.choice(len(names), p=np.array(list(probs.values())) / sum(probs.values()))]
                  if names else None)
        mesh = sample_tuber(rng, target, banana_prob=cfg.banana_prob, max_width=cfg.max_tuber_width)
        tb = _place(rng, bed, mesh, region, cfg, len(bed.tubers) + 1)
        if tb is not None:
            bed.add(tb)
    soil_img, soil_rgb = soil_texture(rng, soil, cfg.texture_size, tuple(light.direction))
    for tb in bed.tubers:
        tb.skin, _ = skin_texture(rng, soil_rgb)

    fp_all = _footprint(T_bc, K, W, H, inset_px=-0.05 * min(W, H))
    area = (fp_all[:, 0].min(), fp_all[:, 0].max(), fp_all[:, 1].min(), fp_all[:, 1].max())
    density = rng.uniform(*cfg.clutter_density)
    items = clutter_mod.sample_clutter(rng, area, soil, bed.free, bed.top_height, density=density)
    for tb in bed.tubers:  # soil heaped against deeply sunk tubers
        if density > 0 and tb.t[2] < 0.5 * tb.mesh.spec.radius_m and rng.random() < cfg.rim_prob:
            c, rad = tb.centreline()
            items += clutter_mod.soil_rim(rng, c[:, :2], rad, soil, int(rng.integers(3, 9)))
    return SceneLayout(cfg, rng, seed, K, fovy, T_bc, cam_mode, soil, light, bed.tubers, items, soil_img)


def render_layout(layout: SceneLayout) -> Scene:
    """Render and annotate a layout (the second half of :func:`generate_scene`)."""
    cfg, rng, seed, K, fovy, T_bc = layout.cfg, layout.rng, layout.seed, layout.K, layout.fovy, layout.T_bc
    cam_mode, soil, light, items, soil_img = layout.cam_mode, layout.soil, layout.light, layout.items, layout.soil_img
    W, H = cfg.width, cfg.height
    bed = _Bed()
    for tb in layout.tubers:
        bed.add(tb)
    objects: list[RenderObject] = []
    for tb in bed.tubers:
        m = tb.mesh
        objects.append(RenderObject(
            f"tuber_{tb.id}", "mesh", tb.t, quat_from_matrix(tb.R), (1, 1, 1, 1),
            mesh=MeshData(m.vertices, m.faces, m.normals, m.texcoords), texture=tb.skin,
            instance=tb.id, specular=float(rng.uniform(0.15, 0.35)), shininess=float(rng.uniform(0.2, 0.5))))
    for i, it in enumerate(items):
        objects.append(RenderObject(
            f"{it.kind}_{i}", it.geom, it.pos, it.quat, it.rgba, size=it.size,
            mesh=MeshData(it.vertices, it.faces, shell=it.shell) if it.geom == "mesh" else None,
            specular=0.05 if it.kind != "leaf" else 0.2, shininess=0.1))
    bed_center = (float(T_bc[0, 3]), float(T_bc[1, 3]))
    model = SceneModel(W, H, fovy, T_bc, soil_img, bed_center, cfg.bed_half, light, objects)
    out = render(model)

    depth_noisy = apply_depth_noise(out.depth_m, rng, K["fx"], cfg.depth_noise)
    rgb = apply_color_noise(out.rgb, rng)
    inst = out.instance
    mask = np.where(inst > 0, 255, 0).astype(np.uint8)
    camera = {"width": W, "height": H, **{k: round(v, 6) for k, v in K.items()}, "depth_scale": 0.001,
              "T_base_camera": [_r(row, 9) for row in T_bc]}  # ideal pinhole: no distortion key

    soil_gid = 0
    occluder = (out.geom_ids >= 0) & (out.geom_ids != soil_gid)
    tubers_gt, meshes = [], {}
    for tb in bed.tubers:
        meshes[tb.id] = (tb.vertices_base(), tb.mesh.faces, tb.mesh.texcoords)
        tubers_gt.append(_tuber_gt(tb, out, K, T_bc, occluder))

    counts = {kind: sum(1 for it in items if it.kind == kind) for kind in clutter_mod.CLUTTER_KINDS}
    gt = {
        "generator": GENERATOR, "seed": seed, "width": W, "height": H, "soil": soil, "lighting": light.name,
        "light": {"direction_base": _r(light.direction), "diffuse": _r(light.diffuse, 4),
                  "ambient": _r(light.ambient, 4)},
        "camera_mode": cam_mode, "n_tubers": len(bed.tubers),
        "soil_bed": {"center": [bed_center[0], bed_center[1], 0.0], "half_size": [cfg.bed_half, cfg.bed_half],
                     "plane_z": 0.0},
        "clutter": counts, "tubers": tubers_gt,
    }
    return Scene(rgb, depth_noisy, out.depth_m, inst, mask, camera, gt, meshes)


def generate_scene(rng_or_seed=0, width: int | None = None, height: int | None = None,
                   config: SceneConfig | None = None) -> Scene:
    """Sample, render and annotate one scene (size: width/height, else config's, else 640x480).

    Same seed and config => identical arrays (on the same Mesa / MuJoCo build)."""
    return render_layout(sample_layout(rng_or_seed, width, height, config))


def write_scene(scene: Scene, out_dir: str | Path, stem: str, labelme: bool = False, meshes: bool = False,
                clean_depth: bool = False) -> None:
    """Write one scene in the shared folder layout (rgb/ depth/ mask/ instance/ camera/ gt/ and,
    when asked, labelme/, mesh/STEM/tuber_K.obj, depth_clean/ = noise-free depth in mm)."""
    import yaml

    out = Path(out_dir)
    for sub in ("rgb", "depth", "mask", "instance", "camera", "gt"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    _imwrite(out / "rgb" / f"{stem}.png", cv2.cvtColor(scene.rgb, cv2.COLOR_RGB2BGR))
    depth_mm = np.clip(np.round(scene.depth_m * 1000.0), 0, 65535).astype(np.uint16)
    _imwrite(out / "depth" / f"{stem}.png", depth_mm)
    if clean_depth:
        (out / "depth_clean").mkdir(exist_ok=True)
        _imwrite(out / "depth_clean" / f"{stem}.png",
                 np.clip(np.round(scene.depth_clean_m * 1000.0), 0, 65535).astype(np.uint16))
    _imwrite(out / "mask" / f"{stem}.png", scene.mask)
    _imwrite(out / "instance" / f"{stem}.png", scene.instance.astype(np.uint16))
    atomic_write(out / "camera" / f"{stem}.yaml",
                 yaml.safe_dump(scene.camera, sort_keys=False, default_flow_style=None))
    atomic_write(out / "gt" / f"{stem}.json", json.dumps(scene.gt, indent=1) + "\n")
    if labelme:
        from .labelme import to_labelme

        (out / "labelme").mkdir(exist_ok=True)
        doc = to_labelme(scene.instance, image_path=f"../rgb/{stem}.png")
        atomic_write(out / "labelme" / f"{stem}.json", json.dumps(doc, indent=1) + "\n")
    if meshes:
        mdir = out / "mesh" / stem
        mdir.mkdir(parents=True, exist_ok=True)
        for k, (V, F, uv) in scene.meshes.items():
            write_obj(mdir / f"tuber_{k}.obj", V, F, uv)


def write_obj(path: Path, V: np.ndarray, F: np.ndarray, uv: np.ndarray | None = None) -> None:
    """Wavefront OBJ (vertices in metres, base frame; faces 1-based)."""
    lines = ["# sp_motion generated tuber, base frame, metres"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
    if uv is not None:
        lines += [f"vt {a:.5f} {b:.5f}" for a, b in uv]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in F]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    atomic_write(path, "\n".join(lines) + "\n")


def _imwrite(path: Path, img: np.ndarray) -> None:
    """``cv2.imwrite`` made atomic (same bytes; OutputError naming the file on failure)."""
    atomic_imwrite(path, img)


def generate_dataset(out_dir: str | Path, n: int, seed: int = 0, width: int | None = None,
                     height: int | None = None, labelme: bool = False, meshes: bool = False,
                     progress: bool = True, config: SceneConfig | None = None, start: int = 0,
                     clean_depth: bool = False, workers: int = 1, ray_address: str | None = None) -> list[str]:
    """Generate ``n`` scenes into ``out_dir`` (stems ``%05d`` of start..start+n-1); scene i uses
    seed [seed, i], so a scene does not depend on n or on how a run is split. Returns the stems.

    ``workers > 1`` renders the scenes as Ray tasks on a local Ray with that many CPUs,
    ``ray_address`` on an existing cluster: each task renders and encodes one scene (the same
    :func:`write_scene`, into a temporary folder) and returns the files' bytes, which this
    process writes, so the folder is byte-identical to the serial run's and the workers need
    no shared file system."""
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n must be a positive integer, got {n!r}")
    if not isinstance(start, (int, np.integer)) or start < 0:
        raise InputError(f"start must be an integer >= 0, got {start!r}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InputError(f"workers must be an integer >= 1, got {workers!r}")
    _rng(seed)  # validates the seed
    cfg = _config(config, width, height)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file in the way, no permission
        raise SceneError(f"cannot create the output folder '{out}': {exc.strerror or exc}") from exc
    stems = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc="scenes", unit="scene")
    classes: dict[str, int] = {}
    opts = dict(labelme=labelme, meshes=meshes, clean_depth=clean_depth)
    try:
        if workers == 1 and ray_address is None:
            for i in range(start, start + n):
                stem = f"{i:05d}"
                scene = generate_scene((seed, i), config=cfg)
                write_scene(scene, out, stem, **opts)
                for t in scene.gt["tubers"]:
                    classes[t["shape_class"]] = classes.get(t["shape_class"], 0) + 1
                stems.append(stem)
                if bar is not None:
                    bar.update(1)
        else:
            for stem, files, shape_classes in _ray_scenes(range(start, start + n), seed, cfg, opts, workers,
                                                          ray_address):
                for rel, data in files.items():
                    (out / rel).parent.mkdir(parents=True, exist_ok=True)
                    atomic_write(out / rel, data)
                for c in shape_classes:
                    classes[c] = classes.get(c, 0) + 1
                stems.append(stem)
                if bar is not None:
                    bar.update(1)
            stems.sort()
    finally:
        if bar is not None:
            bar.close()
    settings = {k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v) for k, v in cfg.__dict__.items()}
    index = {"generator": GENERATOR, "seed": seed, "n": n, "start": start, "width": cfg.width, "height": cfg.height,
             "labelme": labelme, "meshes": meshes, "clean_depth": clean_depth, "stems": stems,
             "shape_classes": dict(sorted(classes.items())),
             "config": json.loads(json.dumps(settings))}
    _merge_split_run(out, index)
    atomic_write(out / "index.json", json.dumps(index, indent=1) + "\n")
    return stems


def scene_files(seed, i: int, cfg: SceneConfig, opts: dict) -> tuple[str, dict[str, bytes], list[str]]:
    """Scene ``i`` of data set ``seed`` as the files :func:`write_scene` writes: (stem, relative
    path -> bytes, shape classes of its tubers)."""
    import tempfile

    stem = f"{i:05d}"
    scene = generate_scene((seed, i), config=cfg)
    with tempfile.TemporaryDirectory(prefix="scene_") as tmp:
        write_scene(scene, tmp, stem, **opts)
        files = {p.relative_to(tmp).as_posix(): p.read_bytes() for p in sorted(Path(tmp).rglob("*")) if p.is_file()}
    return stem, files, [t["shape_class"] for t in scene.gt["tubers"]]


def _scene_task(seed, i, cfg, opts):
    """:func:`scene_files` in a Ray worker, OpenCV single-threaded (workers share the CPUs)."""
    cv2.setNumThreads(1)
    return scene_files(seed, i, cfg, opts)


def _ray_scenes(indices, seed, cfg, opts, workers, address):
    """Yield :func:`scene_files` of every index as Ray tasks finish (any order)."""
    from sp_motion.sim.trials import _ray_init

    ray, owned = _ray_init(workers, address)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_scene_task)
        cfg_ref = ray.put(cfg)
        pending = [task.remote(seed, i, cfg_ref, opts) for i in indices]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = getattr(exc, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from None
                    raise
    finally:
        if owned:
            ray.shutdown()


def _merge_split_run(out: Path, index: dict) -> None:
    """Extend ``index`` by the stems of an earlier run into ``out`` with the same settings
    (a run split with --start); an index of other settings is replaced, as before."""
    from sp_motion.fileio import read_text

    if not (out / "index.json").is_file():
        return
    text = read_text(out / "index.json", "scene index")  # not UTF-8: an InputError naming it
    try:
        old = json.loads(text)
    except ValueError:
        return
    same = ("generator", "seed", "width", "height", "labelme", "meshes", "clean_depth", "config")
    if not isinstance(old, dict) or any(old.get(k) != index[k] for k in same):
        return
    stems = sorted(set(old.get("stems", [])) | set(index["stems"]))
    classes: dict[str, int] = {}
    for stem in stems:  # recount from the gt files: the runs may overlap
        gt = out / "gt" / f"{stem}.json"
        for t in json.loads(read_text(gt, "ground truth"))["tubers"] if gt.is_file() else []:
            classes[t["shape_class"]] = classes.get(t["shape_class"], 0) + 1
    index.update(stems=stems, n=len(stems), start=min(int(s) for s in stems),
                 shape_classes=dict(sorted(classes.items())))


# The bundled demo scene (perception/assets/demo_scene): a few tubers, one bent, where the
# arms can reach them (x 0.4-0.6 m, |y| <= 0.15 m in front of the base), mast camera.
DEMO_CONFIG = SceneConfig(n_tubers=(4, 4), wrist_prob=0.0, tuber_region=(0.42, 0.58, -0.13, 0.13),
                          touch_prob=0.3, overlap_prob=0.0, clutter_density=(0.8, 0.8),
                          class_probs={"A": 0.5, "B": 0.25, "C": 0.25}, banana_prob=0.0)
DEMO_SEED = (2024, 0)


def demo_ok(scene: Scene) -> bool:
    """Demo scene requirements: 4 visible, reachable tubers incl. a bent one and a touching
    pair, at least two shape classes, no border cuts."""
    ts = scene.gt["tubers"]
    if len(ts) != 4 or not any(t["curvature"] >= 1.05 for t in ts):
        return False
    # A mix: at least two shape classes, a touching pair and two tubers lying alone.
    if len({t["shape_class"] for t in ts}) < 2 or sum(not t["adjacent_ids"] for t in ts) not in (2, 3):
        return False
    for t in ts:
        if t["pixel"] is None or t["touches_border"] or t["visible_fraction"] < 0.6:
            return False
        x, y, _ = t["point_base"]
        if not (0.4 <= x <= 0.6 and -0.15 <= y <= 0.15):
            return False
    return True


def write_demo_scene(out_dir: str | Path, seed: tuple[int, int] = DEMO_SEED) -> str:
    """(Re)make the bundled demo scene: the first scene from ``seed`` on that passes demo_ok."""
    base, i = seed
    for k in range(i, i + 200):
        scene = generate_scene((base, k), config=DEMO_CONFIG)
        if demo_ok(scene):
            break
    else:
        raise SceneError("no demo scene found in 200 seeds")
    stem = "00000"
    write_scene(scene, out_dir, stem, labelme=True, meshes=True)
    index = {"generator": GENERATOR, "seed": [base, k], "n": 1, "width": DEMO_CONFIG.width,
             "height": DEMO_CONFIG.height, "labelme": True, "meshes": True, "stems": [stem],
             "note": "made by perception.scenes.generate.write_demo_scene"}
    atomic_write(Path(out_dir) / "index.json", json.dumps(index, indent=1) + "\n")
    return stem
