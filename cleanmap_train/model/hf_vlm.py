"""The ``hf_vlm`` model: a Hugging Face vision-language model with LoRA as the CleanMAP scorer
(docs/method.md, "Task prompts", "Answer scoring from logits" and "Training recipe of the paper").

:class:`HFVLMModel` wraps a model of ``AutoModelForImageTextToText`` and its ``AutoProcessor``:

* images are squashed to ``processor.image_size`` and put through the family's own image processor
  (:class:`VLMImageTransform`), so every image gives tensors of one shape and the same number of
  image tokens;
* a prompt is the paper's instruction in the family's own format (:class:`VLMPrompts`): a user
  turn holding the image then the instruction through the processor's chat template, or, for
  PaliGemma (no chat template), the processor's prefix ``<image>... <bos> instruction \\n``. An
  answer is its text, then the family's end-of-answer token (the end of the assistant turn);
  training labels are those tokens only;
* LoRA (peft) on the language model's projections named by the architecture (the paper's
  q_proj / v_proj, r=64); the vision tower and projector stay frozen unless ``train_vision``.

What differs between families is data in :data:`~.hf_vlm_inputs.FAMILIES` (keyed by the transformers
``model_type``; the inputs in each family's format live in :mod:`.hf_vlm_inputs`): how the image tensors batch, whether the positions are Qwen2-VL's M-RoPE, and
whether the prompt attends bidirectionally (PaliGemma's prefix-LM) -- which decides whether the
scorer may share one KV-cached prefix across prompts (:mod:`cleanmap_train.scoring.hf_vlm_scorer`).

Saved directory: ``config.json`` (``"model_type": "cleanmap_hf_vlm"``, the architecture, a
``"weights"`` section), ``processor/``, ``adapter/`` (peft, safetensors) and ``base/`` (the
transformers model, safetensors) when the base was random, merged, or copied in.
"""

from __future__ import annotations

import contextlib
import copy
import os
import re
from pathlib import Path

import torch
from torch import nn

from ..atomic import write_json
from ..config import ConfigError, read_json, to_dict
from .hf_vlm_config import HF_VLM_MODEL_TYPE, HFVLMConfig, hf_vlm_config_from_dict
from .hf_vlm_inputs import (
    FAMILIES,
    Family,
    VLMCollator,
    VLMImageTransform,
    VLMPrompts,
    blank_image,
    family_of,
)
from .hf_vlm_tiny import build_tiny_processor, fill_token_ids
from .tied import embeddings_tied
from .trust import check_model_directory

__all__ = ["HFVLMModel", "write_untrained", "FAMILIES", "Family", "VLMCollator", "VLMImageTransform", "VLMPrompts",
           "blank_image", "family_of", "configure_image_processor"]

CONFIG_NAME = "config.json"
PROCESSOR_DIR, ADAPTER_DIR, BASE_DIR = "processor", "adapter", "base"
TORCH_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def configure_image_processor(processor, cfg: HFVLMConfig) -> None:
    """Set the architecture's ``processor.image_processor`` attributes on the processor's image
    processor (each must already be one of its attributes)."""
    for key, value in cfg.processor.image_processor.items():
        if not hasattr(processor.image_processor, key):
            raise ConfigError(f"processor.image_processor.{key}: not an attribute of "
                              f"{type(processor.image_processor).__name__}")
        setattr(processor.image_processor, key, value)


def _local_only(cfg: HFVLMConfig) -> bool:
    if cfg.model.local_files_only is not None:
        return cfg.model.local_files_only
    name = cfg.model.name_or_path
    return bool(os.environ.get("HF_HUB_OFFLINE")) or (name is not None and Path(name).is_dir())


@contextlib.contextmanager
def _loading(cfg: HFVLMConfig, local_only: bool, source: str | None = None):
    """A weights or processor source that cannot be read is one line naming it (``ConfigError``)."""
    try:
        yield
    except OSError as e:
        where = "the local cache (offline)" if local_only else "the hub or the local cache"
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        what = f"model.name_or_path {cfg.model.name_or_path!r}" if source is None else repr(source)
        raise ConfigError(f"{cfg.name}: {what} cannot be read from {where}: {first}") from None


