"""Lander footprint hazard check on an elevation map (DEM/DSM), bicubic DEM upsampling and
ranked sites.

After the lidar hazard-detection method for planetary landers (Johnson, Klumpp, Collier &
Wolf, "Lidar-based hazard avoidance for safe landing on Mars", JGCR 2002): for every DEM cell
and every heading, the lander's footpads rest on the terrain; for each triple of footpads the
plane through them must be level enough (slope < ``max_slope_deg``) and no terrain inside the
footprint may rise above that plane by ``clearance_m`` or more (the belly clearance).

Vectorised: per heading, footpad heights are sampled by shifting the whole DEM (bilinear
interpolation at the exact rotated pad offsets), the plane of each pad triple is a linear
combination of those shifted arrays, and the height above the plane is the max over the
footprint's cells of ``DEM(cell) - plane(cell)`` computed with whole-array shifts (one
``cv2.scaleAdd``/``cv2.max`` per cell offset). No Python loop per pixel.

Clearance sampling: every DEM cell whose centre lies inside the rotated footprint is evaluated
exactly, as long as there are at most ``max_clearance_samples`` of them. Larger footprints are
covered by k×k cell blocks (k odd, the smallest that fits the budget): the DEM is max-filtered
over k×k, the plane's minimum over a block is ``plane(centre) - (|∂r|+|∂c|)·(k-1)/2`` (exact for
a linear function on the block's cell centres), and a block counts if any of its cells is inside
the footprint — so the check is conservative (never accepts more) by at most one block of
terrain around the footprint edge and ``tan(slope)·k·res`` of height.

Headings are measured clockwise from the DEM's "up" (row decreasing; north for a north-up
raster) to the footprint's length axis; layouts symmetric under 180° (4, 6, 8 pads) spread
``n_headings`` over [0°, 180°), the 3-pad layout over [0°, 360°).
"""

from __future__ import annotations

import enum
import itertools
import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from flight.validation import check_range

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
BoolA = npt.NDArray[np.bool_]
U8 = npt.NDArray[np.uint8]


class TerrainInputError(ValueError):
    """A DEM input is unusable (empty, all NaN, mismatched layers); says what was wanted and
    what came back."""


class TerrainResolutionError(TerrainInputError):
    """The DEM resolution is invalid (<= 0, non-square cells) or too coarse for the footprint."""


class Fail(enum.IntFlag):
    """Why a cell is unsafe (OR over the headings, each of which failed for some of these)."""

    NONE = 0
    NODATA = 1  # NaN / nodata / off-map cell under the footprint or a pad
    SLOPE = 2  # a pad-triple plane steeper than max_slope_deg
    CLEARANCE = 4  # terrain >= clearance_m above a pad-triple plane
    OBSTACLE = 8  # height above ground > max_height_above_ground_m (building, tree, vehicle)


