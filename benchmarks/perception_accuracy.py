"""Grasp accuracy of perception.detect on generated RGB-D scenes with ground truth.

Runs ``detect`` on each scene with the ground-truth masks (the instance PNG by default, or the
binary saliency mask, which exercises the splitting of touching tubers) and compares with the
scene's gt/*.json:

- 3D grasp-point error: |point_camera − GT point_camera| (for the nearest-contour pixel on a bent
  tuber: GT point_nearest_camera), mm;
- axis error: angle between axis_camera and the GT chord axis, up to sign, degrees, on fully
  visible elongated tubers ("n ax": GT L/W ≥ 1.2; a cut or occluded tuber's visible part has
  another axis, and a compact near-round one has none);
- shape class correct on fully visible tubers.

Printed per shape class and per soil type. Targets (issue 3): median point error ≤ 3 mm,
median axis error ≤ 3°, class correct ≥ 95 %.

    python benchmarks/perception_accuracy.py --generate 100 --seed 7      # scenes into /tmp
    python benchmarks/perception_accuracy.py --scenes DIR [--masks binary] [--method auto]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
from benchinfo import machine_line  # noqa: E402  (benchmarks/ is on sys.path)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from perception.camera import Camera  # noqa: E402
from perception.detect import DetectConfig, detect  # noqa: E402
from perception.geometry import SplitConfig  # noqa: E402


def load(scene_dir: Path, stem: str):
    rgb = cv2.cvtColor(cv2.imread(str(scene_dir / "rgb" / f"{stem}.png")), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(scene_dir / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
    inst = cv2.imread(str(scene_dir / "instance" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(scene_dir / "mask" / f"{stem}.png"), cv2.IMREAD_GRAYSCALE)
    cam = Camera.from_yaml(scene_dir / "camera" / f"{stem}.yaml")
    gt = json.loads((scene_dir / "gt" / f"{stem}.json").read_text())
    return rgb, depth, inst, mask, cam, gt


def _angle_deg(a, b) -> float:
    c = abs(float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(min(c, 1.0))))


def evaluate(scene_dir: Path, stems: list[str], masks: str = "instance", method: str = "centroid",
             axis: str = "pca", config: DetectConfig | None = None) -> list[dict]:
    """One record per GT tuber with a visible pixel: matched detection's errors (or a miss)."""
    records = []
    for stem in stems:
        rgb, depth, inst, mask, cam, gt = load(scene_dir, stem)
        if masks == "instance":
            res = detect(rgb, depth, cam, method=method, axis=axis, instances=inst, config=config)
        else:
            res = detect(rgb, depth, cam, mask, method=method, axis=axis, config=config)
        # Match each detection to the GT tuber owning most of its pixels.
        owner, claims = {}, defaultdict(int)
        for d in res.detections + res.rejected:
            x, y, w, h = d.instance.bbox
            ids = inst[y:y + h, x:x + w][d.instance.roi_raw > 0]
            ids = ids[ids > 0]
            if ids.size:
                k = int(np.bincount(ids).argmax())
                claims[k] += 1
                if k not in owner or d.instance.area_px > owner[k].instance.area_px:
                    owner[k] = d
        for t in gt["tubers"]:
            if t.get("pixel") is None:
                continue
            d = owner.get(t["id"])
            rec = {"stem": stem, "id": t["id"], "soil": gt["soil"], "class": t["shape_class"],
                   # a compact tuber (L/W < 1.2, round in view) has no meaningful axis
                   "elongated": t["length_m"] >= 1.2 * t["width_m"],
                   "fully_visible": bool(t["fully_visible"]), "centroid_outside": bool(t["centroid_outside"]),
                   "detected": d is not None and d.reason is None,
                   "extra_pieces": max(claims.get(t["id"], 0) - 1, 0),
                   "reason": None if d is None else d.reason}
            if rec["detected"]:
                use_nearest = d.method == "nearest-contour" and t.get("point_nearest_camera") is not None
                p_gt = np.asarray(t["point_nearest_camera"] if use_nearest else t["point_camera"])
                if d.method == "nearest-contour" and not use_nearest:
                    p_gt = None  # GT gives the nearest-contour point only for bent tubers
                rec.update(
                    point_err_mm=None if p_gt is None else float(np.linalg.norm(d.point_camera - p_gt) * 1e3),
                    pixel_err=float(np.linalg.norm(
                        d.pixel - np.asarray(t["nearest_contour_pixel"] if use_nearest else t["pixel"]))),
                    axis_err_deg=_angle_deg(d.axis_camera, t["axis_camera"]),
                    length_err_mm=(d.length_m - t["length_m"]) * 1e3, width_err_mm=(d.width_m - t["width_m"]) * 1e3,
                    class_ok=d.shape_class == t["shape_class"], pred_class=d.shape_class)
            records.append(rec)
    return records


