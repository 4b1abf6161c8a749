"""The assembled scoring MLLM, MiniGPT-v2 style (CleanMAP's scorer): tower -> merge -> projector -> LLaMA + LoRA.

:class:`CleanMapModel` is built from a :class:`CleanMapConfig` with an explicit ``init``:
``"random"`` initialises tower and LLM from their configs; ``"pretrained"`` loads
``vision.pretrained_path`` and ``llm.name_or_path`` strictly (missing, unexpected or mismatched
keys are errors; nothing falls back to random), or, when the architecture names ``init_from``,
opens that model directory trainable (CleanMAP fine-tunes a pretrained MLLM: projector and LoRA
start from MiniGPT-v2's, see :mod:`cleanmap_train.model.minigptv2`). LoRA (peft) wraps the LLM;
the seed must be set before :meth:`CleanMapModel.from_config` so the LoRA init is reproducible.

A saved directory (``save_pretrained``) is self-describing::

    config.json                 the CleanMapConfig ("model_type": "cleanmap_mllm") + "weights"
    tokenizer/                  the tokenizer (the tiny one included)
    adapter/                    peft LoRA adapter (+ modules_to_save) and projector.safetensors
    vision_tower.safetensors    only if the tower was random or trained, or has no pretrained_path
    llm_base/                   only if the base LLM was random (an HF model directory)

A frozen pretrained tower/LLM is referenced by its path, not copied, unless
``save_pretrained(..., include_base=True)`` asks for a self-contained directory. After
:meth:`CleanMapModel.merge_lora` (peft ``merge_and_unload``, for deployment) the LLM has no
adapter: the directory holds the merged LLM in ``llm_base/``, the tower, ``projector.safetensors``
and ``"adapter": null``, and :meth:`CleanMapModel.from_pretrained` opens it without peft.
"""

from __future__ import annotations

from pathlib import Path

import torch
from peft import LoraConfig as PeftLoraConfig
from peft import PeftModel, get_peft_model
from PIL import Image
from safetensors import SafetensorError
from safetensors.torch import save_file
from torch import nn
from torch.nn import functional as F
from transformers.modeling_outputs import CausalLMOutputWithPast

from .. import atomic
from ..config import read_json
from ..paths import PathOutsideRoot, inside
from .configs import CleanMapConfig, architecture_mismatches, config_from_dict
from .llm import INITS, Init, base_state_dict, build_llm, is_quantized
from .packaged_llm import converted_llm
from .projector import LinearProjector
from .template import IGNORE_INDEX, PromptTokenizer, load_tokenizer, prompt_segments
from .tied import embeddings_tied, untied_state
from .trust import ModelDirectoryError, check_model_directory
from .vision import (
    ImageTransform,
    create_tower,
    merge_adjacent_tokens,
    tower_geometry,
    tower_tokens,
    weights_provenance,
)
from .weights_io import load_strict, one_line, plain_state, read_safetensors, same_file

CONFIG_NAME = "config.json"
VISION_WEIGHTS = "vision_tower.safetensors"
PROJECTOR_WEIGHTS = "projector.safetensors"


