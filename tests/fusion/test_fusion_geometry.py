import numpy as np
import pytest

from cleanmap_train.fusion.geometry import (
    SegmentIndex,
    clip_polyline_to_box,
    polyline_length,
    principal_axes,
    resample_polyline,
)


def _brute(points, polylines):
    best = np.full(len(points), np.inf)
    for pl in polylines:
        a, b = pl[:-1], pl[1:]
        d = b - a
        t = np.clip(np.einsum("mkj,kj->mk", points[:, None] - a[None], d) / np.einsum("kj,kj->k", d, d), 0, 1)
        foot = a[None] + t[..., None] * d[None]
        best = np.minimum(best, np.linalg.norm(points[:, None] - foot, axis=2).min(axis=1))
    return best


def test_segment_index_is_exact_against_brute_force():
    rng = np.random.default_rng(3)
    lines = [np.cumsum(rng.normal(0, 4, (12, 2)), axis=0) for _ in range(5)]
    pts = rng.uniform(-40, 40, (3000, 2))  # many far from every line: exercises the fallback
    q = SegmentIndex(lines, max_piece=1.0, k=4).query(pts)
    np.testing.assert_allclose(q.distance, _brute(pts, lines), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(pts - q.foot, axis=1), q.distance, atol=1e-9)


def test_perpendicular_not_vertex_distance():
    # vertices 100 m apart: the nearest vertex is ~50 m away, the line 0.3 m
    q = SegmentIndex([np.array([[0.0, 0.0], [100.0, 0.0]])]).query([[50.0, 0.3]])
    assert q.distance[0] == pytest.approx(0.3)
    assert q.interior[0]
    end = SegmentIndex([np.array([[0.0, 0.0], [100.0, 0.0]])]).query([[103.0, 4.0]])
    assert end.distance[0] == pytest.approx(5.0) and not end.interior[0]


def test_resample_and_length():
    pl = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]])
    assert polyline_length(pl) == pytest.approx(11.0)
    r = resample_polyline(pl, 1.0)
    assert len(r) == 12 and np.allclose(r[0], [0, 0]) and np.allclose(r[-1], [3, 10])
    assert np.allclose(np.linalg.norm(np.diff(r, axis=0), axis=1), 1.0)
    shifted = resample_polyline(pl, 1.0, phase=0.5)
    assert np.allclose(shifted[0], [0.3, 0.4]) and np.allclose(shifted[-1], [3, 10])


def test_clip_polyline_leaves_and_reenters():
    pl = np.array([[-5.0, 1.0], [5.0, 1.0], [5.0, 20.0], [-5.0, 20.0], [-5.0, 2.0], [5.0, 2.0]])
    pieces = clip_polyline_to_box(pl, (0.0, 0.0, 10.0, 10.0))
    assert len(pieces) == 2  # the stretch along x = -5 lies outside
    assert np.allclose(pieces[0], [[0, 1], [5, 1], [5, 10]])
    assert np.allclose(pieces[-1], [[0, 2], [5, 2]])
    assert clip_polyline_to_box(pl, (100.0, 100.0, 110.0, 110.0)) == []


def test_principal_axes_of_a_line():
    c, u, n = principal_axes(np.column_stack([np.arange(10.0), 2 * np.arange(10.0)]))
    assert np.allclose(c, [4.5, 9.0]) and np.allclose(u, np.array([1, 2]) / np.sqrt(5))
    assert abs(u @ n) < 1e-12


def test_empty_index_is_an_error():
    with pytest.raises(ValueError, match="no segment"):
        SegmentIndex([]).query([[0.0, 0.0]])
