"""One writer per output: an exclusive lock file beside each output a command writes.

``OUTPUT.lock`` (``runs/x.lock`` for the directory ``runs/x``, ``scores.jsonl.lock`` for a
file) is held with ``fcntl.flock`` while the output is written, and holds one JSON line naming
the holder: host, PID, start time and command line. A second writer fails at once with an
:class:`OutputLocked` error that names the holder.

The kernel drops a ``flock`` when its holder dies, so a lock left by a killed process
(``kill -9``) is free: the next writer takes it over and says whose it was. Processes a holder
starts to write the same output (``run.processes``) inherit its lock (:func:`held_lock_fds`), so
it is not free while any of them still runs: a lock held by a live process is never taken over. Forked children
(data-loader or pool workers) share the holder's lock and can keep it for a moment after the
holder is killed; when the recorded holder is a process of this host that is gone, the next
writer waits for them (``stale_grace`` seconds) before it gives up. A holder that finishes
removes the lock file. ``flock`` covers local file systems and NFS (Linux maps it onto NFS
byte-range locks).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import shutil
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

log = logging.getLogger(__name__)

LOCK_SUFFIX = ".lock"
#: The descriptors of the locks this process holds (their ``flock`` s): the processes it starts
#: to write the same output inherit them (:func:`held_lock_fds`), so the lock stays held while any
#: of them runs, even after the process that took it is killed.
_HELD_FDS: set[int] = set()


def held_lock_fds() -> tuple[int, ...]:
    """The file descriptors of every output lock this process holds now (to pass to the processes
    it starts: ``subprocess.Popen(pass_fds=...)``)."""
    return tuple(sorted(_HELD_FDS))
#: Seconds a writer waits for the children of a killed holder (same host) to let go.
STALE_GRACE_SECONDS = 10.0


class OutputRefused(RuntimeError):
    """This process may not write the output (locked by another writer, or refused by a check)."""


class OutputLocked(OutputRefused):
    """Another process holds the output's lock; the message names it."""

    def __init__(self, message: str, holder: Holder | None = None):
        super().__init__(message)
        self.holder = holder


@dataclass(frozen=True)
class Holder:
    """Who holds (or held) a lock, as recorded in the lock file."""

    host: str
    pid: int
    started: str
    command: str

    @classmethod
    def this_process(cls, command: str | None = None) -> Holder:
        if command is None:
            command = " ".join([_program_name(), *sys.argv[1:]])
        return cls(socket.gethostname(), os.getpid(), time.strftime("%Y-%m-%d %H:%M:%S"), command[:300])

    @classmethod
    def parse(cls, text: str) -> Holder | None:
        """The holder recorded in a lock file's text; None when it is empty or not ours."""
        try:
            data = json.loads(text)
            return cls(str(data["host"]), int(data["pid"]), str(data["started"]), str(data["command"]))
        except (ValueError, KeyError, TypeError):
            return None

    def to_text(self) -> str:
        return json.dumps(asdict(self)) + "\n"

    def describe(self) -> str:
        return f"pid {self.pid} on host {self.host} (since {self.started}: {self.command})"

    def is_gone(self) -> bool:
        """True when the holder is a process of this host that no longer runs (unknown elsewhere)."""
        if self.host != socket.gethostname():
            return False
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:  # alive, another user's
            return False
        return False


def _program_name() -> str:
    """``cleanmap``, ``python -m cleanmap_train.train`` or the script's name."""
    argv0 = Path(sys.argv[0]) if sys.argv and sys.argv[0] else Path("python")
    if argv0.name != "__main__.py":
        return argv0.name
    parts, folder = [], argv0.resolve().parent
    while (folder / "__init__.py").is_file():
        parts.insert(0, folder.name)
        folder = folder.parent
    return "python -m " + ".".join(parts or [argv0.parent.name])


def lock_path(output: str | Path) -> Path:
    """The lock file of ``output``: beside it, named ``OUTPUT.lock``."""
    out = Path(output).resolve()
    if not out.name:
        raise OutputRefused(f"{output}: cannot lock the file-system root")
    return out.with_name(out.name + LOCK_SUFFIX)


def _read_holder(fd: int) -> Holder | None:
    try:
        return Holder.parse(os.pread(fd, 4096, 0).decode("utf-8", errors="replace"))
    except OSError:
        return None


def _flock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False


