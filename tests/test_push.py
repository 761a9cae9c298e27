"""Singulation pushes (sp_motion.push): a tuber against another is pushed away from it.

Checked independently of the planner's own report: the TCP path by forward kinematics, and
every robot collision geometry against the neighbour's and the target's bodies with coal at
1 kHz samples of the plan."""

from __future__ import annotations

import dataclasses

import coal
import numpy as np
import pinocchio as pin
import pytest

from perception.detect import DetectionResult  # noqa: F401 (the fixture's detections are these)
from perception.obstacles import Obstacle, scene_obstacles
from perception.scenes.io import DEMO_SCENE, load_scene
from sp_motion.errors import InputError
from sp_motion.push import PUSH_SEGMENTS, PushConfig, axis_points, push_direction, push_rotation
from sp_motion.sequence import SequenceConfig, SequencePlanner


@pytest.fixture(scope="module")
def alone():
    """(detection, its capsule as detection 0) of a demo tuber the planner picks lying alone."""
    from perception.camera import Camera
    from sp_motion.pipeline import perceive

    data = load_scene(DEMO_SCENE)
    result = perceive(data.rgb, data.depth_m, Camera.from_yaml(data.camera_path), mask=data.mask)
    tubers = {o.detection_index: o for o in scene_obstacles(result, data.depth_m) if o.kind == "tuber"}
    planner = SequencePlanner("fr3", "fr3_bed", SequenceConfig(retry_skipped=False))
    for i, det in enumerate(result.detections):
        if i in tubers and tubers[i].shape == "capsule":
            ob = dataclasses.replace(tubers[i], name="tuber_0", detection_index=0)
            if planner.plan([det], obstacles=[ob]).picked:
                return det, ob
    pytest.fail("no demo tuber is picked when it lies alone")


def _side(ob: Obstacle) -> np.ndarray:
    a = np.array([ob.axis[0], ob.axis[1], 0.0]) / np.linalg.norm(ob.axis[:2])
    return np.array([-a[1], a[0], 0.0])


def _neighbour(ob: Obstacle, gap: float, scale: float = 0.6, on_soil: bool = True) -> Obstacle:
    """A thinner tuber lying on the soil beside ``ob`` along its whole length, ``gap`` m between
    the two bodies across (the nearest when not ``on_soil``: then level with ``ob``'s axis): no
    finger fits between them for a pick, a fingertip does above its top."""
    r = scale * ob.radius
    c = ob.centre + _side(ob) * (ob.radius + r + gap)
    if on_soil:
        c[2] = r
    return Obstacle("tuber_1", "tuber", "capsule", centre=c, axis=ob.axis, length=ob.length + 0.04, radius=r,
                    detection_index=1)


def _neighbour_detection(det):
    """``det`` as a second detection whose grasp lies outside the pick region (never picked)."""
    far = dataclasses.replace(det.grasp, point=np.array([0.9, 0.9, det.grasp.point[2]]))
    return dataclasses.replace(det, grasp=far)


def _plan(det, obstacles, push: PushConfig | None | str = "default"):
    push = PushConfig() if push == "default" else push
    planner = SequencePlanner("fr3", "fr3_bed", SequenceConfig(retry_skipped=False, push=push))
    return planner, planner.plan([det, _neighbour_detection(det)], obstacles=obstacles)


def _min_distance(robot, q, body: Obstacle) -> float:
    """The smallest coal distance (m) of any robot collision geometry to ``body`` at ``q``."""
    model, gm = robot.model, robot.collision_model
    data, gd = model.createData(), pin.GeometryData(gm)
    pin.updateGeometryPlacements(model, data, gm, gd, q)
    g, M = body.geometry()
    tb = coal.Transform3s(M.rotation, M.translation)
    best = np.inf
    for k, go in enumerate(gm.geometryObjects):
        Mk = gd.oMg[k]
        d = coal.distance(go.geometry, coal.Transform3s(Mk.rotation, Mk.translation), g, tb,
                          coal.DistanceRequest(), coal.DistanceResult())
        best = min(best, d)
    return float(best)


