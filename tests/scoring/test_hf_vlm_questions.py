"""The lane questions (docs/method.md, "Lane pretraining") on hf_vlm models: the question scorer's
answer log-probabilities equal a plain forward of every (image, question + answer) sequence on a
tiny random model of each tested family, and ``cleanmap eval lane-questions`` opens a tiny hf_vlm
directory through the scorer registry."""

from __future__ import annotations

import json
import os
from types import SimpleNamespace

import datasets
import numpy as np
import pytest
import torch
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.data.lane_questions import QUESTIONS, reference_answers
from cleanmap_train.data.synth import sample_at_quality
from cleanmap_train.factors import FACTORS
from cleanmap_train.model.hf_vlm import HFVLMModel, write_untrained
from cleanmap_train.model.hf_vlm_config import load_hf_vlm_architecture
from cleanmap_train.scoring.candidates import SCORE_ANSWERS
from cleanmap_train.scoring.hf_vlm_scorer import HFVLMQuestionScorer, HFVLMScorer
from cleanmap_train.scoring.questions import question_scorer
from cleanmap_train.scoring.settings import ScoringConfig

os.environ.setdefault("HF_HUB_OFFLINE", "1")
FAMILIES = ["tiny_qwen2_vl", "tiny_qwen2_5_vl", "tiny_idefics3", "tiny_paligemma", "tiny_llava"]


def tiny_model(name: str) -> HFVLMModel:
    torch.manual_seed(0)
    model = HFVLMModel.from_config(load_hf_vlm_architecture(name))
    with torch.no_grad():  # a non-zero adapter (a fresh LoRA B is zero), so LoRA is on the compared path
        for pname, p in model.named_parameters():
            if "lora_B" in pname:
                p.normal_(0.0, 0.5)
    return model.eval()


@torch.no_grad()
def naive_log_probs(model, pixels, question, tree) -> torch.Tensor:
    """(B, n_answers) log P(answer) from plain full forwards of every (image, prompt + answer)
    sequence, summed over each answer's distinguishing prefix (``tree.scored_lengths``)."""
    q, answers, b = question.prompt, question.answers, pixels.shape[0]
    prompt = model.prompts.prompt_ids(q)
    batch = model.prompts.batch([q] * (b * len(answers)), [a for a in answers for _ in range(b)])
    lp = torch.log_softmax(model(pixel_values=pixels.repeat(len(answers), *[1] * (pixels.dim() - 1)),
                                 **batch).logits.float(), dim=-1)
    out = []
    for i, a in enumerate(answers):
        ids = model.prompts.answer_ids(q, a)
        rows = lp[i * b:(i + 1) * b]
        out.append(sum(rows[:, len(prompt) - 1 + k, ids[k]] for k in range(tree.scored_lengths[i])))
    return torch.stack(out, dim=-1)


@pytest.mark.parametrize("name", FAMILIES)
def test_question_log_probs_equal_a_forward_per_question_and_answer(name):
    model = tiny_model(name)
    scorer = HFVLMScorer(model, ScoringConfig(device="cpu"))
    vis = SimpleNamespace(task="vis", prompt=FACTORS["visibility"].prompt, answers=SCORE_ANSWERS)
    qs = question_scorer(scorer, (*QUESTIONS, vis))
    assert isinstance(qs, HFVLMQuestionScorer)
    rng = np.random.default_rng(0)
    pixels = scorer.pixel_values([Image.fromarray(rng.uniform(0, 255, (40 + 10 * i, 70, 3)).astype(np.uint8))
                                  for i in range(2)])
    with torch.no_grad():
        got = qs.log_probs(pixels)
        factor = scorer.answer_logits(pixels).seq_log_probs["visibility"]
    # a factor prompt asked as a question reads the scorer's own numbers
    assert (got["vis"] - factor).abs().max() < 1e-5
    for q in QUESTIONS:
        assert got[q.task].shape == (2, len(q.answers))
        ref = naive_log_probs(model, pixels, q, qs.trees[q.task])
        assert torch.allclose(got[q.task], ref, atol=1e-5, rtol=0), (q.task, (got[q.task] - ref).abs().max())
    answers = qs.answer_pixel_values(pixels)
    for q in QUESTIONS:
        p = answers.probs[q.task]
        assert abs(p.sum(axis=1) - 1).max() < 1e-9
        assert answers.answers[q.task] == [q.answers[i] for i in p.argmax(axis=1)]


def test_cli_lane_questions_on_a_tiny_hf_vlm_directory(tmp_path, capsys):
    data = tmp_path / "ds"
    sample_at_quality(0.5, 6, 3, 48).save_to_disk(str(data))
    model_dir = write_untrained("tiny_qwen2_vl", tmp_path / "model", init="random")
    assert json.loads((model_dir / "config.json").read_text())["model_type"] == "cleanmap_hf_vlm"
    out = tmp_path / "eval"
    assert main(["eval", "lane-questions", "--model", str(model_dir), "--data", str(data), "--out", str(out),
                 "--batch-size", "4", "--device", "cpu"]) == 0
    report = json.loads((out / "lane_questions.json").read_text())
    refs = reference_answers(datasets.load_from_disk(str(data)).remove_columns("image"))
    answers = [json.loads(line) for line in (out / "answers.jsonl").read_text().splitlines()]
    assert [a["id"] for a in answers] == [r["id"] for r in refs]
    assert report["model"] == str(model_dir) and report["n_images"] == 6
    assert report["n_questions"] == sum(len(r["answers"]) for r in refs) > 0
    by_task = {q.task: q.answers for q in QUESTIONS}
    for a in answers:  # every prediction is one of its question's answers
        assert set(a["predicted"]) == set(a["reference"])
        assert all(v in by_task[t] for t, v in a["predicted"].items())
    overall = report["overall"]
    right = sum(a["reference"][t] == a["predicted"][t] for a in answers for t in a["reference"])
    assert 0.0 <= overall["qns"] <= 1.0 and overall["qns"] == pytest.approx(right / report["n_questions"])
    assert 0.0 <= overall["frm"] <= 1.0 and overall["frm"] == pytest.approx(
        sum(all(a["reference"][t] == a["predicted"][t] for t in a["reference"]) for a in answers) / 6)
    for task, entry in overall["per_task"].items():  # counts are the rows that answer the question
        rows = [a for a in answers if task in a["reference"]]
        assert entry["n"] == len(rows) and 0.0 <= entry["accuracy"] <= 1.0
        assert entry["accuracy"] == pytest.approx(sum(a["reference"][task] == a["predicted"][task] for a in rows)
                                                  / len(rows))
        assert 0.0 <= entry["majority_accuracy"] <= 1.0
    assert sum(c["n_images"] for c in report["by_condition"].values()) == 6
    assert sum(c["n_questions"] for c in report["by_condition"].values()) == report["n_questions"]
    assert "| all | 6 |" in capsys.readouterr().out
