"""A Label Studio export (its documented JSON and JSON-MIN forms) back into fleet-annotation rows:
every rating with its rater, raters kept apart, a second import adds nothing, skipped and
unrated tasks counted; malformed exports refused in one line naming the task."""

import json

import pytest

from cleanmap_train.annotate.export import ExportError, read_export
from cleanmap_train.annotate.ratings import merge_export
from cleanmap_train.annotate.tasks import make_tasks
from cleanmap_train.cli import main
from cleanmap_train.data.importers import import_annotations
from cleanmap_train.evaluation.io import read_human

from .helpers import annotation, clear_day, full_task, make_images, min_rows, score_row, write_jsonl

ALICE = {"blur_day": 2, "illumination": 1, "degradation": 6, "occlusion": 0, "visibility": 7,
         "lane_clarity": "clear", "description": "dry highway, worn paint"}
BOB = {**ALICE, "blur_day": 3, "degradation": 4, "visibility": 6, "lane_clarity": "unclear", "description": "worn"}


@pytest.fixture
def project(tmp_path):
    images = tmp_path / "images"
    make_images(images, ["a.png", "sub/b.png", "c.png", "d.png"])
    scores = write_jsonl(tmp_path / "scores.jsonl", [score_row(i, clear_day()) for i in
                                                     ["a.png", "sub/b.png", "c.png", "d.png"]])
    tasks = make_tasks(scores, images, order="scores", model_version="m").tasks
    export = [full_task(1, tasks[0], [annotation(11, 1, ALICE), annotation(12, 2, BOB)]),
              full_task(2, tasks[1], [annotation(13, 1, {**ALICE, "visibility": 3}), annotation(14, 2, {}, cancelled=True)]),
              full_task(3, tasks[2], [annotation(15, {"id": 2, "email": "bob@example.com"}, BOB)]),
              full_task(4, tasks[3], [])]
    return images, export


def dump(path, data):
    path.write_text(json.dumps(data, indent=1))
    return path


def test_every_rating_comes_back_with_its_rater(project, tmp_path):
    images, export = project
    ex = read_export(dump(tmp_path / "export.json", export))
    assert (ex.form, ex.tasks, len(ex.annotations), ex.cancelled, ex.unrated_tasks) == ("json", 4, 4, 1, 1)
    counts = merge_export(ex, images, tmp_path / "out")
    assert (counts.added, counts.updated, counts.unchanged, counts.kept) == (4, 0, 0, 0)
    rows = {r["id"]: r for r in (json.loads(x) for x in (tmp_path / "out/ratings.jsonl").read_text().splitlines())}
    assert sorted(rows) == ["a.png#1", "a.png#2", "c.png#bob@example.com", "sub/b.png#1"]
    # stored orientation: the lane condition 6 is the severity 4
    assert rows["a.png#1"] == {"id": "a.png#1", "image": "a.png", "blur_day": 2, "illumination": 1, "degradation": 4,
                               "occlusion": 0, "visibility": 7, "description": "dry highway, worn paint",
                               "source": "label-studio:1"}
    assert rows["a.png#2"]["degradation"] == 6 and rows["sub/b.png#1"]["visibility"] == 3
    prov = {p["id"]: p for p in map(json.loads, (tmp_path / "out/provenance.jsonl").read_text().splitlines())}
    assert prov["a.png#2"] == {"id": "a.png#2", "image_id": "a.png", "rater": "2", "task": "1", "annotation": "12",
                               "updated_at": "2026-12-25T10:00:00Z", "lane_clarity": "unclear"}
    # the per-rater files are what `eval alignment --human` and `data import` read
    alice = read_human(tmp_path / "out/raters/1.jsonl")
    assert [(h["id"], h["factors"]["visibility"]) for h in alice] == [("a.png", 7.0), ("sub/b.png", 3.0)]
    assert len(import_annotations(tmp_path / "out/ratings.jsonl", images).rows) == 4
    assert len(import_annotations(tmp_path / "out/raters/2.jsonl", images).rows) == 1
    agreement = json.loads((tmp_path / "out/agreement.json").read_text())
    assert agreement["raters"] == ["1", "2", "bob@example.com"] and agreement["images_with_two_or_more_raters"] == 1


