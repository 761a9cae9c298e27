"""Procedural textures (uint8 RGB arrays): red / sandy soil beds and sweet-potato skins.

Everything is built from multi-octave value noise (random grids upsampled with OpenCV's
bicubic resize), which is fast enough to make fresh textures for every scene.
"""

from __future__ import annotations

import cv2
import numpy as np

SOILS = ("red", "sandy")

# Base colours (linear-ish sRGB, 0..1) sampled per scene around these.
_SOIL_BASE = {
    "red": ((0.58, 0.30, 0.17), (0.02, 0.015, 0.01)),  # Hainan laterite: red-brown
    "sandy": ((0.72, 0.63, 0.50), (0.015, 0.015, 0.015)),  # light beige-grey sand
}
# Sweet-potato skins: reddish purple, pink-brown, copper.
_SKINS = (
    (0.50, 0.21, 0.24),  # reddish purple
    (0.54, 0.29, 0.27),  # pink-brown
    (0.58, 0.34, 0.28),  # light copper
    (0.42, 0.19, 0.22),  # dark purple
    (0.52, 0.30, 0.24),  # brown-red
    (0.47, 0.26, 0.25),  # dull rose-brown
)


def value_noise(rng: np.random.Generator, shape: tuple[int, int], octaves: tuple[int, ...],
                weights: tuple[float, ...] | None = None, wrap_x: bool = False) -> np.ndarray:
    """Fractal noise in about [-1, 1]; ``octaves`` are grid cell counts along the short side."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    weights = weights or tuple(0.5**i for i in range(len(octaves)))
    for cells, wt in zip(octaves, weights):
        gh = max(2, int(cells))
        gw = max(2, int(round(cells * w / h)))
        grid = rng.standard_normal((gh + 3, gw + 3)).astype(np.float32)
        if wrap_x:  # periodic along x (around a tuber)
            grid[:, -3:] = grid[:, :3]
        big = cv2.resize(grid, (int(w * (gw + 3) / gw), int(h * (gh + 3) / gh)), interpolation=cv2.INTER_CUBIC)
        oy = (big.shape[0] - h) // 2
        ox = (big.shape[1] - w) // 2
        out += wt * big[oy:oy + h, ox:ox + w]
    return out / (sum(weights) * 1.2)


def _blobs(rng: np.random.Generator, shape, count: int, r_px: tuple[float, float],
           irregular: bool = False) -> np.ndarray:
    """Float mask in [0, 1] of ``count`` soft blobs (clods, pebbles, stains)."""
    m = np.zeros(shape, np.float32)
    if count <= 0:
        return m
    ys = rng.integers(0, shape[0], count)
    xs = rng.integers(0, shape[1], count)
    rs = rng.uniform(*r_px, count)
    if irregular:  # lumpy ellipses at random angles instead of discs
        ax = rng.uniform(0.5, 1.0, count)
        ang = rng.uniform(0, 180, count)
        val = rng.uniform(0.4, 1.0, count)
        for y, x, r, a, t, c in zip(ys, xs, rs, ax, ang, val):
            cv2.ellipse(m, (int(x), int(y)), (max(1, int(r)), max(1, int(r * a))), float(t), 0, 360, float(c), -1,
                        lineType=cv2.LINE_AA)
        m *= 0.6 + 0.4 * value_noise(rng, shape, (60,), (1.0,)) ** 2
        return cv2.GaussianBlur(m, (0, 0), 1.5)
    for y, x, r in zip(ys, xs, rs):
        cv2.circle(m, (int(x), int(y)), max(1, int(r)), 1.0, -1, lineType=cv2.LINE_AA)
    return cv2.GaussianBlur(m, (0, 0), 0.8)


class _SoilBase:
    """Light-independent layers of one soil texture (relief gradients, tone, grains, specks)."""

    def __init__(self, kind: str, index: int, size: int):
        rng = np.random.default_rng([7919, SOILS.index(kind), index, size])
        shape = (size, size)
        s = size / 1024.0  # blob radii are in texels of a 1024 texture over ~1.6 m
        relief = value_noise(rng, shape, (8, 40, 160), (1.0, 0.6, 0.35))
        relief += 0.2 * value_noise(rng, shape, (220,), (1.0,))  # crumbs
        clods = _blobs(rng, shape, int(size * size / 700 * rng.uniform(0.5, 1.5)), (2 * s, 8 * s), irregular=True)
        relief = cv2.GaussianBlur(relief + 0.8 * clods, (0, 0), 1.0)
        gy, gx = np.gradient(relief)
        self.gx, self.gy = (gx * 4).astype(np.float32), (gy * 4).astype(np.float32)
        self.inv_norm = (1.0 / np.sqrt(self.gx**2 + self.gy**2 + 1)).astype(np.float32)
        self.tone = (1.0 + 0.18 * value_noise(rng, shape, (12, 50), (1.0, 0.5))).astype(np.float32)
        self.moist = value_noise(rng, shape, (3, 6)).astype(np.float32)
        n_grain = int(size * size / (250 if kind == "sandy" else 1200))
        self.grains = 0.6 * _blobs(rng, shape, n_grain, (0.6 * s, 2.2 * s))
        self.specks = 1 - 0.5 * _blobs(rng, shape, int(size * size / 3000), (0.6 * s, 1.5 * s))
        self.noise = rng.normal(0, 0.025, (size, size, 3)).astype(np.float32)


_BANK: dict[tuple[str, int, int], _SoilBase] = {}
BANK_SIZE = 6  # distinct soil layouts per soil kind (randomly flipped / rotated per scene)


def warm_bank(size: int = 768) -> None:
    """Build every cached soil layout now (about 0.1-0.2 s each, once per process)."""
    for kind in SOILS:
        for j in range(BANK_SIZE):
            if (kind, j, size) not in _BANK:
                _BANK[(kind, j, size)] = _SoilBase(kind, j, size)


def soil_texture(rng: np.random.Generator, kind: str, size: int = 768,
                 light_dir: tuple[float, float, float] = (0.3, 0.3, -1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Soil texture ``(size, size, 3)`` uint8 and its mean colour (0..1).

    A relief height map (clods, crumbs) is shaded with the scene's light direction -- the soil
    is a flat plane in MuJoCo, so its relief only exists in the texture -- then coloured: base
    tint with moisture patches, pebbles / grains and darker organic specks. The expensive,
    light-independent layers come from a small cached bank (BANK_SIZE per soil kind), picked,
    flipped and rotated by ``rng`` so every scene still differs.
    """
    if kind not in SOILS:
        from sp_motion.errors import InputError

        raise InputError(f"unknown soil {kind!r}; expected one of {SOILS}")
    j = int(rng.integers(BANK_SIZE))
    key = (kind, j, size)
    if key not in _BANK:
        _BANK[key] = _SoilBase(kind, j, size)
    b = _BANK[key]
    k_rot, flip = int(rng.integers(4)), bool(rng.integers(2))
    base, jitter = _SOIL_BASE[kind]
    # Brightness varies (moisture, exposure); the hue only a little.
    colour = np.array(base) * rng.uniform(0.82, 1.1) + rng.normal(0, 1, 3) * np.array(jitter)
    colour = np.clip(colour, 0, 1).astype(np.float32)
    ld = -np.asarray(light_dir, np.float32)  # towards the sun
    ld /= np.linalg.norm(ld)
    # Texture columns run along +x of the plane, rows along -y (MuJoCo's plane mapping). The
    # layers are rotated / flipped below, so express the sun in the unrotated layer's axes.
    lc, lr = float(ld[0]), float(-ld[1])
    if flip:
        lc = -lc
    for _ in range(k_rot):  # undo np.rot90: new (row, col) <- old (col, W - 1 - row)
        lc, lr = -lr, lc
    # Lambert with the relief normal (-d/dcol, -d/drow, 1) / norm.
    lam = (-b.gx * lc - b.gy * lr + ld[2]) * b.inv_norm
    shade = 0.65 + 0.35 * np.clip(lam / max(float(ld[2]), 0.45), 0.0, 1.4)
    moist = 0.25 * np.clip(b.moist + rng.uniform(-0.4, 0.2), 0, 1)
    lum = (b.tone - moist) * shade
    grain_col = np.array([0.85, 0.80, 0.72] if kind == "sandy" else [0.62, 0.55, 0.48], np.float32)
    g = b.grains[..., None]
    img = (colour * lum[..., None]) * (1 - g) + g * grain_col * shade[..., None]
    img = (img * b.specks[..., None] + b.noise) * np.float32(255)
    img = np.clip(img, 0, 255).astype(np.uint8)
    img = np.rot90(img, k_rot)
    if flip:
        img = img[:, ::-1]
    return np.ascontiguousarray(img), colour.astype(np.float64)


