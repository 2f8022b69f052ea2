"""Site classifier: z-score normalisation + PCA + probabilistic neural network (Parzen).

After Mejias/Fitzgerald's forced-landing site classification (HSV + Gabor features, PCA,
radial-basis PNN, sub-classes merged after, misclassification severity matrix). The PNN is a
Parzen-window density per sub-class with a Gaussian kernel of width ``sigma`` (chosen by
grouped cross-validation), equal priors; sub-class posteriors are summed into the coarse
classes of :data:`vision.params.CLASS_NAMES`.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from vision.params import CLASS_NAMES

log = logging.getLogger(__name__)

DEFAULT_MODEL = "site_pnn.npz"

# SEVERITY[true, predicted] in [0, 1]: the cost of believing ``predicted`` when the ground is
# ``true``; people first (a roof or road taken for open ground is the worst), natural<->natural
# confusions are cheap, taking safe ground for unsafe only loses a site.
#                     grass trees water road  bldg  bare   (predicted)
SEVERITY = np.array(
    [
        [0.00, 0.05, 0.05, 0.05, 0.05, 0.05],  # true grass
        [0.40, 0.00, 0.20, 0.05, 0.05, 0.40],  # true trees
        [0.50, 0.20, 0.00, 0.05, 0.05, 0.50],  # true water
        [0.80, 0.60, 0.60, 0.00, 0.10, 0.80],  # true road
        [1.00, 0.80, 0.80, 0.30, 0.00, 1.00],  # true building
        [0.05, 0.05, 0.05, 0.05, 0.05, 0.00],  # true bare soil
    ],
    np.float64,
)


def class_index(name: str) -> int:
    return CLASS_NAMES.index(name)


@dataclass(frozen=True, slots=True)
class PnnClassifier:
    """Trained PNN. Arrays: ``mean``/``scale`` (F,), ``components`` (D, F), ``train`` (M, D)
    float32 training vectors in PCA space, ``train_sub`` (M,) sub-class index,
    ``sub_to_class`` (S,) coarse class index of each sub-class, ``sigma`` kernel width."""

    mean: np.ndarray
    scale: np.ndarray
    components: np.ndarray
    train: np.ndarray
    train_sub: np.ndarray
    sub_names: tuple[str, ...]
    sub_to_class: np.ndarray
    sigma: float
    _weight: np.ndarray | None = field(default=None, repr=False, compare=False)
    _train_sq: np.ndarray | None = field(default=None, repr=False, compare=False)
    # cached (M, C) sub-class weight matrix and (M,) squared norms of the training vectors
    # for :func:`pnn_posteriors` (set in __post_init__)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_weight", _class_weight_matrix(
            np.asarray(self.train_sub, np.int64), np.asarray(self.sub_to_class, np.int64),
            len(self.sub_names)))
        train = np.asarray(self.train, np.float32)
        object.__setattr__(self, "_train_sq", np.sum(train * train, axis=1))

    def transform(self, features: np.ndarray) -> np.ndarray:
        """(N, F) features -> (N, D) PCA coordinates."""
        z = (np.asarray(features, np.float32) - self.mean) / self.scale
        return z @ self.components.T

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """(N, F) features -> (N, len(CLASS_NAMES)) coarse class posteriors."""
        x = self.transform(features)
        return pnn_posteriors(
            x, self.train, self.train_sub, self.sub_to_class, len(self.sub_names), self.sigma,
            self._weight, self._train_sq,
        )

    def save_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez_compressed(
            buf, mean=self.mean, scale=self.scale, components=self.components,
            train=self.train.astype(np.float16), train_sub=self.train_sub.astype(np.int16),
            sub_names=np.array(self.sub_names), sub_to_class=self.sub_to_class.astype(np.int16),
            sigma=np.float64(self.sigma), class_names=np.array(CLASS_NAMES),
        )
        return buf.getvalue()

    @staticmethod
    def from_bytes(data: bytes) -> PnnClassifier:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            names = tuple(str(s) for s in z["class_names"])
            if names != CLASS_NAMES:
                raise ValueError(f"model classes: want {CLASS_NAMES}, got {names}")
            return PnnClassifier(
                mean=z["mean"].astype(np.float32), scale=z["scale"].astype(np.float32),
                components=z["components"].astype(np.float32),
                train=z["train"].astype(np.float32), train_sub=z["train_sub"].astype(np.int64),
                sub_names=tuple(str(s) for s in z["sub_names"]),
                sub_to_class=z["sub_to_class"].astype(np.int64), sigma=float(z["sigma"]),
            )


def _class_weight_matrix(train_sub: np.ndarray, sub_to_class: np.ndarray, n_sub: int
                         ) -> np.ndarray:
    """(M, C) float32: 1/count(sub) in the column of each training vector's coarse class."""
    counts = np.bincount(train_sub, minlength=n_sub).astype(np.float64)
    weight = np.zeros((len(train_sub), len(CLASS_NAMES)), np.float32)
    weight[np.arange(len(train_sub)), sub_to_class[train_sub]] = 1.0 / np.maximum(
        counts[train_sub], 1.0
    )
    return weight