def test_a_second_import_adds_nothing_and_a_changed_rating_replaces_its_row(project, tmp_path):
    images, export = project
    path = dump(tmp_path / "export.json", export)
    merge_export(read_export(path), images, tmp_path / "out")
    before = {p.name: p.read_bytes() for p in (tmp_path / "out").rglob("*.json*")}
    again = merge_export(read_export(path), images, tmp_path / "out")
    assert (again.added, again.updated, again.unchanged, again.kept) == (0, 0, 4, 0)
    assert {p.name: p.read_bytes() for p in (tmp_path / "out").rglob("*.json*")} == before
    export[0]["annotations"][0] = annotation(11, 1, {**ALICE, "visibility": 9}, updated_at="2026-12-26T08:00:00Z")
    other = dump(tmp_path / "other.json", export[:1])
    changed = merge_export(read_export(other), images, tmp_path / "out")
    assert (changed.added, changed.updated, changed.unchanged, changed.kept) == (0, 1, 1, 2)
    rows = {r["id"]: r for r in map(json.loads, (tmp_path / "out/ratings.jsonl").read_text().splitlines())}
    assert rows["a.png#1"]["visibility"] == 9 and len(rows) == 4


def test_json_min_gives_the_same_ratings(project, tmp_path):
    images, export = project
    merge_export(read_export(dump(tmp_path / "full.json", export)), images, tmp_path / "full")
    ex = read_export(dump(tmp_path / "min.json", min_rows(export)))
    assert (ex.form, ex.tasks, len(ex.annotations), ex.unrated_tasks) == ("json-min", 4, 4, 1)
    merge_export(ex, images, tmp_path / "min")
    assert (tmp_path / "min/ratings.jsonl").read_text() == (tmp_path / "full/ratings.jsonl").read_text()


def test_one_rater_twice_on_an_image_keeps_the_latest(project, tmp_path):
    images, export = project
    export[1]["annotations"].append(annotation(16, 1, {**ALICE, "visibility": 1}, updated_at="2026-12-25T11:00:00Z"))
    counts = merge_export(read_export(dump(tmp_path / "e.json", export)), images, tmp_path / "out")
    assert counts.superseded == 1 and len(counts.rows) == 4
    assert next(r for r in counts.rows if r["id"] == "sub/b.png#1")["visibility"] == 1


@pytest.mark.parametrize(("change", "message"), [
    (lambda e: e[0]["annotations"][0]["result"][0]["value"].update(number=11),
     "task 1 (annotation 11): blur_day=11 is outside 0..10"),
    (lambda e: e[0]["annotations"][0]["result"][0]["value"].update(number=2.5),
     "task 1 (annotation 11): blur_day=2.5 is not an integer score"),
    (lambda e: e[0]["annotations"][0]["result"][0].update(from_name="sharpness"),
     "task 1 (annotation 11): unknown control 'sharpness'"),
    (lambda e: e[0]["annotations"][0]["result"][5]["value"].update(choices=["maybe"]),
     "task 1 (annotation 11): lane_clarity=['maybe'] must be one of clear, unclear"),
    (lambda e: e[1]["annotations"][0].pop("result"), "task 2 (annotation 13): 'result' must be a list"),
    (lambda e: e[1]["annotations"][0].update(completed_by=None), "task 2 (annotation 13): the rater (None) is missing"),
    (lambda e: e[2].pop("data"), "task 3: 'data' must be an object"),
    (lambda e: e[3].pop("id"), "element 3 of the array has no task 'id'"),
])
def test_malformed_exports_are_refused_naming_the_task(project, tmp_path, change, message):
    _, export = project
    change(export)
    with pytest.raises(ExportError) as e:
        read_export(dump(tmp_path / "export.json", export))
    assert message in str(e.value) and "\n" not in str(e.value)


