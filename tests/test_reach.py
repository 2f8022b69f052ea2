"""companion.reach: kinematics from velocity samples and the thrust-loss touchdown prediction,
on hand-built telemetry with exact answers."""

from __future__ import annotations

import math

import pytest

from companion.reach import (
    Kinematics,
    ThrustLossParams,
    _rotating_push,
    estimate_kinematics,
    predict_touchdown,
    steer_distance_m,
)


def test_kinematics_is_the_least_squares_line() -> None:
    # v(t) = v0 + a t exactly, 10 Hz, plus an old sample outside the window
    samples = [(t / 10.0, 1.0 + 0.5 * t / 10.0, -2.0, 3.0 * t / 10.0) for t in range(0, 11)]
    samples.insert(0, (-5.0, 99.0, 99.0, 99.0))
    k = estimate_kinematics(samples, window_s=1.0)
    assert k is not None and k.n_samples == 11 and k.t_s == 1.0
    assert k.vel_ned_mps == pytest.approx((1.5, -2.0, 3.0))
    assert k.acc_ned_mps2 == pytest.approx((0.5, 0.0, 3.0))
    assert estimate_kinematics([(0.0, 1.0, 1.0, 1.0)]) is None
    assert estimate_kinematics([(0.0, 1.0, 1.0, 1.0), (0.1, math.nan, 1.0, 1.0)]) is None


def test_steady_sink_and_drift_give_exact_touchdown() -> None:
    # already at the steady state (no acceleration): 20 m at 4 m/s = 5 s; 2 m/s east → 10 m E
    k = Kinematics(0.0, (0.0, 2.0, 4.0), (0.0, 0.0, 0.0), 10)
    p = ThrustLossParams(prior_sink_mps=1.0, base_radius_m=1.0, drift_error_frac=0.25,
                         saturated_lean_deg=0.0, speed_mps=1.0)
    sat = predict_touchdown(k, 20.0, saturated=True, p=p)
    assert sat.t_air_s == pytest.approx(5.0, abs=1e-6)
    assert sat.drift_ne_m == pytest.approx((0.0, 10.0), abs=1e-6)
    assert sat.radius_m == pytest.approx(1.0 + 0.25 * 10.0)
    assert sat.reaches(0.0, 12.0) and not sat.reaches(0.0, 14.0) and not sat.reaches(0.0, 0.0)
    # not saturated: 1 m/s of steering for 5 s on top
    free = predict_touchdown(k, 20.0, saturated=False, p=p)
    assert free.radius_m == pytest.approx(sat.radius_m + 5.0)


def test_building_sink_follows_the_first_order_model() -> None:
    # v0 = 0, a0 = 2 m/s² down, tau 4 s → v_inf = 8 m/s; h(t) = 8 t - 32 (1 - e^{-t/4})
    k = Kinematics(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 2.0), 10)
    p = ThrustLossParams(prior_sink_mps=0.5, drag_time_s=4.0, dt_s=0.005)
    pred = predict_touchdown(k, 25.0, saturated=True, p=p)
    t = pred.t_air_s
    assert 8.0 * t - 32.0 * (1.0 - math.exp(-t / 4.0)) == pytest.approx(25.0, abs=0.05)
    assert pred.drift_ne_m == pytest.approx((0.0, 0.0))
    # with no sink observed yet the prior sink bounds the time in the air
    still = Kinematics(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 10)
    p2 = ThrustLossParams(prior_sink_mps=3.0, drag_time_s=0.2, dt_s=0.005)
    assert predict_touchdown(still, 30.0, True, p2).t_air_s == pytest.approx(10.2, abs=0.1)


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="drag_time_s"):
        ThrustLossParams(drag_time_s=0.0)
    with pytest.raises(ValueError, match="base_radius_m"):
        ThrustLossParams(base_radius_m=math.nan)


