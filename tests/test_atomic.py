"""Atomic output files (cleanmap_train.atomic) and paths that stay inside their root (cleanmap_train.paths)."""

import errno
import os

import pytest

from cleanmap_train import atomic
from cleanmap_train.jsonl import read_jsonl, write_jsonl
from cleanmap_train.paths import PathOutsideRoot, inside


def test_write_replaces_whole_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "sub" / "out.json"
    atomic.write_json(p, {"a": 1})
    assert p.read_text() == '{\n  "a": 1\n}\n'
    os.chmod(p, 0o640)
    atomic.write_text(p, "two\n")
    assert p.read_text() == "two\n" and (p.stat().st_mode & 0o777) == 0o640
    assert sorted(x.name for x in p.parent.iterdir()) == ["out.json"]


def test_a_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("old\n")
    with pytest.raises(ZeroDivisionError), atomic.atomic_path(p) as tmp:
        tmp.write_text("half")
        1 / 0  # noqa: B018 - the writer dies mid-way
    assert p.read_text() == "old\n" and sorted(x.name for x in tmp_path.iterdir()) == ["out.txt"]


def test_a_stale_temporary_of_a_killed_writer_is_removed_by_the_next_write(tmp_path):
    p = tmp_path / "map.osm"
    (tmp_path / ".map.osm.k1ll3d.tmp").write_text("<osm>cut")
    atomic.write_text(p, "<osm/>\n")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["map.osm"]


def test_a_full_disk_is_one_line_naming_the_file(tmp_path, monkeypatch):
    p = tmp_path / "rows.jsonl"
    write_jsonl(p, [{"id": "a"}])

    real_replace = os.replace

    def full(*a):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(atomic.os, "replace", full)
    with pytest.raises(atomic.OutputWriteError) as err:
        write_jsonl(p, [{"id": "a"}, {"id": "b"}])
    assert str(err.value) == f"{p}: cannot write (No space left on device); its previous version is unchanged"
    assert err.value.errno == errno.ENOSPC
    monkeypatch.setattr(atomic.os, "replace", real_replace)
    assert read_jsonl(p) == [{"id": "a"}] and sorted(x.name for x in tmp_path.iterdir()) == ["rows.jsonl"]


def test_dev_full_is_a_full_disk(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    with pytest.raises(OSError) as err, open("/dev/full", "wb") as fh:
        fh.write(b"x")
        fh.flush()
    assert err.value.errno == errno.ENOSPC


def test_inside_refuses_escapes_and_absolute_paths(tmp_path):
    root = tmp_path / "root"
    (root / "a").mkdir(parents=True)
    (root / "a" / "x.png").write_bytes(b"")
    (root / "out").symlink_to(tmp_path)
    (root / "loop").symlink_to(root / "loop")
    assert inside(root, "a/x.png") == (root / "a" / "x.png").resolve()
    assert inside(root, "a/../a/x.png") == (root / "a" / "x.png").resolve()
    for entry in ("../x.png", "a/../../x.png", "out/root/a/x.png/../../../secret"):
        with pytest.raises(PathOutsideRoot, match="leads outside"):
            inside(root, entry, what="image")
    with pytest.raises(PathOutsideRoot, match="leads outside"):
        inside(root, "out/other.png")  # a symlink out of the root
    with pytest.raises(PathOutsideRoot, match="cannot be resolved"):
        inside(root, "loop/x.png")
    with pytest.raises(PathOutsideRoot, match="is an absolute path; give it relative to .* \\(use the flag\\)"):
        inside(root, "/etc/passwd", hint="use the flag")
    assert inside(root, "/etc/passwd", allow_absolute=True).as_posix() == "/etc/passwd"
    with pytest.raises(PathOutsideRoot, match="NUL"):
        inside(root, "a\x00b")


def test_save_figure_writes_the_suffixs_format_whole_or_not_at_all(tmp_path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    FigureCanvasAgg(fig)
    fig.add_subplot().plot([0, 1], [1, 0])
    png, svg = tmp_path / "plot.png", tmp_path / "plot.svg"
    assert atomic.save_figure(fig, png, dpi=20) == png
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    atomic.save_figure(fig, svg)
    assert b"<svg" in svg.read_bytes()[:500]
    before = png.read_bytes()
    with pytest.raises(TypeError, match="not_a_savefig_argument"):  # savefig dies mid-way
        atomic.save_figure(fig, png, not_a_savefig_argument=1)
    assert png.read_bytes() == before
    with pytest.raises(ValueError, match="needs a suffix naming its format"):
        atomic.save_figure(fig, tmp_path / "plot")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["plot.png", "plot.svg"]


def test_atomic_dir_replaces_a_folder_whole_or_not_at_all(tmp_path):
    from cleanmap_train.atomic import atomic_dir

    umask = os.umask(0)
    os.umask(umask)
    out = tmp_path / "ds"
    with atomic_dir(out) as d:
        (d / "a.arrow").write_text("one")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"] and (out / "a.arrow").read_text() == "one"
    with pytest.raises(KeyboardInterrupt), atomic_dir(out) as d:  # killed half-way: the old folder stays
        (d / "a.arrow").write_text("tw")
        raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"] and (out / "a.arrow").read_text() == "one"
    (tmp_path / ".ds.k1ll3d.tmp").mkdir()  # what a process killed outright left
    with atomic_dir(out) as d:
        (d / "b.arrow").write_text("two")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"] and sorted(p.name for p in out.iterdir()) == ["b.arrow"]
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask  # as mkdir makes it, not mkdtemp's private 0o700
