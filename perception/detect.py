"""RGB-D + camera (+ mask) → grasps: per tuber a 3D surface point, principal axis, width, class.

Pipeline: mask (given, or the saliency model) → instances (geometry) → grasp pixel
(moments centroid, seed 000; or contour point nearest the centroid, seed 001) → depth window
median → deprojection → 3D axis → base frame → :class:`sp_motion.Grasp`. A camera without
``T_base_camera`` gives camera-frame results: ``point_base`` / ``axis_base`` None and grasps
with ``frame="camera"`` (which the planner refuses).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import cv2
import numpy as np
from pydantic import Field

from perception.errors import CheckpointError, ImageError
from sp_motion.config import ConfigModel, NonNegative
from sp_motion.errors import InputError
from sp_motion.grasp import Grasp

from .camera import Camera
from .deproject import (
    centreline_axis_3d,
    cut_at_depth_steps,
    depth_to_metres,
    endpoint_axis_3d,
    instance_points,
    metric_length,
    metric_width,
    out_of_range_fractions,
    pca_axis_3d,
    valid_fraction,
    window_depth,
)
from .geometry import (
    Instance2D,
    SplitConfig,
    analyze_mask,
    binarize,
    cross_section,
    hough_axis,
    instances_from_labels,
    render_labels,
)
from .shape import classify_shape

METHODS = ("centroid", "nearest-contour", "auto", "thickest", "centroid-thickest")
AXES = ("pca", "hough")
AXES_3D = ("auto", "centreline", "pca", "endpoints")


class DetectConfig(ConfigModel):
    """Settings of :func:`detect` (pixels unless named otherwise).

    threshold: probability / 0–255 mask threshold (fraction of full scale).
    min_area: instances smaller than this many pixels are dropped (clutter, specks).
    centroid: "moments" (image moments) or "contour-mean" (seed 000 eqs. 6–7).
    window_half: half-size of the depth window at the grasp pixel (grows until
        ``min_valid_depth`` depths are found, up to ``max_window_half``);
        ``contour_window_half`` (with ≥ 3 depths) at a nearest-contour pixel.
    erode_px: mask erosion before the 3D PCA (drops mixed tuber/soil depths at the outline).
    axis3d: "centreline" (line fit to centre-line points rebuilt from chord midpoints, depth
        and the local radius), "pca" (PCA of the deprojected mask points), "endpoints"
        (deprojected ends of the 2D axis), or "auto": centreline for elongated outlines
        (L ≥ 1.2 W in pixels), PCA for near-round ones, whose centre line has no direction to
        fit (their axis is arbitrary; PCA keeps the length estimate stable).
        axis="hough" always uses end points along the Hough direction.
    hough_source: "mask" (Canny on the instance mask) or "image" (Canny on the grey image,
        kept in a band around the instance outline).
    border_penalty: score factor for tubers cut by the image border (their length is unknown,
        their class is reported "unclassified").
    depth_cut_m: depth step (m) between neighbouring pixels that separates touching or
        overlapping tubers in a binary mask (0 = off); not used for label images.
    split: the 2D split of touching tubers (distance-transform necks), for components the
        depth cut left whole (tip-to-tip contacts at one height have no depth step).

    A pydantic model (:class:`sp_motion.config.ConfigModel`): a bad value is an InputError
    ``detect config: <field>: <problem>``.
    """

    what: ClassVar[str] = "detect config"

    threshold: Annotated[float, Field(ge=0, le=1)] = 0.5
    min_area: Annotated[int, Field(ge=0)] = 200
    split: SplitConfig = Field(default_factory=SplitConfig)
    centroid: Literal["moments", "contour-mean"] = "moments"
    window_half: Annotated[int, Field(ge=0)] = 3
    contour_window_half: Annotated[int, Field(ge=0)] = 1
    min_valid_depth: Annotated[int, Field(ge=1)] = 5
    max_window_half: Annotated[int, Field(ge=0)] = 24
    erode_px: Annotated[int, Field(ge=0)] = 2
    axis3d: Literal["auto", "centreline", "pca", "endpoints"] = "auto"
    hough_source: Literal["mask", "image"] = "mask"
    border_penalty: Annotated[float, Field(ge=0, le=1)] = 0.5
    depth_cut_m: NonNegative = 0.008


@dataclass
class Detection:
    """One instance and what became of it; ``reason`` is None for an accepted grasp.

    ``pixel`` is the grasp pixel (u, v) = (column, row); ``axis_px`` the unit image axis (du, dv).
    Camera-frame values are in the optical frame (metres); ``*_base`` in the robot base frame
    (None when the camera has no ``T_base_camera``; ``grasp`` is then in the camera frame).
    ``width_m`` is the tuber's maximum diameter W (Table 4), ``grasp_width_m`` the cross-section
    AB through the grasp pixel (what the gripper closes on).
    """

    instance: Instance2D
    pixel: np.ndarray
    method: str
    axis_px: np.ndarray | None = None
    axis_method: str | None = None
    point_camera: np.ndarray | None = None
    axis_camera: np.ndarray | None = None
    point_base: np.ndarray | None = None
    axis_base: np.ndarray | None = None
    section_px: tuple[np.ndarray, np.ndarray] | None = None
    length_m: float | None = None
    width_m: float | None = None
    grasp_width_m: float | None = None
    shape_class: str | None = None
    depth_valid_fraction: float = 0.0
    score: float = 0.0
    grasp: Grasp | None = None
    reason: str | None = None

    def to_json(self) -> dict[str, Any]:
        """Entry of the ``grasps`` list (accepted) or of ``rejected``, as in the issue schema."""
        px = [float(self.pixel[0]), float(self.pixel[1])]
        if self.reason is not None:
            return {"pixel": px, "reason": self.reason}
        return {"pixel": px, "axis_px": [float(v) for v in self.axis_px],
                "point_camera": self.point_camera.tolist(), "axis_camera": self.axis_camera.tolist(),
                "point_base": None if self.point_base is None else self.point_base.tolist(),
                "axis_base": None if self.axis_base is None else self.axis_base.tolist(),
                "length_m": self.length_m, "width_m": self.width_m,
                "shape_class": self.shape_class, "score": self.score}


@dataclass
class DetectionResult:
    """Accepted detections (best score first), rejected ones (with reasons), and the frame size."""

    detections: list[Detection]
    rejected: list[Detection]
    image_shape: tuple[int, int]
    camera: Camera

    @property
    def grasps(self) -> list[Grasp]:
        """One :class:`sp_motion.Grasp` per accepted detection (metres), best first: in the base
        frame, or ``frame="camera"`` when the camera has no T_base_camera."""
        return [d.grasp for d in self.detections]

    def labels(self) -> np.ndarray:
        """uint16 instance image of every instance found (accepted and rejected)."""
        return render_labels([d.instance for d in self.detections + self.rejected], self.image_shape)

    def to_dict(self) -> dict[str, Any]:
        """The ``sp-motion detect`` JSON: pixels (u, v) = (column, row), ``*_camera`` in the
        optical frame, ``*_base`` in the robot base frame (null without extrinsics), metres."""
        return {"grasps": [d.to_json() for d in self.detections],
                "rejected": [d.to_json() for d in self.rejected]}

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`to_dict` as JSON atomically (a failed write keeps the previous file)."""
        from sp_motion.fileio import atomic_write

        atomic_write(path, json.dumps(self.to_dict(), indent=2) + "\n")


