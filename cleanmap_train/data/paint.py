"""Lane paint in a real photo: the bright, thin pixels of an annotated band or road region
(docs/method.md, "Synthetic data" and "Lane pretraining"). The CleanMAP paper (CVPR-W 2025)
scores lane visibility; on a real photo the visibility label is measured on the paint that the
annotation covers, so that paint is found here.

Lane annotations of public sets (TuSimple, CULane) mark the lane *curves*, through the gaps
between dashes, not the paint. :func:`paint_mask` keeps the pixels of the annotated band that are
actually paint: bright and thin (a white top-hat of the CIELAB lightness plus yellowness along
image rows, above ``PAINT_THRESHOLD``), in components of at least ``MIN_PAINT_PIXELS``.
:func:`road_paint_mask` applies the same test within a road region widened by
``ROAD_BAND_FRACTION`` of the width. :func:`remove_paint` inpaints the paint a mask marks from the
road around it: the photo's counterfactual without lane markings, whose visibility is measured
near 0 (:mod:`cleanmap_train.evaluation.counterfactual`; training copies in :mod:`.photos`).
Plain functions over arrays; :mod:`.photos` (degraded copies of photos) and
:mod:`.lane_annotations` (lines of a lane annotation) both use them.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Top-hat response (L* units, + half the yellowness b*) above which a band pixel is paint.
PAINT_THRESHOLD = 20.0
#: Paint components smaller than this many pixels are dropped (texture speckle).
MIN_PAINT_PIXELS = 20

#: The paint mask is widened by this many pixels before inpainting (anti-aliased paint edges).
INPAINT_GROW_PX = 2

#: Lane bands are widened by this fraction of the width; the row top-hat is this wide (wider
#: than paint, narrower than vehicles, at TuSimple / CULane resolutions); yellowness counts half.
LANE_BAND_FRACTION, LANE_TOPHAT_FRACTION, LANE_YELLOW_WEIGHT = 0.015, 0.035, 0.5
#: A road region is widened by this fraction of the width (its edge lines, a double centre
#: line); the top-hat is wider (close-up survey cameras see paint up to ~5% of the width wide
#: along a row); faded yellow paint differs from asphalt more in yellowness than in lightness.
ROAD_BAND_FRACTION, ROAD_TOPHAT_FRACTION, ROAD_YELLOW_WEIGHT = 0.10, 0.10, 1.0

def _odd(n: float) -> int:
    return max(1, int(round(n)) | 1)


def bright_thin_pixels(image: np.ndarray, region: np.ndarray, tophat_px: float,
                       yellow_weight: float) -> np.ndarray:
    """(H, W) bool: pixels of ``region`` that are brighter (CIELAB L*) and yellower (b*) than the
    road on either side along their row (white top-hats ``tophat_px`` wide: L* units +
    ``yellow_weight`` x b*, above ``PAINT_THRESHOLD``), in components of at least ``MIN_PAINT_PIXELS``."""
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2Lab)
    row_kernel = np.ones((1, _odd(tophat_px)), np.uint8)
    light = cv2.morphologyEx(lab[..., 0], cv2.MORPH_TOPHAT, row_kernel).astype(np.float32) * (100.0 / 255.0)
    yellow = cv2.morphologyEx(lab[..., 2], cv2.MORPH_TOPHAT, row_kernel).astype(np.float32)
    paint = region & (light + yellow_weight * yellow > PAINT_THRESHOLD)
    # a 2x2 opening (drops 1-pixel lines and dots); OpenCV does not reflect the kernel in dilate, so
    # MORPH_OPEN with an even kernel would shift the mask a pixel down-right: anchor each half instead
    k2 = np.ones((2, 2), np.uint8)
    paint = cv2.dilate(cv2.erode(paint.astype(np.uint8), k2, anchor=(0, 0)), k2, anchor=(1, 1)) > 0
    n, labels, stats, _ = cv2.connectedComponentsWithStats(paint.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= MIN_PAINT_PIXELS
    return keep[labels]


def _widen(mask: np.ndarray, fraction: float) -> np.ndarray:
    k = _odd(fraction * mask.shape[1])
    return cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0


def paint_mask(image: np.ndarray, lane_mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the paint pixels inside (a slightly widened) annotated lane band.

    ``image`` (H, W, 3) uint8 RGB, ``lane_mask`` (H, W) bool (lane-line bands)."""
    w = lane_mask.shape[1]
    return bright_thin_pixels(image, _widen(lane_mask, LANE_BAND_FRACTION), LANE_TOPHAT_FRACTION * w,
                              LANE_YELLOW_WEIGHT)


def road_search_region(road_mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the road region widened by ``ROAD_BAND_FRACTION`` of the width, where its
    paint is searched (the lines inside it and along its edges)."""
    return _widen(road_mask, ROAD_BAND_FRACTION)


def road_paint_mask(image: np.ndarray, road_mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the paint pixels inside and along a road region (a subset of
    :func:`road_search_region`). ``image`` (H, W, 3) uint8 RGB, ``road_mask`` (H, W) bool."""
    w = road_mask.shape[1]
    return bright_thin_pixels(image, road_search_region(road_mask), ROAD_TOPHAT_FRACTION * w, ROAD_YELLOW_WEIGHT)


def remove_paint(image: np.ndarray, paint: np.ndarray) -> np.ndarray:
    """``image`` ((H, W, 3) uint8 RGB) with the pixels of ``paint`` ((H, W) bool, widened by
    :data:`INPAINT_GROW_PX`) inpainted from the road around them (``cv2.inpaint``, Telea, radius 1% of
    the longer side, at least 3 px); raises ``ValueError`` for an empty or mismatched mask."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
    m = np.asarray(paint, bool)
    if m.shape != img.shape[:2]:
        raise ValueError(f"paint mask shape {m.shape} does not match the image {img.shape[:2]}")
    if not m.any():
        raise ValueError("paint mask is empty: there is no paint to remove")
    k = 2 * INPAINT_GROW_PX + 1
    grown = cv2.dilate(m.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    radius = max(3, int(round(0.01 * max(img.shape[:2]))))
    return cv2.inpaint(np.ascontiguousarray(img), grown, radius, cv2.INPAINT_TELEA)
