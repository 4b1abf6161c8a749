"""How the demo's README writes a number: a value, an interval, a share, a target's verdict."""

from __future__ import annotations


def num(v, d: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(num(x, d) for x in v) + "]"
    return f"{v:.{d}f}" if isinstance(v, float) else str(v)


def interval(ci) -> str:
    return "" if not ci else f" [{ci[0]:.2f}, {ci[1]:.2f}]"


def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def met(ok) -> str:
    return "-" if ok is None else ("**met**" if ok else "**not met**")


def at_least(x, goal: float) -> bool:
    return x is not None and x >= goal
