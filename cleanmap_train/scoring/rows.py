"""From answer distributions and C_L to the output row of one image (docs/method.md,
"Answer scoring from logits" to "GCS and DPCS").

Pure array code over a batch; the confidence math itself lives in :mod:`cleanmap_train.confidence`.

* Distributions are stored in the *stored* orientation of each factor (index i = P(value = i)):
  the degradation prompt asks for the lane condition (higher = better), so its answer
  distribution is reversed to a severity distribution (``severity = 10 - answer``).
* Severity factors: S_f = E[S_f] * (1 - C_L) (VACW), final score ceil(S_f) in 0..10.
* Visibility S_L: ``c_l`` route (the paper's) round(10 * C_L); ``distribution`` route (ours)
  round(E[answer]) of the visibility prompt, halves up. VACW never applies to S_L.
* GCS and DPCS from the final integer scores, with the config's factor set, weights and variant.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .. import confidence as conf
from ..factors import FACTORS, NUM_ANSWERS, VISIBILITY_KEY
from .settings import ScoringConfig

#: Decimals kept for probabilities in the written rows (far below the 1e-4 export tolerance).
PROB_DECIMALS = 8


def stored_distribution(key: str, answer_probs: np.ndarray) -> np.ndarray:
    """(..., 11) distribution over the prompt's answers -> over the stored value of factor ``key``."""
    p = np.asarray(answer_probs, dtype=np.float64)
    if p.shape[-1] != NUM_ANSWERS:
        raise ValueError(f"{key}: expected {NUM_ANSWERS} answer probabilities, got shape {p.shape}")
    return p[..., ::-1] if FACTORS[key].converts_answer else p


def visibility_score(c_l: np.ndarray, visibility_probs: np.ndarray | None, route: str) -> np.ndarray:
    """S_L per image: round(10 * C_L) (``c_l``) or round(E[S]) of the visibility prompt (``distribution``)."""
    if route == "c_l":
        return conf.lane_score(c_l)
    if route == "distribution":
        if visibility_probs is None:
            raise ValueError("visibility_route 'distribution' needs the visibility prompt's distribution")
        return np.floor(conf.expected_score(visibility_probs) + 0.5)
    raise ValueError(f"unknown visibility_route {route!r}")


def score_rows(answer_probs: Mapping[str, np.ndarray], c_l: np.ndarray, config: ScoringConfig) -> list[dict]:
    """Rows (without ``id``) for a batch of images.

    Args:
        answer_probs: factor key -> (B, 11) P(answer = i) on the prompt's own scale, for every
            key of ``config.factor_keys``.
        c_l: (B,) lane-clarity confidence C_L in (0, 1).
        config: the scoring config.
    Returns:
        one dict per image: ``factors`` (key -> int), ``distributions`` (key -> 11 floats, stored
        orientation), ``c_l``, ``visibility`` (= ``factors["visibility"]``), ``gcs``, ``dpcs``.
    """
    c_l = np.asarray(c_l, dtype=np.float64)
    keys = config.factor_keys
    missing = [k for k in keys if k not in answer_probs]
    if missing:
        raise ValueError(f"no answer distribution for factor(s) {missing}")
    dists = {k: stored_distribution(k, answer_probs[k]) for k in keys}
    finals: dict[str, np.ndarray] = {}
    for k in keys:
        if k != VISIBILITY_KEY:
            finals[k] = conf.ceil_score(conf.vacw_score(dists[k], c_l))
    s_l = visibility_score(c_l, dists.get(VISIBILITY_KEY), config.visibility_route)
    finals[VISIBILITY_KEY] = s_l.astype(np.int64)
    out = conf.confidence_scores(finals, factor_set=keys, weights=config.weights, variant=config.variant)
    gcs, dpcs = np.broadcast_to(out["gcs"], c_l.shape), np.broadcast_to(out["dpcs"], c_l.shape)
    rows = []
    for b in range(c_l.shape[0]):
        rows.append({
            "factors": {k: int(finals[k][b]) for k in keys},
            "distributions": {k: [round(float(x), PROB_DECIMALS) for x in dists[k][b]] for k in keys},
            "c_l": float(c_l[b]),
            "visibility": int(finals[VISIBILITY_KEY][b]),
            "gcs": float(gcs[b]),
            "dpcs": float(dpcs[b]),
        })
    return rows


class BatchedRows:
    """``score_pixel_values`` and ``score_images`` in batches of ``config.batch_size``, for a
    scorer with ``config``, ``pixel_values(images)`` and ``distributions(pixel_values)``: the
    MLLM's and the students' (PyTorch and ONNX). ``placed`` puts a batch where the model runs."""

    def placed(self, pixel_values):
        return pixel_values

    def score_pixel_values(self, pixel_values) -> list[dict]:
        """Rows (without ``id``) for a (B, 3, S, S) batch."""
        pixel_values = self.placed(pixel_values)
        size = self.config.batch_size
        rows = []
        for start in range(0, pixel_values.shape[0], size):
            probs, c_l = self.distributions(pixel_values[start:start + size])
            rows.extend(score_rows(probs, c_l, self.config))
        return rows

    def score_images(self, images: list) -> list[dict]:
        """Rows (without ``id``) for PIL images of any size and mode."""
        size = self.config.batch_size
        rows = []
        for start in range(0, len(images), size):
            rows.extend(self.score_pixel_values(self.pixel_values(images[start:start + size])))
        return rows
