"""A button detector learned from annotated panel photos: candidates, a box scorer, a box refiner, layout.

Replaces hand-written panel rules by parameters fitted on a training split
(:mod:`visnav.vision.button_training`; the shipped weights: Sun Moon University, Elevator Button
Recognition, Roboflow Universe, CC BY 4.0, plus rendered panels). On a photo:

1. The photo is stretched to ``work_px x work_px`` (the training photos' own preprocessing, so button
   sizes and aspects match the ones learned).
2. **Candidates** and **features**: :func:`visnav.vision.button_features.propose_boxes` and
   :func:`~visnav.vision.button_features.box_features`.
3. **Scorer**: a multilayer perceptron (ReLU hidden layers; :class:`MLP`) predicts each candidate's IoU
   with the nearest annotated button (a localisation-aware score: a box that covers half a button
   scores low even though it shows a button).
4. **Refiner**: for candidates scoring at least ``candidate_score``, a second perceptron predicts the
   box offsets ``(dx / w, dy / h, log(w' / w), log(h' / h))`` to that button (the R-CNN box
   parametrisation of Girshick et al. 2014); features are recomputed at the refined box and scored again.
5. **Suppression**: greedy non-maximum suppression at IoU ``nms_iou``; a box that nests in a better one
   (intersection over the smaller area above ``nest``) goes too (a face inside its bezel).
6. **Layout** (second stage, :func:`layout_features`): a logistic regression on the refined score and
   the panel context of each survivor (same-size confident neighbours along its row and its column,
   its log size relative to the confident detections' median, their number), fitted on training
   photos the scorer never saw. Detections with a layout probability below ``min_probability`` go.

No I/O here except :meth:`ButtonModel.load` / :meth:`ButtonModel.save` (``.npz`` without pickles; the
metadata is a JSON string). Boxes are ``(x0, y0, x1, y1)`` pixels of the input image (``x`` = column).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.vision.button_features import box_features, integral_channels, propose_boxes
from visnav.vision.buttons import ButtonDetections, _as_grey

FloatArray = NDArray[np.float64]

__all__ = [
    "ATTRIBUTION",
    "ButtonModel",
    "LearnedButtonDetector",
    "MLP",
    "default_model",
    "layout_features",
    "nms_nested",
    "refine_boxes",
]

#: Attribution of the training photos of the shipped weights (CC BY 4.0).
ATTRIBUTION = "Sun Moon University, Elevator Button Recognition, Roboflow Universe (CC BY 4.0)"
_PACKAGED = "button_detector.npz"


@dataclass(frozen=True)
class MLP:
    """The forward pass of a fitted perceptron: ``x -> (x - mean) / scale -> ReLU layers -> output``.

    Attributes
    ----------
    mean, scale : ndarray of shape (F,), the input standardisation.
    weights : tuple of ndarray, shapes (F, H1), (H1, H2), ..., (Hk, O).
    biases : tuple of ndarray, shapes (H1,), ..., (O,).
    output : str, ``"identity"`` (regression) or ``"logistic"``.
    """

    mean: FloatArray
    scale: FloatArray
    weights: tuple[FloatArray, ...]
    biases: tuple[FloatArray, ...]
    output: str = "identity"

    def predict(self, x: ArrayLike) -> FloatArray:
        """Outputs (N, O) of input rows (N, F)."""
        a = (np.asarray(x, dtype=np.float64) - self.mean) / self.scale
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            a = np.maximum(a @ w + b, 0.0)
        out = a @ self.weights[-1] + self.biases[-1]
        return 1.0 / (1.0 + np.exp(-out)) if self.output == "logistic" else out

    @classmethod
    def from_sklearn(cls, scaler: Any, model: Any) -> MLP:
        """From a fitted ``StandardScaler`` and ``MLPRegressor`` / ``MLPClassifier`` (ReLU)."""
        if getattr(model, "activation", "relu") != "relu":
            raise ConfigError(f"activation ({model.activation!r}) must be 'relu'")
        out = "logistic" if getattr(model, "out_activation_", "identity") == "logistic" else "identity"
        return cls(
            np.asarray(scaler.mean_, float),
            np.asarray(scaler.scale_, float),
            tuple(np.asarray(w, float) for w in model.coefs_),
            tuple(np.asarray(b, float) for b in model.intercepts_),
            out,
        )

    def _arrays(self, prefix: str) -> dict[str, np.ndarray]:
        d = {f"{prefix}_mean": self.mean, f"{prefix}_scale": self.scale}
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            d[f"{prefix}_w{k}"], d[f"{prefix}_b{k}"] = w.astype(np.float32), b.astype(np.float32)
        return d

    @classmethod
    def _from_arrays(cls, z: Any, prefix: str, output: str) -> MLP:
        n = sum(1 for k in z.files if k.startswith(f"{prefix}_w"))
        return cls(
            z[f"{prefix}_mean"].astype(float),
            z[f"{prefix}_scale"].astype(float),
            tuple(z[f"{prefix}_w{k}"].astype(float) for k in range(n)),
            tuple(z[f"{prefix}_b{k}"].astype(float) for k in range(n)),
            output,
        )


@dataclass(frozen=True, kw_only=True)
class ButtonModel:
    """Fitted parameters of :class:`LearnedButtonDetector` (module docstring, steps 3-6).

    Attributes
    ----------
    scorer : MLP, candidate features -> predicted IoU (1 output).
    refiner : MLP, candidate features -> box offsets (4 outputs).
    layout_coef : ndarray of shape (L,), layout_intercept : float
        The logistic layout stage on :func:`layout_features`.
    candidate_score : float, least predicted IoU of a candidate that is refined and kept (step 4).
    nms_iou, nest : float, suppression thresholds (step 5).
    min_probability : float, least layout probability of a detection (step 6).
    work_px : int, side of the stretched work image.
    metadata : dict, provenance (training data, attribution, figures on the held-out training photos).
    """

    scorer: MLP
    refiner: MLP
    layout_coef: FloatArray
    layout_intercept: float
    candidate_score: float = 0.3
    nms_iou: float = 0.4
    nest: float = 0.7
    min_probability: float = 0.5
    work_px: int = 416
    metadata: dict[str, Any] = field(default_factory=dict)

    _SCALARS = ("layout_intercept", "candidate_score", "nms_iou", "nest", "min_probability", "work_px")

    def save(self, path: str | Path) -> Path:
        """Write the model as a compressed ``.npz`` (no pickled objects) atomically."""
        from visnav.io import atomic_write

        arrays = {**self.scorer._arrays("scorer"), **self.refiner._arrays("refiner")}
        arrays["layout_coef"] = np.asarray(self.layout_coef, float)
        for k in self._SCALARS:
            arrays[k] = np.asarray(getattr(self, k), float)
        arrays["metadata"] = np.asarray(json.dumps(self.metadata))

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)

        return atomic_write(path, write)

    @classmethod
    def load(cls, path: str | Path) -> ButtonModel:
        """Read a model written by :meth:`save`; a one-line error naming the file when it is not one."""
        p = Path(path)
        if not p.is_file():
            raise DataNotFoundError(f"button model {p} not found")
        try:
            with np.load(p, allow_pickle=False) as z:
                scalars = {k: float(z[k]) for k in cls._SCALARS}
                return cls(
                    scorer=MLP._from_arrays(z, "scorer", "identity"),
                    refiner=MLP._from_arrays(z, "refiner", "identity"),
                    layout_coef=z["layout_coef"].astype(float),
                    layout_intercept=scalars["layout_intercept"],
                    candidate_score=scalars["candidate_score"],
                    nms_iou=scalars["nms_iou"],
                    nest=scalars["nest"],
                    min_probability=scalars["min_probability"],
                    work_px=int(scalars["work_px"]),
                    metadata=json.loads(str(z["metadata"])),
                )
        except (KeyError, ValueError, OSError) as exc:
            raise DataFormatError(p, f"not a visnav button model ({exc})") from None


def default_model() -> ButtonModel:
    """The shipped model (``visnav/data/button_detector.npz``, trained by ``visnav train-buttons``)."""
    ref = resources.files("visnav") / "data" / _PACKAGED
    with resources.as_file(ref) as p:
        return ButtonModel.load(p)


def nms_nested(boxes: FloatArray, scores: FloatArray, iou: float, nest: float) -> NDArray[np.int64]:
    """Indices kept by greedy suppression (best first): IoU above ``iou`` or nesting above ``nest``.

    Overlaps are computed for the kept boxes only, one row at a time (O(kept x N), not N x N).
    """
    b = np.asarray(boxes, float).reshape(-1, 4)
    if b.shape[0] == 0:
        return np.empty(0, dtype=np.int64)
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    alive = np.ones(b.shape[0], dtype=bool)
    keep: list[int] = []
    for i in np.argsort(-np.asarray(scores, float), kind="stable"):
        if not alive[i]:
            continue
        keep.append(int(i))
        iw = np.clip(np.minimum(b[i, 2], b[:, 2]) - np.maximum(b[i, 0], b[:, 0]), 0, None)
        ih = np.clip(np.minimum(b[i, 3], b[:, 3]) - np.maximum(b[i, 1], b[:, 1]), 0, None)
        inter = iw * ih
        over = (inter / (area[i] + area - inter + 1e-12) > iou) | (
            inter / (np.minimum(area[i], area) + 1e-12) > nest
        )
        alive &= ~over
    return np.asarray(keep, dtype=np.int64)


def refine_boxes(boxes: FloatArray, deltas: FloatArray, size_px: float) -> FloatArray:
    """Apply offsets (N, 4) ``(dx / w, dy / h, log w'/w, log h'/h)`` to boxes (N, 4), clipped to the image."""
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    cx, cy = boxes[:, 0] + w / 2 + deltas[:, 0] * w, boxes[:, 1] + h / 2 + deltas[:, 1] * h
    d = np.clip(deltas[:, 2:], -1.0, 1.0)
    nw, nh = w * np.exp(d[:, 0]), h * np.exp(d[:, 1])
    out = np.column_stack([cx - nw / 2, cy - nh / 2, cx + nw / 2, cy + nh / 2])
    return np.clip(out, 0.0, size_px)


def box_deltas(boxes: FloatArray, targets: FloatArray) -> FloatArray:
    """The offsets (N, 4) that :func:`refine_boxes` turns ``boxes`` into ``targets`` with."""
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    tw, th = targets[:, 2] - targets[:, 0], targets[:, 3] - targets[:, 1]
    return np.column_stack(
        [
            ((targets[:, 0] + targets[:, 2]) - (boxes[:, 0] + boxes[:, 2])) / (2 * w),
            ((targets[:, 1] + targets[:, 3]) - (boxes[:, 1] + boxes[:, 3])) / (2 * h),
            np.log(tw / w),
            np.log(th / h),
        ]
    )


def layout_features(boxes: FloatArray, scores: FloatArray, *, confident: float = 0.5) -> FloatArray:
    """Layout features (N, 7) of suppressed detections (module docstring, step 6).

    Columns: score; log(1 + same-size confident neighbours in the row), the same in the column (same
    size: width and height within 0.25 in log scale; row: centre rows within 0.3 heights and columns
    within 5 widths; column likewise); |log size - median|, log size - median (median of the
    ``confident`` detections, score-weighted; all detections when none is confident);
    log(1 + confident detections); whether any neighbour was found.
    """
    n = boxes.shape[0]
    if n == 0:
        return np.empty((0, 7))
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    cx, cy = (boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2
    size = 0.5 * np.log(w * h)
    conf = scores >= confident
    lw, lh = np.log(w), np.log(h)
    same = (np.abs(lw[:, None] - lw[None, :]) < 0.25) & (np.abs(lh[:, None] - lh[None, :]) < 0.25)
    np.fill_diagonal(same, False)
    dx, dy = np.abs(cx[:, None] - cx[None, :]), np.abs(cy[:, None] - cy[None, :])
    row = (dy < 0.3 * h[:, None]) & (dx < 5 * w[:, None])
    col = (dx < 0.3 * w[:, None]) & (dy < 5 * h[:, None])
    n_row = (same & row & conf[None, :]).sum(axis=1)
    n_col = (same & col & conf[None, :]).sum(axis=1)
    weights = np.where(conf, scores, 0.0)
    med = float(np.sum(size * weights) / weights.sum()) if weights.sum() > 0 else float(np.median(size))
    return np.column_stack(
        [
            scores,
            np.log1p(n_row),
            np.log1p(n_col),
            np.abs(size - med),
            size - med,
            np.full(n, np.log1p(conf.sum())),
            (n_row + n_col > 0).astype(float),
        ]
    )


@dataclass(frozen=True)
class StageOne:
    """Refined, suppressed candidates of one work image (before the layout stage).

    Attributes
    ----------
    boxes : ndarray (N, 4), work pixels; scores : ndarray (N,), predicted IoU after refinement.
    """

    boxes: FloatArray
    scores: FloatArray


@dataclass(frozen=True, kw_only=True)
class LearnedButtonDetector:
    """Detect buttons with a fitted :class:`ButtonModel` (module docstring).

    Parameters
    ----------
    model : ButtonModel or None, default=None
        The fitted parameters; ``None``: the shipped model (:func:`default_model`).
    min_probability : float or None, default=None
        Overrides the model's layout-probability threshold.
    """

    model: ButtonModel | None = None
    min_probability: float | None = None
    _model: ButtonModel = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.min_probability is not None and not 0.0 <= self.min_probability < 1.0:
            raise ConfigError(f"min_probability ({self.min_probability!r}) must be in [0, 1)")
        object.__setattr__(self, "_model", self.model if self.model is not None else default_model())

    @staticmethod
    def work_image(image: ArrayLike, work_px: int) -> tuple[NDArray[np.uint8], FloatArray]:
        """The image stretched to ``work_px`` squared (BGR ``uint8``) and the (sx, sy) scale factors."""
        img = np.asarray(image)
        if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
            img = cv2.cvtColor(_as_grey(img.reshape(img.shape[:2])), cv2.COLOR_GRAY2BGR)
        elif img.ndim == 3 and img.shape[2] in (3, 4) and min(img.shape[:2]) >= 8:
            img = np.ascontiguousarray(img[..., :3])
            if img.dtype != np.uint8:
                img = cv2.cvtColor(_as_grey(img), cv2.COLOR_GRAY2BGR)
        else:
            raise ConfigError(f"image must be grey (H, W) or BGR (H, W, 3) with H, W >= 8, got {img.shape}")
        h, w = img.shape[:2]
        interp = cv2.INTER_AREA if max(h, w) > work_px else cv2.INTER_LINEAR
        work = cv2.resize(img, (work_px, work_px), interpolation=interp)
        return np.asarray(work, np.uint8), np.array([work_px / w, work_px / h])

    def stage_one(self, work: NDArray[np.uint8]) -> StageOne:
        """Steps 2-5 on a work image: candidates, scores, refinement, rescoring, suppression."""
        m = self._model
        grey = cv2.cvtColor(work, cv2.COLOR_BGR2GRAY)
        boxes = propose_boxes(grey)
        if boxes.shape[0] == 0:
            return StageOne(np.empty((0, 4)), np.empty(0))
        ii = integral_channels(work)
        score = m.scorer.predict(box_features(ii, boxes))[:, 0]
        keep = score >= m.candidate_score
        boxes = boxes[keep]
        if boxes.shape[0] == 0:
            return StageOne(np.empty((0, 4)), np.empty(0))
        feats = box_features(ii, boxes)
        refined = refine_boxes(boxes, m.refiner.predict(feats), float(m.work_px))
        ok = (refined[:, 2] - refined[:, 0] >= 3) & (refined[:, 3] - refined[:, 1] >= 3)
        refined = refined[ok]
        rescored = m.scorer.predict(box_features(ii, refined))[:, 0]
        kept = nms_nested(refined, rescored, m.nms_iou, m.nest)
        return StageOne(refined[kept], rescored[kept])

    def layout_probability(self, stage: StageOne) -> FloatArray:
        """Step 6: the layout stage's probability of each stage-one detection."""
        m = self._model
        if stage.boxes.shape[0] == 0:
            return np.empty(0)
        z = layout_features(stage.boxes, stage.scores) @ m.layout_coef + m.layout_intercept
        return 1.0 / (1.0 + np.exp(-z))

    def detect(self, image: ArrayLike, roi_xyxy: ArrayLike | None = None) -> ButtonDetections:
        """Buttons in ``image`` (grey or BGR), searched inside ``roi_xyxy`` (default: all); best first."""
        img = np.asarray(image)
        x0, y0 = 0.0, 0.0
        if roi_xyxy is not None:
            from visnav.vision.buttons import ButtonDetector

            xa, ya, xb, yb = ButtonDetector._roi(img.shape, roi_xyxy)
            img, x0, y0 = img[ya:yb, xa:xb], float(xa), float(ya)
        work, s = self.work_image(img, self._model.work_px)
        stage = self.stage_one(work)
        prob = self.layout_probability(stage)
        thr = self._model.min_probability if self.min_probability is None else self.min_probability
        ok = prob >= thr
        order = np.argsort(-prob[ok], kind="stable")
        boxes = stage.boxes[ok][order] / np.array([s[0], s[1], s[0], s[1]]) + np.array([x0, y0, x0, y0])
        return ButtonDetections(boxes, prob[ok][order], ("learned",) * int(ok.sum()))
