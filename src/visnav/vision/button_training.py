"""Fit a :class:`visnav.vision.button_learned.ButtonModel` on annotated panel photos (no I/O).

:func:`fit_button_model` takes photos and their button boxes from the caller (the training split of a
dataset plus rendered panels) and a ``numpy.random.Generator``:

1. The photos are split at random into a *fit* part and a *hold* part (``hold_fraction``).
2. Fit part: every photo is stretched to the work size; its candidates are labelled with their IoU with
   the nearest annotated button, and at most ``per_band`` candidates per photo are drawn from each IoU
   band ``[0.5, 1]``, ``[0.3, 0.5)``, ``[0.1, 0.3)``, ``[0, 0.1)`` (hard negatives, the partial boxes,
   are as frequent as easy ones). The **scorer** (``MLPRegressor``, ReLU, Adam) is fitted to the IoU;
   the **refiner** to the box offsets of the candidates with IoU >= 0.3.
3. Hold part: stage one (:meth:`LearnedButtonDetector.stage_one`) runs with these two networks; each
   survivor is labelled a true positive by greedy one-to-one matching at IoU >= 0.5 (best score first).
   The **layout** stage (``LogisticRegression``) is fitted on the hold photos, and its threshold
   ``min_probability`` is the one of best F1 under 2-fold cross-validation over hold photos (each photo
   scored by a layout stage fitted on the other fold). Those cross-validated figures are the model's
   held-out training figures (``metadata["hold"]``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError
from visnav.vision.button_features import box_features, integral_channels, propose_boxes
from visnav.vision.button_learned import (
    MLP,
    ButtonModel,
    LearnedButtonDetector,
    box_deltas,
    layout_features,
)
from visnav.vision.button_verifier import _iou

FloatArray = NDArray[np.float64]

__all__ = ["fit_button_model", "greedy_true_positives", "TrainingConfig"]

_BANDS = ((0.5, 1.01), (0.3, 0.5), (0.1, 0.3), (-1.0, 0.1))
_THRESHOLDS = np.round(np.arange(0.2, 0.86, 0.05), 2)


@dataclass(frozen=True, kw_only=True)
class TrainingConfig:
    """Settings of :func:`fit_button_model` (all chosen on the training split).

    Parameters
    ----------
    hold_fraction : float, default=0.2, photos held out of the networks' fit for the layout stage.
    per_band : int, default=30, candidates drawn per photo and IoU band.
    hidden : tuple of int, default=(64,), hidden layer sizes of both networks.
    epochs : int, default=20, Adam epochs of each network.
    alpha : float, default=1e-4, L2 penalty of the networks.
    work_px : int, default=416.
    """

    hold_fraction: float = 0.2
    per_band: int = 30
    hidden: tuple[int, ...] = (64,)
    epochs: int = 20
    alpha: float = 1e-4
    work_px: int = 416

    def __post_init__(self) -> None:
        if not 0.05 <= self.hold_fraction <= 0.5:
            raise ConfigError(f"hold_fraction ({self.hold_fraction!r}) must be in [0.05, 0.5]")
        if self.per_band < 1 or self.epochs < 1 or not self.hidden:
            raise ConfigError("per_band and epochs must be >= 1 and hidden non-empty")


def greedy_true_positives(boxes: FloatArray, scores: FloatArray, truth: FloatArray) -> NDArray[np.bool_]:
    """Which detections match a free annotated box at IoU >= 0.5, best score first (the VOC rule)."""
    tp = np.zeros(boxes.shape[0], dtype=bool)
    if boxes.shape[0] == 0 or truth.shape[0] == 0:
        return tp
    iou = _iou(boxes, truth)
    free = np.ones(truth.shape[0], dtype=bool)
    for i in np.argsort(-scores, kind="stable"):
        cand = np.where(free, iou[i], -1.0)
        j = int(np.argmax(cand))
        if cand[j] >= 0.5:
            tp[i], free[j] = True, False
    return tp


def _to_work(image: ArrayLike, truth: ArrayLike, work_px: int) -> tuple[NDArray[np.uint8], FloatArray]:
    work, s = LearnedButtonDetector.work_image(image, work_px)
    t = np.asarray(truth, float).reshape(-1, 4) * np.array([s[0], s[1], s[0], s[1]])
    return work, t


def _samples(
    work: NDArray[np.uint8], truth: FloatArray, per_band: int, rng: np.random.Generator
) -> tuple[NDArray[np.float32], FloatArray, FloatArray]:
    """Features, IoU targets and box offsets (NaN where IoU < 0.3) of one photo's drawn candidates."""
    boxes = propose_boxes(cv2.cvtColor(work, cv2.COLOR_BGR2GRAY))
    if boxes.shape[0] == 0:
        return np.empty((0, 0), np.float32), np.empty(0), np.empty((0, 4))
    if truth.shape[0]:
        iou = _iou(boxes, truth)
        best, nearest = iou.max(axis=1), iou.argmax(axis=1)
    else:
        best, nearest = np.zeros(boxes.shape[0]), np.zeros(boxes.shape[0], dtype=np.int64)
    picked = []
    for lo, hi in _BANDS:
        idx = np.flatnonzero((best >= lo) & (best < hi))
        picked.append(rng.choice(idx, min(per_band, idx.size), replace=False) if idx.size else idx)
    sel = np.sort(np.concatenate(picked)).astype(np.int64)
    feats = box_features(integral_channels(work), boxes[sel])
    deltas = np.full((sel.size, 4), np.nan)
    pos = best[sel] >= 0.3
    if truth.shape[0] and pos.any():
        deltas[pos] = box_deltas(boxes[sel][pos], truth[nearest[sel][pos]])
    return feats, best[sel], deltas


