"""Sequence files: the ``sp_motion.sequence/1`` JSON schema, CSV samples, and reading them back.

JSON layout (SI units, joint order of ``joint_names``, base frame; poses 4×4 row-major)::

    {"schema": "sp_motion.sequence/1", "robot": str, "joint_names": [..], "tcp_frame": str,
     "dt": float, "q_start": [..],
     "points": {"t": [..], "q": [[..]], "qd": [[..]], "qdd": [[..]]},
     "segments": [{"name", "pick", "t_start", "t_end"}],     # pick: index into picks, -1 = home
     "gripper": [{"t", "action", "width"}],
     "picks": [{"tuber", "status", "reason", "shape_class",
                "grasp": {"point": [3], "axis": [3], "width": float | null} | null,
                "place": int | null, "release_point": [3] | null, "t_start", "t_end",
                "transfers": {leg: "direct" | "via" | "ompl"}, "timing_ms": {stage: ms},
                "push": {"kind": "across" | "along", "neighbour": int, "direction": [3],
                         "distance": float, "start": [3], "end": [3]} | null}],
     "obstacles": [Obstacle.to_dict()], "cell": WorkCell.to_dict(),
     "limits": {"q_min", "q_max", "qd_max", "qdd_max", "qddd_max"}, "timing_ms": {..}}

Segment names are :data:`sp_motion.sequence.SEQUENCE_SEGMENTS`, a push's
:data:`sp_motion.push.PUSH_SEGMENTS` (a skipped tuber's) and ``home``. Samples are at
``t_k = k·dt`` up to the first sample at/after the end (the final state, at rest), like
``sp_motion.plan/1``; floats are written with Python's shortest round-trip repr, so reading gives
the same bits and rewriting a file read back gives the same bytes.

:meth:`SequenceFile.from_plan` is the one mapping from a :class:`~sp_motion.sequence.SequencePlan`
to this form; the writers go through it, and :func:`read_sequence_json` gives back a
SequenceFile equal to it field by field (``path`` aside).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import InputError, SpMotionError
from .export import StoredSamples, _gripper_dict, _Reader, _short, read_gripper, read_samples
from .fileio import atomic_write, ensure_parent
from .limits import JointLimits
from .trajectory import GripperEvent

if TYPE_CHECKING:
    from perception.obstacles import Obstacle

    from .cell import WorkCell
    from .sequence import SequencePlan

SCHEMA = "sp_motion.sequence/1"
PICK_STATUSES = ("picked", "skipped")
TRANSFER_METHODS = ("direct", "via", "ompl")


def segment_names() -> tuple[str, ...]:
    """Segment names a sequence file may hold: the sequence's pieces and ``home``."""
    from .push import PUSH_SEGMENTS
    from .sequence import SEQUENCE_SEGMENTS

    return (*SEQUENCE_SEGMENTS, *PUSH_SEGMENTS, "home")


@dataclass(frozen=True)
class SequenceSegment:
    """A named interval [t_start, t_end] (s) of the sequence; ``pick`` indexes
    :attr:`SequenceFile.picks` (-1: the final move home)."""

    name: str
    pick: int
    t_start: float
    t_end: float

    def to_dict(self) -> dict:
        return {"name": self.name, "pick": int(self.pick), "t_start": float(self.t_start),
                "t_end": float(self.t_end)}


@dataclass(frozen=True, eq=False)  # compared by value below (arrays), not hashable
class SequencePush:
    """A skipped tuber's singulation push (see :class:`sp_motion.push.PushPlan`): ``kind``,
    the ``neighbour`` it was pushed away from (detection index), the horizontal unit
    ``direction``, the ``distance`` (m) the tuber is pushed, and the TCP positions (m, base
    frame) where the push line starts and ends."""

    kind: str
    neighbour: int
    direction: np.ndarray
    distance: float
    start: np.ndarray
    end: np.ndarray

    def to_dict(self) -> dict:
        return {"kind": self.kind, "neighbour": int(self.neighbour), "direction": _floats(self.direction),
                "distance": float(self.distance), "start": _floats(self.start), "end": _floats(self.end)}

    def __eq__(self, other) -> bool:
        return isinstance(other, SequencePush) and self.to_dict() == other.to_dict()


PUSH_KINDS = ("across", "along")


