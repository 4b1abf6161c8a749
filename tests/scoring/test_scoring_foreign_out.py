"""``cleanmap score --out`` on a JSONL that is no score output (a ratings file with the same ids) is
refused in one line naming the file and row: nothing is skipped as "already written", nothing appended."""

from __future__ import annotations

import json

import pytest
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.scoring.writer import OutputError, journal_path, repair_output, scan_output_ids


def _ratings(path, ids) -> str:
    text = "".join(json.dumps({"id": i, "factors": {"visibility": 7}}) + "\n" for i in ids)
    path.write_text(text)
    return text


def test_a_ratings_file_is_not_read_as_written_scores(tmp_path):
    out = tmp_path / "human.jsonl"
    _ratings(out, ["a.png", "b.png"])
    with pytest.raises(OutputError) as err:
        scan_output_ids(out)
    assert str(err.value) == (f"{out} line 1: not a `cleanmap score` row (has neither a numeric 'gcs' (a scored "
                              "image) nor an 'error' string (an unreadable one)); give another --out")
    out.write_text('{"id": "a.png", "gcs": 5.0}\n{"id": "b.png", "confidence": 7}\n')
    with pytest.raises(OutputError, match=r"human.jsonl line 2: not a `cleanmap score` row \(has the key\(s\) "
                                          r"'confidence', which no score row has\)"):
        scan_output_ids(out)
    with pytest.raises(OutputError, match="human.jsonl line 2"):
        repair_output(out)  # nor rewritten with one row per id
    scores = tmp_path / "s.parquet"
    with open(journal_path(scores, 0, 2), "w") as fh:  # a shard journal is checked too
        fh.write('{"id": "a.png", "error": "a.png: cannot read"}\n{"id": "c.png", "label": 3}\n')
    with pytest.raises(OutputError, match=r"s.parquet.shard-00000-of-00002.jsonl line 2: not a `cleanmap score` row"):
        scan_output_ids(scores)


@pytest.mark.parametrize("matching", [4, 2])
def test_cleanmap_score_refuses_an_out_that_holds_other_rows(checkpoint, tmp_path, capsys, matching):
    images = tmp_path / "imgs"
    images.mkdir()
    for i in range(4):
        Image.new("RGB", (16, 16), (40 * i, 90, 30)).save(images / f"p{i}.png")
    out = tmp_path / "ratings.jsonl"
    before = _ratings(out, [f"p{i}.png" for i in range(matching)] + [f"other{i}.png" for i in range(4 - matching)])
    rc = main(["score", "--model", str(checkpoint / "model"), "--images", str(images), "--out", str(out),
               "--factors-set", "clear_day", "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err == (f"cleanmap score: error: {out} line 1: not a `cleanmap score` row (has neither a numeric 'gcs' "
                   "(a scored image) nor an 'error' string (an unreadable one)); give another --out\n")
    assert out.read_text() == before  # untouched: no score row appended
