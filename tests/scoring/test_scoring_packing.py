"""The packed query: mask / positions layout, and equality with separate plain forwards."""

import pytest
import torch
from transformers import DynamicCache, LlamaConfig, LlamaForCausalLM

from cleanmap_train.scoring.candidates import CandidateTree
from cleanmap_train.scoring.packing import PackedPrompts, PromptBlock, choose_rows

EOS = 2
# candidates "0".."9" and "10" with digit ids 10..19 (the tiny tokenizer's shape)
TREE = CandidateTree.build(tuple((10 + d, EOS) for d in range(10)) + ((11, 10, EOS),))


def test_layout_of_two_blocks():
    blocks = [PromptBlock("fog", (40, 41, 42), tree=TREE), PromptBlock("lane_clarity", (50, 51), clear_token=60)]
    p = PackedPrompts.build(blocks)
    assert p.input_ids.tolist() == [[40, 41, 42, 11, 50, 51]]
    assert p.position_offsets.tolist() == [[0, 1, 2, 3, 0, 1]]  # every block restarts after the prefix
    assert p.read_index.tolist() == [2, 3, 5]  # fog: suffix end + node "1"; lane: suffix end
    assert [(r, ix.tolist()) for r, ix in p.block_reads] == [(0, [0, 1]), (0, [2])]
    expected = torch.tensor([
        [1, 0, 0, 0, 0, 0],
        [1, 1, 0, 0, 0, 0],
        [1, 1, 1, 0, 0, 0],
        [1, 1, 1, 1, 0, 0],  # the node sees its suffix and itself
        [0, 0, 0, 0, 1, 0],  # the second block never sees the first
        [0, 0, 0, 0, 1, 1],
    ], dtype=torch.bool)
    assert torch.equal(p.allowed[0], expected)
    mask = p.attention_mask(prefix_len=3, batch=2, dtype=torch.float32, device=torch.device("cpu"))
    assert mask.shape == (2, 1, 6, 9)
    assert (mask[..., :3] == 0).all()  # the shared prefix is visible to everyone
    assert mask[0, 0, 4, 3 + 3].item() == torch.finfo(torch.float32).min


def test_two_rows_balance_blocks_and_pad():
    blocks = [PromptBlock("a", (1,) * 6, tree=TREE), PromptBlock("b", (2,) * 4, tree=TREE),
              PromptBlock("lane_clarity", (3,) * 2, clear_token=9)]
    p = PackedPrompts.build(blocks, rows=2, pad_id=0)
    assert p.rows == 2 and p.width == 7 and p.length == 7 + 5 + 2
    assert p.input_ids.tolist() == [[1, 1, 1, 1, 1, 1, 11], [2, 2, 2, 2, 11, 3, 3]]
    assert [r for r, _ in p.block_reads] == [0, 1, 1]
    assert p.read_index.tolist() == [3, 4, 5, 6]  # union of row positions 5, 6 | 3, 4, 6
    mask = p.attention_mask(prefix_len=2, batch=3, dtype=torch.float32, device=torch.device("cpu"))
    assert mask.shape == (6, 1, 7, 9)  # image-major: rows 0, 1 of image 0, then image 1 ...
    assert p.batch_ids(3, torch.device("cpu"))[2].tolist() == p.input_ids[0].tolist()
    # a thin LLM with a short prefix packs into more rows than a wide one with a long prefix
    many = [PromptBlock(f"f{i}", (100 + i,) + (5,) * 44, tree=TREE) for i in range(12)]  # nothing shared
    assert choose_rows(many, prefix_len=23, hidden=256, intermediate=512) > 1
    assert choose_rows(many, prefix_len=262, hidden=4096, intermediate=11008) == 1


def test_bad_blocks_are_refused():
    with pytest.raises(ValueError, match="exactly one"):
        PromptBlock("fog", (1, 2))
    with pytest.raises(ValueError, match="empty suffix"):
        PromptBlock("fog", (), tree=TREE)


