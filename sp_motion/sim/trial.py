"""One closed-loop pick trial in physics.

Seeded scene (:func:`perception.scenes.generate.sample_layout`, tubers in the cell's pick
region) → the bodies settle in the physics cell → the camera renders them
(:func:`~perception.scenes.generate.render_layout`) → :func:`sp_motion.pipeline.perceive` with
the shipped SPECNet (never ground-truth masks) → the grasp policy → :func:`plan_sequence` →
execution (:class:`~sp_motion.sim.engine.Engine`) → one outcome per tuber.

Outcomes (``TuberOutcome.status`` / ``reason``):

- ``placed``: picked, and lying inside the crate at the end; ``picked``: lifted at least
  ``lift_success`` (0.10 m) above its rest height with both fingers on it at the end of its
  lift, but not in the crate at the end (reason ``dropped``).
- ``failed`` with one reason: ``not_detected`` (no accepted detection covers it), ``no_plan``
  (detected, the sequence skipped it), ``collision`` (during its pick the robot, or the tuber
  carried, pressed on something it was not allowed to touch with more than ``contact_force``;
  the fingers may touch their own tuber throughout its pick),
  ``wrong_tuber`` (the fingers lifted another body), ``missed`` (the fingers closed on nothing),
  ``slipped`` (held after closing, lost before the end of the lift), ``disturbed_other`` (an
  earlier pick moved it more than ``disturb_distance`` before its own grasp, and its grasp
  failed; a push of it, see below, does not count).

Closed loop (``replan="each_pick"``): after each executed pick the camera looks again and the
rest is planned again from where the arm is. When nothing can be picked but a tuber lies against
another, the sequence ends with a singulation push (:mod:`sp_motion.push`; at most two per
tuber), executed like a pick — the fingers may touch the pushed tuber only, any other contact
above ``contact_force`` makes it a ``collision`` — and the camera looks again
(``TuberOutcome.pushes`` counts them). An earlier detection that the new look does not cover,
where the depth has not changed, is planned again (``carry_over``;
:func:`perception.track.carry_over`). The ``franky-sim`` engine runs the first plan whole (a
push at its end included, not counted in ``pushes``).

A tuber counts as *visible* when the camera sees at least ``visible_fraction`` of it (the
generator's ground truth); rates are over visible tubers.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from perception.detect import DetectConfig
from perception.geometry import SplitConfig
from perception.track import carry_over

from ..config import ConfigModel, Fraction, NonNegative, Positive
from ..errors import SpMotionError
from ..grasp_policy import GraspPolicy
from ..push import PushConfig
from ..sequence import SEQUENCE_PLAN_DEFAULTS, SequenceConfig
from .model import CellModel, PhysicsConfig, check_robot

Engine = Literal["mujoco", "franky-sim"]
ENGINES = ("mujoco", "franky-sim")
REASONS = ("not_detected", "no_plan", "missed", "slipped", "dropped", "collision", "wrong_tuber",
           "disturbed_other")
SCENE_TAG = 1400  # trial scenes are seeded (SCENE_TAG, seed): never the training sets' seeds
#: The plan of a trial without a plan config: the sequence planner's defaults with the fingers
#: kept out of the soil. Real soil gives way under a finger (``PlanConfig.finger_soil_depth``,
#: 5 cm by default); the physics cell's soil is a rigid plane, where a finger pressing into it
#: is a collision. On trial seeds 0-39 (each_pick) this removed the 6 finger-soil collisions
#: and lifted the pick rate from 56.5 to 58.1 %.
TRIAL_PLAN_DEFAULTS: dict[str, Any] = {**SEQUENCE_PLAN_DEFAULTS, "finger_soil_depth": 0.0}


def trial_plan_config():
    """The :class:`sp_motion.plan.PlanConfig` a trial plans with when it is given none."""
    from ..plan import PlanConfig

    return PlanConfig(**TRIAL_PLAN_DEFAULTS)


class TrialConfig(ConfigModel):
    """What a trial runs: the robot and cell (bundled names or YAML paths), the scene sampler's
    tuber count, image size, the physics, the grasp policy and the success thresholds (m, N)."""

    what: ClassVar[str] = "trial config"

    robot: str = "fr3"
    cell: str = "fr3_bed"
    engine: Engine = "mujoco"
    # "once": one image, one plan for the bed. "each_pick": after every pick the camera looks
    # again and the rest is planned again from where the arm is, into the crate as the planner
    # left it (SequencePlan.crate). A pick moves the tubers it touched: planned from the first
    # image, the next approach may meet a neighbour that rolled (approach collisions). On trial
    # seeds 0-39 (191 visible tubers; slide offsets, the 0.50 x 0.36 m crate) "each_pick" picked
    # 56.5 % against 48.2 % for "once" (collisions 15 against 30), at about 1.3x the time per
    # trial. (With the 0.30 x 0.25 m crate on seeds 0-13 "once" had placed more: the crate
    # filled sooner one plan at a time.)
    replan: Literal["each_pick", "once"] = "each_pick"
    n_tubers: Annotated[list[Annotated[int, Field(ge=1, le=20)]], Field(min_length=2, max_length=2)] = \
        Field(default_factory=lambda: [3, 6])  # inclusive range
    width: int = 640
    height: int = 480
    region_inset: NonNegative = 0.05  # tubers are placed this far inside the pick region (they roll a little)
    # The Franka hand opens 80 mm: wider tubers cannot be taken by it at all (see the note in
    # the README); None samples the generator's full size range.
    max_tuber_width: Positive | None = 0.07
    physics: PhysicsConfig = Field(default_factory=PhysicsConfig)
    policy: GraspPolicy = Field(default_factory=GraspPolicy)
    # Trials push a tuber lying against another away from it when nothing else can be picked, then
    # look again (sp_motion.push): on trial seeds 0-39 (191 visible tubers, with carry_over) 79.1 %
    # picked against 77.5 % without; no push collided.
    sequence: SequenceConfig = Field(default_factory=lambda: SequenceConfig(push=PushConfig()))
    # perception.detect's grasp pixel method. "centroid-thickest" takes a bent tuber, whose
    # centroid lies off its outline, at its thickest section (the centroid rule rejects it), and
    # the sequence's default tuber_body="auto" gives it a body that keeps its height (the hull of
    # three capsules): on trial seeds 40-119 (350 visible tubers) 73.1 % picked against 69.1 %
    # with the centroid and 70.6 % with centroid-thickest and one straight capsule (not
    # detected 18 -> 5; collisions 8 -> 9); seeds 0-39 80.1 % for all three.
    detect_method: Literal["centroid", "nearest-contour", "auto", "thickest", "centroid-thickest"] = \
        "centroid-thickest"
    # perception.detect's config. Trials split touching tubers harder than the library default
    # (depth step 4 mm instead of 8, 2D neck ratio 0.75 instead of 0.6): on trial seeds 0-39
    # (191 visible tubers) 44.5 % were picked against 38.2 %, not detected 22 against 35; a 3 mm
    # step cut single tubers apart (29.8 %).
    detect: DetectConfig = Field(default_factory=lambda: DetectConfig(depth_cut_m=0.004,
                                                                      split=SplitConfig(neck_ratio=0.75)))
    # closed loop: an earlier detection that the new look does not cover, where the depth has not
    # changed, is planned again (perception.track.carry_over)
    carry_over: bool = True
    lift_success: Positive = 0.10
    disturb_distance: Positive = 0.03
    contact_force: Positive = 10.0
    visible_fraction: Fraction = 0.5


@dataclass
class TuberOutcome:
    id: int
    shape_class: str
    visible: bool
    status: str  # placed | picked | failed
    reason: str  # "" when placed
    lift_height_m: float
    rest_position: list[float]
    final_position: list[float]
    in_crate: bool
    detection: int | None = None
    events: list[str] = field(default_factory=list)
    pushes: int = 0  # singulation pushes executed for it (sp_motion.push)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["class"] = d.pop("shape_class")
        return d


@dataclass
class TrialResult:
    seed: int
    engine: str
    tubers: list[TuberOutcome]
    cycle_time_s: float
    planning_ms: float
    timing_s: dict[str, float] = field(default_factory=dict)
    artifacts: Any = None  # scene, sequence, execution (not serialized)

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "engine": self.engine, "tubers": [t.to_dict() for t in self.tubers],
                "cycle_time_s": round(self.cycle_time_s, 6), "planning_ms": round(self.planning_ms, 3)}


@dataclass
class TrialArtifacts:
    layout: Any
    scene: Any
    perception: Any
    sequence: Any
    execution: Any
    cell_model: Any
    det_to_gt: dict[int, int]
    windows: list = field(default_factory=list)  # the executed picks and pushes (_Window), absolute times


def scene_config(cfg: TrialConfig, cell):
    """The scene sampler's config for trials: tubers inside the cell's pick region."""
    from perception.scenes.generate import SceneConfig

    r = cell.pick_region
    i = cfg.region_inset
    return SceneConfig(width=cfg.width, height=cfg.height, n_tubers=tuple(cfg.n_tubers),
                       tuber_region=(r.x[0] + i, r.x[1] - i, r.y[0] + i, r.y[1] - i), rim_prob=0.0,
                       max_tuber_width=cfg.max_tuber_width)


def settled_scene(seed: int, cfg: TrialConfig, cell, robot):
    """Sample the layout of trial ``seed``, settle it in physics, render it: (layout, cell model, scene)."""
    from perception.scenes.generate import render_layout, sample_layout

    layout = sample_layout((SCENE_TAG, int(seed)), config=scene_config(cfg, cell))
    # Leaves lying on a tuber would float once the tuber settles (they have no physics).
    layout.items = [it for it in layout.items if not it.meta.get("on_tuber")]
    cm = CellModel(layout, cell, cell.q_home(robot), cfg.physics)
    cm.lift_out()
    cm.settle()
    cm.write_back()
    return layout, cm, render_layout(layout)


def match_detections(result, instance: np.ndarray) -> dict[int, int]:
    """Accepted detection index -> ground-truth tuber id: the instance most of its mask covers."""
    out = {}
    for i, det in enumerate(result.detections):
        inst = det.instance
        x, y, w, h = inst.bbox
        roi = instance[y:y + h, x:x + w][inst.roi_mask.astype(bool)]
        ids, counts = np.unique(roi[roi > 0], return_counts=True)
        if len(ids):
            out[i] = int(ids[np.argmax(counts)])
    return out


def run_trial(seed: int, config: TrialConfig | None = None, *, plan_config=None, remove_after_render=(),
              keep_artifacts: bool = False) -> TrialResult:
    """Run trial ``seed`` (see the module docstring). ``plan_config``: the pick parameters
    (default :func:`trial_plan_config`). ``remove_after_render``: tuber ids taken out of the
    physics after the camera saw them (perception plans for a tuber that is gone)."""
    from perception.scenes.generate import render_layout

    from ..cell import load_cell
    from ..pipeline import perceive
    from ..robot import load_robot
    from ..sequence import plan_sequence
    from .engine import Engine as PhysicsEngine

    cfg = config or TrialConfig()
    plan_config = plan_config if plan_config is not None else trial_plan_config()
    timing = {}
    t0 = time.perf_counter()
    cell = load_cell(cfg.cell)
    robot = load_robot(cfg.robot)
    check_robot(robot)
    layout, cm, scene = settled_scene(seed, cfg, cell, robot)
    timing["scene_s"] = time.perf_counter() - t0
    gt = {g["id"]: g for g in scene.gt["tubers"]}
    rest = {b.tuber_id: cm.position(b) for b in cm.tubers()}
    for tid in remove_after_render:
        cm.remove(cm.tuber(int(tid)))

    t1 = time.perf_counter()
    from perception.camera import Camera

    camera = Camera.from_dict(scene.camera)
    result = perceive(scene.rgb, scene.depth_m, camera, config=cfg.detect, method=cfg.detect_method)
    det_to_gt = match_detections(result, scene.instance)
    seen = [(copy.copy(d), scene.depth_m) for d in result.detections]  # as detected, before the policy
    cfg.policy.apply_to(result, float(cell.ground_z), scene.depth_m)
    timing["perception_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    try:
        seq = plan_sequence(robot, result, cell, config=cfg.sequence, depth=scene.depth_m, plan_config=plan_config)
    except SpMotionError as exc:  # the whole sequence failed: every detected tuber is no_plan
        planning_ms = (time.perf_counter() - t2) * 1e3
        outs = _classify(cfg, cm, cell, gt, rest, set(det_to_gt.values()), [], None, set())
        for o in outs:
            if o.reason == "no_plan":
                o.events = [f"sequence planning failed: {type(exc).__name__}: {exc}"]
        return TrialResult(int(seed), cfg.engine, outs, 0.0, planning_ms, timing)
    planning_ms = (time.perf_counter() - t2) * 1e3
    timing["planning_s"] = planning_ms / 1e3

    body_index = {b.tuber_id: k for k, b in enumerate(cm.bodies) if b.kind == "tuber"}
    windows = _windows(seq, det_to_gt, body_index)
    t3 = time.perf_counter()
    if cfg.engine == "franky-sim":
        from . import franky

        tr = franky.execute(cm, seq)
        timing["execution_s"] = time.perf_counter() - t3
        picks = [(w.rec, w.gid) for w in windows if w.kind == "pick"]
        outcomes = franky.classify(cfg, cm, cell, gt, rest, det_to_gt, picks, tr, set(map(int, remove_after_render)))
        res = TrialResult(int(seed), cfg.engine, outcomes, float(seq.trajectory.duration), planning_ms, timing)
        if keep_artifacts:
            res.artifacts = TrialArtifacts(layout, scene, result, seq, tr, cm, det_to_gt)
        return res
    engine = PhysicsEngine(cm, contact_force=cfg.contact_force)
    cm.reset_robot(seq.q_start, width=0.08)
    detected = set(det_to_gt.values())
    why = _skip_reasons(seq, det_to_gt)  # per tuber the latest plan's reason for skipping it
    if cfg.replan == "once":
        ex = _execute(engine, seq, windows, cfg, 0.0, None)
        cycle = float(seq.trajectory.duration)
    else:
        # Closed loop: execute the first pick, look again, plan again from where the arm is.
        pieces, windows, t_off, attempts, pushes, crate, no_push = [], [], 0.0, {}, {}, [], []
        q_cur, seq_k, res_k, map_k, scene_k = seq.q_start, seq, result, det_to_gt, scene

        def replan():
            """Plan the bed as last seen from where the arm is (None: the whole sequence failed)."""
            nonlocal planning_ms
            tq = time.perf_counter()
            try:
                s = plan_sequence(robot, res_k, cell, q_start=q_cur, config=cfg.sequence, depth=scene_k.depth_m,
                                  plan_config=plan_config, crate=crate, no_push=no_push)
            except SpMotionError as exc:
                for gid in set(map_k.values()):
                    why[gid] = f"sequence planning failed: {type(exc).__name__}: {exc}"
                return None
            finally:
                planning_ms += (time.perf_counter() - tq) * 1e3
            why.update(_skip_reasons(s, map_k))
            return s

        for _ in range(4 * len(cm.tubers()) + 1):
            w = next((w for w in _windows(seq_k, map_k, body_index)), None)
            if w is None:
                break
            tally = pushes if w.kind == "push" else attempts
            if w.kind == "push" and tally.get(w.gid, 0) >= 2:
                # pushed twice already: plan again without pushing it (another may be pushable)
                no_push.append(w.rec.grasp.point)
                seq_k = replan()
                if seq_k is None:
                    break
                continue
            tally[w.gid] = tally.get(w.gid, 0) + 1
            shifted = _windows(seq_k, map_k, body_index, t_off)[:1]
            pieces.append(_execute(engine, seq_k, shifted, cfg, t_off, w.t_end))
            windows += shifted
            t_off += w.t_end
            if w.rec.crate_body is not None:  # the planner's model of the crate, as a cell keeps it
                crate.append(w.rec.crate_body)
            q_cur = seq_k.trajectory.sample(np.array([w.t_end]))[0][0]
            cm.write_back()
            scene_k = render_layout(layout)  # the camera looks again
            tp = time.perf_counter()
            res_k = perceive(scene_k.rgb, scene_k.depth_m, camera, config=cfg.detect, method=cfg.detect_method)
            if cfg.carry_over:  # what was seen before where nothing moved still holds (perception.track)
                back = carry_over(seen, res_k, scene_k.depth_m)
                seen = [(copy.copy(d), scene_k.depth_m) for d in res_k.detections] + \
                    [(d, dep) for d, dep in seen if any(d is b for b in back)]
                res_k.detections = list(res_k.detections) + [copy.copy(d) for d in back]
            map_k = match_detections(res_k, scene_k.instance)
            timing["perception_s"] += time.perf_counter() - tp
            detected |= set(map_k.values())
            # A tuber tried twice is left (the sequence skips it: no detection to plan for); what the
            # camera sees in the crate is the crate's content, which the planner models already.
            keep = []
            for i, d in enumerate(res_k.detections):
                if in_crate(cell, d.point_base, slack=0.03):
                    continue
                if attempts.get(map_k.get(i), 0) >= 2:
                    why[map_k[i]] = "tried twice (seen again on the bed after two picks of it)"
                    continue
                keep.append(d)
            res_k.detections = keep
            map_k = match_detections(res_k, scene_k.instance)
            cfg.policy.apply_to(res_k, float(cell.ground_z), scene_k.depth_m)
            seq_k = replan()
            if seq_k is None:
                break
        for gid in detected - set(map_k.values()):
            why.setdefault(gid, "seen in an earlier image, not detected in the last one")
        ex = _concat(pieces) if pieces else None
        cycle = t_off
    timing["execution_s"] = time.perf_counter() - t3  # closed loop: includes the re-perception and re-planning
    timing["planning_s"] = planning_ms / 1e3
    outcomes = _classify(cfg, cm, cell, gt, rest, detected, windows, ex, set(map(int, remove_after_render)),
                         why=why)
    res = TrialResult(int(seed), cfg.engine, outcomes, cycle, planning_ms, timing)
    if keep_artifacts:
        res.artifacts = TrialArtifacts(layout, scene, result, seq, ex, cm, det_to_gt, windows)
    return res


@dataclass
class _Window:
    """One executed pick (or push: ``kind``), absolute times (s)."""

    rec: Any
    gid: int
    k: int  # loose-body index of the tuber it is for (-1: none)
    t_start: float
    t_end: float
    t_close: float
    t_lift_start: float
    t_lift: float
    t_release: float
    kind: Literal["pick", "push"] = "pick"
    t_touch: float | None = None  # from when its tuber may be touched (None: t_start)


def _windows(seq, det_to_gt, body_index, t_off: float = 0.0) -> list[_Window]:
    """The picked records of ``seq`` and its push (if any) as windows, in time order (their
    times shifted by ``t_off``). A push's tuber may be touched during it; nothing is carried."""
    closes = [e for e in seq.gripper if e.action == "close"]
    opens = [e for e in seq.gripper if e.action == "open"]
    out = []
    for rec in seq.picks:
        gid = det_to_gt.get(rec.tuber, -1)
        if rec.status != "picked":
            if rec.push is not None:
                p = rec.push
                touch = next(sg.t_start for sg in p.segments if sg.name == "push")
                out.append(_Window(rec, gid, body_index.get(gid, -1), p.t_start + t_off, p.t_end + t_off,
                                   math.inf, math.inf, math.inf, -math.inf, kind="push", t_touch=touch + t_off))
            continue
        seg = {s.name: s for s in rec.segments}
        t_close = next((e.t for e in closes if rec.t_start - 1e-9 <= e.t <= rec.t_end + 1e-9), seg["grasp"].t_start)
        t_lift = seg["lift"].t_end
        t_rel = next((e.t for e in opens if e.t > t_lift), rec.t_end)
        out.append(_Window(rec, gid, body_index.get(gid, -1), rec.t_start + t_off, rec.t_end + t_off,
                           t_close + t_off, seg["lift"].t_start + t_off, t_lift + t_off, t_rel + t_off))
    return sorted(out, key=lambda w: w.t_start)


