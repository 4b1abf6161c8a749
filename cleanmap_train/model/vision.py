"""The vision tower and its preprocessing (MiniGPT-v2's visual front end, as CleanMAP uses it).

``timm.create_model`` builds the tower (paper: EVA-CLIP ViT-g/14, 39 blocks, at 448 px; position
embeddings of 224-px weights are resized to the 448-px grid when they load). Its tokens are read
from ``forward_features``: a ViT gives (B, prefix + N, C), normalised by the tower's final
LayerNorm (MiniGPT-v2's ``ln_vision`` when ``vision.ln_vision_eps`` is set), and the CLS/prefix
tokens are dropped; a conv net gives a feature map (B, C, H, W) that is flattened to (B, H*W, C)
in raster order. Then every ``merge_tokens`` adjacent tokens are concatenated:
(B, N, C) -> (B, N/4, 4C).
"""

from __future__ import annotations

from pathlib import Path

import timm
import torch
import torch.nn.functional as F
from PIL import Image
from timm.layers import resample_abs_pos_embed
from torch import nn

from .configs import VisionConfig
from .packaged_weights import PackagedWeightsError, convert_keys, file_sha256, find_package_weights


def torch_dtype(name: str) -> torch.dtype:
    return {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}[name]


def create_tower(cfg: VisionConfig, pretrained: bool) -> nn.Module:
    """A timm tower without classifier head; random init or a strict load of the pretrained weights
    (``vision.pretrained_path``, or the file that ``vision.pretrained_package`` ships).

    The file's keys are converted from ``vision.weights_format`` to timm's names, ``drop_keys``
    removed, and everything else must match: missing, unexpected or misshapen tensors raise
    ``ValueError`` naming the file; nothing is downloaded.
    """
    kwargs = dict(cfg.timm_kwargs, num_classes=0)
    if not pretrained:
        tower = timm.create_model(cfg.model_name, pretrained=False, **kwargs)
    else:
        path = pretrained_weights_file(cfg)
        try:
            state = timm.models.load_state_dict(str(path), weights_only=True)  # never unpickle
        except Exception as e:  # noqa: BLE001 - corrupt, truncated, empty or foreign file
            why = " ".join(str(e).split())[:300] or type(e).__name__
            size = path.stat().st_size if path.is_file() else 0
            error = PackagedWeightsError if cfg.pretrained_package else ValueError
            raise error(f"vision weights {path} ({size} bytes): cannot read weights: {why}") from None
        with torch.device("meta"):  # the target's structure and grid, without allocating a tower
            ref = timm.create_model(cfg.model_name, pretrained=False, **kwargs)
        state = convert_keys(cfg.weights_format, state, ref, f"vision weights {path}")
        state = {k: v for k, v in state.items() if not any(k.startswith(p) for p in cfg.drop_keys)}
        if not cfg.pos_embed_antialias and "pos_embed" in state:
            if getattr(ref, "pos_embed", None) is not None and state["pos_embed"].shape != ref.pos_embed.shape:
                state["pos_embed"] = resample_pos_embed(state["pos_embed"], ref)
        # The state dict goes through timm's own loader so the architecture's checkpoint filter
        # (format conversion, position-embedding interpolation) runs; num_classes/classifier
        # are overlaid so timm keeps the load strict instead of silently dropping a head.
        overlay = {"state_dict": state, "source": "", "num_classes": 0, "classifier": None}
        try:
            tower = timm.create_model(cfg.model_name, pretrained=True, pretrained_cfg_overlay=overlay,
                                      pretrained_strict=True, **kwargs)
        except RuntimeError as e:
            raise ValueError(f"vision weights {path}: weights do not match {cfg.model_name} "
                             f"(missing, unexpected or misshapen keys): {' '.join(str(e).split())[:600]}") from None
    if cfg.ln_vision_eps is not None:
        use_ln_vision(tower, cfg)
    return tower.to(torch_dtype(cfg.dtype))


def pretrained_weights_file(cfg: VisionConfig) -> Path:
    """The local weights file of ``init="pretrained"``: ``vision.pretrained_path`` or the file of the
    installed ``vision.pretrained_package``."""
    if cfg.pretrained_package:
        return find_package_weights(cfg.pretrained_package).file
    if not cfg.pretrained_path:
        raise ValueError("init='pretrained' needs vision.pretrained_path (a local weights file), "
                         "vision.pretrained_package (an installed package that ships one) or init_from "
                         "(a model directory, e.g. from `cleanmap model import-minigptv2`); "
                         "use init='random' for an explicitly random tower")
    path = Path(cfg.pretrained_path)
    if not path.is_file():
        raise FileNotFoundError(f"vision.pretrained_path {path}: no such file")
    return path


def weights_provenance(cfg: VisionConfig) -> dict[str, str] | None:
    """Package, version, licence, file and the file's SHA-256 of a packaged tower (for config.json,
    the model card, and the check that a saved model opens with the tower it was trained with)."""
    if not cfg.pretrained_package:
        return None
    source = find_package_weights(cfg.pretrained_package)
    return dict(source.to_dict(), sha256=file_sha256(source.file))


