"""A model directory is untrusted input: it may name code to run or hold pickles.

A directory handed to ``cleanmap score``, ``cleanmap export`` or a recipe's ``init_from`` may come
from anywhere, like a checkpoint. ``transformers`` runs Python from a model directory when a
config names it (``auto_map``, with ``trust_remote_code=True``), and ``torch.load`` of a pickled
weights file can run code. This package passes ``trust_remote_code=False`` to every
``from_pretrained`` and loads weights from safetensors only; :func:`check_model_directory` refuses
a directory that asks for either before any library reads it, with one line naming the file and
the key, so the refusal does not depend on a prompt or a library default.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from ..config import ConfigError
from ..jsonl import JsonlError, read_json

#: Config keys through which transformers loads classes from the directory's own Python files.
REMOTE_CODE_KEYS = ("auto_map", "custom_pipelines")
#: Weight-file suffixes that are pickles (torch.save, pickle).
PICKLE_SUFFIXES = (".bin", ".pt", ".pth", ".ckpt", ".pkl", ".pickle")
#: A JSON file larger than this is not a config (nothing of ours is near it): a config larger than
#: it cannot be checked and is refused; a larger data file (``tokenizer.json``) is not read here.
MAX_CONFIG_BYTES = 16 * 1024 * 1024


def is_config_file(path: Path) -> bool:
    """Whether ``path`` is a config that transformers may read ``auto_map`` from: ``config.json``,
    ``tokenizer_config.json``, ``preprocessor_config.json``, ``processor_config.json`` ..."""
    return path.name.lower().endswith("config.json")


class ModelDirectoryError(ConfigError):
    """A model directory cannot be opened (missing, corrupt or mismatched files); names the file."""


class UntrustedModelError(ModelDirectoryError):
    """A model directory names custom code or holds pickled weights; names the file and the key."""


def _keys(obj, prefix: str = "") -> Iterator[tuple[str, object]]:
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield f"{prefix}{k}", v
            yield from _keys(v, f"{prefix}{k}.")


def remote_code_keys(path: str | Path) -> list[str]:
    """The dotted keys of a JSON config that name custom code (``auto_map``, ``text_config.auto_map``).
    A file the package's JSON reader refuses (:func:`cleanmap_train.jsonl.read_json`: malformed,
    nested too deep, not UTF-8) names none; :func:`check_model_directory` refuses such a config."""
    try:
        data = read_json(path, max_bytes=MAX_CONFIG_BYTES)
    except JsonlError:
        return []
    return [k for k, _ in _keys(data) if k.rsplit(".", 1)[-1] in REMOTE_CODE_KEYS]


def check_model_directory(directory: str | Path) -> None:
    """Refuse a model directory whose configs name custom code or that holds pickled weights.

    Raises:
        UntrustedModelError: ``"{file}: names custom code (key 'auto_map') ..."``,
        ``"{file}: pickled weights ..."`` or ``"{file}: N bytes, too large to check ..."`` (a config
        over :data:`MAX_CONFIG_BYTES`).
        ModelDirectoryError: a config (:func:`is_config_file`) that the package's JSON reader
        refuses, in its one line (``"{file}: not valid JSON (line 1: nested deeper than 100 ...)"``),
        before a library's own parser meets it.
    """
    d = Path(directory)
    if not d.is_dir():
        return
    for p in sorted(d.rglob("*")):
        if p.suffix.lower() in PICKLE_SUFFIXES and p.is_file():
            raise UntrustedModelError(f"{p}: pickled weights are not loaded (unpickling can run code); "
                                      "give the weights as safetensors")
        if p.suffix.lower() != ".json" or not p.is_file():
            continue
        size = p.stat().st_size
        if size > MAX_CONFIG_BYTES:
            if is_config_file(p):
                raise UntrustedModelError(f"{p}: {size} bytes, too large to check for custom code (a config "
                                          f"holds at most {MAX_CONFIG_BYTES} bytes)")
        else:
            if is_config_file(p):
                try:
                    read_json(p, max_bytes=MAX_CONFIG_BYTES)
                except JsonlError as e:
                    raise ModelDirectoryError(str(e)) from None
            keys = remote_code_keys(p)
            if keys:
                raise UntrustedModelError(f"{p}: names custom code (key {keys[0]!r}); a model directory's own "
                                          "Python is never run (trust_remote_code=False)")
            if p.name == "config.json":
                check_transformers_config(p)


def check_transformers_config(path: Path) -> None:
    """Refuse a ``config.json`` of a ``transformers`` model type that ``transformers`` cannot build
    (a field of the wrong type, ``"hidden_size": "abc"``): one line naming the file and the field,
    where ``from_pretrained`` would raise its own validation error deep in loading. A config of
    another ``model_type`` (this package's own, ``cleanmap_mllm``) is left to its loader."""
    try:
        data = read_json(path, max_bytes=MAX_CONFIG_BYTES)
    except JsonlError:
        return  # check_model_directory or the loader that reads it reports the problem
    model_type = data.get("model_type") if isinstance(data, dict) else None
    if not isinstance(model_type, str):
        return
    try:
        from transformers import CONFIG_MAPPING
    except ImportError:  # a runtime without transformers (the ONNX student) reads no transformers config
        return

    if model_type not in CONFIG_MAPPING:
        return
    try:
        CONFIG_MAPPING[model_type].from_dict(data)  # what from_pretrained builds from the file
    except Exception as e:  # noqa: BLE001 - huggingface_hub's StrictDataclassError, TypeError, ValueError
        detail = " ".join(str(e).split()) or type(e).__name__
        raise ModelDirectoryError(f"{path}: not a valid {model_type!r} config ({detail[:300]})") from None
