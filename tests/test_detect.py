"""perception.detect: grasps from analytic RGB-D scenes (exact ground truth) and generated scenes."""

import importlib.util
import sys

import numpy as np
import pinocchio as pin
import pytest
from conftest import REPO
from perception_synth import banana, render, spindle, surface_point

from perception.camera import Camera
from perception.detect import DetectConfig, detect, detect_grasps
from perception.errors import CameraError, ImageError
from perception.shape import classify_shape
from sp_motion.errors import InputError
from sp_motion.grasp import Grasp

CAM = Camera.d435i_default()


def angle_deg(a, b):
    return float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b)) / np.linalg.norm(a) / np.linalg.norm(b))))))


def surface_distance(tb, p_base):
    return float(np.min(np.linalg.norm(tb.centres - p_base, axis=1) - tb.radii))


@pytest.fixture(scope="module")
def scene():
    tubers = {"A": spindle((0.42, 0.12), 0.24, 0.07, 0.3),
              "B": spindle((0.60, 0.17), 0.12, 0.085, 1.3),
              "C": spindle((0.42, -0.14), 0.05, 0.085, 0.4),
              "bent": banana((0.62, -0.13), 0.08, 3.4, 0.04, 0.2)}
    rgb, depth, inst = render(CAM, list(tubers.values()))
    return tubers, rgb, depth, inst


def owner(inst_img, det):
    u, v = np.rint(det.instance.centroid).astype(int)
    x, y, w, h = det.instance.bbox
    ids = inst_img[y:y + h, x:x + w][det.instance.roi_raw > 0]
    return int(np.bincount(ids[ids > 0]).argmax())


def by_name(scene, result):
    tubers, _, _, inst = scene
    names = list(tubers)
    return {names[owner(inst, d) - 1]: d for d in result.detections + result.rejected}


def test_centroid_method_on_exact_scene(scene):
    tubers, rgb, depth, inst = scene
    res = detect(rgb, depth, CAM, inst > 0)
    d = by_name(scene, res)
    assert set(d) == set(tubers)
    assert d["bent"].reason and "outside the mask" in d["bent"].reason
    for name in "ABC":
        det, tb = d[name], tubers[name]
        assert det.reason is None
        gt = surface_point(CAM, depth, det.pixel)
        assert np.linalg.norm(det.point_camera - gt) < 0.5e-3
        assert surface_distance(tb, det.point_base) < 0.5e-3
        assert det.length_m == pytest.approx(tb.length, abs=4e-3)
        assert det.width_m == pytest.approx(tb.width, abs=2.5e-3)
        assert det.shape_class == name == classify_shape(tb.length, tb.width)
        assert det.grasp_width_m == pytest.approx(tb.width, abs=3e-3)  # AB through the middle
    assert angle_deg(d["A"].axis_base, tubers["A"].axis) < 1.0
    # a fat tuber seen ~15° off-nadir: its depth gives the tilt less well (see DetectConfig.axis3d)
    assert angle_deg(d["B"].axis_base, tubers["B"].axis) < 6.0
    assert angle_deg(d["B"].axis_px, d["A"].axis_px) > 20   # and its own axis, not A's
    grasps = res.grasps
    assert [g.score for g in grasps] == sorted((g.score for g in grasps), reverse=True)
    g = d["A"].grasp
    assert isinstance(g, Grasp) and g.frame == "base" and g.shape_class == "A"
    np.testing.assert_allclose(g.camera_origin, CAM.origin_base)
    assert g.width == d["A"].grasp_width_m and g.length == d["A"].length_m
    assert g.pixel == tuple(d["A"].pixel) and g.meta["method"] == "centroid"
    assert abs(g.axis @ [0, 0, 1]) < 0.05     # lies flat


