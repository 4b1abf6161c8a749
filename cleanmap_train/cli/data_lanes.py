"""``cleanmap data import-tusimple | import-culane | import-lane-masks``: lane-labelled photos into
a dataset whose ``lanes`` column answers the lane questions (docs/method.md, "Lane pretraining")."""

from __future__ import annotations

from pathlib import Path


def register_lane_imports(dsub) -> None:
    """Add the three lane-label importers to the ``cleanmap data`` subcommands."""
    t = dsub.add_parser("import-tusimple", help="import TuSimple lane labels (label_data.json)",
                        description="Import photos labelled in TuSimple's format (one JSON object per line: "
                                    "lanes, h_samples, raw_file) into a dataset with a lanes column.")
    t.add_argument("--labels", type=Path, nargs="+", required=True, help="TuSimple label file(s)")
    t.add_argument("--root", type=Path, required=True, help="folder the raw_file paths are relative to")
    _output_flags(t)
    t.set_defaults(func=run_import_tusimple)

    c = dsub.add_parser("import-culane", help="import CULane lane labels (.lines.txt) and test categories",
                        description="Import CULane photos (each with its .lines.txt beside it) into a dataset "
                                    "with a lanes column; with --categories the test category of each photo "
                                    "(normal, crowd, hlight, shadow, noline, arrow, curve, cross, night) "
                                    "becomes its condition.")
    c.add_argument("--root", type=Path, required=True, help="CULane root (the folder the list paths start in)")
    c.add_argument("--list", type=Path, default=None,
                   help="image list (list/test.txt, train_gt.txt ...; default: every photo of --categories)")
    c.add_argument("--categories", type=Path, default=None,
                   help="folder of the test category lists (list/test_split: test0_normal.txt ... test8_night.txt)")
    _output_flags(c)
    c.set_defaults(func=run_import_culane)

    m = dsub.add_parser("import-lane-masks", help="import photos with lane instance masks",
                        description="Import photos with lane instance masks (one non-zero value per lane, "
                                    "e.g. TuSimple's as LaneNet renders them), paired by file stem.")
    m.add_argument("--images", type=Path, required=True, help="folder of photos")
    m.add_argument("--masks", type=Path, required=True, help="folder of instance masks (same stems)")
    m.add_argument("--out", type=Path, required=True, help="output dataset directory")
    m.add_argument("--source", default="lane_masks", help="the rows' source column (default lane_masks)")
    m.add_argument("--condition", default=None, help="the rows' condition column (default null)")
    m.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    m.set_defaults(func=run_import_lane_masks)


def _output_flags(parser, *, max_rows: bool = True) -> None:
    """``--out``, ``--max-rows`` (optional) and ``--overwrite``, as every lane importer takes them."""
    parser.add_argument("--out", type=Path, required=True, help="output dataset directory")
    if max_rows:
        parser.add_argument("--max-rows", type=int, default=None, help="import only the first N photos")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")


def _finish(rows: list[dict], args, *, what: str, argv: list, parameters: dict) -> int:
    from ..data.synth import rows_to_dataset
    from . import UsageError
    from .data_output import command_line, prepare_out, save_dataset

    if not rows:
        raise UsageError(f"no photos to import from {what}")
    prepare_out(args.out, args.overwrite)
    flags = [x for k, v in (("--max-rows", getattr(args, "max_rows", None)),) if v is not None for x in (k, v)]
    save_dataset(rows_to_dataset(rows), args.out, kind="lanes",
                 command=command_line([*argv, "--out", args.out, *flags]), parameters=parameters)
    return 0


def _check_max_rows(args) -> None:
    from . import UsageError

    if args.max_rows is not None and args.max_rows < 1:
        raise UsageError(f"--max-rows must be >= 1, got {args.max_rows}")


def run_import_tusimple(args) -> int:
    from ..data.lane_importers import LaneLabelError, import_tusimple
    from . import UsageError

    _check_max_rows(args)
    for f in args.labels:
        if not f.is_file():
            raise UsageError(f"--labels {f}: no such file")
    try:
        rows = import_tusimple(args.labels, args.root, max_rows=args.max_rows)
    except LaneLabelError as e:
        raise UsageError(f"{e}; nothing was written") from None
    return _finish(rows, args, what=", ".join(map(str, args.labels)),
                   argv=["import-tusimple", "--labels", *args.labels, "--root", args.root],
                   parameters={"labels": ", ".join(map(str, args.labels)), "root": args.root, "rows": len(rows)})


def run_import_culane(args) -> int:
    from ..data.lane_importers import LaneLabelError, import_culane, read_culane_categories, read_culane_list
    from . import UsageError

    _check_max_rows(args)
    if args.list is None and args.categories is None:
        raise UsageError("give --list, --categories or both")
    try:
        categories = read_culane_categories(args.categories) if args.categories is not None else None
        if args.list is not None:
            if not args.list.is_file():
                raise UsageError(f"--list {args.list}: no such file")
            images, where = read_culane_list(args.list), str(args.list)
        else:
            images, where = sorted(categories), str(args.categories)
        images = images[:args.max_rows] if args.max_rows is not None else images
        rows = import_culane(args.root, images, categories=categories, where=where)
    except LaneLabelError as e:
        raise UsageError(f"{e}; nothing was written") from None
    opt = [x for k, v in (("--list", args.list), ("--categories", args.categories)) if v is not None for x in (k, v)]
    return _finish(rows, args, what=where, argv=["import-culane", "--root", args.root, *opt],
                   parameters={"root": args.root, "list": args.list, "categories": args.categories, "rows": len(rows)})


def run_import_lane_masks(args) -> int:
    from ..data.images import ImageDecodeError
    from ..data.lane_importers import LaneLabelError, instance_mask_row
    from ..data.photos import IMAGE_SUFFIXES
    from ..paths import PathOutsideRoot, refuse_links_out
    from . import UsageError

    for flag, d in (("--images", args.images), ("--masks", args.masks)):
        if not d.is_dir():
            raise UsageError(f"{flag} {d}: no such folder")
    masks = {p.stem: p for p in sorted(args.masks.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
    photos = [p for p in sorted(args.images.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES]
    try:
        refuse_links_out(args.images, photos)
        refuse_links_out(args.masks, masks.values(), what="mask")
    except PathOutsideRoot as e:
        raise UsageError(f"{e} (a link out of the folder is not followed)") from None
    unpaired = [p.name for p in photos if p.stem not in masks]
    if unpaired:
        raise UsageError(f"--masks {args.masks}: no mask for {', '.join(unpaired[:5])}"
                         + (f" and {len(unpaired) - 5} more" if len(unpaired) > 5 else ""))
    try:
        rows = [instance_mask_row(p, masks[p.stem], p.name, args.source, args.condition) for p in photos]
    except (LaneLabelError, ImageDecodeError) as e:
        raise UsageError(f"{e}; nothing was written") from None
    opt = ["--source", args.source] + (["--condition", args.condition] if args.condition else [])
    return _finish(rows, args, what=str(args.images),
                   argv=["import-lane-masks", "--images", args.images, "--masks", args.masks, *opt],
                   parameters={"images": args.images, "masks": args.masks, "rows": len(rows)})
