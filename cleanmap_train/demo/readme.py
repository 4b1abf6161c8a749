"""The demo run's ``README.md`` and ``summary.json``: every table and figure, what each number
means and what data it came from (synthetic, real fixtures; never the paper's).

Built from the summaries the stages return (recorded in ``.stages/*.json``, so a second run that
skips every stage writes the same README).
"""

from __future__ import annotations

import json
import os
import platform
import time

from .runner import StageContext, read_marker

#: The goal of issue 8 for the tiny scorer: DPCS SRCC against the oracle confidence.
SRCC_GOAL = 0.8


def _f(v, d: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_f(x, d) for x in v) + "]"
    return f"{v:.{d}f}" if isinstance(v, float) else str(v)


def _raw_c_l_lines(a: dict, score: dict | None) -> list[str]:
    raw = a.get("raw_c_l")
    if not raw:
        return []
    srcc = _f(raw["srcc"]) if raw.get("srcc") is not None else f"undefined ({raw.get('srcc_undefined')})"
    rng = (score or {}).get("raw_c_l", {}).get("c_l_range")
    lines = ["With the paper's literal C_L = sigmoid(logit of \"clear\") (`scores/heldout_raw_c_l.jsonl`, "
             "`alignment/raw_c_l.json`) the same model gives "
             + (f"C_L between {rng[0]:.4f} and {rng[1]:.4f}, " if rng else "")
             + f"mean DPCS {_f(raw['mean_model_dpcs'], 2)}, DPCS SRCC against the oracle DPCS {srcc}, MAE "
             f"{_f(raw['mae'])}. A raw logit has no fixed zero: this random-init LLM puts it far above 0 on every "
             "image, so C_L ~ 1, S_L = 10 and VACW zeroes every factor. The demo therefore reads C_L as the "
             "log-odds of \"clear\" against \"unclear\" (ours; `score.lane_clarity_logit`).", ""]
    return lines


def _alignment_section(a: dict, score: dict | None = None, export: dict | None = None) -> list[str]:
    g, p, o = a["gcs"], a["dpcs"], a["oracle_dpcs"]
    rows = (("mean model score", "mean_pred"), ("mean oracle confidence", "mean_human"),
            ("mean_ratio_accuracy (the paper's 'accuracy')", "mean_ratio_accuracy"), ("MAE", "mae"),
            ("RMSE", "rmse"), ("SRCC", "srcc"), ("SRCC 95% bootstrap interval", "srcc_ci"), ("PLCC", "plcc"),
            ("within_1", "within_1"), ("quadratic kappa", "kappa"))
    met = p["srcc"] is not None and p["srcc"] >= SRCC_GOAL
    lines = ["## 4. Alignment on the held-out set (SPEC section 7)", "",
             f"**Data:** {a['data']}", "",
             f"The 'human' side is the **oracle**: the synthetic generator's own labels of each held-out image, "
             f"turned into a confidence with the paper's GCS formula over the trained factors "
             f"(`{a['factor_set']}`), as the paper's human evaluators did with their ratings. No human rated "
             "these images.", "",
             "| metric | model GCS | model DPCS |", "|---|---|---|"]
    lines += [f"| {label} | {_f(g[k])} | {_f(p[k])} |" for label, k in rows]
    lines += [f"| n images | {a['n']} | {a['n']} |", "",
              f"Model DPCS against the oracle **DPCS** (same factors, same formula): SRCC {_f(o['srcc'])}, "
              f"PLCC {_f(o['plcc'])}, MAE {_f(o['mae'])} over {o['n']} images (`alignment/oracle_dpcs.json`).", "",
              f"Goal of the tiny scorer: DPCS SRCC >= {SRCC_GOAL} against the oracle. This run: "
              f"{_f(p['srcc'])} against the oracle GCS, {_f(o['srcc'])} against the oracle DPCS: "
              f"**{'met' if met else 'not met'}**.", "",
              *([f"Scoring settings (`model/scoring_config.json`): C_L from the `{export['lane_clarity_logit']}` logit, "
                 f"S_L route `{export['visibility_route']}`, DPCS/GCS variant `{export['variant']}`.", ""]
                if export and "lane_clarity_logit" in export else []),
              *_raw_c_l_lines(a, score),
              "SRCC is the Spearman rank correlation over images (1 = same order); MAE the mean absolute "
              "difference in confidence points (0-10); within_1 the share of images within 1 point. "
              "mean_ratio_accuracy is mean(model) / mean(oracle), the paper's 'accuracy': it compares "
              "averages only and says nothing per image.", ""]
    if a.get("per_factor"):
        lines += ["Per factor (model's final score vs the label):", "",
                  "| factor | MAE | SRCC |", "|---|---|---|"]
        lines += [f"| {k} | {_f(v['mae'])} | {_f(v['srcc'])} |" for k, v in a["per_factor"].items()]
        lines.append("")
    lines += ["Report: [alignment/report.md](alignment/report.md) ([json](alignment/report.json), "
              "[per image](alignment/per_image.csv)).", "",
              "![histograms](alignment/histograms.png)", "", "![scatter](alignment/scatter.png)", ""]
    if "factor_errors" in a.get("files", {}):
        lines += ["![factor errors](alignment/factor_errors.png)", ""]
    return lines


