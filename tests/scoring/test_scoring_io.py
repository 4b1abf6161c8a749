"""Input enumeration (folders, file lists, saved datasets) and the restartable writer."""

import io
import json

import datasets
import numpy as np
import pytest
from PIL import Image

from cleanmap_train.scoring.inputs import InputError, UnreadableImage, open_inputs
from cleanmap_train.scoring.writer import (
    JournalWriter,
    OutputError,
    journal_path,
    merge_shards,
    read_rows,
    scan_output,
    shard_paths,
)


def png_bytes(value: int, size=(20, 10)) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((size[1], size[0], 3), value, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def test_folder_is_recursive_sorted_and_skips_non_images(tmp_path):
    (tmp_path / "b" / "deep").mkdir(parents=True)
    (tmp_path / "b" / "deep" / "x.PNG").write_bytes(png_bytes(1))
    (tmp_path / "a.jpg").write_bytes(png_bytes(2))  # a PNG named .jpg still decodes
    (tmp_path / "LICENSE").write_text("MIT")
    (tmp_path / ".hidden").mkdir()
    (tmp_path / ".hidden" / "h.png").write_bytes(png_bytes(3))
    inputs = open_inputs(tmp_path)
    assert [i.id for i in inputs] == ["a.jpg", "b/deep/x.PNG"]
    img = inputs.load(inputs[1])
    assert img.size == (20, 10) and img.mode == "RGB"


def test_file_list_relative_paths_comments_and_missing_file(tmp_path):
    (tmp_path / "imgs").mkdir()
    (tmp_path / "imgs" / "one.png").write_bytes(png_bytes(5))
    lst = tmp_path / "list.txt"
    lst.write_text("# frames of traversal 3\nimgs/one.png\n\nimgs/gone.png\n")
    inputs = open_inputs(lst)
    assert [i.id for i in inputs] == ["imgs/one.png", "imgs/gone.png"]
    assert inputs.load(inputs[0]).getpixel((0, 0)) == (5, 5, 5)
    with pytest.raises(UnreadableImage, match="gone.png: no such image file"):
        inputs.load(inputs[1])
    lst.write_text("imgs/one.png\nimgs/one.png\n")
    with pytest.raises(InputError, match="appears twice"):
        open_inputs(lst)


def test_saved_dataset_ids_and_corrupt_row(tmp_path):
    ds = datasets.Dataset.from_dict(
        {"id": ["r0", "r1"], "image": [{"bytes": png_bytes(9), "path": None}, {"bytes": b"not an image", "path": None}]},
        features=datasets.Features({"id": datasets.Value("string"), "image": datasets.Image()}))
    ds.save_to_disk(str(tmp_path / "ds"))
    inputs = open_inputs(tmp_path / "ds")
    assert [i.id for i in inputs] == ["r0", "r1"]
    assert inputs.load(inputs[0]).getpixel((3, 3)) == (9, 9, 9)
    with pytest.raises(UnreadableImage, match=r"row 1 \(id 'r1'\): cannot read image"):
        inputs.load(inputs[1])
    with pytest.raises(InputError, match="no 'id' column"):
        open_inputs(ds.remove_columns("id"))


def test_bad_input_paths(tmp_path):
    with pytest.raises(InputError, match="no such file or folder"):
        open_inputs(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no image files"):
        open_inputs(tmp_path / "empty")
    (tmp_path / "blank.txt").write_text("# nothing\n\n")
    with pytest.raises(InputError, match="names no images"):
        open_inputs(tmp_path / "blank.txt")


def test_journal_repairs_a_cut_line_and_resume_sees_every_id(tmp_path):
    out = tmp_path / "scores.jsonl"
    with JournalWriter(out) as w:
        w.write([{"id": "a", "gcs": 1.0}, {"id": "b", "error": "x.png: cannot read image"}])
    with open(out, "ab") as f:  # a kill in the middle of a write
        f.write(b'{"id":"c","gc')
    assert [r["id"] for r in read_rows(out)] == ["a", "b"]
    assert scan_output(out) == ({"a", "b"}, None)
    with JournalWriter(out) as w:
        w.write([{"id": "c", "gcs": 2.0}])
    assert [r["id"] for r in read_rows(out)] == ["a", "b", "c"]
    out.write_text('{"id":"a"}\nnot json\n{"id":"b"}\n')
    with pytest.raises(OutputError, match="line 2"):
        read_rows(out)


@pytest.mark.parametrize("suffix", [".jsonl", ".parquet"])
def test_shards_merge_into_one_file(tmp_path, suffix):
    out = tmp_path / f"scores{suffix}"
    row = {"factors": {"fog": 1, "visibility": 7}, "distributions": {"fog": [0.5, 0.5] + [0.0] * 9,
           "visibility": [0.0] * 7 + [1.0] + [0.0] * 3}, "c_l": 0.7, "visibility": 7, "gcs": 6.8, "dpcs": 7.0}
    for i, n in ((0, 2), (1, 2)):
        assert journal_path(out, i, n).name == f"scores{suffix}.shard-0000{i}-of-00002.jsonl"
        with JournalWriter(journal_path(out, i, n)) as w:
            w.write([{"id": f"p{i}-img{k}", **row} for k in range(3)] + [{"id": f"p{i}-bad", "error": "bad.png: cannot read"}])
    ids, keys = scan_output(out)
    assert len(ids) == 8 and keys == ("fog", "visibility")
    report = merge_shards(out)
    assert report == {"rows": 8, "merged_shards": 2, "duplicates_dropped": 0}
    assert shard_paths(out) == []
    rows = read_rows(out)
    assert sorted(r["id"] for r in rows) == sorted(ids)
    good = next(r for r in rows if r["id"] == "p1-img2")
    assert good["factors"] == {"fog": 1, "visibility": 7} and good["distributions"]["fog"][:2] == [0.5, 0.5]
    bad = next(r for r in rows if r["id"] == "p0-bad")
    assert bad == {"id": "p0-bad", "error": "bad.png: cannot read"}
    if suffix == ".jsonl":
        assert all(json.loads(line)["id"] for line in out.read_text().splitlines())
