"""DEM footprint hazard check: known-answer terrains (planes, a box, a crater rim, NaN cells),
a brute-force reference, typed errors, DEM resampling and the ``forcedland terrain`` CLI."""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math

import cv2
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

import vision.terrain as terrain
from vision.terrain import (
    Fail,
    TerrainInputError,
    TerrainParams,
    TerrainResolutionError,
    assess_dem,
    dem_to_image,
    upsample_dem,
)

RES = 0.25


def plane_dem(slope_deg: float, azimuth_deg: float, n: int = 48) -> np.ndarray:
    r, c = np.mgrid[0:n, 0:n] * RES
    a = math.radians(azimuth_deg)
    g = math.tan(math.radians(slope_deg))
    return (g * (c * math.cos(a) + r * math.sin(a))).astype(np.float32)


def pads_m(n: int, L: float, W: float) -> list[tuple[float, float]]:
    a, b = L / 2, W / 2
    return {
        3: [(a, 0), (-a, b), (-a, -b)],
        4: [(a, -b), (a, b), (-a, b), (-a, -b)],
        6: [(a, -b), (a, b), (-a, b), (-a, -b), (0, b), (0, -b)],
        8: [(a, -b), (a, b), (-a, b), (-a, -b), (0, b), (0, -b), (a, 0), (-a, 0)],
    }[n]


def to_cells(a_m: np.ndarray, b_m: np.ndarray, heading_deg: float, res: float) -> tuple[np.ndarray, np.ndarray]:
    """Documented convention: length axis at heading clockwise from 'up' (row decreasing)."""
    h = math.radians(heading_deg)
    return (-a_m * math.cos(h) + b_m * math.sin(h)) / res, (a_m * math.sin(h) + b_m * math.cos(h)) / res


