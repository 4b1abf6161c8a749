"""What the teacher gives a distillation dataset: its score distributions and C_L per image, in
row order (docs/method.md, "Answer scoring from logits").

The teacher cache (:mod:`.teacher`) produces them and the distillation dataset (:mod:`.data`)
reads them; this module is what both share, so neither imports the other for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TeacherTargets:
    """The teacher's outputs for the rows of one dataset, in row order.

    Attributes:
        ids: image ids (the dataset's ``id`` column, as strings).
        factor_keys: factor order of the second axis of ``distributions``.
        distributions: (N, F, 11) P(stored value = i) per factor.
        c_l: (N,) lane-clarity confidence C_L.
    """

    ids: tuple[str, ...]
    factor_keys: tuple[str, ...]
    distributions: np.ndarray
    c_l: np.ndarray
