"""hf_vlm directories are untrusted input: a saved directory, or the local weights directory an
architecture names, whose config names custom code (``auto_map``) is refused in one line naming the
file and the key, before transformers reads it and without running the directory's Python."""

from __future__ import annotations

import copy
import dataclasses
import json

import pytest
import torch

from cleanmap_train.model.hf_vlm import HFVLMModel
from cleanmap_train.model.hf_vlm_config import load_hf_vlm_architecture
from cleanmap_train.model.trust import UntrustedModelError

EVIL = "import pathlib\npathlib.Path({marker!r}).write_text('ran')\n"
AUTO_MAP = {"AutoConfig": "evil.EvilConfig", "AutoModelForImageTextToText": "evil.EvilModel"}


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A tiny random hf_vlm model saved with its base, and the same base as a plain transformers directory."""
    torch.manual_seed(0)
    model = HFVLMModel.from_config(load_hf_vlm_architecture("tiny_idefics3")).eval()
    root = tmp_path_factory.mktemp("hf_vlm_trust")
    model.save_pretrained(root / "saved", include_base=True)
    copy.deepcopy(model.vlm).unload().save_pretrained(str(root / "snapshot"))
    model.processor.save_pretrained(str(root / "snapshot"))
    return model.config, root


def _plant(directory, config_name, tmp_path):
    marker = tmp_path / "marker"
    (directory / "evil.py").write_text(EVIL.format(marker=str(marker)))
    path = directory / config_name
    cfg = json.loads(path.read_text())
    cfg["auto_map"] = AUTO_MAP
    path.write_text(json.dumps(cfg))
    return marker, path


def _one_line(e: pytest.ExceptionInfo, path) -> str:
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: names custom code (key 'auto_map')")
    return msg


def test_saved_directory_naming_custom_code_is_refused(saved, tmp_path):
    import shutil

    _, root = saved
    d = tmp_path / "saved"
    shutil.copytree(root / "saved", d)
    assert HFVLMModel.from_pretrained(d).config.name == "tiny_idefics3"  # the untouched copy opens
    marker, path = _plant(d / "base", "config.json", tmp_path)
    with pytest.raises(UntrustedModelError) as e:
        HFVLMModel.from_pretrained(d)
    _one_line(e, path)
    assert not marker.exists()


def test_architecture_naming_a_local_directory_with_custom_code_is_refused(saved, tmp_path):
    import shutil

    cfg, root = saved
    snap = tmp_path / "snapshot"
    shutil.copytree(root / "snapshot", snap)
    marker, path = _plant(snap, "config.json", tmp_path)
    pretrained = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, name_or_path=str(snap)),
                                     processor=dataclasses.replace(cfg.processor, tiny=None))
    with pytest.raises(UntrustedModelError) as e:
        HFVLMModel.from_config(pretrained, init="pretrained")
    _one_line(e, path)
    assert not marker.exists()


def _padded(cfg: dict, size: int) -> str:
    """``cfg`` as JSON padded with spaces to ``size`` bytes (still valid JSON)."""
    text = json.dumps(cfg)
    return text[:-1] + " " * (size - len(text)) + "}"


def test_a_config_too_large_to_check_is_refused_and_a_large_tokenizer_json_is_not(tmp_path):
    from cleanmap_train.model.trust import MAX_CONFIG_BYTES, check_model_directory

    d = tmp_path / "model"
    d.mkdir()
    (d / "tokenizer.json").write_text(_padded({"model": {}}, MAX_CONFIG_BYTES + 10))  # data, not a config
    (d / "config.json").write_text(json.dumps({"model_type": "llama"}))
    check_model_directory(d)
    (d / "config.json").write_text(_padded({"model_type": "llama", "auto_map": AUTO_MAP}, MAX_CONFIG_BYTES + 1))
    with pytest.raises(UntrustedModelError) as e:
        check_model_directory(d)
    assert str(e.value) == (f"{d / 'config.json'}: {MAX_CONFIG_BYTES + 1} bytes, too large to check for custom "
                            f"code (a config holds at most {MAX_CONFIG_BYTES} bytes)")


def test_saved_directory_with_a_padded_config_naming_custom_code_is_refused(saved, tmp_path):
    import shutil

    from cleanmap_train.model.trust import MAX_CONFIG_BYTES

    _, root = saved
    d = tmp_path / "saved"
    shutil.copytree(root / "saved", d)
    marker, path = _plant(d / "base", "config.json", tmp_path)
    path.write_text(_padded(json.loads(path.read_text()), MAX_CONFIG_BYTES + 1))
    with pytest.raises(UntrustedModelError, match=r"config.json: \d+ bytes, too large to check for custom code"):
        HFVLMModel.from_pretrained(d)
    assert not marker.exists()
