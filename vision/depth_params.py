"""Parameters, verdicts and input errors of the depth landing-site method
(:mod:`vision.depth_metrics`, after Mittal, Mohan, Valada & Burgard 2019)."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from flight.validation import check_range


class DepthInputError(ValueError):
    """A depth/disparity input is unusable (empty, wrong shape, wrong rotation); the message
    names what was wanted and what came back."""


class DepthVerdict(enum.Enum):
    OK = "ok"
    NOT_WIDE_ENOUGH = "not wide enough -> move"
    NO_CANDIDATES = "no candidate pixels"
    NO_DEPTH_EVIDENCE = "no depth evidence"


@dataclass(frozen=True, slots=True)
class DepthMetricParams:
    """Map metric, score and clustering parameters.

    stride_px: metric grid decimation, px, [1, 8]; the window defaults are tuned for a
        160-px-wide grid (4 for 640x480 — :meth:`for_image` picks it from the width).
    smooth_px: box window smoothing the depth (points) and disparity (edges), grid px, odd, [1, 31].
    normal_window_px: window of the least-squares inverse-depth plane giving the normals (on
        the stride grid), odd, [3, 31].
    window_px: window for depth variance and normal PCA (on the stride grid), odd, [3, 63].
    min_window_valid: minimum valid share in a window, else the metrics there are 0, (0, 1].
    canny_low / canny_high: Canny hysteresis thresholds on the edge strength f·|∇d|/d of the
        smoothed disparity (1/z when only depth is given), dimensionless (tan of the depth
        change per pixel footprint), 0 < low < high <= 100.
    flatness_saturation_px: distance to an edge rated fully flat, full-resolution px, [1, 1000].
    depth_std_scale_m: height std at which depth variance scores exp(-1), m, (0, 10].
    curvature_scale: normal-scatter κ scoring exp(-1), dimensionless, (0, 1].
    steepness_scale_deg: normal-to-gravity angle scoring exp(-1), deg, (0, 90].
    rate_appropriate / rate_risky / rate_not: exponential likelihood rates per class, 1/unit
        metric, each in [-50, 50], rate_appropriate > rate_risky > rate_not.
    prior_appropriate / prior_risky / prior_not: class priors, > 0 (normalised internally).
    cost_risky (Kr) / cost_not (Kn): cost ratios of landing on risky / not-appropriate
        ground vs not landing on appropriate ground, Kn > Kr > 1.
    candidate_threshold: landing score threshold, (0, 1) (0.5 = Bayes decision).
    cluster_dist_m: max 3D distance of joined neighbours beyond 2 grid spacings, m, (0, 100].
    cluster_angle_deg: max normal angle of joined neighbours, deg, (0, 90].
    vehicle_area_m2: vehicle footprint area, m², (0, 1000].
    width_factor: required hull area / vehicle area, [1, 100] (2 per the method).
    min_valid_fraction: share of valid depth in the frame below which there is no depth
        evidence, (0, 1].
    """

    stride_px: int = 4
    smooth_px: int = 5
    normal_window_px: int = 11
    window_px: int = 9
    min_window_valid: float = 0.6
    canny_low: float = 3.0
    canny_high: float = 6.0
    flatness_saturation_px: float = 20.0
    depth_std_scale_m: float = 0.1
    curvature_scale: float = 0.03
    steepness_scale_deg: float = 10.0
    rate_appropriate: float = 10.0
    rate_risky: float = 2.0
    rate_not: float = -6.0
    prior_appropriate: float = 1.0
    prior_risky: float = 1.0
    prior_not: float = 1.0
    cost_risky: float = 2.0
    cost_not: float = 10.0
    candidate_threshold: float = 0.5
    cluster_dist_m: float = 0.3
    cluster_angle_deg: float = 10.0
    vehicle_area_m2: float = 1.0
    width_factor: float = 2.0
    min_valid_fraction: float = 0.2

    @classmethod
    def for_image(cls, width_px: int, **overrides: float) -> DepthMetricParams:
        """Defaults scaled to the image width: the windows are tuned for a 160-px-wide metric
        grid (``stride_px`` = width / 160: 4 for 640x480, 2 for 320x240), which keeps their
        footprint a fixed share of the image and SGBM noise on the normals in check."""
        stride = int(min(8, max(1, round(width_px / 160))))
        return cls(**{"stride_px": stride, **overrides})  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        def rng(name: str, lo: float, hi: float, lo_open: bool = False) -> None:
            check_range(f"DepthMetricParams.{name}", getattr(self, name), lo, hi, lo_open)

        rng("stride_px", 1, 8)
        for name, lo, hi in (("smooth_px", 1, 31), ("window_px", 3, 63), ("normal_window_px", 3, 31)):
            rng(name, lo, hi)
            if int(getattr(self, name)) % 2 == 0:
                raise ValueError(f"DepthMetricParams.{name} must be odd, got {getattr(self, name)}")
        rng("min_window_valid", 0.0, 1.0, True)
        rng("canny_low", 0.0, 100.0, True)
        rng("canny_high", 0.0, 100.0, True)
        if self.canny_high <= self.canny_low:
            raise ValueError(
                f"DepthMetricParams.canny_high must be > canny_low ({self.canny_low}), got {self.canny_high}"
            )
        rng("flatness_saturation_px", 1.0, 1000.0)
        rng("depth_std_scale_m", 0.0, 10.0, True)
        rng("curvature_scale", 0.0, 1.0, True)
        rng("steepness_scale_deg", 0.0, 90.0, True)
        for name in ("rate_appropriate", "rate_risky", "rate_not"):
            rng(name, -50.0, 50.0)
        if not self.rate_appropriate > self.rate_risky > self.rate_not:
            raise ValueError(
                "DepthMetricParams rates must satisfy rate_appropriate > rate_risky > rate_not, got "
                f"{self.rate_appropriate}, {self.rate_risky}, {self.rate_not}"
            )
        for name in ("prior_appropriate", "prior_risky", "prior_not"):
            rng(name, 0.0, 1e6, True)
        rng("cost_risky", 1.0, 1e6, True)
        rng("cost_not", 1.0, 1e6, True)
        if self.cost_not <= self.cost_risky:
            raise ValueError(
                f"DepthMetricParams.cost_not (Kn) must be > cost_risky (Kr={self.cost_risky}), "
                f"got {self.cost_not}"
            )
        rng("candidate_threshold", 0.0, 1.0, True)
        if self.candidate_threshold >= 1.0:
            raise ValueError(f"DepthMetricParams.candidate_threshold must be < 1, got {self.candidate_threshold}")
        rng("cluster_dist_m", 0.0, 100.0, True)
        rng("cluster_angle_deg", 0.0, 90.0, True)
        rng("vehicle_area_m2", 0.0, 1000.0, True)
        rng("width_factor", 1.0, 100.0)
        rng("min_valid_fraction", 0.0, 1.0, True)
