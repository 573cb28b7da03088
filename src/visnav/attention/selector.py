"""The attention model (state learning + segmentation) and the online selection loop of the paper.

Seed 000, third paper, "State learning" and "Feature Extractor Selection":

* :class:`AttentionLearner` learns, for each extractor ``F_i``, a mapping matrix ``W_i`` (substate
  ``s_i = W_i^T vec(I_c)``) by minimising the kernel-smoothed risk (Eq. 1,
  :mod:`visnav.attention.vlassis`), then divides the instances ``U`` into temporally ordered subsets
  ``U_j`` by ISODATA on ``c^u = (s^u, a^u, t^u / L)`` (:mod:`visnav.attention.isodata`). The result
  is an :class:`AttentionModel` (plain arrays; :meth:`AttentionModel.save` / :meth:`AttentionModel.load`).
* :class:`AttentionSelector` runs the online loop at every step:

  1. select the instance set ``C_U`` from the last ``h`` observed substates: ``U_j`` counts a past
     state when some instance of ``U_j`` lies within ``support_radius`` kernel bandwidths (per
     dimension) of it (the paper's ``P_{U_j}(S_o) > 0``); every ``U_j`` counted more than
     ``count_threshold`` times is added with its temporal neighbour ``U_{j+1}``; none: ``C_U = U``;
  2. compute ``H_C(A | S_o) = -sum_a P_C(a | S_o) log P_C(a | S_o)`` (Eq. 2);
  3. while it is above ``entropy_threshold`` and extractors remain, evaluate the extractor with the
     least *expected* entropy ``E_s[H_C(A | S_o, s)]`` (the expectation over ``s`` taken with the
     instances' posterior weights given ``S_o``; computed from the supervised data only, before the
     extractor is run); when all are used and ``C_U != U``, start again with ``C_U = U``;
  4. act with ``argmax_a P_C(a | S_o)``.

``P_C(a | S_o)`` is the Parzen posterior on ``C_U`` with the product of the extractors' Gaussian
kernels, ``K_u = prod_i exp(-|s_i - s_i^u|^2 / 2 h_i^2)`` (bandwidths widened by Scott's rule for
the joint dimension), each taken relative to the nearest instance's ``K``, plus ``prior_weight``
pseudo-instances distributed as the actions of ``C_U``: a decision resting on one or two
instances, or on neighbours that disagree, keeps a high entropy, so more extractors are looked at.

Baselines (``mode``): ``"all"`` evaluates every extractor on all of ``U``; ``"single"`` the one
extractor with the largest information gain; ``"random"`` the loop above with a random choice in
step 3 instead of the least expected entropy.
"""

from __future__ import annotations

import io as _io
import json
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from visnav.attention.extractors import FeatureExtractor, check_images, information_gain
from visnav.attention.isodata import Isodata, TemporalSegmentation, segment_instances
from visnav.attention.vlassis import KernelRiskProjection
from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.io import atomic_write

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["AttentionLearner", "AttentionModel", "AttentionSelector", "StepResult", "entropy"]

_EPS = 1e-12


def entropy(p: FloatArray) -> float:
    """``-sum p log p`` [nats] of a probability vector."""
    p = np.asarray(p, dtype=float)
    return float(-np.sum(p * np.log(np.maximum(p, _EPS))))


