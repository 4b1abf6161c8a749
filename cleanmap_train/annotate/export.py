"""Label Studio's JSON and JSON-MIN exports, read task by task in bounded memory (docs/annotation.md).

Label Studio writes either form as one JSON array:

* JSON (the full form): one object per task, ``{"id", "data", "annotations": [...], ...}``; each
  annotation has ``id``, ``completed_by`` (the rater's user id, or an object with ``id`` and
  ``email``), ``was_cancelled`` (a skipped task), ``updated_at`` and ``result``: one item per
  control answered, ``{"from_name", "type", "value": {"number": 7} | {"choices": ["clear"]} |
  {"text": ["..."]}}``;
* JSON-MIN: one flat object per annotation: the task's ``data`` fields, ``id`` (the task),
  ``annotator``, ``annotation_id``, ``created_at``, ``updated_at``, ``lead_time`` and each
  control's answer under its name (``[{"number": 7}]``, ``"clear"``, a text). Label Studio leaves
  cancelled annotations out of this form, and writes a task nobody rated as a row without
  ``annotation_id`` and ``annotator``.

The file is opened only if it is a regular file and at most ``max_bytes`` long (refused in one
line before a byte is parsed), and parsed as a stream (``ijson``): one task at a time is in
memory, so a 100 MB export reads in the memory of its largest task. Every problem names the task
(and annotation): an unknown control, a score outside 0..10 or not an integer, a lane clarity
that is not ``clear`` / ``unclear``, a missing rater, malformed JSON after the last good task.
Cancelled (skipped) annotations and tasks nobody rated are left out and counted.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..data.schema import check_score
from ..factors import FACTOR_KEYS
from ..jsonl import quoted
from ..paths import open_regular
from .config import LANE_CLARITY_ANSWERS, OTHER_CONTROLS

#: The largest export read (``--max-export-mb``).
EXPORT_MAX_BYTES = 512 * 2**20
#: Every control name an export may answer: any factor (the set is the project's), the others.
CONTROL_TYPES: dict[str, str] = {**{k: "number" for k in FACTOR_KEYS}, **OTHER_CONTROLS}
#: The per-annotation keys of a JSON-MIN row that are no control and no task data.
MIN_META = ("id", "annotator", "annotation_id", "created_at", "updated_at", "lead_time", "agreement")
#: The task data fields ``cleanmap annotate tasks`` writes.
TASK_DATA = ("image", "path", "score_id", "uncertainty")
_RATER = re.compile(r"[A-Za-z0-9._@+-]{1,128}")
#: How many problems an error lists before "and N more".
MAX_LISTED = 5


class ExportError(ValueError):
    """A Label Studio export that cannot be read; ``problems`` lists the first
    :data:`MAX_LISTED` ``task N: problem`` of ``total``."""

    def __init__(self, path, problems: list[str], total: int | None = None):
        self.problems = list(problems[:MAX_LISTED])
        self.total = max(total or 0, len(problems))
        more = f" (and {self.total - 1} more)" if self.total > 1 else ""
        super().__init__(f"{path}: {problems[0]}{more}")


class Problems:
    """The problems of a file: the first :data:`MAX_LISTED` kept, all counted."""

    def __init__(self):
        self.listed: list[str] = []
        self.total = 0

    def add(self, problem: str) -> None:
        self.total += 1
        if len(self.listed) < MAX_LISTED:
            self.listed.append(problem)

    def raise_if_any(self, path) -> None:
        if self.total:
            raise ExportError(path, self.listed, self.total)


@dataclass(frozen=True)
class Annotation:
    """One rater's submitted answers on one task."""

    task: str
    annotation: str | None
    rater: str
    updated_at: str | None
    data: dict
    #: control name -> answer: an int 0..10 (factors, on the prompt's scale), ``clear`` /
    #: ``unclear`` (lane clarity), a text (description)
    answers: dict

    @property
    def where(self) -> str:
        return f"task {self.task}" + (f" (annotation {self.annotation})" if self.annotation else "")


