"""`visnav evaluate`: ATE and RPE of an estimate against a reference: TUM files, or a ROS bag's topics."""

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
)


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add ``visnav evaluate``."""

    @app.command()
    def evaluate(
        reference: Annotated[
            Path | None, typer.Argument(help="Ground-truth trajectory, TUM format (without --bag).")
        ] = None,
        estimate: Annotated[
            Path | None, typer.Argument(help="Estimated trajectory, TUM format (without --bag).")
        ] = None,
        max_diff_s: Annotated[
            float, typer.Option(min=0.0, help="Time-stamp association tolerance [s].")
        ] = 0.01,
        bag: Annotated[
            Path | None, typer.Option("--bag", help="A ROS bag holding the reference (and the estimate).")
        ] = None,
        reference_topic: Annotated[
            str | None,
            typer.Option(
                "--reference-topic",
                help="With --bag: sensor_msgs/NavSatFix (GNSS, converted to "
                "east-north metres) or nav_msgs/Odometry reference topic.",
            ),
        ] = None,
        estimate_topic: Annotated[
            str | None, typer.Option("--estimate-topic", help="With --bag: nav_msgs/Odometry estimate topic.")
        ] = None,
        estimate_file: Annotated[
            Path | None,
            typer.Option(
                "--estimate",
                help="With --bag: the estimate as a TUM file instead "
                "(times in seconds since the bag's start, as visnav writes them).",
            ),
        ] = None,
        recover: Annotated[
            bool, typer.Option(help="With --bag: read a ROS 1 bag whose index is damaged, chunk by chunk.")
        ] = False,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        log: LogOption = None,
        rerun: RerunOption = None,
    ) -> None:
        """ATE and RPE of an estimated trajectory against a reference (evo's definitions); against GNSS
        (a NavSatFix topic), the position ATE after an SE(2) fit of the estimate's frame."""
        from visnav.errors import ConfigError, require_file
        from visnav.eval import read_tum, trajectory_metrics
        from visnav.io import save_json

        check_log(log, rerun)
        if bag is None:
            if reference is None or estimate is None:
                raise ConfigError("give REFERENCE and ESTIMATE (TUM files), or --bag with --reference-topic")
            if log is not None or rerun is not None:
                raise ConfigError("--log / --rerun are wired into evaluate --bag only")
            ref = read_tum(require_file(reference, "reference trajectory", "REFERENCE"))
            est = read_tum(require_file(estimate, "estimated trajectory", "ESTIMATE"))
            check_out(out, "evaluate", overwrite)
            metrics = trajectory_metrics(ref, est, max_diff_s=max_diff_s)
            config = {"reference": str(reference), "estimate": str(estimate), "max_diff_s": max_diff_s}
            with command_run(out, "evaluate", overwrite=overwrite, seed=seed, config=config) as folder:
                save_json(folder / "metrics.json", {**config, **metrics})
            print_summary(folder, metrics)
            return
        if reference is not None or estimate is not None:
            raise ConfigError(
                "with --bag give --reference-topic and --estimate-topic / --estimate, not files"
            )
        if reference_topic is None:
            raise ConfigError("--bag needs --reference-topic (a NavSatFix or Odometry topic)")
        if (estimate_topic is None) == (estimate_file is None):
            raise ConfigError("--bag needs exactly one of --estimate-topic or --estimate FILE.tum")
        _bag_evaluate(
            bag,
            reference_topic,
            estimate_topic,
            estimate_file,
            recover,
            max_diff_s,
            seed,
            out,
            overwrite,
            log,
            rerun,
        )


def _bag_evaluate(
    bag: Path,
    reference_topic: str,
    estimate_topic: str | None,
    estimate_file: Path | None,
    recover: bool,
    max_diff_s: float,
    seed: int,
    out: Path | None,
    overwrite: bool,
    log: Path | None,
    rerun: Path | None,
) -> None:
    """``evaluate --bag``: the reference from a topic (GNSS or odometry), the estimate: a topic or file."""
    from visnav.datasets.bags import ODOMETRY_TYPES, BagSource, open_bag
    from visnav.errors import require_file
    from visnav.eval import read_tum, trajectory_metrics
    from visnav.eval.mcap_log import open_log
    from visnav.io import save_json
    from visnav.pipelines.evaluate import run_gnss_evaluation

    name = f"evaluate-{bag.stem}"
    check_out(out, name, overwrite)
    with open_bag(bag, recover=recover, flag="--bag") as reader:
        ref_type = reader.require_topic(
            reference_topic, "--reference-topic", ("sensor_msgs/msg/NavSatFix", *ODOMETRY_TYPES)
        )
        ref_type = reader.topics()[ref_type]
        origin_ns = reader.start_ns()
    if estimate_topic is not None:
        est_source = BagSource(
            bag,
            odom_topic=estimate_topic,
            recover=recover,
            flags={"path": "--bag", "odom_topic": "--estimate-topic"},
        )
        est, est_name = est_source.odometry_trajectory(), estimate_topic
    else:
        assert estimate_file is not None
        est, est_name = (
            read_tum(require_file(estimate_file, "estimated trajectory", "--estimate")),
            str(estimate_file),
        )
    config = {
        "bag": bag,
        "reference_topic": reference_topic,
        "estimate_topic": estimate_topic,
        "estimate": estimate_file,
        "max_diff_s": max_diff_s,
        "recover": recover,
    }
    with (
        command_run(out, name, overwrite=overwrite, seed=seed, config=config) as folder,
        open_log(log, rerun, origin_ns=origin_ns) as run_log,
    ):
        if ref_type == "sensor_msgs/msg/NavSatFix":
            metrics = run_gnss_evaluation(
                folder, bag, reference_topic, est, est_name, recover=recover, log=run_log
            )
            lines = {
                k: metrics[k]
                for k in (
                    "ate_rmse_aligned_m",
                    "ate_median_aligned_m",
                    "ate_max_aligned_m",
                    "final_position_error_aligned_m",
                    "gnss_horizontal_std_median_m",
                    "path_length_reference_m",
                    "path_length_estimate_m",
                    "n_matched",
                )
            }
        else:
            ref = BagSource(
                bag,
                odom_topic=reference_topic,
                recover=recover,
                flags={"path": "--bag", "odom_topic": "--reference-topic"},
            ).odometry_trajectory()
            metrics = {**config, **trajectory_metrics(ref, est, max_diff_s=max_diff_s)}
            save_json(folder / "metrics.json", metrics)
            if run_log:
                run_log.path("/reference/path", float(ref.t_s[-1]), ref.poses)
                run_log.path("/estimate/path", float(est.t_s[-1]), est.poses)
            lines = {
                k: v for k, v in metrics.items() if isinstance(v, float | int) and not isinstance(v, bool)
            }
    print_summary(folder, lines)
