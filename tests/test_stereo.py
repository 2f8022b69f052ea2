"""Stereo -> disparity -> depth -> points: known shifts, known depth, masked invalids, typed
errors, the synthetic sitl stereo renders, and the ``forcedland stereo`` CLI."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from flight.camera import CameraIntrinsics, Mount, r_ned_from_cam, save_calibration
from vision.depth_metrics import DepthMetricParams, DepthVerdict, assess_depth
from vision.stereo import (
    StereoInputError,
    StereoParams,
    compute_disparity,
    depth_from_disparity,
    point_cloud,
    stereo_depth,
)

CAM = CameraIntrinsics.from_fov(320, 240, 60.0)


def _texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.2)
    return cv2.normalize(t, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def _pair_from_disparity(disp_row: np.ndarray, w: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rectified pair whose true disparity depends on the row only: right(x) = left(x + d)."""
    h = disp_row.size
    tex = _texture(h, w + 200, seed)
    xs = np.arange(w, dtype=np.float32)[None, :] + 100.0
    left = cv2.remap(tex, np.repeat(xs, h, 0), np.repeat(np.arange(h, dtype=np.float32)[:, None], w, 1),
                     cv2.INTER_LINEAR)
    map_x = np.repeat(xs, h, 0) + disp_row[:, None].astype(np.float32)
    right = cv2.remap(tex, map_x, np.repeat(np.arange(h, dtype=np.float32)[:, None], w, 1), cv2.INTER_LINEAR)
    return left, right


def test_params_validate_with_field_names() -> None:
    with pytest.raises(ValueError, match="num_disparities_px"):
        StereoParams(num_disparities_px=40)
    with pytest.raises(ValueError, match="block_size_px"):
        StereoParams(block_size_px=4)
    with pytest.raises(ValueError, match="p2_per_px2"):
        StereoParams(p1_per_px2=32, p2_per_px2=8)
    with pytest.raises(ValueError, match="mode"):
        StereoParams(mode="bm")


def test_constant_shift_gives_its_disparity_and_masks_the_band() -> None:
    left, right = _pair_from_disparity(np.full(240, 20.0), 320)
    p = StereoParams()
    d = compute_disparity(left, right, p)
    band = p.min_disparity_px + p.num_disparities_px
    assert np.isnan(d[:, : band - 1]).all()  # unmatched band is NaN, not 0
    inner = d[10:-10, band + 5 : -10]
    assert np.nanmedian(inner) == pytest.approx(20.0, abs=0.1)
    assert np.mean(np.abs(inner - 20.0) < 0.5) > 0.95
    assert not np.any(d == 0.0)


def test_tilted_plane_depth_and_points_match_truth() -> None:
    # ground 6 m below a nadir camera, tilted 8 deg about the camera x axis
    a = math.radians(8.0)
    v = (np.arange(240) - CAM.cy_px) / CAM.fy_px
    z_row = 6.0 / (-math.sin(a) * v + math.cos(a))
    baseline = 0.3
    disp_row = CAM.fx_px * baseline / z_row
    left, right = _pair_from_disparity(disp_row, 320, seed=3)
    st = stereo_depth(left, right, CAM, baseline, StereoParams(num_disparities_px=32))
    zt = np.repeat(z_row[:, None], 320, 1)
    ok = st.valid[5:-5, 40:-5]
    rel = np.abs(st.depth_m[5:-5, 40:-5] - zt[5:-5, 40:-5]) / zt[5:-5, 40:-5]
    assert ok.mean() > 0.9
    assert np.median(rel[ok]) < 0.01
    # point cloud follows the intrinsics exactly
    r, c = 120, 200
    x = (c - CAM.cx_px) / CAM.fx_px * st.depth_m[r, c]
    y = (r - CAM.cy_px) / CAM.fy_px * st.depth_m[r, c]
    assert st.points_cam_m[r, c] == pytest.approx([x, y, st.depth_m[r, c]], rel=1e-5)
    assert np.isnan(st.points_cam_m[~st.valid]).all()
    assert st.valid_fraction == pytest.approx(float(st.valid.mean()))


def test_depth_from_disparity_exact_and_invalid_is_nan() -> None:
    d = np.array([[10.0, 0.0, -1.0, np.nan, 2.5]], dtype=np.float32)
    z = depth_from_disparity(d, 500.0, 0.2)
    assert z[0, 0] == pytest.approx(10.0)
    assert z[0, 4] == pytest.approx(40.0)
    assert np.isnan(z[0, 1:4]).all()
    with pytest.raises(StereoInputError, match="baseline_m"):
        depth_from_disparity(d, 500.0, 0.0)
    with pytest.raises(StereoInputError, match="fx_px"):
        depth_from_disparity(d, float("nan"), 0.2)


