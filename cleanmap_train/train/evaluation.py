"""Periodic held-out evaluation during training: loss and mean absolute score error (SPEC 4, 6).

* ``eval_loss``: teacher-forced cross-entropy per answer token (answer + EOS), as in training.
* ``eval_mae``: for the factor tasks, the 11 answers "0" .. "10" are scored as whole sequences
  (sum of the log-probabilities of their tokens and the EOS, so "1" and "10" differ), softmaxed
  into P(S = i), and the expected score E[S] is compared with the label on the prompt's scale:
  mean |E[S] - label|. Also per task (``eval_mae/<task>``).
* ``eval_lane_clarity_acc``: for the lane-clarity task, whether the labelled word ("clear" /
  "unclear") is the likelier of the two.

This is the training monitor, not the deployed scorer (``cleanmap_train.scoring`` reads the same
answer probabilities with prefix caching and adds VACW / DPCS).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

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


def candidate_log_likelihoods(model, prompt_tokenizer: PromptTokenizer, pixel_values: torch.Tensor,
                              prompts: list[str], candidates: tuple[str, ...]) -> torch.Tensor:
    """Whole-sequence log-likelihoods (B, K) of each candidate answer (+ EOS) after each prompt.

    ``model`` is the (possibly accelerate-wrapped) :class:`CleanMapModel`; its ``forward`` is
    used so every distributed wrapper works. Each image is repeated once per candidate.
    """
    k = len(candidates)
    batch = prompt_tokenizer.batch([p for p in prompts for _ in candidates], list(candidates) * len(prompts))
    device = pixel_values.device
    batch = {name: t.to(device) for name, t in batch.items()}
    out = model(pixel_values=pixel_values.repeat_interleave(k, dim=0), **batch)
    ll, _ = sequence_log_likelihood(out.logits, batch["labels"])
    return ll.view(len(prompts), k)


@torch.no_grad()
def evaluate(model, prompt_tokenizer: PromptTokenizer, dataset, batch_size: int, accelerator) -> dict[str, float]:
    """Held-out metrics over ``dataset`` (a :class:`TaskExampleDataset`), sharded across processes."""
    was_training = model.training
    model.eval()
    device = accelerator.device
    tasks = sorted({ex.task for ex in dataset.examples})
    # per task: [loss_sum, tokens, abs_err_sum, n_scored, correct, n_clarity]
    sums = torch.zeros(len(tasks), 6, dtype=torch.float64, device=device)
    idx = list(range(accelerator.process_index, len(dataset), accelerator.num_processes))
    for start in range(0, len(idx), batch_size):
        items = [dataset[i] for i in idx[start:start + batch_size]]
        pixels = torch.stack([it["pixel_values"] for it in items]).to(device)
        prompts = [it["prompt"] for it in items]
        batch = {k: v.to(device) for k, v in prompt_tokenizer.batch(prompts, [it["answer"] for it in items]).items()}
        ll, n_tok = sequence_log_likelihood(model(pixel_values=pixels, **batch).logits, batch["labels"])
        for j, it in enumerate(items):
            t = tasks.index(it["task"])
            sums[t, 0] -= ll[j].double()
            sums[t, 1] += n_tok[j]
        for kind, candidates in (("score", SCORE_ANSWERS), ("clarity", CLARITY_ANSWERS)):
            sel = [j for j, it in enumerate(items)
                   if (it["task"] in FACTOR_KEYS if kind == "score" else it["task"] == "lane_clarity")]
            if not sel:
                continue
            cand = candidate_log_likelihoods(model, prompt_tokenizer, pixels[sel], [prompts[j] for j in sel], candidates)
            if kind == "score":
                expected = confidence.expected_score(confidence.score_distribution(cand.double()))
                for e, j in zip(expected.tolist(), sel):
                    t = tasks.index(items[j]["task"])
                    sums[t, 2] += abs(e - float(items[j]["answer"]))
                    sums[t, 3] += 1
            else:
                for c, j in zip(cand.argmax(-1).tolist(), sel):
                    t = tasks.index("lane_clarity")
                    sums[t, 4] += float(candidates[c] == items[j]["answer"])
                    sums[t, 5] += 1
    sums = accelerator.reduce(sums, reduction="sum")
    model.train(was_training)
    total = sums.sum(0)
    metrics = {"eval_loss": float(total[0] / total[1].clamp(min=1)), "eval_examples": int(len(dataset))}
    if total[3] > 0:
        metrics["eval_mae"] = float(total[2] / total[3])
    if total[5] > 0:
        metrics["eval_lane_clarity_acc"] = float(total[4] / total[5])
    for t, name in enumerate(tasks):
        if sums[t, 3] > 0:
            metrics[f"eval_mae/{name}"] = float(sums[t, 2] / sums[t, 3])
    return metrics
