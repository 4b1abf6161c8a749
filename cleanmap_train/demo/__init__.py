"""The end-to-end demo as library functions (issue 8; SPEC sections 2-8 on a CPU).

Public API:

* :func:`run_demo` (out, :class:`DemoConfig`, force, stages) -> per-stage status; the stages are
  listed in :mod:`.pipeline` and each skips when its outputs and settings are current;
* :class:`DemoConfig`, :func:`load_demo_config` - stage sizes (strict, dotted overrides);
* :class:`ModelConfidence` - a fusion ``ConfidenceSource`` that renders each traversal's images
  at their quality and scores them with a trained scorer; :class:`ReplayConfidence`;
* :func:`build_stages`, :class:`Stage`, :func:`run_stages` - the stage machinery.
"""

from .confidence_source import ModelConfidence, ReplayConfidence
from .config import DemoConfig, load_demo_config
from .pipeline import DEFAULT_COMMAND, build_stages, run_demo
from .runner import Stage, StageContext, run_stages

__all__ = ["DEFAULT_COMMAND", "DemoConfig", "ModelConfidence", "ReplayConfidence", "Stage", "StageContext",
           "build_stages", "load_demo_config", "run_demo", "run_stages"]
