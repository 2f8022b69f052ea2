"""The synchronous simulator core: vehicle physics + a firmware flavour speaking MAVLink 2.

``Simulator`` is pure stepping, no I/O and no clocks: ``step(dt_s)`` advances simulated
time, ``receive(bytes)`` takes bytes from any client, ``pop_outgoing()`` returns the bytes to
send to every client, ``truth`` is the ground truth. :mod:`sitl.harness` runs it on an asyncio
loop (virtual time in tests) and :mod:`sitl.server` on real sockets.

Link failures (loss, packet loss, latency, corruption, dropped ACKs) are applied here, at the
simulated radio, packet by packet; vehicle failures go to the physics and to the firmware.
"""

from __future__ import annotations

import collections
import logging
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from flight.geodesy import FlatEarthFrame
from sitl.failures import Failure
from sitl.firmwares import make_firmware
from sitl.fixedwing import FixedWing, FixedWingParams
from sitl.vehicle import (
    Battery,
    BatteryParams,
    CopterParams,
    Glider,
    Multicopter,
    PlaneParams,
    Wind,
    WindParams,
)

log = logging.getLogger(__name__)

AUTOPILOTS = ("ardupilot", "px4")
VEHICLES = ("copter", "plane")
ARDUPILOT_HOME = (-35.363261, 149.165230, 584.0)
PX4_HOME = (47.397743, 8.545594, 489.0)


