"""Fixed-wing engine-out: detection latency on the real ArduPlane recordings (and the false
triggers on the nominal copter / PX4 recordings), then seeded closed-loop glide landings in the
sitl ArduPlane (:mod:`companion.glide_scenario`: detect, glide switch, plan, mission, AUTO).

Detection: every recording of ``../shared/data/sitl`` is replayed through
:class:`flight.state.StateTracker` and :class:`companion.engine_out.EngineOutDetector` (both
signatures, and the energy signature alone as for a vehicle without rpm telemetry). The latency
is from the SIM_ENGINE_FAIL=4 PARAM_SET (the failure, plane/README.md) to the detection.

Glide landings: ``--runs`` seeded scenarios (seed i: height 100/200/400 m AGL, wind 0/5/10 m/s
from a random direction, strip near (0.25 of the footprint) or far (0.6)), each flown by the app
and by the naive straight-in mission (THR_MAX 100, DO_LAND_START + NAV_LAND, as in
glide_naive_mission.tlog). Errors are from the aim point along the landing heading; "safe" =
stopped on the strip with < 3 m/s at touchdown; "reachable" = the planner found a plan.

Usage: ``python bench/glide.py [--data ../shared/data/sitl] [--runs 30]``. Last line:
``safe_rate=… reachable_rate=… along_err_m_p50=… cross_err_m_p50=… heading_err_deg_p50=…
detect_s_p50=… naive_along_err_m_p50=… real_detect_s_p50=… false_triggers=…``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import random  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_BENCH = os.path.join(_ROOT, "bench")
sys.path[:] = [_ROOT] + [p for p in sys.path if os.path.abspath(p or ".") not in (_ROOT, _BENCH)]

import numpy as np  # noqa: E402

from companion.engine_out import (  # noqa: E402
    MESSAGE_IDS,
    EngineOutDetector,
    EngineOutParams,
)
from companion.glide_scenario import GlideScenario, run_scenario  # noqa: E402
from flight.state import StateTracker, tlog_messages  # noqa: E402
from flight.tlog import iter_tlog  # noqa: E402

FAILURES = ["plane_engine_out.tlog", "plane/glide_naive_mission.tlog",
            "plane/glide_thr_max_0.tlog", "plane/guided_engine_out.tlog",
            "plane/glide_wind.tlog"]
NOMINAL = ["nominal.tlog", "battery_failsafe.tlog", "companion_takeover.tlog", "gcs_loss.tlog",
           "gps_loss.tlog", "pilot_override.tlog", "thrust_loss.tlog",
           "px4/px4_nominal.tlog", "px4/px4_battery_failure.tlog",
           "px4/px4_companion_takeover.tlog", "px4/px4_offboard.tlog",
           "px4/px4_pilot_override.tlog"]


def replay(path: Path, detectors: dict[str, EngineOutDetector]) -> tuple[float | None, dict]:
    """(failure time s from the first record or None, {name: (detection t s from first, ev)})."""
    t0 = next(iter_tlog(path)).t_s
    tr = StateTracker()
    t_fail = None
    hits: dict[str, tuple[float, object]] = {}
    for t, m in tlog_messages(path, MESSAGE_IDS | {23}):
        if m.get_type() == "PARAM_SET":
            if m.param_id == "SIM_ENGINE_FAIL" and m.param_value == 4 and t_fail is None:
                t_fail = t - t0
            continue
        if not tr.update(m, t):
            continue
        st = tr.state
        for name, d in detectors.items():
            ev = d.update(st)
            if ev is not None and name not in hits:
                hits[name] = (ev.t_s - t0, ev)
    return t_fail, hits


def detection(data: Path) -> tuple[list[float], list[float], int]:
    print("== detection on the real recordings (latency from SIM_ENGINE_FAIL=4)")
    print(f"{'recording':34s} {'fail s':>7s} {'both s':>7s} {'by':>6s} {'energy s':>8s}  detail")
    both, energy = [], []
    for name in FAILURES:
        t_fail, hits = replay(data / name, {
            "both": EngineOutDetector(), "energy": EngineOutDetector(EngineOutParams(use_rpm=False))})
        assert t_fail is not None, name
        lb = hits["both"][0] - t_fail if "both" in hits else float("nan")
        le = hits["energy"][0] - t_fail if "energy" in hits else float("nan")
        both.append(lb)
        energy.append(le)
        ev = hits["both"][1] if "both" in hits else None
        print(f"{name:34s} {t_fail:7.2f} {lb:7.2f} {getattr(ev, 'source', '-'):>6s} {le:8.2f}  "
              f"{getattr(ev, 'detail', 'not detected')}")
    false = 0
    print(f"{'nominal / copter recording':34s} {'gated':>7s} {'ungated':>8s}")
    for name in NOMINAL:
        path = data / name
        if not path.exists():
            continue
        _tf, hits = replay(path, {
            "gated": EngineOutDetector(),
            "ungated": EngineOutDetector(EngineOutParams(require_fixed_wing=False))})
        g = f"{hits['gated'][0]:.1f}" if "gated" in hits else "-"
        u = f"{hits['ungated'][0]:.1f}" if "ungated" in hits else "-"
        note = "  (a real copter motor failure: fires ungated)" if name == "thrust_loss.tlog" else ""
        if name != "thrust_loss.tlog":
            false += len(hits)
        print(f"{name:34s} {g:>7s} {u:>8s}{note}")
    return both, energy, false


def scenario(i: int) -> GlideScenario:
    rng = random.Random(1000 + i)
    return GlideScenario(seed=i, height_m=(100.0, 200.0, 400.0)[i % 3],
                         wind_mps=(0.0, 5.0, 10.0)[(i // 3) % 3],
                         wind_from_deg=rng.uniform(0.0, 360.0),
                         site_frac=(0.25, 0.6)[(i // 9) % 2])


def glides(runs: int) -> dict[str, float]:
    print(f"== closed-loop glide landings in the sitl ArduPlane ({runs} seeded runs)")
    print(f"{'seed':>4s} {'h m':>5s} {'wind':>5s} {'frac':>5s} {'det s':>6s} {'along':>7s} "
          f"{'cross':>6s} {'hdg':>6s} {'vz':>5s} safe  naive_along")
    res, naive = [], []
    for i in range(runs):
        sc = scenario(i)
        r = run_scenario(sc)
        n = run_scenario(dataclasses.replace(sc, strategy="naive"))
        res.append(r)
        naive.append(n)
        def f(x: float | None, w: int = 7) -> str:
            return f"{x:{w}.1f}" if x is not None else f"{'-':>{w}s}"
        print(f"{i:4d} {sc.height_m:5.0f} {sc.wind_mps:5.1f} {sc.site_frac:5.2f} "
              f"{r.detect_latency_s or float('nan'):6.2f} {f(r.touchdown_along_err_m)} "
              f"{f(r.touchdown_cross_err_m, 6)} {f(r.touchdown_heading_err_deg, 6)} "
              f"{f(r.touchdown_vspeed_mps, 5)} {str(r.safe):5s} {f(n.touchdown_along_err_m)}"
              + ("" if r.laps is not None else f"  {r.detail}"), flush=True)
    flown = [r for r in res if r.touchdown_along_err_m is not None]
    nflown = [abs(n.touchdown_along_err_m) for n in naive if n.touchdown_along_err_m is not None]
    def med(xs: list[float]) -> float:
        return float(np.median(xs)) if xs else float("nan")
    return {
        "safe_rate": sum(r.safe for r in res) / len(res),
        "reachable_rate": len(flown) / len(res),
        "along_err_m_p50": med([abs(r.touchdown_along_err_m or 0.0) for r in flown]),
        "cross_err_m_p50": med([abs(r.touchdown_cross_err_m or 0.0) for r in flown]),
        "heading_err_deg_p50": med([abs(r.touchdown_heading_err_deg or 0.0) for r in flown]),
        "detect_s_p50": med([r.detect_latency_s for r in res if r.detect_latency_s is not None]),
        "naive_along_err_m_p50": med(nflown),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(_ROOT).parent / "shared" / "data" / "sitl")
    ap.add_argument("--runs", type=int, default=30)
    args = ap.parse_args()
    both, energy, false = detection(args.data)
    print(f"real recordings: detect_s_p50={np.median(both):.2f} detect_s_max={max(both):.2f} "
          f"detect_energy_s_p50={np.median(energy):.2f} "
          f"detect_energy_s_max={max(energy):.2f} false_triggers={false}")
    g = glides(args.runs)
    print(" ".join(f"{k}={v:.2f}" for k, v in g.items())
          + f" real_detect_s_p50={np.median(both):.2f} false_triggers={false}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
