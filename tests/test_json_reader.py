"""One JSON reader (``cleanmap_train.jsonl.parse_json`` / ``read_json``) with a depth and an integer
bound, used by every reader of JSON: deep nesting and huge integers are one line naming the file
and the line, never a RecursionError or ValueError traceback; long lists of bad keys are quoted
short."""

from __future__ import annotations

import json
import os

import pytest

from cleanmap_train.config import ConfigError, read_json
from cleanmap_train.jsonl import JSON_MAX_DEPTH, JsonError, JsonlError, jsonl_objects, parse_json, quoted
from cleanmap_train.jsonl import read_json as read_json_file

DEEP = "[" * 100_000 + "]" * 100_000
LONG_INT = "1" * 5000


def test_parse_json_bounds_depth_and_integers_and_names_the_line():
    assert parse_json('{"a": [1, "[[[[", {"b": -3}]}') == {"a": [1, "[[[[", {"b": -3}]}
    assert parse_json("[" * JSON_MAX_DEPTH + "]" * JSON_MAX_DEPTH) is not None  # at the bound: read
    with pytest.raises(JsonError) as err:
        parse_json('{"a":\n\n' + "[" * (JSON_MAX_DEPTH + 1))
    assert (err.value.line, err.value.detail) == (3, "nested deeper than 100 arrays and objects")
    with pytest.raises(JsonError) as err:
        parse_json(DEEP)
    assert err.value.problem == "not valid JSON (nested deeper than 100 arrays and objects)"
    with pytest.raises(JsonError, match="an integer of 5,000 digits; at most 1,000 are read"):
        parse_json(f'{{"n": -{LONG_INT}}}')
    with pytest.raises(JsonError, match="NaN is not a JSON number"):
        parse_json('{"n": NaN}', finite=True)
    assert parse_json('["[" , "\\"[["]') == ["[", '"[[']  # brackets in strings (escaped quotes too) do not nest


def test_read_json_is_one_line_naming_the_file(tmp_path):
    p = tmp_path / "c.json"
    p.write_text('{"ok": 1}')
    assert read_json_file(p) == {"ok": 1}
    p.write_text('{\n"a": ' + DEEP[:300])
    with pytest.raises(JsonlError, match=rf"^{p}: not valid JSON \(line 2: nested deeper than 100"):
        read_json_file(p)
    p.write_bytes(b'{\n"caf\xe9": 1}')
    with pytest.raises(JsonlError, match=rf"^{p}: not UTF-8 text \(byte 0xe9 at line 2\)$"):
        read_json_file(p)
    with pytest.raises(JsonlError, match=r"of 10 bytes is larger than the 4 bytes read"):
        p.write_text('{"a": 123}')
        read_json_file(p, max_bytes=4)
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    with pytest.raises(JsonlError, match=r"fifo.json: JSON file is a FIFO \(named pipe\), not a regular file"):
        read_json_file(fifo)
    p.write_text(LONG_INT)
    with pytest.raises(ConfigError, match=rf"^{p}: not valid JSON \(line 1: an integer of 5,000 digits"):
        read_json(p, ConfigError)  # config.read_json: the same reader, the caller's error type


def test_jsonl_lines_share_the_bounds():
    got = list(jsonl_objects(['{"a": 1}', DEEP, f'{{"n": {LONG_INT}}}']))
    assert got[0] == (1, {"a": 1}, None)
    assert got[1] == (2, None, "not valid JSON (nested deeper than 100 arrays and objects)")
    assert got[2][2] == "not valid JSON (an integer of 5,000 digits; at most 1,000 are read)"


def test_quoted_cuts_long_values():
    assert quoted("abc") == "abc"
    assert quoted("x" * 1000, 10) == "xxxxxxxxxx... (1,000 characters)"


def test_data_import_with_skip_invalid_rejects_deep_and_huge_rows(tmp_path):
    from cleanmap_train.data.importers import AnnotationError, import_annotations

    ann = tmp_path / "a.jsonl"
    ann.write_text(DEEP + "\n" + f'{{"image": "x.png", "visibility": {LONG_INT}}}' + "\n")
    result = import_annotations(ann, tmp_path, skip_invalid=True)
    assert [(r.line, r.reason) for r in result.rejected] == [
        (1, "not valid JSON (nested deeper than 100 arrays and objects)"),
        (2, "not valid JSON (an integer of 5,000 digits; at most 1,000 are read)")]
    with pytest.raises(AnnotationError) as err:
        import_annotations(ann, tmp_path)
    assert all("\n" not in p and len(p) < 300 for p in err.value.problems)