def _real_section(r: dict) -> list[str]:
    c = r["comparison"]
    verdict = "higher" if c["original_higher_mean_visibility"] else "NOT higher"
    lines = ["## 5. Real photos (SPEC section 4 on data nobody here made)", "",
             f"**Data:** {r['n_photos']} real road photos from `fixtures/real_images` (public, with licences; "
             "data_cards/real_fixtures.md; not the paper's data) and "
             f"{r['n_degraded']} heavily degraded copies of the {r['n_highway']} highway photos made with the data "
             "package's operators. The scorer was trained on synthetic images only.", "",
             "| images | n | mean visibility S_L | mean DPCS |", "|---|---|---|---|"]
    for g, v in r["folders"].items():
        lines.append(f"| {g} (as they are) | {v['n']} | {_f(v['mean_visibility'], 2)} | {_f(v['mean_dpcs'], 2)} |")
    lines.append(f"| highway photos (as they are) | {c['n_photos']} | {_f(c['original']['mean_visibility'], 2)} | "
                 f"{_f(c['original']['mean_dpcs'], 2)} |")
    for name, v in c["degraded"].items():
        lines.append(f"| highway photos, {name} | {v['n']} | {_f(v['mean_visibility'], 2)} | "
                     f"{_f(v['mean_dpcs'], 2)} |")
    lines += ["", f"The highway photos' mean visibility is **{verdict}** than that of their degraded copies "
              f"({_f(c['original']['mean_visibility'], 2)} vs {_f(c['all_degraded']['mean_visibility'], 2)}); the "
              f"original scores higher in {c['pairs_visibility_original_higher']} of {c['n_pairs']} pairs "
              f"({c['pairs_visibility_tied']} tied).", "",
              "Report: [real_photos/report.md](real_photos/report.md); scores: `scores/real.jsonl`, "
              "`scores/real_degraded.jsonl`.", "", "![real photos](real_photos/examples.png)", ""]
    return lines


