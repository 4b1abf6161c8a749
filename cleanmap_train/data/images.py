"""Decoding one image: the single reader every part of the package uses.

:func:`load_image` takes what the package meets as an image — a file path, raw bytes, a
``datasets.Image`` value (``{"bytes": ..., "path": ...}``, as ``decode=False`` gives it) or a
PIL image — decodes it fully (a truncated file fails here, not later inside a model call) and
returns it in one PIL mode (RGB by default). Anything that does not decode raises
:class:`ImageDecodeError`, a ``ValueError`` whose message names the file or dataset row.

What a camera or a careless export hands over is decoded safely:

* **large images** are reduced *before* they are converted: a JPEG is decoded at a smaller DCT
  scale (PIL ``draft``) and any other image is box-filtered by an integer factor (PIL ``reduce``)
  so that its longest side is at most :data:`DECODE_MAX_SIDE` (or ``max_side``) before the
  conversion to RGB, which would otherwise hold the full-size image four bytes a pixel (a 34 KB
  13000 x 13000 1-bit PNG decodes at 3250 px with a peak of 0.21 GB instead of 0.81 GB);
* **16-bit images** (``I;16`` greyscale PNG or TIFF) are scaled to 8 bits (``round(v / 257)``);
  a plain ``convert("RGB")`` would clip every value above 255 to white. 32-bit integer images
  are read as 8 or 16 bits when their values fit, and refused otherwise, as are float images.
  A large one is scaled and reduced in strips, so its peak is about its decoded size (a 355 KB
  13000 x 13000 16-bit PNG: 0.38 GB, its decoded 0.34 GB and strips, instead of 2.3 GB);
* **the decoded size is bounded** by PIL's own cap (``Image.MAX_IMAGE_PIXELS``: an image of more
  than twice its 89 million pixels is refused before it is decoded), so no image decodes to more
  than about 0.7 GB; a WebP, which decodes to about 15 bytes a pixel (libwebp's canvas, the frame's
  bytes, the image), is refused above :data:`WEBP_MAX_PIXELS` (a 38-byte 12000 x 12000 WebP
  peaked at 2.2 GB);
* **animations** (a GIF, PNG or WebP of more than one frame) are refused, naming the file: which
  frame a clip's score belongs to is not for the decoder to guess.

A saved dataset's row that holds an image path and no bytes names a file by path, like an
annotation row: with ``root`` (the dataset's folder, :func:`dataset_folder`) the path is taken
from that folder and must lie inside it (:func:`cleanmap_train.paths.inside`: no ``..`` or
symlink out of it); an absolute one is read only with ``allow_absolute``
(``--allow-absolute-paths``), as imports read them. ``save_to_disk`` embeds the bytes of every
image it can, so only a dataset written by other means holds bare paths. :class:`DatasetImages`
is the one reader of a dataset's image column that every command uses (training, distillation,
the feature cache, lane questions, the probe): it applies that rule to every row it decodes or
hashes. A file is opened only if it is a regular file (:func:`cleanmap_train.paths.open_regular`:
a FIFO or a device is refused, never waited on).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..paths import PathOutsideRoot, inside, open_regular, read_regular

#: The longest side an image is decoded at when the caller gives no ``max_side``; larger images are
#: reduced by an integer factor before conversion (no model of this package reads more than 448 px).
DECODE_MAX_SIDE = 4096
#: Formats whose files may hold an animation; one with more than one frame is refused (a clip is
#: not one photo). A multi-picture JPEG (MPO) or a multi-page TIFF is read at its first picture.
ANIMATED_FORMATS = ("GIF", "PNG", "WEBP")
#: The most pixels a WebP is decoded with (about 0.7 GB at its 15 bytes a pixel; 8000 x 6000).
WEBP_MAX_PIXELS = 48_000_000


#: The largest encoded image file read whole (to hash it, :meth:`DatasetImages.encoded`).
IMAGE_MAX_BYTES = 256 * 2**20

#: What a refusal of a dataset image's absolute path suggests.
ALLOW_ABSOLUTE_HINT = "or pass --allow-absolute-paths"


class ImageDecodeError(ValueError):
    """An image cannot be decoded; the message names the file or dataset row."""


def dataset_folder(ds) -> Path | None:
    """The folder a saved dataset was loaded from (where its arrow files lie); None for a dataset
    built in memory, whose image paths are its maker's own."""
    files = getattr(ds, "cache_files", None) or []
    return Path(files[0]["filename"]).parent if files else None


def dataset_image_path(path: str, root: str | Path, where: str, *, allow_absolute: bool = False) -> Path:
    """The file a dataset image given only by ``path`` is read from: ``root / path`` if it lies
    inside ``root``, an absolute path as it is if ``allow_absolute``; else an
    :class:`ImageDecodeError` ``"{where}: image '...' leads outside ..."`` (nothing is opened)."""
    try:
        return inside(root, path, what="image", allow_absolute=allow_absolute, hint=ALLOW_ABSOLUTE_HINT)
    except PathOutsideRoot as e:
        raise ImageDecodeError(f"{where}: {e}") from None


