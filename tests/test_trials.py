"""Trial batches (sp_motion.sim.trials, `sp-motion trials`): statistics, aggregation, files,
bad input (fast, no trial runs), and -- slow -- real trials: the worker count does not change
trials.json, and a gripper without force picks nothing."""

import json
import socket
import threading

import pytest
from conftest import REPO

from sp_motion.cli import main
from sp_motion.sim.trial import REASONS, TrialConfig, TrialResult, TuberOutcome
from sp_motion.sim.trials import (
    SCHEMA,
    FailureReplay,
    RayConnectionError,
    check_ray_address,
    class_table,
    run_trials,
    summarize,
    wilson_interval,
    write_trials,
)


# --- Wilson intervals ----------------------------------------------------------------------
@pytest.mark.parametrize("k,n", [(0, 1), (1, 1), (0, 10), (3, 10), (5, 10), (10, 10), (81, 263), (299, 300)])
def test_wilson_matches_scipy(k, n):
    from scipy.stats import binomtest

    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(ref.low, abs=1e-12)
    assert hi == pytest.approx(ref.high, abs=1e-12)


def test_wilson_textbook_values():
    # Newcombe (1998), Stat. Med. 17:857, Table I: 81/263 -> 0.2553-0.3662; 0/10 -> 0-0.2775
    assert wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=5e-5)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=5e-5)
    assert wilson_interval(0, 0) == (0.0, 1.0)


# --- aggregation on hand-built results -----------------------------------------------------
def _tuber(i, cls, status, reason="", visible=True):
    return TuberOutcome(i, cls, visible, status, reason, 0.2 if status != "failed" else 0.0,
                        [0.5, 0.0, 0.02], [0.3, -0.45, 0.03], status == "placed")


def _results():
    r0 = TrialResult(0, "mujoco", [_tuber(1, "A", "placed"), _tuber(2, "A", "picked", "dropped"),
                                   _tuber(3, "B", "failed", "slipped"), _tuber(4, "C", "failed", "missed",
                                                                               visible=False)], 12.0, 900.0)
    r1 = TrialResult(1, "mujoco", [_tuber(1, "A", "failed", "not_detected"), _tuber(2, "C", "placed"),
                                   _tuber(3, "unclassified", "failed", "collision")], 8.0, 500.0)
    return [r0, r1]


def test_summarize_counts_visible_tubers_by_class():
    s = summarize(_results())
    assert s["n_trials"] == 2 and s["n_tubers"] == 6  # the hidden C tuber is left out
    assert s["success_rate"] == pytest.approx(3 / 6, abs=1e-6)
    assert s["placed_rate"] == pytest.approx(2 / 6, abs=1e-6)
    a = s["by_class"]["A"]
    assert (a["n"], a["success"]) == (3, 2) and a["rate"] == pytest.approx(2 / 3, abs=1e-6)
    assert a["ci95"] == pytest.approx(list(wilson_interval(2, 3)), abs=1e-6)
    assert (s["by_class"]["B"]["n"], s["by_class"]["B"]["success"]) == (1, 0)
    assert (s["by_class"]["C"]["n"], s["by_class"]["C"]["success"]) == (1, 1)
    assert (s["by_class"]["unclassified"]["n"], s["by_class"]["unclassified"]["success"]) == (1, 0)
    assert set(s["failures"]) == set(REASONS)
    assert {k: v for k, v in s["failures"].items() if v} == {"dropped": 1, "slipped": 1, "not_detected": 1,
                                                             "collision": 1}
    assert s["mean_cycle_time_s"] == pytest.approx(10.0)
    table = class_table(s)
    assert "overall" in table and "slipped 1" in table


def test_summarize_empty_class_has_no_rate():
    s = summarize([TrialResult(0, "mujoco", [_tuber(1, "A", "placed")], 5.0, 1.0)])
    assert s["by_class"]["B"] == {"n": 0, "success": 0, "rate": None, "ci95": None}
    assert summarize([])["success_rate"] is None


def test_write_trials_files_and_replays(tmp_path):
    results = _results()
    results[0].artifacts = FailureReplay(b"<html>replay</html>", [3])
    out = tmp_path / "out"
    (out / "failures").mkdir(parents=True)
    (out / "failures" / "99_1.html").write_text("stale")  # a replay from an earlier batch
    written = write_trials(out, results, summarize(results), config={"trial": TrialConfig(), "seed": 0})
    doc = json.loads((out / "trials.json").read_text())
    assert doc["schema"] == SCHEMA and doc["config"]["trial"]["engine"] == "mujoco"
    assert [t["seed"] for t in doc["trials"]] == [0, 1]
    tub = doc["trials"][0]["tubers"][0]
    assert {"id", "class", "visible", "status", "reason", "lift_height_m", "rest_position", "final_position",
            "in_crate"} <= set(tub)
    assert json.loads((out / "summary.json").read_text())["n_tubers"] == 6
    assert (out / "success_by_class.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "failures" / "0_3.html").read_bytes() == b"<html>replay</html>"
    assert not (out / "failures" / "99_1.html").exists()
    assert len(written) == 4


# --- bad input: one error line, exit != 0, no DIR; no trial runs ----------------------------
def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _no_crate_cell(tmp_path):
    text = (REPO / "robots" / "cells" / "fr3_bed.yaml").read_text()
    lines, skip = [], False
    for line in text.splitlines():
        if line.startswith("crate:"):
            skip = True
            continue
        if skip and (line.startswith(" ") or not line.strip()):
            continue
        skip = False
        lines.append(line)
    path = tmp_path / "no_crate.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("case", ["n0", "engine", "ur5", "ray", "ray_syntax", "no_crate", "out_file", "force",
                                  "trial_config"])
