"""The gripper pre-check (CollisionChecker.tcp_contacts, PickPlanner._gripper_precheck): the hand
and fingers placed at a TCP pose meet the scene objects with the same distances the full check
computes at a configuration with that TCP pose, and the planner's answers do not change with it
(it only refuses earlier what the full check refuses anyway)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from perception.camera import Camera
from perception.scenes.io import DEMO_SCENE, load_scene
from sp_motion.collision import CollisionChecker
from sp_motion.pipeline import perceive
from sp_motion.plan import PickPlanner
from sp_motion.robot import load_robot
from sp_motion.sequence import SequencePlanner


def _scene(checker: CollisionChecker, centre: np.ndarray) -> None:
    rng = np.random.default_rng(3)
    for k in range(6):
        c = centre + rng.uniform(-0.12, 0.12, 3)
        R = pin.utils.rpyToMatrix(*rng.uniform(-1, 1, 3))
        checker.add_box(f"box{k}", rng.uniform(0.01, 0.05, 3), pin.SE3(R, c), margin=[0.0, 0.01][k % 2])
    checker.add_sphere("ball", 0.02, centre + [0.0, 0.03, -0.02])


def test_tcp_contacts_agree_with_the_full_check():
    robot = load_robot("fr3")
    checker = CollisionChecker(robot, margin=0.01)
    q0 = robot.q_home.copy()
    _scene(checker, robot.fk(q0).translation)
    tcp_joint = robot.model.frames[robot.tcp_frame_id].parentJoint
    gripper = {go.name for go in checker.geom_model.geometryObjects if go.parentJoint == tcp_joint}
    rng = np.random.default_rng(0)
    n_hits = 0
    for _ in range(60):
        q = np.clip(q0 + rng.normal(0, 0.1, robot.nq), robot.limits.q_min, robot.limits.q_max)
        pre = {(c.first, c.second): c.distance for c in checker.tcp_contacts(robot.fk(q))}
        full = {(c.first, c.second): c.distance for c in checker.contacts(q)
                if c.first in gripper and not c.second.startswith(("ground", "soil"))}
        assert pre.keys() == full.keys()
        for k, d in pre.items():
            assert d == pytest.approx(full[k], abs=1e-5)
        n_hits += bool(pre)
    assert 5 < n_hits < 55  # both answers occur
    # a slack refuses only deeper contacts
    q = q0
    deep = checker.tcp_contacts(robot.fk(q), slack=0.005)
    assert {(c.first, c.second) for c in deep} <= {(c.first, c.second) for c in checker.tcp_contacts(robot.fk(q))}


@pytest.mark.slow
def test_sequence_answers_do_not_change_with_the_precheck(monkeypatch):
    """The demo scene planned with and without the pre-check: the same tubers picked, with the same
    candidates and the same trajectory (the pre-check skips work, it never changes a decision)."""
    data = load_scene(DEMO_SCENE)
    result = perceive(data.rgb, data.depth_m, Camera.from_yaml(data.camera_path), mask=data.mask)
    with_pre = SequencePlanner("fr3", "fr3_bed").plan(result, depth=data.depth_m)
    refused = [o for p in with_pre.picks if p.plan is not None for o in p.plan.candidates
               if "gripper pre-check" in o.reason]
    monkeypatch.setattr(PickPlanner, "_gripper_precheck", lambda self, cand: None)
    without = SequencePlanner("fr3", "fr3_bed").plan(result, depth=data.depth_m)
    assert [(p.tuber, p.status) for p in with_pre.picks] == [(p.tuber, p.status) for p in without.picks]
    for a, b in zip(with_pre.picks, without.picks):
        if a.plan is not None:
            assert a.plan.candidate.name == b.plan.candidate.name
    np.testing.assert_allclose(with_pre.trajectory.sample(np.linspace(0, with_pre.duration, 200))[0],
                               without.trajectory.sample(np.linspace(0, without.duration, 200))[0], atol=1e-9)
    assert with_pre.duration == pytest.approx(without.duration, abs=1e-12)
    print(f"{len(refused)} candidates of the picked tubers refused by the pre-check")
