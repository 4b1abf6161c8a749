"""Human-alignment evaluation (docs/method.md, "Evaluation"): metrics, distributions, plots and reports.

Works on results only (rows of ``cleanmap score`` output and human ratings); it imports the
factor registry and the confidence math, never model code.

* :func:`alignment_report` (plain rows -> report dict), :func:`write_report` (JSON, Markdown, PNGs)
* :func:`read_predictions`, :func:`read_human`: files -> validated rows (errors name file and line)
* :mod:`.metrics`: the paper's ``mean_ratio_accuracy`` and per-image MAE/RMSE/SRCC/PLCC/KRCC,
  ``within_1``, quadratic kappa, bootstrap intervals
* :func:`benchmark_report`: dataset label columns as the human side (the benchmark harness)
* :func:`oracle_dpcs_agreement`: model DPCS against the DPCS of the same images' labels
"""

from .alignment import MEAN_RATIO_NOTE, SCORES, alignment_report, human_confidences
from .benchmark import SYNTHETIC_NOTE, benchmark_report, describe_labels, human_rows_from_labels
from .histograms import BIN_EDGES, BIN_LABELS, histogram
from .io import EvaluationInputError, read_human, read_predictions, read_table
from .metrics import UndefinedMetric
from .oracle import oracle_dpcs_agreement
from .report import render_markdown, summary_table, write_report

__all__ = [
    "BIN_EDGES", "BIN_LABELS", "MEAN_RATIO_NOTE", "SCORES", "SYNTHETIC_NOTE", "EvaluationInputError",
    "UndefinedMetric", "alignment_report", "benchmark_report", "describe_labels", "histogram",
    "human_confidences", "human_rows_from_labels", "oracle_dpcs_agreement", "read_human", "read_predictions", "read_table",
    "render_markdown", "summary_table", "write_report",
]