def _lowest_finger_point(robot, q) -> float:
    """The lowest z (m) of the finger links' collision boxes at ``q``."""
    model, gm = robot.model, robot.collision_model
    data, gd = model.createData(), pin.GeometryData(gm)
    pin.updateGeometryPlacements(model, data, gm, gd, q)
    low = np.inf
    for k, go in enumerate(gm.geometryObjects):
        if not any(go.name.startswith(f) for f in robot.gripper.finger_links):
            continue
        h = np.asarray(go.geometry.halfSide)
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
        low = min(low, float(np.min((corners @ gd.oMg[k].rotation.T + gd.oMg[k].translation)[:, 2])))
    return low


def test_direction_and_rotation_point_away_from_the_neighbour(alone):
    _, ob = alone
    nb = _neighbour(ob, 0.005)
    d = push_direction(ob, ob.centre, nb.centre)
    assert d @ (ob.centre - nb.centre) > 0 and abs(d[2]) < 1e-12 and abs(d @ ob.axis) < 1e-9
    R = push_rotation(ob, d)
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R[:, 1], d) and np.allclose(R[:, 2], [0, 0, -1])
    assert abs(R[:, 0] @ ob.axis) == pytest.approx(np.linalg.norm(ob.axis[:2]))


def test_a_tuber_against_another_is_pushed_away_from_it_and_nothing_else_is_touched(alone):
    det, ob = alone
    nb = _neighbour(ob, 0.006)
    planner, sp = _plan(det, [ob, nb])
    rec = sp.picks[0]
    assert rec.tuber == 0 and rec.status == "skipped" and rec.reason.startswith("NoFeasibleCandidateError"), \
        rec.reason
    push = rec.push
    assert push is not None, rec.reason
    assert push.neighbour == 1 and "pushed" in rec.reason
    names = [s.name for s in rec.segments]
    assert names[-3:] == list(PUSH_SEGMENTS) and set(names[:-3]) <= {"transfer"}
    # forward kinematics: the push line is horizontal, away from the neighbour, by the distance
    robot = planner.robot
    seg = {s.name: s for s in rec.segments}
    q = lambda t: sp.trajectory.sample(np.array([t]))[0][0]  # noqa: E731
    p0 = robot.fk(q(seg["push"].t_start)).translation
    p1 = robot.fk(q(seg["push"].t_end)).translation
    move = p1 - p0
    assert abs(move[2]) < 2e-3
    assert move @ (ob.centre - nb.centre) > 0
    assert np.linalg.norm(move[:2]) == pytest.approx(push.distance + planner.config.push.clearance + 0.005, abs=2e-3)
    assert push.distance >= planner.config.push.min_distance
    # the fingertips start below the target's top (their lowest corner, from the robot model)
    assert _lowest_finger_point(robot, q(seg["push"].t_start)) < ob.centre[2] + ob.radius - 0.005
    # the fingers open all the way first (the model's fingers are)
    ev = [e for e in sp.gripper if e.t >= rec.push.t_start - 1e-9]
    assert ev and ev[0].action == "open" and ev[0].width == pytest.approx(robot.gripper.max_opening)
    # 1 kHz: the robot never enters the neighbour's body; nor the target's before the push
    ts = np.arange(push.t_start, push.t_end, 1e-3)
    Q = sp.trajectory.sample(ts)[0]
    assert min(_min_distance(robot, qk, nb) for qk in Q) >= 0.0
    before = ts < seg["push"].t_start
    assert min(_min_distance(robot, qk, ob) for qk in Q[before]) >= 0.0
    # the tuber's body, pushed, ends farther from the neighbour than it was (coal on the bodies)
    moved = dataclasses.replace(ob, centre=ob.centre + push.distance * push.direction)
    assert _gap(moved, nb) > _gap(ob, nb) + 0.5 * push.distance
    # the way home keeps off the tuber where the push left it (1 kHz)
    home = [sg for sg in sp.trajectory.segments if sg.name == "home"]
    assert home
    Qh = sp.trajectory.sample(np.arange(home[0].t_start, home[0].t_end, 1e-3))[0]
    assert min(_min_distance(robot, qk, moved) for qk in Qh) >= 0.0


