"""plan_pick end to end: every robot over the demo bed, limits and straight lines at 1 kHz, FK at
the grasp, candidate choice (flip), MTC-like approach shortening, typed failures, files."""

import json
import math
import re

import numpy as np
import pinocchio as pin
import pytest

from sp_motion import Grasp, PlanConfig, plan_pick
from sp_motion.cartesian import distance_to_segment
from sp_motion.errors import InputError, NoFeasibleCandidateError, StartStateError, UnreachableError
from sp_motion.export import read_plan_json
from sp_motion.ik import pose_error
from sp_motion.plan import PickPlanner
from sp_motion.robot import load_robot

DT = 1e-3


def _tcp(robot, q):
    data = robot.data()
    out = np.empty((len(q), 4, 4))
    for k, qk in enumerate(q):
        pin.framesForwardKinematics(robot.model, data, qk)
        out[k] = data.oMf[robot.tcp_frame_id].homogeneous
    return out


def _check_limits_1khz(plan):
    lim = plan.robot.limits
    t, q, qd, qdd = plan.trajectory.sample_uniform(DT)
    assert np.all(np.diff(t) > 0) and t[-1] >= plan.duration - DT
    assert np.all(q >= lim.q_min - 1e-9) and np.all(q <= lim.q_max + 1e-9)
    assert np.all(np.abs(qd) <= lim.qd_max * (1 + 1e-6))
    assert np.all(np.abs(qdd) <= lim.qdd_max * (1 + 1e-6))
    # velocities are consistent with the positions (no hidden jumps)
    fd = np.diff(q, axis=0) / np.diff(t)[:, None]
    mid = 0.5 * (qd[1:] + qd[:-1])
    assert np.max(np.abs(fd - mid)) < 0.01 * lim.qd_max.max()
    np.testing.assert_allclose(qd[0], 0, atol=1e-9)
    np.testing.assert_allclose(qd[-1], 0, atol=1e-9)
    return t, q, qd, qdd


@pytest.mark.parametrize("name", ["fr3", "panda", "ur5"])
def test_every_robot_plans_the_demo_bed(name):
    """Top-down picks over the demo bed (x 0.35–0.65, y ±0.2, z 0.02–0.05) from home, checked at 1 kHz."""
    robot = load_robot(name)
    rng = np.random.default_rng(7)
    for x in (0.35, 0.5, 0.65):
        for y in (-0.2, 0.0, 0.2):
            th = rng.uniform(0, math.pi)
            g = Grasp([x, y, rng.uniform(0.02, 0.05)], [math.cos(th), math.sin(th), 0.0], width=0.05)
            plan = plan_pick(robot, g)
            assert [s.name for s in plan.segments] in (
                ["transfer", "approach", "grasp", "lift"],
                ["transfer", "transfer", "approach", "grasp", "lift"])
            _check_limits_1khz(plan)
            assert plan.validation is not None
            assert plan.approach_distance_used == pytest.approx(0.10)


def test_grasp_fk_round_trip_gripper_and_segments():
    robot = load_robot("fr3")
    g = Grasp([0.55, -0.1, 0.03], [1.0, 0.4, 0.0], width=0.045)
    plan = plan_pick(robot, g)
    seg = {s.name: s for s in plan.segments}
    # at the grasp the TCP is at the grasp point with closing axis ⟂ object axis, at rest
    q_g, qd_g, _ = plan.trajectory.sample(np.array([seg["grasp"].t_start, seg["grasp"].t_end - 1e-9]))
    for q in q_g:
        T = robot.fk(q)
        dp, dr = pose_error(T, plan.poses["grasp"])
        assert dp <= 1e-4 and dr <= math.radians(0.1)
        np.testing.assert_allclose(T.translation, g.point, atol=1e-4)
        assert abs(T.rotation[:, 1] @ g.axis) < 2e-3
        assert T.rotation[:, 2] @ [0, 0, -1] > 0.9999
    np.testing.assert_allclose(qd_g, 0, atol=1e-12)
    np.testing.assert_allclose(q_g[0], q_g[1], atol=1e-12)
    # start at q_start, end at the lift pose
    np.testing.assert_allclose(plan.trajectory.sample(0.0)[0], robot.q_home, atol=1e-12)
    T_end = robot.fk(plan.trajectory.sample(plan.duration)[0])
    np.testing.assert_allclose(T_end.translation, g.point + [0, 0, 0.15], atol=1e-4)
    # gripper: open to width + margin before anything moves, close when the grasp starts
    (o, c) = plan.gripper
    assert (o.action, o.t, o.width) == ("open", 0.0, pytest.approx(0.065))
    assert c.action == "close" and c.t == pytest.approx(seg["grasp"].t_start)
    assert c.width == pytest.approx(0.04)
    assert seg["grasp"].t_end - seg["grasp"].t_start >= 0.1
    # pre-grasp 10 cm back along the approach
    np.testing.assert_allclose(plan.poses["pregrasp"].translation, g.point + [0, 0, 0.10], atol=1e-12)
    assert set(plan.timing_ms) >= {"ik", "cartesian", "collision", "timing", "validation", "total"}
    s = plan.summary()
    assert "fr3" in s and "approach" in s and "planning time" in s


