"""Pose at capture time: time-indexed buffers of fused position and autopilot attitude,
interpolated to a frame's exposure time (linear for position/velocity/covariance, slerp for
attitude — Shoemake, "Animating rotation with quaternion curves", SIGGRAPH 1985). The
autopilot-to-companion clock mapping is :class:`flight.clock.TimeMapper`.

Frame timestamps are taken when the frame reaches the companion; the exposure happened
``camera_latency_s`` earlier, so ``pose_at_frame(t_frame)`` looks up ``t_frame - latency``.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from flight.camera import euler_zyx_from_rot, rot_body_to_ned, rot_from_quat_wxyz
from flight.errors import FlightError, TelemetryInvalid
from flight.fusion import FusedState
from flight.geodesy import LocalFrame
from flight.geometry import CameraPose
from flight.validation import check_range

F64 = npt.NDArray[np.float64]


class TimestampOrderError(FlightError, ValueError):
    """A sample's timestamp is not after the previous one (went backwards or repeated)."""


class PoseOutOfRange(FlightError, LookupError):
    """The requested time is outside the buffered span (beyond the allowed extrapolation)."""


@dataclass(frozen=True, slots=True)
class PoseBufferParams:
    """camera_latency_s: exposure-to-timestamp delay, [0, 2] s.
    capacity: samples kept per stream, [2, 100000].
    max_extrapolation_s: how far past the newest sample a query may go, [0, 1] s.
    max_gap_s: largest gap between the two bracketing samples to interpolate over, (0, 10] s.
    att_sigma_rad: 1-sigma attitude error per axis reported with each pose, [0, 0.5] rad."""

    camera_latency_s: float = 0.030
    capacity: int = 2000
    max_extrapolation_s: float = 0.05
    max_gap_s: float = 0.5
    att_sigma_rad: float = math.radians(0.5)

    def __post_init__(self) -> None:
        check_range("PoseBufferParams.camera_latency_s", self.camera_latency_s, 0.0, 2.0)
        check_range("PoseBufferParams.capacity", self.capacity, 2, 100000)
        check_range("PoseBufferParams.max_extrapolation_s", self.max_extrapolation_s, 0.0, 1.0)
        check_range("PoseBufferParams.max_gap_s", self.max_gap_s, 0.0, 10.0, lo_open=True)
        check_range("PoseBufferParams.att_sigma_rad", self.att_sigma_rad, 0.0, 0.5)


def quat_from_rot(r: F64) -> F64:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    m = r
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    a = np.asarray(q, dtype=np.float64)
    a /= np.linalg.norm(a)
    return -a if a[0] < 0 else a


def slerp(q0: F64, q1: F64, s: float) -> F64:
    """Spherical linear interpolation of unit quaternions (w, x, y, z), shortest arc."""
    d = float(q0 @ q1)
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9999995:
        q = q0 + s * (q1 - q0)
        return np.asarray(q / np.linalg.norm(q), dtype=np.float64)
    th = math.acos(min(1.0, d))
    st = math.sin(th)
    return np.asarray((math.sin((1 - s) * th) * q0 + math.sin(s * th) * q1) / st, dtype=np.float64)


class _Stream:
    def __init__(self, name: str, capacity: int) -> None:
        self.name = name
        self.t: deque[float] = deque(maxlen=capacity)
        self.v: deque[object] = deque(maxlen=capacity)

    def push(self, t_s: float, value: object) -> None:
        if not math.isfinite(t_s):
            raise TelemetryInvalid(f"{self.name}: timestamp must be finite, got {t_s}")
        if self.t and t_s <= self.t[-1]:
            raise TimestampOrderError(
                f"{self.name}: timestamp {t_s:.6f} s not after the previous {self.t[-1]:.6f} s"
            )
        self.t.append(t_s)
        self.v.append(value)

    def bracket(self, t_s: float, max_extra_s: float, max_gap_s: float) -> tuple[int, int, float]:
        if not self.t:
            raise PoseOutOfRange(f"{self.name}: buffer empty")
        ts = self.t
        if t_s < ts[0] or t_s > ts[-1] + max_extra_s:
            raise PoseOutOfRange(
                f"{self.name}: t={t_s:.6f} s outside buffered [{ts[0]:.6f}, {ts[-1]:.6f}] s "
                f"(+{max_extra_s} s extrapolation)"
            )
        if len(ts) == 1 or t_s >= ts[-1]:
            if len(ts) == 1:
                return 0, 0, 0.0
            i = len(ts) - 2
        else:
            i = bisect.bisect_right(ts, t_s) - 1  # deque supports indexing; O(n) worst-case ok
        j = i + 1
        gap = ts[j] - ts[i]
        if gap > max_gap_s:
            raise PoseOutOfRange(f"{self.name}: gap of {gap:.3f} s around t={t_s:.6f} s > max_gap_s")
        return i, j, (t_s - ts[i]) / gap


