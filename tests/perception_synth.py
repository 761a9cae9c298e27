"""Analytic RGB-D test scenes for the perception tests: tubers as unions of spheres on soil z = 0.

Depth is exact ray casting (sphere and plane intersections), so the ground truth (visible
surface point at a pixel, axis, length, width) is known in closed form, independent of the
MuJoCo scene generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.camera import Camera


@dataclass
class Tuber:
    """Spheres (centres N×3 base frame, radii N) forming one tuber; ``axis`` unit, base frame."""

    centres: np.ndarray
    radii: np.ndarray
    axis: np.ndarray

    @property
    def length(self) -> float:
        s = (self.centres - self.centres.mean(0)) @ self.axis
        return float((s + self.radii).max() - (s - self.radii).min())

    @property
    def width(self) -> float:
        return float(2 * self.radii.max())


def spindle(centre_xy, length, width, yaw, n=120, tilt=0.0) -> Tuber:
    """Straight spindle (ellipse radius profile) lying on the soil, axis at ``yaw`` (rad)."""
    s = np.linspace(-0.5, 0.5, n) * length
    r = 0.5 * width * np.sqrt(np.clip(1 - (2 * s / length) ** 2, 0.0, 1.0))
    keep = r > 0.002
    s, r = s[keep], r[keep]
    a = np.array([np.cos(yaw) * np.cos(tilt), np.sin(yaw) * np.cos(tilt), np.sin(tilt)])
    c = np.array([centre_xy[0], centre_xy[1], 0.5 * width]) + s[:, None] * a
    return Tuber(c, r, a)


def banana(centre_xy, radius, arc, width, yaw, n=150) -> Tuber:
    """Tube of ``width`` bent on a circle of ``radius`` over ``arc`` rad (centroid off the mask)."""
    th = np.linspace(-arc / 2, arc / 2, n)
    r = 0.5 * width * np.sqrt(np.clip(1 - (th / (arc / 2)) ** 2, 0.04, 1.0))
    loc = np.stack([radius * np.sin(th), radius * (1 - np.cos(th))], axis=1)
    loc -= loc.mean(0)
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    xy = loc @ R.T + np.asarray(centre_xy)
    c = np.c_[xy, 0.5 * width * np.ones(n)]
    return Tuber(c, r, np.array([np.cos(yaw), np.sin(yaw), 0.0]))


def render(camera: Camera, tubers: list[Tuber], soil_rgb=(150, 80, 60)):
    """(rgb uint8, depth float metres, instance uint16) seen by ``camera``; soil is z = 0."""
    H, W = camera.height, camera.width
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    xy = camera.normalized(np.stack([uu, vv], -1))
    rays = np.concatenate([xy, np.ones((H, W, 1))], -1)  # z-depth = t for these rays
    R, o = camera.T_base_camera.rotation, camera.T_base_camera.translation
    rays_b = rays @ R.T
    t_soil = np.where(rays_b[..., 2] < 0, -o[2] / np.minimum(rays_b[..., 2], -1e-9), np.inf)
    depth = t_soil.copy()
    inst = np.zeros((H, W), np.uint16)
    for k, tb in enumerate(tubers, start=1):
        cc = (tb.centres - o) @ R  # camera frame
        uv = camera.project(cc)
        rpx = camera.fx * tb.radii / cc[:, 2]
        x0 = int(max(np.floor((uv[:, 0] - rpx).min()) - 2, 0))
        x1 = int(min(np.ceil((uv[:, 0] + rpx).max()) + 3, W))
        y0 = int(max(np.floor((uv[:, 1] - rpx).min()) - 2, 0))
        y1 = int(min(np.ceil((uv[:, 1] + rpx).max()) + 3, H))
        if x0 >= x1 or y0 >= y1:
            continue
        d = rays[y0:y1, x0:x1].reshape(-1, 3)
        dn = np.linalg.norm(d, axis=1)
        du = d / dn[:, None]
        b = du @ cc.T                                     # P×S
        disc = b ** 2 - (cc ** 2).sum(1)[None, :] + tb.radii[None, :] ** 2
        t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf).min(1) / dn
        t = t.reshape(y1 - y0, x1 - x0)
        win = t < depth[y0:y1, x0:x1]
        depth[y0:y1, x0:x1][win] = t[win]
        inst[y0:y1, x0:x1][win] = k
    rgb = np.empty((H, W, 3), np.uint8)
    rgb[:] = soil_rgb
    rgb[inst > 0] = (200, 120, 140)
    depth[~np.isfinite(depth)] = 0.0
    return rgb, depth.astype(np.float32), inst


def surface_point(camera: Camera, depth: np.ndarray, pixel) -> np.ndarray:
    """Camera-frame point seen at (sub)pixel ``pixel`` by bilinear depth interpolation."""
    u, v = pixel
    u0, v0 = int(np.floor(u)), int(np.floor(v))
    fu, fv = u - u0, v - v0
    z = ((1 - fu) * (1 - fv) * depth[v0, u0] + fu * (1 - fv) * depth[v0, u0 + 1]
         + (1 - fu) * fv * depth[v0 + 1, u0] + fu * fv * depth[v0 + 1, u0 + 1])
    return camera.deproject(np.array([u, v], float), z)