def _check_inputs(rgb, depth, camera, mask, instances):
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a perception.Camera, got {type(camera).__name__}")
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ImageError(f"RGB image must be H×W×3 uint8, got {rgb.dtype} {rgb.shape}")
    depth = np.asarray(depth)
    hw = rgb.shape[:2]
    for name, img in (("depth", depth), ("mask", mask), ("instance image", instances)):
        if img is not None and np.asarray(img).shape[:2] != hw:
            s = np.asarray(img).shape
            raise ImageError(f"{name} is {s[1]}x{s[0]} but the RGB image is {hw[1]}x{hw[0]}")
    camera.check_image(rgb.shape, "RGB image")
    if mask is not None and instances is not None:
        raise InputError("give either a mask or an instance image, not both")
    return rgb, depth


def _segment(rgb: np.ndarray) -> np.ndarray:
    """Saliency probability from the shipped model (perception.segment), imported lazily."""
    try:
        from .segment import predict_saliency

        prob = predict_saliency(rgb)
    except (ImportError, CheckpointError) as exc:
        raise InputError("no mask given and no segmentation model available "
                         f"({exc}); pass a mask (--mask)") from exc
    prob = np.asarray(prob)
    if prob.shape[:2] != rgb.shape[:2]:
        raise ImageError(f"segmentation returned {prob.shape} for a {rgb.shape[:2]} image")
    return prob


