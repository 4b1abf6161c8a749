"""Atomic output files: a file either holds everything its writer meant to write, or is not there.

Every file the package writes goes through this module: the bytes go to a temporary name in the
target's own folder (``.NAME.<random>.tmp``, same file system), are flushed and ``fsync``-ed, and the
temporary file is renamed over the target (``os.replace``, atomic on POSIX), after which the folder
is ``fsync``-ed so the rename itself survives a crash. A writer killed at any moment (``kill -9``,
a full disk, a power cut) leaves the old file or none, never a cut-short one that looks complete;
a leftover ``.NAME.*.tmp`` is the only trace, and the next write of ``NAME`` removes it.

:func:`atomic_path` gives a library that writes a path itself (``pyarrow.parquet.write_table``,
``lanelet2.io.writeRobust``, ``matplotlib``'s ``savefig``) the temporary path to write to;
:func:`atomic_dir` does the same for a whole folder (``Dataset.save_to_disk``): the folder is
filled under ``.NAME.<random>.tmp`` and renamed onto ``NAME`` when complete (an earlier ``NAME`` is
renamed aside first and deleted after: two renames, so only a kill between them leaves ``NAME``
missing, with both folders beside it). :func:`write_text`, :func:`write_bytes` and
:func:`write_json` cover the common cases, :func:`save_figure` a matplotlib figure.

An ``OSError`` while writing (``ENOSPC``, ``EDQUOT``, ``EROFS``, a permission) becomes
:class:`OutputWriteError`, one line naming the file and the cause; the CLI prints it and exits 1.
Libraries that write on their own report a full disk in their own types (safetensors'
``SafetensorError``, torch's ``RuntimeError`` from its zip writer, pyarrow's ``OSError``);
:func:`write_failure_cause` recognises them, so that the CLI can say the same one line.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


class OutputWriteError(OSError):
    """Writing an output failed (disk full, read-only, permission); the message names the file,
    the cause and what is still on disk; ``errno`` is the cause's."""

    def __init__(self, message: str, errno: int | None = None):
        super().__init__(message)
        self.errno = errno

    def __str__(self) -> str:
        return str(self.args[0])


