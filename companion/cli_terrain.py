"""``forcedland terrain`` (DEM footprint check) and ``forcedland stereo`` (stereo landing
score) subcommands. Heavy imports stay inside the handlers."""

# Lazy imports by design: a handler imports inside itself whatever loads numpy, pymavlink,
# cv2, scipy, the app or the simulator, so `forcedland --help` (which imports every cli module)
# starts fast; tests/test_walls.py checks that companion.cli loads none of them and that only
# such imports are deferred.

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    """Add ``terrain`` and ``stereo`` to ``sub`` (an argparse subparsers object)."""
    t = sub.add_parser(
        "terrain",
        help="safe-landing map and ranked sites from an elevation raster",
        description="Lander footprint check on a DEM/DSM: for every cell and heading, the planes "
        "through each footpad triple must be level enough and leave the belly clearance.",
    )
    t.add_argument("dem", help="elevation raster: GeoTIFF (rasterio) or .npy (needs --resolution-m)")
    t.add_argument("--footprint-m", required=True, help="footprint LxW in metres, e.g. 6x4")
    t.add_argument("--footpads", type=int, default=4, choices=(3, 4, 6, 8), help="footpads (default 4)")
    t.add_argument("--max-slope-deg", type=float, default=10.0, help="slope limit, deg (default 10)")
    t.add_argument("--clearance-m", type=float, default=0.39, help="belly clearance, m (default 0.39)")
    t.add_argument("--headings", type=int, default=8, help="headings per cell, >= 8 (default 8)")
    t.add_argument("--resolution-m", type=float, default=None,
                   help="cell size, m (required for .npy; for GeoTIFF must match the file)")
    t.add_argument("--dtm", default=None, help="terrain model on the same grid: obstacles = DEM - DTM")
    t.add_argument("--hag", default=None, help="height-above-ground raster on the same grid")
    t.add_argument("--max-hag-m", type=float, default=1.0, help="obstacle height above ground, m")
    t.add_argument("--sites", type=int, default=10, help="ranked sites to report (default 10)")
    t.add_argument("--mask", default=None, help="write the safe map (255 safe / 0 not) PNG on the DEM grid")
    t.add_argument("--overlay", default=None, help="write a shaded DEM with safe cells and sites (PNG)")
    t.add_argument("--json", action="store_true", help="print JSON")
    t.set_defaults(func=_terrain)

    s = sub.add_parser(
        "stereo",
        help="landing score and site from a rectified stereo pair",
        description="Disparity (SGBM) -> depth -> map metrics -> Bayesian landing score -> site.",
    )
    s.add_argument("left", help="left rectified image")
    s.add_argument("right", help="right rectified image")
    s.add_argument("--camera", required=True, help="OpenCV calibration YAML (camera_matrix, image size)")
    s.add_argument("--baseline-m", type=float, required=True, help="stereo baseline, m")
    s.add_argument("--num-disparities", type=int, default=64, help="SGBM range, multiple of 16")
    s.add_argument("--block-size", type=int, default=5, help="SGBM block, odd px")
    s.add_argument("--roll-deg", type=float, default=0.0, help="vehicle roll, deg (nadir camera)")
    s.add_argument("--pitch-deg", type=float, default=0.0, help="vehicle pitch, deg (nadir camera)")
    s.add_argument("--vehicle-area-m2", type=float, default=1.0, help="vehicle footprint area, m²")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=_stereo)


# ---------------------------------------------------------------------------------------------
# terrain


def _parse_footprint(text: str) -> tuple[float, float]:
    parts = text.lower().replace("×", "x").split("x")
    if len(parts) != 2:
        raise ValueError(f"--footprint-m wants LxW (e.g. 6x4), got {text!r}")
    a, b = float(parts[0]), float(parts[1])
    if not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
        raise ValueError(f"--footprint-m wants positive sizes, got {text!r}")
    return max(a, b), min(a, b)