def use_ln_vision(tower: nn.Module, cfg: VisionConfig) -> None:
    """Make the tower's final LayerNorm MiniGPT-v2's ``ln_vision`` (its epsilon; weights kept).

    MiniGPT-v2 applies ``LayerNorm(1408)`` (eps 1e-5) to all tokens of the EVA tower's last
    block; a timm ViT ends ``forward_features`` with such a LayerNorm (``norm``, eps 1e-6).
    """
    norm = getattr(tower, "norm", None)
    width = getattr(tower, "num_features", None)
    if not isinstance(norm, nn.LayerNorm) or tuple(norm.normalized_shape) != (width,):
        raise ValueError(f"vision.ln_vision_eps is set but {cfg.model_name} has no final LayerNorm "
                         f"'norm' over its {width} features (got {type(norm).__name__})")
    norm.eps = cfg.ln_vision_eps


def resample_pos_embed(pos_embed: torch.Tensor, tower: nn.Module) -> torch.Tensor:
    """(1, prefix + h*w, C) position embeddings of a square grid -> the tower's grid, float32.

    As MiniGPT-v2's ``interpolate_pos_embed``: prefix (CLS) rows kept, the grid resized bicubic
    with ``align_corners=False`` and no antialiasing, in float32 (timm's
    ``resample_abs_pos_embed`` with ``antialias=False``).
    """
    prefix = 0 if getattr(tower, "no_embed_class", False) else getattr(tower, "num_prefix_tokens", 1)
    return resample_abs_pos_embed(pos_embed.float(), new_size=list(tower.patch_embed.grid_size),
                                  num_prefix_tokens=prefix, interpolation="bicubic", antialias=False)


def tower_features(tower: nn.Module, pixel_values: torch.Tensor, cfg: VisionConfig | None = None) -> torch.Tensor:
    """(B, 3, H, W) -> the tower's features: ``forward_features`` (B, prefix + N, C) or (B, C, h, w),
    or with ``cfg.feature_index`` that entry of ``forward_intermediates`` (an earlier conv stage;
    the blocks after it are not run)."""
    if cfg is None or cfg.feature_index is None:
        return tower.forward_features(pixel_values)
    return tower.forward_intermediates(pixel_values, indices=[cfg.feature_index], intermediates_only=True,
                                       stop_early=True)[0]


def features_to_tokens(tower: nn.Module, feats: torch.Tensor, cfg: VisionConfig | None = None) -> torch.Tensor:
    """Tower features -> patch tokens (B, N, C): a conv map pooled to ``cfg.token_grid`` (if set)
    and flattened in raster order, a ViT's CLS/prefix tokens dropped."""
    if feats.ndim == 4:  # conv feature map (B, C, H, W) -> (B, H*W, C)
        if cfg is not None and cfg.token_grid is not None:
            feats = F.adaptive_avg_pool2d(feats, cfg.token_grid)
        return feats.flatten(2).transpose(1, 2)
    if feats.ndim == 3:  # ViT tokens (B, prefix + N, C)
        return feats[:, getattr(tower, "num_prefix_tokens", 0):]
    raise ValueError(f"vision tower returned features of shape {tuple(feats.shape)}; expected 3 or 4 dims")


def tower_tokens(tower: nn.Module, pixel_values: torch.Tensor, cfg: VisionConfig | None = None) -> torch.Tensor:
    """(B, 3, H, W) -> patch tokens (B, N, C), CLS/prefix tokens dropped, feature maps flattened."""
    return features_to_tokens(tower, tower_features(tower, pixel_values, cfg), cfg)


def merge_adjacent_tokens(tokens: torch.Tensor, merge: int) -> torch.Tensor:
    """(B, N, C) -> (B, N / merge, merge * C): concatenate ``merge`` consecutive tokens (MiniGPT-v2)."""
    b, n, c = tokens.shape
    if n % merge:
        raise ValueError(f"{n} visual tokens cannot be merged in groups of {merge}; change image_size")
    return tokens.reshape(b, n // merge, merge * c)


def tower_geometry(tower: nn.Module, cfg: VisionConfig) -> tuple[int, int]:
    """(merged tokens per image, merged width) from one zero image (works on the meta device).

    Runs in eval mode (restored afterwards) so batch-norm statistics are not touched.
    """
    p = next(tower.parameters())
    x = torch.zeros(1, 3, cfg.image_size, cfg.image_size, dtype=p.dtype, device=p.device)
    was_training = tower.training
    tower.eval()
    with torch.no_grad():
        merged = merge_adjacent_tokens(tower_tokens(tower, x, cfg), cfg.merge_tokens)
    tower.train(was_training)
    return merged.shape[1], merged.shape[2]


class ImageTransform:
    """PIL image of any size/mode -> float tensor (3, S, S), normalised with the tower's mean/std.

    Built from timm's data config of the tower (``resolve_model_data_config``) with the input
    size of the architecture; picklable, so data-loader workers can use it.
    """

    def __init__(self, tower: nn.Module, cfg: VisionConfig):
        data_cfg = timm.data.resolve_model_data_config(tower)
        data_cfg.update(input_size=(3, cfg.image_size, cfg.image_size), crop_pct=1.0, crop_mode=cfg.crop_mode)
        if cfg.input_mean is not None:  # the weights' own normalisation, where timm's config is not it
            data_cfg.update(mean=tuple(cfg.input_mean), std=tuple(cfg.input_std))
        self.data_config = data_cfg
        self.transform = timm.data.create_transform(**data_cfg, is_training=False)

    def __call__(self, image: Image.Image) -> torch.Tensor:
        if not isinstance(image, Image.Image):
            raise TypeError(f"image_transform expects a PIL.Image, got {type(image).__name__}")
        return self.transform(image.convert("RGB"))

    def __repr__(self) -> str:
        return f"ImageTransform({self.data_config})"
