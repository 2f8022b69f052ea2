"""Fusion of monocular sites with depth and DEM evidence: a site must pass every evidence
present, missing evidence never accepts, and each rejection says why."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from flight.camera import CameraIntrinsics, Mount, r_ned_from_cam
from vision.depth_metrics import DepthMetricParams, assess_depth
from vision.hazard_fusion import (
    FusionInputError,
    FusionParams,
    SiteLike,
    TerrainOnImage,
    fuse_sites,
)
from vision.terrain import TerrainParams, assess_dem

CAM = CameraIntrinsics.from_fov(320, 240, 60.0)
LEVEL = r_ned_from_cam(0.0, 0.0, 0.0, Mount())
P = DepthMetricParams.for_image(320)  # stride 2 on 320x240 renders
HW = (240, 320)


@dataclass(frozen=True)
class FakeSite:
    center_px: tuple[float, float]
    polygon_px: tuple[tuple[float, float], ...]


def square(col: float, row: float, half: float = 12.0) -> FakeSite:
    return FakeSite((col, row), ((col - half, row - half), (col + half, row - half),
                                 (col + half, row + half), (col - half, row + half)))


def depth_scene() -> np.ndarray:
    z = np.full(HW, 5.0, np.float32)
    z[80:160, 200:280] = 4.2  # a 0.8 m block in the right half
    return z


def test_protocol_accepts_the_monocular_site_type() -> None:
    from vision.types import Site

    s = Site(center_px=(50.0, 60.0), polygon_px=((40, 50), (60, 50), (60, 70), (40, 70)), heading_deg=0.0,
             class_name="grass", class_probs={"grass": 1.0}, risk=0.0, suitability=1.0, relaxed=False,
             reasons=(), free_margin_m=1.0, area_m2=4.0)
    assert isinstance(s, SiteLike)
    out = fuse_sites([s], HW, depth=assess_depth(depth_scene(), CAM, LEVEL, P))
    assert out[0].accepted and out[0].site is s


def test_depth_rejects_the_site_on_the_block_and_says_why() -> None:
    a = assess_depth(depth_scene(), CAM, LEVEL, P)
    sites = [square(80, 120), square(240, 120, 30), square(200, 120, 20)]
    out = fuse_sites(sites, HW, depth=a)
    assert out[0].accepted and out[0].reasons == ()
    assert out[0].depth_score_fraction is not None and out[0].depth_score_fraction > 0.95
    for f in out[1:]:  # on the block (edges inside) / straddling its edge
        assert not f.accepted
        assert any("landing score" in r for r in f.reasons)
    assert any(r.startswith("depth: low ") for r in out[2].reasons)  # names the failing metric
    assert out[2].depth_score_fraction < 0.8  # type: ignore[operator]


def test_no_depth_evidence_rejects_every_site() -> None:
    a = assess_depth(np.full(HW, np.nan, np.float32), CAM, LEVEL, P)
    out = fuse_sites([square(80, 120), square(160, 120)], HW, depth=a)
    assert not any(f.accepted for f in out)
    assert all("no depth evidence" in f.reasons[0] for f in out)


def test_site_over_a_depth_hole_is_rejected() -> None:
    z = depth_scene()
    z[100:140, 60:100] = np.nan  # no stereo match under the site
    out = fuse_sites([square(80, 120)], HW, depth=assess_depth(z, CAM, LEVEL, P))
    assert not out[0].accepted
    assert any("valid depth" in r for r in out[0].reasons)


def terrain_on_image() -> TerrainOnImage:
    # DEM at 0.25 m, 80 x 60 cells, mapped onto the image as 4 px per cell; steep from col 66
    c = np.mgrid[0:60, 0:80][1] * 0.25
    dem = np.where(c > 16.5, np.tan(np.radians(20.0)) * (c - 16.5), 0.0).astype(np.float32)
    ta = assess_dem(dem, 0.25, TerrainParams(footprint_length_m=1.5, footprint_width_m=1.0))
    rr, cc = np.mgrid[0:240, 0:320].astype(np.float32)
    return TerrainOnImage.from_assessment(ta, cc / 4.0, rr / 4.0)


def test_terrain_rejects_the_steep_site_and_both_must_pass() -> None:
    t = terrain_on_image()
    a = assess_depth(depth_scene(), CAM, LEVEL, P)
    sites = [square(80, 120), square(290, 120)]
    only_t = fuse_sites(sites, HW, terrain=t)
    assert only_t[0].accepted and not only_t[1].accepted
    assert any("slope" in r for r in only_t[1].reasons)
    both = fuse_sites([square(80, 120), square(220, 120, 20), square(290, 120)], HW, depth=a, terrain=t)
    assert [f.accepted for f in both] == [True, False, False]
    assert any(r.startswith("terrain") for r in both[2].reasons)
    assert not any(r.startswith("terrain") for r in both[1].reasons)


def test_site_off_the_dem_has_no_terrain_evidence() -> None:
    ta = assess_dem(np.zeros((20, 20), np.float32), 0.25, TerrainParams(footprint_length_m=1.5,
                                                                         footprint_width_m=1.0))
    rr, cc = np.mgrid[0:240, 0:320].astype(np.float32)
    t = TerrainOnImage.from_assessment(ta, cc / 4.0, rr / 4.0)  # DEM covers only the top-left
    out = fuse_sites([square(200, 200)], HW, terrain=t)
    assert not out[0].accepted
    assert any("no terrain evidence" in r for r in out[0].reasons)


def test_without_evidence_sites_pass_as_monocular_only() -> None:
    out = fuse_sites([square(80, 120), FakeSite((500.0, 10.0), ())], HW)
    assert out[0].accepted and out[0].reasons == ("monocular only",)
    assert not out[1].accepted and "outside the image" in out[1].reasons[0]


def test_mismatched_maps_and_params_raise() -> None:
    a = assess_depth(depth_scene(), CAM, LEVEL, P)
    with pytest.raises(FusionInputError, match="image size"):
        fuse_sites([square(80, 120)], (100, 100), depth=a)
    with pytest.raises(ValueError, match="min_score_fraction"):
        FusionParams(min_score_fraction=1.5)
