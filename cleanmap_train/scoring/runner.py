"""``score_dataset``: score every image of a folder, file list or dataset into a restartable file.

On top of :mod:`.inputs` and :mod:`.writer`:

* the main process holds the output's lock (:mod:`cleanmap_train.locks`) from the first read
  to the last write, so a second run on the same file stops at once instead of scoring beside
  it, and a lock left by a killed run is taken over;
* ids already written to ``out_file`` (or its shard journals) are skipped, so a killed run
  resumes where it stopped and no id is written twice; ids that an existing file already holds
  more than once are reported in the summary (:func:`.writer.repair_output` keeps the first);
  an id whose only row is an error row is scored again (``retried`` in the summary), and its new
  row takes the error row's place;
* an image that cannot be decoded becomes ``{"id": ..., "error": "<file>: ..."}`` and the run
  goes on;
* started as n processes (``accelerate launch`` on GPUs, ``torchrun`` on CPUs), process i scores
  every n-th image into its own shard journal; the main process merges the shards into
  ``out_file`` at the end;
* images are decoded and put through the model's transform in DataLoader workers
  (``num_workers``), so the forward passes do not wait for JPEG decoding.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..distributed import check_coordinated, process_state
from ..locks import locked_output
from .inputs import UnreadableImage, open_inputs
from .writer import JournalWriter, OutputError, journal_path, merge_shards, scan_output_ids


@dataclass(frozen=True)
class ScoreSummary:
    """What one ``score_dataset`` call did (counts over this process's share, except ``total``)."""

    out: str
    total: int
    skipped: int
    scored: int
    errors: int
    rows_in_file: int | None
    #: ids the output file holds more than once after this run (0 once shards were merged,
    #: which keeps the first row of each); the first few are in ``duplicate_examples``
    duplicate_ids: int = 0
    duplicate_examples: tuple[str, ...] = ()
    #: seconds from the first image scored to the merged output (the model's loading and, with
    #: several processes, their start-up not included; the slowest process's)
    seconds: float | None = None
    #: ids of this share whose earlier rows were error rows, tried again (counted in scored / errors)
    retried: int = 0

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def score_dataset(scorer, source, out_file: str | Path, *, progress: bool = True, state=None,
                  num_workers: int = 0) -> ScoreSummary:
    """Score the images of ``source`` into ``out_file`` (JSONL, or Parquet if it ends in .parquet).

    Args:
        scorer: a :class:`Scorer` (or any registered scorer: ``config`` + ``score_images``).
        source: an image folder, a file list, a ``save_to_disk`` folder, a ``datasets.Dataset``
            or a list of image paths (see :func:`open_inputs`).
        out_file: the output; rows already in it (or in its shards) are kept and skipped.
        progress: show a progress bar (main process only).
        state: an ``accelerate.PartialState`` (default: the current one).
        num_workers: DataLoader worker processes that decode and transform the images (each
            process of a multi-process run has its own); 0 decodes in this process.
    Returns:
        a :class:`ScoreSummary`.
    Raises:
        cleanmap_train.locks.OutputLocked: another process is writing ``out_file`` (its lock
        ``OUT.lock`` names it); nothing is written.
    """
    inputs = open_inputs(source)
    out = Path(out_file)
    state = state or process_state(str(getattr(scorer, "device", "auto")))
    check_coordinated(state)
    with locked_output(out, is_main=state.is_main_process):
        found = scan_output_ids(out)
        wanted = tuple(sorted(scorer.config.factor_keys))
        if found.factor_keys is not None and found.factor_keys != wanted:
            raise OutputError(f"{out}: rows were written with factors {list(found.factor_keys)}, this run scores "
                              f"{list(wanted)}; use the same --factors-set or another --out")
        share = [item for k, item in enumerate(inputs) if k % state.num_processes == state.process_index]
        todo = [item for item in share if item.id not in found.ids or item.id in found.error_ids]
        retried = sum(item.id in found.error_ids for item in todo)
        t0 = time.perf_counter()
        scored, errors = _score_into(scorer, inputs, todo, journal_path(out, state.process_index, state.num_processes),
                                     progress=progress and state.is_main_process, num_workers=num_workers)
        state.wait_for_everyone()
        rows_in_file, duplicates = None, found.duplicates
        if state.is_main_process:
            # retried rows were appended beside their error rows: one row per id again
            rewrite = bool(found.error_ids)
            merged = merge_shards(out, rewrite=rewrite)
            rows_in_file = merged["rows"]
            if merged["merged_shards"] or rewrite:  # the merge rewrote the file, one row per id
                duplicates = ()
    state.wait_for_everyone()
    return ScoreSummary(str(out), len(inputs), len(share) - len(todo), scored, errors, rows_in_file,
                        len(duplicates), duplicates[:5], round(time.perf_counter() - t0, 3), retried)


class _Decoded:
    """The images still to score, decoded and transformed on access (a map-style dataset), so
    that DataLoader workers do it beside the model's forward passes. An image that cannot be
    decoded gives its error message instead of pixels (the runner writes it as an error row)."""

    def __init__(self, inputs, items: list, transform):
        self.inputs, self.items, self.transform = inputs, items, transform

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int):
        item = self.items[i]
        try:
            image = self.inputs.load(item)
        except UnreadableImage as e:
            return item.id, None, str(e)
        return item.id, (image if self.transform is None else self.transform(image)), None


