"""The first training stage: the vision tower and projector learn the factor labels directly.

The paper fine-tunes a *pretrained* MLLM (MiniGPT-v2; docs/method.md, "Scoring model"): its tower and projector
already see. A model built from random weights has no such start, and learning to see blur, lane
wear or occlusion only through the LLM's answer tokens is slow: each (image, prompt) example
sends one factor's signal back through a random LLM. This stage gives the tower that start in a
few minutes of CPU. For ``pretrain.steps`` optimizer steps, batches of training images go through
tower -> merge -> projector, and one linear read-out per factor task turns the flattened
projected tokens (B, N_img * D) into 11 logits, trained with cross-entropy against the label on
the prompt's answer scale (``Factor.stored_to_answer``). Each image supervises every factor at
once. The read-outs are then dropped and the prompt fine-tuning (the second stage, the paper's
recipe) starts from the trained tower and projector; the recipe freezes the tower there.

Only the training split is used (never the held-out rows). The stage is seeded by the run's seed
and draws from its own generator, so it leaves the global RNG (LoRA dropout) untouched. It writes
``OUTPUT_DIR/pretrain/`` (``weights.safetensors``: tower with its batch-norm statistics, and
projector; ``summary.json``: its settings, loss curve and time). A second start of the same run
(``--resume`` after a kill) loads those weights instead of training again: the checkpoints of
the second stage hold only what that stage trains, not the frozen tower.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import datasets
import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn
from tqdm.auto import tqdm
from transformers import get_cosine_schedule_with_warmup

from ..config import read_json, to_dict
from ..data.images import DatasetImages
from ..data.lane_annotations import LANES_COLUMN
from ..data.lane_questions import QUESTION_BY_TASK, lane_samples
from ..factors import FACTORS, NUM_ANSWERS

STAGE_DIR = "pretrain"
WEIGHTS_NAME = "weights.safetensors"
SUMMARY_NAME = "summary.json"


@dataclass
class PretrainSection:
    """The tower-pretraining stage of a recipe (``steps: 0`` turns it off)."""

    steps: int = 0                       # optimizer steps of the stage (0: no stage)
    batch_size: int = 32                 # images per step (each supervises every factor task)
    lr: float = 2.0e-3                   # peak AdamW learning rate (warmup, then cosine to 0)
    weight_decay: float = 0.01           # AdamW weight decay on matrices
    warmup_ratio: float = 0.05           # linear warmup over this fraction of the stage's steps
    hflip: bool = True                   # mirror half the images (every factor label is mirror-invariant)
    train_tower: bool = True             # train the tower too (a random one); false: projector + read-outs only
    logging_steps: int = 50              # one loss entry in pretrain_summary.json per this many steps

    def __post_init__(self):
        if self.steps < 0:
            raise ValueError(f"pretrain.steps must be >= 0, got {self.steps}")
        for name in ("batch_size", "logging_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"pretrain.{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"pretrain.lr must be > 0, got {self.lr}")
        if not 0.0 <= self.warmup_ratio < 1.0:
            raise ValueError(f"pretrain.warmup_ratio must be in [0, 1), got {self.warmup_ratio}")


class FactorReadout(nn.Module):
    """Flattened projected image tokens (B, N_img * D) -> (B, n_tasks, 11) answer logits."""

    def __init__(self, num_tokens: int, width: int, n_tasks: int):
        super().__init__()
        self.n_tasks = n_tasks
        self.linear = nn.Linear(num_tokens * width, n_tasks * NUM_ANSWERS)

    def forward(self, image_embeds: torch.Tensor) -> torch.Tensor:  # (B, N_img, D)
        return self.linear(image_embeds.flatten(1).float()).view(-1, self.n_tasks, NUM_ANSWERS)


def answer_targets(dataset: datasets.Dataset, tasks: tuple[str, ...], source: str) -> torch.Tensor:
    """(rows, tasks) int64 answers: a factor's on its prompt's scale, a lane question's as the index of
    its answer in the question's closed set; -100 where a label or annotation is null.

    Raises ``ValueError`` naming the row and column for a label outside 0..10 or a malformed annotation.
    """
    factors = [t for t in tasks if t in FACTORS]
    lanes = [t for t in tasks if t not in FACTORS]
    cols = dataset.select_columns(factors + ([LANES_COLUMN] if lanes and LANES_COLUMN in dataset.column_names else []))
    out = np.full((len(dataset), len(tasks)), -100, np.int64)
    for j, task in enumerate(tasks):
        if task not in FACTORS:
            continue
        for i, v in enumerate(cols[task]):
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= NUM_ANSWERS - 1:
                raise ValueError(f"{source} row {i}: {task} label {v!r} is not an integer in 0..10")
            out[i, j] = int(FACTORS[task].stored_to_answer(int(v)))
    if lanes and LANES_COLUMN in cols.column_names:
        column = {j: task for j, task in enumerate(tasks) if task in lanes}
        for i, text in enumerate(cols[LANES_COLUMN]):
            try:
                answered = dict((q.task, q.answers.index(a)) for q, a in lane_samples({"id": i, LANES_COLUMN: text}, lanes))
            except ValueError as e:
                raise ValueError(f"{source} row {i}: {e}") from None
            for j, task in column.items():
                out[i, j] = answered.get(task, -100)
    return torch.from_numpy(out)


def pretrain_lane_tasks(tasks: tuple[str, ...]) -> tuple[str, ...]:
    """The lane questions among a recipe's tasks whose answers fit a read-out of 11 logits (all but
    the 0..100 grid positions)."""
    return tuple(t for t in tasks if t in QUESTION_BY_TASK and len(QUESTION_BY_TASK[t].answers) <= NUM_ANSWERS)


def mirrored_columns(tasks: tuple[str, ...]) -> tuple[list[int], list[int]]:
    """For a mirrored image: (the target column each column takes -- left and right lines swap --,
    the columns that become unknown -- the ego lane counted from the left needs the lane count)."""
    index = {t: j for j, t in enumerate(tasks)}

    def mirror(t: str) -> str:
        for a, b in (("left_", "right_"), ("right_", "left_")):
            if t.startswith(a):
                return b + t[len(a):]
        return t

    swap = [index.get(mirror(t), -1) for t in tasks]
    unknown = [j for j, t in enumerate(tasks) if t == "ego_lane" or swap[j] < 0]
    return [j if j >= 0 else k for k, j in enumerate(swap)], unknown


def decode_images(dataset: datasets.Dataset, image_transform, source: str, allow_absolute: bool = False) -> torch.Tensor:
    """Every image of ``dataset`` through the model's transform -> (rows, 3, S, S) float32, read
    under the saved-dataset path rule (:class:`~cleanmap_train.data.images.DatasetImages`).

    Raises :class:`~cleanmap_train.data.images.ImageDecodeError` naming the row."""
    images = DatasetImages(dataset, source, allow_absolute=allow_absolute)
    return torch.stack([image_transform(images.load(i)) for i in range(len(images))])


def factor_tasks(tasks: tuple[str, ...]) -> tuple[str, ...]:
    """The factor tasks among a recipe's tasks (the ones with 0..10 labels)."""
    return tuple(t for t in tasks if t in FACTORS)


