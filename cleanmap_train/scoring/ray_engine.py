"""``cleanmap score --engine ray``: score on a local Ray or a Ray cluster, every id written once.

:func:`score_on_ray` keeps the one-machine scorer's guarantees (:mod:`.runner`, :mod:`.writer`) and
moves the work onto a pool of Ray actors:

* this process, the *driver*, opens the inputs (:func:`.manifest.open_score_inputs`: the containment
  rules of :mod:`.inputs` for every path read from a file), holds the output's lock
  (:mod:`cleanmap_train.locks`) and reads the ids already written (:func:`.writer.scan_output_ids`);
  only the ids still to do (and those whose only row is an error row) go to Ray;
* the driver sends them, ``batch_size`` images at a time (id, image path or dataset row), to a pool
  of :class:`ScoringActor`\\ s, keeping :data:`IN_FLIGHT_PER_ACTOR` batches queued on each and the
  next batch for the actor that finished one; each actor opens the model directory once with
  :func:`.loaders.load_scorer` (the MLLM, the PyTorch or the ONNX student: whatever its
  ``model_type`` registers), decodes its images itself (decoding runs in parallel, on the nodes)
  and returns one JSON row per image, an unreadable image as an error row naming it;
* the driver appends each finished batch to the output's journal (:class:`.writer.JournalWriter`,
  flushed per batch), the one writer of the output, and at the end merges it into ``out_file``
  (:func:`.writer.merge_shards`: JSONL, or Parquet by the suffix, written atomically).

What keeps every id exactly once when something dies:

* *at least once* within a run comes from Ray: the actors are created with ``max_restarts=-1``
  and ``max_task_retries=-1``, so a killed actor is started again (on the same or another node) and
  reruns the batches it held; a batch whose result never reached the driver was never written;
* *at most once* comes from the journal: the driver writes a row only for an id it has not written
  in this run, and a rerun skips every id already in the output or its journal, so a killed driver
  (or a run stopped by an error Ray gives up on) leaves the finished batches, and the same command
  scores only what is missing; a cut-short last line is dropped and its image scored again.

Images and the model directory are read by the actors, so on a cluster both must be at the same path
on every node (a shared file system); an image path is sent to the actors made absolute, so an
error row names it by its absolute path. Ray is the optional extra ``cleanmap_train[ray]``,
imported only by this engine (:func:`cleanmap_train.ray_cluster.ray_session` starts or joins it).

The pool is driven here with Ray core (``ray.remote`` actors, ``ray.wait``) rather than Ray Data's
``map_batches``: the driver needs each batch's rows to journal them, and in a trial on this 2-core
machine Ray Data's executor, on top of the same actors, was the slower of the two.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from .inputs import ImageInputs, InputItem
from .runner import ScoreSummary, _collate, _Decoded
from .settings import ScoringConfig
from .writer import JournalWriter, OutputError, journal_path, merge_shards, scan_output_ids

#: Batches queued on each actor: one scoring, one waiting (so that no actor idles between batches).
IN_FLIGHT_PER_ACTOR = 2


class ScoringActor:
    """One actor of the pool: opens the model directory once, then scores the batches the driver
    sends it (:meth:`score`)."""

    def __init__(self, model_dir: str, config: ScoringConfig, images: ImageInputs, threads: int = 1,
                 gpus: float = 0):
        from .loaders import load_scorer

        try:
            import torch
        except ImportError:  # the ONNX student's runtime, without torch
            pass
        else:
            torch.set_num_threads(threads)
        device = config.device if config.device != "auto" else ("cuda" if gpus > 0 else "cpu")
        self.scorer = load_scorer(model_dir, config=config, device=device)
        self.scorer = _with_threads(self.scorer, model_dir, config, device, threads)
        self.transform = getattr(self.scorer, "image_transform", None)
        self.images = images

    def score(self, batch: list[tuple[str, str, int]]) -> list[str]:
        """``(id, absolute image path or "", dataset row or -1)`` per image -> each image's row as
        one JSON line, in the batch's order."""
        items = [InputItem(i, path=Path(p) if p else None, row=r if r >= 0 else None) for i, p, r in batch]
        decoded = _Decoded(self.images, items, self.transform)
        ids, pixels, failed = _collate([decoded[k] for k in range(len(decoded))])
        rows = batch_rows(self.scorer, ids, pixels, failed, self.transform is not None)
        return [json.dumps(r, separators=(",", ":")) for r in rows]


