"""Feature extractors, the attention model, the online selection loop and its baselines."""

from __future__ import annotations

import numpy as np
import pytest

from visnav.attention.baselines import LogisticPolicy, greedy_subsets
from visnav.attention.extractors import (
    FeatureExtractor,
    check_images,
    fixed_bank,
    generate_extractors,
    information_gain,
)
from visnav.attention.model import AttentionLearner, AttentionModel
from visnav.attention.selector import AttentionSelector, entropy
from visnav.errors import ConfigError, DataNotFoundError
from visnav.sim.attention_episodes import STOP, corridor_task, expert_action, record_episodes, run_closed_loop
from visnav.sim.camera import CameraRenderer


def _synthetic_episode(rng, n=60):
    """Images whose left/right brightness decides the action (0 forward, 1 left, 2 right), plus texture."""
    actions = rng.integers(0, 3, n)
    images = np.clip(rng.normal(110, 20, (n, 240, 320)), 0, 255).astype(np.uint8)
    images[actions == 1, :, :160] = 220
    images[actions == 2, :, 160:] = 220
    return images, actions


def _bank():
    return [
        FeatureExtractor(name="intensity", kind="intensity", sigma=3.0, grid=(3, 4)),
        FeatureExtractor(
            name="grad-v", kind="gradient", theta_rad=np.pi / 2, sigma=2.0, region=(0.0, 0.2), grid=(2, 4)
        ),
        FeatureExtractor(name="gabor", kind="gabor", theta_rad=0.0, wavelength_px=8.0, grid=(3, 4)),
    ]


@pytest.fixture(scope="module")
def learnt():
    rng = np.random.default_rng(3)
    eps = [_synthetic_episode(rng) for _ in range(3)]
    learner = AttentionLearner(
        _bank(), n_actions=4, n_components=2, max_samples=180, max_iter=15, joint_iter=10
    )
    data = learner.features(eps)
    independent, joint = learner.fit_both(data)
    return learner, data, independent, joint


def test_extractors_shapes_kinds_and_roundtrip(rng):
    img = rng.integers(0, 256, (2, 240, 320), dtype=np.uint8)
    wide_gabor = FeatureExtractor(name="g4", kind="gabor", sigma=4.0, wavelength_px=12.0, grid=(3, 4))
    for f in fixed_bank() + _bank() + [FeatureExtractor(name="e", kind="edges", grid=(4, 4)), wide_gabor]:
        x = f.transform(img)
        assert x.shape == (2, f.n_features) and np.all(np.isfinite(x))
        assert FeatureExtractor.from_dict(f.to_dict()) == f
    # intensity of a constant image is that constant everywhere
    flat = np.full((240, 320), 51, np.uint8)
    assert np.allclose(FeatureExtractor(name="i", kind="intensity").compress(flat), 51 / 255, atol=1e-6)
    # a vertical edge excites the u-gradient, not the v-gradient
    step = np.zeros((240, 320), np.uint8)
    step[:, 160:] = 200
    gu = FeatureExtractor(name="u", kind="gradient", theta_rad=0.0).compress(step).max()
    gv = FeatureExtractor(name="v", kind="gradient", theta_rad=np.pi / 2).compress(step).max()
    assert gu > 10 * max(gv, 1e-9)


