"""Weather operators (docs/method.md, "Synthetic data"): rain, snow, fog and sandstorm (one factor each).

Fog and sand follow the atmospheric scattering model I = J t + A (1 - t), t = exp(-beta z),
with the frame's depth z in metres, so haze grows with distance. Rain adds streaks, a wet
darkened road with smeared reflections, spray and lens droplets; snow adds flakes and snow
cover on the road (hiding the markings). Severity 0 returns the image unchanged.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..frame import Frame, check_severity, smooth_noise, to_float, to_uint8, unit
from .blur import motion_kernel

#: Fog extinction coefficient (1/m) at severity 10: meteorological visibility 3.9/beta ~ 10 m.
FOG_BETA_AT_10 = 0.45
#: Sand extinction coefficient (1/m) at severity 10, plus a uniform dust veil.
SAND_BETA_AT_10 = 0.3
SAND_VEIL_AT_10 = 0.4


def haze(image: np.ndarray, depth: np.ndarray, beta: float, airlight: np.ndarray) -> np.ndarray:
    """Koschmieder haze: J t + A (1 - t), t = exp(-beta * depth). Float images in [0, 1]."""
    t = np.exp(-beta * depth.astype(np.float32))[..., None]
    return image * t + airlight.reshape(1, 1, 3) * (1.0 - t)


def fog(frame: Frame, severity: float, rng: np.random.Generator) -> Frame:
    """Depth-dependent fog: beta = ``FOG_BETA_AT_10`` * (s/10)^2.5, a bright grey airlight, and the
    light scattering that softens what is left."""
    s = check_severity("fog", severity)
    grey = rng.uniform(0.72, 0.88)
    airlight = np.array([grey, grey * rng.uniform(0.99, 1.01), grey * rng.uniform(1.0, 1.04)], np.float32)
    if s == 0:
        return frame.with_image(frame.image.copy())
    u = unit(s)
    img = haze(to_float(frame.image), frame.depth_map(), FOG_BETA_AT_10 * u**2.5, np.clip(airlight, 0, 1))
    img = cv2.GaussianBlur(img, (0, 0), 0.3 + 0.006 * u * min(frame.size))
    return frame.with_image(to_uint8(img))


def sandstorm(frame: Frame, severity: float, rng: np.random.Generator) -> Frame:
    """Sandstorm: orange-brown depth haze plus a uniform dust veil (low contrast everywhere),
    desaturated scene, blowing grain."""
    s = check_severity("sandstorm", severity)
    airlight = np.array([rng.uniform(0.72, 0.85), rng.uniform(0.5, 0.6), rng.uniform(0.25, 0.35)], np.float32)
    h, w = frame.size
    if s == 0:
        return frame.with_image(frame.image.copy())
    u = unit(s)
    img = to_float(frame.image)
    grey = img.mean(axis=2, keepdims=True)
    img = grey + (img - grey) * (1.0 - 0.6 * u)  # dust desaturates
    img = haze(img, frame.depth_map(), SAND_BETA_AT_10 * u**2.5, airlight)
    veil = SAND_VEIL_AT_10 * u
    img = img * (1.0 - veil) + airlight * veil
    grain = rng.standard_normal((h, w), dtype=np.float32)
    grain = cv2.filter2D(grain, -1, motion_kernel(3 + 0.02 * w, rng.uniform(-10, 10)))
    img += (0.05 * u * grain)[..., None] * airlight
    return frame.with_image(to_uint8(img))


def rain(frame: Frame, severity: float, rng: np.random.Generator) -> Frame:
    """Rain: wet darkened road with vertically smeared reflections, spray haze, rain streaks
    (motion-blurred drops) and lens droplets that blur what is behind them."""
    s = check_severity("rain", severity)
    h, w = frame.size
    side = min(h, w)
    angle = 90.0 + rng.uniform(-20.0, 20.0)
    n_drops = int(round(rng.uniform(0.8, 1.2) * 28 * unit(s)))
    if s == 0:
        return frame.with_image(frame.image.copy())
    u = unit(s)
    img = to_float(frame.image)
    road = frame.road_region().astype(np.float32)
    road = cv2.GaussianBlur(road, (0, 0), 0.01 * side + 0.5)[..., None]
    # wet road: darker, with the bright parts above smeared down into reflections
    smear = cv2.filter2D(img, -1, motion_kernel(1 + 0.25 * u * h, 90.0), borderType=cv2.BORDER_REFLECT)
    wet = img * (1.0 - 0.35 * u) + 0.45 * u * smear
    img = img * (1.0 - road) + wet * road
    # spray and mist: a light depth haze
    img = haze(img, frame.depth_map(), 0.06 * u * u + 0.1 * u**4, np.array([0.62, 0.64, 0.67], np.float32))
    # streaks
    sparse = (rng.random((h, w), dtype=np.float32) < 0.015 * u).astype(np.float32)
    sparse *= rng.uniform(0.5, 1.0, (h, w)).astype(np.float32)
    streaks = cv2.filter2D(sparse, -1, motion_kernel(3 + 0.12 * u * side, angle)) * (3.0 + 4.0 * u)
    img = 1.0 - (1.0 - img) * (1.0 - np.clip(0.7 * streaks, 0, 1)[..., None] * 0.8)
    # droplets on the lens: blurred, slightly brightened discs
    if n_drops:
        drops = np.zeros((h, w), np.float32)
        for _ in range(n_drops):
            cx, cy = rng.uniform(0, w), rng.uniform(0, h)
            r = rng.uniform(0.02, 0.07) * side
            cv2.circle(drops, (int(cx * 16), int(cy * 16)), int(r * 16), 1.0, -1, cv2.LINE_AA, 4)
        drops = cv2.GaussianBlur(drops, (0, 0), 0.006 * side + 0.3)[..., None]
        behind = cv2.GaussianBlur(img, (0, 0), 0.025 * side + 0.5) * 1.08 + 0.03
        img = img * (1.0 - drops) + behind * drops
    return frame.with_image(to_uint8(img))


#: Snow: lane width (m) and the wheel tracks' offset from a lane's centre and their half-width (m).
SNOW_LANE_WIDTH_M = 3.5
SNOW_TRACK_OFFSET_M = 0.8
SNOW_TRACK_SIGMA_M = 0.28
#: Snow: falling flakes per pixel at severity 10, and the share of them that are large, near and out of focus.
SNOW_FLAKES_AT_10 = 0.004
SNOW_NEAR_FLAKES = 0.06


def road_coordinates(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 lateral offset X (m, 0 at the image centre column) and distance Z (m) of
    every pixel on the ground plane, from the frame's depth and a focal length of the image width."""
    h, w = frame.size
    z = frame.depth_map()
    x = (np.arange(w, dtype=np.float32) + 0.5 - 0.5 * w)[None, :] * z / float(w)
    return x.astype(np.float32), z