def _fit_mlp(x: FloatArray, y: FloatArray, cfg: TrainingConfig, seed: int) -> MLP:
    from sklearn.neural_network import MLPRegressor
    from sklearn.preprocessing import StandardScaler

    scaler = StandardScaler().fit(x)
    net = MLPRegressor(
        hidden_layer_sizes=cfg.hidden,
        alpha=cfg.alpha,
        batch_size=512,
        max_iter=cfg.epochs,
        random_state=seed,
        n_iter_no_change=cfg.epochs + 1,
    )
    import warnings

    from sklearn.exceptions import ConvergenceWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        net.fit(scaler.transform(x), y)
    scaler.scale_ = np.where(scaler.scale_ > 0, scaler.scale_, 1.0)
    return MLP.from_sklearn(scaler, net)


def _prf(tp: int, n_det: int, n_truth: int) -> tuple[float, float, float]:
    p = tp / n_det if n_det else 1.0
    r = tp / n_truth if n_truth else 1.0
    return p, r, (2 * p * r / (p + r) if p + r > 0 else 0.0)


def _fit_layout(
    feats: list[FloatArray], labels: list[NDArray[np.bool_]], n_truth: list[int], rng: np.random.Generator
) -> tuple[FloatArray, float, float, dict[str, Any]]:
    """Logistic layout stage, its threshold by 2-fold cross-validated F1 over photos, and those figures."""
    from sklearn.linear_model import LogisticRegression

    fold = rng.permutation(len(feats)) % 2
    probs: list[FloatArray] = [np.empty(0)] * len(feats)
    for f in (0, 1):
        tr = [i for i in range(len(feats)) if fold[i] != f and feats[i].shape[0]]
        y = np.concatenate([labels[i] for i in tr]) if tr else np.empty(0)
        clf = (
            LogisticRegression(C=1.0, max_iter=2000).fit(np.vstack([feats[i] for i in tr]), y)
            if np.unique(y).size == 2
            else None  # a fold of one class: its photos keep the stage-one score
        )
        for i in range(len(feats)):
            if fold[i] == f:
                p = feats[i][:, 0] if clf is None else clf.predict_proba(feats[i])[:, 1]
                probs[i] = p if feats[i].shape[0] else np.empty(0)
    best = (-1.0, 0.5, {})
    for t in _THRESHOLDS:
        tp = sum(int(np.sum(lab & (p >= t))) for lab, p in zip(labels, probs, strict=True))
        nd = sum(int(np.sum(p >= t)) for p in probs)
        p, r, f1 = _prf(tp, nd, sum(n_truth))
        if f1 > best[0]:
            best = (f1, float(t), {"precision": p, "recall": r, "f1": f1, "threshold": float(t)})
    # no held-out button found at any threshold: the first one of the grid is kept, not chosen by data
    best[2]["threshold_from_data"] = best[0] > 0.0
    x = np.vstack([f for f in feats if f.shape[0]] or [np.empty((0, 7))])
    y = np.concatenate([lab for lab, f in zip(labels, feats, strict=True) if f.shape[0]] or [np.empty(0)])
    if np.unique(y).size < 2:
        raise ConfigError(
            "cannot fit the layout stage: stage one found no true and false detections on the held-out "
            "photos; train on more photos or for more epochs"
        )
    clf = LogisticRegression(C=1.0, max_iter=2000).fit(x, y)
    return clf.coef_[0].astype(float), float(clf.intercept_[0]), best[1], best[2]


