"""Frozen-tower features computed once per training image (docs/method.md, "Features computed once").

The paper fine-tunes over a frozen vision tower (MiniGPT-v2 and CleanMAP never update EVA), so a
training image gives the same tower tokens in every epoch and every stage: running the tower
again is the largest cost of a step (EVA-g at 448 px on a GPU; the CPU recipe's EfficientNet
on a CPU). With ``data.feature_cache`` on, the tokens (before the 4-token merge and the
projector, which train) are computed once per training image (and once per mirrored copy when
the tower stage flips images) and stored beside the dataset, then every step reads them.

Layout: ``CACHE_ROOT/<tower fingerprint>/chunk-<digest>.safetensors``, each chunk holding
``keys`` (n, 32) uint8 (the SHA-256 of the image's encoded bytes, with a ``hflip`` marker for a
mirrored copy) and ``tokens`` (n, N, C) float16, written atomically. The fingerprint hashes what
the tokens depend on: the tower's weights and buffers, its vision config (input size, feature
map, token grid, crop) and the transform's normalisation, so a changed tower or image never
reuses an entry; a chunk whose recorded fingerprint or token shape differs from the directory's
is not used. A chunk is data from disk, checked before use: its ``keys`` must be uint8 and its
``tokens`` float16, finite and below float16's largest value (65504, where an overflow saturates),
and the SHA-256 of both, written into the chunk's metadata, must match; a chunk that fails is
skipped with a warning and its images computed again (a NaN token would train NaN weights). Only
regular files are read (a FIFO chunk is skipped, not waited on), and, as in a folder scan
(:func:`cleanmap_train.paths.refuse_links_out`), no link out of the cache is followed: a chunk that
links outside its folder is skipped, and a default cache folder (``DATA_DIR/tower_features``) or
a fingerprint folder that links out of the data folder (or the cache) is refused, so no chunk is
read or written through it. A second run on the same data reads every entry; a run killed while extracting
keeps its finished chunks and computes only the rest. The extraction is sharded over the run's
processes (rows ``rank::world``), and each process then reads all chunks.

Scoring and export always run the tower on the image: the cache is a training-time saving only.
"""

from __future__ import annotations

import errno
import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import datasets
import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file
from tqdm.auto import tqdm

from .. import atomic
from ..config import ConfigError
from ..data.images import DatasetImages
from ..model.vision import tower_tokens
from ..paths import PathOutsideRoot, inside, open_regular

log = logging.getLogger(__name__)

#: The cache's folder inside the dataset directory when ``data.feature_cache_dir`` is null.
DEFAULT_DIRNAME = "tower_features"
#: Vision-config keys that change the tokens (locations and the frozen flag do not).
_COMPUTING_KEYS = ("model_name", "image_size", "timm_kwargs", "feature_index", "token_grid", "ln_vision_eps",
                   "crop_mode", "dtype")
FLIP_MARK = b"hflip\x00"
#: A cache location the run may not write (no permission, a file where a folder should be).
UNWRITABLE_ERRNOS = frozenset({errno.EACCES, errno.EPERM, errno.ENOTDIR, errno.EEXIST, errno.EISDIR})
#: float16's largest finite value: a token there (or beyond) is an overflow, not a feature.
TOKEN_LIMIT = 65504.0


def chunk_checksum(keys: torch.Tensor, tokens: torch.Tensor) -> str:
    """SHA-256 (hex) of a chunk's ``keys`` (n, 32) uint8 and ``tokens`` (n, N, C) float16 bytes."""
    h = hashlib.sha256(keys.contiguous().numpy().tobytes())
    h.update(str(tuple(tokens.shape)).encode())
    h.update(tokens.contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def chunk_problem(meta: dict, keys, tokens) -> str | None:
    """Why a chunk's tensors cannot be used (dtype, shape, a non-finite or saturated token, a
    checksum that does not match), or None."""
    if keys is None or tokens is None:
        return "no keys or no tokens"
    if keys.dtype != torch.uint8 or tokens.dtype != torch.float16:
        return f"keys {keys.dtype} and tokens {tokens.dtype} (uint8 and float16 are written)"
    if keys.ndim != 2 or keys.shape[1] != 32 or tokens.ndim != 3 or keys.shape[0] != tokens.shape[0]:
        return f"keys of shape {tuple(keys.shape)} and tokens of shape {tuple(tokens.shape)}"
    if not bool(torch.isfinite(tokens).all()):
        return "tokens that are not finite (NaN or infinity)"
    if tokens.numel() and float(tokens.abs().max()) >= TOKEN_LIMIT:
        return f"tokens at float16's limit ({TOKEN_LIMIT:g}: an overflow)"
    if meta.get("checksum") != chunk_checksum(keys, tokens):
        return "a checksum that does not match its tensors (changed after it was written)"
    return None


def tower_fingerprint(model) -> str:
    """SHA-256 (hex, first 24 digits) of the tower's weights and buffers, the computing part of its
    vision config and the image transform's data config (mean, std, interpolation)."""
    h = hashlib.sha256()
    vision = asdict(model.config.vision)
    h.update(json.dumps({k: vision.get(k) for k in _COMPUTING_KEYS}, sort_keys=True, default=str).encode())
    h.update(json.dumps(model.image_transform.data_config, sort_keys=True, default=str).encode())
    for name, t in sorted(model.vision_tower.state_dict().items()):
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode() + str(t.dtype).encode())
        h.update(t.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:24]


