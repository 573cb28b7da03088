"""Choose the selector's thresholds on the tune seeds (docs/evaluation.md, "Visual attention").

Runs ``visnav attend eval``'s units on the *tune* seeds (default 100 and 101, never the reported
seeds 0-2) with a grid of entropy thresholds ``H_th`` and gain thresholds ``g``
(``select@H`` / ``select@HgG``), prints per configuration the pooled success, extractors per step
and time per step relative to all extractors, and the rule's choice: the configuration of least
time per step whose success is within ``--margin`` (default 0.03) of all extractors' on the tune
seeds (if none, the one of highest success).

With ``--variants`` it compares selector options instead of the threshold grid: each variant is a
``;``-separated list of ``key=value`` (``visnav.pipelines.attend.VARIANT_OPTIONS``), variants separated
by ``|``, each run as the method ``select[...]`` beside ``select``, ``all``, ``single`` and ``random``, and
the same rule picks among them (``--methods`` adds other methods). ``--settings`` changes the
experiment for every method (e.g. the training's data aggregation,
``aggregate_rounds=1;aggregate_episodes=10``). The constants of 2026-12-21 (``docs/evaluation.md``) came from

    --seeds 100,101,102,103 --runs 20 --variants "count_threshold=0;shortlist=10|count_threshold=1000|
    count_threshold=0;shortlist=10;max_extractors=5|..."

(written there in full).

Run: ``nice -n 5 .venv/bin/python benchmarks/attention_tune.py [--seeds 100,101] [--runs 12]
[--workers 2] [--variants V] [--out runs/attend-tune]``; it writes the run folder of ``visnav attend eval``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from visnav.eval import Report
from visnav.pipelines.attend import AttendSettings, evaluate_tasks, parse_methods
from visnav.sim.attention_worlds import TASKS


def _settings(text: str) -> dict[str, int | float]:
    """``key=value;...`` of numeric :class:`AttendSettings` fields (``--settings``)."""
    fields = {k: type(v) for k, v in vars(AttendSettings()).items() if isinstance(v, int | float)}
    out: dict[str, int | float] = {}
    for part in filter(None, (t.strip() for t in text.split(";"))):
        key, _, value = (t.strip() for t in part.partition("="))
        if key not in fields:
            raise SystemExit(f"--settings: {key!r} is not a numeric setting ({', '.join(fields)})")
        try:
            out[key] = fields[key](value)
        except ValueError:
            raise SystemExit(f"--settings: {key} must be {fields[key].__name__}, got {value!r}") from None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100,101")
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--margin", type=float, default=0.03)
    ap.add_argument("--thresholds", default="0.45,0.6,0.8,1.0")
    ap.add_argument("--gains", default="0.05,0.1")
    ap.add_argument("--variants", default="", help="selector options, e.g. 'shortlist=4|history=3'")
    ap.add_argument("--methods", default="", help="more methods beside the variants, e.g. 'greedy,logreg'")
    ap.add_argument(
        "--settings",
        default="",
        help="experiment settings for every method, e.g. 'aggregate_rounds=1;aggregate_episodes=10'",
    )
    ap.add_argument("--out", type=Path, default=Path("runs/attend-tune"))
    args = ap.parse_args()
    base = replace(AttendSettings(), **_settings(args.settings))
    if args.variants or args.methods:
        variants = ",".join(f"select[{v.strip()}]" for v in args.variants.split("|") if v.strip())
        methods = parse_methods(",".join(["select,all,single,random", args.methods, variants]))
        settings = replace(base, n_runs=args.runs, methods=methods, joint=False)
    else:
        thresholds = tuple(float(v) for v in args.thresholds.split(","))
        gains = tuple(float(v) for v in args.gains.split(","))
        settings = replace(
            base,
            n_runs=args.runs,
            sweep_thresholds=thresholds,
            sweep_gains=gains,
            random_sizes=(1, 2, 3),
            greedy_sizes=(2, 3),
        )
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",")]
    report = Report("attention tune")
    metrics = evaluate_tasks(args.out, list(TASKS), seeds, settings, report, workers=args.workers)
    all_ = metrics["methods"]["all"]
    print(f"seeds={seeds} runs_per_unit={args.runs} all_success={all_['success_rate']:.3f}")
    rows = []
    for name, v in metrics["methods"].items():
        if not name.startswith("select") or "joint" in name:
            continue
        ratio = v["seconds_per_step"] / all_["seconds_per_step"]
        per_task = {t: m["methods"][name]["success_rate"] for t, m in metrics["tasks"].items()}
        rows.append((name, v["success_rate"], v["mean_extractors_per_step"], ratio, per_task))
        tasks = " ".join(f"{t}={s:.2f}" for t, s in per_task.items())
        print(
            f"{name:18s} success={v['success_rate']:.3f} extractors={v['mean_extractors_per_step']:.2f} "
            f"time_ratio={ratio:.3f} {tasks}"
        )
    for name in ("all", "random", "single", "greedy", "logreg", "all-joint", "select-joint"):
        v = metrics["methods"].get(name)
        if v is None:
            continue
        print(f"{name:18s} success={v['success_rate']:.3f} extractors={v['mean_extractors_per_step']:.2f}")
    ok = [r for r in rows if r[1] >= all_["success_rate"] - args.margin]
    choice = min(ok, key=lambda r: r[3]) if ok else max(rows, key=lambda r: r[1])
    print(f"choice={choice[0]} success={choice[1]:.3f} time_ratio={choice[3]:.3f} within_margin={bool(ok)}")


if __name__ == "__main__":
    main()
