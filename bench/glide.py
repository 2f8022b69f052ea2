"""Fixed-wing engine-out: detection latency on the real ArduPlane recordings (and the false
triggers on the nominal copter / PX4 recordings).

Detection: every recording of ``../shared/data/sitl`` is replayed through
:class:`flight.state.StateTracker` and :class:`companion.engine_out.EngineOutDetector` (both
signatures, and the energy signature alone as for a vehicle without rpm telemetry). The latency
is from the SIM_ENGINE_FAIL=4 PARAM_SET (the failure, plane/README.md) to the detection.

Usage: ``python bench/glide.py [--data ../shared/data/sitl]``. Last line:
``detect_s_p50=… detect_s_max=… detect_energy_s_p50=… detect_energy_s_max=… false_triggers=…``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(_ROOT).parent / "shared" / "data" / "sitl")
    args = ap.parse_args()
    both, energy, false = detection(args.data)
    print(f"detect_s_p50={np.median(both):.2f} detect_s_max={max(both):.2f} "
          f"detect_energy_s_p50={np.median(energy):.2f} detect_energy_s_max={max(energy):.2f} "
          f"false_triggers={false}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
