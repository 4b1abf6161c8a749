"""The demo run's ``README.md`` and ``summary.json``: every table and figure, what each number
means and what data it came from (synthetic, real fixtures; never the paper's).

Built from the summaries the stages return (recorded in ``.stages/*.json``, so a second run that
skips every stage writes the same README). Method references are to ``docs/method.md`` by its
section headings (``docs/method.md, "Evaluation"``).
"""

from __future__ import annotations

import json
import math
import os
import platform
import time

from .readme_format import at_least, interval, met, num
from .readme_fusion import fusion_section, fusion_student_lines
from .readme_real import culane_section, real_section
from .runner import StageContext, read_marker

#: Targets of the tiny CPU scorer on the synthetic held-out set (the project's, not the paper's):
#: every factor's E[S] ranks the labels with SRCC >= FACTOR_SRCC_TARGET and has an MAE below
#: that of always answering the median label; S_L (of the scoring C_L route) ranks the
#: visibility labels with SRCC >= S_L_SRCC_TARGET; the model's DPCS against the label DPCS has
#: SRCC >= DPCS_SRCC_TARGET and MAE <= DPCS_MAE_TARGET.
FACTOR_SRCC_TARGET = 0.85
S_L_SRCC_TARGET = 0.9
DPCS_SRCC_TARGET = 0.9
DPCS_MAE_TARGET = 1.0

#: What each C_L route of the factor table is (docs/method.md, "Lane clarity C_L and S_L").
C_L_ROUTES = {"raw": "raw, the paper's: C_L = sigmoid(logit of \"clear\")",
              "log_odds": "log_odds, ours: C_L = sigmoid(logit \"clear\" - logit \"unclear\")"}


def _s_l(c_l: float) -> int:
    """S_L = round(10 C_L), halves up (docs/method.md, "Lane clarity C_L and S_L")."""
    return int(math.floor(10.0 * c_l + 0.5))


# ----------------------------------------------------------------------------- header, data, training
def _data_sentence(res: dict) -> str:
    """The "what data this is" paragraph, true for whether real training photos entered training."""
    n_real = res.get("data", {}).get("train", {}).get("n_real")
    train = ("Training images are synthetic (procedural roads with degradation operators, "
             "`cleanmap_train.data.synth`) plus degraded copies of the real *training* photos of the repository's "
             "public fixtures (the training side of `fixtures/real_images/split.json`)" if n_real else
             "Training images are synthetic only (procedural roads with degradation operators, "
             "`cleanmap_train.data.synth`)")
    return (f"**What data this is.** {train}; the held-out images of the alignment report are synthetic, from "
            "another seed; the real-photo report uses only the held-out side of the fixed split of "
            "`fixtures/real_images/split.json`, photos no training run saw; the fusion runs on real Lanelet2 lane geometry (Karlsruhe) with simulated local maps. The "
            "model is the tiny CPU scorer trained in this run (its tower, when the recipe's architecture names an "
            "installed package, starts from that package's ImageNet weights and stays frozen; its tiny LLM starts "
            "random). **None of these numbers is "
            "the paper's**; where the paper's are shown they are labelled so.")


def _header_lines(ctx: StageContext, command: str, stage_names: list[str]) -> list[str]:
    markers = {n: read_marker(ctx.out, n) or {} for n in stage_names}
    wall = sum(m.get("seconds") or 0.0 for m in markers.values())
    cpu = sum(m.get("cpu_seconds") or 0.0 for m in markers.values())
    times = ", ".join(f"{n} {m['seconds']:.0f} / {m.get('cpu_seconds', 0.0):.0f}" for n, m in markers.items()
                      if m.get("seconds") is not None)
    return ["# CleanMAP demo run", "",
            f"Made by `{command}` ({time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} CPU cores, "
            f"{platform.machine()}, no GPU needed). Stage times, wall-clock / CPU seconds: {times}; in all "
            f"{wall:.0f} s wall-clock, {cpu:.0f} s CPU (on a shared machine the wall-clock time grows with the "
            "other load; the CPU time is the work done).", "",
            _data_sentence(ctx.results), "",
            "Method references are to `docs/method.md` of the repository, by section heading.", "",
            "## 1. Confidence math on the paper's Table 1 (docs/method.md, \"GCS and DPCS\")", "",
            "The paper's printed factor scores through our GCS/DPCS: [table1.md](table1.md).", ""]