def _grasp_pixel(inst: Instance2D, method: str, centroid: str) -> tuple[np.ndarray, str]:
    c = inst.centroid if centroid == "moments" else inst.centroid_contour
    if method == "nearest-contour" or (method == "auto" and not inst.contains(c)):
        return inst.nearest_contour.astype(float), "nearest-contour"
    if inst.widest is not None and (method == "thickest" or (method == "centroid-thickest" and not inst.contains(c))):
        return np.asarray(inst.widest, dtype=float), "thickest"
    return c.astype(float), "centroid"


def _axis_2d(inst: Instance2D, axis: str, gray: np.ndarray | None,
             cfg: DetectConfig) -> tuple[np.ndarray, str]:
    """Image axis (du, dv) and how it was found ("pca", "hough", "pca (no Hough line)")."""
    if axis == "hough":
        h = hough_axis(inst, gray if cfg.hough_source == "image" else None)
        return (h, "hough") if h is not None else (inst.axis, "pca (no Hough line)")
    return inst.axis, "pca"


def _axis_3d(det: Detection, depth_m: np.ndarray, camera: Camera, z: float, half_len_px: float,
             gate_m: float, cfg: DetectConfig) -> np.ndarray:
    """Camera-frame unit axis, signed to agree with the image axis."""
    inst, pixel, a2 = det.instance, det.pixel, det.axis_px
    how = cfg.axis3d
    if how == "auto":
        how = "centreline" if inst.length_px >= 1.2 * inst.width_px else "pca"
    a3 = None
    if det.axis_method == "pca" and how == "pca":
        a3 = pca_axis_3d(instance_points(depth_m, camera, inst, cfg.erode_px), gate_m=gate_m)
    elif det.axis_method == "pca" and how == "centreline":
        a3 = centreline_axis_3d(depth_m, camera, inst, a2)
    if a3 is None:  # Hough direction, "endpoints", or too little depth for a fit
        a3 = endpoint_axis_3d(depth_m, camera, inst, pixel, a2, half_len_px, z)
    ref = camera.deproject(pixel + a2, z) - det.point_camera
    return -a3 if a3 @ ref < 0 else a3


def _sizes(det: Detection, depth_m: np.ndarray, camera: Camera, z: float,
           cfg: DetectConfig) -> tuple[float, float]:
    """Set width_m (W), grasp_width_m (AB); return (length in a plane ∥ image, half length px).

    Round cross-section model: the silhouette lies half a width below the top surface. W is
    measured at the widest place with the depth seen there (the grasp pixel may be on the
    outline, where the surface already falls away).
    """
    inst, pixel, a2 = det.instance, det.pixel, det.axis_px
    perp = np.array([-a2[1], a2[0]])
    z_w = window_depth(depth_m, inst, inst.widest, cfg.window_half, cfg.min_valid_depth,
                       cfg.max_window_half)[0]
    z_w = z_w if np.isfinite(z_w) else z
    half_w = inst.width_px / 2
    wa, wb = inst.widest - half_w * perp, inst.widest + half_w * perp
    # The chord ⟂ axis through the widest place is W itself where the inscribed disc is too
    # small for it (a compact, lemon-shaped outline curves faster than a circle of radius W/2).
    chord = cross_section(inst, inst.widest, a2)
    if chord is not None and np.linalg.norm(chord[1] - chord[0]) > inst.width_px:
        wa, wb = chord
    det.width_m = metric_width(camera, wa, wb, z_w)
    det.section_px = cross_section(inst, pixel, a2)
    if det.section_px is not None:
        det.grasp_width_m = metric_width(camera, det.section_px[0], det.section_px[1], z)
    s = (inst.contour - inst.centroid) @ a2
    ends = (inst.centroid + (s.min() - 0.5) * a2, inst.centroid + (s.max() + 0.5) * a2)
    return metric_length(camera, ends[0], ends[1], z_w + det.width_m / 2), 0.5 * float(s.max() - s.min())


