"""A student on the teacher's own eye: the teacher's frozen tower, copied and checked equal.

An exported teacher's vision tower is fixed (frozen in the paper's recipe: docs/method.md, "Features
computed once"), so its tokens are a fixed function of the image and the teacher's answers are a function of those tokens. A
``tower: teacher`` student (:class:`~.student.StudentConfig`) takes the teacher's vision config
(model, input side, crop, normalisation, the feature map and token grid it reads) and its tower
weights from the teacher's directory, tensor by tensor, and is refused unless every tensor is
equal bit for bit; only its head learns. Its tower then has the same fingerprint as the teacher's
(:func:`cleanmap_train.train.feature_cache.tower_fingerprint`), so the tokens the teacher's training
cached for its images are the student's inputs as they are.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from ..config import ConfigError
from ..model.vision import create_tower
from ..scoring.model_dir import MLLM_MODEL_TYPE, read_model_config
from .student import CleanMapStudent, StudentConfig


def teacher_tower_mismatches(student_tower: torch.nn.Module, teacher_tower: torch.nn.Module) -> list[str]:
    """Names of the tensors (parameters and buffers) where the two towers differ in name, shape,
    dtype or any bit; empty when they are the same tower."""
    a, b = student_tower.state_dict(), teacher_tower.state_dict()
    bad = sorted(set(a) ^ set(b))
    for name in sorted(set(a) & set(b)):
        x, y = a[name], b[name]
        if x.shape != y.shape or x.dtype != y.dtype or not torch.equal(x.cpu(), y.cpu()):
            bad.append(name)
    return bad


def student_on_teacher_tower(config: StudentConfig, teacher_dir: str | Path) -> CleanMapStudent:
    """A :class:`CleanMapStudent` whose tower is the teacher's (vision config and weights), frozen,
    with a fresh head (``config.head``); ``tower_source`` names the teacher and the tower's fingerprint.

    Raises :class:`~cleanmap_train.config.ConfigError` when the teacher is not an MLLM directory
    (only its tower can be shared) or its tower does not copy bit for bit.
    """
    from ..model.mllm import CleanMapModel
    from ..train.feature_cache import tower_fingerprint

    d = Path(teacher_dir)
    model_type = read_model_config(d)["model_type"]
    if model_type != MLLM_MODEL_TYPE:
        raise ConfigError(f"{d}: model_type {model_type!r}; a tower: teacher student shares an MLLM teacher's "
                          f"frozen tower ({MLLM_MODEL_TYPE!r}); use a student with its own tower")
    teacher = CleanMapModel.from_pretrained(d)
    # an exported teacher's tower is fixed (even one its training tuned): the student keeps it frozen
    cfg = dataclasses.replace(config, vision=dataclasses.replace(teacher.config.vision, frozen=True))
    tower = create_tower(cfg.vision, pretrained=False)
    tower.load_state_dict(teacher.vision_tower.state_dict(), strict=True)
    bad = teacher_tower_mismatches(tower, teacher.vision_tower)
    if bad:
        raise ConfigError(f"{d}: the copied tower differs from the teacher's in {len(bad)} tensor(s), "
                          f"first {bad[0]!r}")
    student = CleanMapStudent(cfg, tower, init="teacher")
    student.tower_source = {"teacher": str(d), "tower_fingerprint": tower_fingerprint(student),
                            "teacher_tower_fingerprint": tower_fingerprint(teacher)}
    if student.tower_source["tower_fingerprint"] != student.tower_source["teacher_tower_fingerprint"]:
        raise ConfigError(f"{d}: the student's tower fingerprint differs from the teacher's (its vision "
                          "config or image transform is not the teacher's)")
    return student
