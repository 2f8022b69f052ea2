"""Application configuration: TOML (``tomllib``) into frozen dataclasses.

Every field declares its unit and allowed range in ``metadata`` (``range=(lo, hi)`` or
``choices=(...)``); :func:`_check` runs in ``__post_init__`` of each section, so a bad value is
refused at start with the key, the value and the allowed range (:class:`ConfigError`). Unknown
keys are refused too (a typo must not silently fall back to a default).

Defaults are for a small quadcopter (≈1.5 kg, 3S/4S LiPo, nadir camera). ``defaults_toml()``
prints a TOML document that :func:`load_config` reads back to the same :class:`AppConfig`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib


class ConfigError(ValueError):
    """A configuration value outside what is allowed. ``key`` is dotted (``vehicle.kind``)."""

    def __init__(self, key: str, value: object, allowed: str) -> None:
        self.key = key
        self.value = value
        self.allowed = allowed
        super().__init__(f"config {key} = {value!r} is not allowed: expected {allowed}")


def _f(default: Any, lo: float | None = None, hi: float | None = None, unit: str = "",
       doc: str = "", choices: tuple[Any, ...] | None = None) -> Any:
    md: dict[str, Any] = {"unit": unit, "doc": doc}
    if lo is not None or hi is not None:
        md["range"] = (lo, hi)
    if choices is not None:
        md["choices"] = choices
    if isinstance(default, (list, tuple)):
        return field(default=tuple(default), metadata=md)
    return field(default=default, metadata=md)


def _allowed(md: Any, ftype: str) -> str:
    if "choices" in md:
        what = "a list of" if ftype.startswith("tuple") else "one of"
        return f"{what} " + ", ".join(repr(c) for c in md["choices"])
    if ftype == "bool":
        return "true or false"
    if "range" in md:
        lo, hi = md["range"]
        unit = f" {md['unit']}" if md.get("unit") else ""
        if ftype.startswith("tuple"):
            return f"a list of numbers in [{lo}, {hi}]{unit}"
        kind = "an integer" if ftype == "int" else "a number"
        return f"{kind} in [{lo}, {hi}]{unit}"
    return ftype


def _check(obj: Any, section: str) -> None:
    """Validate every field of the section dataclass ``obj`` against its metadata."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        key = f"{section}.{f.name}"
        md = f.metadata
        ftype = str(f.type)
        if ftype == "bool":
            if not isinstance(v, bool):
                raise ConfigError(key, v, "true or false")
            continue
        if ftype == "str" and not isinstance(v, str):
            raise ConfigError(key, v, "a string")
        if "choices" in md:
            vals_c = v if isinstance(v, tuple) else (v,)
            if any(x not in md["choices"] for x in vals_c):
                raise ConfigError(key, v, _allowed(md, ftype))
        if "range" in md:
            lo, hi = md["range"]
            vals = v if isinstance(v, tuple) else (v,)
            if isinstance(v, tuple) and not v and ftype.startswith("tuple"):
                continue
            for x in vals:
                if isinstance(x, bool) or not isinstance(x, (int, float)):
                    raise ConfigError(key, v, _allowed(md, ftype))
                if ftype == "int" and not isinstance(x, int):
                    raise ConfigError(key, v, _allowed(md, ftype))
                if not math.isfinite(float(x)) or (lo is not None and x < lo) or (
                    hi is not None and x > hi
                ):
                    raise ConfigError(key, v, _allowed(md, ftype))


class _Section:
    """Base of the config sections: validates every field after ``__init__``."""

    __slots__ = ()

    def __post_init__(self) -> None:
        _check(self, _SECTION_OF[type(self).__name__])


_SECTION_OF = {
    "VehicleConfig": "vehicle",
    "CameraConfig": "camera",
    "TriggerConfig": "triggers",
    "SelectionConfig": "selection",
    "AutopilotConfig": "autopilot",
    "LogConfig": "log",
    "FixedWingConfig": "fixed_wing",
    "FusionConfig": "fusion",  # issue 15
    "TerrainConfig": "terrain",  # issue 15
}


