"""Physics trials (sp_motion.sim): the cell model, settling, execution and the outcome checks.

Checks are independent where they can be: masses from the mesh volume (divergence theorem),
crate containment and lift heights from MuJoCo's own body poses, the camera's ground truth
against the physics poses."""

from __future__ import annotations

import numpy as np
import pytest

from sp_motion.cell import load_cell
from sp_motion.robot import load_robot
from sp_motion.sequence import SequenceConfig
from sp_motion.sim.model import PhysicsConfig, tuber_pieces, welded_mesh
from sp_motion.sim.trial import TrialConfig, run_trial, settled_scene

SEED = 4  # two tubers (classes unclassified and A), both picked and placed with the defaults
CFG = dict(n_tubers=[2, 2])


def _volume(V, F):
    tri = V[F]
    return float(np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) / 6.0)


@pytest.fixture(scope="module")
def settled():
    cell = load_cell("fr3_bed")
    return settled_scene(SEED, TrialConfig(**CFG), cell, load_robot("fr3"))


def test_tuber_bodies_mass_pieces_and_rest(settled):
    layout, cm, scene = settled
    m, d = cm.model, cm.data
    assert len(cm.tubers()) == 2
    for b in cm.tubers():
        mesh = b.ref.mesh
        rings = len(mesh.centre)
        sectors1 = (len(mesh.vertices) - 2) // rings
        V, F = welded_mesh(mesh.vertices, mesh.faces, rings, sectors1, mesh.centre)
        vol = _volume(V, F)
        assert vol > 0  # outward winding everywhere
        assert m.body_mass[b.body_id] == pytest.approx(1050.0 * vol, rel=1e-3)
        pieces = tuber_pieces(mesh.vertices, rings, sectors1, PhysicsConfig().tuber_pieces)
        # Every mesh vertex belongs to a piece; neighbouring pieces share a ring (no gaps).
        got = np.unique(np.concatenate(pieces).round(12), axis=0)
        assert len(got) == len(np.unique(mesh.vertices.round(12), axis=0))
        for a, c in zip(pieces, pieces[1:]):
            assert len({tuple(p) for p in a.round(12)} & {tuple(p) for p in c.round(12)}) >= sectors1 - 1
        # Settled: at rest on (not in) the soil, and the camera's ground truth is this pose.
        assert cm.lowest_z(b) > -0.002
        assert np.linalg.norm(d.cvel[b.body_id][3:]) < 0.01
        gt = next(g for g in scene.gt["tubers"] if g["id"] == b.tuber_id)
        np.testing.assert_allclose(np.asarray(gt["pose_base"])[:3, 3], d.xpos[b.body_id], atol=1e-6)


def test_trial_picks_and_places_both_tubers():
    r = run_trial(SEED, TrialConfig(**CFG), keep_artifacts=True)
    assert [t.status for t in r.tubers] == ["placed", "placed"], [(t.status, t.reason, t.events) for t in r.tubers]
    cm, cell = r.artifacts.cell_model, load_cell("fr3_bed")
    M = cell.crate_pose()
    sx, sy, _h = cell.crate.inner_size
    for t in r.tubers:
        b = cm.tuber(t.id)
        # Independently: the body's whole collision shape lies inside the crate's inner walls.
        pts = []
        for g in b.geom_ids:
            if cm.model.geom_contype[g]:
                mid = cm.model.geom_dataid[g]
                a, n = cm.model.mesh_vertadr[mid], cm.model.mesh_vertnum[mid]
                pts.append(cm.model.mesh_vert[a:a + n] @ cm.data.geom_xmat[g].reshape(3, 3).T + cm.data.geom_xpos[g])
        local = (np.vstack(pts) - M.translation) @ M.rotation
        assert np.all(np.abs(local[:, 0]) <= sx / 2 + 1e-3) and np.all(np.abs(local[:, 1]) <= sy / 2 + 1e-3)
        assert local[:, 2].min() > -2e-3
        assert t.lift_height_m >= 0.10
    assert r.artifacts.execution.tracking_error_max < 0.02  # rad: the arm followed the plan
    assert r.cycle_time_s > 0 and r.planning_ms > 0
    # the log's last orientations are where MuJoCo left the bodies (unit quaternions, base frame)
    ex = r.artifacts.execution
    assert ex.orientations.shape == ex.positions.shape[:2] + (4,)
    np.testing.assert_allclose(np.linalg.norm(ex.orientations, axis=2), 1.0, atol=1e-9)
    ids = [b.body_id for b in cm.bodies]
    np.testing.assert_allclose(np.abs(np.sum(ex.orientations[-1] * cm.data.xquat[ids], axis=1)), 1.0, atol=1e-3)


def test_no_gripper_force_picks_nothing():
    cfg = TrialConfig(**CFG, physics=PhysicsConfig(gripper_force=0.0))
    r = run_trial(SEED, cfg)
    assert all(t.status == "failed" for t in r.tubers)
    assert {t.reason for t in r.tubers} <= {"missed", "slipped"}
    assert max(t.lift_height_m for t in r.tubers) < 0.05


def test_tuber_removed_after_render_is_missed():
    r = run_trial(SEED, TrialConfig(**CFG), remove_after_render=[1])
    by_id = {t.id: t for t in r.tubers}
    assert by_id[1].status == "failed" and by_id[1].reason == "missed"
    assert by_id[2].status == "placed"


