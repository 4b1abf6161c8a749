"""Generated scene descriptions: which conditions a text names, and the report's shares."""

from __future__ import annotations

import pytest
import torch

from cleanmap_train.data.describe import CONDITION_TEXT, describe_conditions, named_conditions
from cleanmap_train.evaluation.descriptions import description_report, description_table


def test_named_conditions_reads_the_generators_phrases():
    for cond in CONDITION_TEXT:
        assert named_conditions(describe_conditions("A road", cond, {"visibility": 7, "fog": 3})) == [cond]
    assert named_conditions("A road AT  NIGHT in fog.") == ["night", "fog"]
    assert named_conditions("A road with faded paint.") == []


def test_report_counts_only_the_label_and_nothing_else():
    conditions = ["fog", "fog", "night", "clear_day"]
    named = [["fog"], ["fog", "night"], [], ["clear_day"]]
    r = description_report(conditions, named)
    assert r["right"] == 0.5 and r["names_none"] == 0.25
    assert (r["majority_condition"], r["majority_share"]) == ("fog", 0.5)
    assert r["per_condition"]["fog"] == {"n": 2, "right": 0.5, "named": {"fog": 1, "fog+night": 1}}
    assert "| night | 1 | 0% | none 1 |" in description_table(r)
    with pytest.raises(ValueError, match="4 conditions but 3"):
        description_report(conditions, named[:3])


def test_generate_answers_gives_one_text_per_image():
    from cleanmap_train.model import CleanMapModel, load_architecture
    from cleanmap_train.scoring.describe import generate_answers

    torch.manual_seed(0)
    model = CleanMapModel.from_config(load_architecture("tiny"), init="random").eval()
    px = torch.rand(3, 3, 112, 112)
    texts = generate_answers(model, px, max_new_tokens=5)
    assert len(texts) == 3 and all(isinstance(t, str) for t in texts)
    assert texts == generate_answers(model, px, max_new_tokens=5)  # greedy: the same text again
    with pytest.raises(ValueError, match="max_new_tokens"):
        generate_answers(model, px, max_new_tokens=0)
