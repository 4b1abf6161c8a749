import numpy as np
import pytest
from scipy import stats
from sklearn.metrics import cohen_kappa_score, mean_absolute_error, mean_squared_error

from cleanmap_train.evaluation import metrics as M
from cleanmap_train.paper_reference import ALIGNMENT


def _random(n=200, seed=1):
    rng = np.random.default_rng(seed)
    human = rng.uniform(0, 10, n)
    pred = np.clip(human + rng.normal(0, 1.5, n), 0, 10)
    return pred, human


def test_paper_mean_ratio_accuracy_from_constructed_means():
    human = np.array([8.0, 9.2, 8.6, 8.6])  # mean 8.6
    gcs = np.array([5.0, 6.4, 5.2, 6.2])  # mean 5.7
    dpcs = np.array([7.0, 7.6, 6.9, 7.7])  # mean 7.3
    assert round(M.mean_ratio_accuracy(gcs, human), 4) == 0.6628 == ALIGNMENT["accuracy_gcs"]
    assert round(M.mean_ratio_accuracy(dpcs, human), 4) == 0.8488 == ALIGNMENT["accuracy_dpcs"]
    assert M.mean_ratio_accuracy(gcs, human) == pytest.approx(5.7 / 8.6, abs=1e-12)


def test_metrics_match_scipy_and_sklearn_on_random_data():
    pred, human = _random()
    assert M.mae(pred, human) == pytest.approx(mean_absolute_error(human, pred), abs=1e-12)
    assert M.mae(pred, human) == pytest.approx(np.abs(pred - human).mean(), abs=1e-12)
    assert M.rmse(pred, human) == pytest.approx(np.sqrt(mean_squared_error(human, pred)), abs=1e-12)
    assert M.srcc(pred, human) == pytest.approx(stats.spearmanr(pred, human).statistic, abs=1e-12)
    assert M.plcc(pred, human) == pytest.approx(stats.pearsonr(pred, human).statistic, abs=1e-12)
    assert M.krcc(pred, human) == pytest.approx(stats.kendalltau(pred, human).statistic, abs=1e-12)
    assert M.bias(pred, human) == pytest.approx((pred - human).mean(), abs=1e-12)
    assert M.within_1(pred, human) == pytest.approx(np.mean(np.abs(pred - human) <= 1), abs=1e-12)
    rp, rh = np.floor(pred + 0.5).astype(int), np.floor(human + 0.5).astype(int)
    expected = cohen_kappa_score(rh, rp, labels=np.arange(11), weights="quadratic")
    assert M.quadratic_kappa(pred, human) == pytest.approx(expected, abs=1e-12)
    assert 0.5 < M.srcc(pred, human) < 1.0 and 0.5 < M.quadratic_kappa(pred, human) < 1.0


def test_kappa_weights_are_in_score_points_not_label_positions():
    # observed values 0, 2, 10 only: sklearn's default labels would make 0-2 and 2-10 "one step"
    human = np.array([0, 2, 10, 10, 2, 0], dtype=float)
    pred = np.array([2, 2, 10, 2, 0, 0], dtype=float)
    # by hand: quadratic weights (i-j)^2/100 over the 11x11 table
    obs = np.zeros((11, 11))
    for a, b in zip(human.astype(int), pred.astype(int), strict=True):
        obs[a, b] += 1
    w = (np.subtract.outer(np.arange(11), np.arange(11)) ** 2) / 100.0
    exp = np.outer(obs.sum(1), obs.sum(0)) / obs.sum()
    by_hand = 1 - (w * obs).sum() / (w * exp).sum()
    assert M.quadratic_kappa(pred, human) == pytest.approx(by_hand, abs=1e-12)
    assert M.quadratic_kappa(pred, human) != pytest.approx(
        cohen_kappa_score(human.astype(int), pred.astype(int), weights="quadratic"))


def test_within_1_boundary_and_rounding_half_up():
    assert M.within_1([7.3, 5.0], [8.3, 6.0000001]) == 0.5  # 7.3 vs 8.3 is within 1 despite float noise
    assert list(M.round_half_up([7.5, 8.5, 0.49, -0.5])) == [8, 9, 0, 0]


def test_constant_prediction_high_mean_ratio_but_no_rank_agreement():
    """Why the per-image metrics exist: answering 7.3 everywhere earns the paper's 84.88%."""
    rng = np.random.default_rng(3)
    human = rng.uniform(7.2, 10.0, 400)
    human = human - human.mean() + 8.6
    pred = np.full_like(human, 7.3)
    assert round(M.mean_ratio_accuracy(pred, human), 4) == 0.8488
    for fn in (M.srcc, M.plcc, M.krcc):
        with pytest.raises(M.UndefinedMetric, match="model scores are constant"):
            fn(pred, human)
    with pytest.raises(M.UndefinedMetric):
        M.bootstrap_ci("srcc", pred, human, n_resamples=50)
    assert M.mae(pred, human) > 1.0 and M.within_1(pred, human) < 0.5
    assert M.quadratic_kappa(pred, human) == pytest.approx(0.0, abs=1e-12)  # constant rater: chance level


@pytest.mark.parametrize("pred,human,fn,needle", [
    ([1, 2], [0, 0], M.mean_ratio_accuracy, "human confidence is 0"),
    ([3.0], [4.0], M.srcc, "at least 2"),
    ([5, 5, 5], [5, 5, 5], M.quadratic_kappa, "0/0"),
    ([1, 2, 3], [4, 4, 4], M.srcc, "human scores are constant"),
    ([], [], M.mae, "no images"),
])
def test_undefined_metrics_raise_with_reason(pred, human, fn, needle):
    with pytest.raises(M.UndefinedMetric, match=needle):
        fn(pred, human)


def test_bad_arrays_are_errors_not_nan():
    with pytest.raises(ValueError, match="one length"):
        M.mae([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="finite"):
        M.mae([1, np.nan], [1, 2])


def test_bootstrap_matches_scipy_loop_and_covers_estimate():
    pred, human = _random(n=80, seed=4)
    for metric, scalar in (("srcc", lambda p, h: stats.spearmanr(p, h).statistic),
                           ("mae", lambda p, h: mean_absolute_error(h, p))):
        lo, hi = M.bootstrap_ci(metric, pred, human, n_resamples=300, seed=7)
        ref = stats.bootstrap((pred, human), scalar, paired=True, vectorized=False, n_resamples=300,
                              method="percentile", rng=np.random.default_rng(7)).confidence_interval
        assert (lo, hi) == pytest.approx((ref.low, ref.high), abs=1e-9)
        point = scalar(pred, human)
        assert lo < point < hi and hi - lo < 0.5


def test_guarded_correlations_are_none_where_undefined():
    assert M.srcc_or_none([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)
    assert M.plcc_or_none([1, 2, 3], [2, 4, 6]) == pytest.approx(1.0)
    assert M.plcc_or_none([1, 2, 3], [1, 3, 2]) == pytest.approx(0.5)
    for fn in (M.srcc_or_none, M.plcc_or_none):
        assert fn([5, 5, 5], [1, 2, 3]) is None and fn([1, 2, 3], [4, 4, 4]) is None and fn([1], [2]) is None
