"""The fixed train / held-out split of the repository's real road photos (``fixtures/real_images``).

The CleanMAP paper (CVPR-W 2025) mixes real photos into the scorer's training data and judges
the scorer on real photos. Here a recipe may train on degraded copies of the *training* photos
(:func:`training_photo_pairs`, for :func:`~.photos.degrade_photos`), while a report uses only the
*held-out* photos (:func:`heldout_photos`). The split is a committed list, ``split.json`` in the
fixtures folder, made by photo: every entry names one photo (and its mask, if any), and a photo
is on one side only. Its ``rule`` field says how it was drawn (whole survey segments of the
Cracks-and-Potholes photos held out, so no held-out photo has a near-duplicate neighbour frame
in training); ``data_cards/real_fixtures.md`` describes the photos.

``split.json``::

    {"rule": "...",
     "train":   [{"image": "cracks_potholes_br/images/x.jpg", "mask": "cracks_potholes_br/road_masks/x.png",
                  "mask_kind": "road"}, ...],
     "heldout": [{"image": "udacity_highway/test1.jpg"}, ...]}

Paths are relative to the fixtures folder; training photos must have a mask (their labels are
measured at the paint), held-out photos may lack one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..jsonl import JsonlError, read_json
from ..paths import PathOutsideRoot, inside
from .photos import MASK_KINDS, PhotoError, PhotoPair

#: The repository's real photos (an editable install: cleanmap_train/data/ -> ../../fixtures).
DEFAULT_REAL_ROOT = Path(__file__).resolve().parents[2] / "fixtures" / "real_images"
SPLIT_FILE = "split.json"
SIDES = ("train", "heldout")


@dataclass(frozen=True)
class RealPhoto:
    """One real photo of the split.

    Attributes:
        id: its path under the fixtures folder, POSIX (``"udacity_highway/test1.jpg"``).
        image: the photo file.
        pair: the photo with its mask (a :class:`~.photos.PhotoPair`), or None when it has none.
    """

    id: str
    image: Path
    pair: PhotoPair | None = None

    @property
    def folder(self) -> str:
        """The fixture folder the photo comes from (``"udacity_highway"``)."""
        return self.id.split("/")[0]


@dataclass(frozen=True)
class RealSplit:
    """The split as read from ``root / split.json``: photos in file order, disjoint sides."""

    root: Path
    rule: str
    train: tuple[RealPhoto, ...]
    heldout: tuple[RealPhoto, ...]


def _contained(root: Path, entry, what: str) -> None:
    """A path of the split file must be a relative path inside the fixtures folder."""
    if not isinstance(entry, str):
        raise PhotoError(f"{what}: expected a path, got {entry!r}")
    try:
        inside(root, entry, what=what)
    except PathOutsideRoot as e:
        raise PhotoError(str(e)) from None


def _entry(root: Path, split_path: Path, side: str, k: int, e) -> RealPhoto:
    where = f"{split_path}: {side}[{k}]"
    if not isinstance(e, dict) or not isinstance(e.get("image"), str):
        raise PhotoError(f"{where}: expected an object with an 'image' path, got {e!r}")
    unknown = set(e) - {"image", "mask", "mask_kind"}
    if unknown:
        raise PhotoError(f"{where}: unknown key(s) {sorted(unknown)} (allowed: image, mask, mask_kind)")
    _contained(root, e["image"], f"{where}: image")
    image = root / e["image"]
    if not image.is_file():
        raise PhotoError(f"{where}: {image}: no such photo")
    pair = None
    if "mask" in e:
        kind = e.get("mask_kind", "lane")
        if kind not in MASK_KINDS:
            raise PhotoError(f"{where}: mask_kind must be one of {MASK_KINDS}, got {kind!r}")
        _contained(root, e["mask"], f"{where}: mask")
        mask = root / e["mask"]
        if not mask.is_file():
            raise PhotoError(f"{where}: {mask}: no such mask")
        pair = PhotoPair(image, mask, kind)
    elif "mask_kind" in e:
        raise PhotoError(f"{where}: mask_kind without a mask")
    if side == "train" and pair is None:
        raise PhotoError(f"{where}: a training photo needs a mask (its labels are measured at the paint)")
    return RealPhoto(Path(e["image"]).as_posix(), image, pair)


def read_split_json(path: Path, what: str) -> dict:
    """A split file's object with lists ``train`` and ``heldout``; :class:`~.photos.PhotoError` naming
    the file when it is missing (``what`` are missing), not JSON, or of another shape."""
    if not path.is_file():
        raise PhotoError(f"{path}: no such split file ({what} are missing)")
    try:
        data = read_json(path)
    except JsonlError as e:
        raise PhotoError(str(e)) from None
    if not isinstance(data, dict) or any(not isinstance(data.get(s), list) for s in SIDES):
        raise PhotoError(f"{path}: expected an object with lists 'train' and 'heldout'")
    return data


def load_real_split(root: str | Path | None = None) -> RealSplit:
    """Read and check ``root / split.json`` (default root: :data:`DEFAULT_REAL_ROOT`).

    Raises :class:`~.photos.PhotoError` naming the file for a missing or malformed split, a
    listed photo or mask that does not exist, a photo listed twice or on both sides.
    """
    root = Path(root) if root is not None else DEFAULT_REAL_ROOT
    path = root / SPLIT_FILE
    data = read_split_json(path, "the real-photo fixtures")
    sides = {s: tuple(_entry(root, path, s, k, e) for k, e in enumerate(data[s])) for s in SIDES}
    seen: dict[str, str] = {}
    for side in SIDES:
        for photo in sides[side]:
            if photo.id in seen:
                raise PhotoError(f"{path}: {photo.id} is listed in {seen[photo.id]} and again in {side}")
            seen[photo.id] = side
    if not sides["heldout"]:
        raise PhotoError(f"{path}: no held-out photos")
    return RealSplit(root, str(data.get("rule", "")), sides["train"], sides["heldout"])


def training_photo_pairs(root: str | Path | None = None) -> list[PhotoPair]:
    """The training photos with their masks, for :func:`~.photos.degrade_photos` (never a held-out photo)."""
    return [p.pair for p in load_real_split(root).train]


def heldout_photos(root: str | Path | None = None) -> list[RealPhoto]:
    """The held-out photos (with their masks where they have one), for reports only."""
    return list(load_real_split(root).heldout)
