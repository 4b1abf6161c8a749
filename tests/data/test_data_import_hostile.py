"""Hostile and broken annotation files: paths out of the images root, NaN and infinite scores,
Unicode line breaks inside a JSON row, bytes that are not UTF-8."""

import hashlib
import json

import numpy as np
import pytest
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.data.importers import AnnotationError, import_annotations


@pytest.fixture()
def layout(tmp_path):
    """``tmp/root/imgs/a.png`` (inside) and ``tmp/root/outside.png`` (outside the images root)."""
    imgs = tmp_path / "root" / "imgs"
    imgs.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for p in (imgs / "a.png", tmp_path / "root" / "outside.png"):
        Image.fromarray(rng.integers(0, 255, (16, 20, 3), dtype=np.uint8)).save(p)
    (imgs / "link.png").symlink_to(tmp_path / "root" / "outside.png")
    return imgs


def _write(path, rows):
    path.write_text("\n".join(r if isinstance(r, str) else json.dumps(r) for r in rows) + "\n")
    return path


@pytest.mark.parametrize("image,reason", [
    ("../outside.png", "image '../outside.png' leads outside"),
    ("sub/../../outside.png", "image 'sub/../../outside.png' leads outside"),
    ("link.png", "image 'link.png' leads outside"),  # a symlink out of the root
    ("../../../../../../etc/passwd", "leads outside"),
])
def test_a_path_out_of_the_images_root_is_refused_with_its_line(layout, tmp_path, image, reason):
    path = _write(tmp_path / "ann.jsonl", [{"image": "a.png", "visibility": 3}, {"image": image, "visibility": 5}])
    with pytest.raises(AnnotationError) as err:
        import_annotations(path, layout)
    assert len(err.value.problems) == 1 and err.value.problems[0].startswith(f"{path}:2: ")
    assert reason in err.value.problems[0]
    res = import_annotations(path, layout, skip_invalid=True)
    assert [r["id"] for r in res.rows] == ["a.png"] and [r.line for r in res.rejected] == [2]


def test_absolute_paths_need_the_flag(layout, tmp_path, capsys):
    outside = tmp_path / "root" / "outside.png"
    path = _write(tmp_path / "ann.jsonl", [{"image": str(outside), "visibility": 5}])
    with pytest.raises(AnnotationError, match=r":1: image '.*outside.png' is an absolute path.*--allow-absolute-paths"):
        import_annotations(path, layout)
    res = import_annotations(path, layout, allow_absolute=True)
    assert hashlib.md5(res.rows[0]["image"]["bytes"]).hexdigest() == hashlib.md5(outside.read_bytes()).hexdigest()
    base = ["data", "import", "--annotations", str(path), "--images-root", str(layout)]
    assert main([*base, "--out", str(tmp_path / "o1")]) == 2
    assert "is an absolute path" in capsys.readouterr().err and not (tmp_path / "o1").exists()
    assert main([*base, "--out", str(tmp_path / "o2"), "--allow-absolute-paths"]) == 0
    assert "imported 1, rejected 0" in capsys.readouterr().out


@pytest.mark.parametrize("text,reason", [
    ('{"image": "a.png", "visibility": NaN}', "NaN is not a JSON number"),
    ('{"image": "a.png", "fog": Infinity}', "Infinity is not a JSON number"),
    ('{"image": "a.png", "human_confidence": -Infinity}', "-Infinity is not a JSON number"),
])
def test_nan_and_infinities_in_jsonl_are_rejected(layout, tmp_path, text, reason):
    path = _write(tmp_path / "ann.jsonl", [text])
    with pytest.raises(AnnotationError) as err:
        import_annotations(path, layout)
    assert err.value.problems[0].startswith(f"{path}:1: not valid JSON") and reason in err.value.problems[0]


def test_nan_and_infinities_in_csv_are_rejected(layout, tmp_path):
    path = tmp_path / "ann.csv"
    path.write_text("image,visibility,fog,human_confidence\na.png,nan,,\na.png,,inf,\na.png,,,nan\na.png,4,,\n")
    res = import_annotations(path, layout, skip_invalid=True)
    assert [(r.line, r.reason) for r in res.rejected] == [
        (2, "visibility=nan is not a score (leave it empty or null for not annotated)"),
        (3, "fog=inf is not a score (leave it empty or null for not annotated)"),
        (4, "human_confidence=nan must be a number in 0..10")]
    assert [r["visibility"] for r in res.rows] == [4]


