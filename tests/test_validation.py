"""flight.validation.check_range: the one range check every parameter dataclass uses."""

from __future__ import annotations

import math

import pytest

from flight.validation import check_range


def test_closed_and_open_lower_bound() -> None:
    check_range("x", 0.0, 0.0, 1.0)
    check_range("x", 1.0, 0.0, 1.0)
    check_range("x", 1e-9, 0.0, 1.0, lo_open=True)
    with pytest.raises(ValueError, match=r"x: want a value in \(0.0, 1.0\], got 0.0"):
        check_range("x", 0.0, 0.0, 1.0, lo_open=True)
    with pytest.raises(ValueError, match=r"x: want a value in \[0.0, 1.0\], got 1.5"):
        check_range("x", 1.5, 0.0, 1.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, True, "1", None])
def test_non_numbers_are_refused(bad: object) -> None:
    with pytest.raises(ValueError, match="x: want a"):
        check_range("x", bad, -10.0, 10.0, lo_open=True)  # type: ignore[arg-type]
