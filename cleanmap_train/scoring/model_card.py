"""The model card (``README.md``) written into every export, from what the training run recorded.

Hugging Face model-card format (https://huggingface.co/docs/hub/model-cards): a YAML header
(licence, base models, datasets, metrics, ``model-index`` with the held-out figures) and prose:
the training data and its provenance (synthetic / degraded real fixtures / fleet rows), the
recipe, how the held-out rows were chosen and how many (``train_summary.json``'s
``heldout_split``: whole source groups, so no photo is on both sides), the held-out per-factor
table (SRCC and MAE of the expected score against the labels, docs/method.md "Answer scoring from logits"), the scoring settings (factor set, C_L route, visibility
route, confidence variant; docs/method.md "Lane clarity C_L and S_L" and "GCS and DPCS"), the
parity figure of the export and limitations for the person deploying it.

Nothing is typed in by hand: every number comes from the run's files (``metrics.jsonl``'s last
evaluation line, ``train_summary.json``, ``recipe.yaml``, ``pretrain/summary.json``, the
dataset the recipe names) or from the export report. A model directory with no run beside it
gets a card that says so.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import yaml

from ..atomic import write_text
from ..config import ConfigError, parse_yaml
from ..factors import FACTORS, resolve_factor_set
from ..jsonl import JsonlError, read_json, read_jsonl

CARD_NAME = "README.md"
METRICS_NAME = "metrics.jsonl"
#: model-index metric types of the recorded eval keys (``eval_<kind>/<task>``)
_METRIC_KINDS = {"eval_srcc": ("spearmanr", "SRCC"), "eval_mae": ("mae", "MAE"),
                 "eval_mae_median": ("mae", "MAE of the median predictor")}
#: recorded eval keys that are counts, not figures
_COUNTS = ("eval_examples", "eval_images")


def card_figures(metrics: dict) -> dict:
    """The recorded held-out figures the card's header carries: every numeric ``eval_*`` key but the counts."""
    return {k: v for k, v in metrics.items() if k.startswith("eval_") and k not in _COUNTS
            and isinstance(v, int | float) and not isinstance(v, bool)}


def find_run_dir(model_dir: Path) -> Path | None:
    """The training run a model directory came from: ``RUN/final``, ``RUN/checkpoint-N/model`` or
    ``RUN/checkpoint-N``; an export records its run in ``export_info.json`` (``run``)."""
    info = model_dir / "export_info.json"
    if info.is_file():
        try:
            data = read_json(info)
        except JsonlError:  # not an export's record: no run to find through it
            data = {}
        run = data.get("run") if isinstance(data, dict) else None
        if run and (Path(run) / METRICS_NAME).is_file():
            return Path(run)
    for cand in (model_dir.parent, model_dir.parent.parent):
        if (cand / METRICS_NAME).is_file():
            return cand
    return None


def last_eval_metrics(metrics_path: Path) -> dict:
    """The last line of ``metrics.jsonl`` that holds held-out figures (``eval_*`` keys)."""
    last = {}
    for row in read_jsonl(metrics_path):
        if any(k.startswith("eval_") for k in row):
            last = row
    return last


def _read_yaml(path: Path) -> dict:
    data = parse_yaml(path.read_text(), str(path))  # a ConfigError, a ValueError
    return data if isinstance(data, dict) else {}


def _front_matter(card: Path) -> dict:
    text = card.read_text()
    if not text.startswith("---"):
        return {}
    try:
        return parse_yaml(text.split("---", 2)[1], str(card)) or {}
    except ConfigError:  # a card without readable front matter is a card without provenance
        return {}


