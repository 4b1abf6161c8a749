"""The prompt template, the tokenizers and batch tokenisation (CleanMAP's prompts in MiniGPT-v2's form).

MiniGPT-v2's LLaMA-2 chat form: ``[INST] <Img><ImageHere></Img> {instruction} [/INST]``, with a
task identifier before the instruction in the paper architecture (``[vqa] {instruction}``); the
image embeddings replace ``<ImageHere>``, the answer follows and ends with EOS (MiniGPT-v2's
``end_sym`` ``"</s>"``). One sequence is

    BOS | prefix "[INST] <Img>" | N image slots | suffix "</Img> {instruction} [/INST]" | answer | EOS

Each piece is tokenised on its own without special tokens and BOS is added once by hand, so the
sequence holds exactly one BOS (the upstream demo added two), as MiniGPT-v2's training builds it.
Labels are -100 everywhere except the answer tokens and the EOS. Training pads on the right,
batched inference on the left.

The tiny tokenizer is a byte-level BPE trained with the ``tokenizers`` library on the task
prompts and answer words, deterministically and without any download. Like LLaMA's it splits
digits one per token, so the answer "10" is the two tokens "1", "0".
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from transformers import AutoTokenizer, PreTrainedTokenizerBase, PreTrainedTokenizerFast

from .configs import TemplateConfig
from .tiny_bpe import answer_words, task_prompts, train_byte_level_bpe

IGNORE_INDEX = -100
TINY_RESERVED_TOKENS = ("<unk>", "<s>", "</s>", "<pad>")  # ids 0..3, LLaMA's order for unk/bos/eos

# Words of scene descriptions (the description task's answers) so that the tiny vocabulary has
# whole-word pieces for them; any other text still encodes through the byte-level fallback.
_DESCRIPTION_WORDS = (
    "The image shows a road with lane lines that are clearly visible partly faintly barely not at all. "
    "There is are vehicles a vehicle cars car truck obstacles covering blocking the lanes markings. "
    "Weather conditions clear sunny day daytime night nighttime dark darkness dusk rain rainy snow snowy "
    "fog foggy haze sand sandstorm glare strong sunshine shadows street lights blur blurry motion sharp "
    "worn faded paint degraded lane line lines road surface sky low light overall clarity good moderate poor "
    "heavy light slight dense mild severe no some many few left right center ahead and with of in on by due to"
)


def prompt_segments(template: TemplateConfig, instruction: str) -> tuple[str, str]:
    """(prefix_text, suffix_text) around the image embeddings, e.g. ("[INST] <Img>", "</Img> ... [/INST]")."""
    before, after = template.prompt.split(template.image_placeholder)
    return before, after.format(instruction=instruction)


def _tiny_corpus() -> list[str]:
    template = TemplateConfig()
    prefix, suffix = prompt_segments(template, "")
    prompts, answers = task_prompts(), answer_words()
    lines = [prefix, suffix] + prompts + answers + [_DESCRIPTION_WORDS]
    # repeat the answer words so BPE merges them into single tokens
    return lines + [" ".join(answers)] * 20 + [f"{prefix}{suffix}"] * 20


def build_tiny_tokenizer(vocab_size: int = 512, pad_token: str = "<pad>") -> PreTrainedTokenizerFast:
    """The deterministic local tiny tokenizer (byte-level BPE, digits split one per token)."""
    if pad_token not in TINY_RESERVED_TOKENS:
        raise ValueError(f"template.pad_token {pad_token!r} is not a tiny-tokenizer special token {TINY_RESERVED_TOKENS}")
    tok = train_byte_level_bpe(_tiny_corpus(), vocab_size, list(TINY_RESERVED_TOKENS), unk_token="<unk>")
    return PreTrainedTokenizerFast(
        tokenizer_object=tok, unk_token="<unk>", bos_token="<s>", eos_token="</s>", pad_token=pad_token,
        add_bos_token=False, add_eos_token=False, clean_up_tokenization_spaces=False,
    )


def load_tokenizer(template: TemplateConfig, llm_name_or_path: str | None,
                   directory: str | Path | None = None) -> PreTrainedTokenizerBase:
    """The tokenizer of an architecture: a saved ``directory`` if given, else tiny / llm / a path.

    The pad token is set from ``template.pad_token``; it must already be in the vocabulary
    (nothing is added, so the embedding matrix keeps its size) and must differ from EOS.
    """
    if directory is not None:
        tok = AutoTokenizer.from_pretrained(str(directory), trust_remote_code=False)
    elif template.tokenizer == "tiny":
        tok = build_tiny_tokenizer(template.tiny_vocab_size, template.pad_token)
    else:
        source = llm_name_or_path if template.tokenizer == "llm" else template.tokenizer
        if not source:
            raise ValueError("template.tokenizer is 'llm' but llm.name_or_path is not set")
        tok = AutoTokenizer.from_pretrained(source, trust_remote_code=False)
    if template.pad_token not in tok.get_vocab():
        raise ValueError(f"template.pad_token {template.pad_token!r} is not in the tokenizer's vocabulary")
    tok.pad_token = template.pad_token
    if tok.bos_token_id is None or tok.eos_token_id is None:
        raise ValueError("the tokenizer must define BOS and EOS tokens")
    if tok.pad_token_id == tok.eos_token_id:
        raise ValueError(f"pad token {tok.pad_token!r} must differ from EOS {tok.eos_token!r}")
    return tok


@dataclass(frozen=True)
class PromptTokens:
    """Token ids of one prompt: ``prefix`` starts with the single BOS (unless the template's own
    text starts the sequence, ``add_bos: false``); image slots go between."""

    prefix: list[int]
    suffix: list[int]


class PromptTokenizer:
    """Tokenises prompts and answers into model batches (pure tokenizer work, usable in a collator).

    Attributes:
        tokenizer: the HF tokenizer (``padding_side`` is not used: padding is done here).
        template: the :class:`TemplateConfig`.
        num_image_tokens: image slots per sequence (merged visual tokens).
    """

    def __init__(self, tokenizer: PreTrainedTokenizerBase, template: TemplateConfig, num_image_tokens: int):
        self.tokenizer = tokenizer
        self.template = template
        self.num_image_tokens = num_image_tokens
        if template.end_sym is not None:
            ids = list(tokenizer(template.end_sym, add_special_tokens=False)["input_ids"])
            if ids != [tokenizer.eos_token_id]:
                raise ValueError(f"template.end_sym {template.end_sym!r} tokenises to {ids}, not to the EOS "
                                 f"token [{tokenizer.eos_token_id}] that ends every answer")

    def _ids(self, text: str) -> list[int]:
        ids = self.tokenizer(text, add_special_tokens=False)["input_ids"]
        if self.template.add_bos and self.tokenizer.bos_token_id in ids:
            raise ValueError(f"text {text!r} tokenises to a BOS token; only one BOS may start a sequence")
        return list(ids)

    def prompt_tokens(self, instruction: str) -> PromptTokens:
        prefix, suffix = prompt_segments(self.template, instruction)
        bos = [self.tokenizer.bos_token_id] if self.template.add_bos else []
        return PromptTokens(bos + self._ids(prefix), self._ids(suffix))

    def answer_ids(self, answer: str) -> list[int]:
        """Token ids of an answer without EOS (``"10"`` -> ids of "1", "0" with the tiny tokenizer)."""
        ids = self._ids(answer)
        if not ids:
            raise ValueError(f"answer {answer!r} tokenises to nothing")
        return ids

    def sequence(self, instruction: str, answer: str | None = None) -> tuple[list[int], list[int], int]:
        """(input_ids, labels, image_start) of one sample; image slots hold the pad id."""
        pt = self.prompt_tokens(instruction)
        ids = pt.prefix + [self.tokenizer.pad_token_id] * self.num_image_tokens + pt.suffix
        labels = [IGNORE_INDEX] * len(ids)
        if answer is not None:
            ans = self.answer_ids(answer) + [self.tokenizer.eos_token_id]
            ids, labels = ids + ans, labels + ans
        return ids, labels, len(pt.prefix)

    def batch(self, instructions: list[str], answers: list[str] | None = None,
              padding_side: str = "right") -> dict[str, torch.Tensor]:
        """Pad a batch. Returns ``input_ids``, ``attention_mask``, ``labels`` (B, L) and
        ``image_mask`` (B, L) marking the image slots; ``position_ids`` count real tokens only,
        so a left-padded sequence gets the same positions as unpadded."""
        if padding_side not in ("right", "left"):
            raise ValueError(f"padding_side must be 'right' or 'left', got {padding_side!r}")
        if answers is not None and len(answers) != len(instructions):
            raise ValueError(f"{len(instructions)} instructions but {len(answers)} answers")
        seqs = [self.sequence(q, None if answers is None else answers[i]) for i, q in enumerate(instructions)]
        length = max(len(s[0]) for s in seqs)
        b = len(seqs)
        input_ids = torch.full((b, length), self.tokenizer.pad_token_id, dtype=torch.long)
        labels = torch.full((b, length), IGNORE_INDEX, dtype=torch.long)
        attention_mask = torch.zeros((b, length), dtype=torch.long)
        image_mask = torch.zeros((b, length), dtype=torch.bool)
        for i, (ids, lab, img_start) in enumerate(seqs):
            off = 0 if padding_side == "right" else length - len(ids)
            input_ids[i, off:off + len(ids)] = torch.tensor(ids)
            labels[i, off:off + len(ids)] = torch.tensor(lab)
            attention_mask[i, off:off + len(ids)] = 1
            image_mask[i, off + img_start:off + img_start + self.num_image_tokens] = True
        position_ids = (attention_mask.cumsum(-1) - 1).clamp(min=0)
        return {"input_ids": input_ids, "attention_mask": attention_mask, "labels": labels,
                "image_mask": image_mask, "position_ids": position_ids}
