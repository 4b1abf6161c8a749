"""Tied embeddings: an LLM whose LM head is its input embedding matrix (``tie_word_embeddings``).

SmolLM2, TinyLlama-class models and the 2B-class Qwen2 and Gemma language models share one
matrix between ``embed_tokens`` and ``lm_head``; LLaMA-2-7B does not. safetensors refuses two keys
on one storage, so every writer of an LLM's state dict stores one copy (as transformers'
``save_pretrained`` does) and every reader checks that the tie came back (transformers ties the
head again on load when the config says so).
"""

from __future__ import annotations

import torch
from torch import nn


def embeddings_tied(model: nn.Module) -> bool:
    """True when the model's LM head is its input embedding matrix (``tie_word_embeddings``)."""
    head, embed = model.get_output_embeddings(), model.get_input_embeddings()
    return head is not None and embed is not None and getattr(head, "weight", None) is embed.weight


def check_tied_embeddings(model: nn.Module, source: str) -> None:
    """A model whose config ties its embeddings must hold one matrix for its input embeddings and
    its LM head (transformers ties them on load; a saved copy that came back untied would score
    with a head that training never saw)."""
    base = model.get_base_model() if hasattr(model, "get_base_model") else model
    if not getattr(base.config, "tie_word_embeddings", False):
        return
    from peft.utils import ModulesToSaveWrapper

    head, embed = base.get_output_embeddings(), base.get_input_embeddings()
    if isinstance(head, ModulesToSaveWrapper) or isinstance(embed, ModulesToSaveWrapper):
        return  # trained copies: peft ties them itself (LoraConfig ensure_weight_tying)
    if head is None or embed is None or head.weight is not embed.weight:
        raise ValueError(f"{source}: the config ties the LM head to the input embeddings "
                         "(tie_word_embeddings: true) but the loaded model holds two matrices")


def untied_state(state: dict[str, torch.Tensor], model: nn.Module) -> dict[str, torch.Tensor]:
    """``state`` with one copy of every shared matrix, as transformers' ``save_pretrained`` writes a
    tied model: the LM head's key is dropped when it is the input embedding matrix (the config's
    ``tie_word_embeddings`` ties it again on load); any other two keys on one storage are refused,
    since no config would restore them."""
    out, seen = {}, {}
    from peft.utils import ModulesToSaveWrapper

    head = model.get_output_embeddings()
    if isinstance(head, ModulesToSaveWrapper):
        head = head.original_module
    head_weight = None if head is None else getattr(head, "weight", None)
    for key, value in state.items():
        ptr = (value.untyped_storage().data_ptr(), value.storage_offset(), tuple(value.shape))
        if ptr in seen:
            if value is head_weight and getattr(model.config, "tie_word_embeddings", False):
                continue
            raise ValueError(f"{key} and {seen[ptr]} share one tensor, but only an LM head tied to the input "
                             "embeddings (tie_word_embeddings: true) can be saved as one copy")
        seen[ptr] = key
        out[key] = value
    return out


def shared_keys(state: dict[str, torch.Tensor]) -> dict[str, str]:
    """``{key: first_key}`` for every key whose tensor is the same storage, offset and shape as an
    earlier key's (a tied head, in whatever wrapper names it): the copies a writer leaves out and a
    reader fills by loading the first."""
    seen, out = {}, {}
    for key, value in state.items():
        ptr = (value.untyped_storage().data_ptr(), value.storage_offset(), tuple(value.shape))
        if ptr in seen:
            out[key] = seen[ptr]
        else:
            seen[ptr] = key
    return out
