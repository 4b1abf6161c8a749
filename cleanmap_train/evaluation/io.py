"""Reading and validating the two sides of the human-alignment evaluation (docs/method.md, "Evaluation").

* Predictions: the rows ``cleanmap score`` writes (JSONL or Parquet; CSV is accepted too):
  ``id``, ``gcs``, ``dpcs``, ``factors`` (key -> score), and other keys this module ignores
  (``distributions``, ``c_l``, ``visibility``). A row with a non-empty ``error`` is a failed
  image: it is kept apart, excluded from the metrics and counted in the report.
* Human ratings (JSONL, CSV or Parquet): ``id`` and either ``confidence`` (0..10) or per-factor
  scores, as top-level columns named by the factor keys (CSV) or a ``factors`` mapping (JSONL).
  Per-factor scores are stored severities (``degradation`` included) plus ``visibility``.

Every problem is an :class:`EvaluationInputError` that names the file and the line (JSONL,
CSV) or the row (Parquet, 1-based). Ids are compared as strings, so ``7`` and ``"7"`` match.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from ..factors import FACTOR_KEYS, LANE_WEIGHT, SCORE_MAX, SCORE_MIN, check_factor_key, default_weights
from ..jsonl import JsonError, jsonl_objects, parse_json

#: File suffixes understood by :func:`read_table`.
JSONL_SUFFIXES = (".jsonl", ".ndjson")
CSV_SUFFIXES = (".csv",)
PARQUET_SUFFIXES = (".parquet", ".pq")

#: The largest |S_L * W_L| + P the default weights allow, 10 * (W_L + sum W_f) = 29. A model
#: GCS/DPCS beyond it in absolute value is not an output of the paper's formulas (for example a
#: percentage written into the wrong column) and is rejected.
CONFIDENCE_LIMIT = float(SCORE_MAX * (LANE_WEIGHT + sum(default_weights("all").values())))


class EvaluationInputError(ValueError):
    """A prediction or human file (or row) is unusable; the message names the file and line."""


@dataclass(frozen=True)
class Record:
    """One raw row of a table and where it came from (``"preds.jsonl line 3"``)."""

    where: str
    data: dict


# --------------------------------------------------------------------------- raw tables
def _read_jsonl(path: Path, name: str) -> list[Record]:
    records = []
    with path.open(encoding="utf-8") as fh:
        for line_no, data, problem in jsonl_objects(fh):
            where = f"{name} line {line_no}"
            if problem:
                raise EvaluationInputError(f"{where}: {problem}")
            records.append(Record(where, data))
    return records


def _read_csv(path: Path, name: str) -> list[Record]:
    records = []
    with path.open(encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            return records
        header = [h.strip() for h in header]
        if len(set(header)) != len(header):
            dup = next(h for h in header if header.count(h) > 1)
            raise EvaluationInputError(f"{name} line 1: column {dup!r} appears twice in the header")
        for fields in reader:
            where = f"{name} line {reader.line_num}"
            if not any(f.strip() for f in fields):
                continue
            if len(fields) != len(header):
                raise EvaluationInputError(
                    f"{where}: has {len(fields)} fields, the header has {len(header)}")
            records.append(Record(where, {h: (v if v.strip() else None) for h, v in zip(header, fields, strict=True)}))
    return records


def _read_parquet(path: Path, name: str) -> list[Record]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        rows = pq.read_table(path).to_pylist()
    except (pa.ArrowException, OSError) as e:
        raise EvaluationInputError(f"{name}: not a readable Parquet file ({e})") from None
    return [Record(f"{name} row {i}", row) for i, row in enumerate(rows, start=1)]


def read_table(path: str | Path) -> list[Record]:
    """Read a JSONL / CSV / Parquet file into :class:`Record` s (blank lines are skipped)."""
    p = Path(path)
    name = str(path)
    if not p.is_file():
        raise EvaluationInputError(f"{name}: no such file")
    suffix = p.suffix.lower()
    try:
        if suffix in JSONL_SUFFIXES:
            return _read_jsonl(p, name)
        if suffix in CSV_SUFFIXES:
            return _read_csv(p, name)
        if suffix in PARQUET_SUFFIXES:
            return _read_parquet(p, name)
    except UnicodeDecodeError as e:
        raise EvaluationInputError(f"{name}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    known = ", ".join(JSONL_SUFFIXES + CSV_SUFFIXES + PARQUET_SUFFIXES)
    raise EvaluationInputError(f"{name}: unknown file type {suffix!r} (known: {known})")


# --------------------------------------------------------------------------- field parsing
def _missing(value) -> bool:
    return value is None or (isinstance(value, str) and not value.strip())


def _number(value, field: str, where: str, lo: float, hi: float) -> float:
    """A finite number in [lo, hi]; numeric strings (CSV cells) are accepted."""
    if isinstance(value, bool):
        raise EvaluationInputError(f"{where}: {field} must be a number, got {value!r}")
    shown = value
    if isinstance(value, str):
        shown = value.strip()
        try:
            value = float(value)
        except ValueError:
            raise EvaluationInputError(f"{where}: {field} must be a number, got {shown!r}") from None
    if not isinstance(value, (int, float)):
        raise EvaluationInputError(f"{where}: {field} must be a number, got {type(value).__name__} {value!r}")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond float's range
        x = math.inf if value > 0 else -math.inf
        shown = f"an integer of {len(str(abs(value)))} digits"
    if not math.isfinite(x) or x < lo or x > hi:
        raise EvaluationInputError(f"{where}: {field} = {shown} is outside [{lo:g}, {hi:g}]")
    return x


def _row_id(data: Mapping, where: str) -> str:
    value = data.get("id")
    if _missing(value):
        raise EvaluationInputError(f"{where}: missing 'id'")
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise EvaluationInputError(f"{where}: 'id' must be a string or an integer, got {value!r}")
    return str(value).strip()


def _factor_mapping(value, where: str) -> dict[str, float]:
    """A ``factors`` value (mapping, or JSON text in CSV/Parquet) -> {key: score}, nulls dropped."""
    if isinstance(value, str):
        try:
            value = parse_json(value)
        except JsonError as e:
            raise EvaluationInputError(f"{where}: 'factors' is {e.problem}") from None
    if not isinstance(value, Mapping):
        raise EvaluationInputError(f"{where}: 'factors' must be a mapping of factor key -> score")
    out = {}
    for key, score in value.items():
        try:
            check_factor_key(key)
        except ValueError as e:
            raise EvaluationInputError(f"{where}: factors: {e}") from None
        if not _missing(score):
            out[key] = _number(score, f"factors.{key}", where, SCORE_MIN, SCORE_MAX)
    return out


def parse_prediction_row(data: Mapping, where: str) -> dict:
    """Validate one prediction row -> ``{"id", "gcs", "dpcs", "factors", "error"}``.

    A row whose ``error`` is non-empty keeps only ``id`` and ``error`` (its scores are not read).
    """
    row_id = _row_id(data, where)
    error = data.get("error")
    if not _missing(error):
        return {"id": row_id, "gcs": None, "dpcs": None, "factors": {}, "error": str(error)}
    out = {"id": row_id, "error": None}
    for field in ("gcs", "dpcs"):
        if _missing(data.get(field)):
            raise EvaluationInputError(f"{where}: missing {field!r} (and no 'error')")
        lo = 0.0 if field == "gcs" else -CONFIDENCE_LIMIT
        out[field] = _number(data[field], field, where, lo, CONFIDENCE_LIMIT)
    factors = data.get("factors")
    out["factors"] = {} if _missing(factors) else _factor_mapping(factors, where)
    return out


def parse_human_row(data: Mapping, where: str) -> dict:
    """Validate one human row -> ``{"id", "confidence" (float or None), "factors"}``.

    Factor scores come from a ``factors`` mapping or from top-level factor-key columns (not
    both for one key). Without ``confidence`` the row needs ``visibility`` (S_L) so that its
    GCS can be computed.
    """
    row_id = _row_id(data, where)
    factors = {} if _missing(data.get("factors")) else _factor_mapping(data["factors"], where)
    for key in FACTOR_KEYS:
        if key in data and not _missing(data[key]):
            if key in factors:
                raise EvaluationInputError(f"{where}: factor {key!r} is given both as a column and in 'factors'")
            factors[key] = _number(data[key], key, where, SCORE_MIN, SCORE_MAX)
    confidence = data.get("confidence")
    if _missing(confidence):
        if not factors:
            raise EvaluationInputError(f"{where}: needs 'confidence' or per-factor scores")
        if "visibility" not in factors:
            raise EvaluationInputError(
                f"{where}: per-factor scores without 'visibility' (S_L): cannot compute the human GCS")
        confidence = None
    else:
        confidence = _number(confidence, "confidence", where, SCORE_MIN, SCORE_MAX)
    return {"id": row_id, "confidence": confidence, "factors": factors}


def parse_rows(records: Iterable[Record], kind: str) -> list[dict]:
    """Parse ``kind`` (``"prediction"`` or ``"human"``) records; a repeated id is an error."""
    parse = {"prediction": parse_prediction_row, "human": parse_human_row}[kind]
    seen: dict[str, str] = {}
    rows = []
    for rec in records:
        row = parse(rec.data, rec.where)
        if row["id"] in seen:
            raise EvaluationInputError(f"{rec.where}: id {row['id']!r} appears twice (first at {seen[row['id']]})")
        seen[row["id"]] = rec.where
        rows.append(row)
    return rows


def plain_records(rows: Iterable[Mapping], name: str) -> list[Record]:
    """Plain rows (list of dicts) -> records located as ``"{name} row {i}"`` (1-based)."""
    out = []
    for i, row in enumerate(rows, start=1):
        where = f"{name} row {i}"
        if not isinstance(row, Mapping):
            raise EvaluationInputError(f"{where}: expected a mapping, got {type(row).__name__}")
        out.append(Record(where, dict(row)))
    return out


def read_predictions(path: str | Path) -> list[dict]:
    """Read and validate a ``cleanmap score`` output file (see :func:`parse_prediction_row`)."""
    rows = parse_rows(read_table(path), "prediction")
    if not rows:
        raise EvaluationInputError(f"{path}: no prediction rows")
    return rows


def read_human(path: str | Path) -> list[dict]:
    """Read and validate a human-ratings file (see :func:`parse_human_row`)."""
    rows = parse_rows(read_table(path), "human")
    if not rows:
        raise EvaluationInputError(f"{path}: no human rows")
    return rows