def test_nearest_contour_and_auto_differ_on_bent_tuber(scene):
    tubers, rgb, depth, inst = scene
    near = by_name(scene, detect(rgb, depth, CAM, inst > 0, method="nearest-contour"))
    auto = by_name(scene, detect(rgb, depth, CAM, inst > 0, method="auto"))
    b = near["bent"]
    assert b.reason is None and b.instance.centroid_outside
    np.testing.assert_array_equal(b.pixel, b.instance.nearest_contour)
    assert b.instance.contains(b.pixel)
    assert surface_distance(tubers["bent"], b.point_base) < 6e-3      # on the tuber, not beside it
    # the centroid deprojected with tuber depth would float beside the tuber
    c_pt = CAM.to_base(CAM.deproject(b.instance.centroid, b.point_camera[2]))
    assert surface_distance(tubers["bent"], c_pt) > surface_distance(tubers["bent"], b.point_base) + 2e-3
    np.testing.assert_array_equal(auto["bent"].pixel, b.pixel)
    assert auto["bent"].method == "nearest-contour" and auto["A"].method == "centroid"
    np.testing.assert_array_equal(auto["A"].pixel, auto["A"].instance.centroid)
    assert near["A"].method == "nearest-contour"
    assert np.linalg.norm(near["A"].pixel - auto["A"].pixel) > 10


def test_contour_mean_centroid_option(scene):
    tubers, rgb, depth, inst = scene
    d = by_name(scene, detect(rgb, depth, CAM, inst > 0, config=DetectConfig(centroid="contour-mean")))
    np.testing.assert_allclose(d["A"].pixel, d["A"].instance.centroid_contour)
    assert np.linalg.norm(d["A"].pixel - d["A"].instance.centroid) < 1.5


def test_holes_in_depth(scene):
    tubers, rgb, depth, inst = scene
    clean = by_name(scene, detect(rgb, depth, CAM, inst > 0))
    holed = depth.copy()
    u, v = np.rint(clean["A"].pixel).astype(int)
    holed[v - 8:v + 9, u - 8:u + 9] = 0.0                 # no depth around the grasp pixel
    holed[inst == 3] = np.nan                              # tuber C has no depth at all
    d = by_name(scene, detect(rgb, holed, CAM, inst > 0))
    assert d["A"].reason is None
    assert np.linalg.norm(d["A"].point_camera - clean["A"].point_camera) < 2e-3
    assert d["A"].score < clean["A"].score
    assert d["C"].reason and d["C"].reason.startswith("no valid depth")
    assert d["C"].grasp is None


def test_tuber_at_image_border():
    tb = spindle((0.5, 0.34), 0.22, 0.06, 0.0)          # image u ≈ 0: partly out of view
    rgb, depth, inst = render(CAM, [tb])
    (det,) = detect(rgb, depth, CAM, inst > 0).detections
    assert det.instance.touches_border and det.shape_class == "unclassified"
    assert det.score == pytest.approx(0.5)
    assert det.grasp.meta["touches_border"]
    assert surface_distance(tb, det.point_base) < 1e-3   # still a point on the visible tuber


def test_noisy_quantized_depth_png():
    rng = np.random.default_rng(3)
    tubers = [spindle((0.45, 0.05 + 0.1 * k), 0.22, 0.06, rng.uniform(0, np.pi)) for k in (-2, 0, 2)]
    rgb, depth, inst = render(CAM, tubers)
    noisy = depth + rng.normal(0, 0.0015, depth.shape)
    noisy[rng.random(depth.shape) < 0.05] = 0.0
    png = np.rint(noisy * 1000).astype(np.uint16)
    res = detect(rgb, png, CAM, (inst > 0).astype(np.uint8) * 255)
    assert len(res.detections) == 3
    for det in res.detections:
        k = owner(inst, det)
        assert np.linalg.norm(det.point_camera - surface_point(CAM, depth, det.pixel)) < 3e-3
        assert angle_deg(det.axis_base, tubers[k - 1].axis) < 3.0


