"""The scenario suite's events (split from :mod:`companion.scenarios`): the failure each
scenario injects at the hover point and the director that adds what depends on what the app
does (a car parks on the chosen site, the pilot's mode switch, a link loss)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from companion.scenario_specs import ELEVATION_SCENARIOS, ScenarioResult
from companion.statemachine import State
from flight.telemetry import FlightMode
from sitl.failures import Failure
from sitl.world import MovingObject


async def _wait(pred: Callable[[], bool], timeout_s: float) -> bool:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        if pred():
            return True
        await asyncio.sleep(0.1)
    return False


def _failure_for(name: str, autopilot: str, t: float, sim: Any) -> list[Any]:

    cells = sim.battery.params.cells
    if name in ("battery_critical", "battery_cold", "pilot_override", "pilot_after_rc_failsafe",
                "site_occupied",
                "occupied_on_landing", "ack_lost",
                "link_loss_landing", "camera_dead", "no_site_in_view") or name in ELEVATION_SCENARIOS:
        out = [Failure.make("battery", t, volt=round(3.40 * cells, 2))]
        if name == "ack_lost":
            out.append(Failure.make("ack_drop", t, pct=100, dur=60))
        return out
    if name == "motor_failure":
        return [Failure.make("motor", t, index=2, mul=0.5)]
    if name == "gps_loss":
        return [Failure.make("gps_loss", t)]
    if name == "autopilot_land":
        if autopilot == "px4":
            return [Failure.make("battery", t, off=1)]
        fw = sim.fw
        for k, v in (("BATT_CRT_VOLT", 10.4), ("BATT_FS_CRT_ACT", 1.0), ("BATT_LOW_TIMER", 2.0)):
            fw.params[k] = v
        return [Failure.make("battery", t, volt=10.2)]
    raise KeyError(name)


async def _touchdown_watch(sim: Any, app: Any) -> tuple[float, float, float, float]:
    """First physical ground contact after the trigger: (t_s, lat, lon, impact speed)."""
    while True:
        tr = sim.truth
        if app.stats.trigger_t_s is not None and (tr.on_ground or tr.landed):
            return (tr.t_s, tr.lat_deg, tr.lon_deg, tr.touchdown_speed_mps)
        await asyncio.sleep(0.05)


def _pilot_switch(autopilot: str, sim: Any, res: ScenarioResult) -> None:
    """The pilot's mode switch (RC): LOITER on ArduPilot, POSCTL on PX4."""
    mode = "LOITER" if autopilot == "ardupilot" else "POSCTL"
    sim.inject(Failure.make("rc_mode", sim.t_s, mode=mode))
    res.notes.append(f"pilot switched to {mode} at sim t={sim.t_s:.1f} s")


async def _director(name: str, autopilot: str, app: Any, sim: Any, world: Any, links: Any,
                    res: ScenarioResult) -> None:
    """Scenario events that depend on what the app does."""

    loop = asyncio.get_running_loop()
    if name == "pilot_override":
        await _wait(lambda: app.stats.first_reposition_t_s is not None, 60)
        await asyncio.sleep(3.0)
        _pilot_switch(autopilot, sim, res)
    elif name == "pilot_after_rc_failsafe":
        # as seen beside a real ArduCopter: RC lost → the firmware's RTL (taken over), RC back
        # ("Radio Failsafe Cleared"), the pilot's switch 0.5 s after the failsafe cleared
        await _wait(lambda: app.stats.first_reposition_t_s is not None, 60)
        await asyncio.sleep(2.0)
        fs_mode = FlightMode.RTL
        sim.inject(Failure.make("rc_loss", sim.t_s, dur=4.0))
        res.notes.append(f"RC lost at sim t={sim.t_s:.1f} s for 4 s")
        await _wait(lambda: app.tracker.state.mode is fs_mode, 10)
        res.notes.append(f"autopilot {fs_mode.value} at sim t={sim.t_s:.1f} s")
        await _wait(lambda: not sim.fw.rc_failsafe_active, 10)
        await asyncio.sleep(0.5)
        _pilot_switch(autopilot, sim, res)
    elif name == "site_occupied":
        await _wait(lambda: app.stats.chosen_site is not None, 60)
        site = app.stats.chosen_site
        v = app.tracker.state.position
        if site is None or v is None:
            return
        # a car drives in from 15 m east of the site at 5 m/s and parks on it
        t_sim = sim.t_s
        lat_s, lon_s = site.lat_deg, site.lon_deg
        n, e = (float(x) for x in world.latlon_to_ned(lat_s, lon_s))
        lat0, lon0 = (float(x) for x in world.ned_to_latlon(n, e + 15.0))
        world.add_object(MovingObject("vehicle", lat0, lon0, (0.0, -5.0), t_sim, t_sim + 3.0,
                                      heading_deg=270.0))
        world.add_object(MovingObject("vehicle", lat_s, lon_s, (0.0, 0.0), t_sim + 3.0,
                                      heading_deg=270.0))
        res.notes.append(f"a car parks on site {site.rank} ({site.class_name}) at sim "
                         f"t={t_sim + 3.0:.1f} s")
    elif name == "occupied_on_landing":
        # the land command is out (DESCENDING, no motion target) and the vehicle is at 6-7 m
        await _wait(lambda: app.machine.state == State.DESCENDING and app.machine.target is None
                    and app.machine.site is not None, 120)
        site = app.machine.site
        if site is None:
            return
        t_sim = sim.t_s
        n, e = (float(x) for x in world.latlon_to_ned(site.lat_deg, site.lon_deg))
        lat0, lon0 = (float(x) for x in world.ned_to_latlon(n, e + 10.0))
        world.add_object(MovingObject("vehicle", lat0, lon0, (0.0, -5.0), t_sim, t_sim + 2.0,
                                      heading_deg=270.0))
        world.add_object(MovingObject("vehicle", site.lat_deg, site.lon_deg, (0.0, 0.0),
                                      t_sim + 2.0, heading_deg=270.0))
        res.notes.append(f"a car parks on site {site.rank} during the landing at sim "
                         f"t={t_sim + 2.0:.1f} s")
    elif name == "link_loss_landing":
        await _wait(lambda: app.machine.state == State.DESCENDING, 90)
        await asyncio.sleep(1.0)
        sim.inject(Failure.make("link_loss", sim.t_s, dur=6))
        res.notes.append(f"link lost for 6 s at sim t={sim.t_s:.1f} s")
    _ = loop
