"""The base causal LM of the scoring MLLM: built from its config or loaded strictly, and the helpers
that look under its LoRA wrapper (docs/method.md, "Scoring model" and "Training on a CPU").

:func:`build_llm` makes the LLaMA (any transformers causal LM) that :class:`.mllm.CleanMapModel`
wraps with LoRA: random from ``llm.config``, or a strict load from a directory, ``llm.name_or_path``
or the converted file of ``llm.pretrained_package`` (:mod:`.packaged_llm`), keeping the first
``llm.num_layers`` decoder layers. :func:`base_state_dict` and :func:`is_quantized` read the base
weights of a peft-wrapped LLM.
"""

from __future__ import annotations

import contextlib
import re
from pathlib import Path
from typing import Literal

import torch
from peft.tuners.tuners_utils import BaseTunerLayer
from peft.utils import ModulesToSaveWrapper
from torch import nn
from transformers import AutoConfig, AutoModelForCausalLM

from .configs import CleanMapConfig
from .packaged_llm import converted_llm
from .tied import check_tied_embeddings
from .trust import check_model_directory
from .vision import torch_dtype

#: How the base weights start: all random, all pretrained, or a pretrained tower under a random LLM
#: (the CPU recipe: an ImageNet tower, a tiny LLaMA built from its config).
Init = Literal["random", "pretrained", "pretrained_tower"]
INITS = ("random", "pretrained", "pretrained_tower")


def _check_loading_info(info: dict, source: str) -> None:
    problems = {k: sorted(map(str, info.get(k) or ())) for k in ("missing_keys", "unexpected_keys", "mismatched_keys")}
    problems = {k: v for k, v in problems.items() if v}
    if problems:
        detail = "; ".join(f"{k}: {', '.join(v[:8])}{' ...' if len(v) > 8 else ''}" for k, v in problems.items())
        raise ValueError(f"{source}: weights do not match the model ({detail})")


def llm_source(cfg: CleanMapConfig) -> str | Path | None:
    """Where the pretrained LLM's weights (and an ``llm`` tokenizer) are read from: the package's
    converted directory (``llm.pretrained_package``, :mod:`.packaged_llm`) or ``llm.name_or_path``."""
    if cfg.llm.pretrained_package:
        return converted_llm(cfg.llm.pretrained_package, cfg.llm.config).directory
    return cfg.llm.name_or_path


_LAYER_KEY = re.compile(r"(?:^|\.)layers\.(\d+)\.")


@contextlib.contextmanager
def _transformers_quiet(quiet: bool):
    from transformers.utils import logging as hf_logging

    before = hf_logging.get_verbosity()
    if quiet:
        hf_logging.set_verbosity_error()
    try:
        yield
    finally:
        hf_logging.set_verbosity(before)


def build_llm(cfg: CleanMapConfig, init: Init, source: str | Path | None = None) -> nn.Module:
    """The base causal LM: random from ``llm.config`` or a strict load from ``source`` (else
    ``llm.pretrained_package`` / ``llm.name_or_path``). ``llm.num_layers`` keeps the first decoder
    layers: the later ones are not loaded (and are the only keys a strict load may leave unused).
    A model with tied embeddings is checked to hold one matrix for both after loading."""
    dtype = torch_dtype(cfg.llm.dtype)
    layers = {} if cfg.llm.num_layers is None else {"num_hidden_layers": cfg.llm.num_layers}
    if init == "random":
        hf_cfg = AutoConfig.for_model(**dict(cfg.llm.config, **layers))
        return AutoModelForCausalLM.from_config(hf_cfg, dtype=dtype, attn_implementation=cfg.llm.attn_implementation)
    source = source or llm_source(cfg)
    if not source:
        raise ValueError("init='pretrained' needs llm.name_or_path (a local directory or hub id) or "
                         "llm.pretrained_package; use init='random' for an explicitly random LLM")
    if Path(source).is_dir():
        check_model_directory(source)
    # never the directory's own Python, never a pickle; the layers left out are checked below,
    # not listed by transformers' own load report
    with _transformers_quiet(bool(layers)):
        model, info = AutoModelForCausalLM.from_pretrained(
            str(source), dtype=dtype, attn_implementation=cfg.llm.attn_implementation, output_loading_info=True,
            trust_remote_code=False, use_safetensors=True, **layers)
    if layers:  # the layers past num_layers are in the file but not in the model
        info = dict(info, unexpected_keys=[k for k in info.get("unexpected_keys") or ()
                                           if not ((m := _LAYER_KEY.search(k)) and int(m.group(1)) >= cfg.llm.num_layers)])
    _check_loading_info(info, f"llm {source}")
    for key, want in dict(cfg.llm.config, **layers).items():
        got = getattr(model.config, key, None)
        if got != want:
            raise ValueError(f"llm {source}: config {key} is {got!r} but the architecture says {want!r}")
    check_tied_embeddings(model, f"llm {source}")
    return model


def is_quantized(llm) -> bool:
    """True when the (possibly peft-wrapped) LLM holds quantized base weights."""
    base = llm.get_base_model() if hasattr(llm, "get_base_model") else llm
    if getattr(base, "is_loaded_in_8bit", False) or getattr(base, "is_loaded_in_4bit", False):
        return True
    if getattr(base, "is_quantized", False) or getattr(base, "hf_quantizer", None) is not None:
        return True
    return getattr(getattr(base, "config", None), "quantization_config", None) is not None


def base_state_dict(module: nn.Module, prefix: str = "") -> dict[str, torch.Tensor]:
    """State dict of a peft-wrapped model's *base* weights, in the unwrapped model's key names.

    Walks the modules: a LoRA layer contributes its base layer, a ``modules_to_save`` wrapper
    its original module, so the result loads strictly into a fresh base model.
    """
    if isinstance(module, ModulesToSaveWrapper):
        module = module.original_module
    elif isinstance(module, BaseTunerLayer):
        module = module.get_base_layer()
    out = {f"{prefix}{n}": p for n, p in module.named_parameters(recurse=False)}
    out.update({f"{prefix}{n}": b for n, b in module.named_buffers(recurse=False)
                if n not in module._non_persistent_buffers_set})
    for name, child in module.named_children():
        out.update(base_state_dict(child, f"{prefix}{name}."))
    return out
