"""Geolocation on a hillside with and without the DEM (issue 15, "depth in the decision").

World: a GeoTIFF DEM (1 m cells, 400 x 400 m, written to a temporary file and read back by
:class:`companion.depth.DemDepth` as the app reads ``[terrain] dem_file``): flat at the home
height west of home, a hillside rising east of it at 22 deg, levelling off 45 m above home,
with 0.3 m of rolling relief. The vehicle flies seeded passes at 75 m above home over the
hillside (40-70 m above the ground below it), heading random, attitude 0-6 deg; a 1280x720
80 deg nadir camera sees ground points on the DEM surface; each is detected at its true
projection + 1.5 px; the pose told to the companion is off by 0.5 deg (attitude, white per
frame) and 0.3 m (position).

* flat     — :func:`companion.sites.geolocate_flat` at the home height (no depth: what the
             app does without a DEM);
* dem      — the ray cut with the DEM (:meth:`companion.site_tracks.SiteTracks.terrain_point`,
             fixed-point iteration from the flat answer's height), single frame;
* dem_refined — the DEM heights as the track's ground prior, 8 frames per site;
* app      — the app's own path with ``[terrain] dem_file``: the frame's pose on the ground
             under the vehicle (:meth:`companion.capture_pose.CapturePose.ground_under`, the
             DEM bound by :meth:`companion.site_tracks.AppSiteTracks.bind`), the finder's flat
             geolocation at that height, then :meth:`AppSiteTracks.apply` (the ray cut with
             the DEM and the track) — the first frame, and after the pass (app_refined).

Also printed: the vehicle's height above the ground under it as the app takes it, from home
(before: ``agl_err_home``) and from the DEM (``agl_err_dem``), |error| p50 (m).

Last line: hillside_err_m_p50_flat, _dem, _dem_refined, _app, _app_refined (m),
flat_err_m_p90, agl_err_m_p50_home / _dem and the number of sites. Seeds: BENCH_SEEDS
(default 2001-2004).
"""

from __future__ import annotations

import math
import os
import sys
import tempfile

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_BENCH = os.path.join(_ROOT, "bench")
sys.path[:] = [_ROOT] + [p for p in sys.path if os.path.abspath(p or ".") not in (_ROOT, _BENCH)]

import numpy as np  # noqa: E402

from companion.capture_pose import CapturePose  # noqa: E402
from companion.depth import DemDepth  # noqa: E402
from companion.site_tracks import AppSiteTracks, Detection, SiteTracks, TrackParams  # noqa: E402
from companion.sites import FinderResult, GeoSite, PoseAtCapture, geolocate_flat  # noqa: E402
from companion.statemachine import CandidateSite  # noqa: E402
from flight.camera import CameraIntrinsics, Mount  # noqa: E402
from flight.geodesy import LocalFrame  # noqa: E402
from flight.geometry import CameraPose, project_to_pixel  # noqa: E402

SEEDS = [int(s) for s in os.environ.get("BENCH_SEEDS", "2001,2002,2003,2004").split(",")]
HOME = (47.3977, 8.5456, 489.0)
FRAME = LocalFrame(*HOME)
CAM = CameraIntrinsics.from_fov(1280, 720, 80.0)
MOUNT = Mount(0.0, 0.0, 0.0)
ALT_ABOVE_HOME_M = 75.0
N_CELLS = 400
SLOPE_DEG = 22.0
TOP_M = 45.0
KEYS = ("flat", "dem", "dem_refined", "app", "app_refined", "agl_err_home", "agl_err_dem")


def terrain(n_m: np.ndarray, e_m: np.ndarray) -> np.ndarray:
    """True ground height above home (m) at NED north/east."""
    rise = np.clip(np.asarray(e_m) * math.tan(math.radians(SLOPE_DEG)), 0.0, TOP_M)
    return rise + 0.3 * np.sin(np.asarray(n_m) / 7.0) * np.cos(np.asarray(e_m) / 9.0)