def test_cli_bad_input(case, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["trials", "--n", "1", "--seed", "0", "--out", str(out)]
    expect = {"n0": "--n", "engine": "--engine", "ur5": "FR3", "ray": "--ray-address",
              "ray_syntax": "--ray-address", "no_crate": "crate", "out_file": "is a file",
              "force": "--gripper-force", "trial_config": "gripper_force"}[case]
    if case == "n0":
        args[2] = "0"
    elif case == "engine":
        args += ["--engine", "bullet"]
    elif case == "ur5":
        args += ["--robot", "ur5"]
    elif case == "ray":
        args += ["--ray-address", f"127.0.0.1:{_free_port()}"]
    elif case == "ray_syntax":
        args += ["--ray-address", "nohost"]
    elif case == "no_crate":
        args += ["--cell", str(_no_crate_cell(tmp_path))]
    elif case == "out_file":
        out.write_text("not a folder")
    elif case == "force":
        args += ["--gripper-force", "-5"]
    elif case == "trial_config":
        bad = tmp_path / "trial.yaml"
        bad.write_text("physics: {gripper_force: -1}\n")
        args += ["--trial-config", str(bad)]
    rc = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0
    assert len(err) == 1 and err[0].startswith("error: ") and expect in err[0], err
    assert out.is_file() if case == "out_file" else not out.exists()


def test_run_trials_refuses_bad_arguments():
    with pytest.raises(ValueError, match="n must be"):
        run_trials(0, 0)
    with pytest.raises(ValueError, match="seed must be"):
        run_trials(1, -1)


def test_ray_address_that_is_not_ray(monkeypatch):
    """Something listens but is no Ray GCS (accepts, closes): refused within the probe deadline."""
    monkeypatch.setattr("sp_motion.sim.trials.GCS_PROBE_TIMEOUT_S", 3.0)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    stop = threading.Event()

    def serve():
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
                conn.close()
            except OSError:
                pass

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        with pytest.raises(RayConnectionError, match="not a Ray cluster"):
            check_ray_address(f"127.0.0.1:{srv.getsockname()[1]}")
    finally:
        stop.set()
        t.join()
        srv.close()


# --- real trials (slow: ~10 s each) --------------------------------------------------------
SEED = 5  # trial 5 places tubers at 70 N (the default force); trial 6 is a second scene


def _trials(path):
    doc = json.loads(path.read_text())
    for tr in doc["trials"]:
        tr.pop("planning_ms")  # wall-clock time: the only field that may differ between runs
    return doc


@pytest.mark.slow
def test_workers_1_and_2_give_identical_trials(tmp_path, capsys):
    a, b = tmp_path / "w1", tmp_path / "w2"
    assert main(["trials", "--n", "2", "--seed", str(SEED), "--workers", "1", "--no-progress", "--no-replays",
                 "--out", str(a)]) == 0
    assert main(["trials", "--n", "2", "--seed", str(SEED), "--workers", "2", "--no-progress", "--no-replays",
                 "--out", str(b)]) == 0
    assert "overall" in capsys.readouterr().out
    ta, tb = _trials(a / "trials.json"), _trials(b / "trials.json")
    assert [t["seed"] for t in ta["trials"]] == [SEED, SEED + 1]
    assert ta == tb
    assert (a / "summary.json").read_text() == (b / "summary.json").read_text()
    # the default force picks something here, so the zero-force test below can fail
    assert any(t["status"] in ("picked", "placed") for t in ta["trials"][0]["tubers"])


@pytest.mark.slow
def test_zero_gripper_force_picks_nothing(tmp_path):
    out = tmp_path / "f0"
    assert main(["trials", "--n", "1", "--seed", str(SEED), "--gripper-force", "0", "--no-progress",
                 "--out", str(out)]) == 0
    doc = json.loads((out / "trials.json").read_text())
    assert doc["config"]["trial"]["physics"]["gripper_force"] == 0.0
    tubers = doc["trials"][0]["tubers"]
    assert not any(t["status"] in ("picked", "placed") for t in tubers)
    executed = [t for t in tubers if t["reason"] not in ("not_detected", "no_plan")]
    assert executed, "no pick was executed: the check proves nothing"
    assert json.loads((out / "summary.json").read_text())["success_rate"] == 0.0
    # each executed, failed pick has its replay
    assert sorted(p.name for p in (out / "failures").iterdir()) == sorted(
        f"{SEED}_{t['id']}.html" for t in executed if t["status"] == "failed")