@dataclass(frozen=True, slots=True)
class VehicleConfig(_Section):
    """The airframe."""

    kind: str = _f("multicopter", choices=("multicopter", "fixed_wing"), doc="airframe")
    footprint_length_m: float = _f(2.0, 0.2, 100.0, "m", "landing footprint length")
    footprint_width_m: float = _f(2.0, 0.2, 100.0, "m", "landing footprint width")
    cruise_speed_mps: float = _f(5.0, 0.5, 40.0, "m/s", "ground speed used for reach times")
    max_descent_rate_mps: float = _f(2.0, 0.2, 10.0, "m/s", "descent rate used for reach times")
    glide_ratio: float = _f(8.0, 1.0, 40.0, "", "L/D (fixed-wing only)")
    parachute: bool = _f(False, doc="a parachute is fitted (DO_PARACHUTE)")
    motor_count: int = _f(4, 1, 12, "", "motor outputs SERVO1..N")
    battery_cells: int = _f(0, 0, 14, "", "series cells, 0 = infer from the first voltage")
    critical_flight_time_s: float = _f(90.0, 5.0, 1800.0, "s",
                                       "flight time assumed left after a battery-critical trigger")
    motor_failure_sink_mps: float = _f(3.0, 0.2, 20.0, "m/s",
                                       "sink rate assumed after a motor/thrust failure")
    motor_failure_speed_mps: float = _f(1.0, 0.0, 20.0, "m/s",
                                        "horizontal speed still possible after a motor failure "
                                        "while the motor outputs are not saturated")
    motor_failure_lean_deg: float = _f(
        10.0, 0.0, 30.0, "deg", "tilt the autopilot still gives to steering while its motor "
        "outputs are saturated: ArduCopter 10 (AC_ATTITUDE_CONTROL_ANGLE_LIMIT_MIN), PX4 17.5 "
        "(MPC_THR_XY_MARG 0.3) — 10 for both: with PX4's 17.5 the sitl runs picked farther "
        "sites and landed farther from them; 0: it only drifts")
    motor_failure_aim_off: bool = _f(True, doc="after a motor failure send the vehicle to the "
                                     "site aimed off by its predicted drift")
    motor_failure_reaim_s: float = _f(0.5, 0.0, 10.0, "s", "after a motor failure re-predict "
                                      "the drift and re-send the aimed-off reposition this "
                                      "often (0: aim once)")
    drag_time_s: float = _f(4.0, 0.2, 60.0, "s", "time constant of the velocity levelling off "
                            "(mass / linear drag) used to predict the drift after a thrust loss")


@dataclass(frozen=True, slots=True)
class CameraConfig(_Section):
    """The downward camera."""

    source: str = _f("", doc="V4L2 device, URL, image folder or world:PATH ('' = none)")
    calibration_file: str = _f("", doc="OpenCV calibration YAML/JSON ('' = from hfov_deg)")
    width_px: int = _f(1280, 16, 8192, "px", "frame width")
    height_px: int = _f(720, 16, 8192, "px", "frame height")
    hfov_deg: float = _f(80.0, 10.0, 170.0, "deg", "horizontal field of view")
    mount_roll_deg: float = _f(0.0, -180.0, 180.0, "deg", "mount roll from nadir (0 = nadir)")
    mount_pitch_deg: float = _f(0.0, -180.0, 180.0, "deg", "mount pitch from nadir")
    mount_yaw_deg: float = _f(0.0, -180.0, 180.0, "deg", "mount yaw (0 = image top to nose)")
    latency_s: float = _f(0.03, 0.0, 2.0, "s", "capture-to-timestamp latency")
    capture_pose: bool = _f(True, doc="geolocate at the pose interpolated to each frame's "
                            "capture time (false: the latest attitude, position extrapolated)")
    fps: float = _f(10.0, 0.5, 60.0, "Hz", "frames processed per second")
    dead_after_s: float = _f(2.0, 0.2, 30.0, "s", "no frame for this long = camera dead")


