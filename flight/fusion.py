"""Pose fusion: position and velocity in NED from IMU + GPS + height sensors (filterpy).

Filter choice — a linear Kalman filter (``filterpy.kalman.KalmanFilter``), i.e. the
"loosely coupled, attitude-given" EKF degenerate case. Argument: the autopilot already
estimates attitude (ATTITUDE / ATTITUDE_QUATERNION); we take it as an input and rotate the
accelerometer's specific force into NED ourselves, so the translational model
(p' = v, v' = R f + g + b) is *linear* in the state, and GPS position/velocity, baro height,
rangefinder height and visual-odometry velocity are all linear measurements. A UKF would spend
2n+1 sigma points on nonlinearity that is not there, and an EKF would reduce to exactly this
filter; the linear KF is the cheapest exact choice (one predict+update ~0.1 ms, see
bench/geolocation.py). The attitude error is handled as the colored acceleration error it
causes (tilt x g) in the accelerometer-error state below.

State (9 or 12): ``[p_ned (3) m, v_ned (3) m/s, e_gps (3) m, (b_acc_ned (3) m/s^2)]``.

* ``e_gps`` models the GPS position error as first-order Gauss–Markov (Gelb, *Applied Optimal
  Estimation*, 1974, §4.8 shaping filters; Brown & Hwang, *Introduction to Random Signals and
  Applied Kalman Filtering*, 4th ed., §9): e' = -e / tau + w. Treating a time-correlated GPS
  error as white would make the filter over-confident; modelling it lets the IMU and the
  (nearly white, Doppler) GPS velocity separate true motion from GPS wander, which is how the
  fused position beats raw GPS.
* ``b_acc_ned`` (optional, ``estimate_accel_bias``): accelerometer bias plus the
  tilt-error x g term as a Gauss–Markov state. Measured on an analytic trajectory (GPS pos+vel at
  5 Hz, attitude error 0.5 deg with 3 s correlation): it does *not* earn its keep there —
  12 states: CEP50 0.464 m, coverage 0.970, 0.11 ms/step; 9 states with the tilt error folded
  into a white-equivalent accelerometer noise (density sqrt(2 sigma^2 tau) = 0.24
  m/s^2/sqrt(Hz)): CEP50 0.463 m, coverage 0.971, 0.08 ms/step — GPS velocity sets the
  accuracy. So it is off by default; turn it on for long GPS-velocity outages (VO only).
  Warning: with neither (bias off *and* the accelerometer's datasheet noise) the filter is
  over-confident and gates out good GPS.

Measurements: GPS position (H = [I 0 I 0]), GPS velocity, baro altitude, rangefinder AGL over
known ground height, velocity (visual odometry). Each update is gated by its normalised
innovation squared against chi2(dof) at ``gate_probability``; non-finite values are rejected
with a flag; after ``max_consecutive_gps_rejects`` rejected GPS fixes in a row (a real jump,
not a glitch) the position is re-initialised from GPS with inflated covariance. Without
updates the covariance grows with the process noise (GPS loss is visible in ``cov_pos``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from flight.camera import rot_body_to_ned
from flight.geodesy import LocalFrame
from flight.validation import check_range

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]
GRAVITY_MPS2 = 9.80665


REINIT_LOG_S = 30.0  # the re-initialisation warning at most this often (s)


class FusionTimeError(ValueError):
    """A sample's timestamp is not after the filter time (time went backwards)."""


