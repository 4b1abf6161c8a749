"""The ``cleanmap`` command: a thin argparse front over the library.

Each command lives in its own module with a ``register(subparsers)`` function that adds its
parser (and sub-commands) and sets ``func`` (a callable taking the parsed namespace and returning
an exit status). Usage errors exit with status 2 and a one-line message naming the bad argument:
a :class:`UsageError` (bad input the command found) or a
:class:`cleanmap_train.config.ConfigError` (a recipe, config file or model directory config that
is wrong, the message naming the file and the key). A write that fails (a full disk, a read-only
folder: :class:`cleanmap_train.atomic.OutputWriteError`, or the same refusal raised by a library
in its own type, :func:`cleanmap_train.atomic.write_failure_cause`) is one line naming the file
and what was kept, exit 1; a command says what its run kept through its parser's default
``kept_on_write_failure`` (``args -> str``). Ctrl-C (``KeyboardInterrupt``) is one line too, exit
130, saying what the run kept (a command's ``kept_on_interrupt``, else its
``kept_on_write_failure``). Every other exception is no usage error and propagates with its
traceback, however deep in training or model loading it was raised.

Only the module of the command being run is imported and registered; the other commands appear
by name and help line alone. So ``cleanmap --help`` and ``cleanmap confidence ...`` never import
torch, and a command's own heavy imports wait until its ``run`` function needs them.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from ..atomic import OutputWriteError, write_failure_cause
from ..config import ConfigError

#: Command -> (module of :mod:`cleanmap_train.cli` that registers it, its line in ``cleanmap
#: --help``), in help order. The line is the ``help=`` the module gives its parser.
COMMANDS: dict[str, tuple[str, str]] = {
    "confidence": ("confidence", "GCS and DPCS from factor scores"),
    "data": ("data", "make, import, validate and look at datasets"),
    "annotate": ("annotate", "human ratings with Label Studio: config, tasks, push, import"),
    "demo": ("demo", "run the whole method on the embedded default (CPU, no downloads)"),
    "fusion": ("fusion", "confidence-driven local map fusion and map update"),
    "eval": ("evaluate", "evaluate scores against references"),
    "score": ("score", "score images for lane-visibility confidence"),
    "export": ("export", "export a checkpoint as a deployable model directory"),
    "train": ("train", "train the scoring MLLM with a recipe (accelerate)"),
    "model": ("model", "inspect model architectures"),
}


class UsageError(Exception):
    """Bad user input detected after parsing; reported as ``cleanmap: error: ...`` with exit 2."""


def command_named(argv: list[str]) -> str | None:
    """The command an argument list runs: its first argument that is not an option (the
    ``cleanmap`` parser itself takes only ``-h``), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``cleanmap`` parser with ``command`` fully registered by its module; every other
    command is a bare entry (name and help line) that only ``cleanmap --help`` shows."""
    parser = argparse.ArgumentParser(
        prog="cleanmap",
        description="CleanMAP: score road images for lane visibility, evaluate, fuse local maps.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_line) in COMMANDS.items():
        if name == command:
            importlib.import_module(f"{__name__}.{module}").register(sub)
        else:
            sub.add_parser(name, help=help_line)
    return parser


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is when a record is emitted (a test's capture, a
    redirected stream), not to the one of when the handler was made."""

    def __init__(self):
        super().__init__()
        self.setFormatter(logging.Formatter("%(message)s"))

    def emit(self, record):
        self.stream = sys.stderr
        super().emit(record)


def show_library_messages() -> None:
    """The package's log records of level INFO and above on stderr, once per process (the
    library logs through ``logging.getLogger(__name__)`` and prints nothing itself)."""
    package = logging.getLogger("cleanmap_train")
    if not any(isinstance(h, _StderrHandler) for h in package.handlers):
        package.addHandler(_StderrHandler())
        package.setLevel(logging.INFO)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    show_library_messages()
    args = build_parser(command_named(argv)).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, ConfigError) as e:
        print(f"cleanmap {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        signum = getattr(e, "signum", None)  # a SIGTERM passed on to the processes a command started
        print(f"cleanmap {args.command}: {interrupted_line(args, signum)}", file=sys.stderr)
        return INTERRUPTED if signum is None else 128 + signum
    except Exception as e:
        line = write_failure_line(e, args)
        if line is None:
            raise
        print(f"cleanmap {args.command}: error: {line}", file=sys.stderr)
        return 1


#: The exit status of a command stopped by Ctrl-C (128 + SIGINT, as a shell reports it).
INTERRUPTED = 130


def interrupted_line(args, signum: int | None = None) -> str:
    """``"interrupted (Ctrl-C); kept ..."`` (``"stopped by SIGTERM; ..."`` for ``signum``): what the
    command's run kept, as far as it can say."""
    kept = getattr(args, "kept_on_interrupt", None) or getattr(args, "kept_on_write_failure", None)
    try:
        said = kept(args) if kept is not None else None
    except Exception:  # noqa: BLE001 - the report of an interrupt must not fail in turn
        said = None
    import signal

    what = "interrupted (Ctrl-C)" if signum is None else f"stopped by {signal.Signals(signum).name}"
    return what + (f"; {said}" if said else "")


def write_failure_line(error: Exception, args) -> str | None:
    """The one line of a write the storage refused (None for any other error): the file (the
    error's own, else the command's ``--out`` / output directory), the cause and what was kept."""
    kept = getattr(args, "kept_on_write_failure", None)
    if isinstance(error, OutputWriteError):
        line = str(error)
    else:
        cause = write_failure_cause(error)
        where = getattr(error, "filename", None) or getattr(args, "out", None) or getattr(args, "output_dir", None)
        if cause is None or where is None:
            return None
        line = f"{where}: cannot write ({cause})"
    return line + (f"; {kept(args)}" if kept is not None else "")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
