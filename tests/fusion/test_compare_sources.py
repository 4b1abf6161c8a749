"""Two confidence sources judged by the maps they pick: the same source picks the same maps with the
same AME; a source that inverts the order picks other maps (exact shares on a small case)."""

from __future__ import annotations

import numpy as np
import pytest

from cleanmap_train.fusion.compare_sources import compare_sources, comparison_markdown, selection_agreement
from cleanmap_train.fusion.reproduce import ReproduceConfig


class QualityConfidence:
    """10 x each image's quality (a perfect scorer of the simulated quality), or 10 minus that."""

    def __init__(self, inverted: bool = False):
        self.inverted = inverted

    def image_confidences(self, traversal, rng):
        c = 10.0 * np.asarray(traversal.image_qualities, np.float64)
        return 10.0 - c if self.inverted else c


def test_selection_agreement_counts_sets():
    got = selection_agreement([["a"], ["a", "b", "c"], None, []], [["a"], ["c", "d", "e"], ["x"], []])
    assert got == {"n": 3, "pick_equal": pytest.approx(2 / 3), "pick_overlap": pytest.approx((1 + 1 / 3 + 1) / 3)}
    assert selection_agreement([None], [["a"]]) == {"n": 0, "pick_equal": None, "pick_overlap": None}


@pytest.fixture(scope="module")
def compared(osm_path):
    config = ReproduceConfig(policies=("seq1", "seq3"), bootstrap_resamples=200)
    return compare_sources(osm_path, {"teacher": QualityConfidence(), "same": QualityConfidence(),
                                         "inverted": QualityConfidence(inverted=True)},
                           seeds=(0, 1), n_link_areas=2, maps_per_area=5, images_per_map=2, config=config)


def test_identical_student_picks_the_same_maps(compared):
    assert compared["n_units"] == 4 and compared["reference"] == "teacher"
    same, teacher = compared["sources"]["same"], compared["sources"]["teacher"]
    for p in ("seq1", "seq3"):
        v = same["versus_reference"][p]
        assert (v["n"], v["pick_equal"], v["pick_overlap"]) == (4, 1.0, 1.0)
        assert same["ame"][p] == teacher["ame"][p] and v["ame_minus_reference"]["mean"] == 0.0
        assert v["ame_inside_reference_interval"] is True


def test_inverted_student_picks_other_maps(compared):
    inv = compared["sources"]["inverted"]["versus_reference"]
    # 5 maps per area, order reversed: the top-1 is never the same; of the top 3, only the middle map
    assert (inv["seq1"]["n"], inv["seq1"]["pick_equal"], inv["seq1"]["pick_overlap"]) == (4, 0.0, 0.0)
    assert inv["seq3"]["pick_equal"] == 0.0 and inv["seq3"]["pick_overlap"] == pytest.approx(1 / 3)
    rows = {name: {(r["seed"], r["link_area"]): r for r in rs} for name, rs in compared["rows"].items()}
    for unit, r in rows["teacher"].items():
        conf = sorted(r["map_confidences"], reverse=True)
        assert rows["inverted"][unit]["map_confidences"] == pytest.approx(sorted((10 - c for c in conf), reverse=True),
                                                                          abs=2e-3)
    assert compared["sources"]["inverted"]["ame"]["seq1"] != compared["sources"]["teacher"]["ame"]["seq1"]
    md = comparison_markdown(compared, {"teacher": "10 x quality"})
    assert "| teacher: 10 x quality |" in md[4] and any(line.startswith("| inverted | seq1 | 0.000 | 0.000 |")
                                                        for line in md)