def _load_kwargs(cfg: HFVLMConfig, local_only: bool) -> dict:
    return {"dtype": TORCH_DTYPES[cfg.model.dtype], "attn_implementation": cfg.model.attn_implementation,
            "local_files_only": local_only, "trust_remote_code": False, "use_safetensors": True}


class HFVLMModel(nn.Module):
    """A transformers vision-language model + LoRA, shaped for the CleanMAP loop and scorer.

    Attributes:
        config: the :class:`HFVLMConfig`.
        vlm: the peft ``PeftModel`` (the plain transformers model once ``lora_merged``).
        processor: the ``AutoProcessor`` (or the locally built tiny one).
        family: the :class:`Family` of the model.
        prompts: the :class:`VLMPrompts`.
        image_transform: the :class:`VLMImageTransform`.
        init: ``random`` or ``pretrained`` (where the base weights came from).
    """

    def __init__(self, cfg: HFVLMConfig, hf_model, processor, *, init: str, base_saved: bool):
        super().__init__()
        self.config, self.vlm, self.processor, self.init = cfg, hf_model, processor, init
        self._base_saved = base_saved
        hf_config = self.hf_model.config
        self.family = family_of(hf_config)
        self.image_token_id = int(hf_config.image_token_id)
        self.prompts = VLMPrompts(processor, cfg, self.family, self.image_token_id)
        self.image_transform = VLMImageTransform(processor.image_processor, cfg.processor.image_size,
                                                 self.family.flat_patches)
        extras = self.image_transform.processed(blank_image(cfg.processor.image_size))
        self._image_extras = {k: v for k, v in extras.items() if k != "pixel_values" and torch.is_tensor(v)}

    # ------------------------------------------------------------------ construction
    @property
    def lora_merged(self) -> bool:
        from peft import PeftModel

        return not isinstance(self.vlm, PeftModel)

    @property
    def hf_model(self):
        """The transformers model under the adapter."""
        return self.vlm if self.lora_merged else self.vlm.get_base_model()

    @classmethod
    def from_config(cls, cfg: HFVLMConfig, init: str = "random") -> HFVLMModel:
        """Build the model: ``random`` weights from ``model.config`` or ``pretrained`` from
        ``model.name_or_path``, then a fresh LoRA adapter (seed the RNG first)."""
        from transformers import AutoConfig, AutoModelForImageTextToText, AutoProcessor

        local = _local_only(cfg)
        if cfg.model.name_or_path is not None and (cfg.processor.tiny is None or init == "pretrained"):
            check_model_directory(cfg.model.name_or_path)  # a local directory: no custom code, no pickles
        if cfg.processor.tiny is not None:
            processor = build_tiny_processor(cfg.processor.tiny)
        elif cfg.model.name_or_path is not None:
            with _loading(cfg, local):
                processor = AutoProcessor.from_pretrained(cfg.model.name_or_path, local_files_only=local,
                                                          trust_remote_code=False)
        else:
            raise ConfigError(f"{cfg.name}: no processor: give model.name_or_path or processor.tiny")
        configure_image_processor(processor, cfg)
        if init == "random":
            conf = dict(cfg.model.config)
            if cfg.processor.tiny is not None:
                conf = fill_token_ids(conf, cfg.processor.tiny.token_ids, processor.tokenizer)
            if "model_type" not in conf:
                raise ConfigError(f"{cfg.name}: init random needs model.config with its model_type")
            hf_config = AutoConfig.for_model(**conf)
            hf_model = AutoModelForImageTextToText.from_config(
                hf_config, dtype=TORCH_DTYPES[cfg.model.dtype], attn_implementation=cfg.model.attn_implementation)
        elif init == "pretrained":
            if cfg.model.name_or_path is None:
                raise ConfigError(f"{cfg.name}: init pretrained needs model.name_or_path")
            with _loading(cfg, local):
                hf_model = AutoModelForImageTextToText.from_pretrained(cfg.model.name_or_path,
                                                                       **_load_kwargs(cfg, local))
        else:
            raise ValueError(f"init must be 'random' or 'pretrained', got {init!r}")
        family_of(hf_model.config)
        return cls(cfg, cls._with_lora(cfg, hf_model), processor, init=init, base_saved=False)

    @staticmethod
    def _with_lora(cfg: HFVLMConfig, hf_model):
        from peft import LoraConfig, get_peft_model

        decoder = hf_model.get_decoder()
        name = next((n for n, m in hf_model.named_modules() if m is decoder), None)
        if not name:
            raise ConfigError(f"{cfg.name}: cannot find the language model inside {type(hf_model).__name__}")
        targets = "|".join(re.escape(t) for t in cfg.lora.target_modules)
        save = list(cfg.lora.modules_to_save)
        if cfg.train_vision:
            save += list(family_of(hf_model.config).vision_modules)
        lora = LoraConfig(r=cfg.lora.r, lora_alpha=cfg.lora.alpha, lora_dropout=cfg.lora.dropout,
                          target_modules=rf"^{re.escape(name)}\..*\.({targets})$", modules_to_save=save or None,
                          # a tied model's trained head and embedding stay one matrix
                          ensure_weight_tying=embeddings_tied(hf_model) and bool(save))
        return get_peft_model(hf_model, lora)

    @classmethod
    def from_pretrained(cls, directory: str | Path, trainable: bool = False) -> HFVLMModel:
        """Open a saved directory (eval mode; ``trainable`` keeps the adapter trainable)."""
        from peft import PeftModel
        from transformers import AutoModelForImageTextToText, AutoProcessor

        d = Path(directory)
        check_model_directory(d)  # no custom code, no pickles: refused before any library reads the files
        data = read_json(d / CONFIG_NAME, ConfigError)
        if not isinstance(data, dict) or data.get("model_type") != HF_VLM_MODEL_TYPE:
            raise ConfigError(f"{d / CONFIG_NAME}: not an hf_vlm model directory (model_type "
                              f"{data.get('model_type') if isinstance(data, dict) else None!r})")
        cfg = hf_vlm_config_from_dict(data.get("architecture", {}), str(d / CONFIG_NAME))
        weights = data.get("weights") or {}
        processor = AutoProcessor.from_pretrained(str(d / PROCESSOR_DIR), local_files_only=True,
                                                  trust_remote_code=False)
        if weights.get("base") == BASE_DIR:
            base, local = str(d / BASE_DIR), True
        elif weights.get("base") is None and cfg.model.name_or_path is not None:
            base, local = cfg.model.name_or_path, _local_only(cfg)
        else:
            raise ConfigError(f"{d / CONFIG_NAME}: weights.base must be {BASE_DIR!r} or null (then "
                              "architecture model.name_or_path is loaded)")
        if base == cfg.model.name_or_path:
            check_model_directory(base)  # the architecture's own local weights directory, if it is one
        with _loading(cfg, local, None if base == cfg.model.name_or_path else base):
            hf_model = AutoModelForImageTextToText.from_pretrained(base, **_load_kwargs(cfg, local))
        if weights.get("adapter") == ADAPTER_DIR:
            vlm = PeftModel.from_pretrained(hf_model, str(d / ADAPTER_DIR), is_trainable=trainable)
        elif weights.get("adapter") is None:
            vlm = hf_model
        else:
            raise ConfigError(f"{d / CONFIG_NAME}: weights.adapter must be {ADAPTER_DIR!r} or null")
        model = cls(cfg, vlm, processor, init=data.get("init", "pretrained"), base_saved=base == str(d / BASE_DIR))
        return model.train(trainable) if trainable else model.eval()

    def merge_lora(self) -> None:
        """Merge the adapter into the weights (peft ``merge_and_unload``), for deployment."""
        if self.lora_merged:
            raise ValueError("the model has no LoRA adapter to merge")
        self.vlm = self.vlm.merge_and_unload()

    def save_pretrained(self, directory: str | Path, include_base: bool = False) -> Path:
        """Write the directory (see the module docstring). The base is written when it was random,
        merged or loaded from a saved ``base/``, or when ``include_base``; else it is named by the
        architecture's ``model.name_or_path``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        self.processor.save_pretrained(str(d / PROCESSOR_DIR))
        write_base = self.lora_merged or include_base or self.init == "random" or self._base_saved
        if self.lora_merged:
            self.vlm.save_pretrained(str(d / BASE_DIR))
        else:
            self.vlm.save_pretrained(str(d / ADAPTER_DIR))
            if write_base:  # the base without the adapter's layers (peft unload on a copy)
                copy.deepcopy(self.vlm).unload().save_pretrained(str(d / BASE_DIR))
        data = {"model_type": HF_VLM_MODEL_TYPE, "init": self.init, "architecture": to_dict(self.config),
                "weights": {"base": BASE_DIR if write_base else None,
                            "adapter": None if self.lora_merged else ADAPTER_DIR}}
        write_json(d / CONFIG_NAME, data)
        return d

    # ------------------------------------------------------------------ compute
    @property
    def image_extras(self) -> dict[str, torch.Tensor]:
        """The image processor's outputs besides the pixels for one image (e.g. Qwen2-VL's
        ``image_grid_thw``), the same for every image of the architecture's size."""
        return dict(self._image_extras)

    def pixel_inputs(self, pixel_values: torch.Tensor) -> dict[str, torch.Tensor]:
        """A (B, ...) batch of :attr:`image_transform` outputs -> the model's image keyword arguments."""
        b = pixel_values.shape[0]
        dev = pixel_values.device
        out = {k: torch.cat([v] * b).to(dev) for k, v in self._image_extras.items()}
        out["pixel_values"] = pixel_values.flatten(0, 1) if self.family.flat_patches else pixel_values
        return out

    def model_inputs(self, input_ids: torch.Tensor, pixel_values: torch.Tensor | None = None,
                     token_type_ids: torch.Tensor | None = None, **kwargs) -> dict:
        """The transformers forward's keyword arguments: ids, the image inputs and the family's extras."""
        out = dict(kwargs, input_ids=input_ids)
        if pixel_values is not None:
            out.update(self.pixel_inputs(pixel_values))
            if self.family.mm_token_types:
                out["mm_token_type_ids"] = (input_ids == self.image_token_id).int()
        if self.family.prefix_lm and token_type_ids is not None:
            out["token_type_ids"] = token_type_ids
        return out

    def forward(self, pixel_values: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor,
                labels: torch.Tensor | None = None, token_type_ids: torch.Tensor | None = None, **kwargs):
        """The transformers output (``.loss``: mean cross-entropy over answer + end tokens, ``.logits``)."""
        return self.vlm(**self.model_inputs(input_ids, pixel_values, token_type_ids,
                                            attention_mask=attention_mask, labels=labels, **kwargs))

    def gradient_checkpointing_enable(self) -> None:
        """Recompute activations in the backward pass (transformers' activation checkpointing)."""
        self.hf_model.activation_checkpointing_enable(activation_checkpointing_kwargs={"use_reentrant": False})
        self.hf_model.enable_input_require_grads()

    def trainable_parameter_names(self) -> list[str]:
        return [n for n, p in self.named_parameters() if p.requires_grad]


def write_untrained(architecture: str | Path, out: str | Path, *, init: str = "pretrained", seed: int = 0,
                    overrides: list[str] | None = None, overwrite: bool = False) -> Path:
    """An ``hf_vlm`` directory of the model before fine-tuning: its weights (hub, local or random)
    with a fresh LoRA adapter, whose B matrices are zero, so it computes what the base model
    computes. Scored with the paper's prompts it is the zero-shot baseline (the paper's
    "MiniGPT-v2 (zero shot)" row for any model). Written beside ``out`` and moved into place."""
    import shutil

    from .hf_vlm_config import load_hf_vlm_architecture

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out}: exists and is not empty (pass --force to replace it)")
    torch.manual_seed(seed)
    model = HFVLMModel.from_config(load_hf_vlm_architecture(architecture, overrides), init=init)
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    model.save_pretrained(tmp)
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out