@dataclass(frozen=True, slots=True)
class _PosSample:
    pos_ned_m: F64
    vel_ned_mps: F64
    cov_pos_ned_m2: F64


class PoseBuffer:
    """Fused position (in ``frame``) and autopilot attitude, each time-stamped on the
    companion clock; :meth:`pose_at` builds the :class:`flight.geometry.CameraPose` at a time.
    Pushing a timestamp that does not increase raises :class:`TimestampOrderError` and the
    sample is not stored."""

    def __init__(self, frame: LocalFrame, params: PoseBufferParams | None = None) -> None:
        self.frame = frame
        self.params = params or PoseBufferParams()
        self._pos = _Stream("position", self.params.capacity)
        self._att = _Stream("attitude", self.params.capacity)

    def push_position(self, t_s: float, pos_ned_m: npt.ArrayLike, vel_ned_mps: npt.ArrayLike,
                      cov_pos_ned_m2: npt.ArrayLike) -> None:
        p = np.asarray(pos_ned_m, dtype=np.float64).reshape(3)
        v = np.asarray(vel_ned_mps, dtype=np.float64).reshape(3)
        c = np.asarray(cov_pos_ned_m2, dtype=np.float64).reshape(3, 3)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(c))):
            raise TelemetryInvalid(f"position sample at t={t_s} has non-finite values")
        self._pos.push(t_s, _PosSample(p, v, c))

    def push_fused(self, st: FusedState) -> None:
        """Store a :class:`flight.fusion.FusedState` (its frame must be ``self.frame``)."""
        self.push_position(st.t_s, st.pos_ned_m, st.vel_ned_mps, st.cov_pos_ned_m2)

    def push_attitude(self, t_s: float, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        vals = (roll_rad, pitch_rad, yaw_rad)
        if not all(math.isfinite(a) for a in vals):
            raise TelemetryInvalid(f"attitude sample at t={t_s} not finite: {vals}")
        self._att.push(t_s, quat_from_rot(rot_body_to_ned(*vals)))

    def push_attitude_quat(self, t_s: float, q_wxyz: npt.ArrayLike) -> None:
        """ATTITUDE_QUATERNION; zero-norm / non-finite raises TelemetryInvalid."""
        self._att.push(t_s, quat_from_rot(rot_from_quat_wxyz(q_wxyz)))

    def pose_at(self, t_s: float) -> CameraPose:
        """Pose at time ``t_s`` (exposure time). Raises :class:`PoseOutOfRange`."""
        pr = self.params
        i, j, s = self._pos.bracket(t_s, pr.max_extrapolation_s, pr.max_gap_s)
        a: _PosSample = self._pos.v[i]  # type: ignore[assignment]
        b: _PosSample = self._pos.v[j]  # type: ignore[assignment]
        pos = a.pos_ned_m + s * (b.pos_ned_m - a.pos_ned_m)
        vel = a.vel_ned_mps + s * (b.vel_ned_mps - a.vel_ned_mps)
        cov = a.cov_pos_ned_m2 + s * (b.cov_pos_ned_m2 - a.cov_pos_ned_m2)
        k, m, u = self._att.bracket(t_s, pr.max_extrapolation_s, pr.max_gap_s)
        qk: F64 = self._att.v[k]  # type: ignore[assignment]
        qm: F64 = self._att.v[m]  # type: ignore[assignment]
        q = slerp(qk, qm, u)
        roll, pitch, yaw = euler_zyx_from_rot(rot_from_quat_wxyz(q))
        lat, lon, alt = self.frame.to_geodetic(pos)
        return CameraPose(lat, lon, alt, roll, pitch, yaw, t_s, cov,
                          np.eye(3) * pr.att_sigma_rad**2, (float(vel[0]), float(vel[1]), float(vel[2])))

    def pose_at_frame(self, frame_t_s: float) -> CameraPose:
        """Pose at the exposure of a frame stamped ``frame_t_s`` (minus camera latency)."""
        return self.pose_at(frame_t_s - self.params.camera_latency_s)
