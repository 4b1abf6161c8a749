"""Training examples and the collator (docs/method.md, "Training recipe of the paper":
instruction samples, loss on answers only).

Dataset-level task sampling: each example is one (row, task) pair. Every row contributes one
example per task of the recipe that has a label there (``instruction_samples`` yields nothing
for a null label). Prompts and answers come from :func:`cleanmap_train.data.instructions.
instruction_samples`; the image is decoded and transformed when the example is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import datasets
import numpy as np
import torch

from ..data.images import load_image
from ..data.instructions import LANE_CLARITY_TASK, dataset_samples
from ..factors import LANE_CLARITY_NEGATIVE, LANE_CLARITY_POSITIVE, SCORE_MAX, VISIBILITY_KEY
from ..model.template import PromptTokenizer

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
    :func:`graded_clarity_answer` from ``numpy.random.default_rng([seed, row, copy])``;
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
                                       graded_clarity_answer(vis, np.random.default_rng([seed, i, c])))
                           for c in range(copies))
            else:
                out.extend([TaskExample(i, s.task, s.prompt, s.answer)] * copies)
    if not out:
        raise ValueError(f"{source}: no row has a label for any of the tasks {list(tasks)}")
    return out


class TaskExampleDataset(torch.utils.data.Dataset):
    """Map-style dataset of :class:`TaskExample` -> dict(pixel_values, prompt, answer, task)."""

    def __init__(self, dataset: datasets.Dataset, examples: list[TaskExample], image_transform, source: str):
        if "image" not in dataset.column_names:
            raise ValueError(f"{source}: the dataset has no 'image' column")
        images = dataset.select_columns(["image"])
        if isinstance(images.features["image"], datasets.Image):  # decode here, so bad rows get named
            images = images.cast_column("image", datasets.Image(decode=False))
        self.images = images
        self.dataset = dataset
        self.examples = examples
        self.image_transform = image_transform
        self.source = source

    def __len__(self) -> int:
        return len(self.examples)

    def __getitem__(self, k: int) -> dict:
        ex = self.examples[k]
        image = load_image(self.images[ex.row]["image"], f"{self.source} {_row_name(self.dataset, ex.row)}")
        pixels = self.image_transform(image)
        return {"pixel_values": pixels, "prompt": ex.prompt, "answer": ex.answer, "task": ex.task}


class InstructionCollator:
    """Items -> a model batch: ``pixel_values`` (B,3,S,S) + the tokenised prompts with answers,
    right-padded, labels only on answer + EOS (see :class:`PromptTokenizer`)."""

    def __init__(self, prompt_tokenizer: PromptTokenizer):
        self.prompt_tokenizer = prompt_tokenizer

    def __call__(self, items: list[dict]) -> dict[str, torch.Tensor]:
        batch = self.prompt_tokenizer.batch([it["prompt"] for it in items], [it["answer"] for it in items],
                                            padding_side="right")
        batch["pixel_values"] = torch.stack([it["pixel_values"] for it in items])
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


def load_splits(path: str | Path, train_split: str, eval_split: str | None, eval_fraction: float,
                split_seed: int) -> tuple[datasets.Dataset, datasets.Dataset]:
    """(train, held-out) from a ``save_to_disk`` directory (a Dataset or a DatasetDict)."""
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
            return ds[train_split], ds[eval_split]
        ds = ds[train_split]
    if len(ds) < 2:
        raise ValueError(f"data {p}: {len(ds)} rows; need at least 2 to hold some out")
    parts = ds.train_test_split(test_size=eval_fraction, seed=split_seed, shuffle=True)
    return parts["train"], parts["test"]


def training_sets(data, image_transform) -> tuple[TaskExampleDataset, TaskExampleDataset]:
    """(train, held-out) example datasets of a recipe's ``data`` section (a :class:`DataSection`)."""
    from .recipe import expand_tasks

    tasks = expand_tasks(data.tasks)
    train_ds, eval_ds = load_splits(data.path, data.train_split, data.eval_split, data.eval_fraction, data.split_seed)
    src = str(data.path)
    train_set = TaskExampleDataset(
        train_ds, build_examples(train_ds, tasks, f"{src} (train)", data.max_train_rows, data.task_repeats,
                                 lane_clarity=data.lane_clarity_target, seed=data.split_seed),
        image_transform, f"{src} (train)")
    eval_set = TaskExampleDataset(eval_ds, build_examples(eval_ds, tasks, f"{src} (held-out)", data.eval_max_rows),
                                  image_transform, f"{src} (held-out)")
    return train_set, eval_set
