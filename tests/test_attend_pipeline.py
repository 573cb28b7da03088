"""Pooling of the attention benchmark: per-method figures, 95 % intervals, the claims, run design."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import binomtest

from visnav.errors import ConfigError
from visnav.pipelines.attend import (
    AttendSettings,
    parse_methods,
    parse_tasks,
    parse_variant,
    pool_units,
    run_choices,
    train_task,
)
from visnav.sim.attention_worlds import TASKS

SETTINGS = replace(
    AttendSettings.small(),
    n_runs=4,
    sweep_thresholds=(0.9,),
    random_sizes=(1,),
    greedy_sizes=(2,),
    joint=True,
    methods=None,
)


def _unit(task, seed, success, n_ext=3, rng=None):
    """A fake unit result: every method with 4 runs of 10 steps; ``success[m]`` wins out of 4."""
    rng = rng or np.random.default_rng(seed)
    methods = {}
    for m in SETTINGS.method_names():
        k = success.get(m, 2)
        per_step = {"all": n_ext, "all-joint": n_ext, "logreg": n_ext, "single": 1}.get(m, 2)
        secs = 1e-3 * per_step
        methods[m] = {
            "success": [True] * k + [False] * (4 - k),
            "steps": [10] * 4,
            "extractors": [10 * per_step] * 4,
            "seconds": [10 * secs] * 4,
            "collided": [False] * 4,
        }
    return {
        "task": task,
        "seed": seed,
        "methods": methods,
        "extractor_seconds": list(rng.random(n_ext)),
        "extractor_calls": [5] * n_ext,
        "n_extractors": n_ext,
        "extractors": [f"e{i}" for i in range(n_ext)],
        "validation": {},
        "train_seconds": 1.0,
        "traces": [],
    }


def test_pooling_and_claims():
    good = {"select": 4, "all": 4, "random": 1, "single": 1}
    weak = {"select": 2, "all": 4, "random": 4, "single": 4}
    units = [_unit("poster-door", s, good) for s in (0, 1)] + [_unit("door-tiles", s, weak) for s in (0, 1)]
    m = pool_units(units, SETTINGS)
    t = m["tasks"]["poster-door"]
    assert t["success_rate"] == 1.0 and t["success_rate_random"] == 0.25 and t["success_rate_single"] == 0.25
    sel = t["methods"]["select"]
    ci = binomtest(8, 8).proportion_ci(0.95, method="wilson")
    assert sel["success_ci95"] == pytest.approx([ci.low, ci.high])
    assert sel["n_runs"] == 8 and sel["success_rate_per_seed"] == [1.0, 1.0]
    assert sel["mean_extractors_per_step"] == 2.0 and t["methods"]["all"]["mean_extractors_per_step"] == 3.0
    assert t["time_ratio_select_over_all"] == pytest.approx(2.0 / 3.0)
    # over all tasks: 12 of 16 for select
    assert m["success_rate"] == pytest.approx(12 / 16) and m["n_extractors"] == 3
    claims = m["claims"]
    assert claims["select_within_5_points_of_all"] == {"poster-door": True, "door-tiles": False}
    assert claims["random_and_single_15_points_below_all"] == {"poster-door": True, "door-tiles": False}
    assert claims["n_tasks_random_and_single_15_points_below_all"] == 1
    assert claims["select_time_at_most_40_percent_of_all"]["poster-door"] is False  # 2/3 > 0.4
    assert claims["all_met"] is False
    assert set(t["extractor_ms"]) == {"0:e0", "1:e1", "2:e2"}


def test_run_design_and_task_names():
    two = TASKS["poster-door"]
    assert [run_choices(two, r) for r in range(5)] == [
        ("left", "left"),
        ("left", "right"),
        ("right", "left"),
        ("right", "right"),
        ("left", "left"),
    ]
    assert [run_choices(TASKS["door-tiles"], r) for r in range(3)] == [("left",), ("right",), ("left",)]
    assert parse_tasks("all") == list(TASKS)
    assert parse_tasks("door-tiles, light-poster") == ["door-tiles", "light-poster"]
    with pytest.raises(ConfigError, match="--task"):
        parse_tasks("door-tiles,fly")
    picked = parse_methods("greedy,select@0.8,all")
    assert picked == ("select", "single", "random", "greedy", "select@0.8", "all")
    picked = parse_methods("random-2,select@1g0.05,logreg,all-joint")
    assert picked[4:] == ("random-2", "select@1g0.05", "logreg", "all-joint")
    for bad in ("select@", "random-x", "select@-1", "fly"):
        with pytest.raises(ConfigError, match="--methods"):
            parse_methods(bad)
    variant = "select[count_threshold=2;shortlist=4;gain_threshold=0.01]"
    assert parse_methods(variant)[-1] == variant
    assert parse_variant(variant) == {"count_threshold": 2, "shortlist": 4, "gain_threshold": 0.01}
    for bad in ("select[fly=1]", "select[shortlist=0.5]", "select[shortlist]", "select[shortlist=4"):
        with pytest.raises(ConfigError, match="--methods"):
            parse_methods(bad)


def test_a_variant_method_is_the_selector_with_those_options(monkeypatch):
    import visnav.pipelines.attend as attend

    model = SimpleNamespace(n_extractors=10)
    trained = SimpleNamespace(model=model, greedy_order=[0], validation={"select_mean_extractors": 1.0})
    seen = {}
    monkeypatch.setattr(attend, "_selector", lambda m, settings, mode, **kw: seen.update(kw, mode=mode))
    attend._policy(trained, AttendSettings(), "select[shortlist=4;max_extractors=5]")
    assert seen == {"shortlist": 4, "max_extractors": 5, "mode": "select"}


def test_shared_renders_change_nothing():
    """Two methods of a run share images while their actions agree; what each sees is unchanged."""
    from visnav.pipelines.attend import _rng, _SharedRenders
    from visnav.sim.attention_episodes import run_closed_loop
    from visnav.sim.attention_worlds import sample_variant

    v = sample_variant(TASKS["door-tiles"], _rng(5, 1), max_steps=12)
    start = v.task.start_pose(_rng(5, 2))
    actions = [0, 0, 1, 0, 2, 0, 0, 0, 1, 1, 0, 0]

    seen: dict[str, list[int]] = {}

    def policy(seq, name):
        it = iter(seq)
        seen[name] = []

        def act(image):
            seen[name].append(int(image.astype(np.int64).sum()))
            return next(it)

        return act

    plain = run_closed_loop(v.task, v.renderer(), policy(actions, "plain"), _rng(5, 3), start_pose=start)
    shared = _SharedRenders(v.renderer())
    first = run_closed_loop(v.task, shared, policy(actions, "first"), _rng(5, 3), start_pose=start)
    n_cached = len(shared._cache)
    other = [0, 0, 1, 0, 1] + actions[5:]  # agrees for five steps, then differs
    second = run_closed_loop(v.task, shared, policy(other, "second"), _rng(5, 3), start_pose=start)
    alone = run_closed_loop(v.task, v.renderer(), policy(other, "alone"), _rng(5, 3), start_pose=start)
    assert np.array_equal(plain.poses, first.poses) and np.array_equal(second.poses, alone.poses)
    assert seen["plain"] == seen["first"] and seen["second"] == seen["alone"]
    assert n_cached < len(shared._cache) < 2 * n_cached  # the first five images were shared


def test_tradeoff_figure_plots_the_pooled_figures(monkeypatch, tmp_path):
    """Each curve point is a method's mean over seeds (x: extractors or ms per step, y: success), its
    error bar the standard deviation of the per-seed success; selection's curve holds the swept H_th."""
    import matplotlib

    matplotlib.use("Agg")
    import visnav.eval
    from visnav.pipelines.attend_plots import plot_tradeoff

    figs = []
    real = visnav.eval.save_figure

    def keep(path, fig, **kw):
        figs.append(fig)
        return real(path, fig, **kw)

    monkeypatch.setattr(visnav.eval, "save_figure", keep)
    units = [
        _unit("poster-door", 0, {"select": 4, "select@0.9": 1, "all": 4}),
        _unit("poster-door", 1, {"select": 2, "select@0.9": 1, "all": 3}),
    ]
    m = pool_units(units, SETTINGS)
    out = plot_tradeoff(tmp_path / "t.png", m, SETTINGS)
    assert out.is_file() and len(figs) == 1
    ax_ext, ax_time = figs[0].axes[0], figs[0].axes[1]  # first row: poster-door
    for ax in (ax_ext, ax_time):
        sel = next(c for c in ax.containers if c.get_label() == "selection (H_th swept)")
        x, y = sel.lines[0].get_xdata(), sel.lines[0].get_ydata()
        # select@0.9 and select: both 2 extractors (2 ms) per step
        assert list(x) == pytest.approx([2.0, 2.0])
        assert sorted(y) == pytest.approx([0.25, 0.75])
        segs = sel.lines[2][0].get_segments()
        spans = sorted(float(s[1][1] - s[0][1]) for s in segs)
        assert spans == pytest.approx([0.0, 2 * 0.25])  # std of (1.0, 0.5) is 0.25; of (0.25, 0.25) 0
        allx = next(c for c in ax.containers if c.get_label() == "all extractors")
        assert allx.lines[0].get_ydata()[0] == pytest.approx(7 / 8)
        assert allx.lines[0].get_xdata()[0] == pytest.approx(3.0)


def test_data_aggregation_adds_the_selectors_states_to_the_training_data():
    settings = replace(AttendSettings.small(), n_train_episodes=2)
    plain = train_task(TASKS["door-tiles"], settings, seed=3)
    aggregated = train_task(
        TASKS["door-tiles"], replace(settings, aggregate_rounds=1, aggregate_episodes=2), seed=3
    )
    n_expert = plain.validation["n_train_instances"]
    n_added = aggregated.validation["n_aggregated_instances"]
    assert plain.validation["n_aggregated_instances"] == 0 and n_added > 0
    assert aggregated.validation["n_train_instances"] == n_expert + n_added
    assert len(aggregated.model.actions) == n_expert + n_added
    # the expert's instances come first and are unchanged
    np.testing.assert_array_equal(aggregated.model.actions[:n_expert], plain.model.actions)
