"""What one app run did, for the scenario scoring, the demo summary and the bench, and the\njournal's ``track`` and ``touchdown`` records (pure)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from companion.decision.model import CandidateSite, State
from companion.triggers import TriggerEvent
from flight.geodesy import horizontal_m
from flight.telemetry import VehicleState


@dataclass
class AppStats:
    """What happened, for the scenario scoring and the demo summary."""

    task_errors: int = 0
    errors: list[str] = field(default_factory=list)
    trigger: TriggerEvent | None = None
    trigger_t_s: float | None = None
    first_command_t_s: float | None = None
    first_command: str = ""
    first_reposition_t_s: float | None = None
    # wall-clock CPU time of the chain trigger → first command (on virtual time the vision
    # is charged as a nominal duration; this is what it really took on this machine)
    trigger_wall_s: float | None = None
    first_command_wall_s: float | None = None
    charged_at_trigger_s: float = 0.0
    charged_at_command_s: float = 0.0
    yield_t_s: float | None = None
    pilot_change_t_s: float | None = None
    commands_after_yield: int = 0
    touchdown: dict[str, Any] | None = None
    chosen_site: CandidateSite | None = None
    states: list[tuple[float, str]] = field(default_factory=list)
    selections: int = 0
    vision_wall_s: list[float] = field(default_factory=list)
    # the trigger was answered from the monitoring selection (not a fresh frame)
    preselected: bool = False


def track_data(st: VehicleState, state: State, truth: dict[str, Any] | None
               ) -> dict[str, Any] | None:
    """A ``track`` record: where the vehicle is, its mode and battery, the machine state (and
    the simulator's truth); None without a position."""
    p = st.position
    if p is None:
        return None
    data: dict[str, Any] = {"lat_deg": p.lat_deg, "lon_deg": p.lon_deg,
                            "alt_rel_m": p.alt_rel_m, "mode": st.mode, "state": state}
    if st.battery is not None:
        data["battery_v"] = st.battery.voltage_v
    if truth is not None:
        data["truth"] = truth
    return data


def touchdown_data(lat_deg: float, lon_deg: float, site: CandidateSite | None,
                   states: list[tuple[float, str]], truth: dict[str, Any] | None
                   ) -> dict[str, Any]:
    """A ``touchdown`` record: the state it came from (``via``), the chosen site and the
    distance to it, m (and the simulator's truth)."""
    data: dict[str, Any] = {"via": states[-2][1] if len(states) > 1 else ""}
    if site is not None:
        data["site_rank"] = site.rank
        data["site_class"] = site.class_name
        data["distance_to_site_m"] = horizontal_m(lat_deg, lon_deg, site.lat_deg, site.lon_deg)
    if truth is not None:
        data["truth"] = truth
    return data
