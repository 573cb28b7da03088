"""Task-relevant linear features: the kernel-smoothed risk of Vlassis, Bunschoten and Krose (2001).

The attention paper (seed 000, third paper, "State learning", Eq. 1) learns each mapping matrix
``W_i`` so that the substate ``s = W_i^T vec(I_c)`` carries the most information about the supervised
action ``a``. Following Vlassis et al., this is done by minimising a kernel-smoothed estimate of the
classification risk of a Parzen classifier in the projected space::

    p(a | s_u)  = sum_{v != u, a_v = a} K_h(s_u - s_v) / sum_{v != u} K_h(s_u - s_v)     (Parzen, LOO)
    R(W)        = 1 - (1/N) sum_u p(a_u | s_u)                                          (Eq. 1)

with an isotropic Gaussian kernel ``K_h`` of fixed bandwidth ``h`` and an orthonormal ``W``
(``W^T W = I``: the bandwidth then has a meaning, and ``R`` cannot be lowered by inflating ``W``).
A low risk means the posterior ``p(a | s)`` is peaked on the right action, i.e. a small conditional
entropy ``H(A | S)`` and a large mutual information ``I(S; A) = H(A) - H(A | S)``.

With several extractors, the paper maximises the information of the *product* state
``s_E = (s_1, ..., s_n)``: :class:`JointKernelRiskProjection` minimises ``R`` of ``s_E`` over all
blocks ``W_i`` together (``dR/dW_i = Z_i^T (L S)_i / (N h^2)``, the columns of ``i``), beside the
independent fit of each block by :class:`KernelRiskProjection`.

The analytic gradient (derived here, checked against finite differences in ``tests/test_vlassis.py``)::

    dR/dW = 1/(N h^2) sum_{u,v} M_uv (x_u - x_v)(s_u - s_v)^T = 1/(N h^2) X^T L S,
    M_uv  = P_uv ([a_u = a_v] - p_u),   L = diag(rowsum M + colsum M) - M - M^T,

where ``P_uv`` is the leave-one-out softmax of ``-|s_u - s_v|^2 / 2h^2``. The risk is minimised by
steepest descent on the Stiefel manifold (Riemannian gradient ``G - W sym(W^T G)``, QR retraction,
Armijo backtracking with an adaptive step), "the gradient method" of the paper.

Inputs are first centred and whitened (``n_pca`` leading principal directions), so that every
orthonormal ``W`` gives unit-variance substates and one bandwidth rule (Scott's) fits all data.

References
----------
N. Vlassis, R. Bunschoten, B. Krose, "Learning task-relevant features from robot data", ICRA 2001.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError

FloatArray = NDArray[np.float64]

__all__ = [
    "JointKernelRiskProjection",
    "KernelRiskProjection",
    "kernel_risk",
    "kernel_risk_grad",
    "parzen_log_weights",
    "scott_bandwidth",
]


def scott_bandwidth(n_samples: int, n_dims: int) -> float:
    """Scott's rule for unit-variance data: ``h = N^(-1 / (d + 4))``."""
    return float(n_samples ** (-1.0 / (n_dims + 4)))


def parzen_log_weights(S: FloatArray, bandwidth: float) -> FloatArray:
    """Leave-one-out log kernel weights ``-|s_u - s_v|^2 / 2h^2`` (diagonal ``-inf``), shape (N, N)."""
    sq = np.einsum("ij,ij->i", S, S)
    logk = S @ S.T
    logk *= 2.0
    logk -= sq[:, None]
    logk -= sq[None, :]
    np.minimum(logk, 0.0, out=logk)
    logk *= 1.0 / (2.0 * bandwidth * bandwidth)
    np.fill_diagonal(logk, -np.inf)
    return logk


def _softmax_rows(logk: FloatArray) -> FloatArray:
    """Row-wise softmax, in place."""
    logk -= logk.max(axis=1, keepdims=True)
    np.exp(logk, out=logk)
    logk /= logk.sum(axis=1, keepdims=True)
    return logk


