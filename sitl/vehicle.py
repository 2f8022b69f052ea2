"""Vehicle physics for the simulator: multicopter and fixed-wing glider (the battery and the
wind they fly with: :mod:`sitl.environment`, re-exported here).

Pure, deterministic stepping on plain floats (no I/O, no clocks): every model is advanced
with ``step(dt_s, ...)`` and a seeded :class:`random.Random` drives the gusts. Frames: local
NED metres from home (``pos_ned_m``), velocities NED m/s, Euler angles ZYX (roll, pitch, yaw)
in radians as in :mod:`flight.camera`.

The multicopter carries its own inner flight controller (position -> velocity with a
square-root controller, velocity -> acceleration with limits, acceleration -> thrust vector
and tilt), because both firmware flavours fly the same airframe; the flavours only choose the
set-points and the limits (ArduPilot WPNAV_*, PX4 MPC_*).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from flight.validation import check_range
from sitl.environment import Battery, BatteryParams, Wind, WindParams, _clamp

G_MPS2 = 9.80665


def advance_along_path(body: Any, wind_ned_mps: Any, dt_s: float) -> bool:
    """One point-mass step of a fixed-wing ``body`` (``airspeed_mps``, ``heading_rad``,
    ``gamma_rad``, ``pos_ned_m``, ``vel_ned_mps``, ``ground_d_m``): fly the path at its airspeed
    plus the wind for ``dt_s``; at ground contact clamp the height, count the impact
    (``impacts``, ``last_impact_mps``) and set ``on_ground``. Returns True at contact."""
    va = body.airspeed_mps
    ch = math.cos(body.gamma_rad)
    vn = va * ch * math.cos(body.heading_rad) + wind_ned_mps[0]
    ve = va * ch * math.sin(body.heading_rad) + wind_ned_mps[1]
    vd = -va * math.sin(body.gamma_rad) + wind_ned_mps[2]
    body.vel_ned_mps = [vn, ve, vd]
    body.pos_ned_m[0] += vn * dt_s
    body.pos_ned_m[1] += ve * dt_s
    body.pos_ned_m[2] += vd * dt_s
    if body.pos_ned_m[2] < body.ground_d_m:
        return False
    body.last_impact_mps = max(0.0, vd)
    body.impacts += 1
    body.pos_ned_m[2] = body.ground_d_m
    body.on_ground = True
    return True


# --------------------------------------------------------------------------- multicopter


@dataclass(frozen=True, slots=True)
class CopterParams:
    """Quadcopter ('+' frame, motors 1 right, 2 left, 3 front, 4 back as ArduPilot).

    hover_throttle: throttle fraction to hover with all motors healthy, [0.1, 0.9].
    max_tilt_rad: [0.1, 1.2]. max_accel_h_mps2: horizontal acceleration limit, [0.5, 20].
    max_accel_v_mps2: vertical acceleration limit, [0.5, 20].
    drag_per_s: linear air drag coefficient (accel = -k * v_air), horizontal, 1/s [0, 2].
    drag_v_per_s: the same, vertical, 1/s [0, 2] (fitted: the free sink after a motor
      failure in thrust_loss.tlog levels off at ≈ 5.4 m/s with τ ≈ 2 s).
    thrust_expo: thrust ~ command^expo for a scaled motor command, [1, 3].
    yaw_rate_max_rad_s: [0.1, 10]. pos_gain_per_s: position-loop gain, [0.1, 5].
    vel_gain_per_s: velocity-loop gain, [0.2, 10].
    """

    hover_throttle: float = 0.36
    max_tilt_rad: float = math.radians(35.0)
    max_accel_h_mps2: float = 5.0
    max_accel_v_mps2: float = 5.0
    drag_per_s: float = 0.25
    drag_v_per_s: float = 0.45
    thrust_expo: float = 2.0
    yaw_rate_max_rad_s: float = math.radians(90.0)
    pos_gain_per_s: float = 1.0
    vel_gain_per_s: float = 2.0

    def __post_init__(self) -> None:
        check_range("CopterParams.hover_throttle", self.hover_throttle, 0.1, 0.9)
        check_range("CopterParams.max_tilt_rad", self.max_tilt_rad, 0.1, 1.2)
        check_range("CopterParams.max_accel_h_mps2", self.max_accel_h_mps2, 0.5, 20.0)
        check_range("CopterParams.max_accel_v_mps2", self.max_accel_v_mps2, 0.5, 20.0)
        check_range("CopterParams.drag_per_s", self.drag_per_s, 0.0, 2.0)
        check_range("CopterParams.drag_v_per_s", self.drag_v_per_s, 0.0, 2.0)
        check_range("CopterParams.thrust_expo", self.thrust_expo, 1.0, 3.0)
        check_range("CopterParams.yaw_rate_max_rad_s", self.yaw_rate_max_rad_s, 0.1, 10.0)
        check_range("CopterParams.pos_gain_per_s", self.pos_gain_per_s, 0.1, 5.0)
        check_range("CopterParams.vel_gain_per_s", self.vel_gain_per_s, 0.2, 10.0)


@dataclass(slots=True)
class CopterSetpoint:
    """What the autopilot asks of the airframe this step.

    kind: "idle" (motors stopped / disarmed), "pos" (fly to ``pos_ned_m`` within the speed
    limits), "vel" (hold ``vel_ned_mps``), "land" (hold horizontal ``pos_ned_m`` or, if None,
    brake; descend at ``descent_mps``).
    """

    kind: str = "idle"
    pos_ned_m: tuple[float, float, float] | None = None
    vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_speed_h_mps: float = 10.0
    max_climb_mps: float = 2.5
    max_descent_mps: float = 1.5
    accel_h_mps2: float = 2.5
    descent_mps: float = 0.5
    yaw_rad: float | None = None
    accel_v_mps2: float = 2.5  # vertical approach deceleration toward a target altitude


@dataclass(slots=True)
class CopterState:
    pos_ned_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel_ned_mps: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc_ned_mps2: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    on_ground: bool = True
    throttle: float = 0.0  # collective 0..1
    motor_out: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    att_error_rad: float = 0.0  # attitude-control error (disturbance after motor failure)
    target_tilt_rad: float = 0.0
    last_impact_mps: float = 0.0
    impacts: int = 0


class Multicopter:
    """Quadcopter with motor failures, tilt/acceleration/climb limits, wind and ground."""

    def __init__(self, params: CopterParams, yaw0_rad: float = 0.0) -> None:
        self.p = params
        self.s = CopterState(yaw_rad=yaw0_rad)
        self.motor_mul = [1.0, 1.0, 1.0, 1.0]
        self._fail_t_s = 0.0
        self._fail_severity = 0.0
        self._t_s = 0.0
        self.thrust_boost = False  # set by the firmware (ArduCopter after its thrust-loss text)
        self.ground_d_m = 0.0  # ground height as NED down coordinate under the vehicle

    # --- motors ---------------------------------------------------------------------------

    def set_motor_mul(self, index0: int, mul: float) -> None:
        """Scale motor ``index0`` (0-based) command by ``mul`` in [0, 1] (1 = healthy)."""
        if not 0 <= index0 < 4:
            raise ValueError(f"motor index {index0 + 1} out of range [1, 4]")
        check_range("motor mul", mul, 0.0, 1.0)
        self.motor_mul[index0] = mul
        self._fail_t_s = self._t_s
        self._fail_severity = self._imbalance()

    def _capacity(self) -> list[float]:
        e = self.p.thrust_expo
        return [m**e for m in self.motor_mul]

    def _imbalance(self) -> float:
        c = self._capacity()
        pa, pb = 2.0 * min(c[0], c[1]), 2.0 * min(c[2], c[3])
        pair_err = max(abs(c[0] - c[1]), abs(c[2] - c[3]))
        return _clamp(max(pair_err, abs(pa - pb) / 2.0), 0.0, 1.0)

    def thrust_capacity(self) -> float:
        """Usable collective thrust as a fraction of the healthy maximum, with roll/pitch
        balance held (each opposing pair limited by its weaker motor) and a little yaw
        authority sacrificed (unbalanced pairs leak thrust into a yaw spin)."""
        c = self._capacity()
        pa, pb = 2.0 * min(c[0], c[1]), 2.0 * min(c[2], c[3])
        cap = (2.0 * min(pa, pb) + 0.05 * abs(pa - pb)) / 4.0
        if self.thrust_boost:
            cap = min(1.0, cap * self.BOOST_GAIN)
        return cap

    # Motor-failure disturbance, fitted to thrust_loss.tlog (ArduCopter SITL '+' quad, motor 2
    # at 50 %, holding a point in GUIDED): the body stays tilted toward the weak motor (8–29°,
    # swinging) while the torque imbalance spins it at ≈ -50°/s, so the push turns with the
    # heading and the vehicle loops away: 11.7 m off at most, 9.6 m at touchdown 7 s later.
    # Tilt = DIST_TILT_RAD x severity x (1 + DIST_SWING cos(2π (age - DIST_PEAK_S) / period));
    # the four constants are a grid fit of the simulated path to the recorded one (path RMS +
    # touchdown miss = 6.1 m, touchdown 7.8 m off, 14.5 m at most: the simulated loop is
    # wider than the real one; tests/test_sitl_signatures.py::test_thrust_loss_trajectory).
    DIST_TILT_RAD = math.radians(34.0)  # x imbalance severity (0.75 for one motor at 50 %)
    DIST_SWING = 0.5  # relative swing of the tilt
    DIST_PERIOD_S = 5.0
    DIST_PEAK_S = 1.2  # first peak of the swing after the failure
    SPIN_RAD_S = 1.15  # yaw rate per unit of pair-capacity difference
    # ArduCopter's motor thrust boost (on at "Potential Thrust Loss": yaw given up for lift):
    # the sink in thrust_loss.tlog levels off at ≈ 5.3 m/s after the text
    BOOST_GAIN = 1.16

    def _weak_dir_body(self) -> tuple[float, float]:
        """Unit (forward, right) direction toward the weak side: '+' frame motors 1 right,
        2 left, 3 front, 4 back, weighted by each one's lost capacity."""
        c = self._capacity()
        fwd = (1.0 - c[2]) - (1.0 - c[3])
        right = (1.0 - c[0]) - (1.0 - c[1])
        n = math.hypot(fwd, right)
        return (0.0, 0.0) if n < 1e-9 else (fwd / n, right / n)

    def _disturbed(self, tn: float, te: float, tu: float) -> tuple[float, float, float]:
        """The specific-force vector (north, east, up) tilted toward the weak motor by the
        disturbance angle, magnitude kept."""
        age = self._t_s - self._fail_t_s
        th = self.DIST_TILT_RAD * self._fail_severity * (1.0 - math.exp(-age / 0.2)) * (
            1.0 + self.DIST_SWING * math.cos(2.0 * math.pi * (age - self.DIST_PEAK_S)
                                              / self.DIST_PERIOD_S))
        bf, br = self._weak_dir_body()
        if th <= 0.0 or (bf == 0.0 and br == 0.0) or tu <= 1e-6:
            return tn, te, tu
        cy, sy = math.cos(self.s.yaw_rad), math.sin(self.s.yaw_rad)
        push = tu * math.tan(th)
        mag = math.sqrt(tn * tn + te * te + tu * tu)
        n2, e2 = tn + push * (bf * cy - br * sy), te + push * (bf * sy + br * cy)
        k = mag / math.sqrt(n2 * n2 + e2 * e2 + tu * tu)
        return n2 * k, e2 * k, tu * k

    # --- stepping -------------------------------------------------------------------------

    def step(self, dt_s: float, sp: CopterSetpoint, wind_ned_mps: tuple[float, float, float],
             wind_mean_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
             sat_min_tilt_rad: float = 0.0) -> None:
        """Advance ``dt_s``. ``sat_min_tilt_rad``: tilt the flight controller still allows
        for horizontal control while its vertical thrust demand is saturated (after a motor
        failure): ArduCopter's AC_ATTITUDE_CONTROL_ANGLE_LIMIT_MIN = 10°, PX4's
        MPC_THR_XY_MARG = 0.3 of full thrust ≈ asin(0.3) = 17.5°; 0 = vertical only."""
        p, s = self.p, self.s
        self._t_s += dt_s
        pos, vel = s.pos_ned_m, s.vel_ned_mps
        twr = 1.0 / p.hover_throttle
        cap = self.thrust_capacity()

        if sp.kind == "idle":
            thrust_n = thrust_e = 0.0
            thrust_up = 0.0
            s.throttle = 0.0
            s.target_tilt_rad = 0.0
        else:
            # velocity set-point
            if sp.kind == "vel":
                vsp = list(sp.vel_ned_mps)
            else:
                vsp = [0.0, 0.0, 0.0]
                if sp.pos_ned_m is not None:
                    dn = sp.pos_ned_m[0] - pos[0]
                    de = sp.pos_ned_m[1] - pos[1]
                    dist = math.hypot(dn, de)
                    if dist > 1e-6:
                        # square-root controller: linear near the target, sqrt(2 a d) far
                        kp = p.pos_gain_per_s
                        a = 0.8 * sp.accel_h_mps2  # braking margin: the loop lags
                        lin = a / (kp * kp)
                        if dist < 2 * lin:
                            sp_speed = kp * dist
                        else:
                            sp_speed = math.sqrt(2.0 * a * (dist - lin))
                        sp_speed = min(sp_speed, sp.max_speed_h_mps)
                        vsp[0] = sp_speed * dn / dist
                        vsp[1] = sp_speed * de / dist
                if sp.kind == "land":
                    vsp[2] = sp.descent_mps
                elif sp.pos_ned_m is not None:
                    dd = sp.pos_ned_m[2] - pos[2]
                    av = sp.accel_v_mps2
                    vz = 1.0 * dd
                    if abs(dd) > 2.0 * av:
                        vz = math.copysign(math.sqrt(2.0 * av * (abs(dd) - av)), dd)
                    vsp[2] = vz
            vsp[2] = _clamp(vsp[2], -sp.max_climb_mps, sp.max_descent_mps)
            # acceleration set-point (with drag feed-forward on the mean wind)
            kv = p.vel_gain_per_s
            an = _clamp(kv * (vsp[0] - vel[0]), -1e3, 1e3)
            ae = _clamp(kv * (vsp[1] - vel[1]), -1e3, 1e3)
            ah = math.hypot(an, ae)
            ad = _clamp(kv * (vsp[2] - vel[2]), -p.max_accel_v_mps2, p.max_accel_v_mps2)
            fup = G_MPS2 - ad - p.drag_v_per_s * (vel[2] - wind_mean_ned_mps[2])  # force up
            fup = max(fup, 0.0)
            amax = min(p.max_accel_h_mps2, sp.accel_h_mps2)
            if fup > twr * G_MPS2 * cap and sat_min_tilt_rad > 0.0:
                # vertically saturated: the velocity loop's demand is bounded by the tilt the
                # firmware keeps for it, not by the path's acceleration limit (that shapes the
                # trajectory; PX4's MPC_ACC_HOR 1.6 m/s² would otherwise cap the pull below
                # its own MPC_THR_XY_MARG)
                amax = max(amax, G_MPS2 * math.tan(sat_min_tilt_rad))
            if ah > amax:
                an, ae = an * amax / ah, ae * amax / ah
            k = p.drag_per_s
            fn = an + k * (vel[0] - wind_mean_ned_mps[0])
            fe = ae + k * (vel[1] - wind_mean_ned_mps[1])
            # tilt limit
            fh = math.hypot(fn, fe)
            max_h = fup * math.tan(p.max_tilt_rad)
            if fh > max_h and fh > 1e-9:
                fn, fe = fn * max_h / fh, fe * max_h / fh
                fh = max_h
            # thrust limit: vertical first, but a horizontal share is kept for steering when
            # the vertical demand saturates (the firmware's ``sat_min_tilt_rad``)
            tmax = twr * G_MPS2 * cap
            h_keep = min(fh, tmax * math.sin(sat_min_tilt_rad))
            thrust_up = min(fup, math.sqrt(max(tmax * tmax - h_keep * h_keep, 0.0)))
            hmax = math.sqrt(max(tmax * tmax - thrust_up * thrust_up, 0.0))
            if fh > hmax and fh > 1e-9:
                fn, fe = fn * hmax / fh, fe * hmax / fh
            # the tilt the controller gets (ArduCopter's thrust-loss check reads this target)
            s.target_tilt_rad = math.atan2(math.hypot(fn, fe), max(thrust_up, 1e-6))
            thrust_n, thrust_e = fn, fe
            total = math.sqrt(thrust_up * thrust_up + thrust_n * thrust_n + thrust_e * thrust_e)
            s.throttle = _clamp(total / (twr * G_MPS2 * max(cap, 1e-6)), 0.0, 1.0)
            if self._fail_severity > 0.0 and not s.on_ground:
                thrust_n, thrust_e, thrust_up = self._disturbed(thrust_n, thrust_e, thrust_up)
            # grounded and not enough lift: stays put
        # dynamics
        wn, we, wd = wind_ned_mps
        k = p.drag_per_s
        acc = [
            thrust_n - k * (vel[0] - wn),
            thrust_e - k * (vel[1] - we),
            G_MPS2 - thrust_up - p.drag_v_per_s * (vel[2] - wd),
        ]
        if s.on_ground:
            if acc[2] >= 0.0:
                acc = [0.0, 0.0, 0.0]
                vel[0] = vel[1] = vel[2] = 0.0
            else:
                s.on_ground = False
        for i in range(3):
            vel[i] += acc[i] * dt_s
            pos[i] += vel[i] * dt_s
        s.acc_ned_mps2 = acc
        if not s.on_ground and pos[2] >= self.ground_d_m:
            s.last_impact_mps = max(0.0, vel[2])
            s.impacts += 1
            pos[2] = self.ground_d_m
            vel[0] = vel[1] = vel[2] = 0.0
            s.on_ground = True
        # attitude from the thrust vector (the motor-failure disturbance included)
        cy, sy = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        fwd = thrust_n * cy + thrust_e * sy
        right = -thrust_n * sy + thrust_e * cy
        up = max(thrust_up, 1e-3)
        s.pitch_rad = -math.atan2(fwd, up)
        s.roll_rad = math.atan2(right, math.hypot(up, fwd))
        if self._fail_severity > 0.0 and sp.kind != "idle" and not s.on_ground:
            # attitude-controller error, fitted to the thrust-loss text timing of
            # thrust_loss.tlog (ArduCopter's check waits for it to fall below 30°)
            age = self._t_s - self._fail_t_s
            env = math.radians(64.0) * self._fail_severity * (1.0 - math.exp(-age / 0.15))
            s.att_error_rad = env * math.exp(-age / 4.0)
        else:
            s.att_error_rad = 0.0
        # yaw
        yaw_rate = 0.0
        if sp.kind != "idle" and not s.on_ground:
            if sp.yaw_rad is not None:
                err = (sp.yaw_rad - s.yaw_rad + math.pi) % (2 * math.pi) - math.pi
                yaw_rate = _clamp(2.0 * err, -p.yaw_rate_max_rad_s, p.yaw_rate_max_rad_s)
            c = self._capacity()
            spin = (min(c[0], c[1]) - min(c[2], c[3])) * self.SPIN_RAD_S
            yaw_rate += spin
        s.yaw_rate_rad_s = yaw_rate
        s.yaw_rad = (s.yaw_rad + yaw_rate * dt_s) % (2 * math.pi)
        # motor outputs (fraction 0..1, what a firmware would command)
        if sp.kind == "idle":
            s.motor_out = [0.0, 0.0, 0.0, 0.0]
        else:
            base = s.throttle if cap >= 1.0 else min(1.0, s.throttle * cap)
            outs = [base] * 4
            for i, m in enumerate(self.motor_mul):
                if m < 0.999:
                    outs[i] = 1.0  # the controller asks the weak motor for everything
                    j = {0: 1, 1: 0, 2: 3, 3: 2}[i]
                    outs[j] = min(outs[j], max(0.0, base * (0.5 + 0.5 * m)))
            if cap < 0.999 and s.throttle >= 0.99:
                outs = [min(1.0, o if o < 1.0 else 1.0) for o in outs]
            s.motor_out = outs


