"""Rater agreement: Krippendorff's alpha, checked against the worked example of Krippendorff,
"Computing Krippendorff's Alpha-Reliability" (2011), section C: 4 observers, 12 units."""

import numpy as np
import pytest

from cleanmap_train.annotate.agreement import agreement_table, alpha, rater_agreement

N = np.nan
#: The paper's reliability data (observers A..D x units 1..12; "." is NaN).
KRIPPENDORFF_2011 = np.array([
    [1, 2, 3, 3, 2, 1, 4, 1, 2, N, N, N],
    [1, 2, 3, 3, 2, 2, 4, 1, 2, 5, N, 3],
    [N, 3, 3, 3, 2, 3, 4, 2, 2, 5, 1, N],
    [1, 2, 3, 3, 2, 4, 4, 1, 2, 5, 1, N],
])


@pytest.mark.parametrize(("level", "published"), [("nominal", 0.743), ("interval", 0.849)])
def test_the_published_worked_example(level, published):
    a, reason = alpha(KRIPPENDORFF_2011, level)
    assert reason is None and round(a, 3) == published


def test_undefined_without_pairs_or_variation():
    assert alpha(np.array([[1.0, 2.0], [N, N]])) == (None, "no image has two ratings")
    assert alpha(np.array([[3.0, 3.0], [3.0, 3.0]])) == (None, "every rating has the same value")


def rows_of(ratings):
    rows, prov = [], []
    for rater, image, vis, clarity in ratings:
        rid = f"{image}#{rater}"
        rows.append({"id": rid, "image": image, "visibility": vis, "source": f"label-studio:{rater}"})
        prov.append({"id": rid, "image_id": image, "rater": rater, "lane_clarity": clarity})
    return rows, prov


def test_report_per_factor():
    rows, prov = rows_of([("1", "a", 7, "clear"), ("2", "a", 7, "clear"), ("1", "b", 2, "unclear"),
                          ("2", "b", 2, "unclear"), ("1", "c", 5, "clear"), ("2", "c", 5, "clear"),
                          ("1", "d", 9, "clear")])
    report = rater_agreement(rows, prov)
    assert report["raters"] == ["1", "2"] and report["images"] == 4 and report["images_with_two_or_more_raters"] == 3
    assert report["factors"]["visibility"] == {"alpha": 1.0, "level": "interval", "images_paired": 3, "ratings": 7}
    assert report["factors"]["lane_clarity"]["alpha"] == 1.0 and report["factors"]["lane_clarity"]["level"] == "nominal"
    assert "| visibility | 1.000 | interval | 3 | 7 |" in agreement_table(report)
    rows[1]["visibility"], rows[3]["visibility"] = 2, 7  # the raters swap two images
    swapped = rater_agreement(rows, prov)["factors"]["visibility"]["alpha"]
    assert swapped < 0.2
    one, prov1 = rows_of([("1", "a", 7, "clear"), ("1", "b", 3, "clear")])
    assert rater_agreement(one, prov1)["factors"]["visibility"] == {
        "alpha": None, "level": "interval", "images_paired": 0, "ratings": 2, "undefined": "no image has two ratings"}