class CleanMapModel(nn.Module):
    """Vision tower + linear projector + peft-wrapped causal LM, with its tokenizer and transform.

    Attributes:
        config: the :class:`CleanMapConfig`.
        init: ``"random"`` or ``"pretrained"`` (how the base weights were made).
        vision_tower: the timm tower; ``projector``: :class:`LinearProjector`; ``llm``: the PeftModel
            (a plain causal LM once :meth:`merge_lora` has merged the adapter).
        tokenizer: HF tokenizer, pad != eos. ``prompt_tokenizer``: :class:`PromptTokenizer`.
        image_transform: PIL image (any size/mode) -> (3, S, S) float tensor.
        num_image_tokens: merged visual tokens per image (paper: 256).
    """

    def __init__(self, config: CleanMapConfig, init: Init, vision_tower: nn.Module, llm_base: nn.Module,
                 tokenizer, projector_state: dict | None = None, adapter_dir: str | Path | None = None,
                 trainable: bool = True, lora: bool = True):
        super().__init__()
        self.config = config
        self.init = init
        self.vision_tower = vision_tower
        self.num_image_tokens, vision_width = tower_geometry(vision_tower, config.vision)
        hidden = llm_base.config.hidden_size
        self.projector = LinearProjector(vision_width, hidden, config.projector)
        if projector_state is not None:
            self.projector.load_state_dict(projector_state, strict=True)
        self._check_tokenizer(tokenizer, llm_base)
        self.tokenizer = tokenizer
        self.prompt_tokenizer = PromptTokenizer(tokenizer, config.template, self.num_image_tokens)
        self.image_transform = ImageTransform(vision_tower, config.vision)
        if not lora:  # an LLM with LoRA already merged into it (a deployment export)
            if trainable:
                raise ValueError("a model with merged LoRA has no adapter to train; open it with trainable=False")
            self.llm = llm_base
            self.llm.requires_grad_(False)
        elif adapter_dir is None:
            lora = config.lora
            peft_cfg = PeftLoraConfig(r=lora.r, lora_alpha=lora.alpha, lora_dropout=lora.dropout,
                                      target_modules=list(lora.target_modules),
                                      modules_to_save=list(lora.modules_to_save) or None,
                                      bias="none", task_type="CAUSAL_LM",
                                      # a tied LLM's trained embedding and head stay one matrix
                                      ensure_weight_tying=embeddings_tied(llm_base) and bool(lora.modules_to_save))
            self.llm = get_peft_model(llm_base, peft_cfg)
        else:
            self.llm = PeftModel.from_pretrained(llm_base, str(adapter_dir), is_trainable=trainable,
                                                 strict_adapter_check="error")
        #: True once a training stage has changed the tower's weights (the first stage with
        #: ``pretrain.train_tower``): its saves then hold the tower instead of naming its source
        self.tower_trained = False
        #: where a packaged LLM's weights came from (:attr:`.packaged_llm.ConvertedLLM.source`), recorded
        #: by every save so that the directory opens only with that file and its card names it
        self.llm_source: dict | None = None
        self.vision_tower.requires_grad_(trainable and not config.vision.frozen)
        self.projector.requires_grad_(trainable)
        self.train(trainable)

    # ------------------------------------------------------------------ construction
    @staticmethod
    def _check_tokenizer(tokenizer, llm_base: nn.Module) -> None:
        cfg = llm_base.config
        if len(tokenizer) > cfg.vocab_size:
            raise ValueError(f"tokenizer has {len(tokenizer)} tokens but the LLM's vocab_size is {cfg.vocab_size}")
        for name in ("bos_token_id", "eos_token_id"):
            want = getattr(cfg, name, None)
            if want is not None and getattr(tokenizer, name) != want:
                raise ValueError(f"tokenizer {name} {getattr(tokenizer, name)} differs from the LLM config's {want}")

    @property
    def lora_merged(self) -> bool:
        """True when the LLM is a plain causal LM with the adapter merged in (see :meth:`merge_lora`)."""
        return not isinstance(self.llm, PeftModel)

    @property
    def base_llm(self) -> nn.Module:
        """The causal LM under the LoRA wrapper (the LLM itself once merged)."""
        return self.llm if self.lora_merged else self.llm.get_base_model()

    def merge_lora(self) -> CleanMapModel:
        """Merge LoRA into the base weights in place (peft ``merge_and_unload``) for deployment.

        Refused on a quantized base (merging into quantized weights loses the adapter's precision)
        and on a model already merged. Every parameter is frozen afterwards. Returns ``self``.
        """
        if self.lora_merged:
            raise ValueError("the LoRA adapter is already merged into the LLM")
        if is_quantized(self.llm):
            raise ValueError("the base LLM is quantized; merging LoRA into quantized weights is refused")
        self.llm = self.llm.merge_and_unload()
        self.requires_grad_(False)  # a merged model is for inference: nothing is left to train
        return self

    @classmethod
    def from_config(cls, cfg: CleanMapConfig, init: Init = "random") -> CleanMapModel:
        """Build from an architecture. ``init="random"``: explicit random tower + LLM;
        ``init="pretrained"``: strict loads of the tower's weights (``vision.pretrained_path`` or
        ``vision.pretrained_package``) and ``llm.name_or_path``; ``init="pretrained_tower"``: the
        tower's weights loaded strictly, the LLM random from ``llm.config``."""
        if init not in INITS:
            raise ValueError(f"init must be one of {', '.join(INITS)}, got {init!r}")
        if cfg.init_from:
            if init != "pretrained":
                raise ValueError(f"init_from {cfg.init_from} gives pretrained weights; use init='pretrained'")
            return cls.from_pretrained(cfg.init_from, trainable=True, architecture=cfg)
        tower = create_tower(cfg.vision, pretrained=init != "random")
        pretrained_llm = init == "pretrained"
        # a packaged LLM is found, hashed and checked once, for its weights and its tokenizer
        converted = (converted_llm(cfg.llm.pretrained_package, cfg.llm.config) if cfg.llm.pretrained_package
                     and (pretrained_llm or cfg.template.tokenizer == "llm") else None)
        source = converted.directory if converted is not None else cfg.llm.name_or_path
        llm = build_llm(cfg, init if pretrained_llm else "random", source=source if pretrained_llm else None)
        tokenizer = load_tokenizer(cfg.template, source if cfg.template.tokenizer == "llm" else None)
        model = cls(cfg, init, tower, llm, tokenizer)
        if pretrained_llm and converted is not None:
            model.llm_source = converted.source
        return model

    def save_pretrained(self, directory: str | Path, include_base: bool = False) -> Path:
        """Write a model directory (see the module docstring); returns it.

        ``include_base=True`` also copies a frozen pretrained tower and base LLM into it, so that
        it opens with nothing else (an export); a merged model always holds them.
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        merged = self.lora_merged
        vision = self.config.vision
        save_tower = (include_base or merged or self.init == "random" or not vision.frozen or self.tower_trained
                      or not (vision.pretrained_path or vision.pretrained_package))  # an imported tower: no file to name
        save_base = include_base or merged or self.init in ("random", "pretrained_tower")
        weights = {"vision_tower": VISION_WEIGHTS if save_tower else None,
                   "llm_base": "llm_base" if save_base else None}
        if merged:
            weights.update(adapter=None, projector=PROJECTOR_WEIGHTS, lora_merged=True)
            save_file(plain_state(self.projector.state_dict()), str(d / PROJECTOR_WEIGHTS))
        else:
            weights.update(adapter="adapter", projector=f"adapter/{PROJECTOR_WEIGHTS}")
            self.llm.save_pretrained(str(d / "adapter"), save_embedding_layers=False)
            save_file(plain_state(self.projector.state_dict()), str(d / "adapter" / PROJECTOR_WEIGHTS))
        if save_tower:
            save_file(plain_state(self.vision_tower.state_dict()), str(d / VISION_WEIGHTS))
        if save_base:
            base = self.base_llm
            (d / "llm_base").mkdir(exist_ok=True)
            base.config.save_pretrained(str(d / "llm_base"))
            save_file(plain_state(untied_state(base_state_dict(base), base)),
                      str(d / "llm_base" / "model.safetensors"), metadata={"format": "pt"})
        self.tokenizer.save_pretrained(str(d / "tokenizer"))
        data = self.config.to_dict()
        data["weights"] = dict(weights, init=self.init)
        if self.init != "random" and self.config.vision.pretrained_package:
            # where the tower's weights came from (package, version, licence, the file's SHA-256): the
            # model card names it, and a directory that names the package opens only with that file
            data["weights"]["vision_tower_source"] = weights_provenance(self.config.vision)
        if self.llm_source:
            # the same for the LLM: package, version, licence, upstream model, quantisation, SHA-256
            data["weights"]["llm_source"] = self.llm_source
        atomic.write_json(d / CONFIG_NAME, data)
        return d

    @classmethod
    def from_pretrained(cls, directory: str | Path, trainable: bool = False,
                        architecture: CleanMapConfig | None = None) -> CleanMapModel:
        """Open a :meth:`save_pretrained` directory (``trainable=False``: eval mode, no grads).

        With ``architecture`` (a fine-tuning's ``init_from``), the directory must hold that
        architecture (every option but weight locations; a mismatch names the key) and the
        opened model records where its weights came from, so that its own saves refer to the
        directory's tower file instead of copying it.
        """
        d = Path(directory)
        cfg_path = d / CONFIG_NAME
        if not cfg_path.is_file():
            raise FileNotFoundError(f"{d}: not a CleanMAP model directory (no {CONFIG_NAME})")
        check_model_directory(d)  # no custom code, no pickles: refused before any library reads the files
        data = read_json(cfg_path, ModelDirectoryError)
        weights = data.pop("weights", None)
        if not isinstance(weights, dict):
            raise ModelDirectoryError(f"{cfg_path}: no 'weights' section; was it written by "
                                      "CleanMapModel.save_pretrained?")
        cfg = config_from_dict(data, str(cfg_path))
        init = weights.get("init", "pretrained")
        if architecture is not None:
            mismatches = architecture_mismatches(cfg, architecture)
            if mismatches:
                raise ValueError(f"init_from {d}: the directory's architecture differs from the one asked for "
                                 f"(directory != asked): {'; '.join(mismatches)}")
            if weights.get("adapter") is None:
                raise ValueError(f"init_from {d}: its LoRA is merged into the LLM, so there is no adapter to "
                                 "fine-tune; start from the unmerged directory")

        def own(key: str) -> Path:  # a file the directory names must lie inside it
            try:
                return inside(d, str(weights[key]), what=f"{cfg_path} weights.{key}")
            except PathOutsideRoot as e:
                raise ModelDirectoryError(str(e)) from None

        projector_state = read_safetensors(own("projector"))  # small: read first, a bad file fails fast
        if weights.get("vision_tower"):
            tower = create_tower(cfg.vision, pretrained=False)
            load_strict(tower, own("vision_tower"))
        else:
            if cfg.vision.pretrained_package:  # the package's file must be the one it was trained with
                same_file(weights.get("vision_tower_source"), weights_provenance(cfg.vision), "vision", cfg_path)
            tower = create_tower(cfg.vision, pretrained=True)
        base_dir = own("llm_base") if weights.get("llm_base") else None
        if base_dir is None and cfg.llm.pretrained_package:
            converted = converted_llm(cfg.llm.pretrained_package, cfg.llm.config)
            same_file(weights.get("llm_source"), converted.source, "llm", cfg_path)
            base_dir = converted.directory
        try:
            llm = build_llm(cfg, "pretrained", source=base_dir)
        except (OSError, ValueError, RuntimeError, SafetensorError) as e:  # corrupt or mismatched: one line
            raise ModelDirectoryError(f"{base_dir or cfg.llm.name_or_path}: cannot open the LLM: "
                                      f"{one_line(e)}") from None
        try:
            tokenizer = load_tokenizer(cfg.template, cfg.llm.name_or_path, directory=d / "tokenizer")
        except (OSError, ValueError) as e:
            raise ModelDirectoryError(f"{d / 'tokenizer'}: cannot open the tokenizer: {one_line(e)}") from None
        adapter_dir = None if weights.get("adapter") is None else own("adapter")
        merged = weights.get("adapter") is None
        if merged and base_dir is None:
            raise ValueError(f"{cfg_path}: a merged model (\"adapter\": null) needs its LLM in 'llm_base'")
        if architecture is not None:
            cfg.init_from = str(d.resolve())
            if weights.get("vision_tower") and init == "pretrained" and cfg.vision.frozen:
                cfg.vision.pretrained_path = str((d / weights["vision_tower"]).resolve())
        try:
            model = cls(cfg, init, tower, llm, tokenizer, projector_state=projector_state,
                        adapter_dir=adapter_dir, trainable=trainable, lora=not merged)
            model.llm_source = weights.get("llm_source")
            return model
        except (OSError, ValueError, RuntimeError, SafetensorError) as e:  # a corrupt adapter, a wrong shape
            if isinstance(e, ModelDirectoryError):
                raise
            raise ModelDirectoryError(f"{adapter_dir or d}: cannot open the LoRA adapter and projector: "
                                      f"{one_line(e)}") from None

    # ------------------------------------------------------------------ behaviour
    @property
    def device(self) -> torch.device:
        return self.projector.proj.weight.device

    def train(self, mode: bool = True):
        super().train(mode)
        if self.config.vision.frozen:
            self.vision_tower.eval()  # a frozen tower never runs dropout / drop-path
        return self

    def gradient_checkpointing_enable(self) -> None:
        """Recompute LLM (and a trained tower's) activations in backward to save memory."""
        self.base_llm.gradient_checkpointing_enable(
            gradient_checkpointing_kwargs={"use_reentrant": False})
        if not self.config.vision.frozen and hasattr(self.vision_tower, "set_grad_checkpointing"):
            self.vision_tower.set_grad_checkpointing(True)

    def prompt_segments(self, instruction: str) -> tuple[str, str]:
        """("[INST] <Img>", "</Img> {instruction} [/INST]"): the text before and after the image."""
        return prompt_segments(self.config.template, instruction)

    def encode_images(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) -> (B, N_img, D_llm): tower, drop CLS/prefix, merge 4 adjacent, project."""
        p = next(self.vision_tower.parameters())
        # a frozen tower runs without autograd; the tower-pretraining stage unfreezes it for a while
        with torch.set_grad_enabled(torch.is_grad_enabled() and p.requires_grad):
            tokens = tower_tokens(self.vision_tower, pixel_values.to(device=p.device, dtype=p.dtype), self.config.vision)
        return self.encode_tokens(tokens)

    def encode_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        """Tower tokens (B, N, C) (computed now, or read from a training feature cache) -> merge
        ``merge_tokens`` adjacent (B, N/4, 4C) -> project (B, N_img, D_llm)."""
        merged = merge_adjacent_tokens(tokens.to(self.projector.proj.weight), self.config.vision.merge_tokens)
        return self.projector(merged)

    def embed_inputs(self, input_ids: torch.Tensor, image_mask: torch.Tensor,
                     pixel_values: torch.Tensor | None = None,
                     image_embeds: torch.Tensor | None = None,
                     vision_tokens: torch.Tensor | None = None) -> torch.Tensor:
        """Token embeddings (B, L, D) with the image slots (``image_mask``) replaced by image embeddings
        (from ``pixel_values``, cached tower ``vision_tokens`` (B, N, C) or ready ``image_embeds``)."""
        if sum(x is not None for x in (pixel_values, image_embeds, vision_tokens)) != 1:
            raise ValueError("give exactly one of pixel_values, vision_tokens and image_embeds")
        embeds = self.llm.get_input_embeddings()(input_ids)
        if image_embeds is not None:
            img = image_embeds
        elif vision_tokens is not None:
            img = self.encode_tokens(vision_tokens)
        else:
            img = self.encode_images(pixel_values)
        per_row = image_mask.sum(dim=1)
        if img.shape[0] != input_ids.shape[0] or bool((per_row != img.shape[1]).any()):
            raise ValueError(f"image slots per row {per_row.tolist()} do not match image embeddings {tuple(img.shape)}")
        return embeds.masked_scatter(image_mask.unsqueeze(-1).to(embeds.device), img.to(embeds.dtype))

    def tokenize(self, instructions: list[str], answers: list[str] | None = None,
                 padding_side: str | None = None) -> dict[str, torch.Tensor]:
        """Token batch (see :meth:`PromptTokenizer.batch`); padding right with answers, else left."""
        side = padding_side or ("right" if answers is not None else "left")
        self.tokenizer.padding_side = side
        return self.prompt_tokenizer.batch(instructions, answers, padding_side=side)

    def pixel_values(self, images: list[Image.Image]) -> torch.Tensor:
        """PIL images -> (B, 3, S, S) on the model's device."""
        return torch.stack([self.image_transform(im) for im in images]).to(self.device)

    def build_inputs(self, images: list[Image.Image] | torch.Tensor, instructions: list[str],
                     answers: list[str] | None = None, padding_side: str | None = None) -> dict[str, torch.Tensor]:
        """``inputs_embeds``, ``attention_mask``, ``position_ids``, ``labels`` for a batch.

        ``images`` are PIL images or pixel values (B, 3, S, S). Right padding when answers are
        given (training), left otherwise (batched inference); exactly one BOS; answer + EOS are
        the only labelled positions.
        """
        pixels = images if isinstance(images, torch.Tensor) else self.pixel_values(images)
        batch = {k: v.to(self.device) for k, v in self.tokenize(instructions, answers, padding_side).items()}
        embeds = self.embed_inputs(batch["input_ids"], batch["image_mask"], pixel_values=pixels)
        return {"inputs_embeds": embeds, "attention_mask": batch["attention_mask"],
                "position_ids": batch["position_ids"], "labels": batch["labels"]}

    def forward(self, pixel_values: torch.Tensor | None = None, input_ids: torch.Tensor | None = None,
                attention_mask: torch.Tensor | None = None, image_mask: torch.Tensor | None = None,
                labels: torch.Tensor | None = None, position_ids: torch.Tensor | None = None,
                image_embeds: torch.Tensor | None = None, vision_tokens: torch.Tensor | None = None,
                **llm_kwargs):
        """Teacher-forced pass; returns the transformers ``CausalLMOutputWithPast``. Give
        ``pixel_values`` (B, 3, S, S), a training feature cache's ``vision_tokens`` (B, N, C) or
        precomputed ``image_embeds`` (B, N_img, D).

        With ``labels``, ``.loss`` is the cross-entropy over the answer + EOS tokens only, and the
        LM head runs only where a label is (``.logits``: (T, V) for those T tokens, in row-major
        order): a real LLM's vocabulary (SmolLM2: 49,152) over every position of a batch costs more
        than several decoder layers. ``num_items_in_batch`` divides the summed loss instead of
        the batch's own token count (a batch split over processes, transformers' convention).
        Without labels: the LLM's own output (``logits`` (B, L, V), or ``logits_to_keep``)."""
        embeds = self.embed_inputs(input_ids, image_mask, pixel_values=pixel_values, image_embeds=image_embeds,
                                   vision_tokens=vision_tokens)
        if labels is None:
            return self.llm(inputs_embeds=embeds, attention_mask=attention_mask, position_ids=position_ids,
                            **llm_kwargs)
        items = llm_kwargs.pop("num_items_in_batch", None)
        base = self.base_llm
        hidden = base.get_decoder()(inputs_embeds=embeds, attention_mask=attention_mask, position_ids=position_ids,
                                    use_cache=False, **llm_kwargs).last_hidden_state
        target = labels[:, 1:].to(hidden.device)  # the token at t + 1 is read from position t
        labelled = target != IGNORE_INDEX
        logits = base.get_output_embeddings()(hidden[:, :-1][labelled]).float()
        loss = F.cross_entropy(logits, target[labelled], reduction="sum")
        count = labelled.sum() if items is None else items
        return CausalLMOutputWithPast(loss=loss / torch.as_tensor(count, device=loss.device).clamp(min=1),
                                      logits=logits)

    def trainable_parameter_names(self) -> list[str]:
        return [n for n, p in self.named_parameters() if p.requires_grad]
