"""Scoring (docs/method.md, "Answer scoring from logits" to "GCS and DPCS"): exact logit scoring,
the score runner, deployable export.

Public API:

* :func:`load_scorer` - the one way to open a model directory of any registered ``model_type``
  (the MLLM, the distilled students, a plug-in's; :mod:`.loaders`, :func:`register_scorer`);
* :class:`Scorer` - exact per-factor score distributions (whole answer sequences, so "1" and
  "10" differ), one vision pass and one shared prefix per image, VACW / GCS / DPCS rows;
  ``Scorer.from_pretrained(dir)`` opens an MLLM directory only;
* :func:`score_dataset` - a folder / file list / saved dataset -> restartable JSONL or Parquet;
* :class:`ScoringConfig` - factor set, variant, visibility route, batch size, dtype, device;
* :func:`export_checkpoint` - a training checkpoint -> a self-contained, parity-checked directory.
"""

from ..lazy import lazy_exports

#: Public name -> the submodule that defines it, imported on first use (PEP 562): the package
#: imports nothing itself, so ``cleanmap_train.scoring.settings`` (the ``cleanmap score`` choices)
#: loads without torch.
_EXPORTS: dict[str, str] = {
    "Scorer": "scorer",
    "ScoringConfig": "settings",
    "SCORING_CONFIG_NAME": "settings",
    "score_dataset": "runner",
    "ScoreSummary": "runner",
    "export_checkpoint": "export",
    "ExportParityError": "export",
    "score_rows": "rows",
    "register_scorer": "loaders",
    "registered_model_types": "loaders",
    "load_scorer": "loaders",
    "scorer_loader": "loaders",
}
__all__ = list(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
