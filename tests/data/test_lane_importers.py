"""TuSimple, CULane and instance-mask lane labels -> rows with a lanes annotation (real fixtures)."""

import json
import shutil
from pathlib import Path

import datasets
import numpy as np
import pytest
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.data.lane_annotations import parse_lanes
from cleanmap_train.data.lane_importers import (
    LaneLabelError,
    import_tusimple,
    instance_mask_row,
    read_culane_categories,
    read_culane_lines,
    read_tusimple_labels,
)
from cleanmap_train.data.lane_questions import lane_samples
from cleanmap_train.data.schema import FEATURES, validate_dataset

REAL = Path(__file__).resolve().parents[2] / "fixtures" / "real_images"
TUSIMPLE = REAL / "tusimple_lanenet"
CULANE = REAL / "culane_night_clip"
CLIP = "nightblur05312336_0004.MP4"


def _sides(row):
    return [ln.side for ln in parse_lanes(row["lanes"]).lines]


def _visible(row):
    return [ln.visible for ln in parse_lanes(row["lanes"]).lines]


def tusimple_label(mask: np.ndarray, raw_file: str) -> dict:
    """A TuSimple label line made from an instance mask: each lane's mean column on the rows
    160, 170, ... 710 (-2 where the lane has no pixel), as TuSimple's annotators give x per h_sample."""
    ys = list(range(160, 720, 10))
    lanes = []
    for v in sorted(set(np.unique(mask)) - {0}):
        xs = []
        for y in ys:
            cols = np.nonzero(mask[y] == v)[0]
            xs.append(int(round(cols.mean())) if cols.size else -2)
        lanes.append(xs)
    return {"lanes": lanes, "h_samples": ys, "raw_file": raw_file}


@pytest.fixture(scope="module")
def tusimple_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("tusimple")
    lines = []
    for k in (0, 3):
        raw = f"clips/0530/{k}/20.jpg"
        (root / raw).parent.mkdir(parents=True)
        shutil.copy(TUSIMPLE / "image" / f"000{k}.jpg", root / raw)
        mask = np.array(Image.open(TUSIMPLE / "gt_instance_image" / f"000{k}.png"))
        lines.append(json.dumps(tusimple_label(mask, raw)))
    (root / "label_data_0530.json").write_text("\n".join(lines) + "\n")
    return root


def test_instance_masks_give_sides_and_measured_visibility():
    rows = [instance_mask_row(TUSIMPLE / "image" / f"000{k}.jpg", TUSIMPLE / "gt_instance_image" / f"000{k}.png",
                              f"000{k}.jpg") for k in (0, 3, 5)]
    assert [_sides(r) for r in rows] == [[-2, -1, 1, 2], [-2, -1, 1, 2, 3], [-2, -1, 1, 2]]
    assert all(all(_visible(r)) for r in rows)  # overcast daytime highway: every line measured visible
    ann = parse_lanes(rows[0]["lanes"])
    assert not ann.complete and ann.ego_lane is None and ann.line(-1).style is None
    # the ego lane's lines straddle the image centre
    assert ann.line(-1).x_at(0.9) < 0.5 < ann.line(1).x_at(0.9)
    tasks = [q.task for q, _ in lane_samples(rows[0])]
    assert tasks == ["left_line_visible", "left_line_position", "right_line_visible", "right_line_position"]


def test_tusimple_labels_import_like_their_instance_masks(tusimple_root):
    rows = import_tusimple([tusimple_root / "label_data_0530.json"], tusimple_root)
    assert [r["id"] for r in rows] == ["clips/0530/0/20.jpg", "clips/0530/3/20.jpg"]
    assert [_sides(r) for r in rows] == [[-2, -1, 1, 2], [-2, -1, 1, 2, 3]]
    assert all(r["source"] == "tusimple" and r["visibility"] is None for r in rows)
    assert rows[0]["image"]["bytes"] == (TUSIMPLE / "image" / "0000.jpg").read_bytes()
    mask_row = instance_mask_row(TUSIMPLE / "image" / "0000.jpg", TUSIMPLE / "gt_instance_image" / "0000.png", "m")
    a, b = parse_lanes(rows[0]["lanes"]), parse_lanes(mask_row["lanes"])
    for la, lb in zip(a.lines, b.lines, strict=True):  # the same lanes: positions within 1 grid step
        assert la.x_at(0.5) is not None and abs(la.x_at(0.5) - lb.x_at(0.5)) < 0.01


