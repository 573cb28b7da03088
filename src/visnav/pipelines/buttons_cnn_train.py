"""Train the convolutional button detector (``visnav train-buttons --method cnn``; needs ``visnav[train]``).

1. Every photo of the training folder (any layout :func:`visnav.datasets.yolo_buttons.load_button_photos`
   takes) is stretched to the work size (416 x 416, the Sun Moon export's own preprocessing) and held in
   memory with its button boxes.
2. A random ``hold_fraction`` of the photos (drawn with the seeded generator) is held out; the network
   (:class:`visnav.vision.button_cnn_torch.ButtonNet`) is fitted on the rest with AdamW, a linear warm-up
   and a cosine learning-rate decay, on augmented crops (:mod:`visnav.vision.button_cnn_data`).
3. Every ``eval_every`` epochs (and after the last) the network detects the held-out photos at full work
   size; for every NMS IoU of ``nms_grid`` and score threshold of ``threshold_grid`` the pooled precision,
   recall and F1 (IoU >= 0.5, greedy one-to-one matching) are computed. The epoch, threshold and NMS IoU
   of best F1 are kept (**model selection on the hold part only**), exported to ONNX with its settings,
   figures and the data's attribution in the metadata, and checked: ``cv2.dnn`` must reproduce the
   PyTorch output on a held-out photo.

The shipped ``visnav/data/button_cnn.onnx`` is the output of
``visnav train-buttons --method cnn --epochs 8 --dir $VISNAV_DATA/elevator_buttons_sunmoon/train --seed 0
--out RUN1`` followed by the same command with ``--init RUN1/button_cnn.pt --out RUN2`` (8 + 8 epochs:
what the 2-core shared development machine could train in the time; the default is 32).
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from visnav.datasets.yolo_buttons import button_classes_note, load_button_photos, training_data_attribution
from visnav.errors import ConfigError
from visnav.eval.detection import match_detections, precision_recall
from visnav.io import save_json
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.vision.button_cnn import (
    CnnButtonDetector,
    CnnSettings,
    decode_outputs,
    merge_flipped,
)
from visnav.vision.button_cnn_data import AugmentConfig, make_batch
from visnav.vision.button_learned import LearnedButtonDetector

__all__ = ["CnnTrainingConfig", "load_work_photos", "select_settings", "train_cnn_model"]

INSTALL_HINT = "the CNN button detector's training needs PyTorch and onnx: pip install 'visnav[train]'"


@dataclass(frozen=True, kw_only=True)
class CnnTrainingConfig:
    """Settings of :func:`train_cnn_model` (chosen a priori or on the hold part of the training split).

    Parameters
    ----------
    epochs : int, default=32; batch : int, default=16; lr : float, default=2e-3 (AdamW peak);
    weight_decay : float, default=1e-4; warmup_steps : int, default=200;
    hold_fraction : float, default=0.2; eval_every : int, default=4;
    widths : tuple of int, default=(16, 32, 48, 64, 80), channels of the five stages;
    crop_px : int, default=256, side of a training crop; work_px : int, default=416;
    bf16 : bool, default=True, training forward passes in bfloat16 autocast, channels-last (2x faster
    on this CPU; the master weights, the hold-part selection and the export stay float32);
    threads : int, default=2, PyTorch threads (the development machine has 2 cores);
    threshold_grid, nms_grid : tuple of float, the settings searched on the hold part.
    """

    epochs: int = 32
    batch: int = 16
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 200
    hold_fraction: float = 0.2
    eval_every: int = 4
    widths: tuple[int, ...] = (16, 32, 48, 64, 80)
    crop_px: int = 256
    bf16: bool = True
    work_px: int = 416
    threads: int = 2
    threshold_grid: tuple[float, ...] = tuple(np.round(np.arange(0.15, 0.71, 0.05), 2))
    nms_grid: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch < 1 or self.eval_every < 1 or self.threads < 1:
            raise ConfigError("epochs, batch, eval_every and threads must be >= 1")
        if not 0.05 <= self.hold_fraction <= 0.5:
            raise ConfigError(f"hold_fraction ({self.hold_fraction!r}) must be in [0.05, 0.5]")
        if len(self.widths) != 5:
            raise ConfigError(f"widths ({self.widths!r}) must name 5 stage widths")


def load_work_photos(
    folder: str | Path, work_px: int = 416
) -> tuple[np.ndarray, list[np.ndarray], list[str]]:
    """Photos of ``folder`` stretched to ``work_px`` squared (N, H, W, 3) uint8, boxes [work px], names."""
    items = load_button_photos(folder)
    images = np.empty((len(items), work_px, work_px, 3), np.uint8)
    boxes = []
    for k, item in enumerate(items):
        work, s = LearnedButtonDetector.work_image(item.load(), work_px)
        images[k] = work
        boxes.append(item.boxes_xyxy * np.array([s[0], s[1], s[0], s[1]]))
    return images, boxes, [a.image_path.name for a in items]


def select_settings(
    maps: np.ndarray,
    truths: list[np.ndarray],
    threshold_grid: tuple[float, ...],
    nms_grid: tuple[float, ...],
    stride: int = 4,
    mirror_maps: np.ndarray | None = None,
) -> dict[str, Any]:
    """The (score threshold, NMS IoU, flip_tta) of best pooled F1 on held-out network outputs (N, 5, h, w);
    ``mirror_maps``: the outputs of the mirrored photos (then flip_tta is searched too)."""
    best: dict[str, Any] = {"f1": -1.0}
    options = [(False, maps)]
    if mirror_maps is not None:
        options.append(
            (True, np.stack([merge_flipped(a, b) for a, b in zip(maps, mirror_maps, strict=True)]))
        )
    for tta, outs in options:
        found = _select_one(outs, truths, threshold_grid, nms_grid, stride)
        if found["f1"] > best["f1"]:
            best = {**found, "flip_tta": tta}
    return best


def _select_one(
    maps: np.ndarray,
    truths: list[np.ndarray],
    threshold_grid: tuple[float, ...],
    nms_grid: tuple[float, ...],
    stride: int,
) -> dict[str, Any]:
    best: dict[str, Any] = {"f1": -1.0}
    lo = min(threshold_grid)
    for nms in nms_grid:
        decoded = [decode_outputs(m, stride=stride, score_threshold=lo, nms_iou=nms) for m in maps]
        for thr in threshold_grid:
            matches = []
            for (b, s), t in zip(decoded, truths, strict=True):
                keep = s >= thr
                matches.append(match_detections(b[keep], t, s[keep]))
            c = precision_recall(matches)
            if c.f1 > best["f1"]:
                best = {
                    "f1": c.f1,
                    "precision": c.precision,
                    "recall": c.recall,
                    "score_threshold": float(thr),
                    "nms_iou": float(nms),
                    "true_positives": c.true_positives,
                    "false_positives": c.false_positives,
                    "false_negatives": c.false_negatives,
                }
    return best


def _import_torch() -> Any:
    try:
        import onnx  # noqa: F401
        import torch
    except ImportError:
        raise ConfigError(INSTALL_HINT) from None
    return torch


def _lr_factor(step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    return 0.5 * (1.0 + np.cos(np.pi * (step - warmup) / max(total - warmup, 1)))


def _fit(
    images: np.ndarray,
    boxes: list[np.ndarray],
    fit_idx: np.ndarray,
    hold_idx: np.ndarray,
    rng: np.random.Generator,
    cfg: CnnTrainingConfig,
    on_progress: Any,
    init_state: Path | None = None,
) -> tuple[Any, dict[str, Any], list[dict[str, Any]]]:
    torch = _import_torch()
    from visnav.vision.button_cnn_torch import ButtonNet, predict_maps, ttf_loss

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(int(rng.integers(2**31)))
    net = ButtonNet(cfg.widths)
    if init_state is not None:
        try:
            net.load_state_dict(torch.load(init_state, weights_only=True))
        except RuntimeError as err:  # another network's weights (e.g. other stage widths)
            first = str(err).strip().splitlines()
            raise ConfigError(
                f"{init_state}: not weights of a network with stage widths {cfg.widths} "
                f"({first[1].strip() if len(first) > 1 else first[0]})"
            ) from None
    if cfg.bf16:
        net = net.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    per_epoch = max(len(fit_idx) // cfg.batch, 1)
    total = per_epoch * cfg.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _lr_factor(s, total, cfg.warmup_steps))
    aug = AugmentConfig(out_px=cfg.crop_px)
    hold_truth = [boxes[k] for k in hold_idx]
    history: list[dict[str, Any]] = []
    best: dict[str, Any] = {"f1": -1.0}
    best_state = None
    t0 = time.perf_counter()
    for epoch in range(1, cfg.epochs + 1):
        net.train()
        order = rng.permutation(fit_idx)
        sums = {"focal": 0.0, "giou": 0.0}
        for b in range(per_epoch):
            batch = make_batch(images, boxes, order[b * cfg.batch : (b + 1) * cfg.batch], rng, config=aug)
            x = torch.from_numpy(batch.images)
            if cfg.bf16:
                x = x.contiguous(memory_format=torch.channels_last)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
                out = net(x)
            loss, parts = ttf_loss(
                out.float(),
                torch.from_numpy(batch.heat),
                torch.from_numpy(batch.boxes),
                torch.from_numpy(batch.weight),
            )
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            for k in sums:
                sums[k] += parts[k] / per_epoch
        row: dict[str, Any] = {
            "epoch": epoch,
            **{k: round(v, 4) for k, v in sums.items()},
            "seconds": round(time.perf_counter() - t0, 1),
        }
        if epoch % cfg.eval_every == 0 or epoch == cfg.epochs:
            hold_images = images[hold_idx]
            sel = select_settings(
                predict_maps(net, hold_images),
                hold_truth,
                cfg.threshold_grid,
                cfg.nms_grid,
                mirror_maps=predict_maps(net, np.ascontiguousarray(hold_images[:, :, ::-1])),
            )
            keys = ("precision", "recall", "f1", "score_threshold", "nms_iou", "flip_tta")
            row["hold"] = {k: sel[k] for k in keys}
            if sel["f1"] > best["f1"]:
                best, best_state = {**sel, "epoch": epoch}, copy.deepcopy(net.state_dict())
        history.append(row)
        if on_progress is not None:
            on_progress(row)
    net.load_state_dict(best_state)
    best["training_seconds"] = round(time.perf_counter() - t0, 1)
    return net, best, history


def train_cnn_model(
    train_folder: str | Path,
    out_folder: str | Path | None = None,
    *,
    seed: int = 0,
    config: CnnTrainingConfig | None = None,
    init_state: str | Path | None = None,
    on_stage: StageCallback = ignore_stage,
    on_progress: Any = None,
) -> tuple[Path | None, dict[str, Any]]:
    """Train, select on the hold part and export (module docstring); returns the ONNX path and the figures.

    ``init_state``: the ``button_cnn.pt`` of an earlier run (same widths and seed) to start from; the
    hold part is drawn from ``seed`` as always, so it stays the same photos.
    """
    cfg = config or CnnTrainingConfig()
    _import_torch()
    on_stage("loading photos")
    images, boxes, names = load_work_photos(train_folder, cfg.work_px)
    if len(names) < 10:
        raise ConfigError(f"{train_folder}: {len(names)} annotated photos; training needs at least 10")
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(names))
    n_hold = max(int(round(cfg.hold_fraction * len(names))), 1)
    hold_idx, fit_idx = np.sort(perm[:n_hold]), np.sort(perm[n_hold:])
    on_stage("training the network")
    init = Path(init_state) if init_state is not None else None
    net, best, history = _fit(images, boxes, fit_idx, hold_idx, rng, cfg, on_progress, init)
    settings = CnnSettings(
        work_px=cfg.work_px,
        score_threshold=best["score_threshold"],
        nms_iou=best["nms_iou"],
        flip_tta=best["flip_tta"],
    )
    n_params = int(sum(p.numel() for p in net.parameters()))
    meta = {
        "settings": asdict(settings),
        "attribution": training_data_attribution(train_folder),
        "training_folder": Path(train_folder).name,
        "training_parent": Path(train_folder).resolve().parent.name,
        "n_training_photos": len(fit_idx),
        "n_hold_photos": len(hold_idx),
        "hold_photos": [names[k] for k in hold_idx],
        "seed": seed,
        "init_state": None if init is None else init.name,
        "config": {k: v for k, v in asdict(cfg).items() if k not in ("threshold_grid", "nms_grid")},
        "n_parameters": n_params,
        # no held-out button found at any setting: the grid's first is kept, not chosen by data
        "hold": {k: best[k] for k in best if k != "f1"}
        | {"f1": best["f1"], "threshold_from_data": bool(best["f1"] > 0)},
        "history": history,
        "classes": button_classes_note(train_folder),
    }
    metrics: dict[str, Any] = {k: v for k, v in meta.items() if k != "hold_photos"}
    path = None
    if out_folder is not None:
        on_stage("exporting to ONNX")
        from visnav.vision.button_cnn_torch import export_onnx, predict_maps, save_state

        folder = Path(out_folder)
        folder.mkdir(parents=True, exist_ok=True)
        path = export_onnx(net, folder / "button_cnn.onnx", cfg.work_px, meta)
        save_state(net, folder / "button_cnn.pt")
        det = CnnButtonDetector(model_path=path)
        probe = images[hold_idx[0]]
        diff = float(np.max(np.abs(det._pass(probe) - predict_maps(net, probe[None])[0])))
        metrics["onnx_max_abs_diff"] = diff
        metrics["onnx_bytes"] = path.stat().st_size
        if not diff < 1e-2:
            raise ConfigError(f"cv2.dnn output differs from PyTorch's by {diff:.3g} on {names[hold_idx[0]]}")
        save_json(folder / "metrics.json", metrics)
    return path, metrics
