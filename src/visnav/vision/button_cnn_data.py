"""Training batches of the convolutional button detector (numpy and OpenCV only; no PyTorch).

:func:`augment` draws one training crop of a work-size photo with its boxes: an independent scale per
axis (the photos were stretched to a square, so button aspects vary), a random crop of ``out_px``
squared (zero-padded with mid grey where it leaves the photo), a horizontal flip, then photometric
changes (contrast and brightness, a hue rotation, grey scale, blur, noise). A box keeps its place when at
least ``min_visible`` of it stays in the crop; a box cut further is dropped from the targets.
:func:`make_batch` stacks crops and their :func:`visnav.vision.button_cnn.encode_targets` targets.
Every draw comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.vision.button_cnn import encode_targets

FloatArray = NDArray[np.float64]

__all__ = ["AugmentConfig", "Batch", "augment", "make_batch", "photometric"]


@dataclass(frozen=True, kw_only=True)
class AugmentConfig:
    """Augmentation ranges (chosen a priori around the test photos' own preprocessing: 416 px, stretched).

    Parameters
    ----------
    out_px : int, default=320, side of a training crop.
    scale_range : (float, float), default=(0.75, 1.35), log-uniform scale per axis.
    flip : bool, default=True, horizontal flip with probability 0.5.
    min_visible : float, default=0.6, least fraction of a box inside the crop to keep it.
    photometric : bool, default=True.
    """

    out_px: int = 320
    scale_range: tuple[float, float] = (0.75, 1.35)
    flip: bool = True
    min_visible: float = 0.6
    photometric: bool = True

    def __post_init__(self) -> None:
        lo, hi = self.scale_range
        if self.out_px < 32 or self.out_px % 32:
            raise ConfigError(f"out_px ({self.out_px!r}) must be a multiple of 32, >= 32")
        if not 0 < lo <= hi:
            raise ConfigError(f"scale_range ({self.scale_range!r}) must be 0 < low <= high")
        if not 0.0 < self.min_visible <= 1.0:
            raise ConfigError(f"min_visible ({self.min_visible!r}) must be in (0, 1]")


def photometric(image: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """Contrast x [0.6, 1.4], brightness +-30, hue rotation (p 0.5), grey (p 0.1), blur (p 0.15), noise."""
    img = image.astype(np.float32) * rng.uniform(0.6, 1.4) + rng.uniform(-30.0, 30.0)
    out = np.clip(img, 0, 255).astype(np.uint8)
    if rng.random() < 0.5:
        hsv = cv2.cvtColor(out, cv2.COLOR_BGR2HSV)
        hsv[..., 0] = ((hsv[..., 0].astype(np.int32) + int(rng.integers(0, 180))) % 180).astype(np.uint8)
        out = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    if rng.random() < 0.1:
        out = cv2.cvtColor(cv2.cvtColor(out, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    if rng.random() < 0.15:
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(0.5, 1.3)))
    if rng.random() < 0.2:
        noise = rng.normal(0.0, rng.uniform(2.0, 6.0), out.shape).astype(np.float32)
        out = np.clip(out.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    return out


def augment(
    image: NDArray[np.uint8],
    boxes_xyxy: FloatArray,
    rng: np.random.Generator,
    config: AugmentConfig | None = None,
) -> tuple[NDArray[np.uint8], FloatArray]:
    """One training crop (out_px, out_px, 3) of a BGR photo and its boxes (M, 4) [crop px] (module doc)."""
    cfg = config or AugmentConfig()
    h, w = image.shape[:2]
    lo, hi = np.log(cfg.scale_range[0]), np.log(cfg.scale_range[1])
    sx, sy = np.exp(rng.uniform(lo, hi, 2))
    flip = cfg.flip and rng.random() < 0.5
    n = cfg.out_px
    # crop origin in the scaled photo, allowing up to a quarter crop of padding on each side
    ox = rng.uniform(-n / 4, max(w * sx - 3 * n / 4, -n / 4))
    oy = rng.uniform(-n / 4, max(h * sy - 3 * n / 4, -n / 4))
    # x' = sx x - ox, or n - (sx x - ox) when flipped
    ax, tx = (-sx, n + ox) if flip else (sx, -ox)
    m = np.array([[ax, 0.0, tx], [0.0, sy, -oy]])
    crop = cv2.warpAffine(image, m, (n, n), flags=cv2.INTER_LINEAR, borderValue=(114, 114, 114))
    b = np.asarray(boxes_xyxy, float).reshape(-1, 4)
    xs = b[:, [0, 2]] * ax + tx
    ys = b[:, [1, 3]] * sy - oy
    moved = np.column_stack([xs.min(axis=1), ys.min(axis=1), xs.max(axis=1), ys.max(axis=1)])
    clipped = np.clip(moved, 0.0, float(n))
    area = (moved[:, 2] - moved[:, 0]) * (moved[:, 3] - moved[:, 1])
    seen = (clipped[:, 2] - clipped[:, 0]) * (clipped[:, 3] - clipped[:, 1])
    keep = (
        (area > 0)
        & (seen >= cfg.min_visible * area)
        & (clipped[:, 2] - clipped[:, 0] >= 2)
        & (clipped[:, 3] - clipped[:, 1] >= 2)
    )
    if cfg.photometric:
        crop = photometric(crop, rng)
    return crop, clipped[keep]


@dataclass(frozen=True)
class Batch:
    """Network inputs and targets, ``(h, w) = (out_px / stride,) * 2``.

    Attributes
    ----------
    images : ndarray (N, 3, H, W) float32 in [0, 1], BGR (what ``cv2.dnn.blobFromImage(img, 1 / 255)`` gives).
    heat : ndarray (N, 1, h, w) float32; boxes : ndarray (N, 4, h, w) float32 [px];
    weight : ndarray (N, 1, h, w) float32; n_boxes : int, boxes in the batch.
    """

    images: NDArray[np.float32]
    heat: NDArray[np.float32]
    boxes: NDArray[np.float32]
    weight: NDArray[np.float32]
    n_boxes: int


def make_batch(
    images: Sequence[NDArray[np.uint8]],
    boxes: Sequence[FloatArray],
    indices: Sequence[int],
    rng: np.random.Generator,
    *,
    config: AugmentConfig | None = None,
    stride: int = 4,
) -> Batch:
    """Augmented crops of ``images[indices]`` with their TTFNet targets (module docstring)."""
    cfg = config or AugmentConfig()
    xs, heats, regs, weights, count = [], [], [], [], 0
    for k in indices:
        crop, b = augment(images[k], boxes[k], rng, cfg)
        t = encode_targets(b, (cfg.out_px, cfg.out_px), stride=stride)
        xs.append(crop.transpose(2, 0, 1))
        heats.append(t.heat[None])
        regs.append(t.boxes)
        weights.append(t.weight[None])
        count += t.n_boxes
    return Batch(
        (np.stack(xs).astype(np.float32) / 255.0),
        np.stack(heats),
        np.stack(regs),
        np.stack(weights),
        count,
    )
