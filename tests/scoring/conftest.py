"""Fixtures of the scoring tests: the tiny random MLLM, a constructed "10"-answering one, a checkpoint, images."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

REPO = Path(__file__).resolve().parents[2]
REAL_IMAGES = REPO / "fixtures" / "real_images"


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """These tests run many small ops: one intra-op thread is as fast unloaded and avoids thread
    spinning on a shared CI machine (measured here: 46 s with one thread vs 6 min with two under
    load 8). Module scope, so the setting is restored before any other package's tests run."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def tiny_model(seed: int = 0):
    from cleanmap_train.model import CleanMapModel, load_architecture

    torch.manual_seed(seed)
    return CleanMapModel.from_config(load_architecture("tiny"), init="random").eval()


def ten_answer_model(seed: int = 1):
    """The tiny model turned into a bigram model whose logits make "10" the visibility answer.

    Zeroing every attention output and MLP down projection leaves the residual stream equal to
    the current token's embedding, so the next-token logits depend on the current token only.
    Three embeddings are set to orthogonal unit vectors and the LM head maps them on:
    the prompt's last token -> "1", "1" -> "0", "0" -> EOS; "clear" also gets a high logit after
    the prompt's last token (C_L near 1). All ids come from the model's tokenizer.
    """
    from cleanmap_train.factors import FACTORS

    model = tiny_model(seed)
    base = model.llm.get_base_model()
    tok = model.tokenizer
    last = model.prompt_tokenizer.prompt_tokens(FACTORS["visibility"].prompt).suffix[-1]
    one, zero, clear = (tok.convert_tokens_to_ids(t) for t in ("1", "0", "clear"))
    with torch.no_grad():
        for layer in base.model.layers:
            layer.self_attn.o_proj.weight.zero_()
            layer.mlp.down_proj.weight.zero_()
        emb, head = base.model.embed_tokens.weight, base.lm_head.weight
        basis = torch.eye(emb.shape[1])
        for i, t in enumerate((last, one, zero)):
            emb[t] = basis[i]
        head[one] += basis[0]
        head[zero] += basis[1]
        head[tok.eos_token_id] += basis[2]
        head[clear] += 0.5 * basis[0]
    return model


@pytest.fixture(scope="session")
def model():
    """The tiny architecture, random init (seed 0)."""
    return tiny_model()


@pytest.fixture(scope="session")
def ten_model():
    """The constructed "10"-answering tiny model (see :func:`ten_answer_model`)."""
    return ten_answer_model()


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory, ten_model):
    """``RUN/checkpoint-1`` (model under ``model/``) of the "10"-answering tiny model."""
    run = tmp_path_factory.mktemp("run")
    ten_model.save_pretrained(run / "checkpoint-1" / "model")
    return run / "checkpoint-1"


@pytest.fixture(scope="session")
def road_images():
    """Three real road photos of different sizes from the repo's fixtures."""
    from PIL import Image

    paths = [REAL_IMAGES / "udacity_highway" / "test1.jpg", REAL_IMAGES / "culane_sample" / "culane_test_image.jpg",
             REAL_IMAGES / "tusimple_lanenet" / "image" / "0000.jpg"]
    return [Image.open(p).convert("RGB") for p in paths]
