"""Where a multicopter that lost thrust will come down, from its own telemetry (pure, no I/O).

After a motor failure the aircraft sinks and drifts; with its outputs saturated it has (almost)
no authority left to steer. What it will do next is observable: the climb rate and its rate of
change (the sink builds up), the horizontal velocity and its rate of change (the drift relaxes
toward the wind), and whether the motor outputs are saturated. :func:`estimate_kinematics`
fits velocity and acceleration to the last ``window_s`` of velocity samples (least squares);
:func:`predict_touchdown` propagates a first-order drag model — velocity relaxing exponentially
with time constant ``drag_time_s`` toward ``v + a · drag_time_s`` — until the height above
ground is used up. The result is the predicted touchdown offset from the vehicle and a radius
around it that the vehicle can still reach: residual steering speed x time in the air, plus a
fraction of the drift for the model's own error. A site is reachable when it lies within that
radius of the predicted touchdown (:meth:`DriftPrediction.reaches`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flight.validation import check_range


@dataclass(frozen=True, slots=True)
class ThrustLossParams:
    """Parameters of the thrust-loss reach model.

    prior_sink_mps: sink assumed while none is observed yet, m/s [0.2, 20].
    drag_time_s: time constant of the velocity relaxing to its steady value (mass / linear
      drag; ArduPilot/PX4 SITL quads ≈ 4 s), s [0.2, 60].
    max_sink_mps: cap on the predicted sink rate, m/s [0.5, 60].
    max_drift_mps: cap on the predicted horizontal speed, m/s [0.5, 60].
    saturated_speed_mps: horizontal speed still commanded when the outputs are saturated,
      m/s [0, 20] (0: none — the vehicle only drifts).
    speed_mps: horizontal speed still commanded when they are not, m/s [0, 20].
    base_radius_m: reach radius around the predicted touchdown for position/model error,
      m [0, 50].
    drift_error_frac: fraction of the predicted drift added to the radius, [0, 2].
    dt_s: integration step, s [0.005, 0.5].
    """

    prior_sink_mps: float = 3.0
    drag_time_s: float = 4.0
    max_sink_mps: float = 20.0
    max_drift_mps: float = 15.0
    saturated_speed_mps: float = 0.0
    speed_mps: float = 1.0
    base_radius_m: float = 1.0
    drift_error_frac: float = 0.25
    dt_s: float = 0.05

    def __post_init__(self) -> None:
        check_range("ThrustLossParams.prior_sink_mps", self.prior_sink_mps, 0.2, 20.0)
        check_range("ThrustLossParams.drag_time_s", self.drag_time_s, 0.2, 60.0)
        check_range("ThrustLossParams.max_sink_mps", self.max_sink_mps, 0.5, 60.0)
        check_range("ThrustLossParams.max_drift_mps", self.max_drift_mps, 0.5, 60.0)
        check_range("ThrustLossParams.saturated_speed_mps", self.saturated_speed_mps, 0.0, 20.0)
        check_range("ThrustLossParams.speed_mps", self.speed_mps, 0.0, 20.0)
        check_range("ThrustLossParams.base_radius_m", self.base_radius_m, 0.0, 50.0)
        check_range("ThrustLossParams.drift_error_frac", self.drift_error_frac, 0.0, 2.0)
        check_range("ThrustLossParams.dt_s", self.dt_s, 0.005, 0.5)


@dataclass(frozen=True, slots=True)
class Kinematics:
    """Velocity and acceleration (NED, m/s and m/s²) at ``t_s`` fitted to recent samples."""

    t_s: float
    vel_ned_mps: tuple[float, float, float]
    acc_ned_mps2: tuple[float, float, float]
    n_samples: int


@dataclass(frozen=True, slots=True)
class DriftPrediction:
    """Predicted touchdown ``drift_ne_m`` (north, east of the vehicle, m) after ``t_air_s``;
    ``radius_m`` around it is still reachable; ``sink_mps`` the sink at touchdown."""

    t_s: float
    t_air_s: float
    drift_ne_m: tuple[float, float]
    radius_m: float
    sink_mps: float
    saturated: bool

    def reaches(self, north_m: float, east_m: float) -> bool:
        """Is a ground point at (north_m, east_m) of the vehicle reachable?"""
        return math.hypot(north_m - self.drift_ne_m[0],
                          east_m - self.drift_ne_m[1]) <= self.radius_m

    def words(self) -> str:
        n, e = self.drift_ne_m
        d = math.hypot(n, e)
        from companion.statemachine import compass

        where = f"{d:.0f} m {compass(math.degrees(math.atan2(e, n)))}" if d >= 0.5 else "here"
        return f"touchdown in {self.t_air_s:.0f} s, {where}"


def estimate_kinematics(samples: Sequence[tuple[float, float, float, float]],
                        window_s: float = 1.0) -> Kinematics | None:
    """Least-squares line through the last ``window_s`` of ``(t_s, vn, ve, vd)`` samples:
    velocity at the newest sample and the (constant) acceleration. None when < 2 samples or
    a non-finite value."""
    if not samples:
        return None
    t_end = samples[-1][0]
    pts = [s for s in samples if t_end - s[0] <= window_s + 1e-9]
    arr = np.asarray(pts, dtype=np.float64)
    if arr.shape[0] < 2 or not np.all(np.isfinite(arr)):
        return None
    t = arr[:, 0] - t_end
    if float(t.max() - t.min()) < 1e-6:
        return None
    a_mat = np.stack((np.ones_like(t), t), axis=1)
    coef, *_ = np.linalg.lstsq(a_mat, arr[:, 1:], rcond=None)
    v = coef[0]
    a = coef[1]
    return Kinematics(float(t_end), (float(v[0]), float(v[1]), float(v[2])),
                      (float(a[0]), float(a[1]), float(a[2])), int(arr.shape[0]))


def predict_touchdown(k: Kinematics, agl_m: float, saturated: bool,
                      p: ThrustLossParams = ThrustLossParams()) -> DriftPrediction:
    """Propagate the first-order model from ``k`` until ``agl_m`` is used up (at most 120 s).

    Each axis: v(t) = v_inf + (v0 - v_inf) exp(-t / tau), v_inf = v0 + a0 tau (tau =
    ``drag_time_s``): the measured acceleration is where the velocity is heading, drag makes
    it level off. The sink is never below ``prior_sink_mps`` times a ramp (a vehicle that just
    lost thrust and has not started to sink yet will).
    """
    tau = p.drag_time_s
    vn, ve, vd = k.vel_ned_mps
    an, ae, ad = k.acc_ned_mps2
    vinf_d = min(p.max_sink_mps, max(vd + max(ad, 0.0) * tau, p.prior_sink_mps, vd))

    def clamp_h(v0: float, a0: float) -> float:
        return max(-p.max_drift_mps, min(p.max_drift_mps, v0 + a0 * tau))

    vinf_n, vinf_e = clamp_h(vn, an), clamp_h(ve, ae)
    h = max(0.0, agl_m)
    t = 0.0
    dn = de = 0.0
    sink = vd
    dt = p.dt_s
    while h > 0.0 and t < 120.0:
        f = math.exp(-t / tau)
        sink = vinf_d + (vd - vinf_d) * f
        sink = max(sink, 0.05)
        step = min(dt, h / sink) if sink > 0 else dt
        dn += (vinf_n + (vn - vinf_n) * f) * step
        de += (vinf_e + (ve - vinf_e) * f) * step
        h -= sink * step
        t += step
    speed = p.saturated_speed_mps if saturated else p.speed_mps
    radius = p.base_radius_m + p.drift_error_frac * math.hypot(dn, de) + speed * t
    return DriftPrediction(k.t_s, t, (dn, de), radius, sink, saturated)
