"""The training recipe: one typed config per part of a run (docs/method.md, "Training recipe of the paper").

A recipe YAML (``recipes/*.yaml``) maps strictly onto :class:`TrainRecipe`: an unknown key or a
wrong type is an error naming the dotted key and the file. ``cleanmap train`` applies ``--data``,
``--output-dir``, ``--max-steps`` and dotted ``key=value`` overrides before the typed build. The
resolved recipe is written to ``OUTPUT_DIR/recipe.yaml`` and into every checkpoint.

``kind:`` names a training kind (:mod:`.kinds`): ``mllm`` (the default, the scoring MLLM) or one
a package registers, e.g. ``distill``. A kind with a section of its own has it under the key
named by the kind; :func:`recipe_class` gives the recipe dataclass with that section as a typed
field (``recipe.distill``), so it is parsed, validated, overridden (``distill.kd_ratio=0.5``) and
saved like every other section.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ..config import ConfigError, apply_overrides, from_dict, load_yaml, to_dict
from ..data.lane_questions import LANE_QUESTION_TASKS, LANE_QUESTIONS_TASK
from ..factors import FACTOR_KEYS, FACTOR_SETS
from .kinds import MLLM_KIND, get_kind, registered_kinds
from .pretrain import PretrainSection

#: Instruction tasks besides the factor keys (the data contract's InstructionSample.task values).
EXTRA_TASKS = ("lane_clarity", "description", *LANE_QUESTION_TASKS)
#: Task-group names besides the factor sets: ``lane_questions`` = every lane question.
TASK_GROUPS = {**FACTOR_SETS, LANE_QUESTIONS_TASK: LANE_QUESTION_TASKS}


def expand_tasks(tasks: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Task names, factor-set names (``clear_day`` ...) and ``lane_questions`` -> a tuple of
    distinct task names."""
    out: list[str] = []
    for t in tasks:
        names = TASK_GROUPS[t] if t in TASK_GROUPS else (t,)
        for n in names:
            if n not in FACTOR_KEYS and n not in EXTRA_TASKS:
                raise ValueError(f"unknown task {n!r}; tasks are factor keys, {', '.join(EXTRA_TASKS)} "
                                 f"or group names ({', '.join(TASK_GROUPS)})")
            if n not in out:
                out.append(n)
    if not out:
        raise ValueError("data.tasks must name at least one task")
    return tuple(out)


@dataclass
class ModelSection:
    """Which architecture, how it starts, and which parts are trained."""

    architecture: str                    # name in cleanmap_train/model/configs or a file path
    init: Literal["random", "pretrained", "pretrained_tower"] = "random"
    overrides: dict[str, Any] = field(default_factory=dict)  # dotted architecture keys, e.g. vision.frozen
    gradient_checkpointing: bool = False


