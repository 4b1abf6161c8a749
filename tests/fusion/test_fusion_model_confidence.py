"""The model-backed fusion confidence source (cleanmap_train.fusion.model_confidence), with a
stand-in scorer: what it records, what it clips, that it leaves the generator alone, and the
agreement figures computed from its records."""

from types import SimpleNamespace

import numpy as np
import pytest

from cleanmap_train.data.labels import label_confidences
from cleanmap_train.data.synth import sample_at_quality
from cleanmap_train.fusion import (
    ModelConfidence,
    ReplayConfidence,
    Traversal,
    TraversalRecord,
    scorer_agreement,
)
from cleanmap_train.fusion.model_confidence import image_seed


class _Scorer:
    """Answers fixed DPCS values in turn; records the images it was given."""

    config = SimpleNamespace(factors_set="all", variant="paper")

    def __init__(self, dpcs):
        self.dpcs, self.seen = list(dpcs), []

    def score_images(self, images):
        self.seen += images
        return [{"dpcs": self.dpcs.pop(0), "visibility": 7} for _ in images]


def test_model_confidence_scores_rendered_images_and_clips():
    tr = Traversal("A", "A/m0", 0.8, 3, (0.9, 0.5, 0.1), seed=41)
    scorer = _Scorer([12.5, 4.0, -1.0])
    source = ModelConfidence(scorer, 32, keep_examples=1)
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    conf = source.image_confidences(tr, rng)
    assert conf.tolist() == [10.0, 4.0, 0.0]
    assert rng.bit_generator.state == state  # the simulator's stream is left alone
    assert [im.size for im in scorer.seen] == [(32, 32)] * 3 and scorer.seen[0].mode == "RGB"
    (rec,) = source.records
    assert (rec.local_map_id, rec.quality, rec.image_qualities) == ("A/m0", 0.8, [0.9, 0.5, 0.1])
    assert rec.model_dpcs == [12.5, 4.0, -1.0] and rec.model_visibility == [7, 7, 7] and rec.clipped == 2
    rows = [sample_at_quality(q, 1, image_seed(tr, i), 32)[0] for i, q in enumerate(tr.image_qualities)]
    assert rec.oracle_dpcs == pytest.approx(label_confidences(rows, factor_set="all")["dpcs"].tolist())
    assert rec.conditions == [r["condition"] for r in rows]
    assert [e[:2] for e in source.examples] == [("A/m0", 0.8)] and source.examples[0][3] == 10.0
    replay = source.oracle_source()
    assert replay.image_confidences(tr, rng).tolist() == pytest.approx(np.clip(rec.oracle_dpcs, 0, 10).tolist())
    assert rng.bit_generator.state == state
    assert image_seed(Traversal("A", "A/m1", 0.5, 1, (0.5,), seed=2**31 - 1), 3) == 2


def test_replay_confidence_names_a_missing_traversal():
    with pytest.raises(ValueError, match=r"ReplayConfidence \(mine\): no recorded confidences for traversal x/m9"):
        ReplayConfidence({}, name="mine").image_confidences(Traversal("x", "x/m9", 0.5, 1, (0.5,)), None)


def _record(mid, quality, qualities, model, oracle, clipped=0):
    n = len(model)
    return TraversalRecord(mid, quality, qualities, ["clear_day"] * n, model, [5] * n, oracle, clipped)


def test_scorer_agreement_exact_figures():
    records = [_record("A/m0", 0.9, [0.9, 0.8], [9.0, 8.0], [9.5, 7.0]),
               _record("A/m1", 0.2, [0.3, 0.1], [3.0, 12.0], [2.0, 1.0], clipped=1)]
    a = scorer_agreement(records)  # ranks: model 3 2 1 4, oracle and quality 4 3 2 1: 1 - 6 * 12 / 60
    assert a == {"n_images": 4, "n_maps": 2, "clipped": 1,
                 "image_srcc_model_vs_oracle": pytest.approx(-0.2), "image_srcc_model_vs_quality": pytest.approx(-0.2),
                 "image_srcc_oracle_vs_quality": pytest.approx(1.0), "map_srcc_model_vs_quality": pytest.approx(1.0),
                 "mean_model_dpcs": 8.0, "mean_oracle_dpcs": 4.875}
    same = [_record("A/m0", 0.5, [0.5, 0.5], [5.0, 5.0], [5.0, 5.0])]
    b = scorer_agreement(same)
    assert b["image_srcc_model_vs_oracle"] is None and b["map_srcc_model_vs_quality"] is None  # undefined
    with pytest.raises(ValueError, match="scorer_agreement: no traversals were scored"):
        scorer_agreement([])
