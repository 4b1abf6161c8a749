"""An ONNX student directory's ``config.json`` is untrusted input: its model file stays inside the
directory, its preprocessing is bounded, and every refusal (of the config or, by onnxruntime, of
the model file) is one ``ConfigError`` line naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cleanmap_train.config import ConfigError
from cleanmap_train.distill.onnx_scorer import OnnxStudentScorer, read_onnx_config

SIDE = 8


def _heads_model(path: Path) -> None:
    """A graph that answers ``score_logits`` (batch, 1, 11) = 0 and ``clear_logit`` (batch,) = the
    mean pixel, for ``pixel_values`` (batch, 3, 8, 8)."""
    import onnx
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["batch", 3, SIDE, SIDE])
    logits = helper.make_tensor_value_info("score_logits", TensorProto.FLOAT, ["batch", 1, 11])
    clear = helper.make_tensor_value_info("clear_logit", TensorProto.FLOAT, ["batch"])
    nodes = [
        helper.make_node("ReduceMean", ["pixel_values"], ["clear_logit"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("ReduceMean", ["pixel_values"], ["m"], axes=[1, 2, 3], keepdims=1),  # (batch, 1, 1, 1)
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Reshape", ["z", "shape"], ["z2"]),  # (batch, 1, 1)
        helper.make_node("Expand", ["z2", "out_shape"], ["score_logits"]),
    ]
    inits = [helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
             helper.make_tensor("shape", TensorProto.INT64, [3], [-1, 1, 1]),
             helper.make_tensor("out_shape", TensorProto.INT64, [3], [1, 1, 11])]
    graph = helper.make_graph(nodes, "heads", [x], [logits, clear], inits)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)]), str(path))


def _config(**changes) -> dict:
    cfg = {"model_type": "cleanmap_student_onnx", "factor_keys": ["visibility"],
           "preprocess": {"input_size": [3, SIDE, SIDE], "mean": [0.5, 0.5, 0.5], "std": [0.5, 0.5, 0.5],
                          "interpolation": "bilinear", "crop_mode": "squash"},
           "onnx": {"file": "model.onnx"}}
    for key, value in changes.items():
        section, _, name = key.partition("__")
        if name:
            cfg[section][name] = value
        else:
            cfg[section] = value
    return cfg


@pytest.fixture()
def student(tmp_path):
    d = tmp_path / "student"
    d.mkdir()
    _heads_model(d / "model.onnx")
    _heads_model(tmp_path / "outside.onnx")
    (d / "config.json").write_text(json.dumps(_config()))
    (d / "scoring_config.json").write_text(json.dumps({"factors_set": ["visibility"], "weights": {}}))
    return d


def _write(d: Path, cfg) -> None:
    (d / "config.json").write_text(json.dumps(cfg) if not isinstance(cfg, str) else cfg)


def test_a_good_directory_loads_and_scores(student):
    from cleanmap_train.scoring.settings import ScoringConfig

    scorer = OnnxStudentScorer(student, ScoringConfig(factors_set=("visibility",)), threads=1)
    probs, c_l = scorer.stored_distributions(np.zeros((2, 3, SIDE, SIDE), np.float32))
    assert probs.shape == (2, 1, 11) and np.allclose(probs, 1 / 11) and np.allclose(c_l, 0.5)


@pytest.mark.parametrize("file", ["../outside.onnx", "ABS"])
def test_a_model_file_outside_the_directory_is_refused(student, file):
    file = str(student.parent / "outside.onnx") if file == "ABS" else file
    _write(student, _config(onnx={"file": file}))
    with pytest.raises(ConfigError) as err:
        OnnxStudentScorer(student)
    message = str(err.value)
    assert message.startswith(f"{student / 'config.json'}: onnx.file {file!r} ")
    assert ("leads outside" in message) if file.startswith("..") else ("is an absolute path" in message)
    assert "\n" not in message


@pytest.mark.parametrize(("cfg", "says"), [
    (_config(preprocess__input_size=[3, 40000, 40000]), "preprocess.input_size side 40000 is outside 8..1024 px"),
    (_config(preprocess__input_size=[3, 8]), "preprocess.input_size must be [3, S, S]"),
    (_config(preprocess__input_size=[3, 8, 16]), "preprocess.input_size must be [3, S, S]"),
    (_config(preprocess__mean=[0.5, "x", 0.5]), "preprocess.mean must be three finite numbers"),
    (_config(preprocess__std=[0.5, 0.0, 0.5]), "preprocess.std must be positive"),
    (_config(preprocess__interpolation="cubic-ish"), "interpolation 'cubic-ish' is not one of"),
    ({k: v for k, v in _config().items() if k != "preprocess"}, "preprocess must be an object"),
    ({k: v for k, v in _config().items() if k != "onnx"}, "onnx.file must name the model file"),
    (_config(factor_keys=[]), "factor_keys must be a non-empty list"),
    ('{"model_type": "cleanmap_student_onnx", "a": ' + "[" * 100_000, "not valid JSON (line 1: nested deeper"),
])
def test_a_malformed_config_is_one_line(student, cfg, says):
    _write(student, cfg)
    with pytest.raises(ConfigError) as err:
        OnnxStudentScorer(student)
    assert says in str(err.value) and str(student / "config.json") in str(err.value)
    assert "\n" not in str(err.value)


def test_a_config_that_is_not_utf8_is_one_line(student):
    (student / "config.json").write_bytes(b'{"model_type": "caf\xe9"}')
    with pytest.raises(ConfigError, match=r"config.json: not UTF-8 text \(byte 0xe9 at line 1\)"):
        read_onnx_config(student)


def test_a_model_file_onnxruntime_refuses_is_one_line(student):
    (student / "model.onnx").write_bytes(b"not a protobuf at all")
    with pytest.raises(ConfigError) as err:
        OnnxStudentScorer(student)
    assert str(err.value).startswith(f"{student / 'model.onnx'}: onnxruntime cannot load the model named in ")
    assert "\n" not in str(err.value) and len(str(err.value)) < 600


def _huge_graph(path: Path) -> None:
    """Valid outputs, but a ConstantOfShape of 40000 x 40000 floats (6.4 GB) on the way."""
    import onnx
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["batch", 3, SIDE, SIDE])
    logits = helper.make_tensor_value_info("score_logits", TensorProto.FLOAT, None)
    clear = helper.make_tensor_value_info("clear_logit", TensorProto.FLOAT, None)
    nodes = [helper.make_node("ConstantOfShape", ["big_shape"], ["big"],
                              value=helper.make_tensor("v", TensorProto.FLOAT, [1], [0.0])),
             helper.make_node("ReduceMean", ["big"], ["clear_logit"], keepdims=0),
             helper.make_node("ReduceMean", ["pixel_values"], ["score_logits"], axes=[1, 2, 3], keepdims=1)]
    inits = [helper.make_tensor("big_shape", TensorProto.INT64, [2], [40000, 40000])]
    graph = helper.make_graph(nodes, "huge", [x], [logits, clear], inits)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)]), str(path))


def test_a_graph_that_makes_a_huge_tensor_fails_in_one_line_within_the_arena(student):
    """The session's arena refuses the 6.4 GB tensor before it is allocated (without the cap the
    run allocates it and succeeds)."""
    _huge_graph(student / "model.onnx")
    scorer = OnnxStudentScorer(student, threads=1)
    with pytest.raises(ConfigError) as err:
        scorer.stored_distributions(np.zeros((1, 3, SIDE, SIDE), np.float32))
    assert str(err.value).startswith(f"{student / 'model.onnx'}: onnxruntime could not run the model (")
    assert "Available memory of" in str(err.value) and "may use at most 4 GiB" in str(err.value)
    assert "\n" not in str(err.value)
