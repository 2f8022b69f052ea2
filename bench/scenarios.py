"""Scenario suite benchmark: every closed-loop scenario, both autopilot flavours, seeded, on
virtual time; then CPU and RSS of monitoring + selecting at 10 fps on 1280×720 frames.

Usage: ``python bench/scenarios.py [--seeds 1,2] [--only NAME,...] [--autopilots ardupilot,px4]
[--log-root DIR] [--skip-cpu]``

Scores (see ``sitl/scenarios.py``): safe_rate = touchdown on ground-truth-safe ground over the
scenarios in which the app should pick a site and land on it (battery, motor failure, autopilot
LAND take-over, occupied site, search, ACK loss, link loss); touchdown_err_m_p50 = median
distance from the touchdown (vehicle estimate) to the chosen site over landings on a site;
trigger_to_cmd_s_p50 = median trigger → first reposition command: simulated time with the
nominal vision charge (50 ms) replaced by the wall-clock CPU time the chain really took here; crashes = runs in which an app task raised (caught) or the run failed.
Last line: ``safe_rate=… touchdown_err_m_p50=… trigger_to_cmd_s_p50=… crashes=…`` followed by
``yield_ok=… cpu_cores=… rss_mb=… fps=…``.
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
    """In its own process (so the RSS is the companion's, not the simulator's): the trigger
    monitor over a decoded recording at ~100 Hz + site selection at ``fps`` on the frames."""
    import asyncio
    import json

    import cv2
    import numpy as np
    import psutil

    from companion.config import AppConfig
    from companion.sites import PoseAtCapture, SiteFinder
    from companion.triggers import TriggerInputs, TriggerMonitor
    from flight.camera import CameraIntrinsics, Mount
    from flight.state import replay_tlog

    cv2.setNumThreads(1)
    cfg = AppConfig()
    frames = []
    for p in sorted(directory.glob("*.png")):
        _i, la, lo = p.stem.split("_")
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is not None:
            frames.append((float(la), float(lo), np.asarray(img)))
    intr = CameraIntrinsics.from_fov(1280, 720, cfg.camera.hfov_deg)
    finder = SiteFinder(cfg, intr, Mount(), overlays=False)
    shared = Path(__file__).resolve().parents[2] / "shared" / "data" / "sitl"
    rec = shared / "battery_failsafe.tlog"
    states = [st for _t, _m, st in replay_tlog(rec)] if rec.exists() else []
    mon = TriggerMonitor(cfg.triggers)
    proc = psutil.Process()

    async def loop() -> tuple[int, float, float, float, list[float]]:
        period = 1.0 / fps
        t_end = time.monotonic() + seconds
        cpu0 = proc.cpu_times()
        w0 = time.monotonic()
        n, k = 0, 0
        rss = proc.memory_info().rss
        sel_ms: list[float] = []
        while time.monotonic() < t_end:
            t0 = time.monotonic()
            la, lo, img = frames[n % len(frames)]
            pose = PoseAtCapture(t0, la, lo, 584.0 + 30.0, 0.0, 0.0, 0.3, 584.0)
            finder.find(img, pose, lambda d, a: True, overlay=False)
            sel_ms.append((time.monotonic() - t0) * 1e3)
            for _ in range(10):  # ~100 Hz of telemetry snapshots through the trigger monitor
                if states:
                    st = states[k % len(states)]
                    mon.update(TriggerInputs(st.t_s, st))
                    k += 1
            n += 1
            rss = max(rss, proc.memory_info().rss)
            await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))
        cpu1 = proc.cpu_times()
        wall = time.monotonic() - w0
        used = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
        return n, wall, used, rss, sel_ms

    n, wall, used, rss, sel = asyncio.run(loop())
    sel.sort()
    out = {"frames": n, "fps": n / wall, "cpu_cores": used / wall, "rss_mb": rss / 2**20,
           "select_ms_p50": sel[len(sel) // 2] if sel else float("nan")}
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
                    "select_ms_p50": float("nan")}
        return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--only", default="")
    ap.add_argument("--autopilots", default="ardupilot,px4")
    ap.add_argument("--log-root", default=None)
    ap.add_argument("--skip-cpu", action="store_true")
    ap.add_argument("--cpu-worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--cpu-only", action="store_true", help="only the CPU/RSS measurement")
    args = ap.parse_args()
    if args.cpu_worker:
        _cpu_worker(Path(args.cpu_worker))
        return 0
    if args.cpu_only:
        c = _cpu_rss()
        print(f"monitoring + selecting, 1280x720 at 10 fps target: achieved {c['fps']:.1f} fps, "
              f"CPU {c['cpu_cores']:.2f} cores, peak RSS {c['rss_mb']:.0f} MB, selection "
              f"{c['select_ms_p50']:.0f} ms median")
        print(f"cpu_cores={c['cpu_cores']:.2f} rss_mb={c['rss_mb']:.0f} fps={c['fps']:.1f}")
        return 0

    import logging

    logging.basicConfig(level=logging.ERROR)
    from sitl.scenarios import SCENARIOS, run_scenario, summarise

    names = [n for n in args.only.split(",") if n] or list(SCENARIOS)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    aps = [a for a in args.autopilots.split(",") if a]
    results = []
    hdr = (f"{'scenario':20s} {'autopilot':9s} {'seed':>4s} {'outcome':18s} {'ok':3s} "
           f"{'touchdown':10s} {'safe%':>6s} {'err_m':>6s} {'t2cmd_s':>7s} {'yield_s':>7s} "
           f"{'vis_ms':>6s} {'err':>3s} {'wall_s':>6s}")
    print(hdr)
    print("-" * len(hdr))
    t_all = time.perf_counter()
    for seed in seeds:
        for name in names:
            for a in aps:
                d = Path(args.log_root) / f"{name}-{a}-{seed}" if args.log_root else None
                r = run_scenario(name, a, seed, d)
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
    s = summarise(results)
    print(f"\n{s['runs']} runs, {s['ok']} as expected, suite wall "
          f"{time.perf_counter() - t_all:.0f} s")
    cpu = {"cpu_cores": float("nan"), "rss_mb": float("nan"), "fps": float("nan")}
    if not args.skip_cpu:
        cpu = _cpu_rss()
        print(f"monitoring + selecting, 1280x720 at 10 fps target: achieved {cpu['fps']:.1f} fps,"
              f" CPU {cpu['cpu_cores']:.2f} cores, peak RSS {cpu['rss_mb']:.0f} MB, selection "
              f"{cpu['select_ms_p50']:.0f} ms median")
    print(f"safe_rate={s['safe_rate']:.3f} touchdown_err_m_p50={s['touchdown_err_m_p50']:.3f} "
          f"trigger_to_cmd_s_p50={s['trigger_to_cmd_s_p50']:.3f} crashes={s['crashes']} "
          f"yield_ok={s['yield_ok']} cpu_cores={cpu['cpu_cores']:.2f} rss_mb={cpu['rss_mb']:.0f} "
          f"fps={cpu['fps']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
