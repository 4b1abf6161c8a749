"""The vision-only student: a small timm tower with one 11-way head per factor and a C_L head.

Why vision-only: the teacher reads P(S_f = i) from an LLM's logits after each of the 11 prompts
(docs/method.md, "Answer scoring from logits"), so every image costs a tower pass, a prefix pass
and a packed pass over all prompts, and needs a tokenizer. What a deployed scorer must output is only those 11-way
distributions and C_L; a student that predicts them directly from image features needs no
tokenizer or LLM, is many times smaller and faster, and its rows go through the same confidence
math (:func:`cleanmap_train.scoring.rows.score_rows`), so GCS/DPCS keep the paper's definition.
That is what on-vehicle and fleet-scale scoring need.

Two kinds (``tower``): a student with its own tower (trained end to end from ImageNet weights, or
random), and one on the teacher's frozen tower (``tower: teacher``): the same layers and weights,
read at the same token grid, so only the head (:mod:`.heads`) learns what the teacher's LLM reads
from those tokens; its training reads the tokens from the feature cache (docs/deployment.md).

Shapes: ``pixel_values`` (B, 3, S, S) -> pooled features (B, C) or tokens (B, N, C) -> ``score_logits`` (B, F, 11)
in the *stored* orientation of each factor (index i = logit of value i; degradation as a
severity, as the dataset columns and the scorer rows store it) and ``clear_logit`` (B,), the
student's logit of "clear", C_L = sigmoid(clear_logit).

Architectures are data (JSON files in ``distill/configs`` chosen by name, or a path), built with
:func:`cleanmap_train.config.from_dict`; a saved directory (``config.json`` with
``"model_type": "cleanmap_student"`` + ``model.safetensors`` + ``scoring_config.json``) rebuilds
itself with :meth:`CleanMapStudent.from_pretrained`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from ..atomic import atomic_path, write_json
from ..config import from_dict, read_json
from ..factors import PROMPT_ORDER, VISIBILITY_KEY, resolve_factor_set
from ..model.configs import VisionConfig, architecture_names, read_architecture
from ..model.vision import ImageTransform, create_tower, tower_tokens, weights_provenance
from .heads import PooledHead, TokenMLPHead, TokenTransformerHead

STUDENT_MODEL_TYPE = "cleanmap_student"
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
CONFIG_DIR = Path(__file__).with_name("configs")


@dataclass
class HeadConfig:
    """The heads on the tower's features (:mod:`.heads`).

    Attributes:
        input: ``pooled`` (the globally pooled features) or ``tokens`` (the token grid at
            ``vision.feature_index`` / ``vision.token_grid``, where the teacher's scorer reads it).
        hidden: width of one shared hidden layer (GELU) before the heads; 0 = linear heads
            (``pooled``, and ``tokens`` with ``layers: 0``, where the grid is flattened first).
        layers: with ``input: tokens``, transformer encoder layers over the tokens (0: the
            flattened-grid MLP).
        width: the transformer's width (``layers >= 1``).
        heads: its attention heads (``width`` must divide by it).
        norm: with ``input: tokens`` and ``layers: 0``, a LayerNorm over each token's channels first
            (the tower's tokens come at whatever scale its last layer gives).
        dropout: dropout on the features (and in the transformer) while training.
    """

    input: Literal["pooled", "tokens"] = "pooled"
    hidden: int = 0
    layers: int = 0
    width: int = 128
    heads: int = 4
    norm: bool = False
    dropout: float = 0.0

    def __post_init__(self):
        if self.hidden < 0:
            raise ValueError(f"head.hidden must be >= 0, got {self.hidden}")
        if self.layers < 0:
            raise ValueError(f"head.layers must be >= 0, got {self.layers}")
        if self.layers and self.input != "tokens":
            raise ValueError("head.layers needs head.input: tokens (a transformer over the token grid)")
        if self.width < 1 or self.heads < 1 or self.width % self.heads:
            raise ValueError(f"head.width ({self.width}) must be a positive multiple of head.heads ({self.heads})")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"head.dropout must be in [0, 1), got {self.dropout}")


@dataclass
class StudentConfig:
    """One student architecture.

    Attributes:
        name: architecture name.
        vision: the timm tower, its input size and crop mode (the MLLM's :class:`VisionConfig`;
            ``merge_tokens`` is unused). ``frozen: false`` trains the tower. Null with
            ``tower: teacher``: the distillation run fills in the teacher's.
        tower: ``own`` (the tower ``vision`` names, from its own start) or ``teacher`` (the teacher's
            frozen tower: its vision config and its weights, copied from the teacher's directory and
            checked equal tensor by tensor, :mod:`.teacher_tower`); a ``teacher`` tower is frozen.
        factors: the factors with an 11-way head (a set name or keys; must include
            ``visibility``). A distillation run sets it to the factors the teacher scores.
        head: the heads.
        description: what this architecture is for.
    """

    name: str
    vision: VisionConfig | None = None
    tower: Literal["own", "teacher"] = "own"
    factors: str | tuple[str, ...] = "all"
    head: HeadConfig = field(default_factory=HeadConfig)
    description: str = ""
    model_type: Literal["cleanmap_student"] = STUDENT_MODEL_TYPE

    def __post_init__(self):
        keys = resolve_factor_set(self.factors)
        if VISIBILITY_KEY not in keys:
            raise ValueError(f"factors {self.factors!r} must include {VISIBILITY_KEY!r} (S_L)")
        if self.tower == "own" and self.vision is None:
            raise ValueError("a student with its own tower needs a vision section")
        if self.tower == "teacher" and self.vision is not None and not self.vision.frozen:
            raise ValueError("tower: teacher is the teacher's frozen tower; vision.frozen must be true")

    @property
    def factor_keys(self) -> tuple[str, ...]:
        """Head order: the paper's prompt order (docs/method.md, "Task prompts"), as
        ``ScoringConfig.factor_keys`` and the teacher cache order them."""
        keys = set(resolve_factor_set(self.factors))
        return tuple(k for k in PROMPT_ORDER if k in keys)

    def to_dict(self) -> dict:
        from ..config import to_dict

        return to_dict(self)


def available_students() -> list[str]:
    """Names of the student architecture files shipped in ``cleanmap_train/distill/configs``."""
    return architecture_names(CONFIG_DIR)


def load_student_architecture(name_or_path: str | Path,
                              overrides: dict[str, Any] | list[str] | None = None) -> StudentConfig:
    """A student architecture by name (``distill/configs``) or path, strictly, with overrides
    (:func:`cleanmap_train.model.configs.read_architecture`).

    ``overrides``: nested or dotted mapping (``{"vision.image_size": 64}``) or ``["k=v"]``.
    """
    return read_architecture(StudentConfig, name_or_path, overrides, config_dir=CONFIG_DIR,
                             what="student architecture")


@dataclass
class StudentOutput:
    """``score_logits`` (B, F, 11), stored orientation; ``clear_logit`` (B,); ``loss`` when targets were given."""

    score_logits: torch.Tensor
    clear_logit: torch.Tensor
    loss: torch.Tensor | None = None


class CleanMapStudent(nn.Module):
    """Vision-only scorer: timm tower -> pooled features or token grid -> head (:mod:`.heads`) ->
    per-factor 11-way logits + "clear" logit.

    Attributes:
        config: the :class:`StudentConfig`; ``factor_keys``: head order.
        vision_tower: the timm model (``num_classes=0``).
        head: the :mod:`.heads` module.
        image_transform: PIL image (any size/mode) -> (3, S, S), the tower's timm data config.
    """

    def __init__(self, config: StudentConfig, vision_tower: nn.Module, init: str = "random"):
        super().__init__()
        if config.vision is None:
            raise ValueError(f"student {config.name!r}: no vision config (tower: teacher is filled in by "
                             "a distillation run from the teacher's directory)")
        self.config = config
        self.init = init
        self.factor_keys = config.factor_keys
        self.vision_tower = vision_tower
        self.head = self._build_head(config, vision_tower)
        self.image_transform = ImageTransform(vision_tower, config.vision)
        self.vision_tower.requires_grad_(not config.vision.frozen)
        if config.vision.frozen:
            self.vision_tower.eval()  # a frozen tower keeps its batch-norm statistics (see train())
        #: ``tower: teacher``: the teacher directory, its fingerprint and the tower's (:mod:`.teacher_tower`)
        self.tower_source: dict | None = None

    @property
    def reads_tokens(self) -> bool:
        """True when the head reads the token grid (which a frozen tower's feature cache can hold)."""
        return self.config.head.input == "tokens"

    def _build_head(self, config: StudentConfig, tower: nn.Module) -> nn.Module:
        h, f = config.head, len(config.factor_keys)
        p = next(tower.parameters())
        was_training = tower.training
        tower.eval()
        with torch.no_grad():
            x = torch.zeros(1, 3, config.vision.image_size, config.vision.image_size, dtype=p.dtype, device=p.device)
            feats = tower_tokens(tower, x, config.vision) if h.input == "tokens" else tower(x)
        tower.train(was_training)
        if h.input == "pooled":
            if feats.ndim != 2:
                raise ValueError(f"student tower {type(tower).__name__} returned features of shape "
                                 f"{tuple(feats.shape)}; expected pooled (B, C) (timm num_classes=0)")
            return PooledHead(feats.shape[1], f, h.hidden, h.dropout)
        n, c = feats.shape[1:]
        if h.layers == 0:
            return TokenMLPHead(n, c, f, h.hidden, h.dropout, norm=h.norm)
        return TokenTransformerHead(n, c, f, width=h.width, layers=h.layers, heads=h.heads, dropout=h.dropout)

    @classmethod
    def from_config(cls, config: StudentConfig, init: str = "random") -> CleanMapStudent:
        """``init="random"``: random tower; ``"pretrained"``: strict load of ``vision.pretrained_path`` or of
        the file the installed ``vision.pretrained_package`` ships (converted from ``vision.weights_format``).
        A ``tower: teacher`` student is built by :func:`.teacher_tower.student_on_teacher_tower`."""
        if init not in ("random", "pretrained"):
            raise ValueError(f"init must be 'random' or 'pretrained', got {init!r}")
        if config.tower == "teacher":
            raise ValueError(f"student {config.name!r} has tower: teacher; build it with "
                             "cleanmap_train.distill.teacher_tower.student_on_teacher_tower")
        return cls(config, create_tower(config.vision, pretrained=init == "pretrained"), init)

    @property
    def device(self) -> torch.device:
        return self.head.score_head.weight.device

    def train(self, mode: bool = True):
        super().train(mode)
        if self.config.vision.frozen:
            self.vision_tower.eval()  # a frozen tower keeps its batch-norm statistics
        return self

    def features(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) -> what the head reads: pooled (B, C) or tokens (B, N, C)."""
        p = next(self.vision_tower.parameters())
        x = pixel_values.to(device=p.device, dtype=p.dtype)
        return tower_tokens(self.vision_tower, x, self.config.vision) if self.reads_tokens else self.vision_tower(x)

    def forward(self, pixel_values: torch.Tensor | None = None,
                vision_tokens: torch.Tensor | None = None) -> StudentOutput:
        """(B, 3, S, S) images, or (B, N, C) tower tokens from a feature cache (a token-reading
        student over a frozen tower) -> :class:`StudentOutput` (``score_logits`` (B, F, 11), ``clear_logit`` (B,))."""
        if (pixel_values is None) == (vision_tokens is None):
            raise ValueError("give exactly one of pixel_values and vision_tokens")
        if vision_tokens is not None and not self.reads_tokens:
            raise ValueError("vision_tokens given to a student whose head reads pooled features")
        feats = self.features(pixel_values) if vision_tokens is None else vision_tokens.to(self.device)
        logits, clear = self.head(feats)
        return StudentOutput(logits, clear)

    def pixel_values(self, images: list) -> torch.Tensor:
        """PIL images -> (B, 3, S, S) on the model's device."""
        return torch.stack([self.image_transform(im) for im in images]).to(self.device)

    # ------------------------------------------------------------------ save / load
    def save_pretrained(self, directory: str | Path, *, scoring_config=None,
                        provenance: dict | None = None) -> Path:
        """Write ``config.json``, ``model.safetensors`` and (if given) ``scoring_config.json``.

        ``provenance`` (teacher directory and fingerprint, loss settings) is stored in
        ``config.json`` under ``"distillation"``; it is informative, not needed to load.
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        with atomic_path(d / WEIGHTS_NAME) as tmp:
            save_file(state, str(tmp), metadata={"format": "pt"})
        data = self.config.to_dict()
        data["weights"] = {"model": WEIGHTS_NAME, "init": self.init}
        if self.init == "pretrained" and self.config.vision.pretrained_package:
            data["weights"]["tower_start"] = weights_provenance(self.config.vision)  # package, version, licence
        if self.tower_source:
            data["weights"]["tower_source"] = self.tower_source  # the teacher whose tower this is
        if provenance:
            data["distillation"] = provenance
        write_json(d / CONFIG_NAME, data)
        if scoring_config is not None:
            scoring_config.save(d)
        return d

    @classmethod
    def from_pretrained(cls, directory: str | Path, trainable: bool = False) -> CleanMapStudent:
        """Open a :meth:`save_pretrained` directory (strict: missing or unexpected keys raise)."""
        d = Path(directory)
        path = d / CONFIG_NAME
        if not path.is_file():
            raise FileNotFoundError(f"{d}: not a student model directory (no {CONFIG_NAME})")
        data = read_json(path)
        if not isinstance(data, dict) or data.get("model_type") != STUDENT_MODEL_TYPE:
            raise ValueError(f"{path}: model_type is {data.get('model_type') if isinstance(data, dict) else None!r}, "
                             f"expected {STUDENT_MODEL_TYPE!r}")
        weights = data.pop("weights", None)
        data.pop("distillation", None)
        if not isinstance(weights, dict) or not weights.get("model"):
            raise ValueError(f"{path}: no 'weights' section; was it written by CleanMapStudent.save_pretrained?")
        cfg = from_dict(StudentConfig, data, source=str(path))
        if cfg.vision is None:
            raise ValueError(f"{path}: no vision section; was it written by CleanMapStudent.save_pretrained?")
        model = cls(cfg, create_tower(cfg.vision, pretrained=False), weights.get("init", "random"))
        wpath = d / weights["model"]
        if not wpath.is_file():
            raise FileNotFoundError(f"{wpath}: student weights are missing")
        try:
            state = load_file(str(wpath))
        except Exception as e:  # corrupt or truncated file
            raise ValueError(f"{wpath}: cannot read safetensors: {e}") from None
        state = _current_keys(state)
        try:
            model.load_state_dict(state, strict=True)
        except RuntimeError as e:
            raise ValueError(f"{wpath}: weights do not match the student architecture: {e}") from None
        model.tower_source = weights.get("tower_source")
        model.requires_grad_(trainable)
        if trainable:
            model.vision_tower.requires_grad_(not cfg.vision.frozen)
        return model.train(trainable)


#: The heads' parameters sat directly on the student before the heads became a module of their own.
_OLD_HEAD_PREFIXES = ("hidden.", "score_head.", "lane_clarity_head.")


def _current_keys(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A saved state dict in the current key layout (``head.`` prefixed heads; older directories
    held ``score_head.*`` at the top level)."""
    return {(f"head.{k}" if k.startswith(_OLD_HEAD_PREFIXES) else k): v for k, v in state.items()}


def count_parameters(module: nn.Module) -> int:
    """All parameters of ``module`` (trainable or not)."""
    return sum(p.numel() for p in module.parameters())