def _gap(a: Obstacle, b: Obstacle) -> float:
    (ga, Ma), (gb, Mb) = a.geometry(), b.geometry()
    return coal.distance(ga, coal.Transform3s(Ma.rotation, Ma.translation), gb,
                         coal.Transform3s(Mb.rotation, Mb.translation), coal.DistanceRequest(), coal.DistanceResult())


@pytest.mark.parametrize("gap", [-0.012, -0.004, 0.0, 0.006, 0.015])
def test_the_direction_is_away_from_the_neighbour_also_when_the_bodies_overlap(alone, gap):
    """Padded bodies of touching tubers overlap; their witness points then lie on the wrong sides."""
    _, ob = alone
    nb = _neighbour(ob, gap, scale=1.0, on_soil=False)
    assert _gap(ob, nb) == pytest.approx(gap, abs=1e-3)
    d = push_direction(ob, *axis_points(ob, nb))
    assert d @ (ob.centre - nb.centre) > 0
    hull = Obstacle("stone", "stone", "hull", points=nb.centre + 0.01 * np.array(
        [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]]))
    assert push_direction(ob, *axis_points(ob, hull)) @ (ob.centre - nb.centre) > 0


def test_a_tuber_named_in_no_push_is_not_pushed(alone):
    det, ob = alone
    planner = SequencePlanner("fr3", "fr3_bed", SequenceConfig(retry_skipped=False, push=PushConfig()))
    sp = planner.plan([det, _neighbour_detection(det)], obstacles=[ob, _neighbour(ob, 0.006)],
                      no_push=[det.grasp.point])
    assert sp.picks[0].status == "skipped" and sp.picks[0].push is None


def test_the_trial_may_touch_the_pushed_tuber_from_the_push_line_on(alone):
    from sp_motion.sim.trial import _windows

    det, ob = alone
    _, sp = _plan(det, [ob, _neighbour(ob, 0.006)])
    (w,) = _windows(sp, {0: 7}, {7: 3})
    seg = {s.name: s for s in sp.picks[0].segments}
    assert w.kind == "push" and w.gid == 7 and w.k == 3
    assert w.t_start == pytest.approx(sp.picks[0].push.t_start)
    assert w.t_touch == pytest.approx(seg["push"].t_start) and w.t_touch > w.t_start
    assert w.t_end == pytest.approx(seg["push_retreat"].t_end)


def test_without_the_push_config_there_is_no_push(alone):
    det, ob = alone
    _, sp = _plan(det, [ob, _neighbour(ob, 0.006)], push=None)
    assert sp.picks[0].push is None and "push" not in sp.picks[0].reason
    assert not any(s.name in PUSH_SEGMENTS for s in sp.trajectory.segments)


def test_a_push_into_something_else_is_refused(alone):
    """A stone block just beyond the tuber on the far side: pushed, it would meet it."""
    det, ob = alone
    nb = _neighbour(ob, 0.006)
    far = ob.centre - _side(ob) * (ob.radius + 0.012)
    a = np.array([ob.axis[0], ob.axis[1], 0.0]) / np.linalg.norm(ob.axis[:2])
    corners = [far + s * a * 0.05 - _side(ob) * w + np.array([0.0, 0.0, z - far[2]])
               for s in (-1, 1) for w in (0.0, 0.03) for z in (0.0, 0.03)]
    stone = Obstacle("stone_0", "stone", "hull", points=np.array(corners))
    _, sp = _plan(det, [ob, nb, stone])
    rec = sp.picks[0]
    assert rec.push is None
    assert "no push: across: pushed 3 cm it would come within" in rec.reason and "stone_0" in rec.reason, rec.reason


