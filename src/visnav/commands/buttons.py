"""`visnav eval buttons`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import OutOption, OverwriteOption, SeedOption, command_run, print_summary, stages


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""

    @eval_app.command("buttons")
    def eval_buttons(
        dir: Annotated[
            Path | None,
            typer.Option(
                "--dir",
                help="Folder of photos with Pascal-VOC .xml boxes (default: $VISNAV_DATA/elevator_buttons).",
            ),
        ] = None,
        iou: Annotated[float, typer.Option(min=0.05, max=1.0, help="IoU of a true positive.")] = 0.5,
        mode: Annotated[
            str,
            typer.Option(
                help=(
                    "rules: shape search + panel layout (nothing learned); plain: without the layout "
                    "reasoning; verifier: + a HOG/logistic-regression verifier fitted on --train-dir "
                    "(leave-one-photo-out when that is --dir or not given); synthetic: that verifier "
                    "fitted on panels rendered by the simulator (--seed)."
                )
            ),
        ] = "rules",
        train_dir: Annotated[
            Path | None,
            typer.Option("--train-dir", help="Annotated photos to fit the verifier on (--mode verifier)."),
        ] = None,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
    ) -> None:
        """Precision and recall of button detection on annotated elevator-panel photos."""
        from visnav.datasets.paths import dataset_dir
        from visnav.errors import ConfigError, require_dir
        from visnav.pipelines.buttons_eval import MODES, evaluate_buttons

        if mode not in MODES:
            raise ConfigError(f"--mode ({mode!r}) must be one of: {', '.join(MODES)}")

        folder_in = (
            require_dir(dir, "annotated photo folder", "--dir") if dir else dataset_dir("elevator_buttons")
        )
        if train_dir is not None:
            require_dir(train_dir, "annotated photo folder", "--train-dir")
        config = {"dir": folder_in, "iou": iou, "mode": mode, "train_dir": train_dir}
        with (
            command_run(out, "eval-buttons", overwrite=overwrite, seed=seed, config=config) as folder,
            stages(total=4 if mode in ("verifier", "synthetic") else 3) as on_stage,
        ):
            metrics = evaluate_buttons(
                folder_in,
                folder,
                mode=mode,
                train_folder=train_dir,
                seed=seed,
                iou_threshold=iou,
                on_stage=on_stage,
            )
        print_summary(
            folder,
            {
                "method": metrics["method"],
                "images": metrics["n_images"],
                "annotated buttons": metrics["n_annotated_buttons"],
                "precision": metrics["precision"],
                "recall": metrics["recall"],
                "seconds per photo": metrics["seconds_per_image"],
            },
        )
