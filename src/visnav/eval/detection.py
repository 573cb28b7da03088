"""Detection scoring: box IoU, greedy one-to-one matching, precision and recall.

A detection is a true positive when it overlaps a not-yet-matched annotated box with IoU >= the
threshold (0.5, the Pascal-VOC rule the elevator issue names). Detections are matched in order of
decreasing score, each to the free annotation it overlaps most (the VOC evaluation's greedy rule).
Boxes are ``(x_min, y_min, x_max, y_max)`` pixels.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError

FloatArray = NDArray[np.float64]

__all__ = [
    "box_iou",
    "bootstrap_interval",
    "match_detections",
    "MatchResult",
    "DetectionCounts",
    "per_image_summary",
    "precision_recall",
    "wilson_interval",
]


def _boxes(b: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(b, dtype=float).reshape(-1, 4)
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} must be finite boxes (N, 4)")
    return a


def box_iou(boxes_a: ArrayLike, boxes_b: ArrayLike) -> FloatArray:
    """Intersection over union of every pair: shape (N, M) for boxes (N, 4) and (M, 4)."""
    a = _boxes(boxes_a, "boxes_a")[:, None, :]
    b = _boxes(boxes_b, "boxes_b")[None, :, :]
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0.0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0.0, None)
    inter = iw * ih
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    union = area_a + area_b - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


@dataclass(frozen=True)
class MatchResult:
    """One image's matching.

    Attributes
    ----------
    detection_match : ndarray of shape (N,), int
        Index of the annotation each detection matched, or -1 (a false positive).
    matched_iou : ndarray of shape (N,)
        IoU of that match (0 for false positives).
    """

    detection_match: NDArray[np.int64]
    matched_iou: FloatArray
    n_truth: int

    @property
    def true_positives(self) -> int:
        return int(np.sum(self.detection_match >= 0))

    @property
    def false_positives(self) -> int:
        return int(np.sum(self.detection_match < 0))

    @property
    def false_negatives(self) -> int:
        return self.n_truth - self.true_positives


def match_detections(
    detections_xyxy: ArrayLike,
    truth_xyxy: ArrayLike,
    scores: ArrayLike | None = None,
    *,
    iou_threshold: float = 0.5,
) -> MatchResult:
    """Greedy one-to-one matching of detections (N, 4) to annotations (M, 4) in decreasing score order."""
    if not (0.0 < iou_threshold <= 1.0):
        raise ConfigError(f"iou_threshold ({iou_threshold!r}) must be in (0, 1]")
    det = _boxes(detections_xyxy, "detections_xyxy")
    gt = _boxes(truth_xyxy, "truth_xyxy")
    s = np.zeros(det.shape[0]) if scores is None else np.asarray(scores, dtype=float).reshape(-1)
    if s.shape[0] != det.shape[0]:
        raise ConfigError(f"scores has {s.shape[0]} entries for {det.shape[0]} detections")
    iou = box_iou(det, gt)
    match = np.full(det.shape[0], -1, dtype=np.int64)
    best = np.zeros(det.shape[0])
    free = np.ones(gt.shape[0], dtype=bool)
    for i in np.argsort(-s, kind="stable"):
        if not free.any():
            break
        cand = np.where(free, iou[i], -1.0)
        j = int(np.argmax(cand))
        if cand[j] >= iou_threshold:
            match[i], best[i], free[j] = j, cand[j], False
    return MatchResult(detection_match=match, matched_iou=best, n_truth=int(gt.shape[0]))


@dataclass(frozen=True)
class DetectionCounts:
    """Totals over a set of images; precision/recall are 1.0 by convention when their denominator is 0."""

    true_positives: int
    false_positives: int
    false_negatives: int

    @property
    def precision(self) -> float:
        d = self.true_positives + self.false_positives
        return self.true_positives / d if d else 1.0

    @property
    def recall(self) -> float:
        d = self.true_positives + self.false_negatives
        return self.true_positives / d if d else 1.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    def to_dict(self) -> dict[str, float | int]:
        return {
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
            "true_positives": self.true_positives,
            "false_positives": self.false_positives,
            "false_negatives": self.false_negatives,
        }


def precision_recall(results: Iterable[MatchResult]) -> DetectionCounts:
    """Sum the matches of several images into TP/FP/FN counts (micro-averaged precision and recall)."""
    tp = fp = fn = 0
    for r in results:
        tp += r.true_positives
        fp += r.false_positives
        fn += r.false_negatives
    return DetectionCounts(true_positives=tp, false_positives=fp, false_negatives=fn)


def wilson_interval(successes: int, trials: int, *, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% for the default ``z``); (0, 1) for 0 trials.

    Wilson (1927), "Probable inference, the law of succession, and statistical inference", JASA 22.
    """
    if trials < 0 or not 0 <= successes <= trials:
        raise ConfigError(f"successes ({successes}) must be in [0, trials ({trials})]")
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * np.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def bootstrap_interval(
    tp: ArrayLike,
    n_det: ArrayLike,
    n_truth: ArrayLike,
    rng: np.random.Generator,
    *,
    n_boot: int = 2000,
    level: float = 0.95,
) -> dict[str, tuple[float, float]]:
    """Percentile intervals of micro precision and recall when the *photos* are resampled with replacement.

    ``tp``, ``n_det``, ``n_truth``: per-photo true positives, detections and annotated boxes (P,). A photo
    is the unit of sampling because detections within a photo are not independent (one panel style).
    """
    t, d, g = (np.asarray(a, float).reshape(-1) for a in (tp, n_det, n_truth))
    if not t.size == d.size == g.size or t.size == 0:
        raise ConfigError("tp, n_det and n_truth must be non-empty arrays of one length")
    idx = rng.integers(0, t.size, size=(n_boot, t.size))
    ts, ds, gs = t[idx].sum(axis=1), d[idx].sum(axis=1), g[idx].sum(axis=1)
    prec = np.where(ds > 0, ts / np.maximum(ds, 1), 1.0)
    rec = np.where(gs > 0, ts / np.maximum(gs, 1), 1.0)
    a = 100 * (1 - level) / 2
    return {
        "precision": (float(np.percentile(prec, a)), float(np.percentile(prec, 100 - a))),
        "recall": (float(np.percentile(rec, a)), float(np.percentile(rec, 100 - a))),
    }


