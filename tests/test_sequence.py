"""Pick-and-place sequences (sp_motion.sequence) on the bundled demo scene, re-checked
independently: the robot on its exact meshes (tests/exact_check.py), the carried tuber against the
crate boxes and the other tubers' ground-truth meshes (coal, fresh objects), the placed tuber
inside the crate, limits at 1 kHz."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest
from exact_check import ExactChecker

from perception.camera import Camera
from perception.obstacles import Obstacle
from perception.scenes.io import DEMO_SCENE, load_scene
from sp_motion.cell import load_cell
from sp_motion.errors import InputError, SpMotionError
from sp_motion.pipeline import perceive
from sp_motion.sequence import SequenceConfig, SequencePlanner, order_tubers, plan_sequence
from sp_motion.validate import validate_trajectory


@pytest.fixture(scope="module")
def demo():
    data = load_scene(DEMO_SCENE)
    cam = Camera.from_yaml(data.camera_path)
    result = perceive(data.rgb, data.depth_m, cam, mask=data.mask)
    return data, result


@pytest.fixture(scope="module")
def sequence(demo):
    data, result = demo
    return plan_sequence("fr3", result, "fr3_bed", depth=data.depth_m)


def _mesh_bvh(path) -> coal.BVHModelOBBRSS:
    verts, faces = [], []
    for line in open(path):
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
    m = coal.BVHModelOBBRSS()
    m.beginModel(len(faces), len(verts))
    m.addVertices(np.array(verts))
    m.addTriangles(np.array(faces, dtype=int))
    m.endModel()
    return m


@pytest.mark.slow
def test_demo_sequence_is_complete_and_valid(sequence, demo):
    _, result = demo
    sp = sequence
    assert len(sp.picks) == len(result.detections)  # every tuber ends picked or skipped
    assert all(p.status in ("picked", "skipped") for p in sp.picks)
    assert all(p.reason for p in sp.skipped) and not any(p.reason for p in sp.picked)
    assert len(sp.picked) >= 1, sp.summary()
    too_wide = [p for p in sp.picks if "max opening" in p.reason]
    assert all(p.status == "skipped" for p in too_wide)
    for p in sp.picked:
        assert [s.name for s in p.segments] == ["transfer", "approach", "grasp", "lift", "transfer_place",
                                                "place", "release", "retreat"]
        assert p.t_end > p.t_start
    # one continuous trajectory, home at the end, limits re-validated independently of the report
    traj = sp.trajectory
    np.testing.assert_allclose(traj.q_start, sp.q_start)
    np.testing.assert_allclose(traj.q_end, load_cell("fr3_bed").q_home(sp.robot), atol=1e-9)
    validate_trajectory(traj, sp.robot.limits, dt=1e-3)
    # gripper: per pick open, close at the grasp, open at the release, in time order
    acts = [e.action for e in sp.gripper]
    assert acts == ["open", "close", "open"] * len(sp.picked)
    assert all(a.t <= b.t for a, b in zip(sp.gripper, sp.gripper[1:]))
    assert "picked and placed" in sp.summary()


@pytest.mark.slow
def test_demo_sequence_never_touches_anything(sequence, demo):
    """Robot vs itself and the ground on its exact meshes (soil allowance near the grasp); every
    link and the carried tuber vs the crate boxes and the other tubers' ground-truth meshes; the
    placed tuber lies inside the crate."""
    data, result = demo
    sp = sequence
    robot, cell = sp.robot, sp.cell
    exact = ExactChecker(robot, cell.ground_z)
    cfg = sp.plan_config
    traj = sp.trajectory
    ts = np.arange(0.0, traj.duration, 0.01)
    q = traj.sample(ts)[0]
    # which pick / segment each sample belongs to
    owner = np.full(ts.size, -1)
    seg_name = np.array([""] * ts.size, dtype=object)
    for seg, k in zip(traj.segments, sp.segment_picks):
        sel = (ts >= seg.t_start) & (ts < seg.t_end)
        owner[sel] = k
        seg_name[sel] = seg.name
    crate = [(coal.Box(*size), M) for _, size, M in cell.crate_boxes()]
    meshes = [_mesh_bvh(p) for p in data.meshes]
    verts = [np.array([[float(x) for x in ln.split()[1:4]] for ln in open(p) if ln.startswith("v ")])
             for p in data.meshes]
    # each detection's ground-truth tuber: the mesh with the vertex nearest its grasp point
    gt_of = {i: int(np.argmin([np.min(np.linalg.norm(v - d.point_base, axis=1)) for v in verts]))
             for i, d in enumerate(result.detections)}
    lift_start = {rec.tuber: next(sg.t_start for sg in rec.segments if sg.name == "lift") for rec in sp.picked}
    req, res = coal.CollisionRequest(), coal.CollisionResult()
    ident = coal.Transform3s()
    tubers = {o.detection_index: o for o in sp.obstacles if o.kind == "tuber"}
    checked = 0
    for k in range(ts.size):
        near = seg_name[k] in ("approach", "grasp", "lift")
        floor = cell.ground_z - cfg.finger_soil_depth if near else None
        assert not exact.violations(q[k], 0.0, floor), (ts[k], seg_name[k], exact.violations(q[k], 0.0, floor))
        # tubers still on the bed at this instant (a picked one leaves it when its lift starts)
        on_bed = [m for m in range(len(meshes))
                  if not any(gt_of.get(j) == m and ts[k] >= t for j, t in lift_start.items())]
        rec = sp.picks[owner[k]] if owner[k] >= 0 else None
        own = gt_of.get(rec.tuber) if rec is not None and seg_name[k] in ("approach", "grasp") else None
        pin.updateGeometryPlacements(robot.model, exact.data, exact.gm, exact.gd, q[k])
        for g, go in enumerate(exact.gm.geometryObjects):  # exact robot meshes vs the tubers' meshes
            if exact.link[g] in robot.gripper.finger_links and own is not None:
                others = [m for m in on_bed if m != own]  # the fingers may touch their own tuber
            else:
                others = on_bed
            Mg = exact.gd.oMg[g]
            tf = coal.Transform3s(Mg.rotation, Mg.translation)
            for m in others:
                res.clear()
                assert coal.collide(go.geometry, tf, meshes[m], ident, req, res) == 0, (ts[k], seg_name[k], go.name, m)
            for box, B in crate:  # ... and vs the crate
                res.clear()
                assert coal.collide(go.geometry, tf, box, coal.Transform3s(B.rotation, B.translation), req,
                                    res) == 0, (ts[k], go.name)
        if rec is None:
            continue
        # the carried tuber (its capsule) vs the crate, from the lift's end to the release
        if seg_name[k] in ("transfer_place", "place") and rec.tuber in tubers:
            geom, M = tubers[rec.tuber].geometry()
            T_grasp = rec.plan.poses["grasp"]
            world = robot.fk(q[k]) * T_grasp.inverse() * M
            for box, B in crate:
                res.clear()
                assert coal.collide(geom, coal.Transform3s(world.rotation, world.translation), box,
                                    coal.Transform3s(B.rotation, B.translation), req, res) == 0, ts[k]
            for m in on_bed:  # ... and vs the tubers still lying on the bed
                res.clear()
                assert coal.collide(geom, coal.Transform3s(world.rotation, world.translation), meshes[m],
                                    ident, req, res) == 0, (ts[k], m)
            checked += 1
    assert checked > 10
    # each released tuber (its body where the gripper opens) lies over the crate's inner floor,
    # its bottom inside the walls (it may rest on a tuber released before it)
    inv = cell.crate_pose().inverse()
    sx, sy, h = cell.crate.inner_size
    for rec in sp.picked:
        release = next(sg for sg in rec.segments if sg.name == "release")
        T = robot.fk(traj.sample(release.t_start)[0])
        body = tubers[rec.tuber]
        # a capsule: its axis end points and radius; a hull (a bent tuber): its points
        pts, r = (body.segment(), body.radius) if body.shape == "capsule" else (body.points, 0.0)
        ends = [inv.act(T.act(rec.plan.poses["grasp"].inverse().act(e))) for e in pts]
        for e in ends:
            assert abs(e[0]) + r < sx / 2 and abs(e[1]) + r < sy / 2, e
        bottom = min(e[2] for e in ends) - r
        assert 0.0 <= bottom < h, bottom
    assert len(set(gt_of.values())) == len(result.detections)  # each detection its own tuber
    # the mesh check is live: each picked tuber's own body overlaps its own ground-truth mesh
    for rec in sp.picked:
        geom, M = tubers[rec.tuber].geometry()
        res.clear()
        assert coal.collide(geom, coal.Transform3s(M.rotation, M.translation), meshes[gt_of[rec.tuber]],
                            ident, req, res) > 0


def test_order_strategies(demo):
    _, result = demo
    dets = result.detections
    by_score = order_tubers(dets, "score")
    assert sorted(by_score) == list(range(len(dets)))
    assert [dets[i].score for i in by_score] == sorted((d.score for d in dets), reverse=True)
    top = order_tubers(dets, "top_first", on_top_height=-1.0)  # everything counts as on top: by height
    heights = [dets[i].point_base[2] - dets[i].width_m for i in top]
    assert heights == sorted(heights, reverse=True)
    assert order_tubers(dets, "top_first", on_top_height=10.0) == by_score  # nothing on top


def test_bad_inputs(demo):
    data, result = demo
    with pytest.raises(InputError, match="order"):
        SequenceConfig(order="random")
    with pytest.raises(InputError, match="obstacles= or the depth"):
        plan_sequence("fr3", result, "fr3_bed")
    planner = SequencePlanner("fr3", "fr3_bed")
    far = Obstacle(name="stone", kind="clutter", shape="capsule", centre=[0.5, 0.0, 0.02], axis=[1, 0, 0],
                   length=0.01, radius=0.01)
    sp = planner.plan(result.detections[:1], obstacles=[far])
    assert len(sp.picks) == 1
    with pytest.raises(SpMotionError):
        planner.plan(result.detections, q_start=np.zeros(3), obstacles=[])


def test_a_sequence_that_picks_nothing_is_still_valid(demo, tmp_path):
    """Every tuber skipped (here: a pick region that holds none of them): a valid sequence that
    rests at home, written and read back, with every reason."""
    from sp_motion.sequence_io import read_sequence_json

    data, result = demo
    d = load_cell("fr3_bed").to_dict()
    d["pick_region"] = {"x": [0.70, 0.75], "y": [0.30, 0.35]}
    from sp_motion.cell import WorkCell

    sp = plan_sequence("fr3", result, WorkCell.from_dict(d, "empty.yaml"), depth=data.depth_m)
    assert sp.picked == [] and all("outside the pick region" in p.reason for p in sp.picks)
    assert not any("tried again" in p.reason for p in sp.picks)  # never retried: it cannot help
    assert sp.duration > 0 and [s.name for s in sp.trajectory.segments] == ["home"]
    sp.to_json(tmp_path / "sequence.json")
    back = read_sequence_json(tmp_path / "sequence.json")
    assert [p.status for p in back.picks] == ["skipped"] * len(result.detections)


@pytest.mark.slow
def test_tubers_with_hull_bodies_are_picked_carried_and_left_in_the_crate(sequence, demo):
    """Every tuber's body a hull (what ``tuber_body="auto"`` gives a bent one; here the hull of
    each tuber's own capsule, which holds it): the same tubers are picked, and, checked here at
    100 Hz with fresh coal objects, the carried hull keeps clear of the crate boxes from the end
    of the lift to the release, and lies inside the crate where the gripper opens."""
    from perception.obstacles import capsules_hull_points

    data, result = demo
    hulls = [Obstacle(o.name, o.kind, "hull", points=capsules_hull_points([(o.centre, o.axis, o.length, o.radius)]),
                      detection_index=o.detection_index) if o.kind == "tuber" and o.shape == "capsule" else o
             for o in sequence.obstacles]
    sp = plan_sequence("fr3", result, "fr3_bed", obstacles=hulls)
    assert sp.picked and sorted(p.tuber for p in sp.picked) == sorted(p.tuber for p in sequence.picked), sp.summary()
    assert all(o.shape == "hull" for o in sp.obstacles if o.kind == "tuber")
    validate_trajectory(sp.trajectory, sp.robot.limits, dt=1e-3)
    robot, cell = sp.robot, sp.cell
    crate = [(coal.Box(*size), coal.Transform3s(M.rotation, M.translation)) for _, size, M in cell.crate_boxes()]
    bodies = {o.detection_index: o for o in hulls if o.kind == "tuber"}
    req, res = coal.CollisionRequest(), coal.CollisionResult()
    inv = cell.crate_pose().inverse()
    sx, sy, h = cell.crate.inner_size
    checked = 0
    for rec in sp.picked:
        seg = {s.name: s for s in rec.segments}
        geom, M = bodies[rec.tuber].geometry()
        tcp_T_body = rec.plan.poses["grasp"].inverse() * M
        for t in np.arange(seg["lift"].t_end, seg["release"].t_start, 0.01):
            W = robot.fk(sp.trajectory.sample(t)[0]) * tcp_T_body
            for box, B in crate:
                res.clear()
                Wt = coal.Transform3s(W.rotation, W.translation)
                assert coal.collide(geom, Wt, box, B, req, res) == 0, (rec.tuber, t)
            checked += 1
        T = robot.fk(sp.trajectory.sample(seg["release"].t_start)[0])
        pts = np.array([inv.act(T.act(rec.plan.poses["grasp"].inverse().act(p))) for p in bodies[rec.tuber].points])
        assert np.all(np.abs(pts[:, 0]) < sx / 2) and np.all(np.abs(pts[:, 1]) < sy / 2)
        assert 0.0 <= pts[:, 2].min() < h
    assert checked > 100
