"""Result types and typed errors of the site selection (frozen, slotted dataclasses)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class BadFrameError(ValueError):
    """The input is not a usable image array: says what was wanted and what came back."""

    def __init__(self, want: str, got: str) -> None:
        super().__init__(f"bad frame: want {want}, got {got}")
        self.want = want
        self.got = got


@dataclass(frozen=True, slots=True)
class Site:
    """One ranked landing site. Pixel coordinates are full-frame (x right, y down).

    ``heading_deg``: direction of the footprint's long axis, clockwise from image up, [0, 180).
    ``risk``: severity-weighted expected misclassification cost in [0, 1] (0 = sure & safe).
    ``suitability``: final score in [0, 1] (best first); relaxed sites are scaled down.
    ``free_margin_m``: distance from the footprint to the nearest edge pixel (>= buffer).
    """

    center_px: tuple[float, float]
    polygon_px: tuple[tuple[float, float], ...]
    heading_deg: float
    class_name: str
    class_probs: dict[str, float]
    risk: float
    suitability: float
    relaxed: bool
    reasons: tuple[str, ...]
    free_margin_m: float
    area_m2: float
    track_count: int = 0


@dataclass(frozen=True, slots=True)
class TrackState:
    """What :func:`vision.selection.select_sites` needs from the previous frame."""

    gray_analysis: np.ndarray  # (h, w) uint8 analysis-grid grey image of the previous frame
    scale: float  # analysis px per full-frame px of that frame
    sites: tuple[Site, ...]
    frame_index: int = 0


@dataclass(frozen=True, slots=True)
class SelectionResult:
    """Output of :func:`vision.selection.select_sites`.

    ``feasible``: (n_orientations, h, w) bool per-orientation feasibility maps on the analysis
    grid (``scale`` analysis px per frame px); ``headings_deg`` their headings.
    ``rejected``: candidates dropped after acceptance, with the reasons.
    ``extra``: diagnostics, e.g. ``homography_tx_px``/``homography_ty_px`` (previous -> this
    frame translation of the homography used for temporal consistency).
    """

    usable: bool
    reason: str
    sites: tuple[Site, ...]
    timing_ms: dict[str, float]
    relaxed: bool = False
    scale: float = 1.0
    headings_deg: tuple[float, ...] = ()
    feasible: np.ndarray | None = None
    obstacle: np.ndarray | None = None
    n_regions: int = 0
    rejected: tuple[Site, ...] = ()
    canny_thresholds: tuple[float, float] = (0.0, 0.0)
    track: TrackState | None = None
    extra: dict[str, float] = field(default_factory=dict)
