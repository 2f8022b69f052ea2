"""Dense texture / context features on a metric cell grid and a small MLP surface model.

Per cell (side ``cell_m``; the frame is area-resampled so a cell is :data:`CELL_PX` px) the
features are statistics at the cell and at a 3x3-cell context: grey and opponent-colour
means and grey std, excess green, HSV saturation, mean gradient magnitude, structure-tensor coherence
(straight lines: roof edges, painted bays, rows of cars; soil and lawn are isotropic), Canny
edge density, Laplacian energy (fine texture), dark fraction (cast shadows), local binary
pattern uniformity (LBP-style: the fraction of pixels brighter than the 3x3 mean), and L
relative to the frame median. Block means per cell, a 3x3 box of them for the context; one
pass per frame (a few ms at 1280x720 on one core).

The model (:class:`CellModel`) is a one-hidden-layer perceptron trained with scikit-learn
(:mod:`vision.train_cells`) and run here in numpy (no scikit-learn import at run time: a
few matrix products for every cell of a frame).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from importlib import resources

import cv2
import numpy as np

from vision.params import CLASS_NAMES

CELL_PX = 4  # [px] side of one cell on the resampled grid
N_FEATURES = 26
CELL_MODEL = "cell_mlp.npz"
COLOUR_COLUMNS = (1, 2, 5, 13, 14, 17)  # opponent colour and chroma at both scales
MODEL_COLUMNS = tuple(range(N_FEATURES))
"""The shipped model's inputs: every feature. Leaving colour out generalised slightly better
across training domains (leave-one-domain-out: 28.6 % vs 24.6 % mean accuracy on the left-out
domain) but took the simulator's lawns for calm water (same texture, colour tells them
apart), so colour stays in."""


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
    statistics are block means; the 3x3-cell context is a box filter of the block means."""
    c = CELL_PX
    h, w = small_bgr.shape[:2]
    gh, gw = h // c, w // c
    img = np.ascontiguousarray(small_bgr[: gh * c, : gw * c])
    b, g, r = (img[:, :, i].astype(np.float32) for i in range(3))
    g8 = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    gray = g8.astype(np.float32)
    a = 0.5 * (r - g)  # opponent colour (red-green, yellow-blue): cheap stand-ins for Lab
    bb = 0.25 * (r + g) - 0.5 * b
    exg = 2 * g - r - b
    chroma = np.sqrt(a * a + bb * bb)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.sqrt(gx * gx + gy * gy)
    lap = np.abs(cv2.Laplacian(gray, cv2.CV_32F, ksize=1))
    sub = g8[::2, ::2]
    med = float(np.median(sub))
    lo = float(np.percentile(sub, 20))
    canny = cv2.Canny(g8, 40, 100).astype(np.float32) * np.float32(1 / 255)
    dark = (gray < min(lo, 0.6 * med)).astype(np.float32)
    lbp = (gray > cv2.blur(gray, (3, 3)) + 2.0).astype(np.float32)
    planes = (gray, a, bb, gray * gray, exg, chroma, mag, gx * gx, gy * gy, gx * gy, canny,
              lap, dark, lbp)
    stack = np.ascontiguousarray(np.stack(planes, axis=2))
    m1 = cv2.resize(stack, (gw, gh), interpolation=cv2.INTER_AREA).reshape(gh, gw, -1)
    m3 = cv2.blur(m1, (3, 3), borderType=cv2.BORDER_REFLECT).reshape(gh, gw, -1)
    out = []
    for m in (m1, m3):
        ll, aa, b_, l2, eg, ch, mg, jxx, jyy, jxy, ed, lp, dk, lb = (m[:, :, i] for i in
                                                                   range(len(planes)))
        std = np.sqrt(np.maximum(l2 - ll * ll, 0.0))
        coh = np.sqrt((jxx - jyy) ** 2 + 4 * jxy * jxy) / (jxx + jyy + 1e-3)
        out.extend([ll / 255, aa / 64, b_ / 64, std / 64, eg / 128, ch / 64,
                    np.log1p(mg) / 6, coh, ed, np.log1p(lp) / 5, dk, lb])
    out.append(out[0] - med / 255.0)  # L relative to the frame
    out.append(np.full((gh, gw), med / 255.0, np.float32))
    return np.stack(out, axis=2).astype(np.float32)


@dataclass(frozen=True, slots=True)
class CellModel:
    """One-hidden-layer MLP on the feature ``columns`` (K,): ``mean``/``scale`` (K,), ``w1``
    (K, H), ``b1`` (H,), ``w2`` (H, C), ``b2`` (C,); ReLU, softmax over
    :data:`vision.params.CLASS_NAMES`."""

    mean: np.ndarray
    scale: np.ndarray
    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    columns: np.ndarray

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """(..., N_FEATURES) features -> (..., C) posteriors."""
        shp = x.shape[:-1]
        z = (x.reshape(-1, x.shape[-1])[:, self.columns] - self.mean) / self.scale
        hid = np.maximum(z @ self.w1 + self.b1, 0.0)
        lg = hid @ self.w2 + self.b2
        lg -= lg.max(axis=1, keepdims=True)
        e = np.exp(lg)
        return (e / e.sum(axis=1, keepdims=True)).reshape(*shp, -1)

    def save_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez_compressed(buf, mean=self.mean, scale=self.scale, w1=self.w1, b1=self.b1,
                            w2=self.w2, b2=self.b2, columns=self.columns,
                            class_names=np.array(CLASS_NAMES))
        return buf.getvalue()

    @staticmethod
    def from_bytes(data: bytes) -> CellModel:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            names = tuple(str(s) for s in z["class_names"])
            if names != CLASS_NAMES:
                raise ValueError(f"cell model classes: want {CLASS_NAMES}, got {names}")
            cols = z["columns"].astype(np.int64) if "columns" in z else \
                np.arange(N_FEATURES)
            a = {k: z[k].astype(np.float32) for k in ("mean", "scale", "w1", "b1", "w2", "b2")}
            return CellModel(a["mean"], a["scale"], a["w1"], a["b1"], a["w2"], a["b2"], cols)


def load_cell_model() -> CellModel | None:
    """The shipped cell model (None when the package has none)."""
    try:
        data = resources.files("vision.models").joinpath(CELL_MODEL).read_bytes()
    except (FileNotFoundError, OSError):
        return None
    return CellModel.from_bytes(data)


def cell_posteriors(frame_bgr: np.ndarray, gsd_m: float, cell_m: float, model: CellModel
                    ) -> tuple[np.ndarray, np.ndarray, float]:
    """(gh, gw, C) class posteriors per cell, (gh, gw, F) features and the scale (cells per
    frame px: cell (i, j) covers frame px [j/s, (j+1)/s) x [i/s, (i+1)/s))."""
    small, s = cell_grid_image(frame_bgr, gsd_m, cell_m)
    f = dense_features(small)
    return model.predict_proba(f), f, s / CELL_PX