def test_a_tuber_whose_neighbour_is_not_close_is_not_pushed(alone):
    """What blocks the pick is not a tuber against it: stones on both sides, the other tuber far."""
    det, ob = alone
    nb = _neighbour(ob, 0.05)
    stones = []
    a = np.array([ob.axis[0], ob.axis[1], 0.0]) / np.linalg.norm(ob.axis[:2])
    for k, side in enumerate((1.0, -1.0)):
        near = ob.centre + side * _side(ob) * (ob.radius + 0.002)
        corners = [near + s * a * 0.15 + side * _side(ob) * w + np.array([0.0, 0.0, z - near[2]])
                   for s in (-1, 1) for w in (0.0, 0.01) for z in (0.0, 0.05)]
        stones.append(Obstacle(f"stone_{k}", "stone", "hull", points=np.array(corners)))
    _, sp = _plan(det, [ob, nb, *stones])
    rec = sp.picks[0]
    assert rec.status == "skipped" and rec.push is None
    assert "no push: the nearest tuber (1) is" in rec.reason, rec.reason


def test_push_config_is_validated():
    with pytest.raises(InputError):
        PushConfig.from_dict({"min_distance": -0.01})
    with pytest.raises(InputError):
        PushConfig.from_dict({"distance": 0.04})  # unknown key


def test_a_sequence_with_a_push_is_written_and_read_back(alone, tmp_path):
    from sp_motion.sequence_io import read_sequence_json

    det, ob = alone
    _, sp = _plan(det, [ob, _neighbour(ob, 0.006)])
    assert sp.picks[0].push is not None
    path = sp.to_json(tmp_path / "s.json")
    back = read_sequence_json(path)
    names = [s.name for s in back.segments]
    assert names[-4:] == [*PUSH_SEGMENTS, "home"]
    assert {s.pick for s in back.segments if s.name in PUSH_SEGMENTS} == {0}
    assert back.picks[0].status == "skipped" and "pushed" in back.picks[0].reason
    bp, push = back.picks[0].push, sp.picks[0].push
    assert bp is not None and bp.kind == push.kind == "across" and bp.neighbour == push.neighbour
    assert bp.distance == push.distance and np.array_equal(bp.direction, push.direction)
    assert np.array_equal(bp.start, push.start.translation) and np.array_equal(bp.end, push.end.translation)
    # a malformed push entry is one clear error line naming it
    import json

    doc = json.loads(path.read_text())
    doc["picks"][0]["push"]["kind"] = "sideways"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"picks\[0\]\.push\.kind is 'sideways', expected one of across, along"):
        read_sequence_json(bad)
    doc["picks"][0]["push"]["kind"] = "across"
    doc["picks"][0]["push"]["direction"] = [0.0, 0.0, 1.0]
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"picks\[0\]\.push\.direction must be a horizontal unit vector"):
        read_sequence_json(bad)
    del doc["picks"][0]["push"]  # a file written before pushes: none
    bad.write_text(json.dumps(doc))
    assert read_sequence_json(bad).picks[0].push is None
    assert [e.action for e in back.gripper][-1] == "open"
    # the meshcat replay draws it (the push is part of the trajectory; nothing is carried)
    from sp_motion.viz.viewer import export_sequence_html

    html = export_sequence_html(sp, path=tmp_path / "s.html")
    assert (tmp_path / "s.html").stat().st_size > 10_000 and html is not None


def _level_in_the_middle(det, ob: Obstacle):
    """``det`` and ``ob`` moved to the middle of the bed, away from the crate, with the body's
    axis turned level (a push along it then keeps its height)."""
    delta = np.array([-0.05, 0.12, 0.0])
    a = np.array([ob.axis[0], ob.axis[1], 0.0])
    ob = dataclasses.replace(ob, centre=ob.centre + delta, axis=a / np.linalg.norm(a))
    det = dataclasses.replace(det, point_base=det.point_base + delta,
                              grasp=dataclasses.replace(det.grasp, point=det.grasp.point + delta))
    return det, ob


