"""The ``distill:`` section of a distillation recipe (the targets:
docs/method.md, "Answer scoring from logits" and "Lane clarity C_L and S_L").

A recipe with top-level ``kind: distill`` trains a student through the same ``cleanmap train``
entry point and accelerate loop as the MLLM; this section says which teacher it learns from and
how the loss mixes the teacher's distributions with the labels::

    loss = kd_ratio * T^2 * KL(teacher_T || student_T) + (1 - kd_ratio) * CE(labels)
           + clarity_logit_weight * (clear_logit - logit(C_L_teacher))^2

The section is registered with the ``distill`` training kind (:mod:`.kind`), through which the
recipe parses it; kept free of heavy imports, so reading a recipe loads no model code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..factors import FACTOR_SETS, resolve_factor_set


@dataclass
class DistillSection:
    """Teacher, cache and loss settings of a distillation run.

    Attributes:
        teacher: (required) an exported scorer directory (``cleanmap export`` output, or any directory
            :func:`cleanmap_train.scoring.load_scorer` opens). Frozen and run in inference mode, once per image.
        kd_ratio: weight of the distillation term; ``1 - kd_ratio`` weighs the cross-entropy on
            the labels (rows without a label for a factor contribute no CE for it).
        clarity_logit_weight: weight of the squared error between the student's clear logit and
            the teacher's C_L on the log-odds scale (:func:`.losses.clarity_logit_mse`), so the
            student's S_L = round(10 C_L) rounds like the teacher's; 0 leaves the term out.
        temperature: T of the softened distributions; the KL term is multiplied by T^2 so its
            gradients keep their scale when T changes (Hinton et al. 2015).
        cache_dir: where the teacher's distributions are cached (default ``OUTPUT_DIR/teacher_cache``);
            entries are keyed by teacher fingerprint, dataset fingerprint and image id, so a
            shared directory serves several runs.
        factors_set: the factors the student learns (default: the teacher's scoring config).
        teacher_batch_size: images per teacher forward while the cache is filled (default: the
            teacher's scoring config).
        teacher_dtype: dtype the teacher is run in while caching (``auto``: its own).
        extra_data: saved datasets of unlabeled images (``id``, ``image``) scored by the teacher and
            added to the training images for the distillation terms (no cross-entropy): synthetic
            images of other seeds, degraded copies of training-side photos. Never held-out images.
    """

    teacher: str | None = None
    kd_ratio: float = 0.9
    temperature: float = 2.0
    clarity_logit_weight: float = 0.0
    cache_dir: str | None = None
    factors_set: str | list[str] | None = None
    teacher_batch_size: int | None = None
    teacher_dtype: Literal["auto", "float32", "bfloat16", "float16"] = "auto"
    extra_data: list[str] = field(default_factory=list)

    def __post_init__(self):
        if not self.teacher:
            raise ValueError("kind: distill needs distill.teacher (an exported scorer directory)")
        if not 0.0 <= self.kd_ratio <= 1.0:
            raise ValueError(f"distill.kd_ratio must be in [0, 1], got {self.kd_ratio}")
        if not self.temperature > 0.0:
            raise ValueError(f"distill.temperature must be > 0, got {self.temperature}")
        if not self.clarity_logit_weight >= 0.0:
            raise ValueError(f"distill.clarity_logit_weight must be >= 0, got {self.clarity_logit_weight}")
        if self.teacher_batch_size is not None and self.teacher_batch_size < 1:
            raise ValueError(f"distill.teacher_batch_size must be >= 1 or null, got {self.teacher_batch_size}")
        if self.factors_set is not None:
            if isinstance(self.factors_set, str) and self.factors_set not in FACTOR_SETS:
                raise ValueError(f"distill.factors_set {self.factors_set!r}: not one of {', '.join(FACTOR_SETS)}")
            resolve_factor_set(self.factors_set if isinstance(self.factors_set, str) else tuple(self.factors_set))
