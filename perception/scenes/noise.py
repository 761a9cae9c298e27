"""Sensor models: D435-like depth noise and holes, colour-camera noise.

Depth (metres in, metres out, 0 = no measurement), modelled after an active-stereo D435 at
0.3-1 m: axial noise whose sigma grows with z^2 (stereo disparity error), a spatially
correlated low-frequency error, "flying pixels" mixing foreground and background at depth
edges, an invalid band on the left of near objects (occlusion between the stereo pair: the
left imager sees background the right one cannot; its width is f*B*(1/z_bg - 1/z_fg) pixels),
random speckle holes and a minimum range. The PNG writer then quantizes to millimetres.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DepthNoise:
    sigma0_m: float = 0.0004  # floor of the per-pixel noise
    sigma_z2: float = 0.0022  # per-pixel sigma = sigma0 + sigma_z2 * z^2 (m^-1): 1.5 mm at 0.7 m
    correlated_m: float = 0.0005  # sigma of the smooth (low-frequency) error at 1 m
    baseline_m: float = 0.05  # D435 stereo baseline
    edge_jump_m: float = 0.006  # depth step counted as an edge
    edge_dropout: float = 0.35  # chance that an edge pixel is a hole
    flying: float = 0.25  # chance that a kept edge pixel is a fg/bg mix
    speckle_rate: float = 0.0002  # hole blob seeds per pixel
    pixel_dropout: float = 0.0005  # isolated invalid pixels
    min_range_m: float = 0.28
    max_range_m: float = 3.0


def apply_depth_noise(depth_m: np.ndarray, rng: np.random.Generator, fx: float,
                      params: DepthNoise = DepthNoise()) -> np.ndarray:
    """Noisy copy of a noise-free planar depth map (float32 metres, 0 = hole)."""
    z = depth_m.astype(np.float32)
    valid = z > 0
    h, w = z.shape
    # Correlated error: smooth random field, scaled by z^2 like the per-pixel term.
    low = rng.standard_normal((h // 32 + 2, w // 32 + 2)).astype(np.float32)
    low = cv2.resize(low, (w, h), interpolation=cv2.INTER_CUBIC)
    noisy = z + (params.sigma0_m + params.sigma_z2 * z * z) * rng.standard_normal((h, w), dtype=np.float32)
    noisy += params.correlated_m * z * z * low

    # Depth edges (4-neighbourhood jumps).
    zp = np.pad(z, 1, mode="edge")
    jump = np.maximum.reduce([np.abs(zp[1:-1, 2:] - z), np.abs(zp[1:-1, :-2] - z),
                              np.abs(zp[2:, 1:-1] - z), np.abs(zp[:-2, 1:-1] - z)])
    edge = jump > params.edge_jump_m
    u = rng.random((h, w), dtype=np.float32)
    holes = edge & (u < params.edge_dropout)
    mix = edge & ~holes & (u < params.edge_dropout + params.flying)
    # Flying pixels: a random blend with the farthest neighbour.
    zmax = cv2.dilate(z, np.ones((3, 3), np.uint8))
    a = rng.random((h, w), dtype=np.float32)
    noisy = np.where(mix, a * z + (1 - a) * zmax, noisy)

    # Stereo occlusion band left of each rising edge (background -> foreground along +u).
    step = z[:, 1:] - z[:, :-1]  # negative where the right pixel is nearer
    rows, cols = np.nonzero(step < -params.edge_jump_m)
    if len(rows):
        z_bg, z_fg = z[rows, cols], z[rows, cols + 1]
        width = np.ceil(fx * params.baseline_m * (1 / np.maximum(z_fg, 1e-3) - 1 / np.maximum(z_bg, 1e-3))).astype(int)
        width = np.clip(width, 0, 12)
        for k in range(1, 13):
            sel = width >= k
            cc = cols[sel] - k + 1
            ok = cc >= 0
            holes[rows[sel][ok], cc[ok]] = True

    # Speckle holes: sparse seeds grown into fuzzy blobs of random size (weak IR texture,
    # specular spots), plus isolated single-pixel dropouts.
    seeds = rng.random((h, w), dtype=np.float32) < params.speckle_rate
    if seeds.any():
        ys, xs = np.nonzero(seeds)
        blob = np.zeros((h, w), np.uint8)
        for y, x, r in zip(ys, xs, rng.uniform(1.0, 4.5, len(ys))):
            cv2.circle(blob, (int(x), int(y)), int(r), 1, -1)
        holes |= (blob > 0) & (rng.random((h, w), dtype=np.float32) < 0.75)
    holes |= rng.random((h, w), dtype=np.float32) < params.pixel_dropout
    noisy[holes | ~valid] = 0.0
    noisy[(noisy < params.min_range_m) | (noisy > params.max_range_m)] = 0.0
    return noisy.astype(np.float32)


@functools.lru_cache(maxsize=4)
def _radius2(h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    return ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / np.float32((w / 2) ** 2 + (h / 2) ** 2)


def apply_color_noise(rgb: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """Sensor noise, exposure / white-balance jitter and a slight vignette (uint8 in and out)."""
    h, w = rgb.shape[:2]
    img = rgb.astype(np.float32)
    # Auto exposure: a camera brings the mean brightness to a target, so low-sun scenes are
    # not simply dark (the render's absolute brightness depends on the sun elevation).
    mean = float(img.mean()) + 1e-3
    exposure = float(np.clip(rng.uniform(95, 130) / mean, 0.8, 1.8))
    gain = (exposure * (1 + rng.normal(0, 0.03, 3))).astype(np.float32)
    vignette = 1 - np.float32(rng.uniform(0.05, 0.2)) * _radius2(h, w)
    img = img * gain[None, None, :] * vignette[..., None]
    img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(2.0 * strength)
    # Optics: a real colour camera is never pixel-sharp (also hides the aliasing of the render).
    sigma = rng.uniform(0.5, 0.75) if rng.random() < 0.8 else rng.uniform(0.8, 1.3)
    img = cv2.GaussianBlur(img, (0, 0), sigma)
    return np.clip(img, 0, 255).astype(np.uint8)
