"""The accelerate training loop of the scoring MLLM (docs/method.md, "Training recipe of the paper").

A run (:func:`.launch.train`, ``cleanmap train``) sets the seed, builds the model (seed before LoRA), the (row, task) examples
and their loader, AdamW with a warmup + cosine schedule over all steps, then runs an
``Accelerator`` loop with gradient accumulation, mixed precision, clipping, logging to
``metrics.jsonl`` and the trackers, periodic held-out evaluation, atomic checkpoints and resume
(same data order, same LR schedule, same RNG). It ends by writing ``OUTPUT_DIR/final/``, a
``CleanMapModel.save_pretrained`` directory that ``cleanmap score --model`` opens.
With ``run.processes`` other than 1 on a CPU machine, :func:`.launch.train` starts that many
processes (:mod:`.processes`), each running :func:`train_split_process`, and each step's batch is
split over them; the result is the one
process's (docs/training.md, "Several processes and machines"; docs/architecture.md, "train").
A recipe of another training kind (e.g. ``kind: distill``, a student) gets its model, datasets
and held-out evaluation from that kind's ``build_parts`` in the registry (:mod:`.kinds`); the
loop itself is the same.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import logging
import math
import resource
import shutil
import time
from pathlib import Path

import torch
from accelerate import Accelerator
from accelerate.utils import (
    DataLoaderConfiguration,
    DistributedType,
    InitProcessGroupKwargs,
    ProjectConfiguration,
    set_seed,
)
from tqdm.auto import tqdm

from ..config import ConfigError, save_yaml, to_dict
from ..distributed import uses_cpu
from ..model import CleanMapModel, load_architecture
from ..model.template import IGNORE_INDEX
from .checkpoint import TrainerState, commit_checkpoint, make_state_hooks, resolve_resume, rotate_checkpoints
from .evaluation import evaluate
from .feature_cache import FeatureCache, cache_root, extract_features, save_linear_probe, tower_fingerprint
from .kinds import MLLM_KIND, get_kind
from .optim import build_optimizer, build_scheduler
from .pretrain import run_stage
from .recipe import TrainRecipe, expand_tasks
from .result import SUMMARY_NAME, TrainResult
from .samples import EpochSampler, InstructionCollator, training_sets
from .trackers import MetricsLog, flat_config, tracker_init_kwargs

#: How long the processes a run started wait for each other (the tower stage runs on one of them).
STAGE_WAIT = datetime.timedelta(hours=24)

log = logging.getLogger(__name__)


def resolve_mixed_precision(name: str) -> str:
    """``auto`` -> bf16 on a GPU that has it, fp16 on another GPU, ``no`` on a CPU."""
    if name != "auto":
        return name
    if torch.cuda.is_available():
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return "no"


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def cpu_seconds() -> float:
    """User + system CPU time of this process so far (a load-independent cost figure)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


@contextlib.contextmanager
def full_parameters(accelerator: Accelerator, model):
    """Gather FSDP-sharded parameters for saving; a no-op for every other setup."""
    if accelerator.distributed_type == DistributedType.FSDP:
        from torch.distributed.fsdp import FullyShardedDataParallel as FSDP

        with FSDP.summon_full_params(model, writeback=False, rank0_only=True, offload_to_cpu=True):
            yield
    else:
        yield