def pretrain_tower(model, dataset: datasets.Dataset, tasks: tuple[str, ...], section: PretrainSection,
                   seed: int, source: str = "training data", progress: bool = False,
                   features: torch.Tensor | None = None, allow_absolute: bool = False) -> dict:
    """Run the stage on ``model`` (a :class:`~cleanmap_train.model.CleanMapModel`) in place.

    ``dataset`` is the training split (an image column and the factor label columns). Trains
    the projector (and the tower, with ``section.train_tower``) with a throw-away
    :class:`FactorReadout`; returns the summary (losses, seconds). The tower's ``requires_grad``
    and train/eval mode are restored afterwards. ``features``: the frozen tower's cached tokens of
    every row, (rows, V, N, C) (train.feature_cache; V = 2 holds the mirrored view at index 1),
    read instead of running the tower; only with ``train_tower`` off. ``allow_absolute``: the
    rows may name images by absolute path (``data.allow_absolute_paths``).
    """
    if features is not None and section.train_tower:
        raise ValueError("pretrain: cached tower features cannot train the tower; set pretrain.train_tower: false")
    tasks = factor_tasks(tasks) + pretrain_lane_tasks(tasks)
    if not factor_tasks(tasks):
        raise ValueError("pretrain: the recipe has no factor task to pretrain the tower on")
    swap, unknown = mirrored_columns(tasks)
    t0 = time.perf_counter()
    targets = answer_targets(dataset, tasks, source)
    pixels = decode_images(dataset, model.image_transform, source, allow_absolute) if features is None else features
    decode_seconds = time.perf_counter() - t0
    device = model.device
    with torch.random.fork_rng(devices=[]):  # the read-out's init must not move the global RNG
        torch.manual_seed(seed * 1_000_003 + 17)
        readout = FactorReadout(model.num_image_tokens, model.projector.proj.out_features, len(tasks)).to(device)
    tower_grad = [p.requires_grad for p in model.vision_tower.parameters()]
    trained = (model.vision_tower, model.projector, readout) if section.train_tower else (model.projector, readout)
    if section.train_tower:
        model.vision_tower.requires_grad_(True)
        model.vision_tower.train()
    params = [p for m in trained for p in m.parameters()]
    decay = [p for p in params if p.ndim >= 2]
    plain = [p for p in params if p.ndim < 2]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": section.weight_decay},
                             {"params": plain, "weight_decay": 0.0}], lr=section.lr)
    sched = get_cosine_schedule_with_warmup(opt, math.ceil(section.warmup_ratio * section.steps), section.steps)
    gen = torch.Generator().manual_seed(seed * 1_000_003 + 17)
    losses, window = [], []
    t1 = time.perf_counter()
    for step in tqdm(range(1, section.steps + 1), desc="pretrain tower", dynamic_ncols=True, disable=not progress):
        idx = torch.randint(0, len(pixels), (section.batch_size,), generator=gen)
        x, y = pixels[idx], targets[idx]
        flip = torch.rand(section.batch_size, generator=gen) < 0.5 if section.hflip else None
        if flip is not None:
            mirrored = y[:, swap]  # a mirror swaps the left and right lines (factor labels do not move)
            mirrored[:, unknown] = -100
            y = torch.where(flip[:, None], mirrored, y)
        if features is None:
            if flip is not None:
                x = torch.where(flip[:, None, None, None], x.flip(-1), x)
            embeds = model.encode_images(x.to(device))
        else:  # (B, V, N, C): the mirrored view where flipped
            view = flip.long() if flip is not None and x.shape[1] > 1 else torch.zeros(len(idx), dtype=torch.long)
            embeds = model.encode_tokens(x[torch.arange(len(idx)), view].to(device))
        logits = readout(embeds)  # (B, tasks, 11)
        loss = F.cross_entropy(logits.reshape(-1, NUM_ANSWERS), y.reshape(-1).to(device), ignore_index=-100)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        window.append(float(loss.detach()))
        if step % section.logging_steps == 0 or step == section.steps:
            losses.append({"step": step, "loss": round(float(np.mean(window)), 5)})
            window = []
    # no gradient may outlive the stage: a stale tower gradient would count in the next stage's
    # gradient-norm clipping (and differ between a straight and a resumed run)
    opt.zero_grad(set_to_none=True)
    for p, g in zip(model.vision_tower.parameters(), tower_grad, strict=True):
        p.requires_grad_(g)
    if section.train_tower:
        model.tower_trained = True  # no longer the weights its source file holds: saves must keep them
    model.train(model.training)  # re-applies the frozen tower's eval mode
    return {"steps": section.steps, "batch_size": section.batch_size, "tasks": list(tasks),
            "images": len(pixels), "decode_seconds": round(decode_seconds, 3),
            "from_feature_cache": features is not None,
            "train_seconds": round(time.perf_counter() - t1, 3), "losses": losses}


