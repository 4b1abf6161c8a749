"""JSON and JSON Lines files (https://jsonlines.org): the package's one JSON reader, and its row
format (one JSON object per line: ``cleanmap score`` outputs, ``metrics.jsonl``, annotation files,
demo records).

:func:`parse_json` parses one JSON text with the limits every reader shares: nesting deeper than
:data:`JSON_MAX_DEPTH` arrays and objects (Python's parser recurses on each level, and 100,000
levels end in a ``RecursionError``) and integers of more than :data:`JSON_MAX_INT_DIGITS` digits
(Python refuses to convert more than 4,300) are refused as malformed JSON is, with the line;
:func:`read_json` reads a JSON file (a regular file only, at most :data:`JSON_MAX_BYTES`) and
raises one line naming the file and the line.

:func:`jsonl_objects` parses the lines of a text; :func:`read_jsonl` reads a whole file, a
malformed line raising :class:`JsonlError` naming the file and line; :func:`append_jsonl` and
:func:`write_jsonl` write rows (the whole file atomically, :mod:`cleanmap_train.atomic`). Lines end
at LF only (:func:`split_lines`): JSON allows U+2028, U+0085 and other Unicode line breaks
inside strings, and ``str.splitlines`` would cut a valid row there. ``scoring.writer`` keeps its own journal reader on top of
:func:`jsonl_objects` (it tolerates a cut-short last line left by a killed write).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from . import atomic
from .paths import read_regular

#: The deepest nesting of arrays and objects a JSON text may have (a GeoJSON polygon is 4 deep).
JSON_MAX_DEPTH = 100
#: The most digits an integer in a JSON text may have.
JSON_MAX_INT_DIGITS = 1000
#: The largest JSON file :func:`read_json` reads (a 10^6-point GeoJSON map is about 40 MB).
JSON_MAX_BYTES = 512 * 2**20
#: How much of a bad value a message quotes.
QUOTE_CHARS = 200


class JsonlError(ValueError):
    """A JSONL file (or one of its lines) is unusable; the message names the file and line."""


class JsonError(ValueError):
    """A JSON text is unusable: ``detail`` (what is wrong) at ``line`` (1-based); ``problem`` is
    ``"not valid JSON ({detail})"``."""

    def __init__(self, detail: str, line: int = 1):
        self.detail, self.line = detail, line
        self.problem = f"not valid JSON ({detail})"
        super().__init__(f"line {line}: {self.problem}")


class _NonFinite(ValueError):
    """A NaN or infinity in a row (JSON allows neither; Python's parser would read them)."""


class _LongInt(ValueError):
    """An integer of more digits than :data:`JSON_MAX_INT_DIGITS`."""


def _refuse_constant(name: str):
    raise _NonFinite(name)


def _int(digits: str) -> int:
    if len(digits) - digits.startswith("-") > JSON_MAX_INT_DIGITS:
        raise _LongInt(f"an integer of {len(digits.lstrip('-')):,} digits; at most {JSON_MAX_INT_DIGITS:,} are read")
    return int(digits)


_STRING = re.compile(rb'"(?:[^"\\\n]|\\.)*"')
_OPEN = np.zeros(256, np.int8)
_OPEN[[ord("["), ord("{")]] = 1
_OPEN[[ord("]"), ord("}")]] = -1


def too_deep(text: str, max_depth: int = JSON_MAX_DEPTH) -> int | None:
    """The line (1-based) at which ``text`` nests deeper than ``max_depth`` arrays and objects,
    or None (brackets inside strings do not count)."""
    if text.count("[") + text.count("{") <= max_depth:
        return None
    data = _STRING.sub(b'""', text.encode("utf-8", "surrogatepass"))  # strings hold no raw newline
    depth = np.cumsum(_OPEN[np.frombuffer(data, np.uint8)], dtype=np.int64)
    over = np.flatnonzero(depth > max_depth)
    return None if over.size == 0 else data.count(b"\n", 0, int(over[0])) + 1


def parse_json(text: str, *, finite: bool = False, max_depth: int = JSON_MAX_DEPTH) -> Any:
    """The value of one JSON text; :class:`JsonError` for malformed JSON, nesting deeper than
    ``max_depth``, an integer longer than :data:`JSON_MAX_INT_DIGITS` and (with ``finite``) a
    ``NaN`` or ``Infinity``, which Python's parser would otherwise read."""
    deep = too_deep(text, max_depth)
    if deep is not None:
        raise JsonError(f"nested deeper than {max_depth} arrays and objects", deep)
    try:
        if finite:
            return json.loads(text, parse_int=_int, parse_constant=_refuse_constant)
        return json.loads(text, parse_int=_int)
    except json.JSONDecodeError as e:
        raise JsonError(f"{e.msg} at column {e.colno}", e.lineno) from None
    except _NonFinite as e:
        raise JsonError(f"{e} is not a JSON number; give a finite value or null") from None
    except _LongInt as e:
        raise JsonError(str(e)) from None
    except RecursionError:
        raise JsonError("nested too deep to parse") from None


def read_json(path: str | Path, *, max_bytes: int = JSON_MAX_BYTES, max_depth: int = JSON_MAX_DEPTH,
              finite: bool = False) -> Any:
    """The value of the JSON file ``path`` (UTF-8, a BOM dropped; a regular file of at most
    ``max_bytes``). Raises :class:`JsonlError` with one line naming the file: ``"{path}: no such
    file"``, ``"{path}: ... not a regular file"``, ``"{path}: not UTF-8 text (byte 0xff at line
    2)"`` or ``"{path}: not valid JSON (line {n}: ...)"``."""
    p = Path(path)
    try:
        data = read_regular(p, what="JSON file", max_bytes=max_bytes)
    except FileNotFoundError:
        raise JsonlError(f"{p}: no such file") from None
    except OSError as e:
        raise JsonlError(str(e) if str(p) in str(e) else f"{p}: cannot read ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise JsonlError(f"{p}: not UTF-8 text (byte 0x{data[e.start]:02x} at line {line})") from None
    try:
        return parse_json(text.removeprefix("\ufeff"), finite=finite, max_depth=max_depth)
    except JsonError as e:
        raise JsonlError(f"{p}: not valid JSON (line {e.line}: {e.detail})") from None


def quoted(value: str, limit: int = QUOTE_CHARS) -> str:
    """``value`` cut to ``limit`` characters for a message (``"... (12,345 characters)"`` after)."""
    return value if len(value) <= limit else f"{value[:limit]}... ({len(value):,} characters)"


def read_text_lines(path: str | Path) -> list[str]:
    """The LF-separated lines of a UTF-8 file (a BOM dropped); bytes that are not UTF-8 are kept
    as surrogate escapes, so that :func:`undecodable` names the line that holds them. Only a
    regular file is read (:func:`cleanmap_train.paths.read_regular`: a FIFO or a device is a
    :class:`~cleanmap_train.paths.NotARegularFile`, an ``OSError``, never waited on)."""
    text = read_regular(path, what="text file").decode("utf-8", errors="surrogateescape")
    return split_lines(text.removeprefix("\ufeff"))


def split_lines(text: str) -> list[str]:
    """The lines of a JSONL text, split at LF only (a CR before it is JSON whitespace)."""
    lines = text.split("\n")
    return lines[:-1] if lines and lines[-1] == "" else lines


def undecodable(line: str) -> str | None:
    """The problem of a line decoded with ``errors="surrogateescape"`` that held bytes that are not
    UTF-8 (``"not UTF-8 text (byte 0xff at column 7)"``), or None for a clean line."""
    for col, ch in enumerate(line, start=1):
        if "\udc80" <= ch <= "\udcff":
            return f"not UTF-8 text (byte 0x{ord(ch) - 0xDC00:02x} at column {col})"
    return None


def jsonl_objects(lines: Iterable[str], *, finite: bool = False) -> Iterator[tuple[int, dict | None, str | None]]:
    """``(line number, object, None)`` for each JSON-object line of a JSONL text, or
    ``(line number, None, problem)`` for a line that is not one; blank lines are skipped. Callers
    raise or collect the problems, naming their file. A line decoded with
    ``errors="surrogateescape"`` that held non-UTF-8 bytes is a problem of that line only. With
    ``finite``, a number JSON cannot hold (``NaN``, ``Infinity``, which Python's parser accepts)
    is a problem of its line too (annotations); without, it reads as a float (metrics logs). The
    limits of :func:`parse_json` hold for every line."""
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        bad = undecodable(line)
        if bad:
            yield n, None, bad
            continue
        try:
            obj = parse_json(line, finite=finite)
        except JsonError as e:
            yield n, None, e.problem
            continue
        if not isinstance(obj, dict):
            yield n, None, f"expected a JSON object, got {type(obj).__name__}"
            continue
        yield n, obj, None


def read_jsonl(path: str | Path) -> list[dict]:
    """The rows (JSON objects) of a JSONL file, blank lines skipped.

    Raises :class:`JsonlError` ``"{path}: no such file"`` or ``"{path} line {n}: {problem}"``
    for the first line that is not a JSON object.
    """
    p = Path(path)
    try:
        lines = read_text_lines(p)
    except FileNotFoundError:
        raise JsonlError(f"{p}: no such file") from None
    except OSError as e:  # a FIFO, a device, a folder
        raise JsonlError(str(e) if str(p) in str(e) else f"{p}: cannot read ({e.strerror or e})") from None
    rows = []
    for n, row, problem in jsonl_objects(lines):
        if problem:
            raise JsonlError(f"{p} line {n}: {problem}")
        rows.append(row)
    return rows


def _lines(rows: Iterable[Mapping], default) -> str:
    return "".join(json.dumps(dict(r), default=default) + "\n" for r in rows)


def append_jsonl(path: str | Path, rows: Mapping | Iterable[Mapping], *, default=None) -> None:
    """Append one row (a mapping) or several to ``path`` (created if missing), one line each;
    ``default`` is :func:`json.dumps`'s fallback for values JSON cannot hold."""
    text = _lines([rows] if isinstance(rows, Mapping) else rows, default)
    with Path(path).open("a", encoding="utf-8") as fh:
        fh.write(text)


def write_jsonl(path: str | Path, rows: Iterable[Mapping], *, default=None) -> None:
    """Write ``rows`` to ``path`` atomically (replacing it), one line each; ``default`` as in
    :func:`append_jsonl`. Raises :class:`cleanmap_train.atomic.OutputWriteError` on a full disk."""
    atomic.write_text(path, _lines(rows, default))
