"""Button detection in a camera image: circular and rectangular button-shaped patterns.

The elevator paper (Iwase, Miura, Shirai, "Teaching a mobile robot to take elevators", section
"Teaching the Button Position") has the user indicate a rough area; the robot then "searches the
indicated area on the wall for image patterns which match the given button models (e.g., circular or
rectangular)", and records the button's view as an image template once the user confirms (Fig. 9).

Algorithm (:meth:`ButtonDetector.detect`), on the indicated area rescaled to ``work_size_px``:

1. **Candidates.** Rectangles: contours of several binarisations (Otsu thresholds of both
   polarities, and closed Canny edges), kept when the contour fills its bounding box
   (``fill >= min_fill``), fills its minimum-area rotated rectangle (``rectangularity >=
   min_rectangularity``: an ellipse, i.e. a circular button in any view, fills exactly pi / 4 = 0.785
   of it, so a filled circle is no rectangle), and its polygon (``cv2.approxPolyDP``) has 4-8 corners.
   Circles: ``cv2.HoughCircles`` (``HOUGH_GRADIENT_ALT``). Sizes between ``min_size_frac`` and
   ``max_size_frac`` of the area's longer side.
2. **Label plates.** A circle with a dark, equally tall plate touching its left side becomes one
   button unit (the ADA layout: tactile label immediately left of the push button). With the panel
   layout on, every rectangle candidate of plate size just left of a circle also pairs with it
   (:meth:`ButtonDetector._paired_units`).
3. **Repetition.** Buttons on a panel come in rows and columns of equal size. A candidate's score is
   its shape quality times ``1 - exp(-n / 2)``, ``n`` the number of other distinct candidates of the
   same size (within ``size_tolerance`` in log scale) in its row or column. With the panel layout on,
   peers must be neighbours (within ``neighbour_sizes`` sizes) and are counted along chains of mutual
   peers (under perspective the size drifts along a row, so its two ends are no direct peers).
4. **Suppression.** Greedy non-maximum suppression; of two boxes that nest, the larger one of a similar
   score survives (bezel over face). Detections scoring below ``min_score`` are dropped.
5. **Panel layout** (:func:`visnav.vision.button_layout.panel_layout`, with the panel layout on):
   odd-sized detections are dropped; on a labelled panel a lone circle becomes a unit of the panel's
   style when a label is beside it and is dropped otherwise (key switches, lamps), and signs go.

The panel layout (steps 2-3 extensions and 5) needs the whole panel in view: it is on when
``panel_layout`` is true and ``repetition_weight > 0`` (``visnav eval buttons``); the simulated robot
searches a small pointed area with ``repetition_weight = 0`` and gets steps 1-4 only.

The two-stage variant (candidates of steps 1-2 scored by a learned verifier, then steps 4-5) is
:class:`visnav.vision.button_verifier.ButtonVerifier`.

Images are ``(row, col)`` arrays, grey or BGR ``uint8``; boxes are ``(x_min, y_min, x_max, y_max)``
pixels of the full image (``x`` = column). No I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_positive
from visnav.vision.button_layout import KIND_CIRCLE, KIND_RECT, KIND_UNIT, panel_layout

FloatArray = NDArray[np.float64]

__all__ = [
    "ButtonCandidates",
    "ButtonDetections",
    "ButtonDetector",
    "extract_template",
    "match_template",
    "nms_boxes",
]

_KIND_RECT, _KIND_CIRCLE, _KIND_UNIT = KIND_RECT, KIND_CIRCLE, KIND_UNIT
KIND_NAMES = ("rect", "circle", "unit")


@dataclass(frozen=True)
class ButtonDetections:
    """Detected buttons, best first.

    Attributes
    ----------
    boxes_xyxy : ndarray of shape (N, 4), pixels of the input image.
    scores : ndarray of shape (N,), in [0, 1].
    kinds : tuple of str, ``"rect"``, ``"circle"`` or ``"unit"`` (label plate + circular button).
    """

    boxes_xyxy: FloatArray
    scores: FloatArray
    kinds: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    @property
    def centres_xy(self) -> FloatArray:
        """Box centres, shape (N, 2) [px] (``x`` = column)."""
        b = self.boxes_xyxy
        return np.column_stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2])


@dataclass(frozen=True)
class ButtonCandidates:
    """All candidates of one search (steps 1-2), on the search area rescaled to the work size.

    Attributes
    ----------
    work : ndarray (h, w) uint8, the rescaled grey search area.
    scale : float, work pixels per image pixel.
    offset_xy : ndarray (2,), the search area's top-left corner in image pixels.
    boxes : ndarray (N, 4), work pixels.
    quality : ndarray (N,), shape quality in [0, 1].
    kinds : ndarray (N,) int, index into ``KIND_NAMES``.
    cores : ndarray (N, 4), the push button itself (the circle of a unit; the box otherwise).
    """

    work: NDArray[np.uint8]
    scale: float
    offset_xy: FloatArray
    boxes: FloatArray
    quality: FloatArray
    kinds: NDArray[np.int64]
    cores: FloatArray

    def __len__(self) -> int:
        return int(self.boxes.shape[0])


def _as_grey(image: ArrayLike) -> NDArray[np.uint8]:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_BGR2GRAY)
    if img.ndim != 2 or min(img.shape) < 8:
        raise ConfigError(f"image must be grey (H, W) or BGR (H, W, 3) with H, W >= 8, got {img.shape}")
    if img.dtype != np.uint8:
        f = img.astype(float)
        lo, hi = float(np.min(f)), float(np.max(f))
        img = np.zeros(f.shape, np.uint8) if hi <= lo else ((f - lo) * (255.0 / (hi - lo))).astype(np.uint8)
    return np.ascontiguousarray(img)


def nms_boxes(
    boxes_xyxy: ArrayLike,
    scores: ArrayLike,
    *,
    iou_threshold: float = 0.3,
    nest_threshold: float = 0.8,
    nest_score_ratio: float = 0.7,
) -> NDArray[np.int64]:
    """Indices kept by greedy non-maximum suppression (best first).

    A box is suppressed by a kept box when their IoU exceeds ``iou_threshold`` or when one nests in the
    other (intersection / smaller area > ``nest_threshold``). Before the greedy pass, a nested box gives
    way to the box containing it whenever the container scores at least ``nest_score_ratio`` of it.
    """
    b = np.asarray(boxes_xyxy, dtype=float).reshape(-1, 4)
    s = np.asarray(scores, dtype=float).reshape(-1).copy()
    if b.shape[0] == 0:
        return np.empty(0, dtype=np.int64)
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    iw = np.clip(np.minimum(b[:, None, 2], b[None, :, 2]) - np.maximum(b[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(b[:, None, 3], b[None, :, 3]) - np.maximum(b[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    iou = inter / (area[:, None] + area[None, :] - inter + 1e-12)
    nest = inter / (np.minimum(area[:, None], area[None, :]) + 1e-12)
    # container j of i: i nests in j, j larger, j's score good enough -> i inherits a tiny penalty
    contains = (
        (nest > nest_threshold)
        & (area[None, :] > 1.15 * area[:, None])
        & (s[None, :] >= nest_score_ratio * s[:, None])
    )
    s = np.where(contains.any(axis=1), s * 0.5, s)
    order = np.argsort(-s, kind="stable")
    keep: list[int] = []
    alive = np.ones(b.shape[0], dtype=bool)
    for i in order:
        if not alive[i]:
            continue
        keep.append(int(i))
        alive &= ~((iou[i] > iou_threshold) | (nest[i] > nest_threshold))
    return np.asarray(keep, dtype=np.int64)


@dataclass(frozen=True, kw_only=True)
class ButtonDetector:
    """Search an image (or an indicated area of it) for circular and rectangular buttons.

    Parameters
    ----------
    shapes : tuple of str, default=("circle", "rect")
        Button models to search for.
    min_size_frac, max_size_frac : float, default=0.035, 0.4
        Button size range as fractions of the searched area's longer side.
    work_size_px : int, default=640
        The area is rescaled so that its longer side has this many pixels.
    min_fill : float, default=0.72
        Least contour area / bounding-box area of a rectangle candidate.
    min_rectangularity : float, default=0.87
        Least contour area / area of its minimum-area rotated rectangle of a rectangle candidate. Chosen on
        simulated views (tune seed 100, 40 buildings, hall and car panels): accepted contours of
        rectangular buttons scored 0.883-0.999, of circular buttons 0.768-0.855 (pi / 4 for an ideal
        ellipse); 0.87 lies between.
    max_aspect : float, default=2.6
        Largest width/height (or height/width) of a candidate.
    size_tolerance : float, default=0.2
        Two candidates have "the same size" when width and height differ by less than this in log scale.
    min_score : float, default=0.35
        Detections below this score are dropped.
    label_units : bool, default=True
        Join a circle and the dark label plate on its left into one button unit.
    repetition_weight : float, default=1.0
        Weight ``w`` of the repetition cue: score = quality * (1 - w + w * repetition). A single hall button
        has no peers, so a robot searching a small pointed area uses ``w = 0``.
    panel_layout : bool, default=True
        Layout reasoning for a whole panel in view, used only when ``repetition_weight > 0``: label plates
        found as rectangle candidates are paired with the circle on their right (step 2), repetition peers
        must lie within ``neighbour_sizes`` button sizes (step 3) and the panel-style rule applies
        (step 5). With ``repetition_weight = 0`` (a small pointed area) the detector is the plain shape
        search of steps 1-4, as in the simulated building.
    neighbour_sizes : float, default=4.0
        Largest centre distance of a repetition peer, in button widths (rows) or heights (columns).
    """

    shapes: tuple[str, ...] = ("circle", "rect")
    min_size_frac: float = 0.035
    max_size_frac: float = 0.4
    work_size_px: int = 640
    min_fill: float = 0.72
    min_rectangularity: float = 0.87
    max_aspect: float = 2.6
    size_tolerance: float = 0.2
    min_score: float = 0.35
    label_units: bool = True
    repetition_weight: float = 1.0
    panel_layout: bool = True
    neighbour_sizes: float = 4.0

    def __post_init__(self) -> None:
        bad = [s for s in self.shapes if s not in ("circle", "rect")]
        if bad or not self.shapes:
            raise ConfigError(f"shapes ({self.shapes!r}) must be a non-empty subset of ('circle', 'rect')")
        check_positive("min_size_frac", self.min_size_frac)
        if not (self.min_size_frac < self.max_size_frac <= 1.0):
            raise ConfigError(
                f"max_size_frac ({self.max_size_frac!r}) must be in "
                f"(min_size_frac ({self.min_size_frac!r}), 1]"
            )
        if self.work_size_px < 64:
            raise ConfigError(f"work_size_px ({self.work_size_px!r}) must be >= 64")
        if not (0.0 < self.min_fill <= 1.0):
            raise ConfigError(f"min_fill ({self.min_fill!r}) must be in (0, 1]")
        if not (0.0 <= self.min_rectangularity <= 1.0):
            raise ConfigError(f"min_rectangularity ({self.min_rectangularity!r}) must be in [0, 1]")
        if self.max_aspect < 1.0:
            raise ConfigError(f"max_aspect ({self.max_aspect!r}) must be >= 1")
        check_positive("size_tolerance", self.size_tolerance)
        check_positive("neighbour_sizes", self.neighbour_sizes)
        if not (0.0 <= self.repetition_weight <= 1.0):
            raise ConfigError(f"repetition_weight ({self.repetition_weight!r}) must be in [0, 1]")
        if not (0.0 <= self.min_score < 1.0):
            raise ConfigError(f"min_score ({self.min_score!r}) must be in [0, 1)")

    # ------------------------------------------------------------------------------------------ API
    def detect(self, image: ArrayLike, roi_xyxy: ArrayLike | None = None) -> ButtonDetections:
        """Buttons in ``image`` (grey or BGR ``uint8``), searched inside ``roi_xyxy`` (default: all)."""
        cand = self.candidates(image, roi_xyxy)
        if len(cand) == 0:
            return ButtonDetections(np.empty((0, 4)), np.empty(0), ())
        w = self.repetition_weight
        score = cand.quality * (1.0 - w + w * self._repetition(cand.boxes)) if w > 0 else cand.quality.copy()
        return self.select(cand, score)

    def candidates(self, image: ArrayLike, roi_xyxy: ArrayLike | None = None) -> ButtonCandidates:
        """Step 1-2 candidates (all of them, before scoring) on the rescaled search area."""
        grey = _as_grey(image)
        x0, y0, x1, y1 = self._roi(grey.shape, roi_xyxy)
        area = grey[y0:y1, x0:x1]
        scale = self.work_size_px / max(area.shape)
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        work = np.asarray(cv2.resize(area, None, fx=scale, fy=scale, interpolation=interp), dtype=np.uint8)
        boxes, quality, kinds, cores = self._candidates(work)
        return ButtonCandidates(work, scale, np.array([x0, y0], dtype=float), boxes, quality, kinds, cores)

    def repetition(self, boxes: FloatArray) -> FloatArray:
        """The step-3 repetition cue in [0, 1) of candidate boxes (N, 4) [work pixels]."""
        return self._repetition(np.asarray(boxes, dtype=float).reshape(-1, 4))

    def select(self, cand: ButtonCandidates, score: FloatArray) -> ButtonDetections:
        """Steps 4-5 on scored candidates: suppression, the score threshold, panel layout; image pixels."""
        keep = nms_boxes(cand.boxes, score)
        keep = keep[score[keep] >= self.min_score]
        boxes, kinds = cand.boxes[keep], cand.kinds[keep]
        sc = score[keep]
        if self._layout_on and keep.size:
            circles = cand.boxes[cand.kinds == _KIND_CIRCLE]
            boxes, sc, kinds = panel_layout(cand.work, boxes, sc, kinds, cand.cores[keep], circles)
        x0, y0 = cand.offset_xy
        out = boxes / cand.scale + np.array([x0, y0, x0, y0], dtype=float)
        return ButtonDetections(out, sc, tuple(KIND_NAMES[k] for k in kinds))

    # ----------------------------------------------------------------------------------- internals
    @staticmethod
    def _roi(shape: tuple[int, ...], roi_xyxy: ArrayLike | None) -> tuple[int, int, int, int]:
        h, w = shape[:2]
        if roi_xyxy is None:
            return 0, 0, w, h
        r = np.asarray(roi_xyxy, dtype=float).reshape(-1)
        if r.shape != (4,) or not np.all(np.isfinite(r)):
            raise ConfigError(f"roi_xyxy ({roi_xyxy!r}) must be 4 finite numbers")
        x0, y0 = int(max(np.floor(r[0]), 0)), int(max(np.floor(r[1]), 0))
        x1, y1 = int(min(np.ceil(r[2]), w)), int(min(np.ceil(r[3]), h))
        if x1 - x0 < 8 or y1 - y0 < 8:
            raise ConfigError(f"roi_xyxy ({roi_xyxy!r}) leaves less than 8x8 pixels inside the {w}x{h} image")
        return x0, y0, x1, y1

    def _size_limits(self, work: NDArray[np.uint8]) -> tuple[float, float]:
        side = float(max(work.shape))
        return self.min_size_frac * side, self.max_size_frac * side

    def _candidates(
        self, work: NDArray[np.uint8]
    ) -> tuple[FloatArray, FloatArray, NDArray[np.int64], FloatArray]:
        parts: list[tuple[FloatArray, FloatArray, int]] = []
        if "rect" in self.shapes:
            parts.append((*self._rect_candidates(work), _KIND_RECT))
        if "circle" in self.shapes:
            parts.append((*self._circle_candidates(work), _KIND_CIRCLE))
        boxes = np.vstack([p[0] for p in parts]).reshape(-1, 4)
        quality = np.concatenate([p[1] for p in parts])
        kinds = np.concatenate([np.full(p[0].shape[0], p[2], dtype=np.int64) for p in parts])
        cores = boxes.copy()
        if self.label_units and "circle" in self.shapes:
            ub, uq, uc = self._label_units(work, boxes, kinds)
            if self._layout_on and "rect" in self.shapes:
                pb, pq, pc = self._paired_units(boxes, kinds)
                ub, uq, uc = np.vstack([ub, pb]), np.concatenate([uq, pq]), np.vstack([uc, pc])
            boxes = np.vstack([boxes, ub])
            quality = np.concatenate([quality, uq])
            kinds = np.concatenate([kinds, np.full(ub.shape[0], _KIND_UNIT, dtype=np.int64)])
            cores = np.vstack([cores, uc])
        return boxes, quality, kinds, cores

    @property
    def _layout_on(self) -> bool:
        return self.panel_layout and self.repetition_weight > 0

    @staticmethod
    def _paired_units(
        boxes: FloatArray, kinds: NDArray[np.int64]
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Label plate (a rectangle candidate) + the circle on its right -> one unit box (step 2).

        A plate of circle diameter ``D`` pairs when its right edge lies within ``[-0.25 D, 0.8 D]`` of the
        circle's left edge, its centre row within ``0.3 D`` of the circle's, its height in
        ``[0.6 D, 1.6 D]`` and its width in ``[0.5 D, 2.6 D]``; every such pair is a candidate.
        """
        circ, rect = boxes[kinds == _KIND_CIRCLE], boxes[kinds == _KIND_RECT]
        if circ.shape[0] == 0 or rect.shape[0] == 0:
            return np.empty((0, 4)), np.empty(0), np.empty((0, 4))
        d = (circ[:, 3] - circ[:, 1])[:, None]
        gap = circ[:, None, 0] - rect[None, :, 2]
        dy = np.abs((circ[:, None, 1] + circ[:, None, 3]) - (rect[None, :, 1] + rect[None, :, 3])) / 2
        rh, rw = rect[None, :, 3] - rect[None, :, 1], rect[None, :, 2] - rect[None, :, 0]
        ok = (
            (gap >= -0.25 * d)
            & (gap <= 0.8 * d)
            & (dy <= 0.3 * d)
            & (rh >= 0.6 * d)
            & (rh <= 1.6 * d)
            & (rw >= 0.5 * d)
            & (rw <= 2.6 * d)
        )
        ci, ri = np.nonzero(ok)
        c, r = circ[ci], rect[ri]
        top, bottom = np.minimum(c[:, 1], r[:, 1]), np.maximum(c[:, 3], r[:, 3])
        u = np.column_stack([r[:, 0], top, np.maximum(c[:, 2], r[:, 2]), bottom])
        return u, np.full(u.shape[0], 0.95), c

    def _binarisations(self, work: NDArray[np.uint8]) -> list[NDArray[np.uint8]]:
        blur = cv2.GaussianBlur(work, (5, 5), 0)
        _, otsu = cv2.threshold(blur, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        edges = cv2.Canny(blur, 40, 120)
        edges = cv2.morphologyEx(edges, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        return [np.asarray(b, dtype=np.uint8) for b in (otsu, 255 - otsu, edges)]

    def _rect_candidates(self, work: NDArray[np.uint8]) -> tuple[FloatArray, FloatArray]:
        lo, hi = self._size_limits(work)
        boxes, quality = [], []
        for binary in self._binarisations(work):
            contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
            for c in contours:
                x, y, w, h = cv2.boundingRect(c)
                if not (lo <= max(w, h) <= hi and min(w, h) >= 0.5 * lo):
                    continue
                if max(w, h) > self.max_aspect * min(w, h):
                    continue
                area = cv2.contourArea(c)
                fill = area / float(w * h)
                if fill < self.min_fill:
                    continue
                (_, _), (rw, rh), _ = cv2.minAreaRect(c)
                if area < self.min_rectangularity * rw * rh:
                    continue  # an ellipse (a circular button) fills pi / 4 of its rectangle
                n_corners = len(cv2.approxPolyDP(c, 0.04 * cv2.arcLength(c, True), True))
                if not 4 <= n_corners <= 8:
                    continue
                boxes.append((x, y, x + w, y + h))
                quality.append(min(1.0, (fill - self.min_fill) / (1.0 - self.min_fill) * 0.5 + 0.5))
        return np.asarray(boxes, dtype=float).reshape(-1, 4), np.asarray(quality, dtype=float)

    def _circle_candidates(self, work: NDArray[np.uint8]) -> tuple[FloatArray, FloatArray]:
        lo, hi = self._size_limits(work)
        blur = cv2.GaussianBlur(work, (5, 5), 1.2)
        found = cv2.HoughCircles(
            blur,
            cv2.HOUGH_GRADIENT_ALT,
            dp=1.5,
            minDist=max(lo * 0.8, 4.0),
            param1=150,
            param2=0.75,
            minRadius=max(int(lo / 2), 3),
            maxRadius=int(hi / 2),
        )
        if found is None:
            return np.empty((0, 4)), np.empty(0)
        c = found.reshape(-1, 3).astype(float)
        boxes = np.column_stack([c[:, 0] - c[:, 2], c[:, 1] - c[:, 2], c[:, 0] + c[:, 2], c[:, 1] + c[:, 2]])
        return boxes, np.full(c.shape[0], 0.9)

    def _label_units(
        self, work: NDArray[np.uint8], boxes: FloatArray, kinds: NDArray[np.int64]
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Circle + dark label plate on its left -> one unit box (section 2 of the module docstring).

        Left of each circle (diameter ``D``), in the band of the circle's rows, the columns whose pixels
        with dark pixels (a quarter below ``0.55 * median`` of the area) are scanned leftwards: after at most
        ``0.7 D`` of light gap, dark columns with light breaks (the label's characters) shorter than
        ``0.6 D``, spanning ``0.5 D`` to ``2.4 D`` and at least 35% dark columns, are the label plate.
        """
        circ = boxes[kinds == _KIND_CIRCLE]
        if circ.shape[0] == 0:
            return np.empty((0, 4)), np.empty(0), np.empty((0, 4))
        dark = work < 0.55 * float(np.median(work))
        out, used = [], []
        for x0, y0, x1, y1 in circ:
            d = y1 - y0
            ya, yb = int(max(y0 + 0.15 * d, 0)), int(min(y1 - 0.15 * d, work.shape[0]))
            xa, xb = int(max(x0 - 2.8 * d, 0)), int(max(min(x0 + 0.05 * d, work.shape[1]), 0))
            if yb - ya < 2 or xb - xa < 2:
                continue
            frac = dark[ya:yb, xa:xb].mean(axis=0)[::-1] > 0.25  # columns, nearest to the circle first
            on = np.flatnonzero(frac)
            if on.size == 0 or on[0] > 0.7 * d:
                continue
            run_start = on[0]
            breaks = np.flatnonzero(np.diff(on) > max(1, int(0.6 * d)))
            run_end = on[breaks[0]] if breaks.size else on[-1]
            length = run_end - run_start + 1
            coverage = float(frac[run_start : run_end + 1].mean())
            if not (0.5 * d <= length <= 2.4 * d) or coverage < 0.35:
                continue
            left = xb - 1 - run_end
            top, bottom = self._plate_rows(dark, left, x0, y0, y1)
            out.append((left, min(y0, top), x1, max(y1, bottom)))
            used.append((x0, y0, x1, y1))
        u = np.asarray(out, dtype=float).reshape(-1, 4)
        return u, np.full(u.shape[0], 1.0), np.asarray(used, dtype=float).reshape(-1, 4)

    @staticmethod
    def _plate_rows(
        dark: NDArray[np.bool_], x_left: float, x_right: float, y0: float, y1: float
    ) -> tuple[float, float]:
        """Top and bottom rows of the dark plate between columns ``x_left`` and ``x_right`` (a row is dark
        when 40% of its columns are), searched within 0.6 circle diameters above and below the circle."""
        d = y1 - y0
        ya, yb = int(max(y0 - 0.6 * d, 0)), int(min(y1 + 0.6 * d, dark.shape[0]))
        xa, xb = int(max(x_left, 0)), int(max(min(x_right, dark.shape[1]), x_left + 1))
        rows = dark[ya:yb, xa:xb].mean(axis=1) > 0.4
        mid = int((y0 + y1) / 2) - ya
        if not 0 <= mid < rows.size or not rows[max(mid - int(0.3 * d), 0) : mid + int(0.3 * d) + 1].any():
            return y0, y1
        gap = max(1, int(0.15 * d))
        top = mid
        while top > 0 and rows[max(top - gap, 0) : top].any():
            top -= 1
        bottom = mid
        while bottom < rows.size - 1 and rows[bottom + 1 : bottom + 1 + gap].any():
            bottom += 1
        return float(ya + top), float(ya + bottom + 1)

    def _repetition(self, boxes: FloatArray) -> FloatArray:
        """``1 - exp(-n/2)``, n = distinct same-size candidates in the same row or column (with the panel
        layout: neighbours within ``neighbour_sizes``, counted along chains of peers)."""
        w = boxes[:, 2] - boxes[:, 0]
        h = boxes[:, 3] - boxes[:, 1]
        cx = (boxes[:, 0] + boxes[:, 2]) / 2
        cy = (boxes[:, 1] + boxes[:, 3]) / 2
        lw, lh = np.log(w), np.log(h)
        same = (np.abs(lw[:, None] - lw[None, :]) < self.size_tolerance) & (
            np.abs(lh[:, None] - lh[None, :]) < self.size_tolerance
        )
        row = np.abs(cy[:, None] - cy[None, :]) < 0.25 * h[:, None]
        col = np.abs(cx[:, None] - cx[None, :]) < 0.25 * w[:, None]
        if self._layout_on:  # peers are neighbours on the panel, not anything in the same image row
            k = self.neighbour_sizes
            row &= np.abs(cx[:, None] - cx[None, :]) < k * w[:, None]
            col &= np.abs(cy[:, None] - cy[None, :]) < k * h[:, None]
        apart_x = np.abs(cx[:, None] - cx[None, :]) > 0.9 * w[:, None]
        apart_y = np.abs(cy[:, None] - cy[None, :]) > 0.9 * h[:, None]
        peer = same & ((row & apart_x) | (col & apart_y))
        # count distinct peers: peers that sit at distinct places (cluster duplicates within half a size)
        n = np.array([self._distinct(cx[p], cy[p], w[i], h[i]) for i, p in enumerate(peer)])
        if self._layout_on:
            n = np.maximum(n, self._chained(peer & peer.T, cx, cy, w, h))
        return 1.0 - np.exp(-n / 2.0)

    def _chained(
        self, peer: NDArray[np.bool_], cx: FloatArray, cy: FloatArray, w: FloatArray, h: FloatArray
    ) -> NDArray[np.int64]:
        """Distinct other members of each candidate's chain of mutual peers (connected components): under
        perspective the size drifts along a row or column, so its ends are no direct peers of each other."""
        from scipy.sparse.csgraph import connected_components

        _, label = connected_components(peer, directed=False)
        members = [label == label[i] for i in range(len(cx))]
        n = [self._distinct(cx[m], cy[m], w[i], h[i]) - 1 for i, m in enumerate(members)]
        return np.asarray(n, dtype=np.int64)

    @staticmethod
    def _distinct(cx: FloatArray, cy: FloatArray, w: float, h: float) -> int:
        if cx.size == 0:
            return 0
        key = np.column_stack([np.round(cx / (0.5 * w)), np.round(cy / (0.5 * h))])
        return int(np.unique(key, axis=0).shape[0])


def extract_template(
    image: ArrayLike, box_xyxy: ArrayLike, *, size_px: int = 32, margin: float = 0.1
) -> NDArray[np.uint8]:
    """The view template of a detected button: the box (plus ``margin``) as a grey square ``(size, size)``."""
    grey = _as_grey(image)
    b = np.asarray(box_xyxy, dtype=float).reshape(4)
    mw, mh = margin * (b[2] - b[0]), margin * (b[3] - b[1])
    x0, y0 = int(max(b[0] - mw, 0)), int(max(b[1] - mh, 0))
    x1, y1 = int(min(b[2] + mw, grey.shape[1])), int(min(b[3] + mh, grey.shape[0]))
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise ConfigError(f"box_xyxy ({box_xyxy!r}) lies outside the {grey.shape[1]}x{grey.shape[0]} image")
    return np.asarray(
        cv2.resize(grey[y0:y1, x0:x1], (size_px, size_px), interpolation=cv2.INTER_AREA), np.uint8
    )


def match_template(
    image: ArrayLike, template: ArrayLike, box_xyxy: ArrayLike, *, margin: float = 0.1
) -> tuple[float, FloatArray]:
    """Best normalised cross-correlation of a view template (from :func:`extract_template` with the same
    ``margin``) over the image, the template scaled to ``box_xyxy``'s size.

    Returns ``(score in [-1, 1], box (4,))``: the paper's "detect and localise the button by template
    matching" (Fig. 3b) before pushing.
    """
    grey = _as_grey(image)
    b = np.asarray(box_xyxy, dtype=float).reshape(4)
    w, h = max(b[2] - b[0], 4.0), max(b[3] - b[1], 4.0)
    tw, th = int(round(w * (1 + 2 * margin))), int(round(h * (1 + 2 * margin)))
    if th > grey.shape[0] or tw > grey.shape[1]:
        raise ConfigError("template is larger than the image")
    tpl = cv2.resize(_as_grey(template), (tw, th), interpolation=cv2.INTER_AREA)
    res = cv2.matchTemplate(grey, tpl, cv2.TM_CCOEFF_NORMED)
    _, best, _, loc = cv2.minMaxLoc(res)
    x0, y0 = loc[0] + margin * w, loc[1] + margin * h
    return float(best), np.array([x0, y0, x0 + w, y0 + h], dtype=float)