def _stage_state(model) -> dict[str, torch.Tensor]:
    state = {f"vision_tower.{k}": v for k, v in model.vision_tower.state_dict().items()}
    state.update({f"projector.{k}": v for k, v in model.projector.state_dict().items()})
    return {k: v.detach().contiguous().cpu() for k, v in state.items()}


def save_stage(out: Path, model, summary: dict) -> Path:
    """Write ``OUTPUT_DIR/pretrain/`` (weights + summary) atomically; returns the directory."""
    final = Path(out) / STAGE_DIR
    tmp = Path(out) / f".tmp-{STAGE_DIR}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    save_file(_stage_state(model), str(tmp / WEIGHTS_NAME))
    (tmp / SUMMARY_NAME).write_text(json.dumps(summary, indent=2) + "\n")
    if final.exists():  # an incomplete directory of a killed run
        shutil.rmtree(final)
    tmp.replace(final)
    return final


def load_stage(out: Path, model, section: PretrainSection, seed: int) -> dict | None:
    """Load a finished stage of this run into ``model``; None when there is none.

    Raises ``ValueError`` when the directory was made with other settings (a different recipe
    in the same output directory) or its weights do not fit the model.
    """
    d = Path(out) / STAGE_DIR
    if not (d / WEIGHTS_NAME).is_file() or not (d / SUMMARY_NAME).is_file():
        return None
    summary = read_json(d / SUMMARY_NAME)
    want = {"settings": to_dict(section), "seed": seed}
    got = {"settings": summary.get("settings"), "seed": summary.get("seed")}
    if got != want:
        raise ValueError(f"{d}: made with other pretrain settings ({got}); this recipe has {want}. "
                         "Use a new output directory")
    state = load_file(str(d / WEIGHTS_NAME))
    model.tower_trained = model.tower_trained or section.train_tower
    for prefix, module in (("vision_tower.", model.vision_tower), ("projector.", model.projector)):
        part = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        try:
            module.load_state_dict(part, strict=True)
        except RuntimeError as e:
            raise ValueError(f"{d / WEIGHTS_NAME}: does not match the model: {e}") from None
    return summary