def _data_section(d: dict, real_mix: str) -> list[str]:
    tr, ho = d["train"], d["heldout"]
    n_real = tr.get("n_real")
    real = (f" plus {n_real} degraded copies of the real training photos (the training side of "
            f"`fixtures/real_images/split.json`, degraded with the data package's operators, mix `{real_mix}`; "
            "their own lane wear and vehicles are not annotated, so their `occlusion` and `degradation` labels "
            "are null and those prompts learn from the synthetic images only)" if n_real else "")
    n_culane = tr.get("n_culane")
    if n_culane:
        real += (f" plus {n_culane} real CULane frames of the training clip (`fixtures/real_images/culane_clips/`, "
                 "their lanes from CULane's own `.lines.txt`; visibility, wear and vehicles null)")
    total = tr["n"] + (n_real or 0) + (n_culane or 0)
    return ["## 2. Data (docs/method.md, \"Synthetic data\")", "",
            f"**Training set** ({total} images): {tr['n']} synthetic images of the `{d['mix']}` mix "
            f"(seed {tr['seed']}{'; every factor spread over 0..10' if d['mix'] == 'balanced' else ''}){real}. "
            f"**Held-out set**: {ho['n']} synthetic images of the same mix with seed {ho['seed']}; no held-out "
            f"image is a training image. All at {d['image_size']} px. Mean label DPCS: training set "
            f"{num(tr['label_dpcs_mean'], 2)}, held-out set {num(ho['label_dpcs_mean'], 2)}. Label histograms: "
            "[data/labels.md](data/labels.md).", ""]


def _pretrain_line(p: dict | None) -> str:
    if not p:
        return "The recipe has no first stage (`pretrain.steps: 0`): one stage only."
    loaded = " (loaded from an earlier start of this run; the time is that start's)" if p.get("loaded") else ""
    what = ("the tower's cached tokens through token merge and projector (the pretrained tower frozen)"
            if p.get("from_feature_cache") else "tower, token merge and projector")
    return (f"1. **First stage** (ours: the paper starts from a pretrained MLLM; "
            f"`train/pretrain/summary.json`): {p['steps']} optimizer steps of {p['batch_size']} training images "
            f"through {what}, one linear read-out per factor trained with cross-entropy "
            f"against the labels; loss {num(p['first_loss'])} at step {p['first_step']} -> {num(p['last_loss'])} at "
            f"step {p['steps']}, in {num(p['train_seconds'], 0)} s{loaded}.")


def _finetune_line(t: dict) -> str:
    secs = t.get("finetune_seconds")
    return (f"{'2' if t.get('pretrain') else '1'}. **Prompt fine-tuning** (the paper's objective: cross-entropy on "
            f"the answers of the prompts, docs/method.md \"Training recipe of the paper\"): {t['steps']} optimizer "
            f"steps over {t['train_examples']} (image, task) examples"
            + (f", {num(secs, 0)} s of training steps" if secs is not None else "")
            + f"; last training loss {num(t['last_loss'])}.")


def _monitor_lines(ev: dict, monitor: dict | None) -> list[str]:
    """The training loop's held-out monitor: one row per prompt / S_L route, then the scalars."""
    names = [k.split("/", 1)[1] for k in ev if k.startswith("eval_mae/")]
    if not names:
        return []
    where = (f" ({ev.get('eval_images', '-')} images the loop holds out of the training directory, "
             f"`data.eval_fraction` {monitor['eval_fraction']}, at most `data.eval_max_rows` "
             f"{monitor['eval_max_rows']}; not the held-out set of section 4)" if monitor else "")
    lines = [f"Held-out monitor at the end of training{where}; E[S] of each prompt against its label, and for "
             "`s_l_<route>` S_L of that C_L route (its MAE is that of 10 C_L):", "",
             "| prompt | SRCC | MAE | MAE of the median answer |", "|---|---|---|---|"]
    lines += [f"| {n} | {num(ev.get(f'eval_srcc/{n}'))} | {num(ev.get(f'eval_mae/{n}'))} | "
              f"{num(ev.get(f'eval_mae_median/{n}'))} |" for n in names]
    rest = ", ".join(f"{k} {num(v)}" for k, v in ev.items() if "/" not in k)
    return lines + ["", f"Also: {rest}." if rest else "", ""]


