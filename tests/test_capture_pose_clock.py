"""companion.capture_pose: a SITL at 2x speed (the autopilot's velocities are metres per
autopilot second, the samples stamped on the companion clock) at a plane's 18 m/s — the
capture-time fusion estimates the clock rate and stops re-initialising; at 1x the rate is 1."""

from __future__ import annotations

import math

import numpy as np

from companion.capture_pose import CapturePose
from flight.geodesy import LocalFrame
from flight.telemetry import GpsInfo, Position, VehicleState

HOME = (-35.363261, 149.165230, 584.0)


def _fly(speedup: float, cp: CapturePose | None = None, seconds: float = 60.0,
         rate_hz: float = 5.0, speed_mps: float = 18.0) -> CapturePose:
    """A plane flying a 150 m radius circle; GLOBAL_POSITION_INT at ``rate_hz`` companion
    time, ``speedup`` autopilot seconds per companion second, 2 cm of position noise."""
    rng = np.random.default_rng(7)
    frame = LocalFrame(*HOME)
    cp = cp or CapturePose()
    gps = GpsInfo(0.0, 3, 12, 0.8, 1.2)
    r = 150.0
    for k in range(int(seconds * rate_hz)):
        t_c = k / rate_hz
        t_ap = t_c * speedup
        a = speed_mps * t_ap / r
        n, e = r * math.sin(a), r * (1 - math.cos(a))
        vn, ve = speed_mps * math.cos(a), speed_mps * math.sin(a)
        # the arrival jitter of the companion's stamps: up to 20 ms
        t_s = t_c + float(rng.uniform(0.0, 0.02))
        lat, lon, alt = frame.to_geodetic((n + rng.normal(0, 0.02), e + rng.normal(0, 0.02),
                                           -100.0))
        pos = Position(t_s, lat, lon, alt, 100.0, (vn, ve, 0.0))
        cp.observe(VehicleState(t_s=t_s, position=pos, gps=gps))
    return cp


def test_speedup_2_rate_estimated_and_no_reinitialisation() -> None:
    cp = _fly(2.0)
    assert cp.fusion is not None
    assert abs(cp.clock.rate - 2.0) < 0.05
    assert cp.fusion.reinits <= 1  # at most once, before the rate is known (~2 s of flight)


def test_without_the_rate_the_same_flight_keeps_reinitialising() -> None:
    """The check above can fail: with the rate pinned to 1 the filter re-initialises again
    and again (what the real ArduPlane test logged)."""
    cp = CapturePose()
    cp.clock.min_travel_m = math.inf  # never trusts its fit: rate stays 1
    _fly(2.0, cp)
    assert cp.fusion is not None and cp.fusion.reinits >= 5


def test_real_time_rate_is_one() -> None:
    cp = _fly(1.0)
    assert cp.clock.rate == 1.0 and abs(cp.clock.estimate - 1.0) < 0.02
    assert cp.fusion is not None and cp.fusion.reinits == 0
