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
"""

from __future__ import annotations

import os


def launched_world_size() -> int:
    """How many processes the launcher started (1 when none did)."""
    return int(os.environ.get("WORLD_SIZE", "1") or 1)


def uses_cpu(device: str = "auto") -> bool:
    """True when this run computes on the CPU: ``device="cpu"``, or ``auto`` without CUDA."""
    if device == "cpu":
        return True
    if device not in ("auto", None):
        return False
    import torch

    return not torch.cuda.is_available()


def process_state(device: str = "auto"):
    """accelerate's ``PartialState`` of this process, joined to its launcher's group.

    With ``cpu=True`` on a machine without CUDA (see :func:`uses_cpu`), so that CPU processes
    started by ``accelerate launch --multi_gpu`` or ``torchrun`` find each other over gloo; on
    GPUs they use NCCL as usual.
    """
    from accelerate import PartialState

    return PartialState(cpu=uses_cpu(device))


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
