"""Saliency training data: (RGB image, binary mask) pairs from three folder layouts.

* generated scene folders (``DIR/rgb/STEM.png`` + ``DIR/mask/STEM.png``, see perception.scenes),
* generic image / mask folders matched by file stem (``DIR/images`` + ``DIR/masks`` or any two
  folders given explicitly),
* Labelme JSON folders (``shapes`` polygons / rectangles -> filled mask with ``cv2.fillPoly``;
  the image is ``imagePath`` next to the JSON, or the embedded ``imageData``).

Augmentation follows seed 000 §4.2: resize to ``resize``² (256), random crop ``size``² (224),
random horizontal and vertical flips (the camera looks straight down, so both are valid);
evaluation resizes to ``size``² directly. Images are normalised with the ImageNet mean/std.
Arrays are HxWx3 uint8 RGB and HxW float32 masks in {0, 1} (soft at resized edges).
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from perception.errors import ImageError
from sp_motion.errors import InputError

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_IMAGE_DIRS = ("rgb", "images", "image", "imgs", "img")
_MASK_DIRS = ("mask", "masks", "gt", "labels")


@dataclass(frozen=True)
class Sample:
    """One training pair: an image file and a mask source (PNG path or Labelme JSON path)."""

    stem: str
    image: Path
    mask: Path


def read_rgb(path: str | Path) -> np.ndarray:
    """Read an image file as HxWx3 uint8 RGB (one ImageError line naming it when it is not one)."""
    from perception.imageio import read_image

    return cv2.cvtColor(read_image(path, "RGB", cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def read_mask(path: str | Path) -> np.ndarray:
    """Read a mask PNG (any bit depth) as HxW float32 in {0, 1} (``> 127`` or ``> 0`` for 0/1 masks)."""
    from perception.imageio import read_image

    m = read_image(path, "mask", cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        m = m[..., 0]
    thr = 0 if m.max() <= 1 else (127 if m.dtype == np.uint8 else m.max() / 2)
    return (m > thr).astype(np.float32)


def _files_by_stem(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in IMAGE_EXTS}


def folder_samples(image_dir: str | Path, mask_dir: str | Path) -> list[Sample]:
    """Pairs from two folders matched by file stem; unmatched files are ignored, none is an error."""
    image_dir, mask_dir = Path(image_dir), Path(mask_dir)
    for d in (image_dir, mask_dir):
        if not d.is_dir():
            raise InputError(f"not a folder: {d}")
    images, masks = _files_by_stem(image_dir), _files_by_stem(mask_dir)
    stems = sorted(set(images) & set(masks))
    if not stems:
        raise InputError(f"no image/mask pairs with matching file stems in {image_dir} and {mask_dir}")
    return [Sample(s, images[s], masks[s]) for s in stems]


def labelme_samples(folder: str | Path) -> list[Sample]:
    """One sample per Labelme JSON file in ``folder`` (the image is resolved when loading)."""
    folder = Path(folder)
    files = sorted(folder.glob("*.json"))
    out = []
    from sp_motion.fileio import read_text

    for f in files:
        text = read_text(f, "Labelme JSON")  # InputError: unreadable, not UTF-8
        try:
            doc = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as exc:
            raise InputError(f"{f}: not a readable Labelme JSON ({exc})") from None
        if not isinstance(doc, dict) or "shapes" not in doc:
            continue
        out.append(Sample(f.stem, f, f))
    if not out:
        raise InputError(f"no Labelme JSON files (with 'shapes') in {folder}")
    return out


def labelme_mask(doc: dict, height: int, width: int, labels: set[str] | None = None) -> np.ndarray:
    """Filled HxW float32 mask of a Labelme document's polygons and rectangles; InputError
    for a malformed shape (not a mapping, points not finite [x, y] pixel pairs)."""
    mask = np.zeros((height, width), np.uint8)
    shapes = doc.get("shapes", [])
    if not isinstance(shapes, list):
        raise InputError(f"Labelme shapes must be a list, got {type(shapes).__name__}")
    for i, shape in enumerate(shapes):
        if not isinstance(shape, dict):
            raise InputError(f"Labelme shapes[{i}] must be an object, got {type(shape).__name__}")
        if labels is not None and shape.get("label") not in labels:
            continue
        try:
            pts = np.asarray(shape.get("points", []), np.float64)
        except (TypeError, ValueError, OverflowError):
            raise InputError(f"Labelme shapes[{i}].points must be [x, y] pixel pairs") from None
        if len(pts) and (pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.abs(pts) < 1e6)):
            raise InputError(f"Labelme shapes[{i}].points must be finite [x, y] pixel pairs")
        kind = shape.get("shape_type") or "polygon"
        if kind == "rectangle" and len(pts) == 2:
            (x0, y0), (x1, y1) = pts
            pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        elif kind != "polygon":
            continue  # points, lines, circles carry no area we can use as saliency
        if len(pts) < 3:
            continue
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32).reshape(-1, 1, 2)], 1)
    return mask.astype(np.float32)


def load_labelme(path: str | Path, labels: set[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(RGB uint8, mask float32) of one Labelme JSON file."""
    from perception.imageio import decode_image
    from sp_motion.fileio import read_text

    path = Path(path)
    try:
        doc = json.loads(read_text(path, "Labelme JSON"))
    except (json.JSONDecodeError, RecursionError) as exc:
        raise InputError(f"{path}: not a readable Labelme JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: a Labelme JSON must be an object")
    img = None
    if doc.get("imagePath"):
        candidate = path.parent / str(doc["imagePath"])
        if candidate.exists():
            img = read_rgb(candidate)
    if img is None and doc.get("imageData"):
        try:
            data = base64.b64decode(doc["imageData"])
        except (TypeError, ValueError) as exc:
            raise ImageError(f"{path}: imageData is not base64 ({exc})") from None
        bgr = decode_image(data, cv2.IMREAD_COLOR, f"{path}: embedded imageData")
        img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if img is None:
        raise ImageError(f"{path}: image {doc.get('imagePath')!r} not found and no imageData embedded")
    h, w = img.shape[:2]
    try:
        return img, labelme_mask(doc, h, w, labels)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def discover(root: str | Path, fmt: str = "auto") -> list[Sample]:
    """Samples of a dataset folder; ``fmt`` in {auto, scenes, folders, labelme}.

    ``auto``: ``rgb/`` + ``mask/`` -> scenes; an image folder (images/, img/, ...) + a mask
    folder (masks/, gt/, ...) -> folders; ``*.json`` files -> labelme.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"dataset folder not found: {root}")
    if fmt in ("auto", "scenes") and (root / "rgb").is_dir() and (root / "mask").is_dir():
        return folder_samples(root / "rgb", root / "mask")
    if fmt == "scenes":
        raise InputError(f"{root} is not a scene folder (needs rgb/ and mask/)")
    if fmt in ("auto", "folders"):
        img_dir = next((root / d for d in _IMAGE_DIRS if (root / d).is_dir()), None)
        mask_dir = next((root / d for d in _MASK_DIRS if (root / d).is_dir()), None)
        if img_dir is not None and mask_dir is not None:
            return folder_samples(img_dir, mask_dir)
        if fmt == "folders":
            raise InputError(f"{root} has no image folder ({'/'.join(_IMAGE_DIRS)}) "
                             f"and mask folder ({'/'.join(_MASK_DIRS)})")
    if fmt in ("auto", "labelme"):
        return labelme_samples(root)
    raise InputError(f"unknown dataset format {fmt!r} (auto, scenes, folders, labelme)")


def load_sample(sample: Sample, labels: set[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(RGB uint8 HxWx3, mask float32 HxW) of a sample; sizes must agree."""
    if sample.mask.suffix.lower() == ".json":
        return load_labelme(sample.mask, labels)
    img, mask = read_rgb(sample.image), read_mask(sample.mask)
    if img.shape[:2] != mask.shape:
        raise ImageError(f"{sample.mask}: mask size {mask.shape[::-1]} != image size {img.shape[1::-1]} "
                         f"({sample.image})")
    return img, mask