@dataclass
class AttentionModel:
    """What the robot has learnt: extractors, mapping matrices, supervised substates, subsets.

    Attributes
    ----------
    extractors : list of FeatureExtractor (n)
    means, components : lists of (D_i,) and (D_i, d_i)
        ``s_i = (vec(I_c) - means[i]) @ components[i]``.
    bandwidths : ndarray of shape (n,)
        Kernel bandwidth of each substate space.
    states : list of ndarray (N, d_i)
        Substates of the supervised instances.
    actions : ndarray of shape (N,)
    subsets : ndarray of shape (N,)
        Temporal subset index of each instance (0 .. n_subsets - 1, in temporal order).
    n_actions : int
    info_gain : ndarray of shape (n,)
        ``I(s_i; A)`` on the training data [nats].
    """

    extractors: list[FeatureExtractor]
    means: list[FloatArray]
    components: list[FloatArray]
    bandwidths: FloatArray
    states: list[FloatArray]
    actions: IntArray
    subsets: IntArray
    n_actions: int
    info_gain: FloatArray
    image_shape: tuple[int, int] = (240, 320)

    @property
    def n_extractors(self) -> int:
        return len(self.extractors)

    @property
    def n_subsets(self) -> int:
        return int(self.subsets.max()) + 1

    def substate(self, i: int, image: NDArray[np.uint8]) -> FloatArray:
        """Run extractor ``i`` on one image (H, W) and map it: ``s_i``, shape (d_i,)."""
        return (self.extractors[i].compress(image) - self.means[i]) @ self.components[i]

    def save(self, path: str | Path) -> Path:
        """Write the model as one ``.npz`` (atomically); the extractors are stored as JSON inside."""
        arrays: dict[str, NDArray] = {
            "meta": np.array(
                json.dumps(
                    {
                        "extractors": [f.to_dict() for f in self.extractors],
                        "n_actions": self.n_actions,
                        "image_shape": list(self.image_shape),
                        "format": "visnav-attention-1",
                    }
                )
            ),
            "bandwidths": self.bandwidths,
            "actions": self.actions,
            "subsets": self.subsets,
            "info_gain": self.info_gain,
        }
        for i in range(self.n_extractors):
            arrays[f"mean_{i}"] = self.means[i]
            arrays[f"components_{i}"] = self.components[i]
            arrays[f"states_{i}"] = self.states[i]

        def write(tmp: Path) -> None:
            buf = _io.BytesIO()
            np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
            tmp.write_bytes(buf.getvalue())

        return atomic_write(path, write)

    @classmethod
    def load(cls, path: str | Path) -> AttentionModel:
        path = Path(path)
        if not path.is_file():
            raise DataNotFoundError(f"attention model {path} does not exist (run `visnav attend train`)")
        with open(path, "rb") as fh:
            if fh.read(4) != b"PK\x03\x04":  # np.load would otherwise try, and suggest, unpickling
                raise DataFormatError(path, "not an .npz attention model (`visnav attend train` writes one)")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if meta.get("format") != "visnav-attention-1":
                    raise DataFormatError(path, f"unknown model format {meta.get('format')!r}")
                n = len(meta["extractors"])
                return cls(
                    extractors=[FeatureExtractor.from_dict(d) for d in meta["extractors"]],
                    means=[z[f"mean_{i}"] for i in range(n)],
                    components=[z[f"components_{i}"] for i in range(n)],
                    bandwidths=z["bandwidths"],
                    states=[z[f"states_{i}"] for i in range(n)],
                    actions=z["actions"],
                    subsets=z["subsets"],
                    n_actions=int(meta["n_actions"]),
                    info_gain=z["info_gain"],
                    image_shape=tuple(meta["image_shape"]),
                )
        except (KeyError, ValueError, OSError) as exc:
            raise DataFormatError(path, f"not a visnav attention model: {exc}") from exc