def _collate(samples: list) -> tuple[list[str], object, list[str | None]]:
    """(ids, pixels of the readable images stacked (B, 3, S, S), or their PIL images when the
    scorer has no ``image_transform``, per-sample error or None)."""
    ids = [s[0] for s in samples]
    errors = [s[2] for s in samples]
    arrays = [s[1] for s in samples if s[2] is None]
    if not arrays or not hasattr(arrays[0], "shape"):
        return ids, arrays, errors
    if isinstance(arrays[0], np.ndarray):  # a numpy transform (the ONNX student, which runs without torch)
        return ids, np.stack(arrays), errors
    import torch

    return ids, torch.stack(arrays), errors


def _batches(dataset: _Decoded, batch_size: int, num_workers: int, pin_memory: bool):
    """The collated batches of ``dataset`` in order: torch's DataLoader when worker processes decode
    or memory is pinned, else read here (what the DataLoader does with no workers; a runtime
    without torch, such as the ONNX student's, takes this path)."""
    if num_workers == 0 and not pin_memory:
        return (_collate([dataset[i] for i in range(start, min(start + batch_size, len(dataset)))])
                for start in range(0, len(dataset), batch_size))
    import torch

    return torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=num_workers,
                                       collate_fn=_collate, pin_memory=pin_memory)


def _score_into(scorer, inputs, todo: list, journal: Path, *, progress: bool, num_workers: int = 0
                ) -> tuple[int, int]:
    """Score ``todo`` in batches, appending each batch's rows to ``journal``; (scored, errors).

    Images are decoded and transformed by ``num_workers`` DataLoader worker processes (0: in
    this process), into pinned memory when the scorer runs on CUDA.
    """
    transform = getattr(scorer, "image_transform", None)
    loader = _batches(_Decoded(inputs, todo, transform), scorer.config.batch_size, num_workers,
                      pin_memory=str(getattr(scorer, "device", "")).startswith("cuda"))
    scored = errors = 0
    bar = tqdm(total=len(todo), desc="scoring", unit="img", disable=not progress)
    with JournalWriter(journal) as writer:
        for ids, pixels, failed in loader:
            rows: list[dict] = []
            if len(pixels):
                scored_rows = scorer.score_images(pixels) if transform is None else scorer.score_pixel_values(pixels)
                scored_rows = iter(scored_rows)
            for id_, error in zip(ids, failed, strict=True):
                if error is not None:
                    rows.append({"id": id_, "error": error})
                    errors += 1
                else:
                    rows.append({"id": id_, **next(scored_rows)})
                    scored += 1
            writer.write(rows)
            bar.update(len(ids))
    bar.close()
    return scored, errors
