"""Which errors ``cleanmap`` reports as usage errors (one line, exit 2) and which propagate.

A :class:`~cleanmap_train.config.ConfigError` (a wrong recipe, config file or model directory
config) and the CLI's own ``UsageError`` are usage errors; any other exception raised in training
or model loading (a ``ValueError`` deep in a model) is a bug and keeps its traceback.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

import cleanmap_train.train as train_package
from cleanmap_train.cli import main
from cleanmap_train.config import ConfigError
from cleanmap_train.scoring import loaders

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "recipes" / "tiny_cpu.yaml"


@pytest.fixture
def data_dir(tmp_path):
    """A directory the CLI accepts as ``--data`` (training itself is replaced in these tests)."""
    d = tmp_path / "data"
    d.mkdir()
    (d / "state.json").write_text("{}")  # what marks a save_to_disk folder
    return d


def _train(tmp_path, data_dir) -> int:
    return main(["train", "--config", str(TINY), "--data", str(data_dir), "--output-dir", str(tmp_path / "run")])


def test_train_config_error_in_training_is_one_line_exit_2(tmp_path, data_dir, monkeypatch, capsys):
    def config_error(recipe, resume=None):
        raise ConfigError("distill.teacher /nowhere: not an exported model directory (no config.json)")

    monkeypatch.setattr(train_package, "train", config_error)
    assert _train(tmp_path, data_dir) == 2
    assert capsys.readouterr().err == ("cleanmap train: error: distill.teacher /nowhere: not an exported model "
                                       "directory (no config.json)\n")


@pytest.mark.parametrize("error", [ValueError, FileNotFoundError, RuntimeError])
def test_train_internal_error_propagates(tmp_path, data_dir, monkeypatch, capsys, error):
    def internal(recipe, resume=None):
        raise error("mat1 and mat2 shapes cannot be multiplied (4x8 and 16x2)")

    monkeypatch.setattr(train_package, "train", internal)
    with pytest.raises(error, match="shapes cannot be multiplied"):
        _train(tmp_path, data_dir)
    assert "usage" not in capsys.readouterr().err


def test_train_recipe_error_is_one_line_exit_2(tmp_path, data_dir, capsys):
    assert main(["train", "--config", str(TINY), "--data", str(data_dir), "optim.lr=-1.0"]) == 2
    assert capsys.readouterr().err == f"cleanmap train: error: {TINY}: optim: optim.lr must be > 0, got -1.0\n"


def _score_images(tmp_path) -> tuple[Path, Path]:
    model = tmp_path / "model"
    model.mkdir()
    (model / "config.json").write_text(json.dumps({"model_type": "cleanmap_mllm"}))  # no weights section
    images = tmp_path / "images"
    images.mkdir()
    Image.new("RGB", (8, 8)).save(images / "a.png")
    return model, images


def test_a_model_directory_without_weights_is_one_line_exit_2(tmp_path):
    """The real command: a model directory from elsewhere is input, and a broken one is refused in one line."""
    model, images = _score_images(tmp_path)
    r = subprocess.run([sys.executable, "-m", "cleanmap_train", "score", "--model", str(model), "--images",
                        str(images), "--out", str(tmp_path / "o.jsonl"), "--device", "cpu", "--no-progress"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().endswith("config.json: no 'weights' section; was it written by CleanMapModel.save_pretrained?")


def test_internal_error_prints_a_traceback_from_the_command_line(tmp_path):
    """The real entry point in its own process: a ValueError that is no config error (a bug deep in a
    loader, put there by the test) ends with a traceback and exit 1, not a usage error."""
    model, images = _score_images(tmp_path)
    boom = ("import sys, cleanmap_train.scoring as s\n"
            "def load_scorer(*a, **k): raise ValueError('mat1 and mat2 shapes cannot be multiplied')\n"
            "s.load_scorer = load_scorer\n"
            "from cleanmap_train.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    r = subprocess.run([sys.executable, "-c", boom, "score", "--model", str(model), "--images", str(images),
                        "--out", str(tmp_path / "o.jsonl"), "--device", "cpu", "--no-progress"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 1, r.stderr
    assert "Traceback (most recent call last)" in r.stderr and "usage error" not in r.stderr
    assert "ValueError: mat1 and mat2 shapes cannot be multiplied" in r.stderr


@pytest.fixture
def score_args(tmp_path):
    """``cleanmap score`` arguments over a one-image folder and a model directory of type ``test_type``."""
    model = tmp_path / "model"
    model.mkdir()
    (model / "config.json").write_text(json.dumps({"model_type": "test_type"}))
    images = tmp_path / "images"
    images.mkdir()
    Image.new("RGB", (8, 8)).save(images / "a.png")
    return ["score", "--model", str(model), "--images", str(images), "--out", str(tmp_path / "o.jsonl"),
            "--device", "cpu", "--no-progress"]


def test_score_unknown_model_type_is_one_line_exit_2(score_args, capsys):
    assert main(score_args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"cleanmap score: error: --model {score_args[2]}: ")
    assert "no scorer registered for model_type 'test_type'" in err


def test_score_config_error_of_the_loader_is_exit_2_and_any_other_propagates(score_args, monkeypatch, capsys):
    def config_error(directory, config, device):
        raise ConfigError(f"{directory}/config.json: hidden_size: expected an integer")

    monkeypatch.setitem(loaders._LOADERS, "test_type", config_error)
    assert main(score_args) == 2
    assert "hidden_size: expected an integer" in capsys.readouterr().err

    def internal(directory, config, device):
        raise ValueError("size mismatch for projector.proj.weight")

    monkeypatch.setitem(loaders._LOADERS, "test_type", internal)
    with pytest.raises(ValueError, match="size mismatch"):
        main(score_args)


def test_data_synth_refuses_a_yaml_alias_bomb_in_one_line(tmp_path, capsys):
    bomb = tmp_path / "bomb.yaml"  # 9 levels of 9 aliases: 1 KB that expands to 9 ** 9 leaves
    bomb.write_text("a0: &a0 [x]\n" + "".join(f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 9)}]\n" for k in range(1, 10))
                    + "n: *a9\n")
    assert main(["data", "synth", "--config", str(bomb), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"cleanmap data: error: {bomb}: line 1: YAML anchors and aliases (&name, *name) are not read; "
                   "write the value out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("error,cause", [
    # what safetensors, torch.save and pyarrow raise when the disk fills (or a file-size limit hits)
    (RuntimeError("Error while serializing: I/O error: No space left on device (os error 28)"),
     "No space left on device"),
    (RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 1974272 vs 1974164"),
     "torch could not write the whole file: a full disk or a file-size limit"),
    (OSError(27, "File too large"), "File too large"),
])
def test_a_write_the_disk_refused_in_training_is_one_line_exit_1(tmp_path, data_dir, monkeypatch, capsys, error,
                                                                 cause):
    def full(recipe, resume=None):
        (tmp_path / "run" / "checkpoint-2").mkdir(parents=True)
        (tmp_path / "run" / "checkpoint-2" / "trainer_state.json").write_text("{}")
        raise error

    monkeypatch.setattr(train_package, "train", full)
    assert _train(tmp_path, data_dir) == 1
    assert capsys.readouterr().err == (f"cleanmap train: error: {tmp_path / 'run'}: cannot write ({cause}); kept "
                                       f"{tmp_path / 'run' / 'checkpoint-2'}; make room and rerun the same command "
                                       "with --resume to continue from it\n")


def test_other_errors_that_mention_writing_still_propagate(tmp_path, data_dir, monkeypatch):
    def internal(recipe, resume=None):
        raise RuntimeError("[enforce fail at inline_container.cc:319] . file not found: archive/data.pkl")

    monkeypatch.setattr(train_package, "train", internal)
    with pytest.raises(RuntimeError, match="file not found"):
        _train(tmp_path, data_dir)


@pytest.mark.parametrize("override,problem", [
    ("optim.lr=[1,", "line 1, column 4: expected the node content, but found '<stream end>' (while parsing a "
                     "flow node)"),
    ("run.seed={a: 1", "line 1, column 6: expected ',' or '}', but got '<stream end>' (while parsing a flow "
                       "mapping)"),
])
def test_a_malformed_override_value_is_one_line_exit_2(tmp_path, data_dir, capsys, override, problem):
    assert main(["train", "--config", str(TINY), "--data", str(data_dir), override]) == 2
    assert capsys.readouterr().err == f"cleanmap train: error: override {override!r}: not valid YAML: {problem}\n"
    assert main(["fusion", "run", "--prior", str(tmp_path / "p.geojson"), "--local-maps", str(tmp_path / "l.geojson"),
                 "--out", str(tmp_path / "u.geojson"), "--set", override]) == 2
    assert capsys.readouterr().err == f"cleanmap fusion: error: override {override!r}: not valid YAML: {problem}\n"


def test_overwrite_refuses_an_output_dir_that_holds_the_dataset(tmp_path, monkeypatch, capsys):
    """--overwrite deletes what the output directory holds: the dataset inside it would go too."""
    out = tmp_path / "run"
    data = out / "data"
    data.mkdir(parents=True)
    (data / "state.json").write_text("{}")
    monkeypatch.setattr(train_package, "train", lambda recipe, resume=None: pytest.fail("trained"))
    assert main(["train", "--config", str(TINY), "--data", str(data), "--output-dir", str(out), "--overwrite"]) == 2
    assert capsys.readouterr().err == (f"cleanmap train: error: --output-dir {out} holds the --data input {data}; "
                                       "writing it would destroy that input: give another --output-dir\n")
    assert (data / "state.json").read_text() == "{}"


def test_a_data_path_that_is_no_saved_dataset_is_one_line_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(train_package, "train", lambda recipe, resume=None: pytest.fail("trained"))
    empty = tmp_path / "empty"
    empty.mkdir()
    for data in (empty, TINY):
        assert main(["train", "--config", str(TINY), "--data", str(data), "--output-dir", str(tmp_path / "run")]) == 2
        assert capsys.readouterr().err == (f"cleanmap train: error: data {data}: not a dataset saved with "
                                           "save_to_disk (no state.json or dataset_dict.json); make one with "
                                           "cleanmap data synth, import or degrade\n")
    assert not (tmp_path / "run").exists()


def test_ctrl_c_in_train_is_one_line_exit_130_saying_what_was_kept(tmp_path, data_dir, monkeypatch, capsys):
    from cleanmap_train.train.checkpoint import STATE_NAME

    def interrupted(recipe, resume=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_package, "train", interrupted)
    assert _train(tmp_path, data_dir) == 130
    assert capsys.readouterr().err == ("cleanmap train: interrupted (Ctrl-C); no checkpoint was complete; rerun with "
                                       "--overwrite to start again\n")

    def interrupted_after_a_checkpoint(recipe, resume=None):
        (tmp_path / "run" / "checkpoint-3").mkdir(parents=True)
        (tmp_path / "run" / "checkpoint-3" / STATE_NAME).write_text("{}")
        raise KeyboardInterrupt

    monkeypatch.setattr(train_package, "train", interrupted_after_a_checkpoint)
    assert main(["train", "--config", str(TINY), "--data", str(data_dir), "--output-dir", str(tmp_path / "run"),
                 "--overwrite"]) == 130
    assert capsys.readouterr().err == (f"cleanmap train: interrupted (Ctrl-C); kept {tmp_path / 'run' / 'checkpoint-3'}; "
                                       "rerun the same command with --resume to continue from it\n")


def test_ctrl_c_in_score_is_one_line_exit_130_saying_what_was_kept(tmp_path, monkeypatch, capsys):
    from cleanmap_train.scoring.settings import ScoringConfig

    class Stand_in:  # noqa: N801 - a scorer that never scores
        config = ScoringConfig(factors_set=("visibility",), device="cpu")
        device = "cpu"

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    model, images = _score_images(tmp_path)
    monkeypatch.setattr("cleanmap_train.scoring.load_scorer", lambda *a, **k: Stand_in())
    monkeypatch.setattr("cleanmap_train.scoring.score_dataset", interrupted)
    out = tmp_path / "o.jsonl"
    assert main(["score", "--model", str(model), "--images", str(images), "--out", str(out), "--no-progress"]) == 130
    assert capsys.readouterr().err == (f"cleanmap score: interrupted (Ctrl-C); the rows scored so far are in {out} "
                                       "(or its shard journals); rerun the same command to score the rest\n")


def test_ctrl_c_in_export_says_the_earlier_export_is_unchanged(tmp_path):
    from cleanmap_train.cli import build_parser, interrupted_line

    out = tmp_path / "export"
    args = build_parser("export").parse_args(["export", "--checkpoint", str(tmp_path / "c"), "--out", str(out)])
    assert interrupted_line(args) == ("interrupted (Ctrl-C); nothing was written (an export is moved to "
                                      f"{out} only when complete)")
    out.mkdir()
    assert interrupted_line(args).startswith("interrupted (Ctrl-C); the earlier export is unchanged")
