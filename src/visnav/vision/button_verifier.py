"""A learned verifier of button candidates: HOG + shape features, logistic regression (two-stage detector).

Stage 1 is :meth:`visnav.vision.buttons.ButtonDetector.candidates` (every rectangle, circle and label
unit). Stage 2 scores each candidate with the probability of a linear classifier
(:class:`sklearn.linear_model.LogisticRegression`, balanced classes) on

- the HOG descriptor (:func:`skimage.feature.hog`, 9 orientations, 8x8-pixel cells, 2x2-cell blocks) of
  the candidate's grey patch (plus a 10% margin) resized to 32x32 pixels;
- shape cues: kind (one-hot), log aspect ratio, log size relative to the median candidate, shape
  quality, and the repetition cue of the rule-based detector;

then the detector's own suppression and panel-layout steps run on these scores
(:meth:`~visnav.vision.buttons.ButtonDetector.select`). The verifier is fitted on annotated photos the
*caller* gives (``fit``: candidates overlapping an annotated button with IoU >= 0.5 are positives);
nothing is learned at import time and no weights ship with the package. No I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError
from visnav.vision.buttons import KIND_NAMES, ButtonCandidates, ButtonDetections, ButtonDetector

FloatArray = NDArray[np.float64]

__all__ = ["ButtonVerifier", "candidate_features", "label_candidates"]

_PATCH_PX = 32


def _iou(a: FloatArray, b: FloatArray) -> FloatArray:
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-12)


def _patches(work: NDArray[np.uint8], boxes: FloatArray, margin: float = 0.1) -> NDArray[np.uint8]:
    """Grey patches (N, 32, 32) of the boxes plus ``margin``, resized (border pixels replicated)."""
    pad = int(np.ceil(max(float(np.max(boxes[:, 2:] - boxes[:, :2])) * margin, 1.0))) + 1
    big = cv2.copyMakeBorder(work, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    out = np.empty((boxes.shape[0], _PATCH_PX, _PATCH_PX), np.uint8)
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        mw, mh = margin * (x1 - x0), margin * (y1 - y0)
        xa, ya = int(np.floor(x0 - mw)) + pad, int(np.floor(y0 - mh)) + pad
        xb, yb = int(np.ceil(x1 + mw)) + pad, int(np.ceil(y1 + mh)) + pad
        crop = big[max(ya, 0) : max(yb, ya + 2), max(xa, 0) : max(xb, xa + 2)]
        out[i] = cv2.resize(crop, (_PATCH_PX, _PATCH_PX), interpolation=cv2.INTER_AREA)
    return out


def candidate_features(cand: ButtonCandidates, repetition: FloatArray) -> FloatArray:
    """Feature rows (N, F) of the candidates: HOG of the patch, then the shape cues (module docstring)."""
    from skimage.feature import hog

    if len(cand) == 0:
        return np.empty((0, 0))
    patches = _patches(cand.work, cand.boxes)
    h = np.stack([hog(p, orientations=9, pixels_per_cell=(8, 8), cells_per_block=(2, 2)) for p in patches])
    w = cand.boxes[:, 2] - cand.boxes[:, 0]
    ht = cand.boxes[:, 3] - cand.boxes[:, 1]
    size = np.log(np.sqrt(w * ht))
    kind = np.eye(len(KIND_NAMES))[cand.kinds]
    contrast = patches.std(axis=(1, 2)) / 64.0
    shape = np.column_stack(
        [kind, np.log(w / ht), size - np.median(size), cand.quality, repetition, contrast]
    )
    return np.hstack([h, shape])


def label_candidates(
    cand: ButtonCandidates, truth_xyxy: ArrayLike, iou_threshold: float = 0.5
) -> NDArray[np.int64]:
    """1 for candidates overlapping an annotated box (image pixels) with IoU >= the threshold, else 0."""
    t = np.asarray(truth_xyxy, dtype=float).reshape(-1, 4)
    if len(cand) == 0 or t.shape[0] == 0:
        return np.zeros(len(cand), dtype=np.int64)
    x0, y0 = cand.offset_xy
    t_work = (t - np.array([x0, y0, x0, y0])) * cand.scale
    return (_iou(cand.boxes, t_work).max(axis=1) >= iou_threshold).astype(np.int64)


@dataclass(kw_only=True)
class ButtonVerifier:
    """Two-stage button detector: the rule-based candidates, scored by a fitted classifier.

    Parameters
    ----------
    detector : ButtonDetector
        Stage 1 (candidates) and the suppression / layout steps; its ``min_score`` is not used, the
        verifier's ``min_probability`` is.
    C : float, default=0.05
        Inverse L2 regularisation of the logistic regression.
    min_probability : float, default=0.35
        Candidates whose blended score is below this are dropped.
    blend : float, default=0.3
        Weight ``b`` of the verifier: score = rule score ** (1 - b) * probability ** b (``b = 1``: the
        verifier alone; the rule score is the detector's shape quality times its repetition cue).
    """

    detector: ButtonDetector = field(default_factory=ButtonDetector)
    C: float = 0.05
    min_probability: float = 0.35
    blend: float = 0.3
    _model: object | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.C <= 0:
            raise ConfigError(f"C ({self.C!r}) must be > 0")
        if not 0.0 < self.min_probability < 1.0:
            raise ConfigError(f"min_probability ({self.min_probability!r}) must be in (0, 1)")
        if not 0.0 <= self.blend <= 1.0:
            raise ConfigError(f"blend ({self.blend!r}) must be in [0, 1]")

    def _features(self, cand: ButtonCandidates) -> FloatArray:
        return candidate_features(cand, self.detector.repetition(cand.boxes))

    def fit(self, images: Sequence[ArrayLike], truths: Sequence[ArrayLike]) -> ButtonVerifier:
        """Fit on annotated photos: ``images`` (grey or BGR) and their button boxes (N_i, 4) [px]."""
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        if len(images) != len(truths) or not images:
            raise ConfigError(f"fit needs as many box arrays as images, got {len(images)} and {len(truths)}")
        xs, ys = [], []
        for img, t in zip(images, truths, strict=True):
            cand = self.detector.candidates(img)
            if len(cand):
                xs.append(self._features(cand))
                ys.append(label_candidates(cand, t))
        y = np.concatenate(ys) if ys else np.empty(0)
        if y.size == 0 or y.min() == y.max():
            raise ConfigError("the training photos give candidates of one class only; cannot fit a verifier")
        model = make_pipeline(
            StandardScaler(), LogisticRegression(C=self.C, class_weight="balanced", max_iter=2000)
        )
        model.fit(np.vstack(xs), y)
        self._model = model
        return self

    def detect(self, image: ArrayLike, roi_xyxy: ArrayLike | None = None) -> ButtonDetections:
        """Buttons in ``image``: candidates, verifier probabilities, suppression and panel layout."""
        if self._model is None:
            raise ConfigError("ButtonVerifier.detect before fit")
        cand = self.detector.candidates(image, roi_xyxy)
        if len(cand) == 0:
            return ButtonDetections(np.empty((0, 4)), np.empty(0), ())
        prob = self._model.predict_proba(self._features(cand))[:, 1]  # type: ignore[attr-defined]
        w = self.detector.repetition_weight
        rule = cand.quality * (1.0 - w + w * self.detector.repetition(cand.boxes))
        prob = rule ** (1.0 - self.blend) * prob**self.blend
        prob = np.where(prob >= self.min_probability, prob, 0.0)
        det = self.detector.select(cand, prob)
        ok = det.scores >= self.min_probability
        kinds = tuple(k for k, o in zip(det.kinds, ok, strict=True) if o)
        return ButtonDetections(det.boxes_xyxy[ok], det.scores[ok], kinds)
