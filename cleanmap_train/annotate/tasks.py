"""Label Studio tasks from ``cleanmap score`` rows, the scorer's answers as predictions
(docs/annotation.md; docs/scoring.md for the rows).

One task per scored image: ``data`` holds the image URL (``image``), the image's path relative to
the images folder (``path``, what :mod:`.ratings` maps back inside the root the user grants), the
score row's ``id`` (``score_id``) and the ``uncertainty``; ``predictions`` holds one prediction
whose result fills every control of the labeling config (:mod:`.config`): each factor's final
score on its prompt's scale (``degradation`` as the lane condition, ``10 - severity``), the lane
clarity ``clear`` when C_L >= 0.5, else ``unclear``. Its ``model_version`` names the model (the
fingerprint of its directory, :func:`model_fingerprint`, or one the user gives) and its ``score``
is ``1 - uncertainty``, so Label Studio's "prediction score" sort puts the least sure first too.

The uncertainty of an image is the mean normalised entropy of the answer distributions shown:
each factor's 11 answers (``H / ln 11``) and the lane clarity's two (``H(C_L) / ln 2``), 0 for a
certain answer and 1 for a uniform one. ``order="uncertainty"`` writes the tasks most uncertain
first (ties by id); ``order="scores"`` keeps the scores file's order.

Images are served by Label Studio's local-files storage (``/data/local-files/?d=PATH``, PATH
relative to its ``LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT``) or from a URL prefix the user gives.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import numpy as np

from ..factors import FACTORS, NUM_ANSWERS
from ..hashing import update_with_directory, update_with_file
from ..paths import inside
from ..scoring.writer import OutputError, not_a_score_row, numbered_rows
from .config import IMAGE, LANE_CLARITY, LANE_CLARITY_NEGATIVE, LANE_CLARITY_POSITIVE, config_factors

LOCAL_FILES_URL = "/data/local-files/?d="
ORDERS = ("uncertainty", "scores")
#: Files of a model directory that do not change what it computes.
_NOT_MODEL_FILES = ("export_info.json", "README.md")


class TaskError(ValueError):
    """A score row cannot become a task; the message names the file and row."""


@dataclass(frozen=True)
class TaskSummary:
    """What :func:`make_tasks` made: tasks, the error rows left out, the model version."""

    tasks: list[dict]
    error_rows: int
    model_version: str


def model_fingerprint(directory: str | Path) -> str:
    """``NAME-<sha256[:12]>``: the SHA-256 over a model directory's files (path and bytes, the
    model card and ``export_info.json`` left out), after the directory's name."""
    d = Path(directory)
    if not d.is_dir():
        raise TaskError(f"{d}: no such model directory")
    h = update_with_directory(hashlib.sha256(), d, skip=_NOT_MODEL_FILES)
    return f"{d.resolve().name}-{h.hexdigest()[:12]}"


def scores_fingerprint(path: str | Path) -> str:
    """``scores-<sha256[:12]>`` of a scores file's bytes (the model version when no model is named)."""
    return f"scores-{update_with_file(hashlib.sha256(), Path(path)).hexdigest()[:12]}"


def normalised_entropy(p) -> float:
    """H(p) / ln(len(p)) of a distribution (0 certain, 1 uniform)."""
    p = np.asarray(p, dtype=np.float64)
    q = p[p > 0]
    return float(-(q * np.log(q)).sum() / math.log(p.size))


def _distribution(row: dict, key: str, where: str) -> list[float]:
    dist = (row.get("distributions") or {}).get(key)
    ok = (isinstance(dist, list) and len(dist) == NUM_ANSWERS
          and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0
                  for x in dist) and abs(sum(dist) - 1.0) <= 1e-3)
    if not ok:
        raise TaskError(f"{where}: distributions.{key} must be {NUM_ANSWERS} probabilities that sum to 1")
    return dist


def uncertainty(row: dict, keys: tuple[str, ...], where: str) -> float:
    """The mean normalised entropy of the factors' answer distributions and of C_L."""
    c_l = row.get("c_l")
    if not isinstance(c_l, (int, float)) or isinstance(c_l, bool) or not 0.0 <= c_l <= 1.0:
        raise TaskError(f"{where}: c_l={c_l!r} must be a number in 0..1")
    parts = [normalised_entropy(_distribution(row, k, where)) for k in keys]
    parts.append(normalised_entropy([c_l, 1.0 - c_l]))
    return float(np.mean(parts))


