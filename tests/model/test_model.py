"""The scoring MLLM: architectures, tokenizer, template, masking, encode, save/load, strict loading."""

from __future__ import annotations

import json

import pytest
import timm
import torch
from PIL import Image
from safetensors.torch import save_file
from transformers import AutoConfig, AutoModelForCausalLM

from cleanmap_train.config import ConfigError
from cleanmap_train.factors import FACTORS, LANE_CLARITY_PROMPT
from cleanmap_train.model import (
    IGNORE_INDEX,
    CleanMapModel,
    available_architectures,
    build_tiny_tokenizer,
    load_architecture,
)


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    return CleanMapModel.from_config(load_architecture("tiny"), init="random")


def test_architectures_load_by_name_and_strictly(tmp_path):
    assert {"paper", "tiny", "tiny_conv"} <= set(available_architectures())
    paper = load_architecture("paper")
    assert (paper.vision.image_size, paper.vision.merge_tokens, paper.lora.r, paper.lora.alpha) == (448, 4, 64, 16)
    assert paper.lora.dropout == 0.05 and paper.lora.target_modules == ["q_proj", "v_proj"]
    assert paper.llm.config["hidden_size"] == 4096 and paper.vision.frozen
    assert load_architecture("tiny", {"vision": {"frozen": False}, "lora.r": 8}).lora.r == 8
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**load_architecture("tiny").to_dict(), "visoin": {}}))
    with pytest.raises(ConfigError, match=r"bad\.json.*visoin: unknown key"):
        load_architecture(bad)
    with pytest.raises(ConfigError, match="known: "):
        load_architecture("no_such_arch")
    with pytest.raises(ConfigError, match="lora.rr: unknown key"):
        load_architecture("tiny", {"lora.rr": 3})


def test_tiny_tokenizer_is_deterministic_and_splits_digits():
    a, b = build_tiny_tokenizer(), build_tiny_tokenizer()
    assert a.backend_tokenizer.to_str() == b.backend_tokenizer.to_str()
    assert len(a) <= 512
    assert a.convert_ids_to_tokens(a("10", add_special_tokens=False)["input_ids"]) == ["1", "0"]
    assert len(a("7", add_special_tokens=False)["input_ids"]) == 1
    assert len(a("clear", add_special_tokens=False)["input_ids"]) == 1
    assert (a.unk_token_id, a.bos_token_id, a.eos_token_id, a.pad_token_id) == (0, 1, 2, 3)


def test_prompt_segments_and_label_masking(tiny):
    prefix, suffix = tiny.prompt_segments("Rate fog.")
    assert (prefix, suffix) == ("[INST] <Img>", "</Img> Rate fog. [/INST]")
    tok = tiny.tokenizer
    prompts = [FACTORS["visibility"].prompt, LANE_CLARITY_PROMPT, FACTORS["fog"].prompt]
    answers = ["10", "clear", "3"]
    batch = tiny.tokenize(prompts, answers)  # right padding
    assert tok.padding_side == "right"
    for i, ans in enumerate(answers):
        ids, labels, mask = batch["input_ids"][i], batch["labels"][i], batch["attention_mask"][i]
        real = ids[mask.bool()]
        assert int((real == tok.bos_token_id).sum()) == 1 and int(real[0]) == tok.bos_token_id
        assert int(mask[0]) == 1  # right padding: real tokens first
        kept = labels[labels != IGNORE_INDEX].tolist()
        # exactly the answer + EOS: decode the label positions
        assert kept[-1] == tok.eos_token_id
        assert tok.decode(kept[:-1]) == ans
        assert kept == ids[labels != IGNORE_INDEX].tolist()
        assert int(batch["image_mask"][i].sum()) == tiny.num_image_tokens == 16
    assert tiny.prompt_tokenizer.answer_ids("10") == tok("10", add_special_tokens=False)["input_ids"]
    assert len(tiny.prompt_tokenizer.answer_ids("10")) == 2
    left = tiny.tokenize(prompts)  # no answers: left padding for inference
    assert tok.padding_side == "left"
    assert (left["attention_mask"][:, -1] == 1).all() and (left["labels"] == IGNORE_INDEX).all()
    assert left["position_ids"].gather(1, left["attention_mask"].argmax(1, keepdim=True)).eq(0).all()


