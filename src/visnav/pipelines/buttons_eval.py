"""Score button detection on a folder of annotated panel photos (``visnav eval buttons``).

The folder may be a Pascal-VOC folder (as ``elevator_buttons``) or a YOLO split folder (``DIR/images``,
``DIR/labels``, ``data.yaml`` in DIR or its parent; the class mapping to "button" is
:data:`visnav.datasets.yolo_buttons.NON_BUTTON_CLASSES`). Each photo is searched as a whole (the
whole photo is the "indicated area"); a detection counts when it
overlaps an annotated ``button`` box with IoU >= 0.5 (greedy one-to-one matching in decreasing score,
:mod:`visnav.eval.detection`). Writes ``metrics.json`` (``precision``, ``recall``, ``n_images``, counts,
per-image rows with each photo's precision and recall, seconds per photo; the 95% intervals of precision
and recall, Wilson and bootstrap over photos, and the per-photo 10th percentiles), a few annotated photos
and ``report.html`` into the run folder.

Modes (``mode``; the default ``"cnn"`` has the higher F1 on the tune photos, held-out ``train/``
photos: 0.800 against 0.795 for ``"learned"``, docs/evaluation.md):

- ``"cnn"``: :class:`~visnav.vision.button_cnn.CnnButtonDetector`, the convolutional detector run by
  ``cv2.dnn`` on the shipped ONNX network (trained on ``elevator_buttons_sunmoon/train``; Sun Moon
  University, Elevator Button Recognition, Roboflow Universe, CC BY 4.0) or the ONNX file ``model_path``;
- ``"learned"``: :class:`~visnav.vision.button_learned.LearnedButtonDetector` with the shipped
  weights (trained on ``elevator_buttons_sunmoon/train`` and rendered panels; Sun Moon University,
  Elevator Button Recognition, Roboflow Universe, CC BY 4.0) or the model file ``model_path``;
- ``"rules"``: :class:`~visnav.vision.buttons.ButtonDetector` with the panel-layout reasoning;
  nothing is learned;
- ``"plain"``: the same detector without the layout reasoning (``panel_layout=False``), the shape search
  the simulated robot uses;
- ``"verifier"``: the two-stage detector :class:`~visnav.vision.button_verifier.ButtonVerifier`, fitted
  on the annotated photos of ``train_folder``; when that is the scored folder itself (or not given),
  leave-one-photo-out: each photo is scored by a verifier fitted on all the others;
- ``"synthetic"``: the same two-stage detector fitted on ``n_synthetic`` panels rendered by
  :func:`visnav.sim.button_patches.render_panel` (seeded by ``seed``; no real photo is used, so every
  scored photo is out of sample for the verifier).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from visnav.datasets.elevator_buttons import AnnotatedImage
from visnav.datasets.yolo_buttons import load_button_photos
from visnav.errors import ConfigError
from visnav.eval.detection import MatchResult, match_detections, per_image_summary, precision_recall
from visnav.eval.report import Report
from visnav.io import atomic_write_bytes, save_json
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.vision.buttons import ButtonDetections, ButtonDetector

__all__ = ["evaluate_buttons", "draw_detections", "MODES", "make_detectors"]

MODES = ("cnn", "learned", "rules", "plain", "verifier", "synthetic")
#: Modes whose detector carries a model file with provenance metadata.
MODEL_MODES = ("cnn", "learned")


def draw_detections(
    image: np.ndarray,
    truth_xyxy: np.ndarray,
    detections: ButtonDetections,
    match: MatchResult,
    *,
    max_side_px: int = 700,
    caption: str = "",
) -> np.ndarray:
    """The photo with annotations (green), true positives (blue) and false positives (red), downscaled,
    with ``caption`` (e.g. the training data's attribution) in a band below."""
    vis = image.copy()
    t = max(1, int(round(max(image.shape[:2]) / 400)))
    s = min(1.0, max_side_px / max(vis.shape[:2]))
    for b in truth_xyxy.astype(int):
        cv2.rectangle(vis, (b[0], b[1]), (b[2], b[3]), (0, 200, 0), t)
    for b, m in zip(detections.boxes_xyxy.astype(int), match.detection_match, strict=True):
        cv2.rectangle(vis, (b[0], b[1]), (b[2], b[3]), (255, 80, 0) if m >= 0 else (0, 0, 255), t)
    vis = cv2.resize(vis, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else vis
    if caption:
        vis = np.vstack([vis, _caption_band(caption, vis.shape[1])])
    return vis


def _caption_band(caption: str, width: int) -> np.ndarray:
    """White band with ``caption`` in black, wrapped at word boundaries to ``width`` pixels."""
    font, scale = cv2.FONT_HERSHEY_PLAIN, 0.8
    lines: list[str] = []
    for word in caption.split():
        trial = f"{lines[-1]} {word}" if lines else word
        if lines and cv2.getTextSize(trial, font, scale, 1)[0][0] <= width - 6:
            lines[-1] = trial
        else:
            lines.append(word)
    band = np.full((14 * len(lines) + 4, width, 3), 255, np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(band, line, (3, 13 + 14 * k), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return band


def _score_one(
    detector: Any, item: AnnotatedImage, iou: float
) -> tuple[np.ndarray, ButtonDetections, MatchResult, float]:
    image = item.load()
    t0 = time.perf_counter()
    det = detector.detect(image)
    dt = time.perf_counter() - t0
    return image, det, match_detections(det.boxes_xyxy, item.boxes_xyxy, det.scores, iou_threshold=iou), dt


def make_detectors(
    items: list[AnnotatedImage],
    mode: str = "rules",
    *,
    train_folder: str | Path | None = None,
    same_folder: bool = True,
    detector: ButtonDetector | None = None,
    seed: int = 0,
    n_synthetic: int = 100,
    model_path: str | Path | None = None,
) -> tuple[list[Any], str]:
    """One detector per photo of ``items`` for ``mode`` (module docstring) and a line describing it."""
    if mode not in MODES:
        raise ConfigError(f"mode ({mode!r}) must be one of {MODES}")
    if mode == "cnn":
        from visnav.vision.button_cnn import CnnButtonDetector

        cnn = CnnButtonDetector(model_path=model_path)
        where = str(model_path) if model_path is not None else "the shipped network"
        return [cnn] * len(items), f"convolutional detector, cv2.dnn ({where})"
    if mode == "learned":
        from visnav.vision.button_learned import ButtonModel, LearnedButtonDetector

        model = ButtonModel.load(model_path) if model_path is not None else None
        det = LearnedButtonDetector(model=model)
        where = str(model_path) if model_path is not None else "the shipped weights"
        return [det] * len(items), f"learned detector ({where})"
    if mode == "rules":
        return [detector or ButtonDetector()] * len(items), "rule-based, panel layout"
    if mode == "plain":
        return [detector or ButtonDetector(panel_layout=False)] * len(items), "rule-based, no panel layout"
    from visnav.vision.button_verifier import ButtonVerifier

    base = detector or ButtonDetector()
    if mode == "synthetic":
        from visnav.sim.button_patches import render_panels

        panels = render_panels(n_synthetic, np.random.default_rng(seed))
        v = ButtonVerifier(detector=base).fit([p[0] for p in panels], [p[1] for p in panels])
        return [v] * len(items), f"verifier fitted on {n_synthetic} synthetic panels (seed {seed})"
    if train_folder is not None and not same_folder:
        train = load_button_photos(train_folder)
        v = ButtonVerifier(detector=base).fit([a.load() for a in train], [a.boxes_xyxy for a in train])
        return [v] * len(items), f"verifier fitted on {len(train)} photos of {train_folder}"
    if len(items) < 2:
        raise ConfigError("leave-one-photo-out needs at least 2 annotated photos (or another --train-dir)")
    images, truths = [a.load() for a in items], [a.boxes_xyxy for a in items]
    out = []
    for k in range(len(items)):
        rest = [i for i in range(len(items)) if i != k]
        out.append(ButtonVerifier(detector=base).fit([images[i] for i in rest], [truths[i] for i in rest]))
    return out, f"verifier, leave-one-photo-out over {len(items)} photos"


def evaluate_buttons(
    folder: str | Path,
    out_folder: str | Path | None = None,
    *,
    detector: ButtonDetector | None = None,
    mode: str = "cnn",
    train_folder: str | Path | None = None,
    seed: int = 0,
    iou_threshold: float = 0.5,
    n_report_images: int = 4,
    model_path: str | Path | None = None,
    on_stage: StageCallback = ignore_stage,
) -> dict[str, Any]:
    """Detect buttons in every annotated photo under ``folder``; returns (and, with ``out_folder``, writes)
    the metrics."""
    if mode not in MODES:
        raise ConfigError(f"mode ({mode!r}) must be one of {MODES}")
    on_stage("loading annotations")
    items = load_button_photos(folder)
    same = train_folder is None or Path(train_folder).resolve() == Path(folder).resolve()
    if mode in ("verifier", "synthetic"):
        on_stage("fitting the verifier")
    detectors, how = make_detectors(
        items,
        mode,
        train_folder=train_folder,
        same_folder=same,
        detector=detector,
        seed=seed,
        model_path=model_path,
    )
    caption = _caption(detectors[0]) if mode in MODEL_MODES else ""
    on_stage("detecting buttons")
    rows: list[dict[str, Any]] = []
    matches: list[MatchResult] = []
    times: list[float] = []
    shown: list[tuple[str, np.ndarray]] = []
    for item, det in zip(items, detectors, strict=True):
        image, found, m, dt = _score_one(det, item, iou_threshold)
        matches.append(m)
        times.append(dt)
        rows.append(
            {
                "image": item.image_path.name,
                "n_buttons": int(item.boxes_xyxy.shape[0]),
                "n_detections": len(found),
                "true_positives": m.true_positives,
                "false_positives": m.false_positives,
                "false_negatives": m.false_negatives,
                "precision": m.true_positives / len(found) if len(found) else 1.0,
                "recall": m.true_positives / m.n_truth if m.n_truth else 1.0,
                "seconds": round(dt, 4),
            }
        )
        if out_folder is not None and len(shown) < n_report_images:
            vis = draw_detections(image, item.boxes_xyxy, found, m, caption=caption)
            shown.append((item.image_path.stem, vis))
    counts = precision_recall(matches)
    summary = per_image_summary(matches, np.random.default_rng(seed))
    base = detector or ButtonDetector(panel_layout=mode != "plain")
    if mode in MODEL_MODES:
        settings = {"model": _model_metadata(detectors[0])}
    else:
        settings = {k: getattr(base, k) for k in base.__dataclass_fields__}
    metrics: dict[str, Any] = {
        "dataset": str(folder),
        "n_images": len(items),
        "n_annotated_buttons": int(sum(r["n_buttons"] for r in rows)),
        "iou_threshold": iou_threshold,
        "mode": mode,
        "method": how,
        "train_folder": None if train_folder is None else str(train_folder),
        "seed": seed,
        **counts.to_dict(),
        "precision_ci95": summary["precision_ci95_bootstrap"],
        "recall_ci95": summary["recall_ci95_bootstrap"],
        **summary,
        "seconds_per_image": float(np.mean(times)),
        "per_image": rows,
        "detector": settings,
    }
    if mode in MODEL_MODES:
        metrics["attribution"] = _model_metadata(detectors[0]).get("attribution", "")
    if out_folder is not None:
        on_stage("writing report")
        _write(Path(out_folder), metrics, shown)
    return metrics


def _model_metadata(detector: Any) -> dict[str, Any]:
    """The provenance metadata of a model-based detector (CNN: settings and figures, no history)."""
    if hasattr(detector, "metadata_"):
        meta = {k: v for k, v in detector.metadata_.items() if k not in ("history", "hold_photos")}
        return {**meta, "settings": dict(detector.settings_.__dict__)}
    return dict(detector._model.metadata)


def _caption(detector: Any) -> str:
    meta = _model_metadata(detector)
    return f"detector trained on {meta.get('attribution', 'unknown data')}"


def _write(folder: Path, metrics: dict[str, Any], shown: list[tuple[str, np.ndarray]]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    save_json(folder / "metrics.json", metrics)
    report = Report("visnav eval buttons: button detection on panel photos")
    report.add_section(
        "Button detection",
        (
            f"Method: {metrics['method']}. "
            + (f"Training data: {metrics['attribution']}. " if metrics.get("attribution") else "")
            + "A detection counts at IoU >= "
            f"{metrics['iou_threshold']} with an annotated button (greedy one-to-one matching)."
        ),
    )
    report.add_metrics(
        {
            k: metrics[k]
            for k in (
                "n_images",
                "n_annotated_buttons",
                "precision",
                "recall",
                "f1",
                "true_positives",
                "false_positives",
                "false_negatives",
                "precision_ci95",
                "recall_ci95",
                "per_image_precision_p10",
                "per_image_recall_p10",
                "seconds_per_image",
            )
        }
    )
    rows = [
        [
            r[k]
            for k in (
                "image",
                "n_buttons",
                "n_detections",
                "true_positives",
                "false_positives",
                "false_negatives",
                "precision",
                "recall",
                "seconds",
            )
        ]
        for r in metrics["per_image"]
    ]
    report.add_table(
        ["image", "buttons", "detections", "TP", "FP", "FN", "P", "R", "s"], rows, caption="Per photo"
    )
    for stem, img in shown:
        ok, buf = cv2.imencode(".png", img)
        if ok:
            atomic_write_bytes(folder / f"detections_{stem}.png", buf.tobytes())
            report.add_image(
                f"detections_{stem}.png",
                caption=f"{stem}: annotations green, true positives blue, false positives red",
            )
    report.write(folder / "report.html")
