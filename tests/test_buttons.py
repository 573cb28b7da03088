"""Button detection (synthetic, rendered and real panels), IoU / precision / recall, the VOC loader and
`visnav eval buttons`."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from visnav.datasets.elevator_buttons import load_elevator_buttons, load_voc_annotation
from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.eval.detection import DetectionCounts, box_iou, match_detections, precision_recall
from visnav.geometry import compose, inverse, transform_points
from visnav.sim.building import office_building
from visnav.sim.building_sim import BuildingSim
from visnav.vision.button_layout import panel_layout
from visnav.vision.buttons import ButtonDetector, extract_template, match_template, nms_boxes


# ---- metrics ---------------------------------------------------------------------------------------
def test_iou_against_hand_computed_values():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 5, 5]])
    assert np.allclose(box_iou(a, b), [[1.0, 50 / 150, 0.0, 25 / 100]])


def test_greedy_matching_is_one_to_one_in_score_order():
    truth = np.array([[0, 0, 10, 10], [100, 0, 110, 10]])
    det = np.array([[1, 0, 11, 10], [0, 0, 10, 10], [100, 0, 110, 10], [200, 0, 210, 10]])
    m = match_detections(det, truth, scores=[0.9, 0.8, 0.7, 0.6])
    assert list(m.detection_match) == [0, -1, 1, -1]  # the duplicate of button 0 is a false positive
    assert (m.true_positives, m.false_positives, m.false_negatives) == (2, 2, 0)
    c = precision_recall([m, match_detections(np.empty((0, 4)), truth)])
    assert (c.precision, c.recall) == (pytest.approx(2 / 4), pytest.approx(2 / 4))


def test_iou_threshold_and_empty_counts():
    m = match_detections([[0, 0, 10, 10]], [[5, 0, 15, 10]])
    assert m.true_positives == 0
    m = match_detections([[0, 0, 10, 10]], [[5, 0, 15, 10]], iou_threshold=0.3)
    assert m.true_positives == 1
    assert DetectionCounts(0, 0, 0).precision == 1.0
    with pytest.raises(ConfigError, match="iou_threshold"):
        match_detections([[0, 0, 1, 1]], [[0, 0, 1, 1]], iou_threshold=0.0)


def test_nms_prefers_the_container_of_a_nested_box():
    boxes = np.array([[0, 0, 20, 20], [4, 4, 16, 16], [50, 0, 70, 20]])
    keep = nms_boxes(boxes, [0.8, 0.9, 0.5])
    assert list(keep) == [0, 2]


# ---- synthetic and rendered panels ------------------------------------------------------------------
def _panel(shape: str) -> tuple[np.ndarray, np.ndarray]:
    img = np.full((400, 300, 3), 150, np.uint8)
    boxes = []
    for r in range(4):
        for c in range(2):
            cx, cy = 90 + 120 * c, 70 + 85 * r
            if shape == "circle":
                cv2.circle(img, (cx, cy), 25, (60, 60, 60), -1, cv2.LINE_AA)
                cv2.circle(img, (cx, cy), 18, (215, 215, 215), -1, cv2.LINE_AA)
            else:
                cv2.rectangle(img, (cx - 25, cy - 25), (cx + 25, cy + 25), (60, 60, 60), -1)
                cv2.rectangle(img, (cx - 18, cy - 18), (cx + 18, cy + 18), (215, 215, 215), -1)
            boxes.append([cx - 25, cy - 25, cx + 25, cy + 25])
    return img, np.array(boxes, dtype=float)


@pytest.mark.parametrize("shape", ["circle", "rect"])
def test_detects_every_button_of_a_synthetic_panel(shape):
    img, truth = _panel(shape)
    det = ButtonDetector().detect(img)
    m = match_detections(det.boxes_xyxy, truth, det.scores)
    assert m.true_positives == 8 and m.false_positives == 0


def test_roi_restricts_the_search_and_boxes_are_in_image_pixels():
    img, truth = _panel("circle")
    det = ButtonDetector(repetition_weight=0.0).detect(img, roi_xyxy=[40, 20, 140, 120])
    m = match_detections(det.boxes_xyxy, truth[:1], det.scores)
    assert m.true_positives == 1
    assert np.all(det.centres_xy[:, 0] < 140)


def test_detector_checks_its_inputs():
    with pytest.raises(ConfigError, match="shapes"):
        ButtonDetector(shapes=("triangle",))
    with pytest.raises(ConfigError, match="image"):
        ButtonDetector().detect(np.zeros((4, 4), np.uint8))
    with pytest.raises(ConfigError, match="roi_xyxy"):
        ButtonDetector().detect(np.zeros((64, 64), np.uint8), roi_xyxy=[0, 0, 3, 3])


def test_detects_rendered_car_panel_buttons(rng):
    b = office_building()
    sim = BuildingSim(b, rng)
    sim.car.open_at, sim.car.close_at = 0.0, 1e9
    sim.teleport(compose(b.T_world_E, np.array([0.6, -0.2, -np.pi / 2])))
    target = b.button("car_1")
    rel = transform_points(inverse(sim.pose), b.to_world(target.centre_E[None, :2]))[0]
    view, shown, boxes = sim.camera_view(float(np.arctan2(rel[1], rel[0])))
    assert len(shown) == 2
    det = ButtonDetector(repetition_weight=0.0, min_size_frac=0.02).detect(view.image)
    m = match_detections(det.boxes_xyxy, boxes, det.scores)
    assert m.true_positives == 2 and m.false_positives == 0


def test_template_round_trip():
    img, truth = _panel("rect")
    tpl = extract_template(img, truth[3])
    score, box = match_template(img, tpl, truth[3])
    assert score > 0.9
    assert box_iou(box[None], truth)[0].max() > 0.8


# ---- real photos ------------------------------------------------------------------------------------
def test_real_photos_grid_panels(require_dataset):
    folder = require_dataset("elevator_buttons")
    items = {a.image_path.stem: a for a in load_elevator_buttons(folder)}
    assert set(items) >= {"t1", "t2", "t3", "t5", "t6", "t8"}
    assert sum(a.boxes_xyxy.shape[0] for a in items.values()) == 93
    det = ButtonDetector()
    for stem in ("t2", "t6"):  # rectangular and circular buttons without label plates
        a = items[stem]
        found = det.detect(a.load())
        m = match_detections(found.boxes_xyxy, a.boxes_xyxy, found.scores)
        assert m.true_positives / a.boxes_xyxy.shape[0] >= 0.9, stem


def test_voc_loader_errors(tmp_path):
    with pytest.raises(DataNotFoundError):
        load_elevator_buttons(tmp_path / "missing")
    with pytest.raises(DataFormatError, match="no Pascal-VOC"):
        load_elevator_buttons(tmp_path)
    (tmp_path / "a.jpg").write_bytes(b"")
    (tmp_path / "a.xml").write_text("<annotation><size><width>10</width></size></annotation>")
    with pytest.raises(DataFormatError, match="height"):
        load_voc_annotation(tmp_path / "a.xml")
    (tmp_path / "a.xml").write_text(
        "<annotation><size><width>10</width><height>10</height></size>"
        "<object><name>button</name><bndbox><xmin>1</xmin><ymin>x</ymin><xmax>5</xmax><ymax>5</ymax>"
        "</bndbox></object></annotation>"
    )
    with pytest.raises(DataFormatError, match="object> #1"):
        load_voc_annotation(tmp_path / "a.xml")
    (tmp_path / "a.xml").write_text("<annotation>")
    with pytest.raises(DataFormatError, match="not valid XML"):
        load_voc_annotation(tmp_path / "a.xml")


def test_cli_eval_buttons_on_the_real_folder(require_dataset, tmp_path):
    from visnav.cli import main

    folder = require_dataset("elevator_buttons")
    with pytest.raises(SystemExit) as exc:
        main(["eval", "buttons", "--dir", str(folder), "--out", str(tmp_path / "run")])
    assert exc.value.code == 0
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["n_images"] == 6
    assert 0.0 <= metrics["precision"] <= 1.0 and 0.0 <= metrics["recall"] <= 1.0
    assert metrics["true_positives"] + metrics["false_negatives"] == 93
    assert (tmp_path / "run" / "report.html").is_file()


def test_cli_eval_buttons_bad_folder(tmp_path, capsys):
    from visnav.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["eval", "buttons", "--dir", str(tmp_path), "--out", str(tmp_path / "run")])
    assert exc.value.code == 2
    assert "no Pascal-VOC" in capsys.readouterr().err


# ---- panel layout (labelled panels) -----------------------------------------------------------------
def _labelled_panel() -> tuple[np.ndarray, np.ndarray]:
    """4x2 label units (dark plate with a number, push button on its right) and a column of three
    unlabelled key-like circles on the left."""
    img = np.full((420, 360, 3), 160, np.uint8)
    truth = []
    for r in range(4):
        for c in range(2):
            x, y = 110 + 130 * c, 60 + 85 * r
            cv2.rectangle(img, (x, y), (x + 40, y + 40), (30, 30, 30), -1)
            cv2.putText(img, str(2 * r + c + 1), (x + 8, y + 32), cv2.FONT_HERSHEY_SIMPLEX, 1, (240,) * 3, 2)
            cx, cy = x + 66, y + 20
            cv2.circle(img, (cx, cy), 20, (70, 70, 70), -1, cv2.LINE_AA)
            cv2.circle(img, (cx, cy), 15, (215, 215, 215), -1, cv2.LINE_AA)
            truth.append([x, y, cx + 20, y + 40])
    for y in (80, 165, 250):
        cv2.circle(img, (40, y), 20, (70, 70, 70), -1, cv2.LINE_AA)
        cv2.circle(img, (40, y), 15, (215, 215, 215), -1, cv2.LINE_AA)
    return img, np.array(truth, dtype=float)


def test_panel_style_keeps_label_units_and_drops_unlabelled_circles():
    img, truth = _labelled_panel()
    det = ButtonDetector().detect(img)
    m = match_detections(det.boxes_xyxy, truth, det.scores)
    assert (m.true_positives, m.false_positives) == (8, 0)
    assert set(det.kinds) == {"unit"}
    plain = ButtonDetector(panel_layout=False).detect(img)  # without the layout rule the keys stay
    assert match_detections(plain.boxes_xyxy, truth, plain.scores).false_positives == 3


def test_panel_layout_completes_a_unit_from_the_panel_style_and_drops_odd_sizes():
    work = np.full((200, 400), 160, np.uint8)
    units = np.array([[10, 10, 90, 50], [110, 10, 190, 50], [210, 10, 290, 50]], dtype=float)
    cores = np.array([[50, 10, 90, 50], [150, 10, 190, 50], [250, 10, 290, 50]], dtype=float)
    for u in units:  # label text: edges in the label area of every unit
        cv2.putText(work, "8", (int(u[0]) + 8, 45), cv2.FONT_HERSHEY_SIMPLEX, 1.0, 20, 2)
    cv2.putText(work, "8", (318, 145), cv2.FONT_HERSHEY_SIMPLEX, 1.0, 20, 2)
    lone = np.array([[350, 110, 390, 150]], dtype=float)  # circle with a label on its left
    tiny = np.array([[10, 150, 16, 160]], dtype=float)  # a display segment
    boxes = np.vstack([units, lone, tiny])
    kinds = np.array([2, 2, 2, 1, 0])
    scores, all_cores = np.array([0.9, 0.9, 0.9, 0.8, 0.7]), np.vstack([cores, lone, tiny])
    b, s, k = panel_layout(work, boxes, scores, kinds, all_cores)
    assert b.shape == (4, 4) and list(k) == [2, 2, 2, 2]
    assert np.allclose(b[3], [310, 110, 390, 150])  # completed with rho = 1 diameter, kappa = 1
    work[100:160, 300:350] = 160  # no label: the lone circle is not a button of this panel
    b, _, _ = panel_layout(work, boxes, scores, kinds, all_cores)
    assert b.shape == (3, 4)


def test_layout_reasoning_is_off_for_a_pointed_area(rng):
    """repetition_weight = 0 (the simulated robot's small search area): panel_layout changes nothing."""
    img, _ = _labelled_panel()
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    a = ButtonDetector(repetition_weight=0.0).detect(img)
    b = ButtonDetector(repetition_weight=0.0, panel_layout=False).detect(img)
    assert np.array_equal(a.boxes_xyxy, b.boxes_xyxy) and a.kinds == b.kinds


def test_real_photos_reach_the_issue_targets(require_dataset):
    """In-sample regression check (the rules were designed on these six photos): P, R >= 0.85."""
    from visnav.pipelines.buttons_eval import evaluate_buttons

    m = evaluate_buttons(require_dataset("elevator_buttons"), mode="rules")
    assert m["precision"] >= 0.85 and m["recall"] >= 0.85
    plain = evaluate_buttons(require_dataset("elevator_buttons"), mode="plain")
    assert plain["precision"] < m["precision"]


def test_cli_eval_buttons_bad_mode(tmp_path, capsys):
    from visnav.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["eval", "buttons", "--dir", str(tmp_path), "--mode", "magic", "--out", str(tmp_path / "r")])
    assert exc.value.code == 2
    assert "mode" in capsys.readouterr().err