def test_image_transform_and_encode_shapes(tiny):
    for im in (Image.new("RGB", (640, 360), (90, 90, 90)), Image.new("L", (31, 77)), Image.new("RGBA", (50, 50))):
        assert tiny.image_transform(im).shape == (3, 112, 112)
    px = torch.stack([tiny.image_transform(Image.new("RGB", (64, 64), (i * 40, 0, 0))) for i in range(3)])
    with torch.no_grad():
        assert tiny.encode_images(px).shape == (3, 16, 256)
    torch.manual_seed(0)
    conv = CleanMapModel.from_config(load_architecture("tiny_conv"), init="random")
    with torch.no_grad():
        assert conv.encode_images(torch.zeros(2, 3, 128, 128)).shape == (2, 4, 256)


def test_left_padded_inference_matches_unpadded(tiny):
    tiny.eval()
    images = [Image.new("RGB", (80, 60), (200, 10, 10)), Image.new("RGB", (80, 60), (10, 200, 10))]
    prompts = [FACTORS["visibility"].prompt, FACTORS["fog"].prompt]  # different lengths
    with torch.no_grad():
        both = tiny.llm(**{k: v for k, v in tiny.build_inputs(images, prompts).items() if k != "labels"}).logits
        for i in range(2):
            one = tiny.llm(**{k: v for k, v in tiny.build_inputs(images[i:i + 1], prompts[i:i + 1]).items()
                              if k != "labels"}).logits
            torch.testing.assert_close(both[i, -1], one[0, -1], atol=1e-4, rtol=1e-4)


def test_trainable_parameters_are_projector_and_lora(tiny):
    names = tiny.trainable_parameter_names()
    assert names and all(n.startswith("projector.") or "lora_" in n for n in names)
    assert any(n.startswith("projector.") for n in names) and any("lora_A" in n for n in names)
    assert {n.split(".")[-4] for n in names if "lora_" in n} == {"q_proj", "v_proj"}
    torch.manual_seed(0)
    cfg = load_architecture("tiny_conv", {"vision": {"frozen": False}, "lora": {"modules_to_save": ["embed_tokens", "lm_head"]}})
    m = CleanMapModel.from_config(cfg, init="random")
    extra = {n for n in m.trainable_parameter_names() if not (n.startswith("projector.") or "lora_" in n)}
    assert any(n.startswith("vision_tower.") for n in extra)
    assert {n for n in extra if not n.startswith("vision_tower.")} == {
        "llm.base_model.model.model.embed_tokens.modules_to_save.default.weight",
        "llm.base_model.model.lm_head.modules_to_save.default.weight"}


def test_save_and_from_pretrained_round_trip(tiny, tmp_path):
    d = tiny.save_pretrained(tmp_path / "m")
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["model_type"] == "cleanmap_mllm" and cfg["weights"]["init"] == "random"
    for rel in ("tokenizer/tokenizer.json", "adapter/adapter_model.safetensors", "adapter/projector.safetensors",
                "vision_tower.safetensors", "llm_base/model.safetensors", "llm_base/config.json"):
        assert (d / rel).is_file(), rel
    back = CleanMapModel.from_pretrained(d)
    assert not back.trainable_parameter_names() and not back.training
    tiny.eval()
    batch = tiny.tokenize(["Rate fog."], ["4"])
    px = torch.rand(1, 3, 112, 112)
    with torch.no_grad():
        torch.testing.assert_close(tiny(px, **batch).logits, back(px, **batch).logits, atol=0, rtol=0)
    with pytest.raises(FileNotFoundError, match="no config.json"):
        CleanMapModel.from_pretrained(tmp_path / "nothing")
    (d / "config.json").write_text(json.dumps({**cfg, "model_type": "llama"}))
    with pytest.raises(ConfigError, match="expected 'cleanmap_mllm'"):
        CleanMapModel.from_pretrained(d)


def _tiny_llama_dir(cfg, path):
    llm = AutoModelForCausalLM.from_config(AutoConfig.for_model(**cfg.llm.config))
    llm.save_pretrained(path)
    return llm


