"""The Scorer: exact score distributions with one vision pass and one shared prefix (docs/method.md,
"Answer scoring from logits").

Per batch of images (all of one size after ``image_transform``, so no padding is needed):

1. one vision pass: ``model.encode_images`` -> (B, N_img, D);
2. one prefix pass: ``BOS "[INST] <Img>" + image`` into a transformers ``DynamicCache``;
3. one packed pass against that cache: the suffix of every scored prompt plus its candidate-trie
   tokens, packed into R rows per image (:mod:`.packing`), reading the logits only where they
   are needed (``logits_to_keep``);
4. whole-sequence log-probabilities of the 11 answers per prompt (:mod:`.candidates`), softmax
   over them (``confidence.score_distribution``), C_L = sigmoid(logit of "clear") after the
   lane-clarity prompt (``confidence.lane_clarity``), then the row (:mod:`.rows`).

Steps 1-3 and the read logits are :meth:`Scorer.answer_logits` (an :class:`AnswerLogits`); the
deployed scorer and training's held-out evaluation (:mod:`cleanmap_train.train.evaluation`, which
builds the Scorer with ``place=False`` over the model it trains) both turn those into
probabilities with :meth:`AnswerLogits.distributions`, so they read the same numbers.

``Scorer.from_pretrained(dir)`` opens an MLLM directory and returns a :class:`Scorer`;
:func:`cleanmap_train.scoring.load_scorer` opens any registered model type (:mod:`.loaders`).
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from transformers import DynamicCache

from .. import confidence as conf
from ..config import ConfigError
from ..factors import FACTORS, LANE_CLARITY_PROMPT
from .base import BaseScorer
from .candidates import CandidateTree, answer_sequences, lane_clarity_token, lane_unclarity_token
from .model_dir import CONFIG_NAME, MLLM_MODEL_TYPE, open_mllm, read_model_config
from .packing import LANE_CLARITY_TASK, PackedPrompts, PromptBlock, choose_rows
from .rows import score_rows
from .settings import ScoringConfig

#: Attention backends that take the custom 4D (tree) mask of the packed pass.
MASKED_ATTENTION = ("sdpa", "eager")


def _cache_kwarg(llm) -> str:
    """The keyword the causal LM takes its KV cache by (``cache`` in transformers 5, else the old name)."""
    return "cache" if "cache" in inspect.signature(llm.forward).parameters else "past_key_values"


@dataclass(frozen=True)
class AnswerLogits:
    """What the packed pass reads for a batch of B images (docs/method.md, "Answer scoring from logits").

    Attributes:
        seq_log_probs: factor key -> (B, 11) float32 log P(answer = i), each answer scored up to
            its distinguishing token (:mod:`.candidates`), on the prompt's own scale.
        clear: (B,) float32 logit of the first token of "clear" after the lane-clarity prompt.
        unclear: (B,) float32 logit of the first token of "unclear" there.
    """

    seq_log_probs: dict[str, torch.Tensor]
    clear: torch.Tensor
    unclear: torch.Tensor

    @classmethod
    def read(cls, packed: PackedPrompts, logits: torch.Tensor) -> AnswerLogits:
        """Read the answers out of the packed pass's (B, R, K, V) logits (any model family).

        The lane-clarity block (no candidate trie) gives the "clear"/"unclear" logits at its
        suffix end; every other block its candidates' whole-sequence log-probabilities.
        """
        logits = logits.float()
        log_probs = torch.log_softmax(logits, dim=-1)
        seq_lp, clear, unclear = {}, None, None
        for block, (row, reads) in zip(packed.blocks, packed.block_reads, strict=True):
            reads = reads.to(logits.device)
            if block.tree is None:
                clear = logits[:, row, reads[0], block.clear_token]
                unclear = logits[:, row, reads[0], block.unclear_token]
            else:
                seq_lp[block.task] = block.tree.sequence_log_probs(log_probs[:, row, reads])
        return cls(seq_lp, clear, unclear)

    def clarity_logit(self, route: str) -> torch.Tensor:
        """The logit C_L is the sigmoid of: ``raw`` (the paper's, logit of "clear") or ``log_odds``
        (logit("clear") - logit("unclear")); see ``ScoringConfig.lane_clarity_logit``."""
        if route == "raw":
            return self.clear
        if route == "log_odds":
            return self.clear - self.unclear
        raise ValueError(f"unknown lane_clarity_logit {route!r}; expected 'raw' or 'log_odds'")

    def distributions(self, route: str) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """``({factor key: (B, 11) P(answer = i)}, (B,) C_L)`` as float64 numpy arrays:
        ``confidence.score_distribution`` of each prompt's answers, ``confidence.lane_clarity``
        of :meth:`clarity_logit`."""
        probs = {k: conf.score_distribution(v.double()).cpu().numpy() for k, v in self.seq_log_probs.items()}
        return probs, conf.lane_clarity(self.clarity_logit(route).double()).cpu().numpy()


def prompt_blocks(model, factor_keys: Sequence[str]) -> tuple[list[int], list[PromptBlock]]:
    """(prefix ids, blocks) for the factor prompts and the lane-clarity prompt, via the model's template.

    Every answer's ids are ``sequence(prompt, answer) - sequence(prompt)`` as the model's own
    :class:`PromptTokenizer` builds training sequences, so scoring reads exactly the labels the
    model was trained on.
    """
    pt = model.prompt_tokenizer
    eos = model.tokenizer.eos_token_id
    prefix, blocks = None, []
    tasks = [(k, FACTORS[k].prompt) for k in factor_keys] + [(LANE_CLARITY_TASK, LANE_CLARITY_PROMPT)]
    for task, instruction in tasks:
        tokens = pt.prompt_tokens(instruction)
        if prefix is None:
            prefix = list(tokens.prefix)
        elif list(tokens.prefix) != prefix:
            raise ValueError(f"prompt {task!r}: the text before the image differs between prompts; "
                             "the template must put {instruction} after the image")

        def encode(answer, _q=instruction):
            return pt.sequence(_q, answer)[0]

        if task == LANE_CLARITY_TASK:
            blocks.append(PromptBlock(task, tuple(tokens.suffix), clear_token=lane_clarity_token(encode),
                                      unclear_token=lane_unclarity_token(encode)))
        else:
            tree = CandidateTree.build(answer_sequences(encode, eos))
            blocks.append(PromptBlock(task, tuple(tokens.suffix), tree=tree))
    return prefix, blocks


class Scorer(BaseScorer):
    """Scores road images with a :class:`~cleanmap_train.model.CleanMapModel` (docs/method.md,
    "Answer scoring from logits" to "GCS and DPCS").

    Args:
        model: the MLLM (``tokenizer``, ``prompt_tokenizer``, ``encode_images``, ``llm``,
            ``pixel_values``).
        config: the :class:`ScoringConfig` (default: the paper's settings).
        device: overrides ``config.device``.
        place: False leaves the model's device, dtypes and mode alone (see :class:`BaseScorer`).
    """

    def __init__(self, model, config: ScoringConfig | None = None, device: str | torch.device | None = None,
                 *, place: bool = True):
        super().__init__(model, config, device, place=place)
        model = self.model
        impl = getattr(model.base_llm.config, "_attn_implementation", "eager")
        if impl not in MASKED_ATTENTION:
            raise ValueError(f"attention backend {impl!r} cannot take the packed prompts' 4D mask; "
                             f"load the LLM with attn_implementation in {MASKED_ATTENTION}")
        self.prefix_ids, blocks = prompt_blocks(model, self.config.factor_keys)
        rows = self.config.prompt_rows or self._auto_rows(blocks)
        self.packed = PackedPrompts.build(blocks, rows=min(rows, len(blocks)),
                                          pad_id=model.tokenizer.pad_token_id or 0)
        self._cache_kw = _cache_kwarg(model.base_llm)
        self._embed = model.llm.get_input_embeddings()

    def _auto_rows(self, blocks) -> int:
        cfg = self.model.base_llm.config
        hidden = cfg.hidden_size
        prefix_len = len(self.prefix_ids) + int(getattr(self.model, "num_image_tokens", 0))
        return choose_rows(blocks, prefix_len, hidden, getattr(cfg, "intermediate_size", None) or 4 * hidden)

    @classmethod
    def from_pretrained(cls, directory: str | Path, config: ScoringConfig | None = None,
                        device: str | torch.device | None = None) -> Scorer:
        """Open an MLLM directory (``model_type: cleanmap_mllm``); ``config`` defaults to its
        ``scoring_config.json``. Any other model type is a ``ConfigError`` pointing to
        :func:`cleanmap_train.scoring.load_scorer`, which opens every registered type."""
        d = Path(directory)
        model_type = read_model_config(d)["model_type"]
        if model_type != MLLM_MODEL_TYPE:
            raise ConfigError(f"{d / CONFIG_NAME}: model_type {model_type!r} is not an MLLM ({MLLM_MODEL_TYPE!r}), "
                              f"so Scorer cannot open it; open any registered model type with "
                              f"cleanmap_train.scoring.load_scorer({str(d)!r})")
        return cls(open_mllm(d), config or ScoringConfig.for_directory(d), device=device)

    # ------------------------------------------------------------------ passes
    @property
    def compute_dtype(self) -> torch.dtype:
        return self._embed.weight.dtype

    def vision_pass(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) -> image embeddings (B, N_img, D) in the LLM's dtype."""
        return self.model.encode_images(pixel_values.to(self.device)).to(self.compute_dtype)

    def prefix_pass(self, image_embeds: torch.Tensor) -> DynamicCache:
        """Run ``BOS "[INST] <Img>" + image`` once; returns its KV cache (B rows)."""
        b = image_embeds.shape[0]
        ids = torch.tensor(self.prefix_ids, device=self.device)
        x = torch.cat([self._embed(ids)[None].expand(b, -1, -1), image_embeds], dim=1)
        cache = DynamicCache()
        pos = torch.arange(x.shape[1], device=self.device)[None].expand(b, -1)
        self.model.llm(inputs_embeds=x, position_ids=pos, use_cache=True, logits_to_keep=1,
                       **{self._cache_kw: cache})
        return cache

    def packed_pass(self, cache: DynamicCache, batch: int, packed: PackedPrompts | None = None) -> torch.Tensor:
        """All prompts' suffix + candidate tokens against ``cache`` (repeated per row, in place);
        returns the read logits (B, R, K, V). ``packed`` defaults to the scorer's own prompts
        (other closed-answer questions: :mod:`.questions`)."""
        prefix_len = cache.get_seq_length()
        p = self.packed if packed is None else packed
        if p.rows > 1:
            cache.batch_repeat_interleave(p.rows)
        out = self.model.llm(
            inputs_embeds=self._embed(p.batch_ids(batch, self.device)),
            attention_mask=p.attention_mask(prefix_len, batch, self.compute_dtype, self.device),
            position_ids=p.position_ids(prefix_len, batch, self.device),
            use_cache=True, logits_to_keep=p.read_index.to(self.device), **{self._cache_kw: cache})
        return out.logits.view(batch, p.rows, *out.logits.shape[1:])

    def answer_logits(self, pixel_values: torch.Tensor | None = None,
                      vision_tokens: torch.Tensor | None = None) -> AnswerLogits:
        """The three passes and the logits read from them, for a (B, 3, S, S) batch, or for the
        tower's tokens of one (B, N, C) (a feature cache's: step 1 without the tower).

        Runs in the caller's grad mode: the scorer's own methods call it under
        ``torch.inference_mode``, training's evaluation under ``torch.no_grad`` (the same numbers;
        inference tensors must not reach a model that trains on).
        """
        if (pixel_values is None) == (vision_tokens is None):
            raise ValueError("give exactly one of pixel_values and vision_tokens")
        if vision_tokens is None:
            image_embeds = self.vision_pass(pixel_values)
        else:
            image_embeds = self.model.encode_tokens(vision_tokens.to(self.device)).to(self.compute_dtype)
        b = image_embeds.shape[0]
        return AnswerLogits.read(self.packed, self.packed_pass(self.prefix_pass(image_embeds), b))

    def question_scorer(self, questions):
        """Closed-answer ``questions`` (``task``, ``prompt``, ``answers``) read from this model's
        logits: a :class:`~.questions.QuestionScorer` sharing its vision and prefix passes."""
        from .questions import QuestionScorer

        return QuestionScorer(self, questions)

    @torch.inference_mode()
    def answer_log_probs(self, pixel_values: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Whole-sequence log P(answer) per prompt and the "clear" logit.

        Returns ``({factor key: (B, 11) float32}, (B,) float32 logit of "clear")``. With
        ``lane_clarity_logit="log_odds"`` the second item is logit("clear") - logit("unclear").
        """
        out = self.answer_logits(pixel_values)
        return out.seq_log_probs, out.clarity_logit(self.config.lane_clarity_logit)

    @torch.inference_mode()
    def distributions(self, pixel_values: torch.Tensor) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """``({factor key: (B, 11) P(answer = i)}, (B,) C_L)`` as float64 numpy arrays."""
        return self.answer_logits(pixel_values).distributions(self.config.lane_clarity_logit)

    @torch.inference_mode()
    def score_tokens(self, vision_tokens: torch.Tensor) -> list[dict]:
        """Rows (without ``id``) for the tower tokens (B, N, C) of B images, in batches of
        ``config.batch_size``: the rows of those images without running the tower again."""
        rows = []
        for start in range(0, vision_tokens.shape[0], self.config.batch_size):
            out = self.answer_logits(vision_tokens=vision_tokens[start:start + self.config.batch_size])
            probs, c_l = out.distributions(self.config.lane_clarity_logit)
            rows.extend(score_rows(probs, c_l, self.config))
        return rows
