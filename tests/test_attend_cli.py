"""`visnav attend train | run | eval` on tiny settings (in-process, settings patched smaller)."""

from __future__ import annotations

import json

import pytest

from visnav.cli import main
from visnav.pipelines import attend as attend_pipeline

TINY = attend_pipeline.AttendSettings(
    n_earlier_episodes=1,
    n_candidates=2,
    n_generated=1,
    n_train_episodes=3,
    n_val_episodes=1,
    max_samples=120,
    max_iter=5,
    joint_iter=3,
    n_runs=1,
    max_steps=60,
    sweep_thresholds=(0.9,),
    random_sizes=(1,),
    greedy_sizes=(2,),
    joint=True,
)


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setattr(attend_pipeline.AttendSettings, "small", classmethod(lambda cls: TINY))


def _run(args):
    try:
        main(args)
    except SystemExit as exc:
        return exc.code
    return 0


def test_train_run_and_eval(tiny, tmp_path):
    assert _run(["attend", "train", "--small", "--task", "door-tiles", "--out", str(tmp_path / "t")]) in (
        0,
        None,
    )
    model = tmp_path / "t" / "attention_model.npz"
    assert model.is_file()
    trained = json.loads((tmp_path / "t" / "metrics.json").read_text())
    assert trained["task"] == "door-tiles" and trained["n_extractors"] == 5
    args = ["attend", "run", "--small", "--model", str(model), "--runs", "1", "--out", str(tmp_path / "r")]
    assert _run(args) in (0, None)
    run = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert run["task"] == "door-tiles" and 0 < run["time_ratio_select_over_all"]
    args = ["attend", "eval", "--small", "--model", str(model), "--runs", "1", "--out", str(tmp_path / "m")]
    assert _run(args) in (0, None)
    saved = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert set(saved["modes"]) == {"select", "all", "single", "random"}
    assert saved["modes"]["single"]["mean_extractors_per_step"] == 1.0
    args = [
        "attend",
        "eval",
        "--small",
        "--task",
        "poster-door",
        "--seeds",
        "1",
        "--out",
        str(tmp_path / "e"),
    ]
    assert _run(args) in (0, None)
    metrics = json.loads((tmp_path / "e" / "metrics.json").read_text())
    keys = (
        "success_rate",
        "success_rate_all_extractors",
        "success_rate_random",
        "success_rate_single",
        "mean_extractors_per_step",
        "n_extractors",
        "time_ratio_select_over_all",
    )
    for key in keys:
        assert key in metrics and key in metrics["tasks"]["poster-door"], key
    assert metrics["n_extractors"] == 5
    assert 0.0 <= metrics["mean_extractors_per_step"] <= 5.0
    per_method = metrics["tasks"]["poster-door"]["methods"]
    for m in (
        "select",
        "select-joint",
        "all",
        "all-joint",
        "single",
        "greedy",
        "random",
        "logreg",
        "select@0.9",
    ):
        assert set(per_method[m]) >= {
            "success_rate",
            "success_ci95",
            "mean_extractors_per_step",
            "seconds_per_step",
        }
    assert per_method["all"]["mean_extractors_per_step"] == 5.0
    assert per_method["single"]["mean_extractors_per_step"] == 1.0
    for name in ("attention_tradeoff.png", "extractor_map.png", "entropy.png", "report.html", "run.json"):
        assert (tmp_path / "e" / name).is_file(), name
    unit = json.loads((tmp_path / "e" / "units" / "poster-door_seed0.json").read_text())
    assert unit["methods"]["select"]["success"] == [bool(s) for s in unit["methods"]["select"]["success"]]
    assert all(type(s) is bool for s in unit["methods"]["select"]["success"])  # (True == 1 passes above)
    assert len(unit["methods"]["all"]["success"]) == TINY.n_runs


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (
            ["attend", "eval", "--task", "fly"],
            "--task ('fly') must be one of poster-door, door-tiles, light-poster",
        ),
        (["attend", "eval", "--seeds", "0"], "--seeds (0) must be >= 1"),
        (["attend", "eval", "--runs", "0"], "--runs (0) must be >= 1"),
        (["attend", "train", "--mapping", "both"], "--mapping ('both') must be one of independent, joint"),
        (["attend", "eval", "--task", "door-tiles", "--model", "m.npz"], "--task and --model exclude"),
        (["attend", "eval", "--task", "door-tiles", "--log", "run.txt"], "--log run.txt: must end in .mcap"),
        (["attend", "train", "--rerun", "run.mcap"], "--rerun run.mcap: must end in .rrd"),
        (["attend", "eval", "--methods", "select,fly"], "--methods: unknown method 'fly'"),
    ],
)
def test_bad_options_are_one_line_errors(tmp_path, capsys, args, fragment):
    assert _run([*args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0]
    assert not (tmp_path / "x").exists()


def test_missing_model_is_one_line_error(tmp_path, capsys):
    assert _run(["attend", "run", "--model", str(tmp_path / "nope.npz"), "--out", str(tmp_path / "e")]) == 2
    assert "visnav: error:" in capsys.readouterr().err
