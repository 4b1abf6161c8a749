"""Paths read from files stay inside their root.

An annotation row, a file list, a dataset row or a model directory's ``config.json`` names other
files by path. Such a path is untrusted input: ``../../home/me/.ssh/id_rsa`` or a symlink to
``/etc`` would make the package read a file the user never meant to hand it. :func:`inside`
resolves a path given relative to its root (symlinks followed) and refuses it unless the result
lies inside the root; an absolute path is refused unless the caller allows it (where the format
documents absolute paths and the user asked for them). A folder scan names files too: its links
that lead out of the folder are refused by :func:`refuse_links_out`.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path


class PathOutsideRoot(ValueError):
    """A path read from a file leads outside its root (or is absolute where that is refused)."""


def inside(root: str | Path, entry: str | Path, *, what: str = "path", allow_absolute: bool = False,
           hint: str = "") -> Path:
    """``root / entry``, resolved, if it lies inside ``root`` (resolved too); else
    :class:`PathOutsideRoot` naming ``what`` and the entry.

    An absolute ``entry`` is returned as it is when ``allow_absolute`` (not contained), and refused
    otherwise; ``hint`` is added to that refusal (e.g. the flag that allows it).
    """
    entry_path = Path(entry)
    if "\x00" in str(entry):
        raise PathOutsideRoot(f"{what} {str(entry)!r} is not a path (it holds a NUL byte)")
    if entry_path.is_absolute():
        if allow_absolute:
            return entry_path
        raise PathOutsideRoot(f"{what} {str(entry)!r} is an absolute path; give it relative to {root}"
                              + (f" ({hint})" if hint else ""))
    base = Path(root).resolve()
    try:
        target = (base / entry_path).resolve()
    except (RuntimeError, OSError) as e:  # a symlink loop (RuntimeError before Python 3.13)
        raise PathOutsideRoot(f"{what} {str(entry)!r} under {root} cannot be resolved ({e})") from None
    if not target.is_relative_to(base):
        raise PathOutsideRoot(f"{what} {str(entry)!r} leads outside {root} (to {target}); "
                              "paths read from a file must stay inside their root")
    return target


def refuse_links_out(root: str | Path, files: Iterable[str | Path], *, what: str = "image") -> None:
    """:class:`PathOutsideRoot` for the first of ``files`` (found by scanning the folder ``root``)
    that is a symbolic link leading out of ``root``; a link that leads to no file is the caller's."""
    for p in map(Path, files):
        if p.is_symlink() and p.exists():
            inside(root, p.relative_to(root), what=what)
