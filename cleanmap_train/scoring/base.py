"""What every scorer shares: device and dtype placement, the model's image transform, and rows.

A scorer (the MLLM's :class:`~cleanmap_train.scoring.Scorer`, the student's
:class:`~cleanmap_train.distill.scorer.StudentScorer`) implements only ``distributions``; the rows
come from :func:`cleanmap_train.scoring.rows.score_rows` for both, so a row means the same
whichever model wrote it. The score runner, export and the benchmarks use this surface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import torch

from .rows import BatchedRows
from .settings import ScoringConfig

#: ``ScoringConfig.dtype`` names -> torch dtypes ("auto" keeps the model's own).
TORCH_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda if available else cpu; anything else as given."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


class BaseScorer(BatchedRows, ABC):
    """Places ``model`` on the config's device and dtype in eval mode, and turns images into rows.

    Args:
        model: a module with an ``image_transform`` (PIL image -> (3, S, S) tensor).
        config: the :class:`ScoringConfig` (default: the paper's settings).
        device: overrides ``config.device``.
        place: False scores ``model`` where and as it is: its device, dtypes and train/eval mode
            are left alone (``device`` defaults to that of its first parameter, and
            ``config.dtype`` must be ``auto``). Training's held-out evaluation scores the model
            it is training this way, and sets and restores the mode itself.
    """

    def __init__(self, model, config: ScoringConfig | None = None, device: str | torch.device | None = None,
                 *, place: bool = True):
        self.config = config or ScoringConfig()
        if not place:
            if self.config.dtype != "auto":
                raise ValueError(f"a scorer that leaves the model in place keeps its dtypes; "
                                 f"got dtype {self.config.dtype!r}, expected 'auto'")
            self.device = torch.device(device) if device is not None else next(model.parameters()).device
            self.model = model
            return
        self.device = torch.device(device) if device is not None else resolve_device(self.config.device)
        model = model.to(self.device)
        if self.config.dtype != "auto":
            model = model.to(TORCH_DTYPES[self.config.dtype])
        self.model = model.eval()

    @abstractmethod
    def distributions(self, pixel_values: torch.Tensor) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """``({factor key: (B, 11) P(answer = i)}, (B,) C_L)`` as float64 numpy arrays."""

    @property
    def image_transform(self):
        """PIL image -> (3, S, S) float tensor on the CPU: the model's own transform, a picklable
        object that the score runner's DataLoader workers apply (:mod:`.runner`)."""
        return self.model.image_transform

    def placed(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """A batch on the scorer's device (asynchronously from pinned memory)."""
        return pixel_values.to(self.device, non_blocking=pixel_values.is_pinned())

    def pixel_values(self, images: list) -> torch.Tensor:
        """PIL images -> (B, 3, S, S) on the scorer's device (the model's own transform)."""
        return torch.stack([self.image_transform(im) for im in images]).to(self.device)