def test_closed_loop_replans_after_each_pick():
    """replan='each_pick': the camera looks again after the first pick and the second tuber is
    planned from where the arm is, into the crate as the planner left it; both end in the crate."""
    r = run_trial(SEED, TrialConfig(**CFG, replan="each_pick"))
    assert [t.status for t in r.tubers] == ["placed", "placed"], [(t.status, t.reason, t.events) for t in r.tubers]
    assert r.cycle_time_s > 0


@pytest.mark.slow
@pytest.mark.sim
def test_franky_sim_engine_agrees_with_mujoco():
    """The same settled scene and plan, streamed over libfranka's protocol to franky-sim: both
    tubers end in the crate, as in the MuJoCo engine, within 3 cm of where the MuJoCo engine
    left them."""
    mj = run_trial(SEED, TrialConfig(**CFG, replan="once"))
    fs = run_trial(SEED, TrialConfig(**CFG, engine="franky-sim"), keep_artifacts=True)
    assert [t.status for t in fs.tubers] == [t.status for t in mj.tubers] == ["placed", "placed"]
    assert fs.artifacts.execution.report.ok
    for a, b in zip(mj.tubers, fs.tubers):
        assert a.id == b.id and b.lift_height_m >= 0.10
        assert np.linalg.norm(np.subtract(a.final_position[:2], b.final_position[:2])) < 0.03


@pytest.mark.slow
def test_a_push_moves_a_tuber_away_from_its_neighbour_in_physics():
    """Trial seed 10 of the default trials: a tuber against another has no feasible pick; it is
    pushed (sp_motion.push), and in MuJoCo (the physics' own body positions) it moves away from
    its neighbour during the push line without being lifted, while every other tuber stays,
    and nothing is touched that may not be. (It rolls back part of the way once the finger has
    gone: what limits pushes, see the README.)"""
    r = run_trial(10, TrialConfig(), keep_artifacts=True)
    pushes = [w for w in r.artifacts.windows if w.kind == "push"]
    assert pushes, [(t.id, t.reason, t.events[:1]) for t in r.tubers]
    assert not any(t.reason == "collision" for t in r.tubers)
    ex, cm = r.artifacts.execution, r.artifacts.cell_model
    tubers = [k for k, b in enumerate(cm.bodies) if b.kind == "tuber"]
    w = pushes[0]
    a, b = ex.index(w.t_touch), ex.index(w.t_end)
    rel = ex.positions[a:b + 1, w.k] - ex.positions[a, w.k]
    along = rel[:, :2] @ w.rec.push.direction[:2]
    assert along.max() >= 0.01, along.max()
    assert np.abs(rel[:, 2]).max() < 0.01  # rolled or slid, not flipped up
    others = [k for k in tubers if k != w.k]
    still = np.linalg.norm(ex.positions[b, others, :2] - ex.positions[a, others, :2], axis=1)
    assert still.max() < 0.01, still  # the neighbour (and every other tuber) stays
    assert sum(t.pushes for t in r.tubers) == len(pushes)
    plain = run_trial(10, TrialConfig(sequence=SequenceConfig()))
    assert not any(t.pushes for t in plain.tubers)


@pytest.mark.slow
def test_a_push_along_its_axis_slides_a_tuber_past_its_neighbour_in_physics():
    """Trial seed 31: a tuber lies against another with no room for a fingertip in the V; it is
    pushed along its own axis from its end (PushConfig.along). In MuJoCo it slides along the push
    by most of the planned distance without being lifted or turned over, nothing else moves, and
    the next look picks it: it ends in the crate."""
    r = run_trial(31, TrialConfig(), keep_artifacts=True)
    pushes = [w for w in r.artifacts.windows if w.kind == "push"]
    assert [w.rec.push.kind for w in pushes] == ["along"], [(t.id, t.reason, t.events[:1]) for t in r.tubers]
    w = pushes[0]
    ex, cm = r.artifacts.execution, r.artifacts.cell_model
    a, b = ex.index(w.t_touch), ex.index(w.t_end)
    rel = ex.positions[a:b + 1, w.k] - ex.positions[a, w.k]
    along = rel[:, :2] @ w.rec.push.direction[:2]
    assert 0.7 * w.rec.push.distance <= along[-1] <= w.rec.push.distance + 0.01, (along[-1], w.rec.push.distance)
    assert np.abs(rel[:, 2]).max() < 0.01
    others = [k for k, body in enumerate(cm.bodies) if body.kind == "tuber" and k != w.k]
    assert np.linalg.norm(ex.positions[b, others, :2] - ex.positions[a, others, :2], axis=1).max() < 0.01
    pushed = next(t for t in r.tubers if t.pushes)
    assert pushed.id == w.gid and pushed.status == "placed", pushed
    assert not any(t.reason == "collision" for t in r.tubers)


@pytest.mark.slow
def test_a_tuber_a_later_look_loses_is_planned_from_the_earlier_one():
    """Trial seed 12: after the first pick the next look merges two touching tubers into one
    rejected outline; their depth is unchanged, so their earlier detections are planned again
    (perception.track.carry_over) and both end in the crate — without it, neither is picked.
    (With the seed's centroid rule, which rejects that outline; with ``centroid-thickest``, the
    trials' default, the later look accepts it, one of the two is placed and the other not,
    with or without carry_over.)"""
    without = {t.id: t for t in run_trial(12, TrialConfig(carry_over=False, detect_method="centroid")).tubers}
    lost = [i for i, t in without.items() if any("seen in an earlier image" in e for e in t.events)]
    assert lost
    kept = {t.id: t for t in run_trial(12, TrialConfig(detect_method="centroid")).tubers}
    assert all(kept[i].status == "placed" for i in lost), [(i, kept[i].status, kept[i].reason) for i in lost]
