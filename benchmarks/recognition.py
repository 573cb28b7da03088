"""Object recognition per 320 x 240 frame, 12 objects in the database; and recall over a living-room lap.

Timing (all in one process, medians over the same rendered living-room frames, interleaved):
(a) ours      : ``ObjectRecognizer.detect`` -- upright SIFT, one FLANN k-d forest query for all objects
                (the database holds each object at 3 scales x 2 simulated tilts), ratio test, vectorised
                RANSAC affine per object, homography centre when >= 16 inliers.
(b) textbook  : full SIFT ``detectAndCompute`` (frontal views only, no tilts), then per object a
                ``cv2.BFMatcher`` 2-NN + ratio test
                and ``cv2.estimateAffine2D`` (RANSAC), as the OpenCV tutorials do.
(c) floor     : SIFT extraction alone -- ``detectAndCompute`` (full SIFT) and our upright extraction
                (OpenCV 4.13 has no upright switch: detect, angles to 0, compute = two pyramids).

Recall / false detections over one lap per seed (``run_living_room(seed, laps=1)`` ground truth, a frame every
0.2 s = 5 Hz), scored against :meth:`CameraRenderer.render_with_truth`:
* a poster is *visible* when it faces the camera, its centre is in the image, >= 80 % of its area is
  drawn (in view, unoccluded) and it is at least ``W`` px wide; recall = visible posters detected with the
  centre within ``TOL`` px / visible posters;
* a detection is *false* when its object is not in the image at all, or its centre is more than
  ``TOL`` px from the true projected centre; false rate = false detections / all detections.

Run: ``python benchmarks/recognition.py [--seeds 0 1 2] [--frames-timing 40]`` (the timing uses the last
seed's frames).
"""

from __future__ import annotations

import argparse
import platform
import time

import cv2
import numpy as np

from visnav.sim.camera import CameraRenderer, ObjectVisibility, object_images
from visnav.sim.living_room import living_room_world, run_living_room
from visnav.vision.recognition import Detection, ObjectDatabase, ObjectRecognizer

TOL_PX = 5.0
WIDTHS_PX = (20.0, 30.0, 40.0)


def score_frame(
    detections: list[Detection], truth: list[ObjectVisibility], min_width_px: float, tol_px: float = TOL_PX
) -> tuple[int, int, int, int]:
    """``(visible, visible and correctly detected, detections, false detections)`` of one frame."""
    by_id = {o.object_id: o for o in truth}
    correct = set()
    n_false = 0
    for d in detections:
        o = by_id.get(d.object_id)
        ok = o is not None and o.visible_fraction > 0 and np.linalg.norm(d.centre_px - o.centre_px) <= tol_px
        if ok:
            correct.add(d.object_id)
        else:
            n_false += 1
    visible = [
        o.object_id
        for o in truth
        if o.facing
        and o.visible_fraction >= 0.8
        and o.width_px >= min_width_px
        and -0.5 <= o.centre_px[0] <= 319.5
        and -0.5 <= o.centre_px[1] <= 239.5
    ]
    return len(visible), sum(i in correct for i in visible), len(detections), n_false


def build_database(world, **kwargs) -> ObjectDatabase:
    db = ObjectDatabase(**kwargs)
    for o in object_images(world):
        db.add(o.object_id, o.image, o.centre_px)
    return db


def textbook_detect(sift, per_object, frame, ratio=0.8, min_inliers=4):
    """Full SIFT + one BFMatcher per object + cv2.estimateAffine2D; returns the number of detections."""
    kps, desc = sift.detectAndCompute(frame, None)
    if desc is None or len(kps) < 2:
        return 0
    xy = np.array([k.pt for k in kps], np.float32)
    found = 0
    for bf, obj_xy in per_object:
        knn = bf.knnMatch(desc, k=2)
        good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
        if len(good) < min_inliers:
            continue
        src = obj_xy[[m.trainIdx for m in good]]
        dst = xy[[m.queryIdx for m in good]]
        A, inl = cv2.estimateAffine2D(src, dst, ransacReprojThreshold=3.0)
        if A is not None and int(inl.sum()) >= min_inliers:
            found += 1
    return found


