"""`visnav attend train|run|eval`: visual attention by information gain on the junction tasks."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import (
    LogOption,
    OutOption,
    OverwriteOption,
    RerunOption,
    SeedOption,
    check_log,
    command_run,
    print_summary,
    stages,
)

ModelOption = Annotated[
    Path, typer.Option("--model", help="Attention model file written by `visnav attend train`.")
]
SmallOption = Annotated[bool, typer.Option("--small", help="Small settings (a quick smoke run).")]
TaskOption = Annotated[
    str | None,
    typer.Option(
        "--task", help="Task name (poster-door, door-tiles, light-poster), a comma list, or 'all' (default)."
    ),
]
EvalModelOption = Annotated[
    Path | None,
    typer.Option(
        "--model",
        help="Evaluate this saved model on its task (select, all, single, random) instead of training.",
    ),
]
OneTaskOption = Annotated[
    str, typer.Option("--task", help="Task name: poster-door, door-tiles or light-poster.")
]
SeedsOption = Annotated[int, typer.Option("--seeds", help="Number of seeds: --seed, --seed + 1, ...")]
RunsOption = Annotated[
    int | None, typer.Option("--runs", help="Closed-loop runs per task and seed (default: 20, --small: 3).")
]
WorkersOption = Annotated[
    int, typer.Option("--workers", help="Processes for the task x seed units (0: in this process).")
]
MethodsOption = Annotated[
    str | None,
    typer.Option(
        "--methods",
        help="Comma list of methods to run (default: every method and the figure's sweeps); select, all, "
        "single and random are always run. E.g. select,select@0.8,select@1,all,single,random,greedy,logreg; "
        "select[key=value;...] is the selector with options changed, e.g. select[max_extractors=5].",
    ),
]
MappingOption = Annotated[
    str, typer.Option("--mapping", help="Mapping matrices: 'independent' or 'joint' (the product state).")
]


def _settings(small: bool, runs: int | None, methods: str | None = None):
    from dataclasses import replace

    from visnav.errors import ConfigError
    from visnav.pipelines.attend import AttendSettings, parse_methods

    settings = AttendSettings.small() if small else AttendSettings()
    if runs is not None:
        if runs < 1:
            raise ConfigError(f"--runs ({runs}) must be >= 1")
        settings = replace(settings, n_runs=runs)
    if methods is not None:
        names = parse_methods(methods)
        settings = replace(settings, methods=names, joint=any(n.endswith("-joint") for n in names))
    return settings


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""
    attend = typer.Typer(
        help="Visual attention: select feature extractors by information gain.",
        no_args_is_help=True,
        rich_markup_mode=None,
    )
    app.add_typer(attend, name="attend")

    @attend.command("train")
    def train(
        task: OneTaskOption = "poster-door",
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        small: SmallOption = False,
        mapping: MappingOption = "independent",
        log: LogOption = None,
        rerun: RerunOption = None,
    ) -> None:
        """Generate extractors on an earlier task, learn a task's mapping matrices and subsets; save."""
        from visnav.attention.model import MAPPINGS
        from visnav.errors import ConfigError
        from visnav.io import save_json
        from visnav.pipelines.attend import train_task
        from visnav.sim.attention_worlds import task_spec

        spec = task_spec(task)
        if mapping not in MAPPINGS:
            raise ConfigError(f"--mapping ({mapping!r}) must be one of {', '.join(MAPPINGS)}")
        check_log(log, rerun)
        settings = _settings(small, None)
        if mapping == "joint":
            from dataclasses import replace

            settings = replace(settings, joint=True)
        config = {"task": task, "small": small, "mapping": mapping}
        with (
            command_run(
                out, "attend-train", overwrite=overwrite, seed=seed, config=config, log=log, rerun=rerun
            ) as folder,
            stages(3) as on_stage,
        ):
            trained = train_task(spec, settings, seed, on_stage)
            model = trained.model_joint if mapping == "joint" else trained.model
            assert model is not None
            path = model.save(folder / "attention_model.npz")
            summary = {
                "model": str(path),
                "task": spec.name,
                "mapping": mapping,
                "n_extractors": model.n_extractors,
                "n_subsets": model.n_subsets,
                "n_training_instances": int(len(model.actions)),
            }
            save_json(
                folder / "metrics.json",
                summary
                | {"extractors": [f.name for f in model.extractors], "validation": trained.validation},
            )
        print_summary(folder, summary)

    @attend.command("run")
    def run(
        model: ModelOption,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        small: SmallOption = False,
        runs: RunsOption = None,
        log: LogOption = None,
        rerun: RerunOption = None,
    ) -> None:
        """Let the learnt selector drive the robot on its task (closed loop), and all extractors."""
        from visnav.attention.model import AttentionModel
        from visnav.commands.common import check_out
        from visnav.errors import require_file
        from visnav.eval import Report
        from visnav.pipelines.attend import run_model

        settings = _settings(small, runs)
        check_out(out, "attend-run", overwrite)
        check_log(log, rerun)
        loaded = AttentionModel.load(require_file(model, "attention model (.npz)", "--model"))
        report = Report("visnav attend run")
        config = {"model": str(model), "small": small, "runs": settings.n_runs}
        with (
            command_run(
                out, "attend-run", overwrite=overwrite, seed=seed, config=config, log=log, rerun=rerun
            ) as folder,
            stages(2) as on_stage,
        ):
            metrics = run_model(folder, loaded, settings, report, seed=seed, on_stage=on_stage)
            report.write(folder / "report.html")
        print_summary(folder, {k: v for k, v in metrics.items() if isinstance(v, int | float | str)})

    def _evaluate(
        task: str | None,
        model: Path | None,
        seed: int,
        seeds: int,
        out: Path | None,
        overwrite: bool,
        small: bool,
        runs,
        workers: int,
        log: Path | None = None,
        rerun: Path | None = None,
        methods: str | None = None,
    ) -> None:
        from visnav.attention.model import AttentionModel
        from visnav.commands.common import check_out
        from visnav.errors import ConfigError, require_file
        from visnav.eval import Report
        from visnav.pipelines.attend import evaluate_tasks, parse_tasks, run_model

        if model is not None and task is not None:
            raise ConfigError("--task and --model exclude each other (a model knows its task)")
        names = parse_tasks(task or "all")
        if methods is not None and model is not None:
            raise ConfigError("--methods is for --task (a saved model runs select, all, single, random)")
        settings = _settings(small, runs, methods)
        if seeds < 1:
            raise ConfigError(f"--seeds ({seeds}) must be >= 1")
        if workers < 0:
            raise ConfigError(f"--workers ({workers}) must be >= 0")
        check_out(out, "attend-eval", overwrite)
        check_log(log, rerun)
        loaded = None
        if model is not None:
            loaded = AttentionModel.load(require_file(model, "attention model (.npz)", "--model"))
        seed_list = list(range(seed, seed + seeds))
        report = Report("visnav attend eval")
        config = {
            "tasks": names,
            "seeds": seed_list,
            "small": small,
            "runs": settings.n_runs,
            "workers": workers,
            "methods": settings.method_names(),
        }
        if model is not None:
            config = {"model": str(model), "seed": seed, "small": small, "runs": settings.n_runs}
        with (
            command_run(
                out, "attend-eval", overwrite=overwrite, seed=seed, config=config, log=log, rerun=rerun
            ) as folder,
            stages(2 if loaded is None else 4) as on_stage,
        ):
            if loaded is None:
                metrics = evaluate_tasks(
                    folder, names, seed_list, settings, report, workers=workers, on_stage=on_stage
                )
            else:
                metrics = run_model(
                    folder,
                    loaded,
                    settings,
                    report,
                    seed=seed,
                    modes=("select", "all", "single", "random"),
                    on_stage=on_stage,
                )
            report.write(folder / "report.html")
        print_summary(folder, {k: v for k, v in metrics.items() if isinstance(v, int | float | str)})

    @attend.command("eval")
    def evaluate(
        task: TaskOption = None,
        model: EvalModelOption = None,
        seed: SeedOption = 0,
        seeds: SeedsOption = 3,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        small: SmallOption = False,
        runs: RunsOption = None,
        workers: WorkersOption = 0,
        methods: MethodsOption = None,
        log: LogOption = None,
        rerun: RerunOption = None,
    ) -> None:
        """The benchmark: per task and seed, train, then every method in closed loop (success, 95% CI,
        extractors and time per step); the trade-off figure."""
        _evaluate(task, model, seed, seeds, out, overwrite, small, runs, workers, log, rerun, methods)

    @eval_app.command("attend")
    def eval_attend(
        task: TaskOption = None,
        model: EvalModelOption = None,
        seed: SeedOption = 0,
        seeds: SeedsOption = 3,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        small: SmallOption = False,
        runs: RunsOption = None,
        workers: WorkersOption = 0,
        methods: MethodsOption = None,
        log: LogOption = None,
        rerun: RerunOption = None,
    ) -> None:
        """Same as `visnav attend eval`."""
        _evaluate(task, model, seed, seeds, out, overwrite, small, runs, workers, log, rerun, methods)