def test_saturated_steering_is_the_lean_accel_against_drag() -> None:
    # 20 m at 4 m/s = 5 s in the air; 10° of lean: a = g tan 10° against drag tau 4 s
    k = Kinematics(0.0, (0.0, 0.0, 4.0), (0.0, 0.0, 0.0), 10)
    p = ThrustLossParams(prior_sink_mps=1.0, base_radius_m=1.0, drift_error_frac=0.25,
                         saturated_lean_deg=10.0, steer_frac=0.5, drag_time_s=4.0)
    pred = predict_touchdown(k, 20.0, saturated=True, p=p)
    a = 9.80665 * math.tan(math.radians(10.0))
    d = a * 4.0 * (5.0 - 4.0 * (1.0 - math.exp(-5.0 / 4.0)))
    assert steer_distance_m(5.0, a, 4.0) == pytest.approx(d)
    assert pred.steer_m == pytest.approx(0.5 * d, rel=1e-6)
    assert pred.radius_m == pytest.approx(1.0 + 0.5 * d, rel=1e-6)
    assert not pred.spinning and pred.scatter_m == pytest.approx(1.0)
    # aimed off by the drift (none here): the site itself
    assert pred.aim(3.0, -4.0) == pytest.approx((3.0, -4.0))


def test_rotating_push_matches_numerical_integration() -> None:
    v0, a0, w, tau, t_end = complex(1.0, -0.5), complex(2.0, 1.0), -0.9, 4.0, 6.0
    n = 60000
    dt = t_end / n
    v, pos = v0, 0j
    for i in range(n):
        t = (i + 0.5) * dt
        acc = a0 * complex(math.cos(w * t), math.sin(w * t)) - v / tau
        v_mid = v + acc * dt / 2
        pos += v_mid * dt
        v += acc * dt
    dn, de = _rotating_push(v0, a0, w, tau, t_end)
    assert (dn, de) == pytest.approx((pos.real, pos.imag), abs=2e-3)
    # a vehicle already circling (v0 = a0 / (i w), no drag to speak of) closes its loop
    w2 = 1.0
    dn2, de2 = _rotating_push(a0 / complex(0.0, w2), a0, w2, 1e6, 2 * math.pi / w2)
    assert math.hypot(dn2, de2) < 1e-3


def test_a_spinning_vehicle_is_predicted_to_loop_and_aimed_off() -> None:
    # 4 m/s sink from 20 m: 5 s; pushed east at 3 m/s², spinning at -0.9 rad/s
    k = Kinematics(0.0, (0.0, 0.0, 4.0), (0.0, 3.0, 0.0), 10)
    p = ThrustLossParams(prior_sink_mps=1.0, base_radius_m=1.0, drift_error_frac=0.25,
                         drag_time_s=4.0, spin_rad_s=0.4, dt_s=0.005)
    pred = predict_touchdown(k, 20.0, saturated=True, p=p, yaw_rate_rad_s=-0.9)
    assert pred.spinning
    dn, de = _rotating_push(0j, complex(0.0, 3.0), -0.9, 4.0, pred.t_air_s)
    assert pred.drift_ne_m == pytest.approx((dn, de))
    d = math.hypot(dn, de)
    assert pred.scatter_m == pytest.approx(1.0 + 0.25 * d + 3.0 / 0.81)
    # the same push not spinning is extrapolated: v_inf = a tau east
    flat = predict_touchdown(k, 20.0, saturated=True, p=p, yaw_rate_rad_s=0.1)
    assert not flat.spinning and flat.drift_ne_m[1] > 2.0 * abs(de)
    assert pred.aim(dn + 2.0, de - 1.0) == pytest.approx((2.0, -1.0))


def test_prediction_ends_for_any_height() -> None:
    # heights whose last step used to leave a rounding remainder (an endless tail of steps)
    k = Kinematics(0.0, (0.3, -0.2, 1.7), (0.1, 0.0, 0.4), 10)
    for agl in (1e-12, 0.01, 0.1, 0.7, 1.0000000001, 3.3, math.nan):
        pred = predict_touchdown(k, agl, True)
        assert 0.0 <= pred.t_air_s < 120.0