def _with_threads(scorer, model_dir: str, config: ScoringConfig, device: str, threads: int):
    """A scorer that opens its own runtime's threads (the ONNX student: onnxruntime's default is every
    core, so actors that share a node would spin against each other) opened again with ``threads``
    through its ``with_threads``; any other scorer as it is (torch's threads are set above)."""
    reopen = getattr(scorer, "with_threads", None)
    return reopen(threads) if callable(reopen) else scorer


def batch_rows(scorer, ids: list[str], pixels, failed: list[str | None], transformed: bool) -> list[dict]:
    """The rows of one collated batch, as the one-process runner writes them: the scorer's row of
    each readable image, ``{"id", "error"}`` for each unreadable one, in the batch's order."""
    scored = iter(())
    if len(pixels):
        scored = iter(scorer.score_pixel_values(pixels) if transformed else scorer.score_images(pixels))
    return [{"id": i, "error": e} if e is not None else {"id": i, **next(scored)}
            for i, e in zip(ids, failed, strict=True)]


def _ray_items(todo: list[InputItem]) -> list[tuple[str, str, int]]:
    """What an actor gets per image: id, absolute image path ("" for a dataset row), dataset row (-1 for a file)."""
    return [(it.id, str(it.path.absolute()) if it.path is not None else "", it.row if it.row is not None else -1)
            for it in todo]


def _loader(inputs: ImageInputs) -> ImageInputs:
    """What an actor needs to decode any item of ``inputs``: its dataset and folder rules, no item list."""
    return ImageInputs([], inputs.source, inputs._dataset, root=inputs.root, allow_absolute=inputs.allow_absolute)