def footprint_offsets(L: float, W: float, heading_deg: float, res: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer cell offsets (rows, cols) whose centres lie inside the rotated footprint."""
    rad = int(math.ceil(math.hypot(L, W) / 2 / res)) + 1
    rr, cc = np.mgrid[-rad : rad + 1, -rad : rad + 1]
    h = math.radians(heading_deg)
    fa = (cc * math.sin(h) - rr * math.cos(h)) * res
    fb = (cc * math.cos(h) + rr * math.sin(h)) * res
    ins = (np.abs(fa) <= L / 2 + 1e-9) & (np.abs(fb) <= W / 2 + 1e-9)
    return rr[ins], cc[ins]


def reference(dem: np.ndarray, res: float, L: float, W: float, n_pads: int, r: int, c: int,
              heading_deg: float) -> tuple[float, float]:
    """Brute force at one cell and heading: (max pad-triple slope deg, max height above the
    pad-triple planes over the footprint's cells, m)."""
    pa = np.array(pads_m(n_pads, L, W), dtype=float)
    pr, pc = to_cells(pa[:, 0], pa[:, 1], heading_deg, res)
    z = map_coordinates(dem.astype(np.float64), [r + pr, c + pc], order=1, mode="constant", cval=np.nan)
    fr, fc = footprint_offsets(L, W, heading_deg, res)
    zc = dem[r + fr, c + fc].astype(np.float64)
    smax, cmax = 0.0, -np.inf
    for t in itertools.combinations(range(len(pa)), 3):
        m = np.c_[np.ones(3), pr[list(t)], pc[list(t)]]
        if abs(np.linalg.det(m)) < 1e-9:
            continue
        c0, gr, gc = np.linalg.solve(m, z[list(t)])
        smax = max(smax, math.degrees(math.atan(math.hypot(gr, gc) / res)))
        cmax = max(cmax, float(np.max(zc - (c0 + gr * fr + gc * fc))))
    return smax, cmax


def touch_maps(mask: np.ndarray, p: TerrainParams, res: float, grow_cells: float,
               shrink_cells: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(touched in every heading, clear by ``grow_cells`` in some heading) for a set of cells:
    the footprint rectangle centred on each cell vs the centres of the masked cells;
    "touched" counts masked cells at least ``shrink_cells`` inside the rectangle (the DEM is
    bilinear between cell centres, so a masked cell's flank reaches one cell out)."""
    h, w = mask.shape
    mr, mc = np.nonzero(mask)
    rr, cc = np.mgrid[0:h, 0:w]
    all_touch = np.ones((h, w), bool)
    some_clear = np.zeros((h, w), bool)
    heads = terrain.headings_deg(p)
    L2, W2 = p.footprint_length_m / 2, p.footprint_width_m / 2
    g = grow_cells * res
    sh = shrink_cells * res
    for hd in heads:
        s, co = math.sin(math.radians(hd)), math.cos(math.radians(hd))
        touch = np.zeros((h, w), bool)
        near = np.zeros((h, w), bool)
        for r0, c0 in zip(mr, mc, strict=True):
            dr, dc = r0 - rr, c0 - cc
            fa = (dc * s - dr * co) * res
            fb = (dc * co + dr * s) * res
            touch |= (np.abs(fa) <= L2 - sh) & (np.abs(fb) <= W2 - sh)
            near |= (np.abs(fa) <= L2 + g) & (np.abs(fb) <= W2 + g)
        all_touch &= touch
        some_clear |= ~near
    return all_touch, some_clear


def interior(shape: tuple[int, int], p: TerrainParams, res: float) -> np.ndarray:
    m = int(math.ceil(math.hypot(p.footprint_length_m, p.footprint_width_m) / 2 / res)) + 2
    out = np.zeros(shape, bool)
    out[m:-m, m:-m] = True
    return out


# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_pads", [3, 4, 6, 8])
def test_plane_5_deg_passes_15_deg_fails(n_pads: int) -> None:
    p = TerrainParams(footprint_length_m=2.0, footprint_width_m=1.5, n_footpads=n_pads)
    for az in (0.0, 30.0, 117.0):
        inner = interior((48, 48), p, RES)
        a5 = assess_dem(plane_dem(5.0, az), RES, p)
        assert a5.safe[inner].all()
        assert np.allclose(a5.slope_deg[inner], 5.0, atol=0.01)
        assert (a5.fail[inner] == 0).all()
        a15 = assess_dem(plane_dem(15.0, az), RES, p)
        assert not a15.safe.any()
        assert np.allclose(a15.slope_deg[inner], 15.0, atol=0.01)
        assert ((a15.fail[inner] & Fail.SLOPE) > 0).all()
    # the off-map ring is nodata, never safe
    assert not a5.safe[~inner].all()
    assert ((a5.fail[0, :] & Fail.NODATA) > 0).all()


def test_slope_limit_is_the_parameter() -> None:
    p = TerrainParams(footprint_length_m=2.0, footprint_width_m=1.5, max_slope_deg=20.0)
    assert assess_dem(plane_dem(15.0, 45.0), RES, p).safe[interior((48, 48), p, RES)].all()


def test_box_rejects_the_sites_it_touches_and_no_others() -> None:
    """A 1 m x 1 m, 0.5 m box on a 3° plane, 0.1 m cells, 1.5 m x 1 m lander (exact sampling).

    The DEM is bilinear between cell centres, so the box's flank reaches one cell out: the
    "touched" footprints hold a box cell at least one cell inside their rectangle in every
    heading (all rejected); every footprint with a heading that stays 1.5 cells clear of the
    box is accepted; the ambiguous band in between is small."""
    res = 0.1
    p = TerrainParams(footprint_length_m=1.5, footprint_width_m=1.0, max_clearance_samples=200)
    n = 140
    r, c = np.mgrid[0:n, 0:n] * res
    dem = (math.tan(math.radians(3.0)) * (c * math.cos(0.35) + r * math.sin(0.35))).astype(np.float32)
    box = np.zeros_like(dem, dtype=bool)
    box[70:80, 70:80] = True
    dem[box] += 0.5
    a = assess_dem(dem, res, p)
    inner = interior(dem.shape, p, res)
    all_touch, some_clear = touch_maps(box, p, res, grow_cells=1.5, shrink_cells=1.0)
    assert all_touch.sum() > 100 and (some_clear & inner).sum() > 10000
    assert not a.safe[all_touch].any()
    assert a.safe[some_clear & inner].all()
    assert ((a.fail[all_touch] & (Fail.SLOPE | Fail.CLEARANCE)) > 0).all()
    ambiguous = inner & ~all_touch & ~some_clear
    assert ambiguous.sum() < 0.03 * inner.sum()


def test_crater_rim() -> None:
    """Flat floor (r < 1.5 m, 1 m deep), 63° inner wall up to a sharp crest at r = 2.5 m
    (+1 m), 45° outer wall down to the plain at r >= 3.5 m: the floor and the far plain are
    safe, nowhere on the rim is (a 1 m lander cannot balance on the ridge)."""
    n = 64
    rr, cc = np.mgrid[0:n, 0:n]
    r = np.hypot(rr - 32, cc - 32) * RES
    z = np.select(
        [r < 1.5, r < 2.5, r < 3.5],
        [np.full_like(r, -1.0), -1.0 + 2.0 * (r - 1.5), 1.0 - 1.0 * (r - 2.5)],
        0.0,
    ).astype(np.float32)
    p = TerrainParams(footprint_length_m=1.0, footprint_width_m=1.0)
    a = assess_dem(z, RES, p)
    inner = interior(z.shape, p, RES)
    half_diag = math.hypot(0.5, 0.5)
    assert a.safe[r < 1.5 - half_diag - 2 * RES].all()  # floor
    assert a.safe[(r > 3.5 + half_diag + 2 * RES) & inner].all()  # plain
    rim = (r > 1.5 + half_diag) & (r < 3.5)
    assert not a.safe[rim].any()
    assert ((a.fail[rim] & (Fail.SLOPE | Fail.CLEARANCE)) > 0).all()
    crest = np.abs(r - 2.5) < RES
    assert ((a.fail[crest] & Fail.CLEARANCE) > 0).any()  # the ridge under the belly


def test_nan_cells_reject_every_footprint_on_them() -> None:
    p = TerrainParams(footprint_length_m=1.5, footprint_width_m=1.0)
    dem = plane_dem(2.0, 0.0, 56)
    hole = np.zeros_like(dem, dtype=bool)
    hole[20, 20] = hole[35, 40] = True
    dem[hole] = np.nan
    a = assess_dem(dem, RES, p)
    touched, some_clear = touch_maps(hole, p, RES, grow_cells=2.0)
    inner = interior(dem.shape, p, RES)
    assert not a.safe[touched].any()
    assert ((a.fail[touched] & Fail.NODATA) > 0).all()
    assert np.isnan(a.slope_deg[touched]).all() and np.isnan(a.clearance_m[touched]).all()
    assert a.safe[some_clear & inner].all()


def test_matches_brute_force_reference() -> None:
    rng = np.random.default_rng(4)
    dem = cv2.GaussianBlur(rng.normal(0, 0.4, (60, 60)).astype(np.float32), (0, 0), 2.5)
    for n_pads, (L, W) in ((4, (1.5, 1.0)), (3, (1.5, 1.25)), (8, (1.25, 1.0)), (4, (3.0, 2.0))):
        p = TerrainParams(footprint_length_m=L, footprint_width_m=W, n_footpads=n_pads,
                          max_slope_deg=60.0, clearance_m=20.0)
        a = assess_dem(dem, RES, p)
        inner = interior(dem.shape, p, RES)
        assert a.safe[inner].all()
        rows, cols = np.nonzero(inner)
        pick = rng.choice(rows.size, 25, replace=False)
        exact = len(footprint_offsets(L, W, 0.0, RES)[0]) <= p.max_clearance_samples
        for i in pick:
            r, c = int(rows[i]), int(cols[i])
            s_ref, c_ref = reference(dem, RES, L, W, n_pads, r, c, float(a.heading_deg[r, c]))
            assert a.slope_deg[r, c] == pytest.approx(s_ref, abs=1e-3)
            if exact:
                assert a.clearance_m[r, c] == pytest.approx(c_ref, abs=1e-4)
            else:  # k x k blocks: conservative, by at most a block of relief
                assert c_ref - 1e-4 <= a.clearance_m[r, c] <= c_ref + 0.5


def test_strips_do_not_change_the_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(2)
    dem = cv2.GaussianBlur(rng.normal(0, 0.5, (50, 40)).astype(np.float32), (0, 0), 2)
    p = TerrainParams(footprint_length_m=1.5, footprint_width_m=1.0)
    full = assess_dem(dem, RES, p)
    monkeypatch.setattr(terrain, "_STRIP_CELLS", 200)
    strips = assess_dem(dem, RES, p)
    assert np.array_equal(full.safe, strips.safe)
    assert np.array_equal(full.fail, strips.fail)
    assert np.allclose(full.clearance_m, strips.clearance_m, equal_nan=True)


def test_height_above_ground_marks_obstacles() -> None:
    p = TerrainParams(footprint_length_m=1.5, footprint_width_m=1.0)
    dem = np.zeros((48, 48), np.float32)
    hag = np.zeros_like(dem)
    hag[24, 24] = 2.0  # a flat roof: level in the DEM, but 2 m above ground
    assert assess_dem(dem, RES, p).safe[interior(dem.shape, p, RES)].all()
    a = assess_dem(dem, RES, p, hag_m=hag)
    touched, _ = touch_maps(hag > 1.0, p, RES, 0.0)
    assert not a.safe[24, 24] and not a.safe[touched].any()
    assert ((a.fail[touched] & Fail.OBSTACLE) > 0).all()


def test_sites_are_ranked_safe_and_separated() -> None:
    dem = plane_dem(2.0, 10.0, 64)
    dem[20:24, 20:24] += 1.0
    p = TerrainParams(footprint_length_m=1.5, footprint_width_m=1.0, max_sites=5)
    a = assess_dem(dem, RES, p)
    assert 1 <= len(a.sites) <= 5
    margins = [s.margin_m for s in a.sites]
    assert margins == sorted(margins, reverse=True)
    for s in a.sites:
        c, r = s.center_px
        assert a.safe[r, c] and s.slope_deg < 10 and s.clearance_m < 0.39
        assert s.heading_deg == a.heading_deg[r, c]
    for s1, s2 in itertools.combinations(a.sites, 2):
        d = math.dist(s1.center_px, s2.center_px) * RES
        assert d >= math.hypot(1.5, 1.0) / 2


@pytest.mark.parametrize(
    ("dem", "res", "kw", "err", "match"),
    [
        (np.zeros((0, 0)), RES, {}, TerrainInputError, "non-empty"),
        (np.full((20, 20), np.nan), RES, {}, TerrainInputError, "NaN"),
        (np.zeros((20, 20)), 0.0, {}, TerrainResolutionError, "resolution_m"),
        (np.zeros((20, 20)), float("nan"), {}, TerrainResolutionError, "resolution_m"),
        (np.zeros((20, 20)), 2.0, {}, TerrainResolutionError, "too coarse"),
        (np.zeros((20, 20)), RES, {"hag_m": np.zeros((5, 5))}, TerrainInputError, "hag_m"),
    ],
)
def test_bad_inputs_raise_typed_errors(dem: np.ndarray, res: float, kw: dict, err: type, match: str) -> None:
    with pytest.raises(err, match=match):
        assess_dem(dem, res, TerrainParams(), **kw)


@pytest.mark.parametrize(
    ("field", "value"),
    [("n_footpads", 5), ("n_headings", 4), ("footprint_width_m", 3.0), ("max_slope_deg", 0.0),
     ("clearance_m", -1.0)],
)
def test_params_validate(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        TerrainParams(**{field: value})


def test_bicubic_upsampling_and_image_sampling() -> None:
    r, c = np.mgrid[0:20, 0:30].astype(np.float32)
    dem = 0.3 * r - 0.2 * c + 5.0
    up = upsample_dem(dem, (80, 120))
    # a linear DEM stays linear under bicubic resampling (away from the border)
    rr, cc = np.mgrid[0:80, 0:120].astype(np.float32)
    src_r, src_c = (rr + 0.5) / 4 - 0.5, (cc + 0.5) / 4 - 0.5
    want = 0.3 * src_r - 0.2 * src_c + 5.0
    # (OpenCV's cubic kernel, a = -0.75, is not linear-exact: ~1/12 of a cell's change)
    assert np.allclose(up[8:-8, 8:-8], want[8:-8, 8:-8], atol=0.03)
    dem_nan = dem.copy()
    dem_nan[10, 15] = np.nan
    upn = upsample_dem(dem_nan, (80, 120))
    assert np.isnan(upn[42, 62]) and np.isfinite(upn[10, 10])
    img = dem_to_image(dem, cc[:40, :60] / 2, rr[:40, :60] / 2)
    assert np.allclose(img[4:-4, 4:-4], (0.3 * rr[:40, :60] / 2 - 0.2 * cc[:40, :60] / 2 + 5.0)[4:-4, 4:-4], atol=0.01)
    off = dem_to_image(dem, np.full((4, 4), 100.0), np.full((4, 4), 100.0))
    assert np.isnan(off).all()


def test_terrain_cli_npy_json_and_mask(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from companion.cli import main

    dem = plane_dem(4.0, 0.0, 40)
    dem[18:22, 18:22] += 0.6
    path = tmp_path / "dem.npy"
    np.save(path, dem)
    mask = tmp_path / "mask.png"
    overlay = tmp_path / "ov.png"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["terrain", str(path), "--footprint-m", "1.5x1", "--resolution-m", str(RES),
                   "--mask", str(mask), "--overlay", str(overlay), "--json", "--sites", "3"])
    assert rc == 0
    out = json.loads(buf.getvalue())
    want = assess_dem(dem, RES, TerrainParams(footprint_length_m=1.5, footprint_width_m=1.0))
    assert out["safe_fraction"] == pytest.approx(want.safe_fraction, abs=1e-6)
    assert len(out["sites"]) == 3
    s0 = out["sites"][0]
    assert set(s0) >= {"center_px", "heading_deg", "slope_deg", "clearance_m"}
    assert s0["center_px"] == list(want.sites[0].center_px)
    m = cv2.imread(str(mask), cv2.IMREAD_UNCHANGED)
    assert m.shape == dem.shape and set(np.unique(m)) <= {0, 255}
    assert np.array_equal(m == 255, want.safe)
    assert cv2.imread(str(overlay)) is not None
    # .npy without a resolution, or an impossible footprint: exit 2 with a message
    with contextlib.redirect_stderr(io.StringIO()) as err:
        assert main(["terrain", str(path), "--footprint-m", "1.5x1"]) == 2
        assert main(["terrain", str(path), "--footprint-m", "0.3x0.2", "--resolution-m", "0.25"]) == 2
    assert "--resolution-m" in err.getvalue() and "too coarse" in err.getvalue()