def normalize(rgb: np.ndarray) -> torch.Tensor:
    """HxWx3 uint8 RGB -> 3xHxW float32 tensor, ImageNet-normalised."""
    x = (rgb.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))


class SaliencyDataset(Dataset):
    """Image/mask pairs as ``(3xSxS normalised image, 1xSxS mask)`` tensors.

    ``train=True``: resize to ``resize``, random ``size`` crop, random h/v flips. ``train=False``:
    resize to ``size``. ``cache=True`` keeps the resized uint8 arrays in memory (decoding
    640×480 PNGs every epoch is a large share of CPU training time).
    """

    def __init__(self, samples: list[Sample], size: int = 224, resize: int = 256, train: bool = True,
                 hflip: bool = True, vflip: bool = True, cache: bool = True, labels: set[str] | None = None,
                 seed: int = 0):
        if not samples:
            raise InputError("empty dataset")
        if train and resize < size:
            raise InputError(f"resize ({resize}) must be >= crop size ({size})")
        self.samples = list(samples)
        self.size, self.resize, self.train = int(size), int(resize), bool(train)
        self.hflip, self.vflip, self.labels = hflip, vflip, labels
        self.cache = {} if cache else None
        self.rng = np.random.default_rng(seed)
        self.index_seed: int | None = None  # set by reseed_per_index

    def __len__(self) -> int:
        return len(self.samples)

    def reseed(self, seed: int) -> None:
        """Make this epoch's augmentation reproducible (the trainer calls it per epoch)."""
        self.rng = np.random.default_rng(seed)
        self.index_seed = None

    def reseed_per_index(self, seed: int) -> None:
        """Draw each item's crop and flips from ``(seed, index)`` instead of one running stream.

        The augmentation then no longer depends on the order items are fetched in, nor on
        which process fetches them: a data-parallel run sees the same crops as a
        single-process run over the same global batches.
        """
        self.index_seed = int(seed) % (1 << 63)

    def resized(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """The i-th pair resized to the working size (uint8 image, uint8 mask 0..255)."""
        if self.cache is not None and i in self.cache:
            return self.cache[i]
        img, mask = load_sample(self.samples[i], self.labels)
        s = self.resize if self.train else self.size
        img = cv2.resize(img, (s, s), interpolation=cv2.INTER_AREA if img.shape[0] > s else cv2.INTER_LINEAR)
        mask = cv2.resize((mask * 255).astype(np.uint8), (s, s), interpolation=cv2.INTER_LINEAR)
        if self.cache is not None:
            self.cache[i] = (img, mask)
        return img, mask

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        img, mask = self.resized(i)
        if self.train:
            s, r = self.size, self.resize
            rng = self.rng if self.index_seed is None else np.random.default_rng((self.index_seed, int(i)))
            y, x = rng.integers(0, r - s + 1, 2)
            img, mask = img[y:y + s, x:x + s], mask[y:y + s, x:x + s]
            if self.hflip and rng.random() < 0.5:
                img, mask = img[:, ::-1], mask[:, ::-1]
            if self.vflip and rng.random() < 0.5:
                img, mask = img[::-1], mask[::-1]
        m = torch.from_numpy(np.ascontiguousarray(mask, dtype=np.float32) / 255.0)[None]
        return normalize(img), m


def split(samples: list[Sample], val_fraction: float, seed: int = 0) -> tuple[list[Sample], list[Sample]]:
    """Deterministic random train/val split (at least one validation sample when possible)."""
    if not 0 <= val_fraction < 1:
        raise InputError(f"val_fraction must be in [0, 1), got {val_fraction}")
    idx = np.random.default_rng(seed).permutation(len(samples))
    n_val = int(round(len(samples) * val_fraction))
    if val_fraction > 0 and len(samples) > 1:
        n_val = max(1, n_val)
    val = [samples[i] for i in sorted(idx[:n_val])]
    train = [samples[i] for i in sorted(idx[n_val:])]
    return train, val
