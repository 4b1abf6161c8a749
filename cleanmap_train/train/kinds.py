"""Training kinds: what a recipe's top-level ``kind:`` plugs into the one training loop.

``cleanmap train`` runs every kind through the same accelerate loop (docs/method.md, "Training
recipe of the paper"): seeding, AdamW and the schedule, accumulation, mixed precision, logging,
checkpoints, resume and the final ``save_pretrained``. A kind adds two things:

* ``section_cls``: the dataclass of its own recipe section, under the key named by the kind
  (``kind: distill`` recipes have a ``distill:`` section); the recipe parses it through this
  registry (:func:`cleanmap_train.train.recipe.recipe_class`), strictly, like every section;
* ``build_parts(recipe, accelerator) -> TrainParts``: the model, the two datasets, the collate
  function and the held-out evaluation the loop runs instead of the MLLM's.

The MLLM (:data:`MLLM_KIND`) is the loop's own kind: no section, its parts built by the loop.
Other kinds plug in without this package naming them, in either of two ways:

* **an entry point** in the group :data:`ENTRY_POINT_GROUP` of the providing distribution's
  ``pyproject.toml``, named by the kind and pointing at a :class:`TrainingKind`::

      [project.entry-points."cleanmap_train.training_kinds"]
      distill = "cleanmap_train.distill.kind:DISTILL_KIND"

  read with :func:`cleanmap_train.plugins.entry_points` and imported when a recipe of that kind is
  read (https://packaging.python.org/en/latest/specifications/entry-points/). An installed
  package adds a kind with no change here, as the distillation package does;
* **in process**, :func:`register_kind` (a notebook, a test).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, is_dataclass
from importlib import metadata
from typing import Any

from ..config import ConfigError
from ..plugins import entry_points

ENTRY_POINT_GROUP = "cleanmap_train.training_kinds"
#: The scoring MLLM: the loop builds its model, data and evaluation itself.
MLLM_KIND = "mllm"


@dataclass
class TrainParts:
    """What a kind's ``build_parts`` gives the loop.

    Attributes:
        model: a module whose ``forward(**batch)`` returns an output with ``.loss`` and which has
            ``save_pretrained(directory)``.
        train_set, eval_set: map-style datasets of the training and held-out examples.
        evaluate: ``(model, eval_set, batch_size, accelerator) -> {metric: value}``.
        collate_fn: the DataLoader's (None: torch's default, which stacks the example tensors).
    """

    model: Any
    train_set: Any
    eval_set: Any
    evaluate: Callable[..., dict]
    collate_fn: Callable | None = None


@dataclass(frozen=True)
class TrainingKind:
    """A kind of training run: its name, its recipe section and how its parts are built.

    Attributes:
        name: the recipe's ``kind:`` value, and the key of its section.
        section_cls: the dataclass of that section (None: the kind has none).
        build_parts: ``(recipe, accelerator) -> TrainParts``, called after the seed is set (None:
            only for :data:`MLLM_KIND`, whose parts the loop builds).
    """

    name: str
    section_cls: type | None = None
    build_parts: Callable[[Any, Any], TrainParts] | None = None

    def __post_init__(self):
        if not self.name.isidentifier():
            raise ValueError(f"training kind {self.name!r}: the name must be an identifier (it is a recipe key)")
        if self.section_cls is not None and not is_dataclass(self.section_cls):
            raise TypeError(f"training kind {self.name!r}: section_cls must be a dataclass")
        if self.build_parts is None and self.name != MLLM_KIND:
            raise TypeError(f"training kind {self.name!r}: build_parts is required")


_KINDS: dict[str, TrainingKind] = {MLLM_KIND: TrainingKind(MLLM_KIND)}


def register_kind(name: str, section_cls: type | None, build_parts: Callable[[Any, Any], TrainParts], *,
                  replace: bool = False) -> TrainingKind:
    """Register a training kind in process; returns it."""
    kind = TrainingKind(name, section_cls, build_parts)
    if name in _KINDS and _KINDS[name] != kind and not replace:
        raise ValueError(f"a training kind {name!r} is already registered")
    _KINDS[name] = kind
    return kind


def declared_kinds() -> dict[str, metadata.EntryPoint]:
    """The entry points of :data:`ENTRY_POINT_GROUP` by name (nothing is imported)."""
    return entry_points(ENTRY_POINT_GROUP)


def registered_kinds() -> tuple[str, ...]:
    """Every kind a recipe may name: registered in process or declared as an entry point."""
    return tuple(sorted(set(_KINDS) | set(declared_kinds())))


def get_kind(name: str) -> TrainingKind:
    """The kind ``name`` (an entry point is imported on first use and kept).

    Raises:
        ConfigError: no such kind is registered or declared.
    """
    if name not in _KINDS:
        declared = declared_kinds()
        if name not in declared:
            raise ConfigError(f"kind: {name!r} is not a training kind (known: {', '.join(registered_kinds())}); "
                              f"a package declares one in the {ENTRY_POINT_GROUP!r} entry-point group (reinstall "
                              "a source checkout with pip install -e . after changing it) or calls "
                              "cleanmap_train.train.kinds.register_kind")
        kind = declared[name].load()
        if not isinstance(kind, TrainingKind) or kind.name != name:
            raise TypeError(f"entry point {name} = {declared[name].value}: expected a TrainingKind named {name!r}, "
                            f"got {kind!r}")
        _KINDS[name] = kind
    return _KINDS[name]