@dataclass(frozen=True, slots=True)
class TriggerConfig(_Section):
    """Trigger thresholds and debounce times."""

    cell_low_v: float = _f(3.6, 2.5, 4.3, "V/cell", "per-cell voltage: low (warning)")
    cell_critical_v: float = _f(3.45, 2.5, 4.3, "V/cell", "per-cell voltage: critical")
    remaining_critical_pct: float = _f(12.0, 0.0, 100.0, "%", "remaining capacity: critical")
    battery_debounce_s: float = _f(2.0, 0.0, 60.0, "s", "battery condition must hold this long")
    thrust_saturation_pwm_us: int = _f(1900, 1000, 2200, "us", "motor output counted saturated")
    thrust_descent_mps: float = _f(0.5, 0.05, 10.0, "m/s", "sink rate with saturated output")
    thrust_debounce_s: float = _f(0.4, 0.0, 10.0, "s", "saturation + sink must hold this long")
    gps_min_fix: int = _f(3, 2, 6, "", "GPS fix type below this = GPS lost")
    gps_debounce_s: float = _f(1.0, 0.0, 30.0, "s", "GPS/EKF condition must hold this long")
    gcs_timeout_s: float = _f(5.0, 0.5, 120.0, "s", "GCS heartbeat age = GCS link lost")
    gcs_loss_forced_landing: bool = _f(False, doc="GCS loss starts a forced landing")
    link_timeout_s: float = _f(2.0, 0.5, 60.0, "s", "autopilot heartbeat age = link lost")
    fence_radius_m: float = _f(0.0, 0.0, 100000.0, "m", "max distance from home, 0 = off")
    fence_max_alt_m: float = _f(0.0, 0.0, 10000.0, "m", "max altitude above home, 0 = off")
    operator_socket: str = _f("/tmp/forcedland.sock", doc="`forcedland trigger` socket path")


@dataclass(frozen=True, slots=True)
class SelectionConfig(_Section):
    """Site selection and the landing procedure."""

    buffer_m: float = _f(1.0, 0.0, 50.0, "m", "safety buffer around obstacles")
    max_sites: int = _f(5, 1, 20, "", "sites kept per selection")
    min_suitability: float = _f(0.2, 0.0, 1.0, "", "sites below are ignored")
    allow_relaxed: bool = _f(True, doc="accept sites found with relaxed edge thresholds")
    exclude_classes: tuple[str, ...] = _f(
        ("building", "road"), doc="never land on sites classified as these (people first)",
        choices=("grass", "trees", "water", "road", "building", "bare_soil", "vegetation",
                 "other", "unclassified"))
    reverify_agl_m: tuple[float, ...] = _f((15.0, 8.0), 1.0, 200.0, "m",
                                           "heights above ground to re-check the site")
    arrival_radius_m: float = _f(1.0, 0.1, 20.0, "m", "horizontal distance counted as arrived")
    arrival_speed_mps: float = _f(0.6, 0.05, 5.0, "m/s", "ground speed counted as stopped")
    progress_timeout_s: float = _f(8.0, 1.0, 120.0, "s", "no progress for this long = stalled")
    search_step_m: float = _f(6.0, 0.5, 50.0, "m", "fallback search: the shortest step of "
                              "its square spiral")
    search_step_agl_frac: float = _f(0.5, 0.0, 2.0, "m/m", "fallback search: step per m above "
                                     "ground (at 40 m a 20 m step: the view moves by about half "
                                     "its width; 6 m steps there never left a car park)")
    search_climb_m: float = _f(2.0, 0.0, 20.0, "m", "fallback search: climb per try")
    search_max_agl_m: float = _f(25.0, 2.0, 500.0, "m", "fallback search: altitude ceiling")
    search_max_tries: int = _f(6, 0, 100, "", "fallback search tries before landing in place")
    time_margin_s: float = _f(10.0, 0.0, 600.0, "s", "reserve kept when judging reachability")
    min_agl_m: float = _f(4.0, 0.5, 100.0, "m", "below this AGL vision is not used")
    preselect_hz: float = _f(1.0, 0.0, 30.0, "Hz",
                             "site selection while monitoring (0 = only after a trigger)")
    preselect_max_age_s: float = _f(2.0, 0.1, 30.0, "s",
                                    "a monitoring selection this fresh is used at a trigger")
    last_resort_classes: tuple[str, ...] = _f(
        ("water", "trees"), doc="sites most likely of these classes are taken only when "
        "nothing else is left (no search possible)",
        choices=("grass", "trees", "water", "road", "building", "bare_soil"))
    last_resort_prob: float = _f(0.5, 0.0, 1.0, "",
                                 "summed class probability of last_resort_classes that makes "
                                 "a site a last resort")
    max_unsafe_prob: float = _f(0.3, 0.0, 1.0, "",
                                "sites whose road + building probability (averaged over the "
                                "frames that saw them) is above this are dropped")
    confirm_frames: int = _f(3, 1, 50, "", "frames seeing a site free for full confirmation "
                             "credit in the ranking")
    memory_radius_m: float = _f(1.5, 0.2, 20.0, "m",
                                "detections this close on the ground are the same site")
    memory_max_age_s: float = _f(20.0, 0.5, 600.0, "s",
                                 "a site not seen for this long is forgotten")
    distance_scale_m: float = _f(50.0, 1.0, 10000.0, "m",
                                 "ranking: score / (1 + distance / this) — nearer is better")
    margin_ref_m: float = _f(3.0, 0.1, 1000.0, "m",
                             "ranking: free margin around a site that earns full credit; "
                             "score x (1 + margin_weight x min(margin, this) / this), so a site "
                             "with more room wins over a slightly nearer one (both reachable)")
    margin_weight: float = _f(1.0, 0.0, 10.0, "", "weight of the free-margin credit")
    occupied_radius_m: float = _f(4.0, 0.0, 100.0, "m",
                                  "a remembered site this close to one found occupied in the "
                                  "latest frame is no candidate either (a parked car, a person "
                                  "walking, a vehicle moving among the sites)")
    surroundings: bool = _f(True, doc="judge each site by what lies around it (hazards in "
                            "the ring, margins by class, roofs; vision.surroundings, issue 16). "
                            "Off, beside the real ArduCopter over a mosaic of held-out real "
                            "textures (tests/test_firmware_real_worlds.py) the app landed on an "
                            "asphalt car park and twice on a flat roof; on, all three on safe "
                            "ground")
    lowalt_verify_agl_m: float = _f(10.0, 0.0, 200.0, "m",
                                    "below this a site re-check looks at the frame at the "
                                    "resolution the site was confirmed with from higher up "
                                    "(site memory), not the close-up's own (0 = off)")