def test_tilted_camera_with_distortion_in_base_frame():
    R = pin.utils.rpyToMatrix(np.radians(20), np.radians(-10), 0) @ CAM.T_base_camera.rotation
    cam = Camera(fx=600, fy=605, cx=322, cy=236, width=640, height=480,
                 distortion=[0.08, -0.15, 0.001, 0.0005, 0.05], T_base_camera=pin.SE3(R, np.array([0.45, 0.1, 0.6])))
    o, z = cam.origin_base, R[:, 2]
    hit = o - o[2] / z[2] * z                           # where the optical axis meets the soil
    tb = spindle(hit[:2], 0.22, 0.065, 0.8)
    rgb, depth, inst = render(cam, [tb])
    (det,) = detect(rgb, depth, cam, inst > 0).detections
    assert surface_distance(tb, det.point_base) < 1e-3
    assert angle_deg(det.axis_base, tb.axis) < 3.0   # seen 20° off-nadir: tilt from depth ~2.6°
    assert det.width_m == pytest.approx(0.065, abs=3e-3) and det.shape_class == "A"


def test_hough_axis_option(scene):
    tubers, rgb, depth, inst = scene
    d = by_name(scene, detect(rgb, depth, CAM, inst > 0, axis="hough"))
    assert d["A"].axis_method == "hough" and d["A"].grasp.meta["axis"] == "hough"
    assert angle_deg(d["A"].axis_base, tubers["A"].axis) < 10.0
    img = by_name(scene, detect(rgb, depth, CAM, inst > 0, axis="hough", config=DetectConfig(hough_source="image")))
    assert angle_deg(img["A"].axis_base, tubers["A"].axis) < 10.0


def test_touching_tubers_in_binary_mask_give_two_grasps():
    tubers = [spindle((0.5, -0.07), 0.14, 0.05, np.pi / 2), spindle((0.5, 0.07), 0.14, 0.05, np.pi / 2)]
    rgb, depth, inst = render(CAM, tubers)
    res = detect(rgb, depth, CAM, inst > 0)
    assert len(res.detections) == 2
    assert sorted(owner(inst, d) for d in res.detections) == [1, 2]
    assert res.labels().max() == 2


def test_side_by_side_and_overlapping_tubers_split_by_depth_steps():
    """Flank-to-flank contact has no neck in 2D; the depth step at the contact separates them."""
    side = [spindle((0.46, 0.0), 0.22, 0.06, 0.0), spindle((0.46, 0.06), 0.22, 0.06, 0.0)]
    top = spindle((0.58, 0.0), 0.2, 0.055, np.pi / 2, tilt=np.radians(10))
    top.centres[:, 2] += 0.05                       # lies across the others' ends
    tubers = side + [top]
    rgb, depth, inst = render(CAM, tubers)
    m = inst > 0
    flat = detect(rgb, depth, CAM, m, config=DetectConfig(depth_cut_m=0))
    assert len(flat.detections) < 3                 # 2D splitting alone merges them
    res = detect(rgb, depth, CAM, m)
    assert sorted(owner(inst, d) for d in res.detections) == [1, 2, 3]
    for det in res.detections:
        tb = tubers[owner(inst, det) - 1]
        assert surface_distance(tb, det.point_base) < 1e-3
        assert angle_deg(det.axis_base, tb.axis) < 3.0


def test_probability_and_rgb_masks(scene):
    tubers, rgb, depth, inst = scene
    prob = np.where(inst > 0, 0.8, 0.1).astype(np.float32)
    res = detect(rgb, depth, CAM, prob, method="auto")
    assert len(res.detections) == 4
    assert all(d.score == pytest.approx(0.8, abs=0.02) for d in res.detections)   # mask confidence
    rgb_mask = np.repeat(((inst > 0) * 255).astype(np.uint8)[..., None], 3, axis=2)
    assert len(detect(rgb, depth, CAM, rgb_mask, method="auto").detections) == 4


def test_instance_image_keeps_ids(scene):
    tubers, rgb, depth, inst = scene
    res = detect(rgb, depth, CAM, instances=inst, method="auto")
    assert sorted(d.instance.id for d in res.detections) == [1, 2, 3, 4]


def test_no_object_gives_empty_list():
    rgb = np.zeros((480, 640, 3), np.uint8)
    depth = np.full((480, 640), 700, np.uint16)
    assert detect_grasps(rgb, depth, CAM, np.zeros((480, 640), np.uint8)) == []


