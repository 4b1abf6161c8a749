"""``score_dataset`` and ``cleanmap score``: resume after a kill, error rows, shards, real photos."""

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.factors import FACTOR_SETS
from cleanmap_train.scoring import Scorer, ScoringConfig, score_dataset
from cleanmap_train.scoring.inputs import IMAGE_EXTENSIONS
from cleanmap_train.scoring.writer import read_rows, shard_paths

REAL_IMAGES = Path(__file__).resolve().parents[2] / "fixtures" / "real_images"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scorer(model):
    """The real scorer on the visibility prompt alone (+ lane clarity): these tests are about files."""
    return Scorer(model, ScoringConfig(factors_set=("visibility",), batch_size=2, device="cpu"))


@pytest.fixture
def folder(tmp_path):
    """Five small random PNGs and one corrupt file named like an image."""
    d = tmp_path / "imgs"
    (d / "sub").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(5):
        arr = rng.integers(0, 255, size=(30 + i, 40, 3), dtype=np.uint8)
        Image.fromarray(arr).save(d / ("sub" if i % 2 else ".") / f"f{i}.png")
    (d / "bad.jpg").write_bytes(b"\xff\xd8 this is not a jpeg")
    return d


class Killed(Exception):
    pass


class KillAfter:
    """The real scorer, killed (an exception out of score_images) on call ``n + 1``."""

    def __init__(self, scorer, n):
        self.scorer, self.n, self.config = scorer, n, scorer.config

    def score_images(self, images):
        if self.n == 0:
            raise Killed
        self.n -= 1
        return self.scorer.score_images(images)


def ids_in(path):
    lines = path.read_text().splitlines()
    return [json.loads(line)["id"] for line in lines]


def test_resume_after_kill_writes_every_id_exactly_once(scorer, folder, tmp_path):
    out = tmp_path / "scores.jsonl"
    with pytest.raises(Killed):
        score_dataset(KillAfter(scorer, 1), folder, out, progress=False)
    first = ids_in(out)
    assert first == ["bad.jpg", "f0.png"]  # one finished batch of two (the corrupt file sorts first)
    with open(out, "ab") as f:  # and a write cut short by the kill
        f.write(b'{"id":"f2.png","fact')
    summary = score_dataset(scorer, folder, out, progress=False)
    # the corrupt file's error row is tried again (it fails again), the scored one is skipped
    assert (summary.total, summary.skipped, summary.scored, summary.errors, summary.retried) == (6, 1, 4, 1, 1)
    ids = ids_in(out)
    assert sorted(ids) == ["bad.jpg", "f0.png", "f2.png", "f4.png", "sub/f1.png", "sub/f3.png"]
    assert len(ids) == len(set(ids)) == 6 and ids[:2] == first
    bad = next(r for r in read_rows(out) if r["id"] == "bad.jpg")
    assert set(bad) == {"id", "error"} and "bad.jpg: cannot read image" in bad["error"]
    again = score_dataset(scorer, folder, out, progress=False)  # nothing left to do but the error row
    assert (again.skipped, again.scored, again.errors, again.retried) == (5, 0, 1, 1) and ids_in(out) == ids


@dataclass
class FakeState:
    """Process i of n as accelerate's PartialState describes it (run one after the other here)."""

    process_index: int
    num_processes: int

    @property
    def is_main_process(self):
        return self.process_index == 0

    def wait_for_everyone(self):
        pass


def test_processes_write_shards_and_the_main_one_merges(scorer, folder, tmp_path):
    out = tmp_path / "scores.parquet"
    one = score_dataset(scorer, folder, out, progress=False, state=FakeState(1, 2))
    assert one.scored + one.errors == 3 and len(shard_paths(out)) == 1 and not out.exists()
    zero = score_dataset(scorer, folder, out, progress=False, state=FakeState(0, 2))
    assert zero.scored + zero.errors == 3 and zero.rows_in_file == 6
    assert shard_paths(out) == []
    rows = read_rows(out)
    assert len(rows) == 6 and len({r["id"] for r in rows}) == 6
    assert sum("error" in r for r in rows) == 1


def test_uncoordinated_processes_are_refused(scorer, folder, tmp_path, monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")  # a launcher started 2 processes, but this one sees only itself
    with pytest.raises(RuntimeError, match="WORLD_SIZE is 2"):
        score_dataset(scorer, folder, tmp_path / "o.jsonl", progress=False, state=FakeState(0, 1))
    assert not (tmp_path / "o.jsonl").exists()


def test_changed_factor_set_is_refused_on_resume(scorer, folder, tmp_path):
    from cleanmap_train.scoring.writer import OutputError

    out = tmp_path / "scores.jsonl"
    out.write_text(json.dumps({"id": "f0.png", "factors": {"fog": 1, "visibility": 2}, "c_l": 0.2, "visibility": 2,
                               "gcs": 1.5, "dpcs": 1.5}) + "\n")
    with pytest.raises(OutputError, match="same --factors-set"):
        score_dataset(scorer, folder, out, progress=False)


def test_cli_scores_real_photos_one_valid_row_each(checkpoint, tmp_path, capsys):
    out = tmp_path / "real.jsonl"
    # the three small fixture folders (the 240 Cracks-and-Potholes files would only slow this down)
    photos = tmp_path / "real"
    for name in ("udacity_highway", "tusimple_lanenet", "culane_sample"):
        shutil.copytree(REAL_IMAGES / name, photos / name)
    assert main(["score", "--model", str(checkpoint / "model"), "--images", str(photos), "--out", str(out),
                 "--batch-size", "11", "--factors-set", "clear_day", "--no-progress"]) == 0
    want = sorted(p.relative_to(photos).as_posix() for p in photos.rglob("*")
                  if p.suffix.lower() in IMAGE_EXTENSIONS)
    assert len(want) == 28  # 15 photos and 13 masks (TuSimple binary and instance, the CULane frame's), all images
    rows = read_rows(out)
    assert sorted(r["id"] for r in rows) == want
    for r in rows:
        assert set(r) == {"id", "factors", "distributions", "c_l", "visibility", "gcs", "dpcs"}
        assert set(r["factors"]) == set(FACTOR_SETS["clear_day"]) == set(r["distributions"])
        assert all(len(d) == 11 and abs(sum(d) - 1) < 1e-6 for d in r["distributions"].values())
        assert 0 < r["c_l"] < 1 and r["visibility"] == r["factors"]["visibility"]
        assert r["distributions"]["visibility"][10] > 0.9  # the checkpoint's model answers "10"
    assert "scored 28 images (0 unreadable, 0 already written)" in capsys.readouterr().out


@pytest.mark.parametrize("argv,needle", [
    (["--images", "NOPE"], "no such file or folder"),
    (["--batch-size", "0"], "--batch-size"),
])
def test_cli_usage_errors(checkpoint, tmp_path, capsys, argv, needle):
    base = {"--model": str(checkpoint / "model"), "--images": str(REAL_IMAGES / "udacity_highway"),
            "--out": str(tmp_path / "o.jsonl")}
    base.update(dict(zip(argv[::2], argv[1::2], strict=True)))
    assert main(["score", *[x for kv in base.items() for x in kv], "--no-progress"]) == 2
    assert needle in capsys.readouterr().err
    assert main(["score", "--model", str(tmp_path), "--images", str(REAL_IMAGES), "--out", str(tmp_path / "o.jsonl")]) == 2
    assert "not a model directory" in capsys.readouterr().err
