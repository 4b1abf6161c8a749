"""The KD loss: KL(teacher || student) with temperature, T^2 scaling, CE on present labels only."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cleanmap_train.distill.losses import NO_LABEL, clarity_kd_kl, distillation_loss, kd_kl


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), temperature=st.floats(0.25, 8.0))
def test_kl_of_a_distribution_against_itself_is_zero(seed, temperature):
    g = torch.Generator().manual_seed(seed)
    logits = 3.0 * torch.randn(4, 5, 11, generator=g, dtype=torch.float64)
    kl = kd_kl(torch.softmax(logits, -1), logits, temperature)
    assert kl.shape == (4, 5)
    assert float(kl.abs().max()) < 1e-12
    c = torch.rand(4, generator=g, dtype=torch.float64)
    assert float(clarity_kd_kl(c, torch.log(c) - torch.log1p(-c), temperature).abs().max()) < 1e-10


def test_kl_matches_the_closed_form_and_is_positive():
    p = torch.tensor([0.5, 0.25, 0.25, 0, 0, 0, 0, 0, 0, 0, 0], dtype=torch.float64)
    z = torch.zeros(11, dtype=torch.float64)  # uniform student
    expected = sum(pi * math.log(pi * 11) for pi in (0.5, 0.25, 0.25))
    assert float(kd_kl(p, z, 1.0)) == pytest.approx(expected, rel=1e-12)
    # T = 2 softens the teacher: sqrt-probabilities renormalised, against the still-uniform student
    soft = torch.sqrt(p) / torch.sqrt(p).sum()
    expected_t2 = float((soft[soft > 0] * torch.log(soft[soft > 0] * 11)).sum())
    assert float(kd_kl(p, z, 2.0)) == pytest.approx(expected_t2, rel=1e-12)


def test_loss_mixes_kd_and_ce_with_kd_ratio_and_t_squared():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 2, 11, generator=g, dtype=torch.float64)
    teacher = torch.softmax(torch.randn(3, 2, 11, generator=g, dtype=torch.float64), -1)
    clear, t_c = torch.randn(3, generator=g, dtype=torch.float64), torch.rand(3, generator=g, dtype=torch.float64)
    labels = torch.tensor([[2, NO_LABEL], [NO_LABEL, NO_LABEL], [10, 0]])
    clarity = torch.tensor([1, NO_LABEL, 0])
    out = distillation_loss(logits, clear, teacher, t_c, kd_ratio=0.7, temperature=3.0, labels=labels,
                            clarity_labels=clarity)
    kl = torch.cat([kd_kl(teacher, logits, 3.0), clarity_kd_kl(t_c, clear, 3.0)[:, None]], 1).mean()
    assert float(out.kd) == pytest.approx(9.0 * float(kl), rel=1e-12)
    lp = torch.log_softmax(logits, -1)
    ce_terms = [-lp[0, 0, 2], -lp[2, 0, 10], -lp[2, 1, 0],
                torch.nn.functional.softplus(-clear[0]), torch.nn.functional.softplus(clear[2])]
    assert out.n_labels == 5
    assert float(out.ce) == pytest.approx(float(sum(ce_terms) / 5), rel=1e-10)
    assert float(out.loss) == pytest.approx(0.7 * float(out.kd) + 0.3 * float(out.ce), rel=1e-12)


def test_no_labels_means_pure_kd_and_bad_labels_are_refused():
    logits = torch.zeros(2, 1, 11)
    teacher = torch.full((2, 1, 11), 1 / 11)
    out = distillation_loss(logits, torch.zeros(2), teacher, torch.full((2,), 0.5), kd_ratio=0.5, temperature=1.0,
                            labels=torch.full((2, 1), NO_LABEL))
    assert out.n_labels == 0 and float(out.ce) == 0.0 and float(out.loss) == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError, match="labels must be in 0..10"):
        distillation_loss(logits, torch.zeros(2), teacher, torch.full((2,), 0.5), kd_ratio=0.5, temperature=1.0,
                          labels=torch.tensor([[11], [0]]))
    with pytest.raises(ValueError, match="kd_ratio"):
        distillation_loss(logits, torch.zeros(2), teacher, torch.full((2,), 0.5), kd_ratio=1.5, temperature=1.0)


def test_clarity_logit_term_on_a_hand_made_case():
    from cleanmap_train.distill.losses import CLARITY_LOGIT_EPS, clarity_logit_mse

    c_l = torch.tensor([0.5, 1 / (1 + math.exp(-1.0)), 1.0, 0.0], dtype=torch.float64)
    z = torch.tensor([2.0, 0.0, 0.0, -10.0], dtype=torch.float64, requires_grad=True)
    edge = math.log((1 - CLARITY_LOGIT_EPS) / CLARITY_LOGIT_EPS)  # 9.2102: C_L = 1 and 0 are clamped
    mse = clarity_logit_mse(c_l, z)
    assert mse.detach().tolist() == pytest.approx([4.0, 1.0, edge ** 2, (10.0 - edge) ** 2], rel=1e-12)
    mse.sum().backward()  # d/dz (z - t)^2 = 2 (z - t): positive above the teacher's log-odds, negative below
    assert z.grad.tolist() == pytest.approx([4.0, -2.0, -2 * edge, -2 * (10.0 - edge)], rel=1e-12)
    # in the batch loss: + clarity_logit_weight * mean, nothing else changes
    logits = torch.zeros(4, 2, 11, dtype=torch.float64)
    probs = torch.full((4, 2, 11), 1 / 11, dtype=torch.float64)
    base = distillation_loss(logits, z.detach(), probs, c_l, kd_ratio=0.9, temperature=2.0)
    with_term = distillation_loss(logits, z.detach(), probs, c_l, kd_ratio=0.9, temperature=2.0,
                                  clarity_logit_weight=0.5)
    assert float(with_term.loss - base.loss) == pytest.approx(0.5 * float(mse.detach().mean()), rel=1e-12)
    assert float(with_term.clarity) == pytest.approx(float(mse.detach().mean())) and float(with_term.kd) == float(base.kd)
    with pytest.raises(ValueError, match="clarity_logit_weight must be >= 0"):
        distillation_loss(logits, z.detach(), probs, c_l, kd_ratio=0.9, temperature=2.0, clarity_logit_weight=-1)


def test_clarity_logit_term_moves_the_student_to_the_teachers_log_odds():
    c_l = torch.tensor([0.2, 0.9])
    z = torch.zeros(2, requires_grad=True)
    opt = torch.optim.SGD([z], lr=0.25)
    for _ in range(40):
        opt.zero_grad()
        distillation_loss(torch.zeros(2, 1, 11), z, torch.full((2, 1, 11), 1 / 11), c_l, kd_ratio=0.0,
                          temperature=1.0, clarity_logit_weight=1.0).loss.backward()
        opt.step()
    assert torch.sigmoid(z).tolist() == pytest.approx([0.2, 0.9], abs=1e-4)
