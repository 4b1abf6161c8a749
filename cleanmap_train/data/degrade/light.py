"""Lighting operators (docs/method.md, "Synthetic data"): night (factor ``illumination`` at night), street-light
glare and bloom (factor ``blur_streetlight``) and daytime illumination effects (factor
``illumination``: over-exposure, hard shadows, darkness).

All work on any RGB frame; geometry they need (the vanishing point, the road) comes from the
frame's horizon and road region. Severity 0 returns the image unchanged.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..frame import Frame, check_severity, smooth_noise, to_float, to_uint8, unit

ILLUMINATION_MODES: tuple[str, ...] = ("over_exposure", "shadows", "darkness")
#: Darkness is absolute: severity s brings the median ground level to at most this * 10^(-s/10),
#: so an image that is already dark (dusk) is darkened less than a bright one for the same label.
DARKNESS_REFERENCE = 0.35


def _noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    h, w = shape
    luma = rng.standard_normal((h, w, 1), dtype=np.float32)
    chroma = rng.standard_normal((h, w, 3), dtype=np.float32)
    return sigma * (0.85 * luma + 0.35 * chroma)


def headlight_cones(frame: Frame, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 in [0, 1]: the road area lit by the ego vehicle's low beams (soft edges)."""
    h, w = frame.size
    hz = frame.horizon_row()
    reach = hz + rng.uniform(0.18, 0.3) * (h - hz)  # the far end of the beam, a row below the horizon
    cx = w * (0.5 + rng.uniform(-0.04, 0.04))
    spread = rng.uniform(0.55, 0.75) * w
    poly = np.array([[cx - spread, h], [cx - 0.06 * w, reach], [cx + 0.06 * w, reach], [cx + spread, h]])
    cone = np.zeros((h, w), np.float32)
    cv2.fillPoly(cone, [np.round(poly * 16).astype(np.int32)], 1.0, cv2.LINE_AA, 4)
    # brighter close to the car: fall-off with the row (inverse-square-like)
    rows = np.clip((np.arange(h, dtype=np.float32) - reach) / max(h - reach, 1.0), 0.0, 1.0)
    cone *= (0.35 + 0.65 * rows)[:, None]
    sigma = 0.04 * w
    return cv2.GaussianBlur(cone, (0, 0), sigma)


#: Share of the paint's lost contrast that retroreflection returns inside the beams at severity 10.
NIGHT_RETROREFLECTION = 0.8


def night(frame: Frame, severity: float, rng: np.random.Generator) -> Frame:
    """Night: darken (gain and a camera gamma), keep the headlight cones brighter, let retroreflective
    paint in the beams return their light, add sensor noise.

    At severity 10 the scene outside the beams keeps 15% of its light after a gamma of 2 (a day
    photo of mean grey 0.53 falls to about 0.05, as the CULane night clip's frames: mean grey
    0.05-0.15, median 0.03-0.11), the beams 55%; bright thin structures (paint, which returns the
    headlights) keep :data:`NIGHT_RETROREFLECTION` of their excess over the local road level inside
    the beams, so lines stay visible near the car and fade outside the light. Worn paint, already
    road-coloured, has no excess and stays dark. The noise sigma reaches 0.03 of full scale.
    """
    s = check_severity("night", severity)
    cone = headlight_cones(frame, rng)
    if s == 0:
        return frame.with_image(frame.image.copy())
    u = unit(s)
    x = to_float(frame.image)
    h, w = frame.size
    local = cv2.GaussianBlur(x, (0, 0), 0.02 * w)
    excess = np.clip(x - local, 0.0, None)  # paint (and other bright thin things) above the road level
    beam = np.clip(cone * 1.6, 0.0, 1.0)
    gain_dark, gain_beam = 1.0 - 0.85 * u, 1.0 - 0.45 * u
    gain = gain_dark + (gain_beam - gain_dark) * beam
    warm = np.array([1.0, 0.97, 0.88], np.float32)  # halogen tint inside the beams
    tint = 1.0 + (warm - 1.0) * cone[..., None]
    img = x ** (1.0 + u) * gain[..., None] * tint
    img = img + NIGHT_RETROREFLECTION * u * beam[..., None] * excess + _noise(rng, frame.size, 0.03 * u)
    return frame.with_image(to_uint8(img))


