"""Sensor noise models of sitl.sensors: Gauss-Markov statistics, the accelerometer's specific
force, rangefinder tilt compensation, camera stamps, parameter validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight.camera import rot_body_to_ned
from sitl.sensors import GaussMarkov, NoisySensors, SensorNoiseParams

QUIET = SensorNoiseParams(gps_h_sigma_m=0.0, gps_v_sigma_m=0.0, gps_vel_sigma_mps=0.0,
                          att_sigma_rad=0.0, accel_density_mps2_rthz=0.0,
                          accel_bias_max_mps2=0.0, rangefinder_sigma_m=0.0, camera_jitter_s=0.0)


def test_gauss_markov_sigma_and_correlation() -> None:
    gm = GaussMarkov((1.5, 3.0), 1.0, np.random.default_rng(3))
    dt, n = 0.05, 200_000
    xs = np.empty((n, 2))
    for k in range(n):
        xs[k] = gm.step(dt)
    assert xs.std(axis=0) == pytest.approx([1.5, 3.0], rel=0.05)
    lag = int(round(1.0 / dt))  # one correlation time: autocorrelation exp(-1)
    r = np.mean(xs[:-lag, 0] * xs[lag:, 0]) / np.mean(xs[:, 0] ** 2)
    assert r == pytest.approx(math.exp(-1.0), abs=0.05)
    with pytest.raises(ValueError, match="tau_s"):
        GaussMarkov((1.0,), 0.0, np.random.default_rng(0))


def test_accelerometer_is_specific_force_in_body() -> None:
    s = NoisySensors(QUIET, np.random.default_rng(0))
    s.step(0.01)
    # hover, level: the accelerometer reads -g on body z (FRD)
    assert s.accel((0.0, 0.0, 0.0), 0.0, 0.0, 0.3) == pytest.approx([0.0, 0.0, -9.80665])
    # accelerating north at 2 m/s^2, pitched down 10 deg, facing east
    r, p, y = 0.0, math.radians(-10.0), math.pi / 2
    f = s.accel((2.0, 0.0, 0.0), r, p, y)
    assert rot_body_to_ned(r, p, y) @ f == pytest.approx([2.0, 0.0, -9.80665])


def test_rangefinder_tilt_compensation_and_camera_stamp() -> None:
    s = NoisySensors(QUIET, np.random.default_rng(0))
    r, p = math.radians(12.0), math.radians(-7.0)
    assert s.rangefinder_agl(30.0, r, p, r, p) == pytest.approx(30.0)
    # a 0.5 deg pitch error at 12/7 deg tilt: the compensated height is off by ~tan(p) x 0.5 deg
    got = s.rangefinder_agl(30.0, r, p, r, p + math.radians(0.5))
    assert got - 30.0 == pytest.approx(30.0 * math.tan(-p) * math.radians(0.5), rel=0.05)
    assert s.frame_stamp(10.0) == pytest.approx(10.030)
    assert s.attitude(0.1, 0.2, math.pi + 0.1) == pytest.approx((0.1, 0.2, -math.pi + 0.1))


def test_noisy_sensors_statistics_and_validation() -> None:
    p = SensorNoiseParams()
    s = NoisySensors(p, np.random.default_rng(1))
    gps, vel, att, rf = [], [], [], []
    for _ in range(50_000):
        s.step(0.01)
        z, zv = s.gps((0.0, 0.0, -30.0), (1.0, 0.0, 0.0))
        gps.append(z - (0.0, 0.0, -30.0))
        vel.append(zv - (1.0, 0.0, 0.0))
        att.append(s.attitude(0.0, 0.0, 0.0))
        rf.append(s.rangefinder_agl(30.0, 0.0, 0.0, 0.0, 0.0) - 30.0)
    assert np.std(gps, axis=0) == pytest.approx([1.5, 1.5, 3.0], rel=0.15)
    assert np.std(vel, axis=0) == pytest.approx([0.1] * 3, rel=0.05)
    assert np.degrees(np.std(att, axis=0)) == pytest.approx([0.5] * 3, rel=0.25)
    assert np.std(rf) == pytest.approx(0.05, rel=0.05)
    assert np.all(np.abs(s.accel_bias_frd_mps2) <= 0.05)
    for kw, name in (({"gps_tau_s": 0.0}, "gps_tau_s"), ({"att_sigma_rad": 1.0}, "att_sigma"),
                     ({"camera_latency_s": math.nan}, "camera_latency_s")):
        with pytest.raises(ValueError, match=name):
            SensorNoiseParams(**kw)  # type: ignore[arg-type]