def _busy_message(output: Path, path: Path, holder: Holder | None) -> str:
    who = holder.describe() if holder is not None else "another process (not yet recorded)"
    if holder is not None and holder.is_gone():
        who += ", a process that is gone but whose child processes still hold the lock"
    return (f"{output} is being written by {who}; lock file {path}. "
            "Wait for that run to finish or stop it, or write to another path")


class OutputLock:
    """The exclusive lock of one output path, held with ``flock`` on ``OUTPUT.lock``.

    ``acquire()`` raises :class:`OutputLocked` at once when another process holds it (after up
    to ``stale_grace`` seconds when the recorded holder is a gone process of this host whose
    children still hold it). After ``acquire()``, ``previous`` is the holder recorded by a
    killed run whose lock this one took over (None when the lock was free and clean).
    """

    def __init__(self, output: str | Path, command: str | None = None, *,
                 stale_grace: float = STALE_GRACE_SECONDS):
        self.output = Path(output)
        self.path = lock_path(output)
        self.command = command
        self.stale_grace = stale_grace
        self.previous: Holder | None = None
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> OutputLock:
        if self._fd is not None:
            raise RuntimeError(f"{self.path}: this lock object already holds it")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputRefused(f"{self.path.parent}: cannot create the output's folder: {e.strerror}") from None
        deadline = time.monotonic() + self.stale_grace
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise OutputRefused(f"{self.path}: cannot create the lock file: {e.strerror}") from None
            if not _flock(fd):
                holder = _read_holder(fd)
                os.close(fd)
                if holder is not None and holder.is_gone() and time.monotonic() < deadline:
                    time.sleep(0.2)  # the children of a killed holder are about to exit
                    continue
                raise OutputLocked(_busy_message(self.output, self.path, holder), holder)
            # a finishing holder unlinks the file while it holds it: the inode we locked must
            # still be the one at the path, else lock again
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self.previous = _read_holder(fd)  # a clean release removes the file: any record is stale
        record = Holder.this_process(self.command).to_text().encode("utf-8")
        os.ftruncate(fd, 0)
        os.pwrite(fd, record, 0)
        os.fsync(fd)
        self._fd = fd
        _HELD_FDS.add(fd)
        if self.previous is not None:
            log.warning("note: took over the lock %s left by %s, which no longer runs",
                        self.path, self.previous.describe())
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        _HELD_FDS.discard(fd)
        try:
            with contextlib.suppress(FileNotFoundError):
                if os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                    os.unlink(self.path)  # while still holding it: see acquire()
        finally:
            os.close(fd)

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def check_unlocked(output: str | Path, *, is_main: bool = True) -> None:
    """Raise :class:`OutputLocked` when a live process holds ``output``'s lock; take nothing.

    For failing fast before slow setup (loading a model); the writer still takes the lock. The
    main process looks; in a ``torch.distributed`` group the others raise :class:`OutputRefused`
    with its message."""
    error = None
    if is_main:
        try:
            _check_unlocked(output)
        except OutputLocked as e:
            error = e
    message = _from_main_process(None if error is None else str(error))
    if error is not None:
        raise error
    if message is not None:
        raise OutputRefused(message)


def _check_unlocked(output: str | Path) -> None:
    path = lock_path(output)
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return
    try:
        if not _flock(fd):
            holder = _read_holder(fd)
            if holder is None or not holder.is_gone():
                raise OutputLocked(_busy_message(Path(output), path, holder), holder)
        else:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def _from_main_process(value):
    """``value`` as the main process has it, on every process of an initialised
    ``torch.distributed`` group (unchanged when there is none)."""
    if "torch" not in sys.modules:
        return value
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return value
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]


@contextlib.contextmanager
def locked_output(output: str | Path, command: str | None = None, *, is_main: bool = True,
                  prepare: Callable[[], None] | None = None) -> Iterator[OutputLock | None]:
    """Hold ``output``'s lock on the main process for the ``with`` body.

    ``prepare()`` runs on the main process once the lock is held (e.g. refuse or clear a
    non-empty directory). When the lock or ``prepare`` fails, the main process raises that
    error and, in a ``torch.distributed`` group, every other process raises
    :class:`OutputRefused` with the same message, so none of them writes. Yields the lock on
    the main process and None on the others.
    """
    lock, error = None, None
    if is_main:
        try:
            lock = OutputLock(output, command).acquire()
            if prepare is not None:
                prepare()
        except Exception as e:  # every process must hear of it, whatever it is
            error = e
            if lock is not None:
                lock.release()
    message = _from_main_process(None if error is None else str(error) or type(error).__name__)
    if error is not None:
        raise error
    if message is not None:
        raise OutputRefused(message)
    try:
        yield lock
    finally:
        if lock is not None:
            lock.release()


