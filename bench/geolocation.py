"""Geolocation accuracy and calibration benchmark (issue 5).

Simulates a multirotor search pattern at ~30 m AGL over flat ground within ~150 m of home
(own analytic trajectory, so the truth and every noise model are explicit here; sitl's vehicle
model is not used), runs the full pipeline — PoseFusion (IMU 100 Hz, GPS 5 Hz,
rangefinder 20 Hz) -> PoseBuffer (latency correction, slerp) -> geolocate_pixel with
AglGround — on 1,000 frames with one random pixel each, and compares with the truth.
Frames are taken every 2 s over a ~34 min flight: the errors are correlated over seconds
(GPS 1 s, attitude 3 s, fused position ~10 s), so spacing the 1,000 samples out makes the
coverage figure a statistic of the error model rather than of one short realisation (at 5 Hz
the coverage of a single 200 s run swings 0.92-0.99 between seeds; at 0.5 Hz 0.94-0.97).

Noise (1-sigma, per axis): GPS position first-order Gauss-Markov 1.5 m horizontal / 3 m
vertical with 1 s correlation time; GPS velocity 0.1 m/s white; reported attitude error
Gauss-Markov 0.5 deg with 3 s correlation (roll, pitch, yaw); accelerometer white
0.005 m/s^2/sqrt(Hz) plus a constant bias up to 0.05 m/s^2; rangefinder 5 cm; camera latency
30 ms (corrected) with 3 ms timestamp jitter (not corrected, in time_sync_sigma_s).

Two errors are reported:

* absolute: |estimated site - true site| in WGS84. Needs the vehicle's own position, so it
  includes the fused position error.
* relative (autopilot frame): the error of the site *relative to the vehicle position
  estimate used at capture*, (site_est - p_est) - (site_true - p_true). The companion
  commands the autopilot in the autopilot's own GPS-based frame, so a position error common
  to the vehicle and the site cancels as long as it persists between capture and touchdown;
  it is exactly the landing error when frames keep being geolocated during the descent
  (capture close to touchdown), and a lower bound otherwise (with a 1 s GPS correlation the
  common-mode part decorrelates within seconds — which is why the absolute figure, produced by
  the fusion beating raw GPS, is the one gated by the issue: cep50_m / coverage95).

Last line: cep50_m coverage95 (absolute) cep50_rel_m coverage95_rel fusion_ms_p50.
"""

from __future__ import annotations

import math
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from flight.camera import CameraIntrinsics, Mount, rot_body_to_ned  # noqa: E402
from flight.fusion import FusionParams, PoseFusion  # noqa: E402
from flight.geodesy import LocalFrame  # noqa: E402
from flight.geometry import (  # noqa: E402
    AglGround,
    CameraPose,
    FlatGround,
    geolocate_pixel,
    intersect_pixel_ned,
)
from flight.posebuffer import PoseBuffer, PoseBufferParams  # noqa: E402
from flight.uncertainty import CHI2_2DOF_95, mahalanobis2  # noqa: E402

cv2.setNumThreads(1)

SEED = int(os.environ.get("BENCH_SEED", "5"))
IMU_HZ = 100
GPS_HZ = 5
RF_HZ = 20
CAM_HZ = 0.5
N_FRAMES = 1000
WARMUP_S = 20.0
GROUND_ALT_M = 500.0
LATENCY_S = 0.030
JITTER_S = 0.003
ATT_SIGMA_RAD = math.radians(0.5)
ATT_TAU_S = 3.0
GPS_H_SIGMA_M = 1.5
GPS_V_SIGMA_M = 3.0
GPS_TAU_S = 1.0
GPS_VEL_SIGMA = 0.1
RF_SIGMA_M = 0.05
ACC_DENSITY = 0.005


