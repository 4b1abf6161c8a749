"""Real photos: does the lane-specific scorer beat generic image measures? (docs/method.md, "Evaluation")

    python eval/real_photo_peers.py --model runs/demo/model --out eval/results/real_photo_peers/demo

Takes the held-out side of the real photos' fixed split (``--root``/split.json; a recipe trains
only on the other side), writes each photo at ``--max-side`` as it is and degraded by the demo's
real-photo operators (night, rain, fog, glare, snow at severities 3-6 and 9;
``cleanmap_train.demo.real_photos.make_images``), scores every image with the scorer directory
(``cleanmap_train.scoring.load_scorer``) and compares the model's visibility measures (S_L, E[S]
of the visibility prompt, DPCS) and the generic peers (RMS contrast, sharpness, negated
brightness; ``cleanmap_train.evaluation.peers``) with the visibility label measured at each
photo's lane mask at the scorer's input size (``cleanmap_train.data.copy_labels``): SRCC as they
are, with every copy and at severities 3-6, and the share of clear-above-degraded pairs at 3-6. Writes ``OUT/report.json``,
``OUT/report.md``, ``OUT/scores.jsonl`` and the images under ``OUT/images``. Public fixture
photos (data_cards/real_fixtures.md); none of these numbers is the paper's.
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
    p.add_argument("--root", default=None, help="real photos and their split.json (default fixtures/real_images)")
    p.add_argument("--out", type=Path, default=Path("eval/results/real_photo_peers"), help="output directory")
    p.add_argument("--max-photos", type=int, default=None, help="use N held-out photos, evenly spaced (default all)")
    p.add_argument("--max-side", type=int, default=None, help="longest side of the scored photos (default 640)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from cleanmap_train.data.real_split import heldout_photos
    from cleanmap_train.demo.config import RealPhotoSettings, resolve_path
    from cleanmap_train.demo.real_checks import input_size
    from cleanmap_train.demo.real_peers import real_photo_peer_report
    from cleanmap_train.demo.real_photos import MODERATE, make_images, score_images, select_photos
    from cleanmap_train.evaluation.peers import real_photo_markdown
    from cleanmap_train.evaluation.report import write_report_files
    from cleanmap_train.scoring import ScoringConfig, load_scorer

    settings = RealPhotoSettings(**{k: v for k, v in (("root", args.root), ("max_photos", args.max_photos),
                                                       ("max_side", args.max_side)) if v is not None})
    photos = select_photos(heldout_photos(resolve_path(settings.root)), settings.max_photos)
    t0 = time.perf_counter()
    clear, copies, copy_paths = make_images(settings, photos, args.out / "images")
    scorer = load_scorer(args.model, ScoringConfig.for_directory(args.model, batch_size=args.batch_size))
    rows = score_images(scorer, {**clear, **copy_paths}, args.out / "scores.jsonl")
    rep = real_photo_peer_report(photos, clear, copies, copy_paths, rows, max_side=settings.max_side,
                                 moderate=MODERATE, n_resamples=args.bootstrap_resamples, input_size=input_size(scorer))
    seconds = time.perf_counter() - t0
    rep.update(model=str(args.model), root=settings.root, n_scored=len(rows), seconds=round(seconds, 1),
               degradations=settings.degradations, severities=list(settings.severities))
    md = real_photo_markdown(rep)
    md = md.replace("\n\n", f"\n\nModel `{args.model}`; {len(photos)} held-out photos of `{settings.root}`; "
                              f"{len(copies)} degraded copies at severities {list(settings.severities)}.\n\n", 1)
    json_path, md_path = write_report_files(args.out, rep, md)
    print(md)
    print(f"{len(rows)} images in {seconds:.0f} s; wrote {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
