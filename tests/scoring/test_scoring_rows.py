"""From answer distributions and C_L to rows: orientation, VACW, ceil, visibility routes, GCS/DPCS."""

import numpy as np
import pytest

from cleanmap_train.config import ConfigError, from_dict
from cleanmap_train.scoring import ScoringConfig
from cleanmap_train.scoring.rows import score_rows


def onehot(i, n=11):
    p = np.zeros(n)
    p[i] = 1.0
    return p


def test_clear_day_row_numbers():
    # answers: blur_day 4, illumination 2 with mass split 2/3, degradation condition 7 (severity 3),
    # occlusion 10, visibility prompt 6
    probs = {"blur_day": onehot(4)[None], "illumination": (0.5 * onehot(2) + 0.5 * onehot(3))[None],
             "degradation": onehot(7)[None], "occlusion": onehot(10)[None], "visibility": onehot(6)[None]}
    cfg = ScoringConfig(factors_set="clear_day")
    (row,) = score_rows(probs, np.array([0.8]), cfg)
    # VACW weight 1 - C_L = 0.2: 4*0.2=0.8 -> 1; 2.5*0.2=0.5 -> 1; 3*0.2=0.6 -> 1; 10*0.2=2 -> 2
    assert row["factors"] == {"blur_day": 1, "illumination": 1, "degradation": 1, "occlusion": 2, "visibility": 8}
    assert row["distributions"]["degradation"] == list(onehot(3))  # stored as severity
    assert row["visibility"] == 8 and row["c_l"] == 0.8  # S_L = round(10 * 0.8), c_l route
    # P = 0.2 * (1 + 1 + 1 + 2) = 1.0; S_L = 8 > 7: DPCS = 8 - 1 = 7; GCS = |8 - 1| = 7
    assert row["dpcs"] == pytest.approx(7.0) and row["gcs"] == pytest.approx(7.0)


def test_distribution_route_and_clamped_variant():
    probs = {k: onehot(0)[None] for k in ("blur_day", "illumination", "occlusion")}
    probs["degradation"] = onehot(0)[None]  # condition 0 = worn off -> severity 10
    probs["visibility"] = (0.5 * onehot(2) + 0.5 * onehot(3))[None]  # E = 2.5 -> rounds half up to 3
    cfg = ScoringConfig(factors_set="clear_day", visibility_route="distribution", variant="clamped")
    (row,) = score_rows(probs, np.array([0.0]), cfg)  # C_L = 0: VACW keeps the full severity
    assert row["factors"]["degradation"] == 10 and row["visibility"] == 3
    # P = 0.2 * 10 = 2; S_L = 3 < 5: clamped max(0, 3 - 2) = 1 (the paper's |.| gives 1 too)
    assert row["dpcs"] == pytest.approx(1.0) and row["gcs"] == pytest.approx(1.0)
    probs["degradation"] = onehot(0)[None]
    probs["occlusion"] = onehot(10)[None]
    (paper,) = score_rows(probs, np.array([0.0]), ScoringConfig(factors_set="clear_day", visibility_route="distribution"))
    (clamped,) = score_rows(probs, np.array([0.0]), cfg)
    # P = 0.2 * (10 + 10) = 4 > S_L = 3: paper |3 - 4| = 1, clamped 0
    assert paper["dpcs"] == pytest.approx(1.0) and clamped["dpcs"] == 0.0


def test_batch_and_missing_factor():
    probs = {k: np.stack([onehot(1), onehot(9)]) for k in ("blur_day", "illumination", "degradation", "occlusion", "visibility")}
    rows = score_rows(probs, np.array([0.5, 0.5]), ScoringConfig(factors_set="clear_day"))
    assert [r["factors"]["blur_day"] for r in rows] == [1, 5]  # ceil(0.5), ceil(4.5)
    assert [r["factors"]["degradation"] for r in rows] == [5, 1]  # severity 9 -> 4.5 -> 5; 1 -> 0.5 -> 1
    del probs["occlusion"]
    with pytest.raises(ValueError, match="occlusion"):
        score_rows(probs, np.array([0.5, 0.5]), ScoringConfig(factors_set="clear_day"))


def test_config_validation_names_the_key(tmp_path):
    with pytest.raises(ConfigError, match="batch_size"):
        from_dict(ScoringConfig, {"batch_size": 0})
    with pytest.raises(ConfigError, match="visibility_route"):
        from_dict(ScoringConfig, {"visibility_route": "magic"})
    with pytest.raises(ConfigError, match="colour"):
        from_dict(ScoringConfig, {"colour": 1})
    with pytest.raises(ConfigError, match="visibility"):
        from_dict(ScoringConfig, {"factors_set": ["blur_day", "fog"]})
    cfg = ScoringConfig(factors_set=("fog", "visibility"), weights={"fog": 0.5}, batch_size=3)
    cfg.save(tmp_path)
    assert ScoringConfig.load(tmp_path) == cfg
    assert ScoringConfig.for_directory(tmp_path, batch_size=None, variant="clamped").variant == "clamped"
    assert ScoringConfig.for_directory(tmp_path).factor_keys == ("fog", "visibility")
