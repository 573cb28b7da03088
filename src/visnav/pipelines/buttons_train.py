"""Train the learned button detector (``visnav train-buttons``): a YOLO training split plus rendered panels.

Reads every photo of the training folder (any layout :func:`visnav.datasets.yolo_buttons.load_button_photos`
takes; photos are read on access, not held in memory), renders ``n_rendered`` panels with
:func:`visnav.sim.button_patches.render_panel` (``variety=True``, push-button boxes, stretched to the
work size), fits :func:`visnav.vision.button_training.fit_button_model` and writes into the run folder
``button_detector.npz`` (the model, with the training data and its attribution in its metadata) and
``metrics.json`` (the held-out training figures). The shipped ``visnav/data/button_detector.npz`` is such
a file, trained on ``elevator_buttons_sunmoon/train`` (``--seed 0``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from visnav.datasets.elevator_buttons import AnnotatedImage
from visnav.datasets.yolo_buttons import button_classes_note, load_button_photos, training_data_attribution
from visnav.io import save_json
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.vision.button_learned import ButtonModel
from visnav.vision.button_training import TrainingConfig, fit_button_model

__all__ = ["LazyPhotos", "train_button_model"]


class LazyPhotos(Sequence):
    """Photos of annotated items and rendered panels, the real ones read from disk on access."""

    def __init__(self, items: list[AnnotatedImage], rendered: list[np.ndarray]) -> None:
        self.items, self.rendered = items, rendered

    def __len__(self) -> int:
        return len(self.items) + len(self.rendered)

    def __getitem__(self, k: int) -> np.ndarray:  # type: ignore[override]
        return self.items[k].load() if k < len(self.items) else self.rendered[k - len(self.items)]


def train_button_model(
    train_folder: str | Path,
    out_folder: str | Path | None = None,
    *,
    n_rendered: int = 200,
    seed: int = 0,
    config: TrainingConfig | None = None,
    on_stage: StageCallback = ignore_stage,
    on_progress: Any = None,
) -> tuple[ButtonModel, dict[str, Any]]:
    """Fit the detector on ``train_folder`` plus ``n_rendered`` panels; returns the model and its figures."""
    from visnav.sim.button_patches import render_panel

    cfg = config or TrainingConfig()
    on_stage("loading annotations")
    items = load_button_photos(train_folder)
    rng = np.random.default_rng(seed)
    on_stage("rendering panels")
    panels = [
        render_panel(rng, variety=True, box="button", stretch_px=cfg.work_px) for _ in range(n_rendered)
    ]
    photos = LazyPhotos(items, [p[0] for p in panels])
    truths = [a.boxes_xyxy for a in items] + [p[1] for p in panels]
    synthetic = [False] * len(items) + [True] * n_rendered
    on_stage("fitting")
    meta = {
        "training_folder": Path(train_folder).name,
        "training_parent": Path(train_folder).resolve().parent.name,
        "n_training_photos": len(items),
        "n_rendered_panels": n_rendered,
        "seed": seed,
        "classes": button_classes_note(train_folder),
        "attribution": training_data_attribution(train_folder),
    }
    model = fit_button_model(
        photos, truths, rng, config=cfg, synthetic=synthetic, metadata=meta, on_progress=on_progress
    )
    metrics = {"hold": model.metadata["hold"], **{k: v for k, v in model.metadata.items() if k != "hold"}}
    if out_folder is not None:
        on_stage("writing the model")
        folder = Path(out_folder)
        folder.mkdir(parents=True, exist_ok=True)
        model.save(folder / "button_detector.npz")
        save_json(folder / "metrics.json", metrics)
    return model, metrics