def _train_section(t: dict, cfg, export: dict | None) -> list[str]:
    over = f" with overrides `{' '.join(cfg.train.overrides)}`" if cfg.train.overrides else ""
    lines = ["## 3. Training and export (docs/method.md, \"Training on a CPU\")", "",
             f"Recipe `{cfg.train.recipe}`{over} (architecture `{t['architecture']}`), on the training set of "
             f"section 2. The `train` stage took {num(t['seconds'], 0)} s in all (both stages, image decoding, the "
             "held-out monitor, checkpoints).", "",
             _pretrain_line(t.get("pretrain")), _finetune_line(t), "",
             *_monitor_lines(t.get("eval", {}), t.get("monitor")),
             "Files: `train/recipe.yaml`, `train/pretrain/`, `train/metrics.jsonl`, `train/train_summary.json`, "
             "`train/final/`."]
    if export:
        lines.append(f"Exported to `model/` (self-contained; factor set `{export['factors_set']}`; parity with the "
                     f"checkpoint on a probe batch: max |delta p| = {export['max_abs_delta_p']:.1e}).")
    return lines + [""]


# ----------------------------------------------------------------------------- alignment
def scorer_targets(table: dict, route: str) -> list[dict]:
    """The CPU scorer's targets checked on the factor table: ``[{key, target, value, met}]``."""
    out = []
    for k, e in table["factors"].items():
        out.append({"key": f"factor/{k}", "target": f"{k}: SRCC >= {FACTOR_SRCC_TARGET}, MAE below the median "
                                                    "answer's",
                    "value": f"SRCC {num(e['srcc'])}, MAE {num(e['mae'], 2)} vs {num(e['mae_median'], 2)}",
                    "met": at_least(e["srcc"], FACTOR_SRCC_TARGET) and e["mae"] < e["mae_median"]})
    s = table.get("s_l", {}).get(route)
    out.append({"key": "s_l", "target": f"S_L ({route} C_L) vs the visibility label: SRCC >= {S_L_SRCC_TARGET}",
                "value": f"SRCC {num(s['srcc']) if s else '-'}", "met": bool(s) and at_least(s["srcc"], S_L_SRCC_TARGET)})
    p = table.get("dpcs")
    out.append({"key": "dpcs", "target": f"DPCS vs the label DPCS: SRCC >= {DPCS_SRCC_TARGET}, MAE <= {DPCS_MAE_TARGET}",
                "value": f"SRCC {num(p['srcc'])}, MAE {num(p['mae'], 2)}" if p else "-",
                "met": bool(p) and at_least(p["srcc"], DPCS_SRCC_TARGET) and p["mae"] <= DPCS_MAE_TARGET})
    return out


def _targets_lines(table: dict, route: str) -> list[str]:
    rows = scorer_targets(table, route)
    lines = ["Targets of the tiny CPU scorer on this synthetic held-out set (the project's targets, not the "
             f"paper's): **{sum(r['met'] for r in rows)} of {len(rows)} met**.", "",
             "| target | this run | |", "|---|---|---|"]
    return lines + [f"| {r['target']} | {r['value']} | {met(r['met'])} |" for r in rows] + [""]


