"""Fixtures shared by every test package: a second process that holds an output's lock, an MLLM's scores as one matrix."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# takes the lock of argv[1], says so, and holds it until its stdin closes
_HOLDER = """
import sys
from cleanmap_train.locks import OutputLock
with OutputLock(sys.argv[1], "lock holder of the tests"):
    print("held", flush=True)
    sys.stdin.readline()
"""


@contextlib.contextmanager
def _hold(path):
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(path)], cwd=REPO, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline() == "held\n", "the holder process did not take the lock"
        yield proc
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)


@pytest.fixture
def lock_holder():
    """``with lock_holder(path) as proc:`` another process holds ``path``'s lock (pid ``proc.pid``)."""
    return _hold


def _wait_for(condition, what: str, proc, timeout: float = 240.0) -> None:
    """Poll ``condition()`` until true; fail if ``proc`` (a Popen with stderr piped) ends first or
    ``timeout`` seconds pass."""
    import time

    deadline = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, f"the first run ended before {what}: {proc.stderr.read()[-3000:]}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.fixture
def wait_for():
    """``wait_for(condition, what, proc, timeout=240)``: wait on a second process's progress."""
    return _wait_for


def _score_matrix(model, images, factors_set: str = "clear_day"):
    import numpy as np

    from cleanmap_train.scoring import Scorer, ScoringConfig

    rows = Scorer(model, ScoringConfig(factors_set=factors_set), device="cpu").score_images(images)
    return np.array([[p for k in sorted(r["distributions"]) for p in r["distributions"][k]] + [r["c_l"]] for r in rows])


@pytest.fixture
def score_matrix():
    """``score_matrix(model, images)``: an MLLM's answer distributions and C_L per image, one row each."""
    return _score_matrix