class _Run:
    """The state of one training run; ``train`` drives it."""

    def __init__(self, recipe: TrainRecipe, resume, split_batch: bool = False):
        self.recipe = recipe
        # split_batch: one of the run.processes processes that train() started; each step's batch
        # is split over them (accelerate's split_batches) and the loss is normalised by the
        # answer tokens of the whole batch, so that the step is the one process's step
        self.split = split_batch
        self.out = Path(recipe.run.output_dir)
        if recipe.data.path is None:
            raise ValueError("data.path is not set: give --data DIR (a datasets save_to_disk directory)")
        # before any work (the tower-pretraining stage takes minutes): a missing checkpoint fails now
        self.checkpoint = resolve_resume(resume, self.out)
        run = recipe.run
        if run.cpu_threads is not None:
            torch.set_num_threads(run.cpu_threads)
        self.accelerator = Accelerator(
            # cpu=True on a machine without CUDA: what lets CPU processes started by a launcher
            # (accelerate launch --multi_gpu, torchrun) find each other over gloo
            cpu=uses_cpu(),
            gradient_accumulation_steps=run.gradient_accumulation_steps,
            mixed_precision=resolve_mixed_precision(run.mixed_precision),
            log_with=list(recipe.tracking.report_to) or None,
            project_config=ProjectConfiguration(project_dir=str(self.out), logging_dir=str(self.out / "logs")),
            dataloader_config=DataLoaderConfiguration(split_batches=split_batch),
            # the other processes wait in a barrier while the main one runs the tower stage, which
            # may take longer than gloo's default 30 minutes on a large dataset
            kwargs_handlers=[InitProcessGroupKwargs(timeout=STAGE_WAIT)] if split_batch else None,
        )
        if split_batch and self.accelerator.num_processes != run.processes:
            raise RuntimeError(f"run.processes is {run.processes} but {self.accelerator.num_processes} process(es) "
                               "joined; train() starts them (cleanmap train), not an outside launcher")
        set_seed(run.seed)  # before the model: tower, LLM and LoRA init are all seeded
        self._evaluate_fn = None
        self.pretrain_summary = None
        self.feature_summary = None
        if recipe.kind != MLLM_KIND:  # a registered kind builds its parts, e.g. distill: a student
            parts = get_kind(recipe.kind).build_parts(recipe, self.accelerator)
            model, self._evaluate_fn = parts.model, parts.evaluate
            self.train_set, self.eval_set = parts.train_set, parts.eval_set
            self._make_loader(parts.collate_fn)
        else:
            cfg = load_architecture(recipe.model.architecture, recipe.model.overrides)
            model = CleanMapModel.from_config(cfg, init=recipe.model.init)
            if recipe.model.gradient_checkpointing:
                model.gradient_checkpointing_enable()
            self._build_data(model)
            stage, features = recipe.pretrain, None
            tower_trained_first = bool(stage.steps) and stage.train_tower
            if recipe.data.feature_cache and not tower_trained_first:  # tokens of the frozen tower, once
                features = self._tower_features(model, flips=bool(stage.steps) and stage.hflip)
            if stage.steps:
                self.pretrain_summary = run_stage(
                    self.out, model, self.train_set.dataset, expand_tasks(recipe.data.tasks), stage,
                    run.seed, f"{recipe.data.path} (train)", self.accelerator, progress=run.progress_bar,
                    # the stage runs on the main process; with the run's cores as its threads
                    threads=self.accelerator.num_processes if split_batch else None, features=features,
                    allow_absolute=recipe.data.allow_absolute_paths)
            if recipe.data.feature_cache and features is None:  # the tower the first stage trained, frozen now
                features = self._tower_features(model, flips=False)
            if features is not None:
                self.train_set.use_features(features)
        self.raw_model = model
        optimizer = build_optimizer(model, recipe.optim)
        self.model, self.optimizer, self.loader = self.accelerator.prepare(model, optimizer, self.loader)
        self.total_steps = run.max_steps or run.num_epochs * math.ceil(len(self.loader) / run.gradient_accumulation_steps)
        self.scheduler = self.accelerator.prepare(
            # with split batches accelerate's scheduler ticks once per step, not once per process
            build_scheduler(self.optimizer, recipe.optim, self.total_steps,
                            1 if split_batch else self.accelerator.num_processes))
        save_hook, load_hook = make_state_hooks(self.accelerator)
        self.accelerator.register_save_state_pre_hook(save_hook)
        self.accelerator.register_load_state_pre_hook(load_hook)
        self.state = TrainerState(total_steps=self.total_steps)
        if self.checkpoint is not None:
            self.accelerator.load_state(str(self.checkpoint))
            self.state = TrainerState.load(self.checkpoint)
            if self.state.total_steps != self.total_steps:
                raise ConfigError(f"--resume {self.checkpoint}: that run has {self.state.total_steps} steps in all, "
                                  f"this recipe {self.total_steps}; the LR schedule would change (resume with "
                                  f"--max-steps {self.state.total_steps}, or train anew with --overwrite)")
        self.is_main = self.accelerator.is_main_process
        self.metrics = MetricsLog(self.out, enabled=self.is_main)
        # (sum of micro-batch losses, micro-batches) of the current logging window; a checkpoint
        # stores the all-process totals and the main process takes them back on resume
        restored = [self.state.window_loss_sum, float(self.state.window_batches)] if self.is_main else [0.0, 0.0]
        self.window = torch.tensor(restored, dtype=torch.float64, device=self.accelerator.device)

    def _tower_features(self, model: CleanMapModel, flips: bool):
        """Every training row's tower tokens from the cache beside the dataset (computed where missing,
        the rows split over the processes); see :mod:`.feature_cache`."""
        data = self.recipe.data
        if not model.config.vision.frozen:
            raise ValueError("data.feature_cache needs a frozen tower (vision.frozen: true): a trained tower's "
                             "tokens change every step")
        cache = FeatureCache(cache_root(data.path, data.feature_cache_dir), tower_fingerprint(model))
        tokens, self.feature_summary = extract_features(
            model, self.train_set.dataset, cache, flips, self.accelerator, f"{data.path} (train)",
            progress=self.recipe.run.progress_bar, allow_absolute=data.allow_absolute_paths)
        return tokens

    def _build_data(self, model: CleanMapModel) -> None:
        self.train_set, self.eval_set = training_sets(self.recipe.data, model.image_transform)
        self._make_loader(InstructionCollator(model.prompt_tokenizer))

    def _make_loader(self, collate_fn) -> None:
        d, run = self.recipe.data, self.recipe.run
        self.sampler = EpochSampler(len(self.train_set), run.seed)
        self.loader = torch.utils.data.DataLoader(
            self.train_set, batch_size=run.batch_size, sampler=self.sampler, num_workers=d.num_workers,
            collate_fn=collate_fn,
            # the loader's base seed comes from its own generator, not the global RNG, so
            # building a (skipping) iterator on resume leaves the dropout RNG stream untouched
            generator=torch.Generator().manual_seed(run.seed))

    # ------------------------------------------------------------------ steps
    def _loss(self, batch: dict) -> torch.Tensor:
        """The micro-batch's loss. With a split batch (and token labels, the MLLM's), each
        process's part is its answer tokens' summed cross-entropy over the whole batch's count,
        times the process count, which DDP's gradient mean cancels: the gradient and the logged
        mean are the whole batch's token mean, as one process computes it."""
        if not (self.split and "labels" in batch):
            return self.model(**batch).loss
        acc = self.accelerator
        # transformers shifts the labels by one: the tokens that count are labels[:, 1:]
        local = (batch["labels"][:, 1:] != IGNORE_INDEX).sum().to(acc.device, torch.float64)
        total = acc.reduce(local, reduction="sum")
        return self.model(**batch, num_items_in_batch=total).loss * acc.num_processes

    def _evaluate(self) -> dict:
        run, acc = self.recipe.run, self.accelerator
        if self._evaluate_fn is not None:
            return self._evaluate_fn(self.model, self.eval_set, run.eval_batch_size, acc)
        return evaluate(self.model, self.raw_model.prompt_tokenizer, self.eval_set, run.eval_batch_size, acc)

    def _epoch_position(self) -> float:
        return self.state.epoch + self.state.batches_in_epoch / max(1, len(self.loader))

    def _log(self, eval_metrics: dict | None) -> dict:
        acc = self.accelerator
        sums = acc.reduce(self.window.clone(), reduction="sum")
        record = {"step": self.state.global_step, "epoch": round(self._epoch_position(), 6),
                  "loss": float(sums[0] / sums[1].clamp(min=1)), "lr": float(self.scheduler.get_last_lr()[0])}
        record.update(eval_metrics or {})
        self.metrics.write(record)
        acc.log({k: v for k, v in record.items() if k != "step"}, step=self.state.global_step)
        self.window.zero_()
        return record

    def _save_checkpoint(self) -> Path:
        acc, step = self.accelerator, self.state.global_step
        tmp = self.out / f".tmp-checkpoint-{step}"
        final = self.out / f"checkpoint-{step}"
        if self.is_main and tmp.exists():
            shutil.rmtree(tmp)
        acc.wait_for_everyone()
        totals = acc.reduce(self.window.clone(), reduction="sum")
        self.state.window_loss_sum, self.state.window_batches = float(totals[0]), int(totals[1])
        acc.save_state(str(tmp))
        with full_parameters(acc, self.model):
            if self.is_main:
                acc.unwrap_model(self.model).save_pretrained(tmp / "model")
        if self.is_main:
            self.state.save(tmp)
            save_yaml(self.recipe, tmp / "recipe.yaml")
            commit_checkpoint(tmp, final)
            rotate_checkpoints(self.out, self.recipe.run.save_total_limit)
        acc.wait_for_everyone()
        return final

    def _save_final(self) -> Path:
        acc = self.accelerator
        tmp, final = self.out / ".tmp-final", self.out / "final"
        acc.wait_for_everyone()
        with full_parameters(acc, self.model):
            if self.is_main:
                if tmp.exists():
                    shutil.rmtree(tmp)
                acc.unwrap_model(self.model).save_pretrained(tmp)
                save_yaml(self.recipe, tmp / "recipe.yaml")
                commit_checkpoint(tmp, final)
        acc.wait_for_everyone()
        return final

    def _finished_result(self) -> TrainResult | None:
        """The earlier result when ``--resume`` finds the run already complete (final/ and the
        summary written at its last step), so a repeated command changes nothing; else None."""
        final, summary_path = self.out / "final", self.out / SUMMARY_NAME
        if self.state.global_step < self.total_steps or not (final.is_dir() and summary_path.is_file()):
            return None
        summary = json.loads(summary_path.read_text())
        if self.is_main:
            log.warning("%s: the run is already complete (%d/%d steps); kept %s and %s as they are",
                        self.out, self.state.global_step, self.total_steps, final, SUMMARY_NAME)
        last_log = summary.get("last_log", {})
        eval_metrics = {k: v for k, v in last_log.items() if k.startswith("eval_")}
        return TrainResult(self.out, final, self.state.global_step, self.total_steps, last_log, eval_metrics, summary)

    def run(self) -> TrainResult:
        acc, run, st = self.accelerator, self.recipe.run, self.state
        finished = self._finished_result()
        if finished is not None:
            acc.end_training()
            return finished
        if self.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            save_yaml(self.recipe, self.out / "recipe.yaml")
            self.metrics.truncate_after(st.global_step)
        if self.recipe.tracking.report_to:
            acc.init_trackers(self.recipe.tracking.project, config=flat_config(to_dict(self.recipe)),
                              init_kwargs=tracker_init_kwargs(self.recipe.tracking, self.out))
        bar = tqdm(total=self.total_steps, initial=st.global_step, desc="train", dynamic_ncols=True,
                   disable=not (self.is_main and run.progress_bar))
        start_step, samples, t0 = st.global_step, 0, time.perf_counter()
        side_seconds = {"eval": 0.0, "checkpoint": 0.0, "cpu": 0.0}  # excluded from the training throughput
        c0 = cpu_seconds()
        last_log, eval_metrics = {}, {}
        self.model.train()
        while st.global_step < self.total_steps:
            self.sampler.start_epoch(st.epoch)
            skip = st.batches_in_epoch
            batches = acc.skip_first_batches(self.loader, skip) if skip else self.loader
            for batch in batches:
                with acc.accumulate(self.model):
                    loss = self._loss(batch)
                    acc.backward(loss)
                    if acc.sync_gradients and self.recipe.optim.max_grad_norm:
                        acc.clip_grad_norm_(self.model.parameters(), self.recipe.optim.max_grad_norm)
                    self.optimizer.step()
                    self.scheduler.step()
                    self.optimizer.zero_grad(set_to_none=True)
                st.batches_in_epoch += 1
                self.window[0] += loss.detach().double()
                self.window[1] += 1
                samples += batch[next(k for k in ("input_ids", "pixel_values", "vision_tokens") if k in batch)].shape[0] * acc.num_processes
                if not acc.sync_gradients:
                    continue
                st.global_step += 1
                bar.update(1)
                step, done = st.global_step, st.global_step >= self.total_steps
                do_eval = done or (run.eval_steps is not None and step % run.eval_steps == 0)
                if do_eval:
                    t_side, c_side = time.perf_counter(), cpu_seconds()
                    eval_metrics = self._evaluate()
                    side_seconds["eval"] += time.perf_counter() - t_side
                    side_seconds["cpu"] += cpu_seconds() - c_side
                if do_eval or done or step % run.logging_steps == 0:
                    last_log = self._log(eval_metrics if do_eval else None)
                    bar.set_postfix(loss=f"{last_log['loss']:.4f}")
                if run.save_steps is not None and step % run.save_steps == 0:
                    t_side, c_side = time.perf_counter(), cpu_seconds()
                    self._save_checkpoint()
                    side_seconds["checkpoint"] += time.perf_counter() - t_side
                    side_seconds["cpu"] += cpu_seconds() - c_side
                if done:
                    break
            else:
                st.epoch, st.batches_in_epoch = st.epoch + 1, 0
        bar.close()
        loop_seconds = time.perf_counter() - t0
        seconds = loop_seconds - side_seconds["eval"] - side_seconds["checkpoint"]  # training steps only
        train_cpu = cpu_seconds() - c0 - side_seconds["cpu"]
        final = self._save_final()
        if self.is_main and self.train_set is not None and getattr(self.train_set, "features", None) is not None:
            self.probe_summary = save_linear_probe(final, self.train_set, self.recipe.data.tasks)
        steps_run = st.global_step - start_step
        summary = {"steps": steps_run, "global_step": st.global_step, "total_steps": self.total_steps,
                   "processes": acc.num_processes, "train_seconds": round(seconds, 3), "loop_seconds": round(loop_seconds, 3),
                   "eval_seconds": round(side_seconds["eval"], 3),
                   "checkpoint_seconds": round(side_seconds["checkpoint"], 3),
                   "train_cpu_seconds": round(train_cpu, 3),
                   "steps_per_second": steps_run / seconds if seconds > 0 else 0.0,
                   "samples_per_second": samples / seconds if seconds > 0 else 0.0,
                   "peak_rss_mib": round(peak_rss_mib(), 1), "process_cpu_seconds": round(cpu_seconds(), 1),
                   "train_examples": len(self.train_set),
                   "eval_examples": len(self.eval_set), "last_log": last_log, "resumed_from": str(self.checkpoint or "")}
        if getattr(self.eval_set, "split", None):  # how the held-out rows were chosen (train.samples)
            summary["heldout_split"] = self.eval_set.split
        if self.feature_summary is not None:
            summary["feature_cache"] = self.feature_summary
        if getattr(self, "probe_summary", None):
            summary["linear_probe"] = self.probe_summary
        if self.pretrain_summary is not None:
            summary["pretrain"] = {k: self.pretrain_summary[k] for k in ("steps", "train_seconds", "loaded")}
            summary["pretrain"]["last_loss"] = self.pretrain_summary["losses"][-1]["loss"]
        if torch.cuda.is_available():
            summary["peak_gpu_memory_mib"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
        if self.is_main:
            (self.out / SUMMARY_NAME).write_text(json.dumps(summary, indent=2) + "\n")
        acc.end_training()
        return TrainResult(self.out, final, st.global_step, self.total_steps, last_log, eval_metrics, summary)


def train_one_process(recipe: TrainRecipe, resume: str | bool | None = None) -> TrainResult:
    """The run in this process (one process, or one of an outside launcher's); :func:`.launch.train`
    chooses between it and the processes a run starts for itself."""
    return _Run(recipe, resume).run()


def train_split_process(recipe: TrainRecipe, resume: str | bool | None = None) -> TrainResult:
    """One of the ``run.processes`` processes that :func:`train` started (each step's batch split)."""
    return _Run(recipe, resume, split_batch=True).run()
