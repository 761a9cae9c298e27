"""What a pick sequence carries (sp_motion.sequence): the lift with the tuber in the hand leaves a
neighbour lying beside it and refuses one lying on it; the carried body is lengthened where the
tuber's outline may hide more of it (perception.obstacles.open_ends); a body that does not fit
the crate is never released half outside it."""

from __future__ import annotations

import dataclasses

import coal
import numpy as np
import pytest
from cells import earlier_crate_cell

from perception.camera import Camera
from perception.detect import DetectionResult
from perception.obstacles import Obstacle, SoilPlane, open_ends, scene_obstacles, tuber_points
from perception.scenes.io import DEMO_SCENE, load_scene
from sp_motion.pipeline import perceive
from sp_motion.sequence import SequenceConfig, SequencePlanner

GROUND = SoilPlane(np.array([0.0, 0.0, 1.0]), 0.0)


@pytest.fixture(scope="module")
def demo():
    data = load_scene(DEMO_SCENE)
    cam = Camera.from_yaml(data.camera_path)
    result = perceive(data.rgb, data.depth_m, cam, mask=data.mask)
    tubers = {o.detection_index: o for o in scene_obstacles(result, data.depth_m) if o.kind == "tuber"}
    return data, result, tubers


@pytest.fixture(scope="module")
def alone(demo):
    """(detection, its capsule as detection 0) of a demo tuber the planner picks lying alone."""
    _, result, tubers = demo
    planner = SequencePlanner("fr3", "fr3_bed", SequenceConfig(retry_skipped=False))
    for i, det in enumerate(result.detections):
        if i not in tubers:
            continue
        ob = dataclasses.replace(tubers[i], name="tuber_0", detection_index=0)
        if planner.plan([det], obstacles=[ob]).picked:
            return det, ob
    pytest.fail("no demo tuber is picked when it lies alone")


def _end_to_end(ob: Obstacle, overlap: float = 0.004) -> Obstacle:
    """A 5 cm tuber lying on in line with ``ob``, its cap ``overlap`` into ``ob``'s."""
    _, p1 = ob.segment()
    c = p1 + ob.axis * (2 * ob.radius - overlap + 0.025)
    return Obstacle("tuber_1", "tuber", "capsule", centre=c, axis=ob.axis, length=0.05, radius=ob.radius,
                    detection_index=1)


def _neighbour_detection(det, lift: float):
    """``det`` as a second detection whose grasp lies outside the pick region (never picked
    itself) and whose visible top is ``lift`` m higher (elevated: lying on something)."""
    far = dataclasses.replace(det.grasp, point=np.array([0.9, 0.9, det.grasp.point[2]]))
    return dataclasses.replace(det, grasp=far, point_base=det.point_base + np.array([0.0, 0.0, lift]))


def _distance(a: Obstacle, b: Obstacle) -> float:
    (ga, Ma), (gb, Mb) = a.geometry(), b.geometry()
    return coal.distance(ga, coal.Transform3s(Ma.rotation, Ma.translation), gb,
                         coal.Transform3s(Mb.rotation, Mb.translation), coal.DistanceRequest(), coal.DistanceResult())


def test_the_lift_leaves_a_neighbour_beside_it_and_refuses_one_lying_on_it(alone):
    det, ob = alone
    other = _end_to_end(ob)
    assert _distance(ob, other) < 0  # they meet where they lie: a plain check would refuse the lift
    cfg = SequenceConfig(order="score", retry_skipped=False)
    beside = SequencePlanner("fr3", "fr3_bed", cfg).plan([det, _neighbour_detection(det, 0.0)], obstacles=[ob, other])
    rec = next(p for p in beside.picks if p.tuber == 0)
    assert rec.status == "picked", rec.reason
    on_top = SequencePlanner("fr3", "fr3_bed", cfg).plan([det, _neighbour_detection(det, 0.05)],
                                                         obstacles=[ob, other])
    rec = next(p for p in on_top.picks if p.tuber == 0)
    assert rec.status == "skipped" and "tuber:1 lies on it" in rec.reason, rec.reason
    assert rec.reason.startswith("lift:")
    # both lying as high, side by side on something else: the lift leaves the neighbour there
    raised = dataclasses.replace(det, point_base=det.point_base + np.array([0.0, 0.0, 0.05]))
    up = np.array([0.0, 0.0, 0.05])
    bodies = [dataclasses.replace(o, centre=o.centre + up) for o in (ob, other)]
    side = SequencePlanner("fr3", "fr3_bed", cfg).plan([raised, _neighbour_detection(det, 0.05)], obstacles=bodies)
    rec = next(p for p in side.picks if p.tuber == 0)
    assert rec.status == "picked", rec.reason


