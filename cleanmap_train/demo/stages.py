"""The demo's model stages: synthetic data, training, export, scoring, alignment (docs/method.md,
"Synthetic data", "Training on a CPU", "Evaluation").

Each ``stage_*`` function takes the :class:`~.runner.StageContext`, does one job through the
library (``data.synth``, ``train``, ``scoring``, ``evaluation``), writes under the run directory
and returns a small summary that the run's README quotes. Layout of the run directory:

``data/train``, ``data/heldout`` (``save_to_disk``), ``data/labels.md``; ``train/`` (the training
run, ``train/final``); ``model/`` (the export); ``scores/heldout.jsonl``; ``alignment/``.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import datasets
import numpy as np

from ..config import ConfigError, to_dict
from ..evaluation.oracle import oracle_dpcs_agreement
from ..factors import FACTOR_KEYS, FACTOR_SETS, VISIBILITY_KEY
from ..jsonl import read_jsonl
from .config import DemoConfig, resolve_path
from .runner import StageContext
from .scorer import MODEL_DIR, open_scorer
from .table1 import table1_document, table1_rows

TRAIN_DIR, HELDOUT_DIR = "data/train", "data/heldout"
HELDOUT_SCORES = "scores/heldout.jsonl"
HELDOUT_SCORES_RAW = "scores/heldout_raw_c_l.jsonl"  # the same model with the paper's raw-logit C_L
SETTINGS_NAME = "demo_settings.json"


# ----------------------------------------------------------------------------- helpers
def load_demo_recipe(config: DemoConfig, out: Path | None = None):
    """The training recipe of the demo: the YAML + overrides, with data.path / output_dir set."""
    from ..train import load_recipe

    recipe = load_recipe(resolve_path(config.train.recipe), config.train.overrides)
    if out is not None:
        recipe.data.path = str(out / TRAIN_DIR)
        recipe.run.output_dir = str(out / "train")
    return recipe


def recipe_image_size(config: DemoConfig) -> int:
    """The image side the demo renders at: ``data.image_size`` or the recipe architecture's input."""
    if config.data.image_size is not None:
        return config.data.image_size
    from ..model import load_architecture

    recipe = load_demo_recipe(config)
    return load_architecture(recipe.model.architecture, recipe.model.overrides).vision.image_size


def trained_factor_set(config: DemoConfig) -> str | tuple[str, ...]:
    """The factors the recipe trains (its factor-prompt tasks), as a set name where one matches.

    The scorer scores exactly these prompts, and the alignment report computes the oracle
    confidence over the same factors. Raises ``ConfigError`` when ``visibility`` is not trained.
    """
    from ..train import expand_tasks

    recipe = load_demo_recipe(config)
    keys = tuple(k for k in expand_tasks(recipe.data.tasks) if k in FACTOR_KEYS)
    if VISIBILITY_KEY not in keys:
        raise ConfigError(f"{config.train.recipe}: data.tasks must include 'visibility' (S_L) for the demo to "
                          f"score DPCS; it trains {list(keys)}")
    for name, members in FACTOR_SETS.items():
        if set(members) == set(keys):
            return name
    return keys


def factor_set_json(factor_set) -> str | list[str]:
    return factor_set if isinstance(factor_set, str) else list(factor_set)


# ----------------------------------------------------------------------------- stages
def stage_table1(ctx: StageContext) -> dict:
    rows = table1_rows()
    (ctx.path("table1.md")).write_text(table1_document(rows))
    (ctx.path("table1.json")).write_text(json.dumps(rows, indent=2) + "\n")
    for r in rows:
        ctx.say(f"{r['name']:<17s} GCS {r['gcs']:.2f} DPCS {r['dpcs']:.2f} "
                f"(paper: GCS {r['paper_gcs']}, DPCS {r['paper_dpcs']})")
    return {"rows": [{k: r[k] for k in ("name", "gcs", "dpcs", "paper_gcs", "paper_dpcs")} for r in rows]}


