"""What a trained scorer learned, per factor, on held-out labelled images (docs/method.md, "Evaluation").

    python eval/factor_learning.py --model runs/demo/model --n 400 --seed 7 \
        --out eval/results/factor_learning

Renders ``--n`` synthetic images with a generator seed the model never trained on (or takes
``--data DIR``, a labelled ``save_to_disk`` folder), scores them with the model (its stored
scoring config, once with C_L from the log-odds of "clear" vs "unclear" and once from the raw
"clear" logit) and prints, per factor, SRCC of E[S] with its label (95% bootstrap interval), the
MAE of E[S] beside the MAE of always answering the median label, S_L = round(10 C_L) against the
visibility label for both C_L routes, and DPCS against the label DPCS. Writes ``OUT/report.json``,
``OUT/report.md`` and the score rows. Synthetic labels are the generator's own, not human ratings,
and none of these numbers is the paper's.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from cleanmap_train.cli.flags import add_scorer_eval_flags


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_scorer_eval_flags(p)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data", type=Path, default=None, help="a labelled save_to_disk dataset (default: render)")
    src.add_argument("--n", type=int, default=400, help="synthetic images to render (default 400)")
    p.add_argument("--seed", type=int, default=7, help="generator seed of the rendered images (default 7)")
    p.add_argument("--mix", default="balanced", help="generator mix of the rendered images (default balanced)")
    p.add_argument("--image-size", type=int, default=None, help="render size (default: the model's input size)")
    p.add_argument("--out", type=Path, default=Path("eval/results/factor_learning"), help="output directory")
    p.add_argument("--factors-set", default=None,
                   help="factor set to score (default: the model's scoring_config.json, else all)")
    p.add_argument("--lane-clarity-logit", choices=("raw", "log_odds"), default=None,
                   help="C_L route of the DPCS row (default: the model's scoring_config.json, else raw)")
    p.add_argument("--probe", type=Path, default=None,
                   help="a linear_probe.safetensors (written by a training run with data.feature_cache into "
                        "OUTPUT_DIR/final/): its SRCC per factor beside the model's (default: the model "
                        "directory's own, if it has one)")
    p.add_argument("--stratified", type=int, default=0, metavar="PER_LEVEL",
                   help="also report on a level-stratified subset: up to PER_LEVEL images per level of each "
                        "scored factor (cleanmap_train.data.splits; default 0: off)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    import datasets

    from cleanmap_train.data.labels import label_confidences
    from cleanmap_train.data.synth import generate_dataset
    from cleanmap_train.evaluation.factor_table import factor_table, factor_table_markdown
    from cleanmap_train.evaluation.linear_probe import PROBE_NAME, ProbeFileError
    from cleanmap_train.evaluation.report import write_report_files
    from cleanmap_train.jsonl import read_jsonl
    from cleanmap_train.scoring import Scorer, ScoringConfig, score_dataset
    from cleanmap_train.scoring.probe import checked_probe, probe_predictions

    probe_file = args.probe or args.model / PROBE_NAME
    if args.probe is not None and not args.probe.is_file():
        raise SystemExit(f"--probe {args.probe}: no such file")
    if probe_file.is_file():
        try:  # checked before the scoring pass, not after it
            checked_probe(args.model, probe_file)
        except ProbeFileError as e:
            raise SystemExit(f"--probe {e}") from None
    args.out.mkdir(parents=True, exist_ok=True)
    base = ScoringConfig.for_directory(args.model, batch_size=args.batch_size, factors_set=args.factors_set,
                                       lane_clarity_logit=args.lane_clarity_logit)
    if args.data is not None:
        if not args.data.is_dir():
            raise SystemExit(f"--data {args.data}: no such dataset directory")
        data = datasets.load_from_disk(str(args.data))
        what = f"{args.data} ({len(data)} labelled images)"
    else:
        scorer = Scorer.from_pretrained(args.model, config=base)
        size = args.image_size or scorer.model.config.vision.image_size
        t0 = time.perf_counter()
        data = generate_dataset(args.n, args.seed, size, num_proc=2, mix=args.mix)
        what = (f"{args.n} synthetic images (generator seed {args.seed}, mix {args.mix}, {size} px), rendered "
                f"in {time.perf_counter() - t0:.0f} s; labels are the generator's own")
    routes = {}
    for route in ("log_odds", "raw"):
        config = ScoringConfig.for_directory(args.model, batch_size=args.batch_size, lane_clarity_logit=route,
                                             factors_set=args.factors_set)
        target = args.out / f"scores_{route}.jsonl"
        target.unlink(missing_ok=True)
        score_dataset(Scorer.from_pretrained(args.model, config=config), data, target, progress=False)
        routes[route] = read_jsonl(target)
    main_route = base.lane_clarity_logit
    label_dpcs = label_confidences(data, factor_set=base.factor_keys, variant=base.variant)["dpcs"]
    ids = [str(i) for i in data.select_columns(["id"])["id"]]
    probe = probe_predictions(args.model, probe_file, data) if probe_file.is_file() else None
    table = factor_table(routes[main_route], data, factor_keys=base.factor_keys, c_l_routes=routes,
                         label_dpcs=dict(zip(ids, label_dpcs.tolist(), strict=True)), probe=probe,
                         n_resamples=args.bootstrap_resamples)
    table.update(probe=str(probe_file) if probe else None,data=what, model=str(args.model), scoring_route=main_route, factor_set=list(base.factor_keys))
    md = [f"# Per-factor learning of {args.model}", "", f"Data: {what}.", "",
          f"Scored with the model's own settings (C_L route for DPCS: {main_route}).", "",
          factor_table_markdown(table), ""]
    if args.stratified:
        from cleanmap_train.data.splits import stratified_split

        part = stratified_split(data, list(base.factor_keys), args.stratified)
        strat = factor_table(routes[main_route], part, factor_keys=base.factor_keys, c_l_routes=routes,
                             label_dpcs=dict(zip(ids, label_dpcs.tolist(), strict=True)), probe=probe,
                             n_resamples=args.bootstrap_resamples)
        table["stratified"] = dict(strat, per_level=args.stratified)
        md += [f"## Level-stratified subset ({len(part)} of the images: up to {args.stratified} per level of each "
               "factor)", "", factor_table_markdown(strat), ""]
    md = "\n".join(md)
    json_path, md_path = write_report_files(args.out, table, md, allow_nan=True)
    print(md)
    print(f"wrote {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
