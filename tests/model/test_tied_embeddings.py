"""An LLM whose LM head is its input embedding matrix (``tie_word_embeddings: true``, as SmolLM2,
TinyLlama-class and Qwen2/Gemma-2B-class models): every save path writes one copy, the tie comes
back on load, and checkpoints, exports (merged and unmerged) and scores agree with the model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors import safe_open

from cleanmap_train.model import CleanMapModel, load_architecture
from cleanmap_train.model.hf_vlm import HFVLMModel
from cleanmap_train.model.hf_vlm_config import load_hf_vlm_architecture
from cleanmap_train.model.tied import check_tied_embeddings, embeddings_tied, untied_state
from cleanmap_train.scoring import ScoringConfig, export_checkpoint, load_scorer
from cleanmap_train.scoring.export import probe_images

TIED = {"llm": {"config": {"tie_word_embeddings": True}}}


def tied_model(modules_to_save=(), seed=0) -> CleanMapModel:
    cfg = load_architecture("tiny", dict(TIED, lora={"modules_to_save": list(modules_to_save)}))
    torch.manual_seed(seed)
    model = CleanMapModel.from_config(cfg, init="random")
    with torch.no_grad():  # stands in for training: every trained tensor moved
        for p in model.parameters():
            if p.requires_grad:
                p.add_(0.05 * torch.randn_like(p))
    return model.eval()


def is_tied(model: CleanMapModel) -> bool:
    return embeddings_tied(model.base_llm)


def stored_keys(path) -> set[str]:
    with safe_open(str(path), "pt") as f:
        return set(f.keys())


@pytest.mark.parametrize("modules_to_save", [(), ("embed_tokens", "lm_head")])
def test_every_save_path_writes_one_copy_and_restores_the_tie(tmp_path, modules_to_save, score_matrix):
    model = tied_model(modules_to_save)
    assert is_tied(model)  # peft keeps a trained embedding and head one matrix (ensure_weight_tying)
    images = probe_images(2)
    before = score_matrix(model, images)
    for name, include_base in (("checkpoint", False), ("export", True)):
        d = model.save_pretrained(tmp_path / name, include_base=include_base)
        keys = stored_keys(d / "llm_base" / "model.safetensors")
        assert "model.embed_tokens.weight" in keys and "lm_head.weight" not in keys  # one copy on disk
        loaded = CleanMapModel.from_pretrained(d)
        assert is_tied(loaded)
        np.testing.assert_array_equal(score_matrix(loaded, images), before)
    model.merge_lora()
    merged = CleanMapModel.from_pretrained(model.save_pretrained(tmp_path / "merged"))
    assert is_tied(merged) and merged.lora_merged
    np.testing.assert_allclose(score_matrix(merged, images), before, atol=1e-6, rtol=0)


def test_a_shared_tensor_other_than_the_tied_head_is_refused():
    model = tied_model()
    base = model.base_llm
    state = {"model.embed_tokens.weight": base.model.embed_tokens.weight, "lm_head.weight": base.lm_head.weight}
    assert list(untied_state(state, base)) == ["model.embed_tokens.weight"]
    base.config.tie_word_embeddings = False
    with pytest.raises(ValueError, match="share one tensor"):
        untied_state(state, base)
    base.config.tie_word_embeddings = True
    base.lm_head.weight = torch.nn.Parameter(base.lm_head.weight.detach().clone())  # came back untied
    with pytest.raises(ValueError, match="holds two matrices"):
        check_tied_embeddings(base, "the test model")


def test_export_writer_failure_is_one_line(tmp_path, monkeypatch):
    from cleanmap_train.scoring.export import ExportError

    model = tied_model()
    model.save_pretrained(tmp_path / "final")

    def refuse(*a, **k):
        raise RuntimeError("Some tensors share memory, this will lead to duplicate memory on disk\nand more")

    monkeypatch.setattr("cleanmap_train.model.mllm.save_file", refuse)
    with pytest.raises(ExportError) as e:
        export_checkpoint(tmp_path / "final", tmp_path / "out", device="cpu")
    assert "\n" not in str(e.value) and "cannot write the export" in str(e.value) and "share memory" in str(e.value)
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob("*.export-tmp"))


@pytest.mark.parametrize("name", ["tiny_llava", "tiny_qwen2_vl"])
def test_tied_hf_vlm_saves_exports_and_scores(name, tmp_path):
    overrides = {"model": {"config": {"tie_word_embeddings": True, "text_config": {"tie_word_embeddings": True}}}}
    if name == "tiny_qwen2_vl":
        overrides["model"]["config"]["text_config"] = {"tie_word_embeddings": True}
    torch.manual_seed(0)
    model = HFVLMModel.from_config(load_hf_vlm_architecture(name, overrides))
    with torch.no_grad():
        for p in model.parameters():
            if p.requires_grad:
                p.add_(torch.randn_like(p) * 0.3)
    vlm = model.vlm.get_base_model()
    assert vlm.get_output_embeddings().weight is vlm.get_input_embeddings().weight
    model.eval().save_pretrained(tmp_path / "final")
    for merge in (False, True):
        out = tmp_path / f"export-{merge}"
        report = export_checkpoint(tmp_path / "final", out, merge_lora=merge)
        assert report["parity"]["passed"] and report["parity"]["max_abs_delta_p"] <= 1e-5
        loaded = load_scorer(out, ScoringConfig(device="cpu")).model.vlm
        base = loaded if merge else loaded.get_base_model()
        assert base.get_output_embeddings().weight is base.get_input_embeddings().weight
        saved = json.loads((out / "config.json").read_text())
        assert saved["weights"]["adapter"] == (None if merge else "adapter")
