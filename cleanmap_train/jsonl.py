"""JSON Lines files (https://jsonlines.org): one JSON object per line, the package's row format
(``cleanmap score`` outputs, ``metrics.jsonl``, annotation files, demo records).

:func:`jsonl_objects` parses the lines of a text; :func:`read_jsonl` reads a whole file, a
malformed line raising :class:`JsonlError` naming the file and line; :func:`append_jsonl` and
:func:`write_jsonl` write rows. ``scoring.writer`` keeps its own journal reader on top of
:func:`jsonl_objects` (it tolerates a cut-short last line left by a killed write).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path


class JsonlError(ValueError):
    """A JSONL file (or one of its lines) is unusable; the message names the file and line."""


def jsonl_objects(lines: Iterable[str]) -> Iterator[tuple[int, dict | None, str | None]]:
    """``(line number, object, None)`` for each JSON-object line of a JSONL text, or
    ``(line number, None, problem)`` for a line that is not one; blank lines are skipped. Callers
    raise or collect the problems, naming their file."""
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            yield n, None, f"not valid JSON ({e.msg} at column {e.colno})"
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
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise JsonlError(f"{p}: no such file") from None
    except UnicodeDecodeError as e:
        raise JsonlError(f"{p}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    rows = []
    for n, row, problem in jsonl_objects(text.splitlines()):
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
    """Write ``rows`` to ``path`` (replacing it), one line each; ``default`` as in :func:`append_jsonl`."""
    Path(path).write_text(_lines(rows, default), encoding="utf-8")
