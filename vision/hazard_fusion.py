"""Fusion of monocular landing sites with depth (stereo / depth sensor) and terrain (DEM)
evidence: when depth or a DEM is present, a site must pass it too; every rejection says why.

Works against a small :class:`SiteLike` protocol (``center_px``, ``polygon_px``) so any site
type from the monocular pipeline (``vision.selection``) can be fused.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np
import numpy.typing as npt

from vision.depth_metrics import DepthAssessment
from vision.terrain import Fail, TerrainAssessment, map_to_image

BoolA = npt.NDArray[np.bool_]
U8 = npt.NDArray[np.uint8]


class FusionInputError(ValueError):
    """Evidence maps that do not fit the image grid; says what was wanted and what came back."""


@runtime_checkable
class SiteLike(Protocol):
    """What fusion needs from a monocular site: centre (col, row) px and polygon (N, 2) px."""

    @property
    def center_px(self) -> tuple[float, float]: ...

    @property
    def polygon_px(self) -> Any: ...


@dataclass(frozen=True, slots=True)
class TerrainOnImage:
    """Terrain check resampled onto the image grid (H, W): ``safe`` (a footprint centred here
    is safe), ``known`` (inside the DEM and not nodata), ``fail`` (:class:`Fail` bits)."""

    safe: BoolA
    known: BoolA
    fail: U8

    @classmethod
    def from_assessment(
        cls, terrain: TerrainAssessment, map_col: npt.ArrayLike, map_row: npt.ArrayLike
    ) -> TerrainOnImage:
        """Nearest-cell sampling at per-pixel DEM coordinates (col, row), each (H, W)."""
        fail_img = map_to_image(terrain.fail, map_col, map_row, fill=int(Fail.NODATA))
        safe_img = map_to_image(terrain.safe, map_col, map_row, fill=0)
        known = (np.asarray(fail_img) & np.uint8(Fail.NODATA)) == 0
        return cls(np.asarray(safe_img, dtype=bool) & known, known, np.asarray(fail_img, dtype=np.uint8))


@dataclass(frozen=True, slots=True)
class FusionParams:
    """min_depth_valid_fraction: share of site pixels with valid depth metrics, [0, 1].
    min_score_fraction: share of site pixels with landing score > ``score_threshold``, [0, 1].
    score_threshold: landing-score threshold, (0, 1).
    min_terrain_safe_fraction: share of site pixels on terrain-safe cells, [0, 1].
    min_terrain_known_fraction: share of site pixels covered by the DEM, [0, 1].
    metric_floor: site-mean metric values below this are named in the reasons, [0, 1].
    """

    min_depth_valid_fraction: float = 0.8
    min_score_fraction: float = 0.8
    score_threshold: float = 0.5
    min_terrain_safe_fraction: float = 0.8
    min_terrain_known_fraction: float = 0.9
    metric_floor: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "min_depth_valid_fraction",
            "min_score_fraction",
            "min_terrain_safe_fraction",
            "min_terrain_known_fraction",
            "metric_floor",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"FusionParams.{name} must be in [0, 1], got {v!r}")
        v = self.score_threshold
        if not (isinstance(v, (int, float)) and 0.0 < v < 1.0):
            raise ValueError(f"FusionParams.score_threshold must be in (0, 1), got {v!r}")


@dataclass(frozen=True, slots=True)
class FusedSite:
    """A monocular site with the depth/terrain verdict.

    accepted: passes every evidence present; reasons: why not (empty when accepted, or
    notes such as "monocular only"); depth_*: site statistics (None without depth);
    terrain_safe_fraction: share of the site on terrain-safe cells (None without a DEM).
    """

    site: Any
    accepted: bool
    reasons: tuple[str, ...]
    depth_valid_fraction: float | None
    depth_score_fraction: float | None
    depth_score_mean: float | None
    terrain_safe_fraction: float | None


def _site_mask(site: SiteLike, hw: tuple[int, int]) -> tuple[BoolA, tuple[int, int] | None]:
    h, w = hw
    poly = np.asarray(site.polygon_px, dtype=np.float64).reshape(-1, 2)
    mask = np.zeros((h, w), dtype=np.uint8)
    if poly.shape[0] >= 3 and np.all(np.isfinite(poly)):
        cv2.fillPoly(mask, [np.rint(poly).astype(np.int32)], 1)
    c = site.center_px
    centre = None
    if all(math.isfinite(float(v)) for v in c):
        col, row = int(round(float(c[0]))), int(round(float(c[1])))
        if 0 <= row < h and 0 <= col < w:
            centre = (row, col)
            mask[row, col] = 1
    return mask.astype(bool), centre


def _fail_names(bits: int) -> str:
    names = [f.name.lower() for f in (Fail.NODATA, Fail.SLOPE, Fail.CLEARANCE, Fail.OBSTACLE)
             if bits & int(f) and f.name is not None]
    return ", ".join(names) if names else "unsafe"


def fuse_sites(
    sites: Sequence[SiteLike],
    image_hw: tuple[int, int],
    depth: DepthAssessment | None = None,
    terrain: TerrainOnImage | None = None,
    params: FusionParams | None = None,
) -> tuple[FusedSite, ...]:
    """Check every monocular site against the depth and terrain evidence present.

    A depth assessment without evidence (``evidence=False``) rejects every site: missing
    data never accepts a site. Order is kept (the monocular ranking).
    """
    p = params or FusionParams()
    h, w = int(image_hw[0]), int(image_hw[1])
    if depth is not None and depth.score.shape != (h, w):
        raise FusionInputError(f"depth maps are {depth.score.shape}, wanted the image size {(h, w)}")
    if terrain is not None and terrain.safe.shape != (h, w):
        raise FusionInputError(f"terrain maps are {terrain.safe.shape}, wanted the image size {(h, w)}")
    out = []
    for site in sites:
        mask, centre = _site_mask(site, (h, w))
        reasons: list[str] = []
        n = int(mask.sum())
        d_valid = d_frac = d_mean = t_frac = None
        if centre is None or n == 0:
            reasons.append("site centre outside the image")
        if depth is None and terrain is None:
            out.append(FusedSite(site, not reasons, tuple(reasons) or ("monocular only",),
                                 None, None, None, None))
            continue
        if depth is not None:
            if not depth.evidence:
                reasons.append(f"depth: {depth.reason}")
            elif n:
                valid = depth.metrics.valid[mask]
                d_valid = float(valid.mean())
                sc = depth.score[mask]
                d_frac = float((sc > p.score_threshold).mean())
                d_mean = float(sc.mean())
                if d_valid < p.min_depth_valid_fraction:
                    reasons.append(
                        f"depth: valid depth on {100 * d_valid:.0f}% < "
                        f"{100 * p.min_depth_valid_fraction:.0f}% of the site (no depth evidence)"
                    )
                if d_frac < p.min_score_fraction:
                    reasons.append(
                        f"depth: landing score > {p.score_threshold} on {100 * d_frac:.0f}% < "
                        f"{100 * p.min_score_fraction:.0f}% of the site"
                    )
                if centre is not None and not depth.score[centre] > p.score_threshold:
                    reasons.append(f"depth: centre landing score {float(depth.score[centre]):.2f}")
                m = depth.metrics
                low = []
                for name, arr in (("flatness", m.flatness), ("depth variance", m.depth_variance),
                                  ("inclination", m.inclination), ("steepness", m.steepness)):
                    v = float(arr[mask & m.valid].mean()) if (mask & m.valid).any() else 0.0
                    if v < p.metric_floor:
                        low.append(f"{name} {v:.2f}")
                if low and reasons:
                    reasons.append("depth: low " + ", ".join(low))
        if terrain is not None and n:
            known = terrain.known[mask]
            k_frac = float(known.mean())
            t_frac = float(terrain.safe[mask].mean())
            if k_frac < p.min_terrain_known_fraction:
                reasons.append(
                    f"terrain: DEM covers {100 * k_frac:.0f}% < {100 * p.min_terrain_known_fraction:.0f}% "
                    "of the site (no terrain evidence)"
                )
            if t_frac < p.min_terrain_safe_fraction:
                bits = int(np.bitwise_or.reduce(terrain.fail[mask & ~terrain.safe])) if (mask & ~terrain.safe).any() else 0
                reasons.append(
                    f"terrain: safe on {100 * t_frac:.0f}% < {100 * p.min_terrain_safe_fraction:.0f}% "
                    f"of the site ({_fail_names(bits)})"
                )
            if centre is not None and not terrain.safe[centre]:
                reasons.append(f"terrain: centre unsafe ({_fail_names(int(terrain.fail[centre]))})")
        out.append(FusedSite(site, not reasons, tuple(reasons), d_valid, d_frac, d_mean, t_frac))
    return tuple(out)


def platform_drop_m(heights_m: npt.ArrayLike, step_m: float = 0.5, ring_cells: int = 4
                    ) -> float:
    """How far the smooth surface under the centre of a height window stands above the
    ground around it (m): the cells joined to the centre cell without a step of more than
    ``step_m`` between 4-neighbours form its patch; if the patch reaches the window's edge it
    is the continuous ground (0.0); else the drop from its median height to the lower quartile
    of the ``ring_cells`` wide ring around it (a roof: its height; a field enclosed by hedges:
    ~0, the ring is higher). The plane fit (:func:`vision.terrain.plane_check`) cannot see a
    flat roof from inside it; this can, for roofs smaller than the window. (k, k) heights, m;
    a window with NaN returns 0.0 (nothing known)."""
    from scipy import ndimage

    h = np.asarray(heights_m, dtype=np.float64)
    if h.ndim != 2 or min(h.shape) < 3 or not np.all(np.isfinite(h)):
        return 0.0
    edge = np.zeros(h.shape, bool)
    dy, dx = np.abs(np.diff(h, axis=0)) > step_m, np.abs(np.diff(h, axis=1)) > step_m
    edge[:-1] |= dy
    edge[1:] |= dy
    edge[:, :-1] |= dx
    edge[:, 1:] |= dx
    lab, _ = ndimage.label(~edge)
    c = int(lab[h.shape[0] // 2, h.shape[1] // 2])
    if c == 0:
        return 0.0  # the centre is on a step itself: the roughness check's case
    patch = lab == c
    if patch[0].any() or patch[-1].any() or patch[:, 0].any() or patch[:, -1].any():
        return 0.0
    ring = ndimage.binary_dilation(patch, iterations=ring_cells) & ~patch
    if not ring.any():
        return 0.0
    return max(0.0, float(np.median(h[patch]) - np.percentile(h[ring], 25)))
