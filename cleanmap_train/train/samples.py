"""Training examples and the collator (docs/method.md, "Training recipe of the paper":
instruction samples, loss on answers only).

Dataset-level task sampling: each example is one (row, task) pair. Every row contributes one
example per task of the recipe that has a label there (``instruction_samples`` yields nothing
for a null label). Prompts and answers come from :func:`cleanmap_train.data.instructions.
instruction_samples`; the image is decoded and transformed when the example is drawn.

The training monitor's held-out rows (:func:`split_heldout`) are split off by *group*, so that no
source is on both sides: by default the degraded copies of one real photo form a group
(``source`` ``"degraded:<photo>"``, :func:`cleanmap_train.data.photos.source_photo`) and every
other row is its own; a recipe may name any column instead (``data.eval_group_by``, e.g.
``local_map_id`` for the frames of one traversal). Whole groups are held out at random
(scikit-learn's ``GroupShuffleSplit``, ``eval_fraction`` of the groups) from the stream
``(split_seed, "heldout_split")`` of :mod:`cleanmap_train.streams`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import datasets
import numpy as np
import torch

from ..data.images import DatasetImages
from ..data.instructions import LANE_CLARITY_TASK, dataset_samples
from ..data.photos import source_photo
from ..factors import LANE_CLARITY_NEGATIVE, LANE_CLARITY_POSITIVE, SCORE_MAX, VISIBILITY_KEY
from ..model.template import PromptTokenizer
from ..streams import stream, stream_seed

#: How lane-clarity answers are made for training: the paper-style threshold or graded draws.
LANE_CLARITY_TARGETS = ("threshold", "graded")


@dataclass(frozen=True)
class TaskExample:
    """One (row, task) training example; ``row`` indexes the split it came from."""

    row: int
    task: str
    prompt: str
    answer: str


def _row_name(dataset: datasets.Dataset, i: int) -> str:
    if "id" in dataset.column_names:
        return f"row {i} (id {dataset.select_columns(['id'])[i]['id']!r})"
    return f"row {i}"


def graded_clarity_answer(visibility: int, rng: np.random.Generator) -> str:
    """"clear" with probability visibility / 10, else "unclear": a draw from the soft target.

    Cross-entropy against such draws is minimised by P(clear | image) = E[visibility | image] / 10,
    so C_L = P(clear | clear or unclear) tracks the visibility label and the paper's
    S_L = round(10 C_L) (docs/method.md, "Lane clarity C_L and S_L") is a graded visibility score,
    not 10 x P(visibility >= 5).
    """
    return LANE_CLARITY_POSITIVE if rng.random() < visibility / SCORE_MAX else LANE_CLARITY_NEGATIVE


def build_examples(dataset: datasets.Dataset, tasks: tuple[str, ...], source: str,
                   max_rows: int | None = None, repeats: dict[str, int] | None = None,
                   lane_clarity: str = "threshold", seed: int = 0) -> list[TaskExample]:
    """All (row, task) examples of ``dataset`` (first ``max_rows`` rows), ``repeats[task]`` copies
    of an oversampled task's example; errors name the row.

    ``lane_clarity="graded"`` draws each lane-clarity copy's answer with
    :func:`graded_clarity_answer` from the stream ``(seed, "graded_clarity", row, copy)``;
    ``"threshold"`` keeps the answer of :func:`instruction_samples` (clear iff visibility >= 5).
    """
    if lane_clarity not in LANE_CLARITY_TARGETS:
        raise ValueError(f"lane_clarity must be one of {LANE_CLARITY_TARGETS}, got {lane_clarity!r}")
    n = len(dataset) if max_rows is None else min(max_rows, len(dataset))
    if n == 0:
        raise ValueError(f"{source}: the split is empty")
    meta = dataset.select(range(n)).remove_columns([c for c in ("image",) if c in dataset.column_names])
    out: list[TaskExample] = []
    for i, row, samples in dataset_samples(meta, tasks, source):
        for s in samples:
            copies = (repeats or {}).get(s.task, 1)
            if s.task == LANE_CLARITY_TASK and lane_clarity == "graded":
                vis = int(row[VISIBILITY_KEY])
                out.extend(TaskExample(i, s.task, s.prompt,
                                       graded_clarity_answer(vis, stream(seed, "graded_clarity", i, c)))
                           for c in range(copies))
            else:
                out.extend([TaskExample(i, s.task, s.prompt, s.answer)] * copies)
    if not out:
        raise ValueError(f"{source}: no row has a label for any of the tasks {list(tasks)}")
    return out


class TaskExampleDataset(torch.utils.data.Dataset):
    """Map-style dataset of :class:`TaskExample` -> dict(pixel_values, prompt, answer, task)."""

    def __init__(self, dataset: datasets.Dataset, examples: list[TaskExample], image_transform, source: str,
                 split: dict | None = None, *, allow_absolute: bool = False):
        #: the image column, read under the saved-dataset path rule (``data.allow_absolute_paths``)
        self.images = DatasetImages(dataset, source, allow_absolute=allow_absolute)
        self.dataset = dataset
        self.examples = examples
        self.image_transform = image_transform
        self.source = source
        #: how the rows of this split were chosen (:attr:`HeldOutSplit.record`), when known
        self.split = split
        #: (rows, V, N, C) frozen-tower tokens of every row (train.feature_cache), or None
        self.features: torch.Tensor | None = None

    def use_features(self, tokens: torch.Tensor) -> None:
        """Serve each example's tower tokens (``tokens[row, 0]``: the unmirrored view) instead of its
        decoded image (``vision_tokens`` instead of ``pixel_values``)."""
        if tokens.shape[0] != len(self.dataset):
            raise ValueError(f"{self.source}: {tokens.shape[0]} rows of features for {len(self.dataset)} rows")
        self.features = tokens

    def __len__(self) -> int:
        return len(self.examples)

    def __getitem__(self, k: int) -> dict:
        ex = self.examples[k]
        if self.features is not None:
            return {"vision_tokens": self.features[ex.row, 0].float(), "prompt": ex.prompt, "answer": ex.answer,
                    "task": ex.task}
        image = self.images.load(ex.row, f"{self.source} {_row_name(self.dataset, ex.row)}")
        pixels = self.image_transform(image)
        return {"pixel_values": pixels, "prompt": ex.prompt, "answer": ex.answer, "task": ex.task}


class InstructionCollator:
    """Items -> a model batch: ``pixel_values`` (B,3,S,S) (or cached ``vision_tokens`` (B,N,C)) + the tokenised prompts with answers,
    right-padded, labels only on answer + EOS (see :class:`PromptTokenizer`)."""

    def __init__(self, prompt_tokenizer: PromptTokenizer):
        self.prompt_tokenizer = prompt_tokenizer

    def __call__(self, items: list[dict]) -> dict[str, torch.Tensor]:
        batch = self.prompt_tokenizer.batch([it["prompt"] for it in items], [it["answer"] for it in items],
                                            padding_side="right")
        image = "vision_tokens" if "vision_tokens" in items[0] else "pixel_values"
        batch[image] = torch.stack([it[image] for it in items])
        return batch


class EpochSampler(torch.utils.data.Sampler):
    """A seeded permutation per epoch: the order depends only on (seed, epoch), so a resumed run
    draws the same examples in the same order. ``start_epoch`` is deliberately not named
    ``set_epoch``: accelerate resets samplers that have one when a skipping loader is built."""

    def __init__(self, n: int, seed: int, shuffle: bool = True):
        self.n, self.seed, self.shuffle, self.epoch = n, seed, shuffle, 0

    def start_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        if not self.shuffle:
            return iter(range(self.n))
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        return iter(torch.randperm(self.n, generator=g).tolist())


#: ``data.eval_group_by``: group by source photo where rows share one (the default).
AUTO_GROUPS = "auto"


@dataclass(frozen=True)
class HeldOutSplit:
    """A (train, held-out) split and ``record``: how the held-out rows were chosen and how many
    (JSON-ready; the run's ``train_summary.json`` and the export's model card carry it)."""

    train: datasets.Dataset
    heldout: datasets.Dataset
    record: dict = field(default_factory=dict)


def row_groups(dataset: datasets.Dataset, group_by: str | None, where: str) -> tuple[list[str], str | None]:
    """The group of every row of ``dataset`` and what groups them (None: every row its own group).

    ``group_by``: ``"auto"`` (rows made from one photo, by ``source``, when two rows share one;
    else none), a column name (rows with the same non-null value; a null is a group of its own),
    or None. A column the dataset lacks raises ``ValueError`` naming ``where`` and the column.
    """
    n = len(dataset)
    singles = [f"row {i}" for i in range(n)]
    if group_by is None:
        return singles, None
    if group_by == AUTO_GROUPS:
        if "source" not in dataset.column_names:
            return singles, None
        photos = [source_photo(v) for v in dataset.select_columns(["source"])["source"]]
        if max(Counter(p for p in photos if p is not None).values(), default=0) < 2:
            return singles, None
        return [f"photo {p}" if p is not None else singles[i] for i, p in enumerate(photos)], "source photo"
    if group_by not in dataset.column_names:
        raise ValueError(f"{where}: data.eval_group_by names column {group_by!r}, which the dataset does not "
                         f"have (columns: {', '.join(dataset.column_names)})")
    values = dataset.select_columns([group_by])[group_by]
    return [singles[i] if v is None else f"{group_by} {v}" for i, v in enumerate(values)], f"column {group_by}"


def split_heldout(dataset: datasets.Dataset, eval_fraction: float, split_seed: int,
                  group_by: str | None = AUTO_GROUPS, where: str = "data") -> HeldOutSplit:
    """Hold out ``eval_fraction`` of the groups of :func:`row_groups`, whole, at random.

    The held-out rows come in a random order (the monitor evaluates the first ``eval_max_rows``).
    Raises ``ValueError`` naming ``where`` when there are fewer than 2 groups.
    """
    from sklearn.model_selection import GroupShuffleSplit

    groups, grouped_by = row_groups(dataset, group_by, where)
    codes = {g: k for k, g in enumerate(dict.fromkeys(groups))}
    if len(codes) < 2:
        raise ValueError(f"{where}: {len(dataset)} rows in {len(codes)} group(s) ({grouped_by or 'rows'}); "
                         "need at least 2 to hold some out")
    labels = np.array([codes[g] for g in groups])
    gss = GroupShuffleSplit(n_splits=1, test_size=eval_fraction, random_state=stream_seed(split_seed, "heldout_split"))
    train_idx, held_idx = next(gss.split(labels, groups=labels))
    held_idx = stream(split_seed, "heldout_split").permutation(held_idx)
    held_groups = Counter(labels[held_idx].tolist())
    record = {
        "rule": "groups" if grouped_by else "rows",
        "group_by": grouped_by, "eval_fraction": eval_fraction, "split_seed": split_seed,
        "rows": int(len(held_idx)), "groups": len(held_groups),
        "groups_with_several_rows": sum(n > 1 for n in held_groups.values()),
        "train_rows": int(len(train_idx)), "train_groups": len(set(labels[train_idx].tolist())),
        "groups_on_both_sides": len(set(labels[train_idx].tolist()) & set(held_groups)),
    }
    return HeldOutSplit(dataset.select(train_idx), dataset.select(held_idx), record)


def load_split(path: str | Path, train_split: str, eval_split: str | None, eval_fraction: float,
               split_seed: int, group_by: str | None = AUTO_GROUPS) -> HeldOutSplit:
    """The (train, held-out) :class:`HeldOutSplit` of a ``save_to_disk`` directory: a DatasetDict's
    ``eval_split`` when it has one, else :func:`split_heldout` of its ``train_split`` (or the Dataset)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"data {p}: no such dataset directory")
    try:
        ds = datasets.load_from_disk(str(p))
    except Exception as e:
        raise ValueError(f"data {p}: not a dataset saved with save_to_disk: {e}") from None
    if isinstance(ds, datasets.DatasetDict):
        if train_split not in ds:
            raise ValueError(f"data {p}: no split {train_split!r} (splits: {', '.join(ds)})")
        if eval_split and eval_split in ds:
            return HeldOutSplit(ds[train_split], ds[eval_split],
                                {"rule": "split", "split": eval_split, "rows": len(ds[eval_split]),
                                 "train_rows": len(ds[train_split])})
        ds = ds[train_split]
    if len(ds) < 2:
        raise ValueError(f"data {p}: {len(ds)} rows; need at least 2 to hold some out")
    return split_heldout(ds, eval_fraction, split_seed, group_by, where=f"data {p}")


