import json
import math

import numpy as np
import pytest

from cleanmap_train.fusion import reproduce
from cleanmap_train.fusion.reproduce import TABLE_POLICIES, build_link_areas
from cleanmap_train.fusion.statistics import format_interval, mean_interval, paired_difference
from cleanmap_train.paper_reference import FUSION_AME, FUSION_AME_MEAN

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def table(osm_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    return reproduce(osm_path, out, seed=0, seeds=2, n_link_areas=2, maps_per_area=5, images_per_map=8), out


def test_writes_table_figures_and_config(table):
    t, out = table
    for name in ("table.json", "table.md", "ame.png", "link_area.png", "config.yaml"):
        assert (out / name).stat().st_size > 0
    disk = json.loads((out / "table.json").read_text())
    assert disk["rows"] == t["rows"] and disk["policies"] == list(TABLE_POLICIES)
    assert t["seeds"] == [0, 1] and len(t["rows"]) == 4 and "not the paper's data" in t["data"]
    assert t["engine"] == "serial" and t["n_failed"] == 0 and t["failures"] == []
    assert [(r["seed"], r["link_area"]) for r in t["rows"]][:2] == [(0, t["rows"][0]["link_area"]),
                                                                     (0, t["rows"][1]["link_area"])]
    assert "mapping_example.osm (Lanelet2, lat 49.0018 to 49.0111" in t["data"] and t["map_file"] == "mapping_example.osm"
    for row in t["rows"]:
        assert set(row["ame"]) == set(TABLE_POLICIES)
        assert len(row["map_confidences"]) == 5 and row["map_confidences"] == sorted(row["map_confidences"], reverse=True)
        assert sorted(c["kind"] for c in row["expected_changes"]) == ["add", "delete", "shift"]
        for p in TABLE_POLICIES:
            v = row["ame"][p]
            assert v is None or (0 <= v < 5 and math.isfinite(v))
            assert 0 <= row["coverage"][p] <= 1 and 0 <= row["f1"][p] <= 1
        assert row["ame"]["seq5"] == row["ame"]["baseline"]  # 5 maps: seq5 selects all of them
        assert row["selected"]["seq1"] == row["selected"]["baseline"][:1]
        assert row["selected"]["seq3_sequential"] == row["selected"]["seq3"]
        assert len(row["selected"]["map_threshold"]) == sum(c >= 7.0 for c in row["map_confidences"])
    for p in TABLE_POLICIES:
        vals = [r["ame"][p] for r in t["rows"] if r["ame"][p] is not None]
        s = t["summary"][p]["ame"]
        assert t["mean"]["ame"][p] == pytest.approx(np.mean(vals)) == pytest.approx(s["mean"])
        assert s["n"] == len(vals) and s["low"] <= s["mean"] <= s["high"]
    d = t["summary"]["seq5"]["ame_minus_baseline"]
    assert d["mean"] == d["low"] == d["high"] == 0.0  # seq5 is the baseline here
    assert t["paper"]["mean"] == dict(FUSION_AME_MEAN) and t["paper"]["per_area"]["73"] == dict(FUSION_AME[73])


def test_markdown_labels_the_papers_numbers_and_shows_intervals(table):
    t, out = table
    md = (out / "table.md").read_text()
    assert md.startswith("# Map fusion AME on mapping_example.osm")
    assert "The paper's numbers (their link areas and data, not ours)" in md
    assert "| **mean** | 0.37 | 0.30 | 0.28 | 0.34 | 0.32 |" in md
    assert f"| seq3 | top 3 by confidence | {format_interval(t['summary']['seq3']['ame'])} |" in md
    assert "Seeds 0-1 (2 seeds)" in md and "seq5 selects every map" in md and "compare F1" in md


def test_statistics():
    s = mean_interval([0.1, 0.2, 0.3, 0.4, None, float("nan")], n_resamples=500)
    assert s["n"] == 4 and s["mean"] == pytest.approx(0.25) and 0.1 <= s["low"] < 0.25 < s["high"] <= 0.4
    assert mean_interval([0.1, 0.2, 0.3, 0.4], n_resamples=500) == s  # seeded: the same interval
    assert mean_interval([0.5]) == {"mean": 0.5, "low": None, "high": None, "n": 1}
    d = paired_difference([0.3, 0.5, None], [0.2, 0.3, 0.1], n_resamples=200)
    assert d["n"] == 2 and d["mean"] == pytest.approx(0.15)
    assert format_interval({"mean": 0.3, "low": 0.25, "high": 0.35}) == "0.300 [0.250, 0.350]"
    assert format_interval({"mean": None}) == "-"


def test_seed_changes_the_simulation_not_the_link_areas(osm_path):
    a = build_link_areas(osm_path, seed=0, n_link_areas=2, images_per_map=4)
    b = build_link_areas(osm_path, seed=1, n_link_areas=2, images_per_map=4)
    assert [x.id for x, _ in a] == [x.id for x, _ in b]
    assert not np.allclose(a[0][0].local_maps[0].image_confidences, b[0][0].local_maps[0].image_confidences)


def test_another_city_runs_without_settings_and_is_named(kashiwa_path, tmp_path):
    t = reproduce(kashiwa_path, tmp_path, seeds=1, n_link_areas=2, images_per_map=6, plots=False)
    assert t["map_file"] == "lanelet2_map.osm" and "lat 35.90" in t["data"] and "lon 139.93" in t["data"]
    assert t["tile_length_m"] == 50.0 and t["n_link_areas"] == 2  # two-lane roads: three lines
    assert [x["n_link_areas"] for x in t["link_area_search"]] == [1, 2]
    md = (tmp_path / "table.md").read_text()
    assert "Karlsruhe" not in md and "Karlsruhe" not in t["data"] and "lanelet2_map.osm" in md
