"""Instruction samples: prompts from the factor registry, answers on the prompt's scale."""

import pytest

from cleanmap_train.data.instructions import (
    LANE_CLARITY_THRESHOLD,
    TASKS,
    InstructionSample,
    instruction_samples,
)
from cleanmap_train.factors import (
    FACTORS,
    LANE_CLARITY_PROMPT,
    PROMPT_ORDER,
    SCENE_DESCRIPTION_PROMPT,
)


def full_row(**over):
    row = {"id": "r1", "description": "A straight two-lane road.", "blur_day": 10, "blur_night": 0,
           "blur_streetlight": 1, "illumination": 2, "rain": 3, "snow": 4, "fog": 5, "sandstorm": 6,
           "occlusion": 7, "degradation": 3, "visibility": 7}
    row.update(over)
    return row


def test_tasks_in_prompt_order():
    assert len(TASKS) == 13 and TASKS[0] == "description" and TASKS[-1] == "lane_clarity"
    assert TASKS[1:-1] == PROMPT_ORDER
    assert LANE_CLARITY_THRESHOLD == 5


def test_full_row_gives_13_samples_with_spoken_answers():
    samples = instruction_samples(full_row())
    assert [s.task for s in samples] == list(TASKS)
    by = {s.task: s for s in samples}
    assert by["description"] == InstructionSample("description", SCENE_DESCRIPTION_PROMPT, "A straight two-lane road.")
    assert by["blur_day"].answer == "10" and by["blur_night"].answer == "0" and by["fog"].answer == "5"
    assert by["degradation"].answer == "7"  # stored severity 3 -> "condition" answer 10 - 3
    assert by["visibility"].answer == "7"
    assert by["lane_clarity"] == InstructionSample("lane_clarity", LANE_CLARITY_PROMPT, "clear")
    for key in PROMPT_ORDER:
        assert by[key].prompt == FACTORS[key].prompt


@pytest.mark.parametrize("visibility,answer", [(0, "unclear"), (4, "unclear"), (5, "clear"), (10, "clear")])
def test_lane_clarity_threshold(visibility, answer):
    (s,) = instruction_samples(full_row(visibility=visibility), tasks=["lane_clarity"])
    assert s.answer == answer


def test_null_labels_give_no_sample_and_tasks_select():
    row = full_row(fog=None, visibility=None, description="  ")
    tasks = [s.task for s in instruction_samples(row)]
    assert "fog" not in tasks and "visibility" not in tasks and "lane_clarity" not in tasks
    assert "description" not in tasks and len(tasks) == 9
    assert [s.task for s in instruction_samples(full_row(), tasks=["visibility", "degradation"])] == [
        "visibility", "degradation"]
    assert instruction_samples({"id": "empty"}) == []


def test_bad_rows_and_tasks_are_errors():
    with pytest.raises(ValueError, match="row 'r1': occlusion=11 is outside 0..10"):
        instruction_samples(full_row(occlusion=11))
    with pytest.raises(ValueError, match="row 'r1': rain=2.5 is not an integer"):
        instruction_samples(full_row(rain=2.5))
    with pytest.raises(ValueError, match="unknown task 'glare'"):
        instruction_samples(full_row(), tasks=["glare"])


def test_samples_from_a_generated_dataset(small_ds):
    row = small_ds[0]
    samples = instruction_samples(row)
    assert len(samples) == 13  # synthetic rows have no nulls
    assert samples[0].answer == row["description"]
    assert {s.answer for s in samples[1:-1]} <= {str(i) for i in range(11)}
