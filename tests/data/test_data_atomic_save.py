"""Every ``cleanmap data`` dataset is written atomically: the Arrow files and the card go to a temporary
folder beside ``--out``, renamed onto it when complete. A kill or a full disk during the save leaves
no folder (or the earlier dataset, with ``--overwrite``), so the rerun is not refused as "not empty"."""

from __future__ import annotations

import errno
import os
import resource
import subprocess
import sys
from pathlib import Path

import datasets
import pytest

from cleanmap_train.cli import main

ROOT = Path(__file__).resolve().parents[2]
SYNTH = ["data", "synth", "--n", "4", "--image-size", "32", "--seed", "1"]


def _cut_short(kind):
    """A ``save_to_disk`` that writes part of the Arrow file, then fails as ``kind`` says."""
    def save(self, path, *a, **k):
        Path(path, "data-00000-of-00001.arrow").write_bytes(b"ARROW1\0\0partial")
        if kind == "kill":
            raise KeyboardInterrupt
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return save


def test_a_save_killed_half_way_leaves_no_folder_and_the_rerun_writes_it(tmp_path, monkeypatch, capsys):
    out = tmp_path / "synth"
    with monkeypatch.context() as m:
        m.setattr(datasets.Dataset, "save_to_disk", _cut_short("kill"))
        assert main([*SYNTH, "--out", str(out)]) == 130  # Ctrl-C: one line, exit 130
    assert capsys.readouterr().err.splitlines()[-1].startswith("cleanmap data: interrupted (Ctrl-C)")
    assert list(tmp_path.iterdir()) == []  # no cut-short dataset, no temporary folder
    assert main([*SYNTH, "--out", str(out)]) == 0  # not refused as "not empty"
    assert len(datasets.load_from_disk(str(out))) == 4 and (out / "README.md").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synth"]


def test_a_full_disk_with_overwrite_keeps_the_earlier_dataset(tmp_path, monkeypatch, capsys):
    out = tmp_path / "synth"
    assert main([*SYNTH, "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    capsys.readouterr()
    monkeypatch.setattr(datasets.Dataset, "save_to_disk", _cut_short("full"))
    assert main(["data", "synth", "--n", "6", "--image-size", "32", "--out", str(out), "--overwrite"]) == 1
    assert capsys.readouterr().err == (f"cleanmap data: error: {out}: cannot write (No space left on device); "
                                       "its previous version is unchanged\n")
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synth"]


@pytest.mark.slow
def test_cleanmap_data_synth_on_a_full_disk_exits_1_in_one_line(tmp_path):
    """The real command under a file-size limit (RLIMIT_FSIZE: EFBIG, what a full disk does to a writer)."""
    out = tmp_path / "synth"
    cmd = [sys.executable, "-m", "cleanmap_train", "data", "synth", "--n", "40", "--image-size", "64", "--out", str(out)]

    def small_disk():
        resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))

    full = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, preexec_fn=small_disk, timeout=300)
    assert full.returncode == 1, full.stderr
    assert full.stderr.splitlines()[-1] == f"cleanmap data: error: {out}: cannot write (File too large); nothing was written"
    assert "Traceback" not in full.stderr and list(tmp_path.iterdir()) == []
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert again.returncode == 0, again.stderr
    assert len(datasets.load_from_disk(str(out))) == 40