def skin_texture(rng: np.random.Generator, soil_rgb: np.ndarray, size: tuple[int, int] = (64, 128),
                 dirt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Tuber skin texture (rows = around the tuber, columns = along it) and its mean colour.

    Skin tint with longitudinal streaks, darker lenticels / eyes, and soil stains in the soil's
    own colour (seed 000 Fig. 2: tubers straight out of the ground are partly soil-covered).
    """
    h, w = size
    base = np.array(_SKINS[rng.integers(len(_SKINS))]) * rng.uniform(0.85, 1.12) + rng.normal(0, 0.03, 3)
    base = np.clip(base, 0, 1)
    streak = value_noise(rng, (h, w), (6, 14), wrap_x=False)
    streak = cv2.resize(cv2.resize(streak, (w // 8, h)), (w, h))  # stretched along the tuber
    tone = 1.0 + 0.12 * streak + 0.06 * value_noise(rng, (h, w), (10, 30))
    img = base[None, None, :] * tone[..., None]
    eyes = _blobs(rng, (h, w), int(rng.integers(4, 14)), (0.6, 1.6))
    img *= (1 - 0.35 * eyes)[..., None]
    dirt = rng.uniform(0.0, 0.45) if dirt is None else dirt
    stain = np.clip((value_noise(rng, (h, w), (4, 10, 24)) + dirt - 0.5) * 3.0, 0, 1) * rng.uniform(0.5, 0.85)
    soil = np.clip(soil_rgb * rng.uniform(0.6, 0.85), 0, 1)  # stains are moist, darker than the bed
    img = img * (1 - stain[..., None]) + soil[None, None, :] * stain[..., None]
    img += rng.normal(0, 0.015, img.shape)
    img = np.clip(img, 0, 1)
    # Close the seam: the first and last rows meet around the tuber.
    img[-1] = img[0]
    return (img * 255).astype(np.uint8), img.reshape(-1, 3).mean(0)
