"""Fixtures of the scoring tests: the tiny random MLLM, a briefly trained one, checkpoints, images."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

REPO = Path(__file__).resolve().parents[2]
REAL_IMAGES = REPO / "fixtures" / "real_images"


def tiny_model(seed: int = 0):
    from cleanmap_train.model import CleanMapModel, load_architecture

    torch.manual_seed(seed)
    return CleanMapModel.from_config(load_architecture("tiny"), init="random").eval()


def teach(model, targets: list[tuple[str, str]], steps: int = 12, lr: float = 1e-2, seed: int = 0):
    """Teacher-force ``(prompt, answer)`` pairs into ``model`` on random images.

    Trains only the last decoder layer, the final norm and the LM head (enough to memorise a few
    answers, and cheap: the backward pass stops there); the image embeddings are computed once.
    """
    torch.manual_seed(seed)
    base = model.llm.get_base_model()
    params = list(base.parameters())
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.Adam(params, lr=lr)
    with torch.no_grad():
        image_embeds = model.encode_images(torch.randn(len(targets), 3, 112, 112))
    tokens = model.tokenize([q for q, _ in targets], [a for _, a in targets])
    model.train()
    for _ in range(steps):
        embeds = model.embed_inputs(tokens["input_ids"], tokens["image_mask"], image_embeds=image_embeds)
        loss = model.llm(inputs_embeds=embeds, attention_mask=tokens["attention_mask"],
                         position_ids=tokens["position_ids"], labels=tokens["labels"]).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
    for p in params:
        p.requires_grad_(False)
    return model.eval(), float(loss.detach())


@pytest.fixture(scope="session")
def model():
    """The tiny architecture, random init (seed 0)."""
    return tiny_model()


@pytest.fixture(scope="session")
def ten_model():
    """Tiny model taught to answer "10" to the visibility prompt and "clear" to the lane-clarity prompt."""
    from cleanmap_train.factors import FACTORS, LANE_CLARITY_PROMPT

    m, loss = teach(tiny_model(1), [(FACTORS["visibility"].prompt, "10"), (LANE_CLARITY_PROMPT, "clear")])
    assert loss < 0.05, loss
    return m


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory, ten_model):
    """``RUN/checkpoint-1`` of the briefly trained tiny model (model under ``model/``)."""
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
