"""Benchmark of vision.selection.select_sites on one core (per-stage median times).

Frames: a real Dubai aerial tile (../shared/data/aerial) resized to 1280x720 and 640x480,
treated as a 5 cm/px drone frame with a 2x2 m multicopter footprint and a 1 m buffer,
with the shipped classifier; plus (table only) a 1280x720 frame of the procedural simulator
world at 20 m AGL, as the companion sees it in the closed-loop scenarios. Times are medians
over runs of the per-thread CPU time (``time.thread_time``: robust to other processes sharing
the cores, though cache/SMT contention still inflates it); wall-clock medians are printed
beside them. Last line: ``total_ms_1280x720=... canny_ms_1280x720=... total_ms_640x480=...
peak_rss_mb=...`` (CPU-time medians, the issue's keys) followed by ``wall_ms_1280x720=...
wall_ms_640x480=...``.

Run from the project root: ``.venv/bin/python bench/vision.py``.
"""

from __future__ import annotations

import os
import sys

# `python bench/NAME.py` puts bench/ first on sys.path, where this file shadows the vision
# package: drop bench/ from the path and put the project root first
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_BENCH = os.path.join(_ROOT, "bench")
sys.path[:] = [_ROOT] + [p for p in sys.path if os.path.abspath(p or ".") not in (_ROOT, _BENCH)]

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import psutil  # noqa: E402

ROOT = Path(_ROOT)

from vision.classifier import load_default  # noqa: E402
from vision.params import SelectionParams  # noqa: E402
from vision.selection import select_sites  # noqa: E402

DATA = Path(os.environ.get("FORCEDLAND_SHARED_DATA", ROOT.parent / "shared" / "data"))
N_RUNS = 40


def _frame(w: int, h: int) -> np.ndarray:
    path = DATA / "aerial" / "labelled" / "dubai" / "images" / "tile1_image_part_001.jpg"
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:  # fall back to a seeded synthetic scene
        rng = np.random.default_rng(0)
        img = rng.integers(90, 140, (720, 1280, 3), dtype=np.uint8)
        cv2.rectangle(img, (300, 200), (700, 500), (40, 40, 40), -1)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


def _synthetic_frame() -> tuple[np.ndarray, float] | None:
    """A 1280x720 nadir frame of the procedural world (seed 2) at 20 m AGL and its GSD."""
    try:
        from flight.camera import CameraIntrinsics, Mount
        from sitl.camera import SyntheticCamera
        from sitl.world import generate_world
    except ImportError:
        return None
    world = generate_world(seed=2, with_elevation=False)
    intr = CameraIntrinsics.from_fov(1280, 720, 80.0)
    cam = SyntheticCamera(world, intr, Mount(), render_labels=False)
    lat, lon = (float(v) for v in world.ned_to_latlon(40.0, -30.0))
    fr = cam.render(0.0, lat, lon, world.ground_alt_amsl_m + 20.0, 0.0, 0.0, 0.4)
    return fr.image_bgr, 20.0 / intr.fx_px


def _bench(frame: np.ndarray, params: SelectionParams, clf, gsd_m: float = 0.05
           ) -> tuple[dict[str, float], float, int]:
    stages: dict[str, list[float]] = {}
    totals = []
    walls = []
    n_sites = 0
    for _ in range(N_RUNS):
        t0, c0 = time.perf_counter(), time.thread_time()
        res = select_sites(frame, gsd_m, params, classifier=clf)
        totals.append((time.thread_time() - c0) * 1e3)
        walls.append((time.perf_counter() - t0) * 1e3)
        n_sites = len(res.sites)
        for k, v in res.timing_ms.items():
            stages.setdefault(k, []).append(v)
    gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    canny = []
    for _ in range(N_RUNS):
        c0 = time.thread_time()
        for _ in range(5):
            cv2.Canny(gray, 50, 150)
        canny.append((time.thread_time() - c0) * 1e3 / 5)
    med = {k: statistics.median(v) for k, v in stages.items()}
    med["wall_total"] = statistics.median(walls)
    med["cpu_total"] = statistics.median(totals)
    return med, statistics.median(canny), n_sites


def main() -> int:
    cv2.setNumThreads(1)
    clf = load_default()
    params = SelectionParams(footprint_length_m=2.0, footprint_width_m=2.0, buffer_m=1.0)
    out = {}
    for w, h in ((1280, 720), (640, 480)):
        frame = _frame(w, h)
        select_sites(frame, 0.05, params, classifier=clf)  # warm-up
        med, canny, n_sites = _bench(frame, params, clf)
        out[(w, h)] = (med, canny)
        print(f"\n{w}x{h}  gsd 0.05 m/px, footprint 2x2 m, buffer 1 m, {n_sites} sites, "
              f"{N_RUNS} runs, 1 thread")
        print(f"  {'stage (wall)':16s} {'median ms':>10s}")
        for k, v in med.items():
            print(f"  {k:16s} {v:10.3f}")
        print(f"  {'cv2.Canny (cpu)':16s} {canny:10.3f}   (cpu total / Canny = "
              f"{med['cpu_total'] / canny:.2f})")
    rss = psutil.Process().memory_info().rss / 2**20
    try:
        import resource

        rss = max(rss, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    except ImportError:
        pass
    # after the RSS reading: the simulator world raster is not part of the pipeline
    syn = _synthetic_frame()
    if syn is not None:
        frame, gsd = syn
        select_sites(frame, gsd, params, classifier=clf)  # warm-up
        med, canny, n_sites = _bench(frame, params, clf, gsd)
        print(f"\n1280x720 simulator world frame, 20 m AGL (gsd {gsd:.3f} m/px), footprint 2x2 m, "
              f"buffer 1 m, {n_sites} sites")
        print(f"  {'cpu_total':16s} {med['cpu_total']:10.3f}\n  {'wall_total':16s} "
              f"{med['wall_total']:10.3f}\n  {'classification':16s} {med['classification']:10.3f}")
    big, small = out[(1280, 720)], out[(640, 480)]
    print(
        f"total_ms_1280x720={big[0]['cpu_total']:.2f} canny_ms_1280x720={big[1]:.2f} "
        f"total_ms_640x480={small[0]['cpu_total']:.2f} peak_rss_mb={rss:.1f} "
        f"wall_ms_1280x720={big[0]['wall_total']:.2f} wall_ms_640x480={small[0]['wall_total']:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