def test_tusimple_label_errors_name_file_and_line(tmp_path, tusimple_root):
    bad = tmp_path / "label.json"
    good = (tusimple_root / "label_data_0530.json").read_text().splitlines()[0]
    bad.write_text(good + "\n{not json\n")
    with pytest.raises(LaneLabelError, match=r"label.json:2: not a JSON object"):
        read_tusimple_labels(bad)
    bad.write_text(json.dumps({"lanes": [[1, 2]], "h_samples": [10, 20, 30], "raw_file": "a.jpg"}) + "\n")
    with pytest.raises(LaneLabelError, match=r"label.json:1: lane 0 must hold one x per h_sample \(3\)"):
        read_tusimple_labels(bad)
    bad.write_text(json.dumps({"lanes": [], "h_samples": [], "raw_file": "../../etc/x.jpg"}) + "\n")
    with pytest.raises(LaneLabelError, match=r"label.json:1: raw_file '../../etc/x.jpg' leads outside"):
        import_tusimple([bad], tusimple_root)


def test_culane_lines_and_category_lists(tmp_path):
    lanes = read_culane_lines(CULANE / CLIP / "03060.lines.txt")
    assert len(lanes) == 4 and [len(p) for p in lanes] == [18, 32, 32, 28]
    assert lanes[0][0] == pytest.approx((-27.1047, 450.0))  # outside the image: dropped on import
    assert read_culane_lines(tmp_path / "missing.lines.txt") == []
    odd = tmp_path / "odd.lines.txt"
    odd.write_text("1 2 3 4\n5 6 7\n")
    with pytest.raises(LaneLabelError, match=r"odd.lines.txt:2: expected finite \(x, y\) pairs, got 3 numbers"):
        read_culane_lines(odd)
    split = tmp_path / "test_split"
    split.mkdir()
    (split / "test0_normal.txt").write_text(f"/{CLIP}/01950.jpg\n")
    (split / "test8_night.txt").write_text(f"/{CLIP}/02250.jpg\n/{CLIP}/03060.jpg\n")
    assert read_culane_categories(split) == {f"{CLIP}/01950.jpg": "normal", f"{CLIP}/02250.jpg": "night",
                                             f"{CLIP}/03060.jpg": "night"}
    (split / "test2_hlight.txt").write_text(f"/{CLIP}/01950.jpg\n")
    with pytest.raises(LaneLabelError, match=r"test8_night.txt:1: .*01950.jpg is already in the 'hlight' list|"
                                              r"test2_hlight.txt:1: .*01950.jpg is already in the 'normal' list"):
        read_culane_categories(split)
    (split / "test2_hlight.txt").unlink()
    (split / "test9_fog.txt").write_text("")
    with pytest.raises(LaneLabelError, match="unknown CULane category 'fog'"):
        read_culane_categories(split)


