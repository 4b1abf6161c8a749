"""The output lock: a lock file beside the output naming its holder, refused by a second process
at once, taken over after a ``kill -9``, waited for while a killed holder's children exit."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from cleanmap_train.locks import (
    OutputLock,
    OutputLocked,
    OutputRefused,
    check_unlocked,
    lock_path,
    locked_output,
)

# takes the lock of argv[1] and kills itself with SIGKILL; with argv[2], a forked child keeps
# the lock for argv[2] seconds after that
_KILLED = """
import os, signal, sys, time
from cleanmap_train.locks import OutputLock
OutputLock(sys.argv[1], "killed holder").acquire()
if len(sys.argv) > 2 and os.fork() == 0:
    time.sleep(float(sys.argv[2]))
    os._exit(0)
os.kill(os.getpid(), signal.SIGKILL)
"""


def _killed_holder(out, child_seconds=None) -> int:
    args = [sys.executable, "-c", _KILLED, str(out)] + ([] if child_seconds is None else [str(child_seconds)])
    errors = out.with_name("holder.err")
    with errors.open("w") as err:  # a file, not a pipe: the child must not keep run() waiting
        proc = subprocess.run(args, stdout=subprocess.DEVNULL, stderr=err, timeout=60)
    assert proc.returncode == -signal.SIGKILL, errors.read_text()
    return json.loads(lock_path(out).read_text())["pid"]


def test_lock_file_beside_the_output_names_the_holder_and_goes_on_release(tmp_path):
    run = tmp_path / "runs" / "x"
    assert lock_path(run) == tmp_path / "runs" / "x.lock"
    assert lock_path(tmp_path / "runs" / "x" / ".." / "x") == lock_path(run)  # one lock per output, however named
    with OutputLock(run, "cleanmap train --output-dir runs/x") as lock:
        record = json.loads(lock.path.read_text())
        assert (record["host"], record["pid"]) == (socket.gethostname(), os.getpid())
        assert record["command"] == "cleanmap train --output-dir runs/x"
        assert lock.previous is None  # it was free and clean
        with pytest.raises(OutputLocked, match=f"pid {os.getpid()} on host"):
            OutputLock(run).acquire()  # a second lock of the same output, even in this process
    assert not lock_path(run).exists()


def test_a_second_process_stops_at_once_naming_the_holder(tmp_path, lock_holder):
    out = tmp_path / "scores.jsonl"
    with lock_holder(out) as holder:
        t0 = time.perf_counter()
        with pytest.raises(OutputLocked) as info:
            OutputLock(out).acquire()
        assert time.perf_counter() - t0 < 1.0
        message = str(info.value)
        assert f"pid {holder.pid} on host {socket.gethostname()}" in message and "lock holder of the tests" in message
        assert str(lock_path(out)) in message and "\n" not in message
        assert info.value.holder.pid == holder.pid
        with pytest.raises(OutputLocked, match=f"pid {holder.pid}"):
            check_unlocked(out)
    check_unlocked(out)  # the holder finished: free, and its file is gone
    assert not lock_path(out).exists()
    with OutputLock(out) as lock:
        assert lock.previous is None


def test_the_lock_of_a_killed_process_is_taken_over(tmp_path, caplog):
    out = tmp_path / "run"
    dead = _killed_holder(out)
    assert lock_path(out).exists()  # kill -9 leaves the file ...
    check_unlocked(out)  # ... but not the lock
    with OutputLock(out) as lock:
        assert lock.previous is not None and lock.previous.pid == dead and lock.previous.command == "killed holder"
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()
    assert f"took over the lock {lock_path(out)} left by pid {dead}" in caplog.text
    assert not lock_path(out).exists()


def test_children_of_a_killed_holder_are_waited_for(tmp_path):
    out = tmp_path / "run"
    dead = _killed_holder(out, child_seconds=1.5)  # e.g. a data-loader worker still alive
    with pytest.raises(OutputLocked, match=f"pid {dead} .* gone but whose child processes still hold the lock"):
        OutputLock(out, stale_grace=0).acquire()
    t0 = time.perf_counter()
    with OutputLock(out, stale_grace=20) as lock:
        waited = time.perf_counter() - t0
        assert lock.previous.pid == dead
    assert 0.3 < waited < 15


def test_a_refusal_under_the_lock_releases_it(tmp_path):
    out = tmp_path / "run"

    def refuse():
        assert json.loads(lock_path(out).read_text())["pid"] == os.getpid()  # runs under the lock
        raise OutputRefused(f"{out} already holds metrics.jsonl")

    with pytest.raises(OutputRefused, match="already holds metrics.jsonl"):
        with locked_output(out, prepare=refuse):
            raise AssertionError("the body must not run")
    assert not lock_path(out).exists()
    with locked_output(out) as lock:
        assert lock.held
    with locked_output(out, is_main=False) as lock:  # another process of a group: the main one holds it
        assert lock is None and not lock_path(out).exists()