@dataclass
class DataSection:
    """The dataset (``datasets.save_to_disk`` directory) and how examples are drawn from it.

    Each training example is one (row, task) pair; every row contributes one example per task in
    ``tasks`` that has a label (dataset-level task sampling), ``task_repeats[task]`` examples for
    an oversampled task (training split only; the held-out split counts each once).
    """

    path: str | None = None              # save_to_disk directory; ``--data`` overrides it
    tasks: list[str] = field(default_factory=lambda: ["clear_day", "lane_clarity"])
    task_repeats: dict[str, int] = field(default_factory=dict)  # oversampling: examples per row of a task
    # lane-clarity answers: "threshold" (clear iff visibility >= 5) or "graded" ("clear" drawn with
    # probability visibility / 10 per copy, so that C_L tracks visibility; see train.samples)
    lane_clarity_target: Literal["threshold", "graded"] = "threshold"
    train_split: str = "train"           # used when the directory holds a DatasetDict
    eval_split: str | None = "validation"  # DatasetDict split for evaluation; else eval_fraction
    eval_fraction: float = 0.1           # share of the groups held out when the dataset has no eval split
    split_seed: int = 0                  # seed of that held-out split
    # what a held-out group is: "auto" (the degraded copies of one real photo, by `source`, when rows
    # share a photo; else each row), a column (e.g. local_map_id), or null (each row); no group is on both sides
    eval_group_by: str | None = "auto"
    eval_max_rows: int | None = 200      # cap on held-out rows evaluated (None: all)
    max_train_rows: int | None = None    # cap on training rows (None: all)
    num_workers: int = 0                 # DataLoader worker processes
    # frozen-tower tokens computed once per training image and read by every step (train.feature_cache);
    # needs vision.frozen; scoring and export still run the tower
    feature_cache: bool = False
    feature_cache_dir: str | None = None  # where the cache lives (null: DATA_DIR/tower_features)
    # a row's bare image path is read from inside the dataset's folder; true: absolute ones too
    allow_absolute_paths: bool = False

    def __post_init__(self):
        tasks = expand_tasks(self.tasks)
        for task, n in self.task_repeats.items():
            if task not in tasks:
                raise ValueError(f"data.task_repeats.{task}: not one of data.tasks {list(tasks)}")
            if n < 1:
                raise ValueError(f"data.task_repeats.{task} must be >= 1, got {n}")
        if not 0.0 < self.eval_fraction < 1.0:
            raise ValueError(f"data.eval_fraction must be in (0, 1), got {self.eval_fraction}")
        if self.eval_group_by is not None and not self.eval_group_by.strip():
            raise ValueError("data.eval_group_by must be 'auto', a column name or null, got an empty string")


@dataclass
class OptimSection:
    """AdamW and the learning-rate schedule (paper: cosine, max 1e-5, warmup 5% of all steps).

    ``warmup_lr`` and ``min_lr`` default to 0, the paper's reading (it names neither): the warmup
    starts from ``warmup_lr`` and the decay ends at ``min_lr`` (docs/method.md, "Training recipe
    of the paper", for MiniGPT-v2's own values).
    """

    lr: float = 1e-5
    weight_decay: float = 0.05           # not applied to biases and norm weights
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    schedule: Literal["cosine", "linear", "constant"] = "cosine"
    warmup_ratio: float = 0.05           # linear warmup over this fraction of *all* optimizer steps
    warmup_lr: float = 0.0               # the learning rate the warmup starts from (then up to lr)
    min_lr: float = 0.0                  # the learning rate the cosine / linear decay ends at
    max_grad_norm: float | None = 1.0    # gradient clipping (None: off)

    def __post_init__(self):
        if self.lr <= 0:
            raise ValueError(f"optim.lr must be > 0, got {self.lr}")
        if not 0.0 <= self.warmup_ratio < 1.0:
            raise ValueError(f"optim.warmup_ratio must be in [0, 1), got {self.warmup_ratio}")
        for name in ("warmup_lr", "min_lr"):
            if not 0.0 <= getattr(self, name) <= self.lr:
                raise ValueError(f"optim.{name} must be in [0, optim.lr = {self.lr}], got {getattr(self, name)}")


