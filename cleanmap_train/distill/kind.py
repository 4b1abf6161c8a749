"""The ``distill`` training kind: a recipe with ``kind: distill`` trains a student on a teacher's
score distributions in the one training loop (docs/method.md, "Known differences from the paper").

:data:`DISTILL_KIND` is what ``pyproject.toml`` declares in the ``cleanmap_train.training_kinds``
entry-point group (see :mod:`cleanmap_train.train.kinds`): the recipe's ``distill:`` section
(:class:`.config.DistillSection`) and the parts the loop runs (:func:`build_parts`; the student,
the teacher cache and their datasets are imported when a run builds them, not when a recipe is read).
"""

from __future__ import annotations

from ..train.kinds import TrainingKind, TrainParts
from .config import DistillSection


def build_parts(recipe, accelerator) -> TrainParts:
    """:func:`.training.build_distill_parts`, imported when a run starts (torch, timm, the teacher)."""
    from .training import build_distill_parts

    return build_distill_parts(recipe, accelerator)


DISTILL_KIND = TrainingKind("distill", DistillSection, build_parts)