def _measure(det: Detection, depth_m: np.ndarray, camera: Camera, gray: np.ndarray | None,
             axis: str, cfg: DetectConfig) -> None:
    """Fill the 3D fields of an instance's detection, or set ``reason``."""
    inst, pixel = det.instance, det.pixel
    if det.method == "centroid" and not inst.contains(pixel):
        det.reason = ("centroid lies outside the mask (bent tuber); "
                      "use method 'nearest-contour' or 'auto'")
        return
    det.depth_valid_fraction = valid_fraction(depth_m, inst)
    # On the outline the surface falls away steeply: a wide window would lift the point
    # toward the tuber's top, so the nearest-contour pixel gets a small one.
    on_outline = det.method == "nearest-contour"
    z, n, _ = window_depth(depth_m, inst, pixel, cfg.contour_window_half if on_outline else cfg.window_half,
                           3 if on_outline else cfg.min_valid_depth, cfg.max_window_half)
    if not np.isfinite(z):
        det.reason = (f"no valid depth at the grasp pixel ({100 * det.depth_valid_fraction:.0f}% of "
                      f"the object's pixels have depth)")
        return
    det.axis_px, det.axis_method = _axis_2d(inst, axis, gray, cfg)
    D = det.point_camera = camera.deproject(pixel, z)
    length_plane, half_len_px = _sizes(det, depth_m, camera, z, cfg)
    a3 = det.axis_camera = _axis_3d(det, depth_m, camera, z, half_len_px,
                                    0.5 * length_plane + det.width_m, cfg)
    # length_plane reconstructs the tuber as if it lay parallel to the image plane; a segment
    # along a3 seen from D projects (to first order) onto that plane as a3 − a3_z·D/D_z.
    shrink = float(np.hypot(a3[0] - a3[2] * D[0] / D[2], a3[1] - a3[2] * D[1] / D[2]))
    det.length_m = length_plane / max(shrink, 0.5)
    det.shape_class = ("unclassified" if inst.touches_border
                       else classify_shape(det.length_m, det.width_m))
    # Score: mask confidence × depth coverage, halved for tubers cut by the image border.
    det.score = float(inst.mean_confidence * (0.5 + 0.5 * det.depth_valid_fraction)
                      * (cfg.border_penalty if inst.touches_border else 1.0))
    if camera.has_extrinsics:
        det.point_base = camera.to_base(D)
        det.axis_base = camera.dir_to_base(a3)
        point, axis, frame, origin = det.point_base, det.axis_base, "base", camera.origin_base
    else:  # no T_base_camera: the grasp stays in the optical frame, the camera at its origin
        point, axis, frame, origin = D, a3, "camera", np.zeros(3)
    det.grasp = Grasp(
        point=point, axis=axis, width=det.grasp_width_m, frame=frame,
        shape_class=det.shape_class, score=det.score, length=det.length_m,
        camera_origin=origin, pixel=(float(pixel[0]), float(pixel[1])),
        meta={"instance": inst.id, "method": det.method, "axis": det.axis_method,
              "centroid_outside": inst.centroid_outside, "touches_border": inst.touches_border,
              "width_max_m": det.width_m, "depth_samples": n})