def _factor_rows(table: dict) -> list[str]:
    probe = any("probe" in e for e in table["factors"].values())
    lines = ["| factor | n | SRCC [95% CI] | MAE of E[S] | MAE of the median answer | learned |"
             + (" linear probe SRCC | at or above the probe |" if probe else ""),
             "|---|---|---|---|---|---|" + ("---|---|" if probe else "")]
    for k, e in table["factors"].items():
        p = e.get("probe")
        tail = (f" {num(p['srcc'])} | {met(e.get('at_or_above_probe'))} |" if p else " - | - |") if probe else ""
        lines.append(f"| {k} | {e['n']} | {num(e['srcc'])}{interval(e['srcc_ci'])} | {num(e['mae'], 2)} | "
                     f"{num(e['mae_median'], 2)} | {'yes' if e['mae'] < e['mae_median'] else 'no'} |" + tail)
    return lines


def _s_l_rows(table: dict, route: str, s_l_from_c_l: bool = True) -> list[str]:
    mark = " (scores the DPCS)" if s_l_from_c_l else " (the scorer's C_L; its S_L comes from the visibility prompt)"
    lines = ["| C_L route | n | SRCC [95% CI] | MAE of S_L | MAE of the median answer | C_L range |",
             "|---|---|---|---|---|---|"]
    for r, e in table.get("s_l", {}).items():
        name = C_L_ROUTES.get(r, r) + (mark if r == route else "")
        lines.append(f"| {name} | {e['n']} | {num(e['srcc'])}{interval(e['srcc_ci'])} | {num(e['mae'], 2)} | "
                     f"{num(e['mae_median'], 2)} | {num(e['c_l_range'], 4)} |")
    return lines


def _factor_table_lines(table: dict, route: str, s_l_from_c_l: bool = True) -> list[str]:
    p = table.get("dpcs")
    dpcs = ([f"Model DPCS against the label DPCS (the generator's labels through the paper's formula, same "
             f"factors; `alignment/oracle_dpcs.json`): SRCC {num(p['srcc'])}{interval(p['srcc_ci'])}, MAE "
             f"{num(p['mae'], 2)} (always answering the median label DPCS: {num(p['mae_median'], 2)}), mean "
             f"{num(p['mean_pred'], 2)} vs {num(p['mean_label'], 2)} over {p['n']} images.", ""] if p else [])
    return ["### What the scorer learned, factor by factor (docs/method.md, \"Evaluation\", \"Per-factor learning\")",
            "", f"On the {table['n_images']} held-out images ([alignment/factor_table.md](alignment/factor_table.md)). "
            "E[S] is the expected answer of a factor's prompt (before VACW) against its label; a factor is "
            "*learned* when its MAE is below that of always answering the median label, which a model that "
            "ignores the image reaches. The linear probe is a ridge regression on the training images' pooled "
            "tower features (`train/final/linear_probe.safetensors`): what the frozen tower alone makes readable, "
            "the bar the prompts and the LLM should reach.", "", *_factor_rows(table), "",
            "S_L = round(10 C_L) against the visibility label, per C_L route (docs/method.md, \"Lane clarity C_L "
            "and S_L\"):", "", *_s_l_rows(table, route, s_l_from_c_l), "", *dpcs, *_targets_lines(table, route)]


def _raw_c_l_lines(a: dict, score: dict | None) -> list[str]:
    """The same model with the paper's raw-logit C_L, in words that follow the measured C_L range."""
    raw = a.get("raw_c_l")
    if not raw:
        return []
    srcc = num(raw["srcc"]) if raw.get("srcc") is not None else f"undefined ({raw.get('srcc_undefined')})"
    rng = (a.get("factor_table", {}).get("s_l", {}).get("raw", {}).get("c_l_range")
           or (score or {}).get("raw_c_l", {}).get("c_l_range"))
    spread = ""
    if rng:
        lo, hi = _s_l(rng[0]), _s_l(rng[1])
        s_l = f"every image gets S_L = {lo}" if lo == hi else f"S_L runs from {lo} to {hi}"
        spread = (f"C_L between {rng[0]:.4f} and {rng[1]:.4f}, so {s_l} and the VACW weight 1 - C_L lies between "
                  f"{1 - rng[1]:.4f} and {1 - rng[0]:.4f}; ")
    return ["With the paper's C_L = sigmoid(logit of \"clear\") (`scores/heldout_raw_c_l.jsonl`, "
            f"`alignment/raw_c_l.json`) the same model gives {spread}mean DPCS {num(raw['mean_model_dpcs'], 2)}, DPCS "
            f"SRCC against the label DPCS {srcc}, MAE {num(raw['mae'])}. A raw logit has no fixed zero (training "
            "on the answers fixes only differences between logits), so the level of this reading is arbitrary "
            "(docs/method.md, \"Lane clarity C_L and S_L\"); the demo reads C_L as the log-odds of "
            "\"clear\" against \"unclear\" (ours; `score.lane_clarity_logit`).", ""]


