"""The scenario suite's table and scores (split from :mod:`companion.scenarios`, which
re-exports every name here): :class:`ScenarioSpec` per scenario in :data:`SCENARIOS`, the
elevation scenarios of issue 15 in :data:`ELEVATION_SCENARIOS` (run with ``depth=True`` /
``False``; kept apart so the suite and the campaigns that iterate :data:`SCENARIOS` are not
changed by them), :class:`ScenarioResult` and :func:`summarise`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SAFE_FRACTION_MIN = 0.95


@dataclass(frozen=True, slots=True)
class ScenarioSpec:
    name: str
    description: str
    landing: bool = True  # the app should pick a site and land on it: counts for safe rate
    outcome: str = "landed"  # the one outcome expected on every seed ...
    outcome_by_seed: tuple[tuple[int, str], ...] = ()  # ... but these
    # with sampled parameters (a campaign's wind, noise, timing) the outcome is not fixed by
    # the seed: these others also count as surviving the fault
    also_survives: tuple[str, ...] = ()
    hover_agl_m: float = 30.0
    site_dist_m: tuple[float, float] = (4.0, 14.0)  # nearest safe footprint from the hover point
    max_sim_s: float = 150.0  # after the failure
    # site selection while monitoring (the trigger reuses a fresh monitoring selection);
    # False: the app selects from scratch after the trigger
    preselect: bool = True
    # the autopilot flavours the scenario runs on (the sitl plane is ArduPilot-only)
    autopilots: tuple[str, ...] = ("ardupilot", "px4")
    # issue 15: an elevation scene of sitl.world.scenes (the world and the hover point are the
    # scene's); "" = the procedural world with the hover point from the labels
    scene: str = ""

    def expected(self, seed: int) -> str:
        """The outcome this scenario must end in on ``seed`` (the suite's own runs)."""
        return dict(self.outcome_by_seed).get(seed, self.outcome)

    def survived(self, outcome: str, seed: int, sampled: bool) -> bool:
        """The suite's runs: exactly :meth:`expected`; a campaign's sampled runs: that or one
        of ``also_survives``."""
        return outcome == self.expected(seed) or (sampled and outcome in self.also_survives)


SCENARIOS: dict[str, ScenarioSpec] = {s.name: s for s in (
    ScenarioSpec("battery_critical", "battery critical over mixed terrain"),
    ScenarioSpec("battery_cold", "battery critical with no monitoring selection: the site is "
                 "picked from scratch after the trigger", preselect=False),
    ScenarioSpec("motor_failure", "one motor at 50 %: the quad sinks in seconds",
                 hover_agl_m=25.0, site_dist_m=(2.0, 7.0), max_sim_s=60.0,
                 outcome="short_of_site", also_survives=("landed", "secondary", "fallback")),
    ScenarioSpec("gps_loss", "GPS lost: no GUIDED without a position, do not fight LAND",
                 landing=False, outcome="fallback", also_survives=("autopilot_landing",)),
    ScenarioSpec("autopilot_land", "the autopilot's battery failsafe is already in LAND: "
                 "take over to a safe site"),
    ScenarioSpec("pilot_override", "pilot flips the mode switch mid-reposition", landing=False,
                 outcome="yielded", site_dist_m=(10.0, 16.0)),
    ScenarioSpec("pilot_after_rc_failsafe", "RC lost mid-reposition (the autopilot's RTL, taken "
                 "over), RC back ('Radio Failsafe Cleared'), the pilot's mode switch 0.5 s later: "
                 "yield for good", landing=False, outcome="yielded", site_dist_m=(10.0, 16.0)),
    ScenarioSpec("site_occupied", "a car parks on the chosen site: re-plan",
                 site_dist_m=(8.0, 16.0)),
    ScenarioSpec("occupied_on_landing", "a car drives onto the site during the final landing "
                 "(below the last re-check height): abort, climb, next site",
                 site_dist_m=(8.0, 16.0)),
    ScenarioSpec("no_site_in_view", "nothing safe in view: climb-and-move search",
                 hover_agl_m=9.0, site_dist_m=(9.0, 14.0)),
    ScenarioSpec("ack_lost", "every COMMAND_ACK lost: commands get through, ACKs do not"),
    ScenarioSpec("link_loss_landing", "telemetry link lost for 6 s mid-descent"),
    ScenarioSpec("camera_dead", "camera dead: land in place and say so", landing=False,
                 outcome="fallback"),
)}


@dataclass
class ScenarioResult:
    name: str
    autopilot: str
    seed: int
    outcome: str = "error"
    ok: bool = False
    landing: bool = True
    touchdown_lat_deg: float | None = None
    touchdown_lon_deg: float | None = None
    touchdown_class: str | None = None
    touchdown_safe: bool | None = None
    touchdown_safe_fraction: float | None = None
    touchdown_speed_mps: float | None = None
    distance_to_site_m: float | None = None
    site: dict[str, Any] | None = None
    trigger: str = ""
    trigger_to_first_command_s: float | None = None
    trigger_to_reposition_s: float | None = None  # simulated time
    trigger_to_reposition_real_s: float | None = None  # with the measured compute time
    preselected: bool = False  # the trigger was answered from a monitoring selection
    first_command: str = ""
    crashed: bool = False
    task_errors: int = 0
    yield_latency_s: float | None = None
    commands_after_yield: int = 0
    repositions_after_trigger: int = 0
    statustexts: list[str] = field(default_factory=list)
    states: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    sim_s: float = 0.0
    wall_s: float = 0.0
    log_dir: str = ""
    vision_ms_p50: float | None = None
    glide: dict[str, Any] | None = None  # fixed-wing engine out: touchdown errors, latency
    # issue 15, elevation scenes: the run had a DEM ([terrain] dem_file); the scene's hazard
    # (roof, bank, hedge) under the touchdown footprint ("" = none); the ground slope there
    depth: bool | None = None
    touchdown_on: str = ""
    touchdown_slope_deg: float | None = None


    def outcome_json(self) -> dict[str, Any]:
        return {
            "scenario": self.name, "autopilot": self.autopilot, "seed": self.seed,
            "outcome": self.outcome, "ok": self.ok,
            "touchdown_lat_deg": self.touchdown_lat_deg,
            "touchdown_lon_deg": self.touchdown_lon_deg,
            "touchdown_class": self.touchdown_class, "touchdown_safe": self.touchdown_safe,
            "distance_to_site_m": _r(self.distance_to_site_m),
            "trigger_to_first_command_s": _r(self.trigger_to_first_command_s),
            "trigger": self.trigger, "crashed": self.crashed, "log_dir": self.log_dir,
            **({} if self.depth is None else {"depth": self.depth,
                                             "touchdown_on": self.touchdown_on}),
            **(self.glide or {}),
        }


def _r(x: float | None, n: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), n)


