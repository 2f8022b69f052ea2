"""companion.sites: batch flat-ground geolocation, the site memory (re-confirmation, occupied
sites dropped), last-resort classes and unsafe-class probability, on seeded synthetic frames."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import cv2
import numpy as np
import pymap3d
import pytest

from companion.config import AppConfig, SelectionConfig
from companion.sites import PoseAtCapture, SiteFinder, geolocate_flat
from flight.camera import CameraIntrinsics, Mount
from flight.geometry import CameraPose, FlatGround, geolocate_pixel

LAT, LON, GROUND = -35.36, 149.16, 584.0
CAM = CameraIntrinsics.from_fov(640, 360, 80.0)


def pose(t: float = 0.0, agl: float = 20.0) -> PoseAtCapture:
    return PoseAtCapture(LAT, LON, GROUND + agl, 0.0, 0.0, 0.0, t_s=t, ground_alt_amsl_m=GROUND)


def frame(block: tuple[tuple[int, int], tuple[int, int]] | None = None) -> np.ndarray:
    """A grass-green field with a grey band on the left and a red roof; seeded noise. The
    lawn has a lawn's texture (multi-scale seeded noise, more in green): a flat colour reads
    as calm water to the surroundings stage's surface model."""
    img = np.zeros((360, 640, 3), np.uint8)
    img[:] = (60, 140, 70)
    cv2.rectangle(img, (0, 0), (200, 360), (90, 90, 90), -1)
    cv2.rectangle(img, (420, 40), (500, 120), (30, 30, 150), -1)
    if block is not None:
        cv2.rectangle(img, block[0], block[1], (20, 20, 20), -1)
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 3, img.shape)
    lawn = cv2.resize(rng.normal(0, 1, (90, 160)), (640, 360), interpolation=cv2.INTER_CUBIC)
    lawn = (lawn * 10 + rng.normal(0, 6, (360, 640)))[:, :, None] * np.array([0.6, 1.0, 0.5])
    green = np.all(img == (60, 140, 70), axis=2)[:, :, None]
    return np.asarray((img + noise + lawn * green).clip(0, 255), np.uint8)


def always(dn: float, de: float, agl: float) -> bool:
    return True


class StubClassifier:
    """Every site gets the same class probabilities (order of vision.params.CLASS_NAMES)."""

    def __init__(self, probs: list[float]) -> None:
        self.p = np.asarray(probs, float)

    def predict_proba(self, feats: np.ndarray) -> np.ndarray:
        return np.tile(self.p, (feats.shape[0], 1))


def test_batch_geolocation_matches_the_unscented_reference() -> None:
    mount = Mount(lever_arm_m=(0.1, 0.0, 0.05))
    p = PoseAtCapture(LAT, LON, GROUND + 30.0, 0.05, -0.03, 0.7, t_s=0.0, ground_alt_amsl_m=GROUND,
                      pos_sigma_m=1.0)
    px = np.array([[320.0, 180.0], [20.0, 10.0], [630.0, 350.0], [400.0, 100.0]])
    g = geolocate_flat(CAM, mount, p, px)
    cp = CameraPose(p.lat_deg, p.lon_deg, p.alt_amsl_m, p.roll_rad, p.pitch_rad, p.yaw_rad,
                    0.0, np.eye(3), np.eye(3) * p.att_sigma_rad**2)
    for i, uv in enumerate(px):
        ref = geolocate_pixel(CAM, mount, cp, (float(uv[0]), float(uv[1])),
                              FlatGround(GROUND, p.ground_sigma_m), pixel_sigma_px=1.0)
        n, e, _ = pymap3d.geodetic2ned(ref.lat_deg, ref.lon_deg, GROUND, LAT, LON, p.alt_amsl_m)
        # the tangent plane vs the ellipsoid: < 5 cm at 30 m range
        assert g.ne_m[i] == pytest.approx([n, e], abs=0.05)
        assert g.ellipse_95_rel_m[i] == pytest.approx(ref.ellipse_95_rel.semi_major_m, rel=0.01)
    # nadir, level: the image centre is straight below
    c = geolocate_flat(CAM, Mount(), pose(), np.array([[319.5, 179.5]]))
    assert c.valid[0] and c.ne_m[0] == pytest.approx([0.0, 0.0], abs=1e-9)
    # a ray above the horizon misses the ground
    tilted = replace(pose(), pitch_rad=math.radians(80.0))
    assert not geolocate_flat(CAM, Mount(), tilted, np.array([[320.0, 0.0]])).valid[0]


