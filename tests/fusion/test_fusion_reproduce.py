import json
import math

import numpy as np
import pytest

from cleanmap_train.fusion import ReproduceConfig, reproduce
from cleanmap_train.fusion.reproduce import TABLE_POLICIES, build_link_areas, run_policies
from cleanmap_train.paper_reference import FUSION_AME, FUSION_AME_MEAN

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def table(osm_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    return reproduce(osm_path, out, seed=0, n_link_areas=2, maps_per_area=5, images_per_map=8), out


def test_writes_table_figures_and_config(table):
    t, out = table
    for name in ("table.json", "table.md", "ame.png", "link_area.png", "config.yaml"):
        assert (out / name).stat().st_size > 0
    disk = json.loads((out / "table.json").read_text())
    assert disk["rows"] == t["rows"] and disk["policies"] == list(TABLE_POLICIES)
    assert len(t["rows"]) == 2 and "not the paper's data" in t["data"]
    for row in t["rows"]:
        assert set(row["ame"]) == set(TABLE_POLICIES)
        assert len(row["map_confidences"]) == 5 and row["map_confidences"] == sorted(row["map_confidences"], reverse=True)
        assert sorted(c["kind"] for c in row["expected_changes"]) == ["add", "delete", "shift"]
        for p in TABLE_POLICIES:
            v = row["ame"][p]
            assert v is None or (0 <= v < 5 and math.isfinite(v))
            assert 0 <= row["coverage"][p] <= 1
        assert row["ame"]["seq5"] == row["ame"]["baseline"]  # 5 maps: seq5 selects all of them
        assert row["selected"]["seq1"] == row["selected"]["baseline"][:1]
    for p in TABLE_POLICIES:
        vals = [r["ame"][p] for r in t["rows"] if r["ame"][p] is not None]
        assert t["mean"]["ame"][p] == pytest.approx(np.mean(vals))
    assert t["paper"]["mean"] == dict(FUSION_AME_MEAN)
    assert t["paper"]["per_area"]["73"] == dict(FUSION_AME[73])


def test_markdown_labels_the_papers_numbers(table):
    t, out = table
    md = (out / "table.md").read_text()
    assert "The paper's numbers (their link areas and data, not ours)" in md
    assert "| **mean** | 0.37 | 0.30 | 0.28 | 0.34 | 0.32 |" in md
    assert t["rows"][0]["link_area"] in md and "simulated crowdsourced local maps" in md
    assert "seq5 selects every map" in md


def test_parallel_equals_serial(osm_path):
    areas = [a for a, _ in build_link_areas(osm_path, seed=3, n_link_areas=2, images_per_map=6)]
    cfg = ReproduceConfig()
    serial = [run_policies(a, ("seq3",), cfg.fusion)["seq3"].metrics["ame"] for a in areas]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as ex:
        par = [r["seq3"].metrics["ame"] for r in ex.map(run_policies, areas, [("seq3",)] * 2, [cfg.fusion] * 2)]
    assert par == serial


def test_seed_changes_the_simulation_not_the_link_areas(osm_path):
    a = build_link_areas(osm_path, seed=0, n_link_areas=2, images_per_map=4)
    b = build_link_areas(osm_path, seed=1, n_link_areas=2, images_per_map=4)
    assert [x.id for x, _ in a] == [x.id for x, _ in b]
    assert not np.allclose(a[0][0].local_maps[0].image_confidences, b[0][0].local_maps[0].image_confidences)
