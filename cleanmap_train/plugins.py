"""Entry points: how packages plug training kinds and scorers into the lower layers.

A distribution declares plug-ins in its ``pyproject.toml`` under a group
(``[project.entry-points."cleanmap_train.scorers"]``, ``."cleanmap_train.training_kinds"``); the
registries (:mod:`cleanmap_train.scoring.loaders`, :mod:`cleanmap_train.train.kinds`) read them
here, by name, importing nothing until one is used (the packaging spec:
https://packaging.python.org/en/latest/specifications/entry-points/).

:func:`importlib.metadata.entry_points` keeps one metadata directory per distribution name, the
first on ``sys.path``; a stale ``*.egg-info`` left in a source checkout (the current directory
comes first) would then hide the installed metadata of the same distribution. So each
distribution is read from its first metadata directory that declares the group.
"""

from __future__ import annotations

from importlib import metadata

from .config import ConfigError


def _normalized(name: str) -> str:
    return name.lower().replace("-", "_").replace(".", "_")


def entry_points(group: str) -> dict[str, metadata.EntryPoint]:
    """The entry points of ``group`` by name.

    Raises:
        ConfigError: two distributions declare the same name with different targets.
    """
    seen_dists: set[str] = set()
    found: dict[str, metadata.EntryPoint] = {}
    for dist in metadata.distributions():
        declared = [ep for ep in dist.entry_points if ep.group == group]
        name = _normalized(dist.metadata["Name"] or "")
        if not declared or name in seen_dists:
            continue
        seen_dists.add(name)
        for ep in declared:
            if ep.name in found and found[ep.name].value != ep.value:
                raise ConfigError(f"{ep.name!r} has two entry points in group {group!r}: "
                                  f"{found[ep.name].value} and {ep.value}")
            found.setdefault(ep.name, ep)
    return found
