"""Pose buffer: interpolation to the capture time, slerp, latency, ordering."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight.camera import rot_zyx
from flight.errors import TelemetryInvalid
from flight.geodesy import LocalFrame
from flight.posebuffer import (
    PoseBuffer,
    PoseBufferParams,
    PoseOutOfRange,
    TimestampOrderError,
    quat_from_rot,
    slerp,
)

FRAME = LocalFrame(47.0, 8.0, 500.0)


def _buf(latency_s: float = 0.03) -> PoseBuffer:
    b = PoseBuffer(FRAME, PoseBufferParams(camera_latency_s=latency_s, att_sigma_rad=0.01))
    for k in range(11):
        t = k * 0.1
        b.push_position(t, [10.0 * t, -2.0 * t, -30.0], [10.0, -2.0, 0.0], np.eye(3) * (1.0 + t))
        b.push_attitude(t, 0.0, 0.0, 0.5 * t)  # yaw rate 0.5 rad/s
    return b


def test_linear_position_and_slerp_yaw_with_latency() -> None:
    b = _buf()
    pose = b.pose_at_frame(0.53)  # exposure at 0.50 s
    p = FRAME.to_ned(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m)
    assert p == pytest.approx([5.0, -1.0, -30.0], abs=1e-6)
    assert pose.yaw_rad == pytest.approx(0.25, abs=1e-12)
    assert pose.t_s == pytest.approx(0.5)
    assert pose.cov_pos_ned_m2[0, 0] == pytest.approx(1.5)
    assert pose.cov_att_rad2[2, 2] == pytest.approx(1e-4)
    assert pose.vel_ned_mps == pytest.approx((10.0, -2.0, 0.0))
    # between samples: 0.27 s -> yaw 0.135 (slerp about a fixed axis is linear in angle)
    assert b.pose_at(0.27).yaw_rad == pytest.approx(0.135, abs=1e-12)


def test_slerp_is_constant_rate_on_a_large_rotation() -> None:
    q0 = quat_from_rot(rot_zyx(0.0, 0.0, 0.0))
    q1 = quat_from_rot(rot_zyx(0.0, 0.0, 2.0))
    q = slerp(q0, q1, 0.25)
    assert 2 * math.atan2(q[3], q[0]) == pytest.approx(0.5, abs=1e-12)
    # shortest arc across +-pi
    qa = quat_from_rot(rot_zyx(0.0, 0.0, math.pi - 0.1))
    qb = quat_from_rot(rot_zyx(0.0, 0.0, -math.pi + 0.1))
    qm = slerp(qa, qb, 0.5)
    assert abs(abs(2 * math.atan2(qm[3], qm[0])) - math.pi) < 1e-9


def test_timestamps_backwards_are_rejected_and_not_stored() -> None:
    b = _buf()
    with pytest.raises(TimestampOrderError, match="not after"):
        b.push_attitude(0.95, 0.0, 0.0, 0.0)
    with pytest.raises(TimestampOrderError):
        b.push_position(1.0, [0, 0, 0], [0, 0, 0], np.eye(3))  # repeated
    assert b.pose_at(1.0).yaw_rad == pytest.approx(0.5)  # buffer unchanged


def test_out_of_range_gap_and_invalid() -> None:
    b = _buf()
    with pytest.raises(PoseOutOfRange):
        b.pose_at(-0.1)
    with pytest.raises(PoseOutOfRange):
        b.pose_at(1.2)
    assert b.pose_at(1.04).yaw_rad == pytest.approx(0.52)  # small extrapolation allowed
    b.push_attitude(2.0, 0.0, 0.0, 0.0)
    b.push_position(2.0, [0, 0, 0], [0, 0, 0], np.eye(3))
    with pytest.raises(PoseOutOfRange, match="gap"):
        b.pose_at(1.5)
    with pytest.raises(TelemetryInvalid):
        b.push_attitude(3.0, math.nan, 0.0, 0.0)
    with pytest.raises(TelemetryInvalid):
        b.push_attitude_quat(3.0, (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(TelemetryInvalid):
        b.push_position(3.0, [math.inf, 0, 0], [0, 0, 0], np.eye(3))
    with pytest.raises(ValueError, match="camera_latency_s"):
        PoseBufferParams(camera_latency_s=-0.1)


def test_fusion_to_buffer_to_geolocation_pipeline() -> None:
    from flight.camera import CameraIntrinsics, Mount
    from flight.fusion import PoseFusion
    from flight.geometry import AglGround, geolocate_pixel

    fus = PoseFusion(frame=FRAME)
    buf = PoseBuffer(FRAME, PoseBufferParams(camera_latency_s=0.03))
    for k in range(200):
        t = 0.01 * k
        if k == 0:
            fus.update_gps_ned(t, [0.0, 0.0, -30.0], [2.0, 0.0, 0.0])
        else:
            fus.predict_ned(t, [0.0, 0.0, 0.0])
            if k % 20 == 0:
                fus.update_gps_ned(t, [2.0 * t, 0.0, -30.0], [2.0, 0.0, 0.0])
        buf.push_fused(fus.state())
        buf.push_attitude(t, 0.0, 0.0, 0.0)
    pose = buf.pose_at_frame(1.53)
    assert pose.t_s == pytest.approx(1.5)
    cam = CameraIntrinsics.from_fov(640, 480, 70.0)
    gp = geolocate_pixel(cam, Mount(), pose, (319.5, 239.5), AglGround(30.0),
                         time_sync_sigma_s=0.005)
    assert gp.valid
    p = FRAME.to_ned(gp.lat_deg, gp.lon_deg, gp.alt_amsl_m)
    assert p[0] == pytest.approx(3.0, abs=0.5) and p[2] == pytest.approx(0.0, abs=1e-3)
    # absolute ellipse includes the fused position error, relative does not
    assert gp.ellipse_95.semi_major_m > gp.ellipse_95_rel.semi_major_m
    assert gp.ellipse_95_rel.semi_major_m == pytest.approx(
        math.sqrt(5.991464547 * ((30 * 0.00872665) ** 2 + (30 / cam.fx_px) ** 2
                                 + (2.0 * 0.005) ** 2)), rel=0.02)