def _default_where(source) -> str:
    if isinstance(source, (str, Path)):
        return str(source)
    if isinstance(source, dict) and source.get("path"):
        return str(source["path"])
    if isinstance(source, (bytes, bytearray, memoryview, dict)):
        return "image bytes"
    return "image"


def _shrink(im: Image.Image, max_side: int | None) -> Image.Image:
    if max_side is None or max(im.size) <= max_side:
        return im
    scale = max_side / max(im.size)
    return im.resize((max(1, round(im.width * scale)), max(1, round(im.height * scale))), Image.BILINEAR)


def _full_scale(im: Image.Image, where: str) -> int | None:
    """The value that stands for white in a 16- or 32-bit single-channel image (65535, or 255 for
    a 32-bit image whose values fit 8 bits); None for the 8-bit modes. Refuses what does not fit."""
    if im.mode.startswith("I;16"):
        return 65535
    if im.mode == "I":
        lo, hi = im.getextrema()
        if lo < 0 or hi > 65535:
            raise ImageDecodeError(f"{where}: cannot read image: 32-bit integer pixels from {lo} to {hi} "
                                   "(only 8- and 16-bit images are read)")
        return 255 if hi <= 255 else 65535
    if im.mode == "F":
        raise ImageDecodeError(f"{where}: cannot read image: floating-point pixels (mode F); "
                               "give an 8- or 16-bit image")
    return None


def _scaled(im: Image.Image, full: int) -> Image.Image:
    """A 16- or 32-bit single-channel image as 8-bit ``L``: ``round(v * 255 / full)``."""
    a = np.asarray(im).astype(np.uint32)
    a *= 255  # in place: one 32-bit copy of the image (or strip), not three
    a += full // 2
    a //= full
    return Image.fromarray(a.astype(np.uint8), mode="L")


def _to_8bit(im: Image.Image, where: str) -> Image.Image:
    """16- and 32-bit single-channel images as 8-bit ``L`` (values scaled, not clipped)."""
    full = _full_scale(im, where)
    return im if full is None else _scaled(im, full)


