"""A tiny LLaMA written as a GGUF file (the ``gguf`` package's writer, llama.cpp's tensor names and its
q/k row order) inside a fake installed distribution: what ``llm.pretrained_package`` reads."""

from __future__ import annotations

import base64
import hashlib
import importlib
import json
from pathlib import Path

import numpy as np
import torch

PACKAGE = "fake-gguf-llm"
GGUF_NAME = "tiny-llama.F32.gguf"
#: the tiny LLaMA's config (the architecture's llm.config must say the same)
CONFIG = {"model_type": "llama", "vocab_size": 512, "hidden_size": 64, "intermediate_size": 128,
          "num_hidden_layers": 2, "num_attention_heads": 4, "num_key_value_heads": 2, "bos_token_id": 1,
          "eos_token_id": 2, "tie_word_embeddings": True}
_LAYER_NAMES = [("self_attn.q_proj", "attn_q"), ("self_attn.k_proj", "attn_k"), ("self_attn.v_proj", "attn_v"),
                ("self_attn.o_proj", "attn_output"), ("mlp.gate_proj", "ffn_gate"), ("mlp.up_proj", "ffn_up"),
                ("mlp.down_proj", "ffn_down"), ("input_layernorm", "attn_norm"),
                ("post_attention_layernorm", "ffn_norm")]


def tiny_llama(seed: int = 0):
    from transformers import LlamaConfig, LlamaForCausalLM

    torch.manual_seed(seed)
    cfg = {k: v for k, v in CONFIG.items() if k != "model_type"}
    return LlamaForCausalLM(LlamaConfig(**cfg, pad_token_id=3, rms_norm_eps=1e-5, rope_theta=10000.0,
                                        max_position_embeddings=256)).eval()


def _llama_cpp_order(w: np.ndarray, n_head: int) -> np.ndarray:
    """llama.cpp's row order of q/k projections (its converter's ``permute``; transformers undoes it)."""
    return w.reshape(n_head, 2, w.shape[0] // n_head // 2, *w.shape[1:]).swapaxes(1, 2).reshape(w.shape)


def write_gguf(path: Path, model, architecture: str = "llama") -> Path:
    """``model`` (a tied LlamaForCausalLM) and the project's tiny byte-level BPE as a GGUF file."""
    import gguf

    from cleanmap_train.model.template import build_tiny_tokenizer

    tok = json.loads(build_tiny_tokenizer(512, "<pad>").backend_tokenizer.to_str())["model"]
    tokens = [t for t, _ in sorted(tok["vocab"].items(), key=lambda kv: kv[1])]
    # transformers' GPT-2 GGUF tokenizer adds <|endoftext|> when the file lacks it: the last
    # learned token (and the merge that makes it) gives its place
    merges = [m for m in tok["merges"] if "".join(m) != tokens[-1]]
    tokens[-1] = "<|endoftext|>"
    c = model.config
    w = gguf.GGUFWriter(str(path), architecture)
    w.add_name("tiny test llama")
    w.add_file_type(gguf.LlamaFileType.ALL_F32)
    w.add_block_count(c.num_hidden_layers)
    w.add_context_length(c.max_position_embeddings)
    w.add_embedding_length(c.hidden_size)
    w.add_feed_forward_length(c.intermediate_size)
    w.add_head_count(c.num_attention_heads)
    w.add_head_count_kv(c.num_key_value_heads)
    w.add_layer_norm_rms_eps(c.rms_norm_eps)
    w.add_rope_freq_base(10000.0)
    w.add_tokenizer_model("gpt2")
    w.add_token_list(tokens)
    w.add_token_types([gguf.TokenType.CONTROL if i < 4 or i == len(tokens) - 1 else gguf.TokenType.NORMAL
                       for i in range(len(tokens))])
    w.add_token_merges([" ".join(m) for m in merges])
    w.add_bos_token_id(1)
    w.add_eos_token_id(2)
    w.add_unk_token_id(0)
    w.add_pad_token_id(3)
    names = {"model.embed_tokens.weight": "token_embd.weight", "model.norm.weight": "output_norm.weight"}
    for i in range(c.num_hidden_layers):
        names.update({f"model.layers.{i}.{a}.weight": f"blk.{i}.{b}.weight" for a, b in _LAYER_NAMES})
    state = model.state_dict()
    for key, name in names.items():
        t = state[key].numpy()
        if ".attn_q." in name:
            t = _llama_cpp_order(t, c.num_attention_heads)
        elif ".attn_k." in name:
            t = _llama_cpp_order(t, c.num_key_value_heads)
        w.add_tensor(name, np.ascontiguousarray(t, dtype=np.float32))
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()
    return path


def install_fake_package(site: Path, gguf_file: Path | None, record_path: str | None = None) -> Path:
    """A distribution ``fake-gguf-llm`` 0.1 in ``site`` (put it on sys.path) whose RECORD lists one
    GGUF file (``record_path``, default ``fake_gguf_llm/<GGUF_NAME>``); ``gguf_file`` is moved there."""
    pkg = site / "fake_gguf_llm"
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text("")
    record_path = record_path or f"fake_gguf_llm/{GGUF_NAME}"
    if gguf_file is not None:
        gguf_file.replace(site / record_path)
    info = site / "fake_gguf_llm-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {PACKAGE}\nVersion: 0.1\nLicense: Apache-2.0\n")
    lines = []
    for rel in (record_path, "fake_gguf_llm/__init__.py"):
        f = site / rel
        digest = base64.urlsafe_b64encode(hashlib.sha256(f.read_bytes()).digest()).rstrip(b"=").decode() if f.is_file() else ""
        lines.append(f"{rel},sha256={digest},{f.stat().st_size if f.is_file() else 0}")
    (info / "RECORD").write_text("\n".join(lines + ["fake_gguf_llm-0.1.dist-info/RECORD,,"]) + "\n")
    importlib.invalidate_caches()
    return site / record_path