def _execute(engine, seq, windows, cfg, t_off: float, t_end: float | None):
    """Run ``seq`` (up to its time ``t_end``; None: all, then a short hold) from plan time 0 at
    absolute time ``t_off``. The fingers may touch a window's tuber during its pick, and the tuber
    carried from 0.3 s into its lift to its release is checked against everything else."""
    def allowed(t):  # the issue: "fingers may touch the target tuber only" (its whole pick; a push's from its line on)
        return next((w.k for w in windows
                     if (w.t_start if w.t_touch is None else w.t_touch) - 1e-9 <= t <= w.t_end + 1e-9), -1)

    def carried(t):
        return next((w.k for w in windows if w.t_lift_start + 0.3 <= t <= w.t_release), -1)

    t, q, qd, qdd = seq.trajectory.sample_uniform(engine.cm.model.opt.timestep)
    events = list(seq.gripper)
    if t_end is not None:
        n = int(np.searchsorted(t, t_end + 1e-9))
        t, q, qd, qdd = t[:n], q[:n], qd[:n], qdd[:n]
        events = [e for e in events if e.t <= t_end + 1e-9]
    ev = [_Close(e.t + t_off, e.action, e.width, e.force)
          for e in _with_forces(events, windows, cfg.physics.gripper_force)]
    return engine.run(t + t_off, q, qd, qdd, ev, allowed=allowed, carried=carried,
                      hold_end=0.3 if t_end is None else 0.0)


