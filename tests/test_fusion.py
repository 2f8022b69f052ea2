"""Pose fusion (filterpy KF): accuracy vs raw GPS, consistency, GPS loss, gating, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight.fusion import FusionParams, FusionTimeError, PoseFusion
from flight.geodesy import LocalFrame

FRAME = LocalFrame(47.0, 8.0, 500.0)
G = np.array([0.0, 0.0, 9.80665])


def _run(seconds: float = 60.0, seed: int = 1, gps_outage: tuple[float, float] | None = None,
         params: FusionParams | None = None) -> dict[str, np.ndarray]:
    """Level flight at 3 m/s north with a gentle east weave; IMU 50 Hz, GPS 5 Hz with 1 s
    Gauss-Markov error (1.5 m), velocity 0.1 m/s."""
    rng = np.random.default_rng(seed)
    imu_hz, gps_every = 50, 10
    dt = 1.0 / imu_hz
    p = params or FusionParams(accel_noise_density_mps2_rthz=0.02, gps_vel_sigma_mps=0.1)
    f = PoseFusion(p, FRAME)
    phi = math.exp(-dt / 1.0)
    e = rng.normal(0, 1.0, 3) * [1.5, 1.5, 3.0]
    out: dict[str, list] = {"t": [], "err": [], "cov": [], "gps_err": []}
    for k in range(int(seconds * imu_hz)):
        t = k * dt
        pos = np.array([3.0 * t, 5.0 * math.sin(0.2 * t), -30.0])
        vel = np.array([3.0, math.cos(0.2 * t), 0.0])
        acc = np.array([0.0, -0.2 * math.sin(0.2 * t), 0.0])
        e = phi * e + rng.normal(0, 1.0, 3) * np.array([1.5, 1.5, 3.0]) * math.sqrt(1 - phi * phi)
        if k == 0:
            f.update_gps_ned(t, pos + e, vel)
            continue
        f_b = (acc - G) + rng.normal(0, 0.02 * math.sqrt(imu_hz), 3)  # level, yaw 0: body = NED
        assert f.predict(t, f_b, 0.0, 0.0, 0.0)
        outage = gps_outage is not None and gps_outage[0] <= t < gps_outage[1]
        if k % gps_every == 0 and not outage:
            f.update_gps_ned(t, pos + e, vel + rng.normal(0, 0.1, 3))
        st = f.state()
        out["t"].append(t)
        out["err"].append(np.asarray(st.pos_ned_m) - pos)
        out["cov"].append(st.cov_pos_ned_m2)
        out["gps_err"].append(e.copy())
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("bias_states", [False, True])
def test_fused_position_beats_raw_gps_and_is_consistent(bias_states: bool) -> None:
    r = _run(90.0, params=FusionParams(accel_noise_density_mps2_rthz=0.02,
                                       estimate_accel_bias=bias_states,
                                       accel_bias_sigma_mps2=0.05, gps_vel_sigma_mps=0.1))
    late = r["t"] > 20.0
    err = r["err"][late][:, :2]
    rms_fused = float(np.sqrt(np.mean(err**2)))
    rms_gps = float(np.sqrt(np.mean(r["gps_err"][late][:, :2] ** 2)))
    assert rms_gps > 1.2
    assert rms_fused < 0.5 * rms_gps
    # normalised estimation error squared (2 dof, horizontal): mean ~2 for a consistent filter
    nees = [e @ np.linalg.solve(c[:2, :2], e) for e, c in zip(err, r["cov"][late], strict=True)]
    assert 1.0 < float(np.mean(nees)) < 3.5


def test_gps_loss_grows_covariance_and_recovers() -> None:
    r = _run(50.0, gps_outage=(20.0, 30.0))
    t, cov = r["t"], r["cov"]
    var = cov[:, 0, 0]
    before = var[(t > 19.0) & (t < 20.0)].max()
    during = var[(t > 20.0) & (t < 30.0)]
    assert np.all(np.diff(during) > 0)  # grows monotonically without updates
    assert during[-1] > 2.0 * before
    assert var[(t > 40.0)].max() < 1.5 * before


def _steady() -> PoseFusion:
    f = PoseFusion(FusionParams(), FRAME)
    f.update_gps_ned(0.0, [0.0, 0.0, -30.0], [0.0, 0.0, 0.0])
    for k in range(1, 101):
        f.predict_ned(k * 0.02, [0.0, 0.0, 0.0])
        if k % 10 == 0:
            f.update_gps_ned(k * 0.02, [0.0, 0.0, -30.0], [0.0, 0.0, 0.0])
    return f


def test_gps_glitch_rejected_by_the_gate_then_reinitialised_if_it_persists() -> None:
    f = _steady()
    before = f.state().pos_ned_m
    res = f.update_gps_ned(2.0, [25.0, 0.0, -30.0], [0.0, 0.0, 0.0])
    assert not res.accepted and "gate" in res.reason and res.nis > 100
    assert f.state().pos_ned_m == pytest.approx(before, abs=1e-9)
    # a persisting jump (e.g. a real GPS reset) re-initialises after max_consecutive rejects
    t = 2.0
    for _ in range(FusionParams().max_consecutive_gps_rejects - 1):
        t += 0.2
        f.predict_ned(t, [0.0, 0.0, 0.0])
        res = f.update_gps_ned(t, [25.0, 0.0, -30.0])
    assert res.accepted and "re-initialised" in res.reason
    assert f.state().pos_ned_m[0] == pytest.approx(25.0)


def test_non_finite_measurements_are_rejected_with_a_flag() -> None:
    f = _steady()
    x = f.state().pos_ned_m
    assert not f.update_gps_ned(2.0, [math.nan, 0.0, -30.0]).accepted
    r = f.update_gps(2.0, 47.0, math.inf, 530.0)
    assert not r.accepted and "non-finite" in r.reason
    assert not f.update_rangefinder(math.nan, 500.0, 0.05).accepted
    assert not f.update_velocity([0.0, math.inf, 0.0], 0.1).accepted
    assert not f.predict(2.02, [math.nan, 0.0, -9.8], 0.0, 0.0, 0.0)  # flagged, time advances
    assert f.t_s == pytest.approx(2.02)
    assert f.state().pos_ned_m == pytest.approx(x, abs=1e-3)
    assert f.n_rejected == 5
    with pytest.raises(FusionTimeError):
        f.predict(1.0, [0.0, 0.0, -9.80665], 0.0, 0.0, 0.0)


def test_height_and_velocity_updates() -> None:
    f = _steady()
    for k in range(50):
        f.predict_ned(2.0 + 0.05 * (k + 1), [0.0, 0.0, 0.0])
        assert f.update_rangefinder(31.0, 500.0, 0.05).accepted  # 31 m AGL over 500 m ground
    assert f.state().pos_ned_m[2] == pytest.approx(-31.0, abs=0.05)
    assert f.state().cov_pos_ned_m2[2, 2] < 0.05**2
    assert f.update_baro(531.0, 0.5).accepted
    for _ in range(20):
        assert f.update_velocity([0.5, 0.0, 0.0], 0.05, "vo").accepted
    assert f.state().vel_ned_mps[0] == pytest.approx(0.5, abs=0.05)


def test_gps_init_via_geodetic_sets_the_frame() -> None:
    f = PoseFusion()
    assert f.update_gps(0.0, 47.1, 8.2, 600.0, (1.0, 0.0, 0.0)).accepted
    assert f.frame == LocalFrame(47.1, 8.2, 600.0)
    assert f.state().to_geodetic() == pytest.approx((47.1, 8.2, 600.0))
    with pytest.raises(RuntimeError):
        PoseFusion().state()


def test_params_validation() -> None:
    with pytest.raises(ValueError, match="gps_tau_s"):
        FusionParams(gps_tau_s=0.0)
    with pytest.raises(ValueError, match="gate_probability"):
        FusionParams(gate_probability=1.0)
