"""What extractor selection is compared with: the greedy fixed set and a classifier on all outputs.

* :func:`subset_agreement` / :func:`greedy_subsets`: the offline accuracy of the Parzen posterior
  (the selector's, :class:`~visnav.attention.selector.AttentionSelector` with ``mode="subset"``) on
  validation instances for a fixed set of extractors, and forward selection of that set by this
  accuracy (the set of size 1 is "the single best extractor"). Validation instances are
  supervised episodes not used to learn the model.
* :class:`LogisticPolicy`: scikit-learn's logistic regression on the standardised outputs
  ``vec(I_c)`` of every extractor (no mapping matrices, no selection), as a policy with the same
  ``step`` interface and timing as the selector.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from visnav.attention.extractors import FeatureExtractor, check_images
from visnav.attention.model import AttentionModel, TrainingData
from visnav.attention.selector import AttentionSelector, StepResult, entropy
from visnav.errors import ConfigError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["LogisticPolicy", "calibrate_bandwidths", "greedy_subsets", "subset_agreement"]


def _raw_log_kernels(model: AttentionModel, val_states: list[FloatArray]) -> list[FloatArray]:
    """Per extractor, ``-|s_i^v - s_i^u|^2 / 2 h_i^2`` of validation ``v`` against instances ``u``."""
    out = []
    for i, sv in enumerate(val_states):
        su = model.states[i]
        d2 = (sv**2).sum(1)[:, None] + (su**2).sum(1)[None, :] - 2.0 * sv @ su.T
        out.append(-np.maximum(d2, 0.0) / (2.0 * model.bandwidths[i] ** 2))
    return out


def subset_agreement(
    selector: AttentionSelector, raw: list[FloatArray], val_actions: IntArray, subset: Sequence[int]
) -> float:
    """Fraction of validation actions that ``argmax P_U(a | s_subset)`` reproduces (``raw``: the
    per-extractor log kernels of :func:`greedy_subsets`)."""
    logk = sum(raw[i] for i in subset) / selector._joint_scale(len(subset)) ** 2
    w = np.exp(logk - logk.max(axis=1, keepdims=True))  # (V, N)
    sw = w.sum(axis=1)
    n_eff = sw * sw / np.einsum("vn,vn->v", w, w)
    prior = selector._onehot.mean(axis=0)
    p = selector._tempered(w @ selector._onehot, sw, n_eff, prior)
    return float(np.mean(np.argmax(p, axis=1) == np.asarray(val_actions)))


def calibrate_bandwidths(
    model: AttentionModel,
    val_features: list[FloatArray],
    val_actions: IntArray,
    *,
    scales: Sequence[float] = (1.0, 1.5, 2.0, 3.0, 4.0),
    prior_weight: float = 2.0,
) -> tuple[AttentionModel, FloatArray]:
    """Each extractor's kernel bandwidth scaled by the factor of ``scales`` whose posterior
    ``P_U(a | s_i)`` (the selector's, one extractor) has the least log loss on the validation
    instances. The mapping matrices are fitted on the training instances themselves, which makes
    their posteriors over-confident on new images; the entropy threshold needs calibrated ones.

    Returns a copy of the model with the new bandwidths, and the chosen scales (n,)."""
    from dataclasses import replace

    if not scales or min(scales) <= 0:
        raise ConfigError(f"scales ({scales!r}) must be positive numbers")
    val_states = [model.map_features(i, X) for i, X in enumerate(val_features)]
    selector = AttentionSelector(model, mode="all", prior_weight=prior_weight)
    raw = _raw_log_kernels(model, val_states)
    y = np.asarray(val_actions)
    prior = selector._onehot.mean(axis=0)
    chosen = np.ones(model.n_extractors)
    for i, r in enumerate(raw):
        losses = []
        for scale in scales:
            logk = r / scale**2
            w = np.exp(logk - logk.max(axis=1, keepdims=True))
            sw = w.sum(axis=1)
            n_eff = sw * sw / np.einsum("vn,vn->v", w, w)
            p = selector._tempered(w @ selector._onehot, sw, n_eff, prior)
            losses.append(-np.mean(np.log(np.maximum(p[np.arange(len(y)), y], 1e-12))))
        chosen[i] = scales[int(np.argmin(losses))]
    return replace(model, bandwidths=model.bandwidths * chosen), chosen


def greedy_subsets(
    model: AttentionModel,
    val_features: list[FloatArray],
    val_actions: IntArray,
    max_size: int,
    *,
    prior_weight: float = 2.0,
) -> tuple[list[int], list[float]]:
    """Forward selection by validation accuracy: returns the order ``[i_1, i_2, ...]`` (the first
    ``k`` form the greedy set of size ``k``) and the accuracy of each prefix.

    ``val_features``: every extractor's ``vec(I_c)`` of the validation instances, (V, D_i) each.
    """
    n = model.n_extractors
    if len(val_features) != n:
        raise ConfigError(f"val_features has {len(val_features)} blocks, the model {n} extractors")
    if not 1 <= max_size <= n:
        raise ConfigError(f"max_size ({max_size}) must be in [1, {n}]")
    selector = AttentionSelector(model, mode="all", prior_weight=prior_weight)
    raw = _raw_log_kernels(model, [model.map_features(i, X) for i, X in enumerate(val_features)])
    order: list[int] = []
    scores: list[float] = []
    for _ in range(max_size):
        rest = [i for i in range(n) if i not in order]
        acc = [subset_agreement(selector, raw, val_actions, order + [c]) for c in rest]
        best = int(np.argmax(acc))  # ties: the lower index
        order.append(rest[best])
        scores.append(float(acc[best]))
    return order, scores


class LogisticPolicy:
    """Multinomial logistic regression on the standardised outputs of all extractors.

    Parameters
    ----------
    extractors : sequence of FeatureExtractor
    C : float, default=1.0
        Inverse L2 regularisation (scikit-learn's ``C``).
    max_iter : int, default=2000
    n_actions : int, default=4

    Attributes
    ----------
    pipeline_ : sklearn Pipeline (StandardScaler, LogisticRegression)
    """

    def __init__(
        self,
        extractors: Sequence[FeatureExtractor],
        *,
        C: float = 1.0,
        max_iter: int = 2000,
        n_actions: int = 4,
    ) -> None:
        self.extractors = list(extractors)
        self.C = C
        self.max_iter = max_iter
        self.n_actions = n_actions

    def fit(self, data: TrainingData) -> LogisticPolicy:
        """Learn from the features of every extractor (:class:`~visnav.attention.model.TrainingData`)."""
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        if len(data.features) != len(self.extractors):
            raise ConfigError(
                f"data has {len(data.features)} blocks, the policy {len(self.extractors)} extractors"
            )
        if not self.C > 0:
            raise ConfigError(f"C ({self.C!r}) must be > 0")
        self.pipeline_ = make_pipeline(
            StandardScaler(), LogisticRegression(C=self.C, max_iter=self.max_iter)
        ).fit(np.hstack(data.features), data.actions)
        self.image_shape_ = data.image_shape
        return self

    def score(self, features: list[FloatArray], actions: IntArray) -> float:
        """Accuracy on instances whose extractor outputs are given."""
        return float(self.pipeline_.score(np.hstack(features), actions))

    def reset(self) -> None:
        """Nothing to forget (no history)."""

    def step(self, image: NDArray[np.uint8]) -> StepResult:
        """Compute every extractor on ``image`` (H, W) uint8 and act with the most probable action."""
        if not hasattr(self, "pipeline_"):
            raise ConfigError("LogisticPolicy is not fitted: call fit(data) first")
        t0 = time.thread_time()
        image = check_images(image, self.image_shape_)[0]
        parts, seconds = [], []
        for f in self.extractors:
            t = time.thread_time()
            parts.append(f.compress(image))
            seconds.append(time.thread_time() - t)
        proba = self.pipeline_.predict_proba(np.concatenate(parts)[None, :])[0]
        p = np.zeros(self.n_actions)
        p[self.pipeline_.classes_] = proba
        n = len(self.extractors)
        return StepResult(
            int(np.argmax(p)),
            p,
            tuple(range(n)),
            (entropy(p),),
            0,
            True,
            tuple(seconds),
            time.thread_time() - t0,
        )

    def __call__(self, image: NDArray[np.uint8]) -> int:
        return self.step(image).action
