"""Periodic held-out evaluation during training: loss and mean absolute score error (SPEC 4, 6).

* ``eval_loss``: teacher-forced cross-entropy per answer token (answer + EOS), as in training.
* ``eval_mae``: for the factor tasks, the 11 answers "0" .. "10" are scored as whole sequences
  (sum of the log-probabilities of their tokens and the EOS, so "1" and "10" differ), softmaxed
  into P(S = i), and the expected score E[S] is compared with the label on the prompt's scale:
  mean |E[S] - label|. Also per task (``eval_mae/<task>``), beside ``eval_mae_median/<task>``, the
  error of always answering the task's median held-out label (what a model that ignores the image
  could reach), and ``eval_srcc/<task>``, the Spearman rank correlation of E[S] with the labels
  (``scipy.stats.spearmanr``; absent when either side is constant).
* ``eval_lane_clarity_acc``: for the lane-clarity task, whether the labelled word ("clear" /
  "unclear") is the likelier of the two.

This is the training monitor, not the deployed scorer (``cleanmap_train.scoring`` reads the same
answer probabilities with prefix caching and adds VACW / DPCS).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from accelerate.utils import DistributedType
from scipy.stats import spearmanr

from .. import confidence
from ..factors import FACTOR_KEYS, LANE_CLARITY_NEGATIVE, LANE_CLARITY_POSITIVE, SCORE_MAX, SCORE_MIN
from ..model.template import IGNORE_INDEX, PromptTokenizer

SCORE_ANSWERS = tuple(str(i) for i in range(SCORE_MIN, SCORE_MAX + 1))
CLARITY_ANSWERS = (LANE_CLARITY_POSITIVE, LANE_CLARITY_NEGATIVE)


def sequence_log_likelihood(logits: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, L, V) logits, (B, L) labels -> (sum of log p over labelled tokens (B,), token counts (B,))."""
    logp = F.log_softmax(logits[:, :-1].float(), dim=-1)
    target = labels[:, 1:]
    mask = target != IGNORE_INDEX
    picked = logp.gather(-1, target.clamp(min=0).unsqueeze(-1)).squeeze(-1)
    return (picked * mask).sum(-1), mask.sum(-1)


def image_inputs(model, pixel_values: torch.Tensor, sharded: bool) -> dict[str, torch.Tensor | None]:
    """The image part of a forward call: embeddings computed once (``image_embeds``), or, when
    FSDP shards the tower inside its root unit (``sharded``), the pixels for a full forward."""
    if sharded:
        return {"pixel_values": pixel_values, "image_embeds": None}
    return {"pixel_values": None, "image_embeds": model.encode_images(pixel_values)}


def _select(images: dict, rows: list[int], repeat: int = 1) -> dict:
    return {k: None if v is None else v[rows].repeat_interleave(repeat, dim=0) for k, v in images.items()}


def candidate_log_likelihoods(model, prompt_tokenizer: PromptTokenizer, images: dict,
                              prompts: list[str], candidates: tuple[str, ...]) -> torch.Tensor:
    """Whole-sequence log-likelihoods (B, K) of each candidate answer (+ EOS) after each prompt.

    ``model`` is the (possibly accelerate-wrapped) :class:`CleanMapModel`, called through its
    ``forward``; ``images`` (see :func:`image_inputs`, B rows) are repeated once per candidate.
    """
    k = len(candidates)
    batch = prompt_tokenizer.batch([p for p in prompts for _ in candidates], list(candidates) * len(prompts))
    device = next(v for v in images.values() if v is not None).device
    batch = {name: t.to(device) for name, t in batch.items()}
    out = model(**_select(images, list(range(len(prompts))), k), **batch)
    ll, _ = sequence_log_likelihood(out.logits, batch["labels"])
    return ll.view(len(prompts), k)


