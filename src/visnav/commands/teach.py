"""`visnav teach elevator`: task-model-based interactive teaching in the simulated building."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import OutOption, OverwriteOption, SeedOption, command_run, print_summary, stages

TASKS = ("elevator",)


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""

    @app.command()
    def teach(
        task: Annotated[str, typer.Argument(help="The task to teach: 'elevator' (take an elevator).")],
        world: Annotated[
            str, typer.Option(help="Simulated building: 'office' or 'random' (seeded).")
        ] = "office",
        answers: Annotated[
            Path | None, typer.Option(help="Scripted-answers file (YAML); default: the simulated user.")
        ] = None,
        interactive: Annotated[
            bool, typer.Option("--interactive", help="Answer the robot's queries in the terminal.")
        ] = False,
        strategy: Annotated[
            str,
            typer.Option(help="'lazy' (ask when a primitive needs it) or 'eager' (ask everything first)."),
        ] = "lazy",
        db: Annotated[
            Path | None,
            typer.Option(help="Knowledge store (SQLite) to use and keep (default: in the run folder)."),
        ] = None,
        model: Annotated[
            str, typer.Option(help="Task-model file (YAML) or a shipped model's name.")
        ] = "take_elevator",
        trials: Annotated[
            int | None, typer.Option(min=1, help="Run this many randomised buildings instead (success rate).")
        ] = None,
        import_bundle: Annotated[
            Path | None, typer.Option("--import", help="Import a knowledge bundle (JSON) into --db first.")
        ] = None,
        plan: Annotated[
            bool,
            typer.Option(
                "--plan", help="Only print what is given, missing and derivable, and the ask order."
            ),
        ] = False,
        pointing_error: Annotated[
            float, typer.Option("--pointing-error", min=0.0, help="Simulated user's pointing error std [m].")
        ] = 0.1,
        detection_worlds: Annotated[
            int | None,
            typer.Option("--detection-worlds", min=0, help="Random buildings for the detection figures."),
        ] = None,
        jobs: Annotated[int, typer.Option(min=1, help="Trials run in parallel processes.")] = 1,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
    ) -> None:
        """Teach the robot a task (paper: Iwase, Miura & Shirai), asking only for the missing knowledge, then
        let it go from floor 1 to floor 2 by itself; a second run with the stored knowledge asks nothing."""
        from visnav.errors import ConfigError, require_file
        from visnav.teaching.engine import STRATEGIES

        if task not in TASKS:
            raise ConfigError(f"task ({task!r}) must be one of: {', '.join(TASKS)}")
        if strategy not in STRATEGIES:
            raise ConfigError(f"--strategy ({strategy!r}) must be one of: {', '.join(STRATEGIES)}")
        if answers is not None and interactive:
            raise ConfigError("give either --answers or --interactive, not both")
        from visnav.pipelines.teach import WORLDS

        if world not in WORLDS:
            raise ConfigError(f"--world ({world!r}) must be one of: {', '.join(WORLDS)}")
        if answers is not None:
            from visnav.teaching.dialogue import ScriptedUser

            ScriptedUser.from_file(require_file(answers, "scripted-answers file (YAML)", "--answers"))
        from visnav.teaching.model import load_task_model

        load_task_model(model)  # a malformed or unknown model fails here, before any output
        if import_bundle is not None:
            require_file(import_bundle, "knowledge bundle (JSON)", "--import")
        if db is not None and db.is_dir():
            raise ConfigError(f"--db {db}: is a folder, expected an SQLite file (it is created if missing)")
        config = {
            "task": task, "world": world, "answers": answers, "interactive": interactive,
            "strategy": strategy, "db": db, "model": model, "trials": trials, "import": import_bundle,
            "pointing_error_m": pointing_error, "detection_worlds": detection_worlds, "jobs": jobs,
        }
        if plan:
            from visnav.pipelines.teach import scope_for

            _print_plan(model, db, scope_for(world, seed), import_bundle)
            return
        if trials is not None:
            from visnav.pipelines.teach import run_trials

            with (
                command_run(
                    out, f"teach-elevator-trials-{trials}", overwrite=overwrite, seed=seed, config=config
                ) as folder,
                stages(total=trials + 2) as on_stage,
            ):
                metrics = run_trials(
                    folder,
                    n_trials=trials,
                    seed=seed,
                    strategy=strategy,
                    model=model,
                    detection_worlds=detection_worlds,
                    jobs=jobs,
                    on_stage=on_stage,
                )
            ttg = metrics["time_to_goal_s"]
            print_summary(
                folder,
                {
                    "trials": metrics["n_trials"],
                    "success rate": metrics["success_rate"],
                    "time to goal, median [s]": ttg["median"] if ttg["median"] is not None else "n/a",
                    "queries asked / expected": f"{metrics['queries_asked']} / {metrics['queries_expected']}",
                    "re-asks": metrics["re_asks"],
                    "second-run queries": metrics["second_run_queries"],
                    "failures": len(metrics["failures"]),
                },
            )
            for failure in metrics["failures"]:
                typer.echo(f"  trial {failure['trial']}: {failure['reason']}")
            return
        from visnav.pipelines.teach import teach_elevator

        with (
            command_run(out, f"teach-elevator-{world}", overwrite=overwrite, seed=seed, config=config)
            as folder,
            stages(total=5) as on_stage,
        ):
            if import_bundle is not None:
                from visnav.pipelines.teach import scope_for

                _import(
                    import_bundle, db if db is not None else folder / "knowledge.sqlite",
                    scope_for(world, seed),
                )
            metrics = teach_elevator(
                folder,
                world=world,
                answers=answers,
                interactive=interactive,
                strategy=strategy,
                db=db,
                seed=seed,
                model=model,
                pointing_error_m=pointing_error,
                detection_worlds=10 if detection_worlds is None else detection_worlds,
                on_stage=on_stage,
            )
        print_summary(
            folder,
            {
                "reached the goal (both runs)": metrics["success"],
                "queries asked / expected": f"{metrics['queries_asked']} / {metrics['queries_expected']}",
                "re-asks": metrics["re_asks"],
                "second-run queries": metrics["second_run_queries"],
                "time to goal (second run) [s]": metrics["time_to_goal_s"],
                **({"failure": metrics["failure"]} if metrics["failure"] else {}),
            },
        )


def _import(path: Path, db: Path, scope: str) -> None:
    from visnav.teaching.store import KnowledgeStore, read_bundle

    with KnowledgeStore(db) as store:
        n = store.import_bundle(read_bundle(path), scope=scope, source=path.name)
    typer.echo(f"imported {n} knowledge pieces from {path} into {db}")


def _print_plan(model: str, db: Path | None, scope: str, import_bundle: Path | None) -> None:
    from visnav.teaching.analysis import analyse
    from visnav.teaching.model import load_task_model
    from visnav.teaching.store import KnowledgeStore, read_bundle

    task = load_task_model(model)
    known: set[str] = set()
    if import_bundle is not None:
        known |= {p["name"] for p in read_bundle(import_bundle)["pieces"]}
    if db is not None and db.exists():
        with KnowledgeStore(db) as store:
            known |= set(store.load(scope))
    a = analyse(task, known=known)
    typer.echo(task.describe())
    typer.echo(f"given:     {', '.join(a.given) or '-'}")
    typer.echo(f"derivable: {', '.join(a.derivable) or '-'}")
    typer.echo(f"missing:   {', '.join(a.missing) or '-'}  ({a.queries_expected} queries, in this order)")
