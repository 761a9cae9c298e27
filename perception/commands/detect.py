"""`sp-motion detect`: grasps from an RGB-D image pair and a camera YAML, written as JSON."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from perception.errors import ImageError
from sp_motion.errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    from perception.detect import METHODS

    p.add_argument("--rgb", required=True, type=Path, help="colour image (PNG/JPEG)")
    p.add_argument("--depth", required=True, type=Path,
                   help="aligned depth: 16-bit PNG (units of the camera's depth_scale) or .npy metres")
    p.add_argument("--camera", required=True, type=Path, help="camera YAML (perception.Camera)")
    p.add_argument("--mask", type=Path, help="binary/probability mask PNG (default: the segmentation model)")
    p.add_argument("--instances", type=Path, help="instance label PNG (uint16 ids) instead of --mask")
    p.add_argument("--method", choices=METHODS, default="centroid",
                   help="grasp pixel: moments centroid (seed 000), contour point nearest the centroid "
                        "(seed 001), auto (centroid unless it falls off the tuber) or thickest (centre "
                        "of the thickest cross-section)")
    p.add_argument("--axis", choices=("pca", "hough"), default="pca",
                   help="main axis: PCA (seed 000) or Canny + Hough longest line (seed 001)")
    p.add_argument("--threshold", type=_fraction, default=0.5, help="mask threshold in [0, 1] (default 0.5)")
    p.add_argument("--min-area", type=int, default=200, help="drop instances under this many pixels")
    p.add_argument("--out", required=True, type=Path, help="output grasps.json")


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= v <= 1.0:  # also NaN
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return v


def read_image(path: Path, what: str, flags: int) -> np.ndarray:
    """The image (as cv2.imread) with one clear ImageError naming the file when it is missing,
    empty, truncated or not an image; OpenCV's codecs print nothing (perception.imageio)."""
    from perception.imageio import read_image as _read

    return _read(path, what, flags)


def read_depth(path: Path) -> np.ndarray:
    """Depth from a 16-bit PNG (raw units) or a .npy (float metres or integer raw units)."""
    import io

    import cv2

    if path.suffix.lower() == ".npy":
        from perception.imageio import read_bytes

        data = read_bytes(path, "depth")
        try:
            d = np.load(io.BytesIO(data), allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise ImageError(f"cannot read depth {path}: not a valid .npy array "
                             f"({' '.join(str(exc).split())[:200]})") from None
        if not isinstance(d, np.ndarray):  # an .npz archive named .npy
            raise ImageError(f"cannot read depth {path}: an .npz archive, not one .npy array")
    else:
        d = read_image(path, "depth", cv2.IMREAD_UNCHANGED)
    if d.ndim != 2:
        raise ImageError(f"depth '{path}' must be single-channel, got shape {d.shape}")
    if d.dtype == np.uint8:
        raise ImageError(f"depth '{path}' is 8-bit; expected a 16-bit PNG or a float .npy")
    return d


def read_mask(path: Path) -> np.ndarray:
    """Mask PNG at its own bit depth (colour ones turned grey); binarize decides 0/1 vs 0/255.

    Not IMREAD_GRAYSCALE: it shifts a 16-bit image to 8 bits, so a 0/1 16-bit mask became empty.
    """
    import cv2

    m = read_image(path, "mask", cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        m = cv2.cvtColor(m, cv2.COLOR_BGRA2GRAY if m.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return m


def run(args: argparse.Namespace) -> int:
    import cv2

    from perception.camera import Camera
    from perception.detect import DetectConfig, detect

    camera = Camera.from_yaml(args.camera)
    rgb = cv2.cvtColor(read_image(args.rgb, "RGB", cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    depth = read_depth(args.depth)
    mask = None if args.mask is None else read_mask(args.mask)
    inst = None if args.instances is None else read_image(args.instances, "instance", cv2.IMREAD_UNCHANGED)
    cfg = DetectConfig(threshold=args.threshold, min_area=args.min_area)
    result = detect(rgb, depth, camera, mask, method=args.method, axis=args.axis, instances=inst,
                    config=cfg)
    if not camera.has_extrinsics:
        import sys

        print(f"warning: camera {args.camera} has no T_base_camera: grasps are camera-frame only "
              "(point_base is null); add the camera's extrinsics to plan picks from them",
              file=sys.stderr)
    from sp_motion.errors import OutputError

    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        result.write_json(args.out)  # atomic: a failed write keeps the previous file
    except OutputError as exc:  # names the file: a directory, a parent that is a file, disk full
        raise OutputError(f"cannot write --out {exc}") from exc
    except OSError as exc:  # from mkdir: a parent that is a file, no permission
        raise InputError(f"cannot write --out '{args.out}': {exc.strerror or exc}") from exc
    print(f"{len(result.detections)} grasp(s), {len(result.rejected)} rejected -> {args.out}")
    return 0
