"""The README's attention tables from two ``visnav attend eval`` run folders (tune and test seeds).

Run: ``python benchmarks/attention_tables.py --tune runs/attend-tune/metrics.json --test
runs/attend-eval/metrics.json [--test-seeds 3,4,5]``; prints the pooled table and the per-task table in
Markdown, ``-`` where a method was not run on those seeds. Time / all is a method's time per step over
that of ``all`` in the same run. ``--test-seeds`` pools only those seeds' units of the test run (from its
``units/`` folder) and prints the issue's claims for them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from visnav.pipelines.attend import AttendSettings, pool_units

POOLED = (
    "select",
    "select@0.45",
    "select@0.8",
    "select@1",
    "all",
    "single",
    "greedy",
    "random",
    "logreg",
    "select-joint",
    "all-joint",
)
PER_TASK = tuple(m for m in POOLED if m not in ("select@0.45", "select@1"))  # one threshold sweep point


def _cells(methods: dict, name: str, *, per_seed: bool = False, ms: bool = True) -> list[str]:
    v = methods.get(name)
    width = 3 + int(ms) + int(per_seed)
    if v is None:
        return ["-"] * width
    lo, hi = v["success_ci95"]
    out = [f"{v['success_rate']:.3f} [{lo:.2f}, {hi:.2f}]"]
    if per_seed:
        out.append(" ".join(f"{s:.2f}" for s in v["success_rate_per_seed"]))
    out.append(f"{v['mean_extractors_per_step']:.2f}")
    if ms:
        out.append(f"{1e3 * v['seconds_per_step']:.2f}")
    out.append(f"{v['seconds_per_step'] / methods['all']['seconds_per_step']:.3f}")
    return out


def _repool(metrics_path: Path, metrics: dict, seeds: set[int]) -> dict:
    """The test run's metrics re-pooled over the units of ``seeds`` only."""
    settings = metrics["settings"]
    units = [
        json.loads(p.read_text(encoding="utf-8"))
        for p in sorted((metrics_path.parent / "units").glob("*.json"))
    ]
    units = [u for u in units if int(u["seed"]) in seeds]
    if not units:
        raise SystemExit(f"no units of seeds {sorted(seeds)} in {metrics_path.parent / 'units'}")
    return pool_units(units, AttendSettings.from_dict(settings))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tune", type=Path, required=True)
    ap.add_argument("--test", type=Path, required=True)
    ap.add_argument("--test-seeds", default="", help="comma list: pool only these seeds of the test run")
    args = ap.parse_args()
    for path in (args.tune, args.test):
        if not path.is_file():
            raise SystemExit(f"{path}: no such metrics.json (run `visnav attend eval ... --out DIR` first)")
    tune, test = (json.loads(p.read_text(encoding="utf-8")) for p in (args.tune, args.test))
    if args.test_seeds:
        test = _repool(args.test, test, {int(s) for s in args.test_seeds.split(",")})
        keys = ("success_rate", "success_rate_all_extractors", "success_rate_random", "success_rate_single")
        keys += ("mean_extractors_per_step", "time_ratio_select_over_all")
        print(f"test seeds {args.test_seeds}: " + " ".join(f"{k}={test[k]:.4f}" for k in keys))
        print(json.dumps(test["claims"], indent=1))
    print(
        "| method | tune: success [95% CI] | tune: extractors / step | tune: ms / step | tune: time / all "
        "| test: success [95% CI] | test: extractors / step | test: ms / step | test: time / all |"
    )
    print("| --- | --- | ---: | ---: | ---: | --- | ---: | ---: | ---: |")
    for name in POOLED:
        if name in tune["methods"] or name in test["methods"]:
            print(
                "| "
                + " | ".join([f"`{name}`", *_cells(tune["methods"], name), *_cells(test["methods"], name)])
                + " |"
            )
    print()
    print(
        "| task | method | tune: success [95% CI] | tune: extractors / step | tune: time / all "
        "| test: success [95% CI] | test: success per seed | test: extractors / step | test: time / all |"
    )
    print("| --- | --- | --- | ---: | ---: | --- | --- | ---: | ---: |")
    for task in sorted(test["tasks"]):
        for name in PER_TASK:
            a, b = tune["tasks"][task]["methods"], test["tasks"][task]["methods"]
            if name in a or name in b:
                cells = [*_cells(a, name, ms=False), *_cells(b, name, per_seed=True, ms=False)]
                print("| " + " | ".join([task, f"`{name}`", *cells]) + " |")


if __name__ == "__main__":
    main()