def _posteriors(W: FloatArray, X: FloatArray, same: FloatArray, bandwidth: float):
    S = X @ W
    P = _softmax_rows(parzen_log_weights(S, bandwidth))  # (N, N) rows sum to 1
    p = np.einsum("ij,ij->i", P, same)  # p(a_u | s_u), shape (N,)
    return S, P, p


def _same(y: ArrayLike) -> FloatArray:
    y = np.asarray(y)
    return (y[:, None] == y[None, :]).astype(float)


def kernel_risk(W: ArrayLike, X: ArrayLike, y: ArrayLike, bandwidth: float) -> float:
    """The kernel-smoothed risk ``R(W)`` of Eq. 1 (see module docstring); ``W`` (D, d), ``X`` (N, D)."""
    W = np.asarray(W, dtype=float)
    _, _, p = _posteriors(W, np.asarray(X, dtype=float), _same(y), bandwidth)
    return float(1.0 - p.mean())


def kernel_risk_grad(W: ArrayLike, X: ArrayLike, y: ArrayLike, bandwidth: float) -> tuple[float, FloatArray]:
    """``R(W)`` and its Euclidean gradient ``dR/dW`` of shape (D, d) (module docstring)."""
    return _risk_grad(np.asarray(W, dtype=float), np.asarray(X, dtype=float), _same(y), bandwidth)


def _risk_grad(W: FloatArray, X: FloatArray, same: FloatArray, bandwidth: float) -> tuple[float, FloatArray]:
    risk, dS = _risk_grad_states(X @ W, same, bandwidth)
    return risk, X.T @ dS


def _risk_grad_states(S: FloatArray, same: FloatArray, bandwidth: float) -> tuple[float, FloatArray]:
    """``R`` and ``dR/dS = L S / (N h^2)`` (module docstring) for the states ``S`` (N, d)."""
    P = _softmax_rows(parzen_log_weights(S, bandwidth))
    p = np.einsum("ij,ij->i", P, same)
    M = same - p[:, None]
    M *= P  # M_uv = P_uv ([a_u = a_v] - p_u)
    LS = (M.sum(axis=1) + M.sum(axis=0))[:, None] * S - M @ S - M.T @ S  # L @ S without forming L
    return float(1.0 - p.mean()), LS / (S.shape[0] * bandwidth * bandwidth)


def _retract(W: FloatArray) -> FloatArray:
    """QR retraction onto the Stiefel manifold, sign-fixed so that it is continuous."""
    Q, R = np.linalg.qr(W)
    return Q * np.where(np.diag(R) < 0, -1.0, 1.0)


@dataclass(frozen=True)
class _Whitener:
    mean: FloatArray  # (D,)
    basis: FloatArray  # (D, p): x_white = (x - mean) @ basis


def _whitener(X: FloatArray, n_pca: int | None) -> _Whitener:
    mean = X.mean(axis=0)
    _, sv, vt = np.linalg.svd(X - mean, full_matrices=False)
    var = sv**2 / max(X.shape[0] - 1, 1)
    keep = var > 1e-10 * max(var[0], 1e-300)
    if n_pca is not None:
        keep[n_pca:] = False
    if not keep.any():
        raise ConfigError("X has no variance: every sample is the same")
    return _Whitener(mean, vt[keep].T / np.sqrt(var[keep]))


def _lda_init(Z: FloatArray, y: NDArray[np.int64], d: int, rng: np.random.Generator) -> FloatArray:
    """Fisher directions in whitened space (between-class scatter eigenvectors), filled up at random."""
    classes = np.unique(y)
    means = np.array([Z[y == c].mean(axis=0) for c in classes])
    weights = np.array([(y == c).mean() for c in classes])
    Sb = (means * weights[:, None]).T @ means
    evals, evecs = np.linalg.eigh(Sb)
    order = np.argsort(evals)[::-1]
    n_fisher = min(d, len(classes) - 1)
    W = np.hstack([evecs[:, order[:n_fisher]], rng.standard_normal((Z.shape[1], d - n_fisher))])
    return _retract(W)


