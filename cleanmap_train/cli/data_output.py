"""Where a ``cleanmap data`` command writes its dataset: the ``--out`` check, the recorded command
line and the save (``Dataset.save_to_disk`` plus a ``README.md`` dataset card, and the label
histogram printed).

Shared by :mod:`.data` and :mod:`.data_lanes`, and below both: neither imports the other for it.
"""

from __future__ import annotations

import shlex
import shutil
from pathlib import Path

from .. import atomic

#: Files that mark a folder as a saved dataset (``Dataset.save_to_disk``).
DATASET_MARKERS = ("dataset_info.json", "state.json")


def prepare_out(out: Path, overwrite: bool) -> None:
    """Refuse to write into a non-empty folder unless it is a dataset and --overwrite is given."""
    from . import UsageError

    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise UsageError(f"--out {out}: directory is not empty (use --overwrite to replace a dataset)")
        if not any((out / m).exists() for m in DATASET_MARKERS):
            raise UsageError(f"--out {out}: --overwrite only replaces a saved dataset; this folder is not one")
        shutil.rmtree(out)


def command_line(parts: list) -> str:
    """The ``cleanmap data ...`` command that made a dataset, shell-quoted (for its card)."""
    return "cleanmap data " + " ".join(shlex.quote(str(p)) for p in parts)


def save_dataset(ds, out: Path, *, kind: str, command: str, parameters: dict) -> None:
    """Save ``ds`` to ``out`` with its dataset card and print its label histogram."""
    from ..data.cards import dataset_card
    from ..data.labels import histogram_table

    ds.save_to_disk(str(out))
    atomic.write_text(out / "README.md", dataset_card(ds, kind=kind, command=command, parameters=parameters))
    print(f"wrote {len(ds)} rows to {out} (dataset card: {out / 'README.md'})")
    print("label histogram (counts of each value 0..10, nulls; label-derived GCS/DPCS bins):")
    print(histogram_table(ds))