def test_pretrained_init_loads_strictly(tmp_path):
    torch.manual_seed(1)
    cfg = load_architecture("tiny")
    tower = timm.create_model(cfg.vision.model_name, num_classes=0, **cfg.vision.timm_kwargs)
    save_file(tower.state_dict(), str(tmp_path / "tower.safetensors"))
    llm = _tiny_llama_dir(cfg, tmp_path / "llm")
    cfg = load_architecture("tiny", {"vision.pretrained_path": str(tmp_path / "tower.safetensors"),
                                     "llm.name_or_path": str(tmp_path / "llm")})
    m = CleanMapModel.from_config(cfg, init="pretrained")
    assert torch.equal(m.vision_tower.state_dict()["patch_embed.proj.weight"], tower.state_dict()["patch_embed.proj.weight"])
    base = m.llm.get_base_model()
    assert torch.equal(base.model.embed_tokens.weight, llm.model.embed_tokens.weight)
    # a pretrained frozen base is referenced, not copied
    d = m.save_pretrained(tmp_path / "saved")
    assert not (d / "llm_base").exists() and not (d / "vision_tower.safetensors").exists()
    assert CleanMapModel.from_pretrained(d).num_image_tokens == 16
    # ... unless a self-contained directory is asked for (an export)
    full = m.save_pretrained(tmp_path / "full", include_base=True)
    assert (full / "llm_base" / "model.safetensors").is_file() and (full / "vision_tower.safetensors").is_file()
    weights = json.loads((full / "config.json").read_text())["weights"]
    assert (weights["vision_tower"], weights["llm_base"]) == ("vision_tower.safetensors", "llm_base")
    # position embeddings are interpolated when 112-px weights load at 224 px
    big = load_architecture("tiny", {"vision": {"image_size": 224, "timm_kwargs": {"img_size": 224},
                                                "pretrained_path": str(tmp_path / "tower.safetensors")}})
    from cleanmap_train.model.vision import create_tower
    assert create_tower(big.vision, pretrained=True).pos_embed.shape[1] == 1 + 16 * 16


def test_pretrained_init_errors(tmp_path):
    cfg = load_architecture("tiny")
    with pytest.raises(ValueError, match="vision.pretrained_path"):
        CleanMapModel.from_config(cfg, init="pretrained")
    tower = timm.create_model(cfg.vision.model_name, num_classes=0, **cfg.vision.timm_kwargs)
    state = tower.state_dict()
    save_file({**state, "head.weight": torch.zeros(3, 192)}, str(tmp_path / "extra.safetensors"))
    save_file({k: v for k, v in state.items() if k != "patch_embed.proj.bias"}, str(tmp_path / "missing.safetensors"))
    from cleanmap_train.model.vision import create_tower
    for name, word in (("extra", "head.weight"), ("missing", "patch_embed.proj.bias")):
        bad = load_architecture("tiny", {"vision.pretrained_path": str(tmp_path / f"{name}.safetensors")})
        with pytest.raises(ValueError, match=word):
            create_tower(bad.vision, pretrained=True)
    dropped = load_architecture("tiny", {"vision.pretrained_path": str(tmp_path / "extra.safetensors"),
                                         "vision.drop_keys": ["head."]})
    assert create_tower(dropped.vision, pretrained=True) is not None
    with pytest.raises(FileNotFoundError, match="no such file"):
        create_tower(load_architecture("tiny", {"vision.pretrained_path": str(tmp_path / "none.pt")}).vision, True)
    (tmp_path / "corrupt.safetensors").write_bytes(b"not weights")
    with pytest.raises(ValueError, match="cannot read weights"):
        create_tower(load_architecture("tiny", {"vision.pretrained_path": str(tmp_path / "corrupt.safetensors")}).vision, True)
    # an LLM directory with a different architecture: the config check names the key
    _tiny_llama_dir(load_architecture("tiny", {"llm.config.num_hidden_layers": 2}), tmp_path / "llm2")
    from cleanmap_train.model.llm import build_llm
    with pytest.raises(ValueError, match="num_hidden_layers"):
        build_llm(load_architecture("tiny", {"llm.name_or_path": str(tmp_path / "llm2")}), "pretrained")
    with pytest.raises(ValueError, match="llm.name_or_path"):
        build_llm(cfg, "pretrained")