def pnn_posteriors(
    x: np.ndarray, train: np.ndarray, train_sub: np.ndarray, sub_to_class: np.ndarray,
    n_sub: int, sigma: float, weight: np.ndarray | None = None,
    train_sq: np.ndarray | None = None,
) -> np.ndarray:
    """Parzen posteriors (N, n_classes) of queries ``x`` (N, D); equal sub-class priors.
    ``weight``: the (M, C) matrix of :func:`_class_weight_matrix`, ``train_sq`` (M,) squared
    norms of ``train``, when cached."""
    n = x.shape[0]
    if n == 0:
        return np.zeros((0, len(CLASS_NAMES)))
    x = np.asarray(x, np.float32)
    if train_sq is None:
        train_sq = np.sum(train * train, axis=1)
    d2 = np.sum(x * x, axis=1)[:, None] + train_sq[None, :] - 2.0 * (x @ train.T)
    logk = -np.maximum(d2, 0.0) / np.float32(2.0 * sigma * sigma)
    logk -= logk.max(axis=1, keepdims=True)
    k = np.exp(logk)
    if weight is None:
        weight = _class_weight_matrix(train_sub, sub_to_class, n_sub)
    probs = (k @ weight).astype(np.float64)
    tot = probs.sum(axis=1, keepdims=True)
    tot[tot <= 0] = 1.0
    return probs / tot


