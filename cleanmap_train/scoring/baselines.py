"""Reference and comparison scoring paths, one model call per prompt (docs/method.md, "Answer scoring from logits").

None of these share the vision pass or the prefix; they are what :class:`Scorer` is checked and
timed against (tests and ``eval/bench_scoring.py``):

* :func:`teacher_forced_log_probs`: the plain per-prompt forward, one teacher-forced pass per
  prompt *and* answer through the model's training path (``build_inputs``); the reference the
  prefix-cached scorer must equal;
* :func:`first_token_logits`: one full forward per prompt, reading the logits of the answers'
  first tokens at the answer position (Q-Align's way; it cannot tell "1" from "10");
* :func:`generate_and_parse`: greedy decoding of the answer and parsing the number (how
  MiniGPT-v2 is used).
"""

from __future__ import annotations

import re

import torch

from .candidates import SCORE_ANSWERS, CandidateTree, answer_sequences
from .describe import generate_answers

_NUMBER = re.compile(r"-?\d+")


def model_answer_sequences(model, instruction: str, answers: tuple[str, ...] = SCORE_ANSWERS):
    """Answer + EOS token sequences after ``instruction`` under the model's own template."""
    pt = model.prompt_tokenizer
    return answer_sequences(lambda a: pt.sequence(instruction, a)[0], model.tokenizer.eos_token_id, answers)


@torch.inference_mode()
def teacher_forced_log_probs(model, pixel_values: torch.Tensor, instruction: str,
                             answers: tuple[str, ...] = SCORE_ANSWERS) -> torch.Tensor:
    """(B, len(answers)) log P(answer | image, prompt), one plain teacher-forced forward per answer.

    Sums the log-probs of each answer's distinguishing prefix (see :mod:`.candidates`), the same
    quantity the prefix-cached scorer computes.
    """
    b = pixel_values.shape[0]
    lengths = CandidateTree.distinguishing_lengths(model_answer_sequences(model, instruction, answers))
    out = []
    for a, n in zip(answers, lengths, strict=True):
        batch = model.build_inputs(pixel_values, [instruction] * b, answers=[a] * b)
        logits = model.llm(inputs_embeds=batch["inputs_embeds"], attention_mask=batch["attention_mask"],
                           position_ids=batch["position_ids"]).logits.float()
        labels = batch["labels"][:, 1:]
        lp = torch.log_softmax(logits[:, :-1], dim=-1)
        labelled = labels != -100
        scored = labelled & (labelled.cumsum(-1) <= n)  # the first n answer tokens
        picked = lp.gather(-1, labels.clamp(min=0).unsqueeze(-1)).squeeze(-1)
        out.append((picked * scored).sum(-1))
    return torch.stack(out, dim=-1)


def _answer_position_logits(model, pixel_values: torch.Tensor, instruction: str) -> torch.Tensor:
    b = pixel_values.shape[0]
    batch = model.build_inputs(pixel_values, [instruction] * b)
    return model.llm(inputs_embeds=batch["inputs_embeds"], attention_mask=batch["attention_mask"],
                     position_ids=batch["position_ids"], logits_to_keep=1).logits[:, -1].float()


@torch.inference_mode()
def first_token_logits(model, pixel_values: torch.Tensor, instruction: str,
                       answers: tuple[str, ...] = SCORE_ANSWERS) -> torch.Tensor:
    """(B, len(answers)) logits of each answer's *first* token at the answer position (Q-Align)."""
    seqs = model_answer_sequences(model, instruction, answers)
    first = torch.tensor([s[0] for s in seqs], device=pixel_values.device)
    return _answer_position_logits(model, pixel_values, instruction)[:, first]


def generate_and_parse(model, pixel_values: torch.Tensor, instruction: str,
                       max_new_tokens: int = 4) -> list[int | None]:
    """Greedy-decode the answer and parse the first integer in 0..10 (None when there is none)."""
    parsed = []
    for text in generate_answers(model, pixel_values, instruction, max_new_tokens):
        m = _NUMBER.search(text)
        value = int(m.group()) if m else None
        parsed.append(value if value is not None and 0 <= value <= 10 else None)
    return parsed
