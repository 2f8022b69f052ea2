"""Named worlds for seeded runs (a campaign's ``world`` dimension): a name + a seed + the SITL
home → a :class:`sitl.world.World` centred on the home, the same bits every time.

Names (:func:`check_world_name`):

* ``procedural`` — :func:`sitl.world.generate_world` of the seed (the scenario suite's own
  world; :mod:`companion.scenarios` builds and caches it).
* ``real:tune`` / ``real:report`` — real aerial textures: the seven layouts of
  :mod:`sitl.realworld` (car park, roofs, river bank, ... composed from the georeferenced
  orthophotos of ``../shared/data/aerial/georef`` with exact labels) composed with the seed and
  tiled, each tile seeded-flipped, into a :data:`REAL_TILES` grid (320 m × 288 m at 0.1 m/px).
  The split is :mod:`sitl.realworld`'s (textures disjoint by source image).
* ``dem:<stem>`` — the procedural world of the seed over real terrain: the DEM GeoTIFF
  ``../shared/data/aerial/dem/<stem>.tif`` (e.g. ``dem:opengeos_dtm``, 2 m, 566 m × 518 m,
  7–22 m), a window of the world's size at a seeded offset, bilinear onto the world grid,
  relative to its value at the home (``elevation_m``; the home stays at its altitude). The
  DEM's grid is taken as north-up (UTM grid convergence, < 1° there, ignored); nodata cells
  take the window's median. The simulator's ground follows it (:func:`terrain_fn`); the
  synthetic camera still renders the texture on the flat datum.

Data are read in place from the shared folder (``$FORCEDLAND_SHARED_DATA`` or
``../shared/data`` of the repository root), never copied. A worker keeps the last four worlds
it built (:func:`named_world`; each call returns its own copy: runs add moving objects).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

import numpy as np

from sitl.realworld import LAYOUTS, WORLD_GSD_M, compose, data_dir
from sitl.world import World, generate_world

REAL_SPLITS = ("tune", "report")
REAL_TILES = (5, 8)  # (columns, rows) of 64 m x 36 m realworld tiles
PROCEDURAL = "procedural"
_CACHE: dict[tuple[Any, ...], World] = {}
_CACHE_MAX = 4


def shared_data_dir() -> Path:
    """``$FORCEDLAND_SHARED_DATA`` or ``../shared/data`` of the repository root."""
    root = os.environ.get("FORCEDLAND_SHARED_DATA")
    return Path(root) if root else Path(__file__).resolve().parents[2] / "shared" / "data"


def dem_path(stem: str) -> Path:
    return shared_data_dir() / "aerial" / "dem" / f"{stem}.tif"


def parse_world_name(name: str) -> tuple[str, str]:
    """``(kind, arg)`` of a world name, ValueError naming what is wrong (no file access)."""
    if not isinstance(name, str):
        raise ValueError(f"world: want a name, got {name!r}")
    if name == PROCEDURAL:
        return PROCEDURAL, ""
    kind, sep, arg = name.partition(":")
    if kind == "real" and sep and arg in REAL_SPLITS:
        return kind, arg
    if kind == "dem" and sep and arg and all(c.isalnum() or c in "_-." for c in arg):
        return kind, arg
    raise ValueError(f"world: {name!r} unknown; want 'procedural', 'real:tune', 'real:report' "
                     "or 'dem:<stem>' (a GeoTIFF in ../shared/data/aerial/dem)")


def check_world_name(name: str) -> None:
    """:func:`parse_world_name` and the data it needs is there (ValueError naming the file)."""
    kind, arg = parse_world_name(name)
    if kind == "real":
        if not data_dir().is_dir():
            raise ValueError(f"world {name!r}: needs the aerial orthophotos in {data_dir()} "
                             "(not there)")
    elif kind == "dem" and not dem_path(arg).is_file():
        have = sorted(p.stem for p in dem_path(arg).parent.glob("*.tif"))
        raise ValueError(f"world {name!r}: no DEM {dem_path(arg)}; there: {have}")


def named_world(name: str, seed: int, home: tuple[float, float, float]) -> World:
    """The world ``name`` of ``seed`` centred on ``home`` (lat, lon, alt AMSL), a fresh copy."""
    kind, arg = parse_world_name(name)
    key = (name, int(seed), tuple(float(x) for x in home))
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_MAX:
            _CACHE.pop(next(iter(_CACHE)))
        if kind == "real":
            _CACHE[key] = _real_world(arg, int(seed), home)
        elif kind == "dem":
            _CACHE[key] = _dem_world(arg, int(seed), home)
        else:
            _CACHE[key] = generate_world(seed=int(seed), origin_lat_deg=home[0],
                                         origin_lon_deg=home[1], ground_alt_amsl_m=home[2],
                                         with_elevation=False)
    return copy.deepcopy(_CACHE[key])


def _real_world(split: str, seed: int, home: tuple[float, float, float]) -> World:
    tiles = [compose(lay, seed, split) for lay in LAYOUTS]
    rng = np.random.default_rng([seed, 9127, REAL_SPLITS.index(split)])
    cols, rows = REAL_TILES
    th, tw = tiles[0].labels.shape
    img = np.empty((rows * th, cols * tw, 3), np.uint8)
    lab = np.empty((rows * th, cols * tw), np.uint8)
    for r in range(rows):
        for c in range(cols):
            t = tiles[int(rng.integers(len(tiles)))]
            fy, fx = (-1 if rng.random() < 0.5 else 1), (-1 if rng.random() < 0.5 else 1)
            img[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = t.image_bgr[::fy, ::fx]
            lab[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = t.labels[::fy, ::fx]
    return World(image_bgr=img, labels=lab, origin_lat_deg=home[0], origin_lon_deg=home[1],
                 m_per_px=WORLD_GSD_M, ground_alt_amsl_m=home[2], name=f"real_{split}_s{seed}")


def _dem_world(stem: str, seed: int, home: tuple[float, float, float]) -> World:
    import cv2
    import rasterio

    base = generate_world(seed=seed, origin_lat_deg=home[0], origin_lon_deg=home[1],
                          ground_alt_amsl_m=home[2], with_elevation=False)
    with rasterio.open(dem_path(stem)) as ds:
        dem = ds.read(1).astype(np.float64)
        res_m = float(abs(ds.res[0]))
        nodata = ds.nodata
    valid = np.isfinite(dem) & ((dem != nodata) if nodata is not None else True)
    h, w = base.labels.shape
    win_c = min(dem.shape[1], int(round(w * base.m_per_px / res_m)))
    win_r = min(dem.shape[0], int(round(h * base.m_per_px / res_m)))
    rng = np.random.default_rng([seed, 5501])
    r0 = int(rng.integers(0, dem.shape[0] - win_r + 1))
    c0 = int(rng.integers(0, dem.shape[1] - win_c + 1))
    win = dem[r0:r0 + win_r, c0:c0 + win_c].copy()
    ok = valid[r0:r0 + win_r, c0:c0 + win_c]
    if not ok.any():
        raise ValueError(f"world dem:{stem}: window {r0},{c0} of seed {seed} is all nodata")
    win[~ok] = float(np.median(win[ok]))
    el = cv2.resize(win.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)

    def make(elev: Any) -> World:
        return World(image_bgr=base.image_bgr, labels=base.labels, origin_lat_deg=home[0],
                     origin_lon_deg=home[1], m_per_px=base.m_per_px,
                     ground_alt_amsl_m=home[2], elevation_m=elev, objects=list(base.objects),
                     features=list(base.features), name=f"dem_{stem}_s{seed}")

    # relative to the terrain at the home (bilinear there, as the simulator samples it)
    return make(el - np.float32(make(el).elevation_at(home[0], home[1]) - home[2]))


def terrain_fn(world: World, frame: Any) -> Any:
    """``(north_m, east_m) -> ground height above the home (m)`` for
    :attr:`sitl.sim.Simulator.terrain_height_m` (``frame``: the simulator's local frame)."""

    def terrain(n: float, e: float) -> float:
        lat, lon, _ = frame.to_geodetic(n, e, 0.0)
        return world.elevation_at(lat, lon) - frame.alt0

    return terrain
