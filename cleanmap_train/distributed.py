"""The processes of one run: who they are and whether they see each other.

Training (:mod:`cleanmap_train.train.loop`), scoring (:mod:`cleanmap_train.scoring.runner`) and
the output locks of the command line all ask the same questions, so they ask them here.

A launcher starts N processes and tells each its rank through the environment (``WORLD_SIZE``,
``RANK``, ``LOCAL_RANK``): ``accelerate launch --multi_gpu --num_processes N`` and ``torchrun
--nproc_per_node N`` on one machine, the same with ``--num_machines`` / ``--nnodes`` on several.
On a machine without CUDA the processes must join a gloo group on the CPU, which accelerate does
only when it is told ``cpu=True``: :func:`uses_cpu` is that decision. (``accelerate launch
--cpu`` itself starts one process; several CPU processes come from the launchers above, or from
``mpirun``.)

A command can also start its processes for the user: :func:`launch_processes` re-runs a module
under torch's own launcher (``torch.distributed.run``, i.e. ``torchrun --standalone``) with N
processes on this machine, each with ``threads`` intra-op threads that sleep rather than spin
when idle (``OMP_WAIT_POLICY=PASSIVE``: OpenMP's spinning threads take a shared core from the
other processes). :func:`resolve_processes` turns a ``processes`` setting (``auto`` or N) into N:
``auto`` is the number of cores this process may run on (``os.sched_getaffinity``), on a CPU
machine, or 1 where the caller's estimate of the job says the processes would not pay for their
start (:func:`pays_for_start`); on a GPU machine one process per GPU comes from the launchers above.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence

#: The environment every started process gets (on top of this process's own).
PROCESS_ENV = {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}


def launched_world_size() -> int:
    """How many processes the launcher started (1 when none did)."""
    return int(os.environ.get("WORLD_SIZE", "1") or 1)


def uses_cpu(device: str = "auto") -> bool:
    """True when this run computes on the CPU: ``device="cpu"``, or ``auto`` without CUDA."""
    if device == "cpu":
        return True
    if device not in ("auto", None):
        return False
    try:
        import torch
    except ImportError:  # a runtime without torch (the ONNX student) computes on the CPU
        return True
    return not torch.cuda.is_available()


def process_state(device: str = "auto"):
    """accelerate's ``PartialState`` of this process, joined to its launcher's group.

    With ``cpu=True`` on a machine without CUDA (see :func:`uses_cpu`), so that CPU processes
    started by ``accelerate launch --multi_gpu`` or ``torchrun`` find each other over gloo; on
    GPUs they use NCCL as usual. A lone process where accelerate (and torch) is not installed, as
    in the ONNX runtime, gets :class:`OneProcess`.
    """
    try:
        from accelerate import PartialState
    except ImportError:
        if launched_world_size() > 1:
            raise
        return OneProcess()
    return PartialState(cpu=uses_cpu(device))


class OneProcess:
    """The state of a run of one process on the CPU, with the ``PartialState`` attributes the
    score runner and the output locks read."""

    num_processes, process_index, local_process_index = 1, 0, 0
    is_main_process = is_local_main_process = True
    device = "cpu"

    def wait_for_everyone(self) -> None:
        """Nothing to wait for: there is no other process."""


def is_main_process(device: str = "auto") -> bool:
    """True on the main process; a launched process joins its group to find out (as the
    training loop's ``Accelerator`` would), so that what the main one decides reaches all."""
    if launched_world_size() == 1:
        return True
    return process_state(device).is_main_process


def check_coordinated(state) -> None:
    """Refuse to run when a launcher started several processes that do not see each other:
    each would do all of the work and write the same files."""
    world = launched_world_size()
    if world > 1 and state.num_processes != world:
        raise RuntimeError(f"WORLD_SIZE is {world} but this process sees {state.num_processes} process(es); "
                           "start the processes with accelerate launch / torchrun so that they coordinate")


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask: ``taskset`` and cgroup cpusets count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def resolve_processes(setting: int | str, device: str = "auto", divides: Sequence[int] = (),
                      saving: Callable[[int], float] | None = None, start_seconds: float = 0.0) -> int:
    """A ``processes`` setting -> how many processes to start on this machine.

    ``auto``: :func:`available_cores` on a CPU machine (see :func:`uses_cpu`), else 1; then the
    largest count up to that which divides every number of ``divides`` (batch sizes that are
    split over the processes); then 1 where ``saving(n)``, the seconds of work n processes would
    save over one (the caller's estimate), does not exceed ``start_seconds``, what starting them
    costs (:func:`pays_for_start`). An explicit N must divide them (``ValueError`` otherwise)
    and is started whatever the job's size.
    """
    if setting == "auto":
        n = available_cores() if uses_cpu(device) else 1
        while n > 1 and any(d % n for d in divides):
            n -= 1
        if n > 1 and saving is not None and not pays_for_start(saving(n), start_seconds):
            return 1
        return n
    if isinstance(setting, bool) or not isinstance(setting, int) or setting < 1:
        raise ValueError(f"processes must be 'auto' or an integer >= 1, got {setting!r}")
    bad = [d for d in divides if d % setting]
    if bad:
        raise ValueError(f"processes={setting} does not divide the batch size(s) {bad} that are split over them")
    return setting


def pays_for_start(saved_seconds: float, start_seconds: float) -> bool:
    """True when the seconds that several processes save on a job exceed what starting them costs."""
    return saved_seconds > start_seconds


def parallel_saving(saved_by_two: float, n: int) -> float:
    """The seconds ``n`` processes save on work that two processes save ``saved_by_two`` seconds
    on: the saving of perfect scaling, ``(1 - 1/n)`` of the one-process time, in proportion to
    the measured two-process one."""
    return saved_by_two * (1.0 - 1.0 / n) / 0.5


def launch_processes(n: int, module: str, args: Sequence[str], threads: int = 1) -> int:
    """Run ``python -m MODULE ARGS`` as ``n`` coordinated processes on this machine; their exit status.

    Started through ``torch.distributed.run --standalone`` (:mod:`cleanmap_train.launcher`, which
    adds no traceback of its own to a process's failure; a free rendezvous port, so runs
    beside each other do not collide), which sets ``WORLD_SIZE``/``RANK`` for each; on a CPU they
    join a gloo group (:func:`process_state`). Each gets ``OMP_NUM_THREADS=threads`` and
    :data:`PROCESS_ENV`. Output goes to this process's stdout and stderr. The output locks this
    process holds are inherited (:func:`cleanmap_train.locks.held_lock_fds`): while any started
    process runs, the output stays locked. A SIGTERM or SIGHUP to this process is passed on to the
    launcher, which stops every process it started; once they have stopped, :class:`Stopped` is
    raised (a ``KeyboardInterrupt``, as Ctrl-C, which reaches every process of the terminal's group
    by itself, raises).
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    env = dict(os.environ, **PROCESS_ENV, OMP_NUM_THREADS=str(threads))
    for key in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    command = [sys.executable, "-m", "cleanmap_train.launcher", "--standalone", "--nproc_per_node", str(n),
               "-m", module, *args]
    from .locks import held_lock_fds

    sys.stdout.flush()
    sys.stderr.flush()
    proc = subprocess.Popen(command, env=env, pass_fds=held_lock_fds())
    received: list[int] = []

    def pass_on(signum, frame):
        received.append(signum)
        proc.send_signal(signum)

    forwarding = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, pass_on) for s in FORWARDED_SIGNALS} if forwarding else {}
    try:
        rc = proc.wait()
    except KeyboardInterrupt:  # Ctrl-C: the started processes got SIGINT too; let them stop
        _stop(proc)
        raise
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if proc.poll() is None:
            _stop(proc)
    if received:
        raise Stopped(received[0])
    return rc


#: Signals to this process that :func:`launch_processes` passes on to the processes it started.
FORWARDED_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
#: Seconds the started processes get to stop before they are killed.
STOP_GRACE_SECONDS = 60.0


class Stopped(KeyboardInterrupt):
    """This process was told to stop (``signum``) and the processes it started have stopped."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _stop(proc: subprocess.Popen) -> None:
    """Wait for ``proc`` to stop (it has been signalled), terminating it after a grace period."""
    try:
        proc.wait(timeout=STOP_GRACE_SECONDS)
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            proc.wait(timeout=STOP_GRACE_SECONDS / 2)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