def real_training_rows(ctx: StageContext, size: int) -> datasets.Dataset | None:
    """Degraded copies of the real *training* photos (``fixtures/real_images/split.json``).

    The photos' own lane wear and vehicles are not annotated (an undegraded photo is taken as
    free of the degradations the operators add), so their ``occlusion`` and ``degradation``
    labels are nulled: those prompts learn from synthetic images only, every other prompt
    (visibility and lane clarity above all) from both. ``data.real_paint_removed`` adds each
    photo with its paint inpainted (:func:`~cleanmap_train.data.photos.paint_removed_copies`).
    """
    from ..data.photos import degrade_photos, paint_removed_copies
    from ..data.real_split import training_photo_pairs

    d = ctx.config.data
    if d.real_per_photo == 0:
        return None
    pairs = training_photo_pairs(resolve_path(ctx.config.real.root))
    ds = degrade_photos(pairs, d.real_per_photo, d.real_seed, image_size=size, mix=d.real_mix)
    ds = ds.map(lambda row: {k: None for k in REAL_UNANNOTATED}, desc=None)
    if d.real_paint_removed:  # the counterfactual copies: the wear is known (all of it), the vehicles are not
        ds = datasets.concatenate_datasets([ds, paint_removed_copies(pairs, size).cast(ds.features)])
    return ds


#: Labels a real photo has without annotation: its own wear and vehicles are unknown.
REAL_UNANNOTATED = ("occlusion", "degradation")


def stage_data(ctx: StageContext) -> dict:
    """Render the training set (plus degraded real training photos) and the held-out set."""
    from ..data.labels import histogram_table, label_confidences
    from ..data.synth import generate_dataset
    from .culane_stage import culane_training_rows

    d = ctx.config.data
    size = recipe_image_size(ctx.config)
    summary = {"image_size": size, "mix": d.mix}
    doc = ["# Label statistics of the demo's data", "",
           "Synthetic images from `cleanmap_train.data.synth.generate_dataset` (procedural roads + degradation "
           f"operators, mix `{d.mix}`; labels are the generator's own, see data_cards/synthetic_roads.md), and "
           "degraded copies of the real training photos (data_cards/real_fixtures.md). Not the paper's data.", ""]
    for name, rel, n, seed in (("train", TRAIN_DIR, d.n_train, d.train_seed),
                               ("heldout", HELDOUT_DIR, d.n_heldout, d.heldout_seed)):
        ctx.say(f"rendering {n} {size}px images for {name} (seed {seed}, mix {d.mix}, {d.num_proc} processes)")
        ds = generate_dataset(n, seed, size, num_proc=d.num_proc, mix=d.mix)
        doc += [f"## {name}: {n} synthetic images, seed {seed}, {size} px", "", "```", histogram_table(ds), "```", ""]
        entry = {"n": n, "seed": seed, "path": rel}
        if name == "train":
            real = real_training_rows(ctx, size)
            if real is not None:
                ctx.say(f"degraded {len(real)} copies of the real training photos ({d.real_per_photo} per photo)")
                doc += [f"## train: {len(real)} degraded copies of real training photos (seed {d.real_seed}, "
                        f"mix {d.real_mix}; "
                        f"{', '.join(REAL_UNANNOTATED)} not annotated)", "", "```", histogram_table(real), "```", ""]
                ds = datasets.concatenate_datasets([ds, real.cast(ds.features)])
                entry["n_real"] = len(real)
            culane = culane_training_rows(size)  # the training clip's real CULane frames (lanes, day)
            ds = datasets.concatenate_datasets([ds, culane.cast(ds.features)])
            entry["n_culane"] = len(culane)
            ctx.say(f"added {len(culane)} real CULane frames of the training clip")
        target = ctx.path(rel)
        shutil.rmtree(target, ignore_errors=True)
        ds.save_to_disk(str(target))
        conf = label_confidences(ds)
        entry.update(label_dpcs_mean=float(np.nanmean(conf["dpcs"])), label_gcs_mean=float(np.nanmean(conf["gcs"])))
        summary[name] = entry
    ctx.path("data", "labels.md").write_text("\n".join(doc))
    return summary


