"""Detections that persist between looks at a bed whose tubers did not move.

When the camera looks again after a pick, segmentation sees a changed scene: a pair of touching
tubers split in the first image may come out as one merged, rejected outline in the next (on
trial seeds 0-39, 5 of the 191 visible tubers were seen, then lost this way, not having moved).
A tuber whose depth is unchanged where it was seen has not moved: its earlier detection (grasp,
axis, width, mask) still holds. :func:`carry_over` returns those earlier detections that no
detection of the new look covers and whose depth is unchanged, for the caller to add to it.

Depth images are (H, W) metres, 0 or non-finite = no depth, aligned with the masks (pixels).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class Unchanged:
    """Thresholds of :func:`unchanged` (metres, fractions, pixels): the median absolute depth
    change inside the mask at most ``median_m``; at most ``moved_fraction`` of its pixels changed
    by more than ``moved_m``; at least ``min_valid`` of them with depth in both images; the mask
    eroded by ``erode_px`` first (its outline mixes tuber and soil depths)."""

    median_m: float = 0.003
    moved_m: float = 0.01
    moved_fraction: float = 0.1
    min_valid: float = 0.5
    erode_px: int = 2


def unchanged(det, depth_then: np.ndarray, depth_now: np.ndarray, rule: Unchanged | None = None) -> bool:
    """Whether the depth inside ``det``'s mask is the same in both images (see :class:`Unchanged`)."""
    rule = rule or Unchanged()
    a, b = np.asarray(depth_then, dtype=float), np.asarray(depth_now, dtype=float)
    if a.shape != b.shape or a.ndim != 2:
        raise InputError(f"depth images must have the same (H, W) shape, got {a.shape} and {b.shape}")
    m = det.instance.full_mask(a.shape).astype(np.uint8)
    if rule.erode_px > 0:
        m = cv2.erode(m, np.ones((2 * rule.erode_px + 1,) * 2, np.uint8))
    m = m.astype(bool)
    n = int(m.sum())
    if n == 0:
        return False
    da, db = a[m], b[m]
    ok = np.isfinite(da) & np.isfinite(db) & (da > 0) & (db > 0)
    if ok.sum() < rule.min_valid * n:
        return False
    diff = np.abs(da[ok] - db[ok])
    return bool(np.median(diff) <= rule.median_m and np.mean(diff > rule.moved_m) <= rule.moved_fraction)


def carry_over(earlier, result, depth_now: np.ndarray, *, max_overlap: float = 0.2, min_score: float = 0.8,
               rule: Unchanged | None = None) -> list:
    """The earlier detections still valid in a new look: ``earlier`` is a list of (detection,
    the depth image it was detected in); ``result`` the new look's
    :class:`perception.detect.DetectionResult`. Kept: those whose mask no new accepted
    detection overlaps by more than ``max_overlap`` of the smaller mask (the new look saw it
    again, or something else lies there now) and whose depth is :func:`unchanged`, if their score
    is at least ``min_score``: a false detection of something that never moves (a stone) would
    otherwise be planned for at every look (trial seed 12: one at score 0.67; its tubers
    0.94-0.97, those cut by the image border half that)."""
    shape = np.asarray(depth_now).shape
    new = [d.instance.full_mask(shape) for d in result.detections]
    out = []
    for det, depth_then in earlier:
        if float(getattr(det, "score", 1.0)) < min_score:
            continue
        m = det.instance.full_mask(shape)
        area = int(m.sum())
        if area == 0:
            continue
        if any(int((m & n).sum()) > max_overlap * min(area, int(n.sum())) for n in new):
            continue
        if unchanged(det, depth_then, depth_now, rule):
            out.append(det)
    return out