def test_an_annotation_row_with_100000_unknown_keys_is_quoted_short(tmp_path):
    from cleanmap_train.data.importers import import_annotations

    ann = tmp_path / "a.jsonl"
    ann.write_text(json.dumps({"image": "x.png", **{f"k{i}": 1 for i in range(100_000)}}) + "\n")
    (reason,) = [r.reason for r in import_annotations(ann, tmp_path, skip_invalid=True).rejected]
    assert reason.startswith("100000 unknown column(s) 'k0', 'k1', ") and reason.count("'k") < 60
    assert "... (988,888 characters) (known: id, image, " in reason and len(reason) < 600


def test_lanes_json_inside_a_row_shares_the_bounds():
    from cleanmap_train.data.lane_annotations import parse_lanes

    with pytest.raises(ValueError, match=r"^lanes: not valid JSON: nested deeper than 100 arrays and objects \(line 1\)$"):
        parse_lanes(DEEP)
    with pytest.raises(ValueError, match=r"^lanes: 3 unknown key\(s\) a, b, c$"):
        parse_lanes('{"v": 1, "a": 1, "b": 2, "c": 3}')


def test_import_tusimple_refuses_deep_and_huge_lines_naming_the_line(tmp_path):
    from cleanmap_train.data.lane_importers import LaneLabelError, import_tusimple

    labels = tmp_path / "label.json"
    for text, says in ((DEEP, "nested deeper than 100"), (f'{{"lanes": [], "h_samples": [{LONG_INT}]}}',
                                                         "an integer of 5,000 digits")):
        labels.write_text('\n' + text + '\n')
        with pytest.raises(LaneLabelError, match=rf"^{labels}:2: not a JSON object: not valid JSON \({says}"):
            import_tusimple([labels], tmp_path)


def test_a_deep_model_config_is_one_line_before_any_library_reads_it(tmp_path):
    from cleanmap_train.model.trust import ModelDirectoryError, check_model_directory, remote_code_keys

    (tmp_path / "config.json").write_text('{"model_type": "llama", "auto_map": ' + DEEP + "}")
    assert remote_code_keys(tmp_path / "config.json") == []
    with pytest.raises(ModelDirectoryError, match=r"config.json: not valid JSON \(line 1: nested deeper than 100"):
        check_model_directory(tmp_path)


def test_eval_alignment_tables_name_the_file_and_line_for_huge_integers(tmp_path):
    from cleanmap_train.evaluation.io import EvaluationInputError, read_table

    preds = tmp_path / "preds.jsonl"
    preds.write_text('{"id": "a", "gcs": 3}\n' + f'{{"id": "b", "gcs": {LONG_INT}}}\n')
    with pytest.raises(EvaluationInputError, match=rf"^{preds} line 2: not valid JSON \(an integer of 5,000 digits"):
        read_table(preds)


def test_a_latin1_or_deep_local_maps_file_is_one_line_naming_it(tmp_path):
    from cleanmap_train.fusion.io_geojson import read_local_maps
    from cleanmap_train.fusion.maps import MapError

    maps = tmp_path / "maps.geojson"
    maps.write_bytes('{"type": "FeatureCollection", "features": [], "name": "Straße"}'.encode("latin-1"))
    with pytest.raises(MapError, match=rf"^{maps}: not UTF-8 text \(byte 0xdf at line 1\)$"):
        read_local_maps(maps)
    maps.write_text('{"type": "FeatureCollection", "features": ' + DEEP + "}")
    with pytest.raises(MapError, match=rf"^{maps}: not valid JSON \(line 1: nested deeper than 100"):
        read_local_maps(maps)


def test_a_score_output_with_a_deep_line_is_one_line(tmp_path):
    from cleanmap_train.scoring.writer import OutputError, read_jsonl

    out = tmp_path / "scores.jsonl"
    out.write_text('{"id": "a"}\n' + DEEP + "\n")
    with pytest.raises(OutputError, match=rf"^{out} line 2: not valid JSON \(nested deeper than 100"):
        read_jsonl(out)
