import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cleanmap_train.evaluation import EvaluationInputError, read_human, read_predictions, read_table


def _jsonl(path, rows):
    path.write_text("".join((r if isinstance(r, str) else json.dumps(r)) + "\n" for r in rows))
    return path


GOOD = {"id": "a", "gcs": 5.6, "dpcs": 7.0, "factors": {"visibility": 7, "blur_day": 2}}


def test_jsonl_predictions_parsed_and_error_rows_kept(tmp_path):
    p = _jsonl(tmp_path / "p.jsonl", [GOOD, "", {"id": 7, "error": "cannot decode image"}])
    rows = read_predictions(p)
    assert rows[0] == {"id": "a", "error": None, "gcs": 5.6, "dpcs": 7.0,
                       "factors": {"visibility": 7.0, "blur_day": 2.0}}
    assert rows[1]["id"] == "7" and rows[1]["error"] == "cannot decode image" and rows[1]["gcs"] is None


@pytest.mark.parametrize("line3,needle", [
    ("{not json", "line 3: not valid JSON"),
    ('["a", 1]', "line 3: expected a JSON object"),
    ({"gcs": 1, "dpcs": 1}, "line 3: missing 'id'"),
    ({"id": "c", "dpcs": 1}, "line 3: missing 'gcs'"),
    ({"id": "c", "gcs": -0.5, "dpcs": 1}, "line 3: gcs = -0.5 is outside"),
    ({"id": "c", "gcs": 84.88, "dpcs": 1}, "line 3: gcs = 84.88 is outside"),
    ({"id": "c", "gcs": 1, "dpcs": "high"}, "line 3: dpcs must be a number"),
    ({"id": "c", "gcs": 1, "dpcs": 1, "factors": {"fogg": 2}}, "line 3: factors: unknown factor key 'fogg'"),
    ({"id": "c", "gcs": 1, "dpcs": 1, "factors": {"fog": 11}}, "line 3: factors.fog = 11 is outside [0, 10]"),
    ({"id": "a", "gcs": 1, "dpcs": 1}, "line 3: id 'a' appears twice (first at"),
])
def test_malformed_prediction_rows_name_file_and_line(tmp_path, line3, needle):
    p = _jsonl(tmp_path / "p.jsonl", [GOOD, {"id": "b", "gcs": 1, "dpcs": 1}, line3])
    with pytest.raises(EvaluationInputError) as e:
        read_predictions(p)
    assert str(p) in str(e.value) and needle in str(e.value)


def test_negative_dpcs_allowed(tmp_path):
    # the paper's DPCS has no |.| above S_L = 7: S_L = 9, P = 9.5 gives -0.5
    rows = read_predictions(_jsonl(tmp_path / "p.jsonl", [{"id": "a", "gcs": 0.5, "dpcs": -0.5}]))
    assert rows[0]["dpcs"] == -0.5


def test_human_csv_with_factor_columns_and_confidence(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text("id,confidence,visibility,blur_day,snow,occlusion,note\n"
                 "a,,8,2,2,1,rater 1\n"
                 "b,6.5,,,,,\n")
    rows = read_human(p)
    assert rows[0] == {"id": "a", "confidence": None,
                       "factors": {"blur_day": 2.0, "snow": 2.0, "occlusion": 1.0, "visibility": 8.0}}
    assert rows[1] == {"id": "b", "confidence": 6.5, "factors": {}}


@pytest.mark.parametrize("line,needle", [
    ("c,,,,", "line 4: needs 'confidence' or per-factor scores"),
    ("c,,,3,", "line 4: per-factor scores without 'visibility'"),
    ("c,11,,,", "line 4: confidence = 11 is outside [0, 10]"),
    ("c,5,12,,", "line 4: visibility = 12 is outside [0, 10]"),
    ("c,5,3", "line 4: has 3 fields, the header has 5"),
    (",5,,,", "line 4: missing 'id'"),
])
def test_malformed_human_csv_rows_name_file_and_line(tmp_path, line, needle):
    p = tmp_path / "human.csv"
    p.write_text("id,confidence,visibility,blur_day,fog\na,7,,,\nb,,9,1,\n" + line + "\n")
    with pytest.raises(EvaluationInputError) as e:
        read_human(p)
    assert str(e.value).startswith(str(p)) and needle in str(e.value)


def test_human_jsonl_factors_mapping_conflict(tmp_path):
    p = _jsonl(tmp_path / "h.jsonl", [{"id": "a", "visibility": 8, "factors": {"visibility": 7}}])
    with pytest.raises(EvaluationInputError, match=r"h.jsonl line 1: factor 'visibility' is given both"):
        read_human(p)


def test_parquet_struct_factors_and_row_numbers(tmp_path):
    table = pa.table({"id": ["a", "b", "c"], "gcs": [5.6, 7.6, 3.0], "dpcs": [7.0, 7.6, 3.0],
                      "factors": [{"visibility": 7, "blur_day": 2}, {"visibility": 9, "blur_day": None},
                                  {"visibility": 4, "blur_day": 1}],
                      "error": [None, None, None]})
    p = tmp_path / "p.parquet"
    pq.write_table(table, p)
    rows = read_predictions(p)
    assert [r["factors"] for r in rows] == [{"visibility": 7, "blur_day": 2}, {"visibility": 9},
                                             {"visibility": 4, "blur_day": 1}]
    bad = table.set_column(1, "gcs", pa.array([5.6, float("nan"), 3.0]))
    pq.write_table(bad, p)
    with pytest.raises(EvaluationInputError, match=r"p.parquet row 2: gcs = nan is outside"):
        read_predictions(p)


@pytest.mark.parametrize("name,content,needle", [
    ("missing.jsonl", None, "no such file"),
    ("p.txt", "x", "unknown file type '.txt'"),
    ("p.parquet", "not parquet", "not a readable Parquet file"),
    ("p.jsonl", "\n\n", "no prediction rows"),
])
def test_file_level_errors_name_the_file(tmp_path, name, content, needle):
    p = tmp_path / name
    if content is not None:
        p.write_text(content)
    with pytest.raises(EvaluationInputError) as e:
        read_predictions(p)
    assert str(p) in str(e.value) and needle in str(e.value)


def test_binary_file_is_a_clear_error(tmp_path):
    p = tmp_path / "h.csv"
    p.write_bytes(b"id,confidence\n\xff\xfe,3\n")
    with pytest.raises(EvaluationInputError, match="not UTF-8"):
        read_table(p)
