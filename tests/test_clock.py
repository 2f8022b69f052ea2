"""flight.clock.TimeMapper: the one autopilot-to-companion clock mapping (the StateTracker's;
the pose buffer's former ClockMap was a second, different one)."""

from __future__ import annotations

import numpy as np
import pytest

import flight.posebuffer
import flight.state
from flight.clock import TimeMapper


def test_minimum_delay_offset_and_reboot() -> None:
    """50 samples at 50 Hz, 2 ms + exponential(10 ms) transport delay: the offset is the
    minimum-delay sample (5.002 s plus the smallest exponential draw, seed 0)."""
    tm = TimeMapper()
    rng = np.random.default_rng(0)
    delays = 0.002 + rng.exponential(0.01, 50)
    for k in range(50):
        t_ap = 100.0 + 0.02 * k
        tm.observe(t_ap, t_ap + 5.0 + delays[k])
    assert tm.offset_s() == pytest.approx(5.0 + delays.min(), abs=1e-9)
    assert tm.to_companion(101.0) == pytest.approx(106.0 + delays.min(), abs=1e-9)
    assert tm.source == "arrival" and tm.resets == 0
    tm.observe(1.0, 2.0)  # autopilot reboot: estimate restarts
    assert tm.offset_s() == pytest.approx(1.0) and tm.resets == 1


def test_no_estimate_and_bad_samples() -> None:
    tm = TimeMapper()
    assert tm.offset_s() is None and tm.to_companion(5.0) is None
    tm.observe(float("nan"), 3.0)
    tm.observe(0.0, 3.0)  # boot time 0: not stamped
    assert tm.offset_s() is None
    tm.observe_timesync(sent_s=10.0, autopilot_s=5.0, received_s=11.5)  # rtt 1.5 s: ignored
    assert tm.offset_s() is None
    tm.observe_timesync(sent_s=10.0, autopilot_s=5.0, received_s=10.01)
    assert tm.offset_s() == pytest.approx(5.005) and tm.source == "timesync"


def test_parameters_are_range_checked() -> None:
    with pytest.raises(ValueError, match=r"TimeMapper.bins: want a value in \[1, 10000\], got 0"):
        TimeMapper(bins=0)
    with pytest.raises(ValueError, match="TimeMapper.timesync_samples"):
        TimeMapper(timesync_samples=20000)


def test_one_clock_mapping() -> None:
    assert flight.state.TimeMapper is TimeMapper
    assert isinstance(flight.state.StateTracker().time, TimeMapper)
    assert not hasattr(flight.posebuffer, "ClockMap")