def _settings_match(path: Path, settings: dict) -> bool:
    try:
        return json.loads(path.read_text()) == settings
    except (OSError, json.JSONDecodeError):
        return False


def stage_train(ctx: StageContext) -> dict:
    """Train with the recipe (``cleanmap train`` semantics); resume an interrupted identical run."""
    from ..train import train
    from ..train.checkpoint import list_checkpoints

    recipe = load_demo_recipe(ctx.config, ctx.out)
    out = Path(recipe.run.output_dir)
    settings = {"recipe_file": ctx.config.train.recipe, "recipe": to_dict(recipe)}  # resume only the same run
    resume = None
    if out.exists() and list_checkpoints(out) and _settings_match(out / SETTINGS_NAME, settings):
        resume = True
        ctx.say(f"resuming the interrupted run in {out} from {list_checkpoints(out)[-1].name}")
    elif out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / SETTINGS_NAME).write_text(json.dumps(settings) + "\n")
    ctx.say(f"recipe {ctx.config.train.recipe} ({recipe.model.architecture}), data {recipe.data.path}")
    t0 = time.perf_counter()
    result = train(recipe, resume=resume)
    seconds = time.perf_counter() - t0
    # the metrics log also holds what an interrupted run logged before a resume
    log = read_jsonl(out / "metrics.jsonl") if (out / "metrics.jsonl").is_file() else []
    last = log[-1] if log else {}
    evals = [r for r in log if any(k.startswith("eval_") for k in r)]
    ctx.say(f"{result.global_step}/{result.total_steps} steps in {seconds:.0f} s, last loss {last.get('loss')}")

    def pretrain_entry() -> dict | None:
        """The first stage from ``train/pretrain/summary.json`` (None when the recipe has none)."""
        from ..train.pretrain import STAGE_DIR, SUMMARY_NAME

        path = out / STAGE_DIR / SUMMARY_NAME
        if not path.is_file():
            return None
        p = json.loads(path.read_text())
        losses = p.get("losses") or [{}]
        return {"steps": p["steps"], "batch_size": p.get("batch_size"), "train_seconds": p.get("train_seconds"),
                "first_step": losses[0].get("step"), "first_loss": losses[0].get("loss"),
                "last_loss": losses[-1].get("loss"), "from_feature_cache": bool(p.get("from_feature_cache")),
                "loaded": bool(p.get("loaded", result.summary.get("pretrain", {}).get("loaded", False)))}

    out_summary = {"steps": result.global_step, "seconds": round(seconds, 1), "resumed": bool(resume),
                   "finetune_seconds": result.summary.get("train_seconds"),
                   "train_examples": result.summary["train_examples"], "last_loss": last.get("loss"),
                   "eval": {k: v for k, v in (evals[-1] if evals else {}).items()
                            if k.startswith("eval_") and isinstance(v, (int, float))},
                   "monitor": {"eval_fraction": recipe.data.eval_fraction, "eval_max_rows": recipe.data.eval_max_rows},
                   "architecture": recipe.model.architecture, "final_dir": "train/final"}
    pretrain = pretrain_entry()
    if pretrain is not None:
        out_summary["pretrain"] = pretrain
    return out_summary


