"""Scene descriptions: the answer to the first task prompt (SPEC section 3, prompt 1).

A short factual text built from what the generator knows: the road (lanes, straight/curved),
the markings (solid/dashed, white/yellow), the lighting and weather, what lowers lane
visibility (with its severity) and the measured visibility. It mentions only the factors whose
label is above 0, so it never contradicts the labels.
"""

from __future__ import annotations

from typing import Mapping

from ..factors import VISIBILITY_KEY
from .scenes import SceneParams

_NUMBERS = {2: "two", 3: "three", 4: "four", 5: "five", 6: "six"}
_CONDITION_TEXT = {
    "clear_day": "in clear daytime weather",
    "glare": "in bright sunshine with strong glare",
    "dusk": "at dusk",
    "night": "at night",
    "rain": "in the rain",
    "snow": "in snowy weather",
    "fog": "in fog",
    "sandstorm": "in a sandstorm",
}
#: (factor key, phrase) in the order they are listed.
_FACTOR_TEXT = (
    ("fog", "fog"),
    ("rain", "rain"),
    ("snow", "snow"),
    ("sandstorm", "airborne sand"),
    ("illumination", "the lighting (glare, shadows or darkness)"),
    ("blur_day", "camera blur"),
    ("blur_night", "low-light blur and sensor noise"),
    ("blur_streetlight", "street-light glare"),
    ("occlusion", "vehicles covering the lane lines"),
    ("degradation", "worn lane paint"),
)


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


def describe_scene(params: SceneParams, condition: str, labels: Mapping[str, int | None]) -> str:
    """One or three sentences describing the road, the conditions and the lane visibility."""
    p = params
    shape = "curved" if p.curved else "straight"
    lanes = _NUMBERS.get(p.n_lanes, str(p.n_lanes))
    where = _CONDITION_TEXT.get(condition, f"in {condition.replace('_', ' ')} conditions")
    text = f"A {shape} {lanes}-lane road {where}, with {_markings(p)}."
    causes = [f"{severity_word(int(labels[k]))} {phrase} ({int(labels[k])}/10)"
              for k, phrase in _FACTOR_TEXT if labels.get(k)]
    if causes:
        listed = causes[0] if len(causes) == 1 else ", ".join(causes[:-1]) + " and " + causes[-1]
        text += f" Lane visibility is reduced by {listed}."
    else:
        text += " Nothing obscures the lane markings."
    vis = labels.get(VISIBILITY_KEY)
    if vis is not None:
        text += f" The lane markings are {visibility_phrase(int(vis))} (visibility {int(vis)}/10)."
    return text