def fit_pca(
    features: np.ndarray, n_components: int, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, scale, components (D, F)) of z-scored features; ``weights`` (F,) multiply the
    z-scores (folded into ``scale``)."""
    mean = features.mean(axis=0)
    scale = features.std(axis=0)
    scale[scale < 1e-6] = 1.0
    if weights is not None:
        scale = scale / np.maximum(np.asarray(weights, np.float32), 1e-6)
    z = (features - mean) / scale
    _, _, vt = np.linalg.svd(z - z.mean(axis=0), full_matrices=False)
    d = min(n_components, vt.shape[0])
    return mean.astype(np.float32), scale.astype(np.float32), vt[:d].astype(np.float32)


def fit_pnn(
    features: np.ndarray, sub_labels: np.ndarray, sub_names: Sequence[str],
    sub_to_class: Sequence[int], groups: np.ndarray, n_components: int = 15,
    sigmas: Sequence[float] = (0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0), n_folds: int = 5,
    seed: int = 0, weights: np.ndarray | None = None, max_per_sub: int | None = 600,
    cv_mask: np.ndarray | None = None, one_se: bool = False,
) -> tuple[PnnClassifier, dict[float, float]]:
    """Train a PNN; ``sigma`` minimises the grouped-CV severity-weighted error (groups = image
    ids, so no image is on both sides of a fold). ``cv_mask`` (N,) bool: only these samples
    are scored in the CV (all of them train; e.g. the real images when synthetic frames are
    only a training aid); ``one_se``: Breiman's one-standard-error rule, the smoothest (largest)
    sigma whose CV error is within one standard error of the minimum. Returns the model and
    {sigma: cv error}."""
    feats = np.asarray(features, np.float32)
    subs = np.asarray(sub_labels, np.int64)
    groups = np.asarray(groups)
    scored = np.ones(len(subs), bool) if cv_mask is None else np.asarray(cv_mask, bool).copy()
    if max_per_sub is not None:  # a bounded model: fast queries, small file
        rng0 = np.random.default_rng(seed)
        keep = np.concatenate([
            rng0.permutation(np.flatnonzero(subs == s))[:max_per_sub] for s in np.unique(subs)
        ])
        keep.sort()
        feats, subs, groups, scored = feats[keep], subs[keep], groups[keep], scored[keep]
    if not scored.any():
        scored[:] = True
    s2c = np.asarray(sub_to_class, np.int64)
    truth = s2c[subs]
    mean, scale, comps = fit_pca(feats, n_components, weights)
    x = ((feats - mean) / scale) @ comps.T
    uniq = np.unique(groups)
    rng = np.random.default_rng(seed)
    rng.shuffle(uniq)
    fold_of = {g: i % n_folds for i, g in enumerate(uniq)}
    folds = np.array([fold_of[g] for g in groups])
    cv: dict[float, float] = {}
    cv_se: dict[float, float] = {}
    for sigma in sigmas:
        cost = np.zeros(len(feats))
        for f in range(n_folds):
            te = (folds == f) & scored
            if not te.any() or (folds == f).all():
                continue
            train = folds != f
            p = pnn_posteriors(x[te], x[train], subs[train], s2c, len(sub_names), sigma)
            pred = p.argmax(axis=1)
            cost[te] = SEVERITY[truth[te], pred] + 0.05 * (pred != truth[te])
        c = cost[scored]
        cv[float(sigma)] = float(c.mean())
        cv_se[float(sigma)] = float(c.std() / np.sqrt(max(1, len(c))))
    best = min(cv, key=lambda s: cv[s])
    if one_se:
        best = max(s for s in cv if cv[s] <= cv[best] + cv_se[best])
    log.info("PNN sigma by grouped CV: %s -> %.3f", cv, best)
    model = PnnClassifier(
        mean=mean, scale=scale, components=comps, train=x.astype(np.float32), train_sub=subs,
        sub_names=tuple(sub_names), sub_to_class=s2c, sigma=best,
    )
    return model, cv


def site_risk(probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(predicted class (N,), risk (N,)): risk = sum_t p(t) * SEVERITY[t, predicted]."""
    pred = probs.argmax(axis=1)
    risk = (probs * SEVERITY[:, pred].T).sum(axis=1)
    return pred, risk


def confusion(truth: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """(C, C) counts, rows = truth, columns = prediction."""
    c = len(CLASS_NAMES)
    m = np.zeros((c, c), np.int64)
    np.add.at(m, (truth, pred), 1)
    return m


def scores(conf: np.ndarray) -> dict[str, float]:
    """Accuracy, severity-weighted error (mean SEVERITY per sample) and its complement."""
    total = max(1, int(conf.sum()))
    acc = float(np.trace(conf)) / total
    werr = float((conf * SEVERITY).sum()) / total
    return {"accuracy": acc, "severity_weighted_error": werr, "severity_weighted_score": 1 - werr}


def load_default() -> PnnClassifier:
    """The trained model shipped in ``vision/models`` (a package resource read)."""
    data = resources.files("vision.models").joinpath(DEFAULT_MODEL).read_bytes()
    return PnnClassifier.from_bytes(data)
