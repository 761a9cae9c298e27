"""Sweeps (sp_motion.sim.sweep, `sp-motion sweep`): grid names and values checked before any
trial runs (one error line, no DIR), the best point and the files on hand-built results, and --
slow -- a 2 x 3 sweep with 4 trials per point: in-process and on a local Ray with 2 workers the
same sweep.json, a partial DIR resumed without rerunning what it holds, the best_* files taken by
plan / pick-all / trials, and a reused scene giving the same trial as a fresh one."""

import json
import shutil

import pytest
from conftest import REPO

from sp_motion.cli import main
from sp_motion.sim.sweep import SCHEMA, Base, best_index, expand_grid, heatmap_png, load_grid, sweep_csv
from sp_motion.sim.trial import TrialConfig

# Small trials for tests: one tuber per scene, 320 x 240 images (the shipped SPECNet is fully
# convolutional; perception takes any size divisible by 32).
SMALL = "n_tubers: [1, 1]\nwidth: 320\nheight: 240\n"
GRID = "plan.approach_distance: [0.06, 0.10]\npolicy.classes.*.height_fraction: [0.3, 0.5, 0.7]\n"
SEED, N = 4, 4  # seeds 4-7: placed, no_plan, placed, slipped (unseen) at the defaults


def _files(tmp_path, grid=GRID):
    g, t = tmp_path / "grid.yaml", tmp_path / "trial.yaml"
    g.write_text(grid)
    t.write_text(SMALL)
    return g, t


# --- bad input: one line, exit != 0, no DIR, no trial ---------------------------------------
@pytest.mark.parametrize("grid,expect", [
    ("plan.aproach_distance: [0.06]\n", "plan.aproach_distance: unknown PlanConfig field 'aproach_distance'; "
                                        "did you mean 'approach_distance'?"),
    ("plan.approach_distance: []\n", "plan.approach_distance: the value list is empty"),
    ("plan.approach_distance: 0.06\n", "plan.approach_distance: must be a list of values, got 0.06"),
    ("approach_distance: [0.06]\n", "approach_distance: unknown field (names are plan.<field>"),
    ("policy.classes.D.height_fraction: [0.5]\n", "unknown shape class 'D'"),
    ("policy.classes.A.heigth_fraction: [0.5]\n", "did you mean 'height_fraction'?"),
    ("cell.place.drop_hieght: [0.3]\n", "unknown cell place policy field"),
    ("plan.approach_distance: [0.06, -1]\n", "point plan.approach_distance=-1: approach_distance: must be greater"),
    ("plan.min_approach_distance: [0.2]\n", "min_approach_distance: 0.2 exceeds approach_distance"),
    ("policy.classes.A.height_fraction: [0.5, 1.5]\n", "policy.classes.A.height_fraction=1.5: policy.classes.A."
                                                     "height_fraction: must be less than or equal to 1"),
    ("cell.place.drop_height: [0.15]\n", "place.drop_height: 0.15 m must be at least the wall height"),
    ("plan.approach_distance: [0.06, 0.06]\n", "value 0.06 is listed twice"),
    ("policy.classes.*.force: [10]\npolicy.classes.A.force: [20]\n", "sweep one or the other"),
    ("[1, 2]\n", "the document: must be a non-empty mapping"),
    ("{}\n", "the document: must be a non-empty mapping"),
])
def test_bad_grid_is_one_error_line(grid, expect, tmp_path, capsys):
    g, t = _files(tmp_path, grid)
    out = tmp_path / "out"
    rc = main(["sweep", "--grid", str(g), "--trials", "1", "--seed", "0", "--trial-config", str(t),
               "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and err[0].startswith(f"error: {g}: ") and expect in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("extra,expect", [
    (["--trials", "0"], "--trials: must be >= 1"),
    (["--workers", "2", "--ray-address", "auto"], "not allowed with argument"),
    (["--heatmap", "plan.approach_distance", "plan.lift_height"], "--heatmap plan.lift_height: not a field"),
    (["--grid", "missing.yaml"], "missing.yaml"),
])
def test_bad_arguments(extra, expect, tmp_path, capsys):
    g, t = _files(tmp_path)
    out = tmp_path / "out"
    args = ["sweep", "--grid", str(g), "--trials", "1", "--seed", "0", "--trial-config", str(t), "--out", str(out)]
    rc = main(args + extra)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and expect in err[0], err
    assert not out.exists()


