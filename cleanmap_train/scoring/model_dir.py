"""What a model directory says about itself: its ``config.json`` and the ``model_type`` in it.

Every deployable directory (``cleanmap export``, a run's ``final/``) holds a ``config.json`` with
a ``model_type``, as a Hugging Face model directory does; the scorer registry
(:mod:`.loaders`) picks the scorer by it. The MLLM's own type is :data:`MLLM_MODEL_TYPE`.
"""

from __future__ import annotations

from pathlib import Path

from ..config import ConfigError, read_json

CONFIG_NAME = "config.json"
MLLM_MODEL_TYPE = "cleanmap_mllm"


def read_model_config(directory: str | Path) -> dict:
    """``config.json`` of a model directory (errors name the file).

    A missing directory or file is a ``FileNotFoundError``; a ``config.json`` that is no JSON
    object with a string ``model_type`` is a :class:`~cleanmap_train.config.ConfigError`.
    """
    d = Path(directory)
    path = d / CONFIG_NAME
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: no such model directory")
    if not path.is_file():
        raise FileNotFoundError(f"{d}: not a model directory (no {CONFIG_NAME})")
    data = read_json(path, ConfigError)
    if not isinstance(data, dict) or not isinstance(data.get("model_type"), str):
        raise ConfigError(f"{path}: no 'model_type'; cannot tell which scorer opens it")
    return data


def open_mllm(directory: str | Path):
    """A :class:`~cleanmap_train.model.CleanMapModel` from its directory, merged exports included.

    A directory exported with ``--merge-lora`` holds the merged LLM and ``"adapter": null``;
    ``CleanMapModel.from_pretrained`` opens it without peft.
    """
    from ..model import CleanMapModel

    return CleanMapModel.from_pretrained(directory)
