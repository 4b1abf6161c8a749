"""``cleanmap annotate``: human ratings with Label Studio (docs/annotation.md).

``config`` prints the labeling config of a factor set, ``tasks`` writes Label Studio tasks with
the scorer's answers as predictions, ``push`` fills a Label Studio project with them through its
REST API, ``import`` reads a Label Studio export back into
fleet-annotation rows with their raters and prints the raters' agreement. Thin: the work is in
:mod:`cleanmap_train.annotate`. Bad input is one line naming the file and the task (exit 2).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .. import atomic


def register(sub) -> None:
    p = sub.add_parser("annotate", help="human ratings with Label Studio: config, tasks, push, import",
                       description="Rate images in Label Studio with the scorer's answers filled in, and "
                                   "bring the ratings back (docs/annotation.md).")
    asub = p.add_subparsers(dest="annotate_command", required=True, metavar="SUBCOMMAND")

    c = asub.add_parser("config", help="the labeling config (XML) of a factor set",
                        description="One 0..10 control per factor (the paper's prompt as its header), the lane "
                                    "clarity and the scene description.")
    c.add_argument("--factors", default="clear_day",
                   help="factor set (all, clear_day, night, bad_weather) or comma-separated keys (default clear_day)")
    c.add_argument("--out", type=Path, help="write the config here (default: print it)")
    c.set_defaults(func=run_config)

    t = asub.add_parser("tasks", help="Label Studio tasks with the scorer's answers as predictions",
                        description="One task per scored image of a `cleanmap score --images DIR` output, its "
                                    "factor scores and lane clarity as a prediction.")
    t.add_argument("--scores", type=Path, required=True, help="a `cleanmap score` output (JSONL or Parquet)")
    t.add_argument("--images", type=Path, required=True,
                   help="the folder that was scored (the score ids are paths inside it)")
    t.add_argument("--out", type=Path, required=True, help="the tasks file to write (JSON, Label Studio's import)")
    t.add_argument("--factors", default="clear_day", help="the factor set of the labeling config (default clear_day)")
    t.add_argument("--order", choices=("uncertainty", "scores"), default="uncertainty",
                   help="uncertainty: the least sure images first (default); scores: the scores file's order")
    where = t.add_mutually_exclusive_group()
    where.add_argument("--document-root", type=Path,
                       help="Label Studio's LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT (default: --images); the "
                            "image URLs are local-files URLs relative to it")
    where.add_argument("--url-prefix", help="serve the images from URL-PREFIX/PATH instead of local files")
    version = t.add_mutually_exclusive_group()
    version.add_argument("--model", type=Path,
                         help="the model directory that scored: the predictions' model version is its fingerprint")
    version.add_argument("--model-version", help="the predictions' model version (default: the scores file's hash)")
    t.set_defaults(func=run_tasks, kept_on_write_failure=lambda args: f"no tasks were written to {args.out}")

    u = asub.add_parser("push", help="a Label Studio project with the tasks and their predictions (REST API)",
                        description="Create the project with the labeling config, add a local-files storage, "
                                    "import the tasks not yet there with their predictions and set the model "
                                    "version that prelabels them; pushing again adds nothing.")
    u.add_argument("--url", default=os.environ.get("LABEL_STUDIO_URL"),
                   help="Label Studio's address, e.g. http://localhost:8080 (default: $LABEL_STUDIO_URL)")
    u.add_argument("--token", default=os.environ.get("LABEL_STUDIO_API_KEY"),
                   help="a personal access token or a legacy token (default: $LABEL_STUDIO_API_KEY, which "
                        "keeps it out of the process list)")
    u.add_argument("--tasks", type=Path, required=True, help="the tasks file `cleanmap annotate tasks` wrote")
    labels = u.add_mutually_exclusive_group(required=True)
    labels.add_argument("--config", type=Path, help="the labeling config `cleanmap annotate config` wrote")
    labels.add_argument("--factors", help="make the labeling config of this factor set (as `annotate config`)")
    u.add_argument("--title", required=True, help="the project's title (a project with it is reused)")
    u.add_argument("--local-files-root", type=Path,
                   help="add a local-files storage for this folder (on the server's machine, inside its "
                        "LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT): the tasks' images are served from it")
    u.add_argument("--wait", type=float, default=0.0, metavar="SECONDS",
                   help="wait up to SECONDS for a Label Studio that is still starting (default 0)")
    u.set_defaults(func=run_push)

    i = asub.add_parser("import", help="a Label Studio export (JSON or JSON-MIN) into fleet-annotation rows",
                        description="Every submitted rating with its rater; several raters per image kept apart; "
                                    "their agreement (Krippendorff's alpha) printed and written.")
    i.add_argument("export", type=Path, help="Label Studio's JSON or JSON-MIN export")
    i.add_argument("--images-root", type=Path, required=True,
                   help="the folder the tasks' image paths are relative to (they must stay inside it)")
    i.add_argument("--out", type=Path, required=True,
                   help="the ratings folder (ratings.jsonl, raters/, provenance.jsonl, agreement.json); "
                        "an earlier import there is merged with")
    i.add_argument("--allow-absolute-paths", action="store_true", help="accept absolute image paths as they are")
    i.add_argument("--max-export-mb", type=float, default=512, help="refuse a larger export (default 512)")
    i.set_defaults(func=run_import, kept_on_write_failure=lambda args: f"every file in {args.out} is whole (each is "
                   "written atomically); rerun the import to bring them all up to date")


def run_config(args) -> int:
    from ..annotate.config import labeling_config
    from . import UsageError

    try:
        xml = labeling_config(_factors(args.factors))
    except ValueError as e:
        raise UsageError(f"--factors: {e}") from None
    if args.out is None:
        print(xml, end="")
    else:
        atomic.write_text(args.out, xml)
        print(f"wrote the labeling config of {args.factors} to {args.out}")
    return 0


def _factors(value: str) -> str | list[str]:
    """A factor set's name as it is, else the comma-separated factor keys."""
    from ..factors import FACTOR_SETS

    return value if value in FACTOR_SETS else [k.strip() for k in value.split(",") if k.strip()]