@dataclass(frozen=True)
class SimConfig:
    """Simulator configuration (all validated).

    autopilot: "ardupilot" | "px4". vehicle: "copter" | "plane" (plane: ardupilot only).
    home_lat_deg [-90, 90], home_lon_deg [-180, 180], home_alt_amsl_m [-500, 9000]; None =
    the firmware's SITL default (ArduPilot CMAC -35.363261, 149.165230, 584 m; PX4 Zurich
    47.397743, 8.545594, 489 m). home_yaw_deg [0, 360): initial heading (ArduPilot SITL 353).
    seed: RNG seed (gusts, sensor noise). physics_hz [20, 1000].
    signing_key: 32-byte MAVLink 2 signing key or None (unsigned).
    ekf_ready_s [0, 120] or inf (never): boot time until GPS 3D fix + EKF ready + pre-arm ok
    (real ArduCopter ≈ 41 s, PX4 SIH ≈ 5 s; small by default so tests start at once).
    cold_start (ArduCopter only): boot through the real firmware's stages up to ekf_ready_s
    (:mod:`sitl.coldstart`: MAV_STATE_BOOT, EKF flags, GPS fix, no home, ARM FAILED with the
    real "Arm: …"/"PreArm: …" texts) instead of being all-ready at once.
    wind: mean + gusts. battery: None = the firmware's SITL pack (ArduPilot 3S 3300 mAh at a
    constant 12.6 V as SITL; PX4 SIH 4S 16.2 V); give BatteryParams for a pack whose voltage
    follows the charge and sags under current. sysid/compid [1, 255]: the vehicle's MAVLink identity.
    px4_default_streams: PX4 Onboard link streams its ~30 default messages without a request.
    """

    autopilot: str = "ardupilot"
    vehicle: str = "copter"
    home_lat_deg: float | None = None
    home_lon_deg: float | None = None
    home_alt_amsl_m: float | None = None
    home_yaw_deg: float = 353.0
    seed: int = 0
    physics_hz: float = 100.0
    signing_key: bytes | None = None
    ekf_ready_s: float = 1.0
    cold_start: bool = False
    wind: WindParams = field(default_factory=WindParams)
    battery: BatteryParams | None = None
    copter: CopterParams = field(default_factory=CopterParams)
    plane: PlaneParams = field(default_factory=PlaneParams)
    plane_model: str = "glider"  # "glider" (sitl.vehicle.Glider) | "tecs" (sitl.fixedwing)
    fixedwing: FixedWingParams = field(default_factory=FixedWingParams)
    sysid: int = 1
    compid: int = 1
    px4_default_streams: bool = True

    def __post_init__(self) -> None:
        if self.autopilot not in AUTOPILOTS:
            raise ValueError(f"SimConfig.autopilot={self.autopilot!r}; one of {AUTOPILOTS}")
        if self.vehicle not in VEHICLES:
            raise ValueError(f"SimConfig.vehicle={self.vehicle!r}; one of {VEHICLES}")
        if self.plane_model not in ("glider", "tecs"):
            raise ValueError(f"SimConfig.plane_model={self.plane_model!r}; 'glider' or 'tecs'")
        if self.vehicle == "plane" and self.autopilot != "ardupilot":
            raise ValueError("SimConfig.vehicle='plane' is only simulated for autopilot='ardupilot'")
        for name, lo, hi in (("home_lat_deg", -90.0, 90.0), ("home_lon_deg", -180.0, 180.0),
                             ("home_alt_amsl_m", -500.0, 9000.0)):
            v = getattr(self, name)
            if v is not None and not (lo <= v <= hi):
                raise ValueError(f"SimConfig.{name}={v!r} out of range [{lo}, {hi}]")
        if not (0.0 <= self.home_yaw_deg < 360.0):
            raise ValueError(f"SimConfig.home_yaw_deg={self.home_yaw_deg!r} out of [0, 360)")
        if not (20.0 <= self.physics_hz <= 1000.0):
            raise ValueError(f"SimConfig.physics_hz={self.physics_hz!r} out of range [20, 1000]")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(
                f"SimConfig.signing_key must be 32 bytes, got {len(self.signing_key)}")
        if not (0.0 <= self.ekf_ready_s <= 120.0 or self.ekf_ready_s == math.inf):
            raise ValueError(f"SimConfig.ekf_ready_s={self.ekf_ready_s!r} out of range [0, 120] "
                             "(or inf: never)")
        if self.cold_start and not (self.autopilot == "ardupilot" and self.vehicle == "copter"
                                    and self.ekf_ready_s > 0):
            raise ValueError("SimConfig.cold_start: only for autopilot='ardupilot', "
                             "vehicle='copter', with ekf_ready_s > 0")
        for name in ("sysid", "compid"):
            v = getattr(self, name)
            if not (1 <= v <= 255):
                raise ValueError(f"SimConfig.{name}={v!r} out of range [1, 255]")

    @property
    def home(self) -> tuple[float, float, float]:
        d = ARDUPILOT_HOME if self.autopilot == "ardupilot" else PX4_HOME
        return (
            d[0] if self.home_lat_deg is None else self.home_lat_deg,
            d[1] if self.home_lon_deg is None else self.home_lon_deg,
            d[2] if self.home_alt_amsl_m is None else self.home_alt_amsl_m,
        )

    @property
    def battery_params(self) -> BatteryParams:
        if self.battery is not None:
            return self.battery
        if self.autopilot == "px4":
            return BatteryParams(cells=4, capacity_mah=5000.0, v_full_cell=4.05,
                                 v_empty_cell=3.6, hover_current_a=0.0, idle_current_a=0.0)
        # ArduPilot SITL's battery holds SIM_BATT_VOLTAGE (12.6 V) whatever the charge; the
        # remaining % comes from coulomb counting against BATT_CAPACITY 3300 mAh
        return BatteryParams(v_full_cell=4.2, v_empty_cell=4.2)


