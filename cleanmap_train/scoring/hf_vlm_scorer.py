"""The scorer of ``hf_vlm`` models: exact whole-answer scoring with the image and the shared prompt
prefix computed once per image (docs/method.md, "Answer scoring from logits").

The same scoring as the MiniGPT-v2 assembly's :class:`~cleanmap_train.scoring.Scorer`: every
answer "0" .. "10" is scored as its whole token sequence up to its distinguishing token (its
tokens, then the family's end-of-answer token: :mod:`.candidates`), softmaxed into P(S = i);
C_L is the sigmoid of the logit of the first token of "clear" after the lane-clarity prompt
(or its log-odds against "unclear"); the rows come from :func:`.rows.score_rows`.

Every image is squashed to one size, so every prompt's ids are the same for every image
(:class:`~cleanmap_train.model.hf_vlm.VLMPrompts`). Two layouts:

* **causal prompt** (Qwen2-VL, Idefics3 / SmolVLM, LLaVA): the image sits at the start of the
  user turn, so the longest common prefix of the twelve prompts' ids (the chat template's opening,
  the image tokens, and any shared first words) is the same for every prompt. One forward of that
  prefix with the pixels (the vision tower runs once per image) fills a ``DynamicCache``; one packed
  pass then feeds every prompt's remaining tokens and its candidate trie (:mod:`.packing`, a 4D tree
  mask). The scorer checks that every image token lies in the shared prefix. Positions continue from
  the prefix length; for Qwen2-VL's M-RoPE the text after the image sits at its index plus the
  sequence's ``rope_delta`` (from the model's own ``get_rope_index``) on all three axes.
* **prefix-LM prompt** (PaliGemma): image and prompt attend to each other in both directions, so a
  prompt's keys depend on all of it and no prefix can be shared across prompts. The vision tower
  runs once per image (its features are passed to each prompt's pass as ``mm_encoder_outputs``),
  then one pass per prompt over image + prompt fills its cache and a second feeds the candidate trie.

Both equal a plain forward of each (prompt, answer) to float rounding
(``tests/scoring/test_hf_vlm_scorer.py``: 1e-5 on every tested family).

Closed-answer questions (the lane questions, docs/method.md "Lane pretraining") are scored the
same way by :class:`HFVLMQuestionScorer` (``HFVLMScorer.question_scorer``): each candidate answer
is its whole token sequence, through the same prefix and packed passes (or per-prompt passes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from transformers import DynamicCache

from ..factors import FACTORS, LANE_CLARITY_PROMPT
from .base import BaseScorer
from .candidates import CandidateTree, answer_sequences, lane_clarity_token, lane_unclarity_token
from .packing import LANE_CLARITY_TASK, PackedPrompts, PromptBlock, choose_rows
from .questions import QuestionAnswers
from .scorer import MASKED_ATTENTION, AnswerLogits, _cache_kwarg
from .settings import ScoringConfig


def common_prefix(sequences: list[list[int]]) -> list[int]:
    """The longest list of ids every sequence starts with."""
    first = sequences[0]
    n = min(len(s) for s in sequences)
    k = next((i for i in range(n) if any(s[i] != first[i] for s in sequences)), n)
    return list(first[:k])


def tree_pass_inputs(tree: CandidateTree, prefix_len: int, batch: int, dtype: torch.dtype,
                     device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(ids (B, N), additive 4D mask (B, 1, N, prefix_len + N), positions (B, N) minus the offset)
    of one candidate trie fed after a cached prompt: node j sees the whole prompt and its own path."""
    n = tree.n_nodes
    allowed = torch.zeros(n, prefix_len + n, dtype=torch.bool)
    allowed[:, :prefix_len] = True
    for j in range(n):
        allowed[j, [prefix_len + a for a in tree.ancestors(j)]] = True
    mask = torch.zeros(allowed.shape, dtype=dtype).masked_fill_(~allowed, torch.finfo(dtype).min)
    ids = torch.tensor(tree.node_tokens, dtype=torch.long)
    pos = prefix_len - 1 + torch.tensor(tree.node_depth, dtype=torch.long)
    return (ids.to(device)[None].expand(batch, -1), mask.to(device)[None, None].expand(batch, -1, -1, -1),
            pos.to(device)[None].expand(batch, -1))