def _fusion_section(fu: dict) -> list[str]:
    pols = fu["policies"]
    a = fu["agreement"]
    lines = ["## 6. Map fusion with the model's confidences (SPEC section 8)", "",
             f"**Data:** {fu['data']}. Each traversal's images were rendered by the synthetic generator at "
             "that traversal's image-quality levels and scored by the trained model; a local map's confidence "
             "is the mean of its images' DPCS.", "",
             "Mean Average Mapping Error over the link areas (m, lower is better):", "",
             "| confidence source | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
    for name, vals in fu["mean_ame"].items():
        lines.append(f"| {name} | " + " | ".join(_f(vals.get(p)) for p in pols) + " |")
    from ..paper_reference import FUSION_AME_MEAN

    lines.append("| paper (their data, not ours) | " + " | ".join(_f(FUSION_AME_MEAN.get(p), 2) for p in pols) + " |")
    lines += ["", "Rows: `model` = the trained scorer; `oracle_labels` = the rendered images' label DPCS (a "
              "perfect scorer of the generator); `simulated` = the simulator's idealised default. Same "
              "traversals and geometry in every row. Policies: baseline fuses all local maps, seqK the K most "
              "confident, band the top maps within 10% of the best, threshold the images with confidence >= 7.",
              "", "Per link area with the model's confidences (m):", "",
              "| link area | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
    for area, vals in fu["per_area_ame"].items():
        lines.append(f"| {area} | " + " | ".join(_f(vals.get(p)) for p in pols) + " |")
    lines += ["", f"The model scored {a['n_images']} images ({a['clipped']} DPCS values clipped to [0, 10]); "
              f"Spearman: model vs oracle DPCS per image {_f(a['image_srcc_model_vs_oracle'])}, model vs image "
              f"quality {_f(a['image_srcc_model_vs_quality'])}, local-map confidence vs traversal quality "
              f"{_f(a['map_srcc_model_vs_quality'])}.", "",
              "Tables: [fusion/compare.md](fusion/compare.md), [fusion/model/table.md](fusion/model/table.md), "
              "[fusion/oracle_labels/table.md](fusion/oracle_labels/table.md)"
              + (", [fusion/simulated/table.md](fusion/simulated/table.md)" if "simulated" in fu["mean_ame"] else "")
              + "; per traversal: `fusion/traversals.jsonl`.", "",
              "![AME](fusion/model/ame.png)", "", "![link area](fusion/model/link_area.png)", "",
              "![traversals](fusion/traversal_examples.png)", ""]
    return lines


def demo_readme(ctx: StageContext, command: str, stage_names: list[str]) -> str:
    res = ctx.results
    cfg = ctx.config
    markers = {n: read_marker(ctx.out, n) or {} for n in stage_names}
    wall = sum(m.get("seconds") or 0.0 for m in markers.values())
    cpu = sum(m.get("cpu_seconds") or 0.0 for m in markers.values())
    times = ", ".join(f"{n} {m['seconds']:.0f} / {m.get('cpu_seconds', 0.0):.0f}" for n, m in markers.items()
                      if m.get("seconds") is not None)
    lines = ["# CleanMAP demo run", "",
             f"Made by `{command}` ({time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} CPU cores, "
             f"{platform.machine()}, no GPU needed). Stage times, wall-clock / CPU seconds: {times}; in all "
             f"{wall:.0f} s wall-clock, {cpu:.0f} s CPU (on a shared machine the wall-clock time grows with the "
             "other load; the CPU time is the work done).", "",
             "**What data this is.** Training and held-out images are synthetic (procedural roads with "
             "degradation operators, `cleanmap_train.data.synth`); the real photos are the repository's public "
             "fixtures; the fusion runs on real Lanelet2 lane geometry (Karlsruhe) with simulated local maps. "
             "The model is the tiny CPU scorer trained from random weights in this run. **None of these numbers "
             "is the paper's**; where the paper's are shown they are labelled so.", "",
             "## 1. Confidence math on the paper's Table 1 (SPEC section 5)", "",
             "The paper's printed factor scores through our GCS/DPCS: [table1.md](table1.md).", ""]
    if "data" in res:
        d = res["data"]
        lines += ["## 2. Synthetic data (SPEC sections 2, 6)", "",
                  f"Training set {d['train']['n']} images (seed {d['train']['seed']}), held-out set "
                  f"{d['heldout']['n']} images (seed {d['heldout']['seed']}), {d['image_size']} px. Mean label DPCS: "
                  f"train {_f(d['train']['label_dpcs_mean'], 2)}, held-out {_f(d['heldout']['label_dpcs_mean'], 2)}. "
                  "Label histograms: [data/labels.md](data/labels.md).", ""]
    if "train" in res:
        t = res["train"]
        ev = ", ".join(f"{k} {_f(v)}" for k, v in t.get("eval", {}).items())
        lines += ["## 3. Training and export (SPEC section 6)", "",
                  f"Recipe `{cfg.train.recipe}`" + (f" with overrides `{' '.join(cfg.train.overrides)}`"
                                                     if cfg.train.overrides else "")
                  + f" (architecture `{t['architecture']}`): {t['steps']} optimizer steps over "
                  f"{t['train_examples']} (image, task) examples in {_f(t['seconds'], 0)} s; last training loss "
                  f"{_f(t['last_loss'])}. Held-out monitor at the end (10% of the training set, by the training "
                  f"loop): {ev or '-'}.", "",
                  "Files: `train/recipe.yaml`, `train/metrics.jsonl`, `train/train_summary.json`, `train/final/`."]
        if "export" in res:
            e = res["export"]
            lines.append(f"Exported to `model/` (self-contained; factor set `{e['factors_set']}`; parity with the "
                         f"checkpoint on a probe batch: max |delta p| = {e['max_abs_delta_p']:.1e}).")
        lines.append("")
    if "alignment" in res:
        lines += _alignment_section(res["alignment"], res.get("score"), res.get("export"))
    if "real_photos" in res:
        lines += _real_section(res["real_photos"])
    if "fusion" in res:
        lines += _fusion_section(res["fusion"])
    lines += ["## Reproduce", "", f"`{command}` (a second run reuses every finished stage; `--force` redoes them). "
              "Settings: `demo_config.yaml` in this folder.", ""]
    return "\n".join(lines)


def summary_json(ctx: StageContext, command: str) -> dict:
    """The headline figures of the run (what the project README quotes)."""
    res = ctx.results
    out = {"command": command, "data": "synthetic images, real fixture photos, real Lanelet2 geometry with simulated "
                                       "local maps; not the paper's data"}
    if "alignment" in res:
        a = res["alignment"]
        out["alignment"] = {s: {k: a[s][k] for k in ("srcc", "mae", "mean_pred", "mean_human")} for s in ("gcs", "dpcs")}
        out["alignment"]["oracle_dpcs"] = a["oracle_dpcs"]
        out["alignment"]["srcc_goal_met"] = bool(a["dpcs"]["srcc"] is not None and a["dpcs"]["srcc"] >= SRCC_GOAL)
    if "real_photos" in res:
        c = res["real_photos"]["comparison"]
        out["real_photos"] = {"original_mean_visibility": c["original"]["mean_visibility"],
                              "degraded_mean_visibility": c["all_degraded"]["mean_visibility"],
                              "original_higher": c["original_higher_mean_visibility"]}
    if "fusion" in res:
        out["fusion"] = {"mean_ame": res["fusion"]["mean_ame"], "agreement": res["fusion"]["agreement"]}
    if "train" in res:
        out["train"] = {k: res["train"][k] for k in ("steps", "seconds", "last_loss")}
    return out


def stage_readme(ctx: StageContext, command: str, stage_names: list[str]) -> dict:
    from ..config import save_yaml

    save_yaml(ctx.config, ctx.path("demo_config.yaml"))
    ctx.path("README.md").write_text(demo_readme(ctx, command, stage_names))
    summary = summary_json(ctx, command)
    ctx.path("summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    ctx.say(f"wrote {ctx.path('README.md')} and {ctx.path('summary.json')}")
    return {}
