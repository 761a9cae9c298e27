"""The physics cell: a MuJoCo model of the FR3 + Franka hand, the soil, the crate and a scene's
tubers, stones and clods as free bodies; settling under gravity; the camera image of the
settled bodies.

Frames and units: the MuJoCo world is the robot base frame (metres, kg, s). The arm and hand
are franky-sim's own MJCF (``franky_sim/assets/fr3.xml``: real finger meshes and fingertip pads),
so the trials and the ``franky-sim`` engine run the same robot.

Modelling choices (also in the README's physics section):

- **Tubers** are free bodies. Their collision shape is a convex decomposition along the
  centreline: the generated mesh is cut into ``pieces`` runs of consecutive rings (neighbours
  share a ring, so the pieces overlap and leave no gap), and MuJoCo takes each run's convex hull.
  A bent tuber is therefore a chain of convex slices, not one convex blob that would fill its
  inside bend. Mass and inertia come from the exact (non-convex) mesh at ``tuber_density``
  (sweet potato flesh ≈ 1.05 g/cm³ — the issue's value; published measurements of sweet potato
  roots fall around 1.0–1.1 g/cm³).
- **Stones and clods** are free bodies with their convex hull (they are convex lumps), at
  ``stone_density`` / ``clod_density``. Leaves, vine pieces, straw and soil crumbs are drawn but
  have no collision shape (they would not stop a gripper).
- **Partial burial is not modelled**: the soil is a rigid plane, so a body the generator sank
  into it is first raised until it rests on the surface (and bodies lying on others are raised
  out of them), then everything settles under gravity before the camera renders. The image,
  the ground truth and the physics therefore all show the same resting bodies. What a buried
  tuber adds in the field (suction of the soil, a hidden lower half) is left out.
- **Contacts**: elliptic friction cones, ``condim`` 4 (torsional friction) between the fingers
  and everything, 6 (rolling resistance too) for the loose bodies so that they come to rest.
  Friction coefficients are per material (``*_friction``); MuJoCo uses the larger of a pair's
  two. ``friction_scale`` multiplies all of them (the sensitivity runs use 0.5 and 1.5).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import Field

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering (perception.scenes.render)
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import mujoco  # noqa: E402

from ..config import ConfigModel, NonNegative, Positive  # noqa: E402
from ..errors import InputError  # noqa: E402

FR3_JOINTS = tuple(f"fr3_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_joint1", "finger_joint2")
FINGER_BODIES = ("left_finger", "right_finger")
HAND_BODY = "hand"


def franky_sim_mjcf() -> Path:
    """franky-sim's FR3 + Franka hand MJCF (its meshes lie beside it)."""
    import franky_sim

    return Path(franky_sim.__file__).parent / "assets" / "fr3.xml"


def check_robot(robot) -> None:
    """The physics cell is franky-sim's FR3 + Franka hand: refuse plans for another arm
    (InputError, one line) before anything runs."""
    if getattr(robot, "name", None) != "fr3":
        raise InputError(f"physics trials model franky-sim's FR3 + Franka hand; robot "
                         f"{getattr(robot, 'name', robot)!r} is not it (use --robot fr3 and an fr3 cell)")


class PhysicsConfig(ConfigModel):
    """Physical parameters of the cell (SI units). See the module docstring for the choices."""

    what: ClassVar[str] = "physics config"

    timestep: Positive = 0.001
    tuber_density: Positive = 1050.0  # kg/m³
    stone_density: Positive = 2600.0
    clod_density: Positive = 1500.0
    tuber_pieces: int = Field(default=8, ge=1, le=39)
    tuber_friction: Positive = 0.6  # skin on rubber pads / soil
    finger_friction: Positive = 1.0  # Franka fingertip pads (rubber)
    soil_friction: Positive = 0.8
    crate_friction: Positive = 0.5
    torsional_friction: NonNegative = 0.004  # m (torque per unit normal force)
    rolling_friction: NonNegative = 0.0005  # m
    friction_scale: Positive = 1.0
    # Contact time constant of the loose bodies (s; MuJoCo's solref[0], default 0.02). Stiffer
    # than the default: with 0.02 a finger driven by the arm's servos sank centimetres into a
    # tuber it landed on and stayed stuck inside it. Must be >= 2 timesteps.
    contact_timeconst: Positive = 0.004
    settle_time: Positive = 2.0  # s, at most
    settle_speed: Positive = 0.003  # m/s: settled when every loose body is slower
    gripper_force: NonNegative = 70.0  # N per finger (the hand's continuous grasp force)
    gripper_speed: Positive = 0.05  # m/s per finger (franky-sim's and the datasheet's limit)


