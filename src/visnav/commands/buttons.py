"""`visnav eval buttons` and `visnav train-buttons`."""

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
    check_out,
    command_run,
    print_summary,
    stages,
)


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""

    @eval_app.command("buttons")
    def eval_buttons(
        dir: Annotated[
            Path | None,
            typer.Option(
                "--dir",
                help=(
                    "Annotated photos: a Pascal-VOC folder (tN.jpg + tN.xml) or a YOLO split folder "
                    "(images/, labels/, data.yaml here or in the parent). Default: "
                    "$VISNAV_DATA/elevator_buttons."
                ),
            ),
        ] = None,
        iou: Annotated[float, typer.Option(min=0.05, max=1.0, help="IoU of a true positive.")] = 0.5,
        mode: Annotated[
            str,
            typer.Option(
                help=(
                    "cnn (the default: the higher F1 on the tune photos): a small convolutional detector "
                    "(ONNX, run by cv2.dnn) trained on the Sun Moon University photos (--model, default "
                    "the shipped network); "
                    "learned: candidates scored by networks trained on the Sun Moon University photos "
                    "and rendered panels (--model, default the shipped weights); rules: shape search + "
                    "panel layout (nothing learned); plain: without the layout reasoning; verifier: + a "
                    "HOG/logistic-regression verifier fitted on --train-dir (leave-one-photo-out when "
                    "that is --dir or not given); synthetic: that verifier fitted on rendered panels."
                )
            ),
        ] = "cnn",
        train_dir: Annotated[
            Path | None,
            typer.Option("--train-dir", help="Annotated photos to fit the verifier on (--mode verifier)."),
        ] = None,
        model: Annotated[
            Path | None,
            typer.Option(
                "--model",
                help="A model file of `visnav train-buttons`: .onnx (--mode cnn) or .npz (--mode learned).",
            ),
        ] = None,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        log: LogOption = None,
        rerun: RerunOption = None,
    ) -> None:
        """Precision and recall of button detection on annotated elevator-panel photos."""
        check_log(log, rerun)
        from visnav.datasets.paths import dataset_dir
        from visnav.errors import ConfigError, require_dir, require_file
        from visnav.pipelines.buttons_eval import MODES, evaluate_buttons

        if mode not in MODES:
            raise ConfigError(f"--mode ({mode!r}) must be one of: {', '.join(MODES)}")
        check_out(out, "eval-buttons", overwrite)
        folder_in = (
            require_dir(dir, "annotated photo folder", "--dir") if dir else dataset_dir("elevator_buttons")
        )
        if train_dir is not None:
            require_dir(train_dir, "annotated photo folder", "--train-dir")
        if model is not None:
            require_file(model, "button model", "--model")
        config = {"dir": folder_in, "iou": iou, "mode": mode, "train_dir": train_dir, "model": model}
        with (
            command_run(
                out, "eval-buttons", overwrite=overwrite, seed=seed, config=config, log=log, rerun=rerun
            ) as folder,
            stages(total=4 if mode in ("verifier", "synthetic") else 3) as on_stage,
        ):
            metrics = evaluate_buttons(
                folder_in,
                folder,
                mode=mode,
                train_folder=train_dir,
                seed=seed,
                iou_threshold=iou,
                model_path=model,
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
                "precision 95% (photo bootstrap)": metrics["precision_ci95"],
                "recall 95% (photo bootstrap)": metrics["recall_ci95"],
                "per-photo 10th percentile P / R": (
                    metrics["per_image_precision_p10"],
                    metrics["per_image_recall_p10"],
                ),
                "seconds per photo": metrics["seconds_per_image"],
            },
        )

    @app.command("train-buttons")
    def train_buttons(
        dir: Annotated[
            Path,
            typer.Option(
                "--dir",
                help="Training photos: a YOLO split folder (e.g. elevator_buttons_sunmoon/train) or VOC.",
            ),
        ],
        method: Annotated[
            str,
            typer.Option(
                help=(
                    "cnn: the convolutional detector (PyTorch, needs pip install 'visnav[train]'; writes "
                    "button_cnn.onnx); learned: the candidate + perceptron detector (writes "
                    "button_detector.npz; the default: better on the tune split)."
                )
            ),
        ] = "learned",
        rendered: Annotated[
            int,
            typer.Option("--rendered", min=0, help="Rendered panels added to the training photos (learned)."),
        ] = 200,
        epochs: Annotated[
            int | None,
            typer.Option(min=1, help="Training epochs (default: cnn 32, learned 20 Adam epochs a network)."),
        ] = None,
        init: Annotated[
            Path | None,
            typer.Option("--init", help="cnn: start from the button_cnn.pt of an earlier run (same seed)."),
        ] = None,
        widths: Annotated[
            str | None,
            typer.Option(
                "--widths",
                help="cnn: channels of the network's five stages, comma-separated (default 16,32,48,64,80).",
            ),
        ] = None,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
    ) -> None:
        """Train a button detector on annotated photos; writes the model file and the held-out figures."""
        from visnav.errors import ConfigError, require_dir, require_file

        if method not in ("cnn", "learned"):
            raise ConfigError(f"--method ({method!r}) must be one of: cnn, learned")
        if method == "cnn":
            from visnav.pipelines.buttons_cnn_train import _import_torch

            _import_torch()
        check_out(out, "train-buttons", overwrite)
        folder_in = require_dir(dir, "annotated photo folder", "--dir")
        if init is not None:
            if method != "cnn":
                raise ConfigError("--init applies to --method cnn only")
            require_file(init, "PyTorch weights of an earlier run", "--init")
        stage_widths = _parse_widths(widths, method)
        config = {
            "dir": folder_in,
            "method": method,
            "rendered": rendered,
            "epochs": epochs,
            "init": init,
            "widths": stage_widths,
        }
        if method == "cnn":
            _train_cnn(folder_in, epochs, seed, out, overwrite, config, init, stage_widths)
            return
        from visnav.pipelines.buttons_train import train_button_model
        from visnav.vision.button_training import TrainingConfig

        with (
            command_run(out, "train-buttons", overwrite=overwrite, seed=seed, config=config) as folder,
            stages(total=4) as on_stage,
        ):
            _, metrics = train_button_model(
                folder_in,
                folder,
                n_rendered=rendered,
                seed=seed,
                config=TrainingConfig(epochs=epochs or 20),
                on_stage=on_stage,
            )
        hold = metrics["hold"]
        _warn_if_no_held_out_button(metrics, hold["threshold"])
        print_summary(
            folder,
            {
                "training photos": metrics["n_training_photos"],
                "rendered panels": metrics["n_rendered_panels"],
                "held-out precision": hold["precision"],
                "held-out recall": hold["recall"],
                "threshold": hold["threshold"],
            },
        )


