"""Robot descriptions: YAML in ``robots/`` -> pinocchio model with a TCP frame, limits, gripper.

A robot YAML names its URDF, the arm joints, the TCP (fingertip centre; tool z = approach,
tool y = finger closing), the home posture, datasheet joint limits and the gripper. The loader
writes an *augmented* URDF to a cache folder -- absolute mesh paths, datasheet position and
velocity limits, fingers fixed at full opening, and a fixed ``tcp`` link -- so that pinocchio,
placo and the visualiser all see one and the same 6/7-DoF arm.

URDF locations in the YAML may be
``python://<package>/<path>`` (a file inside an installed Python package, e.g. franky_sim),
``example-robot-data://<path>`` (inside example-robot-data's data folder), an absolute path,
or a path relative to the YAML file.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, ClassVar

import numpy as np
import pinocchio as pin
import yaml
from pydantic import Field, model_validator

from .config import ConfigModel, FieldError, Finite, NonNegative, Positive, Vec3
from .errors import InputError, RobotModelError, SpMotionError, UnknownRobotError
from .limits import JointLimits


def _bundled_robots_dir() -> Path:
    # An installed wheel holds the repository's top-level robots/ as sp_motion/robots/
    # (pyproject.toml package-dir); a checkout or an editable install has it beside sp_motion/.
    here = Path(__file__).resolve().parent
    installed = here / "robots"
    return installed if installed.is_dir() else here.parent / "robots"


ROBOTS_DIR = _bundled_robots_dir()


def robots_dir() -> Path:
    """Folder of the bundled robot YAMLs (``$SP_MOTION_ROBOTS``, else ``robots/`` at the repository
    root in a checkout, ``sp_motion/robots/`` in an installed wheel)."""
    return Path(os.environ.get("SP_MOTION_ROBOTS", ROBOTS_DIR))


def available_robots() -> list[str]:
    """Names of the bundled robots (``robots/*.yaml``)."""
    return sorted(p.stem for p in robots_dir().glob("*.yaml"))


def example_robot_data_share() -> Path:
    """``.../cmeel.prefix/share`` holding ``example-robot-data/robots`` (the package:// root)."""
    candidates = [Path(p) / "cmeel.prefix" / "share" for p in sys.path if p]
    candidates.append(Path(sys.prefix) / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}"
                      / "site-packages" / "cmeel.prefix" / "share")
    for c in candidates:
        if (c / "example-robot-data" / "robots").is_dir():
            return c
    raise RobotModelError("example-robot-data is not installed (no cmeel.prefix/share/example-robot-data "
                          "on sys.path); pip install example-robot-data==6.0.0")


def cache_dir() -> Path:
    """Where augmented URDFs are written: ``$SP_MOTION_CACHE/robots``, else
    ``$XDG_CACHE_HOME/sp_motion/robots`` (default ``~/.cache``) -- never inside the installed
    package, which may be read-only. If that folder cannot be created, a per-user folder in the
    system temp dir is used instead."""
    env = os.environ.get("SP_MOTION_CACHE")
    if env:
        d = Path(env).expanduser() / "robots"
        d.mkdir(parents=True, exist_ok=True)  # an explicit choice: its error is the user's to see
        return d
    xdg = os.environ.get("XDG_CACHE_HOME")
    try:
        base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
        d = base / "sp_motion" / "robots"
        d.mkdir(parents=True, exist_ok=True)
    except (OSError, RuntimeError):  # no (writable) home: a service account, a read-only root
        uid = os.getuid() if hasattr(os, "getuid") else "user"
        d = Path(tempfile.gettempdir()) / f"sp_motion-{uid}" / "robots"
        d.mkdir(parents=True, exist_ok=True)
    return d


def _ensure_ros_package_path(share: Path) -> None:
    # placo resolves package:// through ROS_PACKAGE_PATH; the augmented URDF uses absolute
    # paths, but keep the variable right for anyone loading the original URDFs.
    paths = [p for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    if str(share) not in paths:
        os.environ["ROS_PACKAGE_PATH"] = os.pathsep.join([str(share), *paths])


def resolve_resource(ref: str, base_dir: Path) -> Path:
    """Resolve a YAML file reference (see module docstring) to an existing absolute path."""
    if not isinstance(ref, str) or not ref:
        raise RobotModelError(f"file reference must be a non-empty string, got {ref!r}")
    if ref.startswith("python://"):
        pkg, _, rest = ref[len("python://"):].partition("/")
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            raise RobotModelError(f"{ref}: Python package {pkg!r} is not installed")
        path = Path(list(spec.submodule_search_locations)[0]) / rest
    elif ref.startswith("example-robot-data://"):
        path = example_robot_data_share() / "example-robot-data" / ref[len("example-robot-data://"):]
    else:
        path = Path(ref).expanduser()
        if not path.is_absolute():
            path = base_dir / path
    if not path.is_file():
        raise RobotModelError(f"{ref}: file not found ({path})")
    return path.resolve()


def _rpy_matrix(rpy) -> np.ndarray:
    return pin.rpy.rpyToMatrix(*[float(a) for a in rpy])


def _floats(s: str | None, n: int, default: float = 0.0) -> np.ndarray:
    return np.array([float(v) for v in s.split()]) if s else np.full(n, default)


@dataclass(frozen=True)
class GripperSpec:
    """Parallel gripper: max opening (m, between fingertips), force (N), closing speed (m/s),
    ``pad_width`` (m: how wide a fingertip is across the closing direction, along tool x)."""

    max_opening: float
    force: float
    max_force: float
    speed: float
    finger_joints: tuple[str, ...] = ()
    finger_links: tuple[str, ...] = ()
    pad_width: float = 0.0

    def close_duration(self, from_width: float, to_width: float = 0.0) -> float:
        """Seconds to close from ``from_width`` to ``to_width`` at the nominal speed."""
        return max(0.0, float(from_width) - float(to_width)) / self.speed


@dataclass(frozen=True)
class TcpSpec:
    """The TCP frame: ``name``, its ``parent`` link and the fixed offset ``parent_T_tcp``."""

    name: str
    parent: str
    placement: pin.SE3


class Robot:
    """A fixed-base arm loaded from a robot YAML.

    Frames: the URDF root is the world (robot base). ``fk(q)`` gives ``world_T_tcp``.
    Attributes: ``name``, ``model`` (pinocchio.Model with the TCP frame), ``collision_model``,
    ``visual_model`` (pinocchio.GeometryModel, lazy), ``tcp_frame`` / ``tcp_frame_id``,
    ``joint_names``, ``q_home``, ``limits`` (:class:`JointLimits`, datasheet values),
    ``gripper`` (:class:`GripperSpec`), ``urdf_path`` (augmented URDF), ``source_urdf``,
    ``package_dirs``, ``srdf_pairs`` (link pairs excluded from self-collision),
    ``kinematics_urdf_path`` (same tree without geometry, for placo).
    """

    KEYS = {"name", "description", "urdf", "collision_urdf", "srdf", "srdf_rename", "joints",
            "flange_frame", "tcp", "q_home", "limits", "gripper", "collision_ignore"}

    def __init__(self, spec: dict[str, Any], yaml_path: Path):
        self.yaml_path = yaml_path
        self.spec = spec
        base_dir = yaml_path.parent
        f = RobotFile.from_dict(spec, yaml_path)  # keys, types, sizes: '<file>: <field>: <problem>'
        self.name: str = f.name
        self.description: str = f.description or self.name
        self.joint_names: list[str] = list(f.joints)
        nq = len(self.joint_names)
        try:
            self.limits = JointLimits(**{k: np.array(v, dtype=float) for k, v in f.limits.to_dict().items()})
        except Exception as exc:  # InputError from JointLimits: re-raise as a model error
            raise RobotModelError(f"{yaml_path}: limits: {exc}") from exc
        self.q_home = np.array(f.q_home, dtype=float)
        if not np.all(self.limits.within(self.q_home)):
            bad = [self.joint_names[i] for i in np.flatnonzero(~self.limits.within(self.q_home))]
            raise RobotModelError(f"{yaml_path}: q_home: outside the joint limits at {bad}")
        g = f.gripper
        self.gripper = GripperSpec(max_opening=g.max_opening, force=g.force, max_force=g.max_force or g.force,
                                   speed=g.speed, finger_joints=tuple(g.finger_joints),
                                   finger_links=tuple(g.finger_links), pad_width=g.pad_width)
        self.tcp = TcpSpec(name=f.tcp.name, parent=f.tcp.parent,
                           placement=pin.SE3(_rpy_matrix(np.array(f.tcp.rpy)), np.array(f.tcp.xyz)))
        self.tcp_frame: str = self.tcp.name
        self.flange_frame: str = f.flange_frame or self.tcp.parent

        share = example_robot_data_share()
        _ensure_ros_package_path(share)
        self.package_dirs: list[str] = [str(share)]
        self.source_urdf = resolve_resource(f.urdf, base_dir)
        coll_ref = spec.get("collision_urdf")
        self.source_collision_urdf = (resolve_resource(coll_ref, base_dir) if coll_ref
                                      else self.source_urdf)
        self.urdf_path = self._augment(self.source_urdf, "")
        self.collision_urdf_path = (self.urdf_path if self.source_collision_urdf == self.source_urdf
                                    else self._augment(self.source_collision_urdf, "-collision"))

        self.kinematics_urdf_path = self._augment(self.source_urdf, "-kinematics", geometry=False)
        try:
            self.model: pin.Model = pin.buildModelFromUrdf(str(self.urdf_path))
            self.collision_model = pin.buildGeomFromUrdf(
                self.model, str(self.collision_urdf_path), pin.GeometryType.COLLISION, None,
                self.package_dirs)
        except (RuntimeError, ValueError) as exc:
            raise RobotModelError(f"{yaml_path}: pinocchio cannot load {self.urdf_path}: {exc}") from exc
        names = list(self.model.names)[1:]
        if names != self.joint_names:
            raise RobotModelError(f"{yaml_path}: URDF joints {names} differ from 'joints' {self.joint_names}")
        if self.model.nq != nq or self.model.nv != nq:
            raise RobotModelError(f"{yaml_path}: only 1-DoF revolute/prismatic arm joints are supported")
        if not self.model.existFrame(self.tcp_frame):
            raise RobotModelError(f"{yaml_path}: TCP frame {self.tcp_frame!r} missing after augmentation")
        if not self.model.existFrame(self.flange_frame):
            raise RobotModelError(f"{yaml_path}: flange_frame {self.flange_frame!r} is not a frame of the URDF")
        self.tcp_frame_id: int = self.model.getFrameId(self.tcp_frame)
        self.srdf_pairs = self._srdf_pairs(spec, base_dir)
        self._data = self.model.createData()

    @cached_property
    def visual_model(self) -> pin.GeometryModel:
        """Visual geometry (meshes; loaded on first use: the Franka .dae files take ~1 s)."""
        try:
            return pin.buildGeomFromUrdf(self.model, str(self.urdf_path), pin.GeometryType.VISUAL,
                                         None, self.package_dirs)
        except (RuntimeError, ValueError) as exc:
            raise RobotModelError(f"{self.yaml_path}: pinocchio cannot load the visuals: {exc}") from exc

    # --- URDF augmentation -------------------------------------------------------------------
    def _augment(self, source: Path, suffix: str, geometry: bool = True) -> Path:
        """Write the augmented URDF (see module docstring) to the cache; return its path.

        ``geometry=False`` drops visual/collision elements: a kinematics-only URDF that placo
        loads in milliseconds (it would otherwise parse every mesh).
        """
        try:
            tree = ET.parse(source)
        except ET.ParseError as exc:
            raise RobotModelError(f"{source}: not a valid URDF ({exc})") from exc
        root = tree.getroot()
        if not geometry:
            for link in root.findall("link"):
                for tag in ("visual", "collision"):
                    for el in link.findall(tag):
                        link.remove(el)
        share = Path(self.package_dirs[0])
        for mesh in root.iter("mesh"):
            fn = mesh.get("filename", "")
            if fn.startswith("package://"):
                path = share / fn[len("package://"):]
            elif fn.startswith("file://"):
                path = Path(fn[len("file://"):])
            else:
                path = Path(fn) if os.path.isabs(fn) else source.parent / fn
            if not path.is_file():
                raise RobotModelError(f"{source}: mesh {fn!r} not found at {path}")
            mesh.set("filename", str(path.resolve()))

        joints = {j.get("name"): j for j in root.findall("joint")}
        finger_open = self.gripper.max_opening / 2.0
        for name in self.gripper.finger_joints:
            j = joints.get(name)
            if j is None:
                raise RobotModelError(f"{self.yaml_path}: finger joint {name!r} not in {source.name}")
            # Fix the finger at full opening: prismatic offset along its axis, in the joint frame.
            origin = j.find("origin")
            if origin is None:
                origin = ET.SubElement(j, "origin")
            xyz = _floats(origin.get("xyz"), 3)
            rpy = _floats(origin.get("rpy"), 3)
            axis_el = j.find("axis")  # URDF default axis: x
            axis = _floats(axis_el.get("xyz"), 3) if axis_el is not None else np.array([1.0, 0.0, 0.0])
            lim = j.find("limit")
            upper = float(lim.get("upper", finger_open)) if lim is not None else finger_open
            xyz = xyz + _rpy_matrix(rpy) @ (axis * min(finger_open, upper))
            origin.set("xyz", " ".join(f"{v:.9g}" for v in xyz))
            j.set("type", "fixed")
            for tag in ("axis", "limit", "mimic", "dynamics", "safety_controller"):
                for el in j.findall(tag):
                    j.remove(el)

        for i, name in enumerate(self.joint_names):
            j = joints.get(name)
            if j is None:
                raise RobotModelError(f"{self.yaml_path}: joint {name!r} not in {source.name}")
            if j.get("type") == "continuous":
                j.set("type", "revolute")
            lim = j.find("limit")
            if lim is None:
                lim = ET.SubElement(j, "limit", effort="0")
            # Datasheet ranges; the URDF's (often wider) ranges would let IK leave them.
            lim.set("lower", f"{self.limits.q_min[i]:.9g}")
            lim.set("upper", f"{self.limits.q_max[i]:.9g}")
            lim.set("velocity", f"{self.limits.qd_max[i]:.9g}")
        movable = [n for n, j in joints.items() if j.get("type") not in ("fixed", "floating", "planar")
                   and n not in self.joint_names]
        if movable:
            raise RobotModelError(f"{self.yaml_path}: URDF joints {movable} are neither arm joints "
                                  "nor gripper.finger_joints")
        links = {link.get("name") for link in root.findall("link")}
        if self.tcp.parent not in links:
            raise RobotModelError(f"{self.yaml_path}: tcp.parent {self.tcp.parent!r} is not a link")
        if self.tcp.name in links:
            raise RobotModelError(f"{self.yaml_path}: tcp.name {self.tcp.name!r} already is a link")
        ET.SubElement(root, "link", name=self.tcp.name)
        tj = ET.SubElement(root, "joint", name=f"{self.tcp.name}_joint", type="fixed")
        ET.SubElement(tj, "parent", link=self.tcp.parent)
        ET.SubElement(tj, "child", link=self.tcp.name)
        rpy = pin.rpy.matrixToRpy(self.tcp.placement.rotation)
        ET.SubElement(tj, "origin", xyz=" ".join(f"{v:.12g}" for v in self.tcp.placement.translation),
                      rpy=" ".join(f"{v:.12g}" for v in rpy))

        text = ET.tostring(root, encoding="unicode")
        digest = hashlib.sha1(text.encode()).hexdigest()[:12]
        out = cache_dir() / f"{self.name}{suffix}-{digest}.urdf"
        if not out.exists():
            from .fileio import atomic_write

            atomic_write(out, '<?xml version="1.0"?>\n' + text)  # parallel processes may write it too
        return out

    def _srdf_pairs(self, spec: dict[str, Any], base_dir: Path) -> list[tuple[str, str]]:
        """Link pairs never checked for self-collision (SRDF disable_collisions + YAML extras)."""
        pairs: list[tuple[str, str]] = []
        if spec.get("srdf"):
            srdf = resolve_resource(spec["srdf"], base_dir)
            rename = spec.get("srdf_rename") or {}
            if not (isinstance(rename, dict) and all(isinstance(x, str) for x in (*rename, *rename.values()))):
                raise RobotModelError(f"{self.yaml_path}: srdf_rename must map name prefixes to prefixes, "
                                      f"got {rename!r}")
            try:
                root = ET.parse(srdf).getroot()
            except ET.ParseError as exc:
                raise RobotModelError(f"{srdf}: not a valid SRDF ({exc})") from exc
            for el in root.iter("disable_collisions"):
                a, b = el.get("link1", ""), el.get("link2", "")
                for old, new in rename.items():
                    a, b = a.replace(old, new), b.replace(old, new)
                pairs.append((a, b))
        for pair in spec.get("collision_ignore", []) or []:
            if not (isinstance(pair, (list, tuple)) and len(pair) == 2):
                raise RobotModelError(f"{self.yaml_path}: collision_ignore entries must be [link, link]")
            pairs.append((str(pair[0]), str(pair[1])))
        return pairs

    # --- kinematics ----------------------------------------------------------------------------
    @property
    def nq(self) -> int:
        return self.model.nq

    def data(self) -> pin.Data:
        """A fresh pinocchio.Data for this model (one per thread / caller)."""
        return self.model.createData()

    def check_q(self, q, what: str = "q") -> np.ndarray:
        """``q`` as a finite float array of shape (nq,); raises InputError otherwise."""
        try:
            a = np.asarray(q, dtype=float).reshape(self.nq)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{what} must have {self.nq} joint values for {self.name}, got {q!r}") from exc
        if not np.all(np.isfinite(a)):
            raise InputError(f"{what} must be finite, got {a.tolist()}")
        return a

    def fk(self, q, frame: str | None = None) -> pin.SE3:
        """``world_T_frame`` at joint positions ``q`` (default frame: the TCP)."""
        q = self.check_q(q)
        if frame is None:
            fid = self.tcp_frame_id
        elif self.model.existFrame(frame):
            fid = self.model.getFrameId(frame)
        else:
            raise InputError(f"{self.name} has no frame {frame!r}")
        pin.framesForwardKinematics(self.model, self._data, q)
        return pin.SE3(self._data.oMf[fid])

    def jacobian(self, q) -> np.ndarray:
        """6×nq TCP Jacobian in LOCAL_WORLD_ALIGNED (linear first), at ``q``."""
        q = self.check_q(q)
        return pin.computeFrameJacobian(self.model, self._data, q, self.tcp_frame_id,
                                        pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)

    # --- placo ---------------------------------------------------------------------------------
    def placo_robot(self):
        """A new ``placo.RobotWrapper`` on the kinematics-only augmented URDF."""
        import placo

        return placo.RobotWrapper(str(self.kinematics_urdf_path), placo.Flags.ignore_collisions)

    @cached_property
    def placo(self):
        """A cached ``placo.RobotWrapper`` shared by this robot's IK solvers (not thread-safe)."""
        return self.placo_robot()

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, nq={self.nq}, tcp={self.tcp_frame!r}, urdf={self.source_urdf.name!r})"


# --- the robot YAML as a config model ---------------------------------------------------------
class _Limits(ConfigModel):
    error_class: ClassVar[type[SpMotionError]] = RobotModelError
    q_min: list[Finite]
    q_max: list[Finite]
    qd_max: list[Finite]
    qdd_max: list[Finite]
    qddd_max: list[Finite]


class _Gripper(ConfigModel):
    error_class: ClassVar[type[SpMotionError]] = RobotModelError
    max_opening: Positive
    force: Positive
    max_force: Positive | None = None
    speed: Positive = 0.05
    finger_joints: list[str] = Field(default_factory=list)
    finger_links: list[str] = Field(default_factory=list)
    pad_width: NonNegative = 0.0


class _Tcp(ConfigModel):
    error_class: ClassVar[type[SpMotionError]] = RobotModelError
    name: str = "tcp"
    parent: str
    xyz: Vec3
    rpy: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])


class RobotFile(ConfigModel):
    """The robot YAML (see ``robots/*.yaml``); a bad value is a RobotModelError
    ``<file>: <field>: <problem>``. URDF-dependent checks happen in :class:`Robot`."""

    error_class: ClassVar[type[SpMotionError]] = RobotModelError
    what: ClassVar[str] = "robot YAML"

    name: str
    description: str | None = None
    urdf: Annotated[str, Field(min_length=1)]
    collision_urdf: str | None = None
    srdf: str | None = None
    srdf_rename: dict[str, str] = Field(default_factory=dict)
    joints: Annotated[list[str], Field(min_length=1)]
    flange_frame: str | None = None
    tcp: _Tcp
    q_home: list[Finite]
    limits: _Limits
    gripper: _Gripper
    collision_ignore: list[Annotated[list[str], Field(min_length=2, max_length=2)]] = Field(default_factory=list)

    @model_validator(mode="after")
    def _sizes(self) -> RobotFile:
        n = len(self.joints)
        for key, v in [("q_home", self.q_home)] + [(f"limits.{k}", getattr(self.limits, k))
                                                    for k in ("q_min", "q_max", "qd_max", "qdd_max", "qddd_max")]:
            if len(v) != n:
                raise FieldError(key, f"has {len(v)} values, the robot has {n} joints")
        return self


_CACHE: dict[Path, Robot] = {}


def yaml_error_message(exc: yaml.YAMLError) -> str:
    """One line for a YAML parse error: the problem and where (PyYAML's text spans lines)."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return " ".join(f"{problem}{where}".split())


def bundled_yaml(ref: str, folder: Path, what: str, available, error: type[Exception]) -> Path:
    """``ref`` as a YAML path: a bare name (no ``.yaml``, no directory) is ``folder/<name>.yaml``
    and must exist (else ``error`` listing ``available()``); anything else is taken as a path."""
    path = Path(ref).expanduser()
    if path.suffix.lower() not in (".yaml", ".yml") and os.sep not in ref:
        path = folder / f"{ref}.yaml"
        if not path.is_file():
            raise error(f"unknown {what} {ref!r}; available: {', '.join(available())} (or pass a {what} YAML path)")
    return path


def load_robot(name_or_yaml_path: str | os.PathLike | Robot) -> Robot:
    """Load a bundled robot by name (``fr3``, ``panda``, ``ur5``) or from a YAML path.

    Loaded robots are cached per YAML path (the model is read-only by convention).
    Raises UnknownRobotError for an unknown name / missing file, RobotModelError for a bad YAML.
    """
    if isinstance(name_or_yaml_path, Robot):
        return name_or_yaml_path
    ref = str(name_or_yaml_path)
    path = bundled_yaml(ref, robots_dir(), "robot", available_robots, UnknownRobotError)
    if not path.is_file():
        raise UnknownRobotError(f"robot YAML not found: {ref}")
    path = path.resolve()
    if path in _CACHE:
        return _CACHE[path]
    # RobotModelError: unreadable, a directory, not UTF-8, bad YAML, a 400-digit integer
    spec = RobotFile.load_document(path)
    if not isinstance(spec, dict):
        raise RobotModelError(f"{path}: a robot YAML must be a mapping")
    robot = Robot(spec, path)
    _CACHE[path] = robot
    return robot
