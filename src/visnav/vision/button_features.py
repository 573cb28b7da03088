"""Candidate boxes and integral-channel features for the learned button detector.

Stage 1 of :class:`visnav.vision.button_learned.LearnedButtonDetector`, on a grey / BGR ``uint8`` work
image (the photo stretched to ``416 x 416``, the training photos' own preprocessing):

**Candidates** (:func:`propose_boxes`, for high recall): bounding boxes of

- MSER regions of both polarities (``cv2.MSER``; Matas et al. 2002, maximally stable extremal regions);
- contours of adaptive-mean binarisations of both polarities at block sizes 15 and 61 px, and of
  dilated Canny edges (``cv2.findContours``);

(``cv2.HoughCircles`` was measured too, on 80 training photos: it added 0.1% of recall for 40 ms, so it is
not a source); raw boxes with a side under ``min_raw_side_px`` or an aspect beyond ``max_aspect`` go,

and each is also scaled about its centre by the ``expansions`` factors (a face or a symbol found inside a
button gives the button's box), clipped to the image and de-duplicated on a grid of ``dedupe`` box
sizes in position and log size. No threshold is tuned on photos: the sizes follow the work image.

**Features** (:func:`box_features`, after Dollar et al. 2009, "Integral channel features"): channels
grey level ``L``, ``L^2``, gradient magnitude ``M``, ``n_orientations`` magnitude-weighted unsigned
orientation bins (a HOG-like histogram per cell, Dalal & Triggs 2005) and the ``u, v`` chroma of
CIE Luv, summed by integral images over a ``grid x grid`` cell layout of the box plus a ``margin`` on
every side (the button's rim and surround). Per box: grey cells standardised by the window's mean
and standard deviation, gradient cells divided by the window's mean magnitude, chroma cells minus the
window's mean, then the box's log width, log height and log aspect, the window's grey standard
deviation, mean magnitude and mean chroma. Everything is vectorised over boxes; no I/O.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["N_CHANNELS", "box_features", "feature_count", "integral_channels", "propose_boxes"]

_ADAPTIVE_BLOCKS = (15, 61)


def _mser(grey: NDArray[np.uint8], max_area: int) -> FloatArray:
    mser = cv2.MSER_create(delta=4, min_area=25, max_area=max_area, max_variation=0.5)
    out = []
    for img in (grey, 255 - grey):
        _, bb = mser.detectRegions(np.ascontiguousarray(img))
        out.append(np.asarray(bb, dtype=float).reshape(-1, 4))
    b = np.vstack(out)
    return np.column_stack([b[:, 0], b[:, 1], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]])


def _contour_boxes(binary: NDArray[np.uint8]) -> FloatArray:
    contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return np.empty((0, 4))
    b = np.asarray([cv2.boundingRect(c) for c in contours], dtype=float)
    return np.column_stack([b[:, 0], b[:, 1], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]])


def _contours(grey: NDArray[np.uint8]) -> FloatArray:
    out = []
    for block in _ADAPTIVE_BLOCKS:
        for mode in (cv2.THRESH_BINARY, cv2.THRESH_BINARY_INV):
            t = cv2.adaptiveThreshold(grey, 255, cv2.ADAPTIVE_THRESH_MEAN_C, mode, block, 5)
            out.append(_contour_boxes(np.asarray(t, np.uint8)))
    edges = cv2.Canny(cv2.GaussianBlur(grey, (3, 3), 0), 40, 120)
    out.append(_contour_boxes(np.asarray(cv2.dilate(edges, np.ones((2, 2), np.uint8)), np.uint8)))
    return np.vstack(out)


def propose_boxes(
    grey: NDArray[np.uint8],
    *,
    expansions: tuple[float, ...] = (1.0, 1.3, 1.7),
    min_side_px: float = 5.0,
    min_raw_side_px: float = 6.0,
    max_aspect: float = 4.0,
    max_side_frac: float = 0.6,
    dedupe: float = 0.12,
) -> FloatArray:
    """Candidate boxes (N, 4) ``(x0, y0, x1, y1)`` [px] of a grey ``uint8`` image (module docstring)."""
    h, w = grey.shape
    side = float(max(h, w))
    raw = np.vstack(
        [
            _mser(grey, int((max_side_frac * side) ** 2)),
            _contours(grey),
        ]
    )
    rw, rh = raw[:, 2] - raw[:, 0], raw[:, 3] - raw[:, 1]
    raw = raw[(np.minimum(rw, rh) >= min_raw_side_px) & (rw <= max_aspect * rh) & (rh <= max_aspect * rw)]
    centre = (raw[:, :2] + raw[:, 2:]) / 2
    half = (raw[:, 2:] - raw[:, :2]) / 2
    boxes = np.vstack([np.column_stack([centre - f * half, centre + f * half]) for f in expansions])
    boxes = np.clip(boxes, 0.0, np.array([w, h, w, h], dtype=float))
    bw, bh = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    ok = (bw >= min_side_px) & (bh >= min_side_px) & (np.maximum(bw, bh) <= max_side_frac * side)
    boxes, bw, bh = boxes[ok], bw[ok], bh[ok]
    if boxes.shape[0] == 0:
        return np.empty((0, 4))
    size = np.sqrt(bw * bh)[:, None]
    key = np.column_stack(
        [
            np.round((boxes[:, :2] + boxes[:, 2:]) / (2 * dedupe * size)),
            np.round(np.log(np.column_stack([bw, bh])) / 0.15),
        ]
    )
    _, first = np.unique(key, axis=0, return_index=True)
    return boxes[np.sort(first)]


#: Channels of :func:`integral_channels` for ``n_orientations = 6``: L, L^2, M, 6 bins, u, v.
N_CHANNELS = 11


def integral_channels(image: NDArray[np.uint8], *, n_orientations: int = 6) -> FloatArray:
    """Integral images (H+1, W+1, C) of the feature channels of a BGR (or grey) ``uint8`` image."""
    bgr = image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
    luv = cv2.cvtColor(bgr, cv2.COLOR_BGR2Luv).astype(np.float32) / 255.0
    blur = cv2.GaussianBlur(grey, (3, 3), 0)
    gx, gy = cv2.Sobel(blur, cv2.CV_32F, 1, 0), cv2.Sobel(blur, cv2.CV_32F, 0, 1)
    mag = np.sqrt(gx * gx + gy * gy)
    angle = np.mod(np.arctan2(gy, gx), np.pi)
    bins = np.minimum((angle * (n_orientations / np.pi)).astype(np.int64), n_orientations - 1)
    ori = np.zeros(grey.shape + (n_orientations,), np.float32)
    np.put_along_axis(ori, bins[..., None], mag[..., None], axis=2)
    ch = np.dstack([grey, grey * grey, mag, ori, luv[..., 1:]]).astype(np.float64)
    ii = np.zeros((ch.shape[0] + 1, ch.shape[1] + 1, ch.shape[2]))
    ii[1:, 1:] = ch.cumsum(axis=0).cumsum(axis=1)
    return ii


def feature_count(grid: int = 6, n_orientations: int = 6) -> int:
    """Length of one :func:`box_features` row."""
    return grid * grid * (1 + (n_orientations + 1) + 2) + 8


def box_features(
    ii: FloatArray, boxes: FloatArray, *, grid: int = 6, margin: float = 0.25, n_orientations: int = 6
) -> NDArray[np.float32]:
    """Feature rows (N, :func:`feature_count`) of boxes (N, 4) [px] from :func:`integral_channels`."""
    n = boxes.shape[0]
    if n == 0:
        return np.empty((0, feature_count(grid, n_orientations)), np.float32)
    hgt, wid = ii.shape[0] - 1, ii.shape[1] - 1
    side = float(max(hgt, wid))
    bw, bh = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    steps = np.arange(grid + 1) * ((1 + 2 * margin) / grid) - margin
    xs = np.clip(np.rint(boxes[:, :1] + bw[:, None] * steps), 0, wid).astype(np.int64)  # (N, G+1)
    ys = np.clip(np.rint(boxes[:, 1:2] + bh[:, None] * steps), 0, hgt).astype(np.int64)
    corner = ii[ys[:, :, None], xs[:, None, :]]  # (N, G+1, G+1, C)
    sums = corner[:, 1:, 1:] - corner[:, :-1, 1:] - corner[:, 1:, :-1] + corner[:, :-1, :-1]
    area = (np.diff(ys, axis=1)[:, :, None] * np.diff(xs, axis=1)[:, None, :]).astype(float)
    cells = sums / np.maximum(area, 1.0)[..., None]
    mean = sums.sum(axis=(1, 2)) / np.maximum(area.sum(axis=(1, 2)), 1.0)[:, None]  # (N, C)
    g_mean = mean[:, 0]
    g_std = np.sqrt(np.maximum(mean[:, 1] - g_mean**2, 1e-6))
    grey = (cells[..., 0] - g_mean[:, None, None]) / (g_std[:, None, None] + 0.02)
    k = 3 + n_orientations
    grad = cells[..., 2:k] / (mean[:, 2][:, None, None, None] + 0.02)
    chroma = cells[..., k:] - mean[:, None, None, k:]
    shape = np.column_stack(
        [np.log(bw / side), np.log(bh / side), np.log(bw / bh), g_std, mean[:, 2], mean[:, k:], g_mean]
    )
    return np.hstack(
        [grey.reshape(n, -1), grad.reshape(n, -1), chroma.reshape(n, -1), shape]
    ).astype(np.float32)
