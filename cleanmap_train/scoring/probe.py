"""The linear probe's predictions on labelled images, through the model's own frozen tower.

:mod:`cleanmap_train.evaluation.linear_probe` fits the probe on the training images' cached tokens;
this module runs the same tower (the model directory's, on the images themselves) over held-out
images and applies it, so a factor table can show the probe's SRCC beside the model's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..data.images import DatasetImages
from ..evaluation.linear_probe import LinearProbe, ProbeFileError, pooled_features


def checked_probe(model_dir: str | Path, probe_path: str | Path):
    """``(probe, model)``: the probe file read and checked (:meth:`LinearProbe.load`) and matched
    against the feature width of the tower of ``model_dir``; :class:`ProbeFileError` naming the file
    otherwise. Call it before a long pass that ends in the probe."""
    from ..model import CleanMapModel
    from ..model.vision import tower_tokens

    probe = LinearProbe.load(probe_path)  # a tampered file is refused before the model is even opened
    model = CleanMapModel.from_pretrained(model_dir)
    tower, cfg = model.vision_tower.eval(), model.config.vision
    p = next(tower.parameters())
    with torch.no_grad():
        width = 5 * tower_tokens(tower, torch.zeros(1, 3, cfg.image_size, cfg.image_size, dtype=p.dtype,
                                                    device=p.device), cfg).shape[-1]
    if width != probe.n_features:
        raise ProbeFileError(f"{probe_path}: the probe reads {probe.n_features} features, the tower of {model_dir} "
                             f"gives {width}")
    return probe, model


def probe_predictions(model_dir: str | Path, probe_path: str | Path, dataset, batch_size: int = 64,
                      source: str = "images", allow_absolute: bool = False) -> dict[str, dict[str, float]]:
    """``{factor: {id: predicted label}}`` for every row of ``dataset`` (an ``id`` and an ``image``
    column), from the tower of the ``cleanmap_mllm`` directory ``model_dir``; the images are read
    under the saved-dataset path rule (:class:`~cleanmap_train.data.images.DatasetImages`)."""
    from ..model.vision import tower_tokens

    probe, model = checked_probe(model_dir, probe_path)
    tower, cfg = model.vision_tower.eval(), model.config.vision
    p = next(tower.parameters())
    images = DatasetImages(dataset, source, allow_absolute=allow_absolute)
    all_ids = dataset.select_columns(["id"])["id"]
    ids, feats = [], []
    for start in range(0, len(images), batch_size):
        part = range(start, min(start + batch_size, len(images)))
        x = torch.stack([model.image_transform(images.load(i)) for i in part])
        with torch.no_grad():
            t = tower_tokens(tower, x.to(device=p.device, dtype=p.dtype), cfg)
        feats.append(pooled_features(t.float().cpu().numpy()))
        ids += [str(all_ids[i]) for i in part]
    pred = probe.predict(np.concatenate(feats))
    return {k: dict(zip(ids, v.tolist(), strict=True)) for k, v in pred.items()}
