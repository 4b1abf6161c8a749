"""The inputs of ``hf_vlm`` models in each family's own format: images, prompts, answers and training
batches (docs/method.md, "Task prompts" and "Training recipe of the paper").

* :data:`FAMILIES` says, per transformers ``model_type``, how a family lays out images, positions and
  prompt attention (:class:`Family`);
* :class:`VLMImageTransform`: an image squashed to the architecture's size, through the family's
  image processor, as one fixed-shape tensor;
* :class:`VLMPrompts`: the paper's prompts and answers as the processor tokenises them (chat
  template with the image first in the user turn, or PaliGemma's prefix and suffix), and
  right-padded training batches with labels on the answer and its end-of-answer token only;
* :class:`VLMCollator`: items -> a training batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from PIL import Image

from ..config import ConfigError
from .hf_vlm_config import HFVLMConfig
from .template import IGNORE_INDEX


@dataclass(frozen=True)
class Family:
    """How one transformers model family lays out images, positions and prompt attention.

    Attributes:
        flat_patches: the image processor returns one image as (patches, features) and the model
            takes all images' patches concatenated (Qwen2-VL); else (1, ...) per image, stacked.
        mrope: 3D M-RoPE positions (Qwen2-VL): text after the image is at its index plus a
            per-sequence offset (``rope_delta``) that the model's ``get_rope_index`` gives.
        mm_token_types: the model needs ``mm_token_type_ids`` (1 at image tokens) beside pixels.
        prefix_lm: image and prompt attend to each other in both directions and only the answer
            is causal (PaliGemma's ``token_type_ids``): no prefix can be shared across prompts.
        position_offset: the first position id (PaliGemma counts from 1).
        chat_template: prompts go through the processor's chat template; else through the
            processor's own prefix format, the answer as its ``suffix`` (PaliGemma).
        vision_modules: the vision tower and projector, trained in full when ``train_vision``.
    """

    flat_patches: bool = False
    mrope: bool = False
    mm_token_types: bool = False
    prefix_lm: bool = False
    position_offset: int = 0
    chat_template: bool = True
    vision_modules: tuple[str, ...] = ("vision_tower", "multi_modal_projector")


_QWEN = Family(flat_patches=True, mrope=True, mm_token_types=True, vision_modules=("visual",))
#: The families tested here (tiny random configs; see docs/vlms.md).
FAMILIES: dict[str, Family] = {
    "qwen2_vl": _QWEN,
    "qwen2_5_vl": _QWEN,
    "idefics3": Family(vision_modules=("vision_model", "connector")),
    "paligemma": Family(prefix_lm=True, position_offset=1, chat_template=False),
    "llava": Family(),
}


def family_of(hf_config) -> Family:
    """The :class:`Family` of a transformers config (``ConfigError`` for an untested one)."""
    if hf_config.model_type not in FAMILIES:
        raise ConfigError(f"model_type {hf_config.model_type!r}: not an hf_vlm family tested here "
                          f"(known: {', '.join(FAMILIES)})")
    return FAMILIES[hf_config.model_type]


class VLMImageTransform:
    """PIL image -> the family's pixel tensor of one image (picklable, for DataLoader workers).

    The image is converted to RGB and squashed to ``size`` x ``size``, then put through the
    processor's image processor; a flat-patch family keeps (patches, features), the others drop
    the leading image axis."""

    def __init__(self, image_processor, size: int, flat_patches: bool):
        self.image_processor, self.size, self.flat_patches = image_processor, size, flat_patches

    def processed(self, image: Image.Image) -> dict:
        image = image.convert("RGB").resize((self.size, self.size), Image.BICUBIC)
        return dict(self.image_processor(images=[image], return_tensors="pt"))

    def __call__(self, image: Image.Image) -> torch.Tensor:
        pixels = self.processed(image)["pixel_values"]
        return pixels if self.flat_patches else pixels[0]


def blank_image(size: int) -> Image.Image:
    """The stand-in image whose token layout every image of ``size`` shares."""
    return Image.new("RGB", (size, size))


class VLMPrompts:
    """Token ids of the paper's prompts and answers in a family's format, and training batches.

    Ids are the processor's own output for the prompt with a blank image of the architecture's
    size (every image is resized to it, so they hold for every image). An answer's ids are
    ``encode(prompt + answer) - encode(prompt)``, checked clean, then the end-of-answer token.
    """

    def __init__(self, processor, cfg: HFVLMConfig, family: Family, image_token_id: int):
        self.processor, self.family = processor, family
        self.image_token_id = image_token_id
        self.image_size = cfg.processor.image_size
        self.answer_prefix = cfg.processor.answer_prefix
        tok = processor.tokenizer
        self.end_text = cfg.processor.end_of_answer or tok.eos_token
        ids = tok(self.end_text, add_special_tokens=False)["input_ids"]
        if len(ids) != 1:
            raise ValueError(f"processor.end_of_answer {self.end_text!r} must be one token, got ids {ids}")
        self.end_id = ids[0]
        if not family.chat_template and self.end_id != tok.eos_token_id:
            raise ValueError(f"processor.end_of_answer: this family ends answers with EOS {tok.eos_token!r}")
        self.pad_id = tok.pad_token_id if tok.pad_token_id is not None else self.end_id
        self._cache: dict[tuple[str, str | None], list[int]] = {}

    def __getstate__(self):
        return {**self.__dict__, "_cache": dict(self._cache)}

    def _encode(self, instruction: str, answer: str | None) -> list[int]:
        image = blank_image(self.image_size)
        if self.family.chat_template:
            messages = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": instruction}]}]
            text = self.processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)
            if answer is not None:
                text += self.answer_prefix + answer + self.end_text
            out = self.processor(text=[text], images=[image])
        else:
            image_token = self.processor.tokenizer.convert_ids_to_tokens(self.image_token_id)
            out = self.processor(text=[image_token + instruction], images=[image],
                                 **({} if answer is None else {"suffix": [answer]}))
        return [int(i) for i in out["input_ids"][0]]

    def encode(self, instruction: str, answer: str | None = None) -> list[int]:
        """Ids of the prompt (``answer`` None) or of prompt + answer + end-of-answer token."""
        key = (instruction, answer)
        if key not in self._cache:
            self._cache[key] = self._encode(instruction, answer)
        return self._cache[key]

    def prompt_ids(self, instruction: str) -> list[int]:
        return self.encode(instruction)

    def answer_ids(self, instruction: str, answer: str) -> list[int]:
        """Ids the answer adds after its prompt, ending with the end-of-answer token."""
        prompt, full = self.encode(instruction), self.encode(instruction, answer)
        if full[:len(prompt)] != prompt or len(full) == len(prompt):
            raise ValueError(f"answer {answer!r} has no clean token continuation of its prompt: prompt ids end "
                             f"{prompt[-4:]}, prompt + answer ids end {full[-6:]}")
        ids = full[len(prompt):]
        if ids[-1] != self.end_id or self.end_id in ids[:-1]:
            raise ValueError(f"answer {answer!r}: expected its tokens then {self.end_text!r}, got ids {ids}")
        return ids

    def batch(self, instructions: list[str], answers: list[str] | None = None,
              padding_side: str = "right") -> dict[str, torch.Tensor]:
        """Right-padded ``input_ids``, ``attention_mask``, ``labels`` (answer + end only) and
        ``token_type_ids`` (1 on the answer: PaliGemma's prefix / suffix split)."""
        if padding_side != "right":
            raise ValueError("hf_vlm batches are right-padded")
        seqs = []
        for i, q in enumerate(instructions):
            prompt = self.prompt_ids(q)
            ans = [] if answers is None else self.answer_ids(q, answers[i])
            seqs.append((prompt, ans))
        length = max(len(p) + len(a) for p, a in seqs)
        b = len(seqs)
        input_ids = torch.full((b, length), self.pad_id, dtype=torch.long)
        labels = torch.full((b, length), IGNORE_INDEX, dtype=torch.long)
        attention_mask = torch.zeros((b, length), dtype=torch.long)
        token_type_ids = torch.zeros((b, length), dtype=torch.long)
        for i, (p, a) in enumerate(seqs):
            n = len(p) + len(a)
            input_ids[i, :n] = torch.tensor(p + a)
            attention_mask[i, :n] = 1
            if a:
                labels[i, len(p):n] = torch.tensor(a)
                token_type_ids[i, len(p):n] = 1
        return {"input_ids": input_ids, "attention_mask": attention_mask, "labels": labels,
                "token_type_ids": token_type_ids}


class VLMCollator:
    """Items (``pixel_values``, ``prompt``, ``answer``) -> a training batch of :class:`HFVLMModel`."""

    def __init__(self, prompts: VLMPrompts):
        self.prompts = prompts

    def __call__(self, items: list[dict]) -> dict[str, torch.Tensor]:
        batch = self.prompts.batch([it["prompt"] for it in items], [it["answer"] for it in items])
        batch["pixel_values"] = torch.stack([it["pixel_values"] for it in items])
        return batch
