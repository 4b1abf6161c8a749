"""``cleanmap export --force`` replaces an earlier export only: an --out that is, holds or lies inside
the checkpoint, or a folder of something else, is refused before anything is written or deleted."""

from __future__ import annotations

import shutil

from cleanmap_train.cli import main


def _export(checkpoint, out, *extra) -> list[str]:
    return ["export", "--checkpoint", str(checkpoint), "--out", str(out), "--device", "cpu", *extra]


def test_an_out_on_the_checkpoint_is_refused(checkpoint, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(checkpoint.parent, run)
    ckpt = run / "checkpoint-1"
    before = sorted(str(p.relative_to(run)) for p in run.rglob("*"))
    for out, rel, given in ((ckpt, "is", ckpt), (run, "holds", ckpt), (ckpt / "model" / "x", "lies inside", ckpt)):
        assert main(_export(ckpt, out, "--force")) == 2
        assert capsys.readouterr().err == (f"cleanmap export: error: {out}: {rel} the checkpoint {given}; "
                                           "export to another folder\n")
    assert sorted(str(p.relative_to(run)) for p in run.rglob("*")) == before  # nothing deleted


def test_force_replaces_an_earlier_export_only(checkpoint, tmp_path, capsys):
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "todo.txt").write_text("keep me")
    assert main(_export(checkpoint, mine, "--force")) == 2
    assert capsys.readouterr().err == (f"cleanmap export: error: {mine}: --force replaces an earlier export (with "
                                       "export_info.json); this folder is not one: export to another folder\n")
    assert sorted(p.name for p in mine.iterdir()) == ["todo.txt"]


def test_a_nan_or_negative_tolerance_is_refused(checkpoint, tmp_path, capsys):
    for value in ("nan", "-1e-4"):
        assert main(_export(checkpoint, tmp_path / "e", f"--tolerance={value}")) == 2
        assert capsys.readouterr().err == f"cleanmap export: error: tolerance must be >= 0, got {float(value)}\n"
    assert not (tmp_path / "e").exists()
