"""Site selection on the procedural simulator world (sitl.world.generate_world) seen by the
synthetic camera, as in the companion's closed-loop scenarios: 1280x720 nadir, 80 deg HFOV,
8-30 m AGL (GSD ~1-4 cm/px), 2x2 m footprint, 1 m buffer, the shipped classifier. World seeds
here (11, 12) are not among the classifier's synthetic training worlds (1000+). Truth comes
from the rendered ``labels_gt`` under each site's polygon."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight.camera import CameraIntrinsics, Mount
from sitl.camera import SyntheticCamera
from sitl.world import BARE_SOIL, BUILDING, GRASS, ROAD, WATER, generate_world
from vision.classifier import load_default
from vision.params import SelectionParams
from vision.selection import select_sites
from vision.train import polygon_pixels

INTR = CameraIntrinsics.from_fov(1280, 720, 80.0)
PARAMS = SelectionParams(footprint_length_m=2.0, footprint_width_m=2.0, buffer_m=1.0)


def _fractions(labels: np.ndarray, polygon_px) -> np.ndarray:
    """(256,) share of each label id among the pixels under the polygon (off-frame = 255)."""
    ys, xs = polygon_pixels(polygon_px)
    h, w = labels.shape
    ok = (ys >= 0) & (ys < h) & (xs >= 0) & (xs < w)
    counts = np.bincount(labels[ys[ok], xs[ok]], minlength=256).astype(float)
    counts[255] += np.count_nonzero(~ok)
    return counts / max(1, len(ys))


@pytest.fixture(scope="module")
def clf():
    return load_default()


@pytest.fixture(scope="module")
def world11():
    return generate_world(seed=11, with_elevation=False)


def _render(world, n_m: float, e_m: float, agl_m: float, yaw_rad: float):
    cam = SyntheticCamera(world, INTR, Mount(), seed=0)
    lat, lon = (float(v) for v in world.ned_to_latlon(n_m, e_m))
    fr = cam.render(0.0, lat, lon, world.ground_alt_amsl_m + agl_m, 0.0, 0.0, yaw_rad)
    assert fr.labels_gt is not None
    return fr.image_bgr, fr.labels_gt, agl_m / INTR.fx_px


def test_lake_shore_frame_top_site_on_grass_and_water_never_outranks_it(world11, clf):
    # camera above the lake's east shore: about half of the frame water, the rest grass
    lab = world11.labels
    ys, xs = np.nonzero(lab == WATER)
    row = int(np.median(ys))
    col = int(xs[ys == row].max())
    n_m, e_m = (float(v) for v in world11.px_to_ned(col, row))
    img, gt, gsd = _render(world11, n_m, e_m, 20.0, 0.0)
    share = np.bincount(gt.ravel(), minlength=256) / gt.size
    assert share[WATER] > 0.25 and share[GRASS] > 0.25
    res = select_sites(img, gsd, PARAMS, clf)
    assert res.usable and res.sites
    top = res.sites[0]
    frac = _fractions(gt, top.polygon_px)
    assert frac[GRASS] + frac[BARE_SOIL] >= 0.99
    assert top.class_name in ("grass", "bare_soil")
    # every site ranked above the first site over water is on safe ground; a site whose
    # ground is mostly water is never called grass/bare soil
    for s in res.sites:
        f = _fractions(gt, s.polygon_px)
        if f[WATER] > 0.5:
            assert s.class_name not in ("grass", "bare_soil")
            assert s.suitability < top.suitability


@pytest.mark.parametrize("seed", [11, 12])
def test_top_sites_never_on_water_road_or_building(seed, world11, clf):
    world = world11 if seed == 11 else generate_world(seed=seed, with_elevation=False)
    rng = np.random.default_rng(seed)
    n_with_sites = 0
    for _ in range(4):
        n_m, e_m = rng.uniform(-100.0, 100.0, 2)
        agl = float(rng.uniform(8.0, 30.0))
        img, gt, gsd = _render(world, float(n_m), float(e_m), agl,
                               float(rng.uniform(-math.pi, math.pi)))
        res = select_sites(img, gsd, PARAMS, clf)
        assert res.usable
        if not res.sites:
            continue
        n_with_sites += 1
        frac = _fractions(gt, res.sites[0].polygon_px)
        assert frac[WATER] + frac[ROAD] + frac[BUILDING] <= 0.01
        assert frac[GRASS] + frac[BARE_SOIL] >= 0.95
        assert res.sites[0].class_name in ("grass", "bare_soil")
    assert n_with_sites >= 3
