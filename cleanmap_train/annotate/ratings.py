"""Ratings from a Label Studio export into the fleet-annotation schema (docs/annotation.md;
data_cards/fleet_annotations.md), one row per image and rater, merged into an output folder.

``OUT/`` holds, after every import:

* ``ratings.jsonl``: every rating, a fleet-annotation row each (``cleanmap data import
  --annotations OUT/ratings.jsonl`` reads it): ``id`` = ``IMAGE_ID#RATER``, ``image`` (the path
  inside the images root), the factor scores (stored orientation: severities, ``visibility``
  higher-is-better; the rater's lane condition stored as ``degradation = 10 - answer``),
  ``description`` and ``source`` = ``label-studio:RATER``;
* ``raters/RATER.jsonl``: one rater's rows with ``id`` = the image id (the score row's), which
  ``cleanmap eval alignment --human`` joins with ``cleanmap score`` output and ``cleanmap data
  import`` reads;
* ``provenance.jsonl``: per rating (same ``id``) the rater, the Label Studio task and annotation,
  ``updated_at`` and the lane-clarity answer (``clear`` / ``unclear``: the schema has no column
  for it; training's lane-clarity target is ``visibility >= 5``);
* ``agreement.json``: the raters' agreement (:mod:`.agreement`).

A rating is keyed by (image id, rater): an image rated by several raters gives one row each,
kept apart. Importing an export again adds nothing (the same rows, ``unchanged``); a rating whose
answers changed in Label Studio replaces its row (``updated``); ratings of other exports already in
``OUT`` are kept. When one rater rated the same image twice (the image in two tasks) the
annotation updated last is kept and the other counted as ``superseded``. Rows are written sorted
by ``id``, so the files do not depend on the order of the export (JSON-MIN lists the newest
annotation first). Every file is written atomically (:mod:`cleanmap_train.atomic`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlparse

from .. import atomic
from ..factors import FACTOR_KEYS, FACTORS
from ..jsonl import JsonlError, read_jsonl, write_jsonl
from ..paths import inside
from .agreement import rater_agreement
from .config import DESCRIPTION, LANE_CLARITY
from .export import Annotation, Export, ExportError, Problems
from .tasks import LOCAL_FILES_URL

RATINGS, PROVENANCE, AGREEMENT, RATERS = "ratings.jsonl", "provenance.jsonl", "agreement.json", "raters"
SOURCE_PREFIX = "label-studio:"


@dataclass
class ImportCounts:
    """What an import did; ``rows`` are every rating now in the output."""

    added: int = 0
    updated: int = 0
    unchanged: int = 0
    superseded: int = 0
    kept: int = 0
    rows: list[dict] = field(default_factory=list)
    provenance: list[dict] = field(default_factory=list)
    agreement: dict = field(default_factory=dict)


def image_path(ann: Annotation) -> str:
    """The task's image path relative to the images root: ``data.path`` (as ``cleanmap annotate
    tasks`` writes it), else the ``d=`` of a local-files URL; ``ValueError`` when neither."""
    path = ann.data.get("path")
    if isinstance(path, str) and path.strip():
        return path
    url = ann.data.get("image")
    if isinstance(url, str) and url.startswith(LOCAL_FILES_URL):
        found = parse_qs(urlparse(url).query).get("d")
        if found:
            return unquote(found[0])
    raise ValueError("the task has no image path ('path', or a local-files 'image' URL)")


def fleet_row(ann: Annotation, images_root: Path, *, allow_absolute: bool = False) -> tuple[str, dict, dict]:
    """``(image id, fleet-annotation row, provenance)`` of one annotation; ``ValueError`` naming
    the problem (an image path outside the root or missing)."""
    path = image_path(ann)
    full = inside(images_root, path, what="image", allow_absolute=allow_absolute,
                  hint="or import with --allow-absolute-paths")
    if not full.is_file():
        raise ValueError(f"image {path!r} not found under {images_root}")
    score_id = ann.data.get("score_id")
    image_id = str(score_id) if isinstance(score_id, (str, int)) and str(score_id).strip() else path
    row = {"id": f"{image_id}#{ann.rater}", "image": path}
    for key in FACTOR_KEYS:
        if ann.answers.get(key) is not None:
            row[key] = int(FACTORS[key].answer_to_stored(ann.answers[key]))
    row[DESCRIPTION] = ann.answers.get(DESCRIPTION)
    row["source"] = SOURCE_PREFIX + ann.rater
    prov = {"id": row["id"], "image_id": image_id, "rater": ann.rater, "task": ann.task,
            "annotation": ann.annotation, "updated_at": ann.updated_at, LANE_CLARITY: ann.answers.get(LANE_CLARITY)}
    return image_id, row, prov


def _read_existing(out: Path) -> tuple[list[dict], dict[str, dict]]:
    rows, prov = [], {}
    try:
        if (out / RATINGS).is_file():
            rows = read_jsonl(out / RATINGS)
        if (out / PROVENANCE).is_file():
            prov = {p["id"]: p for p in read_jsonl(out / PROVENANCE) if isinstance(p.get("id"), str)}
    except JsonlError as e:
        raise ExportError(out, [f"the earlier ratings cannot be read ({e}); give another --out"]) from None
    bad = next((r for r in rows if not isinstance(r.get("id"), str) or not str(r.get("source", "")).startswith(
        SOURCE_PREFIX) or r["id"] not in prov), None)
    if bad is not None:
        raise ExportError(out / RATINGS, [f"row {bad.get('id')!r} is no rating of `cleanmap annotate import` "
                                          "(or has no provenance); give another --out"])
    return rows, prov


def merge_export(export: Export, images_root: str | Path, out: str | Path, *,
                 allow_absolute: bool = False) -> ImportCounts:
    """Merge the annotations of ``export`` into the ratings in ``out`` (made if missing) and write
    the folder (see the module docstring). :class:`ExportError` listing every annotation whose
    image cannot be matched; nothing is written then."""
    images_root, out = Path(images_root), Path(out)
    if not images_root.is_dir():
        raise ExportError(images_root, ["images root is not a directory"])
    latest: dict[str, tuple[dict, dict]] = {}
    counts, problems = ImportCounts(), Problems()
    for ann in export.annotations:
        try:
            _, row, prov = fleet_row(ann, images_root, allow_absolute=allow_absolute)
        except ValueError as e:
            problems.add(f"{ann.where}: {e}")
            continue
        if row["id"] in latest:
            counts.superseded += 1
            if (latest[row["id"]][1]["updated_at"] or "") > (prov["updated_at"] or ""):
                continue
        latest[row["id"]] = (row, prov)
    problems.raise_if_any(export.source)
    old_rows, old_prov = _read_existing(out)
    merged = {r["id"]: (r, old_prov[r["id"]]) for r in old_rows}
    for rid, (row, prov) in latest.items():
        if rid not in merged:
            counts.added += 1
        elif merged[rid] == (row, prov):
            counts.unchanged += 1
        else:
            counts.updated += 1
        merged[rid] = (row, prov)
    counts.kept = len(merged) - len(latest)
    counts.rows = [merged[rid][0] for rid in sorted(merged)]
    counts.provenance = [merged[rid][1] for rid in sorted(merged)]
    counts.agreement = write_output(out, counts.rows, counts.provenance)
    return counts


def rater_file_name(rater: str) -> str:
    return f"{rater}.jsonl"


def write_output(out: Path, rows: list[dict], provenance: list[dict]) -> dict:
    """Write ``ratings.jsonl``, ``provenance.jsonl``, ``raters/*.jsonl`` and ``agreement.json``."""
    out.mkdir(parents=True, exist_ok=True)
    by_id = {p["id"]: p for p in provenance}
    per_rater: dict[str, list[dict]] = {}
    for row in rows:
        p = by_id[row["id"]]
        per_rater.setdefault(p["rater"], []).append({**row, "id": p["image_id"]})
    (out / RATERS).mkdir(exist_ok=True)
    for rater, mine in sorted(per_rater.items()):
        write_jsonl(out / RATERS / rater_file_name(rater), mine)
    agreement = rater_agreement(rows, provenance)
    atomic.write_json(out / AGREEMENT, agreement)
    write_jsonl(out / PROVENANCE, provenance)
    write_jsonl(out / RATINGS, rows)  # last: the rows are there only when everything beside them is
    return agreement