def _beside(ob: Obstacle, gap: float, shorter: float) -> Obstacle:
    """A tuber as thick as ``ob`` lying on the soil against it (``gap`` m between the bodies),
    parallel, ``shorter`` m shorter, level with its middle: no fingertip fits in the V."""
    c = ob.centre + _side(ob) * (2 * ob.radius + gap)
    c[2] = ob.radius
    return Obstacle("tuber_1", "tuber", "capsule", centre=c, axis=ob.axis, length=ob.length - shorter,
                    radius=ob.radius, detection_index=1)


def _ends(ob: Obstacle, d: np.ndarray) -> float:
    """How far (m) the body reaches from its centre along the horizontal unit ``d``."""
    return abs(float(ob.axis @ d)) * 0.5 * ob.length + ob.radius


def test_a_tuber_with_no_room_beside_it_is_pushed_along_its_axis_past_its_neighbour(alone):
    det, ob = _level_in_the_middle(*alone)
    nb = _beside(ob, -0.002, 0.0)
    planner, sp = _plan(det, [ob, nb])
    rec, pc = sp.picks[0], planner.config.push
    push = rec.push
    assert push is not None and push.kind == "along", rec.reason
    a = np.array([ob.axis[0], ob.axis[1], 0.0]) / np.linalg.norm(ob.axis[:2])
    assert abs(push.direction @ a) == pytest.approx(1.0) and abs(push.direction[2]) < 1e-12
    # far enough: the farthest slid grasp point the planner will try (its candidates, from the
    # detection's grasp point) lies along_clear past the neighbour's body (projections of the
    # two capsules, computed here)
    from sp_motion.targets import grasp_candidates

    slide = max(abs(c.slide) for c in grasp_candidates(det.grasp, slide_offsets=planner.plan_config.slide_offsets_m))
    moved = dataclasses.replace(ob, centre=ob.centre + push.distance * push.direction)
    nb_reach = float((nb.centre - ob.centre) @ push.direction) + _ends(nb, push.direction)
    start = float((det.grasp.point - ob.centre) @ push.direction)
    assert start + push.distance + slide >= nb_reach + pc.along_clear - 1e-9
    assert push.distance <= pc.along_max_distance
    # pushed, it never comes nearer the neighbour (coal on the bodies, every 5 mm)
    for s in np.linspace(0.0, push.distance, 12):
        assert _gap(dataclasses.replace(ob, centre=ob.centre + s * push.direction), nb) >= _gap(ob, nb) - 1e-4
    # forward kinematics: a horizontal line along the axis, the length PushPlan says
    robot = planner.robot
    seg = {s.name: s for s in rec.segments}
    q = lambda t: sp.trajectory.sample(np.array([t]))[0][0]  # noqa: E731
    p0, p1 = robot.fk(q(seg["push"].t_start)).translation, robot.fk(q(seg["push"].t_end)).translation
    move = p1 - p0
    assert abs(move[2]) < 2e-3 and move @ push.direction > 0
    planned = np.linalg.norm(push.end.translation - push.start.translation)
    assert np.linalg.norm(move[:2]) == pytest.approx(planned, abs=2e-3)
    assert np.linalg.norm(move[:2]) > push.distance
    # the push starts with the hand behind the tuber's end: its TCP beyond the body's reach
    assert float((p0 - ob.centre) @ -push.direction) > _ends(ob, push.direction)
    # low on its end (it slides, it is not rolled over), the ground margin kept
    low = _lowest_finger_point(robot, q(seg["push"].t_start))
    assert planner.plan_config.collision_margin - 1e-3 <= low < ob.centre[2] + 0.5 * ob.radius
    # 1 kHz: nothing of the robot enters the neighbour's body, nor the target's before the push,
    # nor the target where it was pushed to on the way home
    ts = np.arange(push.t_start, push.t_end, 1e-3)
    Q = sp.trajectory.sample(ts)[0]
    assert min(_min_distance(robot, qk, nb) for qk in Q) >= 0.0
    assert min(_min_distance(robot, qk, ob) for qk in Q[ts < seg["push"].t_start]) >= 0.0
    home = next(sg for sg in sp.trajectory.segments if sg.name == "home")
    Qh = sp.trajectory.sample(np.arange(home.t_start, home.t_end, 1e-3))[0]
    assert min(_min_distance(robot, qk, moved) for qk in Qh) >= 0.0
    # at the push's end the gripper has just crossed the body's padding into it (where the
    # tuber itself is): in contact with the body where it was pushed to, no deeper
    from perception.obstacles import EDGE_PAD_M, POINT_TOLERANCE_M

    depth_in = -_min_distance(robot, q(seg["push"].t_end), moved)
    assert EDGE_PAD_M + POINT_TOLERANCE_M - 1.5e-3 <= depth_in <= EDGE_PAD_M + POINT_TOLERANCE_M + 1.5e-3, depth_in
    # and pushed there, the planner picks it (a slid grasp beside the neighbour's end)
    shift = push.distance * push.direction
    det2 = dataclasses.replace(det, point_base=det.point_base + shift,
                               grasp=dataclasses.replace(det.grasp, point=det.grasp.point + shift))
    again = SequencePlanner("fr3", "fr3_bed", SequenceConfig(retry_skipped=False))
    rec2 = again.plan([det2, _neighbour_detection(det)], obstacles=[moved, nb]).picks[0]
    assert rec2.status == "picked" and rec2.plan.candidate.slide != 0.0, rec2.reason


