"""What a ``kind: distill`` recipe plugs into the accelerate training loop.

``cleanmap train --config recipes/distill_student.yaml`` runs :func:`cleanmap_train.train.train`
as for the MLLM; for ``kind: distill`` the loop asks the training-kind registry
(:mod:`cleanmap_train.train.kinds`, the ``distill`` kind of :mod:`.kind`) for its model, datasets
and held-out evaluation, which :func:`build_distill_parts` builds, instead of building the MLLM. Everything else (seeding, AdamW
and the schedule, gradient accumulation, mixed precision, logging, checkpoints, resume, the
final ``save_pretrained``) is the loop's own.

* The model is :class:`DistillationModel`: the student plus the loss settings; ``forward(**batch)``
  returns an output with ``.loss`` (see :mod:`.losses`), ``save_pretrained`` writes a deployable
  student directory with the teacher's ``scoring_config.json``.
* The teacher's distributions come from :class:`.teacher.TeacherCache`, filled once per image on
  the main process (the others wait and read it); ``OUTPUT_DIR/teacher_cache.json`` records how
  many rows were reused and computed, so a resume shows ``computed: 0``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from .. import confidence as conf
from ..atomic import write_json
from ..config import ConfigError
from ..evaluation.agreement import student_agreement
from ..scoring.settings import ScoringConfig
from ..train.kinds import TrainParts
from ..train.recipe import expand_tasks
from ..train.samples import load_splits
from .data import DistillDataset
from .losses import NO_LABEL, clarity_kd_kl, distillation_loss, kd_kl
from .stored import rows_from_stored
from .student import CleanMapStudent, StudentOutput, load_student_architecture
from .teacher import TeacherCache
from .teacher_tower import student_on_teacher_tower

CACHE_INFO_NAME = "teacher_cache.json"


class DistillationModel(nn.Module):
    """The student with its loss settings, shaped for the training loop.

    Args:
        student: the :class:`CleanMapStudent` being trained.
        kd_ratio, temperature, clarity_logit_weight: the loss settings (:func:`.losses.distillation_loss`).
        scoring_config: the teacher's scoring config, shipped with the student.
        provenance: teacher directory / fingerprint and loss settings, stored in ``config.json``.
    """

    def __init__(self, student: CleanMapStudent, kd_ratio: float, temperature: float,
                 scoring_config: ScoringConfig, provenance: dict, clarity_logit_weight: float = 0.0):
        super().__init__()
        self.student = student
        self.kd_ratio = kd_ratio
        self.temperature = temperature
        self.clarity_logit_weight = clarity_logit_weight
        self.scoring_config = scoring_config
        self.provenance = provenance

    def forward(self, teacher_probs: torch.Tensor, teacher_c_l: torch.Tensor, labels: torch.Tensor | None = None,
                clarity_labels: torch.Tensor | None = None, pixel_values: torch.Tensor | None = None,
                vision_tokens: torch.Tensor | None = None) -> StudentOutput:
        out = self.student(pixel_values=pixel_values, vision_tokens=vision_tokens)
        logits, clear = out.score_logits.float(), out.clear_logit.float()  # the loss in float32 under autocast
        loss = distillation_loss(logits, clear, teacher_probs.float(), teacher_c_l.float(), kd_ratio=self.kd_ratio,
                                 temperature=self.temperature, labels=labels, clarity_labels=clarity_labels,
                                 clarity_logit_weight=self.clarity_logit_weight)
        return StudentOutput(logits, clear, loss.loss)

    def save_pretrained(self, directory: str | Path) -> Path:
        """A deployable student directory (``cleanmap score --model DIR`` opens it as it is)."""
        return self.student.save_pretrained(directory, scoring_config=self.scoring_config, provenance=self.provenance)


@dataclass
class DistillParts(TrainParts):
    """The model (a :class:`DistillationModel`), the two datasets (:class:`DistillDataset`) and the
    held-out evaluation the loop runs (torch's default collate stacks the example tensors), and
    what the teacher cache did (``cache_info``, also in ``OUTPUT_DIR/teacher_cache.json``)."""

    cache_info: dict = field(default_factory=dict)


def teacher_scoring_config(recipe) -> ScoringConfig:
    """The teacher's ``scoring_config.json`` with the recipe's ``distill.factors_set`` (if set)."""
    d = recipe.distill
    fs = d.factors_set if d.factors_set is None or isinstance(d.factors_set, str) else tuple(d.factors_set)
    return ScoringConfig.for_directory(d.teacher, factors_set=fs)


def build_distill_parts(recipe, accelerator) -> DistillParts:
    """Student, teacher targets (cached) and datasets of a ``kind: distill`` recipe.

    Call after the seed is set (the student's init is random). ``recipe.model.architecture`` is a
    student architecture (``distill/configs``); its heads are set to the factors the teacher scores.
    """
    d, data, run = recipe.distill, recipe.data, recipe.run
    if data.path is None:
        raise ConfigError("data.path is not set: give --data DIR (a datasets save_to_disk directory)")
    teacher = Path(d.teacher)
    if not (teacher / "config.json").is_file():
        raise ConfigError(f"distill.teacher {teacher}: not an exported model directory (no config.json)")
    scoring = teacher_scoring_config(recipe)
    cfg = load_student_architecture(recipe.model.architecture, recipe.model.overrides)
    cfg = dataclasses.replace(cfg, factors=scoring.factor_keys)
    if cfg.tower == "teacher":  # the teacher's frozen tower, copied and checked equal; model.init does not apply
        student = student_on_teacher_tower(cfg, teacher)
    else:
        student = CleanMapStudent.from_config(cfg, init=recipe.model.init)
    if recipe.model.gradient_checkpointing and hasattr(student.vision_tower, "set_grad_checkpointing"):
        student.vision_tower.set_grad_checkpointing(True)

    train_ds, eval_ds = load_splits(data.path, data.train_split, data.eval_split, data.eval_fraction, data.split_seed,
                                    data.eval_group_by)
    if data.max_train_rows is not None:
        train_ds = train_ds.select(range(min(data.max_train_rows, len(train_ds))))
    if data.eval_max_rows is not None:
        eval_ds = eval_ds.select(range(min(data.eval_max_rows, len(eval_ds))))
    for name, ds in (("train", train_ds), ("held-out", eval_ds)):
        if len(ds) == 0:
            raise ValueError(f"{data.path} ({name}): the split is empty")

    splits = {"train": train_ds, "eval": eval_ds}
    labelled = {"train": True, "eval": True}
    for i, path in enumerate(d.extra_data):  # unlabeled images: the KD terms only
        splits[f"extra{i}"], labelled[f"extra{i}"] = load_extra(path, data.train_split), False
    src = {"train": f"{data.path} (train)", "eval": f"{data.path} (held-out)",
           **{f"extra{i}": f"{path} (distill.extra_data)" for i, path in enumerate(d.extra_data)}}
    info: dict = {"teacher": str(teacher)}
    tokens = dict.fromkeys(splits)
    if student.reads_tokens and student.config.vision.frozen and data.feature_cache:
        tokens, info["feature_cache"] = cached_tokens(student, splits, src, data, accelerator)
    from_tokens = cfg.tower == "teacher" and tokens["train"] is not None  # the teacher's own tokens

    cache_dir = Path(d.cache_dir) if d.cache_dir else Path(run.output_dir) / "teacher_cache"
    teacher_cfg = dataclasses.replace(scoring, dtype=d.teacher_dtype)
    cache = TeacherCache(teacher, cache_dir, scoring_config=teacher_cfg, device=accelerator.device,
                         batch_size=d.teacher_batch_size)
    targets = {}
    with accelerator.main_process_first():  # the main process fills the cache, the others read it
        for name, ds in splits.items():
            targets[name], stats = cache.targets(ds, source=src[name], progress=accelerator.is_main_process,
                                                 allow_absolute=data.allow_absolute_paths,
                                                 tokens=tokens[name] if from_tokens else None)
            info[name] = dict(stats.to_dict(), teacher_inputs="tower tokens" if from_tokens else "images")
    cache.release()
    info.update(fingerprint=cache.fingerprint, cache=str(cache.root))
    if accelerator.is_main_process:
        Path(run.output_dir).mkdir(parents=True, exist_ok=True)
        write_json(Path(run.output_dir) / CACHE_INFO_NAME, info)

    all_tasks = expand_tasks(data.tasks)
    sets = {name: DistillDataset(ds, targets[name], student.factor_keys, student.image_transform,
                                 all_tasks if labelled[name] else (), src[name],
                                 allow_absolute=data.allow_absolute_paths, tokens=tokens[name])
            for name, ds in splits.items()}
    eval_set = sets.pop("eval")
    train_set = sets["train"] if len(sets) == 1 else torch.utils.data.ConcatDataset(list(sets.values()))
    provenance = {"teacher": str(teacher), "teacher_fingerprint": cache.fingerprint, "kd_ratio": d.kd_ratio,
                  "temperature": d.temperature, "clarity_logit_weight": d.clarity_logit_weight, "data": str(data.path),
                  "extra_data": list(d.extra_data), "train_images": len(train_set), "init": student.init}
    model = DistillationModel(student, d.kd_ratio, d.temperature, scoring, provenance, d.clarity_logit_weight)

    def evaluate(model, dataset, batch_size, accelerator) -> dict:
        return evaluate_distillation(model, dataset, batch_size, accelerator, scoring)

    return DistillParts(model, train_set, eval_set, evaluate, cache_info=info)


def load_extra(path: str, split: str):
    """An unlabeled image set of ``distill.extra_data``: a saved dataset (its ``split`` when it
    holds a DatasetDict) with ``id`` and ``image`` columns."""
    import datasets

    if not Path(path).is_dir():
        raise ConfigError(f"distill.extra_data {path}: no such dataset directory")
    ds = datasets.load_from_disk(str(path))
    if isinstance(ds, datasets.DatasetDict):
        if split not in ds:
            raise ConfigError(f"distill.extra_data {path}: no {split!r} split (has {', '.join(ds)})")
        ds = ds[split]
    missing = [c for c in ("id", "image") if c not in ds.column_names]
    if missing:
        raise ConfigError(f"distill.extra_data {path}: no {' or '.join(missing)} column")
    return ds


def cached_tokens(student: CleanMapStudent, splits: dict, sources: dict, data, accelerator) -> tuple[dict, dict]:
    """The frozen tower's tokens of every row of each split, (rows, N, C) float16, read from the
    training feature cache (``data.feature_cache_dir``, default ``DATA_DIR/tower_features``) or
    computed into it (:func:`cleanmap_train.train.feature_cache.extract_features`). A ``tower:
    teacher`` student has the teacher's tower fingerprint, so the teacher training's entries are used."""
    from ..train.feature_cache import FeatureCache, cache_root, extract_features, tower_fingerprint

    cache = FeatureCache(cache_root(data.path, data.feature_cache_dir), tower_fingerprint(student))
    tokens, summaries = {}, {}
    for name, ds in splits.items():
        t, summaries[name] = extract_features(student, ds, cache, False, accelerator, sources[name],
                                              progress=accelerator.is_main_process,
                                              allow_absolute=data.allow_absolute_paths)
        tokens[name] = t[:, 0]
    return tokens, summaries


@torch.no_grad()
def evaluate_distillation(model, dataset: DistillDataset, batch_size: int, accelerator,
                          scoring: ScoringConfig) -> dict[str, float]:
    """Held-out metrics of the student against the teacher (and the labels), sharded across processes.

    * ``eval_loss``: the distillation loss; ``eval_kl``: mean KL(teacher || student) at T = 1 over
      the factor heads; ``eval_kl_c_l``: the same for C_L as a two-way distribution;
    * ``eval_mae``: mean |E_student[S_f] - label| over labelled (image, factor) pairs (stored scale);
    * ``eval_dpcs_srcc``: Spearman correlation of the student's DPCS with the teacher's (both
      through :func:`cleanmap_train.scoring.rows.score_rows`), when both vary;
    * ``eval_srcc_<factor>`` (Spearman of E[S_f]), ``eval_min_factor_srcc`` and ``eval_s_l_equal``
      (share of images whose S_L equals the teacher's): :func:`cleanmap_train.evaluation.agreement.student_agreement`
      over the same rows.
    """
    was_training = model.training
    model.eval()
    dev = accelerator.device
    sums = torch.zeros(6, dtype=torch.float64, device=dev)  # loss*n, n, kl, kl_c, abs_err, n_labels
    pairs = []
    idx = list(range(accelerator.process_index, len(dataset), accelerator.num_processes))
    for start in range(0, len(idx), batch_size):
        items = [dataset[i] for i in idx[start:start + batch_size]]
        batch = {k: torch.stack([it[k] for it in items]).to(dev) for k in items[0]}
        out = model(**batch)
        b = len(items)
        sums[0] += out.loss.double() * b
        sums[1] += b
        sums[2] += kd_kl(batch["teacher_probs"], out.score_logits).mean(-1).double().sum()
        sums[3] += clarity_kd_kl(batch["teacher_c_l"], out.clear_logit).double().sum()
        probs = torch.softmax(out.score_logits.double(), dim=-1)
        expected = conf.expected_score(probs)  # (B, F)
        mask = batch["labels"] != NO_LABEL
        sums[4] += (expected - batch["labels"].double()).abs()[mask].sum()
        sums[5] += mask.sum()
        keys = dataset.targets.factor_keys
        student_rows = rows_from_stored(probs.cpu().numpy(), conf.lane_clarity(out.clear_logit.double()).cpu().numpy(),
                                        keys, scoring)
        teacher_rows = rows_from_stored(batch["teacher_probs"].double().cpu().numpy(),
                                        batch["teacher_c_l"].double().cpu().numpy(), keys, scoring)
        pairs.extend(zip(student_rows, teacher_rows, strict=True))
    sums = accelerator.reduce(sums, reduction="sum")
    pairs = [p for chunk in accelerator.gather_object([pairs]) for p in chunk] if accelerator.num_processes > 1 else pairs
    model.train(was_training)
    n = float(sums[1].clamp(min=1))
    metrics = {"eval_loss": float(sums[0]) / n, "eval_kl": float(sums[2]) / n, "eval_kl_c_l": float(sums[3]) / n,
               "eval_examples": int(len(dataset))}
    if sums[5] > 0:
        metrics["eval_mae"] = float(sums[4] / sums[5])
    if pairs:
        agree = student_agreement([t for _, t in pairs], [s for s, _ in pairs], dataset.targets.factor_keys)
        named = {"eval_dpcs_srcc": agree["dpcs_srcc"], "eval_min_factor_srcc": agree["min_factor_srcc"],
                 "eval_s_l_equal": agree["s_l_equal"],
                 **{f"eval_srcc_{k}": v for k, v in agree["expected_score_srcc"].items()}}
        metrics.update({k: v for k, v in named.items() if v is not None})
    return metrics
