"""``forcedland demo``: the simulator and the app in one process, closed loop on virtual time.

A seeded procedural world, the simulated autopilot (ArduPilot or PX4 flavour), a GCS link that
flies the mission and the companion app on its own link; the battery goes critical over mixed
terrain and the app lands the aircraft on a site it picked from the synthetic camera. Prints
what happened and where it landed, writes the journal, overlays, GeoJSON, the link .tlog and
the HTML report into the log directory.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.report import write_report
from companion.scenarios import SCENARIOS, ScenarioResult, run_scenario


@dataclass
class DemoResult:
    result: ScenarioResult
    report_path: str | None

    @property
    def ok(self) -> bool:
        return self.result.ok and not self.result.crashed

    def outcome_json(self) -> dict[str, Any]:
        d = self.result.outcome_json()
        d["report"] = self.report_path
        d["touchdown_safe_fraction"] = self.result.touchdown_safe_fraction
        t = self.result.trigger_to_reposition_real_s
        d["trigger_to_reposition_s"] = None if t is None else round(t, 3)
        ts = self.result.trigger_to_reposition_s
        # simulated time (the vision charged at its nominal cost): deterministic
        d["trigger_to_reposition_sim_s"] = None if ts is None else round(ts, 3)
        d["preselected"] = self.result.preselected
        d["wall_s"] = round(self.result.wall_s, 2)
        return d

    def summary(self) -> str:
        r = self.result
        lines = [f"forcedland demo — scenario {r.name} ({SCENARIOS[r.name].description}), "
                 f"autopilot {r.autopilot}, seed {r.seed}"]
        lines += [f"  {n}" for n in r.notes if "\n" not in n]
        lines.append(f"  trigger: {r.trigger or '(none)'}")
        lines.append("  what the GCS was told:")
        lines += [f"    {t}" for t in r.statustexts]
        lines.append(f"  states: {' → '.join(r.states)}")
        if r.touchdown_lat_deg is not None:
            safe = "SAFE" if r.touchdown_safe else "NOT SAFE"
            lines.append(f"  touchdown: {r.touchdown_lat_deg:.7f}, {r.touchdown_lon_deg:.7f} on "
                         f"{r.touchdown_class} ({safe}, footprint "
                         f"{100 * (r.touchdown_safe_fraction or 0):.0f} % safe ground)")
        for k, v in (r.glide or {}).items():  # fixed-wing engine out
            lines.append(f"  {k.replace('_', ' ')}: {v}")
        if r.distance_to_site_m is not None:
            lines.append(f"  distance to the chosen site: {r.distance_to_site_m:.2f} m")
        if r.trigger_to_reposition_real_s is not None:
            how = ("site from the monitoring selection, re-checked on the way" if r.preselected
                   else "site selected from a fresh frame after the trigger")
            lines.append(f"  trigger → first reposition command: "
                         f"{r.trigger_to_reposition_real_s:.3f} s ({how})")
        lines.append(f"  outcome: {r.outcome}{'' if r.ok else '  (NOT as expected)'}; "
                     f"app errors: {r.task_errors}; sim {r.sim_s:.0f} s in {r.wall_s:.1f} s wall")
        lines.append(f"  log: {r.log_dir}")
        if self.report_path:
            lines.append(f"  report: {self.report_path}")
        return "\n".join(lines)


def run_demo(autopilot: str = "ardupilot", seed: int = 1, scenario: str = "battery_critical",
             log_dir: str | None = None, report: bool = True) -> DemoResult:
    if scenario not in SCENARIOS:
        raise SystemExit(f"forcedland demo: unknown scenario {scenario!r}; one of "
                         + ", ".join(SCENARIOS))
    d = Path(log_dir or "forcedland-demo")
    if d.exists():
        for name in ("journal.jsonl", "sites.geojson", "link.tlog", "report.html"):
            (d / name).unlink(missing_ok=True)
        shutil.rmtree(d / "overlays", ignore_errors=True)
    res = run_scenario(scenario, autopilot, seed, d)
    path = None
    if report:
        try:
            path = str(write_report(d))
        except Exception as e:  # noqa: BLE001 - the flight result stands without the page
            res.notes.append(f"report failed: {e}")
    _ = math
    return DemoResult(res, path)
