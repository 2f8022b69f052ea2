"""Range validation shared by every frozen parameter dataclass (``__post_init__``)."""

from __future__ import annotations

import math


def check_range(name: str, value: float, lo: float, hi: float, lo_open: bool = False,
                hi_open: bool = False) -> None:
    """Raise ``ValueError`` naming ``name``, the value and the range unless ``value`` is a
    finite number with ``lo <= value <= hi`` (``lo < value`` when ``lo_open``, ``value < hi``
    when ``hi_open``; bools are not numbers here)."""
    span = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ValueError(f"{name}: want a number in {span}, got {value!r}")
    above = value > lo if lo_open else value >= lo
    below = value < hi if hi_open else value <= hi
    if not math.isfinite(float(value)) or not above or not below:
        raise ValueError(f"{name}: want a value in {span}, got {value!r}")