def _parse_widths(text: str | None, method: str) -> tuple[int, ...] | None:
    """``--widths "16,32,48,64,80"`` as five positive ints; None when not given."""
    from visnav.errors import ConfigError

    if text is None:
        return None
    if method != "cnn":
        raise ConfigError("--widths applies to --method cnn only")
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 5 or min(values) < 1:
        raise ConfigError(f"--widths ({text!r}) must be five positive integers, e.g. 16,32,48,64,80")
    return values


def _warn_if_no_held_out_button(metrics: dict, threshold: float) -> None:
    """One line on stderr when the held-out photos could not choose the detection threshold."""
    if not metrics["hold"].get("threshold_from_data", True):
        typer.echo(
            f"visnav: warning: on the {metrics['n_hold_photos']} held-out photos no button was found at "
            f"any threshold, so {threshold} is the grid's first, not chosen by data; train on more "
            "annotated photos",
            err=True,
        )


def _train_cnn(
    folder_in: Path,
    epochs: int | None,
    seed: int,
    out: Path | None,
    overwrite: bool,
    config: dict,
    init: Path | None,
    widths: tuple[int, ...] | None = None,
) -> None:
    """``visnav train-buttons --method cnn``: per-epoch lines on stderr, the summary on stdout."""
    from visnav.pipelines.buttons_cnn_train import CnnTrainingConfig, train_cnn_model

    options: dict = {} if epochs is None else {"epochs": epochs}
    if widths is not None:
        options["widths"] = widths
    cfg = CnnTrainingConfig(**options)

    def progress(row: dict) -> None:
        hold = row.get("hold")
        tail = f" hold P {hold['precision']:.3f} R {hold['recall']:.3f}" if hold else ""
        typer.echo(
            f"epoch {row['epoch']}/{cfg.epochs} focal {row['focal']:.3f} giou {row['giou']:.3f} "
            f"{row['seconds']:.0f} s{tail}",
            err=True,
        )

    with (
        command_run(out, "train-buttons", overwrite=overwrite, seed=seed, config=config) as folder,
        stages(total=3) as on_stage,
    ):
        _, metrics = train_cnn_model(
            folder_in, folder, seed=seed, config=cfg, init_state=init, on_stage=on_stage, on_progress=progress
        )
    hold = metrics["hold"]
    _warn_if_no_held_out_button(metrics, hold["score_threshold"])
    print_summary(
        folder,
        {
            "training photos": metrics["n_training_photos"],
            "held-out photos": metrics["n_hold_photos"],
            "held-out precision": hold["precision"],
            "held-out recall": hold["recall"],
            "epoch, threshold, NMS IoU": (hold["epoch"], hold["score_threshold"], hold["nms_iou"]),
            "training seconds": hold["training_seconds"],
        },
    )
