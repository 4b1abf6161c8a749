"""The teacher cache: computed once per image, reused without loading the teacher, strict on disk."""

from __future__ import annotations

import dataclasses

import datasets
import numpy as np
import pytest

from cleanmap_train.distill import TeacherCache, teacher_fingerprint
from cleanmap_train.distill.teacher import TeacherCacheError
from cleanmap_train.scoring import Scorer, ScoringConfig

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def small(synth_dir):
    return datasets.load_from_disk(str(synth_dir)).select(range(4))


def test_cache_is_filled_once_and_then_read_without_the_teacher(teacher_dir, synth_dir, small, tmp_path):
    cache = TeacherCache(teacher_dir, tmp_path)
    targets, stats = cache.targets(small)
    assert (stats.reused, stats.computed, stats.teacher_loaded) == (0, 4, True)
    assert targets.ids == tuple(small["id"])
    assert targets.factor_keys == ("blur_day", "illumination", "degradation", "occlusion", "visibility")
    assert targets.distributions.shape == (4, 5, 11)
    assert np.allclose(targets.distributions.sum(-1), 1.0, atol=1e-6)
    # the cached values are the teacher's own rows (stored orientation) for these images
    rows = Scorer.from_pretrained(teacher_dir, device="cpu").score_images([small[i]["image"] for i in range(1)])
    for i, row in enumerate(rows):
        for j, k in enumerate(targets.factor_keys):
            assert np.allclose(targets.distributions[i, j], row["distributions"][k], atol=1e-6)  # batch-size float noise
        assert targets.c_l[i] == pytest.approx(row["c_l"], abs=1e-6)

    again = TeacherCache(teacher_dir, tmp_path)
    targets2, stats2 = again.targets(small)
    assert (stats2.reused, stats2.computed, stats2.teacher_loaded) == (4, 0, False)
    assert np.array_equal(targets2.distributions, targets.distributions) and np.array_equal(targets2.c_l, targets.c_l)
    # more rows under the same dataset key: only the new ids are computed
    more = datasets.load_from_disk(str(synth_dir)).select(range(6))
    _, stats3 = again.targets(more, key=small._fingerprint)
    assert (stats3.reused, stats3.computed, stats3.directory) == (4, 2, stats.directory)


def test_fingerprint_changes_with_the_teacher_and_its_settings(teacher_dir, tmp_path):
    cfg = ScoringConfig.for_directory(teacher_dir)
    fp = teacher_fingerprint(teacher_dir, cfg)
    assert fp == teacher_fingerprint(teacher_dir, cfg)
    assert fp != teacher_fingerprint(teacher_dir, dataclasses.replace(cfg, factors_set="all"))
    assert fp != teacher_fingerprint(teacher_dir, dataclasses.replace(cfg, dtype="bfloat16"))


def test_corrupt_parts_and_bad_rows_are_named(teacher_dir, small, tmp_path):
    cache = TeacherCache(teacher_dir, tmp_path)
    _, stats = cache.targets(small.select(range(2)))
    part = next(iter(sorted((tmp_path).rglob("part-*.safetensors"))))
    part.write_bytes(b"garbage")
    with pytest.raises(TeacherCacheError, match=r"part-00000.safetensors: corrupt teacher-cache part"):
        TeacherCache(teacher_dir, tmp_path).targets(small.select(range(2)))
    dup = datasets.concatenate_datasets([small.select(range(1)), small.select(range(1))])
    with pytest.raises(ValueError, match="appears twice"):
        cache.targets(dup, key="dup")
    broken = small.select(range(1)).cast_column("image", datasets.Image(decode=False))
    broken = broken.map(lambda r: {"image": {"bytes": b"\x89PNG broken", "path": None}})
    with pytest.raises(ValueError, match=r"broken row 0 \(id 'synth-0-000000'\): cannot read image"):
        cache.targets(broken, key="broken", source="broken")
    with pytest.raises(ValueError, match="no 'image' column"):
        cache.targets(small.remove_columns(["image"]), key="x")


def test_a_part_with_deep_metadata_or_a_fifo_part_is_one_line(teacher_dir, small, tmp_path):
    import os

    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    cache = TeacherCache(teacher_dir, tmp_path)
    _, stats = cache.targets(small.select(range(2)))
    part = next(iter(sorted(tmp_path.rglob("part-*.safetensors"))))
    with safe_open(str(part), framework="numpy") as f:
        meta = dict(f.metadata())
    save_file(load_file(str(part)), str(part), metadata={**meta, "ids": "[" * 100_000})
    with pytest.raises(TeacherCacheError, match=r"corrupt teacher-cache part \(line 1: not valid JSON \(nested deeper"):
        TeacherCache(teacher_dir, tmp_path).targets(small.select(range(2)))
    part.unlink()
    os.mkfifo(part)  # nobody writes to it
    with pytest.raises(TeacherCacheError, match=r"teacher-cache part is a FIFO \(named pipe\), not a regular file"):
        TeacherCache(teacher_dir, tmp_path).targets(small.select(range(2)))
