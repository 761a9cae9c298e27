"""The ``franky-sim`` engine: a trial's sequence streamed over libfranka's protocol.

The settled physics cell of the trial (loose bodies with their convex pieces, masses and
inertias, the crate, the contact options) is exported as MJCF fragments and served by
franky-sim (:mod:`sp_motion.sim.franky_server`, its own FR3 + hand), and the sequence plan goes
through :func:`sp_motion.drivers.execute_plan` — the same checks, smoothing, 1 kHz streaming and
gripper commands as on a real arm. It runs in real time (or slower: franky-sim runs at
0.4–0.9× real time on a loaded machine), so it is for a subset of trials, to show the two
engines agree.

The server's trace has no plan clock (the driver holds the arm at every gripper event), so the
outcome is judged without times: ``picked`` when the tuber was at least ``lift_success`` above
its rest height while touching both fingers; ``placed`` when it ends inside the crate; failures
are ``not_detected``, ``no_plan``, ``slipped`` (held but never lifted that high), ``missed``
(never held) or ``dropped``. Contact forces are not checked in this engine (no ``collision``).
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SpMotionError


class FrankySimError(SpMotionError, RuntimeError):
    """franky-sim did not start, or the sequence could not be streamed to it."""


def _f(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(v))


def scene_document(cm, q_start, trace_path) -> dict:
    """The settled loose bodies, their meshes and the crate of ``cm`` as MJCF fragments (the
    compiled model's own mesh vertices, geom placements, masses, inertias and friction)."""
    import mujoco

    m, d = cm.model, cm.data
    assets, bodies, names = [], [], []
    for b in cm.bodies:
        body = ET.Element("body", name=b.name, pos=_f(d.xpos[b.body_id]), quat=_f(d.xquat[b.body_id]))
        ET.SubElement(body, "freejoint", name=f"{b.name}_free")
        ET.SubElement(body, "inertial", pos=_f(m.body_ipos[b.body_id]), quat=_f(m.body_iquat[b.body_id]),
                      mass=_f(m.body_mass[b.body_id]), diaginertia=_f(m.body_inertia[b.body_id]))
        for g in b.geom_ids:
            if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
                continue
            mid = m.geom_dataid[g]
            a, n = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            mesh_name = f"fs_{m.mesh(mid).name}"
            assets.append(ET.tostring(ET.Element("mesh", name=mesh_name, vertex=_f(m.mesh_vert[a:a + n])),
                                      encoding="unicode"))
            ET.SubElement(body, "geom", type="mesh", mesh=mesh_name, pos=_f(m.geom_pos[g]), quat=_f(m.geom_quat[g]),
                          condim=str(int(m.geom_condim[g])), friction=_f(m.geom_friction[g]), density="0",
                          solref=_f(m.geom_solref[g]),
                          rgba="0.7 0.35 0.2 1")
        bodies.append(ET.tostring(body, encoding="unicode"))
        names.append(b.name)
    for g in range(m.ngeom):
        nm = m.geom(g).name
        if nm.startswith("crate"):
            bodies.append(ET.tostring(ET.Element(
                "geom", name=nm, type="box", size=_f(m.geom_size[g]), pos=_f(m.geom_pos[g]), quat=_f(m.geom_quat[g]),
                friction=_f(m.geom_friction[g]), rgba="0.3 0.5 0.8 1"), encoding="unicode"))
    finger = int(np.nonzero(cm.finger_geom & (m.geom_contype > 0))[0][0])
    return {"option": {"cone": "elliptic", "impratio": float(m.opt.impratio), "timestep": float(m.opt.timestep)},
            "assets": assets, "bodies": bodies, "body_names": names,
            "q_start": [float(x) for x in q_start], "finger_condim": int(m.geom_condim[finger]),
            "finger_friction": [float(x) for x in m.geom_friction[finger]], "trace": str(trace_path),
            "mujoco": mujoco.__version__}


def _free_host() -> str:
    for _ in range(200):
        host = f"127.0.0.{random.randint(2, 250)}"
        ok = True
        for port in (1337, 1338):
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                try:
                    s.bind((host, port))
                except OSError:
                    ok = False
        if ok:
            return host
    raise FrankySimError("no free 127.0.0.X address for franky-sim")


@dataclass
class Trace:
    """franky-sim's record: ``t`` (s, its clock), ``width`` (m), ``held`` (loose-body index
    touching both fingers, -1 none), ``positions`` (n, bodies, 3)."""

    t: np.ndarray
    width: np.ndarray
    held: np.ndarray
    positions: np.ndarray
    wall_time: float = 0.0
    report: object = None


def execute(cm, seq, *, timeout: float = 600.0, speed_scaling: float = 1.0) -> Trace:
    """Serve ``cm``'s settled scene in franky-sim, stream ``seq`` (a SequencePlan) through
    :func:`sp_motion.drivers.execute_plan`, and return the trace."""
    from ..drivers import execute_plan

    with tempfile.TemporaryDirectory(prefix="sp_franky_") as tmp:
        tmp = Path(tmp)
        trace_path = tmp / "trace.txt"
        (tmp / "scene.json").write_text(json.dumps(scene_document(cm, seq.q_start, trace_path)))
        host = _free_host()
        log = open(tmp / "server.log", "w")
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), PYTHONUNBUFFERED="1")
        proc = subprocess.Popen([sys.executable, "-m", "sp_motion.sim.franky_server", "--hostname", host,
                                 "--scene", str(tmp / "scene.json")], stdout=log, stderr=subprocess.STDOUT,
                                env=env, start_new_session=True)
        t0 = time.perf_counter()
        try:
            deadline = time.monotonic() + 90
            while "Connect to the server using" not in (tmp / "server.log").read_text(errors="replace"):
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise FrankySimError("franky-sim did not start: "
                                         + (tmp / "server.log").read_text(errors="replace")[-600:].strip())
                time.sleep(0.1)
            time.sleep(0.3)
            report = execute_plan(seq, host, speed_scaling=speed_scaling)
            time.sleep(0.5)  # let what was released land
        finally:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                os.killpg(proc.pid, signal.SIGKILL)
            log.close()
        rows = np.loadtxt(trace_path, ndmin=2)
    nb = len(cm.bodies)
    return Trace(rows[:, 0], rows[:, 1], rows[:, 2].astype(int), rows[:, 3:3 + 3 * nb].reshape(-1, nb, 3),
                 time.perf_counter() - t0, report)


