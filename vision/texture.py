"""Dense texture / context features on a metric cell grid and a small MLP surface model.

Per cell (side ``cell_m``; the frame is area-resampled so a cell is :data:`CELL_PX` px) the
features are statistics at three scales, the cell and its 3x3- and 7x7-cell context (a car
park, a roof or a river is judged with what surrounds the cell): grey and opponent-colour
means, grey std, excess green, chroma, mean gradient magnitude, structure-tensor coherence
(straight lines: roof edges, painted bays, rows of cars; soil and lawn are isotropic), Canny
edge density, Laplacian energy (fine texture), dark fraction (cast shadows), local binary
pattern uniformity (LBP-style: the fraction of pixels brighter than the 3x3 mean); colour
ratios r/(r+g+b), b/(r+g+b) (brightness-free), opponent-colour std (paint on asphalt,
mottled soil), bright fraction (painted marks, cars), gradient-magnitude variation and the
coefficient of variation of grey (smooth paving vs textured ground); then cell and 7x7
context grey, colour, contrast and Laplacian relative to the frame's median cell (a camera
or light that shifts every cell does not shift these), and L relative to the frame median.
Block means per cell, box filters of them for the contexts; one pass per frame (a few ms at
1280x720 on one core).

The model (:class:`CellModel`) is a one-hidden-layer perceptron trained with scikit-learn
(:mod:`vision.train_cells`) and run here in numpy (no scikit-learn import at run time: a
few matrix products for every cell of a frame).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from importlib import resources

import cv2
import numpy as np

from vision.cell_trees import TreeEnsemble
from vision.params import CLASS_NAMES
from vision.sectioning import median_u16, sorted_value_u16

CELL_PX = 4  # [px] side of one cell on the resampled grid
SCALES = (1, 3, 7)  # [cells] context windows of the features
_PER_SCALE = 19  # features per scale
N_FEATURES = _PER_SCALE * len(SCALES) + 2
CELL_MODEL = "cell_mlp.npz"
MODEL_COLUMNS = tuple(range(N_FEATURES))
"""The shipped model's inputs: every feature (colour included: without it the simulator's
lawns read as calm water)."""


def _box(img: np.ndarray, side: int) -> np.ndarray:
    return cv2.boxFilter(img, cv2.CV_32F, (side, side), normalize=True,
                         borderType=cv2.BORDER_REFLECT)


def cell_grid_image(frame_bgr: np.ndarray, gsd_m: float, cell_m: float) -> tuple[np.ndarray,
                                                                                   float]:
    """The frame area-resampled so one ``cell_m`` cell is :data:`CELL_PX` px; returns the
    image and the scale (small px per frame px)."""
    h, w = frame_bgr.shape[:2]
    f = cell_m / (CELL_PX * gsd_m)  # frame px per small px
    fi = int(round(f))
    if fi >= 2 and abs(f - fi) < 0.15 * fi:  # integer factor: the fast area path
        nw, nh = w // fi, h // fi
        img = frame_bgr[: nh * fi, : nw * fi]
        return cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA), 1.0 / fi
    nw, nh = max(CELL_PX, int(round(w / f))), max(CELL_PX, int(round(h / f)))
    interp = cv2.INTER_AREA if f > 1 else cv2.INTER_LINEAR
    return cv2.resize(frame_bgr, (nw, nh), interpolation=interp), nw / w


def dense_features(small_bgr: np.ndarray) -> np.ndarray:
    """(gh, gw, N_FEATURES) float32 features of every :data:`CELL_PX` cell of ``small_bgr``
    (the output of :func:`cell_grid_image`); cell (i, j) covers rows i*CELL_PX ... Cell
    statistics are block means; the contexts are box filters of the block means."""
    c = CELL_PX
    h, w = small_bgr.shape[:2]
    gh, gw = h // c, w // c
    img = np.ascontiguousarray(small_bgr[: gh * c, : gw * c])
    b, g, r = (img[:, :, i].astype(np.float32) for i in range(3))
    g8 = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    gray = g8.astype(np.float32)
    sub = g8[::2, ::2]
    med = median_u16(sub)  # = np.median / np.percentile, from a histogram
    lo, hi = (sorted_value_u16(sub, f * (sub.size - 1)) for f in (0.2, 0.8))
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    planes = np.empty((gh * c, gw * c, 20), np.float32)
    a = planes[:, :, 1]
    np.multiply(r - g, 0.5, out=a)  # opponent colour (red-green, yellow-blue): Lab stand-ins
    bb = planes[:, :, 2]
    np.subtract(0.25 * (r + g), 0.5 * b, out=bb)
    planes[:, :, 0] = gray
    planes[:, :, 3] = gray * gray
    planes[:, :, 4] = 2 * g - r - b  # excess green
    planes[:, :, 5] = np.sqrt(a * a + bb * bb)  # chroma
    mag = planes[:, :, 6]
    np.sqrt(gx * gx + gy * gy, out=mag)
    planes[:, :, 7] = gx * gx
    planes[:, :, 8] = gy * gy
    planes[:, :, 9] = gx * gy
    planes[:, :, 10] = cv2.Canny(g8, 40, 100) * np.float32(1 / 255)
    planes[:, :, 11] = np.abs(cv2.Laplacian(gray, cv2.CV_32F, ksize=1))
    planes[:, :, 12] = gray < min(lo, 0.6 * med)  # dark: cast shadows
    planes[:, :, 13] = gray > cv2.blur(gray, (3, 3)) + 2.0  # LBP-style uniformity
    tot = r + g + b + 1.0
    planes[:, :, 14] = r / tot
    planes[:, :, 15] = b / tot
    planes[:, :, 16] = a * a
    planes[:, :, 17] = bb * bb
    planes[:, :, 18] = gray > max(hi, 1.4 * med)  # bright: paint, cars
    planes[:, :, 19] = mag * mag
    m1 = cv2.resize(planes, (gw, gh), interpolation=cv2.INTER_AREA).reshape(gh, gw, -1)
    out: list[np.ndarray] = []
    for sc in SCALES:
        m = m1 if sc == 1 else cv2.blur(m1, (sc, sc), borderType=cv2.BORDER_REFLECT
                                         ).reshape(gh, gw, -1)
        ll, aa, b_, l2, eg, ch, mg, jxx, jyy, jxy, ed, lp, dk, lb, rr, bl, a2, b2, br, m2 = (
            m[:, :, i] for i in range(20))
        std = np.sqrt(np.maximum(l2 - ll * ll, 0.0))
        coh = np.sqrt((jxx - jyy) ** 2 + 4 * jxy * jxy) / (jxx + jyy + 1e-3)
        out.extend([ll / 255, aa / 64, b_ / 64, std / 64, eg / 128, ch / 64,
                    np.log1p(mg) / 6, coh, ed, np.log1p(lp) / 5, dk, lb,
                    rr * 3, bl * 3, np.sqrt(np.maximum(a2 - aa * aa, 0.0)) / 16,
                    np.sqrt(np.maximum(b2 - b_ * b_, 0.0)) / 16, br,
                    np.sqrt(np.maximum(m2 - mg * mg, 0.0)) / (mg + 1.0), std / (ll + 8.0)])
    out.append(out[0] - med / 255.0)  # L relative to the frame
    out.append(np.full((gh, gw), med / 255.0, np.float32))
    return np.stack(out, axis=2).astype(np.float32)


@dataclass(frozen=True, slots=True)
class CellModel:
    """One-hidden-layer MLP on the feature ``columns`` (K,): ``mean``/``scale`` (K,), ``w1``
    (K, H), ``b1`` (H,), ``w2`` (H, C), ``b2`` (C,); ReLU, softmax over
    :data:`vision.params.CLASS_NAMES`. ``quantiles`` (Q, K) with ``quantile_z`` (Q,): when
    set, each input is mapped through its training quantiles to a standard normal score
    (a rank-Gauss transform, piecewise linear) instead of the z-score: the inputs' outliers
    and skew (edge densities, dark fractions) do not dominate the first layer."""

    mean: np.ndarray
    scale: np.ndarray
    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    columns: np.ndarray
    quantiles: np.ndarray | None = None
    quantile_z: np.ndarray | None = None
    _qt: np.ndarray | None = field(default=None, repr=False, compare=False)  # (K, Q)
    # contiguous float64 quantiles per input and their z (set in __post_init__: np.interp
    # works in float64, so converting once here instead of per call gives the same values)
    _qz: np.ndarray | None = field(default=None, repr=False, compare=False)  # (Q,)

    def __post_init__(self) -> None:
        if self.quantiles is not None and self.quantile_z is not None:
            object.__setattr__(self, "_qt", np.ascontiguousarray(
                np.asarray(self.quantiles, np.float32).T, np.float64))
            object.__setattr__(self, "_qz", np.asarray(self.quantile_z, np.float64))

    def inputs(self, x: np.ndarray) -> np.ndarray:
        """(N, N_FEATURES) features -> (N, K) normalised model inputs."""
        xc = x[:, self.columns]
        if self._qt is None or self._qz is None:
            return (xc - self.mean) / self.scale
        xt = np.ascontiguousarray(xc.T, np.float64)
        z = np.empty(xt.shape, np.float32)
        for j in range(len(xt)):  # piecewise-linear through the training quantiles
            z[j] = np.interp(xt[j], self._qt[j], self._qz)
        return z.T

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """(..., N_FEATURES) features -> (..., C) posteriors."""
        shp = x.shape[:-1]
        z = self.inputs(x.reshape(-1, x.shape[-1]))
        hid = np.maximum(z @ self.w1 + self.b1, 0.0)
        lg = hid @ self.w2 + self.b2
        lg -= lg.max(axis=1, keepdims=True)
        e = np.exp(lg)
        return (e / e.sum(axis=1, keepdims=True)).reshape(*shp, -1)

    def save_bytes(self) -> bytes:
        buf = io.BytesIO()
        arrays: dict[str, np.ndarray] = {
            "mean": self.mean, "scale": self.scale, "w1": self.w1, "b1": self.b1,
            "w2": self.w2, "b2": self.b2, "columns": self.columns,
            "class_names": np.array(CLASS_NAMES)}
        if self.quantiles is not None and self.quantile_z is not None:
            arrays.update(quantiles=self.quantiles, quantile_z=self.quantile_z)
        np.savez_compressed(buf, allow_pickle=False, **arrays)
        return buf.getvalue()

    @staticmethod
    def from_bytes(data: bytes) -> CellModel:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            names = tuple(str(s) for s in z["class_names"])
            if names != CLASS_NAMES:
                raise ValueError(f"cell model classes: want {CLASS_NAMES}, got {names}")
            cols = z["columns"].astype(np.int64) if "columns" in z else \
                np.arange(N_FEATURES)
            if len(z["mean"]) != len(cols) or int(cols.max()) >= N_FEATURES:
                raise ValueError(f"cell model inputs: want columns of the {N_FEATURES} "
                                 f"features, got {len(cols)} up to {int(cols.max())}")
            a = {k: z[k].astype(np.float32) for k in ("mean", "scale", "w1", "b1", "w2", "b2")}
            q = z["quantiles"].astype(np.float32) if "quantiles" in z else None
            qz = z["quantile_z"].astype(np.float32) if "quantile_z" in z else None
            return CellModel(a["mean"], a["scale"], a["w1"], a["b1"], a["w2"], a["b2"], cols,
                             q, qz)


SurfaceModel = CellModel | TreeEnsemble
"""A cell surface model: the MLP or boosted trees (both ``predict_proba`` on the dense
features)."""


def surface_model_from_bytes(data: bytes) -> SurfaceModel:
    """A saved cell model: boosted trees when the file holds a node table, else the MLP."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        if "tree_feature" not in z:
            return CellModel.from_bytes(data)
        names = tuple(str(s) for s in z["class_names"])
        if names != CLASS_NAMES:
            raise ValueError(f"cell model classes: want {CLASS_NAMES}, got {names}")
        model = TreeEnsemble.from_arrays(dict(z))
    if int(model.columns.max()) >= N_FEATURES or model.n_classes != len(CLASS_NAMES):
        raise ValueError(f"cell model inputs/classes: want columns of the {N_FEATURES} features "
                         f"and {len(CLASS_NAMES)} classes, got up to {int(model.columns.max())} "
                         f"and {model.n_classes}")
    return model


def save_surface_model(model: SurfaceModel) -> bytes:
    if isinstance(model, TreeEnsemble):
        return model.save_bytes(class_names=np.array(CLASS_NAMES))
    return model.save_bytes()


def load_cell_model() -> SurfaceModel | None:
    """The shipped cell model (None when the package has none)."""
    try:
        data = resources.files("vision.models").joinpath(CELL_MODEL).read_bytes()
    except (FileNotFoundError, OSError):
        return None
    return surface_model_from_bytes(data)


def cell_posteriors(frame_bgr: np.ndarray, gsd_m: float, cell_m: float, model: SurfaceModel
                    ) -> tuple[np.ndarray, np.ndarray, float]:
    """(gh, gw, C) class posteriors per cell, (gh, gw, F) features and the scale (cells per
    frame px: cell (i, j) covers frame px [j/s, (j+1)/s) x [i/s, (i+1)/s))."""
    small, s = cell_grid_image(frame_bgr, gsd_m, cell_m)
    f = dense_features(small)
    return model.predict_proba(f), f, s / CELL_PX
