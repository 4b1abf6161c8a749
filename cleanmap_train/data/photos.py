"""Degraded variants of real road photos with lane masks (``cleanmap data degrade``). The
CleanMAP paper (CVPR-W 2025) trains its scorer on real crowdsourced photos mixed with synthetic
images of rare conditions; this module makes the real half from public photos.

Two kinds of mask are read (:data:`MASK_KINDS`):

* ``lane``: lane annotations of public sets (TuSimple, CULane) mark the lane *curves*, through
  the gaps between dashes, not the paint. :func:`.paint.paint_mask` keeps the pixels of the
  annotated band that are actually paint (bright and thin).
* ``road``: a road-region mask (the vehicle's lane area, road surface, not paint; e.g. the
  Cracks-and-Potholes road masks). The paint lies inside the region and along its edges, so
  :func:`.paint.road_paint_mask` applies the same bright-and-thin test within the widened region.

The operators and the visibility label then work on that paint mask, as on synthetic scenes.
The photo itself is taken as free of degradation: only what the operators add is labelled.
For dusk and night conditions the photo is first relit (:func:`relight`), as the renderer
lights a synthetic scene, before the operators run. The fixed train / held-out split of the
repository's real photos is :mod:`.real_split`.

:func:`paint_removed_copies` gives each photo a counterfactual: the same pixels with the lane paint
inpainted from the road around it (:func:`.paint.remove_paint`), nothing else changed, its
visibility measured at the paint mask as every copy's is (near 0). Beside the photo's degraded
copies it is the pair that only the paint tells apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import datasets
import numpy as np

from ..factors import FACTOR_KEYS, VISIBILITY_KEY
from ..paths import PathOutsideRoot, refuse_links_out
from .conditions import DEFAULT_MIX, check_conditions, check_mix, condition_cycle, sample_plan
from .describe import describe_conditions
from .frame import Frame, to_float, to_uint8
from .images import load_image
from .paint import MIN_PAINT_PIXELS, paint_mask, remove_paint, road_paint_mask
from .scenes import AMBIENT
from .schema import empty_row
from .synth import apply_plan, check_seed, encode_png, image_rng, rows_to_dataset
from .visibility import measure_visibility

#: ``source`` of a degraded copy: this prefix and the photo's file name, so the copies of one
#: photo share it (the training monitor holds out whole photos by it, :mod:`cleanmap_train.train.samples`).
DEGRADED_SOURCE_PREFIX = "degraded:"
#: The random-stream purpose of the copies (:data:`cleanmap_train.streams.PURPOSES`): a copy never
#: draws the numbers of the synthetic image of the same index and seed.
COPY_STREAM = "real_photo_copy"

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
#: A "lane mask" marking more than this fraction of the image is rejected (not a lane mask).
MAX_MASK_FRACTION = 0.25
#: After resizing, a pixel is paint when at least this fraction of it was paint.
RESIZED_PAINT_COVERAGE = 0.3
#: What a mask marks: lane-line bands (``lane``) or the road region the paint lies in and along (``road``).
MASK_KINDS = ("lane", "road")
#: A road mask marking less than this fraction of the image is rejected (a lane mask, or empty).
MIN_ROAD_FRACTION = 0.02


class PhotoError(ValueError):
    """A photo or mask cannot be used; the message names the file."""


@dataclass(frozen=True)
class PhotoPair:
    """A photo and its mask; ``mask_kind`` says what the mask marks (one of :data:`MASK_KINDS`)."""

    image: Path
    mask: Path
    mask_kind: str = "lane"

    def __post_init__(self) -> None:
        if self.mask_kind not in MASK_KINDS:
            raise ValueError(f"{self.mask}: mask_kind must be one of {MASK_KINDS}, got {self.mask_kind!r}")


def pair_images_and_masks(images_dir: str | Path, masks_dir: str | Path,
                          mask_kind: str = "lane") -> list[PhotoPair]:
    """Pair every image of ``images_dir`` with the mask of the same file stem in ``masks_dir``.

    Raises :class:`PhotoError` for a missing folder, no images, an image without a mask, or a
    symbolic link that leads out of its folder.
    """
    if mask_kind not in MASK_KINDS:
        raise ValueError(f"mask_kind must be one of {MASK_KINDS}, got {mask_kind!r}")
    images_dir, masks_dir = Path(images_dir), Path(masks_dir)
    for d in (images_dir, masks_dir):
        if not d.is_dir():
            raise PhotoError(f"{d}: no such directory")
    images = sorted(p for p in images_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not images:
        raise PhotoError(f"{images_dir}: no images ({', '.join(IMAGE_SUFFIXES)})")
    masks = {p.stem: p for p in masks_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
    try:
        refuse_links_out(images_dir, images)
        refuse_links_out(masks_dir, masks.values(), what="mask")
    except PathOutsideRoot as e:
        raise PhotoError(f"{e} (a link out of the folder is not followed)") from None
    missing = [p.name for p in images if p.stem not in masks]
    if missing:
        raise PhotoError(f"{masks_dir}: no mask for image(s) {', '.join(missing)} (pairs are matched by file stem)")
    return [PhotoPair(p, masks[p.stem], mask_kind) for p in images]


def _read(path: Path, mode: str) -> np.ndarray:
    return np.array(load_image(path, mode=mode))


def read_mask(pair: PhotoPair, shape: tuple[int, int]) -> np.ndarray:
    """The (H, W) bool mask of ``pair`` (any non-zero pixel is marked), checked against the photo's
    ``shape`` and against what its kind should mark; errors name the mask file."""
    mask = _read(pair.mask, "L") > 0
    if mask.shape != tuple(shape):
        raise PhotoError(f"{pair.mask}: mask size {mask.shape[::-1]} differs from {pair.image.name} "
                         f"{tuple(shape)[::-1]}")
    if not mask.any():
        raise PhotoError(f"{pair.mask}: the {pair.mask_kind} mask is empty")
    if pair.mask_kind == "lane" and mask.mean() > MAX_MASK_FRACTION:
        raise PhotoError(f"{pair.mask}: marks {100 * mask.mean():.0f}% of the image as lane; "
                         "a lane mask should be non-zero only on the lane lines (a road-region mask is "
                         "mask_kind 'road')")
    if pair.mask_kind == "road" and mask.mean() < MIN_ROAD_FRACTION:
        raise PhotoError(f"{pair.mask}: marks only {100 * mask.mean():.1f}% of the image as road; a road mask "
                         f"should cover the road region (at least {100 * MIN_ROAD_FRACTION:.0f}%; lane-line "
                         "masks are mask_kind 'lane')")
    return mask


def photo_paint(pair: PhotoPair, image: np.ndarray) -> np.ndarray:
    """(H, W) bool: the paint of ``image`` (the pixels of ``pair.image``), found at its resolution
    with the method of the mask's kind; raises :class:`PhotoError` when there is none."""
    mask = read_mask(pair, image.shape[:2])
    paint = paint_mask(image, mask) if pair.mask_kind == "lane" else road_paint_mask(image, mask)
    if paint.sum() < MIN_PAINT_PIXELS:
        where = "inside the mask" if pair.mask_kind == "lane" else "inside or along the road region of"
        raise PhotoError(f"{pair.image}: no lane paint found {where} {pair.mask.name}")
    return paint