def summarize(records: list[dict], key) -> list[dict]:
    """Rows of median/p90 errors and class accuracy grouped by ``key(record)``."""
    groups = defaultdict(list)
    for r in records:
        groups[key(r)].append(r)
        groups["all"].append(r)
    rows = []
    for name in sorted(groups, key=lambda g: (g == "all", str(g))):
        rs = groups[name]
        det = [r for r in rs if r["detected"]]
        pe = [r["point_err_mm"] for r in det if r.get("point_err_mm") is not None]
        fv = [r for r in det if r["fully_visible"]]
        ae = [r["axis_err_deg"] for r in fv if r["elongated"]]
        rows.append({"group": str(name), "n": len(rs), "detected": len(det),
                     "split": sum(r["extra_pieces"] for r in rs),
                     "point_med": float(np.median(pe)) if pe else float("nan"),
                     "point_p90": float(np.percentile(pe, 90)) if pe else float("nan"),
                     "n_fv": len(fv), "n_axis": len(ae),
                     "axis_med": float(np.median(ae)) if ae else float("nan"),
                     "axis_p90": float(np.percentile(ae, 90)) if ae else float("nan"),
                     "len_med": float(np.median([abs(r["length_err_mm"]) for r in fv])) if fv else float("nan"),
                     "wid_med": float(np.median([abs(r["width_err_mm"]) for r in fv])) if fv else float("nan"),
                     "class_acc": float(np.mean([r["class_ok"] for r in fv])) if fv else float("nan")})
    return rows


def print_table(title: str, rows: list[dict]) -> None:
    print(f"\n{title}")
    print(f"{'group':<14}{'n':>5}{'det':>5}{'+pcs':>5}{'pt med mm':>11}{'pt p90':>8}{'n fv':>6}{'n ax':>6}"
          f"{'axis med°':>10}{'axis p90':>9}{'|dL| mm':>9}{'|dW| mm':>9}{'class ok':>9}")
    for r in rows:
        print(f"{r['group']:<14}{r['n']:>5}{r['detected']:>5}{r['split']:>5}{r['point_med']:>11.2f}{r['point_p90']:>8.2f}"
              f"{r['n_fv']:>6}{r['n_axis']:>6}{r['axis_med']:>10.2f}{r['axis_p90']:>9.2f}{r['len_med']:>9.1f}"
              f"{r['wid_med']:>9.1f}{100 * r['class_acc']:>8.1f}%")


def machine() -> str:
    return machine_line(f"OpenCV {cv2.__version__}")


def main(argv: list[str] | None = None) -> int:
    from perception.detect import METHODS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=Path, help="existing scene folder (index.json)")
    ap.add_argument("--generate", type=int, default=0, help="generate this many scenes into a temp dir")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--masks", choices=("instance", "binary"), default="instance")
    ap.add_argument("--method", default="centroid", choices=METHODS)
    ap.add_argument("--axis", default="pca", choices=("pca", "hough"))
    ap.add_argument("--axis3d", default="auto", choices=("auto", "centreline", "pca", "endpoints"))
    ap.add_argument("--no-split2d", action="store_true", help="disable the 2D (distance transform) split")
    ap.add_argument("--depth-cut", type=float, default=0.008, help="DetectConfig.depth_cut_m (0 = off)")
    ap.add_argument("--json", type=Path, help="also write the per-tuber records here")
    args = ap.parse_args(argv)
    if args.scenes is None and not args.generate:
        ap.error("give --scenes DIR or --generate N")
    tmp = None
    if args.scenes is None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        from perception.scenes import generate_dataset

        tmp = tempfile.TemporaryDirectory(prefix="sp_scenes_")
        args.scenes = Path(tmp.name)
        t0 = time.perf_counter()
        generate_dataset(args.scenes, args.generate, seed=args.seed, progress=False)
        print(f"generated {args.generate} scenes (seed {args.seed}) in {time.perf_counter() - t0:.0f} s")
    stems = json.loads((args.scenes / "index.json").read_text())["stems"]
    t0 = time.perf_counter()
    cfg = DetectConfig(axis3d=args.axis3d, depth_cut_m=args.depth_cut,
                       split=SplitConfig(enabled=not args.no_split2d))
    recs = evaluate(args.scenes, stems, args.masks, args.method, args.axis, cfg)
    dt = time.perf_counter() - t0
    print(f"machine: {machine()}")
    print(f"{len(stems)} scenes from {args.scenes}, masks={args.masks}, method={args.method}, axis={args.axis}, "
          f"axis3d={args.axis3d}, depth_cut={args.depth_cut}, split2d={not args.no_split2d}; "
          f"detect {1e3 * dt / len(stems):.1f} ms/scene")
    print("columns: n GT tubers with a visible pixel, det detected, +pcs extra pieces (a tuber split in several),\n"
          "pt 3D grasp-point error, n fv fully visible, "
          "n ax fully visible and elongated (axis error), |dL| |dW| median abs length/width error (fv), class ok (fv)")
    print_table("per shape class (GT class)", summarize(recs, lambda r: r["class"]))
    print_table("per soil type", summarize(recs, lambda r: r["soil"]))
    missed = [r for r in recs if not r["detected"]]
    reasons = defaultdict(int)
    for r in missed:
        reasons[r["reason"] or "not found"] += 1
    if reasons:
        print("\nnot detected:", dict(reasons))
    if args.json:
        from sp_motion.fileio import atomic_write

        atomic_write(args.json, json.dumps(recs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
