"""The frozen teacher and its on-disk cache of score distributions (docs/method.md, "Answer scoring from logits").

The teacher is any exported scorer directory (``cleanmap export``), opened with
:func:`cleanmap_train.scoring.load_scorer` in inference mode. For every image it gives one row:
per factor the 11-way distribution P(S_f = i) in the stored orientation, and C_L. These are
computed once per image and cached, so a resumed run or a second epoch never runs the teacher
again (it is not even loaded when every image is cached).

Cache layout (safetensors, no pickles)::

    CACHE_DIR/teacher-<fingerprint[:16]>/teacher.json           what the teacher is
    CACHE_DIR/teacher-<fingerprint[:16]>/data-<dataset key>/part-00000.safetensors ...

Each part holds ``distributions`` (n, F, 11) float64 and ``c_l`` (n,) float64, with the image
ids, factor keys and both keys in its metadata. The teacher fingerprint is a SHA-256 over every
file of the teacher directory and the scoring settings that change the distributions (factor
set, dtype); the dataset key is the dataset's fingerprint (stable for a ``save_to_disk``
directory and splits made from it with a seed). Parts are written atomically (temporary file,
then rename), so an interrupted fill resumes with the images it had finished.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load_file, save_file
from tqdm.auto import tqdm

from ..atomic import write_json
from ..data.images import DatasetImages
from ..factors import NUM_ANSWERS
from ..hashing import update_with_directory
from ..jsonl import parse_json
from ..paths import open_regular
from ..scoring.loaders import load_scorer
from ..scoring.settings import ScoringConfig
from .targets import TeacherTargets

__all__ = ["TeacherCache", "TeacherCacheError", "TeacherTargets", "CacheStats", "teacher_fingerprint", "dataset_key"]

PART_SIZE = 256
TEACHER_INFO = "teacher.json"
#: Files of a model directory that do not change what it computes.
_IGNORED_FILES = ("export_info.json",)


class TeacherCacheError(ValueError):
    """A cache file is corrupt or belongs to another teacher / dataset; the message names the file."""


def teacher_fingerprint(directory: str | Path, config: ScoringConfig) -> str:
    """SHA-256 over the teacher directory's files (path + bytes) and the settings that change its output."""
    d = Path(directory)
    if not d.is_dir():
        raise FileNotFoundError(f"teacher {d}: no such model directory")
    h = hashlib.sha256()
    h.update(json.dumps({"factor_keys": list(config.factor_keys), "dtype": config.dtype}, sort_keys=True).encode())
    return update_with_directory(h, d, skip=_IGNORED_FILES).hexdigest()


def dataset_key(dataset) -> str:
    """The cache key of a ``datasets.Dataset``: its fingerprint (stable across runs when loaded from disk)."""
    fp = getattr(dataset, "_fingerprint", None)
    if not fp:
        raise ValueError("dataset has no fingerprint; pass dataset_key explicitly")
    return str(fp)


