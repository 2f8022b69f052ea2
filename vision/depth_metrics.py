"""Depth map metrics, Bayesian landing score, clustering and the width check.

After the stereo landing-site detection method (map metrics + Bayesian three-class score,
e.g. Mittal, Mohan, Valada & Burgard, "Vision-based autonomous UAV navigation and landing
for urban search and rescue", 2019):

1. Per-pixel map metrics in [0, 1] (1 = good):

   * flatness — Canny on the disparity (edge strength ``f·|∇d|/d``, scale-free so the
     same threshold works at any range), distance to the nearest depth edge, min–max
     normalised over the fixed range ``[0, flatness_saturation_px]``;
   * depth variance — windowed std of the depth *along gravity* (height; a tilted camera
     then does not see level ground as varying) -> ``exp(-(std/depth_std_scale_m)²)``;
   * inclination — local PCA of the surface normals: ``κ = 1 - λ_max / trace`` of the
     windowed normal scatter matrix (the principal-curvature spread against the dominant
     eigenvalue) -> ``exp(-(κ/curvature_scale)²)``;
   * steepness — angle θ between the surface normal and gravity, using the camera-to-NED
     rotation from the vehicle attitude -> ``exp(-(θ/steepness_scale_deg)²)``.

   Surface normals come from windowed least-squares planes of the inverse depth (exact on
   planes: ρ = 1/z is linear in normalised image coordinates), which keeps SGBM's sub-pixel
   noise off the normals. The fixed normalisation ranges (instead of per-frame min–max) keep scores comparable
   between frames: a per-frame min–max would rate the least-bad pixel of an all-rough frame
   as perfect.
2. Naive-Bayes classification into appropriate / risky / not appropriate with truncated
   exponential likelihoods ``p(m | c) ∝ exp(rate_c · m)`` on [0, 1] for each metric, then the
   Bayes decision with costs ``Kn > Kr > 1``: the landing score
   ``S = P(A) / (P(A) + Kr·P(R) + Kn·P(N))`` and ``S > 0.5`` <=> landing has lower expected
   cost than not landing.
3. Candidates (S > 0.5) clustered by region growing on position + normal (4-neighbours join
   when their 3D distance and normal angle are small; connected components); the biggest
   cluster's centroid is the site; its convex-hull area on the horizontal plane must be
   ``>= width_factor × vehicle_area_m2`` or the verdict is "not wide enough -> move".

Metrics are computed on a ``stride_px`` grid and the maps returned at full resolution.

Parts: :mod:`vision.depth_params` (parameters, verdicts, input errors), :mod:`vision.depth_maps`
(step 1), :mod:`vision.depth_sites` (step 3); here the score (step 2) and :func:`assess_depth`.
The public names of the parts are re-exported here.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from flight.camera import CameraIntrinsics
from vision.depth_maps import (
    F32,
    BoolA,
    MapMetrics,
    checked_inputs,
    compute_metrics,
    full_metrics,
    grid_metrics,
    max_eigenvalue_sym3,
    upsample,
)
from vision.depth_params import DepthInputError, DepthMetricParams, DepthVerdict
from vision.depth_sites import DepthSite, biggest_site, cluster_candidates

log = logging.getLogger(__name__)

__all__ = [
    "DepthAssessment", "DepthInputError", "DepthMetricParams", "DepthSite", "DepthVerdict",
    "MapMetrics", "assess_depth", "bayes_score", "compute_metrics", "landing_score",
    "max_eigenvalue_sym3",
]


@dataclass(frozen=True, slots=True)
class DepthAssessment:
    """Result of :func:`assess_depth`, stamped with the frame time ``t_s``.

    evidence: False when the frame holds too little valid depth (then every map is zero and
    there is no site); score, p_appropriate/p_risky/p_not: (H, W) float32; candidates: (H, W)
    bool (score > threshold and valid); site: the biggest cluster or None; verdict/reason:
    what to do and why.
    """

    t_s: float
    evidence: bool
    valid_fraction: float
    metrics: MapMetrics
    score: F32
    p_appropriate: F32
    p_risky: F32
    p_not: F32
    candidates: BoolA
    site: DepthSite | None
    verdict: DepthVerdict
    reason: str


# ---------------------------------------------------------------------------------------------
# the Bayesian landing score and the whole method


def _log_norm(rate: float) -> float:
    """log of the normaliser of exp(rate·m) on [0, 1]: log(rate / (e^rate - 1))."""
    if abs(rate) < 1e-9:
        return 0.0
    return math.log(rate / math.expm1(rate))


def bayes_score(
    metrics: tuple[npt.NDArray[np.floating], ...], params: DepthMetricParams
) -> tuple[F32, F32, F32, F32]:
    """Landing score and class posteriors from metric maps in [0, 1].

    Returns (score, P(A), P(R), P(N)), each shaped like the metrics, float32. Naive Bayes with
    truncated exponential likelihoods per metric; ``score = P(A)/(P(A)+Kr·P(R)+Kn·P(N))``.
    """
    p = params
    total = np.zeros_like(np.asarray(metrics[0], dtype=np.float32))
    for m in metrics:
        total += np.clip(np.asarray(m, dtype=np.float32), 0.0, 1.0)
    nm = len(metrics)
    logs = []
    for rate, prior in (
        (p.rate_appropriate, p.prior_appropriate),
        (p.rate_risky, p.prior_risky),
        (p.rate_not, p.prior_not),
    ):
        logs.append(np.float32(nm * _log_norm(rate) + math.log(prior)) + np.float32(rate) * total)
    mx = np.maximum(np.maximum(logs[0], logs[1]), logs[2])
    ea, er, en = (np.exp(x - mx) for x in logs)
    z = ea + er + en
    pa, pr, pn = ea / z, er / z, en / z
    score = ea / (ea + np.float32(p.cost_risky) * er + np.float32(p.cost_not) * en)
    return (
        score.astype(np.float32),
        pa.astype(np.float32),
        pr.astype(np.float32),
        pn.astype(np.float32),
    )


def landing_score(
    depth_m: npt.ArrayLike,
    cam: CameraIntrinsics,
    r_ned_from_cam: npt.ArrayLike,
    params: DepthMetricParams | None = None,
    disparity_px: npt.ArrayLike | None = None,
) -> tuple[MapMetrics, F32]:
    """Map metrics and the landing score (H, W) float32 (0 where invalid), without the
    clustering — the per-frame cost of :func:`assess_depth` before the site search."""
    p = params or DepthMetricParams()
    z, r, d = checked_inputs(depth_m, cam, r_ned_from_cam, disparity_px)
    g = grid_metrics(z, cam, r, p, d)
    score = bayes_score(g.metrics, p)[0]
    score = np.where(g.valid, score, np.float32(0)).astype(np.float32)
    h, w = z.shape
    return full_metrics(g, p, (h, w)), upsample(score, int(p.stride_px), h, w)  # type: ignore[return-value]


def assess_depth(
    depth_m: npt.ArrayLike,
    cam: CameraIntrinsics,
    r_ned_from_cam: npt.ArrayLike,
    params: DepthMetricParams | None = None,
    disparity_px: npt.ArrayLike | None = None,
    t_s: float = 0.0,
) -> DepthAssessment:
    """Metrics, Bayesian landing score, clustering and the width check for one depth frame.

    Returns a :class:`DepthAssessment`; with too little valid depth (``min_valid_fraction``)
    the result says ``evidence=False`` / ``NO_DEPTH_EVIDENCE`` and carries no site — never a
    site on missing data.
    """
    p = params or DepthMetricParams()
    z, r, d = checked_inputs(depth_m, cam, r_ned_from_cam, disparity_px)
    h, w = z.shape
    valid_frac = float(np.mean(np.isfinite(z) & (z > 0)))
    if valid_frac < p.min_valid_fraction:
        return _no_evidence(t_s, valid_frac, (h, w), f"valid depth {100 * valid_frac:.1f}% < "
                            f"{100 * p.min_valid_fraction:.1f}% of the frame")
    g = grid_metrics(z, cam, r, p, d)
    if not g.valid.any():
        return _no_evidence(t_s, valid_frac, (h, w), "no pixel with a fully valid metric window")
    score, pa, pr, pn = bayes_score(g.metrics, p)
    score = np.where(g.valid, score, 0).astype(np.float32)
    cand = g.valid & (score > np.float32(p.candidate_threshold))
    s = int(p.stride_px)
    site = None
    if cand.any():
        labels, _ = cluster_candidates(g, cand, p, cam.fx_px / p.stride_px)
        site = biggest_site(g, labels, s, r, p)
    up = lambda a: upsample(a, s, h, w)  # noqa: E731
    metrics = full_metrics(g, p, (h, w))
    need = p.width_factor * p.vehicle_area_m2
    if site is None:
        verdict, reason = DepthVerdict.NO_CANDIDATES, f"no pixel with landing score > {p.candidate_threshold}"
    elif site.hull_area_m2 < need:
        verdict = DepthVerdict.NOT_WIDE_ENOUGH
        reason = f"biggest cluster hull {site.hull_area_m2:.2f} m² < {need:.2f} m² -> move"
    else:
        verdict, reason = DepthVerdict.OK, f"hull {site.hull_area_m2:.2f} m² >= {need:.2f} m²"
    return DepthAssessment(
        t_s=t_s,
        evidence=True,
        valid_fraction=valid_frac,
        metrics=metrics,
        score=up(score),  # type: ignore[arg-type]
        p_appropriate=up(np.where(g.valid, pa, 0).astype(np.float32)),  # type: ignore[arg-type]
        p_risky=up(np.where(g.valid, pr, 0).astype(np.float32)),  # type: ignore[arg-type]
        p_not=up(np.where(g.valid, pn, 1).astype(np.float32)),  # type: ignore[arg-type]
        candidates=up(cand),  # type: ignore[arg-type]
        site=site,
        verdict=verdict,
        reason=reason,
    )


def _no_evidence(t_s: float, frac: float, shape: tuple[int, int], why: str) -> DepthAssessment:
    zf = np.zeros(shape, dtype=np.float32)
    zb = np.zeros(shape, dtype=bool)
    log.info("depth: no depth evidence (%s)", why)
    return DepthAssessment(
        t_s=t_s,
        evidence=False,
        valid_fraction=frac,
        metrics=MapMetrics(zf, zf, zf, zf, zb),
        score=zf,
        p_appropriate=zf,
        p_risky=zf,
        p_not=np.ones(shape, dtype=np.float32),
        candidates=zb,
        site=None,
        verdict=DepthVerdict.NO_DEPTH_EVIDENCE,
        reason=f"no depth evidence: {why}",
    )
