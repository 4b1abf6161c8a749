"""``run.processes: auto`` and ``cleanmap score --processes auto`` start one process per core only
where the job's estimated work saves more than starting the processes costs (the measured rule of
:mod:`cleanmap_train.train.launch` and :mod:`cleanmap_train.scoring.runner_processes`), here on a
machine made to have 2 cores."""

from __future__ import annotations

from pathlib import Path

import datasets
import pytest

from cleanmap_train import distributed
from cleanmap_train.scoring import runner_processes
from cleanmap_train.train import launch
from cleanmap_train.train.launch import processes_to_start, saved_seconds, training_rows
from cleanmap_train.train.recipe import load_recipe

TINY = Path(__file__).resolve().parents[2] / "recipes" / "tiny_cpu.yaml"


@pytest.fixture
def two_cores(monkeypatch):
    monkeypatch.setattr(distributed, "uses_cpu", lambda device="auto": True)
    monkeypatch.setattr(distributed, "available_cores", lambda: 2)
    monkeypatch.delenv("WORLD_SIZE", raising=False)


def _rows(tmp_path: Path, n: int) -> Path:
    path = tmp_path / f"rows{n}"
    datasets.Dataset.from_dict({"id": [str(i) for i in range(n)]}).save_to_disk(str(path))
    return path


def _recipe(data: Path, steps: int, *more: str):
    return load_recipe(TINY, [f"data.path={data}", f"run.max_steps={steps}", "run.processes=auto", *more])


def test_auto_is_one_process_for_a_tiny_job_and_two_for_a_large_one(monkeypatch, two_cores, tmp_path):
    tiny = _recipe(_rows(tmp_path, 300), 120)  # the 300-image run whose start was measured not to pay
    large = _recipe(_rows(tmp_path, 2000), 400)
    assert training_rows(tiny) == 285 and training_rows(large) == 1900  # data.eval_fraction 0.05 held out
    # 285 rows x 3.3/285 s + 120 x 16 examples x 4.2/1920 s = 7.5 s saved, under the 9.2 s start
    assert saved_seconds(tiny, 2) == pytest.approx(3.3 + 4.2, abs=1e-9)
    assert processes_to_start(tiny) == 1
    assert saved_seconds(large, 2) == pytest.approx(1900 * 3.3 / 285 + 400 * 4.2 / 120, abs=1e-9)
    assert processes_to_start(large) == 2
    # an explicit count is started whatever the size; one core is one process
    assert processes_to_start(_recipe(_rows(tmp_path, 300), 120, "run.processes=2")) == 2
    monkeypatch.setattr(distributed, "available_cores", lambda: 1)
    assert processes_to_start(large) == 1


def test_auto_counts_the_extraction_only_while_the_cache_is_empty(two_cores, tmp_path):
    data = _rows(tmp_path, 1200)
    recipe = _recipe(data, 40)  # 1140 rows to extract: 13.2 s saved with the 40 steps' 1.4 s
    assert processes_to_start(recipe) == 2
    (data / "tower_features").mkdir()
    (data / "tower_features" / "tokens.npy").write_bytes(b"x")  # an earlier run's tokens: no extraction
    assert saved_seconds(recipe, 2) == pytest.approx(40 * 4.2 / 120, abs=1e-9)
    assert processes_to_start(recipe) == 1
    assert processes_to_start(_recipe(data, 40, "data.feature_cache=false")) == 1


def test_auto_without_a_dataset_counts_the_steps_only(two_cores, tmp_path):
    assert training_rows(_recipe(tmp_path / "missing", 10)) == 0
    assert processes_to_start(_recipe(tmp_path / "missing", 200)) == 1  # 7.0 s saved
    assert processes_to_start(_recipe(tmp_path / "missing", 300)) == 2  # 10.5 s saved


def test_more_cores_save_more_at_the_same_start(monkeypatch, two_cores, tmp_path):
    recipe = _recipe(_rows(tmp_path, 300), 120)
    assert saved_seconds(recipe, 4) == pytest.approx(1.5 * saved_seconds(recipe, 2))  # 3/4 against 1/2 of the time
    monkeypatch.setattr(distributed, "available_cores", lambda: 4)
    assert processes_to_start(recipe) == 4  # 11.25 s saved > 9.2 s
    assert launch.START_SECONDS == 9.2


def test_score_auto_is_one_process_for_few_images(two_cores):
    def resolve(images: int) -> int:
        return distributed.resolve_processes("auto", "cpu", saving=lambda n: runner_processes.saved_seconds(images, n),
                                             start_seconds=runner_processes.START_SECONDS)

    per_image = 1 / 86.1 - 1 / 134.3
    assert runner_processes.saved_seconds(1000, 2) == pytest.approx(1000 * per_image)
    assert resolve(300) == 1  # 1.25 s saved, under the 1.95 s start
    assert resolve(2000) == 2
    assert distributed.resolve_processes(2, "cpu", saving=lambda n: 0.0, start_seconds=1e9) == 2  # explicit N