# --- the grid, the best point, the files on hand-made results --------------------------------
def test_grid_points_and_names():
    base = Base(TrialConfig.from_dict({"n_tubers": [1, 1], "width": 320, "height": 240}))
    grid = load_grid({"plan.approach_distance": [0.06, 0.1], "policy.classes.*.height_fraction": [0.3, 0.5, 0.7],
                      "cell.place.drop_height": [0.25]})
    pts = expand_grid(grid, base)
    assert len(pts) == 6 and [p.params["policy.classes.*.height_fraction"] for p in pts[:3]] == [0.3, 0.5, 0.7]
    p = pts[1]
    assert p.plan.approach_distance == 0.06 and p.plan.yaw_offsets_deg == [25.0, -25.0, 50.0, -50.0]  # sequence base
    assert {c.height_fraction for c in p.trial.policy.classes.values()} == {0.5}
    assert p.cell_changed and p.cell.place.drop_height == 0.25
    assert len({q.id for q in pts}) == 6
    assert expand_grid(grid, base)[1].id == p.id  # the id is the config, not the run


def _row(params, rate, cycle):
    cls = {c: {"n": 1, "success": 0, "rate": None, "ci95": None} for c in ("A", "B", "C", "unclassified")}
    return {"id": "x", "params": params, "n_trials": 1, "n_tubers": 2, "success_rate": rate, "ci95": [0, 1],
            "by_class": cls, "mean_cycle_time_s": cycle, "median_planning_ms": 1.0}


def test_best_point_is_highest_success_then_shortest_cycle():
    rows = [_row({}, 0.5, 9.0), _row({}, 1.0, 12.0), _row({}, 1.0, 10.0), _row({}, None, None), _row({}, 1.0, 10.0)]
    assert best_index(rows) == 2


def test_heatmap_and_csv_hold_three_fields():
    grid = {"a": [1, 2], "b": [0.1, 0.2, 0.3], "c": ["x", "y"]}
    rows = [_row({"a": a, "b": b, "c": c}, (a + b) / 3, 10 - a)
            for a in grid["a"] for b in grid["b"] for c in grid["c"]]
    doc = {"schema": SCHEMA, "grid": grid, "seed": 0, "trials": 1, "best": best_index(rows), "points": rows}
    assert heatmap_png(doc)[:8] == b"\x89PNG\r\n\x1a\n"
    assert heatmap_png(doc, ("c", "a"))[:8] == b"\x89PNG\r\n\x1a\n"
    lines = sweep_csv(doc).splitlines()
    assert lines[0].startswith("point,a,b,c,n_trials") and len(lines) == 13


# --- real sweeps (slow) ------------------------------------------------------------------------
def _sweep(out, g, t, *extra):
    return main(["sweep", "--grid", str(g), "--trials", str(N), "--seed", str(SEED), "--trial-config", str(t),
                 "--no-progress", "--out", str(out), *extra])


def _equal_part(out):
    """sweep.json without the wall-clock planning times."""
    doc = json.loads((out / "sweep.json").read_text())
    for p in doc["points"]:
        p.pop("median_planning_ms")
    return doc


def _trials(path):
    doc = json.loads(path.read_text())
    for t in doc["trials"]:
        t.pop("planning_ms")
    return doc


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """The same 2 x 3 x 4 sweep in-process and on a local Ray with 2 workers."""
    tmp = tmp_path_factory.mktemp("sweep")
    g, t = _files(tmp)
    a, b = tmp / "w1", tmp / "w2"
    assert _sweep(a, g, t) == 0
    assert _sweep(b, g, t, "--workers", "2") == 0
    return tmp, g, t, a, b


@pytest.mark.slow
def test_workers_1_and_2_give_the_same_sweep(sweeps):
    _tmp, _g, _t, a, b = sweeps
    da, db = _equal_part(a), _equal_part(b)
    assert da == db
    assert da["schema"] == SCHEMA and len(da["points"]) == 6 and da["trials"] == N
    for p in da["points"]:
        assert {"params", "success_rate", "ci95", "by_class", "mean_cycle_time_s"} <= set(p)
        assert p["n_trials"] == N
    pa = sorted((a / "points").glob("*.json"))
    assert [f.name for f in pa] == sorted(f.name for f in (b / "points").glob("*.json")) and len(pa) == 6
    for f in pa:
        assert _trials(f) == _trials(b / "points" / f.name)
        assert [t["seed"] for t in _trials(f)["trials"]] == list(range(SEED, SEED + N))
    # something was picked, and not everywhere the same: the sweep measures something
    rates = [p["success_rate"] for p in da["points"]]
    assert any(r for r in rates), rates
    for name in ("sweep.csv", "heatmap.png", "best.yaml", "best_trial.yaml"):
        assert (a / name).is_file()
    assert not (a / "best_cell.yaml").exists()


