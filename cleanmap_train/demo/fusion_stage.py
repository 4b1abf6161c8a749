"""The demo's fusion stage: the paper's AME protocol with the trained scorer's confidences
(docs/method.md, "Fusion policies", "AME").

:func:`cleanmap_train.fusion.reproduce` runs on the Lanelet2 fixture map three times over the
same simulated traversals (same seed, same lane geometry; see
:mod:`cleanmap_train.fusion.model_confidence`):

* ``fusion/model/``: each image rendered at its quality level and scored by the trained model;
* ``fusion/oracle_labels/``: the same rendered images' label-derived DPCS (a perfect scorer of
  the generator's labels);
* ``fusion/simulated/`` (``fusion.reference``): the simulator's idealised default,
  ``clip(10 * image quality + N(0, 0.5))``.

It writes ``fusion/traversals.jsonl`` (per traversal: qualities, conditions, model and oracle
DPCS per image), ``fusion/compare.md`` / ``compare.json`` and ``fusion/traversal_examples.png``.

:func:`stage_fusion_student` (after the deploy stage) adds the ``student`` rows: the same
traversals and rendered images scored by the deploy stage's ONNX student (float32 and int8),
judged by the maps it picks against the teacher's
(:func:`cleanmap_train.fusion.compare_sources.compare_sources`): per policy each source's AME with
its bootstrap interval, the share of link areas whose seq-k pick is the same, the mean overlap of
the picks. Writes ``fusion/student_compare.{json,md}``.
"""

from __future__ import annotations

import json

from ..fusion.model_confidence import ModelConfidence, scorer_agreement
from ..jsonl import write_jsonl
from ..paper_reference import FUSION_AME_MEAN
from .config import resolve_path
from .runner import StageContext
from .stages import open_scorer, recipe_image_size

SOURCE_WORDS = {
    "model": "trained model's DPCS of images rendered at each image's quality",
    "oracle_labels": "DPCS of the same rendered images' generator labels",
    "simulated": "simulator default: clip(10 x image quality + N(0, 0.5))",
}