def _road_noise(rng: np.random.Generator, x: np.ndarray, z: np.ndarray, lateral_m: float, along_m: float) -> np.ndarray:
    """Value noise laid on the road plane: features ``lateral_m`` wide across the road and
    ``along_m`` long along it, so that in the image they run towards the vanishing point."""
    step_x, step_z = lateral_m / 6.0, along_m / 6.0
    nx, nz = int(40.0 / step_x) + 2, int(120.0 / step_z) + 2
    tex = smooth_noise(rng, (nz, nx), 6.0)
    mx = np.clip((x + 20.0) / step_x, 0, nx - 1).astype(np.float32)
    mz = np.clip(z / step_z, 0, nz - 1).astype(np.float32)
    return cv2.remap(tex, mx, mz, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


def _wheel_tracks(x: np.ndarray, offset: float) -> np.ndarray:
    """(H, W) in [0, 1]: the two wheel tracks of every lane (lanes ``SNOW_LANE_WIDTH_M`` wide, the
    ego lane's centre ``offset`` m right of the image centre)."""
    rel = np.mod(x - offset + 0.5 * SNOW_LANE_WIDTH_M, SNOW_LANE_WIDTH_M) - 0.5 * SNOW_LANE_WIDTH_M
    d = np.minimum(np.abs(rel - SNOW_TRACK_OFFSET_M), np.abs(rel + SNOW_TRACK_OFFSET_M))
    return np.exp(-0.5 * (d / SNOW_TRACK_SIGMA_M) ** 2).astype(np.float32)


def _flakes(rng: np.random.Generator, shape: tuple[int, int], u: float, angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Falling flakes: (H, W) opacity in [0, 1] of small far flakes (short streaks) and of large,
    near, out-of-focus ones (soft discs)."""
    h, w = shape
    side = min(h, w)
    scale = max(1.0, side / 200.0)
    n = int(SNOW_FLAKES_AT_10 * u * h * w)
    n_near = int(round(SNOW_NEAR_FLAKES * n))
    far = np.zeros((h, w), np.float32)
    near = np.zeros((h, w), np.float32)
    xs, ys = rng.uniform(0, w, n), rng.uniform(0, h, n)
    rs = rng.uniform(0.35, 1.0, n) * scale
    rs[:n_near] = rng.uniform(1.8, 4.5, n_near) * scale
    alpha = rng.uniform(0.55, 1.0, n)
    for k, (x, y, r, a) in enumerate(zip(xs, ys, rs, alpha, strict=True)):
        cv2.circle(near if k < n_near else far, (int(x * 16), int(y * 16)), max(4, int(r * 16)), float(a), -1,
                   cv2.LINE_AA, 4)
    if n:
        far = cv2.filter2D(far, -1, motion_kernel(1.0 + 0.012 * side * (0.5 + 0.5 * u), angle))
        far = np.clip(far * 1.6, 0.0, 1.0)
        near = cv2.GaussianBlur(near, (0, 0), 0.9 * scale + 0.004 * side)
        near = np.clip(near * 1.3, 0.0, 1.0) * 0.8
    return far, near


def snow(frame: Frame, severity: float, rng: np.random.Generator) -> Frame:
    """Snow: a snowfall veil that whitens and desaturates the scene with distance, snow on the
    ground and road, and falling flakes.

    The cover is laid on the road plane (:func:`road_coordinates`): streaks that run along the
    road, wheel tracks that stay dark and wet up to mid severity and fill in above it, more snow
    beside the carriageway than on it. It covers about ``0.85 * severity / 10`` of the road
    between the tracks, where the markings are, so the markings vanish as severity grows.
    Flakes are short streaks (far) and soft discs (near); their number grows with severity.
    """
    s = check_severity("snow", severity)
    h, w = frame.size
    side = min(h, w)
    fine = smooth_noise(rng, (h, w), 0.015 * side)
    offset = float(rng.uniform(-0.3, 0.3))
    angle = 90.0 + float(rng.uniform(-15.0, 15.0))
    if s == 0:
        return frame.with_image(frame.image.copy())
    u = unit(s)
    img = to_float(frame.image)
    x, z = road_coordinates(frame)
    rows = np.arange(h, dtype=np.float32)[:, None] + 0.5
    ground = np.repeat(np.clip((rows - frame.horizon_row()) / (0.03 * h + 1.0), 0.0, 1.0), w, axis=1)
    if frame.road_mask is not None:
        road = frame.road_mask.astype(np.float32)
    else:  # a photo: take the ego lane and one lane either side as the carriageway
        road = (np.abs(x - offset) < 1.5 * SNOW_LANE_WIDTH_M).astype(np.float32)
    road = cv2.GaussianBlur(road * ground, (0, 0), 0.01 * side + 0.5)
    # road-plane streaks fade to their mean where a pixel spans more than a streak (towards the horizon)
    fade = np.clip(0.35 * w / (2.5 * z), 0.0, 1.0)
    streaks = 0.35 * _road_noise(rng, x, z, 0.35, 6.0) + 0.65 * _road_noise(rng, x, z, 1.5, 20.0)
    streaks = 0.5 + (streaks - 0.5) * fade
    tracks = _wheel_tracks(x, offset) * road * fade * (0.75 + 0.25 * streaks)
    # snow depth: streaky on the road, deeper and even beside it; the cover is a soft threshold of it
    field = (0.9 * streaks + 0.1 * fine) * road + (0.7 + 0.3 * fine) * (1.0 - road)
    thr = np.quantile(field[ground > 0.5], 1.0 - 0.85 * u) if (ground > 0.5).any() else 1.0
    cover = np.clip((field - thr) / 0.15 + 0.5, 0.0, 1.0) * (0.55 + 0.45 * u)
    cover = 1.0 - (1.0 - cover) * (1.0 - 0.3 * u * (0.6 + 0.4 * fine))  # a thin layer everywhere
    cover *= 1.0 - tracks * (1.0 - u**2)  # traffic keeps the tracks open until heavy snow
    cover *= ground
    # wet, darker asphalt with slush where the snow is thin
    wet = 1.0 - 0.3 * u * road
    img = img * wet[..., None]
    snow_colour = np.array([0.9, 0.92, 0.96], np.float32) * (0.9 + 0.1 * fine[..., None])
    img = img * (1.0 - cover[..., None]) + snow_colour * cover[..., None]
    # snowfall: desaturation and a bright veil that thickens with distance
    grey = img.mean(axis=2, keepdims=True)
    img = grey + (img - grey) * (1.0 - 0.6 * u)
    veil = np.array([0.84, 0.86, 0.9], np.float32)
    img = haze(img, np.minimum(z, 150.0), 0.008 * u, veil)
    far, near = _flakes(rng, (h, w), u, angle)
    flake_colour = np.float32(0.97)
    img = img * (1.0 - far[..., None]) + flake_colour * far[..., None]
    img = img * (1.0 - near[..., None]) + flake_colour * near[..., None]
    return frame.with_image(to_uint8(img))