def stage_export(ctx: StageContext) -> dict:
    """Export ``train/final`` to ``model/`` with the scoring config of the trained factor set."""
    from ..scoring import ScoringConfig, export_checkpoint

    factor_set = trained_factor_set(ctx.config)
    sc = ctx.config.score
    config = ScoringConfig(factors_set=factor_set, variant=sc.variant, visibility_route=sc.visibility_route,
                           lane_clarity_logit=sc.lane_clarity_logit, batch_size=sc.batch_size)
    report = export_checkpoint(ctx.path("train", "final"), ctx.path(MODEL_DIR), scoring_config=config,
                               overwrite=True)
    par = report["parity"]
    ctx.say(f"exported to {MODEL_DIR}/: factor set {factor_set_json(factor_set)}, C_L from the "
            f"{sc.lane_clarity_logit} logit, S_L route {sc.visibility_route}, parity max |delta p| "
            f"{par['max_abs_delta_p']:.2e} (tolerance {par['tolerance']:g})")
    return {"factors_set": factor_set_json(factor_set), "max_abs_delta_p": par["max_abs_delta_p"],
            "weights": report["weights"], "lane_clarity_logit": sc.lane_clarity_logit,
            "visibility_route": sc.visibility_route, "variant": sc.variant}


def stage_score_heldout(ctx: StageContext) -> dict:
    """Score every held-out image with the exported model into ``scores/heldout.jsonl``."""
    from ..scoring import ScoringConfig, score_dataset
    from ..scoring.runner_processes import score_in_processes
    from ..train.launch import processes_to_start

    heldout = datasets.load_from_disk(str(ctx.path(HELDOUT_DIR)))
    processes = processes_to_start(load_demo_recipe(ctx.config, ctx.out))
    runs = [(HELDOUT_SCORES, {})]
    if ctx.config.score.compare_raw_c_l and ctx.config.score.lane_clarity_logit != "raw":
        runs.append((HELDOUT_SCORES_RAW, {"lane_clarity_logit": "raw"}))
    out = {}
    for rel, overrides in runs:
        target = ctx.path(rel)
        target.unlink(missing_ok=True)
        target.parent.mkdir(parents=True, exist_ok=True)
        if processes > 1:  # the recipe's run.processes: one scoring process per core, the same rows
            config = ScoringConfig.for_directory(ctx.path(MODEL_DIR), batch_size=ctx.config.score.batch_size,
                                                 **overrides)
            summary = score_in_processes(ctx.path(MODEL_DIR), ctx.path(HELDOUT_DIR), target, processes=processes,
                                         config=config, progress=False)
        else:
            summary = score_dataset(open_scorer(ctx, **overrides), heldout, target, progress=False)
        rows = [r for r in read_jsonl(target) if not r.get("error")]
        ctx.say(f"scored {summary.scored} held-out images ({summary.errors} unreadable, {processes} "
                f"process(es)) -> {rel}")
        out["raw_c_l" if overrides else "model"] = {
            "n": summary.scored, "errors": summary.errors, "file": rel,
            "mean_dpcs": float(np.mean([r["dpcs"] for r in rows])) if rows else None,
            "mean_visibility": float(np.mean([r["visibility"] for r in rows])) if rows else None,
            "c_l_range": [float(min(r["c_l"] for r in rows)), float(max(r["c_l"] for r in rows))] if rows else None}
    return out