def load_splits(path: str | Path, train_split: str, eval_split: str | None, eval_fraction: float,
                split_seed: int, group_by: str | None = AUTO_GROUPS) -> tuple[datasets.Dataset, datasets.Dataset]:
    """(train, held-out) from a ``save_to_disk`` directory (a Dataset or a DatasetDict); see :func:`load_split`."""
    split = load_split(path, train_split, eval_split, eval_fraction, split_seed, group_by)
    return split.train, split.heldout


def training_sets(data, image_transform) -> tuple[TaskExampleDataset, TaskExampleDataset]:
    """(train, held-out) example datasets of a recipe's ``data`` section (a :class:`DataSection`)."""
    from .recipe import expand_tasks

    tasks = expand_tasks(data.tasks)
    split = load_split(data.path, data.train_split, data.eval_split, data.eval_fraction, data.split_seed,
                       data.eval_group_by)
    train_ds, eval_ds = split.train, split.heldout
    src = str(data.path)
    train_set = TaskExampleDataset(
        train_ds, build_examples(train_ds, tasks, f"{src} (train)", data.max_train_rows, data.task_repeats,
                                 lane_clarity=data.lane_clarity_target, seed=data.split_seed),
        image_transform, f"{src} (train)", allow_absolute=data.allow_absolute_paths)
    record = {**split.record, "evaluated_rows": len(eval_ds) if data.eval_max_rows is None
              else min(len(eval_ds), data.eval_max_rows)}
    eval_set = TaskExampleDataset(eval_ds, build_examples(eval_ds, tasks, f"{src} (held-out)", data.eval_max_rows),
                                  image_transform, f"{src} (held-out)", split=record,
                                  allow_absolute=data.allow_absolute_paths)
    return train_set, eval_set
