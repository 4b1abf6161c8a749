"""``cleanmap eval lane-questions``: a model's lane-question accuracy on an annotated dataset
(docs/method.md, "Lane pretraining"): QNS and FRM overall and per condition.

The model directory opens through the scorer registry (:func:`cleanmap_train.scoring.load_scorer`),
so any registered model type with a text head answers (the MLLM export, an ``hf_vlm`` directory);
one without (a distilled student) is refused, saying why."""

from __future__ import annotations

from pathlib import Path


def register_lane_questions(groups) -> None:
    """Add ``lane-questions`` to the ``cleanmap eval`` subcommands."""
    q = groups.add_parser(
        "lane-questions", help="lane-question accuracy (QNS, FRM) per condition",
        description="Ask a model directory the lane questions of every image of a dataset whose `lanes` "
                    "column answers them (each candidate answer scored from the logits, the most probable "
                    "one taken) and write question accuracy (QNS), frame accuracy (FRM, every question of an "
                    "image right) and each question's accuracy, overall and per `condition`, beside the "
                    "accuracy of always giving the most frequent answer.")
    q.add_argument("--model", type=Path, required=True, help="model directory with a text head (a cleanmap or hf_vlm export, or a training run's "
                   "final/); a distilled student, which reads no text, is refused")
    q.add_argument("--data", type=Path, required=True, help="dataset directory (save_to_disk) with a lanes column")
    q.add_argument("--out", type=Path, required=True,
                   help="output directory: lane_questions.json, lane_questions.md, answers.jsonl")
    q.add_argument("--split", default=None, help="split of a DatasetDict (default: its only or 'test' split)")
    q.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                   help="lane questions to ask (default all: see cleanmap_train.data.lane_questions)")
    q.add_argument("--max-rows", type=int, default=None, help="only the first N rows of the dataset")
    q.add_argument("--batch-size", type=int, default=8, help="images per forward pass (default 8)")
    q.add_argument("--device", default=None, help="torch device (default: the model's scoring config)")
    q.add_argument("--allow-absolute-paths", action="store_true",
                   help="read rows whose image is an absolute path (default: a row's bare image path must lie "
                        "inside the dataset's folder, as `cleanmap data validate` checks)")
    q.set_defaults(func=run_lane_questions)


def _dataset(path: Path, split: str | None):
    import datasets

    from . import UsageError

    if not path.is_dir():
        raise UsageError(f"--data {path}: no such dataset directory")
    try:
        ds = datasets.load_from_disk(str(path))
    except Exception as e:  # datasets raises several types for a directory it cannot read
        raise UsageError(f"--data {path}: not a dataset saved with save_to_disk: {e}") from None
    if isinstance(ds, datasets.DatasetDict):
        name = split or (next(iter(ds)) if len(ds) == 1 else "test")
        if name not in ds:
            raise UsageError(f"--data {path}: no split {name!r} (splits: {', '.join(ds)}); pass --split")
        ds = ds[name]
    elif split is not None:
        raise UsageError(f"--data {path}: a single dataset has no splits; drop --split")
    return ds


def run_lane_questions(args) -> int:
    from ..atomic import write_json, write_text
    from ..config import ConfigError
    from ..data.images import ImageDecodeError
    from ..data.lane_questions import LANE_QUESTION_TASKS, QUESTION_BY_TASK, reference_answers
    from ..data.schema import with_optional_columns
    from ..evaluation.lane_questions import lane_question_report, lane_question_table
    from ..jsonl import write_jsonl
    from ..scoring import load_scorer
    from ..scoring.model_dir import read_model_config
    from ..scoring.questions import NoTextHeadError, answer_dataset, question_scorer
    from . import UsageError

    tasks = tuple(args.tasks or LANE_QUESTION_TASKS)
    unknown = [t for t in tasks if t not in QUESTION_BY_TASK]
    if unknown:
        raise UsageError(f"--tasks: unknown lane question(s) {', '.join(unknown)}; known: {', '.join(LANE_QUESTION_TASKS)}")
    if args.batch_size < 1 or (args.max_rows is not None and args.max_rows < 1):
        raise UsageError("--batch-size and --max-rows must be >= 1")
    ds = with_optional_columns(_dataset(args.data, args.split))
    if args.max_rows is not None:
        ds = ds.select(range(min(args.max_rows, len(ds))))
    try:
        refs = reference_answers(ds.remove_columns("image"), tasks)
    except ValueError as e:
        raise UsageError(f"--data {args.data}: {e}") from None
    rows = [i for i, r in enumerate(refs) if r["answers"]]
    if not rows:
        raise UsageError(f"--data {args.data}: no row has a lanes annotation that answers {', '.join(tasks)}")
    try:  # a model_type nothing registers, an untrusted or unverified directory: the user's error
        scorer = load_scorer(args.model, device=args.device)
    except (ConfigError, FileNotFoundError) as e:
        raise UsageError(str(e)) from None
    try:
        questions = question_scorer(scorer, [QUESTION_BY_TASK[t] for t in tasks])
    except NoTextHeadError:
        model_type = read_model_config(args.model)["model_type"]
        raise UsageError(f"--model {args.model}: a {model_type} model has no text head (it predicts the factors' "
                         "score distributions directly, with no logits over answer tokens), so it cannot answer "
                         "the lane questions; pass an MLLM directory (a cleanmap or hf_vlm export)") from None
    try:
        predictions = answer_dataset(questions, ds, args.batch_size, rows=rows,
                                     allow_absolute=args.allow_absolute_paths)
    except ImageDecodeError as e:  # an undecodable image, a path out of the dataset's folder
        raise UsageError(f"--data {args.data} {e}") from None
    report = lane_question_report(refs, predictions)
    report = {"data": str(args.data), "model": str(args.model), **report}
    args.out.mkdir(parents=True, exist_ok=True)
    table = lane_question_table(report)
    write_json(args.out / "lane_questions.json", report)
    write_text(args.out / "lane_questions.md",
               f"# Lane questions\n\nModel `{args.model}` on `{args.data}` ({report['n_images']} images, "
               f"{report['n_questions']} questions). QNS: share of questions answered right; FRM: share of "
               f"images with every question right.\n\n{table}\n")
    write_jsonl(args.out / "answers.jsonl",
                ({"id": refs[i]["id"], "condition": refs[i]["condition"], "reference": refs[i]["answers"],
                  "predicted": {t: predictions[refs[i]["id"]][t] for t in refs[i]["answers"]}} for i in rows))
    print(table)
    print(f"wrote {args.out / 'lane_questions.json'}, {args.out / 'lane_questions.md'}, {args.out / 'answers.jsonl'}")
    return 0