@dataclass
class LooseBody:
    """A free body of the scene: ``kind`` "tuber" | "stone" | "clod"; ``ref`` the generator's
    object (a :class:`perception.scenes.generate.Tuber` or a clutter item)."""

    name: str
    kind: str
    ref: object
    tuber_id: int = 0
    body_id: int = -1
    qpos_adr: int = -1
    qvel_adr: int = -1
    geom_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


def tuber_pieces(vertices: np.ndarray, rings: int, sectors1: int, n: int) -> list[np.ndarray]:
    """Vertex sets of ``n`` convex pieces along a generated tuber's centreline.

    ``vertices`` are :func:`perception.scenes.tuber.build_mesh`'s: ``rings`` × ``sectors1``
    ring vertices, then the two tips. Pieces are runs of consecutive rings; neighbours share
    their boundary ring, the first and last take the tips."""
    grid = vertices[: rings * sectors1].reshape(rings, sectors1, 3)
    tip0, tip1 = vertices[rings * sectors1], vertices[rings * sectors1 + 1]
    edges = np.linspace(0, rings - 1, n + 1).round().astype(int)
    out = []
    for k in range(n):
        pts = grid[edges[k]: edges[k + 1] + 1].reshape(-1, 3)
        if k == 0:
            pts = np.vstack([tip0, pts])
        if k == n - 1:
            pts = np.vstack([pts, tip1])
        out.append(pts)
    return out


def welded_mesh(vertices: np.ndarray, faces: np.ndarray, rings: int, sectors1: int, centre: np.ndarray):
    """The generated mesh without its texture seam (the last ring column duplicates the first),
    every face wound outward (away from the nearest ``centre`` point; the generator's tip caps
    are wound against their neighbours): a closed, consistently oriented surface, as MuJoCo's
    exact inertia needs."""
    sectors = sectors1 - 1
    nv = rings * sectors1
    old = np.arange(len(vertices))
    r, j = old // sectors1, old % sectors1
    new = np.where(old < nv, r * sectors + j % sectors, rings * sectors + (old - nv))
    keep = (old >= nv) | (j < sectors)
    V, F = vertices[keep].astype(np.float64), new[faces].astype(np.int32)
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    mid = tri.mean(1)
    near = centre[np.argmin(((mid[:, None, :] - centre[None]) ** 2).sum(2), axis=1)]
    flip = np.sum(n * (mid - near), axis=1) < 0
    F[flip] = F[flip][:, ::-1]
    return V, F


def _mesh_rings(mesh) -> tuple[int, int]:
    rings = len(mesh.centre)
    sectors1 = (len(mesh.vertices) - 2) // rings
    if rings * sectors1 + 2 != len(mesh.vertices):
        raise InputError("tuber mesh is not a generated ring mesh (rings x sectors + 2 tips)")
    return rings, sectors1


