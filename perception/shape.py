"""Shape classes of seed 000, Table 4 (sweet potato grading by length L and width W)."""

from __future__ import annotations

SHAPE_CLASSES = ("A", "B", "C", "unclassified")


def classify_shape(length_m: float, width_m: float) -> str:
    """Shape class from length L and width W in metres.

    A slender: L ≥ 0.18 m and L/W ≥ 1.8; B sturdy: W ≥ 0.05 m and 1.2 < L/W < 1.8;
    C compact: L ≤ 0.12 m and L/W ≤ 1.2; anything else "unclassified".
    """
    if not (length_m > 0 and width_m > 0):
        return "unclassified"
    ratio = length_m / width_m
    if length_m >= 0.18 and ratio >= 1.8:
        return "A"
    if width_m >= 0.05 and 1.2 < ratio < 1.8:
        return "B"
    if length_m <= 0.12 and ratio <= 1.2:
        return "C"
    return "unclassified"
