"""run_many: same results in task order on every backend; clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.pipelines.runner import DaskUnavailableError, run_many


def mc_task(task: dict) -> dict:
    """A module-level (picklable) Monte Carlo run: its result depends only on its seed."""
    rng = np.random.default_rng(task["seed"])
    return {"seed": task["seed"], "mean": float(rng.normal(size=2000).mean())}


def failing_task(task: int) -> int:
    if task == 3:
        raise ValueError("run 3 diverged")
    return task


TASKS = [{"seed": s} for s in (5, 1, 9, 2, 7, 3)]


def _expected():
    return [mc_task(t) for t in TASKS]


def test_serial_and_process_pool_agree_in_task_order():
    serial = run_many(mc_task, TASKS, workers=0)
    assert serial == _expected()
    pooled = run_many(mc_task, TASKS, workers=2)
    assert pooled == serial
    assert [r["seed"] for r in pooled] == [t["seed"] for t in TASKS]


def test_progress_callback_counts_every_task():
    seen = []
    run_many(mc_task, TASKS, workers=0, progress=lambda done, total: seen.append((done, total)))
    assert seen == [(i, len(TASKS)) for i in range(1, len(TASKS) + 1)]
    assert run_many(mc_task, TASKS[:2], workers=0, progress=True) == _expected()[:2]


def test_errors_are_raised_not_swallowed():
    with pytest.raises(ValueError, match="run 3 diverged"):
        run_many(failing_task, range(6), workers=2)
    with pytest.raises(ConfigError):
        run_many(mc_task, TASKS, workers=-1)
    assert run_many(mc_task, [], workers=2) == []


def test_dask_local_cluster_gives_the_same_results(require_extra):
    distributed = require_extra("distributed", "dist")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        by_address = run_many(mc_task, TASKS, scheduler=cluster.scheduler_address)
        with distributed.Client(cluster) as client:
            by_client = run_many(mc_task, TASKS, scheduler=client)
            with pytest.raises(ValueError, match="run 3 diverged"):
                run_many(failing_task, range(6), scheduler=client)
    assert by_address == by_client == _expected()


def test_unreachable_scheduler_is_a_clear_error(require_extra):
    require_extra("distributed", "dist")
    with pytest.raises(DaskUnavailableError, match="cannot reach the Dask scheduler"):
        run_many(mc_task, TASKS, scheduler="tcp://127.0.0.1:9", timeout_s=1.0)


def test_missing_dask_is_a_clear_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(DaskUnavailableError, match=r"visnav\[dist\]"):
        run_many(mc_task, TASKS, scheduler="tcp://127.0.0.1:8786")