@dataclass
class Export:
    """What an export holds: the submitted annotations, and what was left out."""

    form: str
    source: Path
    annotations: list[Annotation] = field(default_factory=list)
    cancelled: int = 0
    unrated_tasks: int = 0
    tasks: int = 0


def _ident(value) -> str | None:
    if isinstance(value, bool) or not isinstance(value, (int, str)) or not str(value).strip():
        return None
    return str(value).strip()


def _rater(value) -> str:
    if isinstance(value, dict):
        value = value.get("email") or value.get("id")
    rater = _ident(value)
    if rater is None:
        raise ValueError(f"the rater ({quoted(repr(value))}) is missing or not a user id or email")
    if not _RATER.fullmatch(rater):
        raise ValueError(f"rater {quoted(repr(rater))} is not a Label Studio user id or email")
    return rater


def _unwrap(value, key: str):
    """A JSON-MIN answer as the full form's value holds it: ``[{"number": 7}]`` -> ``7``,
    ``{"text": ["a", "b"]}`` -> ``["a", "b"]``; a bare value as it is."""
    if isinstance(value, list) and len(value) == 1 and isinstance(value[0], dict):
        value = value[0]
    if isinstance(value, dict) and key in value:
        value = value[key]
    return value


def _answer(name: str, kind: str, value):
    """One control's answer, checked: int 0..10, a lane-clarity word, or a text (None: empty)."""
    if kind == "number":
        value = _unwrap(value, "number")
        if isinstance(value, list) and len(value) == 1:
            value = value[0]
        return check_score(name, value)  # ValueError naming it
    if kind == "choices":
        value = _unwrap(value, "choices")
        picked = value if isinstance(value, list) else [value]
        if len(picked) != 1 or picked[0] not in LANE_CLARITY_ANSWERS:
            raise ValueError(f"{name}={quoted(repr(value))} must be one of {', '.join(LANE_CLARITY_ANSWERS)}")
        return picked[0]
    value = _unwrap(value, "text")
    texts = value if isinstance(value, list) else [value]
    if not all(isinstance(t, str) for t in texts):
        raise ValueError(f"{name}={quoted(repr(value))} must be text")
    return "\n".join(texts).strip() or None


def _result_answers(result) -> dict:
    """The answers of a full-form annotation's ``result`` list."""
    if not isinstance(result, list):
        raise ValueError("'result' must be a list")
    answers = {}
    for item in result:
        name = item.get("from_name") if isinstance(item, dict) else None
        if name not in CONTROL_TYPES:
            raise ValueError(f"unknown control {quoted(repr(name))} (known: {', '.join(CONTROL_TYPES)})")
        kind = CONTROL_TYPES[name]
        value = item.get("value")
        if not isinstance(value, dict):
            raise ValueError(f"{name}: 'value' must be an object")
        key = {"number": "number", "choices": "choices", "textarea": "text"}[kind]
        if key not in value:
            raise ValueError(f"{name}: 'value' has no {key!r} (a {kind} control's answer)")
        if name in answers:
            raise ValueError(f"control {name!r} is answered twice")
        answers[name] = _answer(name, kind, value[key])
    return answers


def _full_task(task: dict, tid: str, out: Export) -> Iterator[Annotation]:
    data = task.get("data")
    if not isinstance(data, dict):
        raise ValueError("'data' must be an object")
    annotations = task.get("annotations")
    if not isinstance(annotations, list):
        raise ValueError("'annotations' must be a list")
    submitted = 0
    for ann in annotations:
        if not isinstance(ann, dict):
            raise ValueError("an annotation is not an object")
        aid = _ident(ann.get("id"))
        try:
            if ann.get("was_cancelled"):
                out.cancelled += 1
                continue
            submitted += 1
            yield Annotation(tid, aid, _rater(ann.get("completed_by")), _ident(ann.get("updated_at")), data,
                             _result_answers(ann.get("result")))
        except ValueError as e:
            raise ValueError(f"(annotation {aid}): {e}") from None
    if submitted == 0 and not any(isinstance(a, dict) and a.get("was_cancelled") for a in annotations):
        out.unrated_tasks += 1


