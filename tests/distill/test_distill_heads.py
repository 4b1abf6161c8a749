"""The token head's training noise (``head.token_noise``): only while training, of the stated size."""

from __future__ import annotations

import pytest
import torch

from cleanmap_train.distill.heads import TokenMLPHead
from cleanmap_train.distill.student import HeadConfig


def _pair(noise: float) -> tuple[TokenMLPHead, TokenMLPHead]:
    torch.manual_seed(0)
    plain = TokenMLPHead(16, 8, 5, hidden=32, dropout=0.0, norm=True)
    noisy = TokenMLPHead(16, 8, 5, hidden=32, dropout=0.0, norm=True, token_noise=noise)
    noisy.load_state_dict(plain.state_dict())
    return plain, noisy


def test_token_noise_acts_only_while_training():
    plain, noisy = _pair(0.1)
    tokens = torch.randn(4, 16, 8) * 3.0 + 1.0
    for a, b in zip(plain.eval()(tokens), noisy.eval()(tokens), strict=True):  # exported in eval mode
        assert torch.equal(a, b)
    torch.manual_seed(1)
    moved = noisy.train()(tokens)
    assert not torch.equal(moved[0], plain.train()(tokens)[0])


def test_token_noise_is_that_many_standard_deviations_per_channel():
    _, noisy = _pair(0.1)
    noisy.norm = torch.nn.Identity()  # read the perturbed tokens themselves
    seen = []
    noisy.hidden.register_forward_pre_hook(lambda _m, args: seen.append(args[0]))
    scales = torch.tensor([0.5, 1.0, 2.0, 4.0, 8.0, 1.0, 1.0, 1.0])
    tokens = torch.randn(256, 16, 8) * scales
    noisy.train()(tokens)
    delta = (seen[0].view(256, 16, 8) - tokens).flatten(0, 1)
    ratio = delta.std(dim=0) / tokens.flatten(0, 1).std(dim=0, correction=0)
    assert ratio.tolist() == pytest.approx([0.1] * 8, rel=0.05)


@pytest.mark.parametrize("bad, message", [
    ({"input": "tokens", "token_noise": -0.1}, "head.token_noise must be in [0, 10]"),
    ({"input": "pooled", "token_noise": 0.1}, "head.token_noise needs head.input: tokens"),
    ({"input": "tokens", "layers": 1, "token_noise": 0.1}, "head.token_noise needs head.input: tokens"),
])
def test_token_noise_settings_are_checked(bad, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        HeadConfig(**bad)
