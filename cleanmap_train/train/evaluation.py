"""Held-out evaluation during training, reading the model as ``cleanmap score`` does.

The method: docs/method.md, "Answer scoring from logits", "Lane clarity C_L and S_L" and
"Per-factor learning" (under "Evaluation").

* ``eval_loss``: teacher-forced cross-entropy per answer token (answer + EOS), as in training,
  over every held-out (image, task) example.
* The factor and lane-clarity metrics come from the deployed scorer's own passes: a
  :class:`~cleanmap_train.scoring.Scorer` built over the model being trained (``place=False``,
  so it is neither moved nor cast), run once per held-out image (not per (image, task) example),
  and its :meth:`AnswerLogits.distributions <cleanmap_train.scoring.scorer.AnswerLogits.distributions>`:
  each answer "0" .. "10" scored up to its distinguishing token (docs/method.md, "Answer scoring
  from logits", so "1" and "10" differ), softmaxed into P(S = i). E[S] of that distribution against the label on the
  prompt's scale (degradation as the lane condition, ``10 - severity``) gives ``eval_mae/<task>``
  (mean |E[S] - label|), ``eval_mae`` (over every labelled (image, factor) pair),
  ``eval_mae_median/<task>`` (the error of always answering the task's median held-out label:
  what a model that ignores the image could reach) and ``eval_srcc/<task>`` (Spearman rank
  correlation of E[S] with the labels, ``scipy.stats.spearmanr``; absent when either side is
  constant).
* Lane clarity as DPCS uses it (docs/method.md, "Lane clarity C_L and S_L"), when the recipe trains the lane-clarity
  prompt: S_L = round(10 C_L) (``scoring.rows.visibility_score``, the row's own S_L) against the
  image's visibility label, for both readings of C_L: ``raw`` (the paper's, sigmoid of the logit
  of "clear") and ``log_odds`` (sigmoid of logit "clear" - logit "unclear"). Per route
  ``eval_srcc/s_l_<route>`` (SRCC of S_L), ``eval_mae/s_l_<route>`` (mean |10 C_L - visibility|)
  and ``eval_mae_median/s_l_<route>``; ``eval_lane_clarity_acc`` is how often the likelier of
  the two words is the one the label's training target favours ("clear" iff visibility >=
  ``LANE_CLARITY_THRESHOLD``). The visibility label is read from the dataset row, not from the
  example's answer text.

Every metric but ``eval_loss`` is therefore what ``cleanmap score`` writes for the same images
(up to float rounding between packings of other factor sets), computed from the same code.
``eval_examples`` counts the (image, task) examples, ``eval_images`` the images. Images (and
examples, for the loss) are sharded across processes and gathered; :func:`scorer_parameters` says
what happens under FSDP.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import torch
from accelerate.utils import DistributedType

from .. import confidence
from ..data.instructions import LANE_CLARITY_TASK, LANE_CLARITY_THRESHOLD
from ..evaluation.metrics import median_answer_mae, srcc_or_none
from ..factors import FACTOR_KEYS, FACTORS, VISIBILITY_KEY
from ..model.template import IGNORE_INDEX, PromptTokenizer
from ..scoring.rows import visibility_score
from ..scoring.scorer import Scorer
from ..scoring.settings import ScoringConfig

#: The two readings of C_L the held-out metrics report (``ScoringConfig.lane_clarity_logit``).
CLARITY_ROUTES: tuple[str, ...] = ("raw", "log_odds")


def _shard(n: int, accelerator) -> list[int]:
    """This process's indices of ``range(n)``, every n_proc-th, padded with -1 so that every
    process holds the same count (the passes under FSDP are collectives)."""
    n_proc = accelerator.num_processes
    per_proc = -(-n // n_proc)
    return [i if i < n else -1 for i in range(accelerator.process_index, per_proc * n_proc, n_proc)]


@torch.no_grad()
def heldout_loss(net, prompt_tokenizer: PromptTokenizer, dataset, batch_size: int, accelerator) -> float:
    """Teacher-forced cross-entropy per answer token over all examples of ``dataset``, all processes."""
    device = accelerator.device
    sums = torch.zeros(2, dtype=torch.float64, device=device)  # [-log-likelihood, tokens]
    idx = _shard(len(dataset), accelerator)
    for start in range(0, len(idx), batch_size):
        chunk = idx[start:start + batch_size]
        items = [dataset[i if i >= 0 else 0] for i in chunk]
        weight = torch.tensor([1.0 if i >= 0 else 0.0 for i in chunk], dtype=torch.float64, device=device)
        pixels = torch.stack([it["pixel_values"] for it in items]).to(device)
        batch = prompt_tokenizer.batch([it["prompt"] for it in items], [it["answer"] for it in items])
        batch["labels"][weight.cpu() == 0] = IGNORE_INDEX  # a padding row counts nothing
        # the summed negative log-likelihood of the answer tokens (the LM head only where they are)
        out = net(pixel_values=pixels, **{k: v.to(device) for k, v in batch.items()}, num_items_in_batch=1)
        sums[0] += out.loss.double()
        sums[1] += (batch["labels"][:, 1:] != IGNORE_INDEX).sum()
    sums = accelerator.reduce(sums, reduction="sum")
    return float(sums[0] / sums[1].clamp(min=1))


@dataclass(frozen=True)
class HeldOutScores:
    """The scorer's reading of every held-out image, in row order.

    Attributes:
        rows: (N,) row indices into the held-out split (``dataset.dataset``).
        expected: factor task -> (N,) E[S] on the prompt's scale.
        c_l: route (``raw`` / ``log_odds``) -> (N,) C_L.
    """

    rows: np.ndarray
    expected: dict[str, np.ndarray]
    c_l: dict[str, np.ndarray]


def heldout_rows(dataset) -> tuple[list[int], list[int]]:
    """(the held-out rows that have an example, in row order; for each, one example index whose
    ``dataset[k]["pixel_values"]`` is that row's image)."""
    first: dict[int, int] = {}
    for k, ex in enumerate(dataset.examples):
        first.setdefault(ex.row, k)
    rows = sorted(first)
    return rows, [first[r] for r in rows]


def scorer_factor_keys(tasks: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """The factor set the held-out Scorer reads: the recipe's factor tasks, and visibility, which
    every scoring config holds (S_L)."""
    keys = {t for t in tasks if t in FACTOR_KEYS} | {VISIBILITY_KEY}
    return tuple(k for k in FACTOR_KEYS if k in keys)


@contextlib.contextmanager
def scorer_parameters(model, accelerator):
    """Where the Scorer's direct calls on submodules (``encode_images``, the LLM, its input
    embeddings) find full parameters.

    Outside FSDP every process holds them: nothing to do. Under FSDP (one unit per decoder layer
    beside the root unit, ``recipes/accelerate/fsdp.yaml``) the root unit's parameters (tower,
    projector, token embeddings, final norm, LM head) are gathered with ``summon_full_params``
    (``recurse=False``, no writeback), while each decoder-layer unit still gathers its own in
    its forward, as in training. Those gathers are collectives, so every process runs the same
    number of scorer batches (:func:`_shard`). The decoder units hold FSDP's low-precision
    parameter copies and the gathered root ones are in full precision, so the passes run under
    the accelerator's autocast, as the training forward does (the probabilities then differ
    from an fp32 ``cleanmap score`` by that precision only).
    """
    if accelerator.distributed_type != DistributedType.FSDP:
        yield
        return
    from torch.distributed.fsdp import FullyShardedDataParallel as FSDP

    with FSDP.summon_full_params(model, recurse=False, writeback=False), accelerator.autocast():
        yield


@torch.no_grad()
def heldout_scores(model, dataset, batch_size: int, accelerator, scorer_cls=Scorer) -> HeldOutScores:
    """E[S] per factor task and C_L (both routes) of every held-out image of ``dataset`` (a
    :class:`TaskExampleDataset`), by the passes of ``scorer_cls`` (the model's own scorer: the
    MLLM's :class:`Scorer` by default) over the (possibly accelerate-wrapped) model, images
    sharded across processes and gathered. The caller sets eval mode."""
    net = accelerator.unwrap_model(model)
    tasks = sorted({ex.task for ex in dataset.examples if ex.task in FACTOR_KEYS})
    config = ScoringConfig(factors_set=scorer_factor_keys(tasks), batch_size=batch_size)
    scorer = scorer_cls(net, config, device=accelerator.device, place=False)
    rows, example_of = heldout_rows(dataset)
    idx = _shard(len(rows), accelerator)
    # per local image: [row, E[S] of each task, C_L of each route]; row -1 for padding
    local = torch.full((len(idx), 1 + len(tasks) + len(CLARITY_ROUTES)), -1.0, dtype=torch.float64,
                       device=accelerator.device)
    with scorer_parameters(model, accelerator):
        for start in range(0, len(idx), batch_size):
            chunk = idx[start:start + batch_size]
            pixels = torch.stack([dataset[example_of[i if i >= 0 else 0]]["pixel_values"] for i in chunk])
            out = scorer.answer_logits(pixels.to(accelerator.device))
            read = {route: out.distributions(route) for route in CLARITY_ROUTES}  # (probs, C_L) per route
            cols = [np.asarray(chunk, dtype=np.float64)]
            cols += [confidence.expected_score(read["raw"][0][t]) for t in tasks]
            cols += [read[route][1] for route in CLARITY_ROUTES]
            local[start:start + len(chunk)] = torch.from_numpy(np.stack(cols, axis=1))
    gathered = accelerator.gather(local).cpu().numpy()
    gathered = gathered[gathered[:, 0] >= 0]
    gathered = gathered[np.argsort(gathered[:, 0], kind="stable")]
    positions = gathered[:, 0].astype(np.int64)
    return HeldOutScores(
        rows=np.asarray(rows, dtype=np.int64)[positions],
        expected={t: gathered[:, 1 + j] for j, t in enumerate(tasks)},
        c_l={r: gathered[:, 1 + len(tasks) + j] for j, r in enumerate(CLARITY_ROUTES)})


def heldout_labels(dataset, rows: np.ndarray) -> dict[str, np.ndarray]:
    """Task -> (N,) label of each of ``rows``, NaN where the row has no example of that task:
    factors on the prompt's scale (``Factor.stored_to_answer``), ``lane_clarity`` as the row's
    visibility (0..10), read from the dataset row, not from the example's answer text."""
    tasks = sorted({ex.task for ex in dataset.examples if ex.task in FACTOR_KEYS or ex.task == LANE_CLARITY_TASK})
    has = {(ex.row, ex.task) for ex in dataset.examples}
    columns = sorted({VISIBILITY_KEY if t == LANE_CLARITY_TASK else t for t in tasks})
    table = dataset.dataset.select_columns(columns)
    out = {t: np.full(len(rows), np.nan) for t in tasks}
    for i, r in enumerate(rows.tolist()):
        record = table[r]
        for t in tasks:
            if (r, t) not in has:
                continue
            if t == LANE_CLARITY_TASK:
                out[t][i] = float(record[VISIBILITY_KEY])
            else:
                out[t][i] = float(FACTORS[t].stored_to_answer(record[t]))
    return out


def _error_metrics(name: str, pred: np.ndarray, rank_pred: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """``eval_mae/<name>`` of ``pred``, ``eval_mae_median/<name>``, ``eval_srcc/<name>`` of ``rank_pred``."""
    out = {f"eval_mae/{name}": float(np.abs(pred - labels).mean()),
           f"eval_mae_median/{name}": median_answer_mae(labels)}
    srcc = srcc_or_none(rank_pred, labels)
    if srcc is not None:
        out[f"eval_srcc/{name}"] = srcc
    return out


def heldout_metrics(scores: HeldOutScores, labels: dict[str, np.ndarray]) -> dict[str, float]:
    """The factor and lane-clarity metrics (see the module docstring) from the scorer's reading
    and the labels (:func:`heldout_labels`, same rows)."""
    metrics: dict[str, float] = {}
    errors = []
    for task, expected in scores.expected.items():
        keep = ~np.isnan(labels[task])
        if not keep.any():
            continue
        e, y = expected[keep], labels[task][keep]
        errors.append(np.abs(e - y))
        metrics.update(_error_metrics(task, e, e, y))
    if errors:
        metrics["eval_mae"] = float(np.concatenate(errors).mean())
    vis = labels.get(LANE_CLARITY_TASK)
    if vis is not None and (~np.isnan(vis)).any():
        keep = ~np.isnan(vis)
        y = vis[keep]
        for route in CLARITY_ROUTES:
            c_l = scores.c_l[route][keep]
            s_l = visibility_score(c_l, None, "c_l")
            metrics.update(_error_metrics(f"s_l_{route}", 10.0 * c_l, s_l, y))
        said_clear = scores.c_l["log_odds"][keep] > 0.5  # logit "clear" > logit "unclear"
        metrics["eval_lane_clarity_acc"] = float((said_clear == (y >= LANE_CLARITY_THRESHOLD)).mean())
    return metrics


def evaluate(model, prompt_tokenizer: PromptTokenizer, dataset, batch_size: int, accelerator,
             scorer_cls=Scorer) -> dict[str, float]:
    """Held-out metrics over ``dataset`` (a :class:`TaskExampleDataset`), sharded across processes.

    ``prompt_tokenizer`` batches the (prompt, answer) examples for the loss (``batch(prompts,
    answers)``) and ``scorer_cls`` reads the model for the other metrics: the MLLM's by default,
    another model family's (``hf_vlm``) its own.

    Outside FSDP the unwrapped model is used (no collective per forward, so processes may run
    different numbers of batches); under FSDP the wrapped one for the loss, with every process
    running the same number of batches (padding items count zero), and the Scorer's passes as
    :func:`scorer_parameters` says. The model's train/eval mode is restored afterwards.
    """
    sharded = accelerator.distributed_type == DistributedType.FSDP
    net = model if sharded else accelerator.unwrap_model(model)
    was_training = net.training
    net.eval()
    try:
        metrics = {"eval_loss": heldout_loss(net, prompt_tokenizer, dataset, batch_size, accelerator),
                   "eval_examples": int(len(dataset))}
        scores = heldout_scores(model, dataset, batch_size, accelerator, scorer_cls)
    finally:
        net.train(was_training)
    metrics["eval_images"] = int(len(scores.rows))
    metrics.update(heldout_metrics(scores, heldout_labels(dataset, scores.rows)))
    return metrics
