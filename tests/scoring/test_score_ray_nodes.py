"""``cleanmap score --engine ray --address`` on a real two-node Ray cluster on this machine.

``ray.cluster_utils.Cluster`` starts a head node and a second node, each its own raylet with one
CPU; the driver is a separate ``cleanmap score`` process that joins by address, as a fleet's driver
joins its cluster. Two actors of one CPU each can only run one on each node. The second node is
removed mid-run and a new node added in its place (a lost machine replaced): its actor is started
again on the new node and reruns the batches it held; every id is written once and the rows equal
the one-process scorer's (to 1e-6), the unreadable image an error row.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from scoring_helpers import assert_same_values, rows_by_id, rows_written, scoring_job

from cleanmap_train.scoring import ScoringConfig
from cleanmap_train.scoring.writer import read_rows

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
N_IMAGES = 24
CONFIG = ScoringConfig(factors_set="clear_day", batch_size=1, device="cpu")


@pytest.fixture(scope="module")
def cluster():
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    yield c
    c.shutdown()


@pytest.fixture(scope="module")
def job(tmp_path_factory, model):
    return scoring_job(tmp_path_factory.mktemp("ray_nodes_job"), model, N_IMAGES, CONFIG)


def _driver(cluster, model_dir: Path, images: Path, out: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "cleanmap_train", "score", "--engine", "ray", "--address", cluster.address,
           "--model", str(model_dir), "--images", str(images), "--out", str(out), "--batch-size", "1",
           "--factors-set", "clear_day", "--device", "cpu", "--actors", "2", "--actor-cpus", "1",
           "--no-progress"]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, RAY_ADDRESS=""))


def _finish(driver: subprocess.Popen, timeout: float = 300) -> None:
    try:
        _, err = driver.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        driver.kill()
        _, err = driver.communicate()
        pytest.fail(f"the driver did not finish in {timeout} s: {err[-3000:]}")
    assert driver.returncode == 0, err[-3000:]


def test_two_nodes_one_lost_mid_run_and_replaced_give_the_one_process_rows(cluster, job, tmp_path):
    model_dir, images, reference = job
    assert len(cluster.list_all_nodes()) == 2
    out = tmp_path / "node_lost.jsonl"
    driver = _driver(cluster, model_dir, images, out)
    deadline = time.monotonic() + 300  # a second interpreter and two actors import torch
    while rows_written(out) < 4:
        assert driver.poll() is None, driver.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "the driver wrote no rows"
        time.sleep(0.005)
    written = rows_written(out)
    (second,) = cluster.worker_nodes
    cluster.remove_node(second, allow_graceful=False)  # its raylet and actor killed
    cluster.add_node(num_cpus=1)
    _finish(driver)
    assert 4 <= written < N_IMAGES + 1  # the node went mid-run
    rows = read_rows(out)
    assert len(rows) == N_IMAGES + 1
    assert_same_values(reference, rows_by_id(rows))
    assert reference["bad.jpg"]["error"].startswith(f"{images / 'bad.jpg'}: cannot read image: ")
