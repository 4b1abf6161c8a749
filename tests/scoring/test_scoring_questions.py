"""Closed-answer questions scored from the logits, and `cleanmap eval lane-questions` end to end
(a model without a text head, the distilled student, is refused)."""

import json
from types import SimpleNamespace

import pytest
import torch

from cleanmap_train.cli import main
from cleanmap_train.data.lane_questions import QUESTIONS, reference_answers
from cleanmap_train.data.synth import sample_at_quality
from cleanmap_train.distill.student import CleanMapStudent, load_student_architecture
from cleanmap_train.factors import FACTORS
from cleanmap_train.scoring import Scorer
from cleanmap_train.scoring.candidates import SCORE_ANSWERS
from cleanmap_train.scoring.questions import NoTextHeadError, QuestionScorer, question_scorer
from cleanmap_train.scoring.settings import ScoringConfig

#: A small random student (the distill tests' size): it opens and scores in a second.
TINY_STUDENT = {"vision.image_size": 64, "vision.timm_kwargs.channels": [8, 16, 32, 64], "vision.timm_kwargs.stem_width": 8}


def test_a_factor_prompt_asked_as_a_question_reads_the_scorers_numbers(model):
    scorer = Scorer(model, ScoringConfig(device="cpu"))
    vis = SimpleNamespace(task="vis", prompt=FACTORS["visibility"].prompt, answers=SCORE_ANSWERS)
    qs = QuestionScorer(scorer, (*QUESTIONS, vis))
    pv = torch.rand(2, 3, 112, 112, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        got = qs.log_probs(pv)
        ref = scorer.answer_logits(pv).seq_log_probs["visibility"]
    assert (got["vis"] - ref).abs().max() < 1e-5
    assert {t: v.shape for t, v in got.items()} == {**{q.task: (2, len(q.answers)) for q in QUESTIONS}, "vis": (2, 11)}
    answers = qs.answer_pixel_values(pv)
    for q in QUESTIONS:
        p = answers.probs[q.task]
        assert abs(p.sum(axis=1) - 1).max() < 1e-9
        assert answers.answers[q.task] == [q.answers[i] for i in p.argmax(axis=1)]


def test_an_answer_without_its_own_tokens_is_refused(model):
    scorer = Scorer(model, ScoringConfig(device="cpu"))
    with pytest.raises(ValueError, match="question 'dup': two answers share one token sequence"):
        QuestionScorer(scorer, [SimpleNamespace(task="dup", prompt="Which?", answers=("yes", "yes"))])


@pytest.fixture(scope="module")
def lane_data(tmp_path_factory):
    d = tmp_path_factory.mktemp("lanes") / "ds"
    sample_at_quality(0.5, 6, 3, 48).save_to_disk(str(d))
    return d


def test_cli_lane_questions_on_the_ten_answering_model(tmp_path, ten_model, lane_data, capsys):
    """The constructed model says "1" then "0" then EOS after any prompt: "1" to the count and
    ego-lane questions, "10" to the positions; the report's figures follow from the references."""
    import datasets

    model_dir = tmp_path / "model"
    ten_model.save_pretrained(model_dir)
    out = tmp_path / "eval"
    assert main(["eval", "lane-questions", "--model", str(model_dir), "--data", str(lane_data), "--out", str(out),
                 "--batch-size", "4", "--device", "cpu"]) == 0
    report = json.loads((out / "lane_questions.json").read_text())
    refs = reference_answers(datasets.load_from_disk(str(lane_data)).remove_columns("image"))
    answers = [json.loads(line) for line in (out / "answers.jsonl").read_text().splitlines()]
    assert [a["id"] for a in answers] == [r["id"] for r in refs]
    assert report["n_images"] == 6 and report["n_questions"] == sum(len(r["answers"]) for r in refs)
    for a in answers:
        assert a["predicted"].get("lane_count", "1") == "1" and a["predicted"].get("ego_lane", "1") == "1"
        assert a["predicted"].get("left_line_position", "10") == "10"
    per_task = report["overall"]["per_task"]
    count_refs = [r["answers"]["lane_count"] for r in refs]
    assert per_task["lane_count"]["accuracy"] == pytest.approx(count_refs.count("1") / 6)
    right = sum(a["reference"][t] == a["predicted"][t] for a in answers for t in a["reference"])
    assert report["overall"]["qns"] == pytest.approx(right / report["n_questions"])
    assert report["overall"]["frm"] == pytest.approx(
        sum(all(a["reference"][t] == a["predicted"][t] for t in a["reference"]) for a in answers) / 6)
    conds = {r["condition"] for r in refs}
    assert set(report["by_condition"]) == conds
    assert sum(s["n_images"] for s in report["by_condition"].values()) == 6
    assert "| all | 6 |" in capsys.readouterr().out
    assert (out / "lane_questions.md").read_text().startswith("# Lane questions")


def test_cli_lane_questions_refuses_unanswerable_data(tmp_path, lane_data, capsys):
    old = tmp_path / "old"
    import datasets

    datasets.load_from_disk(str(lane_data)).remove_columns("lanes").save_to_disk(str(old))
    assert main(["eval", "lane-questions", "--model", str(tmp_path / "none"), "--data", str(old),
                 "--out", str(tmp_path / "o")]) == 2
    assert "no row has a lanes annotation" in capsys.readouterr().err
    assert main(["eval", "lane-questions", "--model", str(tmp_path), "--data", str(lane_data),
                 "--out", str(tmp_path / "o"), "--tasks", "lane_colour"]) == 2
    assert "unknown lane question(s) lane_colour" in capsys.readouterr().err


def test_a_scorer_without_a_text_head_is_refused():
    with pytest.raises(NoTextHeadError, match="^OnlyDistributions has no text head: its model outputs"):
        question_scorer(type("OnlyDistributions", (), {})(), QUESTIONS)


@pytest.mark.parametrize("fmt", ["torch", "onnx"])
def test_cli_lane_questions_refuses_a_student_in_one_line(tmp_path, lane_data, fmt, capsys):
    """A distilled student (``cleanmap_student``, or its ONNX export ``cleanmap_student_onnx``)
    opens through the scorer registry but reads no text: exit 2, one line saying why."""
    student = tmp_path / "student"
    arch = load_student_architecture("student_resnet10t_half", TINY_STUDENT)
    CleanMapStudent.from_config(arch).save_pretrained(student, scoring_config=ScoringConfig(factors_set="clear_day"))
    model, model_type = student, "cleanmap_student"
    if fmt == "onnx":
        model, model_type = tmp_path / "student_onnx", "cleanmap_student_onnx"
        assert main(["export", "--checkpoint", str(student), "--out", str(model), "--format", "onnx"]) == 0
        capsys.readouterr()
    out = tmp_path / "eval"
    assert main(["eval", "lane-questions", "--model", str(model), "--data", str(lane_data), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith(f"cleanmap eval: error: --model {model}: a {model_type} model has no text head (it predicts "
                          "the factors' score distributions directly"), err
    assert "cannot answer the lane questions" in err and not out.exists()


def _with_image(src, dst, image: dict):
    """A copy of the saved dataset ``src`` at ``dst`` whose row 0 holds ``image`` (bytes / path)."""
    import shutil

    import pyarrow as pa

    shutil.copytree(src, dst)
    (arrow,) = dst.glob("data-*.arrow")
    table = pa.ipc.open_stream(arrow.read_bytes()).read_all()
    field = table.schema.field("image")
    values = table.column("image").to_pylist()
    values[0] = image
    table = table.set_column(table.schema.get_field_index("image"), field, pa.array(values, type=field.type))
    with pa.OSFile(str(arrow), "wb") as sink, pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return dst


@pytest.mark.parametrize(("image", "says"), [
    ({"bytes": b"not an image", "path": None}, "cannot read image: cannot identify image file (the image bytes)"),
    ({"bytes": None, "path": "/etc/hostname"}, "image '/etc/hostname' is an absolute path"),
])
def test_cli_lane_questions_refuses_a_bad_image_in_one_line(tmp_path, ten_model, lane_data, image, says, capsys):
    import datasets

    model_dir = tmp_path / "model"
    ten_model.save_pretrained(model_dir)
    data = _with_image(lane_data, tmp_path / "ds", image)
    first = datasets.load_from_disk(str(data))["id"][0]
    assert main(["eval", "lane-questions", "--model", str(model_dir), "--data", str(data), "--out", str(tmp_path / "o"),
                 "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"cleanmap eval: error: --data {data} row 0 (id {first!r}): ") and says in err[-1]
    assert not any("Traceback" in line for line in err)
