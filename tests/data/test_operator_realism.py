"""Glare and snow on real photos look like the conditions they label (docs/method.md, "Synthetic
data"), measured with the statistics of eval/operator_realism.py; the harness itself end to end."""

import json
import runpy

import numpy as np
import pytest
from data_helpers import REAL, REPO

from cleanmap_train.data.degrade import apply_operator
from cleanmap_train.data.frame import Frame
from cleanmap_train.data.images import load_image
from cleanmap_train.data.photos import PhotoPair
from cleanmap_train.data.real_split import RealPhoto
from cleanmap_train.demo.real_photos import photo_frame
from cleanmap_train.evaluation.image_stats import STAT_KEYS, flat_block_fraction, image_stats

CRACKS = REAL / "cracks_potholes_br"
CRACKS_PHOTO = "1014587_RS_386_386RS124739_29860"


@pytest.fixture(scope="module")
def pale_road():
    """A daytime survey photo of pale asphalt with its road mask, at the demo's 640 px."""
    pair = PhotoPair(CRACKS / "images" / f"{CRACKS_PHOTO}.jpg", CRACKS / "road_masks" / f"{CRACKS_PHOTO}.png", "road")
    return photo_frame(RealPhoto(f"cracks_potholes_br/images/{CRACKS_PHOTO}.jpg", pair.image, pair), 640)


@pytest.fixture(scope="module")
def highway():
    """A clear-day highway photo (blue sky, dark asphalt), no mask, at 640 px."""
    return Frame(image=np.asarray(load_image(REAL / "udacity_highway" / "test3.jpg").resize((640, 360))))


@pytest.mark.parametrize("photo", ["pale_road", "highway"])
def test_glare_at_six_is_a_bright_sun_not_a_white_frame(photo, request):
    """The earlier over-exposure took the whole pale-road photo to white at severity 6 (bottom third
    0.99 mean luma, 90% of pixels clipped, 0.38 of its contrast). Now: a clipped sun and bloom, the
    road brighter but not blown out, and most of its contrast kept."""
    frame = request.getfixturevalue(photo)
    clear = image_stats(frame.image)
    glare = image_stats(apply_operator(frame, "illumination", 6, np.random.default_rng(0), mode="over_exposure").image)
    assert 0.0 < glare["clipped"] < 0.2, glare  # a bright source, not a white frame
    assert clear["brightness_bottom"] + 0.15 < glare["brightness_bottom"] < 0.85, (clear, glare)
    assert glare["contrast_bottom"] > 0.6 * clear["contrast_bottom"], (clear, glare)
    heavy = image_stats(apply_operator(frame, "illumination", 10, np.random.default_rng(0), mode="over_exposure").image)
    assert heavy["clipped"] > 2 * glare["clipped"] and heavy["brightness_bottom"] > glare["brightness_bottom"]


def test_snow_at_nine_is_whitened_snowfall_not_a_mosaic(highway):
    """Earlier, heavy snow was a mosaic of flat grey-white blotches: 8.5% of the ground's 16 px
    blocks one uniform tone and almost no edges (0.023 of pixels; real ACDC snow 0.13-0.17).
    Now: the scene whitened and desaturated, flakes and road-plane streaks giving edges, no
    flat blocks beyond the real frames' range (ACDC snow: 0 to 0.067)."""
    clear = image_stats(highway.image)
    snow = image_stats(apply_operator(highway, "snow", 9, np.random.default_rng(0)).image)
    assert snow["flat_blocks"] < 0.04, snow
    assert snow["edge_density"] > 0.04, snow
    assert snow["saturation"] < 0.5 * clear["saturation"], (clear, snow)
    assert snow["brightness_bottom"] > clear["brightness_bottom"] + 0.2, (clear, snow)
    assert snow["brightness_top"] > clear["brightness_top"]


def test_snow_and_glare_stay_deterministic(pale_road):
    for op, options in (("snow", {}), ("illumination", {"mode": "over_exposure"})):
        a = apply_operator(pale_road, op, 6, np.random.default_rng(3), **options).image
        b = apply_operator(pale_road, op, 6, np.random.default_rng(3), **options).image
        assert np.array_equal(a, b), op


def test_image_stats_regions_and_flat_blocks():
    img = np.zeros((96, 480, 3), np.uint8)  # thirds of 32 rows: 16 px blocks do not straddle them
    img[:32] = 200
    img[64:] = 50
    s = image_stats(img)
    assert list(s) == list(STAT_KEYS)
    assert s["brightness_top"] == pytest.approx(200 / 255, abs=0.01) and s["contrast_top"] < 1e-6
    assert s["brightness_bottom"] == pytest.approx(50 / 255, abs=0.01)
    assert s["flat_blocks"] == 1.0 and s["clipped"] == 0.0
    noisy = np.random.default_rng(0).integers(0, 255, (64, 64)).astype(np.float64) / 255.0
    assert flat_block_fraction(noisy) == 0.0


def test_operator_realism_harness(tmp_path, capsys):
    script = runpy.run_path(str(REPO / "eval" / "operator_realism.py"), run_name="operator_realism")
    out = tmp_path / "realism"
    assert script["main"](["--out", str(out), "--photos-per-folder", "1", "--severities", "6"]) == 0
    rep = json.loads((out / "operator_realism.json").read_text())
    assert set(rep["real"]) == {"fog", "night", "rain", "snow"}
    assert all(len(v) == 3 for v in rep["real_frames"].values())
    rows = {r["degradation"]: r for r in rep["rows"]}
    assert set(rows) == {"fog", "night", "dusk", "rain", "snow", "glare"}
    assert rows["glare"]["stats"]["clipped"] < 0.2 and rows["glare"]["outside_real_range"] is None
    assert isinstance(rows["snow"]["outside_real_range"], list)
    assert (out / "contact_sheet.png").stat().st_size > 10_000
    assert "| snow | 6 |" in (out / "operator_realism.md").read_text()
    assert "| glare | 6 |" in capsys.readouterr().out
    # what each operator does to the paint: one cracks photo with a mask (the highway photo has none)
    m = rep["measured"]
    assert m["n_photos"] == 1 and set(m["real"]) == set(rows) and m["real"]["fog"]["6"]["n"] == 1
    assert m["real"]["fog"]["6"]["mean_drop"] >= 2 and m["synthetic"]["fog"]["6"]["n"] == m["n_scenes"]
    assert "## What each operator does to the paint" in (out / "operator_realism.md").read_text()
    assert script["main"](["--out", str(out), "--severities", "0"]) == 2