@dataclass(frozen=True, slots=True)
class TerrainParams:
    """Footprint check parameters.

    footprint_length_m / footprint_width_m: footprint rectangle (pads on its boundary), m,
        (0, 200], length >= width.
    n_footpads: 3 (nose + 2 rear corners), 4 (corners), 6 (corners + mid long sides) or 8
        (corners + mid sides).
    max_slope_deg: slope limit of every pad-triple plane, deg, (0, 60].
    clearance_m: belly clearance above every pad-triple plane, m, (0, 20].
    n_headings: headings tested per cell, [8, 72].
    max_clearance_samples: cell offsets evaluated per footprint before falling back to k×k
        blocks, [4, 400].
    min_pad_spacing_cells: the closest two pads must be this many DEM cells apart, else the
        DEM is too coarse (TerrainResolutionError), [1, 100].
    max_height_above_ground_m: with a height-above-ground layer, cells above this are
        obstacles (roofs, trees), m, (0, 1000].
    max_sites: ranked sites returned, [0, 1000].
    """

    footprint_length_m: float = 2.0
    footprint_width_m: float = 2.0
    n_footpads: int = 4
    max_slope_deg: float = 10.0
    clearance_m: float = 0.39
    n_headings: int = 8
    max_clearance_samples: int = 49
    min_pad_spacing_cells: float = 2.0
    max_height_above_ground_m: float = 1.0
    max_sites: int = 10

    def __post_init__(self) -> None:
        def rng(name: str, lo: float, hi: float, lo_open: bool = False) -> None:
            check_range(f"TerrainParams.{name}", getattr(self, name), lo, hi, lo_open)

        rng("footprint_length_m", 0.0, 200.0, True)
        rng("footprint_width_m", 0.0, 200.0, True)
        if self.footprint_width_m > self.footprint_length_m:
            raise ValueError(
                f"TerrainParams.footprint_width_m ({self.footprint_width_m}) must be <= "
                f"footprint_length_m ({self.footprint_length_m})"
            )
        if self.n_footpads not in (3, 4, 6, 8):
            raise ValueError(f"TerrainParams.n_footpads must be 3, 4, 6 or 8, got {self.n_footpads!r}")
        rng("max_slope_deg", 0.0, 60.0, True)
        rng("clearance_m", 0.0, 20.0, True)
        rng("n_headings", 8, 72)
        rng("max_clearance_samples", 4, 400)
        rng("min_pad_spacing_cells", 1.0, 100.0)
        rng("max_height_above_ground_m", 0.0, 1000.0, True)
        rng("max_sites", 0, 1000)


@dataclass(frozen=True, slots=True)
class TerrainSite:
    """A ranked landing site on the DEM grid.

    center_px: (col, row) cell; heading_deg: best heading (lowest slope among safe ones);
    slope_deg: max pad-triple slope at that heading; clearance_m: max terrain height above the
    pad-triple planes inside the footprint (must be < the limit); margin_m: distance to the
    nearest unsafe cell, m.
    """

    center_px: tuple[int, int]
    heading_deg: float
    slope_deg: float
    clearance_m: float
    margin_m: float


@dataclass(frozen=True, slots=True)
class TerrainAssessment:
    """Per-cell result (H, W) on the DEM grid, stamped with ``t_s``.

    safe: a footprint centred on the cell is safe in at least one heading; heading_deg: best
    safe heading (NaN where unsafe); slope_deg / clearance_m: at the best safe heading, or the
    minimum over headings where unsafe (NaN on nodata); fail: :class:`Fail` bits (0 where
    safe); safe_fraction: share of safe cells; sites: ranked, best first.
    """

    t_s: float
    resolution_m: float
    safe: BoolA
    heading_deg: F32
    slope_deg: F32
    clearance_m: F32
    fail: U8
    safe_fraction: float
    sites: tuple[TerrainSite, ...]


# ---------------------------------------------------------------------------------------------
# geometry


def pad_layout_m(n_footpads: int, length_m: float, width_m: float) -> F64:
    """Pad positions (N, 2) as (along length, along width), m, footprint centre at 0."""
    a, b = length_m / 2.0, width_m / 2.0
    corners = [(a, -b), (a, b), (-a, b), (-a, -b)]
    if n_footpads == 3:
        pts = [(a, 0.0), (-a, b), (-a, -b)]
    elif n_footpads == 4:
        pts = corners
    elif n_footpads == 6:
        pts = [*corners, (0.0, b), (0.0, -b)]
    elif n_footpads == 8:
        pts = [*corners, (0.0, b), (0.0, -b), (a, 0.0), (-a, 0.0)]
    else:
        raise ValueError(f"n_footpads must be 3, 4, 6 or 8, got {n_footpads}")
    return np.asarray(pts, dtype=np.float64)


def pad_triples(pads: F64, tol: float = 1e-9) -> list[tuple[int, int, int]]:
    """All non-collinear triples of pads (indices)."""
    out = []
    for i, j, k in itertools.combinations(range(len(pads)), 3):
        u, v = pads[j] - pads[i], pads[k] - pads[i]
        if abs(u[0] * v[1] - u[1] * v[0]) > tol * max(1.0, float(np.abs(pads).max()) ** 2):
            out.append((i, j, k))
    return out


