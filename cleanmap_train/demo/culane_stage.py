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
* :func:`adverse_conditions`: the same check with the ACDC condition frames (``acdc_conditions/``,
  real fog, night, rain and snow drives that no one here degraded; one category per ACDC folder)
  against the held-out CULane day frames, and all ACDC frames pooled (``adverse``).
* :func:`culane_counterfactual`: the counterfactual checks of :mod:`cleanmap_train.evaluation.counterfactual`
  on the held-out frames: a contrast-keeping edit of every frame and, where the paint finder finds
  paint inside CULane's lines, the frame with that paint removed, beside the frame's own scores.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import datasets
import numpy as np

from ..data.culane_clips import annotated_visible_count, culane_rows, load_culane_split, training_rows
from ..data.photos import IMAGE_SUFFIXES, PhotoError
from ..paths import PathOutsideRoot, refuse_links_out
from .scorer import MODEL_DIR

REPORT_DIR = "culane"
DAY, NIGHT = "day", "night"
HEADLINE_TASK = "lane_count"
HEADLINE_SCORES = ("illumination", "visibility", "dpcs")
#: The ACDC condition frames under the real fixtures, one folder per ACDC condition label.
ACDC_DIR = "acdc_conditions"
ACDC_CONDITIONS = ("fog", "night", "rain", "snow")
ACDC_PREFIX, ADVERSE = "acdc_", "adverse"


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


def acdc_frames(root: str | Path | None = None) -> dict[str, Path]:
    """``{"acdc_<condition>/<file>": path}`` of the ACDC frames under ``root`` (default the real
    fixtures' ``acdc_conditions``), one folder per condition of :data:`ACDC_CONDITIONS`; a missing
    folder, an empty one or a link out of it raises :class:`~cleanmap_train.data.photos.PhotoError`."""
    from ..data.real_split import DEFAULT_REAL_ROOT

    base = Path(root) if root is not None else DEFAULT_REAL_ROOT / ACDC_DIR
    out = {}
    for cond in ACDC_CONDITIONS:
        d = base / cond
        if not d.is_dir():
            raise PhotoError(f"{d}: no such folder of ACDC {cond} frames")
        files = sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise PhotoError(f"{d}: no frames ({', '.join(IMAGE_SUFFIXES)})")
        try:
            refuse_links_out(d, files)
        except PathOutsideRoot as e:
            raise PhotoError(f"{e} (a link out of the folder is not followed)") from None
        out.update({f"{ACDC_PREFIX}{cond}/{p.name}": p for p in files})
    return out


def adverse_report(culane_predictions, acdc_predictions, day_ids, data: str = "", model: str = "") -> dict:
    """The categorical report of the CULane day frames (``day``, the reference) against each ACDC
    condition (``acdc_fog`` ...), plus ``headline``: per score of :data:`HEADLINE_SCORES`, the AUROC
    of the day frames against every ACDC frame pooled (``adverse``) and against each condition."""
    from ..evaluation.categorical import categorical_report

    preds = [p for p in culane_predictions if p["id"] in day_ids] + list(acdc_predictions)
    cats = {p["id"]: DAY for p in preds if p["id"] in day_ids}
    cats.update({p["id"]: p["id"].split("/", 1)[0] for p in acdc_predictions})
    rep = categorical_report(preds, cats, reference=DAY, data_description=data, pred_name=model,
                             column="CULane day / ACDC condition")
    pooled = categorical_report(preds, {k: (DAY if v == DAY else ADVERSE) for k, v in cats.items()}, reference=DAY)
    rep["headline"] = {s: {ADVERSE: pooled["scores"][s]["auroc"].get(ADVERSE) if s in pooled["scores"] else None,
                           **{c: rep["scores"][s]["auroc"].get(c) if s in rep["scores"] else None
                              for c in sorted(set(cats.values()) - {DAY})}}
                       for s in HEADLINE_SCORES}
    return rep


def adverse_conditions(scorer, out_dir: str | Path, day_rows: Mapping[str, dict], root: str | Path | None = None,
                       model: str = "") -> dict:
    """Score the ACDC frames and write :func:`adverse_report` (``categorical.json`` / ``.md`` and the
    scores in ``scores.jsonl``) into ``out_dir``; ``day_rows``: the held-out CULane day frames' rows."""
    from ..evaluation.categorical import write_categorical_report
    from ..evaluation.io import read_predictions
    from .real_photos import score_images

    out = Path(out_dir)
    frames = acdc_frames(root)
    score_images(scorer, frames, out / "scores.jsonl")
    acdc = read_predictions(out / "scores.jsonl")
    rep = adverse_report(list(day_rows.values()), acdc, set(day_rows),
                         f"{len(day_rows)} held-out CULane day frames against {len(acdc)} ACDC frames "
                         f"({', '.join(ACDC_CONDITIONS)}; data_cards/real_fixtures.md)", model)
    write_categorical_report(rep, out)
    return rep


