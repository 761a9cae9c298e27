"""Procedural sweet-potato (spindle) meshes with known length, width, curvature and shape class.

Tuber local frame (metres): origin at the midpoint of the chord joining the two centreline
end points, x along that chord (the true principal axis), y towards the side the tuber bends
to, z = x × y ("up" when the tuber lies flat). The centreline is a circular arc in the x-y
plane; cross-sections are (slightly flattened, bumpy) ellipses around it whose radius follows
a spindle profile that vanishes at both tips.

Dimensions follow seed 000 Table 4 (via :func:`perception.shape.classify_shape`):
``length_m`` = extent of the mesh along the chord axis, ``width_m`` = largest cross-section
diameter (max over rings of the widest vertex pair, measured perpendicular to the centreline),
``curvature`` = centreline arc length / chord length (1.0 straight; seed 000 quotes ~1.05 for
a good spindle).  Samples are drawn well inside each class region (margins checked against
±4 % length and ±6 % width errors) so that a classifier with mm-level noise agrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.shape import classify_shape

# Class mix of a generated bed. Seed 000 reports 80/10/10 % for A/B/C in its trials; we
# over-sample B, C and unclassified so a data set of a few hundred scenes covers all of them.
CLASS_PROBS = {"A": 0.5, "B": 0.2, "C": 0.2, "unclassified": 0.1}

# Relative measurement errors a sample must survive without changing class.
_L_MARGIN = 0.04
_W_MARGIN = 0.06


@dataclass(frozen=True)
class TuberSpec:
    """Shape parameters of one tuber (metres, dimensionless ratios)."""

    chord_m: float  # distance between the two centreline tips
    radius_m: float  # peak cross-section radius (horizontal semi-axis)
    curvature: float  # arc length / chord, >= 1
    peak_at: float  # position of the thickest ring along the centreline, in (0, 1)
    bluntness: float  # spindle profile exponent: small = blunt/round, large = pointed
    flatten: float  # vertical / horizontal semi-axis of the cross-section
    bumpiness: float  # relative amplitude of the low-frequency surface bumps
    target_class: str


@dataclass
class TuberMesh:
    """Triangle mesh of a tuber in its local frame, with its ground-truth dimensions."""

    spec: TuberSpec
    vertices: np.ndarray  # (N, 3) float64, local frame
    faces: np.ndarray  # (F, 3) int32
    normals: np.ndarray  # (N, 3) unit, outward
    texcoords: np.ndarray  # (N, 2) in [0, 1]: u along the centreline, v around it
    centre: np.ndarray  # (rings, 3) centreline samples, local frame
    ring_radius: np.ndarray  # (rings,) horizontal cross-section radius
    length_m: float
    width_m: float
    shape_class: str

    @property
    def sagitta_m(self) -> float:
        """Bow height of the centreline above its chord."""
        return float(np.ptp(self.centre[:, 1]))

    @property
    def curvature(self) -> float:
        return self.spec.curvature


# Uniform ranges (length m, L/W, curvature, profile bluntness) well inside each Table 4 region;
# class A is drawn in sample_spec (its width and bend are coupled).
_RANGES = {
    "B": {"length": (0.10, 0.15), "ratio": (1.35, 1.65), "curvature": (1.0, 1.05), "bluntness": (0.4, 0.7)},
    "C": {"length": (0.065, 0.105), "ratio": (0.92, 1.1), "curvature": (1.0, 1.02), "bluntness": (0.3, 0.5)},
    # Slender but short: fails A on length, B and C on L/W.
    "unclassified": {"length": (0.13, 0.165), "ratio": (2.1, 3.2), "curvature": (1.0, 1.08), "bluntness": (0.4, 0.7)},
}
BANANA_PROB = 0.12  # share of class A tubers bent like a banana (centroid may leave the mask)


def sample_spec(rng: np.random.Generator, target_class: str | None = None,
                banana_prob: float | None = None) -> TuberSpec:
    """Random spindle parameters for ``target_class`` (drawn from CLASS_PROBS when None).

    ``banana_prob`` overrides BANANA_PROB (1.0: every class A tuber is strongly bent)."""
    if target_class is None:
        names = list(CLASS_PROBS)
        target_class = names[rng.choice(len(names), p=list(CLASS_PROBS.values()))]
    if target_class == "A":
        length = rng.uniform(0.20, 0.28)
        banana = BANANA_PROB if banana_prob is None else banana_prob
        u = rng.random()
        # Thin banana shapes: the mask centroid may fall outside the mask (the case seed 001's
        # nearest-contour point is for); a quarter of the others are visibly bent.
        if u < banana:
            curv, w_max = rng.uniform(1.4, 1.6), 0.05
        elif u < banana + (1 - banana) * 0.26:
            curv, w_max = rng.uniform(1.03, 1.09), 0.075
        else:
            curv, w_max = rng.uniform(1.0, 1.04), 0.085
        width = rng.uniform(0.045, min(w_max, length / 2.3))
        ratio = length / width
        bluntness = rng.uniform(0.4, 0.75)
    elif target_class in _RANGES:
        lo_hi = _RANGES[target_class]
        length, ratio, curv, bluntness = (rng.uniform(*lo_hi[k]) for k in ("length", "ratio", "curvature", "bluntness"))
    else:
        from sp_motion.errors import InputError

        raise InputError(f"unknown shape class {target_class!r}; expected one of {sorted(CLASS_PROBS)}")
    width = length / ratio
    return TuberSpec(
        chord_m=float(length * 0.97),  # tips are slightly inside the extent for bent tubers
        radius_m=float(width / 2),
        curvature=float(curv),
        peak_at=float(rng.uniform(0.4, 0.6)),
        bluntness=float(bluntness),
        flatten=float(rng.uniform(0.85, 1.0)),
        bumpiness=float(rng.uniform(0.0, 0.06)),
        target_class=target_class,
    )


def _arc(chord: float, curvature: float, t: np.ndarray):
    """Centreline points (x, y) and unit tangents of a circular arc with the given chord."""
    if curvature <= 1.0 + 1e-6:
        x = (t - 0.5) * chord
        return np.stack([x, np.zeros_like(x)], 1), np.tile([1.0, 0.0], (len(t), 1))
    # Solve arc/chord = phi / sin(phi) for the half-angle phi (Newton; monotone on (0, pi)).
    phi = np.sqrt(6 * (curvature - 1))
    for _ in range(30):
        f = phi / np.sin(phi) - curvature
        df = (np.sin(phi) - phi * np.cos(phi)) / np.sin(phi) ** 2
        phi = min(max(phi - f / df, 1e-4), np.pi - 1e-3)
    radius = chord / (2 * np.sin(phi))
    ang = (t - 0.5) * 2 * phi  # angle from the arc apex
    # Arc bulging towards +y: apex at y = sagitta, tips at y = 0.
    x = radius * np.sin(ang)
    y = radius * (np.cos(ang) - np.cos(phi))
    tang = np.stack([np.cos(ang), -np.sin(ang)], 1)
    return np.stack([x, y], 1), tang


def build_mesh(spec: TuberSpec, rng: np.random.Generator, rings: int = 40, sectors: int = 28) -> TuberMesh:
    """Triangulate ``spec``; the surface bumps are drawn from ``rng``."""
    # Cosine spacing puts more rings near the tips, where the radius changes fastest.
    t = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, rings + 2))[1:-1]
    centre, tang = _arc(spec.chord_m, spec.curvature, t)
    # Spindle profile: sin(pi s)^p with s = t warped so that the peak sits at peak_at.
    a = np.log(0.5) / np.log(spec.peak_at)
    s = t**a
    profile = np.sin(np.pi * s) ** spec.bluntness
    theta = np.linspace(0, 2 * np.pi, sectors + 1)  # last column duplicates the seam (texture)
    # Low-frequency bumps: a few random harmonics in (t, theta), periodic in theta.
    bumps = np.zeros((rings, sectors + 1))
    for _ in range(4):
        k_t, k_th = rng.uniform(1, 5), rng.integers(1, 4)
        ph1, ph2 = rng.uniform(0, 2 * np.pi, 2)
        bumps += np.sin(2 * np.pi * k_t * t[:, None] + ph1) * np.cos(k_th * theta[None, :] + ph2)
    radius = spec.radius_m * profile[:, None] * (1 + spec.bumpiness * bumps / 2)
    normal2d = np.stack([-tang[:, 1], tang[:, 0]], 1)  # in-plane normal (towards +y at apex)
    cos, sin = np.cos(theta)[None, :], np.sin(theta)[None, :]
    grid = np.empty((rings, sectors + 1, 3))
    grid[..., 0] = centre[:, None, 0] + radius * cos * normal2d[:, None, 0]
    grid[..., 1] = centre[:, None, 1] + radius * cos * normal2d[:, None, 1]
    grid[..., 2] = radius * sin * spec.flatten
    # Tips: one vertex each, on the centreline extended by a little rounding.
    tip0 = np.array([*(centre[0] - tang[0] * spec.radius_m * 0.08), 0.0])
    tip1 = np.array([*(centre[-1] + tang[-1] * spec.radius_m * 0.08), 0.0])

    # Normals from the grid (finite differences), periodic in theta.
    g = grid[:, :-1]
    d_t = np.gradient(g, axis=0)
    d_th = np.roll(g, -1, axis=1) - np.roll(g, 1, axis=1)
    n = np.cross(d_t, d_th)
    n /= np.linalg.norm(n, axis=2, keepdims=True) + 1e-12
    # Orientation: outward = away from the centreline.
    out = g - np.concatenate([centre, np.zeros((rings, 1))], 1)[:, None, :]
    n *= np.sign(np.sum(n * out, axis=2, keepdims=True) + 1e-15)
    normals = np.concatenate([n, n[:, :1]], 1).reshape(-1, 3)

    nv = rings * (sectors + 1)
    verts = np.concatenate([grid.reshape(-1, 3), tip0[None], tip1[None]])
    normals = np.concatenate([normals, -np.r_[tang[0], 0][None], np.r_[tang[-1], 0][None]])
    uv = np.concatenate([
        np.stack(np.meshgrid(t, theta / (2 * np.pi), indexing="ij"), -1).reshape(-1, 2),
        [[0.0, 0.5], [1.0, 0.5]],
    ])
    idx = np.arange(nv).reshape(rings, sectors + 1)
    a0, b0 = idx[:-1, :-1], idx[:-1, 1:]
    c0, d0 = idx[1:, :-1], idx[1:, 1:]
    quads = np.concatenate([np.stack([a0, c0, d0], -1).reshape(-1, 3), np.stack([a0, d0, b0], -1).reshape(-1, 3)])
    j = np.arange(sectors)
    cap0 = np.stack([np.full(sectors, nv), idx[0, j + 1], idx[0, j]], 1)
    cap1 = np.stack([np.full(sectors, nv + 1), idx[-1, j], idx[-1, j + 1]], 1)
    faces = np.concatenate([quads, cap0, cap1]).astype(np.int32)
    # Make the winding agree with the outward normals (MuJoCo culls back faces).
    tri = verts[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if np.sum(fn * normals[faces].mean(1)) < 0:
        faces = faces[:, ::-1].copy()

    length = float(np.ptp(verts[:, 0]))
    # Widest cross-section: max over rings of the largest vertex pair distance in the ring.
    ring_pts = grid[:, :-1]
    half = sectors // 2
    diam = np.linalg.norm(ring_pts - np.roll(ring_pts, half, axis=1), axis=2).max()
    width = float(diam)
    centre3 = np.concatenate([centre, np.zeros((rings, 1))], 1)
    ring_r = np.linalg.norm(ring_pts[..., :2] - centre[:, None, :], axis=2).max(1)
    return TuberMesh(spec, verts, faces, normals, uv, centre3, ring_r, length, width, classify_shape(length, width))


def robust_class(length_m: float, width_m: float) -> str | None:
    """The class if it stays the same under ±_L_MARGIN length and ±_W_MARGIN width errors."""
    classes = {
        classify_shape(length_m * (1 + dl), width_m * (1 + dw))
        for dl in (-_L_MARGIN, 0, _L_MARGIN)
        for dw in (-_W_MARGIN, 0, _W_MARGIN)
    }
    return classes.pop() if len(classes) == 1 else None


def sample_tuber(rng: np.random.Generator, target_class: str | None = None, max_tries: int = 50,
                 banana_prob: float | None = None, max_width: float | None = None) -> TuberMesh:
    """A tuber mesh whose measured class equals the target class with a safe margin.

    ``max_width`` (m): no wider than this (e.g. what a gripper can take). A wider B, C or
    unclassified sample is scaled down as a whole (their classes depend on L/W and an upper
    length bound, which shrinking keeps); a wider A is drawn again (shrinking could break its
    minimum length). None (default) draws exactly as before."""
    import dataclasses

    if target_class is None:
        names = list(CLASS_PROBS)
        target_class = names[rng.choice(len(names), p=list(CLASS_PROBS.values()))]
    for _ in range(max_tries):
        spec = sample_spec(rng, target_class, banana_prob)
        if max_width is not None and 2 * spec.radius_m > max_width * 0.98:
            if target_class == "A":
                continue
            f = max_width * rng.uniform(0.75, 0.97) / (2 * spec.radius_m)
            spec = dataclasses.replace(spec, chord_m=spec.chord_m * f, radius_m=spec.radius_m * f)
        mesh = build_mesh(spec, rng)
        if robust_class(mesh.length_m, mesh.width_m) == target_class and (
                max_width is None or mesh.width_m <= max_width):
            return mesh
    from perception.errors import SceneError

    raise SceneError(f"could not sample a tuber of class {target_class} in {max_tries} tries")