@dataclass(frozen=True, slots=True)
class VehicleTruth:
    """Ground truth at ``t_s`` (simulated s since boot). Angles rad (ZYX Euler, NED/FRD)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float  # above home
    height_agl_m: float  # above the ground under the vehicle
    pos_ned_m: tuple[float, float, float]  # from home
    vel_ned_mps: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    armed: bool
    landed: bool  # the firmware's land detector says on ground
    on_ground: bool  # physical contact
    mode_name: str
    touchdown_speed_mps: float  # vertical speed at the last ground contact (0 before any)
    impacts: int
    airspeed_mps: float
    throttle: float
    battery_v: float
    battery_remaining: float  # fraction 0..1
    wind_ned_mps: tuple[float, float, float]


ARDUPILOT_EARTH_RADIUS_M = 6378100.0  # LOCATION_SCALING_FACTOR 0.011131884502145034 m/1e-7 deg
PX4_EARTH_RADIUS_M = 6371000.0  # CONSTANTS_RADIUS_OF_EARTH (map_projection)


@dataclass(slots=True)
class LinkStats:
    rx_bytes: int = 0
    rx_packets: int = 0
    rx_bad: int = 0  # corrupt / unparsable / bad signature
    rx_dropped: int = 0  # by an injected link failure
    tx_packets: int = 0
    tx_dropped: int = 0
    tx_corrupted: int = 0
    acks_dropped: int = 0


class Simulator:
    """One simulated vehicle. See the module docstring; ``t_s`` is simulated time since boot.

    ``terrain_height_m(north_m, east_m) -> metres above home`` optionally gives the ground
    under the vehicle (default flat at home altitude); the synthetic world supplies it.
    """

    def __init__(self, config: SimConfig | None = None, failures: Sequence[Failure] = (),
                 terrain_height_m: Callable[[float, float], float] | None = None) -> None:
        self.config = config = config or SimConfig()
        self.rng = random.Random(config.seed)
        self.t_s = 0.0
        self.frame = FlatEarthFrame(*config.home, radius_m=ARDUPILOT_EARTH_RADIUS_M if
                                    config.autopilot == "ardupilot" else PX4_EARTH_RADIUS_M)
        self.terrain_height_m = terrain_height_m
        self.wind = Wind(config.wind, random.Random(config.seed * 7919 + 1))
        self.battery = Battery(config.battery_params)
        yaw0 = math.radians(config.home_yaw_deg if config.autopilot == "ardupilot" else 0.0)
        self.copter: Multicopter | None = None
        self.plane: Glider | FixedWing | None = None
        if config.vehicle == "copter":
            self.copter = Multicopter(config.copter, yaw0)
        elif config.plane_model == "tecs":
            self.plane = FixedWing(config.fixedwing, yaw0)
        else:
            self.plane = Glider(config.plane, yaw0)
        self.stats = LinkStats()
        self._pending: list[Failure] = sorted(failures, key=lambda f: f.at_s)
        self.active: list[Failure] = []
        self._out: collections.deque[tuple[float, bytes]] = collections.deque()
        self._in_delayed: collections.deque[tuple[float, bytes]] = collections.deque()
        self._dt_phys = 1.0 / config.physics_hz
        self._carry_s = 0.0
        self._history: collections.deque[VehicleTruth] = collections.deque(maxlen=4096)
        self._hist_every_s = 0.02
        self._hist_next_s = 0.0
        self.fw = make_firmware(self)
        self._truth: VehicleTruth | None = None

    # ------------------------------------------------------------------ public API

    def inject(self, failure: Failure) -> None:
        """Schedule ``failure`` (at its ``at_s``; at once if that is in the past)."""
        self._pending.append(failure)
        self._pending.sort(key=lambda f: f.at_s)

    def step(self, dt_s: float) -> None:
        """Advance simulated time by ``dt_s`` seconds (subdivided at ``physics_hz``)."""
        if not (dt_s >= 0.0) or math.isinf(dt_s):
            raise ValueError(f"Simulator.step: dt_s={dt_s!r} must be finite and >= 0")
        self._carry_s += dt_s
        h = self._dt_phys
        while self._carry_s >= h - 1e-12:
            self._carry_s -= h
            self._tick(h)

    def receive(self, data: bytes) -> None:
        """Bytes from any client (several MAVLink packets, partial packets, or garbage)."""
        if not data:
            return
        self.stats.rx_bytes += len(data)
        if self._active("link_loss"):
            self.stats.rx_dropped += 1
            return
        lat = self._latency_s()
        if lat > 0.0:
            self._in_delayed.append((self.t_s + lat, bytes(data)))
            return
        self.fw.receive_bytes(bytes(data))

    def pop_outgoing(self) -> bytes:
        """All bytes due for the clients now (empty when nothing is due)."""
        if not self._out:
            return b""
        out = []
        t = self.t_s + 1e-9
        while self._out and self._out[0][0] <= t:
            out.append(self._out.popleft()[1])
        return b"".join(out)

    @property
    def truth(self) -> VehicleTruth:
        if self._truth is None or self._truth.t_s != self.t_s:
            self._truth = self._make_truth()
        return self._truth

    def truth_at(self, t_s: float) -> VehicleTruth:
        """Ground truth interpolated at a past simulated time (kept ≈80 s back at 50 Hz);
        the camera renders at exact capture times with this."""
        hist = self._history
        if not hist or t_s >= self.t_s:
            return self.truth
        if t_s <= hist[0].t_s:
            return hist[0]
        lo, hi = 0, len(hist) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if hist[mid].t_s <= t_s:
                lo = mid
            else:
                hi = mid
        a, b = hist[lo], hist[hi]
        if b.t_s <= a.t_s:
            return a
        w = (t_s - a.t_s) / (b.t_s - a.t_s)

        def mix(x: float, y: float) -> float:
            return x + (y - x) * w

        def mix3(x: tuple[float, float, float], y: tuple[float, float, float]
                 ) -> tuple[float, float, float]:
            return (mix(x[0], y[0]), mix(x[1], y[1]), mix(x[2], y[2]))

        def mix_ang(x: float, y: float) -> float:
            return x + ((y - x + math.pi) % (2 * math.pi) - math.pi) * w

        pos = mix3(a.pos_ned_m, b.pos_ned_m)
        lat, lon, alt = self.frame.to_geodetic(*pos)
        return VehicleTruth(
            t_s=t_s, lat_deg=lat, lon_deg=lon, alt_amsl_m=alt, alt_rel_m=-pos[2],
            height_agl_m=mix(a.height_agl_m, b.height_agl_m), pos_ned_m=pos,
            vel_ned_mps=mix3(a.vel_ned_mps, b.vel_ned_mps), roll_rad=mix_ang(a.roll_rad, b.roll_rad),
            pitch_rad=mix_ang(a.pitch_rad, b.pitch_rad), yaw_rad=mix_ang(a.yaw_rad, b.yaw_rad) % (
                2 * math.pi), armed=a.armed, landed=a.landed, on_ground=a.on_ground,
            mode_name=a.mode_name, touchdown_speed_mps=a.touchdown_speed_mps, impacts=a.impacts,
            airspeed_mps=mix(a.airspeed_mps, b.airspeed_mps), throttle=a.throttle,
            battery_v=a.battery_v, battery_remaining=a.battery_remaining,
            wind_ned_mps=a.wind_ned_mps)

    # ------------------------------------------------------------------ internals

    def _active(self, kind: str) -> Failure | None:
        for f in self.active:
            if f.kind == kind and f.at_s <= self.t_s < f.end_s:
                return f
        return None

    def _latency_s(self) -> float:
        f = self._active("latency")
        return 0.0 if f is None else f.num("ms", 0.0) / 1000.0

    def send_packet(self, packet: bytes, is_ack: bool = False) -> None:
        """Called by the firmware for each packed message: applies link failures."""
        self.stats.tx_packets += 1
        if not self.active:  # no failure running: the common case, keep it cheap
            self._out.append((self.t_s, packet))
            return
        if self._active("link_loss"):
            self.stats.tx_dropped += 1
            return
        if is_ack:
            f = self._active("ack_drop")
            if f is not None and self.rng.random() * 100.0 < f.num("pct", 100.0):
                self.stats.acks_dropped += 1
                return
        f = self._active("packet_loss")
        if f is not None and self.rng.random() * 100.0 < f.num("pct", 0.0):
            self.stats.tx_dropped += 1
            return
        f = self._active("corrupt")
        if f is not None and self.rng.random() * 100.0 < f.num("pct", 0.0) and len(packet) > 4:
            b = bytearray(packet)
            i = self.rng.randrange(1, len(b))
            b[i] ^= 1 << self.rng.randrange(8)
            packet = bytes(b)
            self.stats.tx_corrupted += 1
        self._out.append((self.t_s + self._latency_s(), packet))

    def accept_incoming_packet(self) -> bool:
        """Per received packet: False when an injected packet loss drops it."""
        if not self.active:
            return True
        f = self._active("packet_loss")
        if f is not None and self.rng.random() * 100.0 < f.num("pct", 0.0):
            self.stats.rx_dropped += 1
            return False
        return True

    def ground_d_m(self, n: float, e: float) -> float:
        if self.terrain_height_m is None:
            return 0.0
        try:
            h = float(self.terrain_height_m(n, e))
        except Exception:  # a bad world must not crash the vehicle
            log.exception("terrain_height_m failed at %.1f, %.1f", n, e)
            return 0.0
        return -h if math.isfinite(h) else 0.0

    def _tick(self, h: float) -> None:
        self.t_s += h
        t = self.t_s
        while self._pending and self._pending[0].at_s <= t:
            f = self._pending.pop(0)
            self.active.append(f)
            log.info("t=%.2f inject %s", t, f.spec())
            self.fw.on_failure_start(f)
        if self.active:
            ended = [f for f in self.active if f.end_s <= t]
            for f in ended:
                self.active.remove(f)
                self.fw.on_failure_end(f)
        while self._in_delayed and self._in_delayed[0][0] <= t:
            self.fw.receive_bytes(self._in_delayed.popleft()[1])
        self.wind.step(h)
        self.fw.update(h)
        if t >= self._hist_next_s:
            self._hist_next_s = t + self._hist_every_s
            self._history.append(self.truth)

    def _make_truth(self) -> VehicleTruth:
        fw = self.fw
        if self.copter is not None:
            s = self.copter.s
            pos = (s.pos_ned_m[0], s.pos_ned_m[1], s.pos_ned_m[2])
            vel = (s.vel_ned_mps[0], s.vel_ned_mps[1], s.vel_ned_mps[2])
            roll, pitch, yaw = s.roll_rad, s.pitch_rad, s.yaw_rad
            on_ground, impact, impacts = s.on_ground, s.last_impact_mps, s.impacts
            w = self.wind.ned_mps
            airspeed = math.dist(vel, w)
            throttle = s.throttle
            ground = self.copter.ground_d_m
        else:
            p = self.plane
            assert p is not None
            pos = (p.pos_ned_m[0], p.pos_ned_m[1], p.pos_ned_m[2])
            vel = (p.vel_ned_mps[0], p.vel_ned_mps[1], p.vel_ned_mps[2])
            roll, pitch, yaw = p.roll_rad, p.pitch_rad, p.heading_rad
            on_ground, impact, impacts = p.on_ground, p.last_impact_mps, p.impacts
            airspeed, throttle = p.airspeed_mps, p.throttle
            ground = p.ground_d_m
        lat, lon, alt = self.frame.to_geodetic(*pos)
        return VehicleTruth(
            t_s=self.t_s, lat_deg=lat, lon_deg=lon, alt_amsl_m=alt, alt_rel_m=-pos[2],
            height_agl_m=ground - pos[2], pos_ned_m=pos, vel_ned_mps=vel, roll_rad=roll,
            pitch_rad=pitch, yaw_rad=yaw, armed=fw.armed, landed=fw.landed,
            on_ground=on_ground, mode_name=fw.mode_name, touchdown_speed_mps=impact,
            impacts=impacts, airspeed_mps=airspeed, throttle=throttle,
            battery_v=self.battery.voltage_v, battery_remaining=self.battery.remaining_frac,
            wind_ned_mps=self.wind.ned_mps)
