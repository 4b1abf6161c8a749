"""Paths read from files stay inside their root.

An annotation row, a file list, a dataset row or a model directory's ``config.json`` names other
files by path. Such a path is untrusted input: ``../../home/me/.ssh/id_rsa`` or a symlink to
``/etc`` would make the package read a file the user never meant to hand it. :func:`inside`
resolves a path given relative to its root (symlinks followed) and refuses it unless the result
lies inside the root; an absolute path is refused unless the caller allows it (where the format
documents absolute paths and the user asked for them). A folder scan names files too: its links
that lead out of the folder are refused by :func:`refuse_links_out`.

Reading a named file is the job of :func:`open_regular` and :func:`read_regular` (the package's one
reader of files named by data): only a regular file is opened. A FIFO would block the reader
forever, a device (``/dev/zero``) never ends, so both are refused with :class:`NotARegularFile`
before a byte is read (the file is opened non-blocking, then checked on the open descriptor);
with ``root``, a file whose resolved path (links followed) lies outside it is refused as
:func:`inside` refuses it; ``max_bytes`` bounds what is read.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO


class PathOutsideRoot(ValueError):
    """A path read from a file leads outside its root (or is absolute where that is refused)."""


class NotARegularFile(OSError):
    """A path names a FIFO, a device, a socket or a folder where a file's bytes are read (an
    ``OSError``, as the other reasons a file cannot be read are)."""


class FileTooLarge(OSError):
    """A file is larger than its reader's bound."""


def _kind(mode: int) -> str:
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISDIR(mode):
        return "a folder"
    return "not a regular file"


def open_regular(path: str | Path, *, what: str = "file", root: str | Path | None = None) -> BinaryIO:
    """``path`` opened for binary reading if it is a regular file (links followed).

    Refuses a FIFO, a device, a socket or a folder with :class:`NotARegularFile`
    ``"{path}: {what} is a FIFO (named pipe), not a regular file"`` without blocking on it; with
    ``root``, a path that resolves outside ``root`` with :class:`PathOutsideRoot`. A missing file
    is ``FileNotFoundError`` as :func:`open` raises it.
    """
    p = Path(path)
    if root is not None:
        base = Path(root).resolve()
        try:
            target = p.resolve()
        except (RuntimeError, OSError) as e:
            raise PathOutsideRoot(f"{what} {str(p)!r} cannot be resolved ({e})") from None
        if not target.is_relative_to(base):
            raise PathOutsideRoot(f"{what} {str(p)!r} leads outside {root} (to {target}); "
                                  "a link out of its folder is not followed")
    fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise NotARegularFile(f"{p}: {what} is {_kind(mode)}, not a regular file")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | Path, *, what: str = "file", root: str | Path | None = None,
                 max_bytes: int | None = None) -> bytes:
    """The bytes of the regular file ``path`` (:func:`open_regular`'s refusals); one larger than
    ``max_bytes`` is :class:`FileTooLarge` naming both sizes, read no further than the bound."""
    with open_regular(path, what=what, root=root) as fh:
        if max_bytes is None:
            return fh.read()
        data = fh.read(max_bytes + 1)
        if len(data) > max_bytes:
            size = os.fstat(fh.fileno()).st_size
            raise FileTooLarge(f"{path}: {what} of {size:,} bytes is larger than the {max_bytes:,} bytes read")
        return data


def read_regular_text(path: str | Path, *, what: str = "file", root: str | Path | None = None,
                      max_bytes: int | None = None, encoding: str = "utf-8", errors: str = "strict") -> str:
    """:func:`read_regular` decoded (``UnicodeDecodeError`` as ``bytes.decode`` raises it)."""
    return read_regular(path, what=what, root=root, max_bytes=max_bytes).decode(encoding, errors)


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
