"""Field metadata of the config dataclasses: help and choices written once, read by the docstring,
the validation and the CLI (cleanmap_train.config_fields)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import pytest

from cleanmap_train.config_fields import check_choices, document_fields, field_choices, field_help
from cleanmap_train.factors import FACTOR_SETS
from cleanmap_train.scoring import settings
from cleanmap_train.scoring.settings import ScoringConfig


@document_fields
@dataclass
class Example:
    """An example config."""

    mode: Literal["a", "b"] = field(default="a", metadata={"help": "how it runs"})
    size: int | None = field(default=None, metadata={"help": "how big."})
    name: str = "x"
    level: Literal["low", "high"] | None = None


def test_help_choices_and_docstring_come_from_the_fields():
    assert field_help(Example, "mode") == "how it runs"
    assert field_choices(Example, "mode") == ("a", "b") and field_choices(Example, "level") == ("low", "high")
    assert field_choices(Example, "size") is None
    assert Example.__doc__ == ("An example config.\n\n    Attributes:\n        mode: how it runs. One of: a, b.\n"
                               "        size: how big.\n")
    with pytest.raises(KeyError, match="Example.name: no metadata"):
        field_help(Example, "name")
    with pytest.raises(KeyError, match="no field 'nope'"):
        field_choices(Example, "nope")


def test_check_choices_validates_literal_fields():
    check_choices(Example(level=None))
    with pytest.raises(ValueError, match=r"mode must be one of \('a', 'b'\), got 'c'"):
        check_choices(Example(mode="c"))
    with pytest.raises(ValueError, match=r"level must be one of \('low', 'high'\), got 'mid'"):
        check_choices(Example(level="mid"))


def test_every_scoring_field_has_help_and_the_tuples_are_the_types():
    for f in dataclasses.fields(ScoringConfig):
        assert field_help(ScoringConfig, f.name), f.name
        assert f"        {f.name}: " in ScoringConfig.__doc__, f.name
    assert settings.VISIBILITY_ROUTES == ("c_l", "distribution")
    assert settings.LANE_CLARITY_LOGITS == ("raw", "log_odds")
    assert settings.DTYPES == ("auto", "float32", "bfloat16", "float16")
    assert field_choices(ScoringConfig, "variant") == ("paper", "clamped")
    assert field_choices(ScoringConfig, "factors_set") == tuple(FACTOR_SETS)
    for name, value in (("variant", "x"), ("visibility_route", "x"), ("lane_clarity_logit", "x"), ("dtype", "fp8")):
        with pytest.raises(ValueError, match=f"{name} must be one of"):
            ScoringConfig(**{name: value})