def _alignment_section(a: dict, route: str, score: dict | None = None, export: dict | None = None) -> list[str]:
    g, p = a["gcs"], a["dpcs"]
    rows = (("mean model score", "mean_pred"), ("mean oracle confidence", "mean_human"),
            ("mean_ratio_accuracy (the paper's 'accuracy')", "mean_ratio_accuracy"), ("MAE", "mae"),
            ("RMSE", "rmse"), ("SRCC", "srcc"), ("SRCC 95% bootstrap interval", "srcc_ci"), ("PLCC", "plcc"),
            ("within_1", "within_1"), ("quadratic kappa", "kappa"))
    lines = ["## 4. Alignment on the held-out set (docs/method.md, \"Evaluation\", \"Human alignment\")", "",
             f"**Data:** {a['data']}", "",
             f"The 'human' side is the **oracle**: the synthetic generator's own labels of each held-out image, "
             f"turned into a confidence with the paper's GCS formula over the trained factors "
             f"(`{a['factor_set']}`), as the paper's human evaluators did with their ratings. No human rated "
             "these images.", "",
             "| metric | model GCS | model DPCS |", "|---|---|---|"]
    lines += [f"| {label} | {num(g[k])} | {num(p[k])} |" for label, k in rows]
    lines += [f"| n images | {a['n']} | {a['n']} |", "",
              "SRCC is the Spearman rank correlation over images (1 = same order); MAE the mean absolute "
              "difference in confidence points (0-10); within_1 the share of images within 1 point. "
              "mean_ratio_accuracy is mean(model) / mean(oracle), the paper's 'accuracy': it compares "
              "averages only and says nothing per image.", ""]
    if export and "lane_clarity_logit" in export:
        lines += [f"Scoring settings (`model/scoring_config.json`): C_L from the `{export['lane_clarity_logit']}` "
                  f"logit, S_L route `{export['visibility_route']}`, DPCS/GCS variant `{export['variant']}`.", ""]
    if a.get("factor_table"):
        from_c_l = (export or {}).get("visibility_route", "c_l") == "c_l"
        lines += _factor_table_lines(a["factor_table"], route, from_c_l)
    lines += _raw_c_l_lines(a, score)
    lines += ["Report: [alignment/report.md](alignment/report.md) ([json](alignment/report.json), "
              "[per image](alignment/per_image.csv)).", "",
              "![histograms](alignment/histograms.png)", "", "![scatter](alignment/scatter.png)", ""]
    if "factor_errors" in a.get("files", {}):
        lines += ["![factor errors](alignment/factor_errors.png)", ""]
    return lines


# ----------------------------------------------------------------------------- the documents
def demo_readme(ctx: StageContext, command: str, stage_names: list[str]) -> str:
    res = ctx.results
    cfg = ctx.config
    lines = _header_lines(ctx, command, stage_names)
    if "data" in res:
        lines += _data_section(res["data"], cfg.data.real_mix)
    if "train" in res:
        lines += _train_section(res["train"], cfg, res.get("export"))
    if "alignment" in res:
        lines += _alignment_section(res["alignment"], cfg.score.lane_clarity_logit, res.get("score"),
                                    res.get("export"))
    if "real_photos" in res:
        lines += real_section(res["real_photos"], bool(res.get("data", {}).get("train", {}).get("n_real")))
    if "culane" in res:
        lines += culane_section(res["culane"])
    if "fusion" in res:
        lines += fusion_section(res["fusion"])
    if "deploy" in res:
        from .deploy_stage import deploy_markdown

        lines += ["## Deployment: a distilled student in ONNX", "", *deploy_markdown(res["deploy"]),
                  "", "Details: `deploy/report.json`.", ""]
    if "fusion_student" in res:
        lines += fusion_student_lines(res["fusion_student"])
    lines += ["## Reproduce", "", f"`{command}` (a second run reuses every finished stage; `--force` redoes them). "
              "Settings: `demo_config.yaml` in this folder.", ""]
    return "\n".join(lines)


