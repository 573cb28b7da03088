"""What the robot learns before the task: mapping matrices, supervised substates, temporal subsets.

Seed 000, third paper, "State learning": the robot collects supervised successful instances
``u = (I^u, a^u)`` of the task; for each extractor ``F_i`` a mapping matrix ``W_i`` gives the substate
``s_i = W_i^T vec(I_c)`` (:mod:`visnav.attention.vlassis`, Eq. 1); the instances ``U`` are divided
into temporally ordered subsets ``U_j`` by ISODATA on ``c^u = (s^u, a^u, t^u / L)``
(:mod:`visnav.attention.isodata`).

Two ways to learn the ``W_i`` (``mapping``):

* ``"independent"``: each ``W_i`` minimises the risk of its own substate ``s_i``;
* ``"joint"``: all ``W_i`` together minimise the risk of the product state ``s_E = (s_1, ..., s_n)``,
  as the paper states (:class:`~visnav.attention.vlassis.JointKernelRiskProjection`, started from
  the independent fits).

The result is an :class:`AttentionModel` (plain arrays; :meth:`AttentionModel.save` /
:meth:`AttentionModel.load`, one ``.npz``).
"""

from __future__ import annotations

import io as _io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from visnav.attention.extractors import FeatureExtractor, check_images, information_gain
from visnav.attention.isodata import Isodata, segment_instances
from visnav.attention.vlassis import JointKernelRiskProjection, KernelRiskProjection, scott_bandwidth
from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.io import atomic_write

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["MAPPINGS", "AttentionLearner", "AttentionModel", "TrainingData"]

MAPPINGS = ("independent", "joint")
_FORMATS = ("visnav-attention-1", "visnav-attention-2")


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
    image_shape : (int, int)
    mapping : {"independent", "joint"}
    task : str
        The task the model was trained for ("" when unknown).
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
    mapping: str = "independent"
    task: str = ""

    @property
    def n_extractors(self) -> int:
        return len(self.extractors)

    @property
    def n_subsets(self) -> int:
        return int(self.subsets.max()) + 1

    def substate(self, i: int, image: NDArray[np.uint8]) -> FloatArray:
        """Run extractor ``i`` on one image (H, W) and map it: ``s_i``, shape (d_i,)."""
        return (self.extractors[i].compress(image) - self.means[i]) @ self.components[i]

    def map_features(self, i: int, features: FloatArray) -> FloatArray:
        """``s_i`` of extractor outputs ``vec(I_c)`` already computed, (N, D_i) -> (N, d_i)."""
        return (np.asarray(features, dtype=float) - self.means[i]) @ self.components[i]

    def save(self, path: str | Path) -> Path:
        """Write the model as one ``.npz`` (atomically); the extractors are stored as JSON inside."""
        meta = {
            "extractors": [f.to_dict() for f in self.extractors],
            "n_actions": self.n_actions,
            "image_shape": list(self.image_shape),
            "mapping": self.mapping,
            "task": self.task,
            "format": _FORMATS[-1],
        }
        arrays: dict[str, NDArray] = {
            "meta": np.array(json.dumps(meta)),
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
                if meta.get("format") not in _FORMATS:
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
                    mapping=str(meta.get("mapping", "independent")),
                    task=str(meta.get("task", "")),
                )
        except (KeyError, ValueError, OSError) as exc:
            raise DataFormatError(path, f"not a visnav attention model: {exc}") from exc


@dataclass(frozen=True)
class TrainingData:
    """The supervised instances with every extractor's output computed once.

    Attributes
    ----------
    features : list of ndarray (N, D_i)
        ``vec(I_c)`` of extractor ``i`` for every instance.
    actions : ndarray of shape (N,)
    time_fraction : ndarray of shape (N,)
        ``t^u / L`` of each instance in its episode.
    image_shape : (int, int)
    """

    features: list[FloatArray]
    actions: IntArray
    time_fraction: FloatArray
    image_shape: tuple[int, int]

    @classmethod
    def concatenate(cls, parts: Sequence[TrainingData]) -> TrainingData:
        """The instances of ``parts`` in order (same extractors and image shape)."""
        if not parts:
            raise ConfigError("no training data to concatenate")
        first = parts[0]
        for k, p in enumerate(parts[1:], 1):
            if len(p.features) != len(first.features) or p.image_shape != first.image_shape:
                raise ConfigError(
                    f"training data part {k}: {len(p.features)} extractors on {p.image_shape} images, "
                    f"part 0: {len(first.features)} on {first.image_shape}"
                )
        return cls(
            [np.concatenate(fs) for fs in zip(*(p.features for p in parts), strict=True)],
            np.concatenate([p.actions for p in parts]),
            np.concatenate([p.time_fraction for p in parts]),
            first.image_shape,
        )


