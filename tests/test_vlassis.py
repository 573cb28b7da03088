"""Kernel-smoothed risk of Vlassis et al. (2001): gradient vs finite differences, learning, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import check_grad
from sklearn.datasets import load_wine
from sklearn.decomposition import PCA
from sklearn.model_selection import StratifiedKFold, cross_val_score
from sklearn.neighbors import KNeighborsClassifier
from sklearn.preprocessing import StandardScaler

from visnav.attention.vlassis import KernelRiskProjection, kernel_risk, kernel_risk_grad
from visnav.errors import ConfigError


def _blobs(rng, n=60, d=6):
    y = rng.integers(0, 3, n)
    X = rng.standard_normal((n, d))
    X[:, 0] += 2.0 * y  # the class lives along axis 0 only
    return X, y


def test_gradient_matches_finite_differences(rng):
    X, y = _blobs(rng)
    W0 = np.linalg.qr(rng.standard_normal((6, 2)))[0]

    def f(w):
        return kernel_risk(w.reshape(6, 2), X, y, 0.7)

    def g(w):
        return kernel_risk_grad(w.reshape(6, 2), X, y, 0.7)[1].ravel()

    err = check_grad(f, g, W0.ravel(), epsilon=1e-6)
    assert err < 1e-6 * max(1.0, np.linalg.norm(g(W0.ravel())))
    # and by our own central differences, one entry at a time
    grad = g(W0.ravel())
    for k in (0, 5, 11):
        e = np.zeros(12)
        e[k] = 1e-5
        fd = (f(W0.ravel() + e) - f(W0.ravel() - e)) / 2e-5
        assert fd == pytest.approx(grad[k], rel=1e-4, abs=1e-8)


def test_risk_value_by_hand():
    # two points per class far apart: leave-one-out posterior of the right class is ~1
    X = np.array([[0.0, 0.0], [0.1, 0.0], [5.0, 0.0], [5.1, 0.0]])
    y = np.array([0, 0, 1, 1])
    assert kernel_risk(np.eye(2)[:, :1], X, y, 0.5) == pytest.approx(0.0, abs=1e-12)
    # the same points projected on the irrelevant axis: all at 0, posterior of own class = 1/3
    assert kernel_risk(np.eye(2)[:, 1:], X, y, 0.5) == pytest.approx(2.0 / 3.0)


def test_fit_finds_the_informative_axis_and_stays_orthonormal(rng):
    X, y = _blobs(rng, n=150)
    m = KernelRiskProjection(2, init="random", random_state=1).fit(X, y)
    assert np.allclose(m.W_.T @ m.W_, np.eye(2), atol=1e-10)
    assert m.risk_ < m.risk_history_[0]
    assert all(b <= a + 1e-12 for a, b in zip(m.risk_history_, m.risk_history_[1:], strict=False))
    s = m.transform(X)
    # the substate separates the classes: class means are ordered along some direction
    corr = max(abs(np.corrcoef(s[:, k], X[:, 0])[0, 1]) for k in range(2))
    assert corr > 0.8


def test_beats_pca_on_wine_fixed_seed():
    """The ordering of benchmarks/attention_sklearn.py on one case: wine reduced to 5 dimensions,
    k-NN (k=5), stratified 5-fold CV with seed 0: Vlassis > PCA and within 3 points of NCA
    (here with Scott's bandwidth, cheaper than the benchmark's hold-out choice)."""
    from sklearn.base import BaseEstimator, TransformerMixin
    from sklearn.neighbors import NeighborhoodComponentsAnalysis
    from sklearn.pipeline import make_pipeline

    class Vlassis(TransformerMixin, BaseEstimator):
        def fit(self, X, y):
            self.m_ = KernelRiskProjection(5, random_state=0).fit(X, y)
            return self

        def transform(self, X):
            return self.m_.transform(X)

    X, y = load_wine(return_X_y=True)
    cv = StratifiedKFold(n_splits=5, shuffle=True, random_state=0)

    def acc(reducer):
        pipe = make_pipeline(StandardScaler(), reducer, KNeighborsClassifier(n_neighbors=5))
        return cross_val_score(pipe, X, y, cv=cv).mean()

    ours = acc(Vlassis())
    assert ours > acc(PCA(n_components=5, random_state=0))
    assert ours > acc(NeighborhoodComponentsAnalysis(n_components=5, random_state=0, max_iter=100)) - 0.03


def test_errors():
    X = np.zeros((10, 3))
    with pytest.raises(ConfigError, match="single class"):
        KernelRiskProjection().fit(np.random.default_rng(0).standard_normal((10, 3)), np.zeros(10))
    with pytest.raises(ConfigError, match="no variance"):
        KernelRiskProjection().fit(X, np.arange(10) % 2)
    with pytest.raises(ConfigError, match="shape"):
        KernelRiskProjection().fit(np.ones((10, 3)), np.zeros(4))
    with pytest.raises(ConfigError, match="not fitted"):
        KernelRiskProjection().transform(X)


def test_state_gradient_matches_finite_differences(rng):
    """dR/dS (the block gradients of the joint fit are Z_i^T of its columns) by central differences."""
    from visnav.attention.vlassis import _risk_grad_states, _same

    S = rng.standard_normal((30, 4))
    y = rng.integers(0, 3, 30)
    risk, dS = _risk_grad_states(S, _same(y), 0.8)
    for u, j in ((0, 0), (7, 3), (29, 1)):
        e = np.zeros_like(S)
        e[u, j] = 1e-6
        fd = (_risk_grad_states(S + e, _same(y), 0.8)[0] - _risk_grad_states(S - e, _same(y), 0.8)[0]) / 2e-6
        assert fd == pytest.approx(dS[u, j], rel=1e-4, abs=1e-9)
    assert risk == pytest.approx(kernel_risk(np.eye(4), S, y, 0.8))


def test_joint_fit_lowers_the_product_state_risk(rng):
    """Two blocks that each see half of the class: the joint fit starts from the independent fits
    and lowers the risk of the product state, every block staying orthonormal."""
    from scipy.linalg import block_diag

    from visnav.attention.vlassis import JointKernelRiskProjection, scott_bandwidth

    n = 160
    y = rng.integers(0, 4, n)
    X1 = rng.standard_normal((n, 5))
    X2 = rng.standard_normal((n, 5))
    X1[:, 0] += 1.5 * (y % 2)  # block 1 sees the low bit
    X2[:, 0] += 1.5 * (y // 2)  # block 2 the high bit
    X1[:, 1] += 1.0 * (y // 2)  # and block 1 a weaker view of the high bit
    joint = JointKernelRiskProjection(1, max_iter=30, independent_iter=30, random_state=0).fit([X1, X2], y)
    assert joint.risk_ <= joint.risk_history_[0]
    assert all(b <= a + 1e-12 for a, b in zip(joint.risk_history_, joint.risk_history_[1:], strict=False))
    # the two above hold by the line search even without a step: the fit must also have moved
    assert joint.n_iter_ > 0 and joint.risk_ < joint.risk_history_[0] - 1e-4
    Ws = [
        np.linalg.lstsq(f.whitening_, c, rcond=None)[0]
        for f, c in zip(joint.independent_, joint.components_, strict=True)
    ]
    for W in Ws:
        assert np.allclose(W.T @ W, np.eye(1), atol=1e-8)
    # the final risk is that of the block-diagonal map on the whitened inputs
    Z = np.hstack([(X - f.mean_) @ f.whitening_ for X, f in zip([X1, X2], joint.independent_, strict=True)])
    h = scott_bandwidth(n, 2)
    assert joint.bandwidth_ == pytest.approx(h)
    assert kernel_risk(block_diag(*Ws), Z, y, h) == pytest.approx(joint.risk_, abs=1e-9)
    s1, s2 = joint.transform([X1, X2])
    assert s1.shape == (n, 1) and s2.shape == (n, 1)
    with pytest.raises(ConfigError, match="blocks"):
        joint.transform([X1])