class HFVLMScorer(BaseScorer):
    """Scores road images with an :class:`~cleanmap_train.model.hf_vlm.HFVLMModel`.

    Args:
        model: the model (``prompts``, ``vlm``, ``hf_model``, ``family``, ``model_inputs``).
        config: the :class:`ScoringConfig` (default: the paper's settings).
        device: overrides ``config.device``.
        place: False leaves the model's device, dtypes and mode alone (training's held-out evaluation).
    """

    def __init__(self, model, config: ScoringConfig | None = None, device: str | torch.device | None = None,
                 *, place: bool = True):
        super().__init__(model, config, device, place=place)
        model = self.model
        hf = model.hf_model
        impl = getattr(hf.config.get_text_config(), "_attn_implementation", None) or hf.config._attn_implementation
        if impl not in MASKED_ATTENTION:
            raise ValueError(f"attention backend {impl!r} cannot take the packed prompts' 4D mask; "
                             f"use model.attn_implementation in {MASKED_ATTENTION}")
        self.family = model.family
        self._cache_kw = _cache_kwarg(hf)
        prompts = model.prompts
        tasks = [(k, FACTORS[k].prompt) for k in self.config.factor_keys] + [(LANE_CLARITY_TASK, LANE_CLARITY_PROMPT)]
        ids = {task: prompts.prompt_ids(q) for task, q in tasks}
        self.prompt_ids = ids
        self.trees, self.clarity = {}, None
        for task, q in tasks:
            def encode(answer, _q=q):
                return prompts.encode(_q) if answer is None else prompts.encode(_q, answer)

            if task == LANE_CLARITY_TASK:
                self.clarity = (lane_clarity_token(encode), lane_unclarity_token(encode))
            else:
                self.trees[task] = CandidateTree.build(answer_sequences(encode, prompts.end_id))
        self.tasks = [t for t, _ in tasks]
        self.packed = None
        if not self.family.prefix_lm:
            self.prefix_ids = common_prefix(list(ids.values()))
            for task, seq in ids.items():
                if model.image_token_id in seq[len(self.prefix_ids):]:
                    raise ValueError(f"prompt {task!r}: image tokens after the prompts' shared prefix; "
                                     "the image must open the user turn")
            blocks = [PromptBlock(t, tuple(ids[t][len(self.prefix_ids):]), tree=self.trees.get(t),
                                  clear_token=self.clarity[0] if t == LANE_CLARITY_TASK else None,
                                  unclear_token=self.clarity[1] if t == LANE_CLARITY_TASK else None)
                      for t in self.tasks]
            text = hf.config.get_text_config()
            rows = self.config.prompt_rows or choose_rows(blocks, len(self.prefix_ids), text.hidden_size,
                                                          getattr(text, "intermediate_size", None) or 4 * text.hidden_size)
            self.packed = PackedPrompts.build(blocks, rows=min(rows, len(blocks)), pad_id=prompts.pad_id)
            self._rope_delta = self._text_rope_delta() if self.family.mrope else None

    @classmethod
    def from_pretrained(cls, directory: str | Path, config: ScoringConfig | None = None, device=None) -> HFVLMScorer:
        """Open an ``hf_vlm`` directory; the scorer loader of ``model_type: cleanmap_hf_vlm``."""
        from ..model.hf_vlm import HFVLMModel

        return cls(HFVLMModel.from_pretrained(directory), config or ScoringConfig.for_directory(directory),
                   device=device)

    # ------------------------------------------------------------------ helpers
    @property
    def compute_dtype(self) -> torch.dtype:
        return self.model.hf_model.get_input_embeddings().weight.dtype

    def _pixels(self, pixel_values: torch.Tensor) -> torch.Tensor:
        return pixel_values.to(self.device, self.compute_dtype)

    def _text_rope_delta(self) -> int:
        """M-RoPE: position of a text token after the image minus its index (the model's own
        ``get_rope_index`` on the shared prefix with a blank image; the same for every image)."""
        model = self.model
        ids = torch.tensor(self.prefix_ids)[None]
        extras = model.image_extras  # the constant image inputs (grid sizes) of one image
        _, delta = model.hf_model.model.get_rope_index(
            ids, mm_token_type_ids=(ids == model.image_token_id).int(), attention_mask=torch.ones_like(ids),
            **{k: v.cpu() for k, v in extras.items()})
        return int(delta.reshape(-1)[0])

    def _positions(self, logical: torch.Tensor) -> torch.Tensor:
        """Logical (0-based) positions (B, L) -> the model's position ids."""
        pos = logical + self.family.position_offset
        if self.family.mrope:
            return (pos + self._rope_delta)[None].expand(3, -1, -1)
        return pos

    def question_scorer(self, questions) -> HFVLMQuestionScorer:
        """Closed-answer ``questions`` (``task``, ``prompt``, ``answers``) read from this model's logits."""
        return HFVLMQuestionScorer(self, questions)

    # ------------------------------------------------------------------ passes
    def prefix_pass(self, pixel_values: torch.Tensor, prefix_ids: list[int] | None = None) -> DynamicCache:
        """The shared prefix (default the factor prompts'; it holds the image) with the image
        (vision tower included) into a KV cache (B rows)."""
        b = pixel_values.shape[0]
        prefix = self.prefix_ids if prefix_ids is None else prefix_ids
        ids = torch.tensor(prefix, device=self.device)[None].expand(b, -1)
        cache = DynamicCache()
        self.model.vlm(**self.model.model_inputs(ids, self._pixels(pixel_values), attention_mask=torch.ones_like(ids)),
                       use_cache=True, logits_to_keep=1, **{self._cache_kw: cache})
        return cache

    def packed_pass(self, cache: DynamicCache, batch: int, packed: PackedPrompts | None = None) -> torch.Tensor:
        """Every prompt's remaining tokens and candidate trie against ``cache``; (B, R, K, V) logits.
        ``packed`` defaults to the factor prompts (questions: :class:`HFVLMQuestionScorer`)."""
        p = self.packed if packed is None else packed
        prefix_len = cache.get_seq_length()
        if p.rows > 1:
            cache.batch_repeat_interleave(p.rows)
        out = self.model.vlm(
            input_ids=p.batch_ids(batch, self.device),
            attention_mask=p.attention_mask(prefix_len, batch, self.compute_dtype, self.device),
            position_ids=self._positions(p.position_ids(prefix_len, batch, self.device)),
            use_cache=True, logits_to_keep=p.read_index.to(self.device), **{self._cache_kw: cache})
        return out.logits.view(batch, p.rows, *out.logits.shape[1:])

    def _shared_answer_logits(self, pixel_values: torch.Tensor) -> AnswerLogits:
        b = pixel_values.shape[0]
        return AnswerLogits.read(self.packed, self.packed_pass(self.prefix_pass(pixel_values), b))

    def prompt_passes(self, pixel_values: torch.Tensor, prompt_ids: dict[str, list[int]],
                      trees: dict[str, CandidateTree]) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """Prefix-LM families: the vision tower once, then per prompt one bidirectional pass over
        image + prompt into a cache and, for a prompt with a candidate trie in ``trees``, one pass
        of it. Returns ``({task: (B, n_answers) log P(answer)}, {task without a trie: (B, V)
        logits at its answer position})``."""
        model, b = self.model, pixel_values.shape[0]
        image = model.hf_model.model.get_image_features(**model.pixel_inputs(self._pixels(pixel_values)))
        seq_lp, first_logits = {}, {}
        for task, prompt in prompt_ids.items():
            ids = torch.tensor(prompt, device=self.device)[None].expand(b, -1)
            cache = DynamicCache()
            out = model.vlm(input_ids=ids, attention_mask=torch.ones_like(ids), token_type_ids=torch.zeros_like(ids),
                            mm_encoder_outputs={"image": image}, use_cache=True, logits_to_keep=1,
                            **{self._cache_kw: cache})
            first = out.logits[:, -1].float()  # (B, V) at the answer position
            tree = trees.get(task)
            if tree is None:
                first_logits[task] = first
                continue
            read = first[:, None]  # (B, 1 + n_nodes, V): the answer position, then the trie's inner nodes
            if tree.n_nodes:  # none when every candidate differs at its first token (yes / no)
                node_ids, mask, pos = tree_pass_inputs(tree, ids.shape[1], b, self.compute_dtype, self.device)
                nodes = model.vlm(input_ids=node_ids, attention_mask=mask, position_ids=self._positions(pos),
                                  use_cache=True, **{self._cache_kw: cache}).logits.float()
                read = torch.cat([read, nodes], dim=1)
            log_probs = torch.log_softmax(read, dim=-1)
            seq_lp[task] = tree.sequence_log_probs(log_probs)
        return seq_lp, first_logits

    def _per_prompt_answer_logits(self, pixel_values: torch.Tensor) -> AnswerLogits:
        seq_lp, first = self.prompt_passes(pixel_values, self.prompt_ids, self.trees)
        clarity = first[LANE_CLARITY_TASK]
        return AnswerLogits(seq_lp, clarity[:, self.clarity[0]], clarity[:, self.clarity[1]])

    def answer_logits(self, pixel_values: torch.Tensor) -> AnswerLogits:
        """Per-prompt answer log-probs and the "clear" / "unclear" logits of a batch of
        :attr:`image_transform` outputs, in the caller's grad mode."""
        if self.family.prefix_lm:
            return self._per_prompt_answer_logits(pixel_values)
        return self._shared_answer_logits(pixel_values)

    @torch.inference_mode()
    def distributions(self, pixel_values: torch.Tensor) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """``({factor key: (B, 11) P(answer = i)}, (B,) C_L)`` as float64 numpy arrays."""
        return self.answer_logits(pixel_values).distributions(self.config.lane_clarity_logit)


