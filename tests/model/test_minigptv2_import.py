"""``cleanmap model import-minigptv2`` on synthetic MiniGPT-v2 files: mapping, strictness, equivalence, use."""

from __future__ import annotations

import json

import pytest
import torch
from minigptv2_helpers import (
    DEPTH,
    FILE_DEPTH,
    checkpoint_model,
    eva_state,
    lora_key,
    minigptv2_prompt,
    reference_logits,
    write_artefacts,
)
from PIL import Image
from safetensors.torch import load_file

from cleanmap_train.cli import main
from cleanmap_train.factors import FACTORS
from cleanmap_train.model import CleanMapModel, load_architecture
from cleanmap_train.model.minigptv2 import MiniGPTv2ImportError, import_minigptv2, read_pth

QUESTION = FACTORS["visibility"].prompt


def _import_args(a, out, *extra):
    return ["model", "import-minigptv2", "--eva-vit", str(a["eva"]), "--checkpoint", str(a["ckpt"]),
            "--llama", str(a["llama"]), "--out", str(out), "--arch", str(a["arch"]), *extra]


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    d = tmp_path_factory.mktemp("minigptv2")
    a = write_artefacts(d / "in")
    assert main(_import_args(a, d / "model")) == 0
    return a, d / "model"


def test_every_key_is_mapped_or_reported(imported, capsys):
    a, out = imported
    report = json.loads((out / "import_report.json").read_text())
    eva = report["files"][str(a["eva"])]
    assert set(eva["mapped"]) | set(eva["dropped"]) == set(eva_state())
    assert sorted(eva["dropped"]) == sorted(k for k in eva_state() if k.startswith(f"blocks.{FILE_DEPTH - 1}."))
    assert all("MiniGPT-v2 builds 2 blocks" in why for why in eva["dropped"].values())
    assert eva["mapped"]["pos_embed"] == "vision_tower.pos_embed (grid 2x2 -> 4x4, resized as MiniGPT-v2 does)"
    ckpt = report["files"][str(a["ckpt"])]
    assert set(ckpt["mapped"]) | set(ckpt["dropped"]) == set(checkpoint_model())
    assert ckpt["mapped"]["llama_proj.weight"] == "projector.proj.weight"
    assert ckpt["mapped"][lora_key(1, "v", "B")] == "adapter:base_model.model.model.layers.1.self_attn.v_proj.lora_B.weight"
    assert len(ckpt["dropped"]) == 2 and set(ckpt["ignored_entries"]) == {"optimizer", "epoch"}
    assert set(report["created"]) == {"vision_tower.norm.weight", "vision_tower.norm.bias"}
    # the directory's files: the converted tower (2 of 3 blocks, 4x4 grid, ln_vision = identity affine)
    tower = load_file(str(out / "vision_tower.safetensors"))
    assert tower["pos_embed"].shape == (1, 17, 64) and not any(k.startswith(f"blocks.{DEPTH}.") for k in tower)
    assert torch.equal(tower["norm.weight"], torch.ones(64)) and torch.equal(tower["norm.bias"], torch.zeros(64))
    assert torch.equal(tower["blocks.1.attn.q_bias"], eva_state()["blocks.1.attn.q_bias"])
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["weights"] == {"vision_tower": "vision_tower.safetensors", "llm_base": None, "adapter": "adapter",
                              "projector": "adapter/projector.safetensors", "init": "pretrained"}
    assert cfg["llm"]["name_or_path"] == str(a["llama"].resolve()) and cfg["vision"]["pretrained_path"] is None
    adapter = json.loads((out / "adapter" / "adapter_config.json").read_text())
    assert (adapter["r"], adapter["lora_alpha"], adapter["lora_dropout"]) == (64, 16, 0.05)
    assert sorted(adapter["target_modules"]) == ["q_proj", "v_proj"]
    # the printed summary names what was dropped and why
    assert main(_import_args(a, out, "--force")) == 0
    printed = capsys.readouterr().out
    assert f"{a['eva']}: 30 tensors mapped, 13 dropped" in printed and f"{a['ckpt']}: 10 tensors mapped, 2 dropped" in printed
    assert "dropped 13: block 2: MiniGPT-v2 builds 2 blocks" in printed
    assert "not used: 'optimizer'" in printed and "created vision_tower.norm.weight" in printed


def test_converted_model_equals_hand_assembled_minigptv2(imported):
    a, out = imported
    model = CleanMapModel.from_pretrained(out)
    px = model.pixel_values([Image.new("RGB", (90, 70), (120, 60, 30))])
    batch = model.tokenize([QUESTION], ["7"])
    with torch.no_grad():  # every position's logits: the teacher-forced pass without labels
        ours = model(px, **{k: v for k, v in batch.items() if k != "labels"}).logits
    ref, ref_ids = reference_logits(a, px, QUESTION, "7")
    text_ids = batch["input_ids"][0][~batch["image_mask"][0]].tolist()
    assert text_ids == ref_ids  # BOS, "[INST] <Img>", "</Img> [vqa] ... [/INST]", answer, EOS as MiniGPT-v2 builds them
    assert model.prompt_segments(QUESTION) == tuple(minigptv2_prompt(QUESTION).split("<ImageHere>"))
    assert ours.shape == ref.shape
    assert (ours - ref).abs().max().item() < 1e-5 and model.vision_tower.norm.eps == 1e-5
    assert ref.std().item() > 0.1  # the comparison is between non-trivial logits