def truth(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration (NED, m) of a search pattern at ~30 m AGL."""
    # a loitering search pattern that stays within ~150 m of home (tangent-plane truth)
    w1, w2, w3, w4 = 0.02, 0.07, 0.013, 0.11
    p = np.stack([120.0 * np.sin(w1 * t) + 12.0 * np.sin(w2 * t), 60.0 * np.sin(w3 * t),
                  -30.0 - 1.5 * np.sin(w4 * t)], 1)
    v = np.stack([120.0 * w1 * np.cos(w1 * t) + 12.0 * w2 * np.cos(w2 * t),
                  60.0 * w3 * np.cos(w3 * t), -1.5 * w4 * np.cos(w4 * t)], 1)
    a = np.stack([-120.0 * w1**2 * np.sin(w1 * t) - 12.0 * w2**2 * np.sin(w2 * t),
                  -60.0 * w3**2 * np.sin(w3 * t), 1.5 * w4**2 * np.sin(w4 * t)], 1)
    return p, v, a


def true_attitude(t: float, a_ned: np.ndarray) -> tuple[float, float, float]:
    """Multirotor tilt that produces the horizontal acceleration, plus a slow yaw and wobble."""
    yaw = 0.3 * math.sin(0.02 * t) + 0.05 * math.sin(1.3 * t)
    cy, sy = math.cos(yaw), math.sin(yaw)
    ax_b = cy * a_ned[0] + sy * a_ned[1]
    ay_b = -sy * a_ned[0] + cy * a_ned[1]
    pitch = -math.atan2(ax_b, 9.80665) + 0.02 * math.sin(2.1 * t)
    roll = math.atan2(ay_b, 9.80665) + 0.02 * math.sin(1.7 * t + 1.0)
    return roll, pitch, yaw


def gauss_markov(rng: np.random.Generator, n: int, dt: float, tau: float, sigma: float,
                 dim: int) -> np.ndarray:
    phi = math.exp(-dt / tau)
    q = sigma * math.sqrt(1 - phi * phi)
    out = np.empty((n, dim))
    x = rng.normal(0.0, sigma, dim)
    for k in range(n):
        out[k] = x
        x = phi * x + rng.normal(0.0, q, dim)
    return out


def cep50(err: np.ndarray) -> float:
    return float(np.median(np.linalg.norm(err, axis=1)))


def main() -> int:
    rng = np.random.default_rng(SEED)
    frame = LocalFrame(47.3977, 8.5456, GROUND_ALT_M)  # NED origin on the ground at home
    duration = WARMUP_S + N_FRAMES / CAM_HZ + 1.0
    n_imu = int(duration * IMU_HZ)
    dt = 1.0 / IMU_HZ
    t_imu = np.arange(n_imu) * dt
    p_true, v_true, a_true = truth(t_imu)
    att_true = np.array([true_attitude(float(t), a) for t, a in zip(t_imu, a_true, strict=True)])
    att_err = gauss_markov(rng, n_imu, dt, ATT_TAU_S, ATT_SIGMA_RAD, 3)
    att_rep = att_true + att_err
    gps_err = gauss_markov(rng, n_imu, dt, GPS_TAU_S, 1.0, 3) * np.array(
        [GPS_H_SIGMA_M, GPS_H_SIGMA_M, GPS_V_SIGMA_M])
    acc_bias = rng.uniform(-0.05, 0.05, 3)

    # 9-state filter: the tilt error x g (GM, sigma g * 0.5 deg, tau 3 s) folded into a
    # white-equivalent acceleration noise sqrt(2 sigma^2 tau) (see flight/fusion.py docstring)
    tilt_acc = 9.80665 * ATT_SIGMA_RAD
    params = FusionParams(
        accel_noise_density_mps2_rthz=math.sqrt(2 * tilt_acc**2 * ATT_TAU_S + ACC_DENSITY**2),
        estimate_accel_bias=False,
        gps_h_sigma_m=GPS_H_SIGMA_M, gps_v_sigma_m=GPS_V_SIGMA_M, gps_tau_s=GPS_TAU_S,
        gps_white_sigma_m=0.05, gps_vel_sigma_mps=GPS_VEL_SIGMA,
    )
    fus = PoseFusion(params, frame)
    buf = PoseBuffer(frame, PoseBufferParams(camera_latency_s=LATENCY_S, capacity=2000,
                                             att_sigma_rad=ATT_SIGMA_RAD))
    cam = CameraIntrinsics(900.0, 900.0, 639.5, 479.5, 1280, 960, (-0.08, 0.02, 0.0, 0.0, 0.0))
    mount = Mount(math.radians(0.3), math.radians(-0.2), math.radians(0.1), (0.05, 0.0, 0.08))
    t_exp_all = WARMUP_S + np.arange(N_FRAMES) / CAM_HZ + rng.uniform(0.0, 0.01, N_FRAMES)
    t_stamp_all = t_exp_all + LATENCY_S + rng.normal(0.0, JITTER_S, N_FRAMES)
    px_all = np.stack([rng.uniform(0, cam.width_px - 1, N_FRAMES),
                       rng.uniform(0, cam.height_px - 1, N_FRAMES)], 1)
    e_abs: list[np.ndarray] = []
    e_rel: list[np.ndarray] = []
    m_abs: list[float] = []
    m_rel: list[float] = []
    geo_ms: list[float] = []
    n_invalid = 0
    next_frame = 0

    def process_frame(i: int) -> None:
        nonlocal n_invalid
        t_exp = float(t_exp_all[i])
        px = (float(px_all[i, 0]), float(px_all[i, 1]))
        pt, _vt, at = truth(np.array([t_exp]))
        att_t = true_attitude(t_exp, at[0])
        lat_t, lon_t, alt_t = frame.to_geodetic(pt[0])
        true_pose = CameraPose(lat_t, lon_t, alt_t, *att_t, t_exp)
        tf, site_true_ned, _ = intersect_pixel_ned(cam, mount, true_pose, px, FlatGround(GROUND_ALT_M))
        site_true = frame.to_ned(*tf.to_geodetic(site_true_ned))
        pose = buf.pose_at_frame(float(t_stamp_all[i]))
        t_rf, agl_rf = rf_last if rf_last is not None else (pose.t_s, 30.0)
        agl = agl_rf - pose.vel_ned_mps[2] * (pose.t_s - t_rf)
        t0 = time.perf_counter()
        gp = geolocate_pixel(cam, mount, pose, px, AglGround(agl, math.hypot(RF_SIGMA_M, 0.02)),
                             pixel_sigma_px=0.5, time_sync_sigma_s=JITTER_S)
        geo_ms.append((time.perf_counter() - t0) * 1e3)
        if not gp.valid:
            n_invalid += 1
            return
        est = frame.to_ned(gp.lat_deg, gp.lon_deg, gp.alt_amsl_m)
        p_est = frame.to_ned(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m)
        ea = (est - site_true)[:2]
        er = ((est - p_est) - (site_true - pt[0]))[:2]
        e_abs.append(ea)
        e_rel.append(er)
        m_abs.append(mahalanobis2(ea, gp.cov_ne_m2))
        m_rel.append(mahalanobis2(er, gp.cov_ne_rel_m2))

    g = np.array([0.0, 0.0, 9.80665])
    gps_every = IMU_HZ // GPS_HZ
    rf_every = IMU_HZ // RF_HZ
    rf_last: tuple[float, float] | None = None
    step_ms: list[float] = []
    pos_err: list[np.ndarray] = []
    sig_pos: list[float] = []
    for k in range(n_imu):
        t = float(t_imu[k])
        r_nb_true = rot_body_to_ned(*att_true[k])
        f_body = r_nb_true.T @ (a_true[k] - g)
        f_meas = f_body + acc_bias + rng.normal(0.0, ACC_DENSITY * math.sqrt(IMU_HZ), 3)
        t0 = time.perf_counter()
        if k == 0:
            fus.update_gps_ned(t, p_true[0] + gps_err[0], v_true[0])
        else:
            fus.predict(t, f_meas, *att_rep[k])
        if k % gps_every == 0 and k > 0:
            z = p_true[k] + gps_err[k]
            zv = v_true[k] + rng.normal(0.0, GPS_VEL_SIGMA, 3)
            fus.update_gps_ned(t, z, zv)
            step_ms.append((time.perf_counter() - t0) * 1e3)
        if k % rf_every == 0:
            r, p, _ = att_rep[k]
            agl_true = frame.to_geodetic(p_true[k])[2] - GROUND_ALT_M  # ellipsoidal ground
            slant = agl_true / (math.cos(att_true[k, 0]) * math.cos(att_true[k, 1]))
            agl = (slant + rng.normal(0.0, RF_SIGMA_M)) * math.cos(r) * math.cos(p)
            fus.update_rangefinder(agl, GROUND_ALT_M, RF_SIGMA_M)
            rf_last = (t, agl)
        st = fus.state()
        buf.push_fused(st)
        buf.push_attitude(t, *att_rep[k])
        while next_frame < N_FRAMES and t_stamp_all[next_frame] <= t:
            process_frame(next_frame)  # the frame arrives now; the buffer holds poses up to t
            next_frame += 1
        if t > WARMUP_S:
            pos_err.append(np.asarray(st.pos_ned_m) - p_true[k])
            sig_pos.append(0.5 * (st.cov_pos_ned_m2[0, 0] + st.cov_pos_ned_m2[1, 1]))

    ea_arr, er_arr = np.array(e_abs), np.array(e_rel)
    pe = np.array(pos_err)
    cov95 = float(np.mean(np.array(m_abs) <= CHI2_2DOF_95))
    cov95_rel = float(np.mean(np.array(m_rel) <= CHI2_2DOF_95))
    step = np.array(step_ms)
    print(f"frames: {N_FRAMES} (invalid {n_invalid}), AGL ~30 m, camera 1280x960 f=900 px")
    print(f"{'quantity':40s} {'value':>10s}")
    print(f"{'raw GPS horizontal error RMS per axis (m)':40s} {np.sqrt(np.mean(gps_err[:, :2]**2)):10.3f}")
    print(f"{'fused horizontal error RMS per axis (m)':40s} {np.sqrt(np.mean(pe[:, :2]**2)):10.3f}")
    print(f"{'reported attitude error RMS (deg)':40s} {np.degrees(np.sqrt(np.mean(att_err**2))):10.3f}")
    sp = np.array(sig_pos)
    print(f"{'fused horizontal sigma reported, RMS (m)':40s} {np.sqrt(np.mean(sp)):10.3f}")
    print(f"{'fused vertical error RMS (m)':40s} {np.sqrt(np.mean(pe[:, 2]**2)):10.3f}")
    print(f"{'CEP50 absolute (m)':40s} {cep50(ea_arr):10.3f}")
    print(f"{'CEP95 absolute (m)':40s} {np.percentile(np.linalg.norm(ea_arr, axis=1), 95):10.3f}")
    print(f"{'coverage of 95 % ellipse, absolute':40s} {cov95:10.3f}")
    print(f"{'mean Mahalanobis^2 absolute (ideal 2)':40s} {np.mean(m_abs):10.3f}")
    print(f"{'CEP50 relative to autopilot frame (m)':40s} {cep50(er_arr):10.3f}")
    print(f"{'coverage of 95 % ellipse, relative':40s} {cov95_rel:10.3f}")
    print(f"{'mean Mahalanobis^2 relative (ideal 2)':40s} {np.mean(m_rel):10.3f}")
    print(f"{'fusion predict+GPS update p50 (ms)':40s} {np.median(step):10.4f}")
    print(f"{'fusion predict+GPS update p95 (ms)':40s} {np.percentile(step, 95):10.4f}")
    print(f"{'geolocate_pixel (UT, 21 pts) p50 (ms)':40s} {np.median(geo_ms):10.3f}")
    print(f"cep50_m={cep50(ea_arr):.3f} coverage95={cov95:.3f} cep50_rel_m={cep50(er_arr):.3f} "
          f"coverage95_rel={cov95_rel:.3f} fusion_ms_p50={np.median(step):.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