@dataclass
class RunSection:
    """Length, batching, precision, logging, evaluation and checkpoint cadence."""

    output_dir: str = "runs/train"
    seed: int = 42                       # set before the model (and its LoRA) is created
    num_epochs: int = 1
    max_steps: int | None = None         # optimizer steps; overrides num_epochs when set
    batch_size: int = 1                  # per device
    eval_batch_size: int = 8             # held-out examples per forward (x11 score candidates)
    gradient_accumulation_steps: int = 1
    mixed_precision: Literal["auto", "no", "bf16", "fp16"] = "auto"  # auto: bf16/fp16 on a GPU that has it
    logging_steps: int = 10
    eval_steps: int | None = None        # None: evaluate at the end only
    save_steps: int | None = None        # None: no intermediate checkpoints
    save_total_limit: int | None = 2     # keep the newest N checkpoints (None: all)
    progress_bar: bool = True
    cpu_threads: int | None = None       # torch intra-op threads (None: torch's default)
    # CPU processes that one run starts for itself and splits each step's batch over (train.loop):
    # 1, N, or auto (the cores this process may use, at most a divisor of run.batch_size)
    processes: int | Literal["auto"] = 1

    def __post_init__(self):
        for name in ("num_epochs", "batch_size", "eval_batch_size", "gradient_accumulation_steps", "logging_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"run.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("max_steps", "eval_steps", "save_steps", "save_total_limit", "cpu_threads"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"run.{name} must be >= 1 or null, got {v}")
        if self.processes != "auto" and self.processes < 1:
            raise ValueError(f"run.processes must be auto or >= 1, got {self.processes}")


@dataclass
class TrackingSection:
    """Experiment trackers through accelerate (``metrics.jsonl`` is always written)."""

    report_to: list[Literal["wandb", "tensorboard"]] = field(default_factory=list)
    project: str = "cleanmap"
    run_name: str | None = None
    wandb_mode: Literal["offline", "online", "disabled"] = "offline"  # WANDB_MODE in the environment wins


@dataclass
class TrainRecipe:
    """A whole training run. A kind with a section of its own is a subclass with one more field
    (:func:`recipe_class`); build recipes with :func:`load_recipe` or :func:`recipe_from_dict`."""

    model: ModelSection
    data: DataSection = field(default_factory=DataSection)
    pretrain: PretrainSection = field(default_factory=PretrainSection)  # first stage: tower + projector
    optim: OptimSection = field(default_factory=OptimSection)
    run: RunSection = field(default_factory=RunSection)
    tracking: TrackingSection = field(default_factory=TrackingSection)
    kind: str = MLLM_KIND                # a training kind (train.kinds): mllm, or e.g. distill (distill/)

    def __post_init__(self):
        spec = get_kind(self.kind)
        if spec.section_cls is not None and type(self) is not recipe_class(self.kind):
            raise ValueError(f"a kind: {self.kind} recipe has a {self.kind}: section; build it with "
                             "load_recipe or recipe_from_dict")
        if self.kind != MLLM_KIND and self.pretrain.steps:
            raise ValueError("pretrain.steps applies only to an mllm recipe")

    def __reduce__(self):  # the class of a kind's recipe is made at run time: pickle by value
        return recipe_from_dict, (to_dict(self),)


@functools.cache
def recipe_class(kind: str) -> type[TrainRecipe]:
    """The recipe dataclass of ``kind``: :class:`TrainRecipe`, plus a required field named by the
    kind and typed by its ``section_cls`` when it has one."""
    spec = get_kind(kind)
    if spec.section_cls is None:
        return TrainRecipe
    name = "".join(part.title() for part in kind.split("_")) + "Recipe"
    cls = dataclasses.make_dataclass(name, [(kind, spec.section_cls, field(kw_only=True))], bases=(TrainRecipe,))
    cls.__module__ = __name__
    cls.__doc__ = f"A ``kind: {kind}`` recipe: :class:`TrainRecipe` and its ``{kind}:`` section."
    return cls


def recipe_from_dict(data: dict, source: str | None = None) -> TrainRecipe:
    """Plain data (a parsed recipe YAML) -> the recipe of its ``kind`` (strict; errors name ``source``)."""
    where = f"{source}: " if source else ""
    kind = data.get("kind", MLLM_KIND)
    if not isinstance(kind, str):
        raise ConfigError(f"{where}kind: expected a string, got {type(kind).__name__} {kind!r}")
    try:
        cls = recipe_class(kind)
    except ConfigError as e:
        raise ConfigError(f"{where}{e}") from None
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in fields]
    kinds = set(registered_kinds()) if unknown else set()
    for other in (k for k in unknown if k in kinds):
        raise ConfigError(f"{where}{other}: the {other}: section applies only to a kind: {other} recipe "
                          f"(this one is kind: {kind})")
    return from_dict(cls, data, source=source)


def load_recipe(path: str | Path, overrides: list[str] | None = None) -> TrainRecipe:
    """YAML recipe + dotted ``key=value`` overrides -> :class:`TrainRecipe` of its kind (strict)."""
    return recipe_from_dict(apply_overrides(load_yaml(path), overrides or []), source=str(path))