# --------------------------------------------------------------------------- glider / plane


@dataclass(frozen=True, slots=True)
class PlaneParams:
    """Fixed-wing point-mass model.

    cruise_airspeed_mps: [8, 60]. stall_airspeed_mps: [4, cruise]. best_glide_ld: glide ratio
    L/D at best-glide speed, [3, 40]. best_glide_airspeed_mps: [stall, cruise].
    max_bank_rad: [0.1, 1.2]. max_thrust_accel_mps2: [1, 20].
    min_airspeed_mps: the autopilot's minimum airspeed (ArduPlane AIRSPEED_MIN): without
    enough thrust it holds height until the airspeed has decayed to this, [stall, cruise].
    """

    cruise_airspeed_mps: float = 22.0
    stall_airspeed_mps: float = 9.0
    best_glide_ld: float = 8.0
    best_glide_airspeed_mps: float = 12.0
    max_bank_rad: float = math.radians(45.0)
    max_thrust_accel_mps2: float = 6.0
    min_airspeed_mps: float = 9.5

    def __post_init__(self) -> None:
        check_range("PlaneParams.cruise_airspeed_mps", self.cruise_airspeed_mps, 8.0, 60.0)
        check_range("PlaneParams.stall_airspeed_mps", self.stall_airspeed_mps, 4.0,
               self.cruise_airspeed_mps)
        check_range("PlaneParams.best_glide_ld", self.best_glide_ld, 3.0, 40.0)
        check_range("PlaneParams.best_glide_airspeed_mps", self.best_glide_airspeed_mps,
               self.stall_airspeed_mps, self.cruise_airspeed_mps)
        check_range("PlaneParams.max_bank_rad", self.max_bank_rad, 0.1, 1.2)
        check_range("PlaneParams.max_thrust_accel_mps2", self.max_thrust_accel_mps2, 1.0, 20.0)
        check_range("PlaneParams.min_airspeed_mps", self.min_airspeed_mps, self.stall_airspeed_mps,
               self.cruise_airspeed_mps)