# ---- the button model's shape decides what is searched for ------------------------------------------
def _one_shape_image(shape: str) -> tuple[np.ndarray, np.ndarray]:
    img = np.full((240, 320), 200, np.uint8)
    if shape == "circle":
        cv2.circle(img, (160, 120), 30, 40, -1, cv2.LINE_AA)
    else:
        cv2.rectangle(img, (128, 92), (192, 148), 40, -1, cv2.LINE_AA)
    return cv2.GaussianBlur(img, (3, 3), 0), np.array([[130.0, 90.0, 190.0, 150.0]])


@pytest.mark.parametrize("drawn", ["circle", "rect"])
def test_rect_search_refuses_a_filled_circle(drawn):
    """A filled circle fills pi / 4 = 0.785 of its bounding box (above min_fill 0.72) but only that much of
    its minimum-area rectangle too: the rectangle search must not take it."""
    img, truth = _one_shape_image(drawn)
    for shapes in (("rect",), ("circle",)):
        det = ButtonDetector(shapes=shapes, repetition_weight=0.0, min_score=0.3, min_size_frac=0.05)
        found = det.detect(img)
        hit = len(found) > 0 and box_iou(found.boxes_xyxy, truth).max() >= 0.5
        assert hit == (shapes == (drawn,)), (drawn, shapes, found)
    with pytest.raises(ConfigError, match="min_rectangularity"):
        ButtonDetector(min_rectangularity=1.5)


