"""Feature-cache chunks are data from disk: a tampered chunk (NaN, int32 or saturated tokens, a
changed byte), a FIFO chunk or a link out of the cache is not used, and its images are computed
again; a cache folder that links out of the data folder is refused."""

from __future__ import annotations

import logging
import os

import datasets
import pytest
import torch
from safetensors.torch import load_file, save_file

from cleanmap_train.model import CleanMapModel, load_architecture
from cleanmap_train.paths import PathOutsideRoot
from cleanmap_train.train.feature_cache import (
    DEFAULT_DIRNAME,
    FeatureCache,
    cache_root,
    chunk_checksum,
    extract_features,
    tower_fingerprint,
)


class OneProcess:
    process_index, num_processes, is_main_process = 0, 1, True

    def wait_for_everyone(self):
        """One process: there is nobody to wait for."""


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    cfg = load_architecture("tiny_conv", {"vision": {"image_size": 64}})
    return CleanMapModel.from_config(cfg, init="random")


@pytest.fixture(scope="module")
def rows(dataset_dir):
    return datasets.load_from_disk(str(dataset_dir)).select(range(4))


def _filled(tmp_path, model, rows) -> tuple[FeatureCache, torch.Tensor]:
    cache = FeatureCache(tmp_path / "cache", tower_fingerprint(model))
    tokens, _ = extract_features(model, rows, cache, flips=False, accelerator=OneProcess(), source="rows")
    return cache, tokens


def _tamper(chunk, change, checksum: bool = True) -> None:
    """Rewrite ``chunk`` with ``change(tokens)`` and its fingerprint (and, with ``checksum``, a
    checksum that matches the new tensors: a writer that knows the format)."""
    t = load_file(str(chunk))
    from safetensors import safe_open

    with safe_open(str(chunk), framework="pt") as f:
        meta = dict(f.metadata())
    t["tokens"] = change(t["tokens"])
    if checksum and t["tokens"].dtype == torch.float16:
        meta["checksum"] = chunk_checksum(t["keys"], t["tokens"])
    save_file(t, str(chunk), metadata=meta)


@pytest.mark.parametrize(("change", "checksum", "says"), [
    (lambda t: t.index_fill(0, torch.tensor([0]), float("nan")), True, "tokens that are not finite"),
    (lambda t: t.to(torch.int32), True, "keys torch.uint8 and tokens torch.int32"),
    (lambda t: torch.full_like(t, 65504.0), True, "tokens at float16's limit"),
    (lambda t: t + 1, False, "a checksum that does not match"),
])
def test_a_tampered_chunk_is_computed_again(tmp_path, model, rows, change, checksum, says, caplog):
    cache, want = _filled(tmp_path, model, rows)
    (chunk,) = cache.directory.glob("chunk-*.safetensors")
    _tamper(chunk, change, checksum)
    with caplog.at_level(logging.WARNING, logger="cleanmap_train"):
        tokens, summary = extract_features(model, rows, cache, flips=False, accelerator=OneProcess(), source="rows")
    assert summary["entries_found"] == 0 and summary["entries_computed_here"] == 4
    assert torch.equal(tokens, want) and bool(torch.isfinite(tokens).all())
    assert any(says in r.getMessage() for r in caplog.records)


def test_a_fifo_chunk_is_skipped_not_waited_on(tmp_path, model, rows, caplog):
    cache, want = _filled(tmp_path, model, rows)
    (chunk,) = cache.directory.glob("chunk-*.safetensors")
    chunk.unlink()
    os.mkfifo(chunk)  # nobody writes to it: reading it would block the run forever
    with caplog.at_level(logging.WARNING, logger="cleanmap_train"):
        assert cache.load() == {}
    assert any("is a FIFO (named pipe), not a regular file" in r.getMessage() for r in caplog.records)


def test_a_chunk_linking_out_of_the_cache_is_not_read(tmp_path, model, rows, caplog):
    cache, _ = _filled(tmp_path, model, rows)
    (chunk,) = cache.directory.glob("chunk-*.safetensors")
    outside = tmp_path / "outside.safetensors"
    chunk.rename(outside)
    chunk.symlink_to(outside)  # a valid chunk, but outside the cache folder
    with caplog.at_level(logging.WARNING, logger="cleanmap_train"):
        assert cache.load() == {}
    assert any("leads outside" in r.getMessage() for r in caplog.records)


def test_a_cache_folder_linking_out_of_the_data_folder_is_refused(tmp_path, model):
    data, elsewhere = tmp_path / "data", tmp_path / "elsewhere"
    data.mkdir()
    elsewhere.mkdir()
    (data / DEFAULT_DIRNAME).symlink_to(elsewhere)
    with pytest.raises(PathOutsideRoot, match=r"feature cache folder 'tower_features' leads outside .*"
                                              r"data.feature_cache_dir"):
        cache_root(data, None)
    assert cache_root(data, str(elsewhere)) == elsewhere  # named by the recipe: the user's choice
    root = tmp_path / "cache"
    root.mkdir()
    fp = tower_fingerprint(model)
    (root / fp).symlink_to(elsewhere)
    with pytest.raises(PathOutsideRoot, match="leads outside"):
        FeatureCache(root, fp).write_chunk([b"k" * 32], torch.zeros(1, 2, 3))
    assert list(elsewhere.iterdir()) == []  # nothing was written through the link


def test_an_unwritable_cache_location_is_one_config_error(tmp_path):
    from cleanmap_train.config import ConfigError

    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder should be")
    with pytest.raises(ConfigError) as err:
        FeatureCache(blocker, "f" * 24).write_chunk([b"k" * 32], torch.zeros(1, 2, 3))
    assert str(err.value).startswith(f"feature cache {blocker}: cannot write there (") and "data.feature_cache_dir" in str(err.value)
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(ConfigError, match="Permission denied"):
            FeatureCache(locked / "cache", "f" * 24).write_chunk([b"k" * 32], torch.zeros(1, 2, 3))