def output_contents(path: Path) -> list[str]:
    """What an output holds: a directory's entries (``name/`` for a folder, empty folders left
    out), a file's own name, or nothing."""
    path = Path(path)
    if path.is_file() or path.is_symlink():
        return [path.name]
    if not path.is_dir():
        return []
    found = []
    for entry in sorted(path.iterdir()):
        if entry.is_dir() and not entry.is_symlink():
            if any(p.is_file() or p.is_symlink() for p in entry.rglob("*")):
                found.append(entry.name + "/")
        else:
            found.append(entry.name)
    return found


def listing(names: list[str], most: int = 8) -> str:
    """``a, b, c and 4 more``."""
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def claim_output(path: Path, flag: str, *, overwrite: bool, keep: bool = False, hint: str | None = None) -> None:
    """Refuse an output that already holds a result unless ``keep`` (continue it) or ``overwrite``.

    Call it holding the output's :class:`OutputLock`. With ``overwrite`` the earlier contents are
    deleted and a line says what went. Raises :class:`OutputRefused` naming what is there.
    """
    path = Path(path)
    held = output_contents(path)
    if not held or keep:
        return
    if not overwrite:
        raise OutputRefused(f"{flag} {path} already holds {listing(held)}; "
                            + (hint or f"give --overwrite to replace it, or another {flag}"))
    if path.is_dir() and not path.is_symlink():
        for entry in path.iterdir():
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
    else:
        path.unlink()
    log.warning("--overwrite: deleted the earlier contents of %s (%s)", path, listing(held))


class Output(NamedTuple):
    """One path a command writes: the flag that names it and, where the user left the flag out,
    how its default was made (``"OUT with .osm"``)."""

    flag: str
    path: Path
    default: str | None = None

    def named(self) -> str:
        return f"{self.flag} {self.path}" + (f" (the default: {self.default})" if self.default else "")


def _same_path(a: Path, b: Path) -> bool:
    """``a`` and ``b`` are one file: the same inode where both exist (links included), else the
    same resolved path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def _inside(path: Path, folder: Path) -> bool:
    return Path(folder).is_dir() and Path(path).resolve().is_relative_to(Path(folder).resolve())


def refuse_inputs(out: Output, inputs: list[tuple[str, Path | None]]) -> None:
    """Raise :class:`OutputRefused` when ``out`` is one of ``inputs`` (``(flag, path)``; None is
    skipped) or, for a folder, holds one: writing (or clearing) it would destroy that input."""
    for flag, given in inputs:
        if given is None:
            continue
        if _same_path(out.path, Path(given)) or _inside(Path(given), out.path):
            what = "is" if _same_path(out.path, Path(given)) else "holds"
            raise OutputRefused(f"{out.named()} {what} the {flag} input {given}; writing it would destroy "
                                f"that input: give another {out.flag}")


def claim_outputs(outputs: list[Output], inputs: list[tuple[str, Path | None]] = (), *, overwrite: bool,
                  files: bool = False) -> None:
    """:func:`claim_output` for every output of a command, each checked before any is deleted.

    Refused (:class:`OutputRefused`, naming the flags and the path): an output that is one of
    ``inputs`` (``(flag, path)``; None is skipped) or, for a folder, holds one; two outputs on one
    path; with ``files``, an output that is a folder; and, without ``overwrite``, an output that
    already holds something. With ``overwrite`` every output's earlier contents are deleted, so a
    run that stops half-way leaves none of the earlier run's files beside its own.
    """
    outputs = [o._replace(path=Path(o.path)) for o in outputs]
    for i, out in enumerate(outputs):
        if files and out.path.is_dir():
            raise OutputRefused(f"{out.named()} is a folder; it names a file to write")
        refuse_inputs(out, inputs)
        for earlier in outputs[:i]:
            if _same_path(out.path, earlier.path):
                raise OutputRefused(f"{out.named()} is also {earlier.named()}; give each output its own path")
    for out in outputs:
        held = output_contents(out.path)
        if held and not overwrite:
            raise OutputRefused(f"{out.named()} already holds {listing(held)}; give --overwrite to replace it, "
                                f"or another {out.flag}")
    for out in outputs:
        claim_output(out.path, out.flag, overwrite=overwrite)