def compare_markdown(tables: dict[str, dict], agreement: dict) -> str:
    def f(v, d=3):
        return "-" if v is None else f"{v:.{d}f}"

    pols = tables["model"]["policies"]
    lines = ["# Fusion AME by confidence source", "",
             f"**Data:** {tables['model']['data']}. Per-image confidences from the source named in each row; "
             "the simulated traversals (lane geometry, pose errors) are the same in every row.", "",
             "Mean AME over the link areas (m, lower is better):", "",
             "| confidence source | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
    for name, t in tables.items():
        lines.append(f"| {name}: {SOURCE_WORDS[name]} | " + " | ".join(f(t['mean']['ame'].get(p)) for p in pols) + " |")
    lines.append("| paper (their data, not ours) | " + " | ".join(f(FUSION_AME_MEAN.get(p), 2) for p in pols) + " |")
    lines += ["", "Mean coverage (share of ground-truth length within 0.5 m of the fused map):", "",
              "| confidence source | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
    for name, t in tables.items():
        lines.append(f"| {name} | " + " | ".join(f(t['mean']['coverage'].get(p), 2) for p in pols) + " |")
    a = agreement
    lines += ["", f"The model scored {a['n_images']} rendered images of {a['n_maps']} traversals "
              f"({a['clipped']} DPCS values clipped to [0, 10]). Spearman correlations: model vs oracle DPCS per "
              f"image {f(a['image_srcc_model_vs_oracle'])}; model vs image quality {f(a['image_srcc_model_vs_quality'])} "
              f"(oracle vs quality {f(a['image_srcc_oracle_vs_quality'])}); local-map confidence (mean of its "
              f"images) vs traversal quality {f(a['map_srcc_model_vs_quality'])}.", "",
              "Per link area tables: `model/table.md`, `oracle_labels/table.md`"
              + (", `simulated/table.md`" if "simulated" in tables else "") + "; figures `model/ame.png`, "
              "`model/link_area.png`, `traversal_examples.png`.", ""]
    return "\n".join(lines)


def plot_traversal_examples(examples, path) -> None:
    """One image per traversal with its quality level and the model's confidence."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    examples = sorted(examples, key=lambda e: e[1])
    fig, axes = plt.subplots(1, len(examples), figsize=(2.2 * len(examples), 2.5), squeeze=False)
    for ax, (mid, q, image, c) in zip(axes[0], examples, strict=True):
        ax.imshow(image)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{mid.split('/')[-1]}: quality {q:.2f}\nmodel DPCS {c:.1f}", fontsize=7)
    fig.suptitle("Fusion traversals: first image of each, rendered at its quality (synthetic)", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.88))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def stage_fusion(ctx: StageContext) -> dict:
    """Run the AME protocol with model, oracle and (optionally) simulated confidences."""
    from ..fusion import reproduce

    s = ctx.config.fusion
    map_path = resolve_path(s.map)
    source = ModelConfidence(open_scorer(ctx), recipe_image_size(ctx.config), keep_examples=s.maps_per_area)
    kwargs = {"seed": s.seed, "n_link_areas": s.n_link_areas, "maps_per_area": s.maps_per_area,
              "images_per_map": s.images_per_map, "engine": s.engine}
    n_img = s.n_link_areas * s.maps_per_area * s.images_per_map
    ctx.say(f"rendering and scoring up to {n_img} images ({s.n_link_areas} link areas x {s.maps_per_area} "
            f"traversals x {s.images_per_map} images), then ICP + DBSCAN for every policy")
    tables = {"model": reproduce(map_path, ctx.path("fusion", "model"), confidence_source=source, **kwargs)}
    write_jsonl(ctx.path("fusion", "traversals.jsonl"), [r.to_json() for r in source.records])
    tables["oracle_labels"] = reproduce(map_path, ctx.path("fusion", "oracle_labels"),
                                        confidence_source=source.oracle_source(), **kwargs)
    if s.reference:
        tables["simulated"] = reproduce(map_path, ctx.path("fusion", "simulated"), **kwargs)
    agreement = scorer_agreement(source.records)
    summary = {"data": tables["model"]["data"], "policies": tables["model"]["policies"],
               "mean_ame": {k: t["mean"]["ame"] for k, t in tables.items()},
               "mean_coverage": {k: t["mean"]["coverage"] for k, t in tables.items()},
               "per_area_ame": {r["link_area"]: r["ame"] for r in tables["model"]["rows"]},
               "map_confidences": {r["link_area"]: r["map_confidences"] for r in tables["model"]["rows"]},
               "agreement": agreement, "n_link_areas": tables["model"]["n_link_areas"]}
    ctx.path("fusion", "compare.json").write_text(json.dumps(summary, indent=2) + "\n")
    ctx.path("fusion", "compare.md").write_text(compare_markdown(tables, agreement))
    if source.examples:
        plot_traversal_examples(source.examples, ctx.path("fusion", "traversal_examples.png"))
    m = summary["mean_ame"]["model"]
    ctx.say("mean AME with model confidences (m): " + "  ".join(f"{p}={m[p]:.3f}" for p in summary["policies"]
                                                             if m.get(p) is not None))
    ctx.say(f"model vs oracle DPCS on the fusion images: SRCC {agreement['image_srcc_model_vs_oracle']}")
    return summary


INSIDE = {True: "yes", False: "no", None: "-"}
STUDENT_FORMS = {"student ONNX float32": "onnx", "student ONNX int8": "onnx_int8"}


def teacher_replay(ctx: StageContext):
    """The teacher's confidences of the fusion stage's traversals (``fusion/traversals.jsonl``),
    clipped to [0, 10] as the fusion stage used them."""
    import numpy as np

    from ..fusion.model_confidence import ReplayConfidence
    from ..jsonl import read_jsonl

    records = read_jsonl(ctx.path("fusion", "traversals.jsonl"))
    return ReplayConfidence({r["local_map_id"]: np.clip(r["model_dpcs"], 0.0, 10.0) for r in records},
                            name="teacher DPCS of the fusion stage")


def stage_fusion_student(ctx: StageContext) -> dict:
    """The student's rows beside the teacher's on the fusion stage's traversals (see the module)."""
    from ..distill.onnx_scorer import OnnxStudentScorer
    from ..fusion.compare_sources import compare_sources, comparison_markdown
    from ..fusion.reproduce import ReproduceConfig
    from ..scoring import ScoringConfig
    from .deploy_stage import REPORT_DIR
    from .stages import MODEL_DIR

    s, d = ctx.config.fusion, ctx.config.deploy
    out_json, out_md = ctx.path("fusion", "student_compare.json"), ctx.path("fusion", "student_compare.md")
    out_json.parent.mkdir(parents=True, exist_ok=True)
    forms = {name: ctx.path(REPORT_DIR, slug) for name, slug in STUDENT_FORMS.items()
             if (ctx.path(REPORT_DIR, slug) / "config.json").is_file()}
    if not d.enabled or not forms:
        rep = {"enabled": False}
        out_json.write_text(json.dumps(rep, indent=2) + "\n")
        out_md.write_text("No student: the deploy stage is off (`deploy.enabled=false`).\n")
        return rep
    config = ScoringConfig.for_directory(ctx.path(MODEL_DIR), batch_size=ctx.config.score.batch_size)
    size = recipe_image_size(ctx.config)
    sources = {"teacher": teacher_replay(ctx)}
    for name, path in forms.items():  # the same rendered images (seeded by traversal), scored by the student
        sources[name] = ModelConfidence(OnnxStudentScorer(path, config, threads=d.threads), size)
    n_img = s.n_link_areas * s.maps_per_area * s.images_per_map
    ctx.say(f"scoring the fusion stage's {n_img} rendered images with {len(forms)} student form(s), then ICP + DBSCAN "
            "for every policy per source")
    result = compare_sources(resolve_path(s.map), sources, seeds=(s.seed,), n_link_areas=s.n_link_areas,
                             maps_per_area=s.maps_per_area, images_per_map=s.images_per_map,
                             config=ReproduceConfig(), engine=s.engine)  # the fusion stage's settings
    words = {"teacher": "the exported model's DPCS (the fusion stage's `model` row)",
             **{n: "the deploy stage's student, same rendered images" for n in forms}}
    rep = {k: v for k, v in result.items() if k != "rows"}
    out_json.write_text(json.dumps(rep, indent=2) + "\n")
    out_md.write_text("\n".join(["# Fusion: the student's picks beside the teacher's", "",
                                  *comparison_markdown(result, words), ""]))
    for name in forms:
        v = rep["sources"][name]["versus_reference"]
        ctx.say(f"{name}: seq1 pick equal in {v['seq1']['pick_equal']:.0%} of link areas, seq3 overlap "
                f"{v['seq3']['pick_overlap']:.0%}; AME inside the teacher's interval: "
                + ", ".join(f"{p} {INSIDE[x['ame_inside_reference_interval']]}" for p, x in v.items()))
    return rep