@dataclass(frozen=True, slots=True)
class FusionParams:
    """Noise model of :class:`PoseFusion` (all 1-sigma, per axis).

    accel_noise_density_mps2_rthz: white-equivalent NED acceleration noise density, (0, 10]
      m/s^2/sqrt(Hz): sensor noise plus g x attitude error (0.5 deg, 3 s correlated ->
      sqrt(2 (g 0.0087)^2 3 s) = 0.24; the default 0.25 assumes that).
    estimate_accel_bias: add the 3 accelerometer-error states.
    accel_bias_sigma_mps2: steady-state sigma of the NED acceleration error, [0, 5] m/s^2.
    accel_bias_tau_s: its correlation time, (0, 3600] s.
    gps_h_sigma_m / gps_v_sigma_m: GPS horizontal / vertical correlated error, (0, 100] m.
    gps_tau_s: correlation time of that error, (0, 3600] s.
    gps_white_sigma_m: white part of the GPS position error, (0, 10] m.
    gps_vel_sigma_mps: GPS velocity noise, (0, 10] m/s.
    gate_probability: chi-square gate, in (0.5, 1).
    max_consecutive_gps_rejects: re-initialise after this many rejected fixes, [1, 1000].
    init_pos_sigma_m / init_vel_sigma_mps: initial sigmas, > 0.
    max_dt_s: predictions longer than this are split, (0, 10] s.
    """

    accel_noise_density_mps2_rthz: float = 0.25
    estimate_accel_bias: bool = False
    accel_bias_sigma_mps2: float = 0.1
    accel_bias_tau_s: float = 5.0
    gps_h_sigma_m: float = 1.5
    gps_v_sigma_m: float = 3.0
    gps_tau_s: float = 1.0
    gps_white_sigma_m: float = 0.1
    gps_vel_sigma_mps: float = 0.15
    gate_probability: float = 0.999
    max_consecutive_gps_rejects: int = 25
    init_pos_sigma_m: float = 3.0
    init_vel_sigma_mps: float = 1.0
    max_dt_s: float = 0.1

    def __post_init__(self) -> None:
        rng: dict[str, tuple[float, float, bool]] = {  # name: (lo, hi, lo_inclusive)
            "accel_noise_density_mps2_rthz": (0.0, 10.0, False),
            "accel_bias_sigma_mps2": (0.0, 5.0, True),
            "accel_bias_tau_s": (0.0, 3600.0, False),
            "gps_h_sigma_m": (0.0, 100.0, False),
            "gps_v_sigma_m": (0.0, 100.0, False),
            "gps_tau_s": (0.0, 3600.0, False),
            "gps_white_sigma_m": (0.0, 10.0, False),
            "gps_vel_sigma_mps": (0.0, 10.0, False),
            "init_pos_sigma_m": (0.0, 1e4, False),
            "init_vel_sigma_mps": (0.0, 1e3, False),
            "max_dt_s": (0.0, 10.0, False),
        }
        for name, (lo, hi, inc) in rng.items():
            check_range(f"FusionParams.{name}", getattr(self, name), lo, hi, lo_open=not inc)
        check_range("FusionParams.gate_probability", self.gate_probability, 0.5, 1.0,
                    lo_open=True, hi_open=True)
        check_range("FusionParams.max_consecutive_gps_rejects", self.max_consecutive_gps_rejects,
                    1, 1000)


@dataclass(frozen=True, slots=True)
class UpdateResult:
    """Outcome of one measurement update: accepted, normalised innovation squared (NaN when not
    computed), and why it was rejected ('' when accepted)."""

    accepted: bool
    nis: float
    reason: str = ""


@dataclass(frozen=True, slots=True)
class FusedState:
    """Filter output at t_s: NED position/velocity in ``frame`` and their covariances."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    cov_pos_ned_m2: F64
    cov_vel_ned_m2ps2: F64
    gps_age_s: float
    frame: LocalFrame

    def to_geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of the position (pymap3d; ~0.1 ms, so not precomputed)."""
        return self.frame.to_geodetic(self.pos_ned_m)


def _finite(a: F64) -> bool:
    return bool(np.all(np.isfinite(a)))