def test_bad_inputs_raise_typed_errors(scene):
    tubers, rgb, depth, inst = scene
    m = inst > 0
    with pytest.raises(ImageError, match="depth is 320x240"):
        detect(rgb, depth[:240, :320], CAM, m)
    with pytest.raises(ImageError, match="mask is"):
        detect(rgb, depth, CAM, m[:, :100])
    with pytest.raises(ImageError, match="H×W×3 uint8"):
        detect(rgb.astype(np.float32), depth, CAM, m)
    small = Camera(fx=300, fy=300, cx=160, cy=120, width=320, height=240)
    with pytest.raises(CameraError, match="camera is 320x240"):
        detect(rgb, depth, small, m)
    with pytest.raises(InputError, match="unknown grasp method"):
        detect(rgb, depth, CAM, m, method="middle")
    with pytest.raises(InputError, match="unknown axis"):
        detect(rgb, depth, CAM, m, axis="ransac")
    with pytest.raises(InputError, match="not both"):
        detect(rgb, depth, CAM, m, instances=inst)
    with pytest.raises(InputError, match="perception.Camera"):
        detect(rgb, depth, {"fx": 1}, m)


def test_without_mask_and_without_model_says_so(scene, monkeypatch):
    tubers, rgb, depth, inst = scene
    monkeypatch.setitem(sys.modules, "perception.segment", None)   # import fails like a missing module
    with pytest.raises(InputError, match="no segmentation model available"):
        detect_grasps(rgb, depth, CAM)


def _benchmark():
    # The benchmark imports its sibling benchinfo (benchmarks/ is sys.path[0] when run as a script).
    if str(REPO / "benchmarks") not in sys.path:
        sys.path.insert(0, str(REPO / "benchmarks"))
    spec = importlib.util.spec_from_file_location("perception_accuracy", REPO / "benchmarks" / "perception_accuracy.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_accuracy_targets_on_generated_scenes(tmp_path_factory):
    """Issue 3 targets on MuJoCo scenes with GT instance masks (the benchmark's first 6 scenes).

    benchmarks/perception_accuracy.py measures the same on 100 scenes.
    """
    from perception.scenes import generate_dataset

    out = tmp_path_factory.mktemp("scenes")
    stems = generate_dataset(out, 6, seed=2026, progress=False)
    bench = _benchmark()
    recs = bench.evaluate(out, stems, masks="instance", method="auto")
    det = [r for r in recs if r["detected"]]
    assert len(det) >= 0.9 * len(recs)
    assert np.median([r["point_err_mm"] for r in det if r["point_err_mm"] is not None]) <= 3.0
    fv = [r for r in det if r["fully_visible"]]
    assert len(fv) >= 5          # enough fully visible tubers for the medians to mean something
    assert np.median([r["axis_err_deg"] for r in fv if r["elongated"]]) <= 3.0
    assert np.mean([r["class_ok"] for r in fv]) >= 0.95


def test_thickest_grasps_a_bent_tuber_across_its_body(scene):
    """"thickest": the centre of the largest disc inside the outline — on a bent tuber whose
    centroid falls beside it, a point on its top, through its full width (the nearest contour
    point is on its edge)."""
    tubers, rgb, depth, inst = scene
    thick = by_name(scene, detect(rgb, depth, CAM, inst > 0, method="thickest"))
    near = by_name(scene, detect(rgb, depth, CAM, inst > 0, method="nearest-contour"))
    b = thick["bent"]
    assert b.reason is None and b.instance.centroid_outside and b.method == "thickest"
    np.testing.assert_allclose(b.pixel, b.instance.widest)
    assert surface_distance(tubers["bent"], b.point_base) < 1e-3
    assert b.grasp_width_m == pytest.approx(tubers["bent"].width, abs=3e-3)
    # in the middle of the body, half a width from the outline (the nearest contour point is on it)
    def to_outline(d):
        return float(np.min(np.linalg.norm(d.instance.contour - d.pixel, axis=1)))

    assert to_outline(b) > 0.4 * b.instance.width_px and to_outline(near["bent"]) < 1.5
    for name in "ABC":  # whole tubers: grasped too, on the body
        assert thick[name].reason is None and surface_distance(tubers[name], thick[name].point_base) < 1e-3
