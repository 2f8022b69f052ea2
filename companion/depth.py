"""Depth evidence for the decision: a DEM (``[terrain] dem_file``, GeoTIFF) under the flight
area (I/O edge; the checks themselves are :func:`vision.terrain.plane_check`).

The GeoTIFF is opened once at start (rasterio: it reads any GDAL raster, CRS and nodata
included, which a hand-written TIFF reader would not) and read in ``tile_px`` square tiles
the first time a query needs them (an LRU of ``max_tiles``): a country-size DEM does not have
to fit a Pi's memory, and the flight area's few tiles are read once. Heights are bilinear.

:meth:`DemDepth.height_at` gives the ground height under a site (no flat-ground assumption);
:meth:`DemDepth.check_site` fits a plane to the DEM cells under the footprint (plus a cell of
margin) and refuses a site steeper than ``max_slope_deg`` or rougher than ``max_roughness_m``
(the largest deviation from that plane: a hedge, a roof edge, a bank), and a site on a
surface that stands more than ``max_step_m`` above the ground around it — a flat roof, which
the plane fit cannot see from inside it (:func:`vision.hazard_fusion.platform_drop_m` over
±``platform_radius_m``). Answers are cached per 0.1 m cell (sites are re-checked every frame).
"""

from __future__ import annotations

import logging
import math
from collections import OrderedDict
from typing import Any

import numpy as np

from companion.config import AppConfig, ConfigError

log = logging.getLogger(__name__)