@dataclass(frozen=True)
class CacheStats:
    """How a :meth:`TeacherCache.targets` call got its rows: ``reused`` from disk, ``computed`` now."""

    reused: int
    computed: int
    teacher_loaded: bool
    directory: str

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class TeacherCache:
    """The teacher's distributions per image, computed once and kept on disk.

    Args:
        teacher_dir: an exported scorer directory.
        cache_dir: the cache root (see the module docstring for the layout).
        scoring_config: which factors the teacher scores (default: its ``scoring_config.json``).
        device: where the teacher runs when something must be computed.
        batch_size: teacher images per forward (default: the scoring config's).
    """

    def __init__(self, teacher_dir: str | Path, cache_dir: str | Path, *, scoring_config: ScoringConfig | None = None,
                 device=None, batch_size: int | None = None):
        self.teacher_dir = Path(teacher_dir)
        if not (self.teacher_dir / "config.json").is_file():
            raise FileNotFoundError(f"teacher {self.teacher_dir}: not a model directory (no config.json)")
        config = scoring_config or ScoringConfig.for_directory(self.teacher_dir)
        if batch_size is not None:
            config = dataclasses.replace(config, batch_size=batch_size)
        self.config = config
        self.device = device
        self.factor_keys = config.factor_keys
        self.fingerprint = teacher_fingerprint(self.teacher_dir, config)
        self.root = Path(cache_dir) / f"teacher-{self.fingerprint[:16]}"
        self._scorer = None

    @property
    def teacher_loaded(self) -> bool:
        return self._scorer is not None

    def scorer(self):
        """The teacher scorer, opened on first use (frozen, eval mode)."""
        if self._scorer is None:
            self._scorer = load_scorer(self.teacher_dir, self.config, device=self.device)
            model = getattr(self._scorer, "model", None)
            if isinstance(model, torch.nn.Module):
                model.eval().requires_grad_(False)
        return self._scorer

    def release(self) -> None:
        """Drop the teacher (its memory is freed once nothing else refers to it)."""
        self._scorer = None
        if torch.cuda.is_available():
            torch.cuda.empty_cache()

    # ------------------------------------------------------------------ disk
    def _data_dir(self, key: str) -> Path:
        return self.root / f"data-{hashlib.sha256(key.encode()).hexdigest()[:16]}"

    def _read_parts(self, directory: Path, key: str) -> dict[str, tuple[np.ndarray, float]]:
        found: dict[str, tuple[np.ndarray, float]] = {}
        for part in sorted(directory.glob("part-*.safetensors")):
            try:  # a regular file (a FIFO is refused, not waited on); its metadata through the JSON reader
                open_regular(part, what="teacher-cache part").close()
                with safe_open(str(part), framework="numpy") as f:
                    meta = f.metadata() or {}
                arrays = load_file(str(part))
                ids = parse_json(meta["ids"])
                keys = tuple(parse_json(meta["factor_keys"]))
            except (SafetensorError, OSError, KeyError, json.JSONDecodeError, ValueError) as e:
                raise TeacherCacheError(f"{part}: corrupt teacher-cache part ({e}); delete it to recompute") from None
            if meta.get("teacher_fingerprint") != self.fingerprint or meta.get("dataset_key") != key:
                raise TeacherCacheError(f"{part}: written for another teacher or dataset; delete it")
            if keys != self.factor_keys:
                raise TeacherCacheError(f"{part}: factors {list(keys)} differ from the teacher's {list(self.factor_keys)}")
            dist, c_l = arrays.get("distributions"), arrays.get("c_l")
            if (dist is None or c_l is None or dist.shape != (len(ids), len(keys), NUM_ANSWERS)
                    or c_l.shape != (len(ids),)):
                raise TeacherCacheError(f"{part}: arrays do not match its {len(ids)} ids and {len(keys)} factors")
            for i, row_id in enumerate(ids):
                found[row_id] = (dist[i], float(c_l[i]))
        return found

    def _write_part(self, directory: Path, key: str, ids: list[str], dist: np.ndarray, c_l: np.ndarray) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        taken = [int(p.stem.split("-")[1]) for p in directory.glob("part-*.safetensors") if p.stem.split("-")[1].isdigit()]
        path = directory / f"part-{max(taken, default=-1) + 1:05d}.safetensors"
        tmp = directory / f".tmp-{path.name}-{os.getpid()}"
        meta = {"ids": json.dumps(ids), "factor_keys": json.dumps(list(self.factor_keys)),
                "teacher_fingerprint": self.fingerprint, "dataset_key": key}
        save_file({"distributions": np.ascontiguousarray(dist, np.float64),
                   "c_l": np.ascontiguousarray(c_l, np.float64)}, str(tmp), metadata=meta)
        os.replace(tmp, path)

    def _write_info(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        info = {"teacher": str(self.teacher_dir.resolve()), "fingerprint": self.fingerprint,
                "factor_keys": list(self.factor_keys), "scoring_config": dataclasses.asdict(self.config)}
        write_json(self.root / TEACHER_INFO, info)

    # ------------------------------------------------------------------ main entry
    def targets(self, dataset, *, key: str | None = None, source: str = "dataset",
                progress: bool = False, allow_absolute: bool = False,
                tokens: torch.Tensor | None = None) -> tuple[TeacherTargets, CacheStats]:
        """The teacher's distributions for every row of ``dataset`` (computing only uncached ids).

        Args:
            dataset: a ``datasets.Dataset`` with ``id`` and ``image`` columns.
            key: the dataset key (default: :func:`dataset_key`).
            source: how errors name the dataset (e.g. its path and split).
            progress: show a progress bar while the teacher runs.
            allow_absolute: rows may name images by absolute path (the saved-dataset path rule,
                :class:`~cleanmap_train.data.images.DatasetImages`).
            tokens: (rows, N, C) the teacher's own tower tokens of these rows (a feature cache's, in
                float16): the teacher then runs from them (``Scorer.score_tokens``) instead of the
                images, skipping its tower (its half of the cost on the CPU recipe; float16 tokens
                move an answer probability by about 1e-4, docs/deployment.md).
        """
        for column in ("id", "image"):
            if column not in dataset.column_names:
                raise ValueError(f"{source}: the dataset has no {column!r} column")
        key = key or dataset_key(dataset)
        ids = [str(v) for v in dataset.select_columns(["id"])["id"]]
        seen: dict[str, int] = {}
        for i, row_id in enumerate(ids):
            if row_id in seen:
                raise ValueError(f"{source}: id {row_id!r} appears twice (rows {seen[row_id]} and {i})")
            seen[row_id] = i
        directory = self._data_dir(key)
        found = self._read_parts(directory, key) if directory.is_dir() else {}
        todo = [i for i, row_id in enumerate(ids) if row_id not in found]
        if todo:
            self._write_info()
            self._compute(DatasetImages(dataset, source, allow_absolute=allow_absolute), ids, todo, directory, key,
                          source, found, progress, tokens)
        dist = np.stack([found[r][0] for r in ids]) if ids else np.zeros((0, len(self.factor_keys), NUM_ANSWERS))
        c_l = np.array([found[r][1] for r in ids], np.float64)
        stats = CacheStats(len(ids) - len(todo), len(todo), self.teacher_loaded, str(directory))
        return TeacherTargets(tuple(ids), self.factor_keys, dist, c_l), stats

    def _compute(self, images: DatasetImages, ids, todo, directory, key, source, found, progress,
                 tokens: torch.Tensor | None = None) -> None:
        scorer = self.scorer()
        if tokens is not None and not hasattr(scorer, "score_tokens"):
            raise ValueError(f"teacher {self.teacher_dir}: its scorer cannot run from tower tokens")
        bar = tqdm(total=len(todo), desc="teacher", unit="img", disable=not progress)
        for start in range(0, len(todo), PART_SIZE):
            part = todo[start:start + PART_SIZE]
            rows = []
            for b in range(0, len(part), self.config.batch_size):
                chunk = part[b:b + self.config.batch_size]
                if tokens is not None:
                    rows.extend(scorer.score_tokens(tokens[chunk].float()))
                else:
                    rows.extend(scorer.score_images([images.load(i, f"{source} row {i} (id {ids[i]!r})")
                                                     for i in chunk]))
                bar.update(len(chunk))
            dist = np.array([[r["distributions"][k] for k in self.factor_keys] for r in rows], np.float64)
            c_l = np.array([r["c_l"] for r in rows], np.float64)
            part_ids = [ids[i] for i in part]
            self._write_part(directory, key, part_ids, dist, c_l)
            for j, row_id in enumerate(part_ids):
                found[row_id] = (dist[j], float(c_l[j]))
        bar.close()
