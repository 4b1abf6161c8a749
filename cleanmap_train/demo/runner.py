"""Running the demo's stages: skip what is already there, show progress and elapsed time.

A :class:`Stage` names its outputs (paths under the run directory), the stages it depends on and
the config sections it reads. After a stage succeeds a marker ``.stages/<name>.json`` records
those settings, the elapsed time and what the stage returned. A later run skips the stage when
its marker and outputs exist, its recorded settings are unchanged and none of its dependencies
ran again in this run; ``force`` redoes everything. Progress is written to ``log`` (stdout by
default) as one line when a stage starts and one when it ends, with the elapsed wall-clock and
CPU time (on a shared machine the CPU time is the better measure of the work done).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from .config import DemoConfig, section_dict

MARKER_DIR = ".stages"


@dataclass(frozen=True)
class Stage:
    """One step of the demo.

    Attributes:
        name: short name (also the marker's file name).
        title: what the stage does, in words, for the progress lines.
        run: ``run(ctx) -> dict`` does the work and returns a small JSON-ready summary.
        outputs: paths relative to the run directory that must exist for a skip.
        depends: names of earlier stages whose outputs this one reads.
        sections: config sections whose values the outputs depend on.
        derived: ``derived(config) -> dict`` of further settings the outputs depend on (e.g. the
            image size read from the recipe), compared like the sections.
    """

    name: str
    title: str
    run: Callable[[StageContext], dict]
    outputs: tuple[str, ...]
    depends: tuple[str, ...] = ()
    sections: tuple[str, ...] = ()
    derived: Callable[[DemoConfig], dict] | None = None

    def settings(self, config: DemoConfig) -> dict:
        """What the stage's marker records and a later run compares."""
        out = section_dict(config, *self.sections)
        if self.derived is not None:
            out["derived"] = self.derived(config)
        return out


@dataclass
class StageContext:
    """What every stage sees: the run directory, the config, earlier stages' summaries, the log."""

    out: Path
    config: DemoConfig
    log: TextIO = field(default_factory=lambda: sys.stdout)
    results: dict[str, dict] = field(default_factory=dict)

    def path(self, *parts: str) -> Path:
        return self.out.joinpath(*parts)

    def say(self, text: str) -> None:
        print(f"   {text}", file=self.log, flush=True)


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children (worker pools)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _marker(out: Path, name: str) -> Path:
    return out / MARKER_DIR / f"{name}.json"


def read_marker(out: Path, name: str) -> dict | None:
    """The marker of stage ``name`` in run directory ``out`` (None if missing or unreadable)."""
    p = _marker(out, name)
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def skip_reason(stage: Stage, ctx: StageContext, ran: set[str], force: bool) -> str | None:
    """Why ``stage`` can be skipped (its outputs and settings are current), or None to run it."""
    if force:
        return None
    if any(d in ran for d in stage.depends):
        return None
    marker = read_marker(ctx.out, stage.name)
    if marker is None or marker.get("settings") != stage.settings(ctx.config):
        return None
    missing = [o for o in stage.outputs if not ctx.path(o).exists()]
    if missing:
        return None
    return f"outputs exist ({', '.join(stage.outputs)})"


def run_stages(stages: Sequence[Stage], ctx: StageContext, *, force: bool = False,
               only: Sequence[str] | None = None) -> dict[str, dict]:
    """Run ``stages`` in order (``only``: just these names, dependencies must already exist).

    Returns ``{stage name: {"status": "ran" | "skipped", "seconds", "result"}}``; ``ctx.results``
    holds each stage's summary (recorded or fresh) for the stages after it.
    """
    names = [s.name for s in stages]
    if only is not None:
        unknown = [n for n in only if n not in names]
        if unknown:
            raise ValueError(f"unknown demo stage(s) {unknown}; stages: {', '.join(names)}")
    ctx.out.mkdir(parents=True, exist_ok=True)
    for s in stages:  # summaries recorded by earlier runs, for stages that do not run now
        marker = read_marker(ctx.out, s.name)
        if marker is not None:
            ctx.results[s.name] = marker.get("result", {})
    ran: set[str] = set()
    status: dict[str, dict] = {}
    total = time.perf_counter()
    selected = [s for s in stages if only is None or s.name in only]
    for k, stage in enumerate(selected, 1):
        head = f"== [{k}/{len(selected)}] {stage.name}: {stage.title}"
        reason = skip_reason(stage, ctx, ran, force)
        if reason is not None:
            marker = read_marker(ctx.out, stage.name) or {}
            print(f"{head} -- skipped, {reason}; --force redoes it", file=ctx.log, flush=True)
            status[stage.name] = {"status": "skipped", "seconds": 0.0, "recorded_seconds": marker.get("seconds"),
                                  "result": ctx.results.get(stage.name, {})}
            continue
        print(head, file=ctx.log, flush=True)
        t0, c0 = time.perf_counter(), _cpu_seconds()
        result = stage.run(ctx) or {}
        seconds, cpu = time.perf_counter() - t0, _cpu_seconds() - c0
        ctx.results[stage.name] = result
        ran.add(stage.name)
        marker = {"stage": stage.name, "seconds": round(seconds, 2), "cpu_seconds": round(cpu, 2), "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
                  "settings": stage.settings(ctx.config), "result": result}
        m = _marker(ctx.out, stage.name)
        m.parent.mkdir(parents=True, exist_ok=True)
        m.write_text(json.dumps(marker, indent=2) + "\n")
        print(f"   done in {seconds:.1f} s, CPU time {cpu:.1f} s (total {time.perf_counter() - total:.1f} s)",
              file=ctx.log, flush=True)
        status[stage.name] = {"status": "ran", "seconds": round(seconds, 2), "cpu_seconds": round(cpu, 2),
                              "result": result}
    return status
