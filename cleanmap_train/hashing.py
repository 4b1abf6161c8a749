"""Content hashes of files and model directories (the keys of caches and the versions of models)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

BLOCK = 1 << 20


def update_with_file(h, path: Path):
    """Feed hashlib object ``h`` the bytes of ``path``, a block at a time; returns ``h``."""
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(BLOCK), b""):
            h.update(block)
    return h


def update_with_directory(h, directory: Path, skip: Iterable[str] = ()):
    """Feed ``h`` every file under ``directory`` in sorted order, each as its path relative to the
    directory, a NUL byte and its bytes; files named in ``skip`` (notes about the model, not the
    model) are left out. Returns ``h``."""
    d = Path(directory)
    skip = set(skip)
    for path in sorted(p for p in d.rglob("*") if p.is_file() and p.name not in skip):
        h.update(path.relative_to(d).as_posix().encode() + b"\0")
        update_with_file(h, path)
    return h