def resolve_actors(actors: int | str, resources: dict, cpus: float, gpus: float) -> int:
    """``actors`` (a count, or ``auto``: as many as the cluster's CPUs, or GPUs, hold at the
    per-actor ``cpus`` / ``gpus``; at least 1)."""
    if actors != "auto":
        return int(actors)
    if gpus > 0:
        return max(1, int(resources.get("GPU", 0) // gpus))
    return max(1, int(resources.get("CPU", 1) // cpus)) if cpus > 0 else 1


def check_resources(actors: int | str, cpus: float, gpus: float) -> None:
    from ..ray_cluster import EngineError

    if actors != "auto" and (isinstance(actors, bool) or not isinstance(actors, int) or actors < 1):
        raise EngineError(f"actors must be an integer >= 1 or 'auto', got {actors!r}")
    for name, value in (("CPUs", cpus), ("GPUs", gpus)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise EngineError(f"{name} per actor must be a number >= 0, got {value!r}")
    if cpus == 0 and gpus == 0:
        raise EngineError("an actor needs some CPU or GPU (both per-actor counts are 0)")


def score_on_ray(model_dir: str | Path, source, out_file: str | Path, *, config: ScoringConfig | None = None,
                 actors: int | str = "auto", actor_cpus: float = 1, actor_gpus: float = 0,
                 address: str | None = None, num_cpus: int | None = None, threads: int = 1,
                 allow_absolute_paths: bool = False, progress: bool = True) -> ScoreSummary:
    """Score the images of ``source`` with the model directory ``model_dir`` into ``out_file`` on Ray.

    Args:
        model_dir: a model directory of any registered ``model_type``, at this path on every node.
        source: what :func:`.manifest.open_score_inputs` opens (a folder, a file list, a saved
            dataset, a Parquet or JSONL manifest, a ``datasets.Dataset``, a list of paths).
        out_file: the output (JSONL, or Parquet if it ends in .parquet); rows already in it are kept.
        config: the :class:`ScoringConfig` (default: the directory's ``scoring_config.json``).
        actors: the pool's size, or ``auto`` (the cluster's CPUs / ``actor_cpus``, or its GPUs /
            ``actor_gpus``); each actor holds one copy of the model.
        actor_cpus, actor_gpus: the Ray resources of each actor (with ``device: auto``, an actor with
            a GPU scores on ``cuda``, one without on the CPU).
        address: the Ray cluster to join (``auto``, ``HOST:6379``, ``ray://HOST:10001``); None: the
            Ray session already open in this process, else a new local Ray of ``num_cpus`` CPUs.
        threads: each actor's torch intra-op threads.
    Returns:
        a :class:`~.runner.ScoreSummary`; ``seconds`` runs from the pool's start (the actors'
        start and model loading included) to the merged output.
    Raises:
        ConfigError: the directory's ``model_type`` has no registered scorer (before Ray starts);
        cleanmap_train.ray_cluster.EngineError: Ray is not installed or cannot start, bad
            resources, or the pool failed (the rows of the finished batches are kept: rerun);
        InputError, OutputError, OutputLocked: as :func:`.runner.score_dataset`.
    """
    from ..locks import locked_output
    from ..ray_cluster import check_engine
    from .loaders import read_model_config, registered_model_types, scorer_loader
    from .manifest import open_score_inputs

    check_engine("ray", address, num_cpus)
    check_resources(actors, actor_cpus, actor_gpus)
    model_type = read_model_config(model_dir)["model_type"]
    if model_type not in registered_model_types():  # refused here, not by every actor
        scorer_loader(model_type, str(Path(model_dir) / "config.json"))
    config = config or ScoringConfig.for_directory(model_dir)
    inputs = open_score_inputs(source, allow_absolute_paths=allow_absolute_paths)
    out = Path(out_file)
    with locked_output(out):
        found = scan_output_ids(out)
        wanted = tuple(sorted(config.factor_keys))
        if found.factor_keys is not None and found.factor_keys != wanted:
            raise OutputError(f"{out}: rows were written with factors {list(found.factor_keys)}, this run scores "
                              f"{list(wanted)}; use the same --factors-set or another --out")
        todo = [item for item in inputs if item.id not in found.ids or item.id in found.error_ids]
        retried = sum(item.id in found.error_ids for item in todo)
        t0 = time.perf_counter()
        scored = errors = 0
        if todo:
            scored, errors = _run_pool(Path(model_dir).absolute(), config, inputs, todo, journal_path(out),
                                       actors=actors, actor_cpus=actor_cpus, actor_gpus=actor_gpus,
                                       address=address, num_cpus=num_cpus, threads=threads, progress=progress)
        rewrite = bool(found.error_ids)
        merged = merge_shards(out, rewrite=rewrite)
        duplicates = () if merged["merged_shards"] or rewrite else found.duplicates
    return ScoreSummary(str(out), len(inputs), len(inputs) - len(todo), scored, errors, merged["rows"],
                        len(duplicates), duplicates[:5], round(time.perf_counter() - t0, 3), retried)


def _run_pool(model_dir: Path, config: ScoringConfig, inputs: ImageInputs, todo: list[InputItem], journal: Path,
              *, actors, actor_cpus, actor_gpus, address, num_cpus, threads, progress) -> tuple[int, int]:
    """Score ``todo`` on the actor pool, appending each finished batch to ``journal``; (scored, errors).

    Each actor has at most :data:`IN_FLIGHT_PER_ACTOR` batches queued; the next batch goes to the
    actor that finished one. The actors restart when killed and rerun the calls they held
    (``max_restarts=-1``, ``max_task_retries=-1``)."""
    from tqdm.auto import tqdm

    from ..ray_cluster import EngineError, ray_error_cause, ray_session

    items = _ray_items(todo)
    batches = [items[i:i + config.batch_size] for i in range(0, len(items), config.batch_size)]
    scored = errors = 0
    with ray_session(address, num_cpus) as ray:
        size = min(resolve_actors(actors, ray.cluster_resources(), actor_cpus, actor_gpus), len(batches))
        remote = ray.remote(num_cpus=actor_cpus, num_gpus=actor_gpus, max_restarts=-1,
                            max_task_retries=-1)(ScoringActor)
        images = ray.put(_loader(inputs))  # held here while the actors may restart from it
        pool = [remote.remote(str(model_dir), config, images, threads, actor_gpus) for _ in range(size)]
        pending: dict = {}
        following = iter(range(len(batches)))

        def send(actor: int) -> None:
            b = next(following, None)
            if b is not None:
                pending[pool[actor].score.remote(batches[b])] = actor

        for actor in range(size):
            for _ in range(IN_FLIGHT_PER_ACTOR):
                send(actor)
        written: set[str] = set()
        bar = tqdm(total=len(todo), desc=f"scoring on {size} Ray actors", unit="img", disable=not progress)
        try:
            with JournalWriter(journal) as writer:
                while pending:
                    (ref,), _ = ray.wait(list(pending), num_returns=1)
                    actor = pending.pop(ref)
                    try:
                        lines = ray.get(ref)
                    except ray.exceptions.RayError as e:
                        raise EngineError(f"scoring on Ray stopped after {len(written)} of {len(todo)} images ("
                                          f"{type(e).__name__}: {ray_error_cause(e)}); their rows are kept in {journal}, "
                                          "rerun the same command to score the rest") from None
                    rows = [r for r in map(json.loads, lines) if r["id"] not in written]
                    writer.write(rows)  # flushed: a killed driver keeps every finished batch
                    written.update(r["id"] for r in rows)
                    failed = sum("error" in r for r in rows)
                    scored, errors = scored + len(rows) - failed, errors + failed
                    bar.update(len(rows))
                    send(actor)
        finally:
            bar.close()
            for actor in pool:
                ray.kill(actor)
    return scored, errors
