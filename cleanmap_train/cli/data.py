"""``cleanmap data {synth,degrade,import,validate,contact-sheet}``: make, import and check datasets.

Thin wrappers over :mod:`cleanmap_train.data`; every dataset is written with
``Dataset.save_to_disk`` plus a ``README.md`` dataset card, and its label histogram is printed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..atomic import atomic_dir
from ..data.conditions import CONDITIONS, DEFAULT_MIX, MIXES
from .data_output import command_line, prepare_out, save_dataset


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _size(text: str) -> int:
    v = _positive(text)
    if v < 16:
        raise argparse.ArgumentTypeError(f"image size must be at least 16, got {v}")
    return v


def register(sub) -> None:
    p = sub.add_parser("data", help="make, import, validate and look at datasets",
                       description="Make synthetic or degraded datasets, import fleet annotations, validate, view.")
    dsub = p.add_subparsers(dest="data_command", required=True, metavar="SUBCOMMAND")

    s = dsub.add_parser("synth", help="generate a labelled synthetic dataset")
    s.add_argument("--out", type=Path, required=True, help="output dataset directory")
    s.add_argument("--config", type=Path, default=None,
                   help="YAML with SynthConfig keys (n, seed, image_size, conditions, num_proc, mix); flags override it")
    s.add_argument("--n", type=_positive, default=None, help="number of images (required without --config)")
    s.add_argument("--seed", type=int, default=None, help="seed (same seed, same bytes; default 0)")
    s.add_argument("--image-size", type=_size, default=None, help="square image side in pixels (default 448)")
    s.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=None, metavar="COND",
                   help=f"conditions to generate (default all: {' '.join(CONDITIONS)})")
    s.add_argument("--num-proc", type=_positive, default=None, help="worker processes (same output; default 1)")
    s.add_argument("--mix", choices=tuple(MIXES), default=None,
                   help=f"condition frequencies and severities (default {DEFAULT_MIX}: every factor spread over "
                        "0..10 for training; natural: rare, mild extras)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    s.set_defaults(func=run_synth)

    d = dsub.add_parser("degrade", help="degrade real photos with lane masks into a labelled dataset")
    d.add_argument("--images", type=Path, required=True, help="folder of road photos")
    d.add_argument("--masks", type=Path, required=True, help="folder of lane masks (same file stems; non-zero = lane)")
    d.add_argument("--out", type=Path, required=True, help="output dataset directory")
    d.add_argument("--n-per-image", type=_positive, required=True, help="degraded variants per photo")
    d.add_argument("--seed", type=int, required=True, help="seed (same seed, same bytes)")
    d.add_argument("--image-size", type=_size, default=None, help="resize photos to a square of this side first")
    d.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=None, metavar="COND",
                   help="conditions to sample (default all)")
    d.add_argument("--mix", choices=tuple(MIXES), default=DEFAULT_MIX,
                   help=f"condition frequencies and severities (default {DEFAULT_MIX})")
    d.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    d.set_defaults(func=run_degrade)

    i = dsub.add_parser("import", help="import fleet annotations (JSONL or CSV)")
    i.add_argument("--annotations", type=Path, required=True, help="annotation file (.jsonl or .csv)")
    i.add_argument("--images-root", type=Path, required=True, help="folder the image paths are relative to")
    i.add_argument("--out", type=Path, required=True, help="output dataset directory")
    i.add_argument("--skip-invalid", action="store_true",
                   help="write the valid rows and list rejected ones in OUT/rejected.jsonl (default: stop)")
    i.add_argument("--allow-absolute-paths", action="store_true",
                   help="accept absolute image paths in the annotations (default: every path must lie "
                        "inside --images-root)")
    i.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    i.set_defaults(func=run_import)

    v = dsub.add_parser("validate", help="check a saved dataset against the schema")
    v.add_argument("dir", type=Path, help="dataset directory (save_to_disk format)")
    v.add_argument("--no-images", action="store_true", help="skip decoding every image")
    v.add_argument("--allow-absolute-paths", action="store_true",
                   help="accept rows that name their image by absolute path (default: an image given only "
                        "by its path must lie inside the dataset's folder)")
    v.set_defaults(func=run_validate)

    c = dsub.add_parser("contact-sheet", help="write a PNG grid of images to look at")
    c.add_argument("--out", type=Path, required=True, help="output PNG file")
    c.add_argument("--dataset", type=Path, default=None,
                   help="make the sheet from this saved dataset (default: from the generator)")
    c.add_argument("--image-size", type=_size, default=128, help="cell size in pixels (default 128)")
    c.add_argument("--seed", type=int, default=0, help="generator seed (default 0)")
    c.add_argument("--per-cell", type=_positive, default=2, help="scenes per condition and severity (default 2)")
    c.add_argument("--severities", type=int, nargs="+", default=None, metavar="S",
                   help="severities of the columns (default 0 2 4 6 8 10)")
    c.add_argument("--per-condition", type=_positive, default=8, help="with --dataset: images per condition")
    c.add_argument("--allow-absolute-paths", action="store_true",
                   help="with --dataset: accept rows that name their image by absolute path (default: an image "
                        "given only by its path must lie inside the dataset's folder)")
    c.set_defaults(func=run_contact_sheet)
    from .data_lanes import register_lane_imports

    register_lane_imports(dsub)


# --------------------------------------------------------------------------- commands
def run_synth(args) -> int:
    from ..config import ConfigError, from_dict, load_yaml
    from ..data.synth import SynthConfig, generate_from_config
    from . import UsageError

    try:
        data = load_yaml(args.config) if args.config else {}
        flags = {"n": args.n, "seed": args.seed, "image_size": args.image_size,
                 "conditions": args.conditions, "num_proc": args.num_proc, "mix": args.mix}
        data.update({k: v for k, v in flags.items() if v is not None})
        if "n" not in data:
            raise UsageError("--n is required (or give n in --config)")
        cfg = from_dict(SynthConfig, data, source=str(args.config) if args.config else "command line")
    except ConfigError as e:
        raise UsageError(str(e)) from None
    prepare_out(args.out, args.overwrite)
    t0 = time.perf_counter()
    ds = generate_from_config(cfg)
    seconds = time.perf_counter() - t0
    conds = list(cfg.conditions or CONDITIONS)
    cmd = command_line(["synth", "--out", args.out, "--n", cfg.n, "--seed", cfg.seed,
                        "--image-size", cfg.image_size, "--mix", cfg.mix, "--conditions", *conds])
    save_dataset(ds, args.out, kind="synthetic", command=cmd,
                 parameters={"n": cfg.n, "seed": cfg.seed, "image_size": cfg.image_size, "mix": cfg.mix,
                             "conditions": " ".join(conds)})
    print(f"generated in {seconds:.1f} s ({1000 * seconds / cfg.n:.1f} ms per image)")
    return 0


def run_degrade(args) -> int:
    from ..data.photos import PhotoError, degrade_photos, pair_images_and_masks
    from . import UsageError

    try:
        pairs = pair_images_and_masks(args.images, args.masks)
        prepare_out(args.out, args.overwrite)
        ds = degrade_photos(pairs, args.n_per_image, args.seed, args.conditions, args.image_size, mix=args.mix)
    except (PhotoError, ValueError) as e:
        raise UsageError(str(e)) from None
    cmd = command_line(["degrade", "--images", args.images, "--masks", args.masks, "--out", args.out,
                        "--n-per-image", args.n_per_image, "--seed", args.seed, "--mix", args.mix])
    save_dataset(ds, args.out, kind="degraded", command=cmd,
                 parameters={"photos": len(pairs), "n_per_image": args.n_per_image, "seed": args.seed,
                             "mix": args.mix, "image_size": args.image_size or "original",
                             "conditions": " ".join(args.conditions or CONDITIONS)})
    return 0


def run_import(args) -> int:
    from ..data.importers import AnnotationError, import_annotations, write_rejected
    from ..data.synth import rows_to_dataset
    from . import UsageError

    try:
        result = import_annotations(args.annotations, args.images_root, skip_invalid=args.skip_invalid,
                                    allow_absolute=args.allow_absolute_paths)
    except AnnotationError as e:
        for problem in e.problems[:-1]:
            print(problem, file=sys.stderr)
        last = e.problems[-1]
        hint = "; nothing was written" + (" (use --skip-invalid to import the valid rows)" if e.row_level else "")
        raise UsageError(f"{last}{hint}" if len(e.problems) == 1 else
                         f"{last}; {len(e.problems)} bad rows{hint}") from None
    prepare_out(args.out, args.overwrite)

    def reasons(folder: Path) -> None:  # into the folder that becomes --out (data_output.save_dataset)
        if result.rejected:
            write_rejected(result.rejected, folder / "rejected.jsonl")

    print(f"read {result.n_read} rows from {args.annotations}: imported {len(result.rows)}, "
          f"rejected {len(result.rejected)}" + (f" (reasons in {args.out / 'rejected.jsonl'})" if result.rejected else ""))
    if not result.rows:
        with atomic_dir(args.out) as folder:  # the reasons alone
            reasons(folder)
        raise UsageError(f"{args.annotations}: no valid rows to import (see {args.out / 'rejected.jsonl'})")
    ds = rows_to_dataset(result.rows)
    cmd = command_line(["import", "--annotations", args.annotations, "--images-root", args.images_root,
                        "--out", args.out] + (["--skip-invalid"] if args.skip_invalid else [])
                       + (["--allow-absolute-paths"] if args.allow_absolute_paths else []))
    save_dataset(ds, args.out, kind="fleet", command=cmd, also=reasons,
                 parameters={"annotations": args.annotations, "rows_read": result.n_read,
                             "rows_imported": len(result.rows), "rows_rejected": len(result.rejected)})
    return 0


def run_validate(args) -> int:
    import datasets

    from ..data.labels import histogram_table
    from ..data.schema import validate_dataset
    from . import UsageError

    if not args.dir.is_dir():
        raise UsageError(f"{args.dir}: no such dataset directory")
    try:
        ds = datasets.load_from_disk(str(args.dir))
    except Exception as e:  # noqa: BLE001 - datasets raises several types for a non-dataset folder
        raise UsageError(f"{args.dir}: not a saved dataset ({type(e).__name__}: {e})") from None
    if not isinstance(ds, datasets.Dataset):
        raise UsageError(f"{args.dir}: holds a DatasetDict; validate one split directory")
    problems = validate_dataset(ds, decode_images=not args.no_images, allow_absolute_paths=args.allow_absolute_paths)
    if problems:
        for p in problems[:-1]:
            print(f"{args.dir}: {p}", file=sys.stderr)
        raise UsageError(f"{args.dir}: {problems[-1]} ({len(problems)} problem(s) in all)")
    print(f"{args.dir}: valid, {len(ds)} rows" + ("" if args.no_images else ", all images decode"))
    print(histogram_table(ds))
    return 0


def run_contact_sheet(args) -> int:
    from ..data.contact_sheet import DEFAULT_SEVERITIES, dataset_sheet, generator_sheet, save_png
    from ..data.images import ImageDecodeError
    from . import UsageError

    if args.dataset is not None:
        import datasets

        try:
            ds = datasets.load_from_disk(str(args.dataset))
        except Exception as e:  # noqa: BLE001
            raise UsageError(f"--dataset {args.dataset}: not a saved dataset ({type(e).__name__}: {e})") from None
        try:
            sheet = dataset_sheet(ds, per_condition=args.per_condition, thumb=args.image_size,
                                  allow_absolute_paths=args.allow_absolute_paths)
        except ImageDecodeError as e:  # names the row
            raise UsageError(f"--dataset {args.dataset}: {e}") from None
        what = f"dataset {args.dataset}"
    else:
        sev = tuple(args.severities) if args.severities else DEFAULT_SEVERITIES
        bad = [s for s in sev if not 0 <= s <= 10]
        if bad:
            raise UsageError(f"--severities: {bad[0]} is outside 0..10")
        sheet = generator_sheet(severities=sev, per_cell=args.per_cell, image_size=args.image_size, seed=args.seed)
        what = f"the generator (seed {args.seed}, severities {' '.join(map(str, sev))})"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    try:
        save_png(sheet, args.out)
    except OSError as e:
        raise UsageError(str(e)) from None
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]} px) from {what}")
    return 0
