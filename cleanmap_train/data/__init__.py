"""Data: schema, synthetic generator, degradation operators, visibility labels, importers and
instruction samples (docs/method.md, "Visibility factors", "Task prompts" and "Synthetic data";
the paper's own data is not public).

Modules:
  * :mod:`.schema`        ``FEATURES`` (datasets.Features) and validation
  * :mod:`.images`        ``load_image``: the one image decoder (``ImageDecodeError``)
  * :mod:`.scenes`        procedural road scenes with exact lane masks
  * :mod:`.degrade`       one degradation operator per factor (any RGB image)
  * :mod:`.visibility`    the ``visibility`` label measured from pixels
  * :mod:`.conditions`    capture conditions and severity sampling
  * :mod:`.synth`         ``generate_dataset``, ``sample_at_quality``
  * :mod:`.photos`        degraded variants of real photos with lane masks
  * :mod:`.importers`     real fleet annotations (JSONL / CSV)
  * :mod:`.instructions`  rows -> (prompt, answer) training samples
  * :mod:`.labels`        label-derived GCS/DPCS and histograms
  * :mod:`.describe`, :mod:`.contact_sheet`, :mod:`.cards`

The names below are loaded on first use, so importing one submodule stays cheap.
"""

from __future__ import annotations

from ..lazy import lazy_exports

_EXPORTS = {
    "FEATURES": "schema",
    "ImageDecodeError": "images",
    "load_image": "images",
    "validate_dataset": "schema",
    "InstructionSample": "instructions",
    "TASKS": "instructions",
    "instruction_samples": "instructions",
    "generate_dataset": "synth",
    "sample_at_quality": "synth",
    "measure_visibility": "visibility",
    "label_confidences": "labels",
    "CONDITIONS": "conditions",
}


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
__all__ = sorted(_EXPORTS)
