"""The processes a command starts (``run.processes``, ``score --processes``) stop with it: a
SIGTERM to the command reaches them through the launcher, and while any of them still runs the
output's lock stays held (never taken over by a second writer)."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from cleanmap_train.locks import OutputLock, OutputLocked, held_lock_fds

REPO = Path(__file__).resolve().parents[1]

#: A started process: writes its pid, then works until it is stopped.
WORKER = """
import os, sys, time
open(sys.argv[1], "w").write(str(os.getpid()))
while True:
    time.sleep(0.1)
"""

#: ``cleanmap train`` in small: takes the output's lock, starts one process through the launcher.
HOLDER = """
import sys
from cleanmap_train.distributed import Stopped, launch_processes
from cleanmap_train.locks import OutputLock
with OutputLock(sys.argv[1], "holder of the tests"):
    try:
        launch_processes(1, "signal_worker", [sys.argv[2]])
    except Stopped as e:
        print("stopped", e.signum, flush=True)
        sys.exit(128 + e.signum)
"""


def test_a_held_lock_is_listed_for_the_processes_a_holder_starts(tmp_path):
    lock = OutputLock(tmp_path / "out")
    assert lock.acquire().held and held_lock_fds() == (lock._fd,)
    lock.release()
    assert held_lock_fds() == ()


def _start(tmp_path, monkeypatch):
    (tmp_path / "signal_worker.py").write_text(WORKER)
    monkeypatch.setenv("PYTHONPATH", f"{tmp_path}:{REPO}")
    pidfile = tmp_path / "worker.pid"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path / "out"), str(pidfile)], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (pidfile.is_file() and pidfile.read_text()):
        assert holder.poll() is None, holder.stderr.read()[-2000:]
        assert time.monotonic() < deadline, "the started process did not start"
        time.sleep(0.1)
    return holder, psutil.Process(int(pidfile.read_text()))


def _gone(proc: psutil.Process, timeout: float) -> bool:
    with contextlib.suppress(psutil.NoSuchProcess):
        proc.wait(timeout=timeout)
    return not proc.is_running() or proc.status() == psutil.STATUS_ZOMBIE


@pytest.mark.slow
def test_sigterm_to_the_holder_stops_the_started_processes(tmp_path, monkeypatch):
    holder, worker = _start(tmp_path, monkeypatch)
    try:
        holder.send_signal(signal.SIGTERM)  # to the holder only, as `kill PID` does
        assert holder.wait(timeout=120) == 128 + signal.SIGTERM
        assert holder.stdout.read() == f"stopped {int(signal.SIGTERM)}\n"
        assert _gone(worker, 30), "the started process still runs after its command stopped"
        OutputLock(tmp_path / "out").acquire().release()  # free once every process has stopped
    finally:
        with contextlib.suppress(psutil.NoSuchProcess):
            worker.kill()
        if holder.poll() is None:
            holder.kill()


@pytest.mark.slow
def test_the_lock_is_not_taken_over_while_a_started_process_runs(tmp_path, monkeypatch):
    holder, worker = _start(tmp_path, monkeypatch)
    launcher = [p for p in psutil.Process(holder.pid).children()]
    try:
        holder.kill()  # kill -9 of the command alone: its launcher and worker go on
        holder.wait(timeout=30)
        assert worker.is_running()
        with pytest.raises(OutputLocked):
            OutputLock(tmp_path / "out", stale_grace=1.0).acquire()
    finally:
        for p in [*launcher, worker]:
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()
    assert _gone(worker, 30)
