"""Training a tied LLM (``tie_word_embeddings: true``): checkpoints, resume, exports (merged and
unmerged) and scores all keep the one matrix of its embedding and head."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from safetensors import safe_open

from cleanmap_train.model import CleanMapModel
from cleanmap_train.model.tied import embeddings_tied
from cleanmap_train.scoring import ScoringConfig, export_checkpoint, load_scorer
from cleanmap_train.scoring.export import probe_images
from cleanmap_train.train import train
from cleanmap_train.train.checkpoint import list_checkpoints


def is_tied(model: CleanMapModel) -> bool:
    return embeddings_tied(model.base_llm)


@pytest.fixture
def tied_recipe(tiny_recipe):
    def make(output_dir, dataset_dir, **run):
        recipe = tiny_recipe(output_dir, dataset_dir, **run)
        recipe.model.overrides["llm"] = {"config": {"tie_word_embeddings": True}}
        recipe.model.overrides["lora"] = {"modules_to_save": ["embed_tokens", "lm_head"]}
        return recipe
    return make


@pytest.mark.slow
def test_tied_llm_trains_resumes_exports_and_scores(tmp_path, dataset_dir, tied_recipe, score_matrix):
    first = train(tied_recipe(tmp_path / "run", dataset_dir, max_steps=4, save_steps=2))
    assert [p.name for p in list_checkpoints(tmp_path / "run")] == ["checkpoint-2", "checkpoint-4"]
    resumed_dir = tmp_path / "resumed"
    resumed_dir.mkdir()
    shutil.copytree(tmp_path / "run" / "checkpoint-2", resumed_dir / "checkpoint-2")
    shutil.copy(tmp_path / "run" / "metrics.jsonl", resumed_dir / "metrics.jsonl")
    second = train(tied_recipe(resumed_dir, dataset_dir, max_steps=4, save_steps=2), resume=True)
    assert second.summary["steps"] == 2
    a = CleanMapModel.from_pretrained(first.final_dir)
    b = CleanMapModel.from_pretrained(second.final_dir)
    assert is_tied(a) and is_tied(b)
    images = probe_images(2)
    np.testing.assert_allclose(score_matrix(a, images), score_matrix(b, images), atol=1e-5, rtol=0)
    for merge in (False, True):
        out = tmp_path / f"export-{merge}"
        report = export_checkpoint(first.final_dir, out, merge_lora=merge, device="cpu")
        assert report["parity"]["passed"] and report["parity"]["max_abs_delta_p"] <= (1e-5 if merge else 0.0)
        with safe_open(str(out / "llm_base" / "model.safetensors"), "pt") as f:
            assert "lm_head.weight" not in f.keys() and "model.embed_tokens.weight" in f.keys()
        exported = load_scorer(out, ScoringConfig(factors_set="clear_day", device="cpu"))
        assert is_tied(exported.model)
        np.testing.assert_allclose(score_matrix(exported.model, images), score_matrix(a, images), atol=1e-5, rtol=0)
