"""Panel layout reasoning for button detection (step 5 of :class:`visnav.vision.buttons.ButtonDetector`).

The buttons of one panel share a style (paper: the robot matches "the given button models", and a panel
repeats one model): near-equal sizes, and either all of them with a label plate beside the push button
(the ADA layout, one "unit" per button) or none. Given the detections that survived suppression:

1. **Size agreement.** With at least four detections, one whose linear size ``sqrt(w h)`` lies outside
   ``[0.55, 1.8]`` times the median is an odd-sized one (a display segment, a screw, a sign) and is
   dropped.
2. **Panel style.** When at least three detections, and at least a third of them, are label units, the panel
   is labelled. The units give the style by their medians: the label's extent left of the push button
   (``rho`` diameters), the unit's height (``kappa`` diameters) and the edge density of the label area. A
   lone circle of the units' button size with label evidence on its left (at least half the units'
   median edge density) becomes a unit of that style (a plate the binarisations missed); one without is
   not a button of this panel (a key switch, a lamp) and is dropped, and so is a lone rectangle of
   neither the unit's nor the button's size (a plate whose button was missed), or of the unit's size
   but without a circle of the button's size in its right half (a sign).

Boxes are ``(x0, y0, x1, y1)`` in pixels of the searched work image; kinds are the detector's integers.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["KIND_RECT", "KIND_CIRCLE", "KIND_UNIT", "panel_layout"]

KIND_RECT, KIND_CIRCLE, KIND_UNIT = 0, 1, 2
_SIZE_RANGE = (0.55, 1.8)
_STYLE_TOL = 0.3  # log-scale tolerance of "the same size" in the style rule


def _size_agreement(boxes: FloatArray) -> NDArray[np.bool_]:
    if boxes.shape[0] < 4:
        return np.ones(boxes.shape[0], dtype=bool)
    s = np.sqrt((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))
    med = float(np.median(s))
    return (s >= _SIZE_RANGE[0] * med) & (s <= _SIZE_RANGE[1] * med)


def _edge_density(edges: NDArray[np.bool_], x0: float, x1: float, y0: float, y1: float) -> float:
    h, w = edges.shape
    xa, xb = int(np.clip(np.floor(x0), 0, w)), int(np.clip(np.ceil(x1), 0, w))
    ya, yb = int(np.clip(np.floor(y0), 0, h)), int(np.clip(np.ceil(y1), 0, h))
    if xb - xa < 2 or yb - ya < 2:
        return 0.0
    return float(edges[ya:yb, xa:xb].mean())


def _label_area(core: FloatArray, left_x: float) -> tuple[float, float, float, float]:
    """The label area left of a push button: from ``left_x`` to the button, its middle 60% rows."""
    d = core[3] - core[1]
    return left_x, core[0] - 0.1 * d, core[1] + 0.2 * d, core[3] - 0.2 * d


def panel_layout(
    work: NDArray[np.uint8],
    boxes: FloatArray,
    scores: FloatArray,
    kinds: NDArray[np.int64],
    cores: FloatArray,
    circles: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
    """Apply the size-agreement and panel-style rules (module docstring); returns boxes, scores, kinds,
    best first. ``circles`` (M, 4) are all circle candidates of the search (before suppression): a plate
    contour kept as a unit must hold one in its right half."""
    ok = _size_agreement(boxes)
    boxes, scores, kinds, cores = boxes[ok], scores[ok], kinds[ok], cores[ok]
    units = kinds == KIND_UNIT
    n_units = int(units.sum())
    if n_units < 3 or 3 * n_units < boxes.shape[0]:
        return boxes, scores, kinds
    edges = cv2.Canny(cv2.GaussianBlur(work, (3, 3), 0), 50, 150) > 0
    ub, uc = boxes[units], cores[units]
    d = uc[:, 3] - uc[:, 1]
    rho = float(np.median((uc[:, 0] - ub[:, 0]) / d))
    kappa = float(np.median((ub[:, 3] - ub[:, 1]) / d))
    d_med, h_med = float(np.median(d)), float(np.median(ub[:, 3] - ub[:, 1]))
    aspect = float(np.median((ub[:, 2] - ub[:, 0]) / (ub[:, 3] - ub[:, 1])))
    ref = float(np.median([_edge_density(edges, *_label_area(c, b[0])) for b, c in zip(ub, uc, strict=True)]))
    out_b, out_s, out_k = [], [], []
    for b, s, k, c in zip(boxes, scores, kinds, cores, strict=True):
        bw, bh = b[2] - b[0], b[3] - b[1]
        if k == KIND_UNIT:
            out_b.append(b)
        elif k == KIND_CIRCLE and abs(np.log(bh / d_med)) < _STYLE_TOL:
            left = c[0] - rho * bh
            if _edge_density(edges, *_label_area(c, left)) < 0.5 * ref:
                continue  # no label beside it: not a button of this labelled panel
            cy = 0.5 * (c[1] + c[3])
            out_b.append(np.array([left, cy - 0.5 * kappa * bh, c[2], cy + 0.5 * kappa * bh]))
            k = KIND_UNIT
        elif (
            abs(np.log(bh / h_med)) < _STYLE_TOL
            and abs(np.log(bw / bh / aspect)) < _STYLE_TOL
            and _holds_button(b, circles, d_med)
        ):
            out_b.append(b)  # a plate contour around the whole unit
        else:
            continue
        out_s.append(s)
        out_k.append(k)
    if not out_b:
        return np.empty((0, 4)), np.empty(0), np.empty(0, dtype=np.int64)
    nb, ns, nk = np.asarray(out_b, dtype=float), np.asarray(out_s, dtype=float), np.asarray(out_k)
    keep = _suppress(nb, ns)
    return nb[keep], ns[keep], nk[keep]


def _holds_button(box: FloatArray, circles: FloatArray | None, d_med: float) -> bool:
    """Whether a circle of the units' button size (within the style tolerance) lies in the box's right
    half; a sign or a plate without its button holds none."""
    if circles is None or circles.shape[0] == 0:
        return False
    d = circles[:, 3] - circles[:, 1]
    cx, cy = 0.5 * (circles[:, 0] + circles[:, 2]), 0.5 * (circles[:, 1] + circles[:, 3])
    inside = (cx > 0.5 * (box[0] + box[2])) & (cx < box[2]) & (cy > box[1]) & (cy < box[3])
    return bool(np.any(inside & (np.abs(np.log(d / d_med)) < _STYLE_TOL)))


def _suppress(boxes: FloatArray, scores: FloatArray, overlap: float = 0.5) -> NDArray[np.int64]:
    """Greedy suppression of completed units that overlap a better one (intersection / smaller area)."""
    b = boxes
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    iw = np.clip(np.minimum(b[:, None, 2], b[None, :, 2]) - np.maximum(b[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(b[:, None, 3], b[None, :, 3]) - np.maximum(b[:, None, 1], b[None, :, 1]), 0, None)
    frac = iw * ih / (np.minimum(area[:, None], area[None, :]) + 1e-12)
    order = np.argsort(-scores, kind="stable")
    alive = np.ones(boxes.shape[0], dtype=bool)
    keep: list[int] = []
    for i in order:
        if alive[i]:
            keep.append(int(i))
            alive &= frac[i] <= overlap
    return np.asarray(keep, dtype=np.int64)
