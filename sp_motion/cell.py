"""The work cell: robot, soil, the bed's pick region, the crate and where tubers are put in it.

A cell is a YAML file (bundled defaults in ``robots/cells/``: ``fr3_bed``, ``panda_bed``,
``ur5_bed``; installed as ``sp_motion/robots/cells/``) read into a :class:`WorkCell`, a
:class:`sp_motion.config.ConfigModel` (strict, unknown keys refused, one-line errors
``<file>: <field>: <problem>`` as :class:`InputError`)::

    robot: fr3                 # bundled robot name or a robot YAML path (relative: to the cell file)
    ground_z: 0.0              # soil plane height (m, base frame)
    pick_region: {x: [0.35, 0.65], y: [-0.2, 0.2]}      # the bed (m, base frame)
    crate:
      pose: [[1, 0, 0, 0.3], [0, 1, 0, -0.45], [0, 0, 1, 0.01], [0, 0, 0, 1]]  # world_T_crate
      inner_size: [0.30, 0.25, 0.12]   # inside x, y; z = wall height above the inner floor
      wall_thickness: 0.01
      floor_thickness: 0.01
    place: {grid: [3, 2], wall_clearance: 0.08, drop_height: 0.25, release_height: 0.10}
    home: null                 # joint positions, null = the robot's q_home
    T_base_camera: null        # optional 4x4, base <- camera

Frames: the crate frame has its origin at the centre of the inner floor (the top face of the
floor), z up (the crate stands upright: its pose may only turn about the vertical), x / y along
its walls. Place poses are top-down: tool z = world −z, tool y (the closing direction) = the
crate's x axis (either sign), tool x = y × z.

Rules (each broken one is one error line naming the field):

- sizes, thicknesses and heights are finite and > 0; ``grid`` counts are ≥ 1;
- ``crate.pose`` and ``T_base_camera`` are rigid (orthonormal rotation with det +1 within
  1e-5, last row 0 0 0 1; re-orthonormalized on use), and the crate's z axis is world +z
  (within 1e-5);
- the crate's floor does not reach below the ground: floor bottom (pose z − floor_thickness)
  ≥ ``ground_z`` (1 µm tolerance);
- the crate's outer footprint (walls included) does not overlap the pick region in x-y
  (touching is allowed);
- the pick region is not empty: ``min < max`` in x and y;
- the drop grid fits the floor: 2 · ``wall_clearance`` < the inner size in x and in y;
- ``release_height`` < ``drop_height``; the release is above the inner floor (> 0);
- ``drop_height`` ≥ wall height + :data:`DROP_CLEARANCE` (5 cm): the place line starts with the
  fingertips clear above the walls (what a carried tuber needs below them is the sequence
  planner's business, which checks the carried body against the crate);
- reach (needs the robot, so not part of parsing): :meth:`WorkCell.check_reach`, also run by
  :func:`load_cell` when given a robot.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar

import numpy as np
import pinocchio as pin
from pydantic import Field, PrivateAttr, model_validator

from .config import ConfigModel, FieldError, Finite, Positive
from .errors import InputError, UnreachableError
from .robot import available_robots, bundled_yaml, robots_dir

if TYPE_CHECKING:
    from .collision import CollisionChecker
    from .robot import Robot

#: Minimum height (m) of the drop point above the crate's wall top.
DROP_CLEARANCE = 0.05
#: Tolerance of the rigid-transform and z-up checks.
RIGID_TOL = 1e-5

Matrix = list[list[Finite]]
Range = Annotated[list[Finite], Field(min_length=2, max_length=2)]
PositiveVec3 = Annotated[list[Positive], Field(min_length=3, max_length=3)]


def _rigid(field: str, rows: list[list[float]]) -> np.ndarray:
    """``rows`` as a 4x4 array; FieldError on ``field`` unless it is a rigid transform."""
    if len(rows) != 4 or any(len(r) != 4 for r in rows):
        raise FieldError(field, f"must be a 4x4 matrix, got {len(rows)} rows of "
                         f"{sorted({len(r) for r in rows})} values")
    T = np.asarray(rows, dtype=float)
    R = T[:3, :3]
    if (not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9)
            or not np.allclose(R @ R.T, np.eye(3), atol=RIGID_TOL) or np.linalg.det(R) < 0):
        raise FieldError(field, "is not a rigid transform (rotation must be orthonormal with det +1, "
                         "last row 0 0 0 1)")
    return T


_SE3_CACHE: dict[bytes, pin.SE3] = {}  # pose bytes -> its SE3 (see CrateSpec.se3)


def _se3(T: np.ndarray) -> pin.SE3:
    u, _, vt = np.linalg.svd(T[:3, :3])  # exact rotation from a YAML with 6-digit numbers
    return pin.SE3(u @ vt, T[:3, 3].copy())


def _fmt(v: float) -> str:
    return f"{v:.3f}".rstrip("0").rstrip(".") if abs(v) >= 1e-3 else f"{v:g}"


class CrateSpec(ConfigModel):
    """The crate: ``pose`` (4x4 row-major ``world_T_crate``; origin at the centre of the inner
    floor, z up), ``inner_size`` [x, y, z] (m inside; z = wall height above the inner floor),
    ``wall_thickness`` and ``floor_thickness`` (m)."""

    what: ClassVar[str] = "crate"

    pose: Matrix
    inner_size: PositiveVec3 = Field(default_factory=lambda: [0.30, 0.25, 0.12])
    wall_thickness: Positive = 0.01
    floor_thickness: Positive = 0.01

    @model_validator(mode="after")
    def _pose(self) -> CrateSpec:
        T = _rigid("pose", self.pose)
        z = T[:3, 2]
        if not np.allclose(z, [0, 0, 1], atol=RIGID_TOL):
            raise FieldError("pose", "the crate's z axis must point up (world +z; it may only turn about "
                             f"the vertical), got ({z[0]:.3g}, {z[1]:.3g}, {z[2]:.3g})")
        return self

    def se3(self) -> pin.SE3:
        """``world_T_crate`` (a copy of the one computed for this pose: the planner asks for it
        thousands of times a sequence, and the SVD costs ~50 µs)."""
        T = np.asarray(self.pose, dtype=float)
        key = T.tobytes()
        M = _SE3_CACHE.get(key)
        if M is None:
            if len(_SE3_CACHE) > 64:
                _SE3_CACHE.clear()
            M = _SE3_CACHE[key] = _se3(T)
        return pin.SE3(M)

    def outer_size(self) -> np.ndarray:
        """Outer extents [x, y, z] (walls and floor included)."""
        sx, sy, sz = self.inner_size
        t = self.wall_thickness
        return np.array([sx + 2 * t, sy + 2 * t, sz + self.floor_thickness])


class PlacePolicy(ConfigModel):
    """Where tubers go in the crate: ``grid`` [nx, ny] drop points spread over the inner floor
    (along the crate's x and y), ``wall_clearance`` (m from the inner walls to the outermost
    drop point centres), ``drop_height`` (m: TCP height above the inner floor where the straight
    place line starts), ``release_height`` (m above the inner floor where the gripper opens)."""

    what: ClassVar[str] = "place policy"

    grid: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=2, max_length=2)] = \
        Field(default_factory=lambda: [3, 2])
    wall_clearance: Annotated[float, Field(allow_inf_nan=False, ge=0)] = 0.08
    drop_height: Positive = 0.25
    release_height: Positive = 0.10

    @model_validator(mode="after")
    def _heights(self) -> PlacePolicy:
        if self.release_height >= self.drop_height:
            raise FieldError("release_height", f"{_fmt(self.release_height)} m must be below drop_height "
                             f"({_fmt(self.drop_height)} m): the place line goes down to the release")
        return self


class PickRegion(ConfigModel):
    """The bed: ``x`` [min, max], ``y`` [min, max] (m, base frame)."""

    what: ClassVar[str] = "pick region"

    x: Range = Field(default_factory=lambda: [0.35, 0.65])
    y: Range = Field(default_factory=lambda: [-0.2, 0.2])

    @model_validator(mode="after")
    def _nonempty(self) -> PickRegion:
        for name in ("x", "y"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise FieldError(name, f"is empty: min {_fmt(lo)} m must be below max {_fmt(hi)} m")
        return self

    def contains(self, xy) -> bool:
        """Whether the base-frame point ``xy`` (x, y[, z]) lies in the region (edges included)."""
        p = np.asarray(xy, dtype=float).reshape(-1)
        return bool(self.x[0] <= p[0] <= self.x[1] and self.y[0] <= p[1] <= self.y[1])


def _footprint_overlaps(center: np.ndarray, R2: np.ndarray, half: np.ndarray,
                        x: list[float], y: list[float]) -> bool:
    """Whether the rectangle (centre, 2x2 rotation, half extents) overlaps the aligned [x] × [y]
    rectangle with a positive area (separating axis test)."""
    box_c = np.array([(x[0] + x[1]) / 2, (y[0] + y[1]) / 2])
    box_h = np.array([(x[1] - x[0]) / 2, (y[1] - y[0]) / 2])
    d = center - box_c
    for axis in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), R2[:, 0], R2[:, 1]):
        r_rect = abs(half[0] * (R2[:, 0] @ axis)) + abs(half[1] * (R2[:, 1] @ axis))
        r_box = abs(box_h[0] * axis[0]) + abs(box_h[1] * axis[1])
        if abs(d @ axis) >= r_rect + r_box - 1e-9:
            return False
    return True


class WorkCell(ConfigModel):
    """A work cell (see the module docstring for the file and its rules).

    Fields: ``robot`` (bundled robot name or robot YAML path), ``ground_z`` (m), ``pick_region``
    (:class:`PickRegion`), ``crate`` (:class:`CrateSpec`), ``place`` (:class:`PlacePolicy`),
    ``home`` (joint positions; None = the robot's ``q_home``), ``T_base_camera`` (4x4 or None).
    """

    what: ClassVar[str] = "work cell"
    file_what: ClassVar[str | None] = "work cell file"

    robot: Annotated[str, Field(min_length=1)] = "fr3"
    ground_z: Finite = 0.0
    pick_region: PickRegion = Field(default_factory=PickRegion)
    crate: CrateSpec
    place: PlacePolicy = Field(default_factory=PlacePolicy)
    home: list[Finite] | None = None
    T_base_camera: Matrix | None = None

    _source: str | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _geometry(self) -> WorkCell:
        c, p = self.crate, self.place
        ref = self.robot
        if Path(ref).suffix.lower() not in (".yaml", ".yml") and os.sep not in ref and ref not in available_robots():
            raise FieldError("robot", f"unknown robot {ref!r}; available: {', '.join(available_robots())} "
                             "(or a robot YAML path)")
        if self.T_base_camera is not None:
            _rigid("T_base_camera", self.T_base_camera)
        T = np.asarray(c.pose, dtype=float)
        bottom = T[2, 3] - c.floor_thickness
        if bottom < self.ground_z - 1e-6:
            raise FieldError("crate.pose", f"the crate's floor bottom at z = {_fmt(bottom)} m is below the "
                             f"ground (ground_z {_fmt(self.ground_z)} m)")
        half = c.outer_size()[:2] / 2
        r = self.pick_region
        if _footprint_overlaps(T[:2, 3], T[:2, :2], half, r.x, r.y):
            raise FieldError("crate.pose", f"the crate ({_fmt(2 * half[0])} × {_fmt(2 * half[1])} m outside, "
                             f"centred at ({_fmt(T[0, 3])}, {_fmt(T[1, 3])}) m) overlaps the pick region "
                             f"x [{_fmt(r.x[0])}, {_fmt(r.x[1])}] m, y [{_fmt(r.y[0])}, {_fmt(r.y[1])}] m")
        for i, axis in enumerate("xy"):
            inner = c.inner_size[i]
            if not 2 * p.wall_clearance < inner:
                raise FieldError("place.wall_clearance", f"{_fmt(p.wall_clearance)} m from each wall leaves no "
                                 f"room for the drop grid in the crate's inner {axis} size "
                                 f"{_fmt(inner)} m (needs 2 × wall_clearance < {_fmt(inner)} m)")
        wall = c.inner_size[2]
        if p.drop_height < wall + DROP_CLEARANCE - 1e-9:
            raise FieldError("place.drop_height", f"{_fmt(p.drop_height)} m must be at least the wall height "
                             f"{_fmt(wall)} m + {_fmt(DROP_CLEARANCE)} m above the inner floor "
                             f"(the place line starts clear above the walls)")
        return self

    # --- files ---------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source: str | os.PathLike | None = None) -> WorkCell:
        cell = super().from_dict(d, source)
        cell._source = None if source is None else str(source)
        return cell

    @property
    def source(self) -> str:
        """The file the cell was read from (its name in error messages), else ``work cell``."""
        return self._source or self.what

    # --- geometry ------------------------------------------------------------------------------
    def crate_pose(self) -> pin.SE3:
        """``world_T_crate`` (origin at the centre of the inner floor, z up)."""
        return self.crate.se3()

    def _grid_local(self) -> np.ndarray:
        """(n, 2) drop-point x, y in the crate frame, in the order they are used."""
        nx, ny = self.place.grid
        c = self.place.wall_clearance
        sx, sy = self.crate.inner_size[:2]

        def spread(n: int, size: float) -> np.ndarray:
            return np.zeros(1) if n == 1 else np.linspace(-size / 2 + c, size / 2 - c, n)

        xs, ys = spread(nx, sx), spread(ny, sy)
        return np.array([(x, y) for y in ys for x in xs])  # row by row, x fastest

    def _points(self, height: float) -> np.ndarray:
        M = self.crate_pose()
        local = self._grid_local()
        pts = np.column_stack([local, np.full(len(local), float(height))])
        return pts @ M.rotation.T + M.translation

    def place_points(self) -> np.ndarray:
        """(nx·ny, 3) world positions of the TCP at release: the grid over the inner floor
        (outermost points ``wall_clearance`` from the inner walls), ``release_height`` above it.
        Order of use: row by row from the crate's −x −y corner, x fastest (k = iy·nx + ix)."""
        return self._points(self.place.release_height)

    @property
    def n_places(self) -> int:
        """Number of drop points (nx·ny)."""
        return int(self.place.grid[0] * self.place.grid[1])

    def drop_point(self, k: int) -> np.ndarray:
        """World position of the TCP where the k-th place line starts (``drop_height`` above
        drop point k of :meth:`place_points`); k wraps around when the crate fills."""
        return self._points(self.place.drop_height)[int(k) % self.n_places]

    def release_point(self, k: int) -> np.ndarray:
        """World position of the TCP at the k-th release (k wraps around)."""
        return self.place_points()[int(k) % self.n_places]

    def place_rotation(self, flip: bool = False) -> np.ndarray:
        """Top-down tool rotation at a place point: tool z = world −z, tool y (closing) = the
        crate's x axis (−x with ``flip``), tool x = y × z."""
        y = self.crate_pose().rotation[:, 0] * (-1.0 if flip else 1.0)
        z = np.array([0.0, 0.0, -1.0])
        return np.column_stack([np.cross(y, z), y, z])

    def place_pose(self, k: int, *, release: bool = False, flip: bool = False) -> pin.SE3:
        """``world_T_tcp`` at the k-th drop point (or release point with ``release``)."""
        p = self.release_point(k) if release else self.drop_point(k)
        return pin.SE3(self.place_rotation(flip), p)

    def crate_boxes(self, prefix: str = "crate") -> list[tuple[str, np.ndarray, pin.SE3]]:
        """The crate as five boxes ``(name, full size xyz, world_T_box centre)``: the floor
        (under the inner floor, as wide as the outside) and the ±x walls (full outer y) and ±y
        walls (inner x), from the inner floor up to the wall top; for
        :meth:`CollisionChecker.add_box`. They enclose the inner volume without entering it."""
        c = self.crate
        sx, sy, h = c.inner_size
        t, f = c.wall_thickness, c.floor_thickness
        M = self.crate_pose()
        local = [
            (f"{prefix}_floor", [sx + 2 * t, sy + 2 * t, f], [0.0, 0.0, -f / 2]),
            (f"{prefix}_wall_+x", [t, sy + 2 * t, h], [sx / 2 + t / 2, 0.0, h / 2]),
            (f"{prefix}_wall_-x", [t, sy + 2 * t, h], [-sx / 2 - t / 2, 0.0, h / 2]),
            (f"{prefix}_wall_+y", [sx, t, h], [0.0, sy / 2 + t / 2, h / 2]),
            (f"{prefix}_wall_-y", [sx, t, h], [0.0, -sy / 2 - t / 2, h / 2]),
        ]
        return [(name, np.array(size, dtype=float), M * pin.SE3(np.eye(3), np.array(centre)))
                for name, size, centre in local]

    def add_to(self, checker: CollisionChecker, margin: float | None = None, prefix: str = "crate") -> list[str]:
        """Add the crate boxes to ``checker`` (``margin`` None = the checker's); their names."""
        names = []
        for name, size, placement in self.crate_boxes(prefix):
            checker.add_box(name, size, placement, margin=margin)
            names.append(name)
        return names

    # --- the robot -----------------------------------------------------------------------------
    def load_robot(self) -> Robot:
        """The cell's robot (:func:`sp_motion.robot.load_robot`; a relative robot YAML path is
        taken relative to the cell file)."""
        from .robot import load_robot

        ref = self.robot
        path = Path(ref).expanduser()
        if (path.suffix.lower() in (".yaml", ".yml") or os.sep in ref) and not path.is_absolute() \
                and self._source is not None:
            cand = Path(self._source).parent / path
            if cand.is_file():
                return load_robot(cand)
        return load_robot(ref)

    def q_home(self, robot: Robot) -> np.ndarray:
        """``home`` for ``robot`` (None: ``robot.q_home``); InputError if it does not fit the robot."""
        if self.home is None:
            return robot.q_home.copy()
        q = np.asarray(self.home, dtype=float)
        if q.size != robot.nq:
            raise InputError(f"{self.source}: home: has {q.size} joint positions, {robot.name} has {robot.nq}")
        inside = robot.limits.within(q)
        if not np.all(inside):
            bad = [robot.joint_names[i] for i in np.flatnonzero(~inside)]
            raise InputError(f"{self.source}: home: outside the joint limits of {robot.name} at {bad}")
        return q

    def check_reach(self, robot: Robot) -> None:
        """Every drop point and release point reachable top-down (:meth:`place_pose`, either
        closing sign) by IK from the home posture; else InputError
        ``<cell>: crate: drop point k at (x, y, z) m is out of reach of <robot>`` (``release point``
        for a release)."""
        from .ik import solve_ik

        home = self.q_home(robot)
        for k in range(self.n_places):
            seed = home
            for release in (False, True):  # the release is solved from the drop posture above it
                q = None
                for flip in (False, True):
                    try:
                        q = solve_ik(robot, self.place_pose(k, release=release, flip=flip), seed)
                        break
                    except UnreachableError:
                        continue
                if q is None:
                    p = self.release_point(k) if release else self.drop_point(k)
                    what = "release point" if release else "drop point"
                    raise InputError(f"{self.source}: crate: {what} {k} at ({p[0]:.3f}, {p[1]:.3f}, "
                                     f"{p[2]:.3f}) m is out of reach of {robot.name}")
                seed = q


def cells_dir() -> Path:
    """Folder of the bundled cells (``<robots_dir()>/cells``)."""
    return robots_dir() / "cells"


def available_cells() -> list[str]:
    """Names of the bundled cells (``robots/cells/*.yaml``)."""
    return sorted(p.stem for p in cells_dir().glob("*.yaml"))


def load_cell(name_or_path: str | os.PathLike | WorkCell, robot: Robot | None = None) -> WorkCell:
    """A bundled cell by name (``fr3_bed`` -> ``robots/cells/fr3_bed.yaml``), a cell YAML path, or
    a :class:`WorkCell` passed through. With ``robot``, also :meth:`WorkCell.check_reach`.
    InputError for an unknown name, a missing / unreadable / non-UTF-8 file or a bad cell."""
    if isinstance(name_or_path, WorkCell):
        cell = name_or_path
    else:
        path = bundled_yaml(str(name_or_path), cells_dir(), "work cell", available_cells, InputError)
        cell = WorkCell.from_yaml(path)
    if robot is not None:
        cell.check_reach(robot)
    return cell


__all__ = ["DROP_CLEARANCE", "CrateSpec", "PickRegion", "PlacePolicy", "WorkCell", "available_cells",
           "cells_dir", "load_cell"]
