"""The scorer against generic image measures on held-out real photos (CleanMAP, CVPR-W 2025: lane-specific
scoring against general clarity; docs/method.md, "Evaluation").

The photos and copies are those of the demo's real-photo check (:mod:`.real_photos`: the held-out
side of the fixed split, as they are and degraded by the data package's operators). Each image's
label is the data package's visibility measure at the photo's lane mask
(:func:`cleanmap_train.data.copy_labels.measured_labels`; the copies keep the photo's mask, the
paint before degradation), at the scorer's input size where it is given (what the model sees, and
how its training copies are labelled), so photos without a mask are left out. The model's measures (S_L,
E[S] of the visibility prompt, DPCS) and the generic peers (:mod:`cleanmap_train.evaluation.peers`)
are compared with that label as they are and at the moderate severities, and by the share of
clear-above-degraded pairs (:func:`cleanmap_train.evaluation.peers.real_photo_comparison`).
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..data.copy_labels import measured_labels, survives_input_size
from ..data.images import load_image
from ..data.real_split import RealPhoto
from ..evaluation.peers import peer_measures, real_photo_comparison
from .config import RealPhotoSettings
from .real_ordering import Copy, row_measures

#: The model's measures compared with the peers (higher = clearer).
MODEL_MEASURES = ("s_l", "expected_visibility", "dpcs")


def _model_values(row: Mapping) -> dict[str, float | None]:
    return {**row_measures(row), "dpcs": float(row["dpcs"])}


def real_photo_peer_report(photos: Sequence[RealPhoto], clear_paths: Mapping[str, Path], copies: Sequence[Copy],
                           copy_paths: Mapping[str, Path], rows: Mapping[str, Mapping], *, max_side: int,
                           moderate: tuple[int, int], n_resamples: int = 1000, seed: int = 0,
                           input_size: int | None = None) -> dict:
    """Labels from the lane masks, the model's and the peers' values, and their comparison.

    Args:
        photos: the photos; ``clear_paths``, ``copies``, ``copy_paths``: what
            :func:`.real_photos.make_images` wrote for them at ``max_side``.
        rows: scored rows of the clear photos and the copies by id.
        moderate: the severity range pooled as moderate (inclusive).
        input_size: the scorer's square input side, at which the label is measured (None: at ``max_side``).
    Returns:
        :func:`~cleanmap_train.evaluation.peers.real_photo_comparison`'s dict, plus ``n_without_mask``
        and ``per_image`` (id, label, every measure).
    """
    from .real_photos import photo_frame

    masks = {}
    for p in photos:
        frame = photo_frame(p, max_side)
        if frame.lane_mask is not None and survives_input_size(frame.lane_mask, input_size):
            masks[p.id] = frame.lane_mask
    labels, values = {}, {}
    items = [(p.id, p.id, clear_paths[p.id]) for p in photos if p.id in masks]
    items += [(c.id, c.photo, copy_paths[c.id]) for c in copies if c.photo in masks]
    for image_id, photo_id, path in items:
        if image_id not in rows:
            raise ValueError(f"{image_id}: no scored row for this real photo")
        image = np.asarray(load_image(path))
        labels[image_id] = float(measured_labels([(image_id, image, masks[photo_id])], input_size)[image_id])
        for name, v in {**_model_values(rows[image_id]), **peer_measures(image)}.items():
            if v is not None:
                values.setdefault(name, {})[image_id] = float(v)
    model = [m for m in MODEL_MEASURES if m in values and len(values[m]) == len(labels)]
    values = {m: v for m, v in values.items() if m in model or m not in MODEL_MEASURES}
    rep = real_photo_comparison(labels, values, [p.id for p in photos if p.id in masks],
                                [(c.id, c.photo, c.severity) for c in copies if c.photo in masks],
                                model_measures=model, moderate=moderate, n_resamples=n_resamples, seed=seed)
    rep["n_without_mask"] = sum(p.id not in masks for p in photos)
    rep["label"] = ("visibility measured at the photo's lane mask (cleanmap_train.data.copy_labels)"
                    + (f", at the scorer's {input_size} px input" if input_size else f", at {max_side} px"))
    rep["per_image"] = [{"id": i, "label": labels[i], **{m: values[m].get(i) for m in values}} for i in labels]
    return rep


def rendered_copies(settings: RealPhotoSettings, photos: Sequence[RealPhoto], rows: Mapping[str, Mapping], *,
                    n_resamples: int = 1000, seed: int = 0, moderate: tuple[int, int] = (3, 6),
                    input_size: int | None = None) -> dict:
    """:func:`real_photo_peer_report` for photos whose clear and degraded copies were scored into
    ``rows`` (the demo's real-photo stage): the images are rendered again, with the same settings and
    so the same pixels, into a temporary folder."""
    from .real_photos import make_images

    with tempfile.TemporaryDirectory() as tmp:
        clear, copies, copy_paths = make_images(settings, photos, Path(tmp))
        return real_photo_peer_report(photos, clear, copies, copy_paths, rows, max_side=settings.max_side,
                                      moderate=moderate, n_resamples=n_resamples, seed=seed, input_size=input_size)
