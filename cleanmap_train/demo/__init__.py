"""The end-to-end demo as library functions (the whole method of docs/method.md, on a CPU).

Public API:

* :func:`run_demo` (out, :class:`DemoConfig`, force, stages) -> per-stage status; the stages are
  listed in :mod:`.pipeline` and each skips when its outputs and settings are current;
* :class:`DemoConfig`, :func:`load_demo_config` - stage sizes (strict, dotted overrides);
* :func:`build_stages`, :class:`Stage`, :func:`run_stages` - the stage machinery.

The demo orchestrates only: what it computes that users need lives in the library (the
model-backed fusion confidence source in :mod:`cleanmap_train.fusion.model_confidence`, the
oracle-DPCS agreement in :mod:`cleanmap_train.evaluation.oracle`).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "DemoConfig": "config", "load_demo_config": "config",
    "DEFAULT_COMMAND": "pipeline", "build_stages": "pipeline", "run_demo": "pipeline",
    "Stage": "runner", "StageContext": "runner", "run_stages": "runner",
}


def __getattr__(name: str):
    # loaded on first use, so importing one submodule (e.g. demo.table1) stays cheap
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
