"""The demo's deploy stage on tiny settings: a student distilled from a tiny random teacher,
exported to ONNX (float32 and static int8), scored on the held-out set and real photos beside the
teacher's rows; the figures are checked against the rows it wrote."""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest
import torch
from scipy.stats import spearmanr

from cleanmap_train.config import from_dict
from cleanmap_train.data.real_split import heldout_photos
from cleanmap_train.data.synth import generate_dataset
from cleanmap_train.demo import DemoConfig, StageContext
from cleanmap_train.demo.deploy_stage import deploy_markdown, deploy_summary, stage_deploy
from cleanmap_train.demo.pipeline import build_stages
from cleanmap_train.demo.real_photos import (
    DEGRADED_SCORES,
    REAL_SCORES,
    make_images,
    score_images,
    select_photos,
)
from cleanmap_train.demo.stages import HELDOUT_DIR, HELDOUT_SCORES, MODEL_DIR, TRAIN_DIR
from cleanmap_train.jsonl import read_jsonl
from cleanmap_train.model import CleanMapModel, load_architecture
from cleanmap_train.scoring import ScoringConfig, load_scorer, score_dataset

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
torch.set_num_threads(1)

TEACHER = {"vision.image_size": 64, "llm.config.hidden_size": 64, "llm.config.intermediate_size": 128,
           "llm.config.num_hidden_layers": 1, "llm.config.num_attention_heads": 2, "llm.config.num_key_value_heads": 2,
           "lora.r": 8, "vision.timm_kwargs": {"channels": [16, 32, 64, 128], "stem_width": 8}}
TINY = {
    "train": {"overrides": ["model.overrides.vision.image_size=64"]},
    "real": {"max_photos": 2, "degradations": {"fog": {"operator": "fog"}}, "severities": [3, 9], "max_side": 128},
    "deploy": {"steps": 2, "batch_size": 8, "max_train_rows": 16, "timing_images": 4,
               "overrides": ["model.architecture=student_resnet10t_half", "model.init=random",
                             "model.overrides.vision.image_size=64",
                             "model.overrides.vision.timm_kwargs.channels=[8,16,32,64]",
                             "model.overrides.vision.timm_kwargs.stem_width=8", "optim.lr=1.0e-2"]},
}


def expected_score(row: dict, key: str) -> float:
    return float(np.dot(row["distributions"][key], np.arange(11)))


def _prepared_run(out, config: DemoConfig):
    """What the deploy stage reads: the exported model, the data, the teacher's held-out and real rows."""
    torch.manual_seed(0)
    CleanMapModel.from_config(load_architecture("tiny_conv", TEACHER), init="random").save_pretrained(out / MODEL_DIR)
    ScoringConfig(factors_set="clear_day", batch_size=16).save(out / MODEL_DIR)
    generate_dataset(16, seed=0, image_size=64).save_to_disk(str(out / TRAIN_DIR))
    generate_dataset(12, seed=1, image_size=64).save_to_disk(str(out / HELDOUT_DIR))
    teacher = load_scorer(out / MODEL_DIR, device="cpu")
    score_dataset(teacher, out / HELDOUT_DIR, out / HELDOUT_SCORES, progress=False)
    photos = select_photos(heldout_photos(), config.real.max_photos)
    clear, _, copies = make_images(config.real, photos, out / "real_photos")
    score_images(teacher, clear, out / REAL_SCORES)
    score_images(teacher, copies, out / DEGRADED_SCORES)


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "run"
    config = from_dict(DemoConfig, TINY)
    _prepared_run(out, config)
    log = io.StringIO()
    rep = stage_deploy(StageContext(out, config, log=log))
    return out, rep, log.getvalue()


