"""Depth/terrain benchmark on one core: stereo 640x480 (SGBM disparity + depth + points),
map metrics + Bayesian score (no disparity), and the DEM footprint check on 1000x1000 cells
x 8 headings. Prints medians beside the published figures; last line key=value.

The reported figure is the CPU time of this single-threaded process (OpenCV/BLAS pinned to one
thread), which measures the one-core cost even when the shared machine is loaded; the median
wall-clock time is printed beside it (equal on an idle machine).

Run: ``.venv/bin/python bench/depth.py [--repeats N]``
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# run as a file, bench/ is sys.path[0] and bench/vision.py would shadow the vision package
_ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _ROOT / "bench"]
sys.path.insert(0, str(_ROOT))

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from flight.camera import CameraIntrinsics, Mount, r_ned_from_cam  # noqa: E402
from vision.depth_metrics import DepthMetricParams, assess_depth, landing_score  # noqa: E402
from vision.stereo import StereoParams, stereo_depth  # noqa: E402
from vision.terrain import TerrainParams, assess_dem  # noqa: E402


def _median_ms(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(median CPU time of this single-threaded process, median wall-clock time) per call,
    ms. CPU time is the figure reported: robust to other load on a shared machine."""
    fn()  # warm-up
    cpu, wall = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(cpu), 1000.0 * statistics.median(wall)


def _stereo_pair(w: int, h: int, disp_px: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.random((h, w + 64)).astype(np.float32), (0, 0), 1.2)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    d = int(disp_px)
    return tex[:, 32 : 32 + w].copy(), tex[:, 32 + d : 32 + d + w].copy()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    n = max(1, args.repeats)

    cam = CameraIntrinsics.from_fov(640, 480, 60.0)
    left, right = _stereo_pair(640, 480, 20.0)
    baseline = 0.12
    sp = StereoParams()
    stereo_ms, stereo_wall = _median_ms(lambda: stereo_depth(left, right, cam, baseline, sp), n)

    # metrics + score on a rendered depth map (ground 10 m below, 5 deg tilt, a dome)
    uu, vv = np.meshgrid((np.arange(640) - cam.cx_px) / cam.fx_px, (np.arange(480) - cam.cy_px) / cam.fy_px)
    a = math.radians(5.0)
    z = (10.0 / (-math.sin(a) * vv + math.cos(a))).astype(np.float32)
    rr2 = ((uu * 10 - 1.0) ** 2 + (vv * 10) ** 2) / 1.0
    z = np.where(rr2 < 1, z - 0.5 * np.sqrt(np.clip(1 - rr2, 0, 1)), z).astype(np.float32)
    r = r_ned_from_cam(0.0, 0.0, 0.0, Mount())
    dp = DepthMetricParams()

    metrics_ms, metrics_wall = _median_ms(lambda: landing_score(z, cam, r, dp), n)
    assess_ms, assess_wall = _median_ms(lambda: assess_depth(z, cam, r, dp), n)

    # DEM: 1000x1000 cells at 0.25 m, rolling terrain + rocks, 2 m x 2 m lander (4 pads)
    rng = np.random.default_rng(1)
    hills = np.asarray(cv2.GaussianBlur(rng.normal(0, 2.0, (1000, 1000)).astype(np.float32), (0, 0), 25))
    rocks = (rng.random((1000, 1000)) < 0.002).astype(np.float32) * np.float32(0.5)
    dem = (hills + rocks).astype(np.float32)
    tp = TerrainParams(footprint_length_m=2.0, footprint_width_m=2.0, n_headings=8)
    dem_ms, dem_wall = _median_ms(lambda: assess_dem(dem, 0.25, tp), max(3, n // 2))
    dem_s = dem_ms / 1000.0
    res = assess_dem(dem, 0.25, tp)
    tp_exact = TerrainParams(footprint_length_m=1.5, footprint_width_m=1.5, n_headings=8)
    dem_exact_ms, dem_exact_wall = _median_ms(lambda: assess_dem(dem, 0.25, tp_exact), 3)

    print("depth/terrain benchmark (median, one core: CPU time of this process; wall beside)")
    rows = [
        ("stereo 640x480 (SGBM + depth + points)", stereo_ms, stereo_wall, "<= 80 ms",
         "454 ms / 320x240 (RPi 4)"),
        ("metrics + score 640x480 (no disparity)", metrics_ms, metrics_wall, "<= 30 ms", ""),
        ("  full assess_depth (+ clustering + hull)", assess_ms, assess_wall, "", ""),
        ("DEM 1000x1000 x 8 headings (2x2 m, 4 pads)", dem_ms, dem_wall, "<= 1000 ms",
         "~20 s / 1000x1000 DEM"),
        ("  exact sampling (1.5x1.5 m: every cell)", dem_exact_ms, dem_exact_wall, "", ""),
    ]
    print(f"{'stage':<44} {'cpu ms':>9} {'wall ms':>9} {'target':>11} {'published':>25}")
    for name, cpu, wall, target, pub in rows:
        print(f"{name:<44} {cpu:>9.1f} {wall:>9.1f} {target:>11} {pub:>25}")
    print(f"(2x2 m footprint = 81 cells > max_clearance_samples 49 -> 3x3-cell blocks, conservative; "
          f"DEM safe fraction {100 * res.safe_fraction:.1f}%)")
    print(f"stereo_ms_640x480={stereo_ms:.1f} metrics_ms_640x480={metrics_ms:.1f} dem_s_1000={dem_s:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
