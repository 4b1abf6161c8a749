import numpy as np
import pytest

from cleanmap_train.fusion import (
    POLICIES,
    LocalMap,
    MapError,
    filter_images,
    parse_policy,
    select_all,
    select_in_band,
    select_top_k,
    select_top_k_in_band,
)


def test_band_picks_exactly_the_maps_inside():
    c = [8.0, 7.3, 7.2, 7.19, 9.0, 8.1, 8.1]
    # best 9.0 -> band [8.1, 9.0]; both 8.1 maps are inside (boundary included), ranked, ties in input order
    assert select_in_band(c, 0.1).tolist() == [4, 5, 6]
    assert select_top_k_in_band(c, 2, 0.1).tolist() == [4, 5]
    assert select_top_k_in_band(c, None, 0.2).tolist() == [4, 5, 6, 0, 1, 2]  # [7.2, 9.0]: 7.2 in, 7.19 out


def test_band_edges():
    assert select_in_band([0.0, 0.0, 0.0], 0.1).tolist() == [0, 1, 2]  # best 0: band [0, 0]
    assert select_in_band([0.0, 3.0, 0.0], 0.1).tolist() == [1]
    assert select_in_band([5.0], 0.1).tolist() == [0]
    assert select_in_band([], 0.1).tolist() == []
    assert select_in_band([6.0, 5.4, 5.39], 0.1).tolist() == [0, 1]


def test_top_k_and_all():
    c = [5.0, 9.0, 7.0, 9.0]
    assert select_top_k(c, 1).tolist() == [1]
    assert select_top_k(c, 3).tolist() == [1, 3, 2]
    assert select_top_k(c, 10).tolist() == [1, 3, 2, 0]
    assert select_all(c).tolist() == [1, 3, 2, 0]
    with pytest.raises(ValueError, match="k >= 1"):
        select_top_k(c, 0)


@pytest.mark.parametrize("bad", [[1.0, 10.5], [-0.1], [float("nan")]])
def test_out_of_range_confidence_is_an_error(bad):
    with pytest.raises(ValueError, match=f"local map {len(bad) - 1}"):
        select_all(bad)


def _map(mid, confs, n_per_image=3):
    idx = np.repeat(np.arange(len(confs)), n_per_image)
    return LocalMap(mid, "A", np.column_stack([idx * 1.0, np.zeros(len(idx))]), idx, confs)


def test_image_threshold_keeps_images_and_their_points():
    m = _map("m0", [9.0, 6.9, 7.0, 2.0])
    kept = filter_images(m, 7.0)
    assert kept.image_index.tolist() == [0, 0, 0, 2, 2, 2]
    assert np.allclose(kept.points[:, 0], [0, 0, 0, 2, 2, 2])
    assert kept.confidence == pytest.approx(6.225)  # the map's confidence keeps every image
    assert filter_images(_map("m1", [6.0, 5.0]), 7.0) is None


def test_policies_on_local_maps():
    maps = [_map("a", [5.0, 5.0]), _map("b", [9.0, 8.0]), _map("c", [7.0, 9.0]), _map("d", [3.0, 3.0])]
    ids = {name: [m.id for m in pol.select(maps)] for name, pol in POLICIES.items()}
    assert ids == {"baseline": ["b", "c", "a", "d"], "seq1": ["b"], "seq3": ["b", "c", "a"],
                   "seq5": ["b", "c", "a", "d"], "band": ["b", "c"], "threshold": ["b", "c"]}
    thr = POLICIES["threshold"].select(maps)
    assert [len(m.points) for m in thr] == [6, 6]
    assert [m.image_index.tolist() for m in thr] == [[0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 1, 1]]
    combo = parse_policy("k=1,threshold=8.5")
    assert [m.id for m in combo.select(maps)] == ["b"] and len(combo.select(maps)[0].points) == 3
    assert POLICIES["seq3"].select([]) == []


def test_parse_policy_errors():
    assert parse_policy("seq3") is POLICIES["seq3"]
    assert parse_policy("band=0.2,k=2").band_fraction == 0.2
    with pytest.raises(ValueError, match="unknown policy 'seq9'"):
        parse_policy("seq9")
    with pytest.raises(ValueError, match="unknown key 'kk'"):
        parse_policy("kk=3")
    with pytest.raises(ValueError, match="band fraction"):
        parse_policy("band=2")


def test_local_map_validation_names_the_image():
    with pytest.raises(MapError, match="local map m0 .link area A.: image 1 has confidence 11.0"):
        _map("m0", [5.0, 11.0])
    with pytest.raises(MapError, match="point 0 has image index 3"):
        LocalMap("m0", "A", [[0.0, 0.0]], [3], [5.0])
