"""All prompts of one image in one forward pass after the shared prefix (SPEC 4, issue 5 item 2).

The sequence of every task prompt is ``BOS "[INST] <Img>" | image | suffix_f | answer``; the part
before the suffix is the same for all prompts. The scorer runs that *prefix* once into a KV cache
and then feeds, in one row per image, the suffix and the candidate-trie tokens of every prompt,
packed one block after the other:

    [ suffix_1  tree_1 | suffix_2  tree_2 | ... | suffix_lane ]   (query, Q tokens)

with a 4D attention mask that lets each token see the whole prefix, the earlier tokens of its own
suffix, and (for a trie node) the trie nodes on its own path; and with position ids that restart
at the prefix length in every block. Each block therefore computes exactly what a plain,
separate forward of its own prompt and candidate would (up to float rounding), without copying
the cache per prompt and without padding: the image rows all have the same prefix length.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .candidates import CandidateTree

#: Task key of the lane-clarity prompt, whose "clear" logit gives C_L (SPEC 4).
LANE_CLARITY_TASK = "lane_clarity"


@dataclass(frozen=True)
class PromptBlock:
    """One prompt's part of the packed query.

    Attributes:
        task: a factor key or ``lane_clarity``.
        suffix_ids: ids of ``"</Img> {instruction} [/INST]"`` as the model's template tokenises them.
        tree: the answer candidates of a factor prompt (None for the lane-clarity prompt).
        clear_token: id of the first token of "clear" (lane-clarity prompt only).
    """

    task: str
    suffix_ids: tuple[int, ...]
    tree: CandidateTree | None = None
    clear_token: int | None = None

    def __post_init__(self):
        if not self.suffix_ids:
            raise ValueError(f"prompt block {self.task!r}: empty suffix")
        if (self.tree is None) == (self.clear_token is None):
            raise ValueError(f"prompt block {self.task!r}: needs exactly one of tree / clear_token")

    @property
    def tokens(self) -> tuple[int, ...]:
        """Suffix tokens then one token per trie node."""
        return self.suffix_ids + (self.tree.node_tokens if self.tree is not None else ())

    @property
    def n_reads(self) -> int:
        """Positions whose logits are read: the suffix end, then every trie node."""
        return 1 + (self.tree.n_nodes if self.tree is not None else 0)


@dataclass(frozen=True)
class PackedPrompts:
    """The packed query of all prompt blocks (built once per scorer, shared by every image).

    Attributes:
        blocks: the prompt blocks in packing order.
        input_ids: (Q,) all blocks' tokens.
        position_offsets: (Q,) position of each token minus the prefix length.
        allowed: (Q, Q) bool, query token i may attend to query token j.
        read_index: (K,) query indices whose logits are read, block after block.
        read_slices: per block, its slice of ``read_index`` (suffix end first, then trie nodes).
    """

    blocks: tuple[PromptBlock, ...]
    input_ids: torch.Tensor
    position_offsets: torch.Tensor
    allowed: torch.Tensor
    read_index: torch.Tensor
    read_slices: tuple[slice, ...]

    @classmethod
    def build(cls, blocks: list[PromptBlock] | tuple[PromptBlock, ...]) -> PackedPrompts:
        if not blocks:
            raise ValueError("no prompt blocks to pack")
        q = sum(len(b.tokens) for b in blocks)
        allowed = torch.zeros(q, q, dtype=torch.bool)
        offsets = torch.zeros(q, dtype=torch.long)
        ids, reads, slices = [], [], []
        start = 0
        for b in blocks:
            m = len(b.suffix_ids)
            suffix = slice(start, start + m)
            allowed[suffix, suffix] = torch.tril(torch.ones(m, m, dtype=torch.bool))
            offsets[suffix] = torch.arange(m)
            block_reads = [start + m - 1]
            if b.tree is not None:
                for j in range(b.tree.n_nodes):
                    i = start + m + j
                    allowed[i, suffix] = True
                    allowed[i, [start + m + a for a in b.tree.ancestors(j)]] = True
                    offsets[i] = m - 1 + b.tree.node_depth[j]
                    block_reads.append(i)
            slices.append(slice(len(reads), len(reads) + len(block_reads)))
            reads.extend(block_reads)
            ids.extend(b.tokens)
            start += len(b.tokens)
        return cls(tuple(blocks), torch.tensor(ids, dtype=torch.long), offsets, allowed,
                   torch.tensor(reads, dtype=torch.long), tuple(slices))

    @property
    def length(self) -> int:
        return int(self.input_ids.numel())

    def attention_mask(self, prefix_len: int, batch: int, dtype: torch.dtype,
                       device: torch.device) -> torch.Tensor:
        """Additive 4D mask (B, 1, Q, prefix_len + Q): 0 where allowed, the dtype's minimum elsewhere."""
        allowed = torch.cat([torch.ones(self.length, prefix_len, dtype=torch.bool), self.allowed], dim=1)
        mask = torch.zeros(allowed.shape, dtype=dtype)
        mask.masked_fill_(~allowed, torch.finfo(dtype).min)
        return mask.to(device)[None, None].expand(batch, 1, -1, -1)

    def position_ids(self, prefix_len: int, batch: int, device: torch.device) -> torch.Tensor:
        """(B, Q) absolute positions: every block continues from the end of the shared prefix."""
        return (self.position_offsets + prefix_len).to(device)[None].expand(batch, -1)

    def block(self, task: str) -> PromptBlock:
        for b in self.blocks:
            if b.task == task:
                return b
        raise KeyError(task)
