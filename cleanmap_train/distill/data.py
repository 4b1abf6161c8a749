"""Distillation examples: image + cached teacher targets + the labels the dataset has.

One example per dataset row (not per task: the student predicts every factor in one pass).
Labels come from :func:`cleanmap_train.data.instructions.dataset_samples`, the same
definition the teacher was trained with, converted to the stored orientation of the student's
heads: a factor label is ``answer_to_stored(answer)`` (degradation as a severity), the C_L label
is 1 for "clear" and 0 for "unclear". Tasks the recipe does not list, and null labels, become
:data:`~cleanmap_train.distill.losses.NO_LABEL`.
"""

from __future__ import annotations

import datasets
import numpy as np
import torch
from PIL import Image

from ..data.images import DatasetImages
from ..data.instructions import LANE_CLARITY_TASK, dataset_samples
from ..factors import FACTORS, LANE_CLARITY_POSITIVE
from .losses import NO_LABEL
from .targets import TeacherTargets


def label_arrays(dataset: datasets.Dataset, factor_keys: tuple[str, ...], tasks: tuple[str, ...],
                 source: str) -> tuple[np.ndarray, np.ndarray]:
    """(N, F) stored-orientation factor labels and (N,) C_L labels; NO_LABEL where absent.

    Only ``tasks`` (factor keys and ``lane_clarity``) give labels; errors name the row.
    """
    wanted = tuple(t for t in tasks if t in factor_keys or t == LANE_CLARITY_TASK)
    meta = dataset.remove_columns([c for c in ("image",) if c in dataset.column_names])
    labels = np.full((len(dataset), len(factor_keys)), NO_LABEL, np.int64)
    clarity = np.full(len(dataset), NO_LABEL, np.int64)
    index = {k: i for i, k in enumerate(factor_keys)}
    for r, _row, samples in dataset_samples(meta, wanted, source):
        for s in samples:
            if s.task == LANE_CLARITY_TASK:
                clarity[r] = int(s.answer == LANE_CLARITY_POSITIVE)
            else:
                labels[r, index[s.task]] = int(FACTORS[s.task].answer_to_stored(int(s.answer)))
    return labels, clarity


class DistillDataset(torch.utils.data.Dataset):
    """Map-style dataset: row -> dict(pixel_values, teacher_probs, teacher_c_l, labels, clarity_labels);
    with ``tokens`` (a frozen tower's cached tokens of these rows), ``vision_tokens`` instead of
    ``pixel_values``: no image is decoded per step.

    Args:
        dataset: the split (``id``, ``image`` and label columns).
        targets: the teacher's cached outputs for exactly these rows (checked by id).
        factor_keys: the student's head order (must equal the targets' factor order).
        image_transform: the student's transform (PIL -> (3, S, S)).
        tasks: recipe tasks whose labels enter the cross-entropy.
        source: how errors name the split.
        tokens: (rows, N, C) tower tokens (float16 from the feature cache) or None.
    """

    def __init__(self, dataset: datasets.Dataset, targets: TeacherTargets, factor_keys: tuple[str, ...],
                 image_transform, tasks: tuple[str, ...], source: str, *, allow_absolute: bool = False,
                 tokens: torch.Tensor | None = None):
        ids = tuple(str(v) for v in dataset.select_columns(["id"])["id"])
        if ids != targets.ids:
            raise ValueError(f"{source}: teacher targets are for other rows ({len(targets.ids)} ids vs {len(ids)})")
        if tuple(factor_keys) != targets.factor_keys:
            raise ValueError(f"{source}: the student's heads {list(factor_keys)} are not the teacher's factors "
                             f"{list(targets.factor_keys)} in the same order")
        self.source = source
        self.ids = ids
        self.targets = targets
        self.image_transform = image_transform
        #: the image column, read under the saved-dataset path rule (``data.allow_absolute_paths``)
        self.images = DatasetImages(dataset, source, allow_absolute=allow_absolute)
        self.labels, self.clarity = label_arrays(dataset, targets.factor_keys, tasks, source)
        self.teacher_probs = torch.as_tensor(targets.distributions, dtype=torch.float32)
        self.teacher_c_l = torch.as_tensor(targets.c_l, dtype=torch.float32)
        if tokens is not None and tokens.shape[0] != len(ids):
            raise ValueError(f"{source}: {tokens.shape[0]} rows of tower tokens for {len(ids)} rows")
        self.tokens = tokens

    def __len__(self) -> int:
        return len(self.ids)

    def image(self, k: int) -> Image.Image:
        return self.images.load(k, f"{self.source} row {k} (id {self.ids[k]!r})")

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        inputs = ({"pixel_values": self.image_transform(self.image(k))} if self.tokens is None
                  else {"vision_tokens": self.tokens[k].float()})
        return {
            **inputs,
            "teacher_probs": self.teacher_probs[k],
            "teacher_c_l": self.teacher_c_l[k],
            "labels": torch.as_tensor(self.labels[k]),
            "clarity_labels": torch.as_tensor(self.clarity[k]),
        }