def fsync_dir(directory: str | Path) -> None:
    """Make a rename or a new file in ``directory`` durable (no-op where folders cannot be opened)."""
    try:
        fd = os.open(str(directory), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # a file system that cannot fsync a folder: the rename itself stands
        pass
    finally:
        os.close(fd)


def _stale_temporaries(path: Path) -> list[Path]:
    return list(path.parent.glob(f".{path.name}.*.tmp*")) if path.parent.is_dir() else []


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def write_failed(path: str | Path, error: OSError, kept: str) -> OutputWriteError:
    """The one-line error for a failed write of ``path``: ``"{path}: cannot write (cause); kept"``."""
    cause = error.strerror or str(error)
    return OutputWriteError(f"{path}: cannot write ({cause}); {kept}", error.errno)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; renamed onto ``path`` when the block ends.

    The block writes the temporary file by name (closing it itself); it is fsync-ed and renamed
    only if the block returns normally, and removed otherwise. Raises
    :class:`OutputWriteError` for an ``OSError`` while writing or renaming.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        for old in _stale_temporaries(path):
            _remove(old)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
    except OSError as e:
        raise write_failed(path, e, "nothing was written") from None
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        if path.exists():  # keep the target's permission bits, as an in-place write would
            with contextlib.suppress(OSError):
                os.chmod(tmp, path.stat().st_mode & 0o7777)
        else:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        kept = "its previous version is unchanged" if path.exists() else "nothing was written"
        raise write_failed(path, e, kept) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _fsync_tree(folder: Path) -> None:
    """fsync every file under ``folder``, then each folder (deepest first)."""
    folders = [folder]
    for entry in folder.rglob("*"):
        if entry.is_symlink():
            continue
        if entry.is_dir():
            folders.append(entry)
        else:
            with open(entry, "rb") as fh:
                os.fsync(fh.fileno())
    for d in sorted(folders, key=lambda p: len(p.parts), reverse=True):
        fsync_dir(d)


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """A temporary folder beside ``path`` to fill; it replaces ``path`` when the block ends.

    The folder ``.NAME.<random>.tmp`` (same file system) is fsync-ed and renamed onto ``path`` only
    if the block returns normally; an earlier folder or file at ``path`` is renamed aside first and
    deleted once the new one is in place. A block that raises (a full disk, a kill by ``Ctrl-C``)
    leaves ``path`` as it was and removes the temporary folder; a process killed outright leaves
    only the ``.NAME.*.tmp`` folder, which the next write of ``NAME`` removes. Raises
    :class:`OutputWriteError` for an ``OSError`` while writing or renaming.
    """
    path = Path(path)
    existed = path.exists() or path.is_symlink()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        for old in _stale_temporaries(path):
            _remove(old)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    except OSError as e:
        raise write_failed(path, e, "nothing was written") from None
    aside = None
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's folder is private
        _fsync_tree(tmp)
        if existed:
            aside = tmp.with_name(tmp.name + "-old")
            os.replace(path, aside)
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except OSError as e:
        if aside is not None and aside.exists() and not path.exists():
            os.replace(aside, path)  # the rename of the new folder failed: the old one goes back
            aside = None
        shutil.rmtree(tmp, ignore_errors=True)
        kept = "its previous version is unchanged" if existed else "nothing was written"
        raise write_failed(path, e, kept) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if aside is not None:
        with contextlib.suppress(OSError):  # the new folder stands; a leftover goes with the next write
            _remove(aside)


#: errno values of a write the storage refused: full disk, quota, file-size limit, read-only.
DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS})
_ERRNO_IN_TEXT = re.compile(r"(?:os error|errno)\s*(\d+)", re.IGNORECASE)


def write_failure_cause(error: BaseException) -> str | None:
    """The cause (``"No space left on device"``) when ``error`` is a write that the storage
    refused, as libraries raise it in their own types; None for any other error.

    Recognised: an ``OSError`` with an errno of :data:`DISK_ERRNOS`; an error whose message names
    one (safetensors: ``"I/O error: File too large (os error 27)"``, pyarrow: ``"[errno 28]"``);
    torch's zip writer (``torch.save``), whose ``RuntimeError`` names no cause
    (``"PytorchStreamWriter failed writing file"``, ``"unexpected pos"``)."""
    if isinstance(error, OutputWriteError):
        return None  # already one line
    if isinstance(error, OSError) and error.errno in DISK_ERRNOS:
        return os.strerror(error.errno)
    text = str(error)
    for m in _ERRNO_IN_TEXT.finditer(text):
        if int(m.group(1)) in DISK_ERRNOS:
            return os.strerror(int(m.group(1)))
    if isinstance(error, RuntimeError) and "inline_container.cc" in text and (
            "unexpected pos" in text or "failed writing" in text or "file write failed" in text):
        return "torch could not write the whole file: a full disk or a file-size limit"
    return None


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; returns ``path``."""
    return write_bytes(path, text.encode(encoding))


def write_json(path: str | Path, obj, *, indent: int | None = 2, **dumps) -> Path:
    """``json.dumps(obj)`` plus a newline, written atomically; ``dumps`` go to :func:`json.dumps`."""
    return write_text(path, json.dumps(obj, indent=indent, **dumps) + "\n")


def save_figure(fig, path: str | Path, **savefig) -> Path:
    """``fig.savefig`` onto ``path`` atomically, in the format its suffix names (``.png``, ``.svg``,
    ``.pdf``; the temporary name's ``.tmp`` would not say); ``savefig`` go to ``Figure.savefig``."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if not fmt:
        raise ValueError(f"{path}: a figure path needs a suffix naming its format (e.g. .png)")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, **savefig)
    return path