def headings_deg(params: TerrainParams) -> F64:
    span = 360.0 if params.n_footpads == 3 else 180.0
    return np.arange(params.n_headings, dtype=np.float64) * (span / params.n_headings)


def footprint_to_cells(a_m: F64, b_m: F64, heading_deg: float, resolution_m: float) -> tuple[F64, F64]:
    """Footprint coordinates (along length a, along width b, m) -> (d_row, d_col) cells.

    The length axis points at ``heading_deg`` clockwise from "up" (row decreasing)."""
    h = math.radians(heading_deg)
    s, c = math.sin(h), math.cos(h)
    d_col = (a_m * s + b_m * c) / resolution_m
    d_row = (-a_m * c + b_m * s) / resolution_m
    return d_row, d_col


def cells_to_footprint(d_row: F64, d_col: F64, heading_deg: float, resolution_m: float) -> tuple[F64, F64]:
    """Inverse of :func:`footprint_to_cells`: cell offsets -> (a, b) m."""
    h = math.radians(heading_deg)
    s, c = math.sin(h), math.cos(h)
    a = (d_col * s - d_row * c) * resolution_m
    b = (d_col * c + d_row * s) * resolution_m
    return a, b


@dataclass(frozen=True, slots=True)
class _Heading:
    heading_deg: float
    pad_rc: F64  # (N, 2) float cell offsets (row, col)
    plane_coef: tuple[F64, ...]  # per triple: 3x3 inverse, rows -> (c, g_row, g_col)
    triples: tuple[tuple[int, int, int], ...]
    samples_rc: npt.NDArray[np.int64]  # (S, 2) integer offsets (block centres when k > 1)
    bad_rc: npt.NDArray[np.int64]  # (Q, 2) offsets at which the bad-cell mask is sampled


def _footprint_cells(params: TerrainParams, heading: float, res: float, k: int) -> npt.NDArray[np.int64]:
    """Integer offsets of k×k blocks (k odd, centres on multiples of k) touching the footprint."""
    L, W = params.footprint_length_m, params.footprint_width_m
    rad = int(math.ceil(math.hypot(L, W) / 2.0 / res)) + k
    r = np.arange(-rad, rad + 1)
    rr, cc = np.meshgrid(r, r, indexing="ij")
    a, b = cells_to_footprint(rr.astype(float), cc.astype(float), heading, res)
    eps = 1e-9
    inside = (np.abs(a) <= L / 2 + eps) & (np.abs(b) <= W / 2 + eps)
    cells = np.stack((rr[inside], cc[inside]), axis=1)
    if k == 1:
        return cells.astype(np.int64)
    half = k // 2
    blocks = np.unique(np.floor((cells + half) / k).astype(np.int64), axis=0) * k
    return blocks


def _geometry(params: TerrainParams, res: float) -> tuple[list[_Heading], int]:
    pads = pad_layout_m(params.n_footpads, params.footprint_length_m, params.footprint_width_m)
    d = np.sqrt(((pads[:, None, :] - pads[None, :, :]) ** 2).sum(axis=2))
    min_sep_cells = float(d[d > 0].min()) / res
    if min_sep_cells < params.min_pad_spacing_cells:
        raise TerrainResolutionError(
            f"DEM resolution {res} m too coarse for footprint {params.footprint_length_m}x"
            f"{params.footprint_width_m} m with {params.n_footpads} pads: closest pads "
            f"{min_sep_cells:.2f} cells apart, wanted >= {params.min_pad_spacing_cells}"
        )
    triples = pad_triples(pads)
    k = 1
    for hd in headings_deg(params):
        while len(_footprint_cells(params, hd, res, k)) > params.max_clearance_samples:
            k += 2
    out = []
    for hd in headings_deg(params):
        pr, pc = footprint_to_cells(pads[:, 0], pads[:, 1], hd, res)
        pad_rc = np.stack((pr, pc), axis=1)
        coefs = []
        for t in triples:
            m = np.array([[1.0, pad_rc[i, 0], pad_rc[i, 1]] for i in t])
            coefs.append(np.linalg.inv(m))
        samples = _footprint_cells(params, hd, res, k)
        pad_cells = np.unique(np.rint(pad_rc).astype(np.int64), axis=0)
        bad = np.unique(np.concatenate((samples, pad_cells)), axis=0)
        out.append(_Heading(float(hd), pad_rc, tuple(coefs), tuple(triples), samples, bad))
    return out, k