def prediction_result(row: dict, keys: tuple[str, ...], where: str) -> list[dict]:
    """The result of a prediction: one item per control, each factor on its prompt's scale."""
    factors = row.get("factors")
    if not isinstance(factors, dict):
        raise TaskError(f"{where}: no 'factors' mapping")
    result = []
    for key in keys:
        v = factors.get(key)
        if v is None:
            raise TaskError(f"{where}: no score for factor {key!r} (scored with another factor set? "
                            "give the set it was scored with to --factors)")
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 10:
            raise TaskError(f"{where}: factors.{key}={v!r} is not an integer score 0..10")
        answer = int(FACTORS[key].stored_to_answer(v))
        result.append({"id": key, "from_name": key, "to_name": IMAGE, "type": "number", "value": {"number": answer}})
    clear = LANE_CLARITY_POSITIVE if row["c_l"] >= 0.5 else LANE_CLARITY_NEGATIVE
    result.append({"id": LANE_CLARITY, "from_name": LANE_CLARITY, "to_name": IMAGE, "type": "choices",
                   "value": {"choices": [clear]}})
    return result


def image_url(path: Path, images: Path, *, document_root: Path | None, url_prefix: str | None) -> str:
    """The URL Label Studio opens for the image ``path`` (resolved, inside ``images``)."""
    if url_prefix is not None:
        return url_prefix.rstrip("/") + "/" + quote(path.relative_to(images.resolve()).as_posix())
    root = (document_root or images).resolve()
    if not path.is_relative_to(root):
        raise TaskError(f"image {path} is not under the local-files document root {root}")
    return LOCAL_FILES_URL + quote(path.relative_to(root).as_posix(), safe="/")


def make_tasks(scores: str | Path, images: str | Path, *, factors="clear_day", order: str = "uncertainty",
               document_root: str | Path | None = None, url_prefix: str | None = None,
               model_version: str | None = None) -> TaskSummary:
    """Tasks for every scored row of ``scores`` (a ``cleanmap score`` output) whose ``id`` is an
    image path under ``images`` (as ``cleanmap score --images DIR`` names them); error rows are
    left out and counted. ``TaskError`` names the file and row of the first row that cannot be a
    task (an image outside ``images`` or missing, a factor not scored, a malformed distribution)."""
    if order not in ORDERS:
        raise TaskError(f"order must be one of {', '.join(ORDERS)}, got {order!r}")
    keys = config_factors(factors)
    scores, images = Path(scores), Path(images)
    if not images.is_dir():
        raise TaskError(f"{images}: images folder is not a directory")
    if document_root is not None and not Path(document_root).is_dir():
        raise TaskError(f"{document_root}: local-files document root is not a directory")
    if not scores.is_file():
        raise TaskError(f"{scores}: no such scores file")
    try:
        numbered = numbered_rows(scores)
    except OutputError as e:
        raise TaskError(str(e)) from None
    version = model_version or scores_fingerprint(scores)
    tasks, keyed, errors = [], [], 0
    for where, row in numbered:
        problem = not_a_score_row(row)
        if problem:
            raise TaskError(f"{where}: not a `cleanmap score` row ({problem})")
        if row.get("error") is not None:
            errors += 1
            continue
        try:
            full = inside(images, row["id"], what="image")
        except ValueError as e:
            raise TaskError(f"{where}: {e}") from None
        if not full.is_file():
            raise TaskError(f"{where}: image {row['id']!r} not found under {images}")
        result = prediction_result(row, keys, where)
        u = uncertainty(row, keys, where)
        url = image_url(full, images, document_root=Path(document_root) if document_root else None,
                        url_prefix=url_prefix)
        task = {"data": {IMAGE: url, "path": full.relative_to(images.resolve()).as_posix(), "score_id": row["id"],
                         "uncertainty": round(u, 6)},
                "predictions": [{"model_version": version, "score": round(1.0 - u, 6),
                                 "result": result}]}
        tasks.append(task)
        keyed.append((-u, row["id"]))
    if not tasks and not errors:
        raise TaskError(f"{scores}: no score rows")
    if order == "uncertainty":
        tasks = [t for _, t in sorted(zip(keyed, tasks, strict=True), key=lambda kt: kt[0])]
    return TaskSummary(tasks, errors, version)