def frame_paint(image: np.ndarray, lines) -> np.ndarray | None:
    """The paint inside a frame's CULane lines (:func:`~cleanmap_train.data.paint.paint_mask` of their
    bands), or None when it finds less than :data:`~cleanmap_train.data.paint.MIN_PAINT_PIXELS`."""
    from ..data.lane_importers import line_bands
    from ..data.paint import MIN_PAINT_PIXELS, paint_mask

    h, w = image.shape[:2]
    inside = [[(x, y) for x, y in pts if 0 <= x <= w - 1 and 0 <= y <= h - 1] for pts in lines]
    bands = line_bands((h, w), [p for p in inside if len(p) >= 2])
    if not bands:
        return None
    paint = paint_mask(image, np.any(bands, axis=0))
    return paint if paint.sum() >= MIN_PAINT_PIXELS else None


def culane_counterfactual(scorer, out_dir: str | Path, rows: Mapping[str, dict], root: str | Path | None = None,
                          size: int | None = None) -> dict:
    """The counterfactual checks on the held-out CULane frames (``rows``: their scored rows by id):
    the edits' images under ``out_dir/images``, their scores in ``out_dir/scores.jsonl``, the
    summary (:func:`cleanmap_train.demo.real_checks.counterfactual_section`) in ``counterfactual.json``
    / ``.md``. ``size``: the scorer's input side, at which the paint is measured."""
    from ..atomic import write_json, write_text
    from ..data.frame import Frame
    from ..data.images import load_image
    from ..data.lane_importers import read_culane_lines
    from .real_checks import counterfactual_images, counterfactual_markdown, counterfactual_section
    from .real_ordering import MEASURES, row_measures
    from .real_photos import MEASURE_NAMES, score_images

    out = Path(out_dir)
    frames = {}
    for f in load_culane_split(root).heldout:
        image = np.array(load_image(f.image, str(f.image), mode="RGB"))
        frames[f.id] = Frame(image=image, lane_mask=frame_paint(image, read_culane_lines(f.lines)))
    paths = counterfactual_images(frames, out / "images", lambda i: Path(i).with_suffix(".png").as_posix()
                                  .replace("/", "__"))
    cf_rows = score_images(scorer, {f"{e}/{p}": q for (p, e), q in paths.items()}, out / "scores.jsonl")
    values = {m: {p: row_measures(rows[p])[m] for p in frames} for m in MEASURES}
    edited = {m: {(p, e): row_measures(cf_rows[f"{e}/{p}"])[m] for p, e in paths} for m in MEASURES}
    section = counterfactual_section(values, edited, frames, paths, size)
    section["n_frames"], section["n_with_paint"] = len(frames), sum(f.lane_mask is not None for f in frames.values())
    write_json(out / "counterfactual.json", section)
    write_text(out / "counterfactual.md", "\n".join(
        ["# Counterfactual checks on held-out CULane frames", "",
         f"{section['n_frames']} frames, {section['n_with_paint']} with paint found inside CULane's lines "
         "(the paint removal and the `measured` column use those).", "",
         *counterfactual_markdown(section, MEASURE_NAMES)]))
    return section


def stage_culane(ctx) -> dict:
    """Both checks on the run's exported model (``model/``), written under ``culane/``."""
    model = ctx.path(MODEL_DIR)
    scorer = _open(model)
    from ..jsonl import read_jsonl
    from .real_checks import input_size

    lq = culane_lane_questions(model, ctx.path(REPORT_DIR, "lane_questions"), scorer=scorer)
    dn = culane_day_night(model, ctx.path(REPORT_DIR, "day_night"), scorer=scorer)
    h = lq["headline"]
    ctx.say(f"CULane held out: line count {100 * h['accuracy']:.1f}% right (majority {100 * h['majority_accuracy']:.1f}%); "
            "day vs night AUROC " + ", ".join(f"{k} {'-' if v is None else f'{v:.3f}'}" for k, v in dn["headline"].items()))
    rows = {str(r["id"]): r for r in read_jsonl(ctx.path(REPORT_DIR, "day_night", "scores.jsonl"))}
    days = day_night_categories()
    adverse = adverse_conditions(scorer, ctx.path(REPORT_DIR, "conditions"),
                                 {k: r for k, r in rows.items() if days.get(k) == DAY}, model=str(model))
    ctx.say("CULane day vs ACDC adverse frames AUROC " + ", ".join(
        f"{k} {'-' if v[ADVERSE] is None else format(v[ADVERSE], '.3f')}" for k, v in adverse["headline"].items()))
    cf = culane_counterfactual(scorer, ctx.path(REPORT_DIR, "counterfactual"), rows, size=input_size(scorer))
    ctx.say(f"CULane counterfactuals: S_L within 1 under contrast-keeping edits {cf['s_l']['contrast_kept']['within']:.0%}, "
            f"lower with the paint removed {cf['s_l'].get('paint_removed', {}).get('lower', float('nan')):.0%}")
    return {"lane_questions": {"headline": h, "overall": lq["overall"]}, "day_night": dn["headline"],
            "n_heldout": lq["n_images"], "adverse": adverse["headline"],
            "counterfactual": {m: {"contrast_kept": c["contrast_kept"]["within"],
                                   "paint_removed": c.get("paint_removed", {}).get("lower")}
                               for m, c in cf.items() if m in ("s_l", "expected_visibility", "measured")}}