def write_dem(path: str) -> None:
    import rasterio
    from rasterio.transform import from_origin

    c = np.arange(N_CELLS) - N_CELLS / 2 + 0.5  # cell centres, m from home
    nn, ee = np.meshgrid(-c, c, indexing="ij")  # row 0 = north
    h = HOME[2] + terrain(nn, ee)
    m_lat = 111_132.954 - 559.822 * math.cos(2 * math.radians(HOME[0]))
    m_lon = 111_412.84 * math.cos(math.radians(HOME[0]))
    lat_top, lon_left = HOME[0] + (N_CELLS / 2) / m_lat, HOME[1] - (N_CELLS / 2) / m_lon
    tr = from_origin(lon_left, lat_top, 1.0 / m_lon, 1.0 / m_lat)
    with rasterio.open(path, "w", driver="GTiff", height=N_CELLS, width=N_CELLS, count=1,
                       dtype="float32", crs="EPSG:4326", transform=tr, tiled=True,
                       blockxsize=256, blockysize=256) as ds:
        ds.write(h.astype(np.float32), 1)


def run_seed(seed: int, dem: DemDepth) -> dict[str, list[float]]:
    rng = np.random.default_rng(seed)
    out: dict[str, list[float]] = {k: [] for k in KEYS}
    for _ in range(25):  # passes: one site each, 8 frames along a 16 m leg
        n0, e0 = rng.uniform(-60, 60), rng.uniform(60, 140)  # over the hillside / plateau
        yaw = rng.uniform(-math.pi, math.pi)
        sn, se = n0 + rng.uniform(-20, 20), e0 + rng.uniform(-20, 20)
        site = np.array([sn, se, -float(terrain(np.array(sn), np.array(se)))])
        lat_s, lon_s, alt_s = FRAME.to_geodetic(site)
        tracks = SiteTracks(CAM, MOUNT, TrackParams(ground_sigma_m=1.0))
        app = AppSiteTracks(CAM, MOUNT, TrackParams(ground_sigma_m=1.0), buffer_m=1.0,
                            ground_alt_fn=dem.height_at)
        cap = CapturePose()
        app.bind(cap)
        est = None
        app_err, first_app = math.nan, False
        for k in range(8):
            n = n0 + 2.0 * k * math.cos(yaw)
            e = e0 + 2.0 * k * math.sin(yaw)
            r, p = rng.uniform(-0.1, 0.1, 2)
            lat, lon, alt = FRAME.to_geodetic((n, e, -ALT_ABOVE_HOME_M))
            true = CameraPose(lat, lon, alt, r, p, yaw, float(k))
            try:
                u, v = project_to_pixel(CAM, MOUNT, true, lat_s, lon_s, alt_s)
            except ValueError:
                continue
            if not (40 < u < CAM.width_px - 40 and 40 < v < CAM.height_px - 40):
                continue
            px = (u + rng.normal(0, 1.5), v + rng.normal(0, 1.5))
            da = rng.normal(0, math.radians(0.5), 3)
            dp = rng.normal(0, 0.3, 2)
            tl, tn, _ = FRAME.to_geodetic((n + dp[0], e + dp[1], -ALT_ABOVE_HOME_M))
            told = CameraPose(tl, tn, alt, r + da[0], p + da[1], yaw + da[2], float(k),
                              np.eye(3) * 0.09, np.eye(3) * math.radians(0.5) ** 2)
            # the app: the pose on the ground under the vehicle, finder, tracks with the DEM
            g = cap.ground_under(tl, tn, HOME[2])
            true_g = HOME[2] + float(terrain(np.array(n), np.array(e)))
            out["agl_err_home"].append(abs(HOME[2] - true_g))
            out["agl_err_dem"].append(abs(g - true_g))
            pac = PoseAtCapture(tl, tn, alt, told.roll_rad, told.pitch_rad, told.yaw_rad,
                                t_s=float(k), ground_alt_amsl_m=g, pos_sigma_m=0.3,
                                att_sigma_rad=math.radians(0.5))
            geo = geolocate_flat(CAM, MOUNT, pac, np.array([px]))
            if geo.valid[0]:
                fl, fo, _ = FRAME.to_geodetic((n + dp[0] + geo.ne_m[0, 0],
                                               e + dp[1] + geo.ne_m[0, 1], 0.0))
                cs = CandidateSite(rank=1, lat_deg=fl, lon_deg=fo, ground_alt_amsl_m=g,
                                   class_name="grass", suitability=0.9, risk=0.1,
                                   distance_m=0.0, bearing_deg=0.0, ellipse_95_m=0.5,
                                   free_margin_m=5.0)
                res = app.apply(FinderResult(float(k), True, "ok",
                                             (GeoSite(cs, (), px, float(k)),), 0.01, 0.0),
                                pac, np.eye(2) * 0.09)
                if res.sites:
                    a = res.sites[0].site
                    pn, pe, _ = FRAME.to_ned(a.lat_deg, a.lon_deg, HOME[2])
                    app_err = float(np.hypot(pn - sn, pe - se))
                    if not first_app:  # the first frame that saw it
                        out["app"].append(app_err)
                        first_app = True
            if k == 0 or est is None:
                pac = PoseAtCapture(tl, tn, alt, told.roll_rad, told.pitch_rad, told.yaw_rad,
                                    t_s=float(k), ground_alt_amsl_m=HOME[2])
                geo = geolocate_flat(CAM, MOUNT, pac, np.array([px]))
                if geo.valid[0]:
                    out["flat"].append(float(np.hypot(n + dp[0] + geo.ne_m[0, 0] - sn,
                                                      e + dp[1] + geo.ne_m[0, 1] - se)))
                x = tracks.terrain_point(told, px, HOME[2], dem.height_at)
                if x is not None:
                    la, lo, _ = tracks.frame.to_geodetic(x)  # type: ignore[union-attr]
                    pn, pe, _ = FRAME.to_ned(la, lo, HOME[2])
                    out["dem"].append(float(np.hypot(pn - sn, pe - se)))
            x = tracks.terrain_point(told, px, HOME[2], dem.height_at)
            if x is None:
                continue
            h = tracks.frame.alt0_m - float(x[2])  # type: ignore[union-attr]
            (est,) = tracks.update(told, [Detection(px, h)], np.eye(2) * 0.09)
        if est is not None and est.n_rays >= 4:
            pn, pe, _ = FRAME.to_ned(est.lat_deg, est.lon_deg, HOME[2])
            out["dem_refined"].append(float(np.hypot(pn - sn, pe - se)))
            if math.isfinite(app_err):
                out["app_refined"].append(app_err)
    return out