def _read_raster(path: str, resolution_m: float | None) -> tuple[Any, float, Any]:
    """(array float32 with NaN nodata, resolution m, rasterio transform or None)."""
    import numpy as np

    from vision.terrain import TerrainInputError, TerrainResolutionError

    p = Path(path)
    if not p.is_file():
        raise TerrainInputError(f"{p}: file not found")
    if p.suffix.lower() == ".npy":
        if resolution_m is None:
            raise TerrainResolutionError(f"{p}: a .npy DEM needs --resolution-m")
        a = np.load(p, allow_pickle=False).astype(np.float32)
        return a, float(resolution_m), None
    import rasterio

    try:
        with rasterio.open(p) as src:
            a = src.read(1).astype(np.float32)
            if src.nodata is not None:
                a[a == np.float32(src.nodata)] = np.nan
            rx, ry = abs(src.transform.a), abs(src.transform.e)
            transform = src.transform
    except rasterio.errors.RasterioIOError as exc:
        raise TerrainInputError(f"{p}: not a readable raster ({exc})") from exc
    if not math.isclose(rx, ry, rel_tol=1e-6) or abs(src.transform.b) > 1e-12 or abs(src.transform.d) > 1e-12:
        raise TerrainResolutionError(f"{p}: wanted square north-up cells, got {rx} x {ry} m (rotated={src.transform.b != 0})")
    if resolution_m is not None and not math.isclose(resolution_m, rx, rel_tol=1e-6):
        raise TerrainResolutionError(f"{p}: --resolution-m {resolution_m} but the file's cells are {rx} m")
    return a, float(rx), transform


def _terrain(args: argparse.Namespace) -> int:
    import numpy as np

    from vision.terrain import TerrainInputError, TerrainParams, assess_dem

    try:
        length, width = _parse_footprint(args.footprint_m)
        dem, res, transform = _read_raster(args.dem, args.resolution_m)
        hag = None
        if args.dtm or args.hag:
            layer, lres, _ = _read_raster(args.dtm or args.hag, res)
            if layer.shape != dem.shape:
                raise TerrainInputError(f"ground layer is {layer.shape}, the DEM {dem.shape}")
            hag = dem - layer if args.dtm else layer
        params = TerrainParams(
            footprint_length_m=length, footprint_width_m=width, n_footpads=args.footpads,
            max_slope_deg=args.max_slope_deg, clearance_m=args.clearance_m, n_headings=args.headings,
            max_height_above_ground_m=args.max_hag_m, max_sites=args.sites,
        )
        result = assess_dem(dem, res, params, hag_m=hag)
    except (ValueError, OSError) as exc:
        print(f"forcedland terrain: {exc}", file=sys.stderr)
        return 2
    if args.mask:
        import cv2

        cv2.imwrite(args.mask, np.where(result.safe, 255, 0).astype(np.uint8))
    if args.overlay:
        _write_overlay(args.overlay, dem, result, res)
    sites = []
    for s in result.sites:
        d: dict[str, Any] = {
            "center_px": [s.center_px[0], s.center_px[1]],
            "heading_deg": round(s.heading_deg, 3),
            "slope_deg": round(s.slope_deg, 3),
            "clearance_m": round(s.clearance_m, 4),
            "margin_m": round(s.margin_m, 3),
        }
        if transform is not None:
            x, y = transform @ (s.center_px[0] + 0.5, s.center_px[1] + 0.5)
            d["center_map"] = [round(float(x), 3), round(float(y), 3)]
        sites.append(d)
    if args.json:
        print(json.dumps({"sites": sites, "safe_fraction": round(result.safe_fraction, 6),
                          "resolution_m": res}))
    else:
        print(f"{args.dem}: {dem.shape[1]}x{dem.shape[0]} cells at {res} m, "
              f"safe {100 * result.safe_fraction:.1f}%")
        print(f"{'#':>3} {'col':>6} {'row':>6} {'heading':>8} {'slope':>7} {'clear_m':>8} {'margin_m':>9}")
        for i, s in enumerate(result.sites):
            print(f"{i:>3} {s.center_px[0]:>6} {s.center_px[1]:>6} {s.heading_deg:>8.1f} "
                  f"{s.slope_deg:>7.2f} {s.clearance_m:>8.3f} {s.margin_m:>9.1f}")
    return 0 if result.sites else 1


