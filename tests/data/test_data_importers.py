"""Fleet annotation import: good rows, every kind of bad row, strict vs --skip-invalid."""

import json

import datasets
import numpy as np
import pytest
from data_helpers import REAL, REPO
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.data.importers import AnnotationError, import_annotations
from cleanmap_train.data.schema import FEATURES, validate_dataset

EXAMPLE = REPO / "data_cards" / "examples" / "fleet_annotations_example.jsonl"


@pytest.fixture()
def root(tmp_path):
    """An images root with two small PNGs, one JPEG and one corrupt file."""
    imgs = tmp_path / "imgs"
    (imgs / "cam").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.png", "cam/c.jpg"):
        Image.fromarray(rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)).save(imgs / name)
    (imgs / "broken.png").write_bytes(b"this is not an image")
    return imgs


def write_jsonl(path, rows):
    path.write_text("\n".join(r if isinstance(r, str) else json.dumps(r) for r in rows) + "\n")
    return path


GOOD = [
    {"image": "a.png", "visibility": 8, "fog": 0, "occlusion": 2, "link_area": 6, "timestamp": "2023-05-04T09:30:00"},
    {"id": "cam-c", "image": "cam/c.jpg", "visibility": 3, "lane_condition": 8, "human_confidence": 4.5},
]


def test_good_rows_are_imported(root, tmp_path):
    res = import_annotations(write_jsonl(tmp_path / "ann.jsonl", GOOD), root)
    assert len(res.rows) == 2 and not res.rejected
    a, c = res.rows
    assert a["id"] == "a.png" and a["visibility"] == 8 and a["fog"] == 0 and a["rain"] is None
    assert a["link_area"] == "6" and a["timestamp"] == "2023-05-04T09:30:00" and a["source"] == "fleet:ann.jsonl"
    assert c["id"] == "cam-c" and c["degradation"] == 2 and c["human_confidence"] == 4.5  # 10 - lane_condition
    assert a["image"]["bytes"] == (root / "a.png").read_bytes()


BAD = [
    ({"image": "missing.png", "visibility": 5}, "image 'missing.png' not found"),
    ({"image": "broken.png", "visibility": 5}, "image 'broken.png': cannot read image: cannot identify image file"),
    ({"image": "b.png", "fog": 11}, "fog=11 is outside 0..10"),
    ({"image": "b.png", "fog": -1}, "fog=-1 is outside 0..10"),
    ({"image": "b.png", "rain": 7.5}, "rain=7.5 is not an integer"),
    ({"image": "b.png", "rain": "7"}, "rain='7' is not an integer"),
    ({"image": "b.png", "snow": True}, "snow=True is not an integer"),
    ({"image": "b.png", "glare": 3}, "unknown column(s) 'glare'"),
    ({"image": "b.png", "timestamp": "noon"}, "timestamp='noon' is not an ISO 8601"),
    ({"image": "b.png", "human_confidence": 11}, "human_confidence=11"),
    ({"image": "b.png", "degradation": 2, "lane_condition": 8}, "not both"),
    ({"visibility": 4}, "'image' path is missing"),
    ({"image": "a.png"}, "duplicate id 'a.png' (first on line 1)"),
    ("{not json", "not valid JSON"),
    ("[1, 2]", "expected a JSON object"),
]


@pytest.mark.parametrize("row,reason", BAD, ids=[r for _, r in BAD])
def test_bad_row_stops_strict_import_naming_file_and_line(root, tmp_path, row, reason):
    path = write_jsonl(tmp_path / "ann.jsonl", [GOOD[0], row])
    with pytest.raises(AnnotationError) as err:
        import_annotations(path, root)
    assert err.value.problems == [f"{path}:2: {reason}"] or (
        len(err.value.problems) == 1 and err.value.problems[0].startswith(f"{path}:2: ")
        and reason in err.value.problems[0])


