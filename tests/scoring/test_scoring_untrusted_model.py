"""A model directory is untrusted input: no custom code, no pickles, no path out of it, no half-made
export; each is one line and exit 2 from ``cleanmap score``, before any weights load."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys

import pytest
import torch

from cleanmap_train.cli import main
from cleanmap_train.model.llm import build_llm
from cleanmap_train.model.trust import ModelDirectoryError, UntrustedModelError
from cleanmap_train.scoring import load_scorer
from cleanmap_train.scoring.loaders import UNVERIFIED_NAME

EVIL = "import pathlib\npathlib.Path({marker!r}).write_text('ran')\n"


@pytest.fixture()
def model_dir(checkpoint, tmp_path):
    d = tmp_path / "model"
    shutil.copytree(checkpoint / "model", d)
    return d


@pytest.fixture()
def images(tmp_path):
    from cleanmap_train.scoring.export import probe_images

    d = tmp_path / "imgs"
    d.mkdir()
    probe_images(1)[0].save(d / "p0.png")
    return d


def _score(model, images, out, capsys) -> tuple[int, str]:
    rc = main(["score", "--model", str(model), "--images", str(images), "--out", str(out), "--no-progress"])
    return rc, capsys.readouterr().err.strip()


def _plant_remote_code(d, tmp_path, where: str):
    marker = tmp_path / "marker"
    (d / "llm_base" / "evil.py").write_text(EVIL.format(marker=str(marker)))
    path = d / where
    cfg = json.loads(path.read_text())
    if where.endswith("llm_base/config.json"):
        cfg["model_type"] = "evil_llm"
    cfg["auto_map"] = {"AutoConfig": "evil.EvilConfig", "AutoModelForCausalLM": "evil.EvilModel",
                       "AutoTokenizer": ["evil.EvilTokenizer", None]}
    path.write_text(json.dumps(cfg))
    return marker, path


@pytest.mark.parametrize("where", ["llm_base/config.json", "tokenizer/tokenizer_config.json"])
def test_a_config_naming_custom_code_is_refused_in_one_line(model_dir, tmp_path, images, capsys, where):
    marker, path = _plant_remote_code(model_dir, tmp_path, where)
    with pytest.raises(UntrustedModelError) as err:
        load_scorer(model_dir)
    assert str(err.value) == (f"{path}: names custom code (key 'auto_map'); a model directory's own Python "
                              "is never run (trust_remote_code=False)")
    rc, stderr = _score(model_dir, images, tmp_path / "s.jsonl", capsys)
    assert rc == 2 and stderr == f"cleanmap score: error: --model {model_dir}: {err.value}"
    assert not marker.exists() and not (tmp_path / "s.jsonl").exists()


def test_the_llm_loader_itself_passes_trust_remote_code_false(model_dir, tmp_path, monkeypatch):
    """Past the directory check too, transformers is told never to run the directory's code."""
    import cleanmap_train.model.mllm as mllm

    marker, _ = _plant_remote_code(model_dir, tmp_path, "llm_base/config.json")
    monkeypatch.setattr(mllm, "check_model_directory", lambda d: None)
    from cleanmap_train.model.configs import config_from_dict

    data = json.loads((model_dir / "config.json").read_text())
    data.pop("weights")
    arch = config_from_dict(data, "config.json")
    monkeypatch.setattr(sys, "stdin", None)  # no prompt may be answered
    with pytest.raises(ValueError, match="trust_remote_code"):
        build_llm(arch, "pretrained", source=model_dir / "llm_base")
    assert not marker.exists()


def test_pickled_weights_are_refused_before_anything_unpickles_them(model_dir, tmp_path, images, capsys):
    from safetensors.torch import load_file

    state = load_file(str(model_dir / "llm_base" / "model.safetensors"))
    (model_dir / "llm_base" / "model.safetensors").unlink()
    torch.save(state, model_dir / "llm_base" / "pytorch_model.bin")
    rc, stderr = _score(model_dir, images, tmp_path / "s.jsonl", capsys)
    assert rc == 2 and len(stderr.splitlines()) == 1
    assert stderr == (f"cleanmap score: error: --model {model_dir}: {model_dir / 'llm_base' / 'pytorch_model.bin'}: "
                      "pickled weights are not loaded (unpickling can run code); give the weights as safetensors")


