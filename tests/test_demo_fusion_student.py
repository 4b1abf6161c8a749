"""The demo's student fusion rows: the deploy stage's ONNX student on the fusion stage's traversals,
judged by the maps it picks against the teacher's. Here the "teacher" rows come from the same ONNX
model, so every pick and every AME must be the same."""

from __future__ import annotations

import io
import json

import pytest
import torch

from cleanmap_train.config import from_dict
from cleanmap_train.demo import DemoConfig, StageContext
from cleanmap_train.demo.fusion_stage import stage_fusion_student
from cleanmap_train.demo.stages import MODEL_DIR
from cleanmap_train.distill.onnx_export import export_student_onnx
from cleanmap_train.distill.onnx_scorer import OnnxStudentScorer
from cleanmap_train.distill.student import CleanMapStudent, load_student_architecture
from cleanmap_train.fusion import reproduce
from cleanmap_train.fusion.model_confidence import ModelConfidence
from cleanmap_train.jsonl import write_jsonl
from cleanmap_train.scoring import ScoringConfig

torch.set_num_threads(1)
TINY = {"data": {"image_size": 64},
        "fusion": {"n_link_areas": 2, "maps_per_area": 3, "images_per_map": 2, "reference": False}}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "run"
    config = from_dict(DemoConfig, TINY)
    scoring = ScoringConfig(factors_set="clear_day", batch_size=4)
    scoring.save(out / MODEL_DIR)
    torch.manual_seed(0)
    student = CleanMapStudent.from_config(load_student_architecture("student_resnet10t_half", {
        "vision.image_size": 64, "vision.timm_kwargs.channels": [8, 16, 32, 64], "vision.timm_kwargs.stem_width": 8,
        "factors": "clear_day"}))
    student.save_pretrained(out / "student", scoring_config=scoring)
    export_student_onnx(out / "student", out / "deploy" / "onnx", scoring)
    # what the fusion stage writes, with the same ONNX model as the teacher
    s = config.fusion
    source = ModelConfidence(OnnxStudentScorer(out / "deploy" / "onnx", scoring, threads=1), 64)
    reproduce(s.map, out / "fusion" / "model", confidence_source=source, seed=s.seed, n_link_areas=s.n_link_areas,
              maps_per_area=s.maps_per_area, images_per_map=s.images_per_map, plots=False)
    write_jsonl(out / "fusion" / "traversals.jsonl", [r.to_json() for r in source.records])
    log = io.StringIO()
    return out, stage_fusion_student(StageContext(out, config, log=log)), log.getvalue()


def test_student_identical_to_its_teacher_picks_the_same_maps(run):
    out, rep, log = run
    assert json.loads((out / "fusion" / "student_compare.json").read_text()) == json.loads(json.dumps(rep))
    assert list(rep["sources"]) == ["teacher", "student ONNX float32"] and rep["n_units"] == 2
    table = json.loads((out / "fusion" / "model" / "table.json").read_text())
    student = rep["sources"]["student ONNX float32"]
    for p, v in student["versus_reference"].items():
        assert (v["pick_equal"], v["pick_overlap"]) == (1.0, 1.0), p
        assert student["ame"][p] == rep["sources"]["teacher"]["ame"][p]
        assert rep["sources"]["teacher"]["ame"][p]["mean"] == pytest.approx(table["summary"][p]["ame"]["mean"])
    md = (out / "fusion" / "student_compare.md").read_text()
    assert "| student ONNX float32 | seq1 | 1.000 | 1.000 |" in md
    assert "student ONNX float32: seq1 pick equal in 100% of link areas, seq3 overlap 100%" in log


def test_no_student_without_the_deploy_stage(tmp_path):
    rep = stage_fusion_student(StageContext(tmp_path, from_dict(DemoConfig, {"deploy": {"enabled": False}}),
                                            log=io.StringIO()))
    assert rep == {"enabled": False}
    assert "deploy stage is off" in (tmp_path / "fusion" / "student_compare.md").read_text()