@pytest.mark.slow
def test_deploy_stage_reports_what_its_rows_say(deployed):
    out, rep, log = deployed
    assert json.loads((out / "deploy" / "report.json").read_text()) == json.loads(json.dumps(rep))
    assert rep["student"]["steps"] == 2 and rep["student"]["image_size"] == 64
    assert list(rep["forms"]) == ["teacher", "ONNX float32", "ONNX int8 (static)"]
    assert (rep["n_heldout"], rep["n_real"], rep["n_real_clear"]) == (12, 4, 2)
    teacher = {r["id"]: r for r in read_jsonl(out / HELDOUT_SCORES)}
    keys = rep["factors"]
    assert keys == ["blur_day", "illumination", "degradation", "occlusion", "visibility"]  # clear_day
    for name, slug in (("ONNX float32", "onnx"), ("ONNX int8 (static)", "onnx_int8")):
        m = rep["forms"][name]
        student = {r["id"]: r for r in read_jsonl(out / "deploy" / f"{slug}_heldout.jsonl")}
        assert sorted(student) == sorted(teacher) and m["heldout"]["n"] == 12 and m["real"]["n"] == 4
        ids = sorted(teacher)
        for k in keys:  # the reported SRCC is the one of the written rows, paired by id
            want = spearmanr([expected_score(student[i], k) for i in ids], [expected_score(teacher[i], k) for i in ids])[0]
            got = m["heldout"]["expected_score_srcc"][k]
            assert (got is None and np.isnan(want)) or got == pytest.approx(want, abs=1e-9)
        equal = np.mean([student[i]["visibility"] == teacher[i]["visibility"] for i in ids])
        assert m["heldout"]["s_l_equal"] == pytest.approx(equal) and 0 <= m["real"]["s_l_equal"] <= 1
        assert m["ms_per_image_batch1"] > 0 and m["images_per_second_batch32"] > 0
        assert m["speedup_batch32"] == pytest.approx(m["images_per_second_batch32"]
                                                     / rep["forms"]["teacher"]["images_per_second_batch32"])
        assert m["bytes_on_disk"] == (out / "deploy" / slug / json.loads(
            (out / "deploy" / slug / "config.json").read_text())["onnx"]["file"]).stat().st_size
    assert rep["forms"]["ONNX float32"]["export_parity_max_abs_delta_p"] <= 1e-4
    f32 = {r["id"]: r for r in read_jsonl(out / "deploy" / "onnx_heldout.jsonl")}
    i8 = {r["id"]: r for r in read_jsonl(out / "deploy" / "onnx_int8_heldout.jsonl")}
    want = max(max(abs(f32[i]["c_l"] - i8[i]["c_l"]), *np.abs(np.subtract(f32[i]["distributions"][k],
                                                                          i8[i]["distributions"][k])))
               for i in f32 for k in keys)
    assert rep["forms"]["ONNX int8 (static)"]["max_abs_delta_p_vs_float32"] == pytest.approx(want)
    assert rep["forms"]["ONNX int8 (static)"]["bytes_on_disk"] < rep["forms"]["ONNX float32"]["bytes_on_disk"]
    assert rep["forms"]["teacher"]["bytes_on_disk"] > rep["forms"]["ONNX float32"]["bytes_on_disk"]
    md = (out / "deploy" / "report.md").read_text()
    assert md.splitlines() == deploy_markdown(rep) and "| student ONNX int8 (static) |" in md
    assert "distilled a student_resnet10t_half student from model/: 2 steps of 8 images" in log
    head = deploy_summary(rep)["forms"]
    assert list(head) == ["ONNX float32", "ONNX int8 (static)"]
    assert head["ONNX int8 (static)"]["dpcs_srcc_real"] == rep["forms"]["ONNX int8 (static)"]["real"]["dpcs_srcc"]


def test_deploy_stage_is_registered_after_the_scoring_stages():
    stages = {s.name: s for s in build_stages()}
    names = list(stages)
    assert names.index("deploy") < names.index("readme") and names[-1] == "readme" and "deploy" in stages["readme"].depends
    assert set(stages["deploy"].depends) == {"data", "export", "score", "real_photos"}
    assert "deploy" in stages["deploy"].sections


def test_deploy_stage_off(tmp_path):
    config = from_dict(DemoConfig, {"deploy": {"enabled": False}})
    rep = stage_deploy(StageContext(tmp_path, config, log=io.StringIO()))
    assert rep == {"enabled": False} and not (tmp_path / "deploy" / "train").exists()
    assert "deploy.enabled=false" in (tmp_path / "deploy" / "report.md").read_text()
    with pytest.raises(ValueError, match="deploy.steps must be >= 1"):
        from_dict(DemoConfig, {"deploy": {"steps": 0}})
