"""The labeling config is made from the factor registry: one 0..10 control per factor of the set,
named by the factor key, with the paper's prompt; the lane clarity and the description."""

import xml.etree.ElementTree as ET

import pytest

from cleanmap_train.annotate.config import control_types, labeling_config
from cleanmap_train.cli import main
from cleanmap_train.factors import FACTOR_SETS, FACTORS, LANE_CLARITY_PROMPT, SCENE_DESCRIPTION_PROMPT


def controls(xml: str) -> list[ET.Element]:
    return [e for e in ET.fromstring(xml).iter() if e.get("toName") == "image"]


@pytest.mark.parametrize("name", list(FACTOR_SETS))
def test_one_number_control_per_factor_of_the_set(name):
    xml = labeling_config(name)
    numbers = [e for e in controls(xml) if e.tag == "Number"]
    assert sorted(e.get("name") for e in numbers) == sorted(FACTOR_SETS[name])
    assert {(e.get("min"), e.get("max"), e.get("step"), e.get("required")) for e in numbers} == {("0", "10", "1", "true")}
    headers = [e.get("value") for e in ET.fromstring(xml).iter("Header")]
    for key in FACTOR_SETS[name]:
        assert f"{FACTORS[key].symbol}: {FACTORS[key].prompt}" in headers
    assert f"C_L: {LANE_CLARITY_PROMPT}" in headers and f"Scene: {SCENE_DESCRIPTION_PROMPT}" in headers
    assert [e.tag for e in controls(xml)][-2:] == ["Choices", "TextArea"]
    assert len(controls(xml)) == len(FACTOR_SETS[name]) + 2


def test_lane_clarity_answers_and_control_types():
    xml = labeling_config(["visibility", "blur_day"])
    choices = next(e for e in controls(xml) if e.tag == "Choices")
    assert choices.get("name") == "lane_clarity" and [c.get("value") for c in choices] == ["clear", "unclear"]
    # the paper's prompt order, whatever the order given
    assert [e.get("name") for e in controls(xml)][:2] == ["blur_day", "visibility"]
    assert control_types(["visibility", "blur_day"]) == {"blur_day": "number", "visibility": "number",
                                                         "lane_clarity": "choices", "description": "textarea"}
    assert ET.fromstring(xml).find("Image").get("value") == "$image"


def test_cli_prints_the_config_and_refuses_an_unknown_set(capsys, tmp_path):
    assert main(["annotate", "config", "--factors", "night"]) == 0
    assert capsys.readouterr().out == labeling_config("night")
    assert main(["annotate", "config", "--factors", "clear_day", "--out", str(tmp_path / "c.xml")]) == 0
    assert (tmp_path / "c.xml").read_text() == labeling_config("clear_day")
    assert main(["annotate", "config", "--factors", "sunny"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cleanmap annotate: error: --factors: unknown factor key 'sunny'") and "\n" not in err