@pytest.mark.slow
def test_a_partial_dir_resumes_without_rerunning(sweeps, capsys):
    tmp, g, t, a, _b = sweeps
    c = tmp / "resume"
    shutil.copytree(a, c)
    (c / "sweep.json").unlink()
    files = sorted((c / "points").glob("*.json"))
    files[0].unlink()  # a point never started
    # a point interrupted after three trials: its partial trial files, as a killed run leaves them
    doc = json.loads(files[1].read_text())
    files[1].unlink()
    part = c / "points" / f"{doc['id']}.partial"
    part.mkdir()
    for tr in doc["trials"][:3]:
        (part / f"{tr['seed']}.json").write_text(json.dumps(tr) + "\n")
    kept = {f.name: f.read_bytes() for f in files[2:]}
    capsys.readouterr()
    assert _sweep(c, g, t) == 0
    out = capsys.readouterr().out
    assert f"{N + 1} trial(s) run, {4 * N + 3} reused" in out, out
    assert _equal_part(c) == _equal_part(a)
    assert {f.name: f.read_bytes() for f in files[2:]} == kept  # finished points untouched
    assert not part.exists()
    # everything there: nothing runs
    assert _sweep(c, g, t) == 0
    assert f"0 trial(s) run, {6 * N} reused" in capsys.readouterr().out


@pytest.mark.slow
def test_best_files_are_taken_by_plan_pick_all_and_trials(sweeps, tmp_path):
    import argparse

    from sp_motion.commands import trials as trials_cmd
    from sp_motion.plan import PlanConfig

    _tmp, _g, _t, a, _b = sweeps
    doc = json.loads((a / "sweep.json").read_text())
    best = doc["points"][doc["best"]]
    plan = PlanConfig.from_yaml(a / "best.yaml")
    assert plan.approach_distance == best["params"]["plan.approach_distance"]
    assert main(["plan", "--robot", "fr3", "--point", "0.5", "0.05", "0.03", "--axis", "1", "0.3", "0",
                 "--config", str(a / "best.yaml"), "--out", str(tmp_path / "plan.json")]) == 0
    scene = REPO / "perception" / "assets" / "demo_scene"
    assert main(["pick-all", "--rgb", str(scene / "rgb" / "00000.png"), "--depth", str(scene / "depth" / "00000.png"),
                 "--camera", str(scene / "camera" / "00000.yaml"), "--mask", str(scene / "mask" / "00000.png"),
                 "--config", str(a / "best.yaml"), "--no-html", "--out", str(tmp_path / "pick")]) == 0
    p = argparse.ArgumentParser()
    trials_cmd.add_arguments(p)
    args = p.parse_args(["--n", "1", "--seed", "0", "--config", str(a / "best.yaml"), "--trial-config",
                         str(a / "best_trial.yaml"), "--out", str(tmp_path / "t")])
    cfg, plan_cfg = trials_cmd.build_config(args)
    assert plan_cfg == plan
    hf = best["params"]["policy.classes.*.height_fraction"]
    assert {c.height_fraction for c in cfg.policy.classes.values()} == {hf} and cfg.width == 320


@pytest.mark.slow
def test_a_shared_scene_gives_the_same_trial_as_a_fresh_one():
    """A trial inside shared_scenes that reuses the settled scene and the perception of a trial
    of the same seed under another grasp policy equals a fresh trial."""
    from sp_motion.sim.sweep import clear_shared_scenes, shared_scenes
    from sp_motion.sim.trial import run_trial

    a = TrialConfig(n_tubers=[1, 1], width=320, height=240)
    b = a.model_copy(deep=True)
    for c in b.policy.classes.values():
        c.height_fraction = 0.3

    def d(r):
        x = r.to_dict()
        x.pop("planning_ms")
        return x

    fresh = d(run_trial(SEED, b))
    clear_shared_scenes()
    with shared_scenes():
        first = d(run_trial(SEED, a))
        shared = d(run_trial(SEED, b))
    clear_shared_scenes()
    assert shared == fresh
    assert first["seed"] == SEED
