"""The dataset schema (docs/method.md, "Visibility factors": one column per visibility factor) and its validation.

Columns:
  * ``id`` (string, unique, non-empty) and ``image`` (``datasets.Image``);
  * one ``int8`` column per factor key of :data:`cleanmap_train.factors.FACTOR_KEYS`, 0..10 in
    the *stored* orientation (severity, higher = worse; ``visibility`` higher = better). Null
    means "not annotated" (real data); synthetic data writes 0 for an absent factor;
  * ``description`` (string): the answer to the scene-description prompt (may be null);
  * ``condition`` (string, e.g. ``clear_day``, ``night``, ``rain``; may be null);
  * optional metadata: ``link_area``, ``local_map_id``, ``timestamp`` (ISO 8601), ``source``
    (strings) and ``human_confidence`` (float32, 0..10: a human's overall confidence, if any);
  * ``lanes`` (string, nullable): the lane annotation as JSON (:mod:`.lane_annotations`: lines with
    side, style, colour, visible flag, optional points), the answers of the lane questions. A
    dataset saved before this column existed still loads and validates: a missing ``lanes``
    column reads as null everywhere (:func:`with_optional_columns` adds it).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from datetime import datetime

import datasets

from ..factors import FACTOR_KEYS, SCORE_MAX, SCORE_MIN
from ..jsonl import quoted

METADATA_COLUMNS: tuple[str, ...] = ("link_area", "local_map_id", "timestamp", "source")
HUMAN_CONFIDENCE = "human_confidence"
LANES = "lanes"
#: Columns a dataset may lack (saved before they existed); they read as null.
OPTIONAL_COLUMNS: tuple[str, ...] = (LANES,)
#: Column order of every dataset this package writes.
COLUMNS: tuple[str, ...] = ("id", "image", *FACTOR_KEYS, "description", "condition", *METADATA_COLUMNS,
                            HUMAN_CONFIDENCE, LANES)

FEATURES = datasets.Features({
    "id": datasets.Value("string"),
    "image": datasets.Image(),
    **{k: datasets.Value("int8") for k in FACTOR_KEYS},
    "description": datasets.Value("string"),
    "condition": datasets.Value("string"),
    **{k: datasets.Value("string") for k in METADATA_COLUMNS},
    HUMAN_CONFIDENCE: datasets.Value("float32"),
    LANES: datasets.Value("string"),
})


def check_score(key: str, value) -> int | None:
    """A factor value -> int in 0..10 or None; raises ``ValueError`` with the problem.

    Accepts integers and integer-valued floats (``7.0``, as CSV tools write them); rejects
    booleans, fractions, NaN, infinities and anything outside 0..10.
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key}={value!r} is not an integer score")
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{key}={value!r} is not a score (leave it empty or null for not annotated)")
        if not value.is_integer():
            raise ValueError(f"{key}={value!r} is not an integer score")
    v = int(value)
    if not SCORE_MIN <= v <= SCORE_MAX:
        raise ValueError(f"{key}={v} is outside {SCORE_MIN}..{SCORE_MAX}")
    return v


def check_timestamp(value) -> str | None:
    """An ISO 8601 timestamp string (or None) -> its normalised form; ``ValueError`` otherwise."""
    if value is None:
        return None
    if not isinstance(value, str):
        raise ValueError(f"timestamp={value!r} is not an ISO 8601 string")
    try:
        return datetime.fromisoformat(value.replace("Z", "+00:00")).isoformat()
    except ValueError:
        raise ValueError(f"timestamp={value!r} is not an ISO 8601 date/time") from None


def row_problems(row: Mapping) -> list[str]:
    """Problems of one row's label and metadata columns (not the image); empty when valid."""
    problems = []
    unknown = sorted(set(row) - set(COLUMNS))
    if unknown:
        problems.append(f"{len(unknown)} unknown column(s) {quoted(', '.join(unknown))}")
    rid = row.get("id")
    if not isinstance(rid, str) or not rid.strip():
        problems.append(f"id={rid!r} must be a non-empty string")
    for key in FACTOR_KEYS:
        try:
            check_score(key, row.get(key))
        except ValueError as e:
            problems.append(str(e))
    for key in ("description", "condition", *METADATA_COLUMNS):
        v = row.get(key)
        if v is not None and not isinstance(v, str):
            problems.append(f"{key}={v!r} must be a string or null")
    if isinstance(row.get("condition"), str) and not row["condition"].strip():
        problems.append("condition is an empty string (use null for unknown)")
    try:
        check_timestamp(row.get("timestamp"))
    except ValueError as e:
        problems.append(str(e))
    hc = row.get(HUMAN_CONFIDENCE)
    if hc is not None and (isinstance(hc, bool) or not isinstance(hc, (int, float))
                           or not (SCORE_MIN <= hc <= SCORE_MAX)):
        problems.append(f"{HUMAN_CONFIDENCE}={hc!r} must be a number in {SCORE_MIN}..{SCORE_MAX} or null")
    lanes = row.get(LANES)
    if lanes is not None:
        from .lane_annotations import parse_lanes

        if not isinstance(lanes, str):
            problems.append(f"{LANES}={lanes!r} must be a JSON string or null")
        else:
            try:
                parse_lanes(lanes, LANES)
            except ValueError as e:
                problems.append(str(e))
    return problems


