"""Peak memory of reading a 30-minute recording (camera at 10 Hz), streamed, against loading it whole.

Records the living room for ``--minutes`` with the camera at ``--camera-rate-hz`` into ``--bag`` (default
/tmp; the file is ~1.4 GB for 30 minutes and is not kept in the repository), then measures, each in a
fresh process (peak resident set size from ``getrusage(RUSAGE_CHILDREN)``):

* ``info``: ``visnav bag info`` (the index only: the floor of opening the bag);
* ``stream``: every frame decoded through :class:`visnav.datasets.bags.BagSource` one at a time (what
  ``visnav slam --bag`` does before recognition), plus its odometry and scans as arrays;
* ``slam`` (with ``--slam``): the whole ``visnav slam --bag`` (recognition included; long);
* ``whole``: the textbook way, every decoded frame kept in a list (what a loader returning all images
  does), the reference the streaming is compared with.

Usage: ``python benchmarks/bag_memory.py [--minutes 30] [--camera-rate-hz 10] [--bag /tmp/x.bag] [--slam]``.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path

CHILD = {
    "stream": """
import sys
from visnav.datasets.bags import BagSource
src = BagSource(sys.argv[1], image_topic="/camera/image_raw", camera_info_topic="/camera/camera_info",
                scan_topic="/scan", truth_topic="/ground_truth/odom")
odo, scans, truth = src.odometry(), src.scans(), src.ground_truth()
n = total = 0
for frame in src.frames():
    n += 1
    total += int(frame.image[::16, ::16].sum())
print(f"frames {n} odometry {len(odo)} scans {len(scans)} truth {len(truth)} checksum {total}")
""",
    "whole": """
import sys
from visnav.datasets.bags import BagSource
src = BagSource(sys.argv[1], image_topic="/camera/image_raw", camera_info_topic="/camera/camera_info",
                scan_topic="/scan", truth_topic="/ground_truth/odom")
odo, scans, truth = src.odometry(), src.scans(), src.ground_truth()
frames = list(src.frames())
print(f"frames {len(frames)} odometry {len(odo)} scans {len(scans)}")
""",
}


def _run(cmd: list[str]) -> tuple[float, float, str]:
    """(peak RSS [MB], wall [s], last output line) of one child process."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:4])} failed: {proc.stderr.strip()[-500:]}")
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # this process has this one child
    lines = (proc.stdout.strip() or proc.stderr.strip()).splitlines()
    return peak / 1024.0, wall, lines[-1] if lines else ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--camera-rate-hz", type=float, default=10.0)
    ap.add_argument("--bag", type=Path, default=Path("/tmp/visnav_30min.bag"))
    ap.add_argument("--only", choices=["record", "info", "stream", "whole", "slam"], default=None)
    ap.add_argument("--slam", action="store_true", help="also measure the whole slam --bag (long)")
    args = ap.parse_args()
    if args.only is None:  # one driver process per mode, so that each peak is that mode's own
        for mode in ["record", "info", "stream", "whole"] + (["slam"] if args.slam else []):
            cmd = [sys.executable, __file__, "--only", mode, "--minutes", str(args.minutes),
                   "--camera-rate-hz", str(args.camera_rate_hz), "--bag", str(args.bag)]
            subprocess.run(cmd, check=True)
        return
    visnav = [sys.executable, "-m", "visnav"]
    for mode in [args.only]:
        if mode == "record":
            if args.bag.exists():
                print(f"record: {args.bag} exists ({args.bag.stat().st_size / 1e9:.2f} GB), kept")
                continue
            laps = int(args.minutes * 60 / 60) + 2  # a lap takes ~70 s: enough laps, cut at --max-time
            cmd = [*visnav, "sim", "record", "--out", str(args.bag), "--laps", str(laps), "--max-time",
                   str(args.minutes * 60), "--camera-rate-hz", str(args.camera_rate_hz)]
        elif mode == "info":
            cmd = [*visnav, "bag", "info", str(args.bag)]
        elif mode == "slam":
            cmd = [*visnav, "slam", "--bag", str(args.bag), "--out", "/tmp/visnav_30min_slam", "--overwrite"]
        else:
            cmd = [sys.executable, "-c", CHILD[mode], str(args.bag)]
        peak, wall, last = _run(cmd)
        print(f"{mode:<7} peak RSS {peak:8.1f} MB   wall {wall:7.1f} s   {last}", flush=True)
    if args.bag.exists():
        print(f"bag {args.bag}: {args.bag.stat().st_size / 1e9:.2f} GB")


if __name__ == "__main__":
    main()