def streetlight_positions(frame: Frame, rng: np.random.Generator, n: int) -> list[tuple[float, float, float]]:
    """(u, v, radius) of ``n`` lamp heads on poles beside the road, in perspective."""
    h, w = frame.size
    hz = frame.horizon_row()
    f = float(w)
    side = rng.choice([-1.0, 1.0])
    both = rng.random() < 0.5
    lateral = rng.uniform(6.0, 10.0)
    out = []
    z = rng.uniform(12.0, 20.0)
    for i in range(n):
        sgn = side if not both else (side if i % 2 == 0 else -side)
        uu = w / 2 + f * sgn * lateral / z
        vv = hz - f * (8.0 - 1.5) / z  # lamp 8 m high, camera 1.5 m
        out.append((uu, vv, max(0.8, 0.3 * f / z)))
        z *= rng.uniform(1.35, 1.6)
    return out


def streetlight_glare(frame: Frame, severity: float, rng: np.random.Generator) -> Frame:
    """Street lights at night: lamp heads with bloom, light pools and veiling glare that wash
    out and blur the lane lines. Bloom radius, brightness and the local blur grow with severity.
    """
    s = check_severity("streetlight_glare", severity)
    n = int(rng.integers(3, 7))
    lamps = streetlight_positions(frame, rng, n)
    if s == 0:
        return frame.with_image(frame.image.copy())
    u = unit(s)
    h, w = frame.size
    hz = frame.horizon_row()
    heads = np.zeros((h, w), np.float32)
    pools = np.zeros((h, w), np.float32)
    for uu, vv, r in lamps:
        cv2.circle(heads, (int(round(uu * 16)), int(round(vv * 16))), int(round(r * 16)), 1.0, -1, cv2.LINE_AA, 4)
        # the pool of light on the road below the lamp
        z = w * 6.5 / max(hz - vv, 1e-3)
        pv = hz + w * 1.5 / z
        cv2.ellipse(pools, (int(round(uu * 16)), int(round(pv * 16))),
                    (int(round(2.5 * r * 16)), int(round(0.9 * r * 16))), 0, 0, 360, 1.0, -1, cv2.LINE_AA, 4)
    sigma = (0.02 + 0.1 * u) * w
    bloom = cv2.GaussianBlur(heads, (0, 0), sigma) * (6.0 + 30.0 * u)
    pools = cv2.GaussianBlur(pools, (0, 0), 0.5 * sigma) * frame.road_region()
    light = np.clip(heads + u * (bloom + 0.9 * pools), 0.0, 1.0)
    veil = (0.3 * u + 0.35 * u**3) * np.clip(cv2.GaussianBlur(heads, (0, 0), 0.35 * w) * 60.0, 0.0, 1.0)
    img = to_float(frame.image)
    # light scattered in the lens blurs the lanes where the glow is strong
    blurred = cv2.GaussianBlur(img, (0, 0), 0.004 * w + 0.035 * u * w)
    wgt = np.clip(u * (light + veil) * 1.5 + 0.7 * u, 0.0, 1.0)[..., None]
    img = img * (1 - wgt) + blurred * wgt
    glow_colour = np.array([1.0, 0.82, 0.55], np.float32)  # sodium-vapour orange
    add = np.clip(light + veil, 0.0, 1.0)[..., None] * glow_colour
    img = 1.0 - (1.0 - img) * (1.0 - add)  # screen blend
    return frame.with_image(to_uint8(img))


#: Sun glare: exposure gain at severity 10, bloom radius (fraction of the width) at severity 0
#: and 10, and the strength of the veil around the sun and of its glint on the road at 10.
GLARE_GAIN_AT_10 = 1.0
GLARE_BLOOM_RADIUS = (0.03, 0.12)
GLARE_VEIL_AT_10 = 0.8
GLARE_GLINT_AT_10 = 0.95


