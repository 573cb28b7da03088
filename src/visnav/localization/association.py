"""Joint data association for rough-map localisation: iterated EKF + joint compatibility (JCBB).

With the paper's wide prior (10 m, 10 m, 10 deg) nearest-neighbour matching of one wall at a time is
unreliable: the walls of another building often fit an observation individually, and the linearised
innovation covariance is poor at 10 degrees of heading error. Here every observation of a frame is
associated at once:

* :func:`iterated_update`: the iterated EKF (Gauss-Newton on the MAP cost, Bell & Cathey 1993) of a
  set of pairings ``(z_i, model_i)`` on a small dense state: the robot pose plus the offset blocks of
  the buildings involved. At the converged point ``x*`` it returns the joint Mahalanobis distance
  ``D^2 = r^T S^-1 r`` of the linearised problem, ``r = z - h(x*) - H (x0 - x*)`` (for linear models
  this is exactly the joint NIS of Neira & Tardos 2001, Eq. 4), so ``D^2 ~ chi2(sum m_i)`` when all
  pairings are right.
* :func:`jcbb`: joint compatibility branch and bound (Neira & Tardos 2001): the association with the
  most pairings whose ``D^2`` passes the chi-square gate, ties broken by the smallest ``D^2``; every
  node is re-solved by the iterated EKF from the prior (warm-started), so the test does not depend on
  linearising at a prior mean 10 m away.
* :class:`LinearizedModel`: a model frozen at ``x*``; feeding the chosen pairings through
  :meth:`visnav.estimation.EKF.update` with these models gives exactly the iterated-EKF posterior
  (sequential linear updates equal the batch update).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import NDArray

from visnav.estimation.ekf import chi2_gate
from visnav.estimation.models import MeasurementModel
from visnav.geometry import wrap_angle

FloatArray = NDArray[np.float64]

__all__ = ["IteratedResult", "JointHypothesis", "LinearizedModel", "Pairing", "iterated_update", "jcbb"]


@dataclass(frozen=True)
class Pairing:
    """Observation ``obs`` (an index) paired with a map feature, seen through building ``building``."""

    obs: int
    feature_id: int
    building: int
    z: FloatArray
    make: Callable[[FloatArray], MeasurementModel]
    kind: str = ""


@dataclass(frozen=True)
class IteratedResult:
    """The iterated-EKF solution of a set of pairings on a dense sub-state."""

    x: FloatArray
    P: FloatArray
    d2: float
    dof: int
    converged: bool


@dataclass(frozen=True)
class LinearizedModel:
    """``h(x) ~ h(x*) + H_r (x_r - x_r*) + H_l (l - l*)``, noise ``R`` taken at ``x*``."""

    base: MeasurementModel
    robot0: FloatArray
    landmark0: FloatArray
    z0: FloatArray
    H_r: FloatArray
    H_l: FloatArray
    R: FloatArray

    @classmethod
    def at(cls, base: MeasurementModel, robot: FloatArray, landmark: FloatArray) -> LinearizedModel:
        H_r, H_l = base.jacobians(robot, landmark)
        return cls(
            base, robot.copy(), landmark.copy(), base.predict(robot, landmark), H_r, H_l, base.noise_cov()
        )

    @property
    def dim(self) -> int:
        return self.base.dim

    @property
    def landmark_dim(self) -> int:
        return self.base.landmark_dim

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        dr = np.asarray(robot, dtype=float) - self.robot0
        dr[2] = wrap_angle(dr[2])
        lm = self.landmark0 if landmark is None else np.asarray(landmark, dtype=float)
        return self.z0 + self.H_r @ dr + self.H_l @ (lm - self.landmark0)

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        return self.H_r, self.H_l

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        return self.base.residual(z, z_pred)

    def noise_cov(self) -> FloatArray:
        return self.R


def _stack(
    x: FloatArray, slots: dict[int, int], pairs: Sequence[Pairing]
) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """``(nu, H, R)`` of all pairings linearised at ``x`` (None if a model is undefined there)."""
    n = x.size
    nus, Hs, Rs = [], [], []
    robot = x[:3]
    for p in pairs:
        s = slots[p.building]
        lm = x[s : s + 3]
        model = p.make(robot)
        try:
            h = model.predict(robot, lm)
            H_r, H_l = model.jacobians(robot, lm)
            R_i = model.noise_cov()
        except ValueError:
            return None
        H = np.zeros((model.dim, n))
        H[:, :3] = H_r
        H[:, s : s + 3] = H_l
        nus.append(model.residual(p.z, h))
        Hs.append(H)
        Rs.append(R_i)
    m = sum(r.shape[0] for r in Rs)
    R = np.zeros((m, m))
    k = 0
    for r in Rs:
        R[k : k + r.shape[0], k : k + r.shape[0]] = r
        k += r.shape[0]
    return np.concatenate(nus), np.vstack(Hs), R


def _map_cost(
    x: FloatArray,
    x0: FloatArray,
    L0: FloatArray,
    slots: dict[int, int],
    pairs: Sequence[Pairing],
    R_fixed: FloatArray | None = None,
) -> tuple[float, tuple | None]:
    """MAP cost ``(x - x0)^T P0^-1 (x - x0) + nu^T R^-1 nu`` and the stacked linearisation at ``x``.

    ``R_fixed``: the noise of the current iterate (Gauss-Newton holds ``R`` fixed; the map-error part
    of a wall's ``R`` depends on the pose, and letting it vary would make the step look uphill)."""
    st = _stack(x, slots, pairs)
    if st is None:
        return np.inf, None
    nu, _, R = st
    R = R if R_fixed is None else R_fixed
    dx = x - x0
    dx[2] = wrap_angle(dx[2])
    a = np.linalg.solve(L0, dx)
    try:
        b = np.linalg.solve(np.linalg.cholesky(R), nu)
    except np.linalg.LinAlgError:
        return np.inf, None
    return float(a @ a + b @ b), st


def iterated_update(
    x0: FloatArray,
    P0: FloatArray,
    slots: dict[int, int],
    pairs: Sequence[Pairing],
    *,
    x_init: FloatArray | None = None,
    max_iter: int = 10,
    tol: float = 1e-5,
) -> IteratedResult | None:
    """Iterated EKF: ``x_{i+1} = x0 + K_i (z - h(x_i) - H_i (x0 - x_i))``, ``K_i = P0 H_i^T S_i^-1``.

    Each Gauss-Newton step is halved (up to 6 times) until the MAP cost decreases, which keeps the
    iteration from running away when a 10-degree heading error makes the first linearisation poor.
    ``slots`` maps a building index to the first row of its offset block in ``x0``. Returns None when
    a model is undefined at every tried iterate or ``S`` is singular.

    Only the robot and the buildings the pairings observe enter the iteration (the marginal of the other
    blocks is not needed for their posterior or for ``D^2``); the other blocks of the returned mean are
    moved by their Gaussian conditional on the solved ones, and their covariance is left at the prior.
    """
    involved = sorted({slots[p.building] for p in pairs})
    if 3 + 3 * len(involved) < x0.size:
        idx = np.concatenate([np.arange(3)] + [np.arange(s, s + 3) for s in involved])
        sub_slots = {b: 3 + 3 * involved.index(s) for b, s in slots.items() if s in involved}
        r = iterated_update(x0[idx], P0[np.ix_(idx, idx)], sub_slots, pairs,
                            x_init=None if x_init is None else x_init[idx], max_iter=max_iter, tol=tol)
        if r is None:
            return None
        x = x0.copy()
        dx = r.x - x0[idx]
        dx[2] = wrap_angle(dx[2])
        try:
            x += P0[:, idx] @ np.linalg.solve(P0[np.ix_(idx, idx)], dx)
        except np.linalg.LinAlgError:
            pass
        x[idx] = r.x
        P = P0.copy()
        P[np.ix_(idx, idx)] = r.P
        return IteratedResult(x, P, r.d2, r.dof, r.converged)
    try:
        L0 = cast(FloatArray, np.linalg.cholesky(P0))
    except np.linalg.LinAlgError:
        return None
    x = (x0 if x_init is None else x_init).copy()
    cost, st = _map_cost(x, x0, L0, slots, pairs)
    if st is None and x_init is not None:
        x = x0.copy()
        cost, st = _map_cost(x, x0, L0, slots, pairs)
    if st is None:
        return None
    converged = False
    d2, P = np.inf, P0
    for _ in range(max_iter):
        nu, H, R = st
        dx0 = x0 - x
        dx0[2] = wrap_angle(dx0[2])
        r = nu - H @ dx0
        PHt = P0 @ H.T
        S = H @ PHt + R
        try:
            c = np.linalg.cholesky(0.5 * (S + S.T))
        except np.linalg.LinAlgError:
            return None
        w = np.linalg.solve(c, r)
        d2 = float(w @ w)
        K = np.linalg.solve(c.T, np.linalg.solve(c, PHt.T)).T
        P = P0 - K @ PHt.T
        step = x0 + K @ r - x
        step[2] = wrap_angle(step[2])
        if float(np.abs(step).max()) < tol:
            converged = True
            break
        for _half in range(7):
            x_new = x + step
            x_new[2] = wrap_angle(x_new[2])
            cost_new, st_new = _map_cost(x_new, x0, L0, slots, pairs, R)
            if st_new is not None and cost_new <= cost + 1e-9:
                cost_new, _ = _map_cost(x_new, x0, L0, slots, pairs)
                break
            step = 0.5 * step
        else:
            converged = True  # no descent possible: at the minimum within round-off
            break
        x, cost, st = x_new, cost_new, st_new
    return IteratedResult(x, 0.5 * (P + P.T), d2, int(st[0].size), converged)


@dataclass(frozen=True)
class JointHypothesis:
    """The chosen association: one pairing (or None) per observation, and its iterated solution."""

    pairings: tuple[Pairing | None, ...]
    result: IteratedResult | None
    nodes: int

    @property
    def n_paired(self) -> int:
        return sum(p is not None for p in self.pairings)


def jcbb(
    x0: FloatArray,
    P0: FloatArray,
    slots: dict[int, int],
    candidates: Sequence[Sequence[Pairing]],
    *,
    gate_probability: float = 0.99,
    max_nodes: int = 20000,
    admissible: Callable[[Pairing, IteratedResult], bool] | None = None,
    max_candidates: int | None = None,
) -> JointHypothesis:
    """Joint compatibility branch and bound over ``candidates[i]`` (the pairings of observation ``i``).

    Candidates are first tested individually (iterated update of the pairing alone); the search then
    extends a hypothesis one observation at a time, keeping a branch only while the joint ``D^2`` of
    all its pairings passes ``chi2_gate(gate_probability, dof)``, and bounding by the best number of
    pairings found. Each feature is used at most once. ``admissible(pairing, result)`` (optional) vetoes a
    pairing at the node's iterated solution (e.g. the map wall would be hidden or out of view there).
    ``max_candidates`` keeps only that many individually compatible and admissible pairings per
    observation (smallest ``D^2`` first), which bounds the branching in cluttered views.
    """
    indiv: list[list[tuple[Pairing, IteratedResult]]] = []
    for cands in candidates:
        row = []
        for p in cands:
            r = iterated_update(x0, P0, slots, [p])
            if r is None or r.d2 > chi2_gate(gate_probability, r.dof):
                continue
            if admissible is not None and not admissible(p, r):
                continue  # vetoed at its own solution: it must not take a place among the best
            row.append((p, r))
        row.sort(key=lambda t: t[1].d2)
        indiv.append(row if max_candidates is None else row[:max_candidates])
    n_obs = len(candidates)
    best: list = [(), None, -1, np.inf]  # pairings, result, n paired, d2
    nodes = 0

    def recurse(i: int, chosen: tuple[Pairing | None, ...], res: IteratedResult | None, k: int) -> None:
        nonlocal nodes
        if i == n_obs:
            d2 = res.d2 if res is not None else 0.0
            if k > best[2] or (k == best[2] and d2 < best[3]):
                best[:] = [chosen, res, k, d2]
            return
        used = {(p.kind, p.feature_id) for p in chosen if p is not None}
        for p, _ in indiv[i]:
            if nodes >= max_nodes:
                break
            if (p.kind, p.feature_id) in used:
                continue
            nodes += 1
            pairs = [q for q in chosen if q is not None] + [p]
            r = iterated_update(x0, P0, slots, pairs, x_init=None if res is None else res.x)
            if r is None or r.d2 > chi2_gate(gate_probability, r.dof):
                continue
            if admissible is not None and not all(admissible(q, r) for q in pairs):
                continue
            recurse(i + 1, (*chosen, p), r, k + 1)
        if k + (n_obs - i - 1) > best[2]:  # the null pairing can still beat the best
            recurse(i + 1, (*chosen, None), res, k)

    recurse(0, (), None, 0)
    pairings = best[0] if best[2] >= 0 else (None,) * n_obs
    return JointHypothesis(tuple(pairings), best[1], nodes)
