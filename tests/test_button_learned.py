"""The learned button detector: candidates, integral-channel features, the perceptron forward pass, the
model file, the layout stage, training on rendered panels, the shipped weights, the YOLO loader and
`visnav eval buttons` / `visnav train-buttons` on YOLO folders."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from visnav.datasets.yolo_buttons import (
    button_class_ids,
    button_classes_note,
    load_button_photos,
    load_yolo_split,
    training_data_attribution,
)
from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.eval.detection import (
    bootstrap_interval,
    box_iou,
    match_detections,
    per_image_summary,
    precision_recall,
    wilson_interval,
)
from visnav.sim.button_patches import render_panel, render_panels
from visnav.vision.button_features import box_features, feature_count, integral_channels, propose_boxes
from visnav.vision.button_learned import (
    ATTRIBUTION,
    MLP,
    ButtonModel,
    LearnedButtonDetector,
    box_deltas,
    default_model,
    layout_features,
    nms_nested,
    refine_boxes,
)
from visnav.vision.button_training import TrainingConfig, fit_button_model, greedy_true_positives


# ---- features and candidates ------------------------------------------------------------------------
def test_candidates_cover_the_buttons_of_rendered_panels():
    found = total = 0
    for seed in range(4):
        img, boxes = render_panel(np.random.default_rng(seed), variety=True, box="button", stretch_px=416)
        cand = propose_boxes(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        assert cand.shape[1] == 4 and np.all(cand[:, 2] > cand[:, 0]) and np.all(cand[:, 3] > cand[:, 1])
        found += int(np.sum(box_iou(boxes, cand).max(axis=1) >= 0.5))
        total += boxes.shape[0]
    assert found / total >= 0.9


def test_box_features_are_finite_and_scale_invariant():
    img, boxes = render_panel(np.random.default_rng(1), variety=True, box="button", stretch_px=208)
    f1 = box_features(integral_channels(img), boxes)
    big = cv2.resize(img, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)
    f2 = box_features(integral_channels(big), 2 * boxes)
    assert f1.shape == (boxes.shape[0], feature_count()) and np.all(np.isfinite(f1))
    cells = 6 * 6  # the grey-level cells, standardised per window: the same up to resampling
    assert np.median(np.abs(f1[:, :cells] - f2[:, :cells])) < 0.15
    assert np.allclose(f1[:, -8:-6], f2[:, -8:-6], atol=0.02)  # log w, log h relative to the image side


def test_integral_channels_sum_the_grey_level():
    img = np.random.default_rng(0).integers(0, 256, (20, 30, 3)).astype(np.uint8)
    ii = integral_channels(img)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float) / 255
    assert ii.shape == (21, 31, 11)
    assert np.isclose(ii[8, 12, 0] - ii[3, 12, 0] - ii[8, 5, 0] + ii[3, 5, 0], grey[3:8, 5:12].sum())


# ---- model parts --------------------------------------------------------------------------------------
def test_mlp_forward_pass_equals_sklearn():
    from sklearn.neural_network import MLPClassifier, MLPRegressor
    from sklearn.preprocessing import StandardScaler

    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, (300, 5))
    y = np.column_stack([x[:, 0] * x[:, 1], np.sin(x[:, 2])])
    sc = StandardScaler().fit(x)
    reg = MLPRegressor(hidden_layer_sizes=(8, 4), max_iter=300, random_state=0).fit(sc.transform(x), y)
    assert np.allclose(MLP.from_sklearn(sc, reg).predict(x), reg.predict(sc.transform(x)), atol=1e-9)
    clf = MLPClassifier(hidden_layer_sizes=(6,), max_iter=300, random_state=0)
    clf.fit(sc.transform(x), x[:, 0] > 3)
    prob = MLP.from_sklearn(sc, clf).predict(x)[:, 0]
    assert np.allclose(prob, clf.predict_proba(sc.transform(x))[:, 1], atol=1e-9)


def test_box_offsets_round_trip_and_nested_suppression():
    rng = np.random.default_rng(2)
    a = np.column_stack([rng.uniform(0, 100, (20, 2)), rng.uniform(120, 200, (20, 2))])
    b = a + rng.uniform(-5, 5, a.shape)
    assert np.allclose(refine_boxes(a, box_deltas(a, b), 1000.0), b)
    boxes = np.array([[0, 0, 40, 40], [8, 8, 30, 30], [100, 0, 140, 40], [104, 0, 144, 40]], float)
    keep = nms_nested(boxes, np.array([0.9, 0.95, 0.5, 0.6]), iou=0.4, nest=0.7)
    assert list(keep) == [1, 3]  # the face suppresses its bezel here (better score), the shifted twin goes


def test_layout_features_count_same_size_neighbours():
    grid = np.array([[x, y, x + 20, y + 20] for y in (0, 40, 80) for x in (0, 40)], float)
    odd = np.array([[200, 200, 260, 260]], float)
    f = layout_features(np.vstack([grid, odd]), np.full(7, 0.9))
    assert f.shape == (7, 7)
    assert np.allclose(f[0, 1:3], np.log1p([1, 2]))  # one row neighbour, two column neighbours
    assert f[6, 6] == 0.0 and f[0, 6] == 1.0
    assert f[6, 3] > f[0, 3]  # the odd size is far from the median size


def test_greedy_true_positives_is_one_to_one():
    truth = np.array([[0, 0, 10, 10]], float)
    tp = greedy_true_positives(np.array([[0, 0, 10, 10], [1, 0, 11, 10]], float), np.array([0.5, 0.9]), truth)
    assert list(tp) == [False, True]


def _toy_model(**kw: object) -> ButtonModel:
    rng = np.random.default_rng(0)
    f = feature_count()
    net = MLP(
        np.zeros(f),
        np.ones(f),
        (rng.normal(0, 0.01, (f, 3)), np.zeros((3, 1))),
        (np.zeros(3), np.full(1, 0.5)),
    )
    ref = MLP(np.zeros(f), np.ones(f), (np.zeros((f, 4)),), (np.zeros(4),))
    return ButtonModel(scorer=net, refiner=ref, layout_coef=np.arange(7.0), layout_intercept=-1.0, **kw)  # type: ignore[arg-type]


def test_model_file_round_trip_and_errors(tmp_path):
    m = _toy_model(min_probability=0.42, metadata={"note": "toy"})
    path = m.save(tmp_path / "m.npz")
    back = ButtonModel.load(path)
    assert back.min_probability == 0.42 and back.metadata["note"] == "toy"
    assert "attribution" not in back.metadata  # a file credits only the data its metadata names
    credited = _toy_model(metadata={"attribution": "my photos"}).save(tmp_path / "c.npz")
    assert ButtonModel.load(credited).metadata["attribution"] == "my photos"
    x = np.random.default_rng(1).normal(size=(5, feature_count()))
    assert np.allclose(back.scorer.predict(x), m.scorer.predict(x), atol=1e-5)
    (tmp_path / "bad.npz").write_bytes(b"not a model")
    with pytest.raises(DataFormatError, match="bad.npz"):
        ButtonModel.load(tmp_path / "bad.npz")
    with pytest.raises(DataNotFoundError):
        ButtonModel.load(tmp_path / "missing.npz")
    with pytest.raises(ConfigError, match="min_probability"):
        LearnedButtonDetector(model=m, min_probability=1.5)


def test_detector_maps_boxes_back_to_the_photo_and_its_roi():
    m = _toy_model(min_probability=0.0)
    img, _ = render_panel(np.random.default_rng(4), size_px=300)
    det = LearnedButtonDetector(model=m).detect(img)
    h, w = img.shape[:2]
    assert (
        len(det) > 0 and np.all(det.boxes_xyxy[:, 2] <= w + 1e-6) and np.all(det.boxes_xyxy[:, 3] <= h + 1e-6)
    )
    roi = LearnedButtonDetector(model=m).detect(img, roi_xyxy=[50, 40, 200, 160])
    assert np.all(roi.boxes_xyxy[:, 0] >= 50 - 1e-6) and np.all(roi.boxes_xyxy[:, 3] <= 160 + 1e-6)
    with pytest.raises(ConfigError, match="image"):
        LearnedButtonDetector(model=m).detect(np.zeros((4, 4), np.uint8))


# ---- training ---------------------------------------------------------------------------------------
def test_fit_needs_photos_and_two_classes():
    rng = np.random.default_rng(7)
    img, boxes = render_panel(rng, variety=True, box="button", stretch_px=416)
    with pytest.raises(ConfigError, match="10 photos"):
        fit_button_model([img], [boxes], rng)
    with pytest.raises(ConfigError, match="hold_fraction"):
        TrainingConfig(hold_fraction=0.9)


def test_layout_threshold_says_whether_the_held_out_photos_chose_it():
    from visnav.vision.button_training import _fit_layout

    rng = np.random.default_rng(5)
    labels = [rng.random(400) < 0.02 for _ in range(6)]
    noise = [rng.normal(size=(400, 7)) for _ in range(6)]  # nothing tells a button from the rest
    *_, figures = _fit_layout(noise, labels, [int(lab.sum()) for lab in labels], np.random.default_rng(0))
    assert figures["f1"] == 0.0 and figures["threshold_from_data"] is False
    telling = [f + 6.0 * lab[:, None] for f, lab in zip(noise, labels, strict=True)]
    *_, figures = _fit_layout(telling, labels, [int(lab.sum()) for lab in labels], np.random.default_rng(0))
    assert figures["f1"] > 0.9 and figures["threshold_from_data"] is True


def test_cli_train_buttons_warns_when_no_held_out_button_was_found(tmp_path, monkeypatch, capsys):
    import visnav.pipelines.buttons_train as buttons_train
    from visnav.cli import main

    def untrained(*_a, **_k):
        hold = {"precision": 1.0, "recall": 0.0, "f1": 0.0, "threshold": 0.2, "threshold_from_data": False}
        return None, {"hold": hold, "n_training_photos": 6, "n_rendered_panels": 0, "n_hold_photos": 2}

    monkeypatch.setattr(buttons_train, "train_button_model", untrained)
    with pytest.raises(SystemExit) as exc:
        main(["train-buttons", "--dir", str(_yolo_folder(tmp_path)), "--out", str(tmp_path / "run")])
    assert exc.value.code == 0
    err = capsys.readouterr().err
    assert "warning: on the 2 held-out photos no button was found" in err and "not chosen by data" in err


def test_cli_train_buttons_then_score_new_panels(tmp_path):
    """`visnav train-buttons` on a YOLO folder of rendered panels (plus rendered ones); on panels it never
    saw, the scorer ranks candidates on buttons above the background (a tiny training set: the detection
    figures of the shipped model are checked on real photos below)."""
    from visnav.cli import main

    split = _yolo_folder(tmp_path, n=16)
    args = ["train-buttons", "--dir", str(split), "--rendered", "6", "--epochs", "30"]
    with pytest.raises(SystemExit) as exc:
        main([*args, "--out", str(tmp_path / "run")])
    assert exc.value.code == 0
    model = ButtonModel.load(tmp_path / "run" / "button_detector.npz")
    assert model.metadata["n_training_photos"] == 16 and model.metadata["n_rendered_panels"] == 6
    assert model.metadata["n_hold_photos"] == 3 and 0.2 <= model.min_probability <= 0.85
    # the photos are the test's own (no Roboflow block): the file must not credit the Sun Moon photos
    assert model.metadata["attribution"].startswith("the annotated photos of") and "Sun Moon" not in str(
        model.metadata
    )
    assert model.metadata["classes"].startswith("every YOLO class but")
    assert "hold" in json.loads((tmp_path / "run" / "metrics.json").read_text())
    on, off = [], []
    for img, boxes in render_panels(4, np.random.default_rng(99), variety=True, box="button", stretch_px=416):
        cand = propose_boxes(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        iou = box_iou(cand, boxes).max(axis=1)
        score = model.scorer.predict(box_features(integral_channels(img), cand))[:, 0]
        on.append(score[iou >= 0.5]), off.append(score[iou < 0.1])
    assert np.mean(np.concatenate(on)) > np.mean(np.concatenate(off)) + 0.2


def test_shipped_model_is_small_attributed_and_works_on_training_photos(require_dataset):
    from importlib import resources

    path = resources.files("visnav") / "data" / "button_detector.npz"
    assert path.is_file() and len(path.read_bytes()) < 1024 * 1024
    m = default_model()
    assert "Sun Moon University, Elevator Button Recognition, Roboflow Universe" in m.metadata["attribution"]
    assert m.metadata["training_folder"] == "train" and m.metadata["n_training_photos"] == 1412
    items = load_yolo_split(require_dataset("elevator_buttons_sunmoon") / "train")[:6]  # tune split
    det = LearnedButtonDetector()
    c = precision_recall(
        match_detections((d := det.detect(a.load())).boxes_xyxy, a.boxes_xyxy, d.scores) for a in items
    )
    assert c.precision >= 0.6 and c.recall >= 0.6


# ---- intervals --------------------------------------------------------------------------------------
def test_wilson_interval_against_the_formula_and_edges():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)
    with pytest.raises(ConfigError):
        wilson_interval(3, 2)


def test_bootstrap_over_photos():
    rng = np.random.default_rng(0)
    same = bootstrap_interval([4, 4, 4], [5, 5, 5], [4, 4, 4], rng)
    assert same["precision"] == pytest.approx((0.8, 0.8)) and same["recall"] == pytest.approx((1.0, 1.0))
    mixed = bootstrap_interval([0, 10], [10, 10], [10, 10], rng)
    assert mixed["precision"][0] < 0.5 < mixed["precision"][1]
    truth = np.array([[0, 0, 10, 10], [20, 0, 30, 10]], float)
    ms = [match_detections(truth[:1], truth), match_detections(truth, truth)]
    s = per_image_summary(ms, rng)
    assert s["per_image_recall_mean"] == pytest.approx(0.75) and s["per_image_recall_p10"] == pytest.approx(
        0.55
    )


# ---- YOLO loader and CLI ----------------------------------------------------------------------------
_NAMES = "names: ['1', 'led', 'open']\nnc: 3\n"


def _yolo_folder(root: Path, n: int = 3, yaml_in_parent: bool = True) -> Path:
    split = root / "valid"
    (split / "images").mkdir(parents=True)
    (split / "labels").mkdir()
    (root / "data.yaml" if yaml_in_parent else split / "data.yaml").write_text(_NAMES)
    for k in range(n):
        img, boxes = render_panel(np.random.default_rng(40 + k), variety=True, box="button", stretch_px=416)
        cv2.imwrite(str(split / "images" / f"p{k}.jpg"), img)
        b = np.clip(boxes, 0, 416) / 416
        lines = [
            f"{k % 2 * 2} {(x0 + x1) / 2:.5f} {(y0 + y1) / 2:.5f} {x1 - x0:.5f} {y1 - y0:.5f}"
            for x0, y0, x1, y1 in b
        ]
        lines.append("1 0.9 0.1 0.05 0.05")  # a display: not a button
        (split / "labels" / f"p{k}.txt").write_text("\n".join(lines) + "\n")
    return split


def test_training_data_attribution_follows_the_folder(tmp_path):
    split = _yolo_folder(tmp_path / "plain")
    plain = "the annotated photos of plain/valid/ (their licence, not recorded there, applies)"
    assert training_data_attribution(split) == plain
    rf = tmp_path / "rf"
    rf_split = _yolo_folder(rf)
    (rf / "data.yaml").write_text(
        _NAMES + "roboflow:\n  workspace: acme-robotics\n  project: lift-panels\n  license: CC BY 4.0\n"
    )
    assert training_data_attribution(rf_split) == "Acme Robotics, Lift Panels, Roboflow Universe (CC BY 4.0)"
    (rf / "data.yaml").write_text(_NAMES + "roboflow: [not, a, map]\n")
    assert training_data_attribution(rf_split).startswith("the annotated photos of rf/valid/")
    (rf / "data.yaml").write_text("names: ['sign', 'button']\n")
    assert button_classes_note(rf_split) == "the YOLO class 'button'"
    assert button_classes_note(split).startswith("every YOLO class but bt_keyhole")


def test_training_data_attribution_of_the_staged_photos(require_dataset):
    sunmoon = require_dataset("elevator_buttons_sunmoon")
    assert training_data_attribution(sunmoon / "train") == ATTRIBUTION
    voc = require_dataset("elevator_buttons") / "images" / "test"
    assert training_data_attribution(voc).startswith("the annotated photos of images/test/")
    assert button_classes_note(voc) == "Pascal-VOC objects named 'button'"


def test_yolo_loader_maps_classes_and_converts_boxes(tmp_path):
    split = _yolo_folder(tmp_path)
    items = load_yolo_split(split)
    assert len(items) == 3 and all(a.other_boxes_xyxy.shape == (1, 4) for a in items)
    assert np.allclose(items[0].other_boxes_xyxy[0], [364.0, 31.2, 384.8, 52.0])
    assert button_class_ids(("1", "led", "open")) == {0, 2}
    assert button_class_ids(("sign", "button")) == {1}
    assert len(load_button_photos(split)) == 3


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("0 0.5 0.5 0.1", "expected 'class cx cy w h'"),
        ("7 0.5 0.5 0.1 0.1", "class 7"),
        ("0 0.5 x 0.1 0.1", "not numbers"),
        ("0 0.5 0.5 1.5 0.1", "normalised"),
    ],
)
def test_yolo_loader_names_file_and_line(tmp_path, line, message):
    split = _yolo_folder(tmp_path, n=1)
    (split / "labels" / "p0.txt").write_text("0 0.5 0.5 0.1 0.1\n" + line + "\n")
    with pytest.raises(DataFormatError, match=rf"p0.txt:2: .*{message}"):
        load_yolo_split(split)


def test_yolo_loader_needs_its_class_names(tmp_path):
    split = _yolo_folder(tmp_path, n=1, yaml_in_parent=False)
    assert len(load_yolo_split(split)) == 1  # data.yaml inside the split folder
    (split / "data.yaml").unlink()
    with pytest.raises(DataNotFoundError, match="data.yaml"):
        load_yolo_split(split)
    (split / "data.yaml").write_text("nc: 2\nnames: ['a']\n")
    with pytest.raises(DataFormatError, match="nc"):
        load_yolo_split(split)


def test_cli_eval_buttons_on_a_yolo_folder(tmp_path):
    from visnav.cli import main

    split = _yolo_folder(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["eval", "buttons", "--dir", str(split), "--mode", "learned", "--out", str(tmp_path / "run")])
    assert exc.value.code == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["mode"] == "learned" and m["n_images"] == 3 and len(m["per_image"]) == 3
    for key in ("precision", "recall", "precision_ci95", "recall_ci95", "per_image_recall_p10"):
        assert key in m
    assert m["precision_ci95"][0] <= m["precision"] <= m["precision_ci95"][1]
    assert {"precision", "recall"} <= set(m["per_image"][0])
    assert "Sun Moon University" in m["attribution"]
    assert list((tmp_path / "run").glob("detections_*.png"))


def test_cli_eval_buttons_bad_label_line(tmp_path, capsys):
    from visnav.cli import main

    split = _yolo_folder(tmp_path, n=1)
    (split / "labels" / "p0.txt").write_text("0 0.5 0.5 0.1\n")
    with pytest.raises(SystemExit) as exc:
        main(["eval", "buttons", "--dir", str(split), "--out", str(tmp_path / "run")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "p0.txt:1" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()
