"""perception.scenes: determinism, folder layout, ground-truth consistency, sensor models."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.scenes import generate_dataset, generate_scene, list_stems, load_scene
from perception.scenes.generate import SceneConfig
from perception.scenes.labelme import from_labelme, to_labelme
from perception.scenes.noise import DepthNoise, apply_depth_noise
from perception.scenes.render import RenderObject, SceneModel, fovy_for_focal, intrinsics, render
from perception.scenes.tuber import CLASS_PROBS, robust_class, sample_tuber
from perception.shape import classify_shape
from sp_motion.errors import InputError

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "perception" / "assets" / "demo_scene"
SUBDIRS = ("rgb", "depth", "mask", "instance", "camera", "gt")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("scenes_a")
    stems = generate_dataset(out, 3, seed=11, labelme=True, meshes=True, progress=False, clean_depth=True)
    return out, stems


def _files(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_files_across_processes(dataset, tmp_path):
    a, _ = dataset
    b = tmp_path / "b"
    # The CLI in a fresh process must reproduce the API run byte for byte.
    res = subprocess.run([sys.executable, "-m", "sp_motion.cli", "scenes", "generate", "--n", "3", "--seed", "11",
                          "--out", str(b), "--labelme", "--meshes", "--clean-depth", "--no-progress"],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert res.returncode == 0, res.stderr
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys()
    assert [k for k in fa if fa[k] != fb[k]] == []
    other = generate_scene((12, 0))
    assert not np.array_equal(other.rgb, load_scene(a, "00000").rgb)


def test_layout_and_image_types(dataset):
    out, stems = dataset
    assert stems == ["00000", "00001", "00002"] == list_stems(out)
    index = json.loads((out / "index.json").read_text())
    assert index["seed"] == 11 and index["width"] == 640 and index["height"] == 480
    for stem in stems:
        for sub in SUBDIRS:
            assert (out / sub / f"{stem}.{'yaml' if sub == 'camera' else 'json' if sub == 'gt' else 'png'}").is_file()
        depth = cv2.imread(str(out / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        inst = cv2.imread(str(out / "instance" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        mask = cv2.imread(str(out / "mask" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        rgb = cv2.imread(str(out / "rgb" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and inst.dtype == np.uint16 and mask.dtype == np.uint8
        assert rgb.shape == (480, 640, 3) and depth.shape == inst.shape == mask.shape == (480, 640)
        assert set(np.unique(mask)) <= {0, 255}
        assert np.array_equal(mask == 255, inst > 0)
        # Realistic range for a camera ~0.7 m above the soil; holes exist but are a minority.
        valid = depth > 0
        assert 0.85 < valid.mean() < 0.999
        assert 300 < np.median(depth[valid]) < 900
        gt = json.loads((out / "gt" / f"{stem}.json").read_text())
        ids = sorted(t["id"] for t in gt["tubers"])
        assert ids == list(range(1, gt["n_tubers"] + 1))
        assert set(np.unique(inst)) - {0} <= set(ids)
        assert gt["soil"] in ("red", "sandy") and gt["lighting"] in ("morning", "noon", "evening")
        for t in gt["tubers"]:
            assert (out / "mesh" / stem / f"tuber_{t['id']}.obj").is_file()
        lm = from_labelme(out / "labelme" / f"{stem}.json")
        assert lm.shape == inst.shape


def test_camera_yaml_loads_with_perception_camera(dataset):
    from perception.camera import Camera

    out, _ = dataset
    cam = Camera.from_yaml(out / "camera" / "00000.yaml")
    assert load_scene(out, "00000").camera_model().K == pytest.approx(cam.K)
    assert cam.width == 640 and cam.height == 480
    assert cam.fx == pytest.approx(615.0, abs=1e-6) and cam.cx == pytest.approx(319.5)
    T = np.asarray(load_scene(out, "00000").camera["T_base_camera"])
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
    assert T[2, 2] < -0.95  # optical axis points down
    assert 0.4 < T[2, 3] < 0.85


def test_ground_truth_is_consistent_with_the_images(dataset):
    out, stems = dataset
    n_checked = 0
    for stem in stems:
        s = load_scene(out, stem)
        cam = s.camera
        K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
        T = s.T_base_camera
        for t in s.tubers:
            if t["pixel"] is None:
                continue
            n_checked += 1
            u, v = t["pixel"]
            k = t["id"]
            # The centroid is the mask's image moment centroid.
            ys, xs = np.nonzero(s.instances == k)
            assert t["visible_px"] == len(xs)
            assert u == pytest.approx(xs.mean(), abs=1e-3) and v == pytest.approx(ys.mean(), abs=1e-3)
            ur, vr = int(round(u)), int(round(v))
            assert (s.instances[vr, ur] == k) != t["centroid_outside"]
            if t["centroid_outside"]:
                cu, cv = t["nearest_contour_pixel"]
                assert s.instances[cv, cu] == k
                d_near = np.hypot(cu - u, cv - v)
                assert np.all(np.hypot(xs - u, ys - v) >= d_near - 1e-9)
            # point_camera projects back to the pixel; point_base = T_base_camera * point_camera.
            pc = np.array(t["point_camera"])
            uv = K @ pc
            assert uv[:2] / uv[2] == pytest.approx([u, v], abs=2e-3)  # JSON keeps 1 um / 1e-4 px
            assert np.allclose(T[:3, :3] @ pc + T[:3, 3], t["point_base"], atol=2e-6)
            # The noise-free depth at the rounded pixel is the GT z (up to mm rounding and the
            # bilinear sub-pixel interpolation); the noisy PNG agrees within sensor noise.
            if not t["centroid_outside"]:
                assert abs(s.depth_clean_m[vr, ur] - pc[2]) < 0.002
            win = s.depth_m[vr - 2:vr + 3, ur - 2:ur + 3]
            win = win[win > 0]
            if len(win) and not t["centroid_outside"]:
                assert abs(np.median(win) - pc[2]) < 0.008
            # Point lies on (or just above) the soil and below the tuber's top.
            assert -0.002 < t["point_base"][2] < 0.12
            a_c, a_b = np.array(t["axis_camera"]), np.array(t["axis_base"])
            assert np.linalg.norm(a_c) == pytest.approx(1, abs=1e-5)
            assert np.allclose(T[:3, :3] @ a_c, a_b, atol=1e-5)
            P = np.array(t["pose_base"])
            assert np.allclose(P[:3, 0], a_b, atol=1e-5) or np.allclose(P[:3, 0], -a_b, atol=1e-5)
            assert t["shape_class"] == classify_shape(t["length_m"], t["width_m"])
            assert 0 <= t["visible_fraction"] <= 1 and 0 <= t["buried_fraction"] < 0.6
            if t["fully_visible"]:
                assert not t["touches_border"] and t["visible_fraction"] >= 0.95
            on_border = bool(np.any(xs == 0) or np.any(ys == 0) or np.any(xs == 639) or np.any(ys == 479))
            assert t["touches_border"] or not on_border
    assert n_checked >= 6


def test_unoccluded_silhouette_matches_rendered_mask():
    cfg = SceneConfig(n_tubers=(1, 1), clutter_density=(0.0, 0.0), wrist_prob=0.0,
                      tuber_region=(0.47, 0.53, -0.03, 0.03))
    for seed in range(3):
        s = generate_scene((99, seed), config=cfg)
        (t,) = s.gt["tubers"]
        assert t["fully_visible"] and not t["touches_border"]
        assert abs(t["projected_px"] - t["visible_px"]) / t["visible_px"] < 0.03
        # The mesh written in the base frame projects onto the mask.
        V = s.meshes[1][0]
        T = np.asarray(s.camera["T_base_camera"])
        pc = (V - T[:3, 3]) @ T[:3, :3]
        u = s.camera["fx"] * pc[:, 0] / pc[:, 2] + s.camera["cx"]
        v = s.camera["fy"] * pc[:, 1] / pc[:, 2] + s.camera["cy"]
        above = V[:, 2] > 0.005
        # (dilated by one pixel: limb vertices lie exactly on the silhouette edge)
        grown = cv2.dilate((s.instance == 1).astype(np.uint8), np.ones((3, 3), np.uint8))
        hit = grown[np.round(v[above]).astype(int), np.round(u[above]).astype(int)] == 1
        assert hit.mean() > 0.99


def test_banana_tubers_get_a_nearest_contour_point():
    cfg = SceneConfig(class_probs={"A": 1.0}, banana_prob=1.0, n_tubers=(3, 3), clutter_density=(0.0, 0.0),
                      touch_prob=0.0, overlap_prob=0.0)
    outside = 0
    for seed in range(2):
        s = generate_scene((7, seed), config=cfg)
        K = s.camera
        for t in s.gt["tubers"]:
            assert t["curvature"] >= 1.4 and t["shape_class"] == "A"
            if not t["centroid_outside"]:
                assert t["nearest_contour_pixel"] is None
                continue
            outside += 1
            u, v = t["pixel"]
            assert s.instance[int(round(v)), int(round(u))] != t["id"]
            cu, cv = t["nearest_contour_pixel"]
            ys, xs = np.nonzero(s.instance == t["id"])
            assert s.instance[cv, cu] == t["id"]
            assert np.hypot(cu - u, cv - v) <= np.hypot(xs - u, ys - v).min() + 1e-9
            p = np.array(t["point_nearest_camera"])
            assert p[2] == pytest.approx(float(s.depth_clean_m[cv, cu]), abs=1e-5)
            assert K["fx"] * p[0] / p[2] + K["cx"] == pytest.approx(cu, abs=1e-3)
    assert outside >= 2


def test_rendering_matches_the_written_intrinsics():
    # A sphere's mask centroid and depth must match the pinhole model written to the YAML.
    W, H = 640, 480
    fovy = fovy_for_focal(H, 615.0)
    K = intrinsics(W, H, fovy)
    from perception.scenes.generate import _lighting

    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [-1, 0, 0], [0, 0, -1]]
    T[:3, 3] = [0.5, 0.0, 0.7]
    c, r = np.array([0.5, 0.0, 0.02]), 0.01
    obj = RenderObject("ball", "ellipsoid", c, np.array([1.0, 0, 0, 0]), (1, 0, 0, 1), size=(r, r, r), instance=1)
    sm = SceneModel(W, H, fovy, T, np.full((16, 16, 3), 128, np.uint8), (0.5, 0.0), 0.5,
                    _lighting(np.random.default_rng(0), "noon"), [obj])
    out = render(sm)
    ys, xs = np.nonzero(out.instance == 1)
    assert K["fx"] == pytest.approx(615.0) and K["cx"] == 319.5
    assert xs.mean() == pytest.approx(319.5, abs=0.05) and ys.mean() == pytest.approx(239.5, abs=0.05)
    assert out.depth_m[240, 320] == pytest.approx(0.7 - 0.02 - r, abs=5e-4)
    assert out.depth_m[5, 5] == pytest.approx(0.7, abs=1e-4)


def test_shape_classes_are_covered_with_margin():
    rng = np.random.default_rng(5)
    counts = {c: 0 for c in CLASS_PROBS}
    for _ in range(200):
        m = sample_tuber(rng)
        assert m.shape_class == robust_class(m.length_m, m.width_m)
        # Table 4 classification survives mm-level measurement errors.
        for dl, dw in ((0.003, 0.002), (-0.003, -0.002), (0.003, -0.002), (-0.003, 0.002)):
            assert classify_shape(m.length_m + dl, m.width_m + dw) == m.shape_class
        counts[m.shape_class] += 1
    for c, p in CLASS_PROBS.items():
        assert counts[c] > 200 * p * 0.5, counts
    for c in CLASS_PROBS:
        m = sample_tuber(rng, c)
        assert m.shape_class == c
        assert np.ptp(m.vertices[:, 0]) == pytest.approx(m.length_m)


def test_depth_noise_model():
    rng = np.random.default_rng(0)
    z = np.full((240, 320), 0.7, np.float32)
    z[100:140, 150:200] = 0.65  # a 5 cm high object
    noisy = apply_depth_noise(z, rng, fx=615.0)
    flat = noisy[:80, :100]
    flat = flat[flat > 0]
    sigma = DepthNoise().sigma0_m + DepthNoise().sigma_z2 * 0.49
    assert np.std(flat - 0.7) == pytest.approx(sigma, rel=0.35)
    assert 0.97 < (noisy > 0).mean() < 0.9995
    # Stereo occlusion band: holes just left of the near object's left edge.
    band = noisy[105:135, 146:150]
    assert (band == 0).mean() > 0.8
    assert (noisy[105:135, 200:204] == 0).mean() < 0.5
    assert (apply_depth_noise(np.full((10, 10), 0.2, np.float32), rng, 615.0) == 0).all()  # below min range


def test_labelme_round_trip():
    inst = np.zeros((120, 160), np.uint16)
    cv2.ellipse(inst, (50, 60), (30, 12), 20, 0, 360, 1, -1)
    cv2.ellipse(inst, (110, 50), (25, 15), -40, 0, 360, 2, -1)
    doc = to_labelme(inst, "x.png")
    assert {s["group_id"] for s in doc["shapes"]} == {1, 2}
    back = from_labelme(json.loads(json.dumps(doc)))
    for k in (1, 2):
        a, b = inst == k, back == k
        assert (a & b).sum() / (a | b).sum() > 0.93


def test_demo_scene_is_bundled_and_reachable():
    from perception.scenes import DEMO_SCENE_DIR

    assert DEMO_SCENE_DIR == DEMO
    files = [p for p in DEMO.rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in files) <= 1.5 * 1024 * 1024
    (stem,) = list_stems(DEMO)
    s = load_scene(DEMO, stem)
    assert 3 <= len(s.tubers) <= 5
    assert any(t["curvature"] >= 1.05 for t in s.tubers)
    for t in s.tubers:
        x, y, z = t["point_base"]
        assert 0.38 <= x <= 0.62 and -0.17 <= y <= 0.17 and 0 <= z < 0.08
        assert (DEMO / "mesh" / stem / f"tuber_{t['id']}.obj").is_file()


def test_a_run_split_with_start_lists_every_stem(tmp_path):
    kw = dict(seed=3, width=96, height=72, progress=False)
    generate_dataset(tmp_path, 1, start=0, **kw)
    generate_dataset(tmp_path, 2, start=1, **kw)
    index = json.loads((tmp_path / "index.json").read_text())
    assert list_stems(tmp_path) == ["00000", "00001", "00002"] and index["n"] == 3
    n_gt = sum(len(load_scene(tmp_path, s).tubers) for s in list_stems(tmp_path))
    assert sum(index["shape_classes"].values()) == n_gt
    generate_dataset(tmp_path, 1, **{**kw, "seed": 4})     # other settings: a new index
    assert list_stems(tmp_path) == ["00000"]


def test_load_scene_names_the_bad_file(tmp_path):
    import shutil

    shutil.copytree(DEMO, tmp_path / "s")
    d = tmp_path / "s"
    (d / "gt" / "00000.json").write_text("{not json")
    with pytest.raises(InputError, match=r"cannot read ground truth .*00000\.json"):
        load_scene(d, "00000")
    (d / "camera" / "00000.yaml").write_text("a: [\n")
    with pytest.raises(InputError, match=r"cannot read camera file .*00000\.yaml"):
        load_scene(d, "00000")
    (d / "rgb" / "00000.png").unlink()
    with pytest.raises(InputError, match="missing scene file"):
        load_scene(d, "00000")
    (d / "index.json").write_text('{"n": 1}')
    with pytest.raises(InputError, match="no list of stems"):
        list_stems(d)


def test_cli_rejects_bad_input(tmp_path):
    (tmp_path / "a_file").write_text("")
    for argv, needle in ((["--n", "0"], "--n"), (["--width", "10"], "--width"),
                         (["--out", str(tmp_path / "a_file"), "--n", "1", "--no-progress"], "cannot create")):
        res = subprocess.run([sys.executable, "-m", "sp_motion.cli", "scenes", "generate", "--out", str(tmp_path),
                              *argv], capture_output=True, text=True, cwd=REPO, timeout=60)
        assert res.returncode == 1
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0]


def test_soil_relief_is_lit_from_the_sun_side_for_every_bank_orientation(monkeypatch):
    from perception.scenes import textures

    n = 65
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    gy, gx = np.gradient(3 * np.exp(-((xx - 32) ** 2 + (yy - 32) ** 2) / 50))  # one bump

    class Bump:
        inv_norm = 1 / np.sqrt(gx**2 + gy**2 + 1)
        tone, moist = np.ones((n, n), np.float32), np.zeros((n, n), np.float32)
        grains, specks, noise = np.zeros((n, n), np.float32), np.ones((n, n), np.float32), np.zeros((n, n, 3))

    Bump.gx, Bump.gy = gx, gy
    monkeypatch.setattr(textures, "_BANK", {("red", j, n): Bump() for j in range(textures.BANK_SIZE)})
    for seed in range(8):  # covers the 4 rotations x 2 flips of the cached layer
        # Texture columns run along +x, rows along -y: a sun towards +x lights column 36 more.
        lum = textures.soil_texture(np.random.default_rng(seed), "red", n, (-1.0, 0.0, -1.0))[0].sum(2).astype(float)
        assert lum[32, 36] > lum[32, 28] + 20 and abs(lum[28, 32] - lum[36, 32]) < 3
        lum = textures.soil_texture(np.random.default_rng(seed), "red", n, (0.0, -1.0, -1.0))[0].sum(2).astype(float)
        assert lum[28, 32] > lum[36, 32] + 20 and abs(lum[32, 36] - lum[32, 28]) < 3
