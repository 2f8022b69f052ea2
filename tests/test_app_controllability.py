"""companion.controllability: snapshot check and first-command response (pure)."""

from __future__ import annotations

import math

import pytest

from companion.controllability import ControllabilityParams, ResponseCheck, assess
from flight.telemetry import Attitude, EstimatorHealth, VehicleState


def _st(**kw) -> VehicleState:
    base = dict(t_s=10.0, heartbeat_t_s=9.5, armed=True,
                attitude=Attitude(10.0, 0.05, -0.05, 1.0),
                estimator=EstimatorHealth(10.0, True, 0x33F, True, True, True), climb_mps=-0.5)
    base.update(kw)
    return VehicleState(**base)


def test_healthy_is_controllable() -> None:
    v = assess(_st(), 10.0)
    assert v.ok and v.detail == "ok"


@pytest.mark.parametrize("kw, t, word", [
    ({"heartbeat_t_s": 5.0}, 10.0, "no autopilot link"),
    ({"link_lost": True}, 10.0, "no autopilot link"),
    ({"estimator": EstimatorHealth(10.0, False, 0, False, False, False)}, 10.0, "attitude"),
    ({"attitude": Attitude(10.0, math.radians(75), 0.0, 0.0)}, 10.0, "tilt 75 deg"),
    ({"attitude": Attitude(10.0, 0.0, 0.0, 0.0, (6.0, 0.0, 0.0))}, 10.0, "rates 344 deg/s"),
    ({"climb_mps": -12.0}, 10.0, "sinking 12.0 m/s"),
])
def test_not_controllable_reasons(kw, t, word) -> None:
    v = assess(_st(**kw), t)
    assert not v.ok and word in v.detail


def test_response_check() -> None:
    p = ControllabilityParams(window_s=5.0, min_progress_m=1.0, min_speed_mps=0.3)
    r = ResponseCheck(p)
    r.start(0.0, 40.0)
    assert r.update(1.0, 39.9, 0.1) is None
    assert r.update(2.0, 38.9, 0.2) is True  # closed by 1.1 m
    r = ResponseCheck(p)
    r.start(0.0, 40.0)
    assert r.update(3.0, 40.2, 0.0) is None
    assert r.update(5.1, 40.1, 0.05) is False  # nothing within the window
    with pytest.raises(ValueError, match="max_tilt_deg"):
        ControllabilityParams(max_tilt_deg=5.0)
