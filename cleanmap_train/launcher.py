"""The launcher of the processes a command starts for itself (``run.processes``, ``score
--processes``): torch's own ``torch.distributed.run`` (``torchrun``), run through its ``parse_args``
and ``run``, whose outcome is its exit status and one line.

:func:`cleanmap_train.distributed.launch_processes` runs ``python -m cleanmap_train.launcher
TORCHRUN_ARGS``. Each started process reports its own failure (a full disk is one line from each,
the command's one line after them), so the launcher adds no traceback of its own: a failed process
(``ChildFailedError``) exits with that process's status after one line naming it, a SIGTERM or
SIGHUP passed on by the command (``SignalException``, after torchrun has stopped the processes)
with 128 + the signal. It is an entry point: no library module imports it.
"""

from __future__ import annotations

import sys


def main(argv: list[str]) -> int:
    from torch.distributed.elastic.multiprocessing.api import SignalException
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.run import parse_args, run

    try:
        run(parse_args(argv))
    except ChildFailedError as e:
        rank, failure = e.get_first_failure()
        status = failure.exitcode if failure.exitcode and failure.exitcode > 0 else 1
        print(f"launcher: process {rank} of the run stopped with exit status {failure.exitcode}; the processes "
              "were stopped", file=sys.stderr)
        return status
    except SignalException as e:
        return 128 + int(e.sigval)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
