"""Global image statistics by region, to compare degraded photos with real ones (docs/method.md,
"Synthetic data": how the operators were checked against real adverse-condition frames).

Every image is first shrunk to :data:`STATS_WIDTH` pixels wide (``cv2.INTER_AREA``), so edge
counts do not depend on the camera's resolution. Luma is ITU-R BT.601 grey in [0, 1]; the
regions are the top, middle and bottom thirds of the rows (sky, horizon, near road for a
forward-looking camera). Pure functions over arrays.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Width (pixels) every image is resized to before it is measured.
STATS_WIDTH = 480
#: Canny hysteresis thresholds (grey levels 0..255) of ``edge_density``.
CANNY_THRESHOLDS = (50, 150)
#: Side (pixels at ``STATS_WIDTH``) of the blocks that ``flat_blocks`` tests, and the luma
#: standard deviation below which a block counts as flat.
FLAT_BLOCK = 16
FLAT_STD = 0.006
REGIONS = ("top", "mid", "bottom")
#: The statistics :func:`image_stats` returns, in table order.
STAT_KEYS = (
    "brightness_top", "brightness_mid", "brightness_bottom",
    "contrast_top", "contrast_mid", "contrast_bottom",
    "saturation", "edge_density", "laplacian_var", "clipped", "flat_blocks",
)


def resize_to_width(image: np.ndarray, width: int = STATS_WIDTH) -> np.ndarray:
    """(H, W, 3) uint8 RGB resized to ``width`` pixels wide, aspect kept."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
    h, w = img.shape[:2]
    if w == width:
        return img
    interp = cv2.INTER_AREA if w > width else cv2.INTER_LINEAR
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=interp)


def flat_block_fraction(grey: np.ndarray, block: int = FLAT_BLOCK, std: float = FLAT_STD) -> float:
    """Share of the ``block`` x ``block`` tiles of ``grey`` (float, [0, 1]) whose luma standard
    deviation is below ``std``: areas of one uniform tone. Real photos (sensor noise, texture,
    JPEG) have almost none outside a clipped or overcast sky."""
    h, w = grey.shape
    hb, wb = h // block, w // block
    if hb == 0 or wb == 0:
        return 0.0
    tiles = grey[:hb * block, :wb * block].reshape(hb, block, wb, block)
    return float((tiles.std(axis=(1, 3)) < std).mean())


def image_stats(image: np.ndarray) -> dict[str, float]:
    """Statistics of one (H, W, 3) uint8 RGB image at :data:`STATS_WIDTH`:

    * ``brightness_<region>``: mean luma of the top / middle / bottom third;
    * ``contrast_<region>``: RMS contrast (standard deviation of luma) of that third;
    * ``saturation``: mean HSV saturation in [0, 1];
    * ``edge_density``: share of pixels on a Canny edge (:data:`CANNY_THRESHOLDS`);
    * ``laplacian_var``: variance of the Laplacian of luma (0..255 scale): fine detail;
    * ``clipped``: share of pixels with luma >= 250/255 (blown out);
    * ``flat_blocks``: :func:`flat_block_fraction` of the lower two thirds (the ground).
    """
    img = resize_to_width(image)
    g8 = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    g = g8.astype(np.float64) / 255.0
    h = g.shape[0]
    cuts = [0, h // 3, 2 * h // 3, h]
    out: dict[str, float] = {}
    for i, name in enumerate(REGIONS):
        part = g[cuts[i]:cuts[i + 1]]
        out[f"brightness_{name}"] = float(part.mean())
        out[f"contrast_{name}"] = float(part.std())
    out["saturation"] = float(cv2.cvtColor(img, cv2.COLOR_RGB2HSV)[..., 1].mean() / 255.0)
    out["edge_density"] = float((cv2.Canny(g8, *CANNY_THRESHOLDS) > 0).mean())
    out["laplacian_var"] = float(cv2.Laplacian(g8.astype(np.float64), cv2.CV_64F).var())
    out["clipped"] = float((g8 >= 250).mean())
    out["flat_blocks"] = flat_block_fraction(g[cuts[1]:])
    return {k: out[k] for k in STAT_KEYS}


def summarise(values: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Per statistic: mean, min and max over images (``values``: :func:`image_stats` dicts)."""
    if not values:
        raise ValueError("summarise: no images")
    return {k: {"mean": float(np.mean([v[k] for v in values])), "min": float(min(v[k] for v in values)),
                "max": float(max(v[k] for v in values))} for k in STAT_KEYS}