class AttentionLearner:
    """Learns an :class:`AttentionModel` from supervised episodes (module docstring).

    Parameters
    ----------
    extractors : sequence of FeatureExtractor
    n_actions : int, default=4
    n_components : int, default=2
        Dimension ``d_i`` of every substate.
    max_samples : int, default=1200
        Instances used to fit each ``W_i`` (the risk is O(N^2)); all instances are kept as data.
    max_iter : int, default=60
    isodata : Isodata or None
        The clusterer of ``c^u`` (default ``Isodata(n_clusters=8, min_samples=max(10, N // 60))``).
    random_state : int, default=0
    """

    def __init__(
        self,
        extractors: Sequence[FeatureExtractor],
        *,
        n_actions: int = 4,
        n_components: int = 2,
        max_samples: int = 1200,
        max_iter: int = 60,
        isodata: Isodata | None = None,
        random_state: int = 0,
    ) -> None:
        self.extractors = list(extractors)
        self.n_actions = n_actions
        self.n_components = n_components
        self.max_samples = max_samples
        self.max_iter = max_iter
        self.isodata = isodata
        self.random_state = random_state

    def fit(self, episodes: Sequence[tuple[NDArray[np.uint8], IntArray]]) -> AttentionModel:
        """``episodes``: ``(images (T, 240, 320) uint8, actions (T,))`` pairs, each a successful run."""
        if not self.extractors:
            raise ConfigError("no feature extractors given")
        if len(episodes) == 0:
            raise ConfigError("no supervised episodes given")
        imgs, acts, times = [], [], []
        for k, (images, actions) in enumerate(episodes):
            a = np.asarray(actions, dtype=np.int64).reshape(-1)
            if a.shape[0] == 0:
                raise ConfigError(f"episode {k} is empty (0 instances)")
            im = check_images(images)
            if im.shape[0] != a.shape[0]:
                raise ConfigError(f"episode {k}: {im.shape[0]} images but {a.shape[0]} actions")
            if a.min() < 0 or a.max() >= self.n_actions:
                raise ConfigError(
                    f"episode {k}: actions must be in [0, {self.n_actions}), got {a.min()}..{a.max()}"
                )
            imgs.append(im)
            acts.append(a)
            times.append(np.arange(len(a)) / max(len(a) - 1, 1))
        actions = np.concatenate(acts)
        if len(np.unique(actions)) < 2:
            raise ConfigError(
                f"the supervised data has a single action ({int(actions[0])}): "
                "nothing for the state to inform"
            )
        images = np.concatenate(imgs)
        means, comps, bws, states, gains = [], [], [], [], []
        for i, f in enumerate(self.extractors):
            X = f.transform(images)
            proj = KernelRiskProjection(
                self.n_components,
                max_iter=self.max_iter,
                max_samples=self.max_samples,
                random_state=self.random_state + i,
            ).fit(X, actions)
            s = proj.transform(X)
            means.append(proj.mean_)
            comps.append(proj.components_)
            bws.append(proj.bandwidth_)
            states.append(s)
            gains.append(_subsampled_gain(s, actions, proj.bandwidth_, self.max_samples, self.random_state))
        clusterer = self.isodata or Isodata(
            n_clusters=8, min_samples=max(10, len(actions) // 60), random_state=self.random_state
        )
        seg: TemporalSegmentation = segment_instances(
            np.hstack(states), actions, np.concatenate(times), self.n_actions, clusterer
        )
        return AttentionModel(
            extractors=self.extractors,
            means=means,
            components=comps,
            bandwidths=np.array(bws),
            states=states,
            actions=actions,
            subsets=seg.labels,
            n_actions=self.n_actions,
            info_gain=np.array(gains),
            image_shape=images.shape[1:],
        )


def _subsampled_gain(s: FloatArray, a: IntArray, h: float, max_samples: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(a), min(len(a), max_samples), replace=False)
    return information_gain(s[idx], a[idx], h)


@dataclass(frozen=True)
class StepResult:
    """One step of the online loop.

    Attributes
    ----------
    action : int
    probabilities : ndarray of shape (n_actions,)
        ``P_C(a | S_o)`` at the decision.
    selected : tuple of int
        The extractors evaluated this step, in the order chosen.
    entropies : tuple of float
        ``H_C(A | S_o)`` before the first and after each selection (Eq. 2).
    n_instances : int
        ``|C_U|`` at the decision.
    used_all_instances : bool
    """

    action: int
    probabilities: FloatArray
    selected: tuple[int, ...]
    entropies: tuple[float, ...]
    n_instances: int
    used_all_instances: bool


@dataclass
class _History:
    states: deque = field(default_factory=deque)


class AttentionSelector:
    """The online loop of the paper (module docstring): a policy ``image -> action``.

    Parameters
    ----------
    model : AttentionModel
    mode : {"select", "all", "single", "random"}, default="select"
    entropy_threshold : float, default=0.35
        ``H_th`` [nats].
    history : int, default=5
        ``h``, the number of past steps whose substates choose the subsets.
    count_threshold : int, default=2
        ``C_th``: a subset is used when more than this many of the ``h`` past states fall in its support.
    support_radius : float, default=2.0
        "In the support" = within this many bandwidths (root-mean-square per dimension) of an instance.
    prior_weight : float, default=0.5
        Pseudo-instances of the prior in ``P_C(a | S_o)``.
    n_expect : int, default=64
        Instances (largest posterior weight) over which the expected entropy is computed.
    rng : numpy Generator or None
        Draws of the ``"random"`` mode.
    """

    MODES = ("select", "all", "single", "random")

    def __init__(
        self,
        model: AttentionModel,
        *,
        mode: str = "select",
        entropy_threshold: float = 0.35,
        history: int = 5,
        count_threshold: int = 2,
        support_radius: float = 2.0,
        prior_weight: float = 0.5,
        n_expect: int = 64,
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
        self.model = model
        self.mode = mode
        self.entropy_threshold = entropy_threshold
        self.history = history
        self.count_threshold = count_threshold
        self.support_radius = support_radius
        self.prior_weight = prior_weight
        self.n_expect = n_expect
        self.rng = rng if rng is not None else np.random.default_rng(0)
        m = model
        self._onehot = np.eye(m.n_actions)[m.actions]  # (N, A)
        self._first_choice: dict[tuple[int, ...], int] = {}
        self.best_single = int(np.argmax(m.info_gain))
        self.reset()

    def reset(self) -> None:
        """Forget the history (start of an episode)."""
        self._past: deque[dict[int, FloatArray]] = deque(maxlen=self.history)

    # ---------------------------------------------------------------- pieces
    def _log_kernel(self, observed: dict[int, FloatArray], idx: IntArray) -> FloatArray:
        """``log K_u`` of the observed substates against instances ``idx``, shape (len(idx),)."""
        m = self.model
        out = np.zeros(len(idx))
        scale2 = self._joint_scale(observed) ** 2
        for i, s in observed.items():
            diff = m.states[i][idx] - s
            out -= np.einsum("ij,ij->i", diff, diff) / (2.0 * scale2 * m.bandwidths[i] ** 2)
        return out

    def _joint_scale(self, observed) -> float:
        """Bandwidth factor for the joint space of the observed substates: Scott's rule
        ``N^(-1/(D+4))`` for the joint dimension ``D`` over the rule for one substate's dimension."""
        if len(observed) <= 1:
            return 1.0
        n = float(len(self.model.actions))
        dims = [self.model.states[i].shape[1] for i in observed]
        return float(n ** (-1.0 / (sum(dims) + 4)) / n ** (-1.0 / (dims[0] + 4)))

    def posterior(self, observed: dict[int, FloatArray], idx: IntArray) -> FloatArray:
        """``P_C(a | S_o)`` on the instances ``idx`` (module docstring), shape (n_actions,)."""
        prior = self._onehot[idx].mean(axis=0)
        if not observed:
            return prior
        logk = self._log_kernel(observed, idx)
        k = np.exp(logk - logk.max())  # relative to the nearest instance (no underflow in many dimensions)
        counts = k @ self._onehot[idx] + self.prior_weight * prior
        return counts / counts.sum()

    def choose_instances(self) -> IntArray | None:
        """``C_U`` from the last ``h`` observed substates; ``None`` means all of ``U``."""
        m = self.model
        if not self._past:
            return None
        all_idx = np.arange(len(m.actions))
        counts = np.zeros(m.n_subsets, np.int64)
        for obs in self._past:
            if not obs:
                counts += 1  # nothing observed: every subset supports it
                continue
            dims = sum(m.states[i].shape[1] for i in obs)
            best = np.full(m.n_subsets, -np.inf)
            np.maximum.at(best, m.subsets, self._log_kernel(obs, all_idx))
            counts += (-2.0 * best / dims <= self.support_radius**2).astype(np.int64)
        chosen = counts > self.count_threshold
        chosen[np.minimum(np.flatnonzero(chosen) + 1, m.n_subsets - 1)] = True  # and the temporal neighbour
        if not chosen.any() or chosen.all():
            return None
        return np.flatnonzero(chosen[m.subsets])

    def expected_entropy(self, observed: dict[int, FloatArray], idx: IntArray, candidate: int) -> float:
        """``E_s[H_C(A | S_o, s)]`` for the unselected extractor ``candidate`` (module docstring)."""
        m = self.model
        if observed:
            logk = self._log_kernel(observed, idx)
            top = np.argsort(logk)[::-1][: self.n_expect]
        else:
            top = np.random.default_rng(len(idx)).permutation(len(idx))[: 4 * self.n_expect]
            logk = np.zeros(len(idx))
        sub = idx[top]
        w = np.exp(logk[top] - logk[top].max())
        s = m.states[candidate][sub]
        sq = np.einsum("ij,ij->i", s, s)
        kf = np.exp(
            -np.maximum(sq[:, None] + sq[None, :] - 2.0 * s @ s.T, 0.0) / (2.0 * m.bandwidths[candidate] ** 2)
        )
        np.fill_diagonal(kf, 0.0)  # leave-one-out: s^v does not vote for itself
        joint = kf * w[None, :]
        joint /= np.maximum(joint.max(axis=1, keepdims=True), 1e-300)  # relative to the nearest
        prior = self._onehot[idx].mean(axis=0)
        counts = joint @ self._onehot[sub] + self.prior_weight * prior
        p = counts / counts.sum(axis=1, keepdims=True)
        h = -np.sum(p * np.log(np.maximum(p, _EPS)), axis=1)
        return float(np.sum(w * h) / np.sum(w))

    def _pick(self, observed: dict[int, FloatArray], idx: IntArray, remaining: list[int], key) -> int:
        if self.mode == "random":
            return int(self.rng.choice(remaining))
        if not observed and key in self._first_choice and self._first_choice[key] in remaining:
            return self._first_choice[key]
        scores = [self.expected_entropy(observed, idx, c) for c in remaining]
        best = remaining[int(np.argmin(scores))]
        if not observed:
            self._first_choice[key] = best
        return best

    # ----------------------------------------------------------------- loop
    def step(self, image: NDArray[np.uint8]) -> StepResult:
        """Run the online loop on one camera image (H, W) uint8 and return the decision."""
        image = check_images(image, self.model.image_shape)[0]
        m = self.model
        all_idx = np.arange(len(m.actions))
        cache: dict[int, FloatArray] = {}

        def substate(i: int) -> FloatArray:
            if i not in cache:
                cache[i] = m.substate(i, image)
            return cache[i]

        observed: dict[int, FloatArray] = {}
        if self.mode in ("all", "single"):
            use = range(m.n_extractors) if self.mode == "all" else [self.best_single]
            observed = {i: substate(i) for i in use}
            p = self.posterior(observed, all_idx)
            return self._finish(p, tuple(cache), (entropy(p),), len(all_idx), True, observed)

        chosen = self.choose_instances()
        idx = all_idx if chosen is None else chosen
        key = (-1,) if chosen is None else tuple(np.unique(m.subsets[idx]).tolist())
        order: list[int] = []
        p = self.posterior(observed, idx)
        entropies = [entropy(p)]
        while entropies[-1] >= self.entropy_threshold:
            remaining = [i for i in range(m.n_extractors) if i not in observed]
            if not remaining:
                if len(idx) == len(all_idx):
                    break
                idx, key, observed = all_idx, (-1,), {}  # the paper: k = n and C_U != U -> C_U = U, k = 0
                p = self.posterior(observed, idx)
                entropies.append(entropy(p))
                continue
            pick = self._pick(observed, idx, remaining, key)
            observed[pick] = substate(pick)
            if pick not in order:
                order.append(pick)
            p = self.posterior(observed, idx)
            entropies.append(entropy(p))
        return self._finish(p, tuple(order), tuple(entropies), len(idx), len(idx) == len(all_idx), observed)

    def _finish(self, p, selected, entropies, n_instances, used_all, observed) -> StepResult:
        self._past.append(dict(observed))
        return StepResult(
            int(np.argmax(p)), p, tuple(selected), tuple(entropies), int(n_instances), bool(used_all)
        )

    def __call__(self, image: NDArray[np.uint8]) -> int:
        """Policy interface: the action code for ``image``."""
        return self.step(image).action