def load_photo(pair: PhotoPair, image_size: int | None = None) -> Frame:
    """Read a photo and its mask (any non-zero pixel is marked) -> Frame with the paint mask.

    The paint mask is found at the photo's resolution (:func:`photo_paint`); ``image_size`` then
    resizes the photo and the paint mask to a square of that side (the model's input shape).
    """
    image = _read(pair.image, "RGB")
    paint = photo_paint(pair, image)  # at the photo's own resolution, where thin paint is resolved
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
                   conditions: Sequence[str] | None = None, image_size: int | None = None,
                   mix: str = DEFAULT_MIX) -> datasets.Dataset:
    """``n_per_image`` degraded, labelled variants of every photo (rows follow FEATURES).

    Variant ``k`` of photo ``j`` is image index ``j * n_per_image + k``: its condition follows
    :func:`~.conditions.condition_cycle`, its plan :func:`~.conditions.sample_plan`, and its
    generators are the streams ``(seed, "real_photo_copy", index, part)``, so the same seed gives
    the same bytes. Every copy's ``source`` is ``"degraded:<photo file name>"`` (:func:`source_photo`).
    """
    return degrade_frames([(pair.image.name, load_photo(pair, image_size)) for pair in pairs], n_per_image, seed,
                          conditions, mix)


