"""Manifests of image paths for ``cleanmap score --engine ray``: Parquet or JSONL, one image a row.

A fleet's upload is listed as a table rather than a folder: each row names one image by ``path``
(a string) and may give its ``id`` (a string; default: the path as written). :func:`read_manifest`
reads one into the :class:`~.inputs.ImageInputs` the scorers take, with the rules of a saved
dataset's image paths (:mod:`.inputs`): a relative path is taken from the manifest's folder and
must stay inside it, an absolute one is read only with ``allow_absolute_paths``
(``--allow-absolute-paths``: the user grants it), and a URI (``s3://``, ``https://``) is refused
(mount the bucket and list its paths). Every refusal, and a row without a string ``path``, is one
:class:`~.inputs.InputError` line naming the manifest and the row, before anything is scored. JSONL
is read with the bounded parser of :mod:`cleanmap_train.jsonl`.

:func:`open_score_inputs` is :func:`~.inputs.open_inputs` plus manifests (a file ending in
``.parquet`` or ``.jsonl``).
"""

from __future__ import annotations

import re
from pathlib import Path

from ..jsonl import jsonl_objects, read_text_lines
from ..paths import PathOutsideRoot, inside
from .inputs import ImageInputs, InputError, InputItem, open_inputs

MANIFEST_SUFFIXES = (".parquet", ".jsonl")
_URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def is_manifest(source) -> bool:
    return isinstance(source, (str, Path)) and Path(source).suffix.lower() in MANIFEST_SUFFIXES


def _parquet_rows(path: Path) -> list[tuple[str, dict]]:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path, columns=None)
    except Exception as e:  # pyarrow raises several types for a corrupt file
        raise InputError(f"{path}: cannot read the Parquet manifest: {e}") from None
    if "path" not in table.column_names:
        raise InputError(f"{path}: a manifest needs a 'path' column (columns: {', '.join(table.column_names)})")
    columns = [c for c in ("id", "path") if c in table.column_names]
    return [(f"{path} row {k}", row) for k, row in enumerate(table.select(columns).to_pylist(), 1)]


def _jsonl_rows(path: Path) -> list[tuple[str, dict]]:
    try:
        lines = read_text_lines(path)
    except OSError as e:  # a FIFO, a device, a folder
        raise InputError(f"{path}: cannot read the manifest ({e.strerror or e})") from None
    rows = []
    for n, row, problem in jsonl_objects(lines):
        if problem:
            raise InputError(f"{path} line {n}: {problem}")
        rows.append((f"{path} line {n}", row))
    return rows


def read_manifest(path: str | Path, *, allow_absolute_paths: bool = False) -> ImageInputs:
    """The images a Parquet or JSONL manifest names (see the module's rules)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such manifest file")
    rows = _parquet_rows(p) if p.suffix.lower() == ".parquet" else _jsonl_rows(p)
    items = []
    for where, row in rows:
        entry, id_ = row.get("path"), row.get("id", row.get("path"))
        if not isinstance(entry, str) or not entry:
            raise InputError(f"{where}: a manifest row needs a non-empty string 'path' (got {entry!r:.80})")
        if not isinstance(id_, str) or not id_:
            raise InputError(f"{where}: 'id' must be a non-empty string (got {id_!r:.80})")
        if _URI.match(entry):
            raise InputError(f"{where}: {entry!r:.200} is a URI; this scorer reads files (mount the storage "
                             "and give the paths)")
        try:
            inside(p.parent, entry, what="image", allow_absolute=allow_absolute_paths,
                   hint="--allow-absolute-paths allows it")
        except PathOutsideRoot as e:
            raise InputError(f"{where}: {e}") from None
        image = Path(entry)
        items.append(InputItem(id_, path=image if image.is_absolute() else p.parent / image))
    if not items:
        raise InputError(f"{p}: the manifest names no images")
    return ImageInputs(items, str(p))


def open_score_inputs(source, *, allow_absolute_paths: bool = False) -> ImageInputs:
    """:func:`~.inputs.open_inputs`, and a Parquet or JSONL manifest (:func:`read_manifest`)."""
    if is_manifest(source):
        return read_manifest(source, allow_absolute_paths=allow_absolute_paths)
    return open_inputs(source, allow_absolute_paths=allow_absolute_paths)