def test_the_lift_refuses_a_neighbour_it_would_rise_into(alone):
    """A small tuber 2 cm above one end of the target, clear of it and of the hand (which holds
    the target's middle), resting on something beside it: the straight lift would carry the
    target's end into it."""
    det, ob = alone
    _, p1 = ob.segment()
    over = Obstacle("tuber_1", "tuber", "capsule", centre=p1 + np.array([0.0, 0.0, ob.radius + 0.02 + 0.01]),
                    axis=ob.axis, length=0.01, radius=0.01, detection_index=1)
    assert _distance(ob, over) > 0.015  # apart where they lie
    cfg = SequenceConfig(order="score", retry_skipped=False)
    sp = SequencePlanner("fr3", "fr3_bed", cfg).plan([det, _neighbour_detection(det, 0.0)], obstacles=[ob, over])
    rec = next(p for p in sp.picks if p.tuber == 0)
    assert rec.status == "skipped" and "the carried tuber meets tuber:1" in rec.reason, rec.reason


def test_open_ends_see_what_lies_beyond_an_end(demo, alone):
    """Raise the depth just beyond one end of a tuber's outline (something 3 cm high lying
    there): that end becomes open and the carried body is lengthened there, holding the seen one."""
    data, result, _ = demo
    det, ob = alone
    cam = result.camera
    before = open_ends(det, cam, data.depth_m, GROUND)
    m = det.instance.full_mask(data.depth_m.shape)
    rows, cols = np.nonzero(m)
    ax = np.asarray(det.instance.axis, float)
    s = cols * ax[0] + rows * ax[1]

    def at(k):  # (pixel, base-frame point) of mask pixel k
        px = np.array([cols[k], rows[k]], float)
        return px, cam.to_base(cam.deproject(px[None], np.array([data.depth_m[rows[k], cols[k]]])))[0]

    # an end not open already (the other way along the axis from it is the outside)
    ends = [(at(int(np.argmax(s))), 1.0), (at(int(np.argmin(s))), -1.0)]
    (tip, end3d), sign = next(e for e in ends if all(np.linalg.norm(b.point - e[0][1]) > 0.02 for b in before))
    r = 0.5 * det.instance.width_px
    vv, uu = np.mgrid[0:m.shape[0], 0:m.shape[1]]
    blob = (np.hypot(uu - (tip[0] + sign * ax[0] * r), vv - (tip[1] + sign * ax[1] * r)) < 1.2 * r) & ~m
    depth = data.depth_m.copy()
    depth[blob] -= 0.03  # something about 3 cm high lying beyond that end
    after = open_ends(det, cam, depth, GROUND)
    assert len(after) == len(before) + 1
    new = min(after, key=lambda e: np.linalg.norm(e.point - end3d))
    assert np.linalg.norm(new.point - end3d) < 0.02
    # what may be hidden: the raised run beyond the tip, about 2.2 half-widths (the blob's far edge)
    assert new.hidden is not None and 0.5 * det.width_m < new.hidden < 1.6 * det.width_m, (new.hidden, det.width_m)
    # what lies there is a tuber lying on the soil beside it: it hides nothing
    assert len(open_ends(det, cam, depth, GROUND, beside=blob)) == len(before)

    cfg = SequenceConfig(max_tuber_length=ob.length + 2 * ob.radius + 0.04)
    planner = SequencePlanner("fr3", "fr3_bed", cfg)
    planner._open_ends = lambda d: [new]  # this end only (the other may be open in the demo already)
    carried = planner._carried_obstacle(0, ob, det)
    assert carried.length == pytest.approx(ob.length + 0.04, abs=0.005)
    assert carried.radius >= ob.radius
    # it holds the seen capsule, and it grew at the open end only
    pts = np.array([ob.centre + t * ob.axis for t in np.linspace(-ob.length / 2, ob.length / 2, 11)])
    assert np.all(carried.distance_to_axis(pts) <= carried.radius - ob.radius + 1e-9)
    q0, q1 = carried.segment()
    p0, p1 = ob.segment()
    near_new = p1 if np.linalg.norm(new.point - p1) < np.linalg.norm(new.point - p0) else p0
    far_old = p0 if near_new is p1 else p1
    assert min(np.linalg.norm(q - far_old) for q in (q0, q1)) < 0.005
    assert min(np.linalg.norm(q - near_new) for q in (q0, q1)) > 0.035
    # a bent tuber's hull body grows the same way: swept along the axis at the open end only
    from perception.obstacles import capsules_hull_points

    hull = Obstacle("tuber_0", "tuber", "hull",
                    points=capsules_hull_points([(ob.centre, ob.axis, ob.length, ob.radius)]))
    grown = planner._carried_obstacle(0, hull, det)
    assert grown.shape == "hull" and grown.contains(hull.points, tol=1e-9).all()
    h = np.array([det.axis_base[0], det.axis_base[1], 0.0])
    h /= np.linalg.norm(h)
    toward = np.sign((near_new - far_old) @ h)  # +1: the open end lies at the +h end
    s_old, s_new = hull.points @ h, grown.points @ h
    ends_old = (s_old.min(), s_old.max())
    ends_new = (s_new.min(), s_new.max())
    far, near = (0, 1) if toward > 0 else (1, 0)
    assert ends_new[far] == pytest.approx(ends_old[far], abs=1e-9)
    assert abs(ends_new[near] - ends_old[near]) == pytest.approx(0.04, abs=0.005)
    assert grown.points[:, 2].max() == pytest.approx(hull.points[:, 2].max(), abs=1e-9)  # not higher
    # without the detection's axis, the hull's own main direction (here the same one)
    no_axis = dataclasses.replace(det, axis_base=None)
    swept = planner._carried_obstacle(0, hull, no_axis).points @ h
    assert swept.max() - swept.min() == pytest.approx(ends_new[1] - ends_new[0], abs=0.003)
    # without an open end (and wide enough to be a whole tuber) nothing changes
    planner._open_ends = lambda d: []
    assert planner._carried_obstacle(0, ob, det) is ob
    assert planner._carried_obstacle(0, hull, det) is hull


