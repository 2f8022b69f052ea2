"""Where a multicopter that lost thrust will come down, from its own telemetry (pure, no I/O).

After a motor failure the aircraft sinks, spins and wanders; with its outputs saturated the
flight controller keeps only a little tilt for steering (ArduCopter: 10°,
AC_ATTITUDE_CONTROL_ANGLE_LIMIT_MIN; PX4: MPC_THR_XY_MARG = 0.3 ≈ 17°). What it will do next is
observable: the climb rate and its rate of change (the sink builds up), the horizontal velocity
and acceleration, the yaw rate, and whether the motor outputs are saturated.
:func:`estimate_kinematics` fits velocity and acceleration to the last ``window_s`` of velocity
samples (least squares); :func:`predict_touchdown` propagates a first-order drag model —
velocity relaxing exponentially with time constant ``drag_time_s`` toward ``v + a ·
drag_time_s`` — until the height above ground is used up. A spinning vehicle (|yaw rate| ≥
``spin_rad_s``; thrust_loss.tlog: ≈ 50°/s) pushes where its weak motor points, and that turns
with the heading: the acceleration is not extrapolated but turned with the yaw rate — the
vehicle loops (:func:`_rotating_push`, closed form) — and, as the push also swings in
strength, the touchdown scatters by about one loop radius |a| / ω² (``scatter_m``). The
result is the predicted touchdown offset from the vehicle, its scatter, and a radius around it
that the vehicle can still reach by steering with the saturated tilt (``steer_m``) — a site is
reachable when it lies within that (:meth:`DriftPrediction.reaches`); :meth:`~DriftPrediction.
aim` is where to send it so that the drift carries it onto a site.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.decision.model import compass
from flight.validation import check_range


@dataclass(frozen=True, slots=True)
class ThrustLossParams:
    """Parameters of the thrust-loss reach model.

    prior_sink_mps: sink assumed while none is observed yet, m/s [0.2, 20].
    drag_time_s: time constant of the velocity relaxing to its steady value (mass / linear
      drag; ArduPilot/PX4 SITL quads ≈ 4 s), s [0.2, 60].
    max_sink_mps: cap on the predicted sink rate, m/s [0.5, 60].
    max_drift_mps: cap on the predicted horizontal speed, m/s [0.5, 60].
    saturated_lean_deg: tilt the flight controller keeps for steering while its outputs are
      saturated, deg [0, 30] (ArduCopter 10, PX4 ≈ 17; 0: it only drifts).
    steer_frac: fraction of that steering distance counted on (the controller brakes near
      the target and fights the disturbance), [0, 1].
    speed_mps: horizontal speed still commanded when the outputs are not saturated, m/s
      [0, 20].
    spin_rad_s: yaw rate above which the vehicle counts as spinning, rad/s [0.05, 10].
    base_radius_m: reach radius around the predicted touchdown for position/model error,
      m [0, 50].
    drift_error_frac: fraction of the predicted drift added to the radius, [0, 2].
    dt_s: integration step, s [0.005, 0.5].
    """

    prior_sink_mps: float = 3.0
    drag_time_s: float = 4.0
    max_sink_mps: float = 20.0
    max_drift_mps: float = 15.0
    saturated_lean_deg: float = 10.0
    steer_frac: float = 0.5
    speed_mps: float = 1.0
    spin_rad_s: float = 0.4
    base_radius_m: float = 1.0
    drift_error_frac: float = 0.25
    dt_s: float = 0.05

    def __post_init__(self) -> None:
        check_range("ThrustLossParams.prior_sink_mps", self.prior_sink_mps, 0.2, 20.0)
        check_range("ThrustLossParams.drag_time_s", self.drag_time_s, 0.2, 60.0)
        check_range("ThrustLossParams.max_sink_mps", self.max_sink_mps, 0.5, 60.0)
        check_range("ThrustLossParams.max_drift_mps", self.max_drift_mps, 0.5, 60.0)
        check_range("ThrustLossParams.saturated_lean_deg", self.saturated_lean_deg, 0.0, 30.0)
        check_range("ThrustLossParams.steer_frac", self.steer_frac, 0.0, 1.0)
        check_range("ThrustLossParams.speed_mps", self.speed_mps, 0.0, 20.0)
        check_range("ThrustLossParams.spin_rad_s", self.spin_rad_s, 0.05, 10.0)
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
    ``radius_m`` around it is still reachable; ``sink_mps`` the sink at touchdown;
    ``scatter_m``: how far from the aim the touchdown may land (the loop of a spinning
    vehicle plus the model error); ``steer_m``: the distance steering still buys."""

    t_s: float
    t_air_s: float
    drift_ne_m: tuple[float, float]
    radius_m: float
    sink_mps: float
    saturated: bool
    scatter_m: float = 0.0
    steer_m: float = 0.0
    spinning: bool = False

    def aim(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Where to send the vehicle (north, east of it) so that it comes down at a ground
        point ``north_m, east_m`` of it: aimed off by the predicted drift (the saturated
        controller's pull and the drift add up; in the sitl scenarios aiming off by the whole
        drift landed nearer than by the share the controller could not reject)."""
        return north_m - self.drift_ne_m[0], east_m - self.drift_ne_m[1]

    def reaches(self, north_m: float, east_m: float) -> bool:
        """Is a ground point at (north_m, east_m) of the vehicle reachable?"""
        return math.hypot(north_m - self.drift_ne_m[0],
                          east_m - self.drift_ne_m[1]) <= self.radius_m

    def words(self) -> str:
        n, e = self.drift_ne_m
        d = math.hypot(n, e)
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


def _rotating_push(v0: complex, a0: complex, w_rad_s: float, tau_s: float,
                   t_s: float) -> tuple[float, float]:
    """Displacement (north, east) after ``t_s`` of a vehicle at velocity ``v0`` pushed by an
    acceleration of fixed size turning at ``w_rad_s`` (clockwise seen from above = with the
    yaw; now ``a0``) against linear drag 1/``tau_s`` — complex NE, dv/dt = a0 e^(iωt) − v/τ:
    v = A e^(iωt) + (v0 − A) e^(−t/τ), A = a0 / (1/τ + iω); integrated in closed form."""
    k = 1.0 / tau_s
    iw = complex(0.0, w_rad_s)
    amp = a0 / (k + iw)
    disp = amp * (complex(math.cos(w_rad_s * t_s), math.sin(w_rad_s * t_s)) - 1.0) / iw
    disp += (v0 - amp) * (1.0 - math.exp(-k * t_s)) / k
    return disp.real, disp.imag


def steer_distance_m(t_s: float, accel_mps2: float, tau_s: float) -> float:
    """Distance covered from rest in ``t_s`` under a constant acceleration with linear drag
    (time constant ``tau_s``): a τ (t − τ (1 − e^(−t/τ)))."""
    if t_s <= 0.0 or accel_mps2 <= 0.0:
        return 0.0
    return accel_mps2 * tau_s * (t_s - tau_s * (1.0 - math.exp(-t_s / tau_s)))


def predict_touchdown(k: Kinematics, agl_m: float, saturated: bool,
                      p: ThrustLossParams = ThrustLossParams(),
                      yaw_rate_rad_s: float = 0.0) -> DriftPrediction:
    """Propagate the first-order model from ``k`` until ``agl_m`` is used up (at most 120 s).

    Each axis: v(t) = v_inf + (v0 - v_inf) exp(-t / tau), v_inf = v0 + a0 tau (tau =
    ``drag_time_s``): the measured acceleration is where the velocity is heading, drag makes
    it level off — unless the vehicle spins (|``yaw_rate_rad_s``| ≥ ``spin_rad_s``): then the
    horizontal acceleration turns with it at that rate (:func:`_rotating_push`) and one loop
    radius goes into ``scatter_m``. The sink is never below ``prior_sink_mps`` (a vehicle that
    just lost thrust and has not started to sink yet will). Steering (``steer_m``): with the
    outputs saturated ``steer_frac`` x :func:`steer_distance_m` at g tan(``saturated_lean_deg``),
    otherwise ``speed_mps`` x the time in the air.
    """
    tau = p.drag_time_s
    vn, ve, vd = k.vel_ned_mps
    an, ae, ad = k.acc_ned_mps2
    vinf_d = min(p.max_sink_mps, max(vd + max(ad, 0.0) * tau, p.prior_sink_mps, vd))
    w = abs(yaw_rate_rad_s)
    spinning = w >= p.spin_rad_s

    def clamp_h(v0: float, a0: float) -> float:
        return max(-p.max_drift_mps, min(p.max_drift_mps, v0 + (0.0 if spinning else a0) * tau))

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
        if h <= sink * dt:  # the last step ends on the ground exactly (no Zeno tail)
            step, h = h / sink, 0.0
        else:
            step, h = dt, h - sink * dt
        dn += (vinf_n + (vn - vinf_n) * f) * step
        de += (vinf_e + (ve - vinf_e) * f) * step
        t += step
    if spinning:
        dn, de = _rotating_push(complex(vn, ve), complex(an, ae), yaw_rate_rad_s, tau, t)
    a_push = math.hypot(an, ae)
    if saturated:
        a_steer = 9.80665 * math.tan(math.radians(p.saturated_lean_deg))
        steer = p.steer_frac * steer_distance_m(t, a_steer, tau)
    else:
        steer = p.speed_mps * t
    # the push swings in strength as it turns (thrust_loss.tlog: 8-29° of tilt): one loop
    # radius of error
    loop = a_push / (w * w) if spinning else 0.0
    scatter = p.base_radius_m + p.drift_error_frac * math.hypot(dn, de) + min(loop, 30.0)
    radius = p.base_radius_m + p.drift_error_frac * math.hypot(dn, de) + steer
    return DriftPrediction(k.t_s, t, (dn, de), radius, sink, saturated, scatter, steer,
                           spinning)
