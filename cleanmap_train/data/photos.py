"""Degraded variants of real road photos with lane masks (``cleanmap data degrade``; SPEC
section 6: the paper mixes real photos with synthetic images of rare conditions).

Lane annotations of public sets (TuSimple, CULane) mark the lane *curves*, through the gaps
between dashes, not the paint. :func:`paint_mask` keeps the pixels of the annotated band that
are actually paint: bright and thin (a white top-hat of the CIELAB lightness plus yellowness
along image rows, above ``PAINT_THRESHOLD``), in components of at least ``MIN_PAINT_PIXELS``.
The operators and the visibility label then work on that paint mask, as on synthetic scenes.
The photo itself is taken as free of degradation: only what the operators add is labelled.
For dusk and night conditions the photo is first relit (:func:`relight`), as the renderer
lights a synthetic scene, before the operators run.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import datasets
import numpy as np
from PIL import Image, UnidentifiedImageError

from .conditions import check_conditions, condition_cycle, sample_plan
from .describe import describe_conditions
from .frame import Frame, to_float, to_uint8
from .scenes import AMBIENT
from .schema import empty_row
from .synth import apply_plan, check_seed, encode_png, image_rng, rows_to_dataset

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
#: Top-hat response (L* units, + half the yellowness b*) above which a band pixel is paint.
PAINT_THRESHOLD = 20.0
#: Paint components smaller than this many pixels are dropped (texture speckle).
MIN_PAINT_PIXELS = 20
#: A "lane mask" marking more than this fraction of the image is rejected (not a lane mask).
MAX_MASK_FRACTION = 0.25
#: After resizing, a pixel is paint when at least this fraction of it was paint.
RESIZED_PAINT_COVERAGE = 0.3


class PhotoError(ValueError):
    """A photo or mask cannot be used; the message names the file."""


@dataclass(frozen=True)
class PhotoPair:
    image: Path
    mask: Path


def pair_images_and_masks(images_dir: str | Path, masks_dir: str | Path) -> list[PhotoPair]:
    """Pair every image of ``images_dir`` with the mask of the same file stem in ``masks_dir``.

    Raises :class:`PhotoError` for a missing folder, no images, or an image without a mask.
    """
    images_dir, masks_dir = Path(images_dir), Path(masks_dir)
    for d in (images_dir, masks_dir):
        if not d.is_dir():
            raise PhotoError(f"{d}: no such directory")
    images = sorted(p for p in images_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not images:
        raise PhotoError(f"{images_dir}: no images ({', '.join(IMAGE_SUFFIXES)})")
    masks = {p.stem: p for p in masks_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
    missing = [p.name for p in images if p.stem not in masks]
    if missing:
        raise PhotoError(f"{masks_dir}: no mask for image(s) {', '.join(missing)} (pairs are matched by file stem)")
    return [PhotoPair(p, masks[p.stem]) for p in images]


def _read(path: Path, mode: str) -> np.ndarray:
    try:
        with Image.open(path) as im:
            return np.array(im.convert(mode))
    except (UnidentifiedImageError, OSError) as e:
        raise PhotoError(f"{path}: cannot read the image ({e})") from None


def paint_mask(image: np.ndarray, lane_mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the paint pixels inside (a slightly widened) annotated lane band."""
    h, w = lane_mask.shape
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2Lab)
    band_k = int(round(0.015 * w)) | 1
    band = cv2.dilate(lane_mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (band_k, band_k))) > 0
    row_kernel = np.ones((1, int(round(0.035 * w)) | 1), np.uint8)  # wider than paint, narrower than vehicles
    light = cv2.morphologyEx(lab[..., 0], cv2.MORPH_TOPHAT, row_kernel).astype(np.float32) * (100.0 / 255.0)
    yellow = cv2.morphologyEx(lab[..., 2], cv2.MORPH_TOPHAT, row_kernel).astype(np.float32)
    paint = band & (light + 0.5 * yellow > PAINT_THRESHOLD)
    paint = cv2.morphologyEx(paint.astype(np.uint8), cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(paint, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= MIN_PAINT_PIXELS
    return keep[labels]


def load_photo(pair: PhotoPair, image_size: int | None = None) -> Frame:
    """Read a photo and its lane mask (any non-zero pixel is lane) -> Frame with the paint mask.

    The paint mask is found at the photo's resolution; ``image_size`` then resizes the photo
    and the paint mask to a square of that side (the model's input shape).
    """
    image = _read(pair.image, "RGB")
    mask = _read(pair.mask, "L") > 0
    if mask.shape != image.shape[:2]:
        raise PhotoError(f"{pair.mask}: mask size {mask.shape[::-1]} differs from {pair.image.name} "
                         f"{image.shape[1::-1]}")
    if not mask.any():
        raise PhotoError(f"{pair.mask}: the lane mask is empty")
    if mask.mean() > MAX_MASK_FRACTION:
        raise PhotoError(f"{pair.mask}: marks {100 * mask.mean():.0f}% of the image as lane; "
                         "a lane mask should be non-zero only on the lane lines")
    paint = paint_mask(image, mask)  # at the photo's own resolution, where thin paint is resolved
    if paint.sum() < MIN_PAINT_PIXELS:
        raise PhotoError(f"{pair.image}: no lane paint found inside the mask {pair.mask.name}")
    if image_size is not None:
        image = cv2.resize(image, (image_size, image_size), interpolation=cv2.INTER_AREA)
        cover = cv2.resize(paint.astype(np.float32), (image_size, image_size), interpolation=cv2.INTER_AREA)
        paint = cover >= RESIZED_PAINT_COVERAGE
        if not paint.any():
            raise PhotoError(f"{pair.image}: the lane paint vanishes at {image_size}x{image_size}; use a larger size")
    return Frame(image=image, lane_mask=paint)


def relight(frame: Frame, lighting: str) -> Frame:
    """Give a daytime photo the scene lighting of a condition, as the renderer does for synthetic
    scenes: the ground times :data:`~.scenes.AMBIENT` and, at dusk and night, a darker sky.
    Not a labelled degradation (the night/darkness operators add that on top)."""
    if lighting not in AMBIENT:
        raise ValueError(f"lighting must be one of {tuple(AMBIENT)}, got {lighting!r}")
    if lighting == "day":
        return frame
    img = to_float(frame.image) * np.array(AMBIENT[lighting], np.float32)
    sky_gain = {"overcast": 1.0, "dusk": 0.7, "night": 0.2}[lighting]
    horizon = int(np.ceil(frame.horizon_row()))
    img[:horizon] *= sky_gain
    return frame.with_image(to_uint8(img))


def degrade_photos(pairs: Sequence[PhotoPair], n_per_image: int, seed: int,
                   conditions: Sequence[str] | None = None, image_size: int | None = None) -> datasets.Dataset:
    """``n_per_image`` degraded, labelled variants of every photo (rows follow FEATURES).

    Variant ``k`` of photo ``j`` is image index ``j * n_per_image + k``: its condition follows
    :func:`~.conditions.condition_cycle`, its plan :func:`~.conditions.sample_plan`, and its
    generators are seeded from (seed, index), so the same seed gives the same bytes.
    """
    if isinstance(n_per_image, bool) or not isinstance(n_per_image, int) or n_per_image < 1:
        raise ValueError(f"n_per_image must be a positive integer, got {n_per_image!r}")
    cycle = condition_cycle(check_conditions(conditions))
    seed = check_seed(seed)
    rows = []
    for j, pair in enumerate(pairs):
        base = load_photo(pair, image_size)
        for k in range(n_per_image):
            index = j * n_per_image + k
            plan = sample_plan(cycle[index % len(cycle)], image_rng(seed, index, 1))
            frame, labels = apply_plan(relight(base, plan.lighting), plan, seed, index)
            row = empty_row()
            row.update(labels)
            row.update(id=f"{pair.image.stem}-s{seed}-{k:03d}", image={"bytes": encode_png(frame.image), "path": None},
                       description=describe_conditions("A road photo", plan.condition, labels,
                                                       illumination_mode=frame.info.get("illumination_mode")),
                       condition=plan.condition, source=f"degraded:{pair.image.name}")
            rows.append(row)
    return rows_to_dataset(rows)
