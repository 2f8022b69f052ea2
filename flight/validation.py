"""Range validation shared by every frozen parameter dataclass (``__post_init__``)."""

from __future__ import annotations

import math


def check_range(name: str, value: float, lo: float, hi: float) -> None:
    """Raise ``ValueError`` naming ``name``, the value and the range unless ``value`` is a
    finite number with ``lo <= value <= hi`` (bools are not numbers here)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ValueError(f"{name}: want a number in [{lo}, {hi}], got {value!r}")
    if not math.isfinite(float(value)) or not lo <= value <= hi:
        raise ValueError(f"{name}: want a value in [{lo}, {hi}], got {value!r}")