@dataclass(frozen=True, slots=True)
class AutopilotConfig(_Section):
    """The autopilot and the link to it."""

    kind: str = _f("auto", choices=("auto", "px4", "ardupilot"), doc="firmware adapter")
    connect: str = _f("tcpout://127.0.0.1:5760", doc="connection URL")
    signing_key: str = _f("", doc="MAVLink 2 signing key (hex, 64 chars) or ''")
    command_timeout_s: float = _f(1.5, 0.1, 30.0, "s", "wait for a COMMAND_ACK")
    command_retries: int = _f(3, 0, 10, "", "resend count when no ACK arrives")
    take_over_failsafe: bool = _f(True, doc="take over the autopilot's own LAND/RTL failsafe")
    control_hz: float = _f(10.0, 1.0, 50.0, "Hz", "state-machine tick rate")


@dataclass(frozen=True, slots=True)
class FusionConfig(_Section):
    """Capture-time pose fusion and site refinement over frames (issue 15)."""

    enabled: bool = _f(True, doc="position at capture time from the fusion filter "
                       "(flight.fusion, covariance grows without GPS); false: raw samples")
    refine_sites: bool = _f(False, doc="one track per ground site over frames: position from "
                            "the multi-ray intersection, 95 % ellipse shrinking with views; "
                            "sites whose ellipse exceeds their margin are not flown to (always "
                            "on when [terrain] dem_file is set); false: each frame's sites "
                            "stand alone. Off by default: on, the suite's occupied_on_landing "
                            "(PX4, seed 1) landed on the car that parked on the site during "
                            "the land, where off it re-checks, takes site 2 and lands safe")
    gps_h_sigma_m: float = _f(1.0, 0.01, 100.0, "m", "correlated horizontal error of the "
                              "autopilot's GPS-aided position (1-sigma)")
    gps_tau_s: float = _f(30.0, 0.1, 3600.0, "s", "its correlation time")
    pixel_sigma_px: float = _f(1.5, 0.1, 50.0, "px", "1-sigma of a site centre in the image")
    track_radius_m: float = _f(1.5, 0.1, 50.0, "m", "a detection this close to a track's "
                               "point on the ground is that track (at most "
                               "selection.memory_radius_m: sites the finder tells apart stay "
                               "apart)")


@dataclass(frozen=True, slots=True)
class TerrainConfig(_Section):
    """Depth evidence: a DEM (GeoTIFF) under the flight area (issue 15)."""

    dem_file: str = _f("", doc="GeoTIFF DEM (heights m AMSL), read once at start in tiles "
                       "('' = no DEM: flat ground at the home/rangefinder height)")
    dem_sigma_m: float = _f(0.5, 0.0, 100.0, "m", "1-sigma of a DEM height")
    max_slope_deg: float = _f(12.0, 1.0, 45.0, "deg", "steepest ground a site may have")
    max_roughness_m: float = _f(0.15, 0.01, 5.0, "m", "largest height deviation from the "
                                "site's fitted plane")
    max_step_m: float = _f(1.0, 0.0, 50.0, "m", "a site on a surface standing more than this "
                           "above the ground around it (a flat roof) is refused (0 = no check)")