def test_skip_invalid_keeps_good_rows_and_reasons(root, tmp_path):
    rows = [GOOD[0]] + [r for r, _ in BAD] + [GOOD[1]]
    res = import_annotations(write_jsonl(tmp_path / "ann.jsonl", rows), root, skip_invalid=True)
    assert [r["id"] for r in res.rows] == ["a.png", "cam-c"]
    assert [r.line for r in res.rejected] == list(range(2, 2 + len(BAD)))
    for rej, (_, reason) in zip(res.rejected, BAD, strict=True):
        assert reason in rej.reason


def test_csv_import(root, tmp_path):
    path = tmp_path / "ann.csv"
    path.write_text("image,visibility,fog,occlusion,condition\n"
                    "a.png,9,0,,clear_day\n"
                    "b.png,7.0,2,1,fog\n"
                    "cam/c.jpg,abc,1,1,fog\n"
                    "b.png,5,1,1,fog,extra\n")
    res = import_annotations(path, root, skip_invalid=True)
    assert [r["visibility"] for r in res.rows] == [9, 7] and res.rows[0]["occlusion"] is None
    assert [(r.line, r.reason) for r in res.rejected] == [
        (4, "visibility='abc' is not an integer score"), (5, "has 1 more field(s) than the header")]


def test_empty_file_and_missing_root_are_errors(root, tmp_path):
    (tmp_path / "empty.jsonl").write_text("\n\n")
    with pytest.raises(AnnotationError, match="no annotation rows"):
        import_annotations(tmp_path / "empty.jsonl", root)
    with pytest.raises(AnnotationError, match="images root is not a directory"):
        import_annotations(tmp_path / "empty.jsonl", tmp_path / "nope")
    with pytest.raises(AnnotationError, match="unknown annotation format '.txt'"):
        import_annotations(tmp_path / "ann.txt", root)


def test_cli_strict_exits_2_and_writes_nothing(root, tmp_path, capsys):
    path = write_jsonl(tmp_path / "ann.jsonl", [GOOD[0], {"image": "b.png", "fog": 12}, GOOD[1], {"image": "x.png"}])
    out = tmp_path / "out"
    assert main(["data", "import", "--annotations", str(path), "--images-root", str(root), "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[0] == f"{path}:2: fog=12 is outside 0..10"
    assert lines[-1].startswith(f"cleanmap data: error: {path}:4: image 'x.png' not found")
    assert "2 bad rows; nothing was written" in lines[-1]
    assert not out.exists()


def test_cli_skip_invalid_writes_valid_rows_and_rejected(root, tmp_path, capsys):
    path = write_jsonl(tmp_path / "ann.jsonl", [GOOD[0], {"image": "b.png", "fog": 12}, "{bad", GOOD[1]])
    out = tmp_path / "out"
    assert main(["data", "import", "--annotations", str(path), "--images-root", str(root), "--out", str(out),
                 "--skip-invalid"]) == 0
    stdout = capsys.readouterr().out
    assert "read 4 rows" in stdout and "imported 2, rejected 2" in stdout
    rejected = [json.loads(line) for line in (out / "rejected.jsonl").read_text().splitlines()]
    assert [r["line"] for r in rejected] == [2, 3] and "fog=12" in rejected[0]["reason"]
    assert rejected[0]["row"] == {"image": "b.png", "fog": 12}
    ds = datasets.load_from_disk(str(out))
    assert len(ds) == 2 and ds.features == FEATURES and validate_dataset(ds) == []
    assert ds[1]["image"].size == (32, 24)
    assert main(["data", "validate", str(out)]) == 0


def test_example_annotation_file_imports(tmp_path, capsys):
    out = tmp_path / "fleet"
    assert main(["data", "import", "--annotations", str(EXAMPLE), "--images-root", str(REAL), "--out", str(out)]) == 0
    ds = datasets.load_from_disk(str(out))
    assert len(ds) == 5 and ds["id"][0] == "udacity-straight1"
    assert ds["degradation"][2] == 2 and ds["rain"][0] is None  # lane_condition 8 -> severity 2; not annotated
    card = (out / "README.md").read_text()
    assert card.startswith("---\nlicense: other") and "fleet annotations" in card.lower()