def test_memory_reconfirms_and_drops_an_occupied_site() -> None:
    f = SiteFinder(AppConfig(), CAM, Mount(), classifier=None, overlays=False)
    r1 = f.find(frame(), pose(0.0), always)
    assert r1.usable and r1.sites
    assert all(g.site.confirmations == 1 for g in r1.sites)
    r2 = f.find(frame(), pose(1.0), always)
    best = r2.sites[0]
    assert best.site.confirmations == 2 and best.site.score > r1.sites[0].site.score
    assert [g.site.rank for g in r2.sites] == list(range(1, len(r2.sites) + 1))
    # a car parks on the best site: it is no longer a candidate, a free one still is
    cx, cy = best.center_px
    blk = ((int(cx) - 15, int(cy) - 15), (int(cx) + 15, int(cy) + 15))
    r3 = f.find(frame(blk), pose(2.0), always)
    assert r3.sites
    for g in r3.sites:
        assert math.hypot(g.center_px[0] - cx, g.center_px[1] - cy) > 20
    ok, detail, _, _ = f.verify(frame(blk), pose(3.0), best.site)
    assert ok is False and detail.startswith("obstacle in the footprint")
    ok, detail, _, refined = f.verify(frame(blk), pose(4.0), r3.sites[0].site)
    assert ok is True and refined is not None


def test_water_is_last_resort_and_road_probability_drops_a_site() -> None:
    """The frame classifier's class rules (the stub's posteriors decide; with the surroundings
    stage on a site's class would be the cell model's instead: off here)."""
    frame_only = AppConfig(selection=SelectionConfig(surroundings=False))
    # water: last resort (kept although its class weight is below min_suitability)
    water = SiteFinder(frame_only, CAM, Mount(),
                       classifier=StubClassifier([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]), overlays=False)
    r = water.find(frame(), pose(), always)
    assert r.sites and all(g.site.last_resort and g.site.class_name == "water"
                           for g in r.sites)
    assert all(g.site.suitability < AppConfig().selection.min_suitability for g in r.sites)
    # grass 0.6 but road 0.4: P(road or building) above max_unsafe_prob 0.3 → dropped
    roadish = SiteFinder(frame_only, CAM, Mount(),
                         classifier=StubClassifier([0.6, 0.0, 0.0, 0.4, 0.0, 0.0]),
                         overlays=False)
    assert roadish.find(frame(), pose(), always).sites == ()
    loose = AppConfig(selection=SelectionConfig(max_unsafe_prob=0.5, surroundings=False))
    grass = SiteFinder(loose, CAM, Mount(),
                       classifier=StubClassifier([0.6, 0.0, 0.0, 0.4, 0.0, 0.0]),
                       overlays=False)
    r = grass.find(frame(), pose(), always)
    assert r.sites and not any(g.site.last_resort for g in r.sites)


def test_reach_is_asked_with_the_offset_and_orders_reachable_first() -> None:
    f = SiteFinder(AppConfig(), CAM, Mount(), classifier=None, overlays=False)
    asked: list[tuple[float, float, float]] = []

    def east_only(dn: float, de: float, agl: float) -> bool:
        asked.append((dn, de, agl))
        return de > 0.0

    r = f.find(frame(), pose(), east_only)
    assert asked and all(a[2] == pytest.approx(20.0) for a in asked)
    flags = [g.site.reachable for g in r.sites]
    assert flags == sorted(flags, reverse=True)
    for g in r.sites:
        e = g.site.distance_m * math.sin(math.radians(g.site.bearing_deg))
        assert g.site.reachable == (e > 0.0)