def heldout_factor_table(ctx: StageContext, heldout, factor_set) -> dict:
    """Per-factor learning on the held-out set (:mod:`cleanmap_train.evaluation.factor_table`):
    E[S] per factor against its label, S_L per C_L route against visibility, DPCS against the
    label DPCS; written to ``alignment/factor_table.json`` / ``.md``."""
    from ..data.labels import label_confidences
    from ..evaluation.factor_table import factor_table, factor_table_markdown
    from ..evaluation.linear_probe import PROBE_NAME
    from ..factors import resolve_factor_set
    from ..scoring.probe import probe_predictions

    keys = resolve_factor_set(factor_set)
    rows = read_jsonl(ctx.path(HELDOUT_SCORES))
    routes = {ctx.config.score.lane_clarity_logit: rows}
    if ctx.path(HELDOUT_SCORES_RAW).is_file() and ctx.config.score.compare_raw_c_l:
        routes["raw"] = read_jsonl(ctx.path(HELDOUT_SCORES_RAW))
    dpcs = label_confidences(heldout, factor_set=factor_set, variant=ctx.config.score.variant)["dpcs"]
    ids = [str(i) for i in heldout.select_columns(["id"])["id"]]
    a = ctx.config.alignment
    probe_file = ctx.path("train", "final", PROBE_NAME)
    probe = probe_predictions(ctx.path(MODEL_DIR), probe_file, heldout, source="held-out") \
        if probe_file.is_file() else None
    table = factor_table(rows, heldout, factor_keys=keys, c_l_routes=routes,
                         label_dpcs=dict(zip(ids, dpcs.tolist(), strict=True)), probe=probe,
                         n_resamples=a.bootstrap_resamples, seed=a.seed)
    ctx.path("alignment", "factor_table.json").write_text(json.dumps(table, indent=2) + "\n")
    ctx.path("alignment", "factor_table.md").write_text(factor_table_markdown(table) + "\n")
    for k, e in table["factors"].items():
        srcc = "-" if e["srcc"] is None else f"{e['srcc']:.3f}"
        p = e.get("probe")
        probe_text = f"  linear probe {p['srcc']:.3f}" if p and p.get("srcc") is not None else ""
        ctx.say(f"{k:<14s} SRCC {srcc}  MAE {e['mae']:.2f} (median answer {e['mae_median']:.2f}){probe_text}")
    return table


def real_photo_peers(ctx: StageContext) -> dict:
    """The scorer against generic image measures on the real-photo stage's photos and copies
    (:func:`.real_peers.rendered_copies`), written to ``alignment/real_peers.json`` / ``.md``."""
    from ..data.real_split import heldout_photos
    from ..evaluation.peers import real_photo_markdown
    from .real_peers import rendered_copies
    from .real_photos import DEGRADED_SCORES, MODERATE, REAL_SCORES, select_photos

    s, a = ctx.config.real, ctx.config.alignment
    photos = select_photos(heldout_photos(resolve_path(s.root)), s.max_photos)
    rows = {str(r["id"]): r for rel in (REAL_SCORES, DEGRADED_SCORES) for r in read_jsonl(ctx.path(rel))}
    rep = rendered_copies(s, photos, rows, n_resamples=a.bootstrap_resamples, seed=a.seed, moderate=MODERATE,
                          input_size=recipe_image_size(ctx.config))
    ctx.path("alignment", "real_peers.json").write_text(json.dumps(rep, indent=2) + "\n")
    ctx.path("alignment", "real_peers.md").write_text(real_photo_markdown(rep))
    for part in ("as_they_are", "moderate"):
        if part in rep:
            c = rep[part]
            ctx.say(f"real photos ({part}, {c['n']} images): best model {c['best_model']} vs best peer "
                    f"{c['best_peer']}: lane-specific beats generic: {c['lane_specific_beats_generic']}")
    return rep


def _peer_summary(comp: dict) -> dict:
    return {"n": comp["n"], "model": {k: e["srcc"] for k, e in comp["model"].items()},
            "peers": {k: e["srcc"] for k, e in comp["peers"].items()},
            "lane_specific_beats_generic": comp["lane_specific_beats_generic"]}


def _real_peer_summary(rep: dict) -> dict:
    out = {part: _peer_summary(rep[part]) for part in ("as_they_are", "moderate") if part in rep}
    out.update(n_photos=rep["n_photos"], n_moderate_copies=rep["n_moderate_copies"],
               pairs_moderate={m: e["all_pairs"]["share_ordered"] for m, e in rep.get("pairs_moderate", {}).items()})
    return out