def data_provenance(path: str | None) -> dict:
    """What the recipe's dataset holds: rows per ``source`` (synthetic / degraded:<photo> / other)
    and its dataset card's front matter, when the saved dataset is still where the recipe says."""
    if not path:
        return {"path": None, "found": False}
    p = Path(path)
    out = {"path": str(path), "found": p.is_dir()}
    if not p.is_dir():
        return out
    if (p / CARD_NAME).is_file():
        out["card"] = {k: v for k, v in _front_matter(p / CARD_NAME).items() if k in ("license", "pretty_name")}
    try:
        import datasets

        ds = datasets.load_from_disk(str(p))
    except Exception as e:  # not a saved dataset: say so, the card still gets written
        out["error"] = f"{p}: cannot open as a saved dataset: {e}"
        return out
    if isinstance(ds, datasets.DatasetDict):
        ds = ds[next(iter(ds))]
    out["rows"] = len(ds)
    if "source" in ds.column_names:
        sources = Counter(ds["source"])
        degraded = {s.split(":", 1)[1] for s in sources if s.startswith("degraded:")}
        out["synthetic_rows"] = sources.get("synthetic", 0)
        out["degraded_real_rows"] = sum(n for s, n in sources.items() if s.startswith("degraded:"))
        out["degraded_real_photos"] = len(degraded)
        out["other_rows"] = out["rows"] - out["synthetic_rows"] - out["degraded_real_rows"]
    return out


def run_record(model_dir: Path) -> dict:
    """Everything the card reports about the run ``model_dir`` came from (empty ``run`` if none)."""
    model_dir = Path(model_dir)
    run = find_run_dir(model_dir)
    rec: dict = {"run": str(run) if run else None}
    recipe_path = model_dir / "recipe.yaml"
    if not recipe_path.is_file() and run is not None:
        recipe_path = run / "recipe.yaml"
    rec["recipe"] = _read_yaml(recipe_path) if recipe_path.is_file() else {}
    rec["recipe_file"] = str(recipe_path) if recipe_path.is_file() else None
    if run is None:
        return rec
    rec["metrics"] = last_eval_metrics(run / METRICS_NAME)
    for key, rel in (("summary", "train_summary.json"), ("pretrain", "pretrain/summary.json")):
        if (run / rel).is_file():
            rec[key] = read_json(run / rel)
    rec["data"] = data_provenance((rec["recipe"].get("data") or {}).get("path"))
    return rec


def eval_table(metrics: dict) -> list[dict]:
    """One row per evaluated task/factor: ``{"task", "srcc", "mae", "mae_median"}`` (None if absent)."""
    tasks = sorted({k.split("/", 1)[1] for k in metrics if "/" in k and k.split("/", 1)[0] in _METRIC_KINDS})
    order = {k: i for i, k in enumerate(FACTORS)}
    tasks.sort(key=lambda t: (order.get(t, len(order)), t))
    return [{"task": t, "srcc": metrics.get(f"eval_srcc/{t}"), "mae": metrics.get(f"eval_mae/{t}"),
             "mae_median": metrics.get(f"eval_mae_median/{t}")} for t in tasks]


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _licence(data: dict) -> str:
    if data.get("found") and data.get("rows") and data.get("synthetic_rows") == data.get("rows"):
        return "apache-2.0"  # only this framework's generated images
    return "other"


def _base_models(model_config: dict) -> list[str]:
    """Weights the model started from (pretrained LLM / tower, or the distillation teacher); an
    ONNX export keeps its student's config under ``student``."""
    model_config = model_config.get("student", model_config)
    bases = []
    llm_cfg = model_config.get("llm") or {}
    llm = llm_cfg.get("name_or_path") or llm_cfg.get("pretrained_package")
    vision_cfg = model_config.get("vision") or {}
    vision = vision_cfg.get("pretrained_path") or vision_cfg.get("pretrained_package")
    teacher = (model_config.get("distillation") or {}).get("teacher")
    for b in (llm, vision, teacher):
        if b:
            bases.append(str(b))
    return bases


def tower_text(model_config: dict) -> list[str]:
    """The card's "Vision tower" section: where a packaged tower's weights came from (package, version,
    licence, file, as ``save_pretrained`` recorded them), or nothing for a tower without a package."""
    model_config = model_config.get("student", model_config)
    source = (model_config.get("weights") or {}).get("vision_tower_source")
    if not source:
        return []
    vision = model_config.get("vision") or {}
    state = "frozen" if vision.get("frozen", True) else "fine-tuned"
    return ["## Vision tower", "",
            f"`{vision.get('model_name')}` at {vision.get('image_size')} px, {state}, its weights from the "
            f"installed package `{source['package']}` {source['version']} (licence: {source['license']}; file "
            f"`{Path(source['file']).name}`, key layout `{vision.get('weights_format', 'timm')}` converted to "
            "timm's names). The package ships ImageNet weights; nothing was downloaded.", ""]


