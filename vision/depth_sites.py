"""Step 3 of the depth method (:mod:`vision.depth_metrics`): landing candidates clustered by
region growing on position + normal, and the biggest cluster's centroid, normal and
horizontal convex-hull area (the width check's input)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from vision.depth_maps import F64, BoolA, Grid
from vision.depth_params import DepthMetricParams


@dataclass(frozen=True, slots=True)
class DepthSite:
    """The biggest candidate cluster.

    center_px: (col, row) pixel centroid; center_cam_m: mean 3D point, camera frame, m;
    normal_ned: mean unit surface normal in NED (pointing up, z < 0); hull_area_m2: convex-hull
    area of the cluster on the horizontal plane, m²; hull_px: (K, 2) convex hull, px;
    n_points: cluster size on the stride grid.
    """

    center_px: tuple[float, float]
    center_cam_m: tuple[float, float, float]
    normal_ned: tuple[float, float, float]
    hull_area_m2: float
    hull_px: F64
    n_points: int


def cluster_candidates(
    g: Grid, cand: BoolA, p: DepthMetricParams, grid_px_per_m_at_1m: float
) -> tuple[npt.NDArray[np.int32], int]:
    """Region growing on position + normal: labels (h, w) (-1 = not a candidate), count.

    4-neighbours join when their normals differ by <= cluster_angle_deg and their 3D
    distance is <= cluster_dist_m + 2 grid spacings at their range (so far-away ground,
    sampled sparsely, does not fall apart into single pixels)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    h, w = cand.shape
    idx = np.arange(h * w).reshape(h, w)
    cos_max = math.cos(math.radians(p.cluster_angle_deg))
    rows, cols = [], []
    px, py, pz = g.pts
    nx, ny, nz = g.n_cam
    for sa, sb in (
        ((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
        ((slice(0, -1), slice(None)), (slice(1, None), slice(None))),
    ):
        d2 = (px[sa] - px[sb]) ** 2 + (py[sa] - py[sb]) ** 2 + (pz[sa] - pz[sb]) ** 2
        dot = nx[sa] * nx[sb] + ny[sa] * ny[sb] + nz[sa] * nz[sb]
        lim = np.float32(p.cluster_dist_m) + np.float32(2.0 / grid_px_per_m_at_1m) * pz[sa]
        with np.errstate(invalid="ignore"):
            ok = cand[sa] & cand[sb] & (d2 <= lim * lim) & (dot >= cos_max)
        rows.append(idx[sa][ok])
        cols.append(idx[sb][ok])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    graph = coo_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(h * w, h * w))
    n_comp, lab = connected_components(graph, directed=False)
    labels = np.where(cand, lab.reshape(h, w), -1).astype(np.int32)
    return labels, int(n_comp)


def biggest_site(
    g: Grid, labels: npt.NDArray[np.int32], s: int, r_ned: F64, p: DepthMetricParams
) -> DepthSite | None:
    """Centroid, normal and horizontal convex-hull area of the biggest cluster.

    The hull uses the cluster's boundary pixels only (same hull, far fewer points). When the
    centroid falls outside the cluster (a ring around an obstacle), the site moves to the
    cluster pixel farthest from the cluster's border — never onto a non-candidate pixel.
    """
    from scipy.spatial import ConvexHull, QhullError

    lab = labels[labels >= 0]
    if lab.size == 0:
        return None
    best = int(np.argmax(np.bincount(lab)))
    mask = (labels == best).astype(np.uint8)
    n_pts = int(mask.sum())
    inner = np.asarray(cv2.erode(mask, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0))
    border = mask & (inner == 0)
    br, bc = np.nonzero(border)
    px_, py_, pz_ = (c[br, bc].astype(np.float64) for c in g.pts)
    ned = np.stack((px_, py_, pz_), axis=1) @ r_ned.T
    hull_area = 0.0
    if br.size >= 3:
        try:
            hull_area = float(ConvexHull(ned[:, :2]).volume)
        except QhullError:
            hull_area = 0.0
    bpx = np.stack((bc * s, br * s), axis=1).astype(np.float32)
    hull_px = cv2.convexHull(bpx).reshape(-1, 2).astype(np.float64)
    rr, cc = np.nonzero(mask)
    crow, ccol = float(rr.mean()), float(cc.mean())
    ir, ic = int(round(crow)), int(round(ccol))
    if not mask[ir, ic]:
        dist = cv2.distanceTransform(np.pad(mask, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        ir, ic = (int(v) for v in np.unravel_index(int(np.argmax(dist)), dist.shape))
        crow, ccol = float(ir), float(ic)
    sel = mask.astype(bool)
    nrm = np.array([float(c[sel].mean()) for c in g.n_ned])
    nrm /= max(float(np.linalg.norm(nrm)), 1e-12)
    return DepthSite(
        center_px=(ccol * s, crow * s),
        center_cam_m=(float(g.pts[0][ir, ic]), float(g.pts[1][ir, ic]), float(g.pts[2][ir, ic])),
        normal_ned=(float(nrm[0]), float(nrm[1]), float(nrm[2])),
        hull_area_m2=hull_area,
        hull_px=hull_px,
        n_points=n_pts,
    )