@dataclass(kw_only=True)
class SequencePick:
    """One tuber of a sequence file (see :class:`sp_motion.sequence.PickRecord`): the grasp as
    ``grasp_point`` / ``grasp_axis`` / ``grasp_width`` (None when the detection had none)."""

    tuber: int
    status: str
    reason: str = ""
    shape_class: str | None = None
    grasp_point: np.ndarray | None = None
    grasp_axis: np.ndarray | None = None
    grasp_width: float | None = None
    place: int | None = None
    release_point: np.ndarray | None = None
    t_start: float = 0.0
    t_end: float = 0.0
    transfers: dict[str, str] = field(default_factory=dict)
    timing_ms: dict[str, float] = field(default_factory=dict)
    push: SequencePush | None = None

    @property
    def planning_ms(self) -> float:
        return float(sum(self.timing_ms.values()))

    @property
    def motion_s(self) -> float:
        return float(self.t_end - self.t_start)

    def to_dict(self) -> dict:
        grasp = None
        if self.grasp_point is not None:
            grasp = {"point": _floats(self.grasp_point), "axis": _floats(self.grasp_axis),
                     "width": None if self.grasp_width is None else float(self.grasp_width)}
        return {"tuber": int(self.tuber), "status": self.status, "reason": self.reason,
                "shape_class": self.shape_class, "grasp": grasp,
                "place": None if self.place is None else int(self.place),
                "release_point": None if self.release_point is None else _floats(self.release_point),
                "t_start": float(self.t_start), "t_end": float(self.t_end),
                "transfers": dict(self.transfers), "timing_ms": dict(self.timing_ms),
                "push": None if self.push is None else self.push.to_dict()}


def _floats(v) -> list[float]:
    return [float(x) for x in np.asarray(v, dtype=float).ravel()]


@dataclass(kw_only=True)
class SequenceFile(StoredSamples):
    """A pick-and-place sequence in file form: the samples plus metadata (SI units, base frame).

    ``sample(t)`` interpolates the samples (cubic Hermite in q from q/qd, linear in qd and qdd,
    as :class:`sp_motion.export.StoredSamples`); at the stored times it returns them exactly.
    """

    robot: str
    joint_names: list[str]
    tcp_frame: str
    dt: float
    q_start: np.ndarray
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    segments: list[SequenceSegment]
    gripper: list[GripperEvent]
    picks: list[SequencePick]
    obstacles: list[Obstacle]
    cell: WorkCell
    limits: JointLimits
    timing_ms: dict[str, float] = field(default_factory=dict)
    path: Path | None = None

    @classmethod
    def from_plan(cls, seq: SequencePlan, dt: float | None = None) -> SequenceFile:
        """The file-level form of a sequence: its trajectory sampled every ``dt`` s (default
        ``seq.plan_config.dt``), segments with the pick each belongs to, gripper events, picks,
        obstacles, cell, limits, q_start, planning times. The one SequencePlan -> SequenceFile
        mapping: the writers write ``from_plan(seq, dt).to_dict()``, and reading that file back
        gives a SequenceFile equal to this one field by field (``path`` aside)."""
        dt = float(seq.plan_config.dt if dt is None else dt)
        robot = seq.robot
        t, q, qd, qdd = seq.trajectory.sample_uniform(dt)
        owners = list(seq.segment_picks)
        if len(owners) != len(seq.trajectory.segments):
            raise InputError(f"sequence has {len(seq.trajectory.segments)} segments but "
                             f"{len(owners)} segment owners")
        segments = [SequenceSegment(str(s.name), int(k), float(s.t_start), float(s.t_end))
                    for s, k in zip(seq.trajectory.segments, owners)]
        picks = []
        for p in seq.picks:
            g = p.grasp
            picks.append(SequencePick(
                tuber=int(p.tuber), status=str(p.status), reason=str(p.reason or ""),
                shape_class=None if p.shape_class is None else str(p.shape_class),
                grasp_point=None if g is None else np.asarray(g.point, dtype=float).copy(),
                grasp_axis=None if g is None else np.asarray(g.axis, dtype=float).copy(),
                grasp_width=None if g is None or g.width is None else float(g.width),
                place=None if p.place is None else int(p.place),
                release_point=None if p.release_point is None else np.asarray(p.release_point, dtype=float).copy(),
                t_start=float(p.t_start), t_end=float(p.t_end),
                transfers={str(k): str(v) for k, v in p.transfers.items()},
                timing_ms={str(k): float(v) for k, v in p.timing_ms.items()},
                push=None if p.push is None else SequencePush(
                    kind=str(p.push.kind), neighbour=int(p.push.neighbour),
                    direction=np.asarray(p.push.direction, dtype=float).copy(), distance=float(p.push.distance),
                    start=p.push.start.translation.copy(), end=p.push.end.translation.copy())))
        return cls(robot=str(robot.name), joint_names=[str(n) for n in robot.joint_names],
                   tcp_frame=str(robot.tcp_frame), dt=dt, q_start=np.asarray(seq.q_start, dtype=float).copy(),
                   t=t, q=q, qd=qd, qdd=qdd, segments=segments, gripper=list(seq.gripper), picks=picks,
                   obstacles=list(seq.obstacles), cell=seq.cell, limits=robot.limits,
                   timing_ms={str(k): float(v) for k, v in dict(seq.timing_ms).items()})

    def to_dict(self) -> dict:
        """The ``sp_motion.sequence/1`` dict (plain JSON types; what the JSON writer writes)."""
        return {
            "schema": SCHEMA,
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "tcp_frame": self.tcp_frame,
            "dt": float(self.dt),
            "q_start": _floats(self.q_start),
            "points": {"t": self.t.tolist(), "q": self.q.tolist(), "qd": self.qd.tolist(),
                       "qdd": self.qdd.tolist()},
            "segments": [s.to_dict() for s in self.segments],
            "gripper": [_gripper_dict(g) for g in self.gripper],
            "picks": [p.to_dict() for p in self.picks],
            "obstacles": [o.to_dict() for o in self.obstacles],
            "cell": self.cell.to_dict(),
            "limits": self.limits.to_dict(),
            "timing_ms": dict(self.timing_ms),
        }

    @property
    def picked(self) -> list[SequencePick]:
        return [p for p in self.picks if p.status == "picked"]


