"""Helpers of the scoring tests that compare whole outputs (imported by the test modules)."""

from __future__ import annotations

import pytest


def rows_by_id(rows: list[dict]) -> dict[str, dict]:
    """Rows keyed by id; fails if an id is written twice."""
    out = {r["id"]: r for r in rows}
    assert len(out) == len(rows), "an id is written twice"
    return out


def assert_same_values(a: dict[str, dict], b: dict[str, dict]) -> None:
    """The same ids, the same error rows, every C_L and answer probability within 1e-6."""
    assert a.keys() == b.keys()
    for k in a:
        if "error" in a[k]:
            assert a[k] == b[k]
            continue
        assert b[k]["c_l"] == pytest.approx(a[k]["c_l"], abs=1e-6)
        for f, d in a[k]["distributions"].items():
            assert b[k]["distributions"][f] == pytest.approx(d, abs=1e-6), (k, f)