class DemDepth:
    """A DEM read in tiles (see the module docstring). ``path``: GeoTIFF of heights, m AMSL."""

    def __init__(self, path: str, sigma_m: float = 0.5, max_slope_deg: float = 12.0,
                 max_roughness_m: float = 0.15, tile_px: int = 256, max_tiles: int = 64,
                 max_step_m: float = 1.0, platform_radius_m: float = 20.0) -> None:
        import rasterio

        self.path = path
        self.ds: Any = rasterio.open(path)
        if self.ds.count < 1:
            raise ValueError(f"{path}: no raster band")
        self.sigma_m = sigma_m
        self.max_slope_deg = max_slope_deg
        self.max_roughness_m = max_roughness_m
        self.max_step_m = max_step_m
        self.platform_radius_m = platform_radius_m
        self._checked: OrderedDict[tuple[int, int, int], str | None] = OrderedDict()
        self.tile_px = tile_px
        self.max_tiles = max_tiles
        self._tiles: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self.nodata = self.ds.nodata
        self.geographic = bool(self.ds.crs is None or self.ds.crs.is_geographic)
        t = self.ds.transform
        if self.geographic:
            lat_c = float(self.ds.bounds.bottom + self.ds.bounds.top) / 2.0
            self.cell_m = abs(t.a) * 111_320.0 * math.cos(math.radians(lat_c))
            self.cell_n_m = abs(t.e) * 110_574.0
        else:
            self.cell_m, self.cell_n_m = abs(t.a), abs(t.e)
        self.tiles_read = 0

    def describe(self) -> str:
        return (f"FL: depth from DEM {self.ds.width}x{self.ds.height} cells "
                f"{self.cell_m:.1f} m")

    # ------------------------------------------------------------------ reading
    def _tile(self, ti: int, tj: int) -> np.ndarray:
        key = (ti, tj)
        if key in self._tiles:
            self._tiles.move_to_end(key)
            return self._tiles[key]
        from rasterio.windows import Window

        tp = self.tile_px
        w = Window(tj * tp, ti * tp, min(tp, self.ds.width - tj * tp),
                   min(tp, self.ds.height - ti * tp))
        a = self.ds.read(1, window=w).astype(np.float64)
        if self.nodata is not None:
            a[a == self.nodata] = np.nan
        self._tiles[key] = a
        self.tiles_read += 1
        while len(self._tiles) > self.max_tiles:
            self._tiles.popitem(last=False)
        return a

    def _window(self, r0: int, c0: int, h: int, w: int) -> np.ndarray:
        """Cells [r0, r0+h) x [c0, c0+w); NaN outside the raster."""
        out = np.full((h, w), np.nan)
        tp = self.tile_px
        rr0, rr1 = max(r0, 0), min(r0 + h, self.ds.height)
        cc0, cc1 = max(c0, 0), min(c0 + w, self.ds.width)
        for ti in range(rr0 // tp, (rr1 - 1) // tp + 1 if rr1 > rr0 else 0):
            for tj in range(cc0 // tp, (cc1 - 1) // tp + 1 if cc1 > cc0 else 0):
                t = self._tile(ti, tj)
                a0, a1 = max(rr0, ti * tp), min(rr1, ti * tp + t.shape[0])
                b0, b1 = max(cc0, tj * tp), min(cc1, tj * tp + t.shape[1])
                out[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = t[a0 - ti * tp:a1 - ti * tp,
                                                          b0 - tj * tp:b1 - tj * tp]
        return out

    def _rowcol(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        x, y = lon_deg, lat_deg
        if not self.geographic:
            from rasterio.warp import transform

            xs, ys = transform("EPSG:4326", self.ds.crs, [lon_deg], [lat_deg])
            x, y = xs[0], ys[0]
        col, row = ~self.ds.transform @ (x, y)
        return float(row) - 0.5, float(col) - 0.5  # cell centres at integer row/col

    def height_at(self, lat_deg: float, lon_deg: float) -> float | None:
        """Bilinear ground height (m AMSL), None outside the DEM or on nodata."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            return None
        r, c = self._rowcol(lat_deg, lon_deg)
        r0, c0 = math.floor(r), math.floor(c)
        win = self._window(r0, c0, 2, 2)
        if not np.all(np.isfinite(win)):
            return None
        a, b = r - r0, c - c0
        h = ((1 - a) * (1 - b) * win[0, 0] + (1 - a) * b * win[0, 1] + a * (1 - b) * win[1, 0]
             + a * b * win[1, 1])
        return float(h)

    def check_site(self, lat_deg: float, lon_deg: float, footprint_m: float) -> str | None:
        """None if the DEM under the footprint is flat and smooth enough and not raised above
        the ground around it, else why not (cached per ~0.1 m)."""
        key = (round(lat_deg * 1e6), round(lon_deg * 1e6), round(footprint_m * 10))
        if key in self._checked:
            self._checked.move_to_end(key)
            return self._checked[key]
        why = self._check(lat_deg, lon_deg, footprint_m)
        self._checked[key] = why
        while len(self._checked) > 4096:
            self._checked.popitem(last=False)
        return why

    def _check(self, lat_deg: float, lon_deg: float, footprint_m: float) -> str | None:
        from vision.hazard_fusion import platform_drop_m
        from vision.terrain import plane_check

        r, c = self._rowcol(lat_deg, lon_deg)
        half = max(1, math.ceil((footprint_m / 2.0) / min(self.cell_m, self.cell_n_m)) + 1)
        win = self._window(round(r) - half, round(c) - half, 2 * half + 1, 2 * half + 1)
        if not np.all(np.isfinite(win)):
            return "outside the DEM"
        slope, rough = plane_check(win, self.cell_m, self.cell_n_m)
        if slope > self.max_slope_deg:
            return f"DEM slope {slope:.0f} deg > {self.max_slope_deg:g}"
        if rough > self.max_roughness_m:
            return f"DEM roughness {rough:.2f} m > {self.max_roughness_m:g}"
        if self.max_step_m > 0:
            k = max(2, math.ceil(self.platform_radius_m / min(self.cell_m, self.cell_n_m)))
            big = self._window(round(r) - k, round(c) - k, 2 * k + 1, 2 * k + 1)
            drop = platform_drop_m(big, step_m=max(0.3, 0.5 * self.max_step_m))
            if drop > self.max_step_m:
                return f"DEM raised {drop:.1f} m above the ground around it (a roof?)"
        return None


def load_depth(cfg: AppConfig) -> DemDepth | None:
    """The DEM of ``[terrain] dem_file`` (None when unset). A file that cannot be read is a
    configuration error naming the file."""
    t = cfg.terrain
    if not t.dem_file:
        return None
    try:
        return DemDepth(t.dem_file, t.dem_sigma_m, t.max_slope_deg, t.max_roughness_m,
                        max_step_m=t.max_step_m)
    except Exception as e:  # noqa: BLE001 - any failure is a bad config value
        raise ConfigError("terrain.dem_file", t.dem_file,
                          f"a readable GeoTIFF DEM ({type(e).__name__}: {e})") from e
