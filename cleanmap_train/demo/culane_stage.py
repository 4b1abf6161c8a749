"""The demo's CULane checks: real frames with lane labels no one here drew (docs/method.md, "Lane
pretraining" and "Evaluation, Categorical labels"; data_cards/real_fixtures.md, ``culane_clips``).

Only the held-out side of the clips' split (:func:`~cleanmap_train.data.culane_clips.load_culane_split`:
one day clip and the night clip) is scored; :func:`culane_training_rows` hands the training side
to the data stage. Both read the fixture frames, whose clock band is already cropped off.

* :func:`culane_lane_questions`: the lane questions (QNS, FRM, per question, beside the majority
  answers; :mod:`cleanmap_train.evaluation.lane_questions`) against the CULane lines. CULane marks
  at most four lines, so the line count is asked against the number of *annotated* lines measured
  visible (:func:`~cleanmap_train.data.culane_clips.annotated_visible_count`): a lower bound on a
  wide road. It is the headline, beside always answering the most frequent count.
* :func:`culane_day_night`: a categorical check (:mod:`cleanmap_train.evaluation.categorical`)
  with ``day`` as the reference: the AUROC of each score (illumination, visibility, DPCS ...)
  for telling the day frames from the night frames, oriented "higher = clearer".
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import datasets

from ..data.culane_clips import annotated_visible_count, culane_rows, load_culane_split, training_rows
from .scorer import MODEL_DIR

REPORT_DIR = "culane"
DAY, NIGHT = "day", "night"
HEADLINE_TASK = "lane_count"
HEADLINE_SCORES = ("illumination", "visibility", "dpcs")


def culane_training_rows(size: int | None, root: str | Path | None = None) -> datasets.Dataset:
    """The training-side CULane frames as dataset rows, images as ``size`` px squares (PNG)."""
    return training_rows(root, size)


def _open(model: str | Path, device=None):
    from ..scoring import load_scorer

    return load_scorer(model, device=device)


def lane_question_references(rows) -> list[dict]:
    """The lane-question references of rows (no image column): the questions their annotation
    answers, plus ``lane_count`` as the number of annotated lines measured visible."""
    from ..data.lane_questions import reference_answers

    refs = reference_answers(rows)
    for ref, row in zip(refs, rows, strict=True):
        ref["answers"][HEADLINE_TASK] = str(annotated_visible_count(row["lanes"]))
    return refs


def culane_lane_questions(model: str | Path, out_dir: str | Path, root: str | Path | None = None,
                          batch_size: int = 8, device=None, scorer=None) -> dict:
    """Ask ``model`` (a model directory with a text head) the lane questions of the held-out
    CULane frames; write ``lane_questions.json`` / ``.md`` and ``answers.jsonl`` into ``out_dir``.
    Returns the report (:func:`~cleanmap_train.evaluation.lane_questions.lane_question_report`
    plus ``headline``: the line count's accuracy, the majority answer's, and both answer counts)."""
    from ..atomic import write_json, write_text
    from ..data.lane_questions import LANE_QUESTION_TASKS, QUESTION_BY_TASK
    from ..evaluation.lane_questions import lane_question_report, lane_question_table
    from ..jsonl import write_jsonl
    from ..scoring.questions import answer_dataset, question_scorer

    split = load_culane_split(root)
    ds = culane_rows(split.heldout)
    refs = lane_question_references(ds.remove_columns("image"))
    questions = question_scorer(scorer or _open(model, device), [QUESTION_BY_TASK[t] for t in LANE_QUESTION_TASKS])
    rows = [i for i, r in enumerate(refs) if r["answers"]]
    predictions = answer_dataset(questions, ds, batch_size, rows=rows)
    report = lane_question_report(refs, predictions)
    head = report["overall"]["per_task"][HEADLINE_TASK]
    report = {"data": f"{len(ds)} held-out CULane frames of {split.root} (clips: "
                      f"{', '.join(sorted({f.clip for f in split.heldout}))}), clock cropped",
              "model": str(model),
              "headline": {"task": HEADLINE_TASK, "n": head["n"], "accuracy": head["accuracy"],
                           "majority_accuracy": head["majority_accuracy"],
                           "reference_counts": dict(sorted(Counter(refs[i]["answers"][HEADLINE_TASK] for i in rows).items())),
                           "answer_counts": dict(sorted(Counter(predictions[refs[i]["id"]][HEADLINE_TASK]
                                                                for i in rows).items()))},
              **report}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h = report["headline"]
    write_json(out / "lane_questions.json", report)
    write_text(out / "lane_questions.md",
               f"# Lane questions on held-out CULane frames\n\nModel `{model}`; {report['data']}. "
               f"{report['n_images']} images, {report['n_questions']} questions. QNS: share of questions right; "
               "FRM: share of images with every question right.\n\n"
               f"**Line count** (reference: CULane's annotated lines measured visible; CULane marks at most four, "
               f"so on a wider road this is a lower bound): {100 * h['accuracy']:.1f}% right, against "
               f"{100 * h['majority_accuracy']:.1f}% for always answering the most frequent count "
               f"(reference counts {h['reference_counts']}, the model's answers {h['answer_counts']}).\n\n"
               f"{lane_question_table(report)}\n")
    write_jsonl(out / "answers.jsonl",
                ({"id": refs[i]["id"], "condition": refs[i]["condition"], "reference": refs[i]["answers"],
                  "predicted": {t: predictions[refs[i]["id"]][t] for t in refs[i]["answers"]}} for i in rows))
    return report


def day_night_categories(root: str | Path | None = None) -> dict[str, str]:
    """Held-out frame id -> ``day`` / ``night`` (from the split's conditions)."""
    return {f.id: NIGHT if f.condition == "night" else DAY for f in load_culane_split(root).heldout}


def culane_day_night(model: str | Path, out_dir: str | Path, root: str | Path | None = None,
                     scorer=None) -> dict:
    """Score the held-out CULane frames with ``model`` and write the categorical report (``day``
    the reference) as ``categorical.json`` / ``.md`` in ``out_dir``, with the scores in
    ``scores.jsonl``. Returns the report plus ``headline``: AUROC of day against night of
    :data:`HEADLINE_SCORES` (1.0: every day frame scores clearer than every night frame)."""
    from ..evaluation.categorical import write_categorical_report
    from ..evaluation.io import read_predictions
    from .real_photos import score_images

    split = load_culane_split(root)
    out = Path(out_dir)
    score_images(scorer or _open(model), {f.id: f.image for f in split.heldout}, out / "scores.jsonl")
    preds = read_predictions(out / "scores.jsonl")
    report = day_night_report(preds, day_night_categories(root), f"{len(preds)} held-out CULane frames "
                              f"of {split.root}, clock cropped", str(model))
    write_categorical_report(report, out)
    return report


def day_night_report(predictions, categories: dict[str, str], data: str = "", model: str = "") -> dict:
    """The categorical report of ``predictions`` (``id``, ``dpcs``, ``gcs``, ``factors``) over
    ``categories`` (id -> day / night), ``day`` the reference, with a ``headline`` of the AUROC of
    :data:`HEADLINE_SCORES` (None for a score the predictions lack)."""
    from ..evaluation.categorical import categorical_report

    rep = categorical_report(predictions, categories, reference=DAY, data_description=data, pred_name=model,
                             column="day/night")
    rep["headline"] = {s: rep["scores"][s]["auroc"].get(NIGHT) if s in rep["scores"] else None
                       for s in HEADLINE_SCORES}
    return rep


def stage_culane(ctx) -> dict:
    """Both checks on the run's exported model (``model/``), written under ``culane/``."""
    model = ctx.path(MODEL_DIR)
    scorer = _open(model)
    lq = culane_lane_questions(model, ctx.path(REPORT_DIR, "lane_questions"), scorer=scorer)
    dn = culane_day_night(model, ctx.path(REPORT_DIR, "day_night"), scorer=scorer)
    h = lq["headline"]
    ctx.say(f"CULane held out: line count {100 * h['accuracy']:.1f}% right (majority {100 * h['majority_accuracy']:.1f}%); "
            "day vs night AUROC " + ", ".join(f"{k} {'-' if v is None else f'{v:.3f}'}" for k, v in dn["headline"].items()))
    return {"lane_questions": {"headline": h, "overall": lq["overall"]}, "day_night": dn["headline"],
            "n_heldout": lq["n_images"]}
