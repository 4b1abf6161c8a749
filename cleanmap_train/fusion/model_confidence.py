"""Confidence sources for the fusion reproduction backed by a trained scorer (docs/method.md,
"Map-level confidence").

The fusion simulator asks a :class:`~.simulator.ConfidenceSource` for the per-image confidences
of each simulated traversal. :class:`ModelConfidence` renders each image of the traversal at its
own quality level (``image_qualities[i]``, with :func:`cleanmap_train.data.synth.sample_at_quality`)
and scores it with the model: the image's confidence is the model's DPCS, clipped to [0, 10]
(the paper's ``|S_L - P|`` can exceed 10 when P > 10 + S_L, and ``S_L - P`` can be negative;
clipped values are counted). It also keeps, per traversal, the DPCS of the rendered images' own
labels (the oracle), so the same traversals can be replayed with oracle confidences
(:class:`ReplayConfidence`) for a paired comparison; :func:`scorer_agreement` says how the
model's confidences relate to the oracle and to image quality.

The simulator gives its confidence source a random stream of its own (see
:func:`~.simulator.simulate_local_maps`), so the simulated lane geometry of every traversal is
the same whichever source is used: the AME tables differ only through the confidences. The
scorer is passed in (any object with ``score_images`` and ``config``); nothing here imports a model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from PIL import Image

from .simulator import Traversal


def image_seed(traversal: Traversal, i: int) -> int:
    """The generator seed of image ``i`` of a traversal (its seed plus the image index)."""
    return int((traversal.seed + i) % (2**31))


@dataclass
class TraversalRecord:
    """What a model-backed source saw for one traversal."""

    local_map_id: str
    quality: float
    image_qualities: list[float]
    conditions: list[str]
    model_dpcs: list[float]
    model_visibility: list[int]
    oracle_dpcs: list[float]
    clipped: int

    def to_json(self) -> dict:
        return dict(self.__dict__)


@dataclass
class ModelConfidence:
    """Renders a traversal's images at their quality levels and scores them with ``scorer``.

    Args:
        scorer: a :class:`cleanmap_train.scoring.Scorer` (``score_images``, ``config``).
        image_size: side of the rendered images (the size the scorer was trained at).
        conditions: capture conditions to draw from (None: all of the generator's).
        keep_examples: how many traversals keep their images (for a figure).
    """

    scorer: object
    image_size: int
    conditions: tuple[str, ...] | None = None
    keep_examples: int = 0
    records: list[TraversalRecord] = field(default_factory=list)
    examples: list[tuple[str, float, Image.Image, float]] = field(default_factory=list)

    def image_confidences(self, traversal: Traversal, rng: np.random.Generator) -> np.ndarray:
        import datasets

        from ..data.images import load_image
        from ..data.labels import label_confidences
        from ..data.synth import sample_at_quality

        rows, images = [], []
        for i, q in enumerate(traversal.image_qualities):
            ds = sample_at_quality(q, 1, image_seed(traversal, i), self.image_size, conditions=self.conditions)
            row = ds.cast_column("image", datasets.Image(decode=False))[0]
            rows.append(row)
            images.append(load_image(row["image"], f"{traversal.local_map_id} image {i}"))
        scored = self.scorer.score_images(images)
        dpcs = np.array([r["dpcs"] for r in scored], np.float64)
        conf = np.clip(dpcs, 0.0, 10.0)
        factor_set = self.scorer.config.factors_set
        oracle = label_confidences(rows, factor_set=factor_set, variant=self.scorer.config.variant)["dpcs"]
        self.records.append(TraversalRecord(
            traversal.local_map_id, float(traversal.quality), [float(q) for q in traversal.image_qualities],
            [r["condition"] for r in rows], [float(x) for x in dpcs], [int(r["visibility"]) for r in scored],
            [float(x) for x in oracle], int(np.sum(conf != dpcs))))
        if len(self.examples) < self.keep_examples:
            self.examples.append((traversal.local_map_id, float(traversal.quality), images[0], float(conf[0])))
        return conf

    def oracle_source(self) -> ReplayConfidence:
        """A source that replays the oracle (label) DPCS of the same rendered images."""
        return ReplayConfidence({r.local_map_id: np.clip(r.oracle_dpcs, 0.0, 10.0) for r in self.records},
                                name="oracle label DPCS")


@dataclass
class ReplayConfidence:
    """Per-image confidences recorded earlier, looked up by traversal (``local_map_id``)."""

    values: dict[str, np.ndarray]
    name: str = "replayed"

    def image_confidences(self, traversal: Traversal, rng: np.random.Generator) -> np.ndarray:
        try:
            return np.asarray(self.values[traversal.local_map_id], np.float64)
        except KeyError:
            raise ValueError(f"ReplayConfidence ({self.name}): no recorded confidences for traversal "
                             f"{traversal.local_map_id}") from None


def _srcc(a, b) -> float | None:
    from ..evaluation.metrics import srcc_or_none

    return srcc_or_none(np.asarray(a, np.float64), np.asarray(b, np.float64))


def scorer_agreement(records: list[TraversalRecord]) -> dict:
    """How a :class:`ModelConfidence`'s confidences relate to the oracle and to image quality:
    Spearman per image (model vs oracle DPCS, each vs image quality) and per local map (the mean
    of its clipped model DPCS vs traversal quality), the clipped count and the means."""
    if not records:
        raise ValueError("scorer_agreement: no traversals were scored")
    model = np.concatenate([r.model_dpcs for r in records])
    oracle = np.concatenate([r.oracle_dpcs for r in records])
    quality = np.concatenate([r.image_qualities for r in records])
    map_model = [float(np.mean(np.clip(r.model_dpcs, 0, 10))) for r in records]
    map_quality = [r.quality for r in records]
    return {"n_images": int(model.size), "n_maps": len(records),
            "clipped": int(sum(r.clipped for r in records)),
            "image_srcc_model_vs_oracle": _srcc(model, oracle),
            "image_srcc_model_vs_quality": _srcc(model, quality),
            "image_srcc_oracle_vs_quality": _srcc(oracle, quality),
            "map_srcc_model_vs_quality": _srcc(map_model, map_quality),
            "mean_model_dpcs": float(model.mean()), "mean_oracle_dpcs": float(oracle.mean())}