def _concat(pieces):
    from .engine import Execution

    return Execution(np.concatenate([p.t for p in pieces]), np.concatenate([p.positions for p in pieces]),
                     np.concatenate([p.width for p in pieces]), np.concatenate([p.held for p in pieces]),
                     [e for p in pieces for e in p.events], max(p.tracking_error_max for p in pieces),
                     sum(p.sim_time for p in pieces), sum(p.wall_time for p in pieces),
                     None if any(p.orientations is None for p in pieces)
                     else np.concatenate([p.orientations for p in pieces]))


@dataclass
class _Close:
    t: float
    action: str
    width: float
    force: float | None = None


def _with_forces(events, windows, default_force: float):
    """The sequence's gripper events, each close carrying its pick's policy force."""
    out = []
    for e in events:
        force = None
        if e.action == "close":
            for w in windows:
                rec = w.rec
                if rec.t_start - 1e-9 <= e.t <= rec.t_end + 1e-9 and rec.grasp is not None:
                    force = rec.grasp.meta.get("grasp_force")
        out.append(_Close(e.t, e.action, e.width, default_force if force is None else force))
    return out


def in_crate(cell, p: np.ndarray, slack: float = 0.0) -> bool:
    """Whether a point (base frame) lies inside the crate's inner volume (grown by ``slack``, m)."""
    M = cell.crate_pose()
    local = M.rotation.T @ (np.asarray(p) - M.translation)
    sx, sy, h = cell.crate.inner_size
    return bool(abs(local[0]) <= sx / 2 + slack and abs(local[1]) <= sy / 2 + slack
                and -0.005 - slack <= local[2] <= h + slack)


