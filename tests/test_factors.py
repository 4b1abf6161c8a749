import pytest

from cleanmap_train import factors as F


def test_eleven_keys_in_spec_order():
    assert F.FACTOR_KEYS == (
        "blur_day", "blur_night", "blur_streetlight", "illumination", "rain", "snow", "fog",
        "sandstorm", "occlusion", "degradation", "visibility",
    )
    assert len(F.SEVERITY_KEYS) == 10 and "visibility" not in F.SEVERITY_KEYS
    assert set(F.PROMPT_ORDER) == set(F.FACTOR_KEYS)


def test_prompts_quoted_exactly():
    assert F.FACTORS["degradation"].prompt == (
        "Rate the condition of lane lines on a scale of 0 to 10, where 0 is completely worn off "
        "and 10 is perfectly clear.")
    assert F.FACTORS["fog"].prompt.startswith("Rating Lane Lines Invisibility due to Fog: [Score 0-10]")
    assert F.LANE_CLARITY_PROMPT.endswith("Rate from 0 (completely invisible) to 1 (fully visible).")
    assert F.SCENE_DESCRIPTION_PROMPT.startswith("Provide a detailed description of the scene")


def test_weights_and_symbols():
    w = F.default_weights("all")
    assert set(w) == set(F.SEVERITY_KEYS)
    assert w["sandstorm"] == 0.1 and w["blur_day"] == 0.2
    assert F.LANE_WEIGHT == 1.0
    assert F.FACTORS["blur_streetlight"].symbol == "B_NL"
    assert F.FACTORS["visibility"].symbol == "S_L"


def test_orientation_only_degradation_converts():
    flips = [k for k, f in F.FACTORS.items() if f.converts_answer]
    assert flips == ["degradation"]
    d = F.FACTORS["degradation"]
    assert d.answer_to_stored(3) == 7 and d.stored_to_answer(7) == 3
    assert F.FACTORS["visibility"].answer_to_stored(9) == 9


def test_factor_sets_and_custom_weights():
    assert F.resolve_factor_set("clear_day") == ("blur_day", "illumination", "degradation", "occlusion", "visibility")
    w = F.resolve_weights("clear_day", {"rain": 0.5, "blur_day": 0.3})
    assert w == {"blur_day": 0.3, "illumination": 0.2, "degradation": 0.2, "occlusion": 0.2, "rain": 0.5}
    with pytest.raises(ValueError, match="fogg"):
        F.resolve_weights("all", {"fogg": 0.1})
    with pytest.raises(ValueError, match=r"blur_day.*-0.1"):
        F.resolve_weights("all", {"blur_day": -0.1})
    with pytest.raises(ValueError, match="visibility"):
        F.resolve_weights("all", {"visibility": 1.0})
    with pytest.raises(ValueError, match="nope"):
        F.resolve_factor_set("nope")