def test_paper_memory_estimate_counts():
    from cleanmap_train.model.memory import GIB, memory_estimate

    est = memory_estimate(load_architecture("paper"))
    assert est.llm_params == 6_738_415_616  # LLaMA-2-7B
    assert est.lora_params == 32 * 2 * 64 * (4096 + 4096)
    assert est.projector_params == 5632 * 4096 + 4096
    assert est.num_image_tokens == 256
    assert est.trainable_params == est.lora_params + est.projector_params
    assert 15 * GIB < est.total_bytes < 24 * GIB  # fits a 24 GiB RTX 3090 in bf16, batch 1
    assert memory_estimate(load_architecture("paper"), gradient_checkpointing=True).activation_bytes < est.activation_bytes


def test_pad_token_must_exist_and_differ_from_eos():
    from cleanmap_train.model import TemplateConfig
    from cleanmap_train.model.template import load_tokenizer

    with pytest.raises(ValueError, match="must differ from EOS"):
        load_tokenizer(TemplateConfig(tokenizer="tiny", pad_token="</s>"), None)
    with pytest.raises(ValueError, match="not a tiny-tokenizer special token"):
        load_tokenizer(TemplateConfig(tokenizer="tiny", pad_token="<zzz>"), None)
    with pytest.raises(ValueError, match="llm.name_or_path is not set"):
        load_tokenizer(TemplateConfig(tokenizer="llm"), None)


def test_merge_lora_saves_and_opens_without_peft(tmp_path):
    torch.manual_seed(2)
    m = CleanMapModel.from_config(load_architecture("tiny"), init="random").eval()
    with torch.no_grad():  # a trained-looking adapter: LoRA B starts at zero, which would merge to nothing
        for name, p in m.llm.named_parameters():
            if "lora_B" in name:
                p.normal_(0, 0.05)
    batch = m.tokenize(["Rate fog."], ["4"])
    px = torch.rand(1, 3, 112, 112)
    with torch.no_grad():
        before = m(px, **batch).logits
        assert not m.lora_merged
        m.merge_lora()
        assert m.lora_merged and not m.trainable_parameter_names()
        torch.testing.assert_close(m(px, **batch).logits, before, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="already merged"):
        m.merge_lora()
    d = m.save_pretrained(tmp_path / "merged")
    weights = json.loads((d / "config.json").read_text())["weights"]
    assert weights["adapter"] is None and weights["lora_merged"] and not (d / "adapter").exists()
    back = CleanMapModel.from_pretrained(d)
    assert back.lora_merged and not hasattr(back.llm, "peft_config")
    with torch.no_grad():
        torch.testing.assert_close(back(px, **batch).logits, before, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="no adapter to train"):
        CleanMapModel.from_pretrained(d, trainable=True)


def test_answer_token_head_gives_transformers_loss(tiny):
    """Training computes the LM head only at the answer tokens: the same loss as transformers' own
    over every position, with and without ``num_items_in_batch``."""
    images = [Image.new("RGB", (60, 50), (90, 90, 90)), Image.new("RGB", (40, 70), (200, 180, 20))]
    prompts = [FACTORS["visibility"].prompt, LANE_CLARITY_PROMPT]
    inputs = tiny.build_inputs(images, prompts, ["10", "clear"])
    batch = tiny.tokenize(prompts, ["10", "clear"])
    px = tiny.pixel_values(images)
    with torch.no_grad():
        full = tiny.llm(**inputs).loss
        ours = tiny(px, **batch)
        summed = tiny(px, **batch, num_items_in_batch=1).loss
    n_answer = int((batch["labels"][:, 1:] != -100).sum())
    assert ours.logits.shape == (n_answer, tiny.llm.config.vocab_size)
    torch.testing.assert_close(ours.loss, full, atol=1e-5, rtol=0)
    torch.testing.assert_close(summed, full * n_answer, atol=1e-4, rtol=0)
