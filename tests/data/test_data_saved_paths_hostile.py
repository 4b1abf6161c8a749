"""A saved dataset whose rows name their image by path alone (no bytes) is untrusted input like an
annotation file: the path must lie inside the dataset's folder, an absolute one needs
``--allow-absolute-paths``; ``cleanmap score`` makes an error row naming the row (the file
unopened) and ``cleanmap data validate`` reports it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from data_helpers import bare_dataset
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.data.schema import validate_dataset
from cleanmap_train.scoring.inputs import UnreadableImage, open_inputs


@pytest.fixture()
def layout(tmp_path):
    """``tmp/ds`` (a saved dataset is made there) and ``tmp/outside.png``, an image outside it."""
    Image.new("RGB", (8, 6), (200, 10, 10)).save(tmp_path / "outside.png")
    return tmp_path


def _refusals(ds_dir: Path, outside: Path) -> list[str]:
    return [f"{ds_dir} row 0 (id 'r0'): image '/etc/passwd' is an absolute path; give it relative to {ds_dir} "
            "(or pass --allow-absolute-paths)",
            f"{ds_dir} row 1 (id 'r1'): image '../outside.png' leads outside {ds_dir} (to {outside}); "
            "paths read from a file must stay inside their root"]


def test_score_refuses_bare_paths_out_of_the_dataset_folder_naming_the_row(layout, tmp_path):
    ds_dir = bare_dataset(tmp_path / "ds", ["/etc/passwd", "../outside.png", "inside.png"])
    Image.new("RGB", (8, 6), (10, 200, 10)).save(ds_dir / "inside.png")
    inputs = open_inputs(ds_dir)
    for item, want in zip(inputs.items[:2], _refusals(ds_dir, tmp_path / "outside.png"), strict=True):
        with pytest.raises(UnreadableImage) as err:
            inputs.load(item)
        assert str(err.value) == want  # /etc/passwd is not opened: the message quotes none of it
    assert inputs.load(inputs[2]).getpixel((0, 0)) == (10, 200, 10)  # relative to the dataset's folder
    allowed = open_inputs(ds_dir, allow_absolute_paths=True)
    with pytest.raises(UnreadableImage, match=r"row 0 \(id 'r0'\): cannot read image: cannot identify"):
        allowed.load(allowed[0])  # with the flag the absolute path is read (and is no image)
    with pytest.raises(UnreadableImage, match="leads outside"):  # a relative path still stays inside
        allowed.load(allowed[1])


def test_score_cli_writes_error_rows_and_scores_an_allowed_absolute_path(layout, tmp_path, monkeypatch, capsys):
    from cleanmap_train.scoring.settings import ScoringConfig

    class Constant:
        config = ScoringConfig(factors_set="clear_day", device="cpu")
        device = "cpu"

        def score_images(self, images):
            return [{"factors": {"visibility": 5}} for _ in images]

    model = tmp_path / "model"
    model.mkdir()
    (model / "config.json").write_text("{}")
    monkeypatch.setattr("cleanmap_train.scoring.load_scorer", lambda *a, **k: Constant())  # a stand-in scorer
    outside = tmp_path / "outside.png"
    ds_dir = bare_dataset(tmp_path / "ds", [str(outside), "../outside.png"])
    base = ["score", "--model", str(model), "--images", str(ds_dir), "--no-progress"]
    assert main([*base, "--out", str(tmp_path / "a.jsonl")]) == 0
    rows = [json.loads(x) for x in (tmp_path / "a.jsonl").read_text().splitlines()]
    assert [r["id"] for r in rows] == ["r0", "r1"] and all("error" in r for r in rows)
    assert rows[0]["error"].endswith(f"image '{outside}' is an absolute path; give it relative to {ds_dir} "
                                     "(or pass --allow-absolute-paths)")
    assert "scored 0 images (2 unreadable" in capsys.readouterr().out
    assert main([*base, "--out", str(tmp_path / "b.jsonl"), "--allow-absolute-paths"]) == 0
    rows = [json.loads(x) for x in (tmp_path / "b.jsonl").read_text().splitlines()]
    assert "error" not in rows[0] and rows[0]["factors"] == {"visibility": 5} and "leads outside" in rows[1]["error"]


@pytest.mark.parametrize("decode", [True, False])
def test_validate_reports_bare_paths_out_of_the_folder(layout, tmp_path, capsys, decode):
    import datasets

    ds_dir = bare_dataset(tmp_path / "ds", ["/etc/passwd", "../outside.png"])
    want = [p.removeprefix(f"{ds_dir} ") for p in _refusals(ds_dir, tmp_path / "outside.png")]
    assert validate_dataset(datasets.load_from_disk(str(ds_dir)), decode_images=decode) == want
    argv = ["data", "validate", str(ds_dir)] + ([] if decode else ["--no-images"])
    capsys.readouterr()  # the datasets' progress bars
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"{ds_dir}: {want[0]}", f"cleanmap data: error: {ds_dir}: {want[1]} (2 problem(s) in all)"]
    assert "root:" not in "\n".join(err)
    ok = bare_dataset(tmp_path / "ok", [str(tmp_path / "outside.png")])
    assert main(["data", "validate", str(ok), "--allow-absolute-paths"] + ([] if decode else ["--no-images"])) == 0


def test_contact_sheet_refuses_a_bare_path_out_of_the_folder_in_one_line(layout, tmp_path, capsys):
    ds_dir = bare_dataset(tmp_path / "ds", ["/etc/passwd"])
    capsys.readouterr()
    assert main(["data", "contact-sheet", "--dataset", str(ds_dir), "--out", str(tmp_path / "s.png")]) == 2
    assert capsys.readouterr().err.strip() == (
        f"cleanmap data: error: --dataset {ds_dir}: row 0 (id 'r0'): image '/etc/passwd' is an absolute path; "
        f"give it relative to {ds_dir} (or pass --allow-absolute-paths)")
    assert not (tmp_path / "s.png").exists()
    ok = bare_dataset(tmp_path / "ok", [str(tmp_path / "outside.png")])
    assert main(["data", "contact-sheet", "--dataset", str(ok), "--out", str(tmp_path / "s.png"),
                 "--allow-absolute-paths"]) == 0
    assert (tmp_path / "s.png").is_file()



def test_a_rerun_retries_error_rows_and_says_how_many(layout, tmp_path, monkeypatch, capsys):
    """Error rows are not done: the same --out with --allow-absolute-paths scores the refused row
    (it takes the error row's place) and retries the other, which fails again."""
    from cleanmap_train.scoring.settings import ScoringConfig

    class Constant:
        config = ScoringConfig(factors_set=("visibility",), device="cpu")
        device = "cpu"

        def score_images(self, images):
            return [{"factors": {"visibility": 5}, "gcs": 5.0} for _ in images]

    model = tmp_path / "model"
    model.mkdir()
    (model / "config.json").write_text("{}")
    monkeypatch.setattr("cleanmap_train.scoring.load_scorer", lambda *a, **k: Constant())  # a stand-in scorer
    ds_dir = bare_dataset(tmp_path / "ds", [str(tmp_path / "outside.png"), "../outside.png", "inside.png"])
    Image.new("RGB", (8, 6), (10, 200, 10)).save(ds_dir / "inside.png")
    out = tmp_path / "a.jsonl"
    base = ["score", "--model", str(model), "--images", str(ds_dir), "--no-progress", "--out", str(out)]
    assert main(base) == 0
    assert "scored 1 images (2 unreadable, 0 already written)" in capsys.readouterr().out
    assert main([*base, "--allow-absolute-paths"]) == 0
    assert "scored 1 images (1 unreadable, 1 already written, 2 error rows tried again)" in capsys.readouterr().out
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert [r["id"] for r in rows] == ["r0", "r1", "r2"]  # one row per id, in its first place
    assert rows[0]["factors"] == {"visibility": 5} and "leads outside" in rows[1]["error"] and "error" not in rows[2]
    with out.open("a") as f:  # a killed retry's second error row for r1: a try, not a duplicate
        f.write(json.dumps({"id": "r1", "error": "an earlier try"}) + "\n")
    assert main([*base, "--allow-absolute-paths"]) == 0
    printed = capsys.readouterr()
    assert "scored 0 images (1 unreadable, 2 already written, 1 error row tried again)" in printed.out
    assert "more than once" not in printed.err
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert [r["id"] for r in rows] == ["r0", "r1", "r2"] and "leads outside" in rows[1]["error"]