def llm_text(model_config: dict) -> list[str]:
    """The card's "Language model" section for an LLM from an installed package (package, version,
    licence, upstream model, its quantisation, as ``save_pretrained`` recorded them), else nothing."""
    source = (model_config.get("weights") or {}).get("llm_source")
    if not source:
        return []
    llm = model_config.get("llm") or {}
    layers = llm.get("num_layers")
    kept = f"its first {layers} decoder layers" if layers else "all its decoder layers"
    return ["## Language model", "",
            f"{source.get('upstream')}, {kept}, frozen under LoRA, its weights from the installed package "
            f"`{source['package']}` {source['version']} (licence: {source['license']}; file `{source['file']}`, "
            f"sha256 `{source['sha256'][:16]}...`; weights {source.get('quantisation')}). Nothing was downloaded.",
            ""]


def _data_text(data: dict) -> str:
    if not data.get("path"):
        return "The run's recipe names no dataset."
    if not data.get("found"):
        return (f"The recipe's dataset `{data['path']}` is no longer at that path; its provenance could not "
                "be read back.")
    if "error" in data:
        return data["error"]
    parts = [f"`{data['path']}`: {data['rows']} rows."]
    if "synthetic_rows" in data:
        parts.append(f"{data['synthetic_rows']} synthetic images (procedural roads and degradation operators, "
                     "data_cards/synthetic_roads.md); "
                     f"{data['degraded_real_rows']} degraded copies of {data['degraded_real_photos']} real fixture "
                     "photos (fixtures/real_images, data_cards/real_fixtures.md); "
                     f"{data['other_rows']} other rows (e.g. imported fleet annotations, data_cards/fleet_annotations.md).")
    if data.get("card"):
        parts.append(f"Dataset card: {data['card']}.")
    return " ".join(parts)


def split_text(split: dict | None) -> str:
    """How the run chose its held-out rows and how many, in words, from its recorded ``heldout_split``."""
    if not split:
        return ("The run did not record how its held-out rows were chosen (`train_summary.json` has no "
                "`heldout_split`): the figures may come from rows whose source photo is also in training.")
    evaluated = split.get("evaluated_rows", split.get("rows"))
    if split.get("rule") == "split":
        return (f"Held-out rows: the dataset's own `{split.get('split')}` split, {split.get('rows')} rows "
                f"(training: {split.get('train_rows')} rows); the monitor evaluated {evaluated} of them.")
    total = split.get("rows", 0) + split.get("train_rows", 0)
    drawn = f"drawn at random (`eval_fraction` {split.get('eval_fraction')}, `split_seed` {split.get('split_seed')})"
    if split.get("rule") == "groups":
        text = (f"Held-out rows: {split.get('rows')} of {total} rows, held out as whole groups by "
                f"{split.get('group_by')}: {split.get('groups')} groups, {split.get('groups_with_several_rows')} of "
                f"them with several rows (e.g. the degraded copies of one real photo), {drawn} over the "
                f"{split.get('groups', 0) + split.get('train_groups', 0)} groups; groups on both sides: "
                f"{split.get('groups_on_both_sides')}.")
    else:
        text = (f"Held-out rows: {split.get('rows')} of {total} rows, {drawn}; no two rows share a source, so "
                "each row is its own group.")
    return text + f" The monitor evaluated {evaluated} of them (in a random order)."


