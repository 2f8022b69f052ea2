"""The vehicle's pose at a frame's capture time, with the position from the fusion filter.

Attitude: the tracker's time-stamped ATTITUDE / ATTITUDE_QUATERNION samples slerped at the
capture time (:class:`flight.posebuffer.PoseBuffer`, on the companion clock the autopilot's
``time_boot_ms`` is mapped to). Instead of the latest attitude and a position extrapolated
from the latest sample — which at a 30°/s yaw and a 50 ms late attitude puts a site 40 m out
≈ 1 m off.

Position (``fuse=True``): :class:`flight.fusion.PoseFusion` (linear KF, Gauss–Markov GPS
error states) fed from the telemetry the companion has on the link:

* GLOBAL_POSITION_INT position — the autopilot's GPS-aided estimate, i.e. the frame the
  autopilot flies its repositions in — as the GPS measurement while GPS_RAW_INT says the fix
  is good (``fix_type >= min_fix``; no GPS_RAW_INT yet counts as good);
* GLOBAL_POSITION_INT velocity as a velocity measurement (``vel_sigma_mps``) with GPS; while
  GPS is lost the autopilot's velocity is its own dead reckoning, correlated over the
  outage — not an independent measurement — so it only drives the prediction;
* the acceleration for the prediction from successive velocities (the link carries no IMU
  stream the tracker decodes; velocity differences stand in for the specific force);
* the rangefinder (DISTANCE_SENSOR / RANGEFINDER) over the ground height the caller gives.

Clock rate: the velocities are the autopilot's metres per *autopilot* second; a SITL run
faster than real time (``--speedup``) — or a time mapping that falls back to arrival times —
makes that differ from the companion's seconds the samples are stamped in, and a plane's
15–20 m/s turns the difference into GPS innovations the filter rejects (25 in a row: it
re-initialises, again and again). :class:`ClockRate` fits displacement = rate · velocity · dt
over the recent GPS samples (least squares, exponentially forgotten, only while moving) and
the filter is fed rate · velocity: it then runs consistently on the companion clock.

Without GPS the filter only predicts: its position covariance grows (the
site ellipses grow with it, and :mod:`companion.site_tracks` refuses sites whose ellipse no
longer fits their margin). ``fuse=False`` keeps the raw GLOBAL_POSITION_INT samples with a
covariance from ``eph`` (the pre-fusion behaviour).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flight.errors import FlightError
from flight.fusion import FusionParams, PoseFusion
from flight.geodesy import LocalFrame
from flight.geometry import CameraPose
from flight.posebuffer import PoseBuffer, PoseBufferParams
from flight.telemetry import VehicleState
from flight.validation import check_range

log = logging.getLogger(__name__)

MAX_ACCEL_MPS2 = 15.0  # a velocity difference implying more is a glitch, not motion


class ClockRate:
    """Autopilot seconds per companion second, from the samples themselves: the weighted
    least-squares ``rate`` of horizontal displacement = rate · mean velocity · dt between
    successive position samples, forgotten with ``tau_s``; it is used (``rate``) once the
    samples' travel carries ``min_travel_m`` (rms) of evidence and it differs from 1 by more
    than ``deadband`` (a real-time link stays at exactly 1); clamped to [0.1, 20]."""

    def __init__(self, tau_s: float = 20.0, min_travel_m: float = 5.0,
                 deadband: float = 0.05) -> None:
        self.tau_s, self.min_travel_m, self.deadband = tau_s, min_travel_m, deadband
        self._sxy = 0.0
        self._sxx = 0.0
        self._prev: tuple[float, np.ndarray, np.ndarray] | None = None
        self.estimate = 1.0  # the fit (even inside the deadband)
        self.rate = 1.0

    def update(self, t_s: float, ned_m: np.ndarray, vel_ned_mps: np.ndarray) -> float:
        prev, self._prev = self._prev, (t_s, ned_m[:2].copy(), vel_ned_mps[:2].copy())
        if prev is None:
            return self.rate
        dt = t_s - prev[0]
        if not (1e-3 < dt < 5.0):
            return self.rate
        x = 0.5 * (vel_ned_mps[:2] + prev[2]) * dt
        y = ned_m[:2] - prev[1]
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            return self.rate
        lam = math.exp(-dt / self.tau_s)
        self._sxy = lam * self._sxy + float(x @ y)
        self._sxx = lam * self._sxx + float(x @ x)
        if self._sxx >= self.min_travel_m**2:
            self.estimate = min(20.0, max(0.1, self._sxy / self._sxx))
            self.rate = 1.0 if abs(self.estimate - 1.0) <= self.deadband else self.estimate
        return self.rate


@dataclass(frozen=True, slots=True)
class CaptureFusionParams:
    """How the capture-time position is fused.

    fuse: position from :class:`flight.fusion.PoseFusion` (False: raw samples).
    gps_h_sigma_m: correlated error of the autopilot's GPS-aided position, (0, 100] m.
    gps_v_sigma_m: its vertical counterpart, (0, 100] m.
    gps_tau_s: its correlation time, (0, 3600] s.
    vel_sigma_mps: velocity measurement noise with GPS, (0, 10] m/s.
    accel_noise_mps2_rthz: process noise of the velocity-difference acceleration, (0, 10].
    min_fix: GPS_RAW_INT fix type below this = GPS lost, [1, 6].
    rangefinder_sigma_m: 1-sigma of a rangefinder height, (0, 10] m.
    """

    fuse: bool = True
    gps_h_sigma_m: float = 1.0
    gps_v_sigma_m: float = 2.0
    gps_tau_s: float = 30.0
    vel_sigma_mps: float = 0.05
    accel_noise_mps2_rthz: float = 0.25
    min_fix: int = 3
    rangefinder_sigma_m: float = 0.1

    def __post_init__(self) -> None:
        for name, hi in (("gps_h_sigma_m", 100.0), ("gps_v_sigma_m", 100.0),
                         ("gps_tau_s", 3600.0), ("vel_sigma_mps", 10.0),
                         ("accel_noise_mps2_rthz", 10.0),
                         ("rangefinder_sigma_m", 10.0)):
            check_range(f"CaptureFusionParams.{name}", getattr(self, name), 0.0, hi,
                        lo_open=True)
        check_range("CaptureFusionParams.min_fix", self.min_fix, 1, 6)

    @classmethod
    def from_config(cls, cfg: object) -> CaptureFusionParams:
        """From :class:`companion.config.AppConfig` ``[fusion]``."""
        f = cfg.fusion  # type: ignore[attr-defined]
        return cls(fuse=f.enabled, gps_h_sigma_m=f.gps_h_sigma_m, gps_tau_s=f.gps_tau_s)

    def fusion_params(self) -> FusionParams:
        return FusionParams(accel_noise_density_mps2_rthz=self.accel_noise_mps2_rthz,
                            gps_h_sigma_m=self.gps_h_sigma_m, gps_v_sigma_m=self.gps_v_sigma_m,
                            gps_tau_s=self.gps_tau_s, gps_white_sigma_m=0.05,
                            gps_vel_sigma_mps=self.vel_sigma_mps,
                            init_pos_sigma_m=self.gps_h_sigma_m, max_dt_s=0.1)


class CapturePose:
    """Fed every tracker update (:meth:`observe`); :meth:`at` answers for a capture time, or
    None when the buffered samples do not bracket it (the caller falls back).
    ``ground_alt_fn()``: the ground height (m AMSL) under the vehicle for the rangefinder
    update, or None (no rangefinder update). ``terrain_fn(lat, lon)``: the DEM's ground height
    (m AMSL, None = unknown there), or None: :meth:`ground_under` the vehicle for its height
    above ground (set by :meth:`companion.site_tracks.AppSiteTracks.bind`)."""

    def __init__(self, params: PoseBufferParams | None = None,
                 fusion: CaptureFusionParams | None = None,
                 ground_alt_fn: object = None) -> None:
        # frames are stamped at capture by the camera sources: no latency to subtract here
        self.params = params or PoseBufferParams(camera_latency_s=0.0, max_extrapolation_s=0.1)
        self.fusion_params = fusion or CaptureFusionParams()
        self.buffer: PoseBuffer | None = None
        self.fusion: PoseFusion | None = None
        self.ground_alt_fn = ground_alt_fn
        self.terrain_fn: Callable[[float, float], float | None] | None = None
        self._pos_t = -math.inf
        self._att_t = -math.inf
        self._rf_t = -math.inf
        self._vel_prev: tuple[float, np.ndarray] | None = None
        self.clock = ClockRate()
        self.misses = 0
        self.gps_ok = True

    # ------------------------------------------------------------------ inputs
    def observe(self, st: VehicleState) -> None:
        p, a = st.position, st.attitude
        if p is not None and p.t_s > self._pos_t:
            if self.buffer is None:
                frame = LocalFrame(p.lat_deg, p.lon_deg, p.alt_amsl_m)
                self.buffer = PoseBuffer(frame, self.params)
                if self.fusion_params.fuse:
                    self.fusion = PoseFusion(self.fusion_params.fusion_params(), frame)
            try:
                if self.fusion is not None:
                    self._fuse(st)
                else:
                    self._raw(st)
                self._pos_t = p.t_s
            except (FlightError, ValueError) as e:
                log.debug("position sample dropped: %s", e)
        if a is not None and self.buffer is not None and a.t_s > self._att_t:
            try:
                if a.quat_wxyz is not None:
                    self.buffer.push_attitude_quat(a.t_s, a.quat_wxyz)
                else:
                    self.buffer.push_attitude(a.t_s, a.roll_rad, a.pitch_rad, a.yaw_rad)
                self._att_t = a.t_s
            except FlightError as e:
                log.debug("attitude sample dropped: %s", e)

    def _raw(self, st: VehicleState) -> None:
        p = st.position
        assert p is not None and self.buffer is not None
        eph = st.gps.eph_m if st.gps is not None and st.gps.eph_m else 1.0
        sig = min(5.0, max(0.3, eph))
        ned = self.buffer.frame.to_ned(p.lat_deg, p.lon_deg, p.alt_amsl_m)
        self.buffer.push_position(p.t_s, ned, p.vel_ned_mps,
                                  np.diag([sig**2, sig**2, (2 * sig) ** 2]))

    def _fuse(self, st: VehicleState) -> None:
        p = st.position
        fus, buf, fp = self.fusion, self.buffer, self.fusion_params
        assert p is not None and fus is not None and buf is not None
        t = p.t_s
        v = np.asarray(p.vel_ned_mps, dtype=np.float64)
        ned = buf.frame.to_ned(p.lat_deg, p.lon_deg, p.alt_amsl_m)
        gps_ok = st.gps is None or st.gps.fix_type >= fp.min_fix
        # metres per companion second (see ClockRate); a new rate restarts the filter there
        rate0 = self.clock.rate
        v = v * (self.clock.update(t, ned, v) if gps_ok else self.clock.rate)
        if gps_ok and fus.initialised and abs(self.clock.rate - rate0) > 0.05 * rate0:
            log.info("capture pose: autopilot/companion clock rate %.2f (was %.2f): fusion "
                     "restarted", self.clock.rate, rate0)
            fus.initialise(t, ned, v)
            self._vel_prev = (t, v)
            buf.push_fused(fus.state())
            return
        if gps_ok != self.gps_ok:
            log.info("capture pose: GPS %s", "back" if gps_ok else "lost — position covariance "
                     "grows (dead reckoning)")
            self.gps_ok = gps_ok
        if not fus.initialised:
            if gps_ok:
                fus.update_gps_ned(t, ned, v)
                self._vel_prev = (t, v)
                buf.push_fused(fus.state())
            return
        acc = np.zeros(3)
        if self._vel_prev is not None and t - self._vel_prev[0] > 1e-3:
            acc = (v - self._vel_prev[1]) / (t - self._vel_prev[0])
            n = float(np.linalg.norm(acc))
            if not math.isfinite(n) or n > MAX_ACCEL_MPS2:
                acc = np.zeros(3)
        self._vel_prev = (t, v)
        if fus.t_s is not None and t < fus.t_s:
            return  # older than the filter (an out-of-order sample): skip
        fus.predict_ned(t, acc)
        if gps_ok:
            fus.update_gps_ned(t, ned, v)
        self._rangefinder(st)
        buf.push_fused(fus.state())

    def _rangefinder(self, st: VehicleState) -> None:
        fus = self.fusion
        rf, rt = st.rangefinder_m, st.rangefinder_t_s
        if fus is None or rf is None or rt is None or rt <= self._rf_t or self.ground_alt_fn is None:
            return
        self._rf_t = rt
        g = self.ground_alt_fn()  # type: ignore[operator]
        if g is None or not (0.3 < rf < 40.0):
            return
        a = st.attitude
        tilt = math.hypot(a.roll_rad, a.pitch_rad) if a is not None else 0.0
        fus.update_rangefinder(rf * math.cos(tilt), float(g), self.fusion_params.rangefinder_sigma_m)

    # ------------------------------------------------------------------ output
    def ground_under(self, lat_deg: float, lon_deg: float, default_m: float) -> float:
        """The ground height (m AMSL) under (lat, lon): the DEM's (``terrain_fn``), else
        ``default_m`` (the home altitude: the flat-ground assumption)."""
        fn = self.terrain_fn
        h = fn(lat_deg, lon_deg) if fn is not None else None
        return float(h) if h is not None and math.isfinite(h) else float(default_m)

    def at(self, t_s: float) -> CameraPose | None:
        if self.buffer is None:
            return None
        try:
            return self.buffer.pose_at(t_s)
        except FlightError:
            self.misses += 1
            return None

    def frame_offset_ne_m(self) -> tuple[float, float]:
        """The autopilot's frame minus the fused (absolute) position, north/east m: the
        filter's estimate of the GPS error state. A site geolocated with the fused pose is
        commanded at ``site + offset`` — where the autopilot, flying on its own estimate, will
        put the vehicle over the site. (0, 0) without fusion."""
        if self.fusion is None or not self.fusion.initialised:
            return (0.0, 0.0)
        x = self.fusion.kf.x
        return (float(x[6, 0]), float(x[7, 0]))

    def position_cov_ne_m2(self) -> np.ndarray | None:
        """The fusion's current horizontal position covariance (2, 2) m^2, or None."""
        if self.fusion is None or not self.fusion.initialised:
            return None
        return np.asarray(self.fusion.state().cov_pos_ned_m2[:2, :2], dtype=np.float64)