@pytest.mark.parametrize("name", ["fr3", "ur5"])
def test_approach_and_lift_are_straight_at_1khz(name):
    robot = load_robot(name)
    g = Grasp([0.45, 0.15, 0.04], [0.3, 1.0, 0.0])
    cfg = PlanConfig(retreat=[0.0, -0.1, 0.0], cartesian_speed=0.2)
    plan = plan_pick(robot, g, config=cfg)
    t, q, _, _ = _check_limits_1khz(plan)
    T = _tcp(robot, q)
    lines = {"approach": ("pregrasp", "grasp"), "lift": ("grasp", "lift"), "retreat": ("lift", "retreat")}
    for s in plan.segments:
        if s.name not in lines:
            continue
        a, b = (plan.poses[k].translation for k in lines[s.name])
        m = (t >= s.t_start) & (t <= s.t_end)
        dev = distance_to_segment(T[m, :3, 3], a, b)
        assert dev.max() <= 1e-3, f"{s.name}: {dev.max() * 1e3:.3f} mm off the line"
        speed = np.linalg.norm(np.diff(T[m, :3, 3], axis=0), axis=1) / DT
        assert speed.max() <= 0.2 * 1.02, f"{s.name}: TCP speed {speed.max():.3f} m/s"


def _restricted_ur5(tmp_path):
    """UR5 with one wrist branch and wrist 3 in ±1.2 rad: a top-down grasp and its 180° flip
    cannot both be reached."""
    src = load_robot("ur5").yaml_path.read_text()
    src = re.sub(r"q_min: .*\n", "q_min:    [-1.5, -3.14159265, -3.14159265, -3.14159265, -3.14159265, -1.2]\n", src)
    src = re.sub(r"q_max: .*\n", "q_max:    [ 1.5,  3.14159265,  3.14159265,  3.14159265,  0.0,  1.2]\n", src)
    p = tmp_path / "ur5_restricted.yaml"
    p.write_text(src.replace("name: ur5", "name: ur5_restricted"))
    return load_robot(p)


def test_symmetric_flip_chosen_when_the_other_is_infeasible(tmp_path):
    robot = _restricted_ur5(tmp_path)
    cfg = PlanConfig(tilt_offsets_deg=[])
    for deg, chosen, failed in ((135.0, "flip", "nominal"), (30.0, "nominal", "flip")):
        th = math.radians(deg)
        g = Grasp([0.5, 0.0, 0.03], [math.cos(th), math.sin(th), 0.0])
        plan = plan_pick(robot, g, config=cfg)
        status = {c.name: c for c in plan.candidates}
        assert plan.candidate.name == chosen and status[chosen].status == "chosen"
        assert status[failed].status == "failed" and "unreachable" in status[failed].reason
        assert plan.candidate.flip == (chosen == "flip")
        q_g = plan.trajectory.sample(plan.segment("grasp").t_start)[0]
        assert abs(robot.fk(q_g).rotation[:, 1] @ g.axis) < 2e-3