def test_images_are_matched_inside_the_granted_root(project, tmp_path):
    images, export = project
    export[0]["data"]["path"] = "../../etc/passwd"
    export[2]["data"]["path"] = "missing.png"
    with pytest.raises(ExportError) as e:
        merge_export(read_export(dump(tmp_path / "export.json", export)), images, tmp_path / "out")
    assert "task 1 (annotation 11): image '../../etc/passwd' leads outside" in str(e.value)
    assert e.value.problems[-1].startswith("task 3 (annotation 15): image 'missing.png' not found under")
    assert not (tmp_path / "out").exists()
    del export[0]["data"]["path"]  # the local-files URL is read instead
    counts = merge_export(read_export(dump(tmp_path / "e2.json", export[:1])), images, tmp_path / "out")
    assert [r["image"] for r in counts.rows] == ["a.png", "a.png"]


@pytest.mark.parametrize(("text", "message"), [
    ('{"id": 1}', "not a Label Studio export (a JSON array of tasks)"),
    ('[{"id": 1, "data": {}, "annotations": []}, {"id": 2', "not valid JSON after element 1 of the array"),
    ('[{"id": 1, "blur_day": NaN}]', "not valid JSON in the first element"),
    ("[]", "the export holds no tasks"),
])
def test_not_an_export_is_one_line(tmp_path, text, message):
    (tmp_path / "e.json").write_text(text)
    with pytest.raises(ExportError) as e:
        read_export(tmp_path / "e.json")
    assert message in str(e.value) and "\n" not in str(e.value)


def test_an_export_over_the_bound_is_refused_before_parsing(project, tmp_path, capsys):
    images, export = project
    path = dump(tmp_path / "export.json", export * 40)
    size = path.stat().st_size
    with pytest.raises(ExportError, match=f"an export of {size:,} bytes is larger than the 1,024 bytes read"):
        read_export(path, max_bytes=1024)
    assert main(["annotate", "import", str(path), "--images-root", str(images), "--out", str(tmp_path / "o"),
                 "--max-export-mb", "0.001"]) == 2
    assert "larger than the 1,048 bytes read" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_import_prints_the_counts_and_the_agreement(project, tmp_path, capsys):
    images, export = project
    path = dump(tmp_path / "export.json", export)
    args = ["annotate", "import", str(path), "--images-root", str(images), "--out", str(tmp_path / "out")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "4 task(s), 4 submitted rating(s); left out: 1 cancelled (skipped), 1 task(s) unrated" in out
    assert "4 added, 0 updated, 0 unchanged" in out and "| visibility |" in out
    assert main(args) == 0
    assert "0 added, 0 updated, 4 unchanged" in capsys.readouterr().out


def test_a_large_export_is_read_task_by_task(project, tmp_path):
    """Memory follows the largest task, not the file: 3 MB of tasks whose drafts and predictions
    (which the import does not keep) make up most of the file."""
    import tracemalloc

    images, export = project
    filler = {"id": 1, "result": [{"from_name": "x", "value": {"text": ["y" * 200]}}] * 40}
    tasks = []
    for i in range(300):
        task = json.loads(json.dumps(export[i % 3]))
        task["id"] = 1000 + i
        task["drafts"] = [filler]
        for a in task["annotations"]:
            a["id"] = 10 * task["id"] + a["id"]
            a["prediction"] = filler
        tasks.append(task)
    path = dump(tmp_path / "big.json", tasks)
    size = path.stat().st_size
    assert size > 3 * 2**20
    tracemalloc.start()
    try:
        ex = read_export(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(ex.annotations) == 100 * 4 and ex.cancelled == 100
    assert peak < size / 8, (peak, size)


def test_every_bad_task_is_counted_the_first_five_listed(project, tmp_path):
    _, export = project
    bad = []
    for i in range(8):
        task = json.loads(json.dumps(export[0]))
        task["id"] = 100 + i
        task["annotations"][0]["result"][0]["value"]["number"] = 12
        bad.append(task)
    with pytest.raises(ExportError) as e:
        read_export(dump(tmp_path / "bad.json", bad))
    assert str(e.value).endswith("task 100 (annotation 11): blur_day=12 is outside 0..10 (and 7 more)")
    assert e.value.total == 8 and [p.split(" ")[1] for p in e.value.problems] == ["100", "101", "102", "103", "104"]