def test_a_sliver_is_carried_as_a_whole_tuber_and_skipped_when_that_cannot_fit(alone):
    """A detection thinner than a whole tuber is lengthened at both ends; one too long for the
    crate is skipped with its reason, never released hanging out over a wall. (In the earlier,
    smaller crate: the bundled one reaches so near this tuber that the 0.6 m body already meets
    its floor where it lies, and the lift refuses it before the crate is asked.)"""
    det, ob = alone
    thin = dataclasses.replace(det, width_m=0.02)
    cell = earlier_crate_cell()
    sp = SequencePlanner("fr3", cell, SequenceConfig(max_tuber_length=0.6, retry_skipped=False)).plan(
        [thin], obstacles=[ob])
    rec = sp.picks[0]
    assert rec.status == "skipped" and "does not fit in the crate" in rec.reason, rec.reason
    fits = SequencePlanner("fr3", cell, SequenceConfig(max_tuber_length=0.0)).plan([thin], obstacles=[ob])
    assert fits.picks[0].status == "picked", fits.picks[0].reason


def test_the_carry_margin_must_be_positive():
    """The lift's conservative advancement steps by at least half the margin: 0 would creep."""
    from sp_motion.errors import InputError

    with pytest.raises(InputError, match="carry_margin"):
        SequenceConfig(carry_margin=0.0)


def _body_bottom_at_release(sp, ob: Obstacle) -> float:
    """Lowest point (world z) of ``ob`` carried rigidly with the TCP from its lift start to the
    start of its release, by forward kinematics of the planned trajectory (not the planner's
    own account of where it released it)."""
    rec = sp.picked[0]
    t = {s.name: s.t_start for s in rec.segments}
    q = sp.trajectory.sample(np.array([t["lift"], t["release"]]))[0]
    move = sp.robot.fk(q[1]) * sp.robot.fk(q[0]).inverse()
    ends = np.array([move.act(p) for p in ob.segment()])
    return float(np.min(ends[:, 2]) - ob.radius)


def _assert_released_above_walls(sp, planner, ob: Obstacle, above: bool) -> None:
    """The carried body's bottom at the release (FK, :func:`_body_bottom_at_release`) is
    ``release_clearance`` above the crate walls when ``above``, well inside the crate otherwise."""
    cell = planner.cell
    wall_top = float(cell.crate_pose().translation[2] + cell.crate.inner_size[2])
    bottom = _body_bottom_at_release(sp, ob)
    if above:
        assert bottom >= wall_top + planner.config.release_clearance - 2e-3, (bottom, wall_top)
    else:
        assert bottom < wall_top - 0.02, (bottom, wall_top)


