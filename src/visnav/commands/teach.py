"""`visnav teach elevator`: task-model-based interactive teaching in the simulated building;
`visnav teach serve`: the same, taught by a person in a web browser (the teaching console)."""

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
    command_run,
    print_summary,
    stages,
)

TASKS = ("elevator", "serve")


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""

    @app.command()
    def teach(
        task: Annotated[
            str,
            typer.Argument(
                help="'elevator' (teach the take-an-elevator task) or 'serve' (teach it in a web browser: "
                "the teaching console)."
            ),
        ],
        world: Annotated[
            str, typer.Option(help="Simulated building: 'office', 'small' or 'random' (seeded).")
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
        check_arrival: Annotated[
            bool,
            typer.Option(
                "--check-arrival/--no-check-arrival",
                help="Read the car's floor display before getting off (the paper does not check).",
            ),
        ] = True,
        reopen_probability: Annotated[
            float | None,
            typer.Option(
                "--reopen-probability",
                min=0.0,
                max=1.0,
                help="Chance that the door opens once more at the departure floor after the floor button "
                "was pushed (default: 0.2 with --trials, else 0).",
            ),
        ] = None,
        port: Annotated[
            int, typer.Option(min=0, max=65535, help="serve: the port (0: any free one).")
        ] = 8765,
        host: Annotated[
            str, typer.Option(help="serve: the address to listen on (default loopback; the token is "
                              "required on any address).")
        ] = "127.0.0.1",
        speed: Annotated[
            float, typer.Option(min=0.01, help="serve: simulated seconds per wall-clock second.")
        ] = 1.0,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        log: LogOption = None,
        rerun: RerunOption = None,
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
        if task == "serve":
            _serve(world, strategy, db, seed, model, port, host, speed, out, overwrite)
            return
        config = {
            "task": task, "world": world, "answers": answers, "interactive": interactive,
            "strategy": strategy, "db": db, "model": model, "trials": trials, "import": import_bundle,
            "pointing_error_m": pointing_error, "detection_worlds": detection_worlds, "jobs": jobs,
            "check_arrival": check_arrival, "reopen_probability": reopen_probability,
        }
        if plan:
            from visnav.pipelines.teach import scope_for

            _print_plan(model, db, scope_for(world, seed), import_bundle)
            return
        if trials is not None:
            from visnav.pipelines.teach import run_trials

            with (
                command_run(
                    out, f"teach-elevator-trials-{trials}", overwrite=overwrite, seed=seed, config=config,
                    log=log, rerun=rerun,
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
                    check_arrival=check_arrival,
                    reopen_probability=0.2 if reopen_probability is None else reopen_probability,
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
                    "floor-reading error rate": metrics["floor_reading_error_rate"],
                    "pointing error, median [m]": metrics["pointing_error_m"]["median"],
                    "failures": len(metrics["failures"]),
                },
            )
            for failure in metrics["failures"]:
                typer.echo(f"  trial {failure['trial']}: {failure['reason']}")
            return
        from visnav.pipelines.teach import teach_elevator

        with (
            command_run(
                out, f"teach-elevator-{world}", overwrite=overwrite, seed=seed, config=config, log=log,
                rerun=rerun,
            ) as folder,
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
                check_arrival=check_arrival,
                reopen_probability=0.0 if reopen_probability is None else reopen_probability,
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


def _serve(
    world: str,
    strategy: str,
    db: Path | None,
    seed: int,
    model: str,
    port: int,
    host: str,
    speed: float,
    out: Path | None,
    overwrite: bool,
) -> None:
    """``visnav teach serve``: the console until Ctrl-C; its run folder keeps the dialogue and the figures
    (question-to-robot times), the store (``--db``, default ``runs/teach-serve-<world>.sqlite``) lives on."""
    from visnav.commands.common import check_out
    from visnav.console.server import serve
    from visnav.console.session import ConsoleSession
    from visnav.io import atomic_write_text, save_json

    name = f"teach-serve-{world}"
    check_out(out, name, overwrite)
    db_path = db if db is not None else Path("runs") / f"{name}.sqlite"
    session = ConsoleSession(world=world, db=db_path, strategy=strategy, seed=seed, speed=speed, model=model)
    config = {"world": world, "strategy": strategy, "db": db_path, "model": model, "port": port,
              "host": host, "speed": speed}
    with command_run(out, name, overwrite=overwrite, seed=seed, config=config) as folder:
        try:
            serve(session, host=host, port=port)
        finally:
            atomic_write_text(folder / "transcript.txt", session.transcript.to_text())
            latency = session.latency()
            figures = {k: v for k, v in latency.items() if k != "rows"}
            save_json(
                folder / "metrics.json",
                {"latency_ms": figures, "questions": latency["rows"], "runs": session.runs},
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