@dataclass(frozen=True, slots=True)
class LogConfig(_Section):
    """Where the decision journal, overlays and the link's .tlog go."""

    log_dir: str = _f("forcedland-logs", doc="directory (created)")
    overlays: bool = _f(True, doc="write an overlay PNG per selection")
    max_overlays: int = _f(200, 0, 100000, "", "overlay PNG count limit")


@dataclass(frozen=True, slots=True)
class FixedWingConfig(_Section):
    """The fixed-wing glide after an engine failure (``vehicle.kind = "fixed_wing"``, issue 17).
    Defaults: the sitl / ArduPlane SITL "plane" airframe (fitted: best glide 11 m/s, L/D 4.7)."""

    best_glide_mps: float = _f(11.0, 3.0, 80.0, "m/s", "best-glide airspeed")
    glide_ratio: float = _f(4.7, 1.5, 60.0, "", "still-air L/D at best glide")
    polar_a: float = _f(0.00148, 0.0, 1.0, "s^2/m^2", "sink polar a·V³ (0 = not known)")
    polar_b: float = _f(4.08, 0.0, 100.0, "m^2/s^2", "sink polar b/V (0 = not known)")
    max_glide_mps: float = _f(16.0, 3.0, 80.0, "m/s", "fastest speed flown into a wind")
    bank_deg: float = _f(
        25.0, 5.0, 60.0, "deg", "effective bank angle of planned turns: the real ArduPlane "
        "SITL plane at best glide commands 31-36 deg but turns at 21-23 deg/s (~29 m radius, "
        "2.55 m/s sink at 11.3 m/s), which is a 25 deg coordinated turn")
    reserve_m: float = _f(10.0, 0.0, 500.0, "m", "height kept for the approach")
    speed_excess_frac: float = _f(
        -1.5, -3.0, 1.0, "", "speed above best glide as height: × (v² − V²)/2g (< 0: the "
        "slowing-down in the autopilot's gliding mode costs height; sitl 17.9 → 11 m/s: −1.6)")
    strip_length_m: float = _f(40.0, 10.0, 2000.0, "m", "landing strip length")
    strip_width_m: float = _f(15.0, 2.0, 100.0, "m", "landing strip width")
    runout_m: float = _f(20.0, 0.0, 1000.0, "m", "roll-out beyond the strip")
    max_crosswind_mps: float = _f(6.0, 0.0, 30.0, "m/s", "strips with more crosswind refused")
    aim_margin_m: float = _f(20.0, 0.0, 500.0, "m", "touchdown aim past the strip's near end")
    flare_float_m: float = _f(
        30.0, -100.0, 300.0, "m", "how far past the glide path's ground point the touchdown "
        "comes in still air (the mission's NAV_LAND goes this much short of the touchdown "
        "aim): the flare's float; fitted with float_headwind_s on the sitl dev seeds 1-18 "
        "(touchdown vs the predicted ground point: +30 m median in still air, -11 m at a "
        "4-5 m/s headwind); ArduPlane flares LAND_FLARE_SEC (3 s) above the ground")
    float_headwind_s: float = _f(
        8.0, 0.0, 30.0, "s", "the float shortens by this × the headwind on the final (m/s): "
        "into the wind the touchdown came short of the still-air float (dev seeds 1-18)")
    final_min_m: float = _f(50.0, 30.0, 3000.0, "m", "shortest final leg")
    loiter_radius_m: float = _f(40.0, 20.0, 1000.0, "m", "smallest loiter radius")
    loiter_radius_max_m: float = _f(120.0, 20.0, 2000.0, "m", "largest loiter radius tried")
    wp_radius_m: float = _f(50.0, 1.0, 500.0, "m", "autopilot waypoint radius (WP_RADIUS)")
    replan_period_s: float = _f(3.0, 0.5, 60.0, "s", "re-plan from the energy state this often")
    exit_margin_m: float = _f(
        3.0, 0.0, 50.0, "m", "height left over at the aim point when the loiter is left (the "
        "jump's latency and the model's error: long beats short)")
    long_margin_m: float = _f(
        8.0, 1.0, 200.0, "m", "a plan that would leave more height than this over at the aim "
        "point (landing long) is re-made for the same strip when a fresh plan fits better")
    new_strip_margin_m: float = _f(
        10.0, 0.0, 200.0, "m", "least reach margin of a strip taken in a re-plan instead of "
        "the one in force (a strip 2 m in reach is out of reach after a few metres of error)")
    throttle_servo: int = _f(3, 0, 16, "", "SERVO_OUTPUT_RAW channel of the throttle (0 = none)")