def _limitations(rec: dict, model_type: str, scoring: dict, table: list[dict]) -> list[str]:
    data = rec.get("data") or {}
    out = []
    if not rec.get("run"):
        out.append("No training run was found beside this model: the card cannot state what it was trained on "
                   "or how it scored on held-out data. Do not deploy it without an evaluation of your own.")
    if data.get("rows") and data.get("synthetic_rows", 0) > 0:
        share = data["synthetic_rows"] / data["rows"]
        out.append(f"{share:.0%} of the training rows are synthetic roads made by this framework, not the "
                   "CleanMAP paper's fleet data; alignment with human judgement on real fleet images is not "
                   "established by these figures.")
    if rec.get("metrics"):
        frac = ((rec.get("recipe") or {}).get("data") or {}).get("eval_fraction")
        kept = "no source photo is on both sides, but " if (rec.get("summary") or {}).get("heldout_split") else ""
        out.append(f"The held-out figures are on {rec['metrics'].get('eval_images', 'n/a')} images split off the "
                   f"training data (eval_fraction {frac}): {kept}they come from the same distribution as training, "
                   "so they overstate performance on a new camera, region or weather.")
    rated = [r for r in table if r["srcc"] is not None and r["task"] in FACTORS]
    if rated:
        worst = min(rated, key=lambda r: r["srcc"])
        out.append(f"The weakest factor on held-out data is `{worst['task']}` (SRCC {_fmt(worst['srcc'])}); "
                   "weigh its score accordingly.")
    fs = scoring.get("factors_set") or "all"
    scored = set(resolve_factor_set(fs if isinstance(fs, str) else tuple(fs)))
    unscored = [k for k in FACTORS if k not in scored]
    if unscored:
        out.append(f"Only the factors of the set `{fs}` are scored; an image degraded by a factor outside it "
                   f"({', '.join(unscored)}) gets no penalty for it: deploy it where those conditions are rare "
                   "or score with a model trained on them.")
    if model_type != "cleanmap_mllm":
        out.append("A distilled student imitates its teacher: it is at best as aligned as the teacher, and its "
                   "figures above are against the labels of its own held-out split.")
    out.append("Scores are confidence weights for map fusion (docs/method.md, \"GCS and DPCS\"), not a safety "
               "judgement of the road; keep a human review for map changes they drive.")
    return out