def stage_alignment(ctx: StageContext) -> dict:
    """The alignment report on the held-out set; the generator's labels stand in for humans. Beside
    the model, generic image measures of the same images (:mod:`cleanmap_train.evaluation.peers`), and
    on the real-photo stage's photos (:func:`real_photo_peers`)."""
    from ..evaluation import benchmark_report
    from ..evaluation.peers import peer_rows
    from ..scoring.inputs import open_inputs

    heldout = datasets.load_from_disk(str(ctx.path(HELDOUT_DIR)))
    factor_set = trained_factor_set(ctx.config)
    d, a = ctx.config.data, ctx.config.alignment
    inputs = open_inputs(heldout)
    peers = peer_rows((item.id, inputs.load(item)) for item in inputs)
    report, paths = benchmark_report(
        heldout, ctx.path(HELDOUT_SCORES), ctx.path("alignment"),
        dataset_name=f"data/heldout ({len(heldout)} synthetic images, seed {d.heldout_seed}; the model "
                     f"trained on seed {d.train_seed})",
        model_name=f"model/ (recipe {ctx.config.train.recipe})", factor_set=factor_set,
        variant=ctx.config.score.variant, n_resamples=a.bootstrap_resamples, seed=a.seed, peers=peers)
    oracle = oracle_dpcs_agreement(heldout, read_jsonl(ctx.path(HELDOUT_SCORES)), factor_set,
                                   ctx.config.score.variant)
    oracle["note"] = ("model DPCS against the DPCS of the generator's labels (same factors and formula); the "
                      "report's own comparison is against the GCS of the labels, as the paper's evaluators used")
    ctx.path("alignment", "oracle_dpcs.json").write_text(json.dumps(oracle, indent=2) + "\n")
    raw = None
    if ctx.path(HELDOUT_SCORES_RAW).is_file() and ctx.config.score.compare_raw_c_l:
        raw = oracle_dpcs_agreement(heldout, read_jsonl(ctx.path(HELDOUT_SCORES_RAW)), factor_set,
                                    ctx.config.score.variant)
        raw["note"] = "the same model with the paper's raw-logit C_L = sigmoid(logit of 'clear')"
        ctx.path("alignment", "raw_c_l.json").write_text(json.dumps(raw, indent=2) + "\n")
        ctx.say(f"with the paper's raw-logit C_L: DPCS SRCC vs oracle DPCS {raw['srcc']}, MAE {raw['mae']:.3f}")
    table = heldout_factor_table(ctx, heldout, factor_set)
    g, p = report["gcs"], report["dpcs"]
    ctx.say(f"{report['n']} images; vs oracle GCS: DPCS SRCC {p['srcc']}, MAE {p['mae']:.3f}; "
            f"GCS SRCC {g['srcc']}, MAE {g['mae']:.3f}")
    ctx.say(f"model DPCS vs oracle DPCS: SRCC {oracle['srcc']}, MAE {oracle['mae']}")
    for ref, comp in report["peers"]["by_reference"].items():
        ctx.say(f"against the {ref}: best model {comp['best_model']} vs best peer {comp['best_peer']}: "
                f"lane-specific beats generic: {comp['lane_specific_beats_generic']}")
    real = real_photo_peers(ctx)
    keep = ("mean_pred", "mean_human", "mean_ratio_accuracy", "mae", "rmse", "srcc", "srcc_ci", "plcc",
            "within_1", "kappa")
    return {"n": report["n"], "factor_set": factor_set_json(factor_set), "data": report["data_description"],
            "gcs": {k: g[k] for k in keep}, "dpcs": {k: p[k] for k in keep},
            "per_factor": {k: {"mae": v["mae"], "srcc": v["srcc"]} for k, v in report["per_factor"].items()},
            "oracle_dpcs": {k: oracle[k] for k in ("n", "srcc", "plcc", "mae", "mean_model_dpcs", "mean_oracle_dpcs")},
            "raw_c_l": raw and {k: raw.get(k) for k in ("n", "srcc", "srcc_undefined", "mae", "mean_model_dpcs")},
            "factor_table": table,
            "peers": {ref: _peer_summary(c) for ref, c in report["peers"]["by_reference"].items()},
            "real_peers": _real_peer_summary(real),
            "files": {k: str(Path(v).relative_to(ctx.out)) for k, v in paths.items()}}
