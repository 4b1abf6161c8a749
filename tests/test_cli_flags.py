"""``cleanmap score``'s scoring flags are generated from ScoringConfig (cleanmap_train.cli.flags):
help, choices and type are the dataclass field's, and a flag left out keeps the stored value."""

from __future__ import annotations

import argparse

import pytest

from cleanmap_train.cli import build_parser
from cleanmap_train.cli.flags import add_config_flags, config_flag_values
from cleanmap_train.cli.score import SCORING_FLAGS
from cleanmap_train.config_fields import field_choices, field_help
from cleanmap_train.scoring.settings import ScoringConfig


def _score_actions() -> dict[str, argparse.Action]:
    parser = build_parser("score")
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a for a in sub.choices["score"]._actions}


def test_score_flags_are_the_fields():
    actions = _score_actions()
    for name in SCORING_FLAGS:
        a = actions[name]
        assert a.option_strings == ["--" + name.replace("_", "-")]
        assert a.help == field_help(ScoringConfig, name) and a.default is None
        assert a.choices == field_choices(ScoringConfig, name)
    assert actions["batch_size"].type is int and actions["device"].type is str and actions["device"].choices is None
    assert actions["variant"].choices == ("paper", "clamped")
    # run options are no config field and stay hand-written
    assert {"model", "images", "out", "no_progress", "repair_output"} <= set(actions)


def test_flags_parse_to_config_overrides(tmp_path):
    p = argparse.ArgumentParser()
    add_config_flags(p, ScoringConfig, SCORING_FLAGS)
    args = p.parse_args(["--variant", "clamped", "--batch-size", "3"])
    values = config_flag_values(args, SCORING_FLAGS)
    assert values == {"factors_set": None, "batch_size": 3, "variant": "clamped", "visibility_route": None,
                      "lane_clarity_logit": None, "dtype": None, "device": None}
    ScoringConfig(dtype="float32", factors_set="clear_day").save(tmp_path)
    cfg = ScoringConfig.for_directory(tmp_path, **values)
    assert (cfg.variant, cfg.batch_size, cfg.dtype, cfg.factors_set) == ("clamped", 3, "float32", "clear_day")
    with pytest.raises(SystemExit):
        p.parse_args(["--dtype", "fp8"])


def test_a_field_without_a_command_line_type_is_refused():
    with pytest.raises(TypeError, match="ScoringConfig.weights: no command-line type"):
        add_config_flags(argparse.ArgumentParser(), ScoringConfig, ("weights",))