def _sun_glare(frame: Frame, img: np.ndarray, u: float, sun_u: float, sun_v: float) -> np.ndarray:
    """A low sun ahead at (``sun_u``, ``sun_v``) pixels: over-exposure with a soft shoulder (highlights
    roll off instead of clipping flat), the sun disc with its bloom, a veil of scattered light that
    lowers contrast most near the sun, and the sun's glint on the road surface below it, in which
    the paint is as bright as the road. ``img``: float RGB in [0, 1]; ``u``: severity / 10."""
    h, w = frame.size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    dist = np.hypot(xx - sun_u, yy - sun_v) / w
    a = 0.05 + 0.8 * u
    x = img * (1.0 + GLARE_GAIN_AT_10 * (0.5 * u + 0.5 * u**4))
    img = (1.0 - np.exp(-a * x)) / (1.0 - np.exp(-a))
    radius = GLARE_BLOOM_RADIUS[0] + (GLARE_BLOOM_RADIUS[1] - GLARE_BLOOM_RADIUS[0]) * u
    bloom = 1.0 / (1.0 + (dist / radius) ** 2)
    disc = np.clip((0.012 + 0.012 * u - dist) * w + 0.5, 0.0, 1.0)  # the sun, anti-aliased
    veil = GLARE_VEIL_AT_10 * (0.3 * u + 0.7 * u**3) * np.exp(-dist / (0.2 + 0.6 * u**2))
    below = np.clip((yy - frame.horizon_row()) / max(h - frame.horizon_row(), 1.0), 0.0, 1.0)
    spread = (0.08 + 0.35 * u) * w  # the glint widens and reaches nearer the car with severity
    reach = 2.5 * (1.0 - u) + 0.3
    glint = (GLARE_GLINT_AT_10 * min(1.0, 1.0 * u + 1.5 * u * u) * np.exp(-0.5 * ((xx - sun_u) / spread) ** 2)
             * np.exp(-reach * below) * np.clip(below / 0.08, 0.0, 1.0)
             * cv2.GaussianBlur(frame.road_region().astype(np.float32), (0, 0), 0.01 * w + 0.5))
    add = np.clip(np.maximum(disc, u * bloom) + veil + glint, 0.0, 1.0)[..., None]
    colour = np.array([1.0, 0.97, 0.9], np.float32)  # warm sunlight
    return 1.0 - (1.0 - np.clip(img, 0.0, 1.0)) * (1.0 - add * colour)


def illumination(frame: Frame, severity: float, rng: np.random.Generator, *, mode: str | None = None) -> Frame:
    """Illumination effects: ``mode`` "over_exposure" (a low sun ahead: bloom, veil, road glint, exposure
    gain with a soft shoulder; :func:`_sun_glare`),
    "shadows" (hard-edged tree/building shadows over the road, brighter sunlit parts) or
    "darkness" (under-exposure towards an absolute level, see ``DARKNESS_REFERENCE``).
    ``mode=None`` picks one at random.
    """
    s = check_severity("illumination", severity)
    mode = mode or str(rng.choice(ILLUMINATION_MODES))
    if mode not in ILLUMINATION_MODES:
        raise ValueError(f"illumination: mode must be one of {ILLUMINATION_MODES}, got {mode!r}")
    h, w = frame.size
    if mode == "shadows":
        big = smooth_noise(rng, (h, w), 0.18 * w)
        leaves = smooth_noise(rng, (h, w), 0.03 * w)
        field = 0.65 * big + 0.35 * leaves
    sun_u, sun_height = rng.uniform(0.15, 0.85) * w, rng.uniform(0.05, 0.6)
    if s == 0:
        return frame.with_image(frame.image.copy(), illumination_mode=mode)
    u = unit(s)
    img = to_float(frame.image)
    if mode == "over_exposure":
        img = _sun_glare(frame, img, u, sun_u, frame.horizon_row() * (1.0 - sun_height))
    elif mode == "shadows":
        coverage = 0.15 + 0.7 * u
        ground = np.zeros((h, w), bool)
        ground[int(np.ceil(frame.horizon_row())):, :] = True  # shadows fall on the ground, not the sky
        shadow = ((field < np.quantile(field, coverage)) & ground).astype(np.float32)
        shadow = cv2.GaussianBlur(shadow, (0, 0), 0.6 + 0.002 * w)  # hard edges, slight penumbra
        gain = (1.0 - 0.9 * u) * shadow + (1.0 + 0.2 * u) * (1.0 - shadow)
        cool = 1.0 + np.array([-0.05, 0.0, 0.08], np.float32) * shadow[..., None] * u  # skylight in shadow
        img = img * gain[..., None] * cool
    else:  # darkness: the ground ends at DARKNESS_REFERENCE * 10^-u (or lower), a decade at 10
        level = float(np.median(img[frame.road_region()])) if frame.road_region().any() else float(img.mean())
        level = max(level, 1e-3)
        gain = min(1.0, 10.0 ** (-u) * max(level, DARKNESS_REFERENCE) / level)
        img = (img ** (1.0 + 0.6 * u)) * gain + _noise(rng, (h, w), 0.015 * u)
    return frame.with_image(to_uint8(img), illumination_mode=mode)
