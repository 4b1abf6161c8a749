"""A full disk while scoring: one line naming the file and the rows kept, exit 1, no cut line, and
the same command resumes with every id written once."""

from __future__ import annotations

import errno
import json
import os
import re
import resource
import subprocess
import sys

import pytest

from cleanmap_train.atomic import OutputWriteError
from cleanmap_train.scoring.writer import JournalWriter, read_jsonl, write_rows


class _FillsUp:
    """A file object that takes ``room`` more bytes, then fails the way a full disk does."""

    def __init__(self, fh, room: int):
        self.fh, self.room = fh, room

    def write(self, data: bytes) -> int:
        if len(data) > self.room:
            self.fh.write(data[: self.room])  # part of the batch reaches the file
            self.fh.flush()
            self.room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return self.fh.write(data)

    def __getattr__(self, name):
        return getattr(self.fh, name)


def test_a_full_disk_cuts_the_journal_back_to_whole_rows(tmp_path):
    out = tmp_path / "s.jsonl"
    with JournalWriter(out) as w:
        w.write([{"id": "a"}, {"id": "b"}])
        w._file = _FillsUp(w._file, room=25)
        with pytest.raises(OutputWriteError) as err:
            w.write([{"id": "c", "x": "y" * 40}, {"id": "d"}])
    assert str(err.value) == (f"{out}: cannot write (No space left on device); kept the 2 whole rows written "
                              "before; rerun the same command to resume")
    assert out.read_bytes() == b'{"id":"a"}\n{"id":"b"}\n'  # the cut line is gone
    with JournalWriter(out) as w:  # the rerun appends after them
        assert w.rows == 2
        w.write([{"id": "c"}])
    assert [r["id"] for r in read_jsonl(out)] == ["a", "b", "c"]


def test_a_failed_merge_keeps_the_shards_and_the_old_file(tmp_path, monkeypatch):
    import cleanmap_train.atomic as atomic

    out = tmp_path / "s.parquet"
    shard = tmp_path / "s.parquet.shard-00000-of-00001.jsonl"
    shard.write_text('{"id":"a"}\n')

    def full(*a):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(atomic.os, "replace", full)
    with pytest.raises(OutputWriteError, match=r"s.parquet: cannot write \(No space left on device\); nothing was "
                                               r"written; the rows stay in 1 shard journal\(s\) beside it"):
        write_rows([{"id": "a"}], out)
    assert sorted(p.name for p in tmp_path.iterdir()) == [shard.name]


@pytest.mark.slow
def test_cleanmap_score_on_a_full_disk_exits_1_in_one_line_and_resumes(checkpoint, tmp_path):
    """The probe: the output may grow to 2,500 bytes only (RLIMIT_FSIZE: EFBIG, what a full disk
    does to the writer), then a rerun with room completes."""
    from cleanmap_train.scoring.export import probe_images

    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for i in range(7):
        probe_images(1, seed=i)[0].save(imgs / f"p{i}.png")
    out = tmp_path / "s.jsonl"
    cmd = [sys.executable, "-m", "cleanmap_train", "score", "--model", str(checkpoint / "model"), "--images",
           str(imgs), "--out", str(out), "--batch-size", "2", "--factors-set", "clear_day", "--no-progress"]
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    limit = 2500  # bytes: a batch or two of rows fit, seven do not
    def small_disk():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    full = subprocess.run(cmd, capture_output=True, text=True, env=env, preexec_fn=small_disk)
    assert full.returncode == 1, full.stderr
    last = full.stderr.strip().splitlines()[-1]
    m = re.fullmatch(rf"cleanmap score: error: {re.escape(str(out))}: cannot write \(File too large\); kept the "
                     r"(\d+) whole rows written before; rerun the same command to resume", last)
    assert m and "Traceback" not in full.stderr, full.stderr
    kept = [json.loads(x)["id"] for x in out.read_text().splitlines()]  # every line whole: no cut line
    assert len(kept) == int(m.group(1)) and 0 < len(kept) < 7 and len(kept) % 2 == 0  # whole batches of 2
    again = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert again.returncode == 0, again.stderr
    ids = [json.loads(x)["id"] for x in out.read_text().splitlines()]
    assert ids == [f"p{i}.png" for i in range(7)]  # every id once
    assert not (tmp_path / "s.jsonl.lock").exists()


@pytest.mark.slow
def test_cleanmap_export_on_a_full_disk_exits_1_in_one_line_and_keeps_the_earlier_export(checkpoint, tmp_path):
    """safetensors reports a full disk in its own error type: one line naming --out, exit 1, and no
    OUT.export-tmp left; with --force the earlier export is unchanged."""
    out = tmp_path / "export"
    cmd = [sys.executable, "-m", "cleanmap_train", "export", "--checkpoint", str(checkpoint), "--out", str(out),
           "--device", "cpu"]
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")

    def small_disk():
        resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))  # smaller than the LLM's weights

    full = subprocess.run(cmd, capture_output=True, text=True, env=env, preexec_fn=small_disk, timeout=300)
    assert full.returncode == 1, full.stderr
    assert full.stderr.strip().splitlines()[-1] == (f"cleanmap export: error: {out}: cannot write (File too large); "
                                                    f"nothing was written (an export is moved to {out} only when "
                                                    "complete)")
    assert "Traceback" not in full.stderr and sorted(p.name for p in tmp_path.iterdir()) == []
    assert subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300).returncode == 0
    card = (out / "README.md").read_text()
    again = subprocess.run([*cmd, "--force"], capture_output=True, text=True, env=env, preexec_fn=small_disk,
                           timeout=300)
    assert again.returncode == 1 and again.stderr.strip().splitlines()[-1].endswith(
        "cannot write (File too large); the earlier export is unchanged (an export is moved to "
        f"{out} only when complete)"), again.stderr
    assert (out / "README.md").read_text() == card and sorted(p.name for p in tmp_path.iterdir()) == ["export"]
