"""The demo README's fusion sections: the policies' AME with the model's confidences, and the maps
the deployed student picks beside the teacher's (docs/method.md, "Fusion policies", "AME")."""

from __future__ import annotations

from .readme_format import num, pct


def fusion_section(fu: dict) -> list[str]:
    pols = fu["policies"]
    a = fu["agreement"]
    lines = ["## 6. Map fusion with the model's confidences (docs/method.md, \"Fusion policies\", \"AME\")", "",
             f"**Data:** {fu['data']}. Each traversal's images were rendered by the synthetic generator at "
             "that traversal's image-quality levels and scored by the trained model; a local map's confidence "
             "is the mean of its images' DPCS.", "",
             "Mean Average Mapping Error over the link areas (m, lower is better):", "",
             "| confidence source | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
    for name, vals in fu["mean_ame"].items():
        lines.append(f"| {name} | " + " | ".join(num(vals.get(p)) for p in pols) + " |")
    from ..paper_reference import FUSION_AME_MEAN

    lines.append("| paper (their data, not ours) | " + " | ".join(num(FUSION_AME_MEAN.get(p), 2) for p in pols) + " |")
    lines += ["", "Rows: `model` = the trained scorer; `oracle_labels` = the rendered images' label DPCS (a "
              "perfect scorer of the generator); `simulated` = the simulator's idealised default. Same "
              "traversals and geometry in every row. Policies: baseline fuses all local maps, seqK the K most "
              "confident, band the top maps within 10% of the best, threshold the images with confidence >= 7.",
              "", "Per link area with the model's confidences (m):", "",
              "| link area | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
    for area, vals in fu["per_area_ame"].items():
        lines.append(f"| {area} | " + " | ".join(num(vals.get(p)) for p in pols) + " |")
    lines += ["", f"The model scored {a['n_images']} images ({a['clipped']} DPCS values clipped to [0, 10]); "
              f"Spearman: model vs oracle DPCS per image {num(a['image_srcc_model_vs_oracle'])}, model vs image "
              f"quality {num(a['image_srcc_model_vs_quality'])}, local-map confidence vs traversal quality "
              f"{num(a['map_srcc_model_vs_quality'])}.", "",
              "Tables: [fusion/compare.md](fusion/compare.md), [fusion/model/table.md](fusion/model/table.md), "
              "[fusion/oracle_labels/table.md](fusion/oracle_labels/table.md)"
              + (", [fusion/simulated/table.md](fusion/simulated/table.md)" if "simulated" in fu["mean_ame"] else "")
              + "; per traversal: `fusion/traversals.jsonl`.", "",
              "![AME](fusion/model/ame.png)", "", "![link area](fusion/model/link_area.png)", "",
              "![traversals](fusion/traversal_examples.png)", ""]
    return lines


def fusion_student_lines(rep: dict) -> list[str]:
    """The student's local-map picks beside the teacher's (``fusion/student_compare.json``)."""
    lines = ["### The maps the student picks", "",
             "The deploy stage's ONNX student scores the fusion stage's rendered images; the same policies pick "
             "local maps from its DPCS ([fusion/student_compare.md](fusion/student_compare.md)):", "",
             "| student form | seq1 pick equal to the teacher's | seq3 picks overlap | AME inside the teacher's "
             "bootstrap interval, every policy that has one |", "|---|---|---|---|"]
    for name, src in rep.get("sources", {}).items():
        v = src.get("versus_reference")
        if not v:
            continue
        inside = all(x.get("ame_inside_reference_interval") is not False for x in v.values())  # None: no interval
        lines.append(f"| {name} | {pct(v['seq1']['pick_equal'])} | {pct(v['seq3']['pick_overlap'])} | "
                     f"{'yes' if inside else 'no'} |")
    return lines + [""]