@torch.no_grad()
def evaluate(model, prompt_tokenizer: PromptTokenizer, dataset, batch_size: int, accelerator) -> dict[str, float]:
    """Held-out metrics over ``dataset`` (a :class:`TaskExampleDataset`), sharded across processes.

    Outside FSDP the unwrapped model is used (no collective per forward, so processes may run
    different numbers of batches); under FSDP the wrapped one, with every process running the
    same number of batches (padding items count zero).
    """
    sharded = accelerator.distributed_type == DistributedType.FSDP
    net = model if sharded else accelerator.unwrap_model(model)
    was_training = net.training
    net.eval()
    device = accelerator.device
    tasks = sorted({ex.task for ex in dataset.examples})
    # per task: [loss_sum, tokens, abs_err_sum, n_scored, correct, n_clarity]
    sums = torch.zeros(len(tasks), 6, dtype=torch.float64, device=device)
    n_proc = accelerator.num_processes
    per_proc = -(-len(dataset) // n_proc)
    idx = [i if i < len(dataset) else -1 for i in range(accelerator.process_index, per_proc * n_proc, n_proc)]
    # per local example: (task index, E[S], label), task -1 where the example is no factor task
    scored = torch.full((len(idx), 3), -1.0, dtype=torch.float64, device=device)
    for start in range(0, len(idx), batch_size):
        chunk = idx[start:start + batch_size]
        items = [dataset[i if i >= 0 else 0] for i in chunk]
        weight = [1.0 if i >= 0 else 0.0 for i in chunk]
        images = image_inputs(net, torch.stack([it["pixel_values"] for it in items]).to(device), sharded)
        prompts = [it["prompt"] for it in items]
        batch = {k: v.to(device) for k, v in prompt_tokenizer.batch(prompts, [it["answer"] for it in items]).items()}
        out = net(**images, **batch)
        ll, n_tok = sequence_log_likelihood(out.logits, batch["labels"])
        for j, it in enumerate(items):
            t = tasks.index(it["task"])
            sums[t, 0] -= weight[j] * ll[j].double()
            sums[t, 1] += weight[j] * n_tok[j]
        for kind, candidates in (("score", SCORE_ANSWERS), ("clarity", CLARITY_ANSWERS)):
            sel = [j for j, it in enumerate(items)
                   if (it["task"] in FACTOR_KEYS if kind == "score" else it["task"] == "lane_clarity")]
            # under FSDP every process runs every pass on every row (collectives must match)
            rows = list(range(len(items))) if sharded else sel
            if not rows:
                continue
            cand = candidate_log_likelihoods(net, prompt_tokenizer, _select(images, rows),
                                             [prompts[j] for j in rows], candidates)
            cand = cand[[rows.index(j) for j in sel]]
            if kind == "score":
                expected = confidence.expected_score(confidence.score_distribution(cand.double()))
                for e, j in zip(expected.tolist(), sel, strict=True):
                    t = tasks.index(items[j]["task"])
                    sums[t, 2] += weight[j] * abs(e - float(items[j]["answer"]))
                    sums[t, 3] += weight[j]
                    if weight[j]:
                        scored[start + j] = torch.tensor([t, e, float(items[j]["answer"])], dtype=torch.float64)
            else:
                for c, j in zip(cand.argmax(-1).tolist(), sel, strict=True):
                    t = tasks.index("lane_clarity")
                    sums[t, 4] += weight[j] * float(candidates[c] == items[j]["answer"])
                    sums[t, 5] += weight[j]
    sums = accelerator.reduce(sums, reduction="sum")
    scored = accelerator.gather(scored).cpu().numpy()  # every process holds per_proc rows
    net.train(was_training)
    total = sums.sum(0)
    metrics = {"eval_loss": float(total[0] / total[1].clamp(min=1)), "eval_examples": int(len(dataset))}
    if total[3] > 0:
        metrics["eval_mae"] = float(total[2] / total[3])
    if total[5] > 0:
        metrics["eval_lane_clarity_acc"] = float(total[4] / total[5])
    for t, name in enumerate(tasks):
        if sums[t, 3] > 0:
            metrics[f"eval_mae/{name}"] = float(sums[t, 2] / sums[t, 3])
            expected, labels = scored[scored[:, 0] == t, 1], scored[scored[:, 0] == t, 2]
            metrics[f"eval_mae_median/{name}"] = float(np.abs(labels - np.median(labels)).mean())
            if np.ptp(expected) > 0 and np.ptp(labels) > 0:
                metrics[f"eval_srcc/{name}"] = float(spearmanr(expected, labels).statistic)
    return metrics
