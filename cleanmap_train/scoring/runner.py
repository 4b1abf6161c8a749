"""``score_dataset``: score every image of a folder, file list or dataset into a restartable file.

Implements issue 5 item 3 on top of :mod:`.inputs` and :mod:`.writer`:

* ids already written to ``out_file`` (or its shard journals) are skipped, so a killed run
  resumes where it stopped and no id is written twice;
* an image that cannot be decoded becomes ``{"id": ..., "error": "<file>: ..."}`` and the run
  goes on;
* started as n processes (``accelerate launch`` on GPUs, ``torchrun`` on CPUs), process i scores
  every n-th image into its own shard journal; the main process merges the shards into
  ``out_file`` at the end.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from tqdm.auto import tqdm

from .inputs import UnreadableImage, open_inputs
from .writer import JournalWriter, OutputError, journal_path, merge_shards, scan_output


@dataclass(frozen=True)
class ScoreSummary:
    """What one ``score_dataset`` call did (counts over this process's share, except ``total``)."""

    out: str
    total: int
    skipped: int
    scored: int
    errors: int
    rows_in_file: int | None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def process_state(device: str = "auto"):
    """accelerate's ``PartialState`` for scoring on ``device``.

    On a machine without CUDA (or ``device="cpu"``) it is built with ``cpu=True``, which is what
    lets CPU processes started by ``torchrun`` find each other over gloo (on GPUs, processes from
    ``accelerate launch`` / ``torchrun`` use NCCL as usual).
    """
    import torch
    from accelerate import PartialState

    cpu = device == "cpu" or (device == "auto" and not torch.cuda.is_available())
    return PartialState(cpu=cpu)


def _check_coordinated(state) -> None:
    """Refuse to run when a launcher started several processes that do not see each other: they
    would all score every image into the same file."""
    world = int(os.environ.get("WORLD_SIZE", "1") or 1)
    if world > 1 and state.num_processes != world:
        raise RuntimeError(f"WORLD_SIZE is {world} but this process sees {state.num_processes} process(es); "
                           "start the processes with accelerate launch / torchrun so that they coordinate")


def score_dataset(scorer, source, out_file: str | Path, *, progress: bool = True, state=None) -> ScoreSummary:
    """Score the images of ``source`` into ``out_file`` (JSONL, or Parquet if it ends in .parquet).

    Args:
        scorer: a :class:`Scorer` (or any registered scorer: ``config`` + ``score_images``).
        source: an image folder, a file list, a ``save_to_disk`` folder, a ``datasets.Dataset``
            or a list of image paths (see :func:`open_inputs`).
        out_file: the output; rows already in it (or in its shards) are kept and skipped.
        progress: show a progress bar (main process only).
        state: an ``accelerate.PartialState`` (default: the current one).
    Returns:
        a :class:`ScoreSummary`.
    """
    inputs = open_inputs(source)
    out = Path(out_file)
    state = state or process_state(str(getattr(scorer, "device", "auto")))
    _check_coordinated(state)
    done, written_factors = scan_output(out)
    wanted = tuple(sorted(scorer.config.factor_keys))
    if written_factors is not None and written_factors != wanted:
        raise OutputError(f"{out}: rows were written with factors {list(written_factors)}, this run scores "
                          f"{list(wanted)}; use the same --factors-set or another --out")
    share = [item for k, item in enumerate(inputs) if k % state.num_processes == state.process_index]
    todo = [item for item in share if item.id not in done]
    batch_size = scorer.config.batch_size
    scored = errors = 0
    bar = tqdm(total=len(todo), desc="scoring", unit="img", disable=not (progress and state.is_main_process))
    with JournalWriter(journal_path(out, state.process_index, state.num_processes)) as writer:
        for start in range(0, len(todo), batch_size):
            batch = todo[start:start + batch_size]
            rows: list[dict | None] = [None] * len(batch)
            images, slots = [], []
            for i, item in enumerate(batch):
                try:
                    images.append(inputs.load(item))
                    slots.append(i)
                except UnreadableImage as e:
                    rows[i] = {"id": item.id, "error": str(e)}
                    errors += 1
            if images:
                for i, row in zip(slots, scorer.score_images(images), strict=True):
                    rows[i] = {"id": batch[i].id, **row}
                    scored += 1
            writer.write(rows)
            bar.update(len(batch))
    bar.close()
    state.wait_for_everyone()
    rows_in_file = None
    if state.is_main_process:
        rows_in_file = merge_shards(out)["rows"]
    state.wait_for_everyone()
    return ScoreSummary(str(out), len(inputs), len(share) - len(todo), scored, errors, rows_in_file)
