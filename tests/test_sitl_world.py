"""sitl.world: procedural generator, georeferencing, ground-truth lookups, loaders."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pymap3d
import pytest

from sitl.world import (
    BUILDING,
    GRASS,
    PERSON,
    ROAD,
    TREES,
    UNLABELED,
    VEHICLE,
    MovingObject,
    World,
    WorldGenParams,
    generate_world,
    is_safe_class,
    load_dem,
    load_geotiff,
    load_labelled_tile,
    load_world,
    open_world,
    save_world,
)

LAT0, LON0, ALT0 = -35.363261, 149.165230, 584.0
PARAMS = WorldGenParams(n_buildings=60, clear_radius_m=10.0)


def small_world(heading_deg: float = 0.0, m_per_px: float = 0.5) -> World:
    """100 x 80 px: left half grass (1), right half road (4), a 10x10 px building at
    rows 10..19, cols 60..69."""
    lab = np.full((80, 100), GRASS, np.uint8)
    lab[:, 50:] = ROAD
    lab[10:20, 60:70] = BUILDING
    img = np.zeros((80, 100, 3), np.uint8)
    img[lab == GRASS] = (60, 140, 80)
    img[lab == ROAD] = (70, 70, 70)
    img[lab == BUILDING] = (60, 70, 160)
    return World(img, lab, LAT0, LON0, m_per_px, heading_deg, ALT0)


@pytest.fixture(scope="module")
def gen() -> World:
    return generate_world(7, size_m=(120.0, 100.0), m_per_px=0.2, params=PARAMS)


def test_generator_is_deterministic_under_seed(gen: World) -> None:
    again = generate_world(7, size_m=(120.0, 100.0), m_per_px=0.2, params=PARAMS)
    other = generate_world(8, size_m=(120.0, 100.0), m_per_px=0.2, params=PARAMS)
    assert gen.image_bgr.shape == (500, 600, 3)
    assert np.array_equal(gen.image_bgr, again.image_bgr)
    assert np.array_equal(gen.labels, again.labels)
    assert gen.elevation_m is not None and again.elevation_m is not None
    assert np.array_equal(gen.elevation_m, again.elevation_m)
    assert gen.objects == again.objects
    assert not np.array_equal(gen.labels, other.labels)
    assert np.mean(gen.image_bgr != other.image_bgr) > 0.5


def test_generator_has_every_class_and_a_clear_centre() -> None:
    w = generate_world(3, size_m=(300.0, 300.0), m_per_px=0.2)
    present = set(np.unique(w.labels).tolist())
    assert {1, 2, 3, 4, 5, 6, 7, 8} <= present
    assert UNLABELED not in present
    # the clear zone (25 m radius) at the centre is open grass or bare soil only
    cy, cx = (w.height_px - 1) / 2, (w.width_px - 1) / 2
    yy, xx = np.ogrid[: w.height_px, : w.width_px]
    disk = (xx - cx) ** 2 + (yy - cy) ** 2 <= (24.0 / w.m_per_px) ** 2
    assert set(np.unique(w.labels[disk]).tolist()) <= {GRASS, 8}
    kinds = {o.kind for o in w.objects}
    assert kinds == {"vehicle", "person"}


def test_generated_labels_are_exact_on_feature_polygons(gen: World) -> None:
    assert gen.elevation_m is not None
    buildings = [f for f in gen.features if f.kind == "building"]
    assert len(buildings) >= 2
    for f in buildings:
        poly = np.array(f.polygon_px, np.float32)
        x0, y0 = np.floor(poly.min(0)).astype(int) - 2
        x1, y1 = np.ceil(poly.max(0)).astype(int) + 3
        yy, xx = np.mgrid[y0:y1, x0:x1]
        dist = np.array([
            cv2.pointPolygonTest(poly, (float(x), float(y)), True)
            for x, y in zip(xx.ravel(), yy.ravel(), strict=True)
        ]).reshape(xx.shape)
        inside = dist > 0.75
        outside = dist < -0.75
        assert inside.sum() > 20
        assert (gen.labels[y0:y1, x0:x1][inside] == BUILDING).all()
        assert not (gen.labels[y0:y1, x0:x1][outside] == BUILDING).any()
        el = gen.elevation_m[y0:y1, x0:x1][inside]
        assert np.allclose(el, f.height_m)
    # every building/tree pixel is raised, every other pixel is at the datum
    el = gen.elevation_m
    assert (el[gen.labels == BUILDING] > 1.0).all()
    raised = el > 0
    assert set(np.unique(gen.labels[raised]).tolist()) <= {BUILDING, TREES}


def test_geometry_heading_and_round_trip() -> None:
    w = small_world(heading_deg=0.0)
    cx, cy = w.centre_px
    assert (cx, cy) == (49.5, 39.5)
    lat, lon = w.px_to_latlon(cx, cy)
    assert lat == pytest.approx(LAT0, abs=1e-12) and lon == pytest.approx(LON0, abs=1e-12)
    # 10 m north of the origin is 20 px up; 10 m east is 20 px right
    la, lo, _ = pymap3d.ned2geodetic(10.0, 0.0, 0.0, LAT0, LON0, ALT0)
    col, row = w.latlon_to_px(la, lo)
    assert (col, row) == pytest.approx((cx, cy - 20.0), abs=1e-6)
    la, lo, _ = pymap3d.ned2geodetic(0.0, 10.0, 0.0, LAT0, LON0, ALT0)
    assert w.latlon_to_px(la, lo) == pytest.approx((cx + 20.0, cy), abs=1e-6)
    # image up toward east: east is up, north is to the left
    w90 = small_world(heading_deg=90.0)
    assert w90.latlon_to_px(la, lo) == pytest.approx((cx, cy - 20.0), abs=1e-6)
    la, lo, _ = pymap3d.ned2geodetic(10.0, 0.0, 0.0, LAT0, LON0, ALT0)
    assert w90.latlon_to_px(la, lo) == pytest.approx((cx - 20.0, cy), abs=1e-6)
    # round trip at an arbitrary heading
    w30 = small_world(heading_deg=30.0)
    la, lo = w30.px_to_latlon(12.25, 70.5)
    assert w30.latlon_to_px(la, lo) == pytest.approx((12.25, 70.5), abs=1e-6)


def test_label_at_known_positions() -> None:
    w = small_world(heading_deg=30.0)
    for col, row in ((5, 5), (64, 14), (80, 60), (49, 0), (50, 79)):
        la, lo = w.px_to_latlon(col, row)
        assert w.label_at(la, lo) == w.labels[row, col]
    la, lo = w.px_to_latlon(64.0, 14.0)
    assert w.label_at(la, lo) == BUILDING
    la, lo = w.px_to_latlon(-3.0, 14.0)  # off the raster
    assert w.label_at(la, lo) == UNLABELED
    assert is_safe_class(GRASS) and is_safe_class(8)
    assert not any(is_safe_class(k) for k in (0, 2, 3, 4, 5, 6, 7, 9, 255))


def test_labels_in_footprint_counts_and_safe_fraction() -> None:
    w = small_world(m_per_px=1.0)
    # 20 m (north) x 20 m (east) centred on the grass/road boundary (col 49.5)
    la, lo = w.px_to_latlon(49.5, 50.0)
    fp = w.labels_in_footprint(la, lo, 20.0, 20.0, heading_deg=0.0)
    assert set(fp.counts) == {GRASS, ROAD}
    assert fp.counts[GRASS] == fp.counts[ROAD]
    assert fp.safe_fraction == pytest.approx(0.5)
    # the building square: a 6 m footprint fully inside it
    la, lo = w.px_to_latlon(64.5, 14.5)
    fp = w.labels_in_footprint(la, lo, 6.0, 6.0, heading_deg=45.0)
    assert set(fp.counts) == {BUILDING} and fp.safe_fraction == 0.0
    # half off the raster: the off-world part counts as unlabeled (unsafe)
    la, lo = w.px_to_latlon(-0.5, 40.0)
    fp = w.labels_in_footprint(la, lo, 10.0, 10.0)
    assert fp.counts[UNLABELED] == fp.counts[GRASS]
    assert fp.safe_fraction == pytest.approx(0.5)


def test_dynamic_objects_in_label_lookup() -> None:
    w = small_world(m_per_px=0.5)
    la, lo = w.px_to_latlon(20.0, 60.0)  # on grass
    w.add_object(MovingObject("person", la, lo, (1.0, 0.0), t_start_s=30.0, t_end_s=100.0))
    la2, lo2, _ = pymap3d.ned2geodetic(10.0, 0.0, 0.0, la, lo, ALT0)  # where it is at t=40
    assert w.label_at(la2, lo2, t_s=40.0) == PERSON
    assert w.label_at(la2, lo2, t_s=20.0) == GRASS  # not yet there
    assert w.label_at(la2, lo2, t_s=101.0) == GRASS  # gone
    assert w.label_at(la2, lo2) == GRASS  # static labels only
    fp = w.labels_in_footprint(la2, lo2, 4.0, 4.0, t_s=40.0)
    assert fp.counts.get(PERSON, 0) > 0 and fp.safe_fraction < 1.0
    assert w.labels_in_footprint(la2, lo2, 4.0, 4.0, t_s=10.0).safe_fraction == 1.0
    # a car heading east: 4.5 m along east, 1.8 m across
    la3, lo3 = w.px_to_latlon(75.0, 60.0)
    w.add_object(MovingObject("vehicle", la3, lo3, (0.0, 0.0), heading_deg=90.0))
    la4, lo4, _ = pymap3d.ned2geodetic(0.0, 2.0, 0.0, la3, lo3, ALT0)
    la5, lo5, _ = pymap3d.ned2geodetic(2.0, 0.0, 0.0, la3, lo3, ALT0)
    assert w.label_at(la4, lo4, t_s=0.0) == VEHICLE
    assert w.label_at(la5, lo5, t_s=0.0) == ROAD
    with pytest.raises(ValueError, match="kind"):
        MovingObject("dog", la, lo)


def test_elevation_at(gen: World) -> None:
    b = next(f for f in gen.features if f.kind == "building")
    c = np.mean(np.array(b.polygon_px), axis=0)
    la, lo = gen.px_to_latlon(c[0], c[1])
    assert gen.elevation_at(la, lo) == pytest.approx(gen.ground_alt_amsl_m + b.height_m, abs=1e-4)
    la, lo = gen.px_to_latlon(-50.0, -50.0)
    assert gen.elevation_at(la, lo) == gen.ground_alt_amsl_m


def test_save_and_load_round_trip(gen: World, tmp_path: Path) -> None:
    w = gen.with_origin(LAT0, LON0, ALT0)
    side = save_world(w, tmp_path / "w")
    back = load_world(tmp_path / "w")
    assert side.name == "world.yaml"
    assert np.array_equal(back.image_bgr, w.image_bgr)
    assert np.array_equal(back.labels, w.labels)
    assert back.elevation_m is not None and w.elevation_m is not None
    assert np.array_equal(back.elevation_m, w.elevation_m)
    assert (back.origin_lat_deg, back.origin_lon_deg, back.m_per_px) == (LAT0, LON0, 0.2)
    assert back.objects == w.objects
    # the moved world keeps objects at the same offsets from its centre
    o = w.objects[0]
    assert w.latlon_to_px(o.lat0_deg, o.lon0_deg) == pytest.approx(
        gen.latlon_to_px(gen.objects[0].lat0_deg, gen.objects[0].lon0_deg), abs=1e-6)


def test_bad_values_are_rejected() -> None:
    img = np.zeros((10, 10, 3), np.uint8)
    lab = np.zeros((10, 10), np.uint8)
    with pytest.raises(ValueError, match="m_per_px"):
        World(img, lab, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="labels"):
        World(img, lab[:5], 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="origin_lat_deg"):
        World(img, lab, math.nan, 0.0, 1.0)
    with pytest.raises(ValueError, match="n_roads"):
        WorldGenParams(n_roads=-1)
    with pytest.raises(FileNotFoundError):
        load_world("/nonexistent/world.yaml")


def test_load_real_georeferenced_orthophoto(aerial_data: Path) -> None:
    import rasterio
    from rasterio.warp import transform as warp_transform

    for name, gsd in (("deepforest_OSBS_029.tif", 0.1),
                      ("deepforest_5b90f92da0d7280005fab355_4310.tif", None)):
        path = aerial_data / "georef" / name
        w = load_geotiff(path, ground_alt_amsl_m=30.0)
        with rasterio.open(path) as ds:
            assert w.image_bgr.shape == (ds.height, ds.width, 3)
            assert np.array_equal(w.image_bgr[:, :, 2], ds.read(1))  # R band -> channel 2
            # the raster's own corners, via rasterio's CRS transform, land on our pixels
            for col, row in ((0, 0), (ds.width - 1, 0), (0, ds.height - 1), (ds.width - 1, ds.height - 1)):
                x, y = ds.transform @ (col + 0.5, row + 0.5)
                lons, lats = warp_transform(ds.crs, "EPSG:4326", [x], [y])
                pc, pr = w.latlon_to_px(lats[0], lons[0])
                err_px = math.hypot(float(pc) - col, float(pr) - row)
                assert err_px < 0.5, (name, col, row, err_px)
        if gsd is not None:
            assert w.m_per_px == pytest.approx(gsd, rel=2e-3)
        else:  # World Mercator at 14.6 N: 0.1 map units are ~0.1 * cos(lat) m on the ground
            assert w.m_per_px == pytest.approx(0.1 * math.cos(math.radians(w.origin_lat_deg)), rel=1e-2)
    # RGBA orthophoto: transparent pixels are unlabeled
    path = aerial_data / "georef" / "webodm_orthophoto.tif"
    w = load_geotiff(path)
    with rasterio.open(path) as ds:
        alpha = ds.read(4)
    assert np.array_equal(w.labels == UNLABELED, np.ones_like(alpha, bool))
    assert w.origin_lat_deg == pytest.approx(46.84, abs=0.05)
    assert w.origin_lon_deg == pytest.approx(-91.99, abs=0.05)


def test_load_detectree_tile_with_tree_mask(aerial_data: Path) -> None:
    d = aerial_data / "labelled" / "detectree_trees"
    w = load_geotiff(d / "images" / "1091-322_00.tif", d / "masks_tree" / "1091-322_00.tif",
                     label_map={1: TREES})
    raw = np.asarray(cv2.imread(str(d / "masks_tree" / "1091-322_00.tif"), cv2.IMREAD_UNCHANGED))
    assert np.array_equal(w.labels == TREES, raw == 1)
    assert np.array_equal(w.labels == UNLABELED, raw != 1)
    assert w.m_per_px == pytest.approx(0.5, rel=2e-3)
    assert w.origin_lat_deg == pytest.approx(47.37, abs=0.05)


def test_load_dubai_tile_and_sidecar(aerial_data: Path, tmp_path: Path) -> None:
    d = aerial_data / "labelled" / "dubai"
    img_p = d / "images" / "tile2_image_part_003.jpg"
    mask_p = d / "masks_coarse" / "tile2_image_part_003.png"
    w = load_labelled_tile(img_p, mask_p, 25.2, 55.3, m_per_px=1.0, ground_alt_amsl_m=5.0)
    mask = np.asarray(cv2.imread(str(mask_p), cv2.IMREAD_GRAYSCALE))
    assert np.array_equal(w.labels, mask)
    assert set(np.unique(w.labels).tolist()) <= {3, 4, 5, 8, 9, 255}
    r, c = 100, 200
    la, lo = w.px_to_latlon(c, r)
    assert w.label_at(la, lo) == mask[r, c]
    # the same tile through a sidecar YAML written in a tmp dir (data read in place)
    side = tmp_path / "dubai.yaml"
    side.write_text(
        f"image: {img_p}\nlabels: {mask_p}\norigin_lat_deg: 25.2\norigin_lon_deg: 55.3\n"
        "m_per_px: 1.0\nheading_deg: 15.0\nground_alt_amsl_m: 5.0\n"
    )
    w2 = load_world(side)
    assert np.array_equal(w2.labels, mask) and w2.heading_deg == 15.0
    assert w2.ground_alt_amsl_m == 5.0


def test_load_dem_as_elevation_world(aerial_data: Path) -> None:
    import rasterio

    dem_p = aerial_data / "dem" / "opengeos_dsm.tif"
    w = load_dem(dem_p, buildings_geojson=aerial_data / "dem" / "opengeos_buildings.geojson")
    with rasterio.open(dem_p) as ds:
        dem = ds.read(1)
    valid = dem != -9999
    assert w.m_per_px == pytest.approx(2.0, rel=2e-3)
    assert w.ground_alt_amsl_m == pytest.approx(float(dem[valid].min()), abs=1e-4)
    assert w.elevation_m is not None
    assert float(w.elevation_m.max()) == pytest.approx(float(dem[valid].max() - dem[valid].min()), abs=1e-3)
    for col, row in ((40, 50), (141, 129), (250, 200)):
        if not valid[row, col]:
            continue
        la, lo = w.px_to_latlon(col, row)
        assert w.elevation_at(la, lo) == pytest.approx(float(dem[row, col]), abs=1e-3)
    # building footprints from the GeoJSON: roofs stand well above the ground nearby
    roofs = w.labels == BUILDING
    assert 0.01 < roofs.mean() < 0.5
    assert np.median(w.elevation_m[roofs]) > np.median(w.elevation_m[~roofs]) + 3.0


def test_open_world_spec(tmp_path: Path) -> None:
    w = small_world()
    save_world(w, tmp_path / "s")
    assert np.array_equal(open_world(str(tmp_path / "s")).labels, w.labels)
    assert np.array_equal(open_world(str(tmp_path / "s" / "world.yaml")).image_bgr, w.image_bgr)
    with pytest.raises(ValueError, match="seed"):
        open_world("generated:abc")