def test_no_push_along_when_it_is_off_or_would_have_to_go_too_far(alone):
    det, ob = _level_in_the_middle(*alone)
    _, sp = _plan(det, [ob, _beside(ob, -0.002, 0.0)], push=PushConfig(along=False))
    rec = sp.picks[0]
    assert rec.push is None and "no push: no room for a fingertip" in rec.reason, rec.reason
    _, sp = _plan(det, [ob, _beside(ob, -0.002, -0.08)])  # the neighbour 8 cm longer
    rec = sp.picks[0]
    assert rec.push is None and "along: it would have to be pushed" in rec.reason, rec.reason


def test_a_push_along_is_written_and_read_back(alone, tmp_path):
    from sp_motion.sequence_io import read_sequence_json

    det, ob = _level_in_the_middle(*alone)
    _, sp = _plan(det, [ob, _beside(ob, -0.002, 0.0)])
    push = sp.picks[0].push
    assert push is not None and push.kind == "along"
    back = read_sequence_json(sp.to_json(tmp_path / "s.json")).picks[0].push
    assert back.kind == "along" and back.distance == push.distance
    assert np.array_equal(back.direction, push.direction) and np.array_equal(back.end, push.end.translation)


def test_a_tuber_too_low_for_a_push_across_is_refused_for_that_reason(alone):
    """A fingertip that would meet a flat tuber (its body's top 11 mm up) would come within the
    1 cm the push lines keep from the ground: refused, naming that, not the V."""
    det, ob = _level_in_the_middle(*alone)
    flat = dataclasses.replace(ob, centre=np.array([ob.centre[0], ob.centre[1], 0.002]), radius=0.009)
    big = _beside(ob, 0.0, 0.0)  # a tuber as thick as the demo one against it
    big = dataclasses.replace(big, centre=flat.centre + _side(flat) * (flat.radius + ob.radius + 0.002)
                              + np.array([0.0, 0.0, ob.radius - flat.centre[2]]))
    _, sp = _plan(det, [flat, big], push=PushConfig(along=False))
    rec = sp.picks[0]
    assert rec.push is None and "within the ground margin (10 mm): it lies too low" in rec.reason, rec.reason