class PoseFusion:
    """Kalman fusion of IMU, GPS, height and velocity sensors (see the module docstring).

    ``frame`` is the local NED frame of the state; when None it is set at the first GPS fix.
    Timestamps (s, companion clock) must increase; a sample older than the filter time raises
    :class:`FusionTimeError` from :meth:`predict` and is rejected (flag) by the updates.
    """

    def __init__(self, params: FusionParams | None = None, frame: LocalFrame | None = None) -> None:
        self.params = params or FusionParams()
        p = self.params
        self.frame = frame
        self.n = 12 if p.estimate_accel_bias else 9
        self.kf = KalmanFilter(dim_x=self.n, dim_z=3, dim_u=3)
        self.t_s: float | None = None
        self._gps_t_s = -math.inf
        self._rejects = 0
        self._cache_dt = -1.0
        self._gate = {k: float(chi2.ppf(p.gate_probability, k)) for k in range(1, 7)}
        n = self.n
        self._h_gps = np.zeros((3, n))
        self._h_gps[:, 0:3] = np.eye(3)
        self._h_gps[:, 6:9] = np.eye(3)
        self._h_vel = np.zeros((3, n))
        self._h_vel[:, 3:6] = np.eye(3)
        self._h_down = np.zeros((1, n))
        self._h_down[0, 2] = 1.0
        self._r_gps = np.eye(3) * p.gps_white_sigma_m**2
        self._r_vel = np.eye(3) * p.gps_vel_sigma_mps**2
        self._h_gps6 = np.vstack((self._h_gps, self._h_vel))
        self._r_gps6 = np.zeros((6, 6))
        self._r_gps6[:3, :3] = self._r_gps
        self._r_gps6[3:, 3:] = self._r_vel
        self._u_last = np.array([[0.0], [0.0], [0.0]])
        self.initialised = False
        self.n_rejected = 0
        self.reinits = 0  # re-initialisations after consecutive GPS rejects
        self._reinit_logged_t = -math.inf
        self._reinit_logged_n = 0

    # ---------------------------------------------------------------- model
    def _set_model(self, dt: float) -> None:
        if abs(dt - self._cache_dt) < 1e-9:
            return
        p, n = self.params, self.n
        f = np.eye(n)
        f[0:3, 3:6] = np.eye(3) * dt
        phi_g = math.exp(-dt / p.gps_tau_s)
        f[6:9, 6:9] = np.eye(3) * phi_g
        b = np.zeros((n, 3))
        b[0:3] = np.eye(3) * 0.5 * dt * dt
        b[3:6] = np.eye(3) * dt
        q = np.zeros((n, n))
        qa = p.accel_noise_density_mps2_rthz**2
        q[0:3, 0:3] = np.eye(3) * qa * dt**3 / 3.0
        q[0:3, 3:6] = q[3:6, 0:3] = np.eye(3) * qa * dt**2 / 2.0
        q[3:6, 3:6] = np.eye(3) * qa * dt
        sg = np.array([p.gps_h_sigma_m, p.gps_h_sigma_m, p.gps_v_sigma_m])
        q[6:9, 6:9] = np.diag(sg**2 * (1.0 - phi_g * phi_g))
        if p.estimate_accel_bias:
            phi_a = math.exp(-dt / p.accel_bias_tau_s)
            f[0:3, 9:12] = np.eye(3) * 0.5 * dt * dt
            f[3:6, 9:12] = np.eye(3) * dt
            f[9:12, 9:12] = np.eye(3) * phi_a
            q[9:12, 9:12] = np.eye(3) * p.accel_bias_sigma_mps2**2 * (1.0 - phi_a * phi_a)
        self.kf.F, self.kf.B, self.kf.Q = f, b, q
        self._cache_dt = dt

    def initialise(self, t_s: float, pos_ned_m: npt.ArrayLike,
                   vel_ned_mps: npt.ArrayLike = (0.0, 0.0, 0.0)) -> None:
        """(Re)start the state at a position/velocity with the initial sigmas."""
        p, n = self.params, self.n
        x = np.zeros((n, 1))
        x[0:3, 0] = np.asarray(pos_ned_m, dtype=np.float64)
        x[3:6, 0] = np.asarray(vel_ned_mps, dtype=np.float64)
        if not _finite(x):
            raise ValueError(f"initialise: non-finite state {x.ravel().tolist()}")
        cov = np.zeros((n, n))
        cov[0:3, 0:3] = np.eye(3) * p.init_pos_sigma_m**2
        cov[3:6, 3:6] = np.eye(3) * p.init_vel_sigma_mps**2
        cov[6:9, 6:9] = np.diag([p.gps_h_sigma_m**2, p.gps_h_sigma_m**2, p.gps_v_sigma_m**2])
        if p.estimate_accel_bias:
            cov[9:12, 9:12] = np.eye(3) * max(p.accel_bias_sigma_mps2, 1e-6) ** 2
        # position error and GPS error start fully anti-correlated: the first fix says
        # p + e_gps = z, so the initial position inherits the GPS error.
        cov[0:3, 6:9] = cov[6:9, 0:3] = -np.diag(np.diag(cov[6:9, 6:9]))
        cov[0:3, 0:3] = np.diag(np.diag(cov[6:9, 6:9])) + np.eye(3) * p.gps_white_sigma_m**2
        self.kf.x = x
        self.kf.P = cov
        self.t_s = float(t_s)
        self.initialised = True
        self._rejects = 0

    # ---------------------------------------------------------------- predict
    def predict(self, t_s: float, accel_frd_mps2: npt.ArrayLike, roll_rad: float,
                pitch_rad: float, yaw_rad: float) -> bool:
        """Propagate to ``t_s`` with the accelerometer's specific force (body FRD, m/s^2)
        rotated by the attitude, plus gravity. Returns False (flag) when the IMU sample or the
        attitude is non-finite: time still advances with the last good acceleration."""
        f = np.asarray(accel_frd_mps2, dtype=np.float64).reshape(3)
        if _finite(f) and all(math.isfinite(a) for a in (roll_rad, pitch_rad, yaw_rad)):
            a = rot_body_to_ned(roll_rad, pitch_rad, yaw_rad) @ f
            a[2] += GRAVITY_MPS2
            return self.predict_ned(t_s, a)
        self.n_rejected += 1
        self.predict_ned(t_s, self._u_last[:, 0])
        return False

    def predict_ned(self, t_s: float, accel_ned_mps2: npt.ArrayLike) -> bool:
        """Propagate to ``t_s`` with the kinematic acceleration in NED (m/s^2)."""
        if not self.initialised or self.t_s is None:
            return False
        if not math.isfinite(t_s):
            raise FusionTimeError(f"predict: t_s must be finite, got {t_s}")
        dt = t_s - self.t_s
        if dt < 0.0:
            raise FusionTimeError(f"predict: t_s={t_s:.6f} is before the filter time {self.t_s:.6f}")
        u = np.asarray(accel_ned_mps2, dtype=np.float64).reshape(3, 1)
        ok = _finite(u)
        if not ok:
            self.n_rejected += 1
            u = self._u_last
        self._u_last = u
        while dt > 1e-12:
            step = min(dt, self.params.max_dt_s)
            self._set_model(step)
            self.kf.predict(u=u)
            dt -= step
        self.t_s = float(t_s)
        return ok

    # ---------------------------------------------------------------- updates
    def _update(self, z: F64, h: F64, r: F64, what: str) -> UpdateResult:
        if not self.initialised:
            return UpdateResult(False, math.nan, "filter not initialised")
        if not (_finite(z) and _finite(r)):
            self.n_rejected += 1
            return UpdateResult(False, math.nan, f"{what}: non-finite measurement {z.ravel().tolist()}")
        kf = self.kf
        y = z - h @ kf.x
        s = h @ kf.P @ h.T + r
        try:
            nis = float((y.T @ np.linalg.solve(s, y)).item())
        except np.linalg.LinAlgError:
            return UpdateResult(False, math.nan, f"{what}: singular innovation covariance")
        if nis > self._gate[z.shape[0]]:
            self.n_rejected += 1
            return UpdateResult(False, nis, f"{what}: innovation gate (NIS {nis:.1f} > "
                                f"{self._gate[z.shape[0]]:.1f})")
        kf.update(z, R=r, H=h)
        return UpdateResult(True, nis)

    def update_gps_ned(self, t_s: float, pos_ned_m: npt.ArrayLike,
                       vel_ned_mps: npt.ArrayLike | None = None) -> UpdateResult:
        """GPS fix already in ``frame`` NED (m) and optional velocity (m/s). The position
        result is returned (velocity is gated separately)."""
        z = np.asarray(pos_ned_m, dtype=np.float64).reshape(3, 1)
        if self.t_s is not None and math.isfinite(t_s) and t_s < self.t_s - 0.5:
            return UpdateResult(False, math.nan, f"gps: t_s={t_s} older than filter time {self.t_s}")
        if not self.initialised:
            if not _finite(z):
                return UpdateResult(False, math.nan, "gps: non-finite fix before initialisation")
            v0 = np.zeros(3) if vel_ned_mps is None else np.asarray(vel_ned_mps, dtype=np.float64)
            self.initialise(t_s, z[:, 0], v0 if _finite(v0) else np.zeros(3))
            self._gps_t_s = t_s
            return UpdateResult(True, 0.0, "initialised")
        zv = None if vel_ned_mps is None else np.asarray(vel_ned_mps, dtype=np.float64).reshape(3, 1)
        res: UpdateResult | None = None
        if zv is not None and _finite(zv) and _finite(z):
            # joint 6-dof update (one gate, one filterpy update); on rejection fall back to
            # gating position and velocity separately so a glitch in one keeps the other
            r6 = self._joint_ok(z, zv)
            if r6.accepted:
                res, zv = r6, None
        if res is None:
            res = self._update(z, self._h_gps, self._r_gps, "gps position")
        if res.accepted:
            self._rejects = 0
            self._gps_t_s = t_s
        elif _finite(z):
            self._rejects += 1
            if self._rejects >= self.params.max_consecutive_gps_rejects:
                self.reinits += 1
                # said once per REINIT_LOG_S at most (a persistent cause repeats it)
                if t_s - self._reinit_logged_t >= REINIT_LOG_S:
                    log.warning("fusion: %d GPS fixes rejected in a row, re-initialising "
                                "(%d re-initialisations in all, %d since last said)",
                                self._rejects, self.reinits,
                                self.reinits - self._reinit_logged_n)
                    self._reinit_logged_t, self._reinit_logged_n = t_s, self.reinits
                # at the fix's velocity when it has one: the filter's own may be what was wrong
                vm = (None if vel_ned_mps is None
                      else np.asarray(vel_ned_mps, dtype=np.float64).reshape(3))
                v = vm.copy() if vm is not None and _finite(vm) else self.kf.x[3:6, 0].copy()
                self.initialise(self.t_s if self.t_s is not None else t_s, z[:, 0], v)
                self._gps_t_s = t_s
                return UpdateResult(True, res.nis, "re-initialised after consecutive rejects")
        if zv is not None:
            self._update(zv, self._h_vel, self._r_vel, "gps velocity")
        return res

    def _joint_ok(self, z: F64, zv: F64) -> UpdateResult:
        return self._update(np.vstack((z, zv)), self._h_gps6, self._r_gps6, "gps pos+vel")

    def update_gps(self, t_s: float, lat_deg: float, lon_deg: float, alt_m: float,
                   vel_ned_mps: npt.ArrayLike | None = None) -> UpdateResult:
        """GPS fix in WGS84 (deg, deg, m); sets ``frame`` at the first finite fix."""
        vals = (lat_deg, lon_deg, alt_m)
        if not all(math.isfinite(v) for v in vals):
            self.n_rejected += 1
            return UpdateResult(False, math.nan, f"gps: non-finite fix {vals}")
        if self.frame is None:
            self.frame = LocalFrame(lat_deg, lon_deg, alt_m)
        return self.update_gps_ned(t_s, self.frame.to_ned(lat_deg, lon_deg, alt_m), vel_ned_mps)

    def update_velocity(self, vel_ned_mps: npt.ArrayLike, sigma_mps: float,
                        what: str = "velocity") -> UpdateResult:
        """Velocity in NED (m/s), e.g. visual odometry, with isotropic 1-sigma ``sigma_mps``."""
        z = np.asarray(vel_ned_mps, dtype=np.float64).reshape(3, 1)
        return self._update(z, self._h_vel, np.eye(3) * sigma_mps**2, what)

    def update_down(self, down_m: float, sigma_m: float, what: str = "height") -> UpdateResult:
        """Direct measurement of the NED down coordinate (m)."""
        return self._update(np.array([[down_m]]), self._h_down, np.array([[sigma_m**2]]), what)

    def update_baro(self, alt_m: float, sigma_m: float) -> UpdateResult:
        """Barometric altitude (same datum as ``frame.alt0_m``, m)."""
        if self.frame is None:
            return UpdateResult(False, math.nan, "baro: no frame yet")
        return self.update_down(self.frame.alt0_m - alt_m + self._drop(), sigma_m, "baro")

    def update_rangefinder(self, agl_m: float, ground_alt_m: float, sigma_m: float) -> UpdateResult:
        """Tilt-compensated rangefinder height ``agl_m`` over ground of known height (m)."""
        if self.frame is None:
            return UpdateResult(False, math.nan, "rangefinder: no frame yet")
        if not (math.isfinite(agl_m) and agl_m > 0):
            self.n_rejected += 1
            return UpdateResult(False, math.nan, f"rangefinder: invalid AGL {agl_m}")
        return self.update_down(self.frame.alt0_m - (ground_alt_m + agl_m) + self._drop(), sigma_m,
                                "rangefinder")

    def _drop(self) -> float:
        """Earth curvature below the frame's tangent plane at the current horizontal position
        (heights are geodetic; the state's down axis is the tangent plane's)."""
        if self.frame is None:
            return 0.0
        return float(self.frame.curvature_drop_m(float(self.kf.x[0, 0]), float(self.kf.x[1, 0])))

    # ---------------------------------------------------------------- output
    def state(self) -> FusedState:
        """Current estimate. Raises RuntimeError before initialisation."""
        if not self.initialised or self.t_s is None or self.frame is None:
            raise RuntimeError("PoseFusion.state(): filter not initialised (no GPS fix yet)")
        x, p = self.kf.x[:, 0], self.kf.P
        return FusedState(
            self.t_s, (float(x[0]), float(x[1]), float(x[2])), (float(x[3]), float(x[4]), float(x[5])),
            p[0:3, 0:3].copy(), p[3:6, 3:6].copy(), self.t_s - self._gps_t_s, self.frame,
        )
