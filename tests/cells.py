"""Work cells for tests that need a particular crate."""

from __future__ import annotations

from sp_motion.cell import WorkCell, load_cell


def earlier_crate_cell(x: float = 0.3, y: float = -0.47) -> WorkCell:
    """The bundled fr3_bed layout with its earlier crate: 0.40 x 0.30 x 0.12 m inner, 3 x 2 drop
    points, its inner floor's centre at (x, y) (the bundled crate is 0.50 x 0.36 m, 3 x 3)."""
    d = load_cell("fr3_bed").to_dict()
    pose = [list(r) for r in d["crate"]["pose"]]
    pose[0][3], pose[1][3] = x, y
    d["crate"] = {**d["crate"], "pose": pose, "inner_size": [0.40, 0.30, 0.12]}
    d["place"] = {**d["place"], "grid": [3, 2]}
    return WorkCell.from_dict(d)