@contextlib.contextmanager
def intra_op_threads(n: int | None):
    """torch's intra-op threads set to ``n`` inside the block (``None``: unchanged)."""
    before = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def run_stage(out: Path, model, dataset: datasets.Dataset, tasks: tuple[str, ...], section: PretrainSection,
              seed: int, source: str, accelerator, progress: bool = False, threads: int | None = None,
              features: torch.Tensor | None = None, allow_absolute: bool = False) -> dict:
    """The stage of a run: load it from ``out`` if it was done, else train and save it.

    Under several processes the main process trains and saves; the others wait and load it.
    ``threads``: the main process's intra-op threads for the stage (the processes a run started
    for itself give it their cores: the waiting ones sleep in the barrier). The stage is not split
    over the processes: its tower's batch-norm statistics are those of the whole batch, and torch
    synchronises batch norm across processes on GPUs only.
    Every process looks for a finished stage between two barriers, so all of them see the same
    directory and take the same branch (a process that starts late must not find the stage the
    main one has just written, skip the barrier the main one waits at, and hang the run).
    """
    accelerator.wait_for_everyone()
    summary = load_stage(out, model, section, seed)
    accelerator.wait_for_everyone()
    if summary is not None:
        return dict(summary, loaded=True)
    if accelerator.is_main_process:
        with intra_op_threads(threads):
            summary = pretrain_tower(model, dataset, tasks, section, seed, source, progress, features,
                                     allow_absolute=allow_absolute)
        summary["threads"] = threads or torch.get_num_threads()
        summary.update(settings=to_dict(section), seed=seed)
        save_stage(out, model, summary)
    accelerator.wait_for_everyone()
    if not accelerator.is_main_process:
        return dict(load_stage(out, model, section, seed), loaded=True)
    return dict(summary, loaded=False)