def image_key(encoded: bytes | dict, flipped: bool, where: str = "image") -> bytes:
    """The cache key of an image: SHA-256 of its encoded bytes (or of an image column value's
    ``bytes``), with a marker for the mirrored copy. A path-only row's bytes are read by
    :meth:`~cleanmap_train.data.images.DatasetImages.encoded` (the saved-dataset path rule)."""
    if isinstance(encoded, dict):
        if encoded.get("bytes") is None:
            raise ValueError(f"{where}: the image holds no bytes; read its file with DatasetImages.encoded")
        encoded = encoded["bytes"]
    return hashlib.sha256((FLIP_MARK if flipped else b"") + bytes(encoded)).digest()


@dataclass
class FeatureCache:
    """One tower's cache folder: ``root/<fingerprint>/chunk-*.safetensors``."""

    root: Path
    fingerprint: str

    @property
    def directory(self) -> Path:
        """``root/<fingerprint>``; :class:`~cleanmap_train.paths.PathOutsideRoot` if it links out of ``root``."""
        inside(self.root, self.fingerprint, what="feature cache folder")
        return Path(self.root) / self.fingerprint

    def load(self, token_shape: tuple[int, int] | None = None) -> dict[bytes, torch.Tensor]:
        """Every usable entry: key -> (N, C) float16. A chunk that cannot be read (not a regular
        file, a link out of the folder), was written for another fingerprint, holds tokens of
        another shape or fails :func:`chunk_problem` is skipped with a warning (its images are
        computed again)."""
        out: dict[bytes, torch.Tensor] = {}
        directory = self.directory
        if not directory.is_dir():
            return out
        for path in sorted(directory.glob("chunk-*.safetensors")):
            try:  # a regular file inside the folder (never a FIFO, nor a link out), then one open
                open_regular(path, what="feature chunk", root=directory).close()
                with safe_open(str(path), framework="pt") as f:
                    meta = f.metadata() or {}
                    tensors = {k: f.get_tensor(k) for k in f.keys()}
            except (OSError, SafetensorError, ValueError) as e:
                log.warning("%s: unreadable feature chunk skipped (%s)", path, " ".join(str(e).split())[:200])
                continue
            keys, tokens = tensors.get("keys"), tensors.get("tokens")
            if meta.get("fingerprint") != self.fingerprint:
                log.warning("%s: feature chunk of another tower; not used", path)
                continue
            problem = chunk_problem(meta, keys, tokens)
            if problem:
                log.warning("%s: feature chunk with %s; not used (its images are computed again)", path, problem)
                continue
            if token_shape is not None and tuple(tokens.shape[1:]) != tuple(token_shape):
                log.warning("%s: tokens of shape %s, the tower gives %s; not used", path,
                            tuple(tokens.shape[1:]), tuple(token_shape))
                continue
            for k, t in zip(keys.numpy(), tokens, strict=True):
                out[k.tobytes()] = t
        return out

    def write_chunk(self, keys: list[bytes], tokens: torch.Tensor) -> Path:
        """Write one chunk atomically (named by the digest of its keys); returns its path."""
        directory = self.directory
        try:
            directory.mkdir(parents=True, exist_ok=True)
            inside(self.root, self.fingerprint, what="feature cache folder")  # not made a link out meanwhile
            name = hashlib.sha256(b"".join(keys)).hexdigest()[:20]
            path = directory / f"chunk-{name}.safetensors"
            arr = torch.from_numpy(np.frombuffer(b"".join(keys), dtype=np.uint8).reshape(len(keys), 32).copy())
            tokens = tokens.to(torch.float16).contiguous()
            with atomic.atomic_path(path) as tmp:
                save_file({"keys": arr, "tokens": tokens}, str(tmp),
                          metadata={"fingerprint": self.fingerprint, "checksum": chunk_checksum(arr, tokens)})
        except OSError as e:
            if e.errno not in UNWRITABLE_ERRNOS:
                raise  # a full disk is an OutputWriteError (one line through the CLI)
            raise ConfigError(f"feature cache {self.root}: cannot write there ({e.strerror or e}); give a writable "
                              "data.feature_cache_dir (or data.feature_cache: false)") from None
        return path


def cache_root(data_path: str | Path, cache_dir: str | Path | None) -> Path:
    """Where a recipe's cache lives: ``data.feature_cache_dir``, else ``DATA_DIR/tower_features``,
    which must not be a link out of the data folder (:class:`~cleanmap_train.paths.PathOutsideRoot`:
    the cache would be read and written outside it; name such a place as ``data.feature_cache_dir``)."""
    if cache_dir:
        return Path(cache_dir)
    try:
        inside(data_path, DEFAULT_DIRNAME, what="feature cache folder")
    except PathOutsideRoot as e:
        raise PathOutsideRoot(f"{e} (a link out of the data folder is not followed; give the place as "
                              "data.feature_cache_dir)") from None
    return Path(data_path) / DEFAULT_DIRNAME