@pytest.mark.parametrize(
    ("left", "right", "match"),
    [
        (np.zeros((0, 0), np.uint8), np.zeros((0, 0), np.uint8), "non-empty"),
        (np.full((240, 320), 128, np.uint8), np.full((240, 320), 128, np.uint8), "blank"),
        (_texture(240, 320), _texture(200, 320), "same shape"),
        (_texture(240, 60), _texture(240, 60), "too small"),
        (np.full((240, 320), np.nan), np.full((240, 320), np.nan), "NaN"),
    ],
)
def test_bad_pairs_raise_typed_errors(left: np.ndarray, right: np.ndarray, match: str) -> None:
    with pytest.raises(StereoInputError, match=match):
        compute_disparity(left, right)


def test_point_cloud_rejects_size_mismatch() -> None:
    with pytest.raises(StereoInputError, match="intrinsics"):
        point_cloud(np.ones((10, 10), np.float32), CAM)


def test_uncorrelated_pair_gives_no_site() -> None:
    """Noise against different noise: whatever SGBM keeps must not become an accepted site."""
    left, right = _texture(240, 320, 1), _texture(240, 320, 2)
    st = stereo_depth(left, right, CAM, 0.2)
    r = r_ned_from_cam(0.0, 0.0, 0.0, Mount())
    a = assess_depth(st.depth_m, CAM, r, DepthMetricParams.for_image(320), disparity_px=st.disparity_px)
    assert a.verdict is not DepthVerdict.OK


def test_sitl_stereo_render_box_on_ground() -> None:
    """sitl.camera.render_stereo of a textured world with a 1 m block: stereo depth agrees with
    render_depth, and the site is on the ground, not on the block or its edges."""
    from sitl.camera import SyntheticCamera
    from sitl.world import World

    m_per_px = 0.05
    n = 600  # 30 m x 30 m
    img = cv2.cvtColor(_texture(n, n, 7), cv2.COLOR_GRAY2BGR)
    labels = np.ones((n, n), np.uint8)
    elev = np.zeros((n, n), np.float32)
    elev[260:300, 340:380] = 1.0  # 2 m x 2 m block, 1 m tall, east of the centre
    world = World(img, labels, 47.0, 8.0, m_per_px, elevation_m=elev)
    cam = CameraIntrinsics.from_fov(320, 240, 60.0)
    sc = SyntheticCamera(world, cam, render_labels=False, use_elevation=True, march_step_m=0.25)
    alt = 8.0
    frame = sc.render_stereo(0.0, 47.0, 8.0, alt, 0.0, 0.0, 0.0, baseline_m=0.4)
    truth = sc.render_depth(0.0, 47.0, 8.0, alt, 0.0, 0.0, 0.0)
    st = stereo_depth(frame.left.image_bgr, frame.right.image_bgr, cam, frame.baseline_m,
                      StereoParams(num_disparities_px=48))
    ok = st.valid & np.isfinite(truth)
    assert ok.mean() > 0.6
    rel = np.abs(st.depth_m[ok] - truth[ok]) / truth[ok]
    assert np.median(rel) < 0.02
    r = r_ned_from_cam(0.0, 0.0, 0.0, Mount())
    a = assess_depth(st.depth_m, cam, r, DepthMetricParams.for_image(320), disparity_px=st.disparity_px)
    assert a.verdict is DepthVerdict.OK and a.site is not None
    col, row = (int(round(v)) for v in a.site.center_px)
    assert truth[row, col] == pytest.approx(alt, abs=0.2)  # on the ground, not the block top
    # nothing near the block's depth edges is a candidate
    edge = cv2.Canny((np.nan_to_num(truth, nan=0) * 20).astype(np.uint8), 5, 10) > 0
    near_edge = cv2.dilate(edge.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    assert not (a.candidates & near_edge).any()


def test_stereo_cli_json(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from companion.cli import main

    v = (np.arange(240) - CAM.cy_px) / CAM.fy_px
    z_row = 6.0 / np.ones_like(v)
    left, right = _pair_from_disparity(CAM.fx_px * 0.3 / z_row, 320, seed=5)
    lp, rp, cp = tmp_path / "l.png", tmp_path / "r.png", tmp_path / "cam.yaml"
    cv2.imwrite(str(lp), left)
    cv2.imwrite(str(rp), right)
    save_calibration(cp, CAM)
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["stereo", str(lp), str(rp), "--camera", str(cp), "--baseline-m", "0.3",
                   "--num-disparities", "32", "--json"])
    out = json.loads(buf.getvalue())
    assert rc == 0
    assert out["verdict"] == "ok"
    assert out["depth_median_m"] == pytest.approx(6.0, rel=0.02)  # SGBM sub-pixel bias
    assert out["site"]["hull_area_m2"] > 2.0