def _as_file(seq, dt: float | None) -> SequenceFile:
    if isinstance(seq, SequenceFile):
        if dt is not None and abs(float(dt) - seq.dt) > 1e-12:
            raise InputError(f"a sequence file holds samples at dt = {seq.dt} s; it cannot be written at {dt} s")
        return seq
    return SequenceFile.from_plan(seq, dt)


def sequence_json_text(seq: SequencePlan | SequenceFile, dt: float | None = None) -> str:
    """The ``sp_motion.sequence/1`` JSON text of a sequence plan (or of a file read back)."""
    return json.dumps(_as_file(seq, dt).to_dict(), allow_nan=False, separators=(",", ":"))


def sequence_csv_text(seq: SequencePlan | SequenceFile, dt: float | None = None) -> str:
    """CSV of the samples: ``t,q_<joint>...,qd_<joint>...,qdd_<joint>...`` (like plan CSV)."""
    sf = _as_file(seq, dt)
    header = ",".join(["t"] + [f"{p}_{n}" for p in ("q", "qd", "qdd") for n in sf.joint_names])
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([sf.t, sf.q, sf.qd, sf.qdd]), delimiter=",", header=header,
               comments="", fmt="%.17g")
    return buf.getvalue()


def write_sequence_json(seq: SequencePlan | SequenceFile, path, dt: float | None = None) -> Path:
    """Write ``sp_motion.sequence/1`` JSON atomically (a failed write keeps the previous file)."""
    text = sequence_json_text(seq, dt)
    path = ensure_parent(path)
    atomic_write(path, text)
    return path


def write_sequence_csv(seq: SequencePlan | SequenceFile, path, dt: float | None = None) -> Path:
    """Write the samples as CSV atomically (see :func:`sequence_csv_text`)."""
    text = sequence_csv_text(seq, dt)
    path = ensure_parent(path)
    atomic_write(path, text)
    return path


