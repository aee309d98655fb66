"""Plain-text tables and machine descriptions for the command's output, and option
types that check their ranges."""

from __future__ import annotations

import argparse
import platform

__all__ = ["_table", "_fmt", "_machine", "positive_int", "nonneg_int", "positive", "nonnegative",
           "probability", "fraction"]


def _table(rows: list[dict], *, title: str | None = None) -> str:
    """A plain-text table (right-aligned numbers) of a list of same-keyed dicts."""
    if not rows:
        return ""
    keys = list(rows[0])
    cells = [[k for k in keys]] + [[_fmt(r[k]) for k in keys] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(keys))]
    lines = []
    if title:
        lines.append(title)
    for n, row in enumerate(cells):
        lines.append("  ".join(
            c.ljust(w) if n == 0 or not isinstance(rows[n - 1][k], (int, float)) else c.rjust(w)
            for c, w, k in zip(row, widths, keys, strict=True)))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def _machine() -> str:
    import os

    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


# Option types that check ranges as the command line is read, so a wrong value fails
# at once, in argparse's words ("argument --batch: must be >= 1, got 0").


def _number(kind, ok, want: str):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text}")
        return v

    parse.__name__ = want
    return parse


positive_int = _number(int, lambda v: v >= 1, ">= 1")
nonneg_int = _number(int, lambda v: v >= 0, ">= 0")
positive = _number(float, lambda v: v > 0, "> 0")
nonnegative = _number(float, lambda v: v >= 0, ">= 0 (0 = off)")
probability = _number(float, lambda v: 0.0 <= v <= 1.0, "in [0, 1]")
fraction = _number(float, lambda v: 0.0 < v < 1.0, "in (0, 1)")
