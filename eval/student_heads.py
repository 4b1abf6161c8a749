"""How far a student on the teacher's tower agrees with it, by head, number of images and steps.

    python eval/student_heads.py --teacher runs/demo/model --data runs/demo/data/train \
        --heldout runs/demo/data/heldout [--extra DIR ...] [--images 1000 2000 all] \
        [--steps 1500] [--heads mlp512 mlp1024 tf1] [--out eval/results/student_heads.json]

The student is ``student_teacher_tower`` (the teacher's frozen tower, copied and checked equal;
:mod:`cleanmap_train.distill.teacher_tower`) with each head; the tokens of every image come from
the training feature cache and the teacher's rows from its cache (computed from those tokens), as in
``cleanmap train --config recipes/distill_student.yaml``; the head is trained here with the recipe's
loss (:func:`cleanmap_train.distill.losses.distillation_loss`, its ``distill:`` settings), AdamW and a
cosine schedule with 5% warm-up, batch 64, without the accelerate loop (so one grid point costs
seconds). Agreement with the teacher on ``--heldout`` (images of a seed no run trained on):
DPCS SRCC, the lowest E[S] SRCC over the factors, the share of images whose S_L equals the
teacher's and the share with the same upload decision (DPCS >= 7)
(:func:`cleanmap_train.evaluation.agreement.student_agreement`). ``--extra`` adds unlabeled image
sets (``distill.extra_data``) to the largest size. Synthetic images of the repository's generator and
degraded copies of its fixture photos; nothing here is the paper's.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "eval" / "results"
HEADS = {
    "mlp512": ["head.hidden=512"], "mlp1024": ["head.hidden=1024"], "mlp2048": ["head.hidden=2048"],
    "mlp1024ln": ["head.hidden=1024", "head.norm=true"], "mlp512ln": ["head.hidden=512", "head.norm=true"],
    "linear": ["head.hidden=0"], "tf1": ["head.layers=1", "head.width=128", "head.heads=4"],
    "tf2": ["head.layers=2", "head.width=128", "head.heads=4"],
}


def load(args):
    import datasets
    import torch
    from accelerate import PartialState

    from cleanmap_train.distill.config import DistillSection
    from cleanmap_train.distill.student import load_student_architecture
    from cleanmap_train.distill.teacher import TeacherCache
    from cleanmap_train.distill.teacher_tower import student_on_teacher_tower
    from cleanmap_train.distill.training import load_extra
    from cleanmap_train.scoring.settings import ScoringConfig
    from cleanmap_train.train.feature_cache import (
        FeatureCache,
        cache_root,
        extract_features,
        tower_fingerprint,
    )

    scoring = ScoringConfig.for_directory(args.teacher)
    cfg = load_student_architecture("student_teacher_tower")
    import dataclasses

    cfg = dataclasses.replace(cfg, factors=scoring.factor_keys)
    student = student_on_teacher_tower(cfg, args.teacher)
    state = PartialState(cpu=True)
    teacher = TeacherCache(args.teacher, args.cache_dir, scoring_config=scoring, device="cpu")
    sets = [("train", datasets.load_from_disk(str(args.data)), cache_root(args.data, None)),
            ("heldout", datasets.load_from_disk(str(args.heldout)), cache_root(args.heldout, None))]
    sets += [(f"extra:{p}", load_extra(str(p), "train"), cache_root(p, None)) for p in args.extra]
    out = {}
    for name, ds, root in sets:
        cache = FeatureCache(root, tower_fingerprint(student))
        tokens, _ = extract_features(student, ds, cache, False, state, name)
        targets, stats = teacher.targets(ds, source=name, tokens=tokens[:, 0])
        print(f"{name}: {len(ds)} images, teacher rows reused {stats.reused}, computed {stats.computed}", flush=True)
        out[name] = (tokens[:, 0].float(), torch.as_tensor(targets.distributions, dtype=torch.float32),
                     torch.as_tensor(targets.c_l, dtype=torch.float32), targets)
    return student, scoring, out, DistillSection(teacher=str(args.teacher))


def train_head(student_cfg, head_overrides, tokens, probs, c_l, steps, seed, loss_cfg, lr):
    import dataclasses

    import torch

    from cleanmap_train.config import apply_overrides, from_dict, to_dict
    from cleanmap_train.distill.losses import distillation_loss
    from cleanmap_train.distill.student import HeadConfig

    torch.manual_seed(seed)
    head_cfg = from_dict(HeadConfig, apply_overrides(to_dict(student_cfg.head), [o.removeprefix("head.") for o in head_overrides]), source="--heads")
    cfg = dataclasses.replace(student_cfg, head=head_cfg)
    from cleanmap_train.distill.heads import TokenMLPHead, TokenTransformerHead

    n_tok, width = tokens.shape[1:]
    f = probs.shape[1]
    head = (TokenMLPHead(n_tok, width, f, head_cfg.hidden, head_cfg.dropout, norm=head_cfg.norm) if head_cfg.layers == 0 else
            TokenTransformerHead(n_tok, width, f, width=head_cfg.width, layers=head_cfg.layers,
                                 heads=head_cfg.heads, dropout=head_cfg.dropout))
    opt = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=0.01)
    warm = max(1, int(0.05 * steps))
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: (s + 1) / warm if s < warm else 0.5 * (1 + math.cos(math.pi * (s - warm) / max(1, steps - warm))))
    gen = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(tokens), generator=gen)
    pos = 0
    for _ in range(steps):
        if pos + 64 > len(order):
            order, pos = torch.randperm(len(tokens), generator=gen), 0
        idx = order[pos:pos + 64]
        pos += 64
        logits, clear = head(tokens[idx])
        loss = distillation_loss(logits, clear, probs[idx], c_l[idx], kd_ratio=1.0, temperature=loss_cfg.temperature,
                                 clarity_logit_weight=loss_cfg.clarity_logit_weight).loss
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(head.parameters(), 1.0)
        opt.step()
        sched.step()
    return cfg, head.eval()


def agreement(head, tokens, targets, scoring):
    import numpy as np
    import torch

    from cleanmap_train import confidence as conf
    from cleanmap_train.distill.stored import rows_from_stored
    from cleanmap_train.evaluation.agreement import student_agreement

    with torch.no_grad():
        logits, clear = head(tokens)
    probs = torch.softmax(logits.double(), -1).numpy()
    keys = targets.factor_keys
    s_rows = rows_from_stored(probs, conf.lane_clarity(clear.double()).numpy(), keys, scoring)
    t_rows = rows_from_stored(np.asarray(targets.distributions), np.asarray(targets.c_l), keys, scoring)
    return student_agreement(t_rows, s_rows, keys)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--teacher", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True, help="the training images (a saved dataset)")
    p.add_argument("--heldout", type=Path, required=True, help="held-out images (another seed)")
    p.add_argument("--extra", type=Path, nargs="*", default=[], help="unlabeled image sets added at the largest size")
    p.add_argument("--images", nargs="+", default=["1000", "2000", "all"], help="training images per point")
    p.add_argument("--steps", type=int, nargs="+", default=[1500])
    p.add_argument("--heads", nargs="+", default=["mlp512", "mlp1024", "tf1"], choices=sorted(HEADS))
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--cache-dir", type=Path, default=REPO / "runs" / "teacher_cache")
    p.add_argument("--out", type=Path, default=RESULTS / "student_heads.json")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    student, scoring, data, loss_cfg = load(args)
    tr_tok, tr_p, tr_c, _ = data["train"]
    ho_tok, _, _, ho_targets = data["heldout"]
    extras = [v for k, v in data.items() if k.startswith("extra:")]
    sizes = []
    for n in args.images:
        sizes.append(("all", len(tr_tok)) if n == "all" else (n, min(int(n), len(tr_tok))))
    results = []
    print("| head | images | steps | seconds | DPCS SRCC | min E[S] SRCC | S_L equal | upload equal |")
    print("|---|---|---|---|---|---|---|---|")
    points = [(h, label, n, s, False) for h in args.heads for label, n in sizes for s in args.steps]
    if extras:
        points += [(h, "all+extra", len(tr_tok), s, True) for h in args.heads for s in args.steps]
    for head_name, label, n, steps, with_extra in points:
        tok, pr, cl = tr_tok[:n], tr_p[:n], tr_c[:n]
        if with_extra:
            tok = torch.cat([tok, *[e[0] for e in extras]])
            pr = torch.cat([pr, *[e[1] for e in extras]])
            cl = torch.cat([cl, *[e[2] for e in extras]])
        t0 = time.perf_counter()
        _, head = train_head(student.config, HEADS[head_name], tok, pr, cl, steps, args.seed, loss_cfg, args.lr)
        secs = time.perf_counter() - t0
        a = agreement(head, ho_tok, ho_targets, scoring)
        row = {"head": head_name, "images": len(tok), "label": label, "steps": steps, "seconds": round(secs, 1), **a}
        results.append(row)
        print(f"| {head_name} | {len(tok)} ({label}) | {steps} | {secs:.0f} | {a['dpcs_srcc']:.3f} | "
              f"{a['min_factor_srcc']:.3f} | {a['s_l_equal']:.3f} | {a['upload_equal']:.3f} |", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"teacher": str(args.teacher), "data": str(args.data), "heldout": str(args.heldout),
                                    "extra": [str(e) for e in args.extra], "threads": args.threads,
                                    "data_note": "synthetic images of the repository's generator and degraded "
                                                 "copies of its fixture photos; not the paper's",
                                    "results": results}, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