def _skip_reasons(seq, det_to_gt) -> dict[int, str]:
    """Ground-truth id -> why the planner skipped the detection(s) of it (the first plan's)."""
    out: dict[int, str] = {}
    for rec in seq.skipped:
        gid = det_to_gt.get(rec.tuber)
        if gid is not None:
            out.setdefault(gid, rec.reason)
    return out


def _classify(cfg, cm, cell, gt, rest, detected, windows, ex, removed, why=None) -> list[TuberOutcome]:
    """Per-tuber outcomes; ``detected``: ground-truth ids some accepted detection covered;
    ``windows``: the executed picks (a tuber may have several: it is picked if one succeeded,
    and a collision in any of them makes it a ``collision``); ``why``: the planner's skip reason
    per ground-truth id (a ``no_plan`` tuber's event)."""
    outs = []
    for b_index, b in enumerate(cm.bodies):
        if b.kind != "tuber":
            continue
        tid = b.tuber_id
        g = gt[tid]
        z0 = rest[tid]
        traj = ex.positions[:, b_index] if ex is not None else np.array([z0])
        final = traj[-1]
        visible = bool(g["visible_px"] > 0 and g["visible_fraction"] >= cfg.visible_fraction)
        gone = tid in removed
        lift = float(np.max(traj[:, 2]) - z0[2]) if not gone else 0.0
        crate = bool(not gone and in_crate(cell, final))
        mine = [w for w in windows if w.gid == tid and w.kind == "pick"]
        pushed = [w for w in windows if w.gid == tid and w.kind == "push"]
        status, reason, events = "failed", "", []
        # a push may touch its own tuber only, like a pick
        events = [f"{e.t:.3f}s {e.a}-{e.b} {e.force:.0f}N (push)" for w in pushed for e in ex.events
                  if w.t_start <= e.t <= w.t_end]
        if tid not in detected:
            reason = "not_detected"
        elif not mine:
            reason = "collision" if events else "no_plan"
            if why and tid in why and not events:
                events = [f"planner: {why[tid]}"]
        else:
            results = []
            for w in mine:
                i_close, i_lift, i_start = ex.index(w.t_close), ex.index(w.t_lift), ex.index(w.t_start)
                events += [f"{e.t:.3f}s {e.a}-{e.b} {e.force:.0f}N" for e in ex.events if w.t_start <= e.t <= w.t_end]
                # where it lay before this pick: its rest, or where the last push before it left it
                before = [p for p in pushed if p.t_end <= w.t_start]
                ref = traj[ex.index(before[-1].t_end), :2] if before else z0[:2]
                lifted = float(traj[i_lift, 2] - traj[i_close, 2]) if not gone else 0.0
                held_end = ex.held[i_lift] == b_index
                other = ex.held[i_lift]
                if held_end and lifted >= cfg.lift_success:
                    results.append("ok")
                elif float(np.linalg.norm(traj[i_start, :2] - ref)) > cfg.disturb_distance and not gone:
                    results.append("disturbed_other")
                elif other >= 0 and other != b_index:
                    results.append("wrong_tuber")
                elif np.any(ex.held[i_close:i_lift + 1] == b_index):
                    results.append("slipped")
                else:
                    results.append("missed")
            if events:
                reason = "collision"
            elif "ok" in results:
                status = "placed" if crate else "picked"
                reason = "" if crate else "dropped"
            else:
                reason = results[-1]
        outs.append(TuberOutcome(int(tid), g.get("shape_class") or "unclassified", visible, status, reason,
                                 round(lift, 6), [round(float(x), 6) for x in z0],
                                 [round(float(x), 6) for x in final], crate, None, events, len(pushed)))
    return outs
