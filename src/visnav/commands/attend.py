"""`visnav attend train|run|eval`: visual attention by information gain on the corridor task."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import OutOption, OverwriteOption, SeedOption, command_run, print_summary, stages

ModelOption = Annotated[
    Path, typer.Option("--model", help="Attention model file written by `visnav attend train`.")
]
SmallOption = Annotated[bool, typer.Option("--small", help="Small settings (a quick smoke run).")]


def _settings(small: bool):
    from visnav.pipelines.attend import AttendSettings

    return AttendSettings.small() if small else AttendSettings()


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
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        small: SmallOption = False,
    ) -> None:
        """Generate extractors on an earlier task, learn the mapping matrices and subsets; save the model."""
        from visnav.io import save_json
        from visnav.pipelines.attend import train_attention

        with (
            command_run(out, "attend-train", overwrite=overwrite, seed=seed, config={"small": small})
            as folder,
            stages(3) as on_stage,
        ):
            model = train_attention(_settings(small), seed, on_stage)
            path = model.save(folder / "attention_model.npz")
            summary = {
                "model": str(path),
                "n_extractors": model.n_extractors,
                "n_subsets": model.n_subsets,
                "n_training_instances": int(len(model.actions)),
            }
            save_json(folder / "metrics.json", summary | {"extractors": [f.name for f in model.extractors]})
        print_summary(folder, summary)

    def _evaluate(
        model_path: Path, seed: int, out: Path | None, overwrite: bool, small: bool, name: str, modes
    ) -> None:
        from visnav.attention.selector import AttentionModel
        from visnav.commands.common import check_out
        from visnav.errors import require_file
        from visnav.eval import Report
        from visnav.pipelines.attend import evaluate_attention

        check_out(out, name, overwrite)
        model = AttentionModel.load(require_file(model_path, "attention model (.npz)", "--model"))
        report = Report("visnav attend")
        config = {"model": model_path, "small": small, "modes": list(modes)}
        with (
            command_run(out, name, overwrite=overwrite, seed=seed, config=config) as folder,
            stages(2 + 2 * len(modes)) as on_stage,
        ):
            metrics = evaluate_attention(
                folder, model, _settings(small), report, seed=seed, modes=modes, on_stage=on_stage
            )
            report.write(folder / "report.html")
        print_summary(folder, {k: v for k, v in metrics.items() if isinstance(v, int | float | str)})

    @attend.command("run")
    def run(
        model: ModelOption,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        small: SmallOption = False,
    ) -> None:
        """Let the learnt selector drive the robot (closed loop) and against all extractors."""
        _evaluate(model, seed, out, overwrite, small, "attend-run", ("select", "all"))

    @attend.command("eval")
    def evaluate(
        model: ModelOption,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        small: SmallOption = False,
    ) -> None:
        """Selector vs all extractors, single best and random selection: success, agreement, cost."""
        _evaluate(model, seed, out, overwrite, small, "attend-eval", ("select", "all", "single", "random"))

    @eval_app.command("attend")
    def eval_attend(
        model: ModelOption,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        small: SmallOption = False,
    ) -> None:
        """Same as `visnav attend eval`."""
        _evaluate(model, seed, out, overwrite, small, "attend-eval", ("select", "all", "single", "random"))