# --- reading -----------------------------------------------------------------------------------
class _SeqReader(_Reader):
    def integer(self, v, name: str, lo: int | None = None, hi: int | None = None) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or (lo is not None and v < lo) \
                or (hi is not None and v > hi):
            rng = f" in [{lo}, {hi}]" if hi is not None else (f" >= {lo}" if lo is not None else "")
            self.fail(f"{name} must be an integer{rng}, got {_short(v)}")
        return int(v)

    def string(self, v, name: str, optional: bool = False) -> str | None:
        if v is None and optional:
            return None
        if not isinstance(v, str):
            self.fail(f"{name} must be a string{' or null' if optional else ''}, got {_short(v)}")
        return v

    def numbers(self, v, name: str) -> dict[str, float]:
        return {str(k): self.number(x, f"{name}.{k}") for k, x in self.obj(v, name).items()}


def _read_pick(r: _SeqReader, p, i: int) -> SequencePick:
    ctx = f"picks[{i}]."
    r.obj(p, f"picks[{i}]")
    status = r.key(p, "status", ctx)
    if status not in PICK_STATUSES:
        r.fail(f"picks[{i}].status is {_short(status)}, expected one of {', '.join(PICK_STATUSES)}")
    g = r.key(p, "grasp", ctx)
    point = axis = width = None
    if g is not None:
        r.obj(g, f"picks[{i}].grasp")
        point = r.array(r.key(g, "point", ctx + "grasp."), f"{ctx}grasp.point", (3,))
        axis = r.array(r.key(g, "axis", ctx + "grasp."), f"{ctx}grasp.axis", (3,))
        w = r.key(g, "width", ctx + "grasp.")
        width = None if w is None else r.number(w, f"{ctx}grasp.width")
    place = r.key(p, "place", ctx)
    rel = r.key(p, "release_point", ctx)
    transfers = r.obj(r.key(p, "transfers", ctx), f"{ctx}transfers")
    push = _read_push(r, p.get("push"), f"{ctx}push")  # optional: files before pushes have none
    for leg, method in transfers.items():
        if method not in TRANSFER_METHODS:
            r.fail(f"{ctx}transfers.{leg} is {_short(method)}, expected one of {', '.join(TRANSFER_METHODS)}")
    return SequencePick(
        tuber=r.integer(r.key(p, "tuber", ctx), f"{ctx}tuber", 0), status=status,
        reason=r.string(r.key(p, "reason", ctx), f"{ctx}reason"),
        shape_class=r.string(r.key(p, "shape_class", ctx), f"{ctx}shape_class", optional=True),
        grasp_point=point, grasp_axis=axis, grasp_width=width,
        place=None if place is None else r.integer(place, f"{ctx}place", 0),
        release_point=None if rel is None else r.array(rel, f"{ctx}release_point", (3,)),
        t_start=r.number(r.key(p, "t_start", ctx), f"{ctx}t_start"),
        t_end=r.number(r.key(p, "t_end", ctx), f"{ctx}t_end"),
        transfers={str(k): str(v) for k, v in transfers.items()},
        timing_ms=r.numbers(r.key(p, "timing_ms", ctx), f"{ctx}timing_ms"), push=push)


def _read_push(r, d, ctx: str) -> SequencePush | None:
    if d is None:
        return None
    r.obj(d, ctx)
    kind = r.key(d, "kind", ctx + ".")
    if kind not in PUSH_KINDS:
        r.fail(f"{ctx}.kind is {_short(kind)}, expected one of {', '.join(PUSH_KINDS)}")
    direction = r.array(r.key(d, "direction", ctx + "."), f"{ctx}.direction", (3,))
    if abs(float(np.linalg.norm(direction)) - 1.0) > 1e-6 or abs(float(direction[2])) > 1e-6:
        r.fail(f"{ctx}.direction must be a horizontal unit vector, got {_floats(direction)}")
    distance = r.number(r.key(d, "distance", ctx + "."), f"{ctx}.distance")
    if distance <= 0:
        r.fail(f"{ctx}.distance must be positive, got {distance}")
    return SequencePush(kind=kind, neighbour=r.integer(r.key(d, "neighbour", ctx + "."), f"{ctx}.neighbour", 0),
                        direction=direction, distance=distance,
                        start=r.array(r.key(d, "start", ctx + "."), f"{ctx}.start", (3,)),
                        end=r.array(r.key(d, "end", ctx + "."), f"{ctx}.end", (3,)))


