"""Geolocation accuracy and calibration benchmark (issue 5), driven by the sitl simulator.

Truth: a :class:`sitl.sim.Simulator` PX4 quadcopter (its own physics and flight controller)
in wind (mean 3.6 m/s from the south-east plus Gauss-Markov gusts 1 m/s, 3 s) takes off to
30 m AGL and flies approaches: DO_REPOSITION legs to seeded random points within 120 m of
home at 30 m AGL, facing the way it flies, with a short hover at each point. The vehicle's
truth (position, velocity, attitude and the kinematic acceleration of every 100 Hz physics
step) feeds the sensor models of :mod:`sitl.sensors`; the full pipeline — PoseFusion (IMU
100 Hz, GPS 5 Hz, rangefinder 20 Hz) -> PoseBuffer (latency correction, slerp) ->
geolocate_pixel with AglGround — runs on 1,000 frames with one random pixel each, and each
result is compared with the true ray from the true pose (``Simulator.truth_at`` at the true
exposure time) intersected with the true ground (the sim's flat ground at home altitude).
Frames are taken every 2 s over a ~34 min flight: the errors are correlated over seconds
(GPS 1 s, attitude 3 s, fused position ~10 s), so spacing the 1,000 samples out makes the
coverage figure a statistic of the error model rather than of one short realisation.

Frames: the simulator's local NED (flat earth about home) is used as the bench's pymap3d NED
frame about the same home; the sim's ground (the plane d = 0) and the constant-height ground
of FlatGround/AglGround differ by the earth's curvature, < 2 mm within 150 m.

Noise (1-sigma, per axis; issue 5 plus what the issue leaves open): GPS position first-order
Gauss-Markov 1.5 m horizontal / 3 m vertical with 1 s correlation time; GPS velocity
0.1 m/s white; reported attitude error Gauss-Markov 0.5 deg with 3 s correlation (roll,
pitch, yaw); accelerometer = the sim's true acceleration as specific force at the true
attitude, white 0.005 m/s^2/sqrt(Hz) plus a constant bias up to 0.05 m/s^2; rangefinder
5 cm (the sigma given to the fusion and to AglGround adds the tilt-compensation error of the
reported attitude, h tan(tilt) 0.5 deg: up to 9 cm at the 19 deg tilts flown); camera latency 30 ms (corrected) with 3 ms timestamp jitter (not corrected, in
time_sync_sigma_s).

Two errors are reported:

* absolute: |estimated site - true site|. Needs the vehicle's own position, so it includes
  the fused position error.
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

# `python bench/NAME.py` puts bench/ first on sys.path, where bench/vision.py shadows the
# vision package: drop bench/ from the path and put the project root first
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_BENCH = os.path.join(_ROOT, "bench")
sys.path[:] = [_ROOT] + [p for p in sys.path if os.path.abspath(p or ".") not in (_ROOT, _BENCH)]

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import all as mavlink  # noqa: E402

from flight.camera import CameraIntrinsics, Mount  # noqa: E402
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
from sitl.harness import DirectLink  # noqa: E402
from sitl.sensors import NoisySensors, SensorNoiseParams  # noqa: E402
from sitl.sim import SimConfig, Simulator  # noqa: E402
from sitl.vehicle import WindParams  # noqa: E402

cv2.setNumThreads(1)

SEED = int(os.environ.get("BENCH_SEED", "5"))
IMU_HZ = 100  # = the simulator's physics rate: one IMU sample per physics step
GPS_HZ = 5
RF_HZ = 20
CAM_HZ = 0.5
N_FRAMES = 1000
WARMUP_S = 20.0  # at 30 m, approaching, before the first frame
AGL_M = 30.0
AREA_RADIUS_M = 120.0
WIND = WindParams(mean_ned_mps=(3.0, -2.0, 0.0), gust_std_mps=1.0, gust_tau_s=3.0)
NOISE = SensorNoiseParams(gps_h_sigma_m=1.5, gps_v_sigma_m=3.0, gps_tau_s=1.0,
                          gps_vel_sigma_mps=0.1, att_sigma_rad=math.radians(0.5), att_tau_s=3.0,
                          accel_density_mps2_rthz=0.005, accel_bias_max_mps2=0.05,
                          rangefinder_sigma_m=0.05, camera_latency_s=0.030,
                          camera_jitter_s=0.003)


def rangefinder_sigma_m(agl_m: float, roll_rad: float, pitch_rad: float) -> float:
    """1-sigma of a tilt-compensated rangefinder height: sensor noise plus the compensation
    error of the reported attitude, h = s cos(r) cos(p) -> dh = -h (tan r dr + tan p dp)."""
    tilt = agl_m * NOISE.att_sigma_rad * math.hypot(math.tan(roll_rad), math.tan(pitch_rad))
    return math.hypot(NOISE.rangefinder_sigma_m, tilt)


def cep50(err: np.ndarray) -> float:
    return float(np.median(np.linalg.norm(err, axis=1)))


class Approaches:
    """Flies the simulated PX4 copter: arm, take off to AGL_M, then DO_REPOSITION legs to
    seeded random points within AREA_RADIUS_M of home, yaw along the leg, hovering 0-3 s at
    each point."""

    def __init__(self, sim: Simulator, rng: np.random.Generator) -> None:
        self.sim, self.rng = sim, rng
        self.link = DirectLink(sim, sysid=245, compid=191, keep=False, parse=False)
        self.target: tuple[float, float] | None = None
        self.dwell_until: float | None = None
        self.legs = 0
        self.path_m = 0.0

    def start(self) -> None:
        m = mavlink
        self.link.command_long(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.link.command_long(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                               self.sim.frame.alt0 + AGL_M)

    @property
    def at_altitude(self) -> bool:
        tr = self.sim.truth
        return tr.mode_name == "AUTO.LOITER" and tr.height_agl_m > AGL_M - 1.0

    def tick(self) -> None:
        sim = self.sim
        tr = sim.truth
        if self.target is None:
            if self.at_altitude:
                self._next()
            return
        dn, de = self.target[0] - tr.pos_ned_m[0], self.target[1] - tr.pos_ned_m[1]
        if self.dwell_until is None:
            if math.hypot(dn, de) < 1.0 and math.hypot(*tr.vel_ned_mps[:2]) < 0.3:
                self.dwell_until = sim.t_s + float(self.rng.uniform(0.0, 3.0))
        elif sim.t_s >= self.dwell_until:
            self._next()

    def _next(self) -> None:
        sim = self.sim
        p = sim.truth.pos_ned_m
        while True:
            r = AREA_RADIUS_M * math.sqrt(float(self.rng.uniform(0.0, 1.0)))
            a = float(self.rng.uniform(0.0, 2.0 * math.pi))
            n, e = r * math.cos(a), r * math.sin(a)
            if math.hypot(n - p[0], e - p[1]) > 30.0:
                break
        yaw = math.atan2(e - p[1], n - p[0])
        lat, lon, _ = sim.frame.to_geodetic(n, e, 0.0)
        self.link.command_int(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_INT, -1, 1,
                              0, yaw, int(round(lat * 1e7)), int(round(lon * 1e7)),
                              sim.frame.alt0 + AGL_M)
        self.path_m += math.hypot(n - p[0], e - p[1])
        self.target = (n, e)
        self.dwell_until = None
        self.legs += 1


def main() -> int:
    rng = np.random.default_rng(SEED)
    sim = Simulator(SimConfig(autopilot="px4", seed=SEED, wind=WIND, px4_default_streams=False,
                              ekf_ready_s=1.0))
    home = sim.config.home
    frame = LocalFrame(*home)  # NED origin on the ground at home; the sim's NED axes
    ground_alt_m = home[2]
    sens = NoisySensors(NOISE, rng)
    pilot = Approaches(sim, np.random.default_rng(SEED + 1))
    dt = 1.0 / IMU_HZ
    if abs(dt * sim.config.physics_hz - 1.0) > 1e-9:
        raise SystemExit("IMU_HZ must equal the simulator's physics_hz")

    # 9-state filter: the tilt error x g (GM, sigma g * 0.5 deg, tau 3 s) folded into a
    # white-equivalent acceleration noise sqrt(2 sigma^2 tau) (see flight/fusion.py docstring)
    tilt_acc = 9.80665 * NOISE.att_sigma_rad
    params = FusionParams(
        accel_noise_density_mps2_rthz=math.sqrt(2 * tilt_acc**2 * NOISE.att_tau_s
                                                + NOISE.accel_density_mps2_rthz**2),
        estimate_accel_bias=False,
        gps_h_sigma_m=NOISE.gps_h_sigma_m, gps_v_sigma_m=NOISE.gps_v_sigma_m,
        gps_tau_s=NOISE.gps_tau_s, gps_white_sigma_m=0.05,
        gps_vel_sigma_mps=NOISE.gps_vel_sigma_mps,
    )
    fus = PoseFusion(params, frame)
    buf = PoseBuffer(frame, PoseBufferParams(camera_latency_s=NOISE.camera_latency_s,
                                             capacity=2000, att_sigma_rad=NOISE.att_sigma_rad))
    cam = CameraIntrinsics(900.0, 900.0, 639.5, 479.5, 1280, 960, (-0.08, 0.02, 0.0, 0.0, 0.0))
    mount = Mount(math.radians(0.3), math.radians(-0.2), math.radians(0.1), (0.05, 0.0, 0.08))
    px_all = np.stack([rng.uniform(0, cam.width_px - 1, N_FRAMES),
                       rng.uniform(0, cam.height_px - 1, N_FRAMES)], 1)
    t_exp_all = np.full(N_FRAMES, math.inf)  # set once the approaches start
    t_stamp_all = np.full(N_FRAMES, math.inf)
    e_abs: list[np.ndarray] = []
    e_rel: list[np.ndarray] = []
    m_abs: list[float] = []
    m_rel: list[float] = []
    geo_ms: list[float] = []
    agl_true_frames: list[float] = []
    n_invalid = 0
    rf_last: tuple[float, float, float] | None = None  # t_s, AGL m, its sigma m

    def process_frame(i: int) -> None:
        nonlocal n_invalid
        t_exp = float(t_exp_all[i])
        px = (float(px_all[i, 0]), float(px_all[i, 1]))
        tr = sim.truth_at(t_exp)  # the true pose at the true exposure time
        p_true = np.asarray(tr.pos_ned_m)
        lat_t, lon_t, alt_t = frame.to_geodetic(p_true)
        true_pose = CameraPose(lat_t, lon_t, alt_t, tr.roll_rad, tr.pitch_rad, tr.yaw_rad, t_exp)
        tf, site_true_ned, _ = intersect_pixel_ned(cam, mount, true_pose, px,
                                                   FlatGround(ground_alt_m))
        site_true = frame.to_ned(*tf.to_geodetic(site_true_ned))
        agl_true_frames.append(tr.height_agl_m)
        pose = buf.pose_at_frame(float(t_stamp_all[i]))
        t_rf, agl_rf, sig_rf = rf_last if rf_last is not None else (pose.t_s, AGL_M, 1.0)
        agl = agl_rf - pose.vel_ned_mps[2] * (pose.t_s - t_rf)  # last sample, extrapolated
        t0 = time.perf_counter()
        gp = geolocate_pixel(cam, mount, pose, px, AglGround(agl, math.hypot(sig_rf, 0.02)),
                             pixel_sigma_px=0.5, time_sync_sigma_s=NOISE.camera_jitter_s)
        geo_ms.append((time.perf_counter() - t0) * 1e3)
        if not gp.valid:
            n_invalid += 1
            return
        est = frame.to_ned(gp.lat_deg, gp.lon_deg, gp.alt_amsl_m)
        p_est = frame.to_ned(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m)
        ea = (est - site_true)[:2]
        er = ((est - p_est) - (site_true - p_true))[:2]
        e_abs.append(ea)
        e_rel.append(er)
        m_abs.append(mahalanobis2(ea, gp.cov_ne_m2))
        m_rel.append(mahalanobis2(er, gp.cov_ne_rel_m2))

    gps_every = IMU_HZ // GPS_HZ
    rf_every = IMU_HZ // RF_HZ
    step_ms: list[float] = []
    pos_err: list[np.ndarray] = []
    gps_err: list[np.ndarray] = []
    att_err: list[np.ndarray] = []
    sig_pos: list[float] = []
    speeds: list[float] = []
    tilts: list[float] = []
    t_first: float | None = None
    next_frame = 0
    wall0 = time.perf_counter()
    k = 0
    max_steps = int((120.0 + WARMUP_S + N_FRAMES / CAM_HZ + 5.0) * IMU_HZ)
    while next_frame < N_FRAMES:
        if k >= max_steps:
            raise SystemExit(f"the flight did not produce {N_FRAMES} frames in "
                             f"{max_steps * dt:.0f} s of sim time (mode {sim.truth.mode_name})")
        sim.step(dt)
        sim.pop_outgoing()
        k += 1
        if k == int(1.5 * IMU_HZ):  # the estimator is ready (SimConfig.ekf_ready_s 1 s)
            pilot.start()
        pilot.tick()
        t = sim.t_s
        tr = sim.truth
        acc = sim.copter.s.acc_ned_mps2 if sim.copter is not None else (0.0, 0.0, 0.0)
        p_true = np.asarray(tr.pos_ned_m)
        v_true = np.asarray(tr.vel_ned_mps)
        sens.step(dt)
        att_rep = sens.attitude(tr.roll_rad, tr.pitch_rad, tr.yaw_rad)
        f_meas = sens.accel(acc, tr.roll_rad, tr.pitch_rad, tr.yaw_rad)
        t0 = time.perf_counter()
        if not fus.initialised:
            fus.update_gps_ned(t, *sens.gps(p_true, v_true))
        else:
            fus.predict(t, f_meas, *att_rep)
        if k % gps_every == 0:
            z, zv = sens.gps(p_true, v_true)
            fus.update_gps_ned(t, z, zv)
            step_ms.append((time.perf_counter() - t0) * 1e3)
            if t_first is not None:
                gps_err.append((z - p_true)[:2])
        if k % rf_every == 0 and tr.height_agl_m > 0.5:
            agl = sens.rangefinder_agl(tr.height_agl_m, tr.roll_rad, tr.pitch_rad,
                                       att_rep[0], att_rep[1])
            sig = rangefinder_sigma_m(agl, att_rep[0], att_rep[1])
            fus.update_rangefinder(agl, ground_alt_m, sig)
            rf_last = (t, agl, sig)
        st = fus.state()
        buf.push_fused(st)
        buf.push_attitude(t, *att_rep)
        if t_first is None and pilot.target is not None:
            t_first = t + WARMUP_S  # frames from WARMUP_S into the approaches
            t_exp_all[:] = t_first + np.arange(N_FRAMES) / CAM_HZ + rng.uniform(0.0, 0.01,
                                                                                N_FRAMES)
            t_stamp_all[:] = [sens.frame_stamp(float(x)) for x in t_exp_all]
        while next_frame < N_FRAMES and t_stamp_all[next_frame] <= t:
            process_frame(next_frame)  # the frame arrives now; the buffer holds poses up to t
            next_frame += 1
        if t_first is not None and t > t_first:
            pos_err.append(np.asarray(st.pos_ned_m) - p_true)
            sig_pos.append(0.5 * (st.cov_pos_ned_m2[0, 0] + st.cov_pos_ned_m2[1, 1]))
            att_err.append(np.asarray(att_rep) - (tr.roll_rad, tr.pitch_rad, tr.yaw_rad))
            speeds.append(math.hypot(v_true[0], v_true[1]))
            tilts.append(math.hypot(tr.roll_rad, tr.pitch_rad))
    wall = time.perf_counter() - wall0

    ea_arr, er_arr = np.array(e_abs), np.array(e_rel)
    pe = np.array(pos_err)
    ae = np.array(att_err)
    ae[:, 2] = (ae[:, 2] + math.pi) % (2 * math.pi) - math.pi
    ge = np.array(gps_err)
    cov95 = float(np.mean(np.array(m_abs) <= CHI2_2DOF_95))
    cov95_rel = float(np.mean(np.array(m_rel) <= CHI2_2DOF_95))
    step = np.array(step_ms)
    sp = np.array(sig_pos)
    spd = np.array(speeds)
    agl_f = np.array(agl_true_frames)
    w = WIND.mean_ned_mps
    print(f"sitl PX4 copter, {pilot.legs} approach legs ({pilot.path_m / 1000:.1f} km) in "
          f"{t:.0f} s sim time ({wall:.0f} s wall), wind {math.hypot(w[0], w[1]):.1f} m/s "
          f"+ gusts {WIND.gust_std_mps:g} m/s")
    print(f"frames: {N_FRAMES} (invalid {n_invalid}), true AGL {agl_f.min():.1f}-{agl_f.max():.1f}"
          f" m, camera 1280x960 f=900 px")
    print(f"{'quantity':40s} {'value':>10s}")
    print(f"{'ground speed mean / max (m/s)':40s} {spd.mean():5.2f}/{spd.max():4.1f}")
    print(f"{'tilt RMS / max (deg)':40s} {np.degrees(np.sqrt(np.mean(np.square(tilts)))):5.2f}/"
          f"{np.degrees(max(tilts)):4.1f}")
    print(f"{'raw GPS horizontal error RMS per axis (m)':40s} {np.sqrt(np.mean(ge**2)):10.3f}")
    print(f"{'fused horizontal error RMS per axis (m)':40s} {np.sqrt(np.mean(pe[:, :2]**2)):10.3f}")
    print(f"{'reported attitude error RMS (deg)':40s} {np.degrees(np.sqrt(np.mean(ae**2))):10.3f}")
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