def _print_scores(prefix: str, w: float, t: np.ndarray) -> None:
    vis, hit, ndet, nfalse = (int(x) for x in t)
    print(
        f"{prefix}min_width_px={w:.0f} visible={vis} recall={hit / max(vis, 1):.4f} detections={ndet} "
        f"false={nfalse} false_rate={nfalse / max(ndet, 1):.4f}"
    )


def _interleaved(fns: dict, frames, reps: int = 1) -> dict:
    times = {k: [] for k in fns}
    for _ in range(reps):
        for f in frames:
            for k, fn in fns.items():
                t0 = time.perf_counter()
                fn(f)
                times[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--frames-timing", type=int, default=40)
    args = ap.parse_args()
    print(f"machine={platform.processor() or platform.machine()} opencv={cv2.__version__}")

    world = living_room_world()
    renderer = CameraRenderer(world)
    t0 = time.perf_counter()
    db = build_database(world)
    print(
        f"database_objects={len(db)} database_keypoints={db.descriptors_.shape[0]} "
        f"database_build_s={time.perf_counter() - t0:.2f}"
    )
    rec = ObjectRecognizer(db, renderer.camera)

    # ---- recall over one lap per seed
    grand = {w: np.zeros(4, int) for w in WIDTHS_PX}
    for seed in args.seeds:
        sim = run_living_room(seed, laps=1)
        step = int(round(0.2 / sim.config.dt_s))
        poses = sim.ground_truth.poses[::step]
        rng = np.random.default_rng(seed)
        totals = {w: np.zeros(4, int) for w in WIDTHS_PX}
        render_s, detect_s, frames = 0.0, 0.0, []
        for pose in poses:
            t0 = time.perf_counter()
            img, truth = renderer.render_with_truth(pose, rng)
            t1 = time.perf_counter()
            dets = rec.detect(img)
            detect_s += time.perf_counter() - t1
            render_s += t1 - t0
            frames.append(img)
            for w in WIDTHS_PX:
                totals[w] += score_frame(dets, truth, w)
        n = len(poses)
        print(
            f"seed={seed} lap_frames={n} render_ms_per_frame={1e3 * render_s / n:.2f} "
            f"detect_ms_per_frame={1e3 * detect_s / n:.2f}"
        )
        for w in WIDTHS_PX:
            grand[w] += totals[w]
            _print_scores(f"seed={seed} ", w, totals[w])
    for w in WIDTHS_PX:
        _print_scores("all_seeds ", w, grand[w])

    # ---- timing on a spread of lap frames
    pick = np.linspace(0, n - 1, min(args.frames_timing, n)).astype(int)
    timing_frames = [frames[i] for i in pick]
    sift_full = cv2.SIFT_create(
        contrastThreshold=db.extractor.contrast_threshold,
        enable_precise_upscale=db.extractor.precise_upscale,
    )
    bf_objects = []
    db_full = build_database(
        world,
        upright=False,
        scales=db.scales,
        tilts=(1.0,),
        contrast_threshold=db.extractor.contrast_threshold,
        precise_upscale=db.extractor.precise_upscale,
    )
    for i in range(len(db_full)):
        sel = db_full.owner_ == i
        bf = cv2.BFMatcher(cv2.NORM_L2)
        bf.add([db_full.descriptors_[sel]])
        bf.train()
        bf_objects.append((bf, db_full.keypoints_xy_[sel]))
    med = _interleaved(
        {
            "ours": rec.detect,
            "textbook": lambda f: textbook_detect(sift_full, bf_objects, f),
            "sift_full": lambda f: sift_full.detectAndCompute(f, None),
            "sift_upright": db.extractor.extract,
        },
        timing_frames,
    )
    print(" ".join(f"{k}_ms={1e3 * v:.2f}" for k, v in med.items()))
    print(
        f"ratio_ours_over_sift_full={med['ours'] / med['sift_full']:.3f} "
        f"ratio_ours_over_own_extraction={med['ours'] / med['sift_upright']:.3f} "
        f"ratio_textbook_over_sift_full={med['textbook'] / med['sift_full']:.3f} "
        f"ratio_textbook_over_ours={med['textbook'] / med['ours']:.3f}"
    )


if __name__ == "__main__":
    main()
