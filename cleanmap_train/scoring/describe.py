"""Free text from the scorer's LLM: greedy answers to an open prompt, such as the scene description
(docs/method.md, "Task prompts", prompt 1), which no logit reading scores.

The factor prompts are read from the logits (:mod:`.scorer`); a description is generated, token by
token, from the same inputs (the image's embeddings spliced into the model's own template, left
padded so a batch ends where the answer starts) with transformers' ``generate``.
"""

from __future__ import annotations

import torch

from ..factors import SCENE_DESCRIPTION_PROMPT


@torch.inference_mode()
def generate_answers(model, pixel_values: torch.Tensor, instruction: str = SCENE_DESCRIPTION_PROMPT,
                     max_new_tokens: int = 64) -> list[str]:
    """Greedy answers of a :class:`~cleanmap_train.model.CleanMapModel` to ``instruction`` for a
    batch of images (B, 3, S, S): one string per image, special tokens removed."""
    if max_new_tokens < 1:
        raise ValueError(f"max_new_tokens must be >= 1, got {max_new_tokens}")
    batch = model.build_inputs(pixel_values, [instruction] * pixel_values.shape[0])
    tok = model.tokenizer
    ids = model.llm.generate(inputs_embeds=batch["inputs_embeds"], attention_mask=batch["attention_mask"],
                             max_new_tokens=max_new_tokens, do_sample=False, num_beams=1,
                             eos_token_id=tok.eos_token_id, pad_token_id=tok.pad_token_id)
    return [" ".join(t.split()) for t in tok.batch_decode(ids, skip_special_tokens=True)]
