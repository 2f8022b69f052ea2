"""Uncertainty propagation for geolocation: the unscented transform (Julier & Uhlmann 1997;
scaled sigma points, van der Merwe 2004) and 2-D error ellipses.

Why the UT and not a Jacobian: the pixel -> ground map is strongly nonlinear near the horizon
(range grows as 1/sin(depression)), and the UT needs only the forward function — the same
code path that produces the point — so there is no hand-derived Jacobian to drift out of
sync. For 10 inputs it costs 21 evaluations (~0.5 ms on a Pi-class CPU).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]

CHI2_2DOF_95 = 5.991464547107979  # chi2.ppf(0.95, 2)
CHI2_3DOF_95 = 7.814727903251178  # chi2.ppf(0.95, 3)


@dataclass(frozen=True, slots=True)
class Ellipse:
    """Confidence ellipse on the ground: semi-axes (m) and the orientation of the major axis
    in degrees clockwise from north, in [0, 180); ``probability`` it holds the true point."""

    semi_major_m: float
    semi_minor_m: float
    orientation_deg: float
    probability: float = 0.95

    def as_dict(self) -> dict[str, float]:
        return {
            "semi_major_m": self.semi_major_m,
            "semi_minor_m": self.semi_minor_m,
            "orientation_deg": self.orientation_deg,
        }


def ellipse_from_cov(cov_ne_m2: npt.ArrayLike, probability: float = 0.95) -> Ellipse:
    """Ellipse of a 2x2 north/east covariance (m^2) holding ``probability`` (0, 1) of a
    Gaussian: semi-axes ``sqrt(chi2_2(p) * lambda_i)``; chi2_2(p) = -2 ln(1 - p)."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {probability}")
    c = np.asarray(cov_ne_m2, dtype=np.float64).reshape(2, 2)
    if not np.all(np.isfinite(c)):
        raise ValueError(f"covariance must be finite, got {c.tolist()}")
    c = 0.5 * (c + c.T)
    w, v = np.linalg.eigh(c)
    w = np.clip(w, 0.0, None)
    k = -2.0 * math.log(1.0 - probability)
    major = v[:, 1]
    orient = math.degrees(math.atan2(major[1], major[0])) % 180.0
    return Ellipse(math.sqrt(k * w[1]), math.sqrt(k * w[0]), orient, probability)


def mahalanobis2(err: npt.ArrayLike, cov: npt.ArrayLike) -> float:
    """Squared Mahalanobis distance ``e^T C^-1 e``."""
    e = np.asarray(err, dtype=np.float64).reshape(-1)
    c = np.asarray(cov, dtype=np.float64).reshape(e.size, e.size)
    return float(e @ np.linalg.solve(c, e))


def _sqrt_psd(cov: F64) -> F64:
    try:
        chol: F64 = np.asarray(np.linalg.cholesky(cov), dtype=np.float64)
        return chol
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(0.5 * (cov + cov.T))
        if w.min() < -1e-9 * max(1.0, float(w.max())):
            raise ValueError(f"covariance is not positive semi-definite (eigenvalue {w.min():.3g})") from None
        out: F64 = np.asarray(v * np.sqrt(np.clip(w, 0.0, None)), dtype=np.float64)
        return out


def unscented_transform(
    fn: Callable[[F64], F64],
    mean: npt.ArrayLike,
    cov: npt.ArrayLike,
    *,
    alpha: float = 1.0,
    beta: float = 2.0,
    kappa: float = 0.0,
) -> tuple[F64, F64, F64]:
    """Propagate ``N(mean, cov)`` (n,) / (n, n) through ``fn: (n,) -> (m,)``.

    Returns ``(y_mean (m,), y_cov (m, m), cross_cov (n, m))``. Inputs with zero variance get
    no sigma points (cheaper, and exact for them). Scaled sigma points with ``alpha`` in (0, 1],
    ``beta`` >= 0 (2 is optimal for Gaussians), ``kappa`` >= 0.
    ``fn`` may raise; the caller decides what a failed sigma point means.
    """
    x0 = np.asarray(mean, dtype=np.float64).reshape(-1)
    p = np.asarray(cov, dtype=np.float64).reshape(x0.size, x0.size)
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(p))):
        raise ValueError("unscented_transform: mean and covariance must be finite")
    active = np.flatnonzero(np.diag(p) > 0.0)
    y0 = np.asarray(fn(x0), dtype=np.float64).reshape(-1)
    m = y0.size
    n = active.size
    if n == 0:
        return y0, np.zeros((m, m)), np.zeros((x0.size, m))
    lam = alpha * alpha * (n + kappa) - n
    s = _sqrt_psd(p[np.ix_(active, active)] * (n + lam))
    wm0 = lam / (n + lam)
    wc0 = wm0 + (1.0 - alpha * alpha + beta)
    wi = 1.0 / (2.0 * (n + lam))
    dx = np.zeros((2 * n, x0.size))
    for j in range(n):
        dx[j, active] = s[:, j]
        dx[n + j, active] = -s[:, j]
    ys = np.empty((2 * n, m))
    for j in range(2 * n):
        ys[j] = np.asarray(fn(x0 + dx[j]), dtype=np.float64).reshape(-1)
    y_mean = wm0 * y0 + wi * ys.sum(axis=0)
    d0 = y0 - y_mean
    dy = ys - y_mean
    y_cov = wc0 * np.outer(d0, d0) + wi * (dy.T @ dy)
    cross = wi * (dx.T @ dy)
    return y_mean, 0.5 * (y_cov + y_cov.T), cross
