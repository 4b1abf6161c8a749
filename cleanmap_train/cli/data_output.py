"""Where a ``cleanmap data`` command writes its dataset: the ``--out`` check, the recorded command
line and the save (``Dataset.save_to_disk`` plus a ``README.md`` dataset card, and the label
histogram printed).

The save is atomic (:func:`cleanmap_train.atomic.atomic_dir`): the dataset and its card are written
to ``.OUT.<random>.tmp`` beside ``--out`` and renamed onto it when complete, so a full disk or a
kill leaves the earlier dataset (``--overwrite``) or no folder, never a cut-short one that a rerun
would then refuse as not empty.

Shared by :mod:`.data` and :mod:`.data_lanes`, and below both: neither imports the other for it.
"""

from __future__ import annotations

import shlex
from collections.abc import Callable
from pathlib import Path

from .. import atomic

#: Files that mark a folder as a saved dataset (``Dataset.save_to_disk``).
DATASET_MARKERS = ("dataset_info.json", "state.json")


def prepare_out(out: Path, overwrite: bool) -> None:
    """Refuse to write into a non-empty folder unless it is a dataset and --overwrite is given
    (the dataset is replaced by :func:`save_dataset` once the new one is complete)."""
    from . import UsageError

    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise UsageError(f"--out {out}: directory is not empty (use --overwrite to replace a dataset)")
        if not any((out / m).exists() for m in DATASET_MARKERS):
            raise UsageError(f"--out {out}: --overwrite only replaces a saved dataset; this folder is not one")


def command_line(parts: list) -> str:
    """The ``cleanmap data ...`` command that made a dataset, shell-quoted (for its card)."""
    return "cleanmap data " + " ".join(shlex.quote(str(p)) for p in parts)


def save_dataset(ds, out: Path, *, kind: str, command: str, parameters: dict,
                 also: Callable[[Path], None] | None = None) -> None:
    """Save ``ds`` to ``out`` with its dataset card, atomically (see the module docstring), and
    print its label histogram; ``also(folder)`` writes further files into the new folder."""
    from ..data.cards import dataset_card
    from ..data.labels import histogram_table

    with atomic.atomic_dir(out) as tmp:
        ds.save_to_disk(str(tmp))
        atomic.write_text(tmp / "README.md", dataset_card(ds, kind=kind, command=command, parameters=parameters))
        if also is not None:
            also(tmp)
    print(f"wrote {len(ds)} rows to {out} (dataset card: {out / 'README.md'})")
    print("label histogram (counts of each value 0..10, nulls; label-derived GCS/DPCS bins):")
    print(histogram_table(ds))
