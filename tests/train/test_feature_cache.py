"""The frozen tower's features computed once: keys, stale entries, reuse, resume, and training from them."""

from __future__ import annotations

import json

import datasets
import pytest
import torch

from cleanmap_train.model import CleanMapModel, load_architecture
from cleanmap_train.model.vision import tower_tokens
from cleanmap_train.train.feature_cache import FeatureCache, extract_features, image_key, tower_fingerprint
from cleanmap_train.train.launch import train


class OneProcess:
    process_index, num_processes, is_main_process = 0, 1, True

    def wait_for_everyone(self):
        """One process: there is nobody to wait for."""


def _model(seed: int = 0) -> CleanMapModel:
    torch.manual_seed(seed)
    cfg = load_architecture("tiny_conv", {"vision": {"image_size": 64}})
    return CleanMapModel.from_config(cfg, init="random")


@pytest.fixture(scope="module")
def rows(dataset_dir):
    return datasets.load_from_disk(str(dataset_dir)).select(range(12))


def test_tokens_equal_the_towers_and_a_second_run_reuses_them(tmp_path, rows):
    model = _model()
    cache = FeatureCache(tmp_path / "cache", tower_fingerprint(model))
    tokens, first = extract_features(model, rows, cache, flips=True, accelerator=OneProcess(), source="rows",
                                     batch_size=5, chunk_size=5)
    assert tokens.shape[:2] == (12, 2) and tokens.dtype == torch.float16
    assert first["entries_found"] == 0 and first["entries_computed_here"] == 24
    x = torch.stack([model.image_transform(rows[i]["image"]) for i in (0, 7)])
    with torch.no_grad():
        want = tower_tokens(model.vision_tower, x, model.config.vision)
        want_flipped = tower_tokens(model.vision_tower, x.flip(-1), model.config.vision)
    torch.testing.assert_close(tokens[[0, 7], 0].float(), want, atol=2e-3, rtol=2e-3)
    torch.testing.assert_close(tokens[[0, 7], 1].float(), want_flipped, atol=2e-3, rtol=2e-3)
    again, second = extract_features(model, rows, cache, flips=True, accelerator=OneProcess(), source="rows")
    assert second["entries_found"] == 24 and second["entries_computed_here"] == 0
    assert torch.equal(again, tokens)


def test_a_changed_tower_or_image_never_reuses_an_entry(tmp_path, rows):
    a, b = _model(0), _model(1)
    assert tower_fingerprint(a) != tower_fingerprint(b)
    assert tower_fingerprint(a) == tower_fingerprint(_model(0))
    cache = FeatureCache(tmp_path / "cache", tower_fingerprint(a))
    extract_features(a, rows, cache, flips=False, accelerator=OneProcess(), source="rows")
    # a chunk of tower a copied into tower b's folder is refused by its recorded fingerprint
    other = FeatureCache(tmp_path / "cache", tower_fingerprint(b))
    other.directory.mkdir(parents=True)
    for chunk in cache.directory.iterdir():
        (other.directory / chunk.name).write_bytes(chunk.read_bytes())
    assert other.load() == {}
    _, summary = extract_features(b, rows, other, flips=False, accelerator=OneProcess(), source="rows")
    assert summary["entries_found"] == 0 and summary["entries_computed_here"] == 12
    # one changed image: a new key, so only that image is computed again
    raw = rows.cast_column("image", datasets.Image(decode=False))
    v = dict(raw[3]["image"])
    assert image_key(v, False, "row 3") != image_key(v, True, "row 3")
    v["bytes"] = v["bytes"] + b"\x00"
    assert image_key(v, False, "row 3") != image_key(raw[3]["image"], False, "row 3")


def test_a_killed_extraction_resumes_from_its_finished_chunks(tmp_path, rows):
    model = _model()
    cache = FeatureCache(tmp_path / "cache", tower_fingerprint(model))

    class Killed(Exception):
        """Stands for a kill after the first chunk is written."""

    def kill_after_first(path):
        raise Killed(path)

    with pytest.raises(Killed):
        extract_features(model, rows, cache, flips=False, accelerator=OneProcess(), source="rows",
                         batch_size=4, chunk_size=4, chunk_written=kill_after_first)
    assert len(list(cache.directory.glob("chunk-*.safetensors"))) == 1
    assert not list(cache.directory.glob(".*.tmp"))
    tokens, summary = extract_features(model, rows, cache, flips=False, accelerator=OneProcess(), source="rows",
                                       batch_size=4, chunk_size=4)
    assert summary["entries_found"] == 4 and summary["entries_computed_here"] == 8
    fresh, _ = extract_features(model, rows, FeatureCache(tmp_path / "fresh", cache.fingerprint), flips=False,
                                accelerator=OneProcess(), source="rows")
    assert torch.equal(tokens, fresh)


def test_a_corrupt_chunk_is_computed_again(tmp_path, rows):
    model = _model()
    cache = FeatureCache(tmp_path / "cache", tower_fingerprint(model))
    extract_features(model, rows, cache, flips=False, accelerator=OneProcess(), source="rows", batch_size=6, chunk_size=6)
    chunk = sorted(cache.directory.glob("chunk-*.safetensors"))[0]
    chunk.write_bytes(chunk.read_bytes()[:100])
    _, summary = extract_features(model, rows, cache, flips=False, accelerator=OneProcess(), source="rows")
    assert summary["entries_found"] == 6 and summary["entries_computed_here"] == 6


@pytest.mark.slow
def test_training_from_the_cache_matches_training_from_images(tmp_path, dataset_dir, tiny_recipe):
    """The same recipe with and without the cache: the same losses (float16 tokens: close, not equal);
    a second run reads the cache and computes nothing."""
    plain = tiny_recipe(tmp_path / "plain", dataset_dir, max_steps=4)
    cached = tiny_recipe(tmp_path / "cached", dataset_dir, max_steps=4)
    cached.data.feature_cache = True
    cached.data.feature_cache_dir = str(tmp_path / "features")
    train(plain)
    b = train(cached)
    fc = b.summary["feature_cache"]
    assert fc["entries_computed_here"] == fc["rows"] == b.summary["train_examples"] // 2 and fc["entries_found"] == 0

    def losses(out):
        return [json.loads(line)["loss"] for line in (out / "metrics.jsonl").read_text().splitlines()]

    assert losses(tmp_path / "plain") == pytest.approx(losses(tmp_path / "cached"), abs=2e-3)
    again = tiny_recipe(tmp_path / "again", dataset_dir, max_steps=1)
    again.data.feature_cache = True
    again.data.feature_cache_dir = str(tmp_path / "features")
    c = train(again)
    assert c.summary["feature_cache"]["entries_computed_here"] == 0
    assert c.summary["feature_cache"]["entries_found"] == fc["rows"]