def test_shorter_approach_accepted_down_to_min():
    """Near the top of the workspace the 10 cm pre-grasp is out of reach: a shorter approach
    (≥ min_approach_distance) is used and reported, like MTC's MoveRelative min/max."""
    robot = load_robot("fr3")
    g = Grasp([0.3, 0.0, 0.72], [1.0, 0.0, 0.0])
    cfg = PlanConfig(lift_height=0.01, tilt_offsets_deg=[])
    plan = plan_pick(robot, g, config=cfg)
    assert 0.04 <= plan.approach_distance_used < 0.10
    d = np.linalg.norm(plan.poses["pregrasp"].translation - plan.poses["grasp"].translation)
    assert d == pytest.approx(plan.approach_distance_used)
    assert f"approach {plan.approach_distance_used * 1e3:.0f} mm" in plan.summary()
    with pytest.raises(UnreachableError):
        plan_pick(robot, g, config=PlanConfig(lift_height=0.01, tilt_offsets_deg=[],
                                              min_approach_distance=0.1))


def test_typed_failures():
    robot = load_robot("panda")
    far = Grasp([1.6, 0.0, 0.03], [1, 0, 0])
    with pytest.raises(NoFeasibleCandidateError) as ei:
        plan_pick(robot, far)
    assert isinstance(ei.value, UnreachableError)
    assert ei.value.residual[0] > 0.5 and len(ei.value.reasons) == 6
    assert "unreachable" in str(ei.value) and "\n" not in str(ei.value)
    ok = Grasp([0.5, 0.0, 0.03], [1, 0, 0])
    with pytest.raises(StartStateError, match="outside the joint limits"):
        plan_pick(robot, ok, q_start=np.zeros(7))
    q_low = robot.q_home.copy()
    q_low[1], q_low[3] = 1.7, -0.1  # arm folded down into the soil
    with pytest.raises(StartStateError, match="collision"):
        plan_pick(robot, ok, q_start=q_low)
    with pytest.raises(InputError, match="max opening"):
        plan_pick(robot, Grasp([0.5, 0.0, 0.03], [1, 0, 0], width=0.12))
    # a start a hair past a limit (a measured state on it) plans from the limit itself
    q_edge = robot.q_home.copy()
    q_edge[0] = robot.limits.q_max[0] + 5e-7
    edge = plan_pick(robot, ok, q_start=q_edge)
    assert edge.trajectory.sample(0.0)[0][0] == robot.limits.q_max[0]
    with pytest.raises(InputError, match="base frame"):
        plan_pick(robot, Grasp([0.0, 0.0, 0.7], [1, 0, 0], frame="camera"))


def test_scene_obstacle_blocks_and_is_reported():
    """A box on the straight transfer / approach is seen by the planner's collision checker."""
    robot = load_robot("fr3")
    planner = PickPlanner(robot, PlanConfig(tilt_offsets_deg=[]))
    g = Grasp([0.5, 0.0, 0.03], [1, 0, 0])
    assert planner.plan(g).candidate is not None
    planner.collision.add_box("crate", [0.3, 0.3, 0.1], pin.SE3(np.eye(3), np.array([0.5, 0.0, 0.1])))
    with pytest.raises(NoFeasibleCandidateError, match="collision|collides"):
        planner.plan(g)


def test_json_csv_round_trip(tmp_path):
    robot = load_robot("fr3")
    plan = plan_pick(robot, Grasp([0.5, 0.1, 0.03], [1, 1, 0], width=0.05))
    plan.to_json(tmp_path / "plan.json")
    plan.to_csv(tmp_path / "plan.csv")
    raw = json.loads((tmp_path / "plan.json").read_text())
    assert raw["schema"] == "sp_motion.plan/1" and raw["robot"] == "fr3"
    assert set(raw["poses"]) == {"pregrasp", "grasp", "lift"}
    pf = read_plan_json(tmp_path / "plan.json")
    t, q, qd, qdd = plan.trajectory.sample_uniform(1e-3)
    np.testing.assert_array_equal(pf.t, t)
    np.testing.assert_array_equal(pf.q, q)
    np.testing.assert_array_equal(pf.qd, qd)
    np.testing.assert_array_equal(pf.qdd, qdd)
    assert pf.joint_names == robot.joint_names and pf.tcp_frame == "tcp"
    assert [s.name for s in pf.segments] == [s.name for s in plan.segments]
    assert [(e.action, e.width) for e in pf.gripper] == [(e.action, e.width) for e in plan.gripper]
    np.testing.assert_allclose(pf.poses["grasp"], plan.poses["grasp"].homogeneous)
    csv = np.loadtxt(tmp_path / "plan.csv", delimiter=",", skiprows=1)
    assert csv.shape == (len(t), 1 + 3 * robot.nq)
    np.testing.assert_allclose(csv[:, 1:1 + robot.nq], q)