def _heldout_losses(
    W: FloatArray, Z_fit: FloatArray, y_fit: NDArray, Z_test: FloatArray, y_test: NDArray, h: float
) -> FloatArray:
    """0-1 loss of the Parzen classifier on each held-out point: ``argmax_a p(a | s_t) != a_t``, the
    posterior from the fitted points' kernels. (The risk ``1 - p(a_t | s_t)`` itself would always
    prefer the smallest bandwidth, whose posteriors are the most peaked.)"""
    S_fit, S_test = Z_fit @ W, Z_test @ W
    d2 = (S_test**2).sum(1)[:, None] + (S_fit**2).sum(1)[None, :] - 2.0 * S_test @ S_fit.T
    logk = -np.maximum(d2, 0.0) / (2.0 * h * h)
    P = _softmax_rows(logk)
    classes = np.unique(y_fit)
    post = P @ (y_fit[:, None] == classes[None, :]).astype(float)
    return (classes[np.argmax(post, axis=1)] != y_test).astype(float)


class KernelRiskProjection:
    """Supervised linear dimension reduction by minimising the kernel-smoothed risk (Eq. 1).

    Parameters
    ----------
    n_components : int, default=2
        Dimension ``d`` of the substate ``s = W^T x``.
    bandwidth : float, None or "holdout", default=None
        Kernel bandwidth ``h`` in whitened units; ``None``: Scott's rule ``N^(-1/(d+4))``;
        ``"holdout"``: a scale of Scott's rule in ``HOLDOUT_SCALES`` chosen on a stratified 25 %
        hold-out by the one-standard-error rule (the largest scale whose held-out Parzen
        classification error is within one standard error of the lowest; a larger ``h``
        regularises small data sets).
    n_pca : int or None, default=None
        Number of leading principal directions kept by the whitening (``None``: all with variance).
    max_iter : int, default=150
        Iterations of the Riemannian gradient method.
    tol : float, default=1e-6
        Stop when an accepted step lowers the risk by less than this.
    max_samples : int, default=2500
        The risk is ``O(N^2)``; larger training sets are subsampled (stratified by chance) to this size.
    init : {"lda", "random"}, default="lda"
        Start from the Fisher directions (then refine) or from a random orthonormal matrix.
    random_state : int or None, default=0

    Attributes
    ----------
    components_ : ndarray of shape (D, d)
        Maps centred raw inputs to substates: ``s = (x - mean_) @ components_``.
    whitening_ : ndarray of shape (D, p)
        ``z = (x - mean_) @ whitening_``; ``components_ = whitening_ @ W_``.
    W_ : ndarray of shape (p, d)
        The orthonormal mapping matrix in whitened space.
    bandwidth_ : float
    risk_ : float
        Final training risk ``R(W)``.
    risk_history_ : list of float
    n_iter_ : int
    """

    HOLDOUT_SCALES: tuple[float, ...] = (1.0, 2.0, 3.0)
    HOLDOUT_MAX_FIT: int = 600

    def __init__(
        self,
        n_components: int = 2,
        *,
        bandwidth: float | str | None = None,
        n_pca: int | None = None,
        max_iter: int = 150,
        tol: float = 1e-6,
        max_samples: int = 2500,
        init: str = "lda",
        random_state: int | None = 0,
    ) -> None:
        self.n_components = n_components
        self.bandwidth = bandwidth
        self.n_pca = n_pca
        self.max_iter = max_iter
        self.tol = tol
        self.max_samples = max_samples
        self.init = init
        self.random_state = random_state

    def _validate(self, X: ArrayLike, y: ArrayLike) -> tuple[FloatArray, NDArray[np.int64]]:
        X = np.asarray(X, dtype=float)
        y = np.asarray(y)
        if X.ndim != 2 or X.shape[0] == 0:
            raise ConfigError(f"X must be a non-empty (N, D) array, got shape {X.shape}")
        if y.shape != (X.shape[0],):
            raise ConfigError(f"y must have shape ({X.shape[0]},), got {y.shape}")
        if not np.all(np.isfinite(X)):
            raise ConfigError("X contains NaN or infinity")
        if len(np.unique(y)) < 2:
            raise ConfigError(f"y has a single class ({y[0]!r}): nothing to discriminate")
        if self.init not in ("lda", "random"):
            raise ConfigError(f"init ({self.init!r}) must be 'lda' or 'random'")
        if not (1 <= self.n_components):
            raise ConfigError(f"n_components ({self.n_components}) must be >= 1")
        return X, np.unique(y, return_inverse=True)[1]

    def fit(self, X: ArrayLike, y: ArrayLike) -> KernelRiskProjection:
        """Learn ``W`` from inputs ``X`` (N, D) and labels ``y`` (N,); returns ``self``."""
        X, y = self._validate(X, y)
        rng = np.random.default_rng(self.random_state)
        if X.shape[0] > self.max_samples:
            idx = np.sort(rng.choice(X.shape[0], self.max_samples, replace=False))
            X, y = X[idx], y[idx]
        wh = _whitener(X, self.n_pca)
        Z = (X - wh.mean) @ wh.basis
        d = self.n_components
        if d > Z.shape[1]:
            raise ConfigError(f"n_components ({d}) must be <= the data's rank ({Z.shape[1]})")
        W0 = _lda_init(Z, y, d, rng) if self.init == "lda" else _retract(rng.standard_normal((Z.shape[1], d)))
        h = self._bandwidth(Z, y, W0, rng)
        W, history = _stiefel_descent(W0, Z, y, h, self.max_iter, self.tol)
        self.W_ = W
        self.mean_ = wh.mean
        self.whitening_ = wh.basis
        self.components_ = wh.basis @ W
        self.bandwidth_ = float(h)
        self.risk_history_ = history
        self.risk_ = history[-1]
        self.n_iter_ = len(history) - 1
        return self

    def _bandwidth(
        self, Z: FloatArray, y: NDArray[np.int64], W0: FloatArray, rng: np.random.Generator
    ) -> float:
        scott = scott_bandwidth(Z.shape[0], self.n_components)
        if self.bandwidth is None:
            return scott
        if self.bandwidth == "holdout":
            return self._holdout_bandwidth(Z, y, W0, scott, rng)
        if isinstance(self.bandwidth, str) or not self.bandwidth > 0:
            raise ConfigError(f"bandwidth ({self.bandwidth!r}) must be > 0, None or 'holdout'")
        return float(self.bandwidth)

    def _holdout_bandwidth(
        self, Z: FloatArray, y: NDArray[np.int64], W0: FloatArray, scott: float, rng: np.random.Generator
    ) -> float:
        """Pick ``h`` in ``HOLDOUT_SCALES * scott``: fit on 75 % of the data (at most
        ``HOLDOUT_MAX_FIT`` points, Scott's rule at that size), score the kernel risk of the other
        25 % (0-1 loss of the Parzen classifier), keep the largest scale within one standard error
        of the lowest held-out error (Breiman et al. 1984, the one-SE rule)."""
        test = np.zeros(len(y), bool)
        for c in np.unique(y):
            members = np.flatnonzero(y == c)
            test[rng.choice(members, max(1, len(members) // 4), replace=False)] = True
        fit = np.flatnonzero(~test)
        if len(fit) > self.HOLDOUT_MAX_FIT:
            fit = np.sort(rng.choice(fit, self.HOLDOUT_MAX_FIT, replace=False))
        scott_fit = scott_bandwidth(len(fit), self.n_components)
        losses = []
        for scale in self.HOLDOUT_SCALES:
            h = scale * scott_fit
            W, _ = _stiefel_descent(W0, Z[fit], y[fit], h, min(self.max_iter, 60), self.tol)
            losses.append(_heldout_losses(W, Z[fit], y[fit], Z[test], y[test], h))
        means = np.array([loss.mean() for loss in losses])
        k = int(np.argmin(means))
        se = losses[k].std(ddof=1) / np.sqrt(len(losses[k])) if len(losses[k]) > 1 else 0.0
        # one-standard-error rule: the smoothest bandwidth whose risk is within one SE of the best
        ok = np.flatnonzero(means <= means[k] + se)
        return float(self.HOLDOUT_SCALES[int(ok.max())] * scott)

    def transform(self, X: ArrayLike) -> FloatArray:
        """Substates ``s = W^T x`` (whitened), shape (N, d)."""
        if not hasattr(self, "components_"):
            raise ConfigError("KernelRiskProjection is not fitted: call fit(X, y) first")
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.mean_.shape[0]:
            raise ConfigError(f"X must have shape (N, {self.mean_.shape[0]}), got {X.shape}")
        return (X - self.mean_) @ self.components_

    def fit_transform(self, X: ArrayLike, y: ArrayLike) -> FloatArray:
        return self.fit(X, y).transform(X)


def _stiefel_descent(
    W: FloatArray, Z: FloatArray, y: NDArray[np.int64], h: float, max_iter: int, tol: float
) -> tuple[FloatArray, list[float]]:
    """Riemannian steepest descent of ``R(W)`` on one Stiefel manifold (:func:`_block_descent`)."""
    Ws, history = _block_descent([W], [Z], y, h, max_iter, tol)
    return Ws[0], history


def _block_descent(
    Ws: list[FloatArray], Zs: list[FloatArray], y: NDArray[np.int64], h: float, max_iter: int, tol: float
) -> tuple[list[FloatArray], list[float]]:
    """Steepest descent of the risk of the product state ``S = [Z_1 W_1, ..., Z_n W_n]`` on the
    product of Stiefel manifolds: unit-norm direction (the Riemannian gradients of all blocks
    together), QR retraction of each block, Armijo backtracking.

    The step ``t`` (the Frobenius length of the move before retraction) grows by 1.5 after an
    accepted step and halves on a rejected one; the descent stops after ``max_iter`` iterations,
    when ``t < 1e-4``, or after three accepted steps in a row each gaining less than ``tol``.
    """
    same = _same(y)
    cols = np.cumsum([0] + [W.shape[1] for W in Ws])

    def evaluate(blocks: list[FloatArray]) -> tuple[float, list[FloatArray]]:
        S = np.hstack([Z @ W for Z, W in zip(Zs, blocks, strict=True)])
        risk, dS = _risk_grad_states(S, same, h)
        return risk, [Z.T @ dS[:, cols[i] : cols[i + 1]] for i, Z in enumerate(Zs)]

    risk, G = evaluate(Ws)
    history = [risk]
    step, small = 0.3, 0
    for _ in range(max_iter):
        rgrad = [g - W @ (0.5 * (W.T @ g + g.T @ W)) for W, g in zip(Ws, G, strict=True)]
        gnorm = float(np.sqrt(sum(np.sum(r * r) for r in rgrad)))
        if gnorm < 1e-12:
            break
        while step >= 1e-4:
            W_new = [_retract(W - (step / gnorm) * r) for W, r in zip(Ws, rgrad, strict=True)]
            risk_new, G_new = evaluate(W_new)
            if risk_new <= risk - 1e-4 * step * gnorm:
                break
            step *= 0.5
        if step < 1e-4:
            break
        small = small + 1 if risk - risk_new < tol else 0
        Ws, risk, G = W_new, risk_new, G_new
        history.append(risk)
        step *= 1.5
        if small >= 3:
            break
    return Ws, history


class JointKernelRiskProjection:
    """Mapping matrices ``W_1 .. W_n`` learnt together on the product state (the paper's Eq. 1).

    The attention paper learns each ``W_i`` "by maximizing the information gain of s_E (direct
    product of s_1, ..., s_n) with respect to the supervised action": here the kernel-smoothed risk
    ``R`` of the Parzen classifier on ``s_E = (W_1^T z_1, ..., W_n^T z_n)`` (``z_i`` the whitened
    output of extractor ``i``) is minimised over all blocks at once, each ``W_i`` kept orthonormal
    (the gradient of block ``i`` is ``Z_i^T (L S)_i / (N h^2)``, module docstring). The bandwidth is
    Scott's rule for the joint dimension ``sum d_i``. It starts from independent fits
    (:class:`KernelRiskProjection` of each block), so it refines what they learnt: a block may give
    up what another block already carries for information the others lack.

    Parameters
    ----------
    n_components : int, default=2
        ``d_i`` of every block.
    max_iter : int, default=60
    tol : float, default=1e-6
    max_samples : int, default=1200
        Instances used (the risk is ``O(N^2)``), drawn at random.
    independent_iter : int, default=40
        Iterations of each block's independent fit (the starting point).
    random_state : int or None, default=0

    Attributes
    ----------
    means_ : list of ndarray (D_i,)
    components_ : list of ndarray (D_i, d_i)
        ``s_i = (x_i - means_[i]) @ components_[i]``.
    independent_ : list of KernelRiskProjection
        The starting fits (their ``components_`` are the independent mapping matrices).
    bandwidth_ : float
    risk_, risk_history_, n_iter_
        The joint risk, from the independent start (``risk_history_[0]``) to the end.
    """

    def __init__(
        self,
        n_components: int = 2,
        *,
        max_iter: int = 60,
        tol: float = 1e-6,
        max_samples: int = 1200,
        independent_iter: int = 40,
        random_state: int | None = 0,
    ) -> None:
        self.n_components = n_components
        self.max_iter = max_iter
        self.tol = tol
        self.max_samples = max_samples
        self.independent_iter = independent_iter
        self.random_state = random_state

    def fit(self, Xs: list[ArrayLike], y: ArrayLike) -> JointKernelRiskProjection:
        """Learn the blocks from the outputs ``Xs[i]`` (N, D_i) of every extractor and labels ``y``."""
        if len(Xs) == 0:
            raise ConfigError("Xs is empty: no extractor outputs to map")
        arrays = [np.asarray(X, dtype=float) for X in Xs]
        n = arrays[0].shape[0]
        if any(X.ndim != 2 or X.shape[0] != n for X in arrays):
            raise ConfigError(f"every X must be (N={n}, D_i), got {[X.shape for X in arrays]}")
        rng = np.random.default_rng(self.random_state)
        idx = (
            np.sort(rng.choice(n, self.max_samples, replace=False)) if n > self.max_samples else np.arange(n)
        )
        y_all = np.asarray(y)
        fits = [
            KernelRiskProjection(
                self.n_components,
                max_iter=self.independent_iter,
                tol=self.tol,
                max_samples=len(idx),
                random_state=None if self.random_state is None else self.random_state + i,
            ).fit(X[idx], y_all[idx])
            for i, X in enumerate(arrays)
        ]
        labels = np.unique(y_all[idx], return_inverse=True)[1]
        Zs = [(X[idx] - f.mean_) @ f.whitening_ for X, f in zip(arrays, fits, strict=True)]
        h = scott_bandwidth(len(idx), self.n_components * len(arrays))
        Ws, history = _block_descent([f.W_ for f in fits], Zs, labels, h, self.max_iter, self.tol)
        self.independent_ = fits
        self.means_ = [f.mean_ for f in fits]
        self.components_ = [f.whitening_ @ W for f, W in zip(fits, Ws, strict=True)]
        self.bandwidth_ = float(h)
        self.risk_history_ = history
        self.risk_ = history[-1]
        self.n_iter_ = len(history) - 1
        return self

    def transform(self, Xs: list[ArrayLike]) -> list[FloatArray]:
        """The substates ``s_i`` (N, d_i) of every block."""
        if not hasattr(self, "components_"):
            raise ConfigError("JointKernelRiskProjection is not fitted: call fit(Xs, y) first")
        if len(Xs) != len(self.components_):
            raise ConfigError(f"expected {len(self.components_)} blocks, got {len(Xs)}")
        return [
            (np.asarray(X, dtype=float) - m) @ c
            for X, m, c in zip(Xs, self.means_, self.components_, strict=True)
        ]