SCENARIOS.update({s.name: s for s in (
    ScenarioSpec("engine_out", "fixed-wing engine out at 150 m AGL, 5 m/s wind: glide to a "
                 "strip into the wind (loiter down, final, touchdown)", max_sim_s=240.0,
                 autopilots=("ardupilot",)),
    ScenarioSpec("engine_out_low", "fixed-wing engine out at 100 m AGL, no wind",
                 max_sim_s=180.0, autopilots=("ardupilot",)),
    ScenarioSpec("engine_out_high", "fixed-wing engine out at 400 m AGL, 10 m/s wind",
                 max_sim_s=540.0, autopilots=("ardupilot",)),
)})


# issue 15: elevation in the world (sitl.world.scenes); each runs with a DEM and without
ELEVATION_SCENARIOS: dict[str, ScenarioSpec] = {s.name: s for s in (
    ScenarioSpec("roof_lawn", "battery critical over a flat green roof 5 m up that looks like "
                 "the lawn around it", scene="roof_lawn"),
    ScenarioSpec("steep_bank", "battery critical over a grassy bank steeper than the footpad "
                 "limit between two flat fields", scene="steep_bank"),
    ScenarioSpec("hedge", "battery critical over a hedge (a line of bushes) across a field",
                 scene="hedge"),
    ScenarioSpec("hillside", "battery critical over a 10 deg hillside, the ground 12-22 m above "
                 "the home altitude", scene="hillside"),
)}


def spec_of(name: str) -> ScenarioSpec:
    """The spec of a suite or elevation scenario (KeyError naming the known ones)."""
    spec = SCENARIOS.get(name) or ELEVATION_SCENARIOS.get(name)
    if spec is None:
        raise KeyError(f"scenario {name!r}: want one of "
                       f"{sorted(SCENARIOS) + sorted(ELEVATION_SCENARIOS)}")
    return spec


def summarise(results: list[ScenarioResult]) -> dict[str, Any]:
    """The bench's headline numbers over a list of runs."""
    landing_all = [r for r in results if r.landing]
    safe = [r for r in landing_all if r.touchdown_safe]
    # every landing that went for a site, wherever it came down ("landed" is within 2 m of
    # it by definition: counting only those would cap the median)
    errs = [r.distance_to_site_m for r in landing_all if r.distance_to_site_m is not None
            and r.glide is None]  # (a glide's is to its aim point: bench/glide.py's figures)
    errs_mf = [r.distance_to_site_m for r in landing_all
               if r.distance_to_site_m is not None and r.name == "motor_failure"]
    t2c = [r.trigger_to_reposition_real_s for r in results
           if r.trigger_to_reposition_real_s is not None]
    # the same, only where no monitoring selection was reused (site picked from a fresh frame
    # after the trigger: battery_cold, the autopilot LAND take-over, thrust loss, stale ones)
    t2c_scratch = [r.trigger_to_reposition_real_s for r in results
                   if r.trigger_to_reposition_real_s is not None and not r.preselected]
    steer = [r for r in landing_all if r.name != "motor_failure"]
    return {
        "runs": len(results),
        "ok": sum(r.ok for r in results),
        "safe_rate": (len(safe) / len(landing_all)) if landing_all else float("nan"),
        "touchdown_err_m_p50": float(np.median(errs)) if errs else float("nan"),
        "touchdown_err_m_p90": float(np.percentile(errs, 90)) if errs else float("nan"),
        "touchdown_err_motor_m_p50": float(np.median(errs_mf)) if errs_mf else float("nan"),
        "trigger_to_cmd_s_p50": float(np.median(t2c)) if t2c else float("nan"),
        "trigger_to_cmd_scratch_s_p50": (float(np.median(t2c_scratch)) if t2c_scratch
                                         else float("nan")),
        "scratch_runs": len(t2c_scratch),
        # landings in which the aircraft steers normally (all but the motor failure, after
        # which the quad spins and loops ~10 m away as it sinks, like the real one)
        "safe_rate_steerable": (sum(bool(r.touchdown_safe) for r in steer) / len(steer)
                                if steer else float("nan")),
        "crashes": sum(r.crashed for r in results),
        "yield_ok": all((r.yield_latency_s is not None and r.yield_latency_s <= 0.1 + 1e-6
                         and r.commands_after_yield == 0)
                        for r in results if r.name in ("pilot_override",
                                                        "pilot_after_rc_failsafe")),
        # commands that move the vehicle or change its mode, sent after a pilot's change
        "commands_after_yield": sum(r.commands_after_yield for r in results),
    }