def test_the_button_model_shape_decides_what_is_found(tmp_path):
    """The office's hall buttons are circles: a task model that says `rect` finds none of them."""
    from test_sensing import _edited_model, _model_piece, _teach_elevator
    from visnav.teaching.procedures import BUTTON_POSE_AND_VIEW, Rejection, TaughtPiece, TeachingRequest

    def teach(model):
        w, elevator = _teach_elevator(model, seed=3)
        assert isinstance(elevator, TaughtPiece)
        deps = {"elevator": elevator, "model": _model_piece(model, "button_model")}
        req = TeachingRequest(
            "call_button_f1", BUTTON_POSE_AND_VIEW, {"floor": 1, "object": "call_button"}, deps
        )
        from test_sensing import _context

        return w.procedures[BUTTON_POSE_AND_VIEW].teach(req, _context(w, model))

    pattern = r"shapes: \[circle, rect\], size_m: \[0\.02, 0\.08\]"
    circles = _edited_model(tmp_path, pattern, "shapes: [circle], size_m: [0.02, 0.08]")
    assert isinstance(teach(circles), TaughtPiece)
    rects = _edited_model(tmp_path, pattern, "shapes: [rect], size_m: [0.02, 0.08]")
    rej = teach(rects)
    assert isinstance(rej, Rejection) and "button-shaped pattern" in rej.reason