def extract_features(model, dataset: datasets.Dataset, cache: FeatureCache, flips: bool, accelerator,
                     source: str, batch_size: int = 64, chunk_size: int = 256, progress: bool = False,
                     chunk_written=None, allow_absolute: bool = False) -> tuple[torch.Tensor, dict]:
    """The tower tokens of every row of ``dataset``: (rows, V, N, C) float16, V = 2 with ``flips``
    (index 1: the mirrored image), read from ``cache`` or computed and added to it.

    Each process computes the missing rows ``rank::world`` in batches of ``batch_size``, writing a
    chunk every ``chunk_size`` images (``chunk_written(path)`` is called after each, for tests);
    then all processes read the whole cache. Returns the tokens and a summary (entries found,
    computed here, seconds). Raises ``ImageDecodeError`` naming the row of a bad image. The images
    are read under the saved-dataset path rule (:class:`~cleanmap_train.data.images.DatasetImages`;
    ``allow_absolute``: ``data.allow_absolute_paths``).
    """
    t0 = time.perf_counter()
    images = DatasetImages(dataset, source, allow_absolute=allow_absolute)
    views = (False, True) if flips else (False,)
    encoded = (images.encoded(i) for i in range(len(images)))
    keys = [[image_key(data, f) for f in views] for data in encoded]
    tower, cfg = model.vision_tower, model.config.vision
    p = next(tower.parameters())
    with torch.no_grad():
        shape = tuple(tower_tokens(tower.eval(), torch.zeros(1, 3, cfg.image_size, cfg.image_size,
                                                                dtype=p.dtype, device=p.device), cfg).shape[1:])
    have = cache.load(shape)
    found = sum(k in have for row in keys for k in row)
    rank, world = accelerator.process_index, accelerator.num_processes
    todo = [i for i in range(rank, len(keys), world) if any(k not in have for k in keys[i])]
    computed, pending_keys, pending = 0, [], []

    def flush():
        nonlocal pending_keys, pending
        if pending_keys:
            path = cache.write_chunk(pending_keys, torch.cat(pending))
            if chunk_written is not None:
                chunk_written(path)
        pending_keys, pending = [], []

    bar = tqdm(total=len(todo), desc="tower features", dynamic_ncols=True,
               disable=not (progress and accelerator.is_main_process))
    for start in range(0, len(todo), batch_size):
        rows = todo[start:start + batch_size]
        x = torch.stack([model.image_transform(images.load(i)) for i in rows])
        for v, flipped in enumerate(views):
            with torch.no_grad():
                t = tower_tokens(tower, (x.flip(-1) if flipped else x).to(device=p.device, dtype=p.dtype), cfg)
            pending.append(t.to(torch.float16).cpu())
            pending_keys += [keys[i][v] for i in rows]
            computed += len(rows)
        if len(pending_keys) >= chunk_size * len(views):
            flush()
        bar.update(len(rows))
    flush()
    bar.close()
    seconds_here = time.perf_counter() - t0
    accelerator.wait_for_everyone()
    have = cache.load(shape)
    missing = [i for i, row in enumerate(keys) if any(k not in have for k in row)]
    if missing:
        raise RuntimeError(f"{cache.directory}: {len(missing)} image(s) still have no features after the "
                           f"extraction (first: {source} row {missing[0]}); is the folder shared by every process?")
    tokens = torch.stack([torch.stack([have[k] for k in row]) for row in keys])  # (rows, V, N, C)
    summary = {"directory": str(cache.directory), "fingerprint": cache.fingerprint, "rows": len(keys),
               "views": len(views), "entries_found": found, "entries_computed_here": computed,
               "processes": world, "seconds": round(time.perf_counter() - t0, 3),
               "extract_seconds_here": round(seconds_here, 3), "token_shape": list(shape)}
    return tokens, summary


def save_linear_probe(directory: Path, train_set, tasks) -> dict:
    """Fit the linear probe (:mod:`cleanmap_train.evaluation.linear_probe`) on a training set's cached
    tokens (the unmirrored view) and its factor labels, and write it into the model ``directory``."""
    from ..evaluation.linear_probe import PROBE_NAME, fit_linear_probe, pooled_features
    from ..factors import FACTORS
    from .recipe import expand_tasks

    keys = [t for t in expand_tasks(tasks) if t in FACTORS and t in train_set.dataset.column_names]
    cols = train_set.dataset.select_columns(keys)
    labels = {k: np.array([np.nan if v is None else float(v) for v in cols[k]]) for k in keys}
    t0 = time.perf_counter()
    probe = fit_linear_probe(pooled_features(train_set.features[:, 0].float().numpy()), labels)
    probe.save(Path(directory) / PROBE_NAME)
    return {"file": PROBE_NAME, "factors": sorted(probe.coef), "rows": probe.train_rows,
            "seconds": round(time.perf_counter() - t0, 3)}
