"""World files: :func:`save_world` / :func:`load_world` (PNG rasters + ``world.yaml``),
GeoTIFF and DEM loading (rasterio), labelled tiles and :func:`open_world` specs."""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pymap3d
import yaml

from sitl.world.generate import generate_world
from sitl.world.model import (
    BUILDING,
    COARSE_CLASSES,
    U8,
    UNLABELED,
    MovingObject,
    World,
)

log = logging.getLogger(__name__)

# =========================================================================================
# Loading and saving
# =========================================================================================

SIDECAR_NAME = "world.yaml"


def save_world(world: World, directory: str | Path) -> Path:
    """Write ``image.png``, ``labels.png``, optional ``elevation.npy`` and the sidecar
    ``world.yaml`` into ``directory``; returns the sidecar path (``load_world`` reads it)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(d / "image.png"), world.image_bgr):
        raise OSError(f"save_world: could not write {d / 'image.png'}")
    cv2.imwrite(str(d / "labels.png"), world.labels)
    meta: dict[str, Any] = {
        "image": "image.png",
        "labels": "labels.png",
        "origin_lat_deg": float(world.origin_lat_deg),
        "origin_lon_deg": float(world.origin_lon_deg),
        "origin": "image centre",
        "m_per_px": float(world.m_per_px),
        "m_per_px_row": None if world.m_per_px_row is None else float(world.m_per_px_row),
        "heading_deg": float(world.heading_deg),
        "ground_alt_amsl_m": float(world.ground_alt_amsl_m),
        "classes": {int(k): str(v) for k, v in world.classes.items()},
        "name": world.name,
    }
    if world.elevation_m is not None:
        np.save(d / "elevation.npy", world.elevation_m)
        meta["elevation"] = "elevation.npy"
        meta["elevation_reference"] = "metres above ground_alt_amsl_m"
    meta["objects"] = [
        {
            "kind": o.kind, "lat0_deg": o.lat0_deg, "lon0_deg": o.lon0_deg,
            "vel_ne_mps": list(o.vel_ne_mps), "t_start_s": o.t_start_s, "t_end_s": o.t_end_s,
            "size_m": list(o.size_m) if o.size_m else None, "heading_deg": o.heading_deg,
            "color_bgr": list(o.color_bgr),
        }
        for o in world.objects
    ]
    path = d / SIDECAR_NAME
    path.write_text(yaml.safe_dump(meta, sort_keys=False))
    return path


def _read_raster(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> npt.NDArray[Any]:
    if path.suffix.lower() == ".npy":
        return np.asarray(np.load(path))
    arr = cv2.imread(str(path), flags)
    if arr is None:
        try:
            import rasterio

            with rasterio.open(path) as ds:
                data = ds.read()
            arr = data[0] if data.shape[0] == 1 else np.moveaxis(data[:3][::-1], 0, -1)
        except Exception as exc:  # noqa: BLE001 - reported with the path
            raise OSError(f"cannot read raster {path}: {exc}") from exc
    return np.asarray(arr)


def load_world(path: str | Path) -> World:
    """Load a world: a directory holding ``world.yaml``, a sidecar ``.yaml`` itself, an image
    with a same-stem ``.yaml`` beside it, or a bare GeoTIFF (:func:`load_geotiff`).

    Sidecar keys: image, origin_lat_deg, origin_lon_deg (image centre), m_per_px; optional
    labels (uint8 class-id PNG), elevation (.npy/.tif, m above ground_alt_amsl_m),
    heading_deg, ground_alt_amsl_m, classes {id: name}, objects (MovingObject fields).
    """
    p = Path(path)
    if p.is_dir():
        p = p / SIDECAR_NAME
    if p.suffix.lower() not in (".yaml", ".yml"):
        side = p.with_suffix(".yaml")
        if side.exists():
            p = side
        elif p.suffix.lower() in (".tif", ".tiff"):
            return load_geotiff(p)
        else:
            raise FileNotFoundError(f"load_world: no sidecar {side} for image {path}")
    if not p.exists():
        raise FileNotFoundError(f"load_world: {p} not found")
    meta = yaml.safe_load(p.read_text()) or {}
    missing = [k for k in ("image", "origin_lat_deg", "origin_lon_deg", "m_per_px") if k not in meta]
    if missing:
        raise ValueError(f"load_world: sidecar {p} lacks {missing}")
    base = p.parent
    img = _read_raster(base / meta["image"], cv2.IMREAD_COLOR)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img = np.ascontiguousarray(img[:, :, :3]).astype(np.uint8)
    if meta.get("labels"):
        lab = _read_raster(base / meta["labels"], cv2.IMREAD_GRAYSCALE).astype(np.uint8)
    else:
        lab = np.full(img.shape[:2], UNLABELED, np.uint8)
    elev = None
    if meta.get("elevation"):
        elev = _read_raster(base / meta["elevation"]).astype(np.float32)
    classes = {int(k): str(v) for k, v in (meta.get("classes") or COARSE_CLASSES).items()}
    objs = [
        MovingObject(
            o["kind"], float(o["lat0_deg"]), float(o["lon0_deg"]), tuple(o.get("vel_ne_mps", (0, 0))),
            float(o.get("t_start_s", -math.inf)), float(o.get("t_end_s", math.inf)),
            tuple(o["size_m"]) if o.get("size_m") else None, o.get("heading_deg"),
            tuple(o.get("color_bgr", (40, 40, 200))),
        )
        for o in meta.get("objects") or []
    ]
    return World(
        image_bgr=img, labels=lab, origin_lat_deg=float(meta["origin_lat_deg"]),
        origin_lon_deg=float(meta["origin_lon_deg"]), m_per_px=float(meta["m_per_px"]),
        heading_deg=float(meta.get("heading_deg", 0.0)),
        ground_alt_amsl_m=float(meta.get("ground_alt_amsl_m", 0.0)), elevation_m=elev,
        classes=classes, objects=objs, name=str(meta.get("name", p.parent.name)),
        m_per_px_row=None if meta.get("m_per_px_row") is None else float(meta["m_per_px_row"]),
    )


def _georef(ds: Any) -> tuple[float, float, float, float, float | None]:
    """(lat, lon of the centre pixel, heading_deg, m_per_px, m_per_px_row or None) of an open
    rasterio dataset: the centre and steps along both raster axes go to WGS84 with
    ``rasterio.warp.transform`` and to local NED with pymap3d."""
    from rasterio.warp import transform as warp_transform

    if ds.crs is None:
        raise ValueError(f"{ds.name} has no CRS (not georeferenced)")
    h, w, tr = ds.height, ds.width, ds.transform
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    k = min(10.0, max(1.0, min(w, h) / 4))
    # pixel centres: (col + 0.5, row + 0.5) in the GDAL transform's corner convention
    cols = np.array([cx, cx, cx + k]) + 0.5
    rows = np.array([cy, cy - k, cy]) + 0.5
    xs, ys = tr @ (cols, rows)
    lons, lats = warp_transform(ds.crs, "EPSG:4326", list(xs), list(ys))
    n, e, _ = pymap3d.geodetic2ned(np.array(lats), np.array(lons), 0.0, lats[0], lons[0], 0.0)
    up_n, up_e = n[1] / k, e[1] / k
    rt_n, rt_e = n[2] / k, e[2] / k
    heading = math.degrees(math.atan2(up_e, up_n))
    mx, my = math.hypot(rt_n, rt_e), math.hypot(up_n, up_e)
    return float(lats[0]), float(lons[0]), heading, mx, None if abs(my / mx - 1) < 1e-9 else my


def load_dem(
    path: str | Path, ground_alt_amsl_m: float | None = None, buildings_geojson: str | Path | None = None
) -> World:
    """A DSM/DTM GeoTIFF (float, nodata filled with the minimum) as a :class:`World` with
    ``elevation_m`` = DEM - ``ground_alt_amsl_m`` (default: the DEM minimum), a grey hillshade
    image and labels 255 (or 5 inside the footprints of ``buildings_geojson``, any CRS the
    GeoJSON declares or WGS84)."""
    import rasterio

    p = Path(path)
    with rasterio.open(p) as ds:
        lat, lon, heading, mx, my = _georef(ds)
        dem = ds.read(1).astype(np.float64)
        nodata, tr, crs = ds.nodata, ds.transform, ds.crs
    bad = ~np.isfinite(dem) | ((dem == nodata) if nodata is not None else False)
    if bad.all():
        raise ValueError(f"load_dem: {p} has no valid cells")
    dem[bad] = dem[~bad].min()
    base = float(dem.min()) if ground_alt_amsl_m is None else float(ground_alt_amsl_m)
    gy, gx = np.gradient(dem, my or mx, mx)
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, gy)
    shade = np.cos(slope) * math.sin(math.radians(45)) + np.sin(slope) * math.cos(math.radians(45)) * np.cos(aspect - math.radians(315))
    grey = np.clip(shade * 200 + 30, 0, 255).astype(np.uint8)
    img = np.repeat(grey[:, :, None], 3, axis=2)
    lab = np.full(dem.shape, UNLABELED, np.uint8)
    if buildings_geojson is not None:
        from rasterio.features import rasterize
        from rasterio.warp import transform_geom

        gj = json.loads(Path(buildings_geojson).read_text())
        src_crs = (gj.get("crs") or {}).get("properties", {}).get("name", "EPSG:4326")
        geoms = [transform_geom(src_crs, crs, f["geometry"]) for f in gj.get("features", []) if f.get("geometry")]
        if geoms:
            mask = rasterize(geoms, out_shape=dem.shape, transform=tr, fill=0, default_value=1, dtype="uint8")
            lab[mask > 0] = BUILDING
    return World(
        image_bgr=img, labels=lab, origin_lat_deg=lat, origin_lon_deg=lon, m_per_px=mx,
        heading_deg=heading, ground_alt_amsl_m=base, elevation_m=(dem - base).astype(np.float32),
        name=p.stem, m_per_px_row=my,
    )


def save_dem(world: World, path: str | Path, cell_m: float = 0.5) -> Path:
    """The world's surface (``ground_alt_amsl_m + elevation_m``, m AMSL) as a north-up WGS84
    GeoTIFF of ``cell_m`` cells (area mean of the world's pixels), tiled 256 x 256 — what a
    vehicle's ``[terrain] dem_file`` holds (a DSM: roofs and crowns included). Needs a
    north-up world with elevation."""
    import rasterio
    from rasterio.transform import from_bounds

    if world.elevation_m is None:
        raise ValueError(f"save_dem: world {world.name!r} has no elevation")
    if abs(world.heading_deg) > 1e-9 or world.m_per_px_row is not None:
        raise ValueError("save_dem: wants a north-up world with square pixels")
    if not 0.05 <= cell_m <= 100.0:
        raise ValueError(f"save_dem: cell_m must be in [0.05, 100] m, got {cell_m}")
    w_m, h_m = world.size_m
    cols, rows = max(2, int(round(w_m / cell_m))), max(2, int(round(h_m / cell_m)))
    z = cv2.resize(world.elevation_m, (cols, rows), interpolation=cv2.INTER_AREA)
    # the raster's outer corners (pixel edges, half a pixel out from the corner centres)
    top, left = world.px_to_latlon(-0.5, -0.5)
    bottom, right = world.px_to_latlon(world.width_px - 0.5, world.height_px - 0.5)
    tr = from_bounds(float(left), float(bottom), float(right), float(top), cols, rows)
    out = Path(path)
    with rasterio.open(out, "w", driver="GTiff", height=rows, width=cols, count=1,
                       dtype="float32", crs="EPSG:4326", transform=tr, tiled=True,
                       blockxsize=256, blockysize=256) as ds:
        ds.write((z + np.float32(world.ground_alt_amsl_m)).astype(np.float32), 1)
    return out


def open_world(spec: str) -> World:
    """A world from a CLI-style spec: ``generated[:SEED]`` (the procedural world) or a path
    accepted by :func:`load_world` (directory, sidecar YAML, image with sidecar, GeoTIFF)."""
    if spec == "generated" or spec.startswith("generated:"):
        seed_s = spec.partition(":")[2] or "0"
        try:
            seed = int(seed_s)
        except ValueError:
            raise ValueError(f"open_world: seed must be an integer, got {seed_s!r} in {spec!r}") from None
        return generate_world(seed)
    return load_world(spec)


def load_geotiff(
    path: str | Path,
    labels_path: str | Path | None = None,
    label_map: Mapping[int, int] | None = None,
    ground_alt_amsl_m: float = 0.0,
) -> World:
    """A georeferenced orthophoto (any projected/geographic CRS) as a :class:`World`.

    The CRS/transform are read with rasterio; the centre pixel and steps along the raster
    axes are transformed to WGS84 (``rasterio.warp.transform``) and then to local NED
    (pymap3d) to get ``heading_deg`` (grid convergence included), ``m_per_px`` (columns) and
    ``m_per_px_row`` (rows) as true ground distances (Mercator scale accounted for). The grid
    is then treated as affine about the centre (projection curvature over the tile ignored).
    Alpha 0 / nodata pixels get label 255. ``labels_path``: optional mask on the same grid,
    values mapped through ``label_map`` (unmapped values -> 255).
    """
    import rasterio

    p = Path(path)
    with rasterio.open(p) as ds:
        lat0, lon0, heading, m_per_px, m_per_px_row = _georef(ds)
        data = ds.read()
        nodata = ds.nodata
        h, w = ds.height, ds.width
        interp = list(ds.colorinterp)
    if data.dtype != np.uint8:
        lo, hi = np.percentile(data[:3], (1, 99))
        data = np.clip((data.astype(np.float64) - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
    if data.shape[0] >= 3:
        img = np.ascontiguousarray(np.moveaxis(data[:3][::-1], 0, -1))
    else:
        img = np.ascontiguousarray(np.repeat(data[0][:, :, None], 3, axis=2))
    invalid = np.zeros((h, w), bool)
    if rasterio.enums.ColorInterp.alpha in interp:
        invalid |= data[interp.index(rasterio.enums.ColorInterp.alpha)] == 0
    elif nodata is not None:
        invalid |= (data[: min(3, data.shape[0])] == nodata).all(axis=0)
    if labels_path is not None:
        raw = _read_raster(Path(labels_path), cv2.IMREAD_UNCHANGED)
        if raw.ndim == 3:
            raw = raw[:, :, 0]
        lab = _map_labels(raw, label_map)
    else:
        lab = np.full((h, w), UNLABELED, np.uint8)
    lab[invalid] = UNLABELED
    return World(
        image_bgr=img, labels=lab, origin_lat_deg=lat0, origin_lon_deg=lon0,
        m_per_px=m_per_px, heading_deg=heading, ground_alt_amsl_m=ground_alt_amsl_m,
        name=p.stem, m_per_px_row=m_per_px_row,
    )


def _map_labels(raw: npt.NDArray[Any], label_map: Mapping[int, int] | None) -> U8:
    if label_map is None:
        return np.asarray(raw, dtype=np.uint8).copy()
    lut = np.full(256, UNLABELED, np.uint8)
    for src, dst in label_map.items():
        lut[int(src)] = int(dst)
    return lut[np.asarray(raw, dtype=np.uint8)]


def load_labelled_tile(
    image_path: str | Path,
    mask_path: str | Path | None,
    origin_lat_deg: float,
    origin_lon_deg: float,
    m_per_px: float = 1.0,
    heading_deg: float = 0.0,
    ground_alt_amsl_m: float = 0.0,
    label_map: Mapping[int, int] | None = None,
) -> World:
    """A non-georeferenced labelled tile (e.g. the Dubai images + ``masks_coarse``) placed at
    the given origin (image centre) and scale (~1 m/px for Dubai; the GSD is undocumented)."""
    img = _read_raster(Path(image_path), cv2.IMREAD_COLOR)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img = np.ascontiguousarray(img[:, :, :3]).astype(np.uint8)
    if mask_path is not None:
        raw = _read_raster(Path(mask_path), cv2.IMREAD_UNCHANGED)
        if raw.ndim == 3:
            raw = raw[:, :, 0]
        lab = _map_labels(raw, label_map)
        if lab.shape != img.shape[:2]:
            raise ValueError(f"load_labelled_tile: mask {lab.shape} does not match image {img.shape[:2]}")
    else:
        lab = np.full(img.shape[:2], UNLABELED, np.uint8)
    return World(
        image_bgr=img, labels=lab, origin_lat_deg=origin_lat_deg, origin_lon_deg=origin_lon_deg,
        m_per_px=m_per_px, heading_deg=heading_deg, ground_alt_amsl_m=ground_alt_amsl_m,
        name=Path(image_path).stem,
    )