# ---------------------------------------------------------------------------------------------
# the check


def _check_dem(dem_m: npt.ArrayLike, resolution_m: float, name: str = "dem_m") -> F32:
    dem = np.asarray(dem_m, dtype=np.float32)
    if dem.ndim != 2 or dem.size == 0:
        raise TerrainInputError(f"{name}: wanted a non-empty (H, W) elevation array, got shape {dem.shape}")
    if not (isinstance(resolution_m, (int, float)) and math.isfinite(resolution_m) and resolution_m > 0):
        raise TerrainResolutionError(f"resolution_m must be finite and > 0, got {resolution_m!r}")
    return dem


def assess_dem(
    dem_m: npt.ArrayLike,
    resolution_m: float,
    params: TerrainParams | None = None,
    hag_m: npt.ArrayLike | None = None,
    t_s: float = 0.0,
) -> TerrainAssessment:
    """Footprint hazard check of every cell of ``dem_m`` (H, W) m (NaN = nodata) at square
    cells of ``resolution_m`` m; optional height-above-ground ``hag_m`` (H, W) m marks
    obstacles. Returns a :class:`TerrainAssessment`.

    Raises :class:`TerrainResolutionError` for a bad or too coarse resolution and
    :class:`TerrainInputError` for empty / mismatched / all-NaN inputs.
    """
    p = params or TerrainParams()
    dem = _check_dem(dem_m, resolution_m)
    h, w = dem.shape
    nodata = ~np.isfinite(dem)
    if nodata.all():
        raise TerrainInputError("dem_m: wanted elevations, got only NaN/nodata cells")
    bad = nodata.astype(np.uint8) * np.uint8(Fail.NODATA)
    if hag_m is not None:
        hag = np.asarray(hag_m, dtype=np.float32)
        if hag.shape != dem.shape:
            raise TerrainInputError(f"hag_m: wanted shape {dem.shape} like the DEM, got {hag.shape}")
        with np.errstate(invalid="ignore"):
            obst = hag > np.float32(p.max_height_above_ground_m)
        bad |= np.where(obst, np.uint8(Fail.OBSTACLE), np.uint8(0))
        bad |= np.where(~np.isfinite(hag), np.uint8(Fail.NODATA), np.uint8(0))
    geo, k = _geometry(p, float(resolution_m))
    pad = int(max(np.abs(g.bad_rc).max() for g in geo)) + k + 2
    filled = np.where(nodata, np.float32(0), dem).astype(np.float32)
    dp = cv2.copyMakeBorder(filled, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0.0)
    bp = cv2.copyMakeBorder(bad, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=int(Fail.NODATA))
    # every bad cell also spoils the pads' bilinear neighbours and its k×k block
    bk = max(k, 3)
    bp = cv2.dilate(bp, np.ones((bk, bk), np.uint8))
    dk = cv2.dilate(dp, np.ones((k, k), np.uint8)) if k > 1 else dp

    tan_lim = np.float32(math.tan(math.radians(p.max_slope_deg)))
    res = float(resolution_m)
    safe = np.zeros((h, w), dtype=bool)
    best_tan = np.full((h, w), np.inf, dtype=np.float32)
    best_clear = np.full((h, w), np.inf, dtype=np.float32)
    best_head = np.full((h, w), np.nan, dtype=np.float32)
    min_tan = np.full((h, w), np.inf, dtype=np.float32)
    min_clear = np.full((h, w), np.inf, dtype=np.float32)
    fail = np.zeros((h, w), dtype=np.uint8)
    # row strips keep the ~10 working maps in cache (the loop is over strips, not pixels)
    strip = max(8, min(h, _STRIP_CELLS // max(w, 1)))
    for r0 in range(0, h, strip):
        r1 = min(r0 + strip, h)
        sl = slice(r0, r1)

        def view(a: npt.NDArray[np.generic], dr: int, dc: int, r0: int = r0, r1: int = r1) -> npt.NDArray[np.generic]:
            return a[pad + r0 + dr : pad + r1 + dr, pad + dc : pad + dc + w]

        for g in geo:
            tan_max, clear, bmax = _heading_strip(view, dp, dk, bp, g, p, res, k, (r1 - r0, w))
            slope_ok = tan_max < tan_lim
            clear_ok = clear < np.float32(p.clearance_m)
            ok = slope_ok & clear_ok & (bmax == 0)
            fs = fail[sl]
            fs |= bmax
            fs |= np.where(slope_ok, np.uint8(0), np.uint8(Fail.SLOPE))
            fs |= np.where(clear_ok, np.uint8(0), np.uint8(Fail.CLEARANCE))
            better = ok & (tan_max < best_tan[sl])
            best_tan[sl][better] = tan_max[better]
            best_clear[sl][better] = clear[better]
            best_head[sl][better] = np.float32(g.heading_deg)
            safe[sl] |= ok
            np.minimum(min_tan[sl], tan_max, out=min_tan[sl])
            np.minimum(min_clear[sl], clear, out=min_clear[sl])
    fail[safe] = 0
    slope_deg = np.degrees(np.arctan(np.where(safe, best_tan, min_tan))).astype(np.float32)
    clear_m = np.where(safe, best_clear, min_clear).astype(np.float32)
    nod = (fail & np.uint8(Fail.NODATA)) > 0
    slope_deg[nod] = np.nan
    clear_m[nod] = np.nan
    frac = float(safe.mean())
    sites = rank_sites(safe, best_head, slope_deg, clear_m, res, p)
    log.debug("terrain: %d headings, block %d, safe %.1f%%", len(geo), k, 100 * frac)
    return TerrainAssessment(t_s, res, safe, best_head, slope_deg, clear_m, fail, frac, sites)


_STRIP_CELLS = 48_000  # cells per row strip (~190 KB per float32 map)


def _heading_strip(view, dp, dk, bp, g: _Heading, p: TerrainParams, res: float, k: int,  # type: ignore[no-untyped-def]
                   shape: tuple[int, int]) -> tuple[F32, F32, U8]:
    """One heading on one strip: (max pad-triple slope as tan, clearance m, bad bits)."""
    heights = []
    for dr, dc in g.pad_rc:  # pad heights: bilinear at the exact rotated offsets
        r0, c0 = math.floor(dr), math.floor(dc)
        fr, fc = dr - r0, dc - c0
        hp = cv2.addWeighted(view(dp, r0, c0), (1 - fr) * (1 - fc), view(dp, r0, c0 + 1), (1 - fr) * fc, 0.0)
        hp = cv2.scaleAdd(view(dp, r0 + 1, c0), fr * (1 - fc), hp)
        hp = cv2.scaleAdd(view(dp, r0 + 1, c0 + 1), fr * fc, hp)
        heights.append(hp)
    tan_max = np.zeros(shape, dtype=np.float32)
    grad_l1 = np.zeros(shape, dtype=np.float32)  # max_t |∂r| + |∂c|, m / cell
    planes = []
    for t, minv in zip(g.triples, g.plane_coef, strict=True):
        hs = [heights[i] for i in t]
        coef = []
        for row in minv:  # plane value at the centre, gradient per row, per col (m / cell)
            acc = cv2.addWeighted(hs[0], float(row[0]), hs[1], float(row[1]), 0.0)
            coef.append(cv2.scaleAdd(hs[2], float(row[2]), acc))
        c0_, g_r, g_c = coef
        cv2.max(tan_max, cv2.magnitude(g_r, g_c), dst=tan_max)
        if k > 1:
            cv2.max(grad_l1, np.abs(g_r) + np.abs(g_c), dst=grad_l1)
        planes.append((c0_, g_r, g_c))
    tan_max *= np.float32(1.0 / res)
    tmp = np.empty(shape, dtype=np.float32)
    if p.n_footpads == 4:
        clear = _clearance_rect4(view, dk, heights, g, p, res, tmp)
    else:
        clear = _clearance_triples(view, dk, planes, g, tmp)
    if k > 1:
        clear += grad_l1 * np.float32((k - 1) / 2.0)
    bmax = np.zeros(shape, dtype=np.uint8)
    for dr, dc in g.bad_rc:
        cv2.max(bmax, view(bp, int(dr), int(dc)), dst=bmax)
    return tan_max, clear, bmax


def _clearance_triples(view, dk, planes, g: _Heading, tmp: F32) -> F32:  # type: ignore[no-untyped-def]
    """max over triples t and samples j of DEM_j - plane_t(j), m (any pad layout)."""
    clear: npt.NDArray[np.float32] | None = None
    for c0, g_r, g_c in planes:
        mt = np.full(tmp.shape, -np.inf, dtype=np.float32)
        for dr, dc in g.samples_rc:
            dr_i, dc_i = int(dr), int(dc)
            cv2.scaleAdd(g_r, -float(dr_i), view(dk, dr_i, dc_i), dst=tmp)
            cv2.scaleAdd(g_c, -float(dc_i), tmp, dst=tmp)
            cv2.max(mt, tmp, dst=mt)
        mt -= c0
        clear = mt if clear is None else np.maximum(clear, mt)
    assert clear is not None
    return clear


def _clearance_rect4(view, dk, heights, g: _Heading, p: TerrainParams, res: float, tmp: F32) -> F32:  # type: ignore[no-untyped-def]
    """Four corner pads: max over samples of DEM_j - min_t plane_t(j) in closed form.

    With corners A(u=0,v=0), B(1,0), C(1,1), D(0,1) and twist e = A - B + C - D, the four
    triple planes are bilinear(u, v) + e·{-uv, v(1-u), u(1-v), -(1-u)(1-v)}; their lower
    envelope, in centred coordinates a' = u - 1/2, b' = v - 1/2, is
    ``mean + κa·a' + κb·b' - |e|/4 - e⁺·|a'+b'|/2 - e⁻·|a'-b'|/2`` with κa = B - A + e/2,
    κb = D - A + e/2 (the a'b' terms cancel) — 4 multiply-adds per sample instead of 12.
    """
    h_b, h_c, h_d, h_a = heights  # pad order: (+a,-b), (+a,+b), (-a,+b), (-a,-b)
    e = cv2.subtract(cv2.add(h_a, h_c), cv2.add(h_b, h_d))
    mean = cv2.addWeighted(cv2.add(h_a, h_b), 0.25, cv2.add(h_c, h_d), 0.25, 0.0)
    ka = cv2.scaleAdd(e, 0.5, cv2.subtract(h_b, h_a))
    kb = cv2.scaleAdd(e, 0.5, cv2.subtract(h_d, h_a))
    e_pos = cv2.max(e, 0.0)
    e_neg = cv2.max(-e, 0.0)
    a_m, b_m = cells_to_footprint(
        g.samples_rc[:, 0].astype(float), g.samples_rc[:, 1].astype(float), g.heading_deg, res
    )
    ap = a_m / p.footprint_length_m
    bp = b_m / p.footprint_width_m
    q = e * np.float32(0.25)
    half_abs_e = np.abs(e) * np.float32(0.5)
    quarter_abs_e = half_abs_e * np.float32(0.5)
    t1 = np.empty_like(tmp)
    t2 = np.empty_like(tmp)
    mt = np.full(tmp.shape, -np.inf, dtype=np.float32)
    for (dr, dc), aj, bj in zip(g.samples_rc, ap, bp, strict=True):
        cv2.scaleAdd(ka, -float(aj), view(dk, int(dr), int(dc)), dst=tmp)
        cv2.scaleAdd(kb, -float(bj), tmp, dst=tmp)
        s_abs, d_abs = abs(aj + bj), abs(aj - bj)
        if abs(aj) <= 0.5 + 1e-9 and abs(bj) <= 0.5 + 1e-9:
            # inside the pad rectangle: envelope = mean + κ·x - |e|/4 - e⁺|s|/2 - e⁻|d|/2
            if s_abs > 0:
                cv2.scaleAdd(e_pos, 0.5 * s_abs, tmp, dst=tmp)
            if d_abs > 0:
                cv2.scaleAdd(e_neg, 0.5 * d_abs, tmp, dst=tmp)
        else:
            # a k×k block centre outside the rectangle: the general min of the four planes
            cv2.scaleAdd(half_abs_e, s_abs, q, dst=t1)
            cv2.scaleAdd(half_abs_e, d_abs, -q, dst=t2)
            cv2.max(t1, t2, dst=t1)
            cv2.subtract(t1, quarter_abs_e, dst=t1)
            cv2.add(tmp, t1, dst=tmp)
        cv2.max(mt, tmp, dst=mt)
    mt -= mean
    mt += quarter_abs_e
    return mt


def rank_sites(
    safe: BoolA,
    heading_deg: F32,
    slope_deg: F32,
    clearance_m: F32,
    resolution_m: float,
    params: TerrainParams,
) -> tuple[TerrainSite, ...]:
    """Up to ``params.max_sites`` safe cells, best first: largest distance to an unsafe cell
    (margin), ties to the lower slope; later sites are at least half a footprint diagonal plus
    their margin away from earlier ones (non-maximum suppression)."""
    if params.max_sites == 0 or not safe.any():
        return ()
    h, w = safe.shape
    dist = cv2.distanceTransform(np.pad(safe.astype(np.uint8), 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    key = dist + 0.5 * (1.0 - np.clip(np.nan_to_num(slope_deg, nan=90.0) / params.max_slope_deg, 0.0, 1.0))
    key = np.where(safe, key, -1.0).astype(np.float32)
    sup_m = math.hypot(params.footprint_length_m, params.footprint_width_m) / 2.0
    out: list[TerrainSite] = []
    for _ in range(params.max_sites):
        i = int(np.argmax(key))
        r, c = divmod(i, w)
        if key[r, c] < 0:
            break
        margin = float(dist[r, c]) * resolution_m
        out.append(
            TerrainSite(
                (c, r), float(heading_deg[r, c]), float(slope_deg[r, c]), float(clearance_m[r, c]), margin
            )
        )
        rad = (sup_m + margin) / resolution_m
        ri = int(math.ceil(rad))
        r0, r1, c0, c1 = max(r - ri, 0), min(r + ri + 1, h), max(c - ri, 0), min(c + ri + 1, w)
        yy, xx = np.ogrid[r0:r1, c0:c1]
        win = key[r0:r1, c0:c1]
        win[(yy - r) ** 2 + (xx - c) ** 2 <= rad * rad] = -1.0
    return tuple(out)


# ---------------------------------------------------------------------------------------------
# DEM -> image grid


def _nan_aware_cubic(dem: F32, warp: object) -> F32:
    nan = ~np.isfinite(dem)
    filled = np.where(nan, np.float32(np.nanmean(dem) if (~nan).any() else 0.0), dem).astype(np.float32)
    out = warp(filled, cv2.INTER_CUBIC)  # type: ignore[operator]
    # NaN (and, for remap, off-DEM) where the cubic support touches nodata or the outside
    spread = cv2.dilate(nan.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(np.float32)
    m = warp(spread, cv2.INTER_LINEAR)  # type: ignore[operator]
    out[m > 0] = np.nan
    return np.asarray(out, dtype=np.float32)


def upsample_dem(dem_m: npt.ArrayLike, out_hw: tuple[int, int]) -> F32:
    """Bicubic resampling of a DEM (H, W) m onto an aligned (h, w) grid covering the same
    extent; cells whose cubic support touches a NaN become NaN."""
    dem = np.asarray(dem_m, dtype=np.float32)
    if dem.ndim != 2 or dem.size == 0:
        raise TerrainInputError(f"dem_m: wanted a non-empty (H, W) array, got shape {dem.shape}")
    oh, ow = int(out_hw[0]), int(out_hw[1])
    if oh < 1 or ow < 1:
        raise TerrainInputError(f"out_hw: wanted a positive size, got {out_hw}")
    return _nan_aware_cubic(dem, lambda a, interp: cv2.resize(a, (ow, oh), interpolation=interp))


def dem_to_image(dem_m: npt.ArrayLike, map_col: npt.ArrayLike, map_row: npt.ArrayLike) -> F32:
    """Bicubic sampling of a DEM at per-pixel DEM coordinates (col, row) of an image grid
    (h, w) (from the camera geometry); NaN outside the DEM or near nodata."""
    dem = np.asarray(dem_m, dtype=np.float32)
    mx = np.asarray(map_col, dtype=np.float32)
    my = np.asarray(map_row, dtype=np.float32)
    if dem.ndim != 2 or dem.size == 0 or mx.shape != my.shape or mx.ndim != 2:
        raise TerrainInputError(
            f"dem_to_image: wanted a (H, W) DEM and equal (h, w) maps, got {dem.shape}, {mx.shape}, {my.shape}"
        )

    def warp(a: F32, interp: int) -> F32:
        val = 0.0 if interp == cv2.INTER_CUBIC else 1.0  # the mask pass marks the outside
        return np.asarray(cv2.remap(a, mx, my, interp, borderMode=cv2.BORDER_CONSTANT, borderValue=val), np.float32)

    return _nan_aware_cubic(dem, warp)


def map_to_image(grid: npt.NDArray[np.generic], map_col: npt.ArrayLike, map_row: npt.ArrayLike,
                 fill: int = 0) -> npt.NDArray[np.generic]:
    """Nearest-neighbour sampling of a per-cell DEM-grid map (safe mask, fail bits) at per-pixel
    DEM coordinates; ``fill`` outside the DEM."""
    a = np.asarray(grid)
    src = a.astype(np.uint8) if a.dtype == np.bool_ else a
    out = cv2.remap(src, np.asarray(map_col, np.float32), np.asarray(map_row, np.float32),
                    cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
    return out.astype(bool) if a.dtype == np.bool_ else out


def plane_check(heights_m: npt.ArrayLike, cell_e_m: float, cell_n_m: float) -> tuple[float, float]:
    """Least-squares plane through a (k, k) height patch (rows north-down, m; cells
    ``cell_e_m`` x ``cell_n_m``): (slope of the plane in degrees, largest |deviation| m)."""
    h = np.asarray(heights_m, dtype=np.float64)
    if h.ndim != 2 or h.shape[0] < 2 or h.shape[1] < 2 or not np.all(np.isfinite(h)):
        raise TerrainInputError(f"plane_check: wanted a finite (k, k>=2) patch, got {h.shape}")
    r, c = np.mgrid[0:h.shape[0], 0:h.shape[1]]
    a = np.column_stack((c.ravel() * cell_e_m, r.ravel() * cell_n_m, np.ones(h.size)))
    coef, *_ = np.linalg.lstsq(a, h.ravel(), rcond=None)
    resid = h.ravel() - a @ coef
    return math.degrees(math.atan(math.hypot(coef[0], coef[1]))), float(np.max(np.abs(resid)))