def _min_row(row: dict, tid: str) -> Annotation | None:
    """One JSON-MIN row's annotation; None for the row of a task nobody rated (no annotation id
    and no rater: Label Studio writes one such row per unrated task)."""
    aid = _ident(row.get("annotation_id"))
    if aid is None and row.get("annotator") is None:
        return None
    try:
        answers, data = {}, {}
        for key, value in row.items():
            if key in CONTROL_TYPES:
                if value is not None:
                    answers[key] = _answer(key, CONTROL_TYPES[key], value)
            elif key in TASK_DATA:
                data[key] = value
            elif key not in MIN_META:
                raise ValueError(f"unknown control or task field {quoted(repr(key))} "
                                 f"(controls: {', '.join(CONTROL_TYPES)}; task fields: {', '.join(TASK_DATA)})")
        return Annotation(tid, aid, _rater(row.get("annotator")), _ident(row.get("updated_at")), data, answers)
    except ValueError as e:
        raise ValueError(f"(annotation {aid}): {e}" if aid else str(e)) from None


def _items(fh, path) -> Iterator[tuple[int, object]]:
    """``(index, value)`` of each element of the top-level array, parsed as a stream."""
    import ijson

    head = fh.read(4096).lstrip()
    if not head.startswith(b"["):
        raise ExportError(path, ["not a Label Studio export (a JSON array of tasks)"])
    fh.seek(0)
    items = ijson.items(fh, "item", use_float=True)
    n = 0
    while True:
        try:
            item = next(items)
        except StopIteration:
            return
        except (ijson.JSONError, ValueError, RecursionError) as e:
            detail = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            after = f"after element {n} of the array" if n else "in the first element of the array"
            raise ExportError(path, [f"not valid JSON {after} ({quoted(detail)})"]) from None
        yield n, item
        n += 1


def read_export(path: str | Path, *, max_bytes: int = EXPORT_MAX_BYTES) -> Export:
    """The submitted annotations of a Label Studio JSON or JSON-MIN export (the form is told from
    its first element); :class:`ExportError` listing every bad task (the first named in the one
    line), nothing returned then."""
    path = Path(path)
    try:
        fh = open_regular(path, what="Label Studio export")
    except FileNotFoundError:
        raise ExportError(path, ["no such file"]) from None
    except OSError as e:
        raise ExportError(path, [str(e).removeprefix(f"{path}: ")]) from None
    with fh:
        size = os.fstat(fh.fileno()).st_size
        if size > max_bytes:
            raise ExportError(path, [f"an export of {size:,} bytes is larger than the {max_bytes:,} bytes read "
                                     "(raise --max-export-mb, or export fewer tasks)"])
        out, problems = None, Problems()
        for n, item in _items(fh, path):
            tid = _ident(item.get("id")) if isinstance(item, dict) else None
            if tid is None:
                problems.add(f"element {n} of the array has no task 'id'")
                continue
            if out is None:
                out = Export("json" if "annotations" in item else "json-min", path)
            try:
                if out.form == "json":
                    out.tasks += 1
                    out.annotations.extend(_full_task(item, tid, out))
                else:
                    ann = _min_row(item, tid)
                    if ann is None:
                        out.unrated_tasks += 1
                    else:
                        out.annotations.append(ann)
            except ValueError as e:
                problems.add(f"task {tid}{' ' if str(e).startswith('(') else ': '}{e}")
    problems.raise_if_any(path)
    if out is None:
        raise ExportError(path, ["the export holds no tasks"])
    if out.form == "json-min":
        out.tasks = len({a.task for a in out.annotations}) + out.unrated_tasks
    return out