def detect(rgb: np.ndarray, depth: np.ndarray, camera: Camera, mask: np.ndarray | None = None,
           method: str = "centroid", axis: str = "pca", *, instances: np.ndarray | None = None,
           config: DetectConfig | None = None) -> DetectionResult:
    """Detect grasps with per-instance details and rejected instances.

    Args:
        rgb: H×W×3 uint8 colour image (RGB order).
        depth: H×W depth aligned to ``rgb``: integer raw units (× camera.depth_scale) or float
            metres; 0 / NaN are holes.
        camera: intrinsics, depth range and T_base_camera (without it, results and grasps are
            camera-frame only); its size must match the images.
        mask: binary (0/1, 0/255, bool) or probability mask; None runs the saliency model.
        method: grasp pixel — "centroid" (seed 000; rejected if it falls off a bent tuber),
            "nearest-contour" (seed 001), "auto" (centroid, or the nearest contour point
            when the centroid is off the mask), "thickest" (the centre of the largest disc
            inside the outline: the thickest cross-section, on the body of a bent tuber too) or
            "centroid-thickest" (centroid, or the thickest cross-section when the centroid is
            off the mask).
        axis: "pca" (seed 000) or "hough" (seed 001, longest Canny + HoughLinesP segment).
        instances: instead of a mask, a label image (0 = background, k = instance k; ids kept,
            no splitting), e.g. ground-truth instance masks.
    """
    cfg = config or DetectConfig()
    if method not in METHODS:
        raise InputError(f"unknown grasp method {method!r}; choose one of {', '.join(METHODS)}")
    if axis not in AXES:
        raise InputError(f"unknown axis method {axis!r}; choose one of {', '.join(AXES)}")
    if cfg.centroid not in ("moments", "contour-mean"):
        raise InputError(f"unknown centroid {cfg.centroid!r}; choose 'moments' or 'contour-mean'")
    if cfg.axis3d not in AXES_3D:
        raise InputError(f"unknown 3D axis method {cfg.axis3d!r}; choose one of {', '.join(AXES_3D)}")
    rgb, depth = _check_inputs(rgb, depth, camera, mask, instances)
    depth_m = depth_to_metres(depth, camera)
    if instances is not None:
        insts = instances_from_labels(instances, cfg.min_area)
    else:
        mask = _segment(rgb) if mask is None else np.asarray(mask)
        if mask.ndim == 3:  # e.g. a mask PNG saved as RGB
            mask = mask[..., 0]
        keep_whole = None
        if cfg.depth_cut_m > 0:
            binary = binarize(mask, cfg.threshold)
            cut = cut_at_depth_steps(binary, depth_m, cfg.depth_cut_m)
            # Pieces the depth already separated are not split again in 2D: the cut leaves a
            # notch in their outline that would look like a neck.
            keep_whole = cv2.dilate(binary - cut, np.ones((3, 3), np.uint8)) > 0
            # keep a probability mask's confidences, zeroed on the cuts
            mask = np.where(cut > 0, mask, 0) if np.issubdtype(mask.dtype, np.floating) else cut
        insts = analyze_mask(mask, cfg.threshold, cfg.min_area, cfg.split, keep_whole)
    gray = None
    if axis == "hough" and cfg.hough_source == "image":
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    accepted, rejected = [], []
    for inst in insts:
        pixel, used = _grasp_pixel(inst, method, cfg.centroid)
        det = Detection(instance=inst, pixel=pixel, method=used)
        _measure(det, depth_m, camera, gray, axis, cfg)
        if det.reason and det.reason.startswith("no valid depth"):
            near, far = out_of_range_fractions(depth, camera, inst)
            if far > 0:
                det.reason += (f"; {100 * far:.0f}% of its pixels lie beyond the camera's depth_max "
                               f"{camera.depth_max:g} m (saturated?)")
            if near > 0:
                det.reason += (f"; {100 * near:.0f}% of its pixels are nearer than the camera's "
                               f"depth_min {camera.depth_min:g} m")
        (rejected if det.reason else accepted).append(det)
    accepted.sort(key=lambda d: -d.score)
    return DetectionResult(accepted, rejected, rgb.shape[:2], camera)


def detect_grasps(rgb: np.ndarray, depth: np.ndarray, camera: Camera, mask: np.ndarray | None = None,
                  method: str = "centroid", axis: str = "pca", **kwargs: Any) -> list[Grasp]:
    """Grasps in the robot base frame (the camera frame when the camera has no T_base_camera),
    best score first (see :func:`detect` for the arguments)."""
    return detect(rgb, depth, camera, mask, method, axis, **kwargs).grasps
