"""The online selection loop of the paper, and the fixed or random extractor sets it is compared with.

Seed 000, third paper, "Feature Extractor Selection": at every step the robot

1. selects the instance set ``C_U`` from the last ``h`` observed substates: ``U_j`` counts a past
   state when some instance of ``U_j`` lies within ``support_radius`` kernel bandwidths (root mean
   square per dimension) of it (the paper's ``P_{U_j}(S_o) > 0``); every ``U_j`` counted more than
   ``count_threshold`` times is added with its temporal neighbour ``U_{j+1}``; none: ``C_U = U``;
2. computes ``H_C(A | S_o) = -sum_a P_C(a | S_o) log P_C(a | S_o)`` (Eq. 2);
3. while it is at or above ``entropy_threshold`` (``H_th``) and extractors remain, evaluates the
   extractor with the least *expected* entropy ``E_s[H_C(A | S_o, s)]`` (the expectation over ``s``
   taken with the instances' posterior weights given ``S_o``, computed from the supervised data
   only, before the extractor is run); when all are used and ``C_U != U``, starts again with
   ``C_U = U`` (the extractors already run are not run again). To keep this cheap (our choice):
   with nothing observed the expected entropies depend on ``C_U`` only and are computed once per
   instance set; after the first pick they are computed for a ``shortlist`` of the remaining
   extractors, those best on ``C_U`` (by default all of them);
   optionally (``gain_threshold``) the loop also stops when no extractor is expected to lower
   the entropy by that much, and (``max_extractors``) computes at most that many per step, and
   (``min_extractors``) goes on below ``H_th`` until that many are computed;
4. acts with ``argmax_a P_C(a | S_o)``.

Extractors are run lazily: only those chosen are computed, each timed (``StepResult.extractor_s``),
and the whole decision is timed too (``StepResult.step_s``), so that the saving is measured, not
assumed.

``P_C(a | S_o)`` is the Parzen posterior on ``C_U`` with the product of the extractors' Gaussian
kernels ``K_u = prod_i exp(-|s_i - s_i^u|^2 / 2 (c h_i)^2)``, the bandwidths widened by Scott's
factor ``c`` for the joint dimension. Its confidence is tempered by the support it rests on (our
choice, not the paper's): with normalised weights ``w_u`` the effective number of instances is
``n_eff = 1 / sum w_u^2`` and ``P = (n_eff P_kernel + alpha P_prior) / (n_eff + alpha)``, where
``P_prior`` is the action distribution of ``C_U`` and ``alpha = prior_weight``. A decision resting on
one or two instances keeps a high entropy, so more extractors are looked at.

Modes (``mode``):

* ``"select"``: the loop above;
* ``"all"``: every extractor, posterior on all of ``U``;
* ``"subset"``: a fixed set of extractors (``subset``; one of them: the single best extractor; the
  greedy choice of :func:`visnav.attention.baselines.greedy_subsets`), posterior on ``U``;
* ``"random"``: each step a random set of ``floor(m)`` or ``ceil(m)`` extractors with mean
  ``m = random_size``, with the loop's instance sets ``C_U`` (the criterion replaced by chance).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from visnav.attention.extractors import check_images
from visnav.attention.model import AttentionModel
from visnav.errors import ConfigError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["AttentionSelector", "StepResult", "entropy"]

_EPS = 1e-12


def entropy(p: FloatArray) -> float:
    """``-sum p log p`` [nats] of a probability vector (one term per action: a Python sum is several
    times cheaper than NumPy's calls for a handful of entries, and this runs several times a step)."""
    return -math.fsum(x * math.log(max(x, _EPS)) for x in np.asarray(p, dtype=float).ravel().tolist())


@dataclass(frozen=True)
class StepResult:
    """One step of a policy.

    Attributes
    ----------
    action : int
    probabilities : ndarray of shape (n_actions,)
        ``P_C(a | S_o)`` at the decision.
    selected : tuple of int
        The extractors computed this step, in the order chosen.
    entropies : tuple of float
        ``H_C(A | S_o)`` before the first and after each selection (Eq. 2).
    n_instances : int
        ``|C_U|`` at the decision.
    used_all_instances : bool
    extractor_s : tuple of float
        Seconds spent computing each extractor of ``selected`` (filter, reduction and mapping).
    step_s : float
        Seconds of the whole decision (extractors, instance sets, entropies, action).
    """

    action: int
    probabilities: FloatArray
    selected: tuple[int, ...]
    entropies: tuple[float, ...]
    n_instances: int
    used_all_instances: bool
    extractor_s: tuple[float, ...] = ()
    step_s: float = 0.0


class AttentionSelector:
    """The online loop of the paper and its baselines (module docstring): a policy ``image -> action``.

    Parameters
    ----------
    model : AttentionModel
    mode : {"select", "all", "subset", "random"}, default="select"
    entropy_threshold : float, default=0.6
        ``H_th`` [nats].
    history : int, default=5
        ``h``, the number of past steps whose substates choose the subsets.
    count_threshold : int, default=0
        ``C_th``: a subset is used when more than this many of the ``h`` past states fall in its support.
    support_radius : float, default=2.0
        "In the support" = within this many bandwidths (root-mean-square per dimension) of an instance.
    prior_weight : float, default=2.0
        ``alpha``, pseudo-instances of the prior in ``P_C(a | S_o)``.
    n_expect : int, default=12
        Instances (largest posterior weight) over which the expected entropy is computed.
    n_voters : int, default=96
        Instances (largest posterior weight) that vote in each expected posterior.
    shortlist : int, default=10
        After the first pick, the expected entropy is computed for this many remaining extractors,
        those of least expected entropy on ``C_U`` with nothing observed (cached per ``C_U``); with
        the benchmark's bank of 10, the default is every one (the paper's rule). Chosen on the tune
        seeds: a shortlist of 4 was slightly cheaper but left out the extractor that matters only
        locally (``docs/evaluation.md``).
    gain_threshold : float, default=0.0
        Stop selecting, too, when the best expected entropy is not below the current one by more
        than this [nats] (no extractor promises information; 0: the paper's rule alone).
    change_threshold : float, default=0.0
        Stop selecting, too, once something is observed, when no extractor of the shortlist is
        expected to change the decision ``argmax P_C(a | S_o)`` with at least this probability (the
        same outcomes as the expected entropy; 0: the paper's rule alone).
    min_extractors : int, default=0
        ``"select"`` computes at least this many extractors per step, even once the entropy is below
        ``H_th`` (our choice, not the paper's: 0 is the paper's rule, where a step whose instance set
        is already decided computes nothing). Tried because a posterior on one extractor's substate
        can be confident where every extractor together is not (closed-loop states away from the
        expert's); on the tune seeds it did not help (``docs/evaluation.md``).
    max_extractors : int or None, default=None
        ``"select"`` computes at most this many extractors per step (our choice, not the paper's:
        a budget); once it is reached the loop goes on only with those already computed (on
        ``C_U = U`` when ``C_U`` has run out). None: every extractor may be computed.
    subset : sequence of int or None
        The extractors of ``mode="subset"`` (default: the largest information gain alone).
    random_size : float or None
        Mean number of extractors per step of ``mode="random"`` (required there).
    rng : numpy Generator or None
        Draws of the ``"random"`` mode.
    """

    MODES = ("select", "all", "subset", "random")

    def __init__(
        self,
        model: AttentionModel,
        *,
        mode: str = "select",
        entropy_threshold: float = 0.6,
        history: int = 5,
        count_threshold: int = 0,
        support_radius: float = 2.0,
        prior_weight: float = 2.0,
        n_expect: int = 12,
        n_voters: int = 96,
        shortlist: int = 10,
        gain_threshold: float = 0.0,
        change_threshold: float = 0.0,
        min_extractors: int = 0,
        max_extractors: int | None = None,
        subset: Sequence[int] | None = None,
        random_size: float | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        if mode not in self.MODES:
            raise ConfigError(f"mode ({mode!r}) must be one of {self.MODES}")
        if history < 1 or count_threshold < 0:
            raise ConfigError(
                f"history ({history}) must be >= 1 and count_threshold ({count_threshold}) >= 0"
            )
        if not entropy_threshold >= 0:
            raise ConfigError(f"entropy_threshold ({entropy_threshold!r}) must be >= 0")
        if not prior_weight > 0:
            raise ConfigError(f"prior_weight ({prior_weight!r}) must be > 0")
        n = model.n_extractors
        if not 0 <= min_extractors <= (n if max_extractors is None else max_extractors):
            raise ConfigError(f"min_extractors ({min_extractors!r}) must be in [0, max_extractors or {n}]")
        if max_extractors is not None and not 1 <= max_extractors <= n:
            raise ConfigError(f"max_extractors ({max_extractors!r}) must be in [1, {n}] or None")
        if mode == "random" and (random_size is None or not 1.0 <= random_size <= n):
            raise ConfigError(f"random_size ({random_size!r}) must be in [1, {n}] for mode 'random'")
        chosen = [int(np.argmax(model.info_gain))] if subset is None else [int(i) for i in subset]
        if not chosen or len(set(chosen)) != len(chosen) or min(chosen) < 0 or max(chosen) >= n:
            raise ConfigError(f"subset ({subset!r}) must be distinct extractor indices in [0, {n})")
        self.model = model
        self.mode = mode
        self.entropy_threshold = entropy_threshold
        self.history = history
        self.count_threshold = count_threshold
        self.support_radius = support_radius
        self.prior_weight = prior_weight
        self.n_expect = n_expect
        self.n_voters = n_voters
        self.shortlist = shortlist
        self.gain_threshold = gain_threshold
        self.change_threshold = change_threshold
        self.min_extractors = min_extractors
        self.max_extractors = max_extractors
        self._current_action = -1
        self._last_change = np.zeros(0)
        self._best_change = 1.0
        self.subset = tuple(chosen)
        self.random_size = random_size
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._onehot = np.eye(model.n_actions)[model.actions]  # (N, A)
        self._all = np.arange(len(model.actions))
        # instances sorted by subset, for the per-subset maximum of the kernel (np.maximum.reduceat)
        self._by_subset = np.argsort(model.subsets, kind="stable")
        self._subset_starts = np.searchsorted(model.subsets[self._by_subset], np.arange(model.n_subsets))
        self._dims = np.array([s.shape[1] for s in model.states])
        # every instance's substates in bandwidth units s / h_i and their squared norms; side by side
        # (N, n_extractors, d) when the extractors' d are equal, so that the expected entropies gather
        # the voters' rows of every candidate in one take
        self._scaled = [st / h for st, h in zip(model.states, model.bandwidths, strict=True)]
        self._scaled_sq = [np.einsum("nd,nd->n", st, st) for st in self._scaled]
        same_dim = len(set(self._dims.tolist())) == 1
        self._wide = np.ascontiguousarray(np.stack(self._scaled, axis=1)) if same_dim else None
        self._wide_sq = np.ascontiguousarray(np.stack(self._scaled_sq, axis=1)) if same_dim else None
        self._ranking: dict[tuple[int, ...], FloatArray] = {}
        self._priors: dict[int, tuple[IntArray, FloatArray, IntArray]] = {}
        self._instance_sets: dict[tuple[int, ...], IntArray] = {}
        self.reset()

    def reset(self) -> None:
        """Forget the history (start of an episode)."""
        self._support: deque[NDArray[np.bool_]] = deque(maxlen=self.history)

    # ---------------------------------------------------------------- pieces
    def _sq_kernel(self, i: int, s: FloatArray, idx: IntArray | None = None) -> FloatArray:
        """``-|s - s_i^u|^2 / 2 h_i^2`` for the instances ``idx`` (all when None), expanded in
        bandwidth units as ``-(|u|^2 - 2 u.x + |x|^2) / 2`` with the instances' ``|u|^2`` cached (one
        matrix-vector product instead of an (N, d) difference; clipped at 0 against round-off)."""
        x = np.asarray(s, dtype=float) / self.model.bandwidths[i]
        scaled, sq = self._scaled[i], self._scaled_sq[i]
        if idx is not None:
            scaled, sq = scaled[idx], sq[idx]
        out = scaled @ x
        out *= 2.0
        out -= sq
        out -= float(x @ x)
        np.minimum(out, 0.0, out=out)
        out *= 0.5
        return out

    def _raw_log_kernel(self, observed: dict[int, FloatArray], idx: IntArray) -> FloatArray:
        """``-sum_i |s_i - s_i^u|^2 / 2 h_i^2`` over the observed extractors, for instances ``idx``."""
        out = np.zeros(len(idx))
        for i, s in observed.items():
            out += self._sq_kernel(i, s, idx)
        return out

    def _joint_scale(self, n_observed: int) -> float:
        """Bandwidth factor for ``n_observed`` substates: Scott's rule ``N^(-1/(D+4))`` for the joint
        dimension ``D`` over the rule for one substate's dimension ``d``."""
        if n_observed <= 1:
            return 1.0
        n = float(len(self.model.actions))
        d = float(self._dims[0])
        return float(n ** (-1.0 / (n_observed * d + 4)) / n ** (-1.0 / (d + 4)))

    def _tempered(self, counts: FloatArray, weight_sum: FloatArray, n_eff: FloatArray, prior: FloatArray):
        """``(n_eff P_kernel + alpha P_prior) / (n_eff + alpha)`` (module docstring), row-wise."""
        p_kernel = counts / weight_sum[..., None]
        return (n_eff[..., None] * p_kernel + self.prior_weight * prior) / (
            n_eff[..., None] + self.prior_weight
        )

    def _set_actions(self, idx: IntArray) -> tuple[FloatArray, IntArray]:
        """The action distribution of the instances ``idx`` and their actions, cached per index array
        (the instance sets are cached arrays; the identity check keeps a reused ``id`` from matching
        another array)."""
        cached = self._priors.get(id(idx))
        if cached is None or cached[0] is not idx:
            actions = self.model.actions[idx]
            prior = np.bincount(actions, minlength=self.model.n_actions) / len(idx)
            cached = self._priors[id(idx)] = (idx, prior, actions)
        return cached[1], cached[2]

    def _prior(self, idx: IntArray) -> FloatArray:
        """The action distribution of the instances ``idx`` (cached, :meth:`_set_actions`)."""
        return self._set_actions(idx)[0]

    def _posterior_raw(self, raw_idx: FloatArray, idx: IntArray, n_observed: int) -> FloatArray:
        """``P_C(a | S_o)`` from the raw log kernel of the observed substates on ``idx``."""
        prior, actions = self._set_actions(idx)
        if n_observed == 0:
            return prior
        w = np.exp((raw_idx - raw_idx.max()) * (1.0 / self._joint_scale(n_observed) ** 2))  # nearest: 1
        sw = float(w.sum())
        n_eff = sw * sw / float(np.dot(w, w))
        counts = np.bincount(actions, weights=w, minlength=self.model.n_actions)
        # _tempered for one row, written out: this runs several times per step
        return (counts * (n_eff / sw) + self.prior_weight * prior) / (n_eff + self.prior_weight)

    def posterior(self, observed: dict[int, FloatArray], idx: IntArray) -> FloatArray:
        """``P_C(a | S_o)`` on the instances ``idx`` (module docstring), shape (n_actions,)."""
        return self._posterior_raw(self._raw_log_kernel(observed, idx), idx, len(observed))

    def _support_raw(self, raw_all: FloatArray, dims: int) -> NDArray[np.bool_]:
        """Which subsets ``U_j`` have an instance within ``support_radius`` of the observed state."""
        if dims == 0:
            return np.ones(self.model.n_subsets, bool)  # nothing observed: every subset supports it
        best = np.maximum.reduceat(raw_all[self._by_subset], self._subset_starts)
        return -2.0 * best / dims <= self.support_radius**2

    def choose_instances(self) -> IntArray | None:
        """``C_U`` from the last ``h`` observed substates; ``None`` means all of ``U``."""
        return self._choose()[0]

    def _choose(self) -> tuple[IntArray | None, tuple[int, ...]]:
        """``C_U`` (``None``: all of ``U``) and its key, its sorted subsets (``(-1,)``: ``U``)."""
        m = self.model
        if not self._support:
            return None, (-1,)
        counts = np.sum(np.array(self._support), axis=0)
        chosen = counts > self.count_threshold
        chosen[np.minimum(np.flatnonzero(chosen) + 1, m.n_subsets - 1)] = True  # and the temporal neighbour
        if not chosen.any() or chosen.all():
            return None, (-1,)
        key = tuple(np.flatnonzero(chosen).tolist())
        if key not in self._instance_sets:
            self._instance_sets[key] = np.flatnonzero(chosen[m.subsets])
        return self._instance_sets[key], key

    def expected_entropies(
        self, observed: dict[int, FloatArray], idx: IntArray, candidates: Sequence[int]
    ) -> FloatArray:
        """``E_s[H_C(A | S_o, s)]`` for each unselected extractor of ``candidates`` (module docstring),
        all candidates at once: shape (len(candidates),)."""
        return self._expected_raw(self._raw_log_kernel(observed, idx), idx, len(observed), candidates)

    def _expected_raw(
        self,
        raw_idx: FloatArray,
        idx: IntArray,
        n_observed: int,
        candidates: Sequence[int],
        widen: int = 1,
    ) -> FloatArray:
        """Expected entropies: the ``n_expect`` instances of largest weight are the outcomes ``s = s^v``
        (weighted by ``w_v``); for each, the posterior is voted by the ``n_voters`` instances of largest
        weight (``v`` itself left out) with weights ``w_u K_c(s^u - s^v)``; ``widen`` multiplies both
        numbers (the once-per-``C_U`` ranking)."""
        scale2 = self._joint_scale(n_observed + 1) ** 2
        n_vote = min(self.n_voters * widen, len(idx))
        t = min(self.n_expect * widen, n_vote)
        if n_observed:
            voters = (
                np.argpartition(-raw_idx, n_vote - 1)[:n_vote] if n_vote < len(idx) else np.arange(len(idx))
            )
            r = raw_idx[voters]
            order = np.argsort(-r, kind="stable")
            voters, r = voters[order], r[order]
            log_w = (r - r[0]) / scale2  # weights after the candidate's widening
        else:
            voters = np.random.default_rng(len(idx)).permutation(len(idx))[:n_vote]
            log_w = np.zeros(n_vote)
        sub = idx[voters]  # the outcomes are the first t (largest weight)
        cand = np.asarray(candidates)
        if self._wide is not None:
            S = self._wide[sub][:, cand].transpose(1, 0, 2)  # (C, M, d)
            sq = self._wide_sq[sub][:, cand].T  # (C, M)
        else:
            S = np.stack([self._scaled[c][sub] for c in candidates])
            sq = np.stack([self._scaled_sq[c][sub] for c in candidates])
        # log w_u K_c(s^u - s^v) = log w_u - |s^u - s^v|^2 / 2 (c h)^2 of voter u for outcome v, in
        # bandwidth units, built in place: (C, T, M) arrays are the cost here, so each is passed over
        # once per term; it is <= log w_u <= 0 (the clip only removes round-off)
        k = 0.5 / scale2
        G = np.matmul((2.0 * k) * S[:, :t], S.transpose(0, 2, 1))  # (C, T, M)
        G += (log_w - k * sq)[:, None, :]
        G -= (k * sq[:, :t])[:, :, None]
        np.minimum(G, 0.0, out=G)
        diag = np.arange(t)
        G[:, diag, diag] = -np.inf  # s^v does not vote for itself
        joint = np.exp(G, out=G)
        counts = joint @ self._onehot[sub]  # (C, T, A)
        sw = np.maximum(counts.sum(axis=2), 1e-300)  # the one-hot rows sum to one
        n_eff = sw * sw / np.maximum(np.einsum("ctm,ctm->ct", joint, joint), 1e-300)
        p = self._tempered(counts, sw, n_eff, self._prior(idx))  # (C, T, A)
        h = -np.einsum("cta,cta->ct", p, np.log(np.maximum(p, _EPS)))  # (C, T)
        wt = np.exp(log_w[:t])
        wt /= wt.sum()
        if self.change_threshold > 0:
            self._last_change = (np.argmax(p, axis=2) != self._current_action) @ wt
        return h @ wt

    # ----------------------------------------------------------------- loop
    def step(self, image: NDArray[np.uint8]) -> StepResult:
        """Run the policy on one camera image (H, W) uint8 and return the decision."""
        t0 = time.thread_time()
        image = check_images(image, self.model.image_shape)[0]
        cache: dict[int, FloatArray] = {}
        seconds: dict[int, float] = {}

        def substate(i: int) -> FloatArray:
            if i not in cache:
                t = time.thread_time()
                cache[i] = self.model.substate(i, image)
                seconds[i] = time.thread_time() - t
            return cache[i]

        if self.mode in ("all", "subset"):
            use = range(self.model.n_extractors) if self.mode == "all" else self.subset
            raw = np.zeros(len(self._all))
            for i in use:
                raw += self._sq_kernel(i, substate(i))
            p = self._posterior_raw(raw, self._all, len(cache))
            return self._result(p, tuple(cache), (entropy(p),), len(self._all), True, seconds, t0)
        if self.mode == "random":
            return self._random_step(substate, seconds, t0)
        return self._select_step(substate, seconds, t0)

    def _random_step(self, substate: Callable[[int], FloatArray], seconds: dict[int, float], t0: float):
        assert self.random_size is not None
        k = int(np.floor(self.random_size))
        k += int(self.rng.random() < self.random_size - k)
        picks = [int(i) for i in self.rng.choice(self.model.n_extractors, k, replace=False)]
        raw = np.zeros(len(self._all))
        for i in picks:
            raw += self._sq_kernel(i, substate(i))
        chosen = self.choose_instances()
        idx = self._all if chosen is None else chosen
        p = self._posterior_raw(raw[idx], idx, k)
        self._support.append(self._support_raw(raw, int(sum(self._dims[i] for i in picks))))
        return self._result(p, tuple(picks), (entropy(p),), len(idx), chosen is None, seconds, t0)

    def _select_step(self, substate: Callable[[int], FloatArray], seconds: dict[int, float], t0: float):
        m = self.model
        chosen, key = self._choose()
        idx = self._all if chosen is None else chosen
        raw = np.zeros(len(self._all))  # raw log kernel of the observed substates, every instance
        observed: list[int] = []
        order: list[int] = []
        p = self._posterior_raw(raw[idx], idx, 0)
        entropies = [entropy(p)]
        budget = m.n_extractors if self.max_extractors is None else self.max_extractors
        while entropies[-1] >= self.entropy_threshold or len(order) < self.min_extractors:
            pool = range(m.n_extractors) if len(order) < budget else order  # only those computed
            remaining = [i for i in pool if i not in observed]
            if not remaining:
                if len(idx) == len(self._all):
                    break
                idx, key, observed = self._all, (-1,), []  # the paper: k = n and C_U != U -> C_U = U, k = 0
                raw = np.zeros(len(self._all))
                p = self._posterior_raw(raw, idx, 0)
                entropies.append(entropy(p))
                continue
            self._current_action = int(np.argmax(p))
            self._best_change = 1.0
            if len(order) >= budget:
                # every extractor (or the budget) has been run: on C_U = U they are taken in the order
                # of their ranking on U (no expectation needed, each costs nothing more to observe)
                if key not in self._ranking:
                    self._ranking[key] = self._local_ranking(idx)
                ranking = self._ranking[key]
                pick, expected = min(remaining, key=lambda i: ranking[i]), -np.inf
            else:
                pick, expected = self._pick(raw[idx], idx, observed, remaining, key)
            if self.gain_threshold > 0 and entropies[-1] - expected < self.gain_threshold:
                break
            if self.change_threshold > 0 and observed and self._best_change < self.change_threshold:
                break  # no extractor is likely to change the decision
            raw += self._sq_kernel(pick, substate(pick))
            observed.append(pick)
            if pick not in order:
                order.append(pick)
            p = self._posterior_raw(raw[idx], idx, len(observed))
            entropies.append(entropy(p))
        self._support.append(self._support_raw(raw, int(sum(self._dims[i] for i in observed))))
        used_all = len(idx) == len(self._all)
        return self._result(p, tuple(order), tuple(entropies), len(idx), used_all, seconds, t0)

    def _local_ranking(self, idx: IntArray) -> FloatArray:
        """Expected entropy of every extractor on the instances ``idx`` with nothing observed (it
        depends on ``C_U`` only: computed once per instance set), from ``2 n_expect`` outcomes and
        ``2 n_voters`` voters drawn from ``C_U``."""
        every = list(range(self.model.n_extractors))
        return self._expected_raw(np.zeros(len(idx)), idx, 0, every, widen=2)

    def _pick(
        self, raw_idx: FloatArray, idx: IntArray, observed: list[int], remaining: list[int], key
    ) -> tuple[int, float]:
        """The extractor of least expected entropy among the ``shortlist`` remaining ones that are
        best on ``C_U`` alone (:meth:`_local_ranking`), and that entropy; the first pick is the best
        on ``C_U`` alone."""
        if key not in self._ranking:
            self._ranking[key] = self._local_ranking(idx)
        local = self._ranking[key]
        if not observed:
            k = min(remaining, key=lambda i: local[i])
            return k, float(local[k])
        short = sorted(remaining, key=lambda i: local[i])[: self.shortlist]
        expected = self._expected_raw(raw_idx, idx, len(observed), short)
        j = int(np.argmin(expected))
        if self.change_threshold > 0:
            self._best_change = float(np.max(self._last_change))
        return short[j], float(expected[j])

    def _result(self, p, selected, entropies, n_instances, used_all, seconds, t0) -> StepResult:
        return StepResult(
            int(np.argmax(p)),
            p,
            tuple(selected),
            tuple(entropies),
            int(n_instances),
            bool(used_all),
            tuple(seconds[i] for i in selected),
            time.thread_time() - t0,
        )

    def __call__(self, image: NDArray[np.uint8]) -> int:
        """Policy interface: the action code for ``image``."""
        return self.step(image).action