def test_lora_names_with_adapter_name_and_without_rotary_buffers(imported, tmp_path):
    a, out = imported
    ckpt = tmp_path / "default_names.pth"
    torch.save({"model": checkpoint_model(adapter_name=True, inv_freq=False)}, ckpt)
    report = import_minigptv2(a["eva"], ckpt, a["llama"], tmp_path / "m", architecture=a["arch"])
    assert not report["files"][str(ckpt)]["dropped"] and not report["files"][str(ckpt)]["ignored_entries"]
    for name in ("adapter/adapter_model.safetensors", "adapter/projector.safetensors"):
        assert load_file(str(out / name)).keys() == load_file(str(tmp_path / "m" / name)).keys()
        for k, v in load_file(str(out / name)).items():
            assert torch.equal(v, load_file(str(tmp_path / "m" / name))[k]), k


def _write_ckpt(path, model_state):
    torch.save({"model": model_state}, path)
    return path


def test_missing_mismatched_and_unexpected_keys_are_errors_naming_the_key(imported, tmp_path, capsys):
    a, _ = imported
    out = tmp_path / "m"

    def fails(args, *words):
        assert main(args) == 2
        err = capsys.readouterr().err
        for w in words:
            assert w in err, (w, err)
        assert not out.exists()

    eva = eva_state()
    del eva["blocks.1.attn.q_bias"]
    torch.save(eva, tmp_path / "eva_missing.pth")
    fails(_import_args({**a, "eva": tmp_path / "eva_missing.pth"}, out), "eva_missing.pth", "blocks.1.attn.q_bias")
    eva = eva_state()
    eva["blocks.0.mlp.fc1.weight"] = torch.zeros(10, 64)
    torch.save(eva, tmp_path / "eva_shape.pth")
    fails(_import_args({**a, "eva": tmp_path / "eva_shape.pth"}, out), "blocks.0.mlp.fc1.weight", "(10, 64)", "(279, 64)")
    m = checkpoint_model()
    m["llama_proj.weight"] = m["llama_proj.weight"][:, :128]
    fails(_import_args({**a, "ckpt": _write_ckpt(tmp_path / "proj.pth", m)}, out), "llama_proj.weight", "(64, 128)")
    m = checkpoint_model()
    del m[lora_key(0, "q", "A")]
    fails(_import_args({**a, "ckpt": _write_ckpt(tmp_path / "lora.pth", m)}, out), "lora.pth",
          "missing LoRA weight(s) for base_model.model.model.layers.0.self_attn.q_proj.lora_A.weight")
    m = checkpoint_model()
    m["llama_model.base_model.model.lm_head.weight"] = torch.zeros(512, 64)
    fails(_import_args({**a, "ckpt": _write_ckpt(tmp_path / "extra.pth", m)}, out), "llama_model.base_model.model.lm_head.weight")
    m = checkpoint_model()
    m["llama_model.base_model.model.model.layers.0.self_attn.k_proj.lora_A.weight"] = torch.zeros(64, 64)
    fails(_import_args({**a, "ckpt": _write_ckpt(tmp_path / "k.pth", m)}, out), "k_proj.lora_A", "target_modules")
    m = checkpoint_model()
    m["llama_model.base_model.model.model.layers.0.self_attn.rotary_emb.inv_freq"] *= 2
    fails(_import_args({**a, "ckpt": _write_ckpt(tmp_path / "rope.pth", m)}, out), "rotary_emb.inv_freq")
    fails(_import_args(a, out, "--arch", "tiny"), "ln_vision_eps")
    fails(_import_args({**a, "llama": tmp_path}, out), "no config.json")


class _Payload:
    """An arbitrary class: a weights-only unpickler must refuse to rebuild it."""


def test_pth_files_are_read_weights_only(tmp_path):
    torch.save({"model": {"x": torch.zeros(1)}, "obj": _Payload()}, tmp_path / "evil.pth")
    with pytest.raises(MiniGPTv2ImportError, match=r"evil\.pth: not a weights-only torch file"):
        read_pth(tmp_path / "evil.pth")
    torch.save([torch.zeros(1)], tmp_path / "list.pth")
    with pytest.raises(MiniGPTv2ImportError, match="expected a state dict"):
        read_pth(tmp_path / "list.pth")
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_pth(tmp_path / "none.pth")


def test_imported_directory_starts_a_fine_tuning(imported, tmp_path):
    a, out = imported
    cfg = load_architecture(a["arch"], {"init_from": str(out)})
    torch.manual_seed(0)
    model = CleanMapModel.from_config(cfg, init="pretrained")
    names = model.trainable_parameter_names()
    assert names and all(n.startswith("projector.") or "lora_" in n for n in names)
    assert torch.equal(model.projector.proj.weight.detach(), checkpoint_model()["llama_proj.weight"])
    assert model.config.vision.pretrained_path == str((out / "vision_tower.safetensors").resolve())
    # a checkpoint of the fine-tuning refers to the imported tower and LLM instead of copying them
    saved = model.save_pretrained(tmp_path / "ckpt")
    assert not (saved / "vision_tower.safetensors").exists() and not (saved / "llm_base").exists()
    back, imported_model = CleanMapModel.from_pretrained(saved), CleanMapModel.from_pretrained(out)
    px = back.pixel_values([Image.new("RGB", (64, 64), (10, 200, 90))])
    batch = back.tokenize([QUESTION], ["3"])
    with torch.no_grad():
        torch.testing.assert_close(back(px, **batch).logits, imported_model(px, **batch).logits, atol=0, rtol=0)
    with pytest.raises(ValueError, match=r"lora\.r: 64 != 8"):
        CleanMapModel.from_config(load_architecture(a["arch"], {"init_from": str(out), "lora.r": 8}), init="pretrained")
    with pytest.raises(ValueError, match="use init='pretrained'"):
        CleanMapModel.from_config(cfg, init="random")
