"""Thrust-loss guidance for the supervisor: the velocity history, the predicted touchdown
(:func:`companion.reach.predict_touchdown`, cached per telemetry sample), the aimed-off
reposition and when to re-aim it. Its state is its own (not the app's); the aim itself is the
pure :func:`aim_point`."""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import pymap3d

from companion.config import VehicleConfig
from companion.decision.model import Reposition, State, Vehicle
from companion.reach import (
    DriftPrediction,
    ThrustLossParams,
    estimate_kinematics,
    predict_touchdown,
)
from flight.geodesy import offset_latlon
from flight.telemetry import VehicleState

KINEMATICS_WINDOW_S = 0.6  # velocity telemetry the drift is fitted to


@dataclass(frozen=True, slots=True)
class Aim:
    """Where a reposition to a site is sent after a thrust loss (lat/lon, deg) and why:
    the site and the aim point north/east of the vehicle (m), the predicted drift (m)."""

    lat_deg: float
    lon_deg: float
    site_ne_m: tuple[float, float]
    aim_ne_m: tuple[float, float]
    drift_ne_m: tuple[float, float]
    spinning: bool


def aim_point(site_lat_deg: float, site_lon_deg: float, v: Vehicle,
              pred: DriftPrediction | None) -> Aim | None:
    """The aimed-off point for a site (:meth:`DriftPrediction.aim`): the drift then carries
    the vehicle onto it. None (send it straight) without a prediction or unsaturated."""
    if pred is None or not pred.saturated:
        return None
    dn, de, _ = pymap3d.geodetic2ned(site_lat_deg, site_lon_deg, 0.0, v.lat_deg, v.lon_deg, 0.0)
    an, ae = pred.aim(float(dn), float(de))
    la, lo = offset_latlon(v.lat_deg, v.lon_deg, an, ae)
    return Aim(la, lo, (float(dn), float(de)), (an, ae), pred.drift_ne_m, pred.spinning)


class ThrustLossGuidance:
    """Velocity samples → drift prediction → aimed-off site reposition, re-aimed every
    ``vehicle.motor_failure_reaim_s`` (closed loop; bench/thrust_loss.py: touchdown 2.2 m from
    the goal p50, 5.2 m with a single aim, 8.2 m sent straight there)."""

    def __init__(self, vc: VehicleConfig, motor_count: int, saturation_pwm_us: float) -> None:
        self.vc = vc
        self.motor_count = motor_count
        self.saturation_pwm_us = saturation_pwm_us
        self.params = ThrustLossParams(
            prior_sink_mps=vc.motor_failure_sink_mps, drag_time_s=vc.drag_time_s,
            saturated_lean_deg=vc.motor_failure_lean_deg, speed_mps=vc.motor_failure_speed_mps)
        self.samples: deque[tuple[float, float, float, float]] = deque(maxlen=40)
        self._cache: tuple[Any, DriftPrediction | None] | None = None
        self.site_reposition: Reposition | None = None  # the site (not aimed-off) reposition
        self.last_aim_t_s = -math.inf

    def sample(self, st: VehicleState) -> None:
        """Take the latest velocity sample (once per telemetry sample, finite only)."""
        p = st.position
        if p is not None and (not self.samples or p.t_s > self.samples[-1][0]):
            vn, ve, vd = p.vel_ned_mps
            if all(math.isfinite(x) for x in (p.t_s, vn, ve, vd)):
                self.samples.append((p.t_s, vn, ve, vd))

    def saturated(self, st: VehicleState) -> bool:
        if st.servo is None:
            return False
        outs = st.servo.pwm_us[: self.motor_count]
        return bool(outs) and max(outs) >= self.saturation_pwm_us

    def prediction(self, st: VehicleState, v: Vehicle | None) -> DriftPrediction | None:
        """Where the vehicle will come down if it cannot steer, from the last 0.6 s of
        velocity telemetry; cached per telemetry sample and height."""
        if v is None or not self.samples:
            return None
        key = (self.samples[-1][0], round(v.agl_m, 2))
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        k = estimate_kinematics(list(self.samples), KINEMATICS_WINDOW_S)
        yaw_rate = st.attitude.rates_rps[2] if st.attitude is not None else 0.0
        pred = None if k is None else predict_touchdown(
            k, v.agl_m, self.saturated(st), self.params,
            yaw_rate if math.isfinite(yaw_rate) else 0.0)
        self._cache = (key, pred)
        return pred

    def aim_off(self, a: Reposition, t_s: float, st: VehicleState, v: Vehicle | None
                ) -> tuple[Reposition, Aim | None]:
        """Remember ``a`` as the site reposition and return what to send: aimed off by the
        predicted drift (the machine's target stays the site itself), with the aim to
        journal, or ``a`` itself and None."""
        self.site_reposition = a
        self.last_aim_t_s = t_s
        if v is None:
            return a, None
        aim = aim_point(a.lat_deg, a.lon_deg, v, self.prediction(st, v))
        if aim is None:
            return a, None
        return dataclasses.replace(a, lat_deg=aim.lat_deg, lon_deg=aim.lon_deg), aim

    def reaim_due(self, t_s: float, urgent: bool, silenced: bool, state: State,
                  v: Vehicle | None, link_ok: bool) -> bool:
        """Time to predict the drift afresh and send the aimed-off reposition again: after a
        thrust loss, repositioning to a site, airborne (≥ 1 m) with a link, every
        ``motor_failure_reaim_s``."""
        vc = self.vc
        if (vc.motor_failure_reaim_s <= 0.0 or not vc.motor_failure_aim_off or silenced
                or not urgent or state != State.REPOSITIONING or self.site_reposition is None
                or t_s - self.last_aim_t_s < vc.motor_failure_reaim_s):
            return False
        return v is not None and not v.landed and v.agl_m >= 1.0 and link_ok
