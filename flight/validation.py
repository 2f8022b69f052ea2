"""Range validation shared by every frozen parameter dataclass (``__post_init__``)."""

from __future__ import annotations

import math


def check_range(name: str, value: float, lo: float, hi: float, lo_open: bool = False) -> None:
    """Raise ``ValueError`` naming ``name``, the value and the range unless ``value`` is a
    finite number with ``lo <= value <= hi`` (``lo < value`` when ``lo_open``; bools are not
    numbers here)."""
    lb = "(" if lo_open else "["
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ValueError(f"{name}: want a number in {lb}{lo}, {hi}], got {value!r}")
    above = value > lo if lo_open else value >= lo
    if not math.isfinite(float(value)) or not above or not value <= hi:
        raise ValueError(f"{name}: want a value in {lb}{lo}, {hi}], got {value!r}")
