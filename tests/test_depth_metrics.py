"""Depth map metrics, Bayesian landing score, clustering and the width check on rendered
height fields with known answers."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from flight.camera import CameraIntrinsics, Mount, r_ned_from_cam
from vision.depth_metrics import (
    DepthInputError,
    DepthMetricParams,
    DepthVerdict,
    assess_depth,
    bayes_score,
    compute_metrics,
    landing_score,
    max_eigenvalue_sym3,
)

CAM = CameraIntrinsics.from_fov(320, 240, 60.0)
LEVEL = r_ned_from_cam(0.0, 0.0, 0.0, Mount())
P = DepthMetricParams.for_image(320)  # stride 2 on 320x240 renders

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def render_depth(height: HeightFn, alt_m: float, r_ned_cam: np.ndarray = LEVEL,
                 cam: CameraIntrinsics = CAM) -> np.ndarray:
    """z-depth (H, W) of a height field h(north_m, east_m) (up positive) seen from a camera
    ``alt_m`` above the datum at the origin (ray / height-field fixed-point intersection)."""
    u, v = np.meshgrid((np.arange(cam.width_px) - cam.cx_px) / cam.fx_px,
                       (np.arange(cam.height_px) - cam.cy_px) / cam.fy_px)
    rays = np.stack((u, v, np.ones_like(u)), axis=-1) @ r_ned_cam.T  # NED per unit z_cam
    t = alt_m / rays[..., 2]
    for _ in range(60):
        t = (alt_m - height(t * rays[..., 0], t * rays[..., 1])) / rays[..., 2]
    return t.astype(np.float32)


def plane(slope_deg: float) -> HeightFn:
    g = math.tan(math.radians(slope_deg))
    return lambda n, e: g * n


def bush(radius_m: float, height_m: float, n0: float = 0.0, e0: float = 0.0) -> HeightFn:
    """Smooth cos² bump (no depth edge anywhere) on level ground."""
    def h(n: np.ndarray, e: np.ndarray) -> np.ndarray:
        r = np.hypot(n - n0, e - e0) / radius_m
        return np.where(r < 1, height_m * np.cos(0.5 * np.pi * np.minimum(r, 1)) ** 2, 0.0)
    return h


def ground_of(depth: np.ndarray, r_ned_cam: np.ndarray, alt_m: float) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid((np.arange(CAM.width_px) - CAM.cx_px) / CAM.fx_px,
                       (np.arange(CAM.height_px) - CAM.cy_px) / CAM.fy_px)
    rays = np.stack((u, v, np.ones_like(u)), axis=-1) @ r_ned_cam.T
    return depth * rays[..., 0], depth * rays[..., 1]


def test_max_eigenvalue_closed_form_matches_numpy() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(500, 3, 3))
    m = (a @ a.transpose(0, 2, 1)).astype(np.float32)
    m[:5] = np.eye(3, dtype=np.float32) * 2.0  # repeated eigenvalues (p = 0 branch)
    got = max_eigenvalue_sym3(m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], m[:, 0, 1], m[:, 0, 2], m[:, 1, 2])
    want = np.linalg.eigvalsh(m.astype(np.float64))[:, -1]
    assert np.allclose(got, want, rtol=1e-4, atol=1e-4)


def test_bayes_score_is_a_cost_weighted_decision() -> None:
    p = DepthMetricParams()
    ones = np.ones(5, np.float32)
    s, pa, pr, pn = bayes_score((ones, ones, ones, ones), p)
    assert (s > 0.9).all()
    assert np.allclose(pa + pr + pn, 1.0, atol=1e-6)
    zero = np.zeros(5, np.float32)
    assert (bayes_score((ones, ones, ones, zero), p)[0] < 0.5).all()
    grid = np.linspace(0, 1, 21, dtype=np.float32)
    o21 = np.ones(21, np.float32)
    sg = bayes_score((o21, o21, o21, grid), p)[0]
    assert np.all(np.diff(sg) > 0)
    # hand check of S = P(A)/(P(A)+Kr P(R)+Kn P(N)) at metric sum 3.5
    m = np.array([0.5], np.float32)
    la = 4 * math.log(10 / math.expm1(10)) + 10 * 3.5
    lr = 4 * math.log(2 / math.expm1(2)) + 2 * 3.5
    ln = 4 * math.log(-6 / math.expm1(-6)) - 6 * 3.5
    want = math.exp(la) / (math.exp(la) + 2 * math.exp(lr) + 10 * math.exp(ln))
    assert bayes_score((ones[:1], ones[:1], ones[:1], m), p)[0][0] == pytest.approx(want, rel=1e-4)
    # a higher cost of "not appropriate" lowers every score
    s_hi = bayes_score((o21, o21, o21, grid), DepthMetricParams(cost_not=100.0))[0]
    s_lo = bayes_score((o21, o21, o21, grid), p)[0]
    assert np.all(s_hi <= s_lo)


@pytest.mark.parametrize(
    ("field", "value"),
    [("cost_not", 1.5), ("cost_risky", 0.5), ("rate_risky", 20.0), ("window_px", 8), ("stride_px", 0)],
)
def test_params_validate(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        DepthMetricParams(**{field: value})


def test_plane_at_5_deg_passes_and_15_deg_fails() -> None:
    a5 = assess_depth(render_depth(plane(5.0), 5.0), CAM, LEVEL, P)
    assert a5.verdict is DepthVerdict.OK
    assert a5.candidates.mean() > 0.8
    assert a5.site is not None and a5.site.hull_area_m2 > 10.0
    tilt = math.degrees(math.acos(-a5.site.normal_ned[2]))
    assert tilt == pytest.approx(5.0, abs=0.3)
    a15 = assess_depth(render_depth(plane(15.0), 5.0), CAM, LEVEL, P)
    assert a15.verdict is DepthVerdict.NO_CANDIDATES
    assert a15.site is None
    assert (a15.score < 0.5).all()
    # flatness, variance, inclination see nothing wrong with a plane: steepness rejects it
    m = a15.metrics
    assert m.flatness[m.valid].min() > 0.9 and m.inclination[m.valid].min() > 0.9
    assert m.steepness[m.valid].max() < 0.2


def test_steepness_uses_the_vehicle_attitude() -> None:
    """Level ground seen by a camera rolled 14°: level with the true attitude, 'steep' if the
    attitude is ignored."""
    r_roll = r_ned_from_cam(math.radians(14.0), 0.0, 0.0, Mount())
    z = render_depth(plane(0.0), 5.0, r_roll)
    good = assess_depth(z, CAM, r_roll, P)
    assert good.verdict is DepthVerdict.OK
    assert math.degrees(math.acos(-good.site.normal_ned[2])) < 1.0  # type: ignore[union-attr]
    wrong = assess_depth(z, CAM, LEVEL, P)
    assert wrong.verdict is DepthVerdict.NO_CANDIDATES


def test_bush_flat_by_edges_is_rejected_by_inclination_and_variance() -> None:
    """A smooth 0.4 m bush, 1.2 m across (no depth edge): flatness alone calls it flat; the
    score rejects it, and still does with steepness switched off (inclination + variance)."""
    R, H = 0.6, 0.4
    z = render_depth(bush(R, H, 0.0, 1.2), 4.0)
    a = assess_depth(z, CAM, LEVEL, P)
    n, e = ground_of(z, LEVEL, 4.0)
    r = np.hypot(n, e - 1.2)
    m = a.metrics
    on_bush = (r < 0.9 * R) & m.valid
    assert on_bush.sum() > 500
    assert m.flatness[on_bush].min() > 0.99  # "flat" by depth edges alone
    assert (a.score[on_bush] < 0.5).mean() > 0.97
    no_steep = bayes_score((m.flatness, m.depth_variance, m.inclination, np.ones_like(m.steepness)), P)[0]
    core = (r < 0.75 * R) & m.valid
    assert (no_steep[core] < 0.5).mean() > 0.95
    assert np.median(m.inclination[core]) < 0.5
    assert a.candidates[on_bush].mean() < 0.05
    assert a.verdict is DepthVerdict.OK and a.site is not None
    col, row = (int(round(v)) for v in a.site.center_px)
    assert r[row, col] > R  # the site is on the ground, not the bush
    # the same map without the bush: everything there is a candidate
    flat = assess_depth(render_depth(plane(0.0), 4.0), CAM, LEVEL, P)
    assert flat.candidates[on_bush].mean() > 0.99


def test_bush_filling_the_view_gives_no_site() -> None:
    z = render_depth(bush(4.0, 2.0), 4.5)
    a = assess_depth(z, CAM, LEVEL, P)
    assert a.verdict in (DepthVerdict.NOT_WIDE_ENOUGH, DepthVerdict.NO_CANDIDATES)


def test_ring_cluster_site_moves_off_the_obstacle() -> None:
    """Bush at the image centre: the ground cluster is a ring whose centroid lies on the bush;
    the site must move to a candidate pixel."""
    z = render_depth(bush(1.0, 0.5), 5.0)
    a = assess_depth(z, CAM, LEVEL, P)
    assert a.site is not None
    col, row = (int(round(v)) for v in a.site.center_px)
    assert a.candidates[row, col]
    n, e = ground_of(z, LEVEL, 5.0)
    assert math.hypot(n[row, col], e[row, col]) > 1.0


def test_depth_edge_drives_flatness() -> None:
    z = np.full((240, 320), 5.0, np.float32)
    z[:, 160:] = 4.5  # 0.5 m step: disparity jump
    p = DepthMetricParams(stride_px=1)
    m = compute_metrics(z, CAM, LEVEL, p)
    row = m.flatness[120]
    edge_col = 100 + int(np.argmin(row[100:220]))
    assert row[edge_col] == 0.0 and 156 <= edge_col <= 163  # the edge sits on the step
    assert row[100] == pytest.approx(1.0)
    assert row[edge_col - 10] == pytest.approx(10 / p.flatness_saturation_px, abs=0.03)
    assert row[edge_col + 10] == pytest.approx(10 / p.flatness_saturation_px, abs=0.03)
    # a 15° plane has no depth edge anywhere (edge strength tan 15° < canny_low)
    m15 = compute_metrics(render_depth(plane(15.0), 5.0), CAM, LEVEL, p)
    assert m15.flatness[m15.valid].min() == pytest.approx(1.0)


def test_terrace_not_wide_enough_then_wide_enough_for_a_small_vehicle() -> None:
    g = math.tan(math.radians(20.0))

    def terrace(n: np.ndarray, e: np.ndarray) -> np.ndarray:
        return np.where((np.abs(n) < 0.6) & (np.abs(e) < 0.6), 0.0, g * n)

    z = render_depth(terrace, 5.0)
    big = assess_depth(z, CAM, LEVEL, replace(P, vehicle_area_m2=1.0))
    assert big.verdict is DepthVerdict.NOT_WIDE_ENOUGH
    assert big.site is not None and 0.3 < big.site.hull_area_m2 < 2.0
    assert "move" in big.reason
    small = assess_depth(z, CAM, LEVEL, replace(P, vehicle_area_m2=0.2))
    assert small.verdict is DepthVerdict.OK
    n, e = ground_of(z, LEVEL, 5.0)
    col, row = (int(round(v)) for v in small.site.center_px)  # type: ignore[union-attr]
    assert abs(n[row, col]) < 0.6 and abs(e[row, col]) < 0.6


def test_missing_depth_is_never_a_site() -> None:
    nan = np.full((240, 320), np.nan, np.float32)
    a = assess_depth(nan, CAM, LEVEL, P)
    assert a.verdict is DepthVerdict.NO_DEPTH_EVIDENCE and not a.evidence and a.site is None
    assert not a.candidates.any() and (a.score == 0).all()
    assert "no depth evidence" in a.reason
    zeros = assess_depth(np.zeros((240, 320), np.float32), CAM, LEVEL, P)
    assert zeros.verdict is DepthVerdict.NO_DEPTH_EVIDENCE
    inf = assess_depth(np.full((240, 320), np.inf, np.float32), CAM, LEVEL, P)
    assert inf.verdict is DepthVerdict.NO_DEPTH_EVIDENCE
    # half the frame missing: candidates only where depth exists, never in the hole
    z = render_depth(plane(0.0), 5.0)
    z[:, :160] = np.nan
    h = assess_depth(z, CAM, LEVEL, P)
    assert h.verdict is DepthVerdict.OK
    assert not h.candidates[:, :160].any()
    assert not h.metrics.valid[:, :160].any()
    assert h.site is not None and h.site.center_px[0] > 160


def test_sparse_depth_below_min_fraction_is_no_evidence() -> None:
    z = np.full((240, 320), np.nan, np.float32)
    z[::4, ::4] = 5.0  # 6 % valid
    a = assess_depth(z, CAM, LEVEL, P)
    assert a.verdict is DepthVerdict.NO_DEPTH_EVIDENCE


@pytest.mark.parametrize(
    ("depth", "rot", "match"),
    [
        (np.zeros((0, 0), np.float32), LEVEL, "non-empty"),
        (np.ones((10, 10), np.float32), LEVEL, "intrinsics"),
        (np.ones((240, 320), np.float32), np.eye(3) * 2, "rotation"),
        (np.ones((240, 320), np.float32), np.full((3, 3), np.nan), "finite 3x3"),
    ],
)
def test_bad_inputs_raise_typed_errors(depth: np.ndarray, rot: np.ndarray, match: str) -> None:
    with pytest.raises(DepthInputError, match=match):
        assess_depth(depth, CAM, rot)


def test_disparity_shape_must_match() -> None:
    with pytest.raises(DepthInputError, match="disparity_px"):
        landing_score(np.ones((240, 320), np.float32), CAM, LEVEL, disparity_px=np.ones((10, 10)))


def test_landing_score_equals_assess_score() -> None:
    z = render_depth(bush(1.0, 0.5, 0.5, 0.5), 5.0)
    m, s = landing_score(z, CAM, LEVEL, P)
    a = assess_depth(z, CAM, LEVEL, P)
    assert np.array_equal(s, a.score)
    assert np.array_equal(m.inclination, a.metrics.inclination)


def test_sitl_depth_render_with_a_tilted_vehicle() -> None:
    """sitl.camera.render_depth (a depth sensor) from a rolled and pitched vehicle over a
    world with a 1 m block: with the vehicle attitude the ground is level and the site is on
    it; the block's edges are never candidates."""
    import cv2

    from sitl.camera import SyntheticCamera
    from sitl.world import World

    n = 600
    rng = np.random.default_rng(3)
    img = cv2.cvtColor((rng.random((n, n)) * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    elev = np.zeros((n, n), np.float32)
    elev[280:320, 280:320] = 1.0
    world = World(img, np.ones((n, n), np.uint8), 47.0, 8.0, 0.05, elevation_m=elev)
    sc = SyntheticCamera(world, CAM, render_labels=False, use_elevation=True, march_step_m=0.25)
    roll, pitch = math.radians(8.0), math.radians(-6.0)
    z = sc.render_depth(0.0, 47.0, 8.0, 7.0, roll, pitch, 0.0)
    r = r_ned_from_cam(roll, pitch, 0.0, sc.mount)
    a = assess_depth(z, CAM, r, P, t_s=12.5)
    assert a.t_s == 12.5 and a.verdict is DepthVerdict.OK and a.site is not None
    assert math.degrees(math.acos(-a.site.normal_ned[2])) < 1.5
    col, row = (int(round(v)) for v in a.site.center_px)
    ray_ned = r @ np.array([(col - CAM.cx_px) / CAM.fx_px, (row - CAM.cy_px) / CAM.fy_px, 1.0])
    assert ray_ned[2] * z[row, col] == pytest.approx(7.0, abs=0.1)  # on the ground, not the block
    steps = np.abs(np.diff(np.nan_to_num(z), axis=1)) > 0.5
    near = cv2.dilate(steps.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert near.any() and not a.candidates[:, :-1][near].any()
    wrong = assess_depth(z, CAM, LEVEL, P)  # attitude ignored: ground looks ~10° steep
    assert wrong.candidates.mean() < 0.5 * a.candidates.mean()