def main() -> int:
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "hillside.tif")
        write_dem(path)
        dem = DemDepth(path)
        allv: dict[str, list[float]] = {k: [] for k in KEYS}
        print(f"seeds {SEEDS}; DEM {N_CELLS}x{N_CELLS} 1 m, hillside {SLOPE_DEG:g} deg up to "
              f"{TOP_M:g} m above home; vehicle {ALT_ABOVE_HOME_M:g} m above home")
        print(f"{'seed':>5s} {'n':>4s} {'flat_p50':>9s} {'dem_p50':>8s} {'refined_p50':>11s} "
              f"{'app_p50':>8s} {'app_ref_p50':>11s} {'agl_err_home':>12s} {'agl_err_dem':>11s}")
        for s in SEEDS:
            o = run_seed(s, dem)
            for k in allv:
                allv[k] += o[k]
            print(f"{s:5d} {len(o['dem']):4d} {np.median(o['flat']):9.2f} "
                  f"{np.median(o['dem']):8.2f} {np.median(o['dem_refined']):11.2f} "
                  f"{np.median(o['app']):8.2f} {np.median(o['app_refined']):11.2f} "
                  f"{np.median(o['agl_err_home']):12.2f} {np.median(o['agl_err_dem']):11.2f}")
        print(f"DEM tiles read: {dem.tiles_read}")
    p50 = {k: float(np.median(v)) for k, v in allv.items()}
    print(f"hillside_err_m_p50_flat={p50['flat']:.2f} hillside_err_m_p50_dem={p50['dem']:.2f} "
          f"hillside_err_m_p50_dem_refined={p50['dem_refined']:.2f} "
          f"hillside_err_m_p50_app={p50['app']:.2f} "
          f"hillside_err_m_p50_app_refined={p50['app_refined']:.2f} "
          f"flat_err_m_p90={np.percentile(allv['flat'], 90):.2f} "
          f"agl_err_m_p50_home={p50['agl_err_home']:.2f} agl_err_m_p50_dem={p50['agl_err_dem']:.2f} "
          f"n_sites={len(allv['dem'])} seeds={','.join(map(str, SEEDS))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
