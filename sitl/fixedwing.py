"""Fixed-wing airframe with ArduPlane-like inner loops: TECS (with and without thrust, its
gliding mode), L1 path following (lines, loiters), landing flare, touchdown and roll-out, stall.

Point-mass model on plain floats (pure stepping, no I/O). The drag polar is fitted to the real
ArduPlane SITL ``plane`` model (``../shared/data/sitl/plane/*.tlog``, BEHAVIOUR.md): the
still-air sink of a steady glide is ``sink(V) = a V³ + b / V`` with a = 0.00148, b = 4.08,
through (14.5 m/s, 4.8 m/s: THR_MAX 0 at the −20° pitch limit) and (9.3 m/s, 1.63 m/s: GUIDED
with a dead engine, 5.7 m per m); it also gives the ≈10 m/s energy-height loss at 19 m/s just
after the failure (plane_engine_out.tlog). Drag per unit mass is ``g (a V² + b n² / V²)``
(n = load factor). Thrust is linear in throttle, 7.1 m/s² at the 50 % cruise trim (22 m/s level).

TECS (``AP_TECS`` in spirit): pitch flies the energy balance ``(2 − w) g Δh − w ½ Δ(V²)``
(speed weight w = 1; 2 when gliding, i.e. THR_MAX = 0, or underspeed with the throttle at its
limit), throttle the total energy rate; pitch limited to [PTCH_LIM_MIN, TECS_PITCH_MAX].
L1 (``AP_L1_Control``): lateral acceleration ``2 V² / L1 · sin η``, L1 = period · damping · V /
π; loiters with a radial PD around ``V² / r``. Below the stall speed the nose drops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight.validation import check_range
from sitl.vehicle import advance_along_path

G_MPS2 = 9.80665


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class FixedWingParams:
    """Airframe and inner-loop parameters (defaults: fitted to ArduPlane SITL ``plane``).

    drag_a [1e-5, 0.05] / drag_b [0, 50]: sink polar coefficients (sink = a V³ + b/V, SI).
    thrust_max_mps2: thrust per mass at full throttle, m/s² [1, 50].
    stall_mps: stall airspeed, m/s [3, 40].
    max_bank_deg: bank limit of the navigation, deg [10, 80].
    glide_bank_deg: effective bank limit when gliding (THR_MAX 0), deg [10, 80]: the real
      ArduPlane SITL plane at best glide commands 31-36° but turns at 21-23°/s (≈ 29 m
      radius, 2.55 m/s sink at 11.3 m/s: a 25° coordinated turn; CI and dev runs of
      tests/test_firmware_glide_app.py).
    roll_tau_s: bank response time constant, s [0.05, 3].
    gamma_rate_dps: flight-path-angle rate limit, deg/s [1, 90].
    throttle_slew_per_s: throttle change per second, 1/s [0.05, 10].
    aoa_k: angle of attack ≈ aoa_k / V² (deg), [0, 1000]; pitch_offset_deg: body incidence,
      deg [-10, 10]: pitch = flight path + AoA + offset (real: −19.8° pitch at −19.3° path).
    ground_decel_mps2: roll-out deceleration, m/s² [0.1, 10].
    l1_period_s / l1_damping: NAVL1_PERIOD [5, 40] / NAVL1_DAMPING [0.5, 1].
    k_balance / k_energy: TECS loop gains, 1/s [0.01, 5].
    """

    drag_a: float = 0.00148
    drag_b: float = 4.08
    thrust_max_mps2: float = 14.2
    stall_mps: float = 7.5
    max_bank_deg: float = 45.0
    glide_bank_deg: float = 25.0
    roll_tau_s: float = 0.4
    gamma_rate_dps: float = 20.0
    throttle_slew_per_s: float = 0.42
    aoa_k: float = 0.0
    pitch_offset_deg: float = -0.5
    ground_decel_mps2: float = 1.3
    l1_period_s: float = 15.0
    l1_damping: float = 0.75
    k_balance: float = 0.35
    k_energy: float = 0.3

    def __post_init__(self) -> None:
        n = "FixedWingParams."
        for name, lo, hi in (("drag_a", 1e-5, 0.05), ("drag_b", 0.0, 50.0),
                             ("thrust_max_mps2", 1.0, 50.0), ("stall_mps", 3.0, 40.0),
                             ("max_bank_deg", 10.0, 80.0), ("glide_bank_deg", 10.0, 80.0),
                             ("roll_tau_s", 0.05, 3.0),
                             ("gamma_rate_dps", 1.0, 90.0), ("throttle_slew_per_s", 0.05, 10.0),
                             ("aoa_k", 0.0, 1000.0), ("pitch_offset_deg", -10.0, 10.0),
                             ("ground_decel_mps2", 0.1, 10.0),
                             ("l1_period_s", 5.0, 40.0), ("l1_damping", 0.5, 1.0),
                             ("k_balance", 0.01, 5.0), ("k_energy", 0.01, 5.0)):
            check_range(n + name, getattr(self, name), lo, hi)

    def sink_mps(self, v_mps: float, load: float = 1.0) -> float:
        """Steady-glide sink rate at airspeed ``v_mps`` and load factor ``load``."""
        return self.drag_a * v_mps ** 3 + self.drag_b * load * load / v_mps

    def glide_ratio(self, v_mps: float) -> float:
        return v_mps / self.sink_mps(v_mps)


@dataclass(slots=True)
class FwSetpoint:
    """What the navigation asks of the inner loops.

    kind: "idle" (on the ground, disarmed) | "line" (track a→b) | "loiter" (circle centre,
    radius, clockwise) | "flare" (wings level, hold the sink). alt_d_m: height demand (NED
    down, m); airspeed_mps: speed demand; gliding: TECS gliding mode (THR_MAX 0);
    thr_max: throttle limit 0..1; pitch limits in degrees.
    """

    kind: str = "idle"
    a_ne_m: tuple[float, float] = (0.0, 0.0)
    b_ne_m: tuple[float, float] = (0.0, 0.0)
    centre_ne_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 80.0
    clockwise: bool = True
    alt_d_m: float = -100.0
    airspeed_mps: float = 22.0
    min_airspeed_mps: float = 10.0
    gliding: bool = False
    thr_max: float = 1.0
    pitch_min_deg: float = -20.0
    pitch_max_deg: float = 15.0
    flare_sink_mps: float = 0.8
    climb_max_mps: float = 5.0
    sink_max_mps: float = 5.0


class FixedWing:
    """The airframe + TECS + L1. Same attributes as :class:`sitl.vehicle.Glider` so the
    simulator and the firmware flavour can use either."""

    def __init__(self, params: FixedWingParams | None = None, yaw0_rad: float = 0.0) -> None:
        self.p = params or FixedWingParams()
        self.pos_ned_m = [0.0, 0.0, 0.0]
        self.vel_ned_mps = [0.0, 0.0, 0.0]
        self.airspeed_mps = 0.0
        self.heading_rad = yaw0_rad
        self.gamma_rad = 0.0
        self.bank_rad = 0.0
        self._last_nu = 0.0  # AP_L1's last Nu (its indecision guard)
        self.throttle = 0.0
        self.engine_mul = 1.0
        self.on_ground = True
        self.ground_speed_roll_mps = 0.0
        self.last_impact_mps = 0.0
        self.impacts = 0
        self.ground_d_m = 0.0
        self.stalled = False

    @property
    def roll_rad(self) -> float:
        return self.bank_rad

    @property
    def pitch_rad(self) -> float:
        return self.gamma_rad + self._aoa_rad(self.airspeed_mps)

    def _aoa_rad(self, v_mps: float) -> float:
        v = max(v_mps, 1.0)
        return math.radians(self.p.aoa_k / (v * v) + self.p.pitch_offset_deg)

    def launch(self, alt_d_m: float, airspeed_mps: float) -> None:
        """Put the aircraft in the air (a takeoff run is not modelled)."""
        self.pos_ned_m[2] = alt_d_m
        self.airspeed_mps = airspeed_mps
        self.on_ground = False

    # -- guidance -------------------------------------------------------------------------

    def _ground_vel(self, wind: tuple[float, float, float]) -> tuple[float, float]:
        v = self.airspeed_mps * math.cos(self.gamma_rad)
        return (v * math.cos(self.heading_rad) + wind[0], v * math.sin(self.heading_rad) + wind[1])

    def _l1_line(self, a: tuple[float, float], b: tuple[float, float],
                 vg: tuple[float, float]) -> float:
        """Lateral acceleration (m/s², + = right) to track the line a→b, as
        ``AP_L1_Control::update_waypoint``: Nu = Nu1 (cross-track, capture ≤ 45°) + Nu2
        (velocity vs the line), not wrapped, clamped to ±90° (so with the line behind, the
        side of the line picks the turn, not the shorter way); behind a (±135°, beyond L1):
        fly to a; 3 s past b: fly to b. ``K_L1 = 4 ζ²``, L1 = ζ · period · V / π."""
        p = self.p
        gs = max(math.hypot(*vg), 1.0)
        l1 = max(0.1, p.l1_period_s * p.l1_damping * gs / math.pi)
        k_l1 = 4.0 * p.l1_damping ** 2
        vx, vy = vg
        dx, dy = b[0] - a[0], b[1] - a[1]
        seg = math.hypot(dx, dy)
        if seg < 1e-6:
            return self._l1_point(b, vg, l1)
        ux, uy = dx / seg, dy / seg
        rx, ry = self.pos_ned_m[0] - a[0], self.pos_ned_m[1] - a[1]
        d_a = math.hypot(rx, ry)
        along = rx * ux + ry * uy
        if d_a > l1 and along / max(d_a, 1.0) < -0.7071:
            tx, ty = -rx / d_a, -ry / d_a
            nu = math.atan2(vx * ty - vy * tx, vx * tx + vy * ty)
        elif along > seg + gs * 3.0:
            bx, by = b[0] - self.pos_ned_m[0], b[1] - self.pos_ned_m[1]
            nu = math.atan2(vx * by - vy * bx, vx * bx + vy * by)
        else:
            nu2 = math.atan2(vx * uy - vy * ux, vx * ux + vy * uy)
            xt = rx * uy - ry * ux  # + = left of the line (north/east frame): turn right
            nu = math.asin(_clamp(xt / l1, -0.7071, 0.7071)) + nu2
        last = self._last_nu
        if abs(nu) > 0.9 * math.pi and abs(last) > 0.9 * math.pi and nu * last < 0:
            nu = last  # AP_L1 _prevent_indecision
        self._last_nu = nu
        return k_l1 * gs * gs / l1 * math.sin(_clamp(nu, -math.pi / 2, math.pi / 2))

    def _l1_point(self, tgt: tuple[float, float], vg: tuple[float, float], l1: float) -> float:
        gs = max(math.hypot(*vg), 1.0)
        dn, de = tgt[0] - self.pos_ned_m[0], tgt[1] - self.pos_ned_m[1]
        eta = _wrap(math.atan2(de, dn) - math.atan2(vg[1], vg[0]))
        eta = _clamp(eta, -math.pi / 2, math.pi / 2)
        return 2.0 * gs * gs / max(l1, 1.0) * math.sin(eta)

    def _l1_loiter(self, c: tuple[float, float], r: float, cw: bool,
                   vg: tuple[float, float]) -> float:
        p = self.p
        gs = max(math.hypot(*vg), 1.0)
        dn, de = self.pos_ned_m[0] - c[0], self.pos_ned_m[1] - c[1]
        d = max(math.hypot(dn, de), 1e-3)
        l1 = p.l1_period_s * p.l1_damping * gs / math.pi
        sgn = 1.0 if cw else -1.0
        if d > r + l1:  # capture: fly to the tangent point in the circling sense
            off = math.acos(_clamp(r / d, -1.0, 1.0))
            ang = math.atan2(de, dn) + sgn * off
            tgt = (c[0] + r * math.cos(ang), c[1] + r * math.sin(ang))
            return self._l1_point(tgt, vg, l1)
        omega = 2 * math.pi / p.l1_period_s
        v_rad = (vg[0] * dn + vg[1] * de) / d
        v_tan = math.sqrt(max(gs * gs - v_rad * v_rad, 0.0))
        a_in = v_tan * v_tan / r + omega * omega * (d - r) + 2 * p.l1_damping * omega * v_rad
        # moving the wrong way round: turn toward the circling sense first
        tang = (-de / d * sgn, dn / d * sgn)  # unit tangent of the circling direction
        if vg[0] * tang[0] + vg[1] * tang[1] < 0:
            return sgn * G_MPS2 * math.tan(math.radians(p.max_bank_deg))
        return sgn * max(0.0, a_in)

    # -- step -----------------------------------------------------------------------------

    def step(self, dt_s: float, sp: FwSetpoint, wind_ned_mps: tuple[float, float, float]) -> None:
        p = self.p
        if self.on_ground:
            self._roll_out(dt_s)
            return
        vg = self._ground_vel(wind_ned_mps)
        if sp.kind == "line":
            a_lat = self._l1_line(sp.a_ne_m, sp.b_ne_m, vg)
        elif sp.kind == "loiter":
            a_lat = self._l1_loiter(sp.centre_ne_m, sp.radius_m, sp.clockwise, vg)
        else:
            a_lat = 0.0
        max_bank = math.radians(p.glide_bank_deg if sp.gliding or sp.thr_max <= 0.0
                                else p.max_bank_deg)
        bank_cmd = _clamp(math.atan2(a_lat, G_MPS2), -max_bank, max_bank)
        self.bank_rad += (bank_cmd - self.bank_rad) * min(1.0, dt_s / p.roll_tau_s)
        v = max(self.airspeed_mps, 1.0)
        self.heading_rad = (self.heading_rad + G_MPS2 * math.tan(self.bank_rad) / v * dt_s) % (
            2 * math.pi)
        load = 1.0 / max(math.cos(self.bank_rad), 0.2)
        drag = G_MPS2 * (p.drag_a * v * v + p.drag_b * load * load / (v * v))
        h, h_dem = -self.pos_ned_m[2], -sp.alt_d_m
        # --- TECS
        gliding = sp.gliding or sp.thr_max <= 0.0
        w, v_dem = 1.0, sp.airspeed_mps
        if gliding:
            w = 2.0
        elif v < sp.min_airspeed_mps and self.throttle >= sp.thr_max - 0.02:
            w, v_dem = 2.0, sp.min_airspeed_mps  # underspeed: speed first
        thrust = p.thrust_max_mps2 * self.throttle * self.engine_mul
        if sp.kind == "flare":
            thr_cmd = 0.0
            gamma_cmd = -math.asin(_clamp(sp.flare_sink_mps / v, 0.0, 0.5))
        else:
            dh = _clamp(h_dem - h, -50.0, 50.0)
            bal = (2.0 - w) * G_MPS2 * dh - w * 0.5 * (v_dem * v_dem - v * v)
            # pitch: the path that makes the balance converge, plus the steady path at this
            # thrust (feed-forward: (T - D)/g is the climb gradient the energy allows)
            ff = _clamp((thrust - drag) / G_MPS2, -0.9, 0.9)
            gamma_cmd = math.asin(ff) * (w - 1.0) + p.k_balance * bal / (G_MPS2 * v)
            climb_lim = sp.climb_max_mps / v
            gamma_cmd = _clamp(gamma_cmd, -math.asin(min(0.99, sp.sink_max_mps / v + 0.5 * (w - 1))),
                               math.asin(min(0.99, climb_lim)))
            if gliding:
                thr_cmd = 0.0
            else:
                ste = G_MPS2 * dh + 0.5 * (v_dem * v_dem - v * v)
                edot = _clamp(p.k_energy * ste / G_MPS2, -sp.sink_max_mps, sp.climb_max_mps)
                t_need = drag + G_MPS2 * edot / v
                thr_cmd = _clamp(t_need / p.thrust_max_mps2 / max(self.engine_mul, 1e-3) if
                                 self.engine_mul > 1e-3 else 1.0, 0.0, sp.thr_max)
        if gliding and v > v_dem and sp.kind != "flare":
            # the real ArduPlane in gliding mode does not zoom: too fast, it holds about the
            # steady path of its speed and lets drag take the excess (real-firmware test:
            # 16.4 -> 11.7 m/s in 9 s sinking 5 -> 2 m/s)
            gamma_cmd = min(gamma_cmd, -math.asin(min(0.9, p.sink_mps(v, load) / v)) + 0.05)
        aoa = self._aoa_rad(v)
        gamma_cmd = _clamp(gamma_cmd, math.radians(sp.pitch_min_deg) - aoa,
                           math.radians(sp.pitch_max_deg) - aoa)
        self.stalled = v < p.stall_mps
        if self.stalled:
            gamma_cmd = min(gamma_cmd, -0.5)
        slew = p.throttle_slew_per_s * dt_s
        self.throttle = _clamp(self.throttle + _clamp(thr_cmd - self.throttle, -slew, slew),
                               0.0, max(0.0, sp.thr_max))
        rate = math.radians(p.gamma_rate_dps) * dt_s
        self.gamma_rad += _clamp((gamma_cmd - self.gamma_rad) * min(1.0, 3.0 * dt_s), -rate, rate)
        # --- point mass
        thrust = p.thrust_max_mps2 * self.throttle * self.engine_mul
        dv = thrust - drag - G_MPS2 * math.sin(self.gamma_rad)
        self.airspeed_mps = max(0.5 * p.stall_mps, v + dv * dt_s)
        if advance_along_path(self, wind_ned_mps, dt_s):
            vn, ve = self.vel_ned_mps[0], self.vel_ned_mps[1]
            self.ground_speed_roll_mps = math.hypot(vn, ve)
            self.gamma_rad = 0.0
            self.bank_rad = 0.0

    def _roll_out(self, dt_s: float) -> None:
        v = max(0.0, self.ground_speed_roll_mps - self.p.ground_decel_mps2 * dt_s)
        self.ground_speed_roll_mps = v
        self.airspeed_mps = v
        self.throttle = 0.0
        vn, ve = v * math.cos(self.heading_rad), v * math.sin(self.heading_rad)
        self.vel_ned_mps = [vn, ve, 0.0]
        self.pos_ned_m[0] += vn * dt_s
        self.pos_ned_m[1] += ve * dt_s