class CellModel:
    """The compiled physics cell of one scene layout (see the module docstring).

    ``layout`` is a :class:`perception.scenes.generate.SceneLayout`; ``cell`` a
    :class:`sp_motion.cell.WorkCell`; ``q_home`` the arm's start (7 joint positions, rad)."""

    def __init__(self, layout, cell, q_home, config: PhysicsConfig | None = None):
        self.config = c = config or PhysicsConfig()
        self.layout, self.cell = layout, cell
        self.q_home = np.asarray(q_home, float).reshape(7)
        spec = mujoco.MjSpec.from_file(str(franky_sim_mjcf()))
        spec.meshdir = str(franky_sim_mjcf().parent / "meshes")  # the file's "assets" is relative to franky-sim's cwd
        spec.option.timestep = c.timestep
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = 10.0
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        s = c.friction_scale
        # Fingers: pads and finger meshes grip with torsional friction.
        for g in spec.geoms:
            if g.contype or g.conaffinity:
                parent = g.parent.name if g.parent is not None else ""
                if parent in FINGER_BODIES:
                    g.condim = 4
                    g.friction = [c.finger_friction * s, c.torsional_friction * s, c.rolling_friction * s]
        wb = spec.worldbody
        gz = float(cell.ground_z)
        wb.add_geom(name="soil", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2.0, 2.0, 0.01], pos=[0, 0, gz],
                    friction=[c.soil_friction * s, c.torsional_friction * s, c.rolling_friction * s],
                    condim=3, rgba=[0.4, 0.3, 0.2, 1])
        for name, size, M in cell.crate_boxes():
            wb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(np.asarray(size) / 2),
                        pos=list(M.translation), quat=list(_quat(M.rotation)), condim=3,
                        friction=[c.crate_friction * s, 0.005, 0.0001], rgba=[0.3, 0.5, 0.8, 1])
        self.bodies: list[LooseBody] = []
        for tb in layout.tubers:
            self._add_tuber(spec, tb)
        for i, it in enumerate(layout.items):
            if it.kind in ("stone", "clod") and it.geom == "mesh":
                self._add_lump(spec, f"{it.kind}_{i}", it)
        try:
            self.model = spec.compile()
        except ValueError as exc:
            raise InputError(f"MuJoCo could not compile the physics cell: {exc}") from exc
        self.spec = spec
        m = self.model
        self.data = mujoco.MjData(m)
        self.arm_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in FR3_JOINTS])
        self.arm_dof = np.array([m.jnt_dofadr[m.joint(n).id] for n in FR3_JOINTS])
        self.finger_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in FINGER_JOINTS])
        self.finger_dof = np.array([m.jnt_dofadr[m.joint(n).id] for n in FINGER_JOINTS])
        robot_bodies = {m.body(n).id for n in ("base", *(f"fr3_link{i}" for i in range(8)), HAND_BODY,
                                               *FINGER_BODIES)}
        self.finger_body_ids = np.array([m.body(n).id for n in FINGER_BODIES])
        self.robot_geom = np.isin(m.geom_bodyid, list(robot_bodies))
        self.finger_geom = np.isin(m.geom_bodyid, self.finger_body_ids)
        self.body_of_geom = np.full(m.ngeom, -1)
        for k, b in enumerate(self.bodies):
            b.body_id = m.body(b.name).id
            jid = m.body_jntadr[b.body_id]
            b.qpos_adr, b.qvel_adr = int(m.jnt_qposadr[jid]), int(m.jnt_dofadr[jid])
            b.geom_ids = np.nonzero(m.geom_bodyid == b.body_id)[0]
            self.body_of_geom[b.geom_ids] = k
        self.reset_robot()

    # --- building -------------------------------------------------------------------------------
    def _friction(self, mu: float) -> list[float]:
        s = self.config.friction_scale
        return [mu * s, self.config.torsional_friction * s, self.config.rolling_friction * s]

    def _add_tuber(self, spec, tb) -> None:
        c = self.config
        mesh = tb.mesh
        rings, sectors1 = _mesh_rings(mesh)
        name = f"tuber_{tb.id}"
        body = spec.worldbody.add_body(name=name, pos=list(map(float, tb.t)), quat=list(_quat(tb.R)))
        body.add_freejoint(name=f"{name}_free")
        V, F = welded_mesh(mesh.vertices, mesh.faces, rings, sectors1, mesh.centre)
        vis = spec.add_mesh(name=f"{name}_vis")
        vis.uservert = V.ravel().tolist()
        vis.userface = F.ravel().tolist()
        vis.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_EXACT
        # The exact mesh carries the mass (density × its volume) but never collides.
        body.add_geom(name=f"{name}_mass", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_vis",
                      density=c.tuber_density, contype=0, conaffinity=0, group=2, rgba=[0.6, 0.3, 0.2, 1])
        for k, pts in enumerate(tuber_pieces(mesh.vertices, rings, sectors1, c.tuber_pieces)):
            pm = spec.add_mesh(name=f"{name}_p{k}")
            pm.uservert = pts.astype(np.float64).ravel().tolist()
            body.add_geom(name=f"{name}_p{k}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_p{k}",
                          density=0.0, condim=6, friction=self._friction(c.tuber_friction), group=3,
                          solref=[c.contact_timeconst, 1.0],
                          rgba=[0.8, 0.4, 0.3, 0.5])
        self.bodies.append(LooseBody(name, "tuber", tb, tuber_id=int(tb.id)))

    def _add_lump(self, spec, name: str, it) -> None:
        c = self.config
        body = spec.worldbody.add_body(name=name, pos=list(map(float, it.pos)), quat=list(map(float, it.quat)))
        body.add_freejoint(name=f"{name}_free")
        pm = spec.add_mesh(name=name)
        pm.uservert = np.asarray(it.vertices, np.float64).ravel().tolist()
        dens = c.stone_density if it.kind == "stone" else c.clod_density
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, density=dens, condim=6,
                      solref=[c.contact_timeconst, 1.0],
                      friction=self._friction(c.tuber_friction), rgba=list(it.rgba))
        self.bodies.append(LooseBody(name, it.kind, it))

    # --- state ----------------------------------------------------------------------------------
    def reset_robot(self, q=None, width: float = 0.08) -> None:
        d = self.data
        d.qpos[self.arm_qpos] = self.q_home if q is None else np.asarray(q, float)
        d.qpos[self.finger_qpos] = width / 2
        d.qvel[self.arm_dof] = 0.0
        d.qvel[self.finger_dof] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def tuber(self, tuber_id: int) -> LooseBody:
        for b in self.bodies:
            if b.kind == "tuber" and b.tuber_id == tuber_id:
                return b
        raise KeyError(tuber_id)

    def tubers(self) -> list[LooseBody]:
        return [b for b in self.bodies if b.kind == "tuber"]

    def position(self, b: LooseBody) -> np.ndarray:
        """Body origin (the tuber's chord midpoint), base frame, m."""
        return self.data.xpos[b.body_id].copy()

    def lowest_z(self, b: LooseBody) -> float:
        """Lowest point of the body's collision shape (m, world z)."""
        m, d = self.model, self.data
        zs = []
        for g in b.geom_ids:
            if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
                continue
            mid = m.geom_dataid[g]
            a, n = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            V = m.mesh_vert[a:a + n]
            zs.append(float((V @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])[:, 2].min()))
        return min(zs)

    def remove(self, b: LooseBody) -> None:
        """Take a body out of the physics (it keeps floating, far away, touching nothing)."""
        m, d = self.model, self.data
        m.geom_contype[b.geom_ids] = 0
        m.geom_conaffinity[b.geom_ids] = 0
        m.body_gravcomp[b.body_id] = 1.0
        d.qpos[b.qpos_adr:b.qpos_adr + 3] = [5.0 + b.body_id, 5.0, 1.0]
        d.qvel[b.qvel_adr:b.qvel_adr + 6] = 0.0
        mujoco.mj_forward(m, d)

    # --- settling ------------------------------------------------------------------------------
    def lift_out(self, max_iter: int = 40) -> None:
        """Raise bodies sunk into the soil onto it, then bodies that intersect others out of them
        (the upper of each pair), until nothing interpenetrates by more than 0.5 mm."""
        m, d = self.model, self.data
        gz = float(self.cell.ground_z)
        mujoco.mj_forward(m, d)
        for b in self.bodies:
            low = self.lowest_z(b)
            d.qpos[b.qpos_adr + 2] += (gz + 0.0005) - low
        for _ in range(max_iter):
            mujoco.mj_forward(m, d)
            moved = False
            for i in range(d.ncon):
                con = d.contact[i]
                if con.dist > -5e-4:
                    continue
                k1, k2 = self.body_of_geom[con.geom1], self.body_of_geom[con.geom2]
                if k1 < 0 or k2 < 0 or k1 == k2:
                    continue
                b1, b2 = self.bodies[k1], self.bodies[k2]
                up = b1 if d.xpos[b1.body_id][2] >= d.xpos[b2.body_id][2] else b2
                d.qpos[up.qpos_adr + 2] += -con.dist + 5e-4
                moved = True
                break
            if not moved:
                return

    def settle(self) -> float:
        """Step with the arm held at home until every loose body is at rest (or ``settle_time``);
        returns the simulated seconds."""
        m, d, c = self.model, self.data, self.config
        n_max = int(round(c.settle_time / c.timestep))
        dofs = np.concatenate([np.arange(b.qvel_adr, b.qvel_adr + 3) for b in self.bodies]) if self.bodies \
            else np.zeros(0, int)
        arm_act = [m.actuator(n).id for n in FR3_JOINTS]
        for k in range(n_max):
            d.ctrl[arm_act] = self.q_home  # the MJCF's joint servos hold the arm; gravity fed forward
            d.qfrc_applied[self.arm_dof] = d.qfrc_bias[self.arm_dof]
            mujoco.mj_step(m, d)
            if k > 200 and k % 50 == 0:
                v = d.qvel[dofs].reshape(-1, 3) if len(dofs) else np.zeros((0, 3))
                if not len(v) or np.linalg.norm(v, axis=1).max() < c.settle_speed:
                    return (k + 1) * c.timestep
        return n_max * c.timestep

    def write_back(self) -> None:
        """Copy the bodies' current poses into the layout (what the camera renders)."""
        d = self.data
        for b in self.bodies:
            R = d.xmat[b.body_id].reshape(3, 3).copy()
            t = d.xpos[b.body_id].copy()
            if b.kind == "tuber":
                b.ref.R, b.ref.t = R, t
            else:
                b.ref.pos, b.ref.quat = t, d.xquat[b.body_id].copy()


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q