@dataclass(slots=True)
class PlaneSetpoint:
    """Track ``target_ne_m`` (loiter around it at ``loiter_radius_m``) at ``alt_d_m``."""

    kind: str = "idle"  # "idle" | "fly"
    target_ne_m: tuple[float, float] = (0.0, 0.0)
    alt_d_m: float = -100.0
    loiter_radius_m: float = 80.0
    airspeed_mps: float = 22.0


class Glider:
    """Fixed wing with throttle (engine may fail) flying bank-limited turns; with no thrust
    it glides at the L/D of its airspeed and the autopilot trades height for speed."""

    def __init__(self, params: PlaneParams, yaw0_rad: float = 0.0) -> None:
        self.p = params
        self.pos_ned_m = [0.0, 0.0, 0.0]
        self.airspeed_mps = 0.0
        self.heading_rad = yaw0_rad
        self.gamma_rad = 0.0  # flight-path angle (up positive) relative to the air
        self.bank_rad = 0.0
        self.throttle = 0.0
        self.engine_mul = 1.0
        self.on_ground = True
        self.vel_ned_mps = [0.0, 0.0, 0.0]
        self.last_impact_mps = 0.0
        self.impacts = 0
        self.ground_d_m = 0.0

    @property
    def roll_rad(self) -> float:
        return self.bank_rad

    @property
    def pitch_rad(self) -> float:
        return self.gamma_rad + math.radians(2.0)

    def launch(self, alt_d_m: float, airspeed_mps: float) -> None:
        """Put the aircraft in the air (a catapult/takeoff is not modelled in detail)."""
        self.pos_ned_m[2] = alt_d_m
        self.airspeed_mps = airspeed_mps
        self.on_ground = False

    def step(self, dt_s: float, sp: PlaneSetpoint, wind_ned_mps: tuple[float, float, float]) -> None:
        p = self.p
        if self.on_ground:
            self.vel_ned_mps = [0.0, 0.0, 0.0]
            self.throttle = 0.0
            return
        # lateral guidance: aim at a circle around the target
        dn = sp.target_ne_m[0] - self.pos_ned_m[0]
        de = sp.target_ne_m[1] - self.pos_ned_m[1]
        dist = math.hypot(dn, de)
        bearing = math.atan2(de, dn)
        if dist > sp.loiter_radius_m * 1.05:
            desired = bearing
        else:
            desired = bearing - math.pi / 2.0 * min(1.0, dist / max(sp.loiter_radius_m, 1.0))
        err = (desired - self.heading_rad + math.pi) % (2 * math.pi) - math.pi
        bank_cmd = _clamp(1.5 * err, -p.max_bank_rad, p.max_bank_rad)
        self.bank_rad += _clamp(bank_cmd - self.bank_rad, -0.6 * dt_s, 0.6 * dt_s)
        v = max(self.airspeed_mps, 1.0)
        self.heading_rad = (self.heading_rad + G_MPS2 * math.tan(self.bank_rad) / v * dt_s) % (
            2 * math.pi)
        # energy: drag from L/D (parabolic polar around best glide), bank increases load
        load = 1.0 / max(math.cos(self.bank_rad), 0.2)
        vr = v / p.best_glide_airspeed_mps
        ld = p.best_glide_ld * 2.0 / (vr * vr + 1.0 / (vr * vr))
        drag_acc = G_MPS2 * load / ld
        # throttle/pitch: TECS-like. Height error -> flight path; speed error -> throttle.
        alt_err = self.pos_ned_m[2] - sp.alt_d_m  # positive: too low
        gamma_cmd = _clamp(0.02 * alt_err, -0.25, 0.25)
        spd_err = sp.airspeed_mps - v
        thr_cmd = _clamp(0.5 + 0.15 * spd_err + 1.5 * gamma_cmd, 0.0, 1.0)
        self.throttle = thr_cmd if sp.kind == "fly" else 0.0
        thrust = p.max_thrust_accel_mps2 * self.throttle * self.engine_mul
        # with insufficient energy the autopilot must pitch down to hold airspeed
        climb_capable = (thrust - drag_acc) / G_MPS2
        # TECS-like: height first until the airspeed has decayed to its minimum
        gamma = min(gamma_cmd, climb_capable + 0.01 * (v - p.min_airspeed_mps))
        if v < p.stall_airspeed_mps:
            gamma = min(gamma, -0.1)
        self.gamma_rad += _clamp(gamma - self.gamma_rad, -0.3 * dt_s, 0.3 * dt_s)
        dv = thrust - drag_acc - G_MPS2 * math.sin(self.gamma_rad)
        self.airspeed_mps = max(p.stall_airspeed_mps * 0.8, v + dv * dt_s)
        if advance_along_path(self, wind_ned_mps, dt_s):
            self.airspeed_mps = 0.0
            self.vel_ned_mps = [0.0, 0.0, 0.0]


__all__ = [
    "G_MPS2", "Battery", "BatteryParams", "CopterParams", "CopterSetpoint", "CopterState", "Glider",
    "Multicopter", "PlaneParams", "PlaneSetpoint", "Wind", "WindParams", "advance_along_path",
]
