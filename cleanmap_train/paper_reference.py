"""The paper's published numbers (paper, Table 1; docs/method.md, "GCS and DPCS", "Evaluation",
"AME"), for printing *beside* our results.

Nothing here is a result of this framework: reports must label these as the paper's.
"""

from __future__ import annotations

from types import MappingProxyType

#: Table 1: the three worked examples. ``scores`` are the model's (or the human's) factor scores,
#: ``gcs``/``dpcs`` what the paper prints; ``gcs_formula`` where the printed value disagrees.
TABLE1_EXAMPLES = (
    {"name": "image 1 (model)", "scores": {"visibility": 0, "blur_day": 3, "illumination": 7, "sandstorm": 2, "occlusion": 2},
     "gcs": 0.0, "dpcs": 0.0},
    {"name": "image 2 (model)", "scores": {"visibility": 7, "blur_day": 2, "snow": 3, "occlusion": 2},
     "gcs": 5.0, "dpcs": 7.0, "gcs_formula": 5.6,
     "note": "the paper prints GCS 5; its own formula gives 5.6"},
    {"name": "image 3 (model)", "scores": {"visibility": 9, "blur_day": 2, "rain": 3, "occlusion": 2},
     "gcs": 7.6, "dpcs": 7.6},
    {"name": "image 2 (human)", "scores": {"visibility": 8, "blur_day": 2, "snow": 2, "occlusion": 1},
     "gcs": 7.0},
    {"name": "image 3 (human)", "scores": {"visibility": 9, "blur_day": 1, "rain": 2, "occlusion": 2},
     "gcs": 8.0},
)

#: The paper's human-alignment table (docs/method.md, "Evaluation") (18,937 real images; not reproducible here).
ALIGNMENT = MappingProxyType({
    "mean_human": 8.6, "mean_gcs": 5.7, "mean_dpcs": 7.3,
    "accuracy_gcs": 0.6628, "accuracy_dpcs": 0.8488,
    "n_images": 18937,
    "histogram_human": {"5-8": 6628, "8-10": 8121},
    "histogram_dpcs": {"5-8": 7728, "8-10": 6886},
    "histogram_gcs": {"2-5": 6492},
})

#: The paper's AME table (docs/method.md, "AME"): AME in metres per link area and policy.
FUSION_AME = MappingProxyType({
    6: {"baseline": 0.39, "seq1": 0.31, "seq3": 0.30, "seq5": 0.34, "threshold": 0.33},
    8: {"baseline": 0.41, "seq1": 0.29, "seq3": 0.27, "seq5": 0.36, "threshold": 0.34},
    21: {"baseline": 0.40, "seq1": 0.31, "seq3": 0.29, "seq5": 0.35, "threshold": 0.36},
    47: {"baseline": 0.36, "seq1": 0.32, "seq3": 0.31, "seq5": 0.34, "threshold": 0.29},
    67: {"baseline": 0.33, "seq1": 0.30, "seq3": 0.28, "seq5": 0.32, "threshold": 0.30},
    73: {"baseline": 0.36, "seq1": 0.26, "seq3": 0.25, "seq5": 0.31, "threshold": 0.28},
})
FUSION_AME_MEAN = MappingProxyType({"baseline": 0.37, "seq1": 0.30, "seq3": 0.28, "seq5": 0.34, "threshold": 0.32})
#: Mean local-map confidence of the five ranked maps per link area.
FUSION_MAP_CONFIDENCES = MappingProxyType({
    6: (8.80, 8.46, 7.82, 6.57, 5.38),
    8: (8.34, 8.30, 7.72, 6.72, 5.86),
    21: (7.84, 7.49, 7.40, 7.19, 6.87),
    47: (7.92, 7.92, 7.77, 7.55, 5.70),
    67: (8.35, 7.75, 7.25, 5.97, 5.96),
    73: (8.57, 7.82, 7.75, 5.82, 5.57),
})
#: The max permitted lane-line error the paper cites (m).
MAX_PERMITTED_LANE_ERROR_M = 0.32
