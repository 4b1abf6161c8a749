"""The distillation loss over the score distributions of docs/method.md, "Answer scoring from logits".

Per image, the teacher gives one 11-way distribution P(S_f = i) per factor and C_L; the student
gives logits for the same. With temperature T (both sides softened: teacher p^(T) =
softmax(log p / T), student q^(T) = softmax(z / T); C_L as a two-way distribution
[C_L, 1 - C_L] softened the same way through its logit):

    kd = T^2 * mean over the F factor heads and the C_L head of KL(p^(T) || q^(T))
    ce = mean over the labelled (image, factor) pairs of -log q(label)   (+ BCE of the C_L label)
    clarity = mean over images of (clear_logit - logit(C_L_teacher))^2   (C_L clamped to [1e-4, 1 - 1e-4])
    loss = kd_ratio * kd + (1 - kd_ratio) * ce + clarity_logit_weight * clarity

The ``clarity`` term is on what DPCS is made of: S_L = round(10 C_L) enters the piecewise DPCS
directly (docs/method.md, "Lane clarity C_L and S_L"), and the two-way KL of C_L is flat where C_L
is near 0 or 1 (a logit error of 1 there moves the KL very little); the squared log-odds error
weighs every image's C_L alike, so the student's S_L rounds like the teacher's.

T^2 keeps the gradient scale of the KL term independent of T (Hinton et al. 2015). Labels are
optional per image and factor ("where the dataset has them"); a batch without labels has ce = 0.
The KL uses ``torch.nn.functional.kl_div`` (0 * log 0 = 0, so teacher zeros are fine).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

#: Label value meaning "no label for this factor / this image".
NO_LABEL = -1
#: C_L is clamped into [EPS, 1 - EPS] before its logit is taken (a cached 0 or 1 has no finite logit).
CLARITY_EPS = 1e-6
#: C_L is clamped into [EPS, 1 - EPS] before the log-odds target of the clarity term: |target| <= 9.2,
#: so a saturated teacher C_L does not dominate the squared error.
CLARITY_LOGIT_EPS = 1e-4


@dataclass
class DistillLoss:
    """``loss`` = kd_ratio * ``kd`` + (1 - kd_ratio) * ``ce`` + clarity_logit_weight * ``clarity``;
    ``n_labels`` labelled terms in ``ce``."""

    loss: torch.Tensor
    kd: torch.Tensor
    ce: torch.Tensor
    n_labels: int
    clarity: torch.Tensor | None = None


def softened_teacher(teacher_probs: torch.Tensor, temperature: float) -> torch.Tensor:
    """p^(T) = softmax(log p / T) over the last dimension (T = 1 returns p renormalised)."""
    logp = torch.log(teacher_probs.clamp(min=0.0))
    return torch.softmax(logp / temperature, dim=-1)


def kd_kl(teacher_probs: torch.Tensor, student_logits: torch.Tensor, temperature: float = 1.0) -> torch.Tensor:
    """KL(p^(T) || q^(T)) per distribution, *without* the T^2 factor.

    Args:
        teacher_probs: (..., K) teacher probabilities (rows sum to 1; zeros allowed).
        student_logits: (..., K) student logits.
        temperature: T > 0.
    Returns:
        (...) KL divergences in nats (>= 0; 0 when the student's softmax equals the teacher).
    """
    if teacher_probs.shape != student_logits.shape:
        raise ValueError(f"teacher {tuple(teacher_probs.shape)} and student {tuple(student_logits.shape)} shapes differ")
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    target = softened_teacher(teacher_probs.to(student_logits.dtype), temperature)
    log_q = torch.log_softmax(student_logits / temperature, dim=-1)
    return F.kl_div(log_q, target, reduction="none").sum(-1)


def clarity_logits(c_l: torch.Tensor) -> torch.Tensor:
    """C_L in (0, 1) -> the two-way logits [logit(C_L), 0] of ("clear", "unclear")."""
    c = c_l.clamp(CLARITY_EPS, 1.0 - CLARITY_EPS)
    return torch.stack([torch.log(c) - torch.log1p(-c), torch.zeros_like(c)], dim=-1)


def clarity_kd_kl(teacher_c_l: torch.Tensor, student_clear_logit: torch.Tensor,
                  temperature: float = 1.0) -> torch.Tensor:
    """KL between the softened Bernoulli distributions of C_L: (B,) teacher C_L, (B,) student logit -> (B,)."""
    teacher = torch.softmax(clarity_logits(teacher_c_l.to(student_clear_logit.dtype)) / temperature, dim=-1)
    student = torch.stack([student_clear_logit, torch.zeros_like(student_clear_logit)], dim=-1)
    return F.kl_div(torch.log_softmax(student / temperature, dim=-1), teacher, reduction="none").sum(-1)


def clarity_logit_mse(teacher_c_l: torch.Tensor, student_clear_logit: torch.Tensor) -> torch.Tensor:
    """(clear_logit - logit(C_L_teacher))^2 per image: (B,) teacher C_L, (B,) student logit -> (B,).

    The teacher's C_L is clamped into [:data:`CLARITY_LOGIT_EPS`, 1 - :data:`CLARITY_LOGIT_EPS`]
    first (a cached 0 or 1 has no finite logit). Its gradient in the student's logit is
    2 (clear_logit - target): positive when the student is above the teacher's log-odds.
    """
    c = teacher_c_l.to(student_clear_logit.dtype).clamp(CLARITY_LOGIT_EPS, 1.0 - CLARITY_LOGIT_EPS)
    return (student_clear_logit - torch.logit(c)) ** 2


def distillation_loss(score_logits: torch.Tensor, clear_logit: torch.Tensor, teacher_probs: torch.Tensor,
                      teacher_c_l: torch.Tensor, *, kd_ratio: float, temperature: float,
                      labels: torch.Tensor | None = None,
                      clarity_labels: torch.Tensor | None = None,
                      clarity_logit_weight: float = 0.0) -> DistillLoss:
    """The loss of one batch.

    Args:
        score_logits: (B, F, 11) student logits; clear_logit: (B,) student logit of "clear".
        teacher_probs: (B, F, 11) teacher P(S_f = i), same factor order and orientation.
        teacher_c_l: (B,) teacher C_L.
        kd_ratio: weight of the KD term in [0, 1].
        temperature: T > 0.
        labels: (B, F) integer labels 0..10 or :data:`NO_LABEL`.
        clarity_labels: (B,) 1 ("clear"), 0 ("unclear") or :data:`NO_LABEL`.
        clarity_logit_weight: weight (>= 0) of the mean :func:`clarity_logit_mse`; 0 leaves it out.
    """
    if not 0.0 <= kd_ratio <= 1.0:
        raise ValueError(f"kd_ratio must be in [0, 1], got {kd_ratio}")
    if clarity_logit_weight < 0:
        raise ValueError(f"clarity_logit_weight must be >= 0, got {clarity_logit_weight}")
    kl = kd_kl(teacher_probs, score_logits, temperature)                      # (B, F)
    kl_c = clarity_kd_kl(teacher_c_l, clear_logit, temperature)               # (B,)
    kd = temperature ** 2 * torch.cat([kl, kl_c[:, None]], dim=1).mean()
    ce_sum = score_logits.new_zeros(())
    n = 0
    if labels is not None:
        mask = labels != NO_LABEL
        if bool((mask & ((labels < 0) | (labels >= score_logits.shape[-1]))).any()):
            raise ValueError(f"labels must be in 0..{score_logits.shape[-1] - 1} or {NO_LABEL}")
        if mask.any():
            ce_sum = ce_sum + F.cross_entropy(score_logits[mask], labels[mask].long(), reduction="sum")
            n += int(mask.sum())
    if clarity_labels is not None:
        mask = clarity_labels != NO_LABEL
        if bool((mask & (clarity_labels != 0) & (clarity_labels != 1)).any()):
            raise ValueError(f"clarity_labels must be 0, 1 or {NO_LABEL}")
        if mask.any():
            ce_sum = ce_sum + F.binary_cross_entropy_with_logits(
                clear_logit[mask], clarity_labels[mask].to(clear_logit.dtype), reduction="sum")
            n += int(mask.sum())
    ce = ce_sum / max(n, 1)
    loss = kd_ratio * kd + (1.0 - kd_ratio) * ce
    clarity = clarity_logit_mse(teacher_c_l, clear_logit).mean()
    if clarity_logit_weight:
        loss = loss + clarity_logit_weight * clarity
    return DistillLoss(loss, kd.detach(), ce.detach(), n, clarity.detach())
