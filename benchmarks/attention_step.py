"""Per-step cost of the online attention loop (selection) against evaluating every extractor.

Side by side on the same held-out images of a junction task (rendered by visnav.sim.camera), per
image one after the other (fair under a fluctuating load), CPU time of this thread
(``time.thread_time``) with OpenCV and BLAS on one thread:

* ``select``: the paper's loop (instance sets, Eq. 2 entropy, expected-entropy choice, argmax);
* ``all``: every extractor, the posterior on all instances (the textbook way);
* ``floor``: only the extractors ``select`` chose, run without any selection bookkeeping;
* ``logreg``: logistic regression on every extractor's output.

Prints ``key=value`` lines: milliseconds per step of each, ``ratio_select_over_all`` (< 1: compute
saved), ``ratio_floor_over_all``, the mean number of extractors per step and each extractor's cost.

Run: ``nice -n 5 .venv/bin/python benchmarks/attention_step.py [--task poster-door] [--seed 100]
[--small]`` (trains the task's models first, on that seed: a tune seed by default).
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from visnav.pipelines.attend import AttendSettings, _rng, _selector, train_task
from visnav.sim.attention_worlds import record_task_episodes, task_spec


def _timed(fn, image) -> tuple[float, object]:
    t0 = time.thread_time()
    out = fn(image)
    return time.thread_time() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="poster-door")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--small", action="store_true")
    args = ap.parse_args()
    settings = AttendSettings.small() if args.small else AttendSettings()
    spec = task_spec(args.task)
    cv2.setNumThreads(1)
    with threadpool_limits(1):
        trained = train_task(spec, settings, args.seed)
        model = trained.model
        eps = record_task_episodes(spec, args.episodes, _rng(args.seed, 999))
        images = np.concatenate([e.images for e in eps])
        sel_all, sel = _selector(model, settings, "all"), _selector(model, settings, "select")
        t = {"all": 0.0, "select": 0.0, "floor": 0.0, "logreg": 0.0}
        chosen = []
        for rep in range(2):  # the first pass warms the caches; the second is timed
            sel.reset()
            for im in images:
                dt_all, _ = _timed(sel_all.step, im)
                dt_sel, st = _timed(sel.step, im)
                t0 = time.thread_time()
                for i in st.selected:
                    model.substate(i, im)
                dt_floor = time.thread_time() - t0
                dt_log, _ = _timed(trained.logistic.step, im)
                if rep == 1:
                    t["all"] += dt_all
                    t["select"] += dt_sel
                    t["floor"] += dt_floor
                    t["logreg"] += dt_log
                    chosen.append(st.selected)
        cost = {}
        for f in model.extractors:
            t0 = time.thread_time()
            for im in images:
                f.compress(im)
            cost[f.name] = (time.thread_time() - t0) / len(images)
    n = len(images)
    print(f"task={spec.name} seed={args.seed} n_steps={n} n_extractors={model.n_extractors}")
    print(f"mean_extractors_per_step_select={np.mean([len(c) for c in chosen]):.3f}")
    for key, value in t.items():
        print(f"ms_per_step_{key}={1e3 * value / n:.4f}")
    print(f"ratio_select_over_all={t['select'] / t['all']:.3f}")
    print(f"ratio_floor_over_all={t['floor'] / t['all']:.3f}")
    print(f"ratio_logreg_over_all={t['logreg'] / t['all']:.3f}")
    for name, value in cost.items():
        print(f"ms_extractor_{name}={1e3 * value:.4f}")


if __name__ == "__main__":
    main()