@pytest.mark.parametrize("attn", ["sdpa", "eager"])
def test_packed_pass_equals_separate_forwards(attn):
    torch.manual_seed(0)
    cfg = LlamaConfig(vocab_size=64, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                      num_attention_heads=4, num_key_value_heads=2, max_position_embeddings=128)
    lm = LlamaForCausalLM._from_config(cfg, attn_implementation=attn).eval()
    # a tree with siblings and depth 2: answers (20 21 | 20 22 | 23 24 25 | 23 24 26) + EOS
    branchy = CandidateTree.build(((20, 21, EOS), (20, 22, EOS), (23, 24, 25, EOS), (23, 24, 26, EOS)))
    assert branchy.n_nodes == 3 and branchy.node_parent == (-1, -1, 1)
    # b and the lane-clarity prompt begin with tokens of a's suffix: in one row those are shared
    blocks = [PromptBlock("a", (30, 31, 32, 33), tree=TREE), PromptBlock("b", (30, 31, 40, 41), tree=branchy),
              PromptBlock("lane_clarity", (30, 31, 32, 52), clear_token=55), PromptBlock("c", (60,), tree=TREE)]
    prefix = torch.randn(3, 5, 32)  # (B, L, D): BOS + template + image embeddings stand-in
    emb = lm.get_input_embeddings()

    def plain_last(ids):  # the plain way: prefix + tokens in one causal forward, no cache
        x = torch.cat([prefix, emb(torch.tensor(ids))[None].expand(3, -1, -1)], 1)
        return lm(inputs_embeds=x).logits[:, -1]

    cpu = torch.device("cpu")
    for rows in (1, 2, 4):
        p = PackedPrompts.build(blocks, rows=rows)
        with torch.no_grad():
            cache = DynamicCache()
            lm(inputs_embeds=prefix, cache=cache, use_cache=True)
            cache.batch_repeat_interleave(rows)
            packed = lm(inputs_embeds=emb(p.batch_ids(3, cpu)), attention_mask=p.attention_mask(5, 3, torch.float32, cpu),
                        position_ids=p.position_ids(5, 3, cpu), cache=cache, use_cache=True,
                        logits_to_keep=p.read_index).logits.view(3, rows, len(p.read_index), -1)
            for block, (row, ix) in zip(blocks, p.block_reads, strict=True):
                reads = packed[:, row, ix]
                assert torch.allclose(reads[:, 0], plain_last(list(block.suffix_ids)), atol=1e-5)
                for j in range(block.tree.n_nodes if block.tree else 0):
                    path = [block.tree.node_tokens[a] for a in block.tree.ancestors(j)]
                    assert torch.allclose(reads[:, 1 + j], plain_last(list(block.suffix_ids) + path), atol=1e-5)


def test_suffixes_with_common_tokens_share_them_within_a_row():
    blocks = [PromptBlock("a", (30, 31, 32, 33), tree=TREE), PromptBlock("b", (30, 31, 40), tree=TREE),
              PromptBlock("lane_clarity", (30, 31, 32, 52), clear_token=55)]
    p = PackedPrompts.build(blocks)
    # a: 30 31 32 33 + node 11; b adds only 40 + its node 11; the lane prompt adds only 52
    assert p.input_ids.tolist() == [[30, 31, 32, 33, 11, 40, 11, 52]]
    assert p.length == 8 < sum(len(b.tokens) for b in blocks) == 5 + 4 + 4
    assert p.position_offsets.tolist() == [[0, 1, 2, 3, 4, 2, 3, 3]]  # depth in the trie
    assert p.allowed[0, 5].tolist() == [1, 1, 0, 0, 0, 1, 0, 0]  # b's 40 sees the shared 30 31, itself
    assert p.allowed[0, 6].tolist() == [1, 1, 0, 0, 0, 1, 1, 0]  # b's answer node: b's path only
    assert p.allowed[0, 7].tolist() == [1, 1, 1, 0, 0, 0, 0, 1]  # lane: 30 31 32, then 52
    assert [(r, p.read_index[ix].tolist()) for r, ix in p.block_reads] == [(0, [3, 4]), (0, [5, 6]), (0, [7])]
    # rows are filled by trie size: the prompts that share tokens go together, the other apart
    two = PackedPrompts.build(blocks + [PromptBlock("d", (70, 71, 72, 73, 74), tree=TREE)], rows=2)
    assert two.input_ids[0].tolist()[:6] == [70, 71, 72, 73, 74, 11]
    assert two.length == 8 + 6
