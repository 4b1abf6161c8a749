"""Decoding one image: the single reader every part of the package uses.

:func:`load_image` takes what the package meets as an image — a file path, raw bytes, a
``datasets.Image`` value (``{"bytes": ..., "path": ...}``, as ``decode=False`` gives it) or a
PIL image — decodes it fully (a truncated file fails here, not later inside a model call) and
returns it in one PIL mode (RGB by default). Anything that does not decode raises
:class:`ImageDecodeError`, a ``ValueError`` whose message names the file or dataset row.
"""

from __future__ import annotations

import io
from pathlib import Path

from PIL import Image


class ImageDecodeError(ValueError):
    """An image cannot be decoded; the message names the file or dataset row."""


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


def load_image(source, where: str | None = None, *, mode: str = "RGB", max_side: int | None = None) -> Image.Image:
    """``source`` decoded as a PIL image in ``mode``, its longest side shrunk to ``max_side``.

    ``source``: a path, bytes, a ``datasets.Image`` value dict (bytes win over the path) or a PIL
    image. ``where`` names the image in errors (default: its path, or "image bytes"). Raises
    :class:`ImageDecodeError` ``"{where}: cannot read image: {reason}"``.
    """
    where = where or _default_where(source)
    if isinstance(source, dict):
        if source.get("bytes") is not None:
            source = source["bytes"]
        elif source.get("path"):
            source = source["path"]
        else:
            raise ImageDecodeError(f"{where}: cannot read image: no image data (neither bytes nor a path)")
    if isinstance(source, Image.Image):
        return _shrink(source.convert(mode), max_side)
    if isinstance(source, (bytes, bytearray, memoryview)):
        source = io.BytesIO(bytes(source))
    elif not isinstance(source, (str, Path)):
        raise ImageDecodeError(f"{where}: cannot read image: no image data (got {type(source).__name__})")
    try:
        with Image.open(source) as im:
            im.load()
            return _shrink(im.convert(mode), max_side)
    except Exception as e:  # noqa: BLE001 - PIL raises many types (OSError, SyntaxError, ...) for corrupt data
        raise ImageDecodeError(f"{where}: cannot read image: {e}") from None
