"""The engine's serial path (no Ray): outcomes in input order, a failing area recorded with its
error while the others complete, the settings each engine takes, and the error naming the extra
when Ray is missing. The Ray engine against this path: test_fusion_ray.py."""

import sys

import pytest

from cleanmap_train.fusion.engine import AreaOutcome, batch_size, run_areas
from cleanmap_train.ray_cluster import RAY_EXTRA, EngineError, check_engine, import_ray


def inverse(x):
    if x == 0:
        raise ZeroDivisionError("area holds no length")
    return 1 / x


def test_serial_outcomes_in_input_order_and_a_failure_recorded():
    out = run_areas(inverse, [4, 0, 2, 8], ids=["a", "b", "c", "d"])
    assert out == [AreaOutcome("a", 0.25), AreaOutcome("b", error="ZeroDivisionError: area holds no length"),
                   AreaOutcome("c", 0.5), AreaOutcome("d", 0.125)]
    assert [o.ok for o in out] == [True, False, True, True]
    assert out[1].failure_json() == {"link_area": "b", "error": "ZeroDivisionError: area holds no length"}
    assert run_areas(inverse, []) == []


def test_ids_default_to_the_areas_own_and_must_match_in_number():
    class Area:
        def __init__(self, id):
            self.id = id

    assert [o.area_id for o in run_areas(lambda a: a.id, [Area(7), Area("x")])] == ["7", "x"]
    with pytest.raises(ValueError, match="2 ids for 3 areas"):
        run_areas(inverse, [1, 2, 3], ids=["a", "b"])


def test_engine_settings():
    check_engine("serial")
    check_engine("ray")
    check_engine("ray", address="auto")
    check_engine("ray", num_cpus=2)
    with pytest.raises(EngineError, match="unknown engine 'dask'; expected one of serial, ray"):
        check_engine("dask")
    with pytest.raises(EngineError, match="settings of the ray engine, not of serial"):
        run_areas(inverse, [1], engine="serial", address="auto")
    with pytest.raises(EngineError, match="num_cpus must be >= 1, got 0"):
        check_engine("ray", num_cpus=0)
    with pytest.raises(EngineError, match="a cluster at an address has its own"):
        check_engine("ray", address="ray://head:10001", num_cpus=2)


def test_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(EngineError, match=r"pip install 'cleanmap_train\[ray\]'") as e:
        import_ray()
    assert RAY_EXTRA == "cleanmap_train[ray]" and "the ray engine needs Ray" in str(e.value)
    with pytest.raises(EngineError, match="the ray engine needs Ray"):
        run_areas(inverse, [1, 2], ids=["a", "b"], engine="ray", num_cpus=1)


def test_batch_size():
    assert batch_size(1, 2) == 1
    assert batch_size(10, 2) == 1
    assert batch_size(1_000, 2) == 63  # ceil(1000 / 16)
    assert batch_size(10_000, 2) == 64  # capped
    assert batch_size(1_000, 64) == 2
