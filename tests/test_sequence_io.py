"""Sequence files (sp_motion.sequence_io, ``sp_motion.sequence/1``): the conversion, reading back,
stable bytes, one-line errors for malformed files; ``sp-motion pick-all`` and ``demo``'s
out/sequence/ on the bundled scene."""

from __future__ import annotations

import copy
import json
import math
import shutil

import cv2
import numpy as np
import pytest
import yaml

from perception.camera import Camera
from perception.scenes.io import DEMO_SCENE, load_scene
from sp_motion.cli import main
from sp_motion.errors import InputError
from sp_motion.pipeline import perceive
from sp_motion.sequence import SEQUENCE_SEGMENTS, plan_sequence
from sp_motion.sequence_io import (
    SCHEMA,
    SequenceFile,
    read_sequence_json,
    segment_names,
    sequence_csv_text,
    sequence_json_text,
    write_sequence_csv,
    write_sequence_json,
)

SCENE = {k: DEMO_SCENE / k / f"00000.{ext}" for k, ext in
         (("rgb", "png"), ("depth", "png"), ("camera", "yaml"), ("mask", "png"))}


@pytest.fixture(scope="module")
def seq():
    data = load_scene(DEMO_SCENE)
    result = perceive(data.rgb, data.depth_m, Camera.from_yaml(data.camera_path), mask=data.mask)
    return plan_sequence("fr3", result, "fr3_bed", depth=data.depth_m)


@pytest.fixture(scope="module")
def files(seq, tmp_path_factory):
    d = tmp_path_factory.mktemp("seqio")
    seq.to_json(d / "s.json")
    seq.to_csv(d / "s.csv")
    return d