def test_low_altitude_recheck_compares_with_the_site_memory() -> None:
    """Below lowalt_verify_agl_m a featureless close-up is no confirmation on its own: the
    site passes on the memory of what was seen from higher up (confirmed), gets no verdict
    when the memory has not confirmed it, and an obstacle in the close-up still rejects."""
    def finder(n_frames: int, low: float = 10.0) -> tuple[SiteFinder, Any]:
        cfg = AppConfig()
        cfg = replace(cfg, selection=replace(cfg.selection, lowalt_verify_agl_m=low))
        f = SiteFinder(cfg, CAM, Mount(), classifier=None, overlays=False)
        r = None
        for t in range(n_frames):
            r = f.find(frame(), pose(float(t), 30.0), always)
        assert r is not None and r.sites
        return f, min(r.sites, key=lambda g: g.site.distance_m).site

    def over(site: Any, t: float) -> PoseAtCapture:
        return replace(pose(t, 6.0), lat_deg=site.lat_deg, lon_deg=site.lon_deg)

    # a featureless close-up (sensor noise only)
    noise = np.random.default_rng(3).normal(0.0, 1.0, (360, 640, 3))
    flat = np.asarray(np.clip(np.full((360, 640, 3), (60.0, 140.0, 70.0)) + noise, 0, 255),
                      np.uint8)
    f, site = finder(3)
    ok, detail, _, _ = f.verify(flat, over(site, 5.0), site)
    assert ok is True and detail.startswith("low altitude") and "3 frames" in detail
    # the same close-up without the memory path: no verdict ("featureless")
    f0, site0 = finder(3, low=0.0)
    ok0, detail0, _, _ = f0.verify(flat, over(site0, 5.0), site0)
    assert ok0 is None and "featureless" in detail0
    # seen in one frame only: not confirmed, no verdict
    f1, site1 = finder(1)
    ok1, detail1, _, _ = f1.verify(flat, over(site1, 5.0), site1)
    assert ok1 is None and "not confirmed" in detail1
    # something in the footprint now: rejected
    blocked = flat.copy()
    cv2.rectangle(blocked, (280, 140), (360, 220), (20, 20, 20), -1)
    okb, detailb, _, _ = f.verify(blocked, over(site, 6.0), site)
    assert okb is False and detailb.startswith("obstacle in the footprint"), detailb


def test_more_free_margin_wins_over_a_little_nearer_when_both_are_reachable() -> None:
    from companion.decision.model import CandidateSite
    from companion.sites import GeoSite

    f = SiteFinder(AppConfig(), CAM, Mount(), classifier=None, overlays=False)

    def site(dist: float, margin: float, reachable: bool = True, ell: float = 0.0) -> GeoSite:
        cs = CandidateSite(0, LAT, LON, GROUND, "grass", 0.8, 0.1, dist, 0.0,
                           ellipse_95_m=ell, reachable=reachable, score=0.8,
                           free_margin_m=margin)
        return GeoSite(cs, (), (0.0, 0.0))

    near_tight, far_roomy = site(5.0, 0.5), site(12.0, 3.0)
    out = f._order([near_tight, far_roomy], False, None)
    assert [g.site.distance_m for g in out] == [12.0, 5.0]
    # the reach model says no: the nearer one is taken
    out = f._order([near_tight, site(12.0, 3.0, reachable=False)], False, None)
    assert [g.site.distance_m for g in out] == [5.0, 12.0]
    # margin inside the geolocation ellipse is no margin: equal room, nearer wins
    out = f._order([near_tight, site(12.0, 3.0, ell=2.5)], False, None)
    assert [g.site.distance_m for g in out] == [5.0, 12.0]
    # equal margins: nearer first
    out = f._order([site(12.0, 3.0), site(5.0, 3.0)], False, None)
    assert [g.site.distance_m for g in out] == [5.0, 12.0]


def test_no_remembered_site_next_to_an_occupied_one() -> None:
    f = SiteFinder(AppConfig(), CAM, Mount(), classifier=None, overlays=False)
    f.find(frame(), pose(0.0), always)
    r2 = f.find(frame(), pose(1.0), always)
    best = r2.sites[0]
    cx, cy = best.center_px
    blk = ((int(cx) - 15, int(cy) - 15), (int(cx) + 15, int(cy) + 15))
    r3 = f.find(frame(blk), pose(2.0), always)
    occ = [m for m in f._memory if m.missed_t_s == 2.0]
    assert occ, "the occupied site is remembered as missed"
    r_occ = AppConfig().selection.occupied_radius_m
    near_old = [m for m in f._memory if m.detected_t_s < 2.0 and m.missed_t_s < m.last_t_s
                and any(math.hypot(m.n_m - o.n_m, m.e_m - o.e_m) <= r_occ for o in occ)]
    assert near_old, "the frame has remembered sites next to the occupied one"
    ids = {(round(m.lat_deg, 9), round(m.lon_deg, 9)) for m in near_old}
    assert r3.sites and not any((round(g.site.lat_deg, 9), round(g.site.lon_deg, 9)) in ids
                                for g in r3.sites)
    # with the radius at 0 they are candidates again
    cfg = AppConfig()
    f0 = SiteFinder(replace(cfg, selection=replace(cfg.selection, occupied_radius_m=0.0)),
                    CAM, Mount(), classifier=None, overlays=False)
    f0.find(frame(), pose(0.0), always)
    f0.find(frame(), pose(1.0), always)
    r3b = f0.find(frame(blk), pose(2.0), always)
    assert len(r3b.sites) >= len(r3.sites)