@dataclass(frozen=True, slots=True)
class AppConfig:
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    triggers: TriggerConfig = field(default_factory=TriggerConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    log: LogConfig = field(default_factory=LogConfig)
    fixed_wing: FixedWingConfig = field(default_factory=FixedWingConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)  # issue 15
    terrain: TerrainConfig = field(default_factory=TerrainConfig)  # issue 15

    def __post_init__(self) -> None:
        t = self.triggers
        if t.cell_critical_v >= t.cell_low_v:
            raise ConfigError("triggers.cell_critical_v", t.cell_critical_v,
                              f"below triggers.cell_low_v ({t.cell_low_v})")
        s = self.selection
        fw = self.fixed_wing
        if fw.loiter_radius_max_m < fw.loiter_radius_m:
            raise ConfigError("fixed_wing.loiter_radius_max_m", fw.loiter_radius_max_m,
                              f"at least fixed_wing.loiter_radius_m ({fw.loiter_radius_m})")
        if fw.max_glide_mps < fw.best_glide_mps:
            raise ConfigError("fixed_wing.max_glide_mps", fw.max_glide_mps,
                              f"at least fixed_wing.best_glide_mps ({fw.best_glide_mps})")
        if any(h > s.search_max_agl_m * 10 for h in s.reverify_agl_m):
            raise ConfigError("selection.reverify_agl_m", s.reverify_agl_m,
                              "heights not above 10 × search_max_agl_m")
        key = self.autopilot.signing_key
        if key and (len(key) != 64 or any(c not in "0123456789abcdefABCDEF" for c in key)):
            raise ConfigError("autopilot.signing_key", "<hidden>", "'' or 64 hex characters")


_SECTIONS: dict[str, type] = {
    "vehicle": VehicleConfig,
    "camera": CameraConfig,
    "triggers": TriggerConfig,
    "selection": SelectionConfig,
    "autopilot": AutopilotConfig,
    "log": LogConfig,
    "fixed_wing": FixedWingConfig,
    "fusion": FusionConfig,
    "terrain": TerrainConfig,
}



def config_from_dict(data: dict[str, Any]) -> AppConfig:
    """Build an :class:`AppConfig` from parsed TOML; unknown sections/keys are refused."""
    sections: dict[str, Any] = {}
    for name, body in data.items():
        if name not in _SECTIONS:
            raise ConfigError(name, body, "a section among " + ", ".join(_SECTIONS))
        if not isinstance(body, dict):
            raise ConfigError(name, body, "a table")
        cls = _SECTIONS[name]
        known = {f.name: f for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        for k, v in body.items():
            if k not in known:
                raise ConfigError(f"{name}.{k}", v, "a key among " + ", ".join(known))
            if isinstance(v, list):
                v = tuple(v)
            if str(known[k].type) == "float" and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            kwargs[k] = v
        sections[name] = cls(**kwargs)
    return AppConfig(**sections)


def load_config(path: str | Path | None) -> AppConfig:
    """Read a TOML file (``None`` → defaults). Raises :class:`ConfigError` on a bad value."""
    if path is None:
        return AppConfig()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(p), "<file>", f"valid TOML ({e})") from e
    except OSError as e:
        raise ConfigError(str(p), "<file>", f"a readable file ({e})") from e
    return config_from_dict(data)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def to_toml(cfg: AppConfig) -> str:
    """The configuration as a commented TOML document (reads back with :func:`load_config`)."""
    lines = ["# forcedland configuration (units and allowed ranges in the comments)", ""]
    for name in _SECTIONS:
        sec = getattr(cfg, name)
        lines.append(f"[{name}]")
        for f in dataclasses.fields(sec):
            md = f.metadata
            comment = md.get("doc", "")
            allowed = _allowed(md, str(f.type))
            lines.append(f"# {comment} — {allowed}" if comment else f"# {allowed}")
            lines.append(f"{f.name} = {_toml_value(getattr(sec, f.name))}")
        lines.append("")
    return "\n".join(lines)


def defaults_toml() -> str:
    return to_toml(AppConfig())