def test_unicode_line_breaks_inside_a_row_keep_the_row_and_the_line_numbers(layout, tmp_path):
    rows = [{"image": "a.png", "id": "x", "description": "wet\u2028road"},
            {"image": "a.png", "id": "y", "description": "next\u0085line\u2029end"},
            {"image": "a.png", "id": "z", "fog": 11}]
    path = tmp_path / "ann.jsonl"
    path.write_text("\n".join(json.dumps(r, ensure_ascii=False) for r in rows) + "\n", encoding="utf-8")
    res = import_annotations(path, layout, skip_invalid=True)
    assert [r["description"] for r in res.rows] == ["wet\u2028road", "next\u0085line\u2029end"]
    assert [(r.line, r.reason) for r in res.rejected] == [(3, "fog=11 is outside 0..10")]


@pytest.mark.parametrize("suffix", [".jsonl", ".csv"])
def test_a_line_that_is_not_utf8_is_one_rejected_row(layout, tmp_path, capsys, suffix):
    if suffix == ".jsonl":
        lines = [b'{"image": "a.png", "id": "p", "visibility": 1}', b'{"image": "a.png", "id": "q\xff"}',
                 b'{"image": "a.png", "id": "r", "visibility": 2}']
    else:
        lines = [b"image,id,visibility", b"a.png,p,1", b"a.png,q\xfe,3", b"a.png,r,2"]
    path = tmp_path / f"ann{suffix}"
    path.write_bytes(b"\n".join(lines) + b"\n")
    bad_line = 2 if suffix == ".jsonl" else 3
    with pytest.raises(AnnotationError) as err:
        import_annotations(path, layout)
    assert err.value.problems == [f"{path}:{bad_line}: not UTF-8 text (byte 0x{'ff' if suffix == '.jsonl' else 'fe'} "
                                  f"at column {28 if suffix == '.jsonl' else 8})"]
    assert err.value.row_level
    res = import_annotations(path, layout, skip_invalid=True)
    assert [r["id"] for r in res.rows] == ["p", "r"] and [r.line for r in res.rejected] == [bad_line]
    out = tmp_path / "out"
    args = ["data", "import", "--annotations", str(path), "--images-root", str(layout), "--out", str(out)]
    assert main(args) == 2
    assert "use --skip-invalid" in capsys.readouterr().err
    assert main([*args, "--skip-invalid"]) == 0
    assert "imported 2, rejected 1" in capsys.readouterr().out
    assert json.loads((out / "rejected.jsonl").read_text())["line"] == bad_line


@pytest.mark.parametrize("linked", ["images", "masks"])
def test_photo_folders_refuse_a_link_out_of_the_folder(tmp_path, capsys, linked):
    from cleanmap_train.data.photos import PhotoError, pair_images_and_masks

    images, masks = tmp_path / "images", tmp_path / "masks"
    images.mkdir(), masks.mkdir()
    for d in (images, masks):
        Image.new("L", (16, 8)).save(d / "a.png")
    Image.new("L", (16, 8)).save(tmp_path / "elsewhere.png")
    (tmp_path / linked / "b.png").symlink_to(tmp_path / "elsewhere.png")
    Image.new("L", (16, 8)).save((masks if linked == "images" else images) / "b.png")
    what = "image" if linked == "images" else "mask"
    want = (f"{what} 'b.png' leads outside {tmp_path / linked} (to {tmp_path / 'elsewhere.png'}); paths read from "
            "a file must stay inside their root (a link out of the folder is not followed)")
    with pytest.raises(PhotoError) as err:  # cleanmap data degrade
        pair_images_and_masks(images, masks)
    assert str(err.value) == want
    assert main(["data", "import-lane-masks", "--images", str(images), "--masks", str(masks),
                 "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip() == f"cleanmap data: error: {want}"
    assert not (tmp_path / "out").exists()