def test_plan_config_yaml_round_trip_and_validation(tmp_path):
    cfg = PlanConfig(approach_distance=0.08, retreat=[0, 0.1, 0.05], yaw_offsets_deg=[10])
    cfg.to_yaml(tmp_path / "plan.yaml")
    back = PlanConfig.from_yaml(tmp_path / "plan.yaml")
    assert back == cfg
    for bad, match in (({"approach_distance": -0.1}, "approach_distance"),
                       ({"min_approach_distance": 0.5}, "min_approach_distance"),
                       ({"velocity_scaling": 1.5}, "velocity_scaling"),
                       ({"approach_mode": "sideways"}, "approach_mode"),
                       ({"retreat": [0, 0]}, "retreat"),
                       ({"lift_height": float("nan")}, "lift_height"),
                       ({"colour": "red"}, "colour: unknown key"),
                       # wrong YAML kinds: typed errors, and "no" is not taken as true
                       ({"symmetric": "no"}, "symmetric: must be true or false"),
                       ({"grip_width": "abc"}, "grip_width: must be a number"),
                       ({"grip_width": -0.01}, "grip_width: must be greater than or equal to 0"),
                       ({"ik_random_seeds": 1.5}, "ik_random_seeds: must be an integer"),
                       ({"approach_distance": True}, "approach_distance: must be a number"),
                       ({"retreat": "abc"}, "retreat: must be a list"),
                       ({"tilt_offsets_deg": "ab"}, "tilt_offsets_deg: must be a list"),
                       ({"gripper_close_duration": "x"}, "gripper_close_duration: must be a number"),
                       ({"approach_tilt_deg": None}, "approach_tilt_deg: must be a number, got None")):
        with pytest.raises(InputError, match=match):
            PlanConfig.from_dict(bad)
    with pytest.raises(InputError, match="grip_width 50 mm exceeds the opening"):
        plan_pick("fr3", Grasp([0.5, 0.0, 0.03], [1, 0, 0], width=0.02), config=PlanConfig(grip_width=0.05))


def test_velocity_scaling_slows_the_plan():
    robot = load_robot("panda")
    g = Grasp([0.5, -0.1, 0.03], [1, 0, 0])
    fast = plan_pick(robot, g)
    slow = plan_pick(robot, g, config=PlanConfig(velocity_scaling=0.5, acceleration_scaling=0.5))
    assert slow.segment("transfer").duration > 1.4 * fast.segment("transfer").duration
    _, _, qd, _ = slow.trajectory.sample_uniform(DT)
    assert np.all(np.abs(qd) <= 0.5 * robot.limits.qd_max * (1 + 1e-6))


def test_camera_ray_approach_from_franky_sim_start():
    """Approach along the mast camera's ray, starting from franky-sim's start posture."""
    robot = load_robot("fr3")
    cam = np.array([0.5, 0.0, 0.7])
    q0 = [0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785]
    for p in ([0.35, -0.2, 0.02], [0.65, 0.2, 0.05]):
        g = Grasp(p, [1.0, 0.2, 0.0], camera_origin=cam)
        plan = plan_pick(robot, g, q_start=q0, config=PlanConfig(approach_mode="camera_ray"))
        ray = (g.point - cam) / np.linalg.norm(g.point - cam)
        np.testing.assert_allclose(plan.candidate.approach, ray, atol=1e-12)
        d = plan.poses["grasp"].translation - plan.poses["pregrasp"].translation
        np.testing.assert_allclose(d / np.linalg.norm(d), ray, atol=1e-12)
        np.testing.assert_allclose(plan.trajectory.sample(0.0)[0], q0)


def test_fingers_may_enter_the_soil_but_not_the_hand():
    """A half-buried tuber (grasp point 2 cm below the soil plane) is picked: the fingertips go
    into the soil; 4 cm down the hand itself would touch the ground, which is refused."""
    robot = load_robot("fr3")
    plan = plan_pick(robot, Grasp([0.5, 0.0, -0.02], [1, 0, 0]))
    assert plan.poses["grasp"].translation[2] == pytest.approx(-0.02)
    with pytest.raises(NoFeasibleCandidateError, match="hand.*ground"):
        plan_pick(robot, Grasp([0.5, 0.0, -0.04], [1, 0, 0]))