def _reduce_in_strips(im: Image.Image, factor: int, to_8bit, rows: int = 256) -> Image.Image:
    """``to_8bit(im).reduce(factor)``, in strips of about ``rows`` rows, so that no full-size copy
    is made: for a 1-bit image (PIL cannot reduce mode ``1``) and a 16-bit one (nor ``I;16``, and
    its conversion to 8 bits would hold the full image four bytes a pixel, several times over)."""
    w, h = im.size
    out = Image.new("L", (-(-w // factor), -(-h // factor)))
    step = factor * max(1, rows // factor)  # whole blocks of the reduction in each strip
    for y in range(0, h, step):
        out.paste(to_8bit(im.crop((0, y, w, min(h, y + step)))).reduce(factor), (0, y // factor))
    return out


def _decode(im: Image.Image, where: str, mode: str, max_side: int | None) -> Image.Image:
    """An opened image decoded (reduced first when large), 8-bit, in ``mode``, shrunk to ``max_side``."""
    if im.format in ANIMATED_FORMATS and getattr(im, "is_animated", False):
        raise ImageDecodeError(f"{where}: cannot read image: an animated {im.format} (more than one frame); "
                               "give each frame as an image of its own")
    if im.format == "WEBP" and im.width * im.height > WEBP_MAX_PIXELS:
        raise ImageDecodeError(f"{where}: cannot read image: a {im.width} x {im.height} WebP has more than "
                               f"{WEBP_MAX_PIXELS // 10**6} million pixels (it would decode to about "
                               f"{15 * im.width * im.height / 2**30:.1f} GB)")
    limit = max_side or DECODE_MAX_SIDE
    if im.format == "JPEG" and max(im.size) > limit:
        im.draft(mode if mode in ("RGB", "L") else None, (limit, limit))  # a DCT scale >= the size asked
    im.load()
    full = _full_scale(im, where)
    # with max_side: stay at or above it, the resize below gives it exactly; without: at most the limit
    factor = max(im.size) // max_side if max_side else -(-max(im.size) // limit)
    if factor >= 2:
        if im.mode == "P":  # a palette cannot be averaged: pick pixels, keep the palette
            im = im.resize((max(1, im.width // factor), max(1, im.height // factor)), Image.NEAREST)
        elif im.mode == "1":
            im = _reduce_in_strips(im, factor, lambda strip: strip.convert("L"))
        elif full is not None:
            im = _reduce_in_strips(im, factor, lambda strip: _scaled(strip, full))
        else:
            im = im.reduce(factor)
    elif full is not None:
        im = _scaled(im, full)
    return _shrink(im.convert(mode), max_side)


def load_image(source, where: str | None = None, *, mode: str = "RGB", max_side: int | None = None,
               root: str | Path | None = None, allow_absolute: bool = False) -> Image.Image:
    """``source`` decoded as a PIL image in ``mode``, its longest side shrunk to ``max_side``.

    ``source``: a path, bytes, a ``datasets.Image`` value dict (bytes win over the path) or a PIL
    image. A dict's path alone is read from inside ``root`` (the dataset's folder; an absolute one
    only with ``allow_absolute``, see :func:`dataset_image_path`); without ``root`` it is taken as
    it is (a dataset built in memory). ``where`` names the image in errors (default: its path, or
    "image bytes"). An image
    larger than ``max_side`` (or :data:`DECODE_MAX_SIDE`) is reduced before it is converted; 16-bit
    images are scaled to 8 bits (see the module docstring). Raises :class:`ImageDecodeError`
    ``"{where}: cannot read image: {reason}"``.
    """
    where = where or _default_where(source)
    if isinstance(source, dict):
        if source.get("bytes") is not None:
            source = source["bytes"]
        elif source.get("path"):
            source = source["path"] if root is None else dataset_image_path(source["path"], root, where,
                                                                            allow_absolute=allow_absolute)
        else:
            raise ImageDecodeError(f"{where}: cannot read image: no image data (neither bytes nor a path)")
    if isinstance(source, Image.Image):
        return _shrink(_to_8bit(source, where).convert(mode), max_side)
    if isinstance(source, (bytes, bytearray, memoryview)):
        source = io.BytesIO(bytes(source))
    elif not isinstance(source, (str, Path)):
        raise ImageDecodeError(f"{where}: cannot read image: no image data (got {type(source).__name__})")
    path = source if isinstance(source, (str, Path)) else None
    try:
        if path is not None:  # a regular file only: a FIFO or a device is refused, never waited on
            source = open_regular(path, what="image")
        with source, Image.open(source) as im:
            return _decode(im, where, mode, max_side)
    except ImageDecodeError:
        raise
    except UnidentifiedImageError:  # PIL names an opened file by its descriptor; name it by its path
        what = repr(str(path)) if path is not None else "(the image bytes)"
        raise ImageDecodeError(f"{where}: cannot read image: cannot identify image file {what}") from None
    except Exception as e:  # noqa: BLE001 - PIL raises many types (OSError, SyntaxError, ...) for corrupt data
        raise ImageDecodeError(f"{where}: cannot read image: {e}") from None


class DatasetImages:
    """The ``image`` column of a dataset, every row read under the saved-dataset path rule.

    ``dataset``: a ``datasets.Dataset`` with an ``image`` column (decoded or not); its folder
    (:func:`dataset_folder`) is the root its bare image paths must lie inside, an absolute one read
    only with ``allow_absolute``. ``source`` names the dataset in errors. Every reader of a dataset's
    images goes through here, so no command reads a file that ``cleanmap data validate`` refuses.
    """

    def __init__(self, dataset, source: str, *, allow_absolute: bool = False, column: str = "image"):
        import datasets

        if column not in dataset.column_names:
            raise ValueError(f"{source}: the dataset has no {column!r} column")
        self.root = dataset_folder(dataset)
        images = dataset.select_columns([column])
        if isinstance(images.features[column], datasets.Image):  # decode here, so bad rows get named
            images = images.cast_column(column, datasets.Image(decode=False))
        self.images, self.column = images, column
        self.source, self.allow_absolute = source, allow_absolute

    def __len__(self) -> int:
        return len(self.images)

    def value(self, i: int):
        """Row ``i``'s raw value (``{"bytes", "path"}``, or a PIL image for a dataset in memory)."""
        return self.images[i][self.column]

    def where(self, i: int) -> str:
        return f"{self.source} row {i}"

    def load(self, i: int, where: str | None = None, **kwargs) -> Image.Image:
        """Row ``i`` decoded (:func:`load_image`'s keywords); :class:`ImageDecodeError` naming it."""
        return self.decode(self.value(i), where or self.where(i), **kwargs)

    def decode(self, value, where: str, **kwargs) -> Image.Image:
        """A value of this column decoded under the dataset's path rule."""
        return load_image(value, where, root=self.root, allow_absolute=self.allow_absolute, **kwargs)

    def encoded(self, i: int, where: str | None = None) -> bytes:
        """Row ``i``'s encoded bytes (its file's, read as a regular file of at most
        :data:`IMAGE_MAX_BYTES`, for a row that holds only a path); :class:`ImageDecodeError`
        naming the row for a path the rule refuses or a file that cannot be read."""
        where = where or self.where(i)
        value = self.value(i)
        if isinstance(value, dict) and value.get("bytes") is not None:
            return bytes(value["bytes"])
        path = value.get("path") if isinstance(value, dict) else None
        if not path:
            raise ImageDecodeError(f"{where}: cannot read image: no image data (neither bytes nor a path)")
        file = Path(path) if self.root is None else dataset_image_path(path, self.root, where,
                                                                         allow_absolute=self.allow_absolute)
        try:
            return read_regular(file, what="image", max_bytes=IMAGE_MAX_BYTES)
        except OSError as e:
            raise ImageDecodeError(f"{where}: cannot read image: {e}") from None
