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

from ..lazy import lazy_exports

_EXPORTS = {
    "DemoConfig": "config", "load_demo_config": "config",
    "DEFAULT_COMMAND": "pipeline", "build_stages": "pipeline", "run_demo": "pipeline",
    "Stage": "runner", "StageContext": "runner", "run_stages": "runner",
}


# loaded on first use, so importing one submodule (e.g. demo.table1) stays cheap
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
__all__ = sorted(_EXPORTS)