def read_sequence_json(path) -> SequenceFile:
    """Read and check an ``sp_motion.sequence/1`` file; a malformed file raises one-line
    :class:`InputError` ``<file>: <problem>``."""
    from perception.obstacles import Obstacle

    from .cell import WorkCell
    from .documents import load_json

    path = Path(path)
    r = _SeqReader(path)
    d = load_json(path, "sequence file")  # missing, a directory, not UTF-8, bad JSON, huge integers
    if not isinstance(d, dict):
        r.fail("top level must be a JSON object")
    schema = r.key(d, "schema")
    if schema != SCHEMA:
        r.fail(f"schema is {_short(schema)}, expected {SCHEMA!r}")
    robot = r.string(r.key(d, "robot"), "robot")
    tcp = r.string(r.key(d, "tcp_frame"), "tcp_frame")
    names, dt, t, arrays, limits = read_samples(r, d)
    q_start = r.array(r.key(d, "q_start"), "q_start", (len(names),))

    picks = [_read_pick(r, p, i) for i, p in enumerate(r.list(d, "picks"))]

    allowed = segment_names()
    segments = []
    for i, s in enumerate(r.list(d, "segments")):
        ctx = f"segments[{i}]."
        r.obj(s, f"segments[{i}]")
        name = r.key(s, "name", ctx)
        if not isinstance(name, str) or name not in allowed:
            r.fail(f"segments[{i}].name is {_short(name)}, expected one of {', '.join(allowed)}")
        pick = r.integer(r.key(s, "pick", ctx), f"{ctx}pick", -1, len(picks) - 1)
        t0 = r.number(r.key(s, "t_start", ctx), f"{ctx}t_start")
        t1 = r.number(r.key(s, "t_end", ctx), f"{ctx}t_end")
        if t1 < t0:
            r.fail(f"segments[{i}] ends before it starts ({t1!r} < {t0!r})")
        segments.append(SequenceSegment(name, pick, t0, t1))

    gripper = read_gripper(r, d)

    obstacles = []
    for i, o in enumerate(r.list(d, "obstacles")):
        try:
            obstacles.append(Obstacle.from_dict(o))
        except InputError as exc:
            r.fail(f"obstacles[{i}]: {exc}")

    cell_d = r.obj(r.key(d, "cell"), "cell")
    try:
        cell = WorkCell.from_dict(cell_d, f"{path}: cell")
    except SpMotionError as exc:  # "<file>: cell: <field>: <problem>", one line
        raise InputError(str(exc).splitlines()[0]) from None
    timing = r.numbers(r.key(d, "timing_ms"), "timing_ms")
    _check_consistent(r, q_start, t, arrays["q"], segments, picks, cell)
    return SequenceFile(robot=robot, joint_names=list(names), tcp_frame=tcp, dt=dt, q_start=q_start, t=t,
                        q=arrays["q"], qd=arrays["qd"], qdd=arrays["qdd"], segments=segments, gripper=gripper,
                        picks=picks, obstacles=obstacles, cell=cell, limits=limits, timing_ms=timing, path=path)


def _check_consistent(r: _SeqReader, q_start, t, q, segments, picks, cell) -> None:
    """The parts of a sequence file agree: it starts at ``q_start``, its segments follow each
    other in time, its place indices are drop points of its cell."""
    if np.max(np.abs(q[0] - q_start)) > 1e-6:
        r.fail("q_start differs from the first sample points.q[0]")
    prev = float(t[0])
    for i, sg in enumerate(segments):
        if sg.t_start < prev - 1e-9:
            r.fail(f"segments[{i}] ({sg.name}) starts at {sg.t_start:g} s, before the previous one ends "
                   f"({prev:g} s)")
        prev = sg.t_end
    for i, p in enumerate(picks):
        if p.place is not None and not 0 <= p.place < cell.n_places:
            r.fail(f"picks[{i}].place is {p.place}, the cell has drop points 0..{cell.n_places - 1}")


def sequence_to_dict(seq: SequencePlan, dt: float | None = None) -> dict[str, Any]:
    """``SequenceFile.from_plan(seq, dt).to_dict()``."""
    return SequenceFile.from_plan(seq, dt).to_dict()


__all__ = ["SCHEMA", "SequenceFile", "SequencePick", "SequenceSegment", "read_sequence_json", "segment_names",
           "sequence_csv_text", "sequence_json_text", "sequence_to_dict", "write_sequence_csv",
           "write_sequence_json"]