def model_card(model_dir: Path, report: dict, model_config: dict) -> tuple[str, dict]:
    """The card's text and its record (``run_record`` + the figures it shows) for an export.

    ``model_dir``: the directory the export came from; ``report``: the export report
    (``scoring_config``, ``parity``, ``model_type``, format); ``model_config``: its ``config.json``.
    """
    from huggingface_hub import EvalResult, ModelCardData

    rec = run_record(model_dir)
    scoring = report.get("scoring_config") or {}
    model_type = report.get("model_type", "")
    metrics = rec.get("metrics") or {}
    table = eval_table(metrics)
    data = rec.get("data") or {}
    name = model_config.get("name", model_type)
    results = []
    for key, value in card_figures(metrics).items():
        kind, _, task = key.partition("/")
        if kind in _METRIC_KINDS:
            mtype, mname = _METRIC_KINDS[kind]
            mname = f"{mname} {task}" if task else f"{mname} (all factors)"
        else:
            mtype = mname = key.removeprefix("eval_")
        results.append(EvalResult(task_type="image-classification", task_name="road image lane-visibility scoring",
                                  dataset_type="cleanmap-heldout", dataset_name="held-out split of the training data",
                                  dataset_split="validation", metric_type=mtype, metric_value=value,
                                  metric_name=mname, metric_config=key))
    card_data = ModelCardData(
        license=_licence(data), license_name="mixed-training-data" if _licence(data) == "other" else None,
        license_link="data_cards/real_fixtures.md" if _licence(data) == "other" else None,
        base_model=_base_models(model_config) or None,
        datasets=[data["path"]] if data.get("path") else None,
        metrics=sorted({r.metric_type for r in results}) or None,
        library_name="cleanmap_train", pipeline_tag="image-classification",
        tags=["cleanmap", "hd-map", "lane-visibility", model_type] + (["synthetic-data"] if data.get("synthetic_rows") else []),
        model_name=name, eval_results=results or None)
    par = report.get("parity") or {}
    recipe = rec.get("recipe") or {}
    summary = rec.get("summary") or {}
    pre = rec.get("pretrain") or {}
    lines = [f"# {name} ({model_type})", "",
             "A CleanMAP road-image scorer (CVPR-W 2025 CleanMAP; docs/method.md): per-factor 11-way score "
             "distributions, lane clarity C_L, GCS and DPCS for crowdsourced HD map updates. This card was "
             "generated by `cleanmap export` from the files of the training run; no figure in it was typed in.", "",
             "## Training data", "", _data_text(data), ""]
    lines += tower_text(model_config)
    lines += llm_text(model_config)
    lines += ["## Training run", ""]
    if rec.get("run"):
        lines.append(f"Run directory: `{rec['run']}`; recipe: `{rec['recipe_file']}`.")
        if summary:
            lines.append(f"Steps: {summary.get('steps')}, training examples: {summary.get('train_examples')}, "
                         f"held-out examples: {summary.get('eval_examples')}, train seconds: {summary.get('train_seconds')}.")
        if pre:
            lines.append(f"Tower pretraining stage: {pre.get('steps')} steps on {pre.get('images')} images.")
    else:
        lines.append("No training run (no `metrics.jsonl` beside the model or its export record).")
    if recipe:
        lines += ["", "Recipe:", "", "```yaml", yaml.safe_dump(recipe, sort_keys=False).rstrip(), "```"]
    lines += ["", "## Held-out figures", "", split_text(summary.get("heldout_split")) if rec.get("run") else
              "No training run, so no held-out rows.", ""]
    if table:
        lines.append(f"Last evaluation of the run (step {metrics.get('step')}, {metrics.get('eval_images')} images, "
                     f"{metrics.get('eval_examples')} examples); SRCC and MAE of the expected score against the labels, "
                     "and the MAE of always answering the training median.")
        lines += ["", "| factor / route | SRCC | MAE | MAE (median predictor) |", "|---|---|---|---|"]
        lines += [f"| {r['task']} | {_fmt(r['srcc'])} | {_fmt(r['mae'])} | {_fmt(r['mae_median'])} |" for r in table]
    else:
        lines.append("The run recorded no per-factor held-out figures.")
    scalars = {k: v for k, v in card_figures(metrics).items() if "/" not in k}
    if scalars:
        lines += ["", f"Run-level held-out figures (step {metrics.get('step')}, {metrics.get('eval_examples')} examples):",
                  "", "| figure | value |", "|---|---|"] + [f"| `{k}` | {v:.4g} |" for k, v in scalars.items()]
    lines += ["", "DPCS alignment with intervals is the alignment report's (`cleanmap evaluate`); the training run "
              "does not record it, so it is not repeated here.", "",
              "## Scoring settings", "",
              f"- factor set: `{scoring.get('factors_set')}`",
              f"- C_L route (`lane_clarity_logit`): `{scoring.get('lane_clarity_logit')}`",
              f"- visibility route: `{scoring.get('visibility_route')}`",
              f"- confidence variant: `{scoring.get('variant')}`",
              f"- factor weights: `{scoring.get('weights') or 'the paper defaults'}`", "",
              "## Export", "", f"Format: {report.get('format', 'safetensors')}."]
    if report.get("onnx"):
        o = report["onnx"]
        lines.append(f"ONNX file `{o['file']}`, opset {o['opset']}, dynamic batch axis `{o['batch_axis']}` "
                     f"(input `{o['input']}` {o['input_shape']}); runs in onnxruntime.")
    if par:
        lines.append(f"Parity with the source model ({par.get('probe')}, {par.get('dtype')}): max |delta p| = "
                     f"{par.get('max_abs_delta_p', float('nan')):.3g}, max |delta C_L| = "
                     f"{par.get('max_abs_delta_c_l', float('nan')):.3g}, tolerance {par.get('tolerance')}: "
                     f"{'passed' if par.get('passed') else 'FAILED'}.")
    for extra in report.get("variants", []):
        ep = extra["parity"]
        lines.append(f"Variant `{extra['file']}` ({extra['kind']}): max |delta p| = {ep['max_abs_delta_p']:.3g}, "
                     f"max |delta C_L| = {ep['max_abs_delta_c_l']:.3g} against the PyTorch model (reported, not gated).")
    lines += ["", "## Limitations", ""] + [f"- {t}" for t in _limitations(rec, model_type, scoring, table)]
    text = "---\n" + card_data.to_yaml() + "\n---\n\n" + "\n".join(lines) + "\n"
    rec["table"] = table
    return text, rec


def write_model_card(directory: Path, source_dir: Path, report: dict) -> dict:
    """Write ``directory/README.md`` for an export of ``source_dir``; returns the run record."""
    config_path = directory / "config.json"
    model_config = read_json(config_path) if config_path.is_file() else {}
    text, rec = model_card(Path(source_dir), report, model_config)
    write_text(directory / CARD_NAME, text)
    return rec
