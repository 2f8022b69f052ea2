"""Fixed-wing engine-out: detection latency on the real ArduPlane recordings (and the false
triggers on the nominal copter / PX4 recordings), then seeded glide landings flown by the app
itself (:mod:`companion.glide_run`: :class:`companion.app.ForcedLandingApp` with
``vehicle.kind = "fixed_wing"`` beside the sitl plane, strips from the synthetic camera).

Detection: every recording of ``../shared/data/sitl`` is replayed through
:class:`flight.state.StateTracker` and :class:`companion.engine_out.EngineOutDetector` (both
signatures, and the energy signature alone as for a vehicle without rpm telemetry). The latency
is from the SIM_ENGINE_FAIL=4 PARAM_SET (the failure, plane/README.md) to the detection.

Glide landings: seeds 101..130 (``SEEDS``; the scenarios were developed on seeds 1 and 2):
engine out at 100 / 200 / 400 m AGL, wind 0 / 5 / 10 m/s (+0.5 m/s gusts) from a seeded
direction, over a seeded world. The app detects, switches to gliding, picks a strip from the
camera, plans, uploads, flies AUTO, leaves the loiter and re-plans. Errors are from the plan's
aim point along its landing heading (first ground contact); "safe" = what it rolled over from
touchdown to the stop is ≥ 95 % safe ground truth and the touchdown < 3 m/s vertically; the
medians are over the runs that flew a strip plan. For comparison, the naive straight-in
mission (THR_MAX 100, DO_LAND_START + NAV_LAND, as in glide_naive_mission.tlog) is flown by
:mod:`companion.glide_scenario` with the same seed, height and wind.

Usage: ``python bench/glide.py [--runs 30] [--autopilot ardupilot] [--no-naive]``. Last line:
``safe_rate=… planned_rate=… along_err_m_p50=… cross_err_m_p50=… heading_err_deg_p50=…
detect_s_p50=… naive_along_err_m_p50=… real_detect_s_p50=… false_triggers=…``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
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
from companion.glide_run import GlideCase, run_glide  # noqa: E402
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


SEEDS = tuple(range(101, 131))  # not the seeds the planner / scenarios were tuned on (1, 2)


def case(seed: int) -> GlideCase:
    """Seed → engine out at 100 / 200 / 400 m AGL, wind 0 / 5 / 10 m/s (direction seeded)."""
    i = seed - SEEDS[0]
    return GlideCase(height_m=(100.0, 200.0, 400.0)[i % 3],
                     wind_mps=(0.0, 5.0, 10.0)[(i // 3) % 3], gust_mps=0.5)


def naive(seed: int, c: GlideCase, wind_from_deg: float) -> float | None:
    """The naive straight-in (THR_MAX 100, DO_LAND_START + NAV_LAND) of glide_scenario, same
    seed, height and wind: |along-track error| from its aim point (None: no touchdown)."""
    r = run_scenario(GlideScenario(seed=seed, height_m=c.height_m, wind_mps=c.wind_mps,
                                   wind_from_deg=wind_from_deg, gust_mps=c.gust_mps,
                                   strategy="naive"))
    return None if r.touchdown_along_err_m is None else abs(r.touchdown_along_err_m)


def oracle_strip_in_reach(r: object, length_m: float = 60.0, width_m: float = 15.0,
                          step_deg: float = 10.0, grid_m: float = 10.0,
                          max_plans: int = 60) -> bool | None:
    """Ground truth: could a strip have been landed? Candidates from the world's label raster
    (``length_m`` × ``width_m`` = the config's strip + run-out, ≥ 95 % safe classes, axes every
    ``step_deg``, centres on a ``grid_m`` grid) — not the app's camera view — planned with
    :func:`companion.glide_plan.choose` from the state at the trigger (the first
    ``glide_plan`` record: position, height, heading, airspeed) in the *true* wind, at best
    glide and at the speed to fly; True when any has a feasible approach (``max_plans`` of
    those in straight-glide reach are planned, spread over their reach margins). None
    without the data."""
    import json
    import math

    import cv2

    from companion.config import AppConfig
    from companion.glide import GlideState, reach_margin_m
    from companion.glide_plan import StripSite, choose
    from companion.glide_run import _world
    from companion.glide_supervisor import (
        glide_params,
        speed_to_fly,
        strip_params,
        strip_params_for,
    )
    from sitl.sim import SimConfig
    from sitl.world import SAFE_CLASSES

    notes = getattr(r, "notes", [])
    log_dir = getattr(r, "log_dir", None)
    centre = next((n for n in notes if n.startswith("world centred at the loiter")), None)
    wind = next((n for n in notes if n.startswith("engine out at")), None)
    if centre is None or wind is None or log_dir is None:
        return None
    la, lo = (float(x.strip(",")) for x in centre.rsplit(" ", 2)[-2:])
    w_mps = float(wind.split("wind ")[1].split()[0])
    w_from = float(wind.split("from ")[1].split()[0])
    rec = None
    for line in (Path(log_dir) / "journal.jsonl").read_text().splitlines():
        x = json.loads(line)
        if x.get("kind") == "glide_plan" and "pos_latlon" in x:
            rec = x
            break
    if rec is None:
        return None
    world = _world(int(getattr(r, "seed", 0)), (la, lo, SimConfig().home[2]))
    k = max(1, int(round(1.0 / world.m_per_px)))  # ~1 m cells
    lab = world.labels
    h, w = lab.shape[0] // k * k, lab.shape[1] // k * k
    safe = np.isin(lab[:h, :w], list(SAFE_CLASSES)).astype(np.float32)
    safe = safe.reshape(h // k, k, w // k, k).mean(axis=(1, 3))
    m = world.m_per_px * k
    to = math.radians(w_from + 180.0)
    wind_ne = (w_mps * math.cos(to), w_mps * math.sin(to))
    pn, pe = world.latlon_to_ned(rec["pos_latlon"][0], rec["pos_latlon"][1])
    gs = GlideState(0.0, (float(pn), float(pe)), float(rec["height_m"]),
                    float(rec["airspeed_now_mps"]), float(rec["heading_deg_now"]), wind_ne)
    cfg = AppConfig()
    base = glide_params(cfg)
    speeds = [base, speed_to_fly(base, w_mps, cfg.fixed_wing.max_glide_mps)]
    sp = strip_params(cfg)
    half = int(math.ceil(math.hypot(length_m, width_m) / m / 2)) + 1
    g = max(1, int(round(grid_m / m)))
    cands: list[tuple[float, StripSite]] = []
    for i in range(int(180 / step_deg)):
        axis = i * step_deg
        u = np.array([math.sin(math.radians(axis)), -math.cos(math.radians(axis))])
        v = np.array([math.cos(math.radians(axis)), math.sin(math.radians(axis))])
        c = np.array([half, half], np.float64)
        corners = [c + su * u * length_m / m / 2 + sv * v * width_m / m / 2
                   for su, sv in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
        ker = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
        cv2.fillPoly(ker, [np.array(corners).round().astype(np.int32)], 1.0)
        ker /= ker.sum()
        frac = cv2.filter2D(safe, -1, ker, borderType=cv2.BORDER_CONSTANT)
        rows, cols = np.nonzero(frac[::g, ::g] >= 0.95)
        n, e = world.px_to_ned(cols * g * k + (k - 1) / 2, rows * g * k + (k - 1) / 2)
        for nn, ee in zip(np.atleast_1d(n), np.atleast_1d(e), strict=True):
            mg = reach_margin_m(gs, (float(nn), float(ee)), base)
            if mg > 0:
                cands.append((mg, StripSite(f"{axis:.0f}", (float(nn), float(ee)), axis,
                                            length_m, width_m)))
    cands.sort(key=lambda c: -c[0])  # spread over the reach: the nearest may have no geometry
    sites = [c[1] for c in cands[::max(1, len(cands) // max_plans)][:max_plans]]
    return any(choose(gs, sites, gp, strip_params_for(sp, gp, w_mps)).plan is not None
               for gp in speeds) if sites else False


def glides(seeds: tuple[int, ...], autopilots: tuple[str, ...], with_naive: bool,
           log_root: Path | None) -> dict[str, float]:
    print(f"== glide landings through the app (forcedland's ForcedLandingApp, sitl plane), "
          f"seeds {seeds[0]}..{seeds[-1]} ({len(seeds)}), autopilots {', '.join(autopilots)}")
    print(f"{'ap':9s} {'seed':>4s} {'h m':>5s} {'wind':>5s} {'det s':>6s} {'along':>7s} "
          f"{'cross':>6s} {'hdg':>6s} {'vz':>5s} {'outcome':14s} safe  naive_along  wall_s  "
          "reach")
    res, nv, reach = [], [], []
    for ap in autopilots:
        for seed in seeds:
            c = case(seed)
            d = log_root / f"{ap}-{seed}" if log_root else None
            r = run_glide(c, seed, ap, d)
            g = r.glide or {}
            res.append(r)
            wind_from = next((float(n.split("from ")[1].split()[0]) for n in r.notes
                              if "wind" in n and "from " in n), 0.0)
            na = naive(seed, c, wind_from) if with_naive and ap == "ardupilot" else None
            if na is not None:
                nv.append(na)
            # a strip plan landed on safe ground had a strip in reach; the others are asked
            # of the ground truth (~30 s a run)
            rc: bool | None = True
            if not (r.outcome == "landed" and r.touchdown_safe):
                try:
                    rc = oracle_strip_in_reach(r)
                except Exception as e:  # noqa: BLE001 - the run stands; its reach is unknown
                    print(f"  oracle failed: {type(e).__name__}: {e}")
                    rc = None
            reach.append(rc)

            def f(x: float | None, w: int = 7) -> str:
                return f"{x:{w}.1f}" if x is not None else f"{'-':>{w}s}"
            why = "" if r.outcome == "landed" else "  " + "; ".join(
                n for n in r.notes if n.startswith("run failed"))[:120]
            print(f"{ap:9s} {seed:4d} {c.height_m:5.0f} {c.wind_mps:5.1f} "
                  f"{f(g.get('detect_latency_s'), 6)} {f(g.get('touchdown_along_err_m'))} "
                  f"{f(g.get('touchdown_cross_err_m'), 6)} "
                  f"{f(g.get('touchdown_heading_err_deg'), 6)} "
                  f"{f(g.get('touchdown_vspeed_mps'), 5)} {r.outcome:14s} "
                  f"{str(bool(r.touchdown_safe)):5s} {f(na, 11)}  {r.wall_s:6.1f}  "
                  f"{'-' if rc is None else 'yes' if rc else 'NONE'}{why}", flush=True)
    flown = [r.glide for r in res if r.glide and r.glide.get("touchdown_along_err_m") is not None]

    def med(xs: list[float]) -> float:
        return float(np.median(xs)) if xs else float("nan")
    outcomes: dict[str, int] = {}
    for r in res:
        outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
    none = [r for r, rc in zip(res, reach, strict=True) if rc is False]
    reachable = [r for r, rc in zip(res, reach, strict=True) if rc is not False]
    print(f"no safe strip in glide reach (ground-truth labels, oracle): {len(none)} runs "
          + ", ".join(f"seed {r.seed} ({r.outcome}, safe {bool(r.touchdown_safe)})" for r in none)
          + "; every run counts in safe_rate, safe_rate_reachable leaves these out")
    return {
        "safe_rate": sum(bool(r.touchdown_safe) for r in res) / len(res),
        "planned_rate": len(flown) / len(res),
        "along_err_m_p50": med([abs(g["touchdown_along_err_m"]) for g in flown]),
        "cross_err_m_p50": med([abs(g["touchdown_cross_err_m"]) for g in flown]),
        "heading_err_deg_p50": med([abs(g["touchdown_heading_err_deg"]) for g in flown]),
        "detect_s_p50": med([r.glide["detect_latency_s"] for r in res
                             if r.glide and r.glide.get("detect_latency_s") is not None]),
        "naive_along_err_m_p50": med(nv),
        "safe_rate_reachable": (sum(bool(r.touchdown_safe) for r in reachable) / len(reachable)
                                if reachable else float("nan")),
        "no_strip_reachable": float(len(none)),
    }


def combine(paths: list[Path], reach_logs: list[Path] | None = None) -> int:
    """The last line over the per-run rows printed by split runs (``--skip``) of this script."""
    rows, real = [], ""
    for p in paths:
        for line in p.read_text().splitlines():
            f = line.split()
            if len(f) >= 12 and f[0] in ("ardupilot", "px4") and f[1].isdigit():
                rows.append(f)
            if line.startswith("real recordings:"):
                real = line
    def num(x: str) -> float | None:
        return None if x == "-" else float(x)
    seeds = sorted({int(f[1]) for f in rows})
    print(f"combined {len(rows)} runs, seeds {seeds[0]}..{seeds[-1]}: {seeds}")
    flown = [f for f in rows if num(f[5]) is not None]

    def med(xs: list[float]) -> float:
        return float(np.median(xs)) if xs else float("nan")
    out = {
        "safe_rate": sum(f[10] == "True" for f in rows) / len(rows),
        "planned_rate": len(flown) / len(rows),
        "along_err_m_p50": med([abs(float(f[5])) for f in flown]),
        "cross_err_m_p50": med([abs(float(f[6])) for f in flown]),
        "heading_err_deg_p50": med([abs(float(f[7])) for f in flown]),
        "detect_s_p50": med([float(f[4]) for f in rows if num(f[4]) is not None]),
        "naive_along_err_m_p50": med([float(f[11]) for f in rows if num(f[11]) is not None]),
    }
    if reach_logs:  # the ground-truth reach asked again (this oracle) from the runs' logs
        import json
        from types import SimpleNamespace
        for f in rows:
            if len(f) > 13 and not (f[9] == "landed" and f[10] == "True"):
                done = [[json.loads(x) for x in j.read_text().splitlines() if '"scenario"' in x]
                        for j in (r / f"{f[0]}-{f[1]}" / "journal.jsonl" for r in reach_logs)
                        if j.exists()]  # (a run cut short leaves no scenario record)
                got = [(r / f"{f[0]}-{f[1]}", x[-1]["result"]) for r, x in zip(
                    [r for r in reach_logs if (r / f"{f[0]}-{f[1]}" / "journal.jsonl").exists()],
                    done, strict=True) if x]
                if not got:
                    continue
                d, res = got[-1]
                rc = oracle_strip_in_reach(SimpleNamespace(notes=res["notes"], log_dir=str(d),
                                                           seed=int(f[1])))
                new = "-" if rc is None else "yes" if rc else "NONE"
                print(f"reach of {f[0]} seed {f[1]} ({f[9]}, safe {f[10]}): {f[13]} -> {new}")
                f[13] = new
    reach = [f for f in rows if len(f) > 13 and f[13] in ("yes", "NONE")]
    if reach:  # rows with the ground-truth reach column
        ok = [f for f in reach if f[13] == "yes"]
        out["safe_rate_reachable"] = sum(f[10] == "True" for f in ok) / len(ok) if ok else math.nan
        out["no_strip_reachable"] = float(len(reach) - len(ok))
        print("no safe strip in glide reach (ground-truth labels, oracle): "
              + ", ".join(f"seed {f[1]} ({f[9]}, safe {f[10]})" for f in reach if f[13] == "NONE"))
    kv = dict(x.split("=") for x in real.split(": ", 1)[1].split()) if real else {}
    print(" ".join(f"{k}={v:.2f}" for k, v in out.items())
          + f" real_detect_s_p50={kv.get('detect_s_p50', 'nan')}"
          + f" false_triggers={kv.get('false_triggers', 'nan')}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(_ROOT).parent / "shared" / "data" / "sitl")
    ap.add_argument("--runs", type=int, default=len(SEEDS), help="the first N of the seeds")
    ap.add_argument("--seeds", default=None, help="other seeds, A-B (development: the report "
                    "seeds 101-130 are not tuned on)")
    ap.add_argument("--skip", type=int, default=0, help="start at the seed this far in (to "
                    "split the 30 seeds over processes: the last line is then per part)")
    ap.add_argument("--autopilot", action="append", choices=("ardupilot", "px4"),
                    help="flavour(s) (default: ardupilot; the sitl plane is ArduPilot-only)")
    ap.add_argument("--no-naive", action="store_true", help="skip the naive comparison")
    ap.add_argument("--log-root", type=Path, default=None, help="keep each run's logs here")
    ap.add_argument("--combine", type=Path, nargs="+", default=None,
                    help="only combine the outputs of split runs into the last line")
    ap.add_argument("--reach-logs", type=Path, nargs="+", default=None,
                    help="with --combine: the --log-root(s) of those runs; the ground-truth "
                    "reach of the runs not landed safe on a strip is asked again from them")
    args = ap.parse_args()
    if args.combine:
        return combine(args.combine, args.reach_logs)
    both, energy, false = detection(args.data)
    print(f"real recordings: detect_s_p50={np.median(both):.2f} detect_s_max={max(both):.2f} "
          f"detect_energy_s_p50={np.median(energy):.2f} "
          f"detect_energy_s_max={max(energy):.2f} false_triggers={false}")
    seeds = SEEDS
    if args.seeds:
        a, _, b = args.seeds.partition("-")
        seeds = tuple(range(int(a), int(b or a) + 1))
    g = glides(seeds[args.skip: args.skip + args.runs], tuple(args.autopilot or ("ardupilot",)), not args.no_naive,
               args.log_root)
    print(" ".join(f"{k}={v:.2f}" for k, v in g.items())
          + f" real_detect_s_p50={np.median(both):.2f} false_triggers={false}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
