"""The vehicle's pose at a frame's capture time, from the tracker's time-stamped samples
(:class:`flight.posebuffer.PoseBuffer`: position and velocity interpolated, attitude slerped
between the bracketing ATTITUDE / ATTITUDE_QUATERNION samples, on the companion clock the
autopilot's ``time_boot_ms`` is mapped to). Instead of the latest attitude and a position
extrapolated from the latest sample — which at a 30°/s yaw and a 50 ms late attitude puts a
site 40 m out ≈ 1 m off.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from flight.errors import FlightError
from flight.geodesy import LocalFrame
from flight.geometry import CameraPose
from flight.posebuffer import PoseBuffer, PoseBufferParams
from flight.telemetry import VehicleState

log = logging.getLogger(__name__)


class CapturePose:
    """Fed every tracker update (:meth:`observe`); :meth:`at` answers for a capture time, or
    None when the buffered samples do not bracket it (the caller falls back)."""

    def __init__(self, params: PoseBufferParams | None = None) -> None:
        # frames are stamped at capture by the camera sources: no latency to subtract here
        self.params = params or PoseBufferParams(camera_latency_s=0.0, max_extrapolation_s=0.1)
        self.buffer: PoseBuffer | None = None
        self._pos_t = -math.inf
        self._att_t = -math.inf
        self.misses = 0

    def observe(self, st: VehicleState) -> None:
        p, a = st.position, st.attitude
        if p is not None and p.t_s > self._pos_t:
            if self.buffer is None:
                self.buffer = PoseBuffer(LocalFrame(p.lat_deg, p.lon_deg, p.alt_amsl_m),
                                         self.params)
            eph = st.gps.eph_m if st.gps is not None and st.gps.eph_m else 1.0
            sig = min(5.0, max(0.3, eph))
            try:
                ned = self.buffer.frame.to_ned(p.lat_deg, p.lon_deg, p.alt_amsl_m)
                self.buffer.push_position(p.t_s, ned, p.vel_ned_mps,
                                          np.diag([sig**2, sig**2, (2 * sig) ** 2]))
                self._pos_t = p.t_s
            except FlightError as e:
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

    def at(self, t_s: float) -> CameraPose | None:
        if self.buffer is None:
            return None
        try:
            return self.buffer.pose_at(t_s)
        except FlightError:
            self.misses += 1
            return None
