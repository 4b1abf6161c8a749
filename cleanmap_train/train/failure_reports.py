"""Refused writes of the processes a training run started (``run.processes``), reported to their caller.

A started process whose write the storage refuses (a full disk, a quota, a read-only folder) writes
a small JSON report into the output directory instead of a traceback
(:func:`write_failure_report`, called by :mod:`.split_process`); the caller
(:func:`cleanmap_train.train.processes.train_in_processes`) reads them back
(:func:`read_failure_reports`) and raises the first as one line. Both sides import this module,
neither the other.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

from ..atomic import OutputWriteError

#: Where a started process reports a write the storage refused (in the output directory).
FAILURE_GLOB = ".process-*-failed.json"


def write_failure_report(out: Path, rank: int, error: Exception, cause: str | None) -> None:
    """Record a started process's refused write (``{"rank", "error", "errno"}``) for the caller;
    best effort (the disk may be full: a report that cannot be written is left out)."""
    filename = getattr(error, "filename", None) or out
    message = str(error) if isinstance(error, OutputWriteError) else f"{filename}: cannot write ({cause})"
    with contextlib.suppress(OSError):  # the full disk may refuse the report too: the caller says the rest
        (out / f".process-{rank}-failed.json").write_text(json.dumps(
            {"rank": rank, "error": message, "errno": getattr(error, "errno", None)}))


def read_failure_reports(out: Path) -> list[dict]:
    """The reports of :func:`write_failure_report` in ``out``, by rank; removes them."""
    reports = []
    for p in sorted(out.glob(FAILURE_GLOB)):
        with contextlib.suppress(OSError, ValueError):  # a report cut short by the full disk is left out
            reports.append(json.loads(p.read_text()))
        p.unlink(missing_ok=True)
    return sorted(reports, key=lambda r: r.get("rank", 0))


def clear_failure_reports(out: Path) -> None:
    """Remove the reports an earlier run left in ``out``."""
    for p in out.glob(FAILURE_GLOB):
        p.unlink()
