"""What the renders-as-database shortcut hides: recognition recall when the database is the user's photos.

The living room's SLAM builds its object database from the very textures the renderer paints on the
posters (``renders``). A user photographs the posters instead: another scale, focus, lighting and a
hand-held camera (:func:`visnav.sim.living_room.poster_photo`). Here the database is built from such
photos through the object-folder path a user takes (``visnav objects add`` -> :mod:`visnav.datasets.objects`)
and the same rendered frames are recognised with each database (one lap, camera at 5 Hz, per seed):
recall over the well-visible posters (>= 80 % visible, >= 20 px wide), false detections (objects
reported that are not in view), and the median bearing error of the true detections.

Nothing is tuned here: the recogniser keeps its defaults (chosen on seed 0 of the living room, see
docs/evaluation.md); the photo conditions are fixed below, and seeds 1-3 are reported.

Usage: ``python benchmarks/recognition_user_photos.py [--seeds 1 2 3] [--laps 1]``.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from visnav.datasets.objects import add_object, load_object_database
from visnav.pipelines.slam import database_from_photos, recognise_frames
from visnav.sensors import CameraFrame
from visnav.sim import LIVING_ROOM_TEXTURES, run_living_room
from visnav.sim.living_room import poster_photo
from visnav.sim.source import SimulatorSource

#: The photo conditions (fixed, not tuned): close and sharp-ish and brighter; far, soft and darker.
CONDITIONS = {
    "photos, 1.5x scale, blur 0.8 px, brighter": dict(
        scale=1.5, blur_sigma=0.8, gain=1.1, gamma=0.85, gradient=0.1, rotation_deg=1.5, noise_sigma=2.0
    ),
    "photos, 0.6x scale, blur 1.2 px, darker": dict(
        scale=0.6, blur_sigma=1.2, gain=0.8, gamma=1.25, gradient=0.15, rotation_deg=-2.0, noise_sigma=3.0
    ),
    "photos, 3x scale, blur 2.5 px, uneven light": dict(
        scale=3.0, blur_sigma=2.5, gain=1.0, gamma=1.0, gradient=0.3, rotation_deg=3.0, noise_sigma=4.0
    ),
}


class _Frames:
    """The frames of one rendered lap, kept so that every database sees the same pixels."""

    name = "living-room"

    def __init__(self, source: SimulatorSource) -> None:
        self._camera = source.camera()
        self._frames = list(source.frames())

    def camera(self):  # noqa: ANN201 - the SensorSource method
        return self._camera

    def frames(self) -> Iterator[CameraFrame]:
        return iter(self._frames)


def _photo_database(condition: dict, seed: int):  # noqa: ANN202
    rng = np.random.default_rng(1000 + seed)
    with tempfile.TemporaryDirectory() as tmp:
        for name in LIVING_ROOM_TEXTURES:  # ids 0..11 in the world's order
            add_object(Path(tmp), name, [poster_photo(name, rng, **condition)])
        database, _ = load_object_database(tmp)
    return database


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--laps", type=int, default=1)
    ap.add_argument("--camera-rate-hz", type=float, default=5.0)
    args = ap.parse_args()
    rows: dict[str, list[dict]] = {}
    for seed in args.seeds:
        source = SimulatorSource(
            run_living_room(seed=seed, laps=args.laps), camera_rate_hz=args.camera_rate_hz, seed=seed
        )
        frames = _Frames(source)
        databases = {"renders (the textures, the default)": database_from_photos(source.object_photos())}
        databases.update({label: _photo_database(cond, seed) for label, cond in CONDITIONS.items()})
        for label, db in databases.items():
            stats = recognise_frames(frames, db, seed=seed).stats
            rows.setdefault(label, []).append(stats)
            err_mrad = 1e3 * stats["bearing_error_median_rad"]
            print(
                f"seed {seed}  {label:<46} recall {stats['recall']:.3f}  "
                f"false {stats['false_detections']:>3} / {stats['n_detections']:>4}  "
                f"bearing error median {err_mrad:.2f} mrad",
                flush=True,
            )
    print(f"\nover seeds {args.seeds} ({args.laps} lap(s), {args.camera_rate_hz:g} Hz):")
    print("| database | recall (mean) | recall per seed | false / detections | bearing error median [mrad] |")
    print("| --- | ---: | --- | ---: | ---: |")
    for label, stats in rows.items():
        recall = [s["recall"] for s in stats]
        false = sum(s["false_detections"] for s in stats)
        n = sum(s["n_detections"] for s in stats)
        err = np.mean([s["bearing_error_median_rad"] for s in stats]) * 1e3
        print(
            f"| {label} | {np.mean(recall):.3f} | {' / '.join(f'{r:.3f}' for r in recall)} | {false} / {n} "
            f"| {err:.2f} |"
        )


if __name__ == "__main__":
    main()
