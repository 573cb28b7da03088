"""Button detection on the real panel photos and elevator / button detection on randomised buildings.

Sun Moon University photos (``$VISNAV_DATA/elevator_buttons_sunmoon/<split>``, 416 x 416, YOLO boxes;
Sun Moon University, Elevator Button Recognition, Roboflow Universe, CC BY 4.0), side by side on the same
photos in one run: ``cnn`` (:class:`visnav.vision.button_cnn.CnnButtonDetector`, the shipped ONNX
network run by ``cv2.dnn``, trained on ``train/`` only: stretching, network, decoding and NMS timed
together), ``learned`` (:class:`visnav.vision.button_learned.LearnedButtonDetector`, the shipped
weights, trained on ``train/`` only), ``rules`` (:class:`visnav.vision.buttons.ButtonDetector`, panel
layout) and ``hough`` (``cv2.HoughCircles`` alone, the textbook way): precision, recall, per-photo 10th
percentiles, and seconds per photo (wall and CPU; the floor is reading and stretching the photo, also
printed). ``--split valid`` is the test split; ``--split hold`` the tune split (the photos of ``train/``
held out of the CNN's fit, listed in its model file; the ``learned`` detector was fitted on part of
them, so its figure there is not held out).

Real photos (``$VISNAV_DATA/elevator_buttons``, 6 annotated photos, 93 buttons; the whole photo is the
indicated area; a detection counts at IoU >= 0.5), side by side:

- ``ours``: :class:`visnav.vision.buttons.ButtonDetector` with the panel layout reasoning (nothing
  learned; its rules and thresholds were designed while looking at these six photos, so this is an
  in-sample figure);
- ``plain``: the same detector without the layout reasoning (``panel_layout=False``, the earlier detector);
- ``verifier_lopo``: the two-stage detector (:class:`visnav.vision.button_verifier.ButtonVerifier`, HOG +
  logistic regression on the candidates), leave-one-photo-out: each photo scored by a verifier fitted on
  the other five (counts summed over the six folds);
- ``synthetic_sK``: the two-stage detector fitted on 100 panels rendered by
  :func:`visnav.sim.button_patches.render_panel` with seed K (no real photo used: out of sample for the
  verifier), seeds 0, 1, 2;
- ``hough``: the textbook way, ``cv2.HoughCircles`` alone (every circle a button).

Each with precision, recall and seconds per photo; also split into the halves {t1, t3, t5} and
{t2, t6, t8}.

Randomised buildings: laser elevator detection (door pointed at / plain wall pointed at) and camera button
detection (hall and car panels), :func:`visnav.pipelines.elevator_world.evaluate_elevator_detection` and
:func:`~visnav.pipelines.elevator_world.evaluate_button_detection`.

Run: ``.venv/bin/python benchmarks/detection.py [--worlds 50] [--seed 0] [--split valid] [--limit N]
[--skip-voc] [--skip-sim]``
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from visnav.datasets.elevator_buttons import load_elevator_buttons
from visnav.datasets.paths import dataset_dir
from visnav.datasets.yolo_buttons import load_yolo_split
from visnav.eval.detection import match_detections, per_image_summary, precision_recall
from visnav.pipelines.buttons_eval import make_detectors
from visnav.pipelines.elevator_world import evaluate_button_detection, evaluate_elevator_detection
from visnav.vision.button_cnn import CnnButtonDetector
from visnav.vision.button_learned import LearnedButtonDetector
from visnav.vision.buttons import ButtonDetector


def hough_only(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Textbook baseline: HoughCircles on the blurred grey photo, radius 2-20% of the longer side."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    s = 640 / max(grey.shape)
    small = cv2.GaussianBlur(cv2.resize(grey, None, fx=s, fy=s, interpolation=cv2.INTER_AREA), (5, 5), 1.2)
    c = cv2.HoughCircles(
        small,
        cv2.HOUGH_GRADIENT,
        dp=1.2,
        minDist=20,
        param1=120,
        param2=35,
        minRadius=int(0.02 * 640 / 2),
        maxRadius=int(0.2 * 640 / 2),
    )
    if c is None:
        return np.empty((0, 4)), np.empty(0)
    c = c.reshape(-1, 3) / s
    return np.column_stack(
        [c[:, 0] - c[:, 2], c[:, 1] - c[:, 2], c[:, 0] + c[:, 2], c[:, 1] + c[:, 2]]
    ), np.ones(c.shape[0])


def _boxes_scores(det: object) -> object:
    return lambda img: (lambda r: (r.boxes_xyxy, r.scores))(det.detect(img))  # type: ignore[attr-defined]


def sunmoon(split: str, limit: int | None) -> None:
    """Learned vs rules vs HoughCircles on one Sun Moon split, timed side by side on the same photos."""
    root = dataset_dir("elevator_buttons_sunmoon")
    if split == "hold":
        hold = set(CnnButtonDetector().metadata_["hold_photos"])
        items = [a for a in load_yolo_split(root / "train") if a.image_path.name in hold]
    else:
        items = load_yolo_split(root / split)
    if limit:
        items = items[:limit]
    learned = LearnedButtonDetector()
    methods = {
        "cnn": _boxes_scores(CnnButtonDetector()),
        "learned": _boxes_scores(learned),
        "rules": _boxes_scores(ButtonDetector()),
        "hough": hough_only,
        "floor": lambda img: (np.empty((0, 4)), np.empty(0)),
    }
    images = [(a.load(), a.boxes_xyxy) for a in items]
    for name, fn in methods.items():
        matches, wall, cpu = [], [], []
        fn(images[0][0])  # warm-up (OpenCV allocations, the network's first pass)
        for img, truth in images:
            t0, c0 = time.perf_counter(), time.process_time()
            if name == "floor":
                LearnedButtonDetector.work_image(img, 416)
            boxes, scores = fn(img)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            matches.append(match_detections(boxes, truth, scores))
        c = precision_recall(matches)
        s = per_image_summary(matches, np.random.default_rng(0))
        print(
            f"sunmoon_{split}_{name}_precision={c.precision:.3f} "
            f"sunmoon_{split}_{name}_recall={c.recall:.3f} "
            f"ci95_p={s['precision_ci95_bootstrap'][0]:.3f}-{s['precision_ci95_bootstrap'][1]:.3f} "
            f"ci95_r={s['recall_ci95_bootstrap'][0]:.3f}-{s['recall_ci95_bootstrap'][1]:.3f} "
            f"p10_p={s['per_image_precision_p10']:.3f} p10_r={s['per_image_recall_p10']:.3f} "
            f"tp={c.true_positives} fp={c.false_positives} fn={c.false_negatives} "
            f"s_per_photo_wall={np.mean(wall):.4f} s_per_photo_cpu={np.mean(cpu):.4f} "
            f"s_per_photo_wall_median={np.median(wall):.4f}"
        )
    n_buttons = sum(t.shape[0] for _, t in images)
    print(f"sunmoon_{split}_n_images={len(images)} sunmoon_{split}_n_buttons={n_buttons}")


def real_photos() -> None:
    items = load_elevator_buttons(dataset_dir("elevator_buttons"))
    lopo, _ = make_detectors(items, "verifier")
    per_photo = {
        "cnn": [CnnButtonDetector()] * len(items),
        "learned": [LearnedButtonDetector()] * len(items),
        "ours": [ButtonDetector()] * len(items),
        "plain": [ButtonDetector(panel_layout=False)] * len(items),
        "verifier_lopo": lopo,
    }
    for seed in range(3):
        per_photo[f"synthetic_s{seed}"] = make_detectors(items, "synthetic", seed=seed)[0]
    methods = {
        name: [lambda img, d=d: (lambda r: (r.boxes_xyxy, r.scores))(d.detect(img)) for d in dets]
        for name, dets in per_photo.items()
    }
    methods["hough"] = [hough_only] * len(items)
    halves = {"half_t1t3t5": {"t1", "t3", "t5"}, "half_t2t6t8": {"t2", "t6", "t8"}}
    images = [(a.image_path.stem, a.load(), a.boxes_xyxy) for a in items]
    for name, fns in methods.items():
        results, times = {}, []
        for (stem, img, truth), fn in zip(images, fns, strict=True):
            fn(img)  # warm-up (OpenCV allocations)
            t0 = time.perf_counter()
            boxes, scores = fn(img)
            times.append(time.perf_counter() - t0)
            results[stem] = match_detections(boxes, truth, scores)
        c = precision_recall(results.values())
        print(
            f"real_{name}_precision={c.precision:.3f} real_{name}_recall={c.recall:.3f} "
            f"real_{name}_tp={c.true_positives} real_{name}_fp={c.false_positives} "
            f"real_{name}_fn={c.false_negatives} real_{name}_s_per_photo={np.mean(times):.4f}"
        )
        for h, stems in halves.items():
            ch = precision_recall(r for s, r in results.items() if s in stems)
            print(f"real_{name}_{h}_precision={ch.precision:.3f} real_{name}_{h}_recall={ch.recall:.3f}")
    print(f"real_n_images={len(images)} real_n_buttons={sum(t.shape[0] for _, _, t in images)}")


def randomised(n: int, seed: int) -> None:
    t0 = time.perf_counter()
    e = evaluate_elevator_detection(n, np.random.default_rng(seed))
    t1 = time.perf_counter()
    b = evaluate_button_detection(n, np.random.default_rng(seed + 1))
    t2 = time.perf_counter()
    print(
        f"sim_worlds={n} elevator_precision={e['precision']:.3f} elevator_recall={e['recall']:.3f} "
        f"elevator_tp={e['true_positives']} elevator_fp={e['false_positives']} "
        f"elevator_fn={e['false_negatives']} "
        f"elevator_mean_position_error_m={e['mean_position_error_m']:.4f} "
        f"elevator_mean_angle_error_deg={e['mean_angle_error_deg']:.3f} elevator_s={t1 - t0:.2f}"
    )
    for f in e["failures"]:
        print(f"elevator_failure: {f}")
    print(
        f"sim_views={b['n_views']} button_precision={b['precision']:.3f} button_recall={b['recall']:.3f} "
        f"button_tp={b['true_positives']} button_fp={b['false_positives']} button_fn={b['false_negatives']} "
        f"button_s={t2 - t1:.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--split",
        default="valid",
        help="Sun Moon split: valid (test), hold (tune: train/ held out of the CNN)",
    )
    parser.add_argument("--limit", type=int, default=None, help="first N photos of the split only")
    parser.add_argument("--skip-voc", action="store_true")
    parser.add_argument("--skip-sim", action="store_true")
    args = parser.parse_args()
    sunmoon(args.split, args.limit)
    if not args.skip_voc:
        real_photos()
    if not args.skip_sim:
        randomised(args.worlds, args.seed)


if __name__ == "__main__":
    main()
