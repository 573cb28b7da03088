"""The two-stage button detector: rule-based candidates scored by a fitted HOG + logistic-regression
verifier; `visnav eval buttons --mode verifier` (leave-one-photo-out and a separate training folder)."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.eval.detection import match_detections
from visnav.vision.button_verifier import ButtonVerifier, candidate_features, label_candidates
from visnav.vision.buttons import ButtonDetector


def _panel(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A 4x2 panel of round buttons at a random offset, with three dark square 'screws' as distractors."""
    img = np.full((420, 320, 3), int(rng.integers(130, 170)), np.uint8)
    ox, oy = (int(v) for v in rng.integers(0, 30, 2))
    boxes = []
    for r in range(4):
        for c in range(2):
            cx, cy = 80 + ox + 120 * c, 70 + oy + 85 * r
            cv2.circle(img, (cx, cy), 25, (60, 60, 60), -1, cv2.LINE_AA)
            cv2.circle(img, (cx, cy), 18, (215, 215, 215), -1, cv2.LINE_AA)
            boxes.append([cx - 25, cy - 25, cx + 25, cy + 25])
    for k in range(3):
        y = 60 + 120 * k
        cv2.rectangle(img, (290, y), (312, y + 22), (20, 20, 20), -1)
    noise = rng.normal(0, 3, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8), np.array(boxes, dtype=float)


def test_candidate_labels_and_features(rng):
    img, truth = _panel(rng)
    det = ButtonDetector()
    cand = det.candidates(img)
    y = label_candidates(cand, truth)
    assert y.shape == (len(cand),) and 8 <= y.sum() < len(cand)
    x = candidate_features(cand, det.repetition(cand.boxes))
    assert x.shape[0] == len(cand) and np.all(np.isfinite(x))


def test_verifier_fitted_on_panels_detects_a_new_panel(rng):
    train = [_panel(rng) for _ in range(3)]
    v = ButtonVerifier().fit([t[0] for t in train], [t[1] for t in train])
    img, truth = _panel(rng)
    found = v.detect(img)
    m = match_detections(found.boxes_xyxy, truth, found.scores)
    assert m.true_positives == 8 and m.false_positives == 0


def test_verifier_errors(rng):
    img, truth = _panel(rng)
    with pytest.raises(ConfigError, match="before fit"):
        ButtonVerifier().detect(img)
    with pytest.raises(ConfigError, match="one class"):
        ButtonVerifier().fit([img], [np.empty((0, 4))])
    with pytest.raises(ConfigError, match="as many"):
        ButtonVerifier().fit([img], [])
    with pytest.raises(ConfigError, match="blend"):
        ButtonVerifier(blend=2.0)


def test_cli_verifier_lopo_and_train_dir(require_dataset, tmp_path):
    from visnav.cli import main

    src = require_dataset("elevator_buttons") / "images" / "test"
    test_dir, train_dir = tmp_path / "test", tmp_path / "train"
    for d, stems in ((test_dir, ("t2", "t6")), (train_dir, ("t1", "t3", "t5", "t8"))):
        d.mkdir()
        for s in stems:
            for ext in (".jpg", ".xml"):
                shutil.copy(src / f"{s}{ext}", d / f"{s}{ext}")
    with pytest.raises(SystemExit) as exc:
        main(["eval", "buttons", "--dir", str(test_dir), "--mode", "verifier", "--train-dir", str(train_dir),
              "--out", str(tmp_path / "run")])
    assert exc.value.code == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["n_images"] == 2 and m["mode"] == "verifier" and "fitted on 4 photos" in m["method"]
    assert m["true_positives"] + m["false_negatives"] == 31
    with pytest.raises(SystemExit) as exc:
        main(["eval", "buttons", "--dir", str(test_dir), "--mode", "verifier", "--out", str(tmp_path / "l")])
    assert exc.value.code == 0
    m = json.loads((tmp_path / "l" / "metrics.json").read_text())
    assert "leave-one-photo-out over 2" in m["method"]


# ---- synthetic panels -------------------------------------------------------------------------------
def test_rendered_panels_are_deterministic_and_boxes_lie_inside():
    from visnav.sim.button_patches import render_panel

    a_img, a_boxes = render_panel(np.random.default_rng(3))
    b_img, b_boxes = render_panel(np.random.default_rng(3))
    assert np.array_equal(a_img, b_img) and np.array_equal(a_boxes, b_boxes)
    for seed in range(5):
        img, boxes = render_panel(np.random.default_rng(seed))
        h, w = img.shape[:2]
        assert img.dtype == np.uint8 and img.ndim == 3 and boxes.shape[0] >= 2
        assert np.all(boxes[:, 2] > boxes[:, 0]) and np.all(boxes[:, 3] > boxes[:, 1])
        assert np.all(boxes[:, :2] >= -0.1 * max(h, w)) and np.all(boxes[:, 2] <= 1.1 * w)


def test_verifier_fitted_on_synthetic_panels_finds_buttons_of_new_ones():
    from visnav.sim.button_patches import render_panels

    train = render_panels(12, np.random.default_rng(0))
    v = ButtonVerifier().fit([p[0] for p in train], [p[1] for p in train])
    results = [
        match_detections((d := v.detect(img)).boxes_xyxy, boxes, d.scores)
        for img, boxes in render_panels(6, np.random.default_rng(99))
    ]
    from visnav.eval.detection import precision_recall

    c = precision_recall(results)
    assert c.precision >= 0.7 and c.recall >= 0.6  # measured 0.84 / 0.74 (rules alone 0.85 / 0.80)


def test_synthetic_mode_scores_photos_without_real_training(tmp_path):
    from visnav.pipelines.buttons_eval import evaluate_buttons, make_detectors
    from visnav.sim.button_patches import render_panel

    for k in range(2):  # a folder laid out like the real one, of rendered panels
        img, boxes = render_panel(np.random.default_rng(50 + k))
        cv2.imwrite(str(tmp_path / f"p{k}.jpg"), img)
        objs = "".join(
            f"<object><name>button</name><bndbox><xmin>{b[0]:.0f}</xmin><ymin>{b[1]:.0f}</ymin>"
            f"<xmax>{b[2]:.0f}</xmax><ymax>{b[3]:.0f}</ymax></bndbox></object>"
            for b in boxes
        )
        size = f"<size><width>{img.shape[1]}</width><height>{img.shape[0]}</height></size>"
        (tmp_path / f"p{k}.xml").write_text(f"<annotation>{size}{objs}</annotation>")
    from visnav.datasets.elevator_buttons import load_elevator_buttons

    dets, how = make_detectors(load_elevator_buttons(tmp_path), "synthetic", seed=1, n_synthetic=6)
    assert len(dets) == 2 and dets[0] is dets[1] and "6 synthetic panels (seed 1)" in how
    with pytest.raises(ConfigError, match="mode"):
        evaluate_buttons(tmp_path, mode="nope")