@pytest.mark.parametrize("victim", ["vision_tower.safetensors", "llm_base/model.safetensors",
                                    "adapter/projector.safetensors", "adapter/adapter_model.safetensors"])
def test_corrupt_weights_are_one_line_naming_the_file(model_dir, tmp_path, images, capsys, victim):
    path = model_dir / victim
    path.write_bytes(path.read_bytes()[:200])  # cut short
    with pytest.raises(ModelDirectoryError) as err:
        load_scorer(model_dir)
    assert str(path.parent if victim.startswith(("llm_base", "adapter/adapter")) else path) in str(err.value)
    rc, stderr = _score(model_dir, images, tmp_path / "s.jsonl", capsys)
    assert rc == 2 and "Traceback" not in stderr  # transformers' progress bar may come before the one line
    assert stderr.splitlines()[-1].startswith(f"cleanmap score: error: --model {model_dir}: ")


def test_weight_paths_of_config_json_stay_inside_the_directory(model_dir, tmp_path):
    shutil.copy(model_dir / "vision_tower.safetensors", tmp_path / "elsewhere.safetensors")
    cfg = json.loads((model_dir / "config.json").read_text())
    cfg["weights"]["vision_tower"] = "../elsewhere.safetensors"
    (model_dir / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ModelDirectoryError, match=r"weights.vision_tower '../elsewhere.safetensors' leads outside"):
        load_scorer(model_dir)


def test_an_unverified_export_is_not_a_model(model_dir, tmp_path, images, capsys):
    (model_dir / UNVERIFIED_NAME).write_text("")
    with pytest.raises(ModelDirectoryError, match="an export that has not passed its parity check"):
        load_scorer(model_dir)
    rc, stderr = _score(model_dir, images, tmp_path / "s.jsonl", capsys)
    assert rc == 2 and "has not passed its parity check" in stderr


@pytest.mark.slow
def test_kill_9_of_export_leaves_a_directory_that_score_refuses(checkpoint, tmp_path, images, capsys, wait_for):
    out = tmp_path / "exp"
    tmp = tmp_path / "exp.export-tmp"
    proc = subprocess.Popen([sys.executable, "-m", "cleanmap_train", "export", "--checkpoint", str(checkpoint),
                             "--out", str(out)], stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, HF_HUB_OFFLINE="1"))
    try:
        wait_for(lambda: (tmp / "config.json").is_file(), "the export's config.json", proc, timeout=120)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert not out.exists() and (tmp / UNVERIFIED_NAME).is_file()
    rc, stderr = _score(tmp, images, tmp_path / "s.jsonl", capsys)
    assert rc == 2 and "has not passed its parity check" in stderr and not (tmp_path / "s.jsonl").exists()


@pytest.mark.parametrize("value,got", [("abc", "str"), (None, "NoneType"), (1.5, "float")])
def test_a_wrong_type_in_the_llm_config_is_one_line_naming_the_file(model_dir, tmp_path, images, capsys, value, got):
    """transformers' own validation of ``llm_base/config.json`` ran deep in loading, with a traceback."""
    path = model_dir / "llm_base" / "config.json"
    cfg = json.loads(path.read_text())
    cfg["hidden_size"] = value
    path.write_text(json.dumps(cfg))
    with pytest.raises(ModelDirectoryError) as err:
        load_scorer(model_dir)
    assert str(err.value) == (f"{path}: not a valid 'llama' config (Validation error for field 'hidden_size': "
                              f"TypeError: Field 'hidden_size' expected int, got {got} (value: {value!r}))")
    rc, stderr = _score(model_dir, images, tmp_path / "s.jsonl", capsys)
    assert rc == 2 and stderr == f"cleanmap score: error: --model {model_dir}: {err.value}"
    assert not (tmp_path / "s.jsonl").exists()
