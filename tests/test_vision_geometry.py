"""Exact answers on tiny hand-built frames: sectioning, line expansion, geometric acceptance."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vision.acceptance import feasibility, footprint_polygon, placement_center
from vision.params import SectioningParams, SelectionParams, SmallObjectParams
from vision.sectioning import canny_thresholds, median_u16, section, sorted_value_u16
from vision.selection import select_sites
from vision.small_objects import detection_map, detections_in_polygon


def _slot(h: int, w: int, r0: int, c0: int, rows: int, cols: int) -> np.ndarray:
    obst = np.ones((h, w), np.uint8)
    obst[r0 : r0 + rows, c0 : c0 + cols] = 0
    return obst


def test_free_rectangle_found_exactly_at_heading_0():
    # free slot of exactly 10 rows x 4 cols: a 10x4 footprint fits at one pixel, heading 0
    obst = _slot(40, 40, 12, 20, 10, 4)
    acc = feasibility(obst, 10.0, 4.0, 8)
    assert acc.headings_deg == (0.0, 22.5, 45.0, 67.5, 90.0, 112.5, 135.0, 157.5)
    ys, xs = np.nonzero(acc.feasible[0])
    assert list(zip(ys.tolist(), xs.tolist(), strict=True)) == [(12 + 5, 20 + 2)]
    assert placement_center(17, 22, 10.0, 4.0, 0, 8) == (21.5, 16.5)  # exact slot centre
    assert not acc.feasible[1:].any()  # no other heading fits a slot this tight
    assert acc.n_regions == 1


def test_free_rectangle_horizontal_found_at_heading_90():
    obst = _slot(30, 50, 10, 5, 4, 10)
    acc = feasibility(obst, 10.0, 4.0, 8)
    assert np.count_nonzero(acc.feasible[4]) == 1
    assert not acc.feasible[0].any()


def test_one_pixel_obstacle_rejects_the_placement():
    obst = _slot(40, 40, 12, 20, 10, 4)
    obst[12 + 9, 20 + 3] = 1  # the corner pixel of the slot
    acc = feasibility(obst, 10.0, 4.0, 8)
    assert not acc.feasible.any()
    assert acc.n_regions == 0


def test_rotated_slot_found_at_its_heading_only():
    h = w = 60
    obst = np.ones((h, w), np.uint8)
    # rotated headings are conservative by up to ~2 px (1 px dilation + resampling)
    poly = footprint_polygon((30.0, 30.0), 20.0 + 6.0, 6.0 + 4.0, 45.0)
    cv2.fillPoly(obst, [np.round(poly).astype(np.int32)], 0)
    acc = feasibility(obst, 20.0, 6.0, 8)
    per_heading = acc.feasible.reshape(8, -1).sum(axis=1)
    assert per_heading[2] > 0  # 45 deg
    assert per_heading[0] == per_heading[4] == per_heading[6] == 0
    ys, xs = np.nonzero(acc.feasible[2])
    assert abs(xs.mean() - 30.0) <= 1.0 and abs(ys.mean() - 30.0) <= 1.0


def test_feasible_count_matches_brute_force_axis_aligned():
    rng = np.random.default_rng(3)
    obst = (rng.random((30, 34)) > 0.985).astype(np.uint8)
    acc = feasibility(obst, 7.0, 3.0, 4)
    brute = np.zeros_like(acc.feasible[0])
    for r in range(30):
        for c in range(34):
            r0, c0 = r - 7 // 2, c - 3 // 2
            if r0 >= 0 and c0 >= 0 and r0 + 7 <= 30 and c0 + 3 <= 34:
                brute[r, c] = not obst[r0 : r0 + 7, c0 : c0 + 3].any()
    assert np.array_equal(brute, acc.feasible[0])


@pytest.mark.parametrize("buffer_m,gsd_m", [(0.0, 1.0), (3.0, 1.0), (1.0, 0.25)])
def test_buffer_grows_obstacles_by_buffer_over_gsd(buffer_m, gsd_m):
    img = np.full((41, 61), 60, np.uint8)
    img[:, 30:] = 190  # one vertical step edge
    sec = section(img, buffer_m / gsd_m, SectioningParams())
    edge_cols = np.flatnonzero(sec.edges[20] > 0)
    assert len(edge_cols) >= 1
    obst_cols = np.flatnonzero(sec.obstacle[20] > 0)
    n_px = int(round(buffer_m / gsd_m))
    assert obst_cols.min() == edge_cols.min() - n_px
    assert obst_cols.max() == edge_cols.max() + n_px
    assert len(obst_cols) == len(edge_cols) + 2 * n_px


def test_isolated_edge_pixel_is_not_expanded():
    # line expansion keeps only edge pixels with another edge within the search radius
    img = np.full((40, 40), 100, np.uint8)
    sec = section(img, 3.0, SectioningParams())
    assert not sec.seeds.any() and not sec.obstacle.any()


def test_canny_thresholds_follow_frame_statistics():
    rng = np.random.default_rng(0)
    base = rng.normal(128, 4, (64, 64))

    def thr(gain: float, relaxed: bool = False) -> tuple[float, float]:
        img = np.clip(128 + gain * (base - 128), 0, 255).astype(np.uint8)
        return section(img, 1.0, SectioningParams(), relaxed=relaxed).thresholds

    lo1, hi1 = thr(2.0)
    lo2, hi2 = thr(3.0)
    med2 = hi2 / SectioningParams().hi_k  # hi = hi_k x median gradient between floor and cap
    assert 60.0 < hi1 < hi2 < 300.0
    assert hi2 / hi1 == pytest.approx(1.5, rel=0.1) and lo2 / hi2 == pytest.approx(0.5)
    assert med2 > 0
    assert thr(3.0, relaxed=True)[1] == pytest.approx(1.8 * hi2)
    assert thr(20.0)[1] == 300.0  # the cap: busy frames keep their real boundaries
    assert thr(0.2)[1] == 60.0  # the floor: flat frames do not turn noise into edges


def _scene(seed: int = 0) -> np.ndarray:
    """120x160 grey field with dark blocks everywhere except a free 40x20 px area."""
    rng = np.random.default_rng(seed)
    img = np.clip(rng.normal(150, 3, (120, 160)), 0, 255).astype(np.uint8)
    for r in range(0, 120, 15):
        for c in range(0, 160, 15):
            if not (30 <= r <= 90 and 60 <= c <= 100):
                img[r : r + 5, c : c + 5] = 40
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def test_select_sites_finds_the_free_area_geometry_only():
    frame = _scene()
    params = SelectionParams(footprint_length_m=20.0, footprint_width_m=10.0, buffer_m=2.0)
    res = select_sites(frame, 1.0, params, classifier=None)
    assert res.usable and res.sites
    top = res.sites[0]
    x, y = top.center_px
    assert 60 <= x <= 105 and 30 <= y <= 95
    assert top.class_name == "unclassified" and not top.relaxed
    assert top.free_margin_m >= 2.0 and top.area_m2 == 200.0
    assert len(top.polygon_px) == 4 and res.feasible is not None
    assert res.feasible.shape == (8, 120, 160)


def test_small_object_ratio_test_detects_a_blob():
    rng = np.random.default_rng(1)
    gray = np.clip(rng.normal(120, 3, (60, 60)), 0, 255).astype(np.uint8)
    poly = footprint_polygon((30.0, 30.0), 30.0, 20.0, 0.0)
    p = SmallObjectParams(object_size_m=2.0)
    assert len(detections_in_polygon(gray, poly, 1.0, p)) == 0
    gray[29:31, 29:31] = 220  # a 2x2 px bright object (a person at 1 m/px)
    det = detections_in_polygon(gray, poly, 1.0, p)
    assert len(det) >= 1
    assert np.all(np.abs(det - 30) <= 3)


def test_temporal_motion_after_alignment_rejects_the_site():
    frame = _scene(2)
    params = SelectionParams(footprint_length_m=20.0, footprint_width_m=10.0, buffer_m=2.0)
    first = select_sites(frame, 1.0, params)
    assert first.sites and first.track is not None
    moved = frame.astype(np.int16)
    blob = np.zeros(frame.shape[:2], np.float32)
    blob[45:75, 70:90] = 45.0  # a soft-edged change (below Canny) inside the free area
    blob = cv2.GaussianBlur(blob, (0, 0), 6)
    moved = np.clip(moved + blob[:, :, None], 0, 255).astype(np.uint8)
    second = select_sites(moved, 1.0, params, previous=first.track, homography=np.eye(3))
    assert any(any("motion" in r for r in s.reasons) for s in second.rejected)
    for s in second.sites:
        assert not (70 <= s.center_px[0] <= 90 and 45 <= s.center_px[1] <= 75)
    # without a change the site is kept and its track grows
    third = select_sites(frame, 1.0, params, previous=first.track, homography=np.eye(3))
    assert third.sites and third.sites[0].track_count == 1


def test_temporal_homography_estimated_from_features_when_not_given():
    rng = np.random.default_rng(5)
    base = cv2.GaussianBlur(rng.integers(0, 255, (200, 260), dtype=np.uint8), (0, 0), 1.5)
    big = cv2.cvtColor(cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX), cv2.COLOR_GRAY2BGR)
    params = SelectionParams(footprint_length_m=6.0, footprint_width_m=4.0, buffer_m=0.5)
    first = select_sites(big[:180, :240], 1.0, params)
    shifted = big[6:186, 9:249]  # the camera moved 9 px right, 6 px down
    second = select_sites(shifted, 1.0, params, previous=first.track)
    assert second.usable and second.track is not None
    assert second.track.frame_index == 1
    assert "temporal" in second.timing_ms
    # ORB + RANSAC recovered the motion: previous pixel (x, y) is now at (x - 9, y - 6)
    assert second.extra["homography_tx_px"] == pytest.approx(-9.0, abs=1.0)
    assert second.extra["homography_ty_px"] == pytest.approx(-6.0, abs=1.0)


def test_small_object_map_agrees_with_the_polygon_test_on_a_blob():
    rng = np.random.default_rng(1)
    gray = np.clip(rng.normal(120, 3, (60, 60)), 0, 255).astype(np.uint8)
    p = SmallObjectParams(object_size_m=2.0)
    assert not detection_map(gray, 1.0, p).any()
    gray[29:31, 29:31] = 220
    hits = detection_map(gray, 1.0, p)
    ys, xs = np.nonzero(hits)
    poly = footprint_polygon((30.0, 30.0), 30.0, 20.0, 0.0)
    det = detections_in_polygon(gray, poly, 1.0, p)
    assert sorted(zip(xs.tolist(), ys.tolist(), strict=True)) == sorted(
        (int(x), int(y)) for x, y in det
    )


def test_histogram_median_and_percentile_equal_numpy():
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 100, 1001):
        x = rng.integers(0, 700, n)
        assert median_u16(x) == np.median(x)
        for q in (0.0, 37.5, 99.0, 100.0):
            assert sorted_value_u16(x, q / 100 * (n - 1)) == pytest.approx(np.percentile(x, q))


def test_canny_median_ignores_flat_pixels():
    # 3/4 of the gradients flat (0, calm water), 1/4 textured at 40 (grass): the plain median
    # is 0 (floor hi_min), the median of the textured pixels is 40 -> hi = 4 x 40
    dx = np.zeros((40, 40), np.int16)
    dx[:10] = 40
    dy = np.zeros_like(dx)
    plain = SectioningParams(flat_grad_max=0.0)
    assert canny_thresholds(dx, dy, plain) == (30.0, 60.0)
    flat = SectioningParams(flat_grad_max=20.0)
    assert canny_thresholds(dx, dy, flat) == (80.0, 160.0)
    dx[:] = 0  # a frame that is all flat keeps the plain median
    dx[0, :3] = 40
    assert canny_thresholds(dx, dy, flat) == (30.0, 60.0)