def test_wide_gabor_on_the_pyramid_is_tuned_like_the_full_filter():
    """sigma 4 px runs on pyramid level 1 with sigma 2: stripes of its wavelength excite it, stripes
    of the other orientation far less (the filter it stands for is orientation-tuned the same way)."""
    cols = np.arange(320)
    vertical = np.tile(np.where((cols // 6) % 2 == 0, 200, 50).astype(np.uint8), (240, 1))
    rows = np.arange(240)
    horizontal = np.tile(np.where((rows // 6) % 2 == 0, 200, 50).astype(np.uint8)[:, None], (1, 320))
    g = FeatureExtractor(name="g", kind="gabor", sigma=4.0, theta_rad=0.0, wavelength_px=12.0)
    assert g._level == 1
    assert g.compress(vertical).mean() > 5 * g.compress(horizontal).mean()


def test_bad_images_and_parameters():
    with pytest.raises(ConfigError, match="240 x 320"):
        check_images(np.zeros((2, 120, 160), np.uint8))
    with pytest.raises(ConfigError, match="uint8"):
        check_images(np.zeros((1, 240, 320)))
    with pytest.raises(ConfigError, match="empty"):
        check_images(np.zeros((0, 240, 320), np.uint8))
    with pytest.raises(ConfigError, match="kind"):
        FeatureExtractor(name="x", kind="sift")
    with pytest.raises(ConfigError, match="region"):
        FeatureExtractor(name="x", kind="intensity", region=(0.6, 0.2))


def test_information_gain_orders_features(rng):
    a = rng.integers(0, 2, 300)
    informative = np.column_stack([a + 0.1 * rng.standard_normal(300), rng.standard_normal(300)])
    noise = rng.standard_normal((300, 2))
    assert information_gain(informative, a, 0.3) > 0.5
    assert information_gain(noise, a, 0.3) < 0.1 < information_gain(informative, a, 0.3)


def test_learner_bad_input(rng):
    images, actions = _synthetic_episode(rng, n=10)
    learner = AttentionLearner(_bank()[:1], max_samples=50, max_iter=3, n_components=2)
    with pytest.raises(ConfigError, match="single action"):
        learner.fit([(images, np.zeros(10, int))])
    with pytest.raises(ConfigError, match="empty"):
        learner.fit([(images, actions), (images[:0], actions[:0])])
    with pytest.raises(ConfigError, match="no supervised episodes"):
        learner.fit([])
    with pytest.raises(ConfigError, match="240 x 320"):
        learner.fit([(images[:, :100], actions)])
    with pytest.raises(ConfigError, match="images but"):
        learner.fit([(images, actions[:5])])
    with pytest.raises(ConfigError, match="mapping"):
        AttentionLearner(_bank(), mapping="both").fit([(images, actions)])


def _modes(model, images, threshold=0.3):
    out = {}
    for mode, kw in (
        ("select", {}),
        ("all", {}),
        ("subset", {"subset": [0]}),
        ("random", {"random_size": 1.5}),
    ):
        sel = AttentionSelector(
            model, mode=mode, entropy_threshold=threshold, rng=np.random.default_rng(0), **kw
        )
        out[mode] = [sel.step(im) for im in images]
    return out


def test_selector_decides_with_fewer_extractors(learnt, tmp_path):
    _, _, m, _ = learnt
    assert m.info_gain[0] == m.info_gain.max()  # brightness halves: the intensity extractor informs most
    images, actions = _synthetic_episode(np.random.default_rng(11), n=40)
    res = _modes(m, images)
    acc = {k: np.mean([s.action == a for s, a in zip(v, actions, strict=True)]) for k, v in res.items()}
    size = {k: np.mean([len(s.selected) for s in v]) for k, v in res.items()}
    assert acc["select"] >= 0.9 and acc["all"] >= 0.9 and acc["subset"] >= 0.9
    assert size["select"] < size["all"] == 3.0 and size["subset"] == 1.0
    assert 1.2 < size["random"] < 1.8  # floor / ceil of 1.5, half and half on average
    for st in res["select"]:
        # the loop stops as soon as H(A | S_o) is below H_th, or when all extractors are used
        assert st.entropies[-1] < 0.3 or len(st.selected) == 3
        assert st.probabilities.sum() == pytest.approx(1.0)
        assert st.action == int(np.argmax(st.probabilities))
        # only the chosen extractors were computed, each timed
        assert len(st.extractor_s) == len(st.selected) and all(t >= 0 for t in st.extractor_s)
        assert st.step_s >= sum(st.extractor_s)
    # the first choice on all instances is the extractor with the least expected entropy
    assert res["select"][0].selected[0] == 0
    # save / load gives the same decisions; the mapping and the task name travel with the model
    path = m.save(tmp_path / "model.npz")
    m2 = AttentionModel.load(path)
    assert m2.mapping == "independent" and m2.n_subsets == m.n_subsets
    sel_a, sel_b = AttentionSelector(m), AttentionSelector(m2)
    assert [sel_a(im) for im in images[:10]] == [sel_b(im) for im in images[:10]]
    with pytest.raises(DataNotFoundError):
        AttentionModel.load(tmp_path / "missing.npz")
    with pytest.raises(ConfigError, match="240 x 320"):
        sel_a.step(np.zeros((100, 100), np.uint8))


def test_selection_is_lazy(learnt):
    """An extractor that is not chosen is never run (no precomputation of the rest)."""
    _, _, m, _ = learnt
    calls: list[int] = []

    class Counting(AttentionModel):
        def substate(self, i, image):
            calls.append(i)
            return super().substate(i, image)

    counting = Counting(**{k: getattr(m, k) for k in m.__dataclass_fields__})
    images, _ = _synthetic_episode(np.random.default_rng(12), n=20)
    sel = AttentionSelector(counting, mode="select", entropy_threshold=0.3)
    steps = [sel.step(im) for im in images]
    assert len(calls) == sum(len(s.selected) for s in steps) < 3 * len(images)


def test_budget_caps_the_extractors_computed(learnt):
    """``max_extractors`` bounds what a step computes; without it the loop may run every extractor."""
    _, _, m, _ = learnt
    images, _ = _synthetic_episode(np.random.default_rng(13), n=30)
    free = AttentionSelector(m, entropy_threshold=0.01)  # a threshold the posterior seldom reaches
    capped = AttentionSelector(m, entropy_threshold=0.01, max_extractors=1)
    free_steps, capped_steps = [free.step(im) for im in images], [capped.step(im) for im in images]
    assert max(len(s.selected) for s in free_steps) == m.n_extractors
    assert all(len(s.selected) == 1 for s in capped_steps)
    # the first pick is the same with or without the budget
    assert [s.selected[0] for s in capped_steps] == [s.selected[0] for s in free_steps]
    with pytest.raises(ConfigError, match="max_extractors"):
        AttentionSelector(m, max_extractors=m.n_extractors + 1)


def test_floor_makes_a_confident_step_compute_more(learnt):
    """``min_extractors`` keeps selecting below ``H_th`` until that many are computed, in the same
    order the loop would have taken; the default (0) is the paper's rule."""
    _, _, m, _ = learnt
    images, _ = _synthetic_episode(np.random.default_rng(14), n=30)
    paper = AttentionSelector(m, entropy_threshold=5.0)  # above any entropy: nothing to compute
    one = AttentionSelector(m, entropy_threshold=5.0, min_extractors=1)
    two = AttentionSelector(m, entropy_threshold=5.0, min_extractors=2)
    assert all(paper.step(im).selected == () for im in images)
    one_steps, two_steps = [one.step(im) for im in images], [two.step(im) for im in images]
    assert all(len(s.selected) == 1 for s in one_steps)
    assert all(len(s.selected) == 2 for s in two_steps)
    assert [s.selected[0] for s in two_steps] == [s.selected[0] for s in one_steps]
    with pytest.raises(ConfigError, match="min_extractors"):
        AttentionSelector(m, min_extractors=-1)
    with pytest.raises(ConfigError, match="min_extractors"):
        AttentionSelector(m, min_extractors=3, max_extractors=2)


def test_expected_entropy_without_the_stacked_states(learnt):
    """Extractors of unequal dimension cannot be stacked: the per-extractor path gives the same."""
    _, _, m, _ = learnt
    sel = AttentionSelector(m)
    idx = np.arange(len(m.actions))
    raw = sel._raw_log_kernel({0: m.states[0][3]}, idx)
    stacked = sel._expected_raw(raw, idx, 1, [1, 2])
    sel._wide = None
    assert np.allclose(sel._expected_raw(raw, idx, 1, [1, 2]), stacked, rtol=1e-12)


def test_bad_selector_options(learnt):
    _, _, m, _ = learnt
    with pytest.raises(ConfigError, match="mode"):
        AttentionSelector(m, mode="some")
    with pytest.raises(ConfigError, match="random_size"):
        AttentionSelector(m, mode="random")
    with pytest.raises(ConfigError, match="subset"):
        AttentionSelector(m, mode="subset", subset=[0, 0])
    with pytest.raises(ConfigError, match="prior_weight"):
        AttentionSelector(m, prior_weight=0.0)


def test_posterior_by_hand(learnt):
    """P = (n_eff P_kernel + alpha P_prior) / (n_eff + alpha) with the relative kernel weights."""
    _, _, m, _ = learnt
    assert entropy(np.array([0.5, 0.5])) == pytest.approx(np.log(2))
    sel = AttentionSelector(m, prior_weight=2.0)
    idx = np.arange(len(m.actions))
    prior = sel.posterior({}, idx)
    assert np.allclose(prior, np.bincount(m.actions, minlength=4) / len(idx))
    u = int(np.flatnonzero(m.actions == 1)[0])
    obs = {0: m.states[0][u], 2: m.states[2][u]}
    p = sel.posterior(obs, idx)
    scale = len(idx) ** (-1 / (4 + 4)) / len(idx) ** (-1 / (2 + 4))  # two 2-d substates
    logk = -sum(
        ((m.states[i] - s) ** 2).sum(1) / (2 * (scale * m.bandwidths[i]) ** 2) for i, s in obs.items()
    )
    k = np.exp(logk - logk.max())
    n_eff = k.sum() ** 2 / (k**2).sum()
    by_hand = (n_eff * np.bincount(m.actions, weights=k, minlength=4) / k.sum() + 2.0 * prior) / (n_eff + 2.0)
    assert np.allclose(p, by_hand) and np.argmax(p) == 1


def test_expected_entropy_against_a_loop(learnt):
    """The vectorised expected entropies equal a plain loop over outcomes and voters."""
    _, _, m, _ = learnt
    sel = AttentionSelector(m, n_expect=5, n_voters=12, prior_weight=2.0)
    idx = np.arange(len(m.actions))
    obs = {0: m.states[0][7]}
    raw = sel._raw_log_kernel(obs, idx)
    got = sel._expected_raw(raw, idx, 1, [1, 2])
    scale2 = sel._joint_scale(2) ** 2
    voters = idx[np.argsort(-raw, kind="stable")[:12]]
    w = np.exp((raw[voters] - raw[voters].max()) / scale2)
    prior = np.bincount(m.actions, minlength=4) / len(idx)
    for c, value in zip([1, 2], got, strict=True):
        hs = []
        for v in range(5):
            kern = np.array(
                [
                    0.0
                    if u == v
                    else w[u]
                    * np.exp(
                        -np.sum((m.states[c][voters[u]] - m.states[c][voters[v]]) ** 2)
                        / (2 * m.bandwidths[c] ** 2 * scale2)
                    )
                    for u in range(12)
                ]
            )
            counts = np.bincount(m.actions[voters], weights=kern, minlength=4)
            n_eff = kern.sum() ** 2 / (kern**2).sum()
            p = (n_eff * counts / kern.sum() + 2.0 * prior) / (n_eff + 2.0)
            hs.append(-np.sum(p * np.log(np.maximum(p, 1e-12))))
        assert value == pytest.approx(np.dot(w[:5], hs) / w[:5].sum(), rel=1e-9)


def test_joint_mapping_model_and_baselines(learnt):
    learner, data, independent, joint = learnt
    assert joint.mapping == "joint" and joint.n_extractors == independent.n_extractors
    # the joint fit changed the mapping matrices, each still maps to n_components
    assert any(not np.allclose(a, b) for a, b in zip(independent.components, joint.components, strict=True))
    assert all(c.shape[1] == 2 for c in joint.components)
    images, actions = _synthetic_episode(np.random.default_rng(13), n=40)
    val = [f.transform(images) for f in learner.extractors]
    order, scores = greedy_subsets(independent, val, actions, 2)
    assert order[0] == 0 and len(set(order)) == 2 and scores[0] >= 0.9
    assert scores[1] >= scores[0] - 0.05
    with pytest.raises(ConfigError, match="max_size"):
        greedy_subsets(independent, val, actions, 5)
    logistic = LogisticPolicy(learner.extractors, C=1.0).fit(data)
    assert logistic.score(val, actions) >= 0.9
    st = logistic.step(images[0])
    assert st.selected == (0, 1, 2) and len(st.extractor_s) == 3 and st.action == actions[0]


def test_the_independent_model_does_not_depend_on_the_joint_fit(learnt):
    """With fewer samples than instances (each fit draws its own), fit_both's independent model is
    fit_data's, whether or not the joint matrices are fitted beside it."""
    learner, data, _, _ = learnt
    sampled = AttentionLearner(
        _bank(), n_actions=4, n_components=2, max_samples=60, max_iter=15, joint_iter=5
    )
    assert len(data.actions) > 60
    independent, _ = sampled.fit_both(data)
    alone = sampled.fit_data(data, "independent")
    assert all(np.array_equal(a, b) for a, b in zip(alone.components, independent.components, strict=True))


def test_corridor_expert_and_closed_loop():
    task = corridor_task("left", max_steps=80)
    renderer = CameraRenderer(task.world, noise_sigma=0.0)
    rng = np.random.default_rng(5)
    eps = record_episodes(task, renderer, 1, rng, perturb_prob=0.0)
    assert len(eps) == 1 and eps[0].success and eps[0].actions[-1] == STOP
    assert eps[0].images.shape[1:] == (240, 320) and eps[0].images.dtype == np.uint8
    assert np.linalg.norm(eps[0].poses[-1, :2] - task.goal_xy) < task.stop_radius_m
    assert expert_action(task, [0.6, 0.0, 0.0]) == 0  # on the route, heading along it: forward
    assert expert_action(task, [0.6, 0.0, 1.0]) == 2  # turned left of the route: turn right
    # the segment-following expert turns in place at a corner, not before it
    cornered = corridor_task("left", corner_radius_m=0.35)
    corner = cornered.route_xy[1]
    assert expert_action(cornered, [corner[0] - 1.0, 0.0, 0.0]) == 0
    assert expert_action(cornered, [corner[0] - 0.2, 0.0, 0.0]) == 1
    # a policy that stops at once fails
    res = run_closed_loop(task, renderer, lambda im: STOP, rng, start_pose=eps[0].poses[0])
    assert not res.success and res.n_steps == 1
    with pytest.raises(ConfigError, match="branch"):
        corridor_task("up")


def test_generate_extractors_keeps_the_most_informative(rng):
    images, actions = _synthetic_episode(rng, n=40)
    gen = generate_extractors(images, actions, 2, rng, n_candidates=3, max_samples=40, task_name="toy")
    assert len(gen) == 2 and all(g.origin == "toy" for g in gen)
    varied = generate_extractors(images, actions, 3, rng, n_candidates=6, max_samples=40, max_per_kind=1)
    assert len({g.kind for g in varied}) == len(varied)
    with pytest.raises(ConfigError, match="all the same"):
        generate_extractors(images, np.zeros(len(actions), int), 1, rng)


def test_training_data_concatenates_in_order():
    from visnav.attention.model import TrainingData

    a = TrainingData([np.zeros((2, 3)), np.ones((2, 1))], np.array([0, 1]), np.array([0.0, 1.0]), (4, 5))
    b = TrainingData([np.ones((1, 3)), np.zeros((1, 1))], np.array([2]), np.array([0.5]), (4, 5))
    c = TrainingData.concatenate([a, b])
    assert [f.shape for f in c.features] == [(3, 3), (3, 1)]
    np.testing.assert_array_equal(c.actions, [0, 1, 2])
    np.testing.assert_array_equal(c.time_fraction, [0.0, 1.0, 0.5])
    with pytest.raises(ConfigError, match="part 1"):
        TrainingData.concatenate([a, TrainingData(b.features[:1], b.actions, b.time_fraction, (4, 5))])
