"""The DEM footprint check on the real 2 m DSM/DTM of ../shared/data/aerial/dem (Alexandria,
VA): no site on a building footprint, none on slopes above the limit (checked independently),
none on nodata."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.test_terrain import footprint_offsets, reference
from vision.terrain import TerrainParams, assess_dem

L_M, W_M = 6.0, 4.0


def _read(path: Path) -> tuple[np.ndarray, object, object, float]:
    import rasterio

    with rasterio.open(path) as src:
        a = src.read(1).astype(np.float32)
        if src.nodata is not None:
            a[a == np.float32(src.nodata)] = np.nan
        return a, src.transform, src.crs, abs(src.transform.a)


@pytest.fixture(scope="module")
def dem_data(aerial_data: Path) -> dict:  # type: ignore[type-arg]
    from rasterio.crs import CRS
    from rasterio.features import rasterize
    from rasterio.warp import transform_geom

    d = aerial_data / "dem"
    dsm, tr, crs, res = _read(d / "opengeos_dsm.tif")
    dtm, tr2, crs2, res2 = _read(d / "opengeos_dtm.tif")
    assert crs == crs2 and tr == tr2 and res == res2 == 2.0  # same grid
    gj = json.loads((d / "opengeos_buildings.geojson").read_text())
    src_crs = CRS.from_user_input(gj["crs"]["properties"]["name"])  # CRS84 lon/lat
    assert src_crs != crs  # the footprints must be reprojected onto the UTM grid
    geoms = [transform_geom(src_crs, crs, f["geometry"]) for f in gj["features"]]
    bld = rasterize([(g, 1) for g in geoms], out_shape=dsm.shape, transform=tr, fill=0,
                    all_touched=True).astype(bool)
    hag = dsm - dtm
    p = TerrainParams(footprint_length_m=L_M, footprint_width_m=W_M)
    result = assess_dem(dsm, res, p, hag_m=hag)
    return {"dsm": dsm, "dtm": dtm, "hag": hag, "bld": bld, "res": res, "p": p, "a": result,
            "path": d}


def test_buildings_land_on_raised_cells(dem_data: dict) -> None:  # type: ignore[type-arg]
    """The reprojected footprints sit on the buildings of the DSM (a CRS mix-up would not)."""
    bld, hag = dem_data["bld"], dem_data["hag"]
    assert bld.sum() > 1000
    assert np.nanmedian(hag[bld]) > 3.0
    assert np.nanmedian(hag[~bld]) < np.nanmedian(hag[bld]) / 2


def test_no_site_on_a_building_or_nodata(dem_data: dict) -> None:  # type: ignore[type-arg]
    a, bld, hag, dsm, res = dem_data["a"], dem_data["bld"], dem_data["hag"], dem_data["dsm"], dem_data["res"]
    assert 0.02 < a.safe_fraction < 0.5 and len(a.sites) >= 5
    assert not (a.safe & bld).any()
    h, w = dsm.shape
    rows, cols = np.nonzero(a.safe)
    for r, c in zip(rows, cols, strict=True):
        fr, fc = footprint_offsets(L_M, W_M, float(a.heading_deg[r, c]), res)
        rr, cc = r + fr, c + fc
        assert rr.min() >= 0 and cc.min() >= 0 and rr.max() < h and cc.max() < w
        assert not bld[rr, cc].any()  # the whole footprint is off every building
        assert np.isfinite(hag[rr, cc]).all() and np.isfinite(dsm[rr, cc]).all()  # no nodata


def test_no_site_on_slopes_above_the_limit(dem_data: dict) -> None:  # type: ignore[type-arg]
    a, dsm, res, p = dem_data["a"], dem_data["dsm"], dem_data["res"], dem_data["p"]
    rows, cols = np.nonzero(a.safe)
    rng = np.random.default_rng(0)
    pick = rng.choice(rows.size, min(300, rows.size), replace=False)
    cells = [(int(rows[i]), int(cols[i])) for i in pick]
    cells += [(s.center_px[1], s.center_px[0]) for s in a.sites]
    for r, c in cells:  # independent footpad-plane fits (np.linalg.solve) at the chosen heading
        s_deg, clear_m = reference(dsm, res, L_M, W_M, 4, r, c, float(a.heading_deg[r, c]))
        assert s_deg < p.max_slope_deg + 1e-3
        assert clear_m < p.clearance_m + 1e-4
    # np.gradient-style least-squares planes over 5x5-cell windows: where the DSM is a plane
    # (max residual < 0.1 m) steeper than the limit + 3°, nothing may be accepted
    k = 2
    h, w = dsm.shape
    pad = np.pad(dsm.astype(np.float64), k, constant_values=np.nan)
    offs = [(i, j) for i in range(-k, k + 1) for j in range(-k, k + 1)]

    def sh(i: int, j: int) -> np.ndarray:
        return pad[k + i : k + i + h, k + j : k + j + w]

    mean = sum(sh(i, j) for i, j in offs) / len(offs)
    g_r = sum(i * sh(i, j) for i, j in offs) / sum(i * i for i, _ in offs)
    g_c = sum(j * sh(i, j) for i, j in offs) / sum(j * j for _, j in offs)
    resid = np.max([np.abs(sh(i, j) - (mean + g_r * i + g_c * j)) for i, j in offs], axis=0)
    slope = np.degrees(np.arctan(np.hypot(g_r, g_c) / res))
    gy, gx = np.gradient(dsm.astype(np.float64), res)
    grad_slope = np.degrees(np.arctan(np.hypot(gx, gy)))
    steep_plane = (resid < 0.1) & (slope > p.max_slope_deg + 3.0) & (grad_slope > p.max_slope_deg)
    assert steep_plane.sum() >= 10
    assert not (a.safe & steep_plane).any()


def test_dsm_alone_cannot_see_flat_roofs(dem_data: dict) -> None:  # type: ignore[type-arg]
    """Without the ground layer a flat roof is level terrain: the height-above-ground layer
    (DSM - DTM) is what keeps sites off roofs."""
    a = assess_dem(dem_data["dsm"], dem_data["res"], dem_data["p"])
    assert (a.safe & dem_data["bld"]).sum() > 100


def test_cli_on_the_geotiff(dem_data: dict, tmp_path: Path) -> None:  # type: ignore[type-arg]
    from companion.cli import main

    d = dem_data["path"]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["terrain", str(d / "opengeos_dsm.tif"), "--footprint-m", "6x4",
                   "--dtm", str(d / "opengeos_dtm.tif"), "--json", "--sites", "5"])
    assert rc == 0
    out = json.loads(buf.getvalue())
    assert out["safe_fraction"] == pytest.approx(dem_data["a"].safe_fraction, abs=1e-6)
    for s in out["sites"]:
        c, r = s["center_px"]
        assert not dem_data["bld"][r, c] and s["slope_deg"] < 10 and s["clearance_m"] < 0.39
        assert math.isfinite(s["center_map"][0])
    with contextlib.redirect_stderr(io.StringIO()) as err:
        rc = main(["terrain", str(d / "opengeos_dsm.tif"), "--footprint-m", "6x4", "--resolution-m", "1"])
    assert rc == 2 and "2.0 m" in err.getvalue()
