"""Sensor noise on top of the simulator's truth: GPS, attitude, accelerometer, rangefinder and
camera timestamps, for benchmarks and tests that need realistic measurements of a simulated
flight (bench/geolocation.py).

Pure and seeded: a :class:`numpy.random.Generator` drives every draw, no clocks or I/O. Call
:meth:`NoisySensors.step` once per sample period ``dt_s`` to advance the time-correlated
errors, then read the measurements of the current truth.

Models (1-sigma, per axis):

* GPS position: first-order Gauss–Markov error (Gelb, *Applied Optimal Estimation*, 1974,
  §4.8; exact discretisation ``x' = phi x + sigma sqrt(1 - phi^2) w``, ``phi = exp(-dt/tau)``),
  horizontal ``gps_h_sigma_m``, vertical ``gps_v_sigma_m``, correlation ``gps_tau_s``;
  GPS velocity white ``gps_vel_sigma_mps``.
* Attitude as reported by the autopilot: Gauss–Markov ``att_sigma_rad`` / ``att_tau_s`` on
  roll, pitch and yaw (an estimator's error is correlated, not white).
* Accelerometer: the specific force ``R_nb^T (a_ned - g)`` of the true kinematic acceleration
  at the true attitude, plus a constant bias (uniform in ``±accel_bias_max_mps2``) and white
  noise of density ``accel_density_mps2_rthz``.
* Rangefinder (down): true slant range along the body z axis plus white ``rangefinder_sigma_m``,
  tilt-compensated with the *reported* attitude, as the companion would.
* Camera: a frame exposed at ``t`` is stamped ``t + camera_latency_s + N(0, camera_jitter_s)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from flight.camera import rot_body_to_ned

F64 = npt.NDArray[np.float64]
G_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class SensorNoiseParams:
    """Noise of :class:`NoisySensors` (defaults: issue 5's "realistic noise").

    gps_h_sigma_m / gps_v_sigma_m: GPS position error, horizontal / vertical, [0, 100] m.
    gps_tau_s: its correlation time, (0, 3600] s.
    gps_vel_sigma_mps: GPS velocity noise, [0, 10] m/s.
    att_sigma_rad: reported attitude error per axis, [0, 0.5] rad. att_tau_s: (0, 3600] s.
    accel_density_mps2_rthz: accelerometer white noise density, [0, 10] m/s^2/sqrt(Hz).
    accel_bias_max_mps2: bound of the constant accelerometer bias per axis, [0, 5] m/s^2.
    rangefinder_sigma_m: rangefinder noise, [0, 10] m.
    camera_latency_s: exposure-to-timestamp delay, [0, 2] s.
    camera_jitter_s: its white 1-sigma jitter, [0, 0.5] s.
    """

    gps_h_sigma_m: float = 1.5
    gps_v_sigma_m: float = 3.0
    gps_tau_s: float = 1.0
    gps_vel_sigma_mps: float = 0.1
    att_sigma_rad: float = math.radians(0.5)
    att_tau_s: float = 3.0
    accel_density_mps2_rthz: float = 0.005
    accel_bias_max_mps2: float = 0.05
    rangefinder_sigma_m: float = 0.05
    camera_latency_s: float = 0.030
    camera_jitter_s: float = 0.003

    def __post_init__(self) -> None:
        ranges: dict[str, tuple[float, float, bool]] = {  # name: (lo, hi, lo inclusive)
            "gps_h_sigma_m": (0.0, 100.0, True), "gps_v_sigma_m": (0.0, 100.0, True),
            "gps_tau_s": (0.0, 3600.0, False), "gps_vel_sigma_mps": (0.0, 10.0, True),
            "att_sigma_rad": (0.0, 0.5, True), "att_tau_s": (0.0, 3600.0, False),
            "accel_density_mps2_rthz": (0.0, 10.0, True),
            "accel_bias_max_mps2": (0.0, 5.0, True), "rangefinder_sigma_m": (0.0, 10.0, True),
            "camera_latency_s": (0.0, 2.0, True), "camera_jitter_s": (0.0, 0.5, True),
        }
        for name, (lo, hi, inc) in ranges.items():
            v = getattr(self, name)
            ok = math.isfinite(v) and (v >= lo if inc else v > lo) and v <= hi
            if not ok:
                raise ValueError(
                    f"SensorNoiseParams.{name}={v!r} out of range {'[' if inc else '('}{lo}, {hi}]")


class GaussMarkov:
    """Vector first-order Gauss–Markov process with steady-state sigma ``sigma`` (shape (n,))
    and correlation time ``tau_s`` > 0, started from its stationary distribution."""

    def __init__(self, sigma: npt.ArrayLike, tau_s: float, rng: np.random.Generator) -> None:
        if not (math.isfinite(tau_s) and tau_s > 0.0):
            raise ValueError(f"GaussMarkov.tau_s={tau_s!r} must be > 0")
        self.sigma = np.asarray(sigma, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(self.sigma)) or np.any(self.sigma < 0.0):
            raise ValueError(f"GaussMarkov.sigma={self.sigma.tolist()} must be finite and >= 0")
        self.tau_s = float(tau_s)
        self._rng = rng
        self.value: F64 = self.sigma * rng.standard_normal(self.sigma.size)
        self._dt = -1.0
        self._phi = 0.0
        self._q: F64 = np.zeros_like(self.sigma)

    def step(self, dt_s: float) -> F64:
        """Advance by ``dt_s`` >= 0 s (exact discretisation); returns the new value."""
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"GaussMarkov.step: dt_s={dt_s!r} must be finite and >= 0")
        if dt_s != self._dt:
            self._dt = dt_s
            self._phi = math.exp(-dt_s / self.tau_s)
            self._q = self.sigma * math.sqrt(1.0 - self._phi * self._phi)
        self.value = self._phi * self.value + self._q * self._rng.standard_normal(self.sigma.size)
        return self.value


class NoisySensors:
    """Measurements of a true state with the noise of :class:`SensorNoiseParams` (see the
    module docstring). Frames: NED metres / m/s / m/s^2, body FRD, ZYX Euler angles (rad)."""

    def __init__(self, params: SensorNoiseParams, rng: np.random.Generator) -> None:
        self.params = p = params
        self.rng = rng
        self.gps_err = GaussMarkov((p.gps_h_sigma_m, p.gps_h_sigma_m, p.gps_v_sigma_m),
                                   p.gps_tau_s, rng)
        self.att_err = GaussMarkov((p.att_sigma_rad,) * 3, p.att_tau_s, rng)
        self.accel_bias_frd_mps2: F64 = rng.uniform(-p.accel_bias_max_mps2,
                                                    p.accel_bias_max_mps2, 3)
        self._acc_sigma = 0.0

    def step(self, dt_s: float) -> None:
        """Advance the correlated errors (GPS, attitude) by one sample period ``dt_s``."""
        self.gps_err.step(dt_s)
        self.att_err.step(dt_s)
        self._acc_sigma = self.params.accel_density_mps2_rthz / math.sqrt(dt_s) if dt_s > 0 \
            else 0.0

    def gps(self, pos_ned_m: npt.ArrayLike, vel_ned_mps: npt.ArrayLike) -> tuple[F64, F64]:
        """GPS fix (position (3,) m, velocity (3,) m/s) of the true position/velocity."""
        p = np.asarray(pos_ned_m, dtype=np.float64) + self.gps_err.value
        v = np.asarray(vel_ned_mps, dtype=np.float64) + self.rng.normal(
            0.0, self.params.gps_vel_sigma_mps, 3)
        return p, v

    def attitude(self, roll_rad: float, pitch_rad: float, yaw_rad: float
                 ) -> tuple[float, float, float]:
        """Reported (roll, pitch, yaw) rad; yaw wrapped to [-pi, pi)."""
        e = self.att_err.value
        yaw = (yaw_rad + float(e[2]) + math.pi) % (2.0 * math.pi) - math.pi
        return roll_rad + float(e[0]), pitch_rad + float(e[1]), yaw

    def accel(self, acc_ned_mps2: npt.ArrayLike, roll_rad: float, pitch_rad: float,
              yaw_rad: float) -> F64:
        """Accelerometer specific force (3,) m/s^2 in body FRD for the true kinematic
        acceleration ``acc_ned_mps2`` at the true attitude (white noise per the last
        :meth:`step`'s ``dt_s``)."""
        a = np.asarray(acc_ned_mps2, dtype=np.float64).reshape(3)
        f_ned = a - np.array([0.0, 0.0, G_MPS2])
        f_body = rot_body_to_ned(roll_rad, pitch_rad, yaw_rad).T @ f_ned
        return np.asarray(f_body + self.accel_bias_frd_mps2
                          + self.rng.normal(0.0, self._acc_sigma, 3), dtype=np.float64)

    def rangefinder_agl(self, agl_m: float, roll_rad: float, pitch_rad: float,
                        reported_roll_rad: float, reported_pitch_rad: float) -> float:
        """Tilt-compensated height (m) of a down rangefinder over flat ground: the true slant
        ``agl / (cos roll cos pitch)`` plus noise, times the reported cosines."""
        slant = agl_m / (math.cos(roll_rad) * math.cos(pitch_rad))
        slant += float(self.rng.normal(0.0, self.params.rangefinder_sigma_m))
        return slant * math.cos(reported_roll_rad) * math.cos(reported_pitch_rad)

    def frame_stamp(self, t_exposure_s: float) -> float:
        """Companion timestamp (s) of a frame exposed at ``t_exposure_s``."""
        p = self.params
        return t_exposure_s + p.camera_latency_s + float(self.rng.normal(0.0, p.camera_jitter_s))