def test_retreat_may_not_drag_the_fingers_through_the_soil():
    """Only approach and lift are near the grasp: a retreat that comes back down to 1 cm into
    the soil is a collision, one that stays 6 cm above it is fine."""
    robot = load_robot("fr3")
    g = Grasp([0.5, 0.0, 0.03], [1, 0, 0], width=0.04)
    ok = plan_pick(robot, g, config=PlanConfig(retreat=[0.05, 0.0, -0.12], tilt_offsets_deg=[]))
    assert ok.poses["retreat"].translation[2] == pytest.approx(0.06)
    with pytest.raises(NoFeasibleCandidateError, match="retreat collides.*ground"):
        plan_pick(robot, g, config=PlanConfig(retreat=[0.05, 0.0, -0.19], tilt_offsets_deg=[]))


def test_transfer_goes_via_home_when_the_straight_line_collides():
    """From this start (found by a random search) the straight joint-space transfer to the
    pre-grasp hits the robot itself or the ground; the planner goes start -> home -> pre-grasp,
    two rest-to-rest legs, every sample collision-checked at the transfer step."""
    robot = load_robot("fr3")
    q0 = np.array([0.74, 1.07, -0.94, -2.83, -0.83, 1.18, -1.7])
    planner = PickPlanner(robot)
    plan = planner.plan(Grasp([0.5, 0.0, 0.03], [1, 0, 0]), q_start=q0)
    legs = [s for s in plan.segments if s.name == "transfer"]
    assert len(legs) == 2
    q_mid = plan.trajectory.sample(legs[0].t_end)[0]
    np.testing.assert_allclose(q_mid, robot.q_home, atol=1e-9)
    from sp_motion.collision import interpolate_joint_path
    q_pre = plan.trajectory.sample(legs[1].t_end)[0]
    assert planner.collision.first_collision(interpolate_joint_path(q0, q_pre, 0.05)) is not None
    _check_limits_1khz(plan)


def test_offset_tier_used_only_when_tier_0_fails(tmp_path):
    """With wrist 3 restricted, a 75° tuber can be taken neither straight nor flipped; a ±30°
    yaw offset (tier 2, closing axis 30° off perpendicular) is then chosen and reported."""
    robot = _restricted_ur5(tmp_path)
    th = math.radians(75.0)
    g = Grasp([0.5, 0.0, 0.03], [math.cos(th), math.sin(th), 0.0])
    with pytest.raises(NoFeasibleCandidateError):
        plan_pick(robot, g, config=PlanConfig(tilt_offsets_deg=[]))
    plan = plan_pick(robot, g, config=PlanConfig(tilt_offsets_deg=[], yaw_offsets_deg=[30, -30]))
    status = {c.name: c.status for c in plan.candidates}
    assert plan.candidate.tier == 2 and status["nominal"] == status["flip"] == "failed"
    q_g = plan.trajectory.sample(plan.segment("grasp").t_start)[0]
    closing = robot.fk(q_g).rotation[:, 1]
    assert math.degrees(math.asin(abs(closing @ g.axis))) == pytest.approx(30.0, abs=0.2)
    # with a feasible tier 0, the offsets are not even evaluated
    easy = plan_pick(robot, Grasp([0.5, 0.0, 0.03], [1.0, 0.0, 0.0]),
                     config=PlanConfig(tilt_offsets_deg=[], yaw_offsets_deg=[30, -30]))
    assert easy.candidate.tier == 0
    assert all(c.status == "not evaluated" for c in easy.candidates if c.candidate.tier > 0)