def classify(cfg, cm, cell, gt, rest, det_to_gt, windows, tr: Trace, removed=()):
    """Per-tuber outcomes from a franky-sim trace (see the module docstring)."""
    from .trial import TuberOutcome, in_crate

    gt_to_det = {}
    for i, g in det_to_gt.items():
        gt_to_det.setdefault(g, i)
    planned = {w[1] for w in windows}
    outs = []
    for k, b in enumerate(cm.bodies):
        if b.kind != "tuber":
            continue
        tid, g, z0 = b.tuber_id, gt[b.tuber_id], rest[b.tuber_id]
        traj = tr.positions[:, k]
        held = tr.held == k
        lift_held = float(np.max(traj[held, 2]) - z0[2]) if held.any() else 0.0
        final = traj[-1]
        crate = in_crate(cell, final)
        status, reason = "failed", ""
        if tid not in gt_to_det:
            reason = "not_detected"
        elif tid not in planned:
            reason = "no_plan"
        elif lift_held >= cfg.lift_success:
            status, reason = ("placed", "") if crate else ("picked", "dropped")
        elif held.any():
            reason = "slipped"
        else:
            reason = "missed"
        visible = bool(g["visible_px"] > 0 and g["visible_fraction"] >= cfg.visible_fraction)
        outs.append(TuberOutcome(int(tid), g.get("shape_class") or "unclassified", visible, status, reason,
                                 round(float(np.max(traj[:, 2]) - z0[2]), 6), [round(float(x), 6) for x in z0],
                                 [round(float(x), 6) for x in final], bool(crate), gt_to_det.get(tid), []))
    return outs
