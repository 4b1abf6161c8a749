"""The student exports with ``cleanmap export`` and scores with ``cleanmap score`` like any scorer."""

from __future__ import annotations

import json
import sys

import datasets
import pytest

from cleanmap_train.cli import main
from cleanmap_train.distill import StudentScorer

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def exported(distill_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "student"
    assert main(["export", "--checkpoint", str(distill_run / "final"), "--out", str(out)]) == 0
    return out


def test_export_copies_and_checks_parity(exported, teacher_dir):
    info = json.loads((exported / "export_info.json").read_text())
    assert info["model_type"] == "cleanmap_student" and info["parity"]["passed"]
    assert info["parity"]["max_abs_delta_p"] == 0.0 and info["weights"] == ["model.safetensors"]
    # the student ships the teacher's scoring settings: GCS/DPCS have one definition
    assert json.loads((exported / "scoring_config.json").read_text())["factors_set"] == "clear_day"
    assert json.loads((teacher_dir / "scoring_config.json").read_text())["factors_set"] == "clear_day"
    assert main(["export", "--checkpoint", str(exported), "--out", str(exported), "--merge-lora", "--force"]) == 2


def test_score_cli_rows_match_the_student_scorer(exported, synth_dir, tmp_path):
    out = tmp_path / "scores.jsonl"
    assert main(["score", "--model", str(exported), "--images", str(synth_dir), "--out", str(out),
                 "--no-progress", "--device", "cpu"]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    ds = datasets.load_from_disk(str(synth_dir))
    assert [r["id"] for r in rows] == list(ds["id"])
    direct = StudentScorer.from_pretrained(exported, device="cpu").score_images([ds[i]["image"] for i in range(4)])
    for row, exp in zip(rows[:4], direct, strict=True):
        assert row["dpcs"] == pytest.approx(exp["dpcs"], abs=1e-9) and row["factors"] == exp["factors"]
        assert set(row["factors"]) == {"blur_day", "illumination", "degradation", "occlusion", "visibility"}
        assert 0.0 <= row["dpcs"] <= 10.0 and 0.0 < row["c_l"] < 1.0


def test_scorer_registry_finds_the_student_through_its_entry_point(exported, monkeypatch):
    """As in a fresh interpreter: no student loader loaded, the distill modules not imported; the
    entry point of pyproject.toml names the loader."""
    from cleanmap_train.config import ConfigError
    from cleanmap_train.scoring import Scorer, load_scorer, loaders, registered_model_types

    monkeypatch.delitem(loaders._LOADERS, "cleanmap_student", raising=False)
    for name in [m for m in sys.modules if m.startswith("cleanmap_train.distill.scorer")]:
        monkeypatch.delitem(sys.modules, name)
    assert "cleanmap_student" in registered_model_types()  # declared, not yet imported
    assert "cleanmap_train.distill.scorer" not in sys.modules
    scorer = load_scorer(exported, device="cpu")
    assert type(scorer).__name__ == "StudentScorer" and len(scorer.config.factor_keys) == 5
    assert loaders._LOADERS["cleanmap_student"] == sys.modules["cleanmap_train.distill.scorer"].StudentScorer.from_pretrained
    # Scorer is the MLLM's: it returns only a Scorer and points elsewhere for a student
    with pytest.raises(ConfigError, match=r"model_type 'cleanmap_student' is not an MLLM .*load_scorer"):
        Scorer.from_pretrained(exported)
