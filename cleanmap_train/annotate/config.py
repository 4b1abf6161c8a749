"""The Label Studio labeling config of a factor set, made from the factor registry
(:mod:`cleanmap_train.factors`; docs/method.md, "Task prompts").

One control per question the scorer answers, each named by the factor key so that a prediction,
an annotation and a dataset column share one name:

* the image (``<Image name="image" value="$image">``);
* per factor of the set a ``Number`` 0..10 (step 1) with the paper's prompt as its header. The
  rater answers on the prompt's own scale, as the model does: ``degradation`` asks for the lane
  *condition* (10 = perfectly clear) and is stored as a severity (``10 - answer``,
  :meth:`cleanmap_train.factors.Factor.answer_to_stored`);
* the lane clarity (prompt 13): ``Choices`` ``clear`` / ``unclear``, the two answer words of C_L;
* the scene description (prompt 1): a free-text ``TextArea``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

from ..factors import (
    FACTORS,
    LANE_CLARITY_NEGATIVE,
    LANE_CLARITY_POSITIVE,
    LANE_CLARITY_PROMPT,
    PROMPT_ORDER,
    SCENE_DESCRIPTION_PROMPT,
    SCORE_MAX,
    SCORE_MIN,
    resolve_factor_set,
)

IMAGE = "image"
LANE_CLARITY = "lane_clarity"
DESCRIPTION = "description"
LANE_CLARITY_ANSWERS = (LANE_CLARITY_POSITIVE, LANE_CLARITY_NEGATIVE)
#: Control name -> the Label Studio result type its answers have.
OTHER_CONTROLS = {LANE_CLARITY: "choices", DESCRIPTION: "textarea"}


def config_factors(factors: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The keys of a factor set name or list, in the paper's prompt order; ``ValueError`` naming
    an unknown set or key."""
    keys = set(resolve_factor_set(factors))
    return tuple(k for k in PROMPT_ORDER if k in keys)


def control_types(factors: str | tuple[str, ...] | list[str]) -> dict[str, str]:
    """Every control of the config of ``factors`` -> its result type (``number``, ``choices``,
    ``textarea``)."""
    return {**{k: "number" for k in config_factors(factors)}, **OTHER_CONTROLS}


def _header(parent: ET.Element, symbol: str, text: str) -> None:
    ET.SubElement(parent, "Header", {"value": f"{symbol}: {text}", "size": "6"})


def labeling_config(factors: str | tuple[str, ...] | list[str] = "clear_day") -> str:
    """The labeling config (XML) of the factor set ``factors``."""
    view = ET.Element("View")
    ET.SubElement(view, "Image", {"name": IMAGE, "value": f"${IMAGE}", "zoom": "true", "zoomControl": "true"})
    for key in config_factors(factors):
        f = FACTORS[key]
        box = ET.SubElement(view, "View", {"style": "margin-top: 0.6em"})
        _header(box, f.symbol, f.prompt)
        ET.SubElement(box, "Number", {"name": key, "toName": IMAGE, "min": str(SCORE_MIN), "max": str(SCORE_MAX),
                                      "step": "1", "required": "true"})
    box = ET.SubElement(view, "View", {"style": "margin-top: 0.6em"})
    _header(box, "C_L", LANE_CLARITY_PROMPT)
    choices = ET.SubElement(box, "Choices", {"name": LANE_CLARITY, "toName": IMAGE, "choice": "single-radio",
                                             "showInline": "true", "required": "true"})
    for answer in LANE_CLARITY_ANSWERS:
        ET.SubElement(choices, "Choice", {"value": answer})
    box = ET.SubElement(view, "View", {"style": "margin-top: 0.6em"})
    _header(box, "Scene", SCENE_DESCRIPTION_PROMPT)
    ET.SubElement(box, "TextArea", {"name": DESCRIPTION, "toName": IMAGE, "rows": "4", "maxSubmissions": "1",
                                    "editable": "true"})
    ET.indent(view)
    return ET.tostring(view, encoding="unicode") + "\n"
