"""`visnav eval stereo`, `visnav eval vanishing-points`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import OutOption, OverwriteOption, SeedOption, command_run, print_summary, stages

_METHOD_SETS = {"bm": ("bm",), "sgbm": ("sgbm",), "both": ("bm", "sgbm"), "all": ("bm", "sgbm", "numpy")}


def _print_table(title: str, headers: list[str], rows: list[list[object]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for h in headers:
        table.add_column(h, justify="left" if h in ("method", "image") else "right")
    for row in rows:
        table.add_row(*(f"{c:.3g}" if isinstance(c, float) else str(c) for c in row))
    Console().print(table)


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""

    @eval_app.command("stereo")
    def eval_stereo(
        left: Annotated[Path | None, typer.Option(help="Left image of a rectified pair.")] = None,
        right: Annotated[Path | None, typer.Option(help="Right image (same size as the left).")] = None,
        gt: Annotated[
            Path | None, typer.Option(help="Left-view ground-truth disparity image (0 = unknown).")
        ] = None,
        scale: Annotated[
            float | None, typer.Option(help="disparity = pixel value / scale (Tsukuba 16, Teddy 4, Aloe 1).")
        ] = None,
        pair: Annotated[
            str | None,
            typer.Option(help="Instead of --left/--right/--gt: a Middlebury-layout folder, or 'motorcycle'."),
        ] = None,
        method: Annotated[
            str, typer.Option(help="bm (SAD), sgbm, both, or all (adds the NumPy SAD).")
        ] = "both",
        num_disparities: Annotated[
            int | None, typer.Option(help="Search range (multiple of 16; default from the ground truth).")
        ] = None,
        block_size: Annotated[
            int, typer.Option("--block-size", help="SAD window of BM and the NumPy reference (odd, 5-255).")
        ] = 9,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
    ) -> None:
        """Bad-pixel rate, density and time of SAD block matching (and SGBM) on a pair with ground truth."""
        from visnav.errors import ConfigError
        from visnav.eval import Report
        from visnav.io import save_json
        from visnav.pipelines.vision_eval import run_stereo_eval

        if method not in _METHOD_SETS:
            raise ConfigError(f"--method ({method!r}) must be one of: {', '.join(_METHOD_SETS)}")
        if block_size % 2 == 0 or not 5 <= block_size <= 255:
            raise ConfigError(f"--block-size ({block_size}) must be odd and in 5..255")
        if num_disparities is not None and (num_disparities <= 0 or num_disparities % 16):
            raise ConfigError(f"--num-disparities ({num_disparities}) must be a positive multiple of 16")
        stereo_pair = _load_pair(left, right, gt, scale, pair)
        _check_pair_size(stereo_pair, block_size, num_disparities, left)
        report = Report(f"visnav eval stereo: {stereo_pair.name}")
        config = {
            "left": left, "right": right, "gt": gt, "scale": scale, "pair": pair, "method": method,
            "num_disparities": num_disparities, "block_size": block_size,
        }
        with (
            command_run(
                out, f"eval-stereo-{stereo_pair.name}", overwrite=overwrite, seed=seed, config=config
            ) as folder,
            stages(total=2) as on_stage,
        ):
            metrics = run_stereo_eval(
                folder,
                stereo_pair,
                report,
                methods=_METHOD_SETS[method],
                num_disparities=num_disparities,
                block_size=block_size,
                on_stage=on_stage,
            )
            metrics["seed"] = seed
            save_json(folder / "metrics.json", metrics)
            report.write(folder / "report.html")
        rows = [
            [m, r["bad1_pct"], r["bad1_all_pct"], r["density_pct"], r["ms_per_pair"]]
            for m, r in metrics["methods"].items()
        ]
        _print_table(
            f"{stereo_pair.name}: {metrics['width_px']}x{metrics['height_px']}, "
            f"{metrics['num_disparities']} disparities",
            ["method", "bad1 %", "bad1_all %", "density %", "ms/pair"],
            rows,
        )
        print_summary(
            folder,
            {
                "bad1_pct": metrics["bad1_pct"],
                "density_pct": metrics["density_pct"],
                "ms_per_pair": metrics["ms_per_pair"],
            },
        )

    @eval_app.command("vanishing-points")
    def eval_vanishing_points(
        york: Annotated[
            Path | None, typer.Option(help="York Urban layout folder (default: $VISNAV_DATA/YorkUrbanDB).")
        ] = None,
        limit: Annotated[int | None, typer.Option(min=1, help="Evaluate at most this many images.")] = None,
        split: Annotated[
            str, typer.Option(help="present (all image folders), test or train (ECCV split).")
        ] = ("present"),
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
    ) -> None:
        """Manhattan vanishing points on York Urban: matched angular error and AA@3/5/10."""
        from visnav.datasets.paths import dataset_dir
        from visnav.errors import ConfigError, require_dir
        from visnav.eval import Report
        from visnav.io import save_json
        from visnav.pipelines.vision_eval import run_vp_eval

        if split not in ("present", "test", "train"):
            raise ConfigError(f"--split ({split!r}) must be one of: present, test, train")
        york_dir = require_dir(york, "York Urban folder", "--york") if york else dataset_dir("YorkUrbanDB")
        report = Report(f"visnav eval vanishing-points: {Path(york_dir).name}")
        config = {"york": york_dir, "limit": limit, "split": split}
        with (
            command_run(out, "eval-vanishing-points", overwrite=overwrite, seed=seed, config=config)
            as folder,
            stages(total=(limit or 10)) as on_stage,
        ):
            metrics = run_vp_eval(
                folder, york_dir, report, limit=limit, seed=seed, split=split, on_stage=on_stage
            )
            save_json(folder / "metrics.json", metrics)
            report.write(folder / "report.html")
        _print_table(
            f"York Urban vanishing points ({metrics['n_images']} images)",
            ["image", "err1 deg", "err2 deg", "err3 deg", "segments", "ms"],
            [
                [r["name"], *map(float, r["errors_deg"]), r["n_segments"], r["ms"]]
                for r in metrics["per_image"]
            ],
        )
        print_summary(
            folder,
            {k: metrics[k] for k in ("aa3", "aa5", "aa10", "median_error_deg", "n_images", "ms_per_image")},
        )


def _check_pair_size(pair, block_size: int, num_disparities: int | None, left: Path | None) -> None:
    """A pair too small for the SAD window and the search range is a user error, not an OpenCV crash."""
    from visnav.errors import DataFormatError

    height, width = pair.left.shape[:2]
    search = num_disparities if num_disparities is not None else 16
    if height < block_size or width < block_size + search:
        raise DataFormatError(
            left if left is not None else pair.name,
            f"{width}x{height} px is too small for a {block_size} px window (--block-size) and a "
            f"{search}-disparity search (--num-disparities): at least {block_size + search}x{block_size}",
        )


def _load_pair(left: Path | None, right: Path | None, gt: Path | None, scale: float | None, pair: str | None):
    from visnav.datasets.middlebury import load_skimage_motorcycle, load_stereo_files, load_stereo_pair
    from visnav.errors import ConfigError

    explicit = [x is not None for x in (left, right, gt)]
    if pair is not None:
        if any(explicit) or scale is not None:
            raise ConfigError("give either --pair or --left/--right/--gt/--scale, not both")
        return load_skimage_motorcycle() if pair == "motorcycle" else load_stereo_pair(Path(pair))
    if not all(explicit):
        raise ConfigError("--left, --right and --gt are all needed (or --pair DIR)")
    if scale is None:
        raise ConfigError("--scale is needed with --gt (disparity = value / scale)")
    if not scale > 0 or scale == float("inf"):
        raise ConfigError(f"--scale ({scale}) must be a finite number > 0")
    return load_stereo_files(left, right, gt, scale)  # type: ignore[arg-type]
