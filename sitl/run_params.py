"""Sampled dimensions of one closed-loop scenario run (campaigns vary them; see
:func:`companion.scenarios.run_scenario`): wind, failure time and height, sensor noise, link
degradation, combined faults, the world seed, a time limit.

:class:`RunParams` is layered over a scenario: the defaults (``None`` / 0 / ``()``) reproduce
the scenario exactly as the suite runs it. Everything here is pure and seeded: a run is fully
determined by (scenario, autopilot, seed, RunParams, camera size).
"""

from __future__ import annotations

import asyncio
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

from flight.validation import check_range
from sitl.failures import Failure
from sitl.vehicle import WindParams
from sitl.worlds import parse_world_name

# extra faults a run may add on top of its scenario's own failure
COMBINED = ("gps_glitch", "gps_loss", "link_loss", "camera_dead_descent")


@dataclass(frozen=True, slots=True)
class RunParams:
    """Run parameters over a scenario (defaults: the scenario unchanged).

    world: a named world (:mod:`sitl.worlds`): ``procedural`` (default), ``real:tune`` /
    ``real:report`` (real aerial textures), ``dem:<stem>`` (real terrain from a DEM GeoTIFF).
    world_seed: the world's seed [0, 2**31) (None = the run's seed).
    wind_speed_mps: mean wind [0, 25] (None = the scenario's 2 m/s breeze).
    wind_from_deg: direction the mean wind blows from, [0, 360] (None = seeded).
    gust_std_mps: gust 1-sigma per horizontal axis [0, 10] (None = 0.7 m/s).
    failure_delay_s: hover time at the hover point before the failure [0, 120] s.
    failure_agl_m: height of the hover point, i.e. at the failure, [5, 120] m (None = the
    scenario's).
    gps_noise_m / gps_noise_tau_s: Gauss-Markov GPS error, 1-sigma horizontal [0, 20] m and
    correlation time (0, 600] s, whole flight.
    att_noise_deg: Gauss-Markov error of the reported attitude, 1-sigma [0, 10] deg.
    camera_latency_err_s: error of the frame timestamps (true minus assumed latency)
    [-0.3, 0.3] s; camera_jitter_s: white 1-sigma on top [0, 0.1] s.
    packet_loss_pct / ack_loss_pct: from the failure on, [0, 90] % of packets (both ways) /
    [0, 100] % of COMMAND_ACKs dropped.
    combined: extra faults (:data:`COMBINED`): ``gps_glitch`` (position jump of
    ``glitch_m`` [0, 100] m north for 10 s), ``gps_loss`` (GPS off), ``link_loss``
    (``link_loss_s`` [0.1, 120] s), each ``combined_delay_s`` [0, 60] s after the failure;
    ``camera_dead_descent`` (the camera dies when the descent onto the site begins).
    max_sim_s: simulated time limit after the failure [5, 600] s (None = the scenario's).
    """

    world: str = "procedural"
    world_seed: int | None = None
    wind_speed_mps: float | None = None
    wind_from_deg: float | None = None
    gust_std_mps: float | None = None
    failure_delay_s: float = 1.0
    failure_agl_m: float | None = None
    gps_noise_m: float = 0.0
    gps_noise_tau_s: float = 10.0
    att_noise_deg: float = 0.0
    camera_latency_err_s: float = 0.0
    camera_jitter_s: float = 0.0
    packet_loss_pct: float = 0.0
    ack_loss_pct: float = 0.0
    combined: tuple[str, ...] = ()
    glitch_m: float = 8.0
    link_loss_s: float = 6.0
    combined_delay_s: float = 2.0
    max_sim_s: float | None = None

    def __post_init__(self) -> None:
        parse_world_name(self.world)
        if self.world_seed is not None:
            if not isinstance(self.world_seed, int) or isinstance(self.world_seed, bool):
                raise ValueError(f"RunParams.world_seed: want an integer, got "
                                 f"{self.world_seed!r}")
            check_range("RunParams.world_seed", self.world_seed, 0, 2**31 - 1)
        for name, lo, hi, lo_open in _RANGES:
            v = getattr(self, name)
            if v is not None:
                check_range(f"RunParams.{name}", v, lo, hi, lo_open)
        if not isinstance(self.combined, tuple):
            raise ValueError(f"RunParams.combined: want a tuple of names, got "
                             f"{self.combined!r}")
        for c in self.combined:
            if c not in COMBINED:
                raise ValueError(f"RunParams.combined: {c!r} unknown; one of {list(COMBINED)}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunParams:
        """From a parameter dict (unknown keys refused, naming them)."""
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ValueError(f"RunParams: unknown parameter(s) {bad}; known {sorted(names)}")
        kw = dict(d)
        if "combined" in kw:
            kw["combined"] = tuple(kw["combined"])
        return cls(**kw)

    # ------------------------------------------------------------------ what the run uses
    def wind(self, seed: int) -> WindParams:
        """Mean wind + gusts; the defaults are the scenario suite's seeded 2 m/s breeze."""
        to_deg = ((seed * 73) % 360 if self.wind_from_deg is None
                  else (self.wind_from_deg + 180.0) % 360.0)
        spd = 2.0 if self.wind_speed_mps is None else self.wind_speed_mps
        gust = 0.7 if self.gust_std_mps is None else self.gust_std_mps
        return WindParams(mean_ned_mps=(spd * math.cos(math.radians(to_deg)),
                                        spd * math.sin(math.radians(to_deg)), 0.0),
                          gust_std_mps=gust)

    def failures(self, t_fail_s: float) -> list[Failure]:
        """The extra failures of this run (sensor noise from boot, link degradation and
        combined faults from the failure at ``t_fail_s`` on)."""
        out = []
        if self.gps_noise_m > 0:
            out.append(Failure.make("gps_noise", 0.0, sigma=self.gps_noise_m,
                                    tau=self.gps_noise_tau_s))
        if self.att_noise_deg > 0:
            out.append(Failure.make("att_noise", 0.0, sigma=self.att_noise_deg))
        if self.packet_loss_pct > 0:
            out.append(Failure.make("packet_loss", t_fail_s, pct=self.packet_loss_pct))
        if self.ack_loss_pct > 0:
            out.append(Failure.make("ack_drop", t_fail_s, pct=self.ack_loss_pct))
        t_c = t_fail_s + self.combined_delay_s
        if "gps_glitch" in self.combined:
            out.append(Failure.make("gps_glitch", t_c, north=self.glitch_m, dur=10.0))
        if "gps_loss" in self.combined:
            out.append(Failure.make("gps_loss", t_c))
        if "link_loss" in self.combined:
            out.append(Failure.make("link_loss", t_c, dur=self.link_loss_s))
        return out

    def stamp_error(self, seed: int) -> Callable[[], float] | None:
        """Per-frame timestamp error (s) drawn from its own seeded RNG, or None (exact)."""
        if self.camera_latency_err_s == 0.0 and self.camera_jitter_s == 0.0:
            return None
        rng = random.Random(seed * 7907 + 3)
        bias, jit = self.camera_latency_err_s, self.camera_jitter_s
        return lambda: bias + (rng.gauss(0.0, jit) if jit > 0 else 0.0)

    async def events(self, descending: Callable[[], bool], kill_camera: Callable[[], None],
                     now_s: Callable[[], float], notes: list[str]) -> None:
        """Events that depend on what the app does (run as a task after the failure)."""
        if "camera_dead_descent" in self.combined:
            while not descending():
                await asyncio.sleep(0.1)
            kill_camera()
            notes.append(f"camera dead at the start of the descent, sim t={now_s():.1f} s")


_RANGES: tuple[tuple[str, float, float, bool], ...] = (
    ("wind_speed_mps", 0.0, 25.0, False), ("wind_from_deg", 0.0, 360.0, False),
    ("gust_std_mps", 0.0, 10.0, False), ("failure_delay_s", 0.0, 120.0, False),
    ("failure_agl_m", 5.0, 120.0, False), ("gps_noise_m", 0.0, 20.0, False),
    ("gps_noise_tau_s", 0.0, 600.0, True), ("att_noise_deg", 0.0, 10.0, False),
    ("camera_latency_err_s", -0.3, 0.3, False), ("camera_jitter_s", 0.0, 0.1, False),
    ("packet_loss_pct", 0.0, 90.0, False), ("ack_loss_pct", 0.0, 100.0, False),
    ("glitch_m", 0.0, 100.0, False), ("link_loss_s", 0.1, 120.0, False),
    ("combined_delay_s", 0.0, 60.0, False), ("max_sim_s", 5.0, 600.0, False),
)
