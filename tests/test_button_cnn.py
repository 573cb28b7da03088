"""The convolutional button detector without PyTorch: target encoding and decoding, the training crops,
the ONNX metadata reader, the shipped network run by cv2.dnn, model selection, and the CLI paths."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from importlib import resources

import cv2
import numpy as np
import pytest

from visnav.datasets.yolo_buttons import load_yolo_split
from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.eval.detection import box_iou, match_detections, precision_recall
from visnav.vision.button_cnn import (
    ATTRIBUTION,
    CnnButtonDetector,
    CnnSettings,
    decode_outputs,
    default_model_path,
    encode_targets,
    merge_flipped,
    read_onnx_metadata,
)
from visnav.vision.button_cnn_data import AugmentConfig, augment, make_batch

BOXES = np.array([[10.0, 20.0, 40.0, 50.0], [100.3, 100.7, 109.2, 108.9], [200.0, 150.0, 300.0, 190.0]])


def _perfect_output(t, stride: int = 4) -> np.ndarray:
    """The network output that reproduces targets ``t`` exactly: logits +-6, side distances from t.boxes."""
    h, w = t.heat.shape
    out = np.zeros((5, h, w), np.float32)
    out[0] = np.where(t.heat >= 1, 6.0, -6.0)
    x, y = np.meshgrid((np.arange(w) + 0.5) * stride, (np.arange(h) + 0.5) * stride)
    d = np.stack([x - t.boxes[0], y - t.boxes[1], t.boxes[2] - x, t.boxes[3] - y])
    out[1:] = np.log(np.clip(d, 1e-3, None) / stride)
    return out


# ---- targets ----------------------------------------------------------------------------------------
def test_encode_targets_centres_weights_and_boxes():
    t = encode_targets(BOXES, (320, 320), stride=4)
    assert t.heat.shape == (80, 80) and t.boxes.shape == (4, 80, 80) and t.n_boxes == 3
    assert 0.0 <= t.heat.min() and t.heat.max() == 1.0 and int((t.heat == 1.0).sum()) == 3
    for b in BOXES:
        cx, cy = (b[0] + b[2]) / 8 - 0.5, (b[1] + b[3]) / 8 - 0.5
        i, j = round(cy), round(cx)
        assert t.heat[i, j] == 1.0 and np.allclose(t.boxes[:, i, j], b, atol=1e-4)
        cells = np.all(np.isclose(t.boxes, b[:, None, None], atol=1e-4), axis=0) & (t.weight > 0)
        # TTFNet eq. 4: a box's regression weights sum to log(area)
        assert t.weight[cells].sum() == pytest.approx(np.log((b[2] - b[0]) * (b[3] - b[1])), rel=1e-4)
    assert np.all(t.weight[t.heat == 0] == 0)


def test_encode_targets_small_box_overwrites_large_and_empty_input():
    big, small = [0.0, 0.0, 100.0, 100.0], [44.0, 44.0, 56.0, 56.0]
    t = encode_targets(np.array([small, big]), (128, 128))
    assert np.allclose(t.boxes[:, 12, 12], small)  # the centre cell of both regresses the small box
    empty = encode_targets(np.empty((0, 4)), (64, 64))
    assert empty.n_boxes == 0 and empty.heat.max() == 0 and empty.weight.max() == 0


def test_decode_inverts_encode_and_applies_threshold_and_nms():
    t = encode_targets(BOXES, (320, 320))
    out = _perfect_output(t)
    boxes, scores = decode_outputs(out, score_threshold=0.3, nms_iou=0.5)
    assert boxes.shape == (3, 4) and np.all(box_iou(boxes, BOXES).max(axis=1) > 0.999)
    assert np.all(np.diff(scores) <= 0) and np.all(scores > 0.99)
    assert decode_outputs(out, score_threshold=0.999)[0].shape == (0, 4)
    # a second, weaker peak two cells (8 px) right of the wide box's centre, regressing the same box
    i, j = max(np.argwhere(t.heat == 1.0).tolist(), key=lambda ij: ij[1])
    d = 4 * np.exp(out[1:, i, j].astype(float))
    out[0, i, j + 2] = 5.0
    out[1:, i, j + 2] = np.log(np.array([d[0] + 8, d[1], d[2] - 8, d[3]]) / 4)
    assert decode_outputs(out, nms_iou=0.5)[0].shape == (3, 4)
    assert decode_outputs(out, nms_iou=1.0)[0].shape == (4, 4)
    with pytest.raises(ConfigError, match=r"shape \(5, h, w\)"):
        decode_outputs(np.zeros((4, 8, 8)))


def test_settings_are_checked():
    with pytest.raises(ConfigError, match="score_threshold"):
        CnnSettings(score_threshold=1.5)
    with pytest.raises(ConfigError, match="work_px"):
        CnnSettings(work_px=410)


# ---- training crops ---------------------------------------------------------------------------------
def _bright_boxes_image() -> tuple[np.ndarray, np.ndarray]:
    img = np.zeros((416, 416, 3), np.uint8)
    boxes = np.array([[40, 40, 90, 80], [200, 100, 230, 160], [300, 300, 400, 350]], float)
    for x0, y0, x1, y1 in boxes.astype(int):
        img[y0:y1, x0:x1] = 255
    return img, boxes


@pytest.mark.parametrize("seed", range(6))
def test_augment_moves_boxes_with_the_pixels(seed):
    img, boxes = _bright_boxes_image()
    cfg = AugmentConfig(out_px=256, photometric=False, min_visible=0.9)
    crop, moved = augment(img, boxes, np.random.default_rng(seed), cfg)
    assert crop.shape == (256, 256, 3) and crop.dtype == np.uint8
    grey = crop[..., 0].astype(float)
    for x0, y0, x1, y1 in moved:
        inner = grey[int(np.ceil(y0)) + 1 : int(y1) - 1, int(np.ceil(x0)) + 1 : int(x1) - 1]
        assert inner.size and inner.mean() > 240  # the box still covers the white rectangle
    # every white rectangle that lies fully inside the crop is among the boxes
    n_inside = cv2.connectedComponents((grey > 128).astype(np.uint8))[0] - 1
    assert moved.shape[0] <= n_inside + 1


def test_make_batch_shapes_and_determinism():
    img, boxes = _bright_boxes_image()
    cfg = AugmentConfig(out_px=128)
    a = make_batch([img, img], [boxes, boxes], [0, 1], np.random.default_rng(3), config=cfg)
    b = make_batch([img, img], [boxes, boxes], [0, 1], np.random.default_rng(3), config=cfg)
    assert a.images.shape == (2, 3, 128, 128) and a.images.dtype == np.float32
    assert (
        a.heat.shape == (2, 1, 32, 32)
        and a.boxes.shape == (2, 4, 32, 32)
        and a.weight.shape == (2, 1, 32, 32)
    )
    assert 0.0 <= a.images.min() and a.images.max() <= 1.0
    assert np.array_equal(a.images, b.images) and np.array_equal(a.heat, b.heat)
    with pytest.raises(ConfigError, match="out_px"):
        AugmentConfig(out_px=100)


def test_model_selection_finds_the_perfect_setting():
    from visnav.pipelines.buttons_cnn_train import select_settings

    t = encode_targets(BOXES, (320, 320))
    best = select_settings(_perfect_output(t)[None], [BOXES], (0.2, 0.5), (0.5,))
    assert best["precision"] == 1.0 and best["recall"] == 1.0 and best["nms_iou"] == 0.5


def test_merge_flipped_maps_the_mirror_output_back():
    t = encode_targets(BOXES, (320, 320))
    out = _perfect_output(t)
    mirrored = BOXES.copy()
    mirrored[:, [0, 2]] = 320 - BOXES[:, [2, 0]]
    out_m = _perfect_output(encode_targets(mirrored, (320, 320)))
    merged = merge_flipped(out, out_m)
    assert merged.shape == out.shape
    boxes, _ = decode_outputs(merged, score_threshold=0.5, nms_iou=0.5)
    assert len(boxes) == len(BOXES)
    assert np.all(box_iou(boxes, BOXES).max(axis=1) > 0.9)
    from visnav.pipelines.buttons_cnn_train import select_settings

    best = select_settings(out[None], [BOXES], (0.5,), (0.5,), mirror_maps=out_m[None])
    assert best["recall"] == 1.0 and isinstance(best["flip_tta"], bool)


def test_tiny_training_run_exports_a_matching_onnx_and_resumes(tmp_path, require_extra):
    """PyTorch path (visnav[train]): one epoch on 10 rendered photos, export, cv2.dnn agrees, --init."""
    require_extra("torch", "train")
    require_extra("onnx", "train")
    from test_button_learned import _yolo_folder
    from visnav.pipelines.buttons_cnn_train import CnnTrainingConfig, train_cnn_model

    split = _yolo_folder(tmp_path / "photos", n=10)
    cfg = CnnTrainingConfig(epochs=1, batch=2, eval_every=1, widths=(8, 8, 8, 16, 16), crop_px=128)
    path, m = train_cnn_model(split, tmp_path / "a", seed=3, config=cfg)
    assert path is not None and path.is_file() and (tmp_path / "a" / "button_cnn.pt").is_file()
    assert m["onnx_max_abs_diff"] < 1e-2 and m["n_hold_photos"] == 2 and m["seed"] == 3
    assert m["hold"]["threshold_from_data"] == (m["hold"]["f1"] > 0)
    assert m["classes"].startswith("every YOLO class but")
    det = CnnButtonDetector(model_path=path)
    assert det.settings_.flip_tta == m["settings"]["flip_tta"]
    # the test's own photos: the network credits them, not the Sun Moon photos
    assert det.metadata_["attribution"].startswith("the annotated photos of") and ATTRIBUTION not in str(
        det.metadata_
    )
    assert len(det.metadata_["hold_photos"]) == 2
    path2, m2 = train_cnn_model(
        split, tmp_path / "b", seed=3, config=cfg, init_state=tmp_path / "a" / "button_cnn.pt"
    )
    assert m2["init_state"] == "button_cnn.pt"
    assert CnnButtonDetector(model_path=path2).metadata_["hold_photos"] == det.metadata_["hold_photos"]
    other = dataclasses.replace(cfg, widths=(8, 8, 8, 16, 24))
    with pytest.raises(ConfigError, match="button_cnn.pt: not weights of a network with stage widths"):
        train_cnn_model(split, None, seed=3, config=other, init_state=tmp_path / "a" / "button_cnn.pt")


# ---- the ONNX file and cv2.dnn ----------------------------------------------------------------------
def test_onnx_metadata_reader_and_errors(tmp_path):
    props = read_onnx_metadata(default_model_path())
    assert "Sun Moon University, Elevator Button Recognition, Roboflow Universe" in props["attribution"]
    meta = json.loads(props["visnav"])
    assert meta["settings"]["stride"] == 4 and meta["training_folder"] == "train"
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\xff\xff\xff")
    with pytest.raises(DataFormatError, match="bad.onnx"):
        CnnButtonDetector(model_path=bad)
    other = tmp_path / "other.onnx"
    other.write_bytes(b"\x08\x07")  # a valid message (ir_version 7) without the visnav metadata
    with pytest.raises(DataFormatError, match="visnav"):
        CnnButtonDetector(model_path=other)
    with pytest.raises(DataNotFoundError):
        CnnButtonDetector(model_path=tmp_path / "missing.onnx")


def test_shipped_network_is_small_attributed_and_settled():
    path = resources.files("visnav") / "data" / "button_cnn.onnx"
    assert path.is_file() and path.stat().st_size < 1024 * 1024
    det = CnnButtonDetector()
    assert ATTRIBUTION in det.metadata_["attribution"]
    assert det.metadata_["n_parameters"] < 300_000 and det.metadata_["seed"] == 0
    assert 0.0 < det.settings_.score_threshold < 1.0
    out = det.forward(np.zeros((416, 416, 3), np.uint8))
    assert out.shape == (5, 104, 104) and np.all(np.isfinite(out))
    assert CnnButtonDetector(score_threshold=0.9).settings_.score_threshold == 0.9


def test_shipped_network_on_held_out_training_photos_and_roi(require_dataset):
    """Tune-split photos (held out of the network's fit): the detector finds the buttons."""
    det = CnnButtonDetector()
    hold = set(det.metadata_["hold_photos"])
    items = [
        a
        for a in load_yolo_split(require_dataset("elevator_buttons_sunmoon") / "train")
        if a.image_path.name in hold
    ]
    items = items[:: max(len(items) // 12, 1)][:12]
    c = precision_recall(
        match_detections((d := det.detect(a.load())).boxes_xyxy, a.boxes_xyxy, d.scores) for a in items
    )
    assert c.precision >= 0.6 and c.recall >= 0.6  # the whole hold part: P 0.823, R 0.839 (96 epochs)
    img = items[0].load()
    canvas = np.full((600, 700, 3), 127, np.uint8)
    canvas[50:466, 100:516] = img
    inside = det.detect(canvas, roi_xyxy=(100, 50, 516, 466))
    alone = det.detect(img)
    assert len(inside) == len(alone)
    assert np.allclose(inside.boxes_xyxy - [100, 50, 100, 50], alone.boxes_xyxy, atol=1e-6)


def test_runtime_modules_do_not_import_torch():
    code = (
        "import sys; import visnav.vision.button_cnn, visnav.vision.button_cnn_data, "
        "visnav.pipelines.buttons_cnn_train, visnav.pipelines.buttons_eval, visnav.commands.buttons; "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ---- CLI --------------------------------------------------------------------------------------------
def test_cli_eval_buttons_cnn_on_a_yolo_folder(tmp_path):
    from test_button_learned import _yolo_folder
    from visnav.cli import main

    split = _yolo_folder(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["eval", "buttons", "--dir", str(split), "--mode", "cnn", "--out", str(tmp_path / "run")])
    assert exc.value.code == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["mode"] == "cnn" and m["n_images"] == 3 and len(m["per_image"]) == 3
    assert "Sun Moon University" in m["attribution"] and "settings" in m["detector"]["model"]
    assert m["precision_ci95"][0] <= m["precision"] <= m["precision_ci95"][1]


def test_cli_train_cnn_without_torch_is_one_line(tmp_path, capsys, monkeypatch):
    from visnav.cli import main

    monkeypatch.setitem(sys.modules, "torch", None)  # as on a machine without visnav[train]
    with pytest.raises(SystemExit) as exc:
        main(["train-buttons", "--dir", str(tmp_path), "--method", "cnn", "--out", str(tmp_path / "run")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "pip install 'visnav[train]'" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()
    with pytest.raises(SystemExit) as exc:
        main(["train-buttons", "--dir", str(tmp_path), "--method", "svm"])
    assert exc.value.code == 2 and "--method" in capsys.readouterr().err


def test_cli_cnn_training_warns_when_no_held_out_button_was_found(tmp_path, monkeypatch, capsys):
    import visnav.pipelines.buttons_cnn_train as cnn_train
    from test_button_learned import _yolo_folder
    from visnav.cli import main

    def untrained(*_a, **_k):
        hold = {"precision": 1.0, "recall": 0.0, "f1": 0.0, "epoch": 1, "score_threshold": 0.3,
                "nms_iou": 0.5, "training_seconds": 1.0, "threshold_from_data": False}
        return None, {"hold": hold, "n_training_photos": 8, "n_hold_photos": 2}

    monkeypatch.setattr(cnn_train, "train_cnn_model", untrained)
    split = _yolo_folder(tmp_path)
    args = ["train-buttons", "--method", "cnn", "--dir", str(split), "--out", str(tmp_path / "r")]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 0
    err = capsys.readouterr().err
    assert "warning: on the 2 held-out photos no button was found" in err and "0.3 is the grid's first" in err


def test_cli_train_cnn_widths_reach_the_network_and_bad_ones_are_one_line(tmp_path, monkeypatch, capsys):
    import visnav.pipelines.buttons_cnn_train as cnn_train
    from test_button_learned import _yolo_folder
    from visnav.cli import main

    seen = {}

    def record(_folder, _out, *, config, **_k):
        seen["widths"] = config.widths
        hold = {"precision": 1.0, "recall": 1.0, "f1": 1.0, "epoch": 1, "score_threshold": 0.3,
                "nms_iou": 0.5, "training_seconds": 1.0, "threshold_from_data": True}
        return None, {"hold": hold, "n_training_photos": 8, "n_hold_photos": 2}

    monkeypatch.setattr(cnn_train, "train_cnn_model", record)
    split = _yolo_folder(tmp_path)
    base = ["train-buttons", "--method", "cnn", "--dir", str(split)]
    with pytest.raises(SystemExit) as exc:
        main([*base, "--widths", "8,16,24,32,40", "--out", str(tmp_path / "r")])
    assert exc.value.code == 0 and seen["widths"] == (8, 16, 24, 32, 40)
    for bad in ("8,16,24,32", "8,16,x,32,40", "8,16,0,32,40"):
        with pytest.raises(SystemExit) as exc:
            main([*base, "--widths", bad, "--out", str(tmp_path / "bad")])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and "--widths" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main(["train-buttons", "--method", "learned", "--dir", str(split), "--widths", "8,16,24,32,40"])
    assert exc.value.code == 2 and "--method cnn only" in capsys.readouterr().err
