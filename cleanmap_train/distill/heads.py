"""The student's heads: tower features -> one 11-way output per factor and the C_L logit.

Two inputs (``head.input``):

* ``pooled``: the tower's globally pooled features (B, C) (timm ``num_classes=0``), through an
  optional shared hidden layer; the end-to-end students.
* ``tokens``: the tower's token grid (B, N, C), read where the teacher's scorer reads it
  (``vision.feature_index``, ``vision.token_grid``: 16 tokens of the stride-16 map for the CPU
  recipe). ``head.layers = 0`` flattens the grid (the tokens' positions kept, as the teacher's 4-token
  merge keeps them) into one hidden layer; ``head.layers >= 1`` projects each token to
  ``head.width``, adds a learned position per token and a read-out token, and runs that many
  pre-norm transformer encoder layers, reading the heads at the read-out token.

Both end in one linear layer of F x 11 logits (the stored orientation of each factor) and one
linear layer of the "clear" logit, so the rows go through the same confidence math as the teacher's.
"""

from __future__ import annotations

import torch
from torch import nn

from ..factors import NUM_ANSWERS


class PooledHead(nn.Module):
    """(B, C) pooled features -> (B, F, 11) logits and (B,) clear logit."""

    def __init__(self, width: int, num_factors: int, hidden: int, dropout: float):
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        self.hidden = nn.Sequential(nn.Linear(width, hidden), nn.GELU()) if hidden else nn.Identity()
        head_in = hidden or width
        self.score_head = nn.Linear(head_in, num_factors * NUM_ANSWERS)
        self.lane_clarity_head = nn.Linear(head_in, 1)
        self.num_factors = num_factors

    def forward(self, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.hidden(self.dropout(feats.to(self.score_head.weight.dtype)))
        return self.score_head(h).view(-1, self.num_factors, NUM_ANSWERS), self.lane_clarity_head(h).squeeze(-1)


class TokenMLPHead(PooledHead):
    """(B, N, C) tokens -> optional LayerNorm over each token's channels -> flattened in raster
    order (B, N*C) -> :class:`PooledHead`."""

    def __init__(self, num_tokens: int, width: int, num_factors: int, hidden: int, dropout: float,
                 norm: bool = False):
        super().__init__(num_tokens * width, num_factors, hidden, dropout)
        self.token_shape = (num_tokens, width)
        self.norm = nn.LayerNorm(width) if norm else nn.Identity()

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return super().forward(self.norm(tokens.to(self.score_head.weight.dtype)).flatten(1))


class TokenTransformerHead(nn.Module):
    """(B, N, C) tokens -> project to ``width`` + learned positions, a read-out token, ``layers``
    pre-norm encoder layers (``heads`` heads, feed-forward 2 x width, GELU) -> heads at the read-out."""

    def __init__(self, num_tokens: int, token_width: int, num_factors: int, *, width: int, layers: int,
                 heads: int, dropout: float):
        super().__init__()
        self.token_shape = (num_tokens, token_width)
        self.num_factors = num_factors
        self.proj = nn.Linear(token_width, width)
        self.pos = nn.Parameter(torch.zeros(1, num_tokens + 1, width))
        self.readout = nn.Parameter(torch.zeros(1, 1, width))
        nn.init.trunc_normal_(self.pos, std=0.02)
        nn.init.trunc_normal_(self.readout, std=0.02)
        layer = nn.TransformerEncoderLayer(width, heads, dim_feedforward=2 * width, dropout=dropout,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(width)
        self.score_head = nn.Linear(width, num_factors * NUM_ANSWERS)
        self.lane_clarity_head = nn.Linear(width, 1)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.proj(tokens.to(self.proj.weight.dtype))
        x = torch.cat([self.readout.expand(x.shape[0], -1, -1), x], dim=1) + self.pos
        h = self.norm(self.encoder(x)[:, 0])
        return self.score_head(h).view(-1, self.num_factors, NUM_ANSWERS), self.lane_clarity_head(h).squeeze(-1)