def degrade_frames(frames: Sequence[tuple[str, Frame]], n_per_image: int, seed: int,
                   conditions: Sequence[str] | None = None, mix: str = DEFAULT_MIX) -> datasets.Dataset:
    """:func:`degrade_photos` for photos already loaded: ``(file name, Frame with its paint mask)``
    pairs, the name giving each copy's id (its stem) and ``source``."""
    if isinstance(n_per_image, bool) or not isinstance(n_per_image, int) or n_per_image < 1:
        raise ValueError(f"n_per_image must be a positive integer, got {n_per_image!r}")
    m = check_mix(mix)
    cycle = condition_cycle(check_conditions(conditions), m)
    seed = check_seed(seed)
    rows = []
    for j, (name, base) in enumerate(frames):
        if base.lane_mask is None or not base.lane_mask.any():
            raise PhotoError(f"{name}: no paint mask: a copy's visibility is measured at the paint")
        for k in range(n_per_image):
            index = j * n_per_image + k
            plan = sample_plan(cycle[index % len(cycle)], image_rng(seed, index, 1, COPY_STREAM), m)
            frame, labels = apply_plan(relight(base, plan.lighting), plan, seed, index, COPY_STREAM)
            row = empty_row()
            row.update(labels)
            row.update(id=f"{Path(name).stem}-s{seed}-{k:03d}", image={"bytes": encode_png(frame.image), "path": None},
                       description=describe_conditions("A road photo", plan.condition, labels,
                                                       illumination_mode=frame.info.get("illumination_mode")),
                       condition=plan.condition, source=f"{DEGRADED_SOURCE_PREFIX}{name}")
            rows.append(row)
    return rows_to_dataset(rows)


#: The id suffix of a photo's paint-removed copy.
PAINT_REMOVED_SUFFIX = "paint-removed"


def paint_removed_copies(pairs: Sequence[PhotoPair], image_size: int | None = None) -> datasets.Dataset:
    """One copy of every photo with its lane paint removed (rows follow FEATURES): the photo at
    ``image_size`` (:func:`load_photo`), its paint inpainted (:func:`.paint.remove_paint`), labelled
    as a clear day whose paint is worn away over its whole length (``degradation`` 10, the
    generator's worn fraction), every other severity 0, ``occlusion`` null (the photo's own vehicles
    are not annotated) and the visibility measured at the paint mask. ``source`` is the photo's, as
    for its degraded copies."""
    rows = []
    for pair in pairs:
        base = load_photo(pair, image_size)
        image = remove_paint(base.image, base.lane_mask)
        row = empty_row()
        labels = {k: 0 for k in FACTOR_KEYS}
        labels.update(degradation=10, occlusion=None)
        labels[VISIBILITY_KEY] = measure_visibility(image, base.lane_mask).score
        row.update(labels)
        row.update(id=f"{pair.image.stem}-{PAINT_REMOVED_SUFFIX}", image={"bytes": encode_png(image), "path": None},
                   description=describe_conditions("A road photo", "clear_day", labels),
                   condition="clear_day", source=f"{DEGRADED_SOURCE_PREFIX}{pair.image.name}")
        rows.append(row)
    return rows_to_dataset(rows)


def source_photo(source) -> str | None:
    """The photo a row was made from, read from its ``source`` (``"degraded:x.jpg"`` -> ``"x.jpg"``);
    None for any other row (a synthetic image, an imported fleet image)."""
    if isinstance(source, str) and source.startswith(DEGRADED_SOURCE_PREFIX):
        return source[len(DEGRADED_SOURCE_PREFIX):]
    return None