def features_problems(features: datasets.Features) -> list[str]:
    """Differences between ``features`` and :data:`FEATURES` (missing, extra, wrong type)."""
    problems = []
    for name, feat in FEATURES.items():
        if name not in features:
            if name not in OPTIONAL_COLUMNS:
                problems.append(f"column {name!r} is missing")
        elif features[name] != feat:
            problems.append(f"column {name!r} has type {features[name]}, expected {feat}")
    for name in features:
        if name not in FEATURES:
            problems.append(f"unknown column {name!r}")
    return problems


def validate_dataset(ds: datasets.Dataset, *, decode_images: bool = True, max_problems: int = 50,
                     allow_absolute_paths: bool = False) -> list[str]:
    """All problems of a dataset against the schema, each naming the row index and id.

    Checks the features, unique non-empty ids, label ranges and metadata, that every image held
    only as a path lies inside the dataset's folder (an absolute path only with
    ``allow_absolute_paths``; :func:`.images.dataset_image_path`) and (with ``decode_images``)
    that every image decodes. Returns at most ``max_problems`` messages; an empty list means the
    dataset is valid.
    """
    from .images import dataset_folder
    problems = features_problems(ds.features)
    if problems:
        return problems
    if len(ds) == 0:
        return ["the dataset has no rows"]
    seen: dict[str, int] = {}
    table = ds.remove_columns("image")
    for i, row in enumerate(table):
        where = f"row {i} (id {row['id']!r})"
        problems.extend(f"{where}: {p}" for p in row_problems(row))
        if row["id"] in seen:
            problems.append(f"{where}: duplicate id, first used in row {seen[row['id']]}")
        seen.setdefault(row["id"], i)
        if len(problems) >= max_problems:
            return problems[:max_problems]
    root, ids = dataset_folder(ds), table["id"]
    if decode_images:
        raw = ds.cast_column("image", datasets.Image(decode=False))
        for i, item in enumerate(raw["image"]):
            problems.extend(_image_problems(item, f"row {i} (id {ids[i]!r})", root, allow_absolute_paths))
            if len(problems) >= max_problems:
                break
    elif root is not None:
        for i, path in _bare_image_paths(ds):
            problems.extend(_path_problems(path, f"row {i} (id {ids[i]!r})", root, allow_absolute_paths))
            if len(problems) >= max_problems:
                break
    return problems[:max_problems]


def _path_problems(path: str, where: str, root, allow_absolute: bool) -> list[str]:
    from .images import ImageDecodeError, dataset_image_path

    try:
        dataset_image_path(path, root, where, allow_absolute=allow_absolute)
    except ImageDecodeError as e:
        return [str(e)]
    return []


def _image_problems(item, where: str, root, allow_absolute: bool) -> Iterable[str]:
    from .images import ImageDecodeError, load_image

    if item is None or (item.get("bytes") is None and item.get("path") is None):
        return [f"{where}: image is missing"]
    if item.get("bytes") is None and root is not None:
        refused = _path_problems(item["path"], where, root, allow_absolute)
        if refused:
            return refused
    try:
        load_image(item, "image", root=root, allow_absolute=allow_absolute)
    except ImageDecodeError as e:
        return [f"{where}: {e}"]
    return []


def _bare_image_paths(ds: datasets.Dataset) -> Iterable[tuple[int, str]]:
    """``(row, path)`` of every image held as a path without bytes, read from the arrow column
    (the image bytes are not copied)."""
    import pyarrow.compute as pc

    start = 0
    for batch in ds.select_columns(["image"]).with_format("arrow").iter(batch_size=4096):
        col = batch.column("image")
        paths = pc.struct_field(col, "path")
        bare = pc.and_(pc.is_null(pc.struct_field(col, "bytes")), pc.is_valid(paths)).to_pylist()
        for k in (k for k, b in enumerate(bare) if b):
            yield start + k, paths[k].as_py()
        start += len(bare)


def with_optional_columns(ds: datasets.Dataset) -> datasets.Dataset:
    """``ds`` with every missing :data:`OPTIONAL_COLUMNS` column added as nulls (an older dataset)."""
    for name in OPTIONAL_COLUMNS:
        if name not in ds.column_names:
            ds = ds.add_column(name, [None] * len(ds), feature=FEATURES[name])
    return ds


def empty_row() -> dict:
    """A row with every column null (callers fill in what they know)."""
    return {name: None for name in COLUMNS}