def test_from_plan_equals_file_read_back(seq, files):
    sf = SequenceFile.from_plan(seq)
    back = read_sequence_json(files / "s.json")
    assert back.path == files / "s.json"
    for name in ("robot", "joint_names", "tcp_frame", "dt", "segments", "gripper", "timing_ms"):
        assert getattr(back, name) == getattr(sf, name), name
    for name in ("q_start", "t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(back, name), getattr(sf, name))  # bit for bit
    assert back.limits.to_dict() == sf.limits.to_dict()
    assert [p.to_dict() for p in back.picks] == [p.to_dict() for p in sf.picks]
    assert [o.to_dict() for o in back.obstacles] == [o.to_dict() for o in seq.obstacles]
    assert back.cell.to_dict() == seq.cell.to_dict()
    # the content: 1 kHz samples of the whole trajectory, segments owned by picks (or home)
    assert sf.dt == 1e-3 and sf.t[-1] >= seq.duration and math.isclose(sf.duration, seq.duration, abs_tol=1e-3)
    np.testing.assert_allclose(sf.q[0], seq.q_start)
    q, qd, _ = back.sample(sf.t[1000])
    np.testing.assert_array_equal(q, sf.q[1000])
    np.testing.assert_allclose(q, seq.trajectory.sample(sf.t[1000])[0], atol=1e-12)
    assert {s.name for s in sf.segments} <= set(SEQUENCE_SEGMENTS) | {"home"}
    assert sf.segments[-1].name == "home" and sf.segments[-1].pick == -1
    for k, p in enumerate(sf.picks):
        own = [s for s in sf.segments if s.pick == k]
        if p.status == "picked":
            assert [s.name for s in own] == list(SEQUENCE_SEGMENTS)
            assert own[0].t_start == p.t_start and own[-1].t_end == p.t_end
            assert p.place is not None and p.release_point.shape == (3,) and p.grasp_point.shape == (3,)
            assert set(p.transfers.values()) <= {"direct", "via", "ompl"}
        else:
            assert not own and p.reason
    assert [g.action for g in sf.gripper] == ["open", "close", "open"] * len(sf.picked)


def test_bytes_stable_when_rewritten(seq, files, tmp_path):
    back = read_sequence_json(files / "s.json")
    assert sequence_json_text(back) == (files / "s.json").read_text()
    assert sequence_csv_text(back) == (files / "s.csv").read_text()
    write_sequence_json(back, tmp_path / "again.json")
    write_sequence_csv(back, tmp_path / "again.csv")
    assert (tmp_path / "again.json").read_bytes() == (files / "s.json").read_bytes()
    assert (tmp_path / "again.csv").read_bytes() == (files / "s.csv").read_bytes()
    assert sequence_json_text(seq) == (files / "s.json").read_text()  # deterministic conversion
    header = (files / "s.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "t" and header[1] == f"q_{seq.robot.joint_names[0]}" and len(header) == 1 + 3 * seq.robot.nq


@pytest.fixture(scope="module")
def small_doc(seq):
    """A valid sequence dict with 5 samples (the reader does not tie samples to segment times)."""
    d = SequenceFile.from_plan(seq).to_dict()
    d["points"] = {k: v[:5] for k, v in d["points"].items()}
    return d


def _set(path: str, value):
    def f(d):
        *head, last = path.split(".")
        for k in head:
            d = d[int(k)] if isinstance(d, list) else d[k]
        if value is _DELETE:
            del d[last]
        elif isinstance(d, list):
            d[int(last)] = value
        else:
            d[last] = value
    return f


_DELETE = object()
_NAMES = ", ".join(segment_names())

MALFORMED = {
    "missing key": (_set("cell", _DELETE), "missing key 'cell'"),
    "missing nested key": (_set("points.qd", _DELETE), "missing key 'points.qd'"),
    "wrong type": (_set("dt", "0.001"), "dt must be a finite number, got '0.001'"),
    "NaN": (_set("points.q.1.2", float("nan")), "points.q contains NaN or infinite values"),
    "NaN in a pick": (_set("picks.0.t_end", float("nan")), "picks[0].t_end must be a finite number, got nan"),
    "wrong schema": (_set("schema", "sp_motion.plan/1"),
                     "schema is 'sp_motion.plan/1', expected 'sp_motion.sequence/1'"),
    "unknown segment": (_set("segments.0.name", "fly"), f"segments[0].name is 'fly', expected one of {_NAMES}"),
    "segment pick out of range": (_set("segments.0.pick", 99), "segments[0].pick must be an integer in [-1, 3], "
                                                               "got 99"),
    "unknown gripper action": (_set("gripper.0.action", "squeeze"),
                               "gripper[0].action is 'squeeze', expected one of open, close"),
    "inconsistent lengths": (lambda d: d["points"]["qd"].pop(), "points.qd has shape (4, 7), expected 5x7"),
    "short q_start": (lambda d: d["q_start"].pop(), "q_start has shape (6,), expected 7"),
    "bad status": (_set("picks.0.status", "dropped"), "picks[0].status is 'dropped', expected one of picked, skipped"),
    "bad transfer": (lambda d: d["picks"][next(i for i, p in enumerate(d["picks"]) if p["transfers"])]
                     ["transfers"].update(transfer="teleport"), None),
    "bad obstacle": (_set("obstacles.0.radius", -1.0), None),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_files_one_line(case, small_doc, tmp_path):
    mutate, expected = MALFORMED[case]
    d = copy.deepcopy(small_doc)
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError) as ei:
        read_sequence_json(p)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(f"{p}: "), msg
    if expected is not None:
        assert msg == f"{p}: {expected}"
    elif case == "bad transfer":
        assert "transfers.transfer is 'teleport', expected one of direct, via, ompl" in msg
    else:
        assert msg.startswith(f"{p}: obstacles[0]: ") and "radius" in msg


def test_malformed_encoding_json_and_cell(small_doc, tmp_path):
    p = tmp_path / "latin1.json"
    p.write_bytes(b'{"schema": "caf\xe9"}')
    with pytest.raises(InputError, match=r"latin1\.json: not UTF-8 text \(byte 0xe9 at line 1, offset 15\)"):
        read_sequence_json(p)
    p = tmp_path / "cut.json"
    p.write_text(json.dumps(small_doc)[:100])
    with pytest.raises(InputError, match=r"cut\.json: not valid JSON"):
        read_sequence_json(p)
    with pytest.raises(InputError, match=r"missing\.json: no such sequence file"):
        read_sequence_json(tmp_path / "missing.json")
    d = copy.deepcopy(small_doc)
    d["cell"]["crate"]["inner_size"] = [0.3, -0.25, 0.12]
    p = tmp_path / "cell.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError) as ei:
        read_sequence_json(p)
    assert str(ei.value).startswith(f"{p}: cell: crate.inner_size") and "\n" not in str(ei.value)
    p.write_text("[1, 2]")
    with pytest.raises(InputError, match="top level must be a JSON object"):
        read_sequence_json(p)


# --- the CLI ----------------------------------------------------------------------------------
def _pick_all(out, *extra):
    return main(["pick-all", "--rgb", str(SCENE["rgb"]), "--depth", str(SCENE["depth"]),
                 "--camera", str(SCENE["camera"]), "--mask", str(SCENE["mask"]), "--out", str(out), *extra])


def test_pick_all_on_the_demo_scene(tmp_path, capsys):
    from sp_motion.commands.pick_all import html_exporter

    out = tmp_path / "new" / "dir"  # created when the files are written
    assert _pick_all(out) == 0
    stdout = capsys.readouterr().out
    assert "tuber class   status" in stdout and "tubers picked and placed" in stdout
    sf = read_sequence_json(out / "sequence.json")
    assert sf.robot == "fr3" and sf.picked and sf.obstacles
    assert sf.cell.to_dict()["crate"]["inner_size"] == [0.5, 0.36, 0.12]  # the bundled fr3_bed
    grasps = json.loads((out / "grasps.json").read_text())
    assert len(grasps["grasps"]) == len(sf.picks) and len(grasps["picks"]) == len(sf.picks)
    assert (out / "sequence.csv").read_text() == sequence_csv_text(sf)
    assert (out / "sequence.html").is_file() == (html_exporter() is not None)
    for p in sf.picks:  # the printed table has a row per tuber
        assert any(line.split()[:3] == [str(p.tuber), p.shape_class or "-", p.status] for line in stdout.splitlines())


def _bad_inputs(tmp_path):
    from sp_motion.cell import cells_dir

    cell = yaml.safe_load((cells_dir() / "fr3_bed.yaml").read_text())
    cell["crate"]["pose"][0][3] = 2.0  # 2 m away: beyond the FR3's reach
    (tmp_path / "far.yaml").write_text(yaml.safe_dump(cell))
    cam = yaml.safe_load(SCENE["camera"].read_text())
    del cam["T_base_camera"]
    (tmp_path / "cam.yaml").write_text(yaml.safe_dump(cam))
    cv2.imwrite(str(tmp_path / "empty.png"), np.zeros((480, 640), np.uint8))


@pytest.mark.parametrize("case", ["far cell", "missing rgb", "no extrinsics", "no detections", "unknown cell"])
def test_pick_all_bad_input_one_line_no_files(case, tmp_path, capsys):
    _bad_inputs(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    args = {"far cell": ["--cell", str(tmp_path / "far.yaml")],
            "missing rgb": ["--rgb", str(tmp_path / "nope.png")],
            "no extrinsics": ["--camera", str(tmp_path / "cam.yaml")],
            "no detections": ["--mask", str(tmp_path / "empty.png")],
            "unknown cell": ["--cell", "moon_bed"]}[case]
    assert _pick_all(out, *args) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    expect = {"far cell": "out of reach of fr3", "missing rgb": "nope.png", "no extrinsics": "no T_base_camera",
              "no detections": "no graspable tuber detected", "unknown cell": "unknown work cell 'moon_bed'"}[case]
    assert expect in err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_demo_writes_the_sequence(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--segmentation", "gt", "--no-html", "--no-plots"]) == 0
    stdout = capsys.readouterr().out
    assert "pick-and-place sequence in fr3_bed:" in stdout
    assert sorted(p.name for p in (out / "sequence").iterdir()) == ["grasps.json", "sequence.csv", "sequence.json"]
    sf = read_sequence_json(out / "sequence" / "sequence.json")
    assert sf.picked and json.loads((out / "sequence" / "grasps.json").read_text())["cell"] == "fr3_bed"
    assert (out / "plan.json").is_file()  # the single-pick outputs as before
    shutil.rmtree(out)
    assert main(["demo", "--out", str(out), "--segmentation", "gt", "--no-html", "--no-plots",
                 "--no-sequence"]) == 0
    assert not (out / "sequence").exists() and (out / "plan.json").is_file()
    assert SCHEMA == "sp_motion.sequence/1"


CONTRADICTORY = {
    "q_start off the first sample": (lambda d: d["q_start"].__setitem__(0, d["q_start"][0] + 1.0),
                                     "q_start differs from the first sample points.q[0]"),
    "segments reversed": (lambda d: d["segments"].reverse(), "before the previous one ends"),
    "place beyond the grid": (lambda d: next(p for p in d["picks"] if p["place"] is not None).update(place=99),
                              "place is 99, the cell has drop points 0..8"),
}


@pytest.mark.parametrize("case", sorted(CONTRADICTORY))
def test_self_contradicting_files_are_refused(case, small_doc, tmp_path):
    """A hand-edited file whose parts disagree (start, time order of the segments, drop point)."""
    mutate, expected = CONTRADICTORY[case]
    d = copy.deepcopy(small_doc)
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError) as ei:
        read_sequence_json(p)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(f"{p}: ") and expected in msg, msg


def test_pick_all_method_reaches_perception(tmp_path, capsys):
    """--method picks the grasp pixel: the thickest cross-section's centre is not the centroid."""
    pixels = {}
    for method in ("centroid", "thickest"):
        assert _pick_all(tmp_path / method, "--method", method, "--no-html") == 0
        pixels[method] = [g["pixel"] for g in json.loads((tmp_path / method / "grasps.json").read_text())["grasps"]]
    assert len(pixels["centroid"]) == len(pixels["thickest"]) >= 1
    # each thickest pixel's nearest centroid pixel: at least one moved by more than 2 px
    moved = [min(np.hypot(*np.subtract(a, b)) for b in pixels["centroid"]) for a in pixels["thickest"]]
    assert max(moved) > 2, moved
