"""Tasks from score rows: the scorer's answers as predictions on each prompt's scale, the model
version, the uncertainty order and the image URLs; bad rows refused naming the file and line."""

import json
import math

import pytest

from cleanmap_train.annotate.tasks import (
    TaskError,
    make_tasks,
    model_fingerprint,
    normalised_entropy,
    uncertainty,
)
from cleanmap_train.cli import main

from .helpers import clear_day, make_images, peaked, score_row, write_jsonl


@pytest.fixture
def scored(tmp_path):
    images = tmp_path / "images"
    make_images(images, ["a.png", "sub/b.png", "c.png"])
    rows = [score_row("a.png", clear_day(), mass=0.95, c_l=0.9),
            score_row("sub/b.png", clear_day(blur=6, degradation=9, visibility=2), mass=0.4, c_l=0.3),
            {"id": "bad.png", "error": "cannot decode"},
            score_row("c.png", clear_day(), mass=0.7, c_l=0.6)]
    return write_jsonl(tmp_path / "scores.jsonl", rows), images


def test_entropy_is_normalised():
    assert normalised_entropy([1.0] + [0.0] * 10) == 0.0
    assert normalised_entropy([1 / 11] * 11) == pytest.approx(1.0)
    assert normalised_entropy([0.5, 0.5]) == pytest.approx(1.0)
    row = score_row("x", clear_day(), mass=0.9, c_l=0.8)
    h = -(0.9 * math.log(0.9) + 10 * 0.01 * math.log(0.01)) / math.log(11)
    h_cl = -(0.8 * math.log(0.8) + 0.2 * math.log(0.2)) / math.log(2)
    assert uncertainty(row, ("blur_day", "visibility"), "w") == pytest.approx((2 * h + h_cl) / 3)


def test_predictions_on_the_prompt_scale_most_uncertain_first(scored):
    scores, images = scored
    made = make_tasks(scores, images, model_version="m-1")
    assert made.error_rows == 1 and made.model_version == "m-1"
    assert [t["data"]["score_id"] for t in made.tasks] == ["sub/b.png", "c.png", "a.png"]
    first = made.tasks[0]
    assert first["data"]["image"] == "/data/local-files/?d=sub/b.png" and first["data"]["path"] == "sub/b.png"
    (pred,) = first["predictions"]
    answers = {r["from_name"]: r["value"] for r in pred["result"]}
    # degradation is asked as the lane condition: severity 9 -> answer 1
    assert answers == {"blur_day": {"number": 6}, "illumination": {"number": 2}, "degradation": {"number": 1},
                       "occlusion": {"number": 0}, "visibility": {"number": 2}, "lane_clarity": {"choices": ["unclear"]}}
    assert pred["model_version"] == "m-1"
    assert pred["score"] == pytest.approx(1 - first["data"]["uncertainty"], abs=1e-6)
    assert made.tasks[2]["predictions"][0]["result"][-1]["value"] == {"choices": ["clear"]}
    kept = make_tasks(scores, images, order="scores")
    assert [t["data"]["score_id"] for t in kept.tasks] == ["a.png", "sub/b.png", "c.png"]
    assert kept.model_version.startswith("scores-") and len(kept.model_version) == len("scores-") + 12


def test_document_root_and_url_prefix(scored):
    scores, images = scored
    under = make_tasks(scores, images, document_root=images.parent)
    assert under.tasks[0]["data"]["image"] == "/data/local-files/?d=images/sub/b.png"
    served = make_tasks(scores, images, url_prefix="https://example.org/img/")
    assert served.tasks[0]["data"]["image"] == "https://example.org/img/sub/b.png"
    with pytest.raises(TaskError, match="not under the local-files document root"):
        make_tasks(scores, images, document_root=images / "sub")


def test_model_fingerprint_follows_the_weights_not_the_card(tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "config.json").write_text("{}")
    (model / "w.safetensors").write_bytes(b"1234")
    fp = model_fingerprint(model)
    assert fp.startswith("model-") and len(fp) == len("model-") + 12
    (model / "README.md").write_text("a model card")
    assert model_fingerprint(model) == fp
    (model / "w.safetensors").write_bytes(b"1235")
    assert model_fingerprint(model) != fp


@pytest.mark.parametrize(("row", "message"), [
    (score_row("../a.png", clear_day()), "scores.jsonl line 1: image '../a.png' leads outside"),
    (score_row("gone.png", clear_day()), "scores.jsonl line 1: image 'gone.png' not found under"),
    ({**score_row("a.png", clear_day()), "factors": {"visibility": 3}}, "no score for factor 'blur_day'"),
    ({**score_row("a.png", clear_day()), "distributions": {"blur_day": [0.5] * 11}},
     "distributions.blur_day must be 11 probabilities that sum to 1"),
    ({"id": "a.png", "confidence": 7}, "not a `cleanmap score` row"),
])
def test_bad_rows_are_refused_naming_the_line(tmp_path, row, message):
    make_images(tmp_path / "images", ["a.png"])
    scores = write_jsonl(tmp_path / "scores.jsonl", [row])
    with pytest.raises(TaskError) as e:
        make_tasks(scores, tmp_path / "images")
    assert message in str(e.value)


def test_cli_writes_tasks_and_says_one_line_on_bad_input(scored, tmp_path, capsys):
    scores, images = scored
    out = tmp_path / "tasks.json"
    assert main(["annotate", "tasks", "--scores", str(scores), "--images", str(images), "--out", str(out),
                 "--model-version", "v7"]) == 0
    tasks = json.loads(out.read_text())
    assert len(tasks) == 3 and {t["predictions"][0]["model_version"] for t in tasks} == {"v7"}
    assert "wrote 3 task(s)" in capsys.readouterr().out
    assert main(["annotate", "tasks", "--scores", str(scores), "--images", str(images), "--out", str(out),
                 "--factors", "night"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no score for factor 'blur_night'" in err and "\n" not in err
    assert peaked(3, 0.5)[3] == 0.5
