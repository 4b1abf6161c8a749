"""Scene descriptions: the answer to the first task prompt (docs/method.md, "Task prompts", prompt 1).

A short factual text built from what the generator knows: the road (lanes, straight/curved),
the markings (solid/dashed, white/yellow), the lighting and weather, what lowers lane
visibility (with its severity) and the measured visibility. It mentions only the factors whose
label is above 0, so it never contradicts the labels.
"""

from __future__ import annotations

from collections.abc import Mapping

from ..factors import VISIBILITY_KEY
from .scenes import SceneParams

_NUMBERS = {2: "two", 3: "three", 4: "four", 5: "five", 6: "six"}
#: How a description names each capture condition (the phrase :func:`named_conditions` looks for).
CONDITION_TEXT = {
    "clear_day": "in clear daytime weather",
    "glare": "in bright sunshine with strong glare",
    "dusk": "at dusk",
    "night": "at night",
    "rain": "in the rain",
    "snow": "in snowy weather",
    "fog": "in fog",
    "sandstorm": "in a sandstorm",
}
#: Factor keys in the order their effects are listed.
_FACTOR_ORDER = ("fog", "rain", "snow", "sandstorm", "illumination", "blur_day", "blur_night", "blur_streetlight",
                 "occlusion", "degradation")
_ILLUMINATION_TEXT = {"over_exposure": "glare and over-exposure", "shadows": "hard shadows", "darkness": "darkness"}


def named_conditions(text: str) -> list[str]:
    """The capture conditions whose phrase (:data:`CONDITION_TEXT`) a description contains, in the
    order of :data:`CONDITION_TEXT`: what a generated description says about the light and weather."""
    low = " ".join(text.lower().split())
    return [c for c, phrase in CONDITION_TEXT.items() if phrase in low]


def severity_word(score: int) -> str:
    """0..10 severity -> adjective."""
    if score <= 3:
        return "light"
    if score <= 6:
        return "moderate"
    if score <= 8:
        return "heavy"
    return "severe"


def visibility_phrase(score: int) -> str:
    """0..10 visibility -> how the markings look."""
    if score <= 1:
        return "essentially invisible"
    if score <= 3:
        return "barely visible"
    if score <= 6:
        return "partly visible"
    if score <= 8:
        return "mostly visible"
    return "clearly visible"


def _markings(p: SceneParams) -> str:
    inner = f"{p.inner_colour} {p.inner_style} lane lines"
    parts = [inner]
    if p.centre_line is not None:
        parts.append("a double yellow centre line")
    parts.append("a yellow left edge line" if p.left_edge_colour == "yellow" else "solid white edge lines")
    return ", ".join(parts[:-1]) + " and " + parts[-1]


def _effect(key: str, v: int, condition: str, illumination_mode: str | None) -> str:
    adj = severity_word(v)
    if key == "occlusion":
        return f"vehicles hiding about {10 * v}% of the lane lines ({v}/10)"
    if key == "degradation":
        return f"worn paint, about {10 * v}% of the markings erased ({v}/10)"
    if key == "illumination":
        mode = illumination_mode or ("darkness" if condition in ("night", "dusk") else None)
        what = _ILLUMINATION_TEXT.get(mode, "difficult lighting")
        return f"{adj} {what} ({v}/10)"
    what = {"sandstorm": "airborne sand", "blur_day": "camera blur", "blur_night": "low-light blur and sensor noise",
            "blur_streetlight": "street-light glare"}.get(key, key)
    return f"{adj} {what} ({v}/10)"


def describe_conditions(subject: str, condition: str | None, labels: Mapping[str, int | None], *,
                        illumination_mode: str | None = None) -> str:
    """``subject`` ("A road photo") + the condition, what lowers lane visibility, and the visibility."""
    where = CONDITION_TEXT.get(condition, f"in {condition.replace('_', ' ')} conditions") if condition else ""
    text = f"{subject} {where}".rstrip() + "."
    return text + _conditions_text(condition, labels, illumination_mode)


def _conditions_text(condition, labels, illumination_mode) -> str:
    causes = [_effect(k, int(labels[k]), condition or "", illumination_mode) for k in _FACTOR_ORDER if labels.get(k)]
    if causes:
        if len(causes) <= 2:
            listed = " and ".join(causes)
        else:  # the effects contain commas, so list them with semicolons
            listed = "; ".join(causes[:-1]) + "; and " + causes[-1]
        text = f" Lane visibility is reduced by {listed}."
    else:
        text = " Nothing obscures the lane markings."
    vis = labels.get(VISIBILITY_KEY)
    if vis is not None:
        text += f" The lane markings are {visibility_phrase(int(vis))} (visibility {int(vis)}/10)."
    return text


def describe_scene(params: SceneParams, condition: str, labels: Mapping[str, int | None], *,
                   illumination_mode: str | None = None) -> str:
    """The road (shape, lanes, markings), the condition, what lowers visibility, the visibility."""
    p = params
    shape = "curved" if p.curved else "straight"
    lanes = _NUMBERS.get(p.n_lanes, str(p.n_lanes))
    where = CONDITION_TEXT.get(condition, f"in {condition.replace('_', ' ')} conditions")
    text = f"A {shape} {lanes}-lane road {where}, with {_markings(p)}."
    return text + _conditions_text(condition, labels, illumination_mode)