def test_a_yawed_grasp_opens_to_what_lies_between_the_fingers_or_is_refused(tmp_path):
    """A yaw offset turns the closing line diagonally across an elongated tuber: the fingers
    must open to what then lies between the pads (checked here from the FK closing axis at the grasp, not from the
    planner's own number), and a yaw whose chord is more than the opening is refused with its
    reason instead of landing the fingers on top of the tuber (seen in the physics trials)."""
    robot = _restricted_ur5(tmp_path)
    th = math.radians(75.0)
    axis = np.array([math.cos(th), math.sin(th), 0.0])
    g = Grasp([0.5, 0.0, 0.03], axis, width=0.04, length=0.25)
    plan = plan_pick(robot, g, config=PlanConfig(tilt_offsets_deg=[], yaw_offsets_deg=[30, -30]))
    assert plan.candidate.tier == 2
    q_g = plan.trajectory.sample(plan.segment("grasp").t_start)[0]
    closing = robot.fk(q_g).rotation[:, 1]
    yaw = math.asin(abs(closing @ axis))
    # a pad's far edge on the straight side of a 0.25 m long, 0.04 m wide capsule
    chord = 0.04 / math.cos(yaw) + robot.gripper.pad_width * math.tan(yaw)
    opened = next(e.width for e in plan.gripper if e.action == "open")
    assert opened == pytest.approx(chord + plan.config.gripper_open_margin, abs=1e-3)
    assert opened > 0.04 + plan.config.gripper_open_margin + 0.005  # more than the width alone

    wide = Grasp([0.5, 0.0, 0.03], axis, width=0.065, length=0.25)  # 130 mm across at 60°
    with pytest.raises(NoFeasibleCandidateError) as err:
        plan_pick(robot, wide, config=PlanConfig(tilt_offsets_deg=[], yaw_offsets_deg=[60, -60]))
    yawed = {k: v for k, v in err.value.reasons.items() if "yaw" in k}
    assert len(yawed) == 4 and all("across between the fingers" in v for v in yawed.values())


def test_pick_plan_is_built_by_keyword_only():
    import dataclasses

    from sp_motion.plan import PickPlan

    robot = load_robot("fr3")
    plan = plan_pick(robot, Grasp([0.5, 0.05, 0.03], [1, 0.3, 0], width=0.05))
    fields = [getattr(plan, f.name) for f in dataclasses.fields(PickPlan)]
    with pytest.raises(TypeError, match="positional"):
        PickPlan(*fields)
    again = PickPlan(**{f.name: getattr(plan, f.name) for f in dataclasses.fields(PickPlan)})
    assert again.duration == plan.duration and again.validation is plan.validation
    assert all(f.kw_only for f in dataclasses.fields(PickPlan))


def test_a_grasp_point_slid_along_the_tuber_clears_neighbours_against_its_middle():
    """Two neighbours lie against the middle of the tuber, one on each side: no orientation at
    the grasp point fits a finger (the planner says so), a point slid along the axis does. The
    chosen plan's TCP at the grasp (forward kinematics) is that slid point, and the robot's exact
    meshes keep off both neighbours all through approach, grasp and lift."""
    import coal
    from exact_check import ExactChecker

    robot = load_robot("fr3")
    g = Grasp([0.5, 0.0, 0.025], [1, 0, 0], width=0.05, length=0.25)
    boxes = [(f"neighbour{s:+d}", np.array([0.05, 0.03, 0.05]), pin.SE3(np.eye(3), np.array([0.5, s * 0.05, 0.025])))
             for s in (1, -1)]

    def planner(slides):
        p = PickPlanner(robot, PlanConfig(yaw_offsets_deg=[25, -25, 50, -50], slide_offsets_m=slides))
        for name, size, M in boxes:
            p.collision.add_box(name, size, M, margin=0.01)
        return p

    with pytest.raises(NoFeasibleCandidateError, match="neighbour"):
        planner([]).plan(g)
    plan = planner([0.03, -0.03, 0.06, -0.06]).plan(g)
    assert abs(plan.candidate.slide) == pytest.approx(0.06)
    q_grasp = plan.trajectory.sample(np.array([plan.segment("grasp").t_start]))[0][0]
    np.testing.assert_allclose(_tcp(robot, [q_grasp])[0][:3, 3], g.point + plan.candidate.slide * g.axis, atol=1e-3)

    ex = ExactChecker(robot)
    data, gd = robot.model.createData(), pin.GeometryData(ex.gm)
    t0, t1 = plan.segment("approach").t_start, plan.segment("lift").t_end
    req = coal.DistanceRequest()
    closest = np.inf
    for q in plan.trajectory.sample(np.arange(t0, t1, 0.002))[0]:
        pin.forwardKinematics(robot.model, data, q)
        pin.updateGeometryPlacements(robot.model, data, ex.gm, gd)
        for k, go in enumerate(ex.gm.geometryObjects):
            if not ex.moving[k]:
                continue
            M = gd.oMg[k]
            for _, size, B in boxes:
                d = coal.distance(go.geometry, coal.Transform3s(M.rotation, M.translation), coal.Box(*size),
                                  coal.Transform3s(B.rotation, B.translation), req, coal.DistanceResult())
                closest = min(closest, d)
    assert closest > 0.0
