"""Scenario suite benchmark: every closed-loop scenario, both autopilot flavours, seeded, on
virtual time; then CPU and RSS of monitoring + selecting at 10 fps on 1280×720 frames.

Usage: ``python bench/scenarios.py [--seeds 1-20 | 1,2] [--only NAME,...] [--autopilots ardupilot,px4]
[--log-root DIR] [--skip-cpu]``

Scores (see ``companion/scenarios.py``): safe_rate = touchdown on ground-truth-safe ground over the
scenarios in which the app should pick a site and land on it (battery, motor failure, autopilot
LAND take-over, occupied site, search, ACK loss, link loss); touchdown_err_m_p50 = median
distance from the touchdown (vehicle estimate) to the chosen site over every landing that went
for a site (wherever it came down);
trigger_to_cmd_s_p50 = median trigger → first reposition command: simulated time with the
nominal vision charge (50 ms) replaced by the wall-clock CPU time the chain really took here; crashes = runs in which an app task raised (caught) or the run failed.
trigger_to_cmd_scratch_s_p50 = the same over the runs in which no monitoring selection was
reused (the site picked from a fresh frame after the trigger: battery_cold, the autopilot LAND
take-over, stale pre-selections); safe_rate_steerable = safe rate without the motor failure
(after it the quad spins and loops ≈10 m away as it sinks, like the real one in
thrust_loss.tlog, whatever it is told; the app aims off for the predicted loop); cpu_cores / rss_mb / fps = the companion's own process monitoring (MAVLink decode
of a real recording at its rate + trigger monitor) and selecting at 10 fps on 1280×720 frames,
fps_capacity = frames per second one core would sustain at the measured CPU cost per frame.
With fusion and refinement on (issue 15): the CPU worker feeds every decoded telemetry
message to the capture-time pose fusion (:class:`companion.vision_worker.FramePoses`) and
applies the site tracks (:class:`companion.site_tracks.AppSiteTracks`, refine on) to every
selection, as the app does. Elevation scenarios (issue 15; ``--skip-elevation`` /
``--elevation-only``): the green roof, the steep bank, the hedge and the hillside of
:mod:`sitl.world.scenes`, each run with the DEM of the world (``[terrain] dem_file``) and
without, printed side by side; a hazard touchdown = the scene's roof / bank / hedge under the
true touchdown footprint (the world's labels), or a slope over the footpad limit.
``--refine on|off``: ``[fusion] refine_sites`` for the suite's runs.
Last line: ``safe_rate=… touchdown_err_m_p50=… trigger_to_cmd_s_p50=… crashes=…`` followed by
``yield_ok=… commands_after_yield=… trigger_to_cmd_scratch_s_p50=… safe_rate_steerable=… cpu_cores=… rss_mb=… fps=…
fps_capacity=… elev_hazard_td_depth=… elev_hazard_td_mono=… elev_safe_rate_depth=…
elev_safe_rate_mono=… elev_runs=… elev_crashes=… refine_sites=… seeds=…`` (the seed range it
used).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _render_frames(directory: Path, n: int = 20) -> None:
    """Nadir 1280×720 frames of a procedural world at 30 m AGL, written as PNG."""
    import cv2

    from companion.config import AppConfig
    from flight.camera import CameraIntrinsics, Mount
    from sitl.camera import SyntheticCamera
    from sitl.world import generate_world

    cfg = AppConfig()
    world = generate_world(seed=2, origin_lat_deg=-35.363261, origin_lon_deg=149.165230,
                           ground_alt_amsl_m=584.0, with_elevation=False)
    intr = CameraIntrinsics.from_fov(1280, 720, cfg.camera.hfov_deg)
    cam = SyntheticCamera(world, intr, Mount(), render_labels=False)
    for i in range(n):
        la, lo = (float(x) for x in world.ned_to_latlon(-40.0 + 2.0 * i, 30.0))
        img = cam.render(0.0, la, lo, 584.0 + 30.0, 0.0, 0.0, 0.3).image_bgr
        cv2.imwrite(str(directory / f"{i:03d}_{la:.7f}_{lo:.7f}.png"), img)


def _cpu_worker(directory: Path, seconds: float = 8.0, fps: float = 10.0) -> dict[str, float]:
    """In its own process (so the RSS is the companion's, not the simulator's), what the app
    does while monitoring with selection at ``fps``: the MAVLink bytes of a real recording
    parsed and decoded by :class:`flight.state.StateTracker` at their recorded rate, the
    trigger monitor at the control rate (one tick per frame at 10 Hz), and per frame the site
    selection (:meth:`companion.sites.SiteFinder.find`: vision, geolocation of every site and
    footprint vertex, the site memory) plus a journal line. Frames are due on a fixed 10 Hz
    schedule; a frame more than one period late is dropped (counted), so ``fps`` is what was
    really processed per wall second."""
    import asyncio
    import dataclasses
    import json
    import tempfile

    import cv2
    import numpy as np
    import psutil

    from companion.capture_pose import CaptureFusionParams
    from companion.config import AppConfig
    from companion.journal import Journal
    from companion.site_tracks import AppSiteTracks
    from companion.sites import PoseAtCapture, SiteFinder
    from companion.triggers import TriggerInputs, TriggerMonitor
    from companion.vision_worker import FramePoses
    from flight.camera import CameraIntrinsics, Mount
    from flight.link import mavlink
    from flight.state import StateTracker
    from flight.tlog import iter_tlog

    cv2.setNumThreads(1)
    cfg = AppConfig()
    # the frames are kept encoded (JPEG, as an MJPEG camera delivers them) and decoded when
    # due: holding 20 decoded 1280x720 frames (53 MB) would be the bench's memory, not the app's
    frames = []
    for p in sorted(directory.glob("*.png")):
        _i, la, lo = p.stem.split("_")
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is not None:
            ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
            if ok:
                frames.append((float(la), float(lo), jpg))

    def decode(jpg: np.ndarray) -> np.ndarray:
        return np.asarray(cv2.imdecode(jpg, cv2.IMREAD_COLOR))
    intr = CameraIntrinsics.from_fov(1280, 720, cfg.camera.hfov_deg)
    finder = SiteFinder(cfg, intr, Mount(), overlays=False)
    shared = Path(__file__).resolve().parents[2] / "shared" / "data" / "sitl"
    rec = shared / "battery_failsafe.tlog"
    records = list(iter_tlog(rec)) if rec.exists() else []
    rec_t0 = records[0].t_s if records else 0.0
    rec_span = max(1.0, records[-1].t_s - rec_t0) if records else 1.0
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    tracker = StateTracker()
    # issue 15, as the app runs them: the capture-time pose fusion fed every tracker update
    # and the site tracks (refinement over frames) applied to every selection
    poses = FramePoses(tracker, True, CaptureFusionParams.from_config(cfg))
    fcfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, refine_sites=True))
    tracks = AppSiteTracks.from_config(fcfg, intr, Mount(), depth=None).bind(poses.capture)
    mon = TriggerMonitor(cfg.triggers)
    proc = psutil.Process()
    tmp = tempfile.TemporaryDirectory(prefix="fl-cpu-journal-")
    journal = Journal(tmp.name)

    for i in range(3):  # warm-up (first-call allocations, lazy imports), not measured
        la, lo, jpg = frames[i % len(frames)]
        finder.find(decode(jpg), PoseAtCapture(la, lo, 614.0, 0.0, 0.0, 0.3, t_s=0.0,
                                               ground_alt_amsl_m=584.0),
                    lambda dn, de, a: True, overlay=False)

    async def loop() -> dict[str, float]:
        period = 1.0 / fps
        w0 = time.monotonic()
        t_end = w0 + seconds
        cpu0 = proc.cpu_times()
        n = k = dropped = msgs = 0
        rss = proc.memory_info().rss
        sel_ms: list[float] = []
        parts: dict[str, list[float]] = {}
        due = w0
        while True:
            now = time.monotonic()
            if now >= t_end:
                break
            if now > due + period:  # more than a period late: this frame is dropped
                skip = int((now - due) / period)
                dropped += skip
                due += skip * period
            t0 = time.monotonic()
            # telemetry that arrived since the last frame, at the recording's own rate
            # (looping over the recording)
            while records:
                lap, idx = divmod(k, len(records))
                if lap * rec_span + (records[idx].t_s - rec_t0) > t0 - w0:
                    break
                for m in mav.parse_buffer(records[idx].packet) or []:
                    tracker.update(m, t0)
                    msgs += 1
                k += 1
            mon.update(TriggerInputs(t0, tracker.state))
            la, lo, jpg = frames[n % len(frames)]
            img = decode(jpg)  # the camera's decode is the companion's CPU too
            poses.at(t0)  # the capture-time pose lookup (slerp + fused position)
            pose = PoseAtCapture(la, lo, 584.0 + 30.0, 0.0, 0.0, 0.3, t_s=t0,
                                 ground_alt_amsl_m=584.0)
            res = finder.find(img, pose, lambda dn, de, a: True, overlay=False)
            tf = time.monotonic()
            res = tracks.apply_frame(res, pose)
            parts.setdefault("tracks", []).append((time.monotonic() - tf) * 1e3)
            journal.write("selection", t0, purpose="preselect", n_sites=len(res.sites),
                          wall_ms=res.wall_s * 1e3)
            t1 = time.monotonic()
            sel_ms.append((t1 - t0) * 1e3)
            for key, v in res.timing_ms.items():
                parts.setdefault(key, []).append(v)
            n += 1
            rss = max(rss, proc.memory_info().rss)
            due += period
            await asyncio.sleep(max(0.0, due - time.monotonic()))
        cpu1 = proc.cpu_times()
        wall = time.monotonic() - w0
        used = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
        sel_ms.sort()
        out = {"frames": n, "dropped": dropped, "fps": n / wall, "cpu_cores": used / wall,
               # frames per second one core could sustain at this CPU cost per frame
               "fps_capacity": n / used if used > 0 else float("nan"),
               "rss_mb": rss / 2**20, "msgs_per_s": msgs / wall,
               "select_ms_p50": sel_ms[len(sel_ms) // 2] if sel_ms else float("nan")}
        for key, v in parts.items():
            out[f"ms_{key}"] = float(np.median(v))
        return out

    out = asyncio.run(loop())
    journal.close()
    tmp.cleanup()
    print(json.dumps(out))
    return out


def _cpu_rss() -> dict[str, float]:
    import json
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory(prefix="fl-cpu-") as d:
        _render_frames(Path(d))
        out = subprocess.run([sys.executable, __file__, "--cpu-worker", d], capture_output=True,
                             text=True, timeout=300)
        if out.returncode != 0:
            print(out.stderr[-2000:])
            return {"cpu_cores": float("nan"), "rss_mb": float("nan"), "fps": float("nan"),
                    "select_ms_p50": float("nan"), "fps_capacity": float("nan")}
        return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def _print_cpu(c: dict[str, float]) -> None:
    nan = float("nan")
    print(f"monitoring + selecting, 1280x720 at 10 fps target: achieved {c['fps']:.1f} fps "
          f"({c.get('dropped', nan):.0f} frames dropped), CPU {c['cpu_cores']:.2f} cores "
          f"(one core would sustain {c.get('fps_capacity', nan):.0f} fps), peak RSS "
          f"{c['rss_mb']:.0f} MB, telemetry {c.get('msgs_per_s', nan):.0f} msg/s decoded")
    print(f"  per frame (median, ms wall): whole find {c['select_ms_p50']:.1f} = vision "
          f"select_sites {c.get('ms_total', nan):.1f} + geolocation "
          f"{c.get('ms_geolocate', nan):.1f} + site memory {c.get('ms_memory', nan):.1f}; "
          f"site tracks (refinement) {c.get('ms_tracks', nan):.2f}; the capture-time fusion "
          f"runs on every telemetry update (in the telemetry share)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1", help="seeds: a list 1,2,5 or a range 1-20")
    ap.add_argument("--only", default="")
    ap.add_argument("--autopilots", default="ardupilot,px4")
    ap.add_argument("--log-root", default=None)
    ap.add_argument("--skip-cpu", action="store_true")
    ap.add_argument("--refine", choices=("default", "on", "off"), default="default",
                    help="[fusion] refine_sites for the suite's runs (default: the config's)")
    ap.add_argument("--skip-elevation", action="store_true",
                    help="without the elevation scenarios (with / without depth)")
    ap.add_argument("--elevation-only", action="store_true",
                    help="only the elevation scenarios, with and without depth")
    ap.add_argument("--cpu-worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--cpu-only", action="store_true", help="only the CPU/RSS measurement")
    args = ap.parse_args()
    if args.cpu_worker:
        _cpu_worker(Path(args.cpu_worker))
        return 0
    if args.cpu_only:
        c = _cpu_rss()
        _print_cpu(c)
        print(f"cpu_cores={c['cpu_cores']:.2f} rss_mb={c['rss_mb']:.0f} fps={c['fps']:.1f} "
              f"fps_capacity={c.get('fps_capacity', float('nan')):.0f}")
        return 0

    import logging

    logging.basicConfig(level=logging.ERROR)
    from companion.scenarios import ELEVATION_SCENARIOS, SCENARIOS, run_scenario, summarise

    only = [n for n in args.only.split(",") if n]
    names = [n for n in only if n in SCENARIOS] if only else list(SCENARIOS)
    elev = [n for n in only if n in ELEVATION_SCENARIOS] if only else list(ELEVATION_SCENARIOS)
    if args.elevation_only:
        names = []
    if args.skip_elevation:
        elev = []
    seeds = _parse_seeds(args.seeds)
    print(f"seeds {_seed_text(seeds)} ({len(seeds)}), scenarios {len(names)}, autopilots "
          f"{','.join(a for a in args.autopilots.split(',') if a)}")
    aps = [a for a in args.autopilots.split(",") if a]
    results = []
    hdr = (f"{'scenario':20s} {'autopilot':9s} {'seed':>4s} {'outcome':18s} {'ok':3s} "
           f"{'touchdown':10s} {'safe%':>6s} {'err_m':>6s} {'t2cmd_s':>7s} {'yield_s':>7s} "
           f"{'vis_ms':>6s} {'err':>3s} {'wall_s':>6s}")
    print(hdr)
    print("-" * len(hdr))
    t_all = time.perf_counter()
    fusion = None if args.refine == "default" else {"refine_sites": args.refine == "on"}
    for seed in seeds:
        for name in names:
            for a in aps:
                if a not in SCENARIOS[name].autopilots:  # (the sitl plane: ArduPilot only)
                    continue
                d = Path(args.log_root) / f"{name}-{a}-{seed}" if args.log_root else None
                r = run_scenario(name, a, seed, d, fusion_config=fusion)
                results.append(r)

                def f(x: float | None, fmt: str = "6.2f") -> str:
                    return format(x, fmt) if x is not None and math.isfinite(x) else "-".rjust(
                        int(fmt.split(".")[0]))

                print(f"{r.name:20s} {r.autopilot:9s} {r.seed:4d} {r.outcome:18s} "
                      f"{'yes' if r.ok else 'NO':3s} {str(r.touchdown_class or '-'):10s} "
                      f"{f(None if r.touchdown_safe_fraction is None else 100 * r.touchdown_safe_fraction, '6.0f')} "
                      f"{f(r.distance_to_site_m)} {f(r.trigger_to_reposition_real_s, '7.3f')} "
                      f"{f(r.yield_latency_s, '7.2f')} {f(r.vision_ms_p50, '6.0f')} "
                      f"{r.task_errors:3d} {r.wall_s:6.1f}", flush=True)
    s = summarise(results) if results else summarise([])
    print(f"\n{s['runs']} runs, {s['ok']} as expected, suite wall "
          f"{time.perf_counter() - t_all:.0f} s")
    ev = _elevation(elev, seeds, aps, args.log_root, run_scenario) if elev else {}
    cpu = {"cpu_cores": float("nan"), "rss_mb": float("nan"), "fps": float("nan"),
           "fps_capacity": float("nan")}
    if not args.skip_cpu:
        cpu = _cpu_rss()
        _print_cpu(cpu)
    print(f"trigger → first reposition from scratch (no monitoring selection reused, "
          f"{s['scratch_runs']} runs): {s['trigger_to_cmd_scratch_s_p50']:.3f} s median; "
          f"safe rate where the aircraft could steer: {s['safe_rate_steerable']:.3f}")
    print(f"touchdown error over every landing that went for a site: p50 "
          f"{s['touchdown_err_m_p50']:.2f} m, p90 {s['touchdown_err_m_p90']:.2f} m; after a "
          f"motor failure (the quad loops as it sinks): p50 "
          f"{s['touchdown_err_motor_m_p50']:.2f} m")
    print(f"safe_rate={s['safe_rate']:.3f} touchdown_err_m_p50={s['touchdown_err_m_p50']:.3f} "
          f"trigger_to_cmd_s_p50={s['trigger_to_cmd_s_p50']:.3f} crashes={s['crashes']} "
          f"yield_ok={s['yield_ok']} commands_after_yield={s['commands_after_yield']} "
          f"trigger_to_cmd_scratch_s_p50={s['trigger_to_cmd_scratch_s_p50']:.3f} "
          f"safe_rate_steerable={s['safe_rate_steerable']:.3f} "
          f"cpu_cores={cpu['cpu_cores']:.2f} rss_mb={cpu['rss_mb']:.0f} fps={cpu['fps']:.1f} "
          f"fps_capacity={cpu.get('fps_capacity', float('nan')):.0f} "
          + "".join(f"{k}={v} " for k, v in ev.items())
          + f"refine_sites={_refine_text(args.refine)} seeds={_seed_text(seeds)}")
    return 0


def _elevation(names: list[str], seeds: list[int], aps: list[str], log_root: str | None,
               run_scenario: object) -> dict[str, object]:
    """The elevation scenarios (issue 15), each run with the DEM and without, side by side;
    a hazard touchdown = the scene's roof / bank / hedge under the true touchdown footprint
    (or, on the hillside, a slope over the footpad limit)."""
    print(f"\nelevation scenarios, seeds {_seed_text(seeds)}: with depth (DEM of the world "
          "in [terrain] dem_file) | without (mono only); 'on' = the scene's hazard under the "
          "touchdown footprint, slope = true ground slope there")
    hdr = (f"{'scenario':11s} {'autopilot':9s} {'seed':>4s} | {'outcome':13s} {'touchdown':10s} "
           f"{'on':10s} {'slope':>5s} {'safe':4s} | {'outcome':13s} {'touchdown':10s} "
           f"{'on':10s} {'slope':>5s} {'safe':4s}")
    print(hdr)
    print("-" * len(hdr))
    rows: dict[bool, list[object]] = {True: [], False: []}
    for seed in seeds:
        for name in names:
            for a in aps:
                cells = []
                for depth in (True, False):
                    d = (Path(log_root) / f"{name}-{a}-{seed}-{'dem' if depth else 'mono'}"
                         if log_root else None)
                    r = run_scenario(name, a, seed, d, depth=depth)  # type: ignore[operator]
                    rows[depth].append(r)
                    sl = "-" if r.touchdown_slope_deg is None else f"{r.touchdown_slope_deg:.0f}"
                    cells.append(f"{r.outcome:13s} {str(r.touchdown_class or '-'):10s} "
                                 f"{(r.touchdown_on or '-'):10s} {sl:>5s} "
                                 f"{'yes' if r.touchdown_safe else 'NO':4s}")
                print(f"{name:11s} {a:9s} {seed:4d} | " + " | ".join(cells), flush=True)

    def count(rs: list[object]) -> tuple[int, float]:
        hz = sum(bool(r.touchdown_on) for r in rs)  # type: ignore[attr-defined]
        safe = [bool(r.touchdown_safe) for r in rs]  # type: ignore[attr-defined]
        return hz, (sum(safe) / len(safe)) if safe else float("nan")

    hz_d, safe_d = count(rows[True])
    hz_m, safe_m = count(rows[False])
    crashed = sum(bool(r.crashed) for rs in rows.values() for r in rs)  # type: ignore[attr-defined]
    print(f"hazard touchdowns (roof / bank / hedge / steep): with depth {hz_d} of "
          f"{len(rows[True])}, without {hz_m} of {len(rows[False])}; safe rate with depth "
          f"{safe_d:.3f}, without {safe_m:.3f}")
    return {"elev_hazard_td_depth": hz_d, "elev_hazard_td_mono": hz_m,
            "elev_safe_rate_depth": f"{safe_d:.3f}", "elev_safe_rate_mono": f"{safe_m:.3f}",
            "elev_runs": len(rows[True]) + len(rows[False]), "elev_crashes": crashed}


def _refine_text(choice: str) -> str:
    """``on`` / ``off``: what ``[fusion] refine_sites`` was for the suite's runs."""
    if choice != "default":
        return choice
    from companion.config import FusionConfig

    return "on" if FusionConfig().refine_sites else "off"


def _parse_seeds(text: str) -> list[int]:
    """``1-20`` or ``1,2,5`` (or both: ``1-3,7``) -> the seeds, in order."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        a, sep, b = part.partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError as exc:
            raise SystemExit(f"--seeds: want 1-20 or 1,2,5, got {text!r}") from exc
        if hi < lo:
            raise SystemExit(f"--seeds: want A <= B in {part!r}")
        out.extend(range(lo, hi + 1))
    if not out:
        raise SystemExit(f"--seeds: no seed in {text!r}")
    return out


def _seed_text(seeds: list[int]) -> str:
    """``1-20`` for a contiguous range, else the list."""
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))) and len(seeds) > 1:
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(str(s) for s in seeds)


if __name__ == "__main__":
    sys.exit(main())