def test_cli_import_culane_with_categories(tmp_path):
    split = tmp_path / "test_split"
    split.mkdir()
    (split / "test0_normal.txt").write_text(f"/{CLIP}/01950.jpg\n")
    (split / "test8_night.txt").write_text(f"/{CLIP}/02250.jpg\n/{CLIP}/03060.jpg\n")
    out = tmp_path / "culane"
    assert main(["data", "import-culane", "--root", str(CULANE), "--categories", str(split), "--out", str(out)]) == 0
    ds = datasets.load_from_disk(str(out))
    assert ds.features == FEATURES and validate_dataset(ds) == []
    table = ds.remove_columns("image")
    assert table["id"] == [f"{CLIP}/01950.jpg", f"{CLIP}/02250.jpg", f"{CLIP}/03060.jpg"]
    assert table["condition"] == ["normal", "night", "night"]
    assert [_sides(r) for r in table] == [[-2, -1, 1], [-2, -1, 1], [-2, -1, 1, 2]]
    # measured: the far-left line of 03060 is lost in the dark; the others are visible
    assert [_visible(r) for r in table] == [[True] * 3, [True] * 3, [False, True, True, True]]
    card = (out / "README.md").read_text()
    assert "lane-annotated" in card and "import-culane --root" in card
    # a list entry that leaves the root is refused, nothing written
    lst = tmp_path / "list.txt"
    lst.write_text("/../../x.jpg\n")
    assert main(["data", "import-culane", "--root", str(CULANE), "--list", str(lst), "--out",
                 str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()


def test_cli_import_lane_masks_and_tusimple(tmp_path, tusimple_root):
    images, masks = tmp_path / "images", tmp_path / "instance"
    images.mkdir(), masks.mkdir()
    for k in (1, 2):
        shutil.copy(TUSIMPLE / "image" / f"000{k}.jpg", images)
        shutil.copy(TUSIMPLE / "gt_instance_image" / f"000{k}.png", masks)
    out = tmp_path / "masks"
    assert main(["data", "import-lane-masks", "--images", str(images), "--masks", str(masks), "--out", str(out),
                 "--source", "tusimple_lanenet"]) == 0
    ds = datasets.load_from_disk(str(out))
    assert ds["id"] == ["0001.jpg", "0002.jpg"] and validate_dataset(ds, decode_images=False) == []
    (masks / "0002.png").unlink()
    assert main(["data", "import-lane-masks", "--images", str(images), "--masks", str(masks), "--out",
                 str(tmp_path / "m2")]) == 2
    assert set(ds["source"]) == {"tusimple_lanenet"}
    out2 = tmp_path / "tus"
    assert main(["data", "import-tusimple", "--labels", str(tusimple_root / "label_data_0530.json"), "--root",
                 str(tusimple_root), "--out", str(out2), "--max-rows", "1"]) == 0
    assert datasets.load_from_disk(str(out2))["id"] == ["clips/0530/0/20.jpg"]


def test_tusimple_duplicate_raw_file_and_non_finite_x_are_refused_with_file_and_line(tmp_path, tusimple_root, capsys):
    """Two lines with one raw_file would be two rows with one id (which `data validate` rejects); a
    NaN or Infinity x (which Python's JSON parser reads) would drop its lane without a word."""
    lines = (tusimple_root / "label_data_0530.json").read_text().splitlines()
    labels = tmp_path / "label.json"
    labels.write_text(lines[0] + "\n\n" + lines[1] + "\n" + lines[0] + "\n")
    out = tmp_path / "out"
    cmd = ["data", "import-tusimple", "--labels", str(labels), "--root", str(tusimple_root), "--out", str(out)]
    assert main(cmd) == 2
    assert capsys.readouterr().err == (f"cleanmap data: error: {labels}:4: raw_file 'clips/0530/0/20.jpg' is already "
                                       f"labelled at {labels}:1; a photo is one row (its id); nothing was written\n")
    assert not out.exists()
    other = tmp_path / "label_b.json"  # the same photo in a second label file
    other.write_text(lines[0] + "\n")
    with pytest.raises(LaneLabelError, match=rf"label_b.json:1: raw_file 'clips/0530/0/20.jpg' is already labelled "
                                             rf"at {tusimple_root}/label_data_0530.json:1"):
        import_tusimple([tusimple_root / "label_data_0530.json", other], tusimple_root)
    for bad in ("NaN", "Infinity", "-Infinity", "1e999"):
        obj = json.loads(lines[0])
        k = next(i for i, x in enumerate(obj["lanes"][1]) if x != -2)
        text = json.dumps(obj).replace("[" + ", ".join(map(str, obj["lanes"][1])) + "]",
                                       "[" + ", ".join(map(str, obj["lanes"][1][:k] + [bad] + obj["lanes"][1][k + 1:]))
                                       + "]", 1)
        labels.write_text(lines[1] + "\n" + text + "\n")
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"cleanmap data: error: {labels}:2: lane 1 has x=") and err.count("\n") == 1, err
        assert f"at h_sample {obj['h_samples'][k]}; an x must be a finite number (-2 where the lane has no point)" in err
        assert not out.exists()


def test_culane_image_listed_twice_is_refused(tmp_path):
    from cleanmap_train.data.lane_importers import import_culane

    with pytest.raises(LaneLabelError, match=r"^list.txt entry 3: a/1.jpg is already entry 1; a photo is one row$"):
        import_culane(tmp_path, ["a/1.jpg", "a/2.jpg", "a/1.jpg"], where="list.txt")


@pytest.mark.parametrize("outside_text", ["root:x:0:0:root:/root:/bin/bash\n", "10 400 20 300\n30 400 40 300\n"])
def test_a_culane_label_file_linked_out_of_the_root_is_refused_unread(tmp_path, outside_text):
    from cleanmap_train.data.lane_importers import import_culane

    root = tmp_path / "culane"
    (root / CLIP).mkdir(parents=True)
    shutil.copy(CULANE / CLIP / "01950.jpg", root / CLIP / "01950.jpg")
    secret = tmp_path / "secret.txt"
    secret.write_text(outside_text)
    (root / CLIP / "01950.lines.txt").symlink_to(secret)
    with pytest.raises(LaneLabelError) as err:
        import_culane(root, [f"{CLIP}/01950.jpg"], where="list.txt")
    assert str(err.value) == (f"list.txt entry 1: label file '{CLIP}/01950.lines.txt' leads outside {root} "
                              f"(to {secret}); paths read from a file must stay inside their root")
    (root / CLIP / "01950.lines.txt").unlink()  # no label at all is a photo without lanes
    assert import_culane(root, [f"{CLIP}/01950.jpg"])[0]["id"] == f"{CLIP}/01950.jpg"
