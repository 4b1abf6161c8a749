"""Answer candidates from tokenizers, the distinguishing-prefix trie, and its exact log-probabilities."""

import math

import numpy as np
import pytest
import torch
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
from transformers import PreTrainedTokenizerFast

from cleanmap_train.confidence import score_distribution
from cleanmap_train.factors import FACTORS, LANE_CLARITY_PROMPT
from cleanmap_train.scoring.candidates import (
    SCORE_ANSWERS,
    SUFFIX_END,
    CandidateTree,
    answer_sequences,
    continuation,
    lane_clarity_token,
    text_encoder,
)

PROMPT = "</Img> " + FACTORS["visibility"].prompt + " [/INST]"


@pytest.fixture(scope="module")
def llama_like():
    """A SentencePiece-style BPE built locally: Metaspace ("▁" prefix), digits split one per token,
    so that like LLaMA's "10" becomes "▁", "1", "0"."""
    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Metaspace(replacement="▁", prepend_scheme="first"),
        pre_tokenizers.Digits(individual_digits=True)])
    tok.decoder = decoders.Metaspace(replacement="▁", prepend_scheme="first")
    corpus = [PROMPT, LANE_CLARITY_PROMPT, "clear unclear 0 1 2 3 4 5 6 7 8 9 10 [INST] <Img>"] * 30
    tok.train_from_iterator(corpus, trainers.BpeTrainer(vocab_size=300, special_tokens=["<unk>", "<s>", "</s>"],
                                                         show_progress=False))
    tok.post_processor = processors.TemplateProcessing(single="<s> $A", special_tokens=[("<s>", 1)])
    return PreTrainedTokenizerFast(tokenizer_object=tok, bos_token="<s>", eos_token="</s>", unk_token="<unk>")


def test_llama_like_sequences_split_10_and_end_in_eos(llama_like):
    seqs = answer_sequences(text_encoder(llama_like, PROMPT, " "), llama_like.eos_token_id)
    toks = {a: llama_like.convert_ids_to_tokens(list(s)) for a, s in zip(SCORE_ANSWERS, seqs, strict=True)}
    assert toks["1"] == ["▁", "1", "</s>"]
    assert toks["10"] == ["▁", "1", "0", "</s>"]
    assert toks["7"] == ["▁", "7", "</s>"]
    assert len(set(seqs)) == 11
    # ids come from the tokenizer, not constants: they are the vocabulary's own ids of the pieces
    assert seqs[10] == tuple(llama_like.convert_tokens_to_ids(["▁", "1", "0", "</s>"]))


def test_llama_like_tree_scores_digits_after_the_shared_space(llama_like):
    tree = CandidateTree.build(answer_sequences(text_encoder(llama_like, PROMPT, " "), llama_like.eos_token_id))
    # "▁" is shared by all answers; "▁1" is shared by "1" and "10": two inner nodes
    assert [llama_like.convert_ids_to_tokens(t) for t in tree.node_tokens] == ["▁", "1"]
    assert tree.node_parent == (SUFFIX_END, 0) and tree.node_depth == (1, 2)
    assert tree.scored_lengths == (2, 3, 2, 2, 2, 2, 2, 2, 2, 2, 3)


def test_tiny_tokenizer_sequences(model):
    pt = model.prompt_tokenizer
    q = FACTORS["blur_day"].prompt
    seqs = answer_sequences(lambda a: pt.sequence(q, a)[0], model.tokenizer.eos_token_id)
    tok = model.tokenizer
    assert tok.convert_ids_to_tokens(list(seqs[10])) == ["1", "0", "</s>"]
    assert tok.convert_ids_to_tokens(list(seqs[1])) == ["1", "</s>"]
    tree = CandidateTree.build(seqs)
    assert tree.n_nodes == 1 and tok.convert_ids_to_tokens(tree.node_tokens[0]) == "1"
    assert tree.scored_lengths == (1, 2, 1, 1, 1, 1, 1, 1, 1, 1, 2)
    clear = lane_clarity_token(lambda a: pt.sequence(LANE_CLARITY_PROMPT, a)[0])
    assert tok.convert_ids_to_tokens(clear) == "clear"


def test_sequence_log_probs_tell_1_from_10():
    # vocabulary: ids 0..9 digits, 10 = EOS; trie of the tiny tokenizer's layout
    eos = 10
    seqs = tuple((d, eos) for d in range(10)) + ((1, 0, eos),)
    tree = CandidateTree.build(seqs)
    assert tree.node_tokens == (1,)
    root = np.full(11, 1e-3)
    root[1] = 0.6  # p(first token = "1")
    root[3] = 0.2
    after_1 = np.full(11, 1e-3)
    after_1[0] = 0.9  # p("0" | "1")
    after_1[eos] = 0.05  # p(EOS | "1")
    lp = torch.log(torch.tensor(np.stack([root / root.sum(), after_1 / after_1.sum()]), dtype=torch.float64))
    seq_lp = tree.sequence_log_probs(lp)
    p_root, p_1 = root / root.sum(), after_1 / after_1.sum()
    assert math.isclose(seq_lp[10].exp().item(), p_root[1] * p_1[0], rel_tol=1e-12)  # P("10") = p(1) p(0|1)
    assert math.isclose(seq_lp[1].exp().item(), p_root[1] * p_1[eos], rel_tol=1e-12)  # P("1") = p(1) p(eos|1)
    assert math.isclose(seq_lp[3].exp().item(), p_root[3], rel_tol=1e-12)
    dist = score_distribution(seq_lp)
    assert dist.argmax().item() == 10  # a first-token reader would say 1
    assert dist.sum().item() == pytest.approx(1.0, abs=1e-12)
    expected = np.array([p_root[0], p_root[1] * p_1[eos], *p_root[2:10], p_root[1] * p_1[0]])
    np.testing.assert_allclose(dist.numpy(), expected / expected.sum(), rtol=1e-12)


def test_boundary_merge_and_ambiguity_are_refused(model):
    tok = model.tokenizer
    # "clear" glued to "un" tokenises as the single piece "unclear": no clean continuation
    with pytest.raises(ValueError, match="no clean token continuation"):
        continuation(text_encoder(tok, "un"), "clear")
    # an encoder where "clear" and "unclear" start with the same token
    with pytest.raises(ValueError, match="ambiguous"):
        lane_clarity_token(lambda a: [5] if a is None else [5, 7, 8])
    with pytest.raises(ValueError, match="share one token sequence"):
        answer_sequences(lambda a: [5] if a is None else [5, 9, 2], eos_id=2)
    with pytest.raises(ValueError, match="EOS"):
        answer_sequences(lambda a: [5] if a is None else [5, 9], eos_id=2)