def _write_overlay(path: str, dem: Any, result: Any, res: float) -> None:
    import cv2
    import numpy as np

    z = np.where(np.isfinite(dem), dem, np.nanmin(dem)).astype(np.float32)
    gy, gx = np.gradient(z, res)
    shade = np.clip(0.5 + 0.5 * (-gx - gy) / np.sqrt(1 + gx * gx + gy * gy), 0, 1)
    grey = (shade * 200 + 30).astype(np.uint8)
    img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    img[result.safe] = (0.5 * img[result.safe] + 0.5 * np.array([0, 200, 0])).astype(np.uint8)
    img[~np.isfinite(dem)] = (0, 0, 160)
    scale = max(1, int(round(600 / max(dem.shape))))
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    for i, s in enumerate(result.sites):
        c = (int((s.center_px[0] + 0.5) * scale), int((s.center_px[1] + 0.5) * scale))
        cv2.circle(img, c, max(3, scale * 2), (0, 255, 255), 2)
        cv2.putText(img, str(i), (c[0] + 4, c[1] - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 255), 1)
    cv2.imwrite(path, img)


# ---------------------------------------------------------------------------------------------
# stereo


def _load_camera(path: str) -> Any:
    from flight.camera import load_calibration

    return load_calibration(path)


def _stereo(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from flight.camera import Mount, r_ned_from_cam
    from vision.depth_metrics import DepthMetricParams, assess_depth
    from vision.stereo import StereoParams, stereo_depth

    try:
        left = cv2.imread(args.left, cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(args.right, cv2.IMREAD_GRAYSCALE)
        if left is None or right is None:
            raise ValueError(f"could not read {'left ' + args.left if left is None else 'right ' + args.right}")
        cam = _load_camera(args.camera)
        if (cam.width_px, cam.height_px) != (left.shape[1], left.shape[0]):
            raise ValueError(
                f"calibration is {cam.width_px}x{cam.height_px} px but the images are "
                f"{left.shape[1]}x{left.shape[0]} px"
            )
        sp = StereoParams(num_disparities_px=args.num_disparities, block_size_px=args.block_size)
        st = stereo_depth(left, right, cam, args.baseline_m, sp)
        r = r_ned_from_cam(math.radians(args.roll_deg), math.radians(args.pitch_deg), 0.0, Mount())
        dp = DepthMetricParams.for_image(cam.width_px, vehicle_area_m2=args.vehicle_area_m2)
        a = assess_depth(st.depth_m, cam, r, dp, disparity_px=st.disparity_px)
    except (ValueError, OSError) as exc:
        print(f"forcedland stereo: {exc}", file=sys.stderr)
        return 2
    site = None
    if a.site is not None:
        site = {
            "center_px": [round(a.site.center_px[0], 1), round(a.site.center_px[1], 1)],
            "center_cam_m": [round(v, 3) for v in a.site.center_cam_m],
            "normal_ned": [round(v, 4) for v in a.site.normal_ned],
            "hull_area_m2": round(a.site.hull_area_m2, 3),
            "n_points": a.site.n_points,
        }
    med = float(np.nanmedian(st.depth_m)) if st.valid.any() else None
    out = {
        "valid_fraction": round(st.valid_fraction, 4),
        "depth_median_m": None if med is None else round(med, 3),
        "candidate_fraction": round(float(a.candidates.mean()), 4),
        "verdict": a.verdict.value,
        "reason": a.reason,
        "site": site,
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>20}: {v}")
    return 0 if a.site is not None and a.verdict.name == "OK" else 1