def per_image_summary(
    results: Iterable[MatchResult], rng: np.random.Generator, *, n_boot: int = 2000
) -> dict[str, float | list[float]]:
    """Per-photo precision and recall: mean, 10th percentile, the Wilson intervals of the pooled counts
    and the photo-bootstrap intervals (:func:`bootstrap_interval`)."""
    rs = list(results)
    if not rs:
        raise ConfigError("per_image_summary needs at least one image")
    tp = np.array([r.true_positives for r in rs])
    nd = np.array([r.true_positives + r.false_positives for r in rs])
    ng = np.array([r.n_truth for r in rs])
    p_img = np.where(nd > 0, tp / np.maximum(nd, 1), 1.0)
    r_img = np.where(ng > 0, tp / np.maximum(ng, 1), 1.0)
    boot = bootstrap_interval(tp, nd, ng, rng, n_boot=n_boot)
    return {
        "precision_ci95_wilson": list(wilson_interval(int(tp.sum()), int(nd.sum()))),
        "recall_ci95_wilson": list(wilson_interval(int(tp.sum()), int(ng.sum()))),
        "precision_ci95_bootstrap": list(boot["precision"]),
        "recall_ci95_bootstrap": list(boot["recall"]),
        "per_image_precision_mean": float(p_img.mean()),
        "per_image_recall_mean": float(r_img.mean()),
        "per_image_precision_p10": float(np.percentile(p_img, 10)),
        "per_image_recall_p10": float(np.percentile(r_img, 10)),
    }
