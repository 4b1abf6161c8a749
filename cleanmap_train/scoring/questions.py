"""Closed-answer questions read from the logits, as the factor prompts are (docs/method.md,
"Lane pretraining" and "Answer scoring from logits").

A question (any object with ``task``, ``prompt`` and ``answers``, e.g. the lane questions of
:mod:`cleanmap_train.data.lane_questions`) is scored like a factor prompt: every candidate answer
is its token sequence (answer + EOS) under the model's own template, scored up to its
distinguishing token (:class:`~.candidates.CandidateTree`), and the candidates' probabilities
are the softmax of those sequence log-probabilities. The image goes through the
:class:`~.scorer.Scorer`'s vision and prefix passes once; all questions then run in one packed,
tree-masked pass of their own (:class:`~.packing.PackedPrompts`). The model's answer is the most
probable candidate, so accuracy is exact.

Any scorer whose model reads text answers questions through its own ``question_scorer(questions)``
(the MLLM's :class:`QuestionScorer` here; the ``hf_vlm`` scorer's
:class:`~.hf_vlm_scorer.HFVLMQuestionScorer`), found by :func:`question_scorer` on a scorer that
:func:`~.loaders.load_scorer` opened. A scorer without a text head (the distilled students, which
predict the factors' distributions directly) has none: :class:`NoTextHeadError`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from .candidates import CandidateTree, answer_sequences
from .packing import PackedPrompts, PromptBlock


class NoTextHeadError(ValueError):
    """A scorer whose model has no text head (no logits over answer tokens) was asked questions."""


@dataclass(frozen=True)
class QuestionAnswers:
    """What the model answers for a batch of B images: per task, P(candidate) (B, n_answers) in
    the question's answer order, and the most probable answer per image."""

    probs: dict[str, np.ndarray]
    answers: dict[str, list[str]]

    @classmethod
    def from_log_probs(cls, questions: Sequence, log_probs: dict[str, torch.Tensor]) -> QuestionAnswers:
        """Per task, softmax over the candidates of the (B, n_answers) sequence log-probabilities."""
        probs = {t: torch.softmax(v.double(), dim=-1).cpu().numpy() for t, v in log_probs.items()}
        answers = {q.task: [q.answers[i] for i in probs[q.task].argmax(axis=1)] for q in questions}
        return cls(probs, answers)


def question_scorer(scorer, questions: Sequence):
    """The closed-answer question scorer of ``scorer`` (any scorer :func:`~.loaders.load_scorer`
    opens): its ``question_scorer(questions)``, an object with ``scorer`` and
    ``answer_pixel_values(pixel_values) -> QuestionAnswers`` that :func:`answer_dataset` takes.

    Raises:
        NoTextHeadError: the scorer has none (its model outputs score distributions, not the
            logits of an answer's tokens).
    """
    make = getattr(scorer, "question_scorer", None)
    if make is None:
        raise NoTextHeadError(f"{type(scorer).__name__} has no text head: its model outputs the factors' score "
                              "distributions, not the logits of an answer's tokens, so it cannot answer questions")
    return make(questions)


class QuestionScorer:
    """Scores closed-answer ``questions`` with ``scorer``'s model (its vision and prefix passes;
    ``scorer`` is a :class:`~.scorer.Scorer`).

    Raises ``ValueError`` naming the question when an answer has no clean token continuation or
    two answers share one token sequence.
    """

    def __init__(self, scorer, questions: Sequence):
        if not questions:
            raise ValueError("no questions to score")
        self.scorer = scorer
        self.questions = tuple(questions)
        model = scorer.model
        pt, eos = model.prompt_tokenizer, model.tokenizer.eos_token_id
        blocks = []
        for q in self.questions:
            tokens = pt.prompt_tokens(q.prompt)
            if list(tokens.prefix) != list(scorer.prefix_ids):
                raise ValueError(f"question {q.task!r}: the text before the image differs from the factor prompts'")

            def encode(answer, _q=q.prompt):
                return pt.sequence(_q, answer)[0]

            try:
                tree = CandidateTree.build(answer_sequences(encode, eos, tuple(q.answers)))
            except ValueError as e:
                raise ValueError(f"question {q.task!r}: {e}") from None
            blocks.append(PromptBlock(q.task, tuple(tokens.suffix), tree=tree))
        self.packed = PackedPrompts.build(blocks, rows=1, pad_id=model.tokenizer.pad_token_id or 0)

    def log_probs(self, pixel_values: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per task, (B, n_answers) float32 log P(answer) (unnormalised over the candidates), in the
        caller's grad mode."""
        s = self.scorer
        embeds = s.vision_pass(pixel_values)
        b = embeds.shape[0]
        logits = s.packed_pass(s.prefix_pass(embeds), b, self.packed).float()
        log_probs = torch.log_softmax(logits, dim=-1)
        out = {}
        for block, (row, reads) in zip(self.packed.blocks, self.packed.block_reads, strict=True):
            out[block.task] = block.tree.sequence_log_probs(log_probs[:, row, reads.to(s.device)])
        return out

    @torch.inference_mode()
    def answer_pixel_values(self, pixel_values: torch.Tensor) -> QuestionAnswers:
        """The model's answers for a (B, 3, S, S) batch (the scorer's image transform applied)."""
        return QuestionAnswers.from_log_probs(self.questions, self.log_probs(self.scorer.placed(pixel_values)))


def answer_dataset(questions, dataset, batch_size: int = 8, rows: Sequence[int] | None = None, *,
                   allow_absolute: bool = False) -> dict[str, dict[str, str]]:
    """image id -> task -> the model's answer, for the rows ``rows`` (default all) of a
    ``datasets.Dataset`` with ``id`` and ``image``; ``questions`` is a question scorer
    (:func:`question_scorer`). The images are read under the saved-dataset path rule
    (:class:`~cleanmap_train.data.images.DatasetImages`: a bare path from inside the dataset's
    folder, an absolute one only with ``allow_absolute``). An image that does not decode or is
    refused is an ``ImageDecodeError`` naming its row and id."""
    from ..data.images import DatasetImages

    idx = list(range(len(dataset))) if rows is None else list(rows)
    images = DatasetImages(dataset, "dataset", allow_absolute=allow_absolute)
    ids = dataset.select_columns(["id"])["id"]
    out: dict[str, dict[str, str]] = {}
    for start in range(0, len(idx), batch_size):
        rows_here = idx[start:start + batch_size]
        pics = [images.load(i, f"row {i} (id {ids[i]!r})") for i in rows_here]
        pv = torch.stack([questions.scorer.image_transform(p) for p in pics])
        got = questions.answer_pixel_values(pv)
        for k, i in enumerate(rows_here):
            out[ids[i]] = {t: got.answers[t][k] for t in got.answers}
    return out
