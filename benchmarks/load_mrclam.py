"""Loading one MRCLAM robot: visnav's loader vs a line-by-line Python parser vs reading the bytes.

(a) ours   : ``load_mrclam(folder, robot)`` (validated, barcodes mapped, trimmed to ground truth).
(b) naive  : the common script approach, ``float()`` on every field of every line, nothing checked.
(c) floor  : reading the same files' bytes from the page cache.

Run: ``python benchmarks/load_mrclam.py [--sequence DIR] [--robot N]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from visnav.datasets import dataset_dir, load_mrclam


def _median_s(fn, reps: int = 7) -> float:
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _files(folder: Path, robot: int) -> list[Path]:
    names = ["Barcodes.dat", "Landmark_Groundtruth.dat"] + [
        f"Robot{robot}_{kind}.dat" for kind in ("Odometry", "Measurement", "Groundtruth")
    ]
    return [folder / n for n in names if (folder / n).exists()]


def _naive(files: list[Path]) -> list[list[list[float]]]:
    out = []
    for path in files:
        rows = []
        with open(path) as fh:
            for line in fh:
                if not line.startswith("#") and line.strip():
                    rows.append([float(v) for v in line.split()])
        out.append(rows)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequence", type=Path, default=None, help="default: $VISNAV_DATA/MRCLAM_Dataset6")
    parser.add_argument("--robot", type=int, default=1)
    args = parser.parse_args()
    folder = args.sequence or dataset_dir("MRCLAM_Dataset6")
    files = _files(folder, args.robot)
    n_bytes = sum(p.stat().st_size for p in files)
    ours = _median_s(lambda: load_mrclam(folder, args.robot))
    naive = _median_s(lambda: _naive(files))
    floor = _median_s(lambda: [p.read_bytes() for p in files])
    print(f"# {folder} robot {args.robot}: {len(files)} files, {n_bytes / 1e6:.1f} MB")
    print(
        f"ours_ms={ours * 1e3:.1f} naive_ms={naive * 1e3:.1f} floor_ms={floor * 1e3:.2f} "
        f"ours_over_floor={ours / floor:.1f} naive_over_ours={naive / ours:.2f}"
    )


if __name__ == "__main__":
    main()
