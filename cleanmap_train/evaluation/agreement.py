"""How far a distilled student agrees with its teacher, image by image (docs/method.md, "Answer
scoring from logits", "Lane clarity C_L and S_L", "GCS and DPCS").

Both sides are scored rows of the same images (``cleanmap score`` rows: ``distributions`` per
factor in the stored orientation, ``c_l``, ``visibility`` = S_L, ``dpcs``), so the figures compare
what the fusion sees, after VACW, the ceiling and the piecewise DPCS:

* ``dpcs_srcc``: Spearman correlation of the student's DPCS with the teacher's;
* ``expected_score_srcc``: per factor, Spearman of E[S_f] = sum_i i P(S_f = i) (the raw outputs
  before VACW and the ceiling); ``min_factor_srcc`` the lowest of them;
* ``s_l_equal``: the share of images whose S_L (``visibility``, round(10 C_L) on the paper's
  route) equals the teacher's. S_L enters DPCS directly, so one step of S_L moves DPCS by up to
  one point; a rank correlation alone does not show it.
* ``upload_equal``: the share of images where both make the same upload decision, DPCS >= 7 (the
  paper's update threshold, :data:`UPLOAD_THRESHOLD`) or not: the decision a vehicle acts on.

A correlation is None where it is undefined (a constant side, fewer than two images).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .metrics import srcc_or_none

ANSWERS = np.arange(11)
#: The update threshold the paper recommends on a confidence (docs/method.md, "GCS and DPCS": 7.0).
UPLOAD_THRESHOLD = 7.0


def expected_scores(rows: Sequence[Mapping], key: str) -> np.ndarray:
    """(N,) E[S] of factor ``key``'s 11-way distribution in each row (stored orientation)."""
    return np.array([np.dot(r["distributions"][key], ANSWERS) for r in rows], np.float64)


def student_agreement(teacher_rows: Sequence[Mapping], student_rows: Sequence[Mapping],
                      keys: Sequence[str]) -> dict:
    """Agreement of ``student_rows`` with ``teacher_rows`` (same images, same order).

    Returns ``n``, ``dpcs_srcc``, ``expected_score_srcc`` (key -> SRCC or None),
    ``min_factor_srcc``, ``s_l_equal`` and ``upload_equal`` (shares in [0, 1]).
    """
    if len(teacher_rows) != len(student_rows):
        raise ValueError(f"{len(teacher_rows)} teacher rows and {len(student_rows)} student rows")
    if not teacher_rows:
        raise ValueError("no image was scored by both the teacher and the student")
    factors = {k: srcc_or_none(expected_scores(student_rows, k), expected_scores(teacher_rows, k)) for k in keys}
    dpcs = srcc_or_none(np.array([r["dpcs"] for r in student_rows], np.float64),
                        np.array([r["dpcs"] for r in teacher_rows], np.float64))
    pairs = list(zip(student_rows, teacher_rows, strict=True))
    s_l = np.mean([int(s["visibility"]) == int(t["visibility"]) for s, t in pairs])
    upload = np.mean([(s["dpcs"] >= UPLOAD_THRESHOLD) == (t["dpcs"] >= UPLOAD_THRESHOLD) for s, t in pairs])
    return {"n": len(teacher_rows), "dpcs_srcc": dpcs, "expected_score_srcc": factors,
            "min_factor_srcc": min((v for v in factors.values() if v is not None), default=None),
            "s_l_equal": float(s_l), "upload_equal": float(upload),
            "teacher_upload_share": float(np.mean([t["dpcs"] >= UPLOAD_THRESHOLD for t in teacher_rows]))}


def agreement_by_id(teacher: Mapping[str, Mapping], student: Mapping[str, Mapping], keys: Sequence[str]) -> dict:
    """:func:`student_agreement` over the ids both sides scored (rows keyed by image id)."""
    ids = sorted(set(teacher) & set(student))
    if not ids:
        raise ValueError("no image was scored by both the teacher and the student")
    return student_agreement([teacher[i] for i in ids], [student[i] for i in ids], keys)
