"""Import real fleet annotations (JSONL or CSV) into the dataset schema (docs/method.md,
"Visibility factors", "Evaluation").

One row per image: ``image`` (a path relative to the images root, which it must stay inside:
``../`` or a symlink out of the root is refused; an absolute path only with ``allow_absolute``,
``--allow-absolute-paths``) and the factor
scores as annotated (0..10 integers in the *stored* orientation: severities, ``visibility``
higher-is-better). ``lane_condition`` may replace ``degradation``: it is the answer on the
degradation prompt's own scale (10 = perfectly clear) and is stored as ``10 - lane_condition``.
Optional: ``id`` (default: the image path), ``description``, ``condition``, ``link_area``,
``local_map_id``, ``timestamp`` (ISO 8601), ``source`` and ``human_confidence`` (0..10). A
missing or empty factor is null ("not annotated").

Every problem is reported with the file, the line and what is wrong: a missing or unreadable
image, a score outside 0..10 or not an integer (NaN and infinities included), an unknown column,
a duplicate id, malformed JSON, a line that is not UTF-8. Lines end at LF only (JSON strings may
hold U+2028 or U+0085), so line numbers are those of an editor. :func:`import_annotations` either fails listing every bad row (strict) or returns the
valid rows and the rejected ones with their reasons; nothing is dropped silently.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..factors import FACTOR_KEYS, FACTORS, SCORE_MAX, SCORE_MIN
from ..jsonl import jsonl_objects, quoted, read_text_lines, undecodable, write_jsonl
from ..paths import inside
from .images import load_image
from .schema import HUMAN_CONFIDENCE, METADATA_COLUMNS, check_score, check_timestamp, empty_row

LANE_CONDITION = "lane_condition"
#: Every column an annotation row may have.
ANNOTATION_COLUMNS: tuple[str, ...] = ("id", "image", *FACTOR_KEYS, LANE_CONDITION, "description", "condition",
                                       *METADATA_COLUMNS, HUMAN_CONFIDENCE)
FORMATS = {".jsonl": "jsonl", ".json": "jsonl", ".ndjson": "jsonl", ".csv": "csv"}


class AnnotationError(ValueError):
    """Bad annotations; ``problems`` lists every ``file:line: problem`` found. ``row_level``: the
    problems are bad rows (``skip_invalid`` would import the others), not a bad file."""

    def __init__(self, problems: list[str], row_level: bool = False):
        self.problems = list(problems)
        self.row_level = row_level
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        super().__init__(f"{problems[0]}{more}")


@dataclass(frozen=True)
class Rejected:
    """A row that was not imported: its line, the reason and the raw fields."""

    line: int
    reason: str
    raw: dict

    def to_json(self) -> dict:
        return {"line": self.line, "reason": self.reason, "row": self.raw}


@dataclass
class ImportResult:
    """Valid rows (schema dicts with embedded image bytes) and rejected rows."""

    rows: list[dict] = field(default_factory=list)
    rejected: list[Rejected] = field(default_factory=list)

    @property
    def n_read(self) -> int:
        return len(self.rows) + len(self.rejected)


def annotation_format(path: Path) -> str:
    try:
        return FORMATS[path.suffix.lower()]
    except KeyError:
        raise AnnotationError([f"{path}: unknown annotation format {path.suffix!r}; use .jsonl or .csv"]) from None


def read_records(path: str | Path) -> Iterator[tuple[int, dict | None, str | None]]:
    """Yield (line number, raw row or None, parse error or None) for every row of the file."""
    path = Path(path)
    fmt = annotation_format(path)
    if not path.is_file():
        raise AnnotationError([f"{path}: no such annotation file"])
    try:
        lines = read_text_lines(path)  # bytes that are not UTF-8 fail their own line only
    except OSError as e:
        raise AnnotationError([f"{path}: cannot read the file ({e})"]) from None
    if fmt == "jsonl":
        yield from jsonl_objects(lines, finite=True)
        return
    reader = csv.DictReader(io.StringIO("\n".join(lines) + "\n"), restkey="__extra__")
    try:
        fieldnames = reader.fieldnames
    except csv.Error as e:
        raise AnnotationError([f"{path}:1: not a CSV header ({e})"]) from None
    if fieldnames is None:
        return
    bad_header = next((p for p in map(undecodable, fieldnames) if p), None)
    if bad_header:
        raise AnnotationError([f"{path}:1: the header is {bad_header}"])
    while True:
        first = reader.line_num + 1
        try:
            raw = next(reader)
        except StopIteration:
            return
        except csv.Error as e:
            yield reader.line_num, None, f"not valid CSV ({e})"
            continue
        line = reader.line_num
        bad = next(((n, p) for n in range(first, line + 1) if (p := undecodable(lines[n - 1]))), None)
        if bad:
            yield bad[0], None, bad[1]
            continue
        if "__extra__" in raw:
            yield line, {k: v for k, v in raw.items() if k != "__extra__"}, (
                f"has {len(raw['__extra__'])} more field(s) than the header")
            continue
        row = {k.strip(): (v.strip() if isinstance(v, str) else v) for k, v in raw.items() if k is not None}
        yield line, {k: (None if v == "" else v) for k, v in row.items()}, None


def _number(key: str, value, csv_text: bool):
    """CSV cells arrive as text: parse them; JSON values must already be numbers."""
    if value is None or not csv_text or not isinstance(value, str):
        return value
    try:
        return int(value)
    except ValueError:
        try:
            return float(value)
        except ValueError:
            raise ValueError(f"{key}={value!r} is not an integer score" if key != HUMAN_CONFIDENCE
                             else f"{HUMAN_CONFIDENCE}={value!r} is not a number") from None


def parse_row(raw: dict, images_root: Path, *, csv_text: bool, default_source: str,
              allow_absolute: bool = False) -> dict:
    """One raw annotation -> a schema row with the image bytes; ``ValueError`` with the problem.

    The image path must resolve inside ``images_root`` (an absolute one only with ``allow_absolute``);
    the file is decoded as an image before its bytes are kept."""
    unknown = sorted(k for k in raw if k not in ANNOTATION_COLUMNS)
    if unknown:
        raise ValueError(f"{len(unknown)} unknown column(s) {quoted(', '.join(map(repr, unknown)))} "
                         f"(known: {', '.join(ANNOTATION_COLUMNS)})")
    image = raw.get("image")
    if not isinstance(image, str) or not image.strip():
        raise ValueError("the 'image' path is missing")
    row = empty_row()
    for key in FACTOR_KEYS:
        row[key] = check_score(key, _number(key, raw.get(key), csv_text))
    if raw.get(LANE_CONDITION) is not None:
        if row["degradation"] is not None:
            raise ValueError(f"give either degradation (severity) or {LANE_CONDITION} (prompt scale), not both")
        answer = check_score(LANE_CONDITION, _number(LANE_CONDITION, raw[LANE_CONDITION], csv_text))
        row["degradation"] = int(FACTORS["degradation"].answer_to_stored(answer))
    for key in ("link_area", "local_map_id"):
        v = raw.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (str, int))):
            raise ValueError(f"{key}={v!r} must be a string or an integer")
        row[key] = None if v is None else str(v)
    for key in ("description", "condition", "source"):
        v = raw.get(key)
        if v is not None and not isinstance(v, str):
            raise ValueError(f"{key}={v!r} must be a string")
        row[key] = v if v is None or v.strip() else None
    row["timestamp"] = check_timestamp(raw.get("timestamp"))
    hc = _number(HUMAN_CONFIDENCE, raw.get(HUMAN_CONFIDENCE), csv_text)
    if hc is not None:
        if isinstance(hc, bool) or not isinstance(hc, (int, float)) or not (SCORE_MIN <= hc <= SCORE_MAX):  # NaN too
            raise ValueError(f"{HUMAN_CONFIDENCE}={hc!r} must be a number in {SCORE_MIN}..{SCORE_MAX}")
        row[HUMAN_CONFIDENCE] = float(hc)
    path = Path(image)
    full = inside(images_root, path, what="image", allow_absolute=allow_absolute,
                  hint="or import with --allow-absolute-paths")  # PathOutsideRoot, a ValueError
    if not full.is_file():
        raise ValueError(f"image {image!r} not found under {images_root}")
    load_image(full, f"image {image!r}")  # ImageDecodeError (a ValueError) naming the image; reads no non-image whole
    data = full.read_bytes()
    rid = raw.get("id")
    if rid is not None and (isinstance(rid, bool) or not isinstance(rid, (str, int)) or not str(rid).strip()):
        raise ValueError(f"id={rid!r} must be a non-empty string")
    row["id"] = str(rid).strip() if rid is not None else path.as_posix()
    row["image"] = {"bytes": data, "path": path.as_posix()}
    row["source"] = row["source"] or default_source
    return row


def import_annotations(path: str | Path, images_root: str | Path, *, skip_invalid: bool = False,
                       allow_absolute: bool = False) -> ImportResult:
    """Read and validate an annotation file.

    Image paths are taken relative to ``images_root`` and must stay inside it (symlinks followed);
    ``allow_absolute`` accepts absolute image paths as they are.

    Strict (default): any bad row raises :class:`AnnotationError` listing every problem as
    ``file:line: problem``. With ``skip_invalid`` the bad rows are returned in
    ``result.rejected`` with their reasons. An empty file is always an error.
    """
    path, images_root = Path(path), Path(images_root)
    if not images_root.is_dir():
        raise AnnotationError([f"{images_root}: images root is not a directory"])
    result = ImportResult()
    seen: dict[str, int] = {}
    csv_text = annotation_format(path) == "csv"
    for line, raw, error in read_records(path):
        if error is None:
            try:
                row = parse_row(raw, images_root, csv_text=csv_text, default_source=f"fleet:{path.name}",
                                allow_absolute=allow_absolute)
                if row["id"] in seen:
                    raise ValueError(f"duplicate id {row['id']!r} (first on line {seen[row['id']]})")
            except ValueError as e:
                error = str(e)
        if error is not None:
            result.rejected.append(Rejected(line, error, raw or {}))
            continue
        seen[row["id"]] = line
        result.rows.append(row)
    if result.n_read == 0:
        raise AnnotationError([f"{path}: no annotation rows"])
    if result.rejected and not skip_invalid:
        raise AnnotationError([f"{path}:{r.line}: {r.reason}" for r in result.rejected], row_level=True)
    return result


def write_rejected(rejected: list[Rejected], path: str | Path) -> None:
    """One JSON object per rejected row: ``{"line", "reason", "row"}``."""
    write_jsonl(path, [r.to_json() for r in rejected], default=str)