class HFVLMQuestionScorer:
    """Scores closed-answer ``questions`` (``task``, ``prompt``, ``answers``) with an
    :class:`HFVLMScorer`'s model, as it scores the factor prompts: every answer is its whole token
    sequence (answer + end token) under the family's chat template, the candidates' probabilities
    the softmax of those sequence log-probabilities.

    Causal families: the longest prefix the questions share with the factor prompts (chat opening
    and image) runs once per image, then one packed pass of every question's remaining tokens and
    candidate trie. Prefix-LM families: one pass per question (:meth:`HFVLMScorer.prompt_passes`).

    Raises ``ValueError`` naming the question when an answer has no clean token continuation, two
    answers share one token sequence, or a question's image tokens do not lie in the shared prefix.
    """

    def __init__(self, scorer: HFVLMScorer, questions):
        if not questions:
            raise ValueError("no questions to score")
        self.scorer, self.questions = scorer, tuple(questions)
        prompts = scorer.model.prompts
        self.prompt_ids = {q.task: prompts.prompt_ids(q.prompt) for q in self.questions}
        self.trees = {}
        for q in self.questions:
            def encode(answer, _q=q.prompt):
                return prompts.encode(_q) if answer is None else prompts.encode(_q, answer)

            try:
                self.trees[q.task] = CandidateTree.build(answer_sequences(encode, prompts.end_id, tuple(q.answers)))
            except ValueError as e:
                raise ValueError(f"question {q.task!r}: {e}") from None
        self.prefix_ids, self.packed = None, None
        if not scorer.family.prefix_lm:
            self.prefix_ids = common_prefix([scorer.prefix_ids, *self.prompt_ids.values()])
            n = len(self.prefix_ids)
            for task, seq in self.prompt_ids.items():
                if len(seq) <= n or scorer.model.image_token_id in seq[n:]:
                    raise ValueError(f"question {task!r}: its image tokens must lie in the prompts' shared prefix, "
                                     "with its own text after them")
            blocks = [PromptBlock(t, tuple(seq[n:]), tree=self.trees[t]) for t, seq in self.prompt_ids.items()]
            self.packed = PackedPrompts.build(blocks, rows=min(scorer.packed.rows, len(blocks)), pad_id=prompts.pad_id)

    def log_probs(self, pixel_values: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per task, (B, n_answers) float32 log P(answer) (unnormalised over the candidates), in the
        caller's grad mode, for a batch of :attr:`HFVLMScorer.image_transform` outputs."""
        s = self.scorer
        if s.family.prefix_lm:
            return s.prompt_passes(pixel_values, self.prompt_ids, self.trees)[0]
        b = pixel_values.shape[0]
        logits = s.packed_pass(s.prefix_pass(pixel_values, self.prefix_ids), b, self.packed)
        return AnswerLogits.read(self.packed, logits).seq_log_probs

    @torch.inference_mode()
    def answer_pixel_values(self, pixel_values: torch.Tensor) -> QuestionAnswers:
        """The model's answers for a batch of :attr:`HFVLMScorer.image_transform` outputs."""
        return QuestionAnswers.from_log_probs(self.questions, self.log_probs(self.scorer.placed(pixel_values)))
