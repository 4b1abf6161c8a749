"""``score_dataset``: score every image of a folder, file list or dataset into a restartable file.

On top of :mod:`.inputs` and :mod:`.writer`:

* the main process holds the output's lock (:mod:`cleanmap_train.locks`) from the first read
  to the last write, so a second run on the same file stops at once instead of scoring beside
  it, and a lock left by a killed run is taken over;
* ids already written to ``out_file`` (or its shard journals) are skipped, so a killed run
  resumes where it stopped and no id is written twice; ids that an existing file already holds
  more than once are reported in the summary (:func:`.writer.repair_output` keeps the first);
* an image that cannot be decoded becomes ``{"id": ..., "error": "<file>: ..."}`` and the run
  goes on;
* started as n processes (``accelerate launch`` on GPUs, ``torchrun`` on CPUs), process i scores
  every n-th image into its own shard journal; the main process merges the shards into
  ``out_file`` at the end.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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

    def to_dict(self) -> dict:
        return dict(self.__dict__)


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
        todo = [item for item in share if item.id not in found.ids]
        scored, errors = _score_into(scorer, inputs, todo, journal_path(out, state.process_index, state.num_processes),
                                     progress=progress and state.is_main_process)
        state.wait_for_everyone()
        rows_in_file, duplicates = None, found.duplicates
        if state.is_main_process:
            merged = merge_shards(out)
            rows_in_file = merged["rows"]
            if merged["merged_shards"]:  # the merge rewrote the file, one row per id
                duplicates = ()
    state.wait_for_everyone()
    return ScoreSummary(str(out), len(inputs), len(share) - len(todo), scored, errors, rows_in_file,
                        len(duplicates), duplicates[:5])


def _score_into(scorer, inputs, todo: list, journal: Path, *, progress: bool) -> tuple[int, int]:
    """Score ``todo`` in batches, appending each batch's rows to ``journal``; (scored, errors)."""
    batch_size = scorer.config.batch_size
    scored = errors = 0
    bar = tqdm(total=len(todo), desc="scoring", unit="img", disable=not progress)
    with JournalWriter(journal) as writer:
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
    return scored, errors
