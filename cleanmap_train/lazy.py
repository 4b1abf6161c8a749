"""Package attributes imported on first use (PEP 562), so importing a package loads none of its
heavy submodules: ``cleanmap_train.scoring.settings`` (the ``cleanmap score`` flags) and a recipe's
``distill:`` section load without torch."""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(package: str, exports: dict[str, str], namespace: dict) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for ``package`` whose public name ``n`` lives in the submodule
    ``exports[n]``; a name is imported once and then kept in ``namespace`` (the package's
    ``globals()``)."""

    def __getattr__(name: str):
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{exports[name]}", package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