def fit_button_model(
    images: Sequence[ArrayLike],
    truths: Sequence[ArrayLike],
    rng: np.random.Generator,
    *,
    config: TrainingConfig | None = None,
    synthetic: Sequence[bool] | None = None,
    metadata: dict[str, Any] | None = None,
    on_progress: Callable[[str], None] | None = None,
) -> ButtonModel:
    """Fit the scorer, refiner and layout stage on photos (BGR or grey) and their button boxes [px].

    ``images`` may be any sequence (e.g. one that reads each photo on access). Photos flagged in
    ``synthetic`` (rendered panels) always go to the fit part: the layout stage and its threshold are
    chosen on real photos only.
    """
    cfg = config or TrainingConfig()
    say = on_progress or (lambda _msg: None)
    if len(images) != len(truths) or len(images) < 10:
        raise ConfigError(f"fit needs >= 10 photos with one box array each, got {len(images)}, {len(truths)}")
    fake = np.zeros(len(images), bool) if synthetic is None else np.asarray(synthetic, bool)
    real = rng.permutation(np.flatnonzero(~fake))
    n_hold = max(2, int(round(cfg.hold_fraction * real.size)))
    hold = real[:n_hold]
    fit = np.concatenate([real[n_hold:], np.flatnonzero(fake)])
    xs, ious, deltas = [], [], []
    for k, i in enumerate(fit):
        work, t = _to_work(images[i], truths[i], cfg.work_px)
        x, y, d = _samples(work, t, cfg.per_band, rng)
        if x.shape[0]:
            xs.append(x), ious.append(y), deltas.append(d)
        if k % 100 == 0:
            say(f"candidates of fit photo {k + 1}/{fit.size}")
    x, y, d = np.vstack(xs), np.concatenate(ious), np.vstack(deltas)
    seed = int(rng.integers(2**31 - 1))
    say(f"fitting the scorer on {y.size} candidates")
    scorer = _fit_mlp(x, y, cfg, seed)
    pos = np.isfinite(d[:, 0])
    say(f"fitting the refiner on {int(pos.sum())} candidates")
    refiner = _fit_mlp(x[pos], d[pos], cfg, seed + 1)
    stage_model = ButtonModel(scorer=scorer, refiner=refiner, layout_coef=np.zeros(7), layout_intercept=0.0)
    det = LearnedButtonDetector(model=stage_model)
    feats, labels, n_truth = [], [], []
    stage1_tp = stage1_det = 0
    for i in hold:
        work, t = _to_work(images[i], truths[i], cfg.work_px)
        st = det.stage_one(work)
        tp = greedy_true_positives(st.boxes, st.scores, t)
        feats.append(layout_features(st.boxes, st.scores))
        labels.append(tp)
        n_truth.append(int(t.shape[0]))
        stage1_tp, stage1_det = stage1_tp + int(tp.sum()), stage1_det + int(st.scores.size)
    say(f"fitting the layout stage on {len(hold)} held-out photos")
    coef, intercept, thr, figures = _fit_layout(feats, labels, n_truth, rng)
    meta = {
        **(metadata or {}),
        "n_fit_photos": int(fit.size),
        "n_fit_rendered": int(fake.sum()),
        "n_hold_photos": int(hold.size),
        "n_candidates": int(y.size),
        "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
        "hold": {**figures, "stage_one_recall_ceiling": stage1_tp / max(sum(n_truth), 1)},
    }
    return ButtonModel(
        scorer=scorer,
        refiner=refiner,
        layout_coef=coef,
        layout_intercept=intercept,
        min_probability=thr,
        work_px=cfg.work_px,
        metadata=meta,
    )
