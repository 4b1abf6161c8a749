"""Restartable output of ``cleanmap score``: JSONL journals, resume by id, shard merge, repair.

Rows are appended to a JSONL *journal* and flushed to disk after every batch, so a killed run
keeps every finished batch; at most the one line being written is cut short, and it is dropped
(and its image scored again) on the next start. A re-run reads the ids already written (the
output file and any shard journals) and skips them, so no id is ever written twice (the runner
holds the output's lock, :mod:`cleanmap_train.locks`, so no second run writes beside it).
An id whose only rows are error rows (an image that could not be read, a path refused) is not
done: a re-run scores it again (the image may be readable now, or its path allowed) and the
output keeps the row of the last try, in place of the error row. A file that holds an id more
than once (written before that lock, or concatenated by hand) is reported by
:func:`scan_output_ids` and rewritten with one row per id by :func:`repair_output`.
Both read only score rows (:func:`not_a_score_row`): a file of some other kind on the same path
(a ratings file with the same ids) is an :class:`OutputError` naming the file and its first row that
is no score row, and is neither skipped as written nor appended to.

* One process writing JSONL: the journal is the output file itself.
* Parquet output, or several processes (``accelerate launch``): process i of n writes
  ``FILE.shard-i-of-n.jsonl``; at the end the main process merges the output file's rows and
  every shard journal into FILE (JSONL or Parquet, by FILE's suffix, written atomically:
  :mod:`cleanmap_train.atomic`), then removes the shards.

A write that fails (a full disk, a quota, a read-only folder) cuts the journal back to its last
whole row and raises :class:`cleanmap_train.atomic.OutputWriteError`, one line naming the file and
how many rows it keeps; a merge that fails keeps the shard journals and the previous output. Either
way the same command, rerun with room on the disk, resumes: every id is written once.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from ..atomic import OutputWriteError, atomic_path, write_failed
from ..jsonl import jsonl_objects, split_lines

SHARD_GLOB = ".shard-*-of-*.jsonl"
#: The columns of a written row, in order; error rows have only ``id`` and ``error``.
ROW_COLUMNS = ("id", "factors", "distributions", "c_l", "visibility", "gcs", "dpcs", "error")


class OutputError(ValueError):
    """The output file (or a shard journal) is not something this writer wrote."""


def is_parquet(path: str | Path) -> bool:
    return Path(path).suffix.lower() == ".parquet"


def journal_path(out: str | Path, process_index: int = 0, num_processes: int = 1) -> Path:
    """Where process ``process_index`` of ``num_processes`` appends its rows."""
    out = Path(out)
    if num_processes == 1 and not is_parquet(out):
        return out
    return out.with_name(f"{out.name}.shard-{process_index:05d}-of-{num_processes:05d}.jsonl")


def shard_paths(out: str | Path) -> list[Path]:
    """All shard journals of ``out`` left by any run (any process count)."""
    out = Path(out)
    return sorted(out.parent.glob(out.name + SHARD_GLOB)) if out.parent.is_dir() else []


def read_jsonl(path: str | Path) -> list[dict]:
    """Rows of a JSONL journal. A cut-short last line (a killed write) is ignored; any other bad
    line is an :class:`OutputError` naming the file and line."""
    return [row for _, row in _numbered_jsonl(path)]


def _numbered_jsonl(path: str | Path) -> list[tuple[str, dict]]:
    """``("FILE line N", row)`` for each row of a JSONL journal (see :func:`read_jsonl`)."""
    p = Path(path)
    if not p.is_file():
        return []
    data = p.read_bytes()
    complete = data[: data.rfind(b"\n") + 1]
    rows = []
    for n, row, problem in jsonl_objects(split_lines(complete.decode("utf-8", errors="replace"))):
        if problem:
            raise OutputError(f"{p} line {n}: {problem}; is this a `cleanmap score` output?")
        if not isinstance(row.get("id"), str):
            raise OutputError(f"{p} line {n}: a row needs a string 'id'")
        rows.append((f"{p} line {n}", row))
    return rows


def read_rows(path: str | Path) -> list[dict]:
    """Rows of a finished output file (JSONL or Parquet); error rows have ``error`` set."""
    return [row for _, row in numbered_rows(path)]


def numbered_rows(path: str | Path) -> list[tuple[str, dict]]:
    """``(where, row)`` for each row of an output file: ``"FILE line N"`` (JSONL) or ``"FILE row N"``
    (Parquet, 1-based)."""
    p = Path(path)
    if not is_parquet(p):
        return _numbered_jsonl(p)
    if not p.is_file():
        return []
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(p)
    except Exception as e:  # pyarrow raises several types for a corrupt file
        raise OutputError(f"{p}: cannot read Parquet: {e}") from None
    if "id" not in table.column_names:
        raise OutputError(f"{p}: no 'id' column; is this a `cleanmap score` output?")
    return [(f"{p} row {k}", {c: v for c, v in row.items() if v is not None})
            for k, row in enumerate(table.to_pylist(), 1)]


def not_a_score_row(row: dict) -> str | None:
    """Why ``row`` is no row ``cleanmap score`` writes (None when it is one): a scored row has
    ``gcs`` (a number) and an error row ``error`` (a string), and neither has a key outside
    :data:`ROW_COLUMNS`. A ratings file with the same ids (``id``, ``confidence`` or ``factors``)
    is not one."""
    other = [k for k in row if k not in ROW_COLUMNS]
    if other:
        return f"has the key(s) {', '.join(map(repr, other[:4]))}, which no score row has"
    if isinstance(row.get("error"), str):
        return None
    gcs = row.get("gcs")
    if not isinstance(gcs, (int, float)) or isinstance(gcs, bool):
        return "has neither a numeric 'gcs' (a scored image) nor an 'error' string (an unreadable one)"
    return None


def _score_rows(path: str | Path, reader=numbered_rows) -> list[dict]:
    """The rows of ``path``, each checked to be a score row: an :class:`OutputError` naming the
    file and the first row that is not one, so that nothing is skipped as written or appended
    to a file of some other kind."""
    rows = []
    for where, row in reader(path):
        problem = not_a_score_row(row)
        if problem:
            raise OutputError(f"{where}: not a `cleanmap score` row ({problem}); give another --out")
        rows.append(row)
    return rows


@dataclass(frozen=True)
class OutputIds:
    """What ``out`` and its shard journals already hold."""

    ids: set[str]
    #: factor keys of the first scored row (None when there is none)
    factor_keys: tuple[str, ...] | None
    #: ids held more than once, in the order of their first repeat
    duplicates: tuple[str, ...]
    #: rows beyond the first of each id
    extra_rows: int
    #: ids whose only rows are error rows (scored again by a re-run)
    error_ids: frozenset[str] = frozenset()


def scan_output_ids(out: str | Path) -> OutputIds:
    """The ids already written for ``out`` (its own rows plus every shard journal's), with
    the ids written more than once."""
    ids: set[str] = set()
    scored: set[str] = set()
    repeated: dict[str, None] = {}
    extra = 0
    factor_keys = None
    for rows in [_score_rows(out), *(_score_rows(s, _numbered_jsonl) for s in shard_paths(out))]:
        for row in rows:
            ok = row.get("error") is None
            # a retry of an error row is no repeat; a second row of a scored id is
            if row["id"] in scored:
                repeated[row["id"]] = None
                extra += 1
            ids.add(row["id"])
            if ok:
                scored.add(row["id"])
            if factor_keys is None and isinstance(row.get("factors"), dict):
                factor_keys = tuple(sorted(row["factors"]))
    return OutputIds(ids, factor_keys, tuple(repeated), extra, frozenset(ids - scored))


def scan_output(out: str | Path) -> tuple[set[str], tuple[str, ...] | None]:
    """Ids already written for ``out`` (its own rows plus every shard journal's), and the factor
    keys of the first scored row (None when there is none)."""
    found = scan_output_ids(out)
    return found.ids, found.factor_keys


class JournalWriter:
    """Appends rows to one JSONL journal, durably, one batch at a time."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rows = self._repair()
            self._file = open(self.path, "ab")  # noqa: SIM115 - closed in close()
        except OSError as e:
            raise write_failed(self.path, e, "nothing was written") from None

    def _repair(self) -> int:
        """Cut a partial last line (left by a killed write) so appends start on a fresh line;
        returns the number of whole lines kept."""
        if not self.path.is_file():
            return 0
        data = self.path.read_bytes()
        keep = data.rfind(b"\n") + 1
        if keep != len(data):
            with open(self.path, "r+b") as f:
                f.truncate(keep)
        return data.count(b"\n", 0, keep)

    def write(self, rows: Iterable[dict]) -> None:
        """Append ``rows`` and fsync; on an ``OSError`` the file is cut back to the rows before them
        and :class:`OutputWriteError` names the file and how many rows it keeps."""
        rows = list(rows)
        text = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in rows)
        if not text:
            return
        start = self._file.tell()
        try:
            self._file.write(text.encode("utf-8"))
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as e:
            self._cut_back(start)
            raise write_failed(self.path, e, f"kept the {self.rows} whole rows written before; rerun the same "
                                             "command to resume") from None
        self.rows += len(rows)

    def _cut_back(self, size: int) -> None:
        """Drop what a failed write left after ``size`` bytes (a cut line would read as a row)."""
        try:
            self._file.close()
        except OSError:
            pass  # the buffer that could not be flushed is dropped with the file object
        try:
            with open(self.path, "r+b") as f:
                f.truncate(size)
                os.fsync(f.fileno())
        except OSError:
            pass  # the next start cuts a partial last line anyway (_repair)
        self._file = open(self.path, "ab")  # noqa: SIM115 - closed in close()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> JournalWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _write_parquet(rows: list[dict], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = {c: [r.get(c) for r in rows] for c in ROW_COLUMNS}
    arrays = {c: pa.array(v) if any(x is not None for x in v) else pa.nulls(len(v), pa.string())
              for c, v in columns.items()}
    pq.write_table(pa.table(arrays), path)


def write_rows(rows: list[dict], path: str | Path) -> None:
    """Write a whole output file atomically (:func:`cleanmap_train.atomic.atomic_path`), JSONL or
    Parquet by suffix; on an ``OSError`` the previous file (if any) is left as it was."""
    p = Path(path)
    try:
        with atomic_path(p) as tmp:
            if is_parquet(p):
                _write_parquet(rows, tmp)
            else:
                tmp.write_text("".join(json.dumps(r, separators=(",", ":")) + "\n" for r in rows), encoding="utf-8")
    except OutputWriteError as e:
        shards = shard_paths(p)
        kept = f"; the rows stay in {len(shards)} shard journal(s) beside it" if shards else ""
        raise OutputWriteError(f"{e}{kept}; rerun the same command to finish", e.errno) from None


def _rewrite_first_per_id(out: Path, shards: list[Path]) -> dict:
    """Write the rows of ``out`` and then of ``shards`` into ``out``, one row of each id at its
    first place: its first scored row, or (an id never scored) its last error row, the latest
    try; remove the shards."""
    rows: list[dict] = []
    at: dict[str, int] = {}
    dropped = 0
    for row in _score_rows(out) + [r for s in shards for r in _score_rows(s, _numbered_jsonl)]:
        k = at.get(row["id"])
        if k is None:
            at[row["id"]] = len(rows)
            rows.append(row)
            continue
        dropped += 1
        if rows[k].get("error") is not None:  # a later try replaces an error row
            rows[k] = row
    write_rows(rows, out)
    for s in shards:
        s.unlink()
    return {"rows": len(rows), "merged_shards": len(shards), "duplicates_dropped": dropped}


def merge_shards(out: str | Path, *, rewrite: bool = False) -> dict:
    """Merge the output's rows and all shard journals into ``out``; remove the shards.

    Returns ``{"rows", "merged_shards", "duplicates_dropped"}``. A duplicate id keeps its
    first scored row (an error row, its last try: :func:`_rewrite_first_per_id`). ``rewrite``:
    rewrite ``out`` even without shards (after error rows were retried in it).
    """
    out = Path(out)
    shards = shard_paths(out)
    if not shards and not rewrite and (out.is_file() or not is_parquet(out)):
        return {"rows": len(read_rows(out)), "merged_shards": 0, "duplicates_dropped": 0}
    return _rewrite_first_per_id(out, shards)


def repair_output(out: str | Path) -> dict:
    """Rewrite ``out`` with one row per id, the first kept, merging in (and removing) any shard
    journals. The file is replaced atomically; the caller holds the output's lock.

    Returns ``{"rows", "merged_shards", "duplicates_dropped"}``.
    """
    out = Path(out)
    shards = shard_paths(out)
    if not out.is_file() and not shards:
        raise OutputError(f"{out}: no such output file (and no shard journals of it)")
    return _rewrite_first_per_id(out, shards)
