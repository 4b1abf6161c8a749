"""A distilled student judged by the maps it picks: the fusion protocol with the teacher's and the
student's confidences over several seeds.

    python eval/student_fusion.py --teacher TEACHER_EXPORT --student STUDENT_EXPORT [STUDENT2 ...] \
        --seeds 0 1 2 [--n-link-areas 6 --maps-per-area 5 --images-per-map 10] [--out eval/results/student_fusion.json]

Each traversal's images are rendered at their quality level (``cleanmap_train.fusion.model_confidence``,
seeded by the traversal, so every source sees the same pixels) and scored by each model with the
teacher's scoring config; the same link areas of the Lanelet2 fixture map (or ``--map``) go through
the same selection policies, ICP and DBSCAN (:func:`cleanmap_train.fusion.compare_sources.compare_sources`).
Reported per policy: each source's mean AME with the 95 % bootstrap interval over seeds x link
areas, the share of units whose seq-k pick equals the teacher's, the mean overlap of the picks,
the paired AME difference and whether the student's AME lies inside the teacher's interval. The
local maps are simulated (data_cards/crowdsourcing_simulator.md); the map is real.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "eval" / "results"
DEFAULT_MAP = REPO / "fixtures" / "real_maps" / "lanelet2_karlsruhe" / "mapping_example.osm"


#: The smallest render side a model reads (the MLLM's vision.image_size rule).
MIN_IMAGE_SIZE = 8


def teacher_image_size(teacher: Path) -> int:
    """The teacher's input side (its config.json ``vision.image_size``): the side images are rendered at."""
    from cleanmap_train.config import read_json

    try:
        data = read_json(teacher / "config.json")
    except ValueError as e:
        raise SystemExit(str(e)) from None
    size = (data.get("vision") or {}).get("image_size") if isinstance(data, dict) else None
    if not isinstance(size, int) or isinstance(size, bool):
        raise SystemExit(f"{teacher}/config.json: no vision.image_size; pass --image-size")
    return size


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--teacher", type=Path, required=True, help="exported teacher directory")
    p.add_argument("--student", type=Path, nargs="+", required=True,
                   help="student directories (torch export or ONNX float32 / int8), each compared with the teacher")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="fusion seeds (default 0 1 2)")
    p.add_argument("--map", type=Path, default=DEFAULT_MAP, help="Lanelet2 map (default: the Karlsruhe fixture)")
    p.add_argument("--n-link-areas", type=int, default=6)
    p.add_argument("--maps-per-area", type=int, default=5)
    p.add_argument("--images-per-map", type=int, default=10)
    p.add_argument("--image-size", type=int, default=None, help="render side (default: the teacher's input)")
    p.add_argument("--threads", type=int, default=1, help="torch / onnxruntime intra-op threads (default 1)")
    p.add_argument("--out", type=Path, default=RESULTS / "student_fusion.json", help="JSON output")
    args = p.parse_args(argv)
    for flag, value, low in (("--n-link-areas", args.n_link_areas, 1), ("--maps-per-area", args.maps_per_area, 1),
                             ("--images-per-map", args.images_per_map, 1), ("--threads", args.threads, 1)):
        if value < low:
            p.error(f"{flag} must be >= {low}, got {value}")
    if args.image_size is not None and args.image_size < MIN_IMAGE_SIZE:
        p.error(f"--image-size must be >= {MIN_IMAGE_SIZE} px, got {args.image_size}")
    if any(s < 0 for s in args.seeds):
        p.error(f"--seeds must be >= 0, got {' '.join(map(str, args.seeds))}")
    for flag, d in [("--teacher", args.teacher)] + [("--student", d) for d in args.student]:
        if not (d / "config.json").is_file():
            p.error(f"{flag} {d}: not a model directory (no config.json)")
    if not args.map.is_file():
        p.error(f"--map {args.map}: no such map file")

    import torch

    torch.set_num_threads(args.threads)
    from cleanmap_train.config import ConfigError
    from cleanmap_train.fusion.compare_sources import compare_sources, comparison_markdown
    from cleanmap_train.fusion.model_confidence import ModelConfidence
    from cleanmap_train.scoring import ScoringConfig, load_scorer

    size = args.image_size or teacher_image_size(args.teacher)
    try:  # a directory that cannot be opened (untrusted, malformed, unregistered): one line
        config = ScoringConfig.for_directory(args.teacher, batch_size=32)
        sources = {"teacher": ModelConfidence(load_scorer(args.teacher, config=config, device="cpu"), size)}
        for d in args.student:
            sources[f"student {d}"] = ModelConfidence(load_scorer(d, config=config, device="cpu"), size)
    except (ConfigError, FileNotFoundError) as e:
        raise SystemExit(f"student_fusion: {e}") from None
    print(f"{len(args.seeds)} seed(s) x {args.n_link_areas} link areas x {args.maps_per_area} traversals x "
          f"{args.images_per_map} images at {size} px, scored by {len(sources)} models ...", file=sys.stderr)
    t = time.perf_counter()
    result = compare_sources(args.map, sources, seeds=args.seeds, n_link_areas=args.n_link_areas,
                             maps_per_area=args.maps_per_area, images_per_map=args.images_per_map)
    result = {"benchmark": "student vs teacher: the maps each picks", "teacher": str(args.teacher),
              "students": [str(d) for d in args.student], "image_size": size, "seconds": round(time.perf_counter() - t, 1),
              "data": (f"link areas of {args.map.name} (real lane geometry) with simulated local maps, images rendered "
                       f"by cleanmap_train.data.synth at each traversal's quality; seeds {args.seeds}; not the paper's data"),
              **{k: v for k, v in result.items() if k != "rows"}}
    print("\n".join(comparison_markdown(result)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