@pytest.mark.parametrize("mode, shape_class, open_end, above",
                         [("never", "unclassified", True, False), ("always", "A", False, True),
                          ("partly_seen", "A", False, False), ("partly_seen", "unclassified", False, True),
                          ("partly_seen", "A", True, True)])
def test_a_tuber_that_may_be_longer_than_seen_is_released_above_the_walls(alone, mode, shape_class, open_end,
                                                                        above):
    """What is not seen of a partly seen tuber (an unclassified outline, an open end) cannot meet
    a crate wall on the way down: it is released with its body above the walls; a whole one is
    lowered into the crate."""
    det, ob = alone
    det = dataclasses.replace(det, shape_class=shape_class)
    cfg = SequenceConfig(release_above_walls=mode, retry_skipped=False, max_tuber_length=0.0)
    planner = SequencePlanner("fr3", "fr3_bed", cfg)
    planner._open_ends = lambda d: ([object()] if open_end else [])  # only whether there is one matters here
    sp = planner.plan([det], obstacles=[ob])
    assert sp.picks[0].status == "picked", sp.picks[0].reason
    _assert_released_above_walls(sp, planner, ob, above)


def test_a_neighbour_lies_on_the_tuber_only_where_it_meets_what_was_seen_of_it(demo, alone):
    """A strongly bent tuber's straight capsule is far larger than the tuber: an elevated
    neighbour touching that capsule but 2 cm or more from every point seen on the tuber (its
    deprojected mask, from the depth image) does not lie on it; one touching the seen top does.
    Without the depth image only the bodies are known, and both are taken as lying on it."""
    data, result, _ = demo
    det, ob = alone
    fat = dataclasses.replace(ob, radius=ob.radius + 0.03)  # as a bent tuber's capsule grows by its bow
    seen = tuber_points(det, result.camera, data.depth_m)
    top = seen[np.argmax(seen[:, 2])]

    def neighbour(centre, radius):
        return Obstacle("tuber_1", "tuber", "capsule", centre=centre, axis=ob.axis, length=0.01, radius=radius,
                        detection_index=1)

    r = 0.01
    on_fat = neighbour(ob.centre + np.array([0.0, 0.0, fat.radius + r - 0.002]), r)  # on the capsule's top
    on_seen = neighbour(top + np.array([0.0, 0.0, r - 0.002]), r)  # on the highest point seen
    assert np.min(np.linalg.norm(seen - on_fat.centre, axis=1)) - r > 0.02
    cfg = SequenceConfig(order="score", retry_skipped=False)
    dets = [det, _neighbour_detection(det, 0.06)]  # the neighbour lies on something (elevated)
    frame = DetectionResult(dets, [], result.image_shape, result.camera)

    def status(nb, with_depth: bool):
        planner = SequencePlanner("fr3", "fr3_bed", cfg)
        sp = planner.plan(frame if with_depth else dets, obstacles=[fat, nb],
                          depth=data.depth_m if with_depth else None)
        rec = next(p for p in sp.picks if p.tuber == 0)
        return rec.status, rec.reason

    assert status(on_fat, True)[0] == "picked", status(on_fat, True)
    for nb, with_depth in ((on_fat, False), (on_seen, True), (on_seen, False)):
        st, why = status(nb, with_depth)
        assert st == "skipped" and "tuber:1 lies on it" in why, (with_depth, why)


def _posts_beside_the_middle(ob: Obstacle, half_span: float = 0.045) -> list[Obstacle]:
    """Two stone blocks (4 cm tall) against both sides of ``ob``'s middle, ``half_span`` along its
    axis each way: no finger fits there, nor 2 or 4 cm along; 6 cm along it does."""
    a = np.array([ob.axis[0], ob.axis[1], 0.0]) / np.linalg.norm(ob.axis[:2])
    n = np.array([-a[1], a[0], 0.0])
    out = []
    for k, side in enumerate((1.0, -1.0)):
        near = ob.centre + side * n * (ob.radius + 0.002)
        corners = [near + s * a * half_span + side * n * w + np.array([0.0, 0.0, z - near[2]])
                   for s in (-1, 1) for w in (0.0, 0.02) for z in (0.0, 0.04)]
        out.append(Obstacle(f"stone_{k}", "stone", "hull", points=np.array(corners)))
    return out