def run_tasks(args) -> int:
    from ..annotate.tasks import TaskError, make_tasks, model_fingerprint
    from . import UsageError

    try:
        version = model_fingerprint(args.model) if args.model else args.model_version
        made = make_tasks(args.scores, args.images, factors=_factors(args.factors), order=args.order,
                          document_root=args.document_root, url_prefix=args.url_prefix, model_version=version)
    except (TaskError, ValueError) as e:
        raise UsageError(str(e)) from None
    atomic.write_text(args.out, json.dumps(made.tasks, indent=1) + "\n")
    left = f"; {made.error_rows} error row(s) (unreadable images) left out" if made.error_rows else ""
    print(f"wrote {len(made.tasks)} task(s) to {args.out} (model version {made.model_version}, "
          f"order: {args.order}){left}")
    return 0


def run_push(args) -> int:
    from ..annotate.config import labeling_config
    from ..annotate.label_studio import LabelStudio, LabelStudioError
    from ..annotate.push import PushError, push, read_config, read_tasks
    from . import UsageError

    if not args.url:
        raise UsageError("--url: give Label Studio's address or set LABEL_STUDIO_URL")
    if not args.wait >= 0:
        raise UsageError(f"--wait must be >= 0, got {args.wait}")
    try:
        config = read_config(args.config) if args.config else labeling_config(_factors(args.factors))
        tasks, version = read_tasks(args.tasks)
        ls = LabelStudio(args.url, args.token or "")
        if args.wait:
            ls.wait_up(args.wait)
        done = push(ls, tasks, version, config, args.title, local_files_root=args.local_files_root)
    except (PushError, LabelStudioError, ValueError) as e:
        raise UsageError(str(e)) from None
    print(f"{ls.url}: project {args.title!r} (id {done.project_id}) "
          + ("created with the labeling config" if done.project_created else "already there, same labeling config"))
    if done.storage:
        print(f"local-files storage {Path(args.local_files_root).expanduser().resolve()}: {done.storage}")
    print(f"{done.imported} task(s) imported with {done.predictions} prediction(s); "
          f"{done.already_there} already in the project")
    if done.model_version:
        print(f"model version for prelabelling: {done.model_version} ({'set' if done.model_version_set else 'already set'})")
    else:
        print("the tasks carry no predictions: no model version set")
    print(f"{'open' if done.changed else 'nothing changed; open'} {ls.url}/projects/{done.project_id}/")
    return 0


def run_import(args) -> int:
    from ..annotate.agreement import agreement_table
    from ..annotate.export import ExportError, read_export
    from ..annotate.ratings import merge_export
    from . import UsageError

    if not args.max_export_mb > 0:
        raise UsageError(f"--max-export-mb must be > 0, got {args.max_export_mb}")
    try:
        export = read_export(args.export, max_bytes=int(args.max_export_mb * 2**20))
        counts = merge_export(export, args.images_root, args.out, allow_absolute=args.allow_absolute_paths)
    except ExportError as e:
        raise UsageError(str(e)) from None
    print(f"{args.export} ({export.form}): {export.tasks} task(s), {len(export.annotations)} submitted "
          f"rating(s); left out: {export.cancelled} cancelled (skipped), {export.unrated_tasks} task(s) unrated")
    print(f"{args.out}: {counts.added} added, {counts.updated} updated, {counts.unchanged} unchanged, "
          f"{counts.superseded} superseded (one rater twice on an image), {counts.kept} kept from earlier imports; "
          f"{len(counts.rows)} rating(s) in all")
    print(agreement_table(counts.agreement))
    return 0
