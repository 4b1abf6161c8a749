"""Ray for the engines that run on it (fusion's link areas as tasks, scoring's pool of actors): the
engine names, the check of their settings, the import with the extra to install, the session (joined
or started) and the cause of a Ray error in one line.

Light on purpose: a driver imports this before it starts its workers, so it imports neither numpy
nor the fusion or scoring stacks, and Ray itself only when a session is asked for.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

ENGINES = ("serial", "ray")
RAY_EXTRA = "cleanmap_train[ray]"


class EngineError(RuntimeError):
    """The engine cannot run: an unknown engine name, Ray not installed, or a bad Ray setting."""


def check_engine(engine: str, address: str | None = None, num_cpus: int | None = None) -> None:
    """An :class:`EngineError` for an unknown engine or settings the engine does not take."""
    if engine not in ENGINES:
        raise EngineError(f"unknown engine {engine!r}; expected one of {', '.join(ENGINES)}")
    if engine == "serial" and (address is not None or num_cpus is not None):
        raise EngineError("a Ray address and a CPU count are settings of the ray engine, not of serial")
    if num_cpus is not None and num_cpus < 1:
        raise EngineError(f"num_cpus must be >= 1, got {num_cpus}")
    if address is not None and num_cpus is not None:
        raise EngineError("num_cpus sets the CPUs of a local Ray; a cluster at an address has its own")


def import_ray():
    """The ``ray`` module, or an :class:`EngineError` that names the extra to install."""
    try:
        import ray
    except ImportError as e:
        raise EngineError(f"the ray engine needs Ray, which is not installed ({e}); "
                          f"install the extra: pip install '{RAY_EXTRA}'") from None
    return ray


@contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[Any]:
    """A connected Ray: the session already running in this process (kept open), else a new one
    (shut down on exit) at ``address`` (``auto``, ``HOST:PORT`` or ``ray://HOST:10001``), or, with
    no address, a local Ray of ``num_cpus`` CPUs (default: all; ``RAY_ADDRESS`` in the environment
    is used when set, as ``ray.init`` does)."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    kwargs = {"address": address} if address is not None else {"num_cpus": num_cpus, "include_dashboard": False}
    try:
        ray.init(**kwargs)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise EngineError(f"cannot start Ray ({', '.join(f'{k}={v}' for k, v in kwargs.items())}): {e}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def ray_error_cause(error: Exception) -> str:
    """The last line of a Ray error (its cause, e.g. ``ModuleNotFoundError: ...``), colours removed."""
    lines = [ln.strip() for ln in re.sub(r"\x1b\[[0-9;]*m", "", str(error)).splitlines() if ln.strip()]
    return lines[-1] if lines else ""