@pytest.mark.parametrize("far, above", [(0.05, True), (None, False)])
def test_a_tuber_held_far_off_its_middle_is_released_above_the_walls(alone, far, above):
    """Stones against the middle of the tuber leave the fingers room only 6 cm along it; held
    that far off-centre a tuber may pitch in the fingers, so it is released with its body above
    the walls (``release_above_walls_slide``) — checked by forward kinematics of the plan."""
    det, ob = alone
    cfg = SequenceConfig(retry_skipped=False, release_above_walls_slide=far, release_above_walls="never")
    planner = SequencePlanner("fr3", "fr3_bed", cfg)
    sp = planner.plan([det], obstacles=[ob, *_posts_beside_the_middle(ob)])
    rec = sp.picks[0]
    assert rec.status == "picked", rec.reason
    assert abs(rec.plan.candidate.slide) == pytest.approx(0.06)
    _assert_released_above_walls(sp, planner, ob, above)


def test_a_hull_body_rests_on_the_hull_under_it_in_the_crate():
    """Stacking in the crate with hull bodies (bent tubers): a body dropped half over another
    rests on its top — checked with coal: dropped there, the two do not interpenetrate, and
    at the crate floor they would —; one beside it (its outline 2 cm off) rests on the floor."""
    from perception.obstacles import capsules_hull_points
    from sp_motion.collision import convex_hull

    planner = SequencePlanner("fr3", "fr3_bed")
    floor = float(planner.cell.crate_pose().translation[2])
    c0 = planner.cell.crate_pose().translation + np.array([0.0, 0.0, 0.025])
    bend = [(c0 + np.array([-0.06, 0.02, 0.0]), np.array([0.8, -0.6, 0.0]), 0.04, 0.022),
            (c0, np.array([1.0, 0.0, 0.0]), 0.04, 0.022),
            (c0 + np.array([0.06, 0.02, 0.0]), np.array([0.8, 0.6, 0.0]), 0.04, 0.022)]
    first = capsules_hull_points(bend)
    first -= np.array([0.0, 0.0, first[:, 2].min() - floor])  # lying on the floor
    planner._placed = [(first, 0.0)]
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    g = convex_hull(first)

    def gap(pts):
        res.clear()
        return coal.distance(g, coal.Transform3s(), convex_hull(pts), coal.Transform3s(), req, res)

    # shifted 6 cm along it: the vertices of the two hulls lie 1-2 cm apart, the bodies overlap
    over = first + np.array([0.06, 0.0, 0.0])
    top = planner._support(over, 0.0)
    assert top == pytest.approx(first[:, 2].max())
    assert gap(over) < -0.01  # at the floor they would interpenetrate
    assert gap(over + np.array([0.0, 0.0, top - floor])) > -1e-4
    # beside it, 2 cm clear seen from above (more than the carry margin): the floor
    width = first[:, 1].max() - first[:, 1].min()
    beside = first + np.array([0.0, width + 0.02, 0.0])
    assert planner._support(beside, 0.0) == pytest.approx(floor)
    assert gap(beside) > 0.015
    # two hulls of few vertices crossing at right angles: no vertex of one near one of the
    # other (3 cm and more apart), yet one lies across the other
    box = np.array([[x, y, z] for x in (-0.1, 0.1) for y in (-0.025, 0.025) for z in (0.0, 0.04)]) + c0
    box[:, 2] -= box[:, 2].min() - floor
    planner._placed = [(box, 0.0)]
    across = box[:, [1, 0, 2]] - np.array([c0[1], c0[0], 0.0]) + np.array([c0[0], c0[1], 0.0])
    verts = np.min(np.linalg.norm(across[:, None, :2] - box[None, :, :2], axis=2))
    assert verts > 0.03
    assert planner._support(across, 0.0) == pytest.approx(box[:, 2].max())
    planner._placed = [(first, 0.0)]
    # a capsule's segment crossing the hull's outline between two of its vertices
    seg = np.array([[c0[0] - 0.02, c0[1] - 0.2, c0[2]], [c0[0] - 0.02, c0[1] + 0.2, c0[2]]])
    assert planner._support(seg, 0.01) == pytest.approx(first[:, 2].max())