class AttentionLearner:
    """Learns an :class:`AttentionModel` from supervised episodes (module docstring).

    Parameters
    ----------
    extractors : sequence of FeatureExtractor
    n_actions : int, default=4
    n_components : int, default=3
        Dimension ``d_i`` of every substate.
    max_samples : int, default=1200
        Instances used to fit each ``W_i`` (the risk is O(N^2)); all instances are kept as data.
    max_iter : int, default=60
    mapping : {"independent", "joint"}, default="independent"
    joint_iter : int, default=40
        Iterations of the joint descent (``mapping="joint"``).
    isodata : Isodata or None
        The clusterer of ``c^u`` (default ``Isodata(n_clusters=8, min_samples=max(10, N // 60))``).
    task : str, default=""
    random_state : int, default=0
    """

    def __init__(
        self,
        extractors: Sequence[FeatureExtractor],
        *,
        n_actions: int = 4,
        n_components: int = 3,
        max_samples: int = 1200,
        max_iter: int = 60,
        mapping: str = "independent",
        joint_iter: int = 40,
        isodata: Isodata | None = None,
        task: str = "",
        random_state: int = 0,
    ) -> None:
        self.extractors = list(extractors)
        self.n_actions = n_actions
        self.n_components = n_components
        self.max_samples = max_samples
        self.max_iter = max_iter
        self.mapping = mapping
        self.joint_iter = joint_iter
        self.isodata = isodata
        self.task = task
        self.random_state = random_state

    def fit(self, episodes: Sequence[tuple[NDArray[np.uint8], IntArray]]) -> AttentionModel:
        """``episodes``: ``(images (T, H, W) uint8, actions (T,))`` pairs, each a successful run."""
        return self.fit_data(self.features(episodes))

    def features(self, episodes: Sequence[tuple[NDArray[np.uint8], IntArray]]) -> TrainingData:
        """Validate the episodes and run every extractor on every image once."""
        if not self.extractors:
            raise ConfigError("no feature extractors given")
        if self.mapping not in MAPPINGS:
            raise ConfigError(f"mapping ({self.mapping!r}) must be one of {MAPPINGS}")
        if len(episodes) == 0:
            raise ConfigError("no supervised episodes given")
        imgs, acts, times = [], [], []
        shape = None
        for k, (images, actions) in enumerate(episodes):
            a = np.asarray(actions, dtype=np.int64).reshape(-1)
            if a.shape[0] == 0:
                raise ConfigError(f"episode {k} is empty (0 instances)")
            im = check_images(images)
            shape = im.shape[1:]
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
        assert shape is not None
        return TrainingData(
            [f.transform(images) for f in self.extractors], actions, np.concatenate(times), tuple(shape)
        )

    def fit_data(self, data: TrainingData, mapping: str | None = None) -> AttentionModel:
        """Learn from features already computed (``mapping`` overrides the learner's)."""
        mapping = self.mapping if mapping is None else mapping
        if mapping not in MAPPINGS:
            raise ConfigError(f"mapping ({mapping!r}) must be one of {MAPPINGS}")
        if mapping == "joint":
            joint = self._joint_fit(data)
            means, comps = joint.means_, joint.components_
        else:
            fits = [
                KernelRiskProjection(
                    self.n_components,
                    max_iter=self.max_iter,
                    max_samples=self.max_samples,
                    random_state=self.random_state + i,
                ).fit(X, data.actions)
                for i, X in enumerate(data.features)
            ]
            means, comps = [f.mean_ for f in fits], [f.components_ for f in fits]
        return self._assemble(data, means, comps, mapping)

    def _joint_fit(self, data: TrainingData) -> JointKernelRiskProjection:
        """The mapping matrices fitted jointly on the product state (the learner's settings)."""
        return JointKernelRiskProjection(
            self.n_components,
            max_iter=self.joint_iter,
            max_samples=self.max_samples,
            independent_iter=self.max_iter,
            random_state=self.random_state,
        ).fit(data.features, data.actions)

    def fit_both(self, data: TrainingData) -> tuple[AttentionModel, AttentionModel]:
        """The independent and the joint model from the same features. The independent one is
        :meth:`fit_data`'s (the joint fit starts from independent fits of its own, on its one
        sample), so a run's independent model does not depend on whether the joint one is fitted too."""
        joint = self._joint_fit(data)
        independent = self.fit_data(data, "independent")
        return independent, self._assemble(data, joint.means_, joint.components_, "joint")

    def _assemble(
        self, data: TrainingData, means: list[FloatArray], comps: list[FloatArray], mapping: str
    ) -> AttentionModel:
        n = len(data.actions)
        states = [(X - m) @ c for X, m, c in zip(data.features, means, comps, strict=True)]
        h = scott_bandwidth(min(n, self.max_samples), self.n_components)
        bws = np.full(len(states), h)
        gains = np.array(
            [_subsampled_gain(s, data.actions, h, self.max_samples, self.random_state) for s in states]
        )
        clusterer = self.isodata or Isodata(
            n_clusters=8, min_samples=max(10, n // 60), random_state=self.random_state
        )
        seg = segment_instances(
            np.hstack(states), data.actions, data.time_fraction, self.n_actions, clusterer
        )
        return AttentionModel(
            extractors=self.extractors,
            means=list(means),
            components=list(comps),
            bandwidths=bws,
            states=states,
            actions=data.actions,
            subsets=seg.labels,
            n_actions=self.n_actions,
            info_gain=gains,
            image_shape=data.image_shape,
            mapping=mapping,
            task=self.task,
        )


def _subsampled_gain(s: FloatArray, a: IntArray, h: float, max_samples: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(a), min(len(a), max_samples), replace=False)
    return information_gain(s[idx], a[idx], h)