def _alignment_summary(a: dict, route: str) -> dict:
    out = {s: {k: a[s][k] for k in ("srcc", "mae", "mean_pred", "mean_human")} for s in ("gcs", "dpcs")}
    out["oracle_dpcs"] = a["oracle_dpcs"]
    t = a.get("factor_table")
    if t:
        out["factors"] = {k: {"srcc": e["srcc"], "srcc_ci": e["srcc_ci"], "mae": e["mae"],
                              "mae_median": e["mae_median"], "learned": e["mae"] < e["mae_median"]}
                          for k, e in t["factors"].items()}
        out["s_l"] = {r: {"srcc": e["srcc"], "mae": e["mae"], "c_l_range": e["c_l_range"]} for r, e in t["s_l"].items()}
        out["dpcs_vs_label"] = t.get("dpcs") and {k: t["dpcs"][k] for k in ("srcc", "srcc_ci", "mae", "mae_median")}
        targets = scorer_targets(t, route)
        out["targets"] = {r["key"]: r["met"] for r in targets}
        out["targets_met"] = sum(r["met"] for r in targets)
        out["targets_total"] = len(targets)
    return out


def _real_summary(r: dict) -> dict:
    def shares(cell):
        return cell and {k: cell["all_pairs"][k] for k in ("share_ordered", "ordered", "tied", "n_pairs")}

    return {"target": r["target"],
            **{m: {"overall": shares(o["overall"]), "moderate": shares(o["moderate"]),
                   "target_met": r["target_met"][m]} for m, o in r["ordering"].items()}}


def summary_json(ctx: StageContext, command: str) -> dict:
    """The headline figures of the run (what the project README quotes)."""
    res = ctx.results
    real = " and degraded copies of real training photos" if res.get("data", {}).get("train", {}).get("n_real") else ""
    out = {"command": command, "data": f"training: synthetic images{real}; synthetic held-out images; held-out real "
                                       "fixture photos; real Lanelet2 geometry with simulated local maps; not the "
                                       "paper's data"}
    if "alignment" in res:
        out["alignment"] = _alignment_summary(res["alignment"], ctx.config.score.lane_clarity_logit)
    if "real_photos" in res:
        out["real_photos"] = _real_summary(res["real_photos"])
    if "fusion" in res:
        out["fusion"] = {"mean_ame": res["fusion"]["mean_ame"], "agreement": res["fusion"]["agreement"]}
    if res.get("deploy", {}).get("enabled"):
        from .deploy_stage import deploy_summary

        out["deploy"] = deploy_summary(res["deploy"])
    if "train" in res:
        t = res["train"]
        out["train"] = {k: t.get(k) for k in ("steps", "seconds", "finetune_seconds", "last_loss")}
        p = t.get("pretrain")
        out["train"]["pretrain"] = p and {k: p[k] for k in ("steps", "train_seconds", "first_loss", "last_loss")}
    return out


def stage_readme(ctx: StageContext, command: str, stage_names: list[str]) -> dict:
    from ..config import save_yaml

    save_yaml(ctx.config, ctx.path("demo_config.yaml"))
    ctx.path("README.md").write_text(demo_readme(ctx, command, stage_names))
    summary = summary_json(ctx, command)
    ctx.path("summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    ctx.say(f"wrote {ctx.path('README.md')} and {ctx.path('summary.json')}")
    return {}
