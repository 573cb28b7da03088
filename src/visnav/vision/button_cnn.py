"""A small convolutional button detector run with OpenCV's ``cv2.dnn`` (no deep-learning runtime needed).

The network (trained by :mod:`visnav.vision.button_cnn_torch`, exported to ONNX; the shipped weights
``visnav/data/button_cnn.onnx`` were trained on the Sun Moon University photos, Elevator Button
Recognition, Roboflow Universe, CC BY 4.0) is a TTFNet-style single-scale detector (Liu et al.,
"Training-Time-Friendly Network for Real-Time Object Detection", AAAI 2020): on a photo stretched to
``work_px`` squared it outputs, at stride ``s`` (4), one map of *centre logits* and four maps of *box
side distances*. This module holds the parts that need no PyTorch:

- :func:`encode_targets`, the training targets of one photo: the centre heat map, an elliptical Gaussian
  per box (TTFNet eq. 1: ``exp(-(dx^2 / 2 sx^2 + dy^2 / 2 sy^2))`` with ``sx = alpha w / 6``,
  ``sy = alpha h / 6``, cell coordinates), the box each cell regresses and that cell's regression
  weight (TTFNet eq. 4: Gaussian values of the ``beta`` sub-box, normalised so each box's weights sum
  to ``log(area)``);
- :func:`decode_outputs`, the inverse: heat-map peaks (3 x 3 local maxima, OpenCV dilation) above the
  score threshold, each with its box ``(x - l, y - t, x + r, y + b)``, ``(x, y)`` the cell centre and
  ``(l, t, r, b) = s exp(raw)``; then non-maximum suppression (``cv2.dnn.NMSBoxes``);
- :class:`CnnButtonDetector`, the whole detection with ``cv2.dnn`` on the ONNX file, and
  :func:`read_onnx_metadata`, a minimal reader of the ONNX ``metadata_props`` (the settings and the
  attribution travel inside the model file).

Boxes are ``(x0, y0, x1, y1)`` pixels (``x`` = column), continuous coordinates: pixel ``j`` spans
``[j, j + 1)``, so output cell ``(i, j)`` is centred at ``((j + 0.5) s, (i + 0.5) s)``. No I/O except
reading the model file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.vision.buttons import ButtonDetections, ButtonDetector

FloatArray = NDArray[np.float64]

__all__ = [
    "ATTRIBUTION",
    "CnnButtonDetector",
    "CnnSettings",
    "decode_outputs",
    "default_model_path",
    "encode_targets",
    "merge_flipped",
    "read_onnx_metadata",
]

#: Attribution of the training photos of the shipped weights (CC BY 4.0).
ATTRIBUTION = "Sun Moon University, Elevator Button Recognition, Roboflow Universe (CC BY 4.0)"
_PACKAGED = "button_cnn.onnx"
#: Key of the visnav settings (JSON) in the ONNX ``metadata_props``.
METADATA_KEY = "visnav"
_RAW_CLIP = (-4.0, 5.0)


@dataclass(frozen=True, kw_only=True)
class CnnSettings:
    """Decoding settings stored with the network (all chosen on the held-out part of the training split).

    Parameters
    ----------
    stride : int, default=4, output cell size [work px].
    work_px : int, default=416, side of the stretched work image.
    score_threshold : float, default=0.3, least peak probability of a detection.
    nms_iou : float, default=0.5, IoU above which the lower-scoring of two detections goes.
    max_detections : int, default=300.
    flip_tta : bool, default=False, average the outputs of the photo and its mirror image
        (:func:`merge_flipped`; two network passes).
    """

    stride: int = 4
    work_px: int = 416
    score_threshold: float = 0.3
    nms_iou: float = 0.5
    max_detections: int = 300
    flip_tta: bool = False

    def __post_init__(self) -> None:
        if self.stride < 1 or self.work_px < 8 * self.stride or self.work_px % (8 * self.stride):
            raise ConfigError(
                f"work_px ({self.work_px!r}) must be a multiple of 8 x stride ({self.stride!r})"
            )
        if not 0.0 < self.score_threshold < 1.0:
            raise ConfigError(f"score_threshold ({self.score_threshold!r}) must be in (0, 1)")
        if not 0.0 < self.nms_iou <= 1.0:
            raise ConfigError(f"nms_iou ({self.nms_iou!r}) must be in (0, 1]")
        if self.max_detections < 1:
            raise ConfigError(f"max_detections ({self.max_detections!r}) must be >= 1")


@dataclass(frozen=True)
class Targets:
    """Training targets of one image (:func:`encode_targets`), ``(h, w)`` = image size / stride.

    Attributes
    ----------
    heat : ndarray (h, w) float32, centre heat map in [0, 1] (1 at each box's centre cell).
    boxes : ndarray (4, h, w) float32, the box ``(x0, y0, x1, y1)`` [px] each cell regresses.
    weight : ndarray (h, w) float32, regression weight (0: no regression at that cell).
    n_boxes : int, boxes encoded.
    """

    heat: NDArray[np.float32]
    boxes: NDArray[np.float32]
    weight: NDArray[np.float32]
    n_boxes: int


def _gaussian(cx: float, cy: float, sx: float, sy: float, cols: FloatArray, rows: FloatArray) -> FloatArray:
    return np.exp(-((cols[None, :] - cx) ** 2) / (2 * sx**2) - ((rows[:, None] - cy) ** 2) / (2 * sy**2))


def encode_targets(
    boxes_xyxy: ArrayLike,
    size_hw_px: tuple[int, int],
    *,
    stride: int = 4,
    alpha: float = 0.54,
    beta: float = 0.54,
) -> Targets:
    """TTFNet targets (module docstring) of boxes (N, 4) [px] in an image of ``size_hw_px``.

    Boxes are drawn largest first, so a small box overwrites a large one where they overlap (TTFNet's
    rule). Each box's centre cell is set to 1 and always regresses, so a box of one cell still trains.
    """
    b = np.asarray(boxes_xyxy, dtype=float).reshape(-1, 4)
    h, w = size_hw_px[0] // stride, size_hw_px[1] // stride
    heat = np.zeros((h, w), np.float32)
    reg = np.zeros((4, h, w), np.float32)
    weight = np.zeros((h, w), np.float32)
    bw, bh = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    ok = (bw > 0) & (bh > 0)
    b, bw, bh = b[ok], bw[ok], bh[ok]
    for k in np.argsort(-(bw * bh), kind="stable"):
        cx, cy = (b[k, 0] + b[k, 2]) / (2 * stride) - 0.5, (b[k, 1] + b[k, 3]) / (2 * stride) - 0.5
        ci, cj = int(np.clip(round(cy), 0, h - 1)), int(np.clip(round(cx), 0, w - 1))
        r = int(np.ceil(3 * max(alpha * bw[k], alpha * bh[k]) / (6 * stride))) + 1
        i0, i1, j0, j1 = max(ci - r, 0), min(ci + r + 1, h), max(cj - r, 0), min(cj + r + 1, w)
        rows, cols = np.arange(i0, i1, dtype=float), np.arange(j0, j1, dtype=float)
        sx, sy = max(alpha * bw[k] / (6 * stride), 0.3), max(alpha * bh[k] / (6 * stride), 0.3)
        g = _gaussian(cx, cy, sx, sy, cols, rows)
        heat[i0:i1, j0:j1] = np.maximum(heat[i0:i1, j0:j1], g)
        heat[ci, cj] = 1.0
        gb = _gaussian(
            cx, cy, max(beta * bw[k] / (6 * stride), 0.3), max(beta * bh[k] / (6 * stride), 0.3), cols, rows
        )
        inside = (np.abs(rows[:, None] - cy) <= beta * bh[k] / (2 * stride)) & (
            np.abs(cols[None, :] - cx) <= beta * bw[k] / (2 * stride)
        )
        inside[ci - i0, cj - j0] = True
        gb = np.where(inside, gb, 0.0)
        gb[ci - i0, cj - j0] = max(gb[ci - i0, cj - j0], 1e-3)
        wk = gb / gb.sum() * np.log(max(bw[k] * bh[k], 2.0))
        sel = wk > 0
        sub_w = weight[i0:i1, j0:j1]
        sub_w[sel] = wk[sel]
        for c in range(4):
            reg[c, i0:i1, j0:j1][sel] = b[k, c]
    return Targets(heat, reg, weight, int(b.shape[0]))


def _nms(boxes: FloatArray, scores: FloatArray, iou: float) -> NDArray[np.int64]:
    if boxes.shape[0] == 0:
        return np.empty(0, np.int64)
    xywh = np.column_stack([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]])
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), scores.tolist(), 0.0, float(iou))
    return np.asarray(keep, np.int64).reshape(-1)


def decode_outputs(
    output: ArrayLike,
    *,
    stride: int = 4,
    score_threshold: float = 0.3,
    nms_iou: float = 0.5,
    max_detections: int = 300,
) -> tuple[FloatArray, FloatArray]:
    """Boxes (N, 4) [work px] and scores (N,) of one network output ``(5, h, w)`` (module docstring).

    Channel 0: centre logits; channels 1-4: raw ``(l, t, r, b)``, the box sides' distances from the cell
    centre being ``stride * exp(raw)`` (raw clipped to [-4, 5]). Best first.
    """
    out = np.asarray(output, dtype=np.float32)
    if out.ndim == 4 and out.shape[0] == 1:
        out = out[0]
    if out.ndim != 3 or out.shape[0] != 5:
        raise ConfigError(f"network output must have shape (5, h, w), got {out.shape}")
    logit = out[0]
    peak = (logit >= cv2.dilate(logit, np.ones((3, 3), np.uint8))) & (
        logit > np.float32(np.log(score_threshold / (1.0 - score_threshold)))
    )
    ii, jj = np.nonzero(peak)
    if ii.size == 0:
        return np.empty((0, 4)), np.empty(0)
    z = logit[ii, jj].astype(float)
    order = np.argsort(-z, kind="stable")[:max_detections]
    ii, jj, z = ii[order], jj[order], z[order]
    d = stride * np.exp(np.clip(out[1:, ii, jj].astype(float), *_RAW_CLIP))
    x, y = (jj + 0.5) * stride, (ii + 0.5) * stride
    boxes = np.column_stack([x - d[0], y - d[1], x + d[2], y + d[3]])
    scores = 1.0 / (1.0 + np.exp(-z))
    keep = _nms(boxes, scores, nms_iou)
    return boxes[keep], scores[keep]


def merge_flipped(output: ArrayLike, output_of_mirror: ArrayLike) -> NDArray[np.float32]:
    """The mean of an output (5, h, w) and the output of the horizontally mirrored image, mapped back.

    Mirroring maps cell column ``j`` to ``w - 1 - j`` (the cell centres are symmetric about the image
    centre when the image width is ``w * stride``) and swaps the left and right box sides.
    """
    a = np.asarray(output, np.float32)
    m = np.asarray(output_of_mirror, np.float32)[:, :, ::-1]
    back = np.stack([m[0], m[3], m[2], m[1], m[4]])
    return (a + back) / 2


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if pos >= len(buf):
            raise ValueError("truncated varint")
        byte = buf[pos]
        value |= (byte & 0x7F) << shift
        pos, shift = pos + 1, shift + 7
        if not byte & 0x80:
            return value, pos


def _fields(buf: bytes) -> list[tuple[int, int, Any]]:
    """(field number, wire type, value) of a protobuf message; length-delimited values as bytes."""
    out, pos = [], 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        num, wire = key >> 3, key & 7
        if wire == 0:
            val, pos = _varint(buf, pos)
        elif wire == 1:
            val, pos = buf[pos : pos + 8], pos + 8
        elif wire == 2:
            n, pos = _varint(buf, pos)
            val, pos = buf[pos : pos + n], pos + n
        elif wire == 5:
            val, pos = buf[pos : pos + 4], pos + 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        if pos > len(buf):
            raise ValueError("truncated message")
        out.append((num, wire, val))
    return out


def read_onnx_metadata(path: str | Path) -> dict[str, str]:
    """The ``metadata_props`` (key -> value) of an ONNX model file (``ModelProto`` field 14)."""
    p = Path(path)
    try:
        props = {}
        for num, wire, val in _fields(p.read_bytes()):
            if num == 14 and wire == 2:
                kv = {n: v.decode("utf-8") for n, w, v in _fields(val) if w == 2}
                props[kv.get(1, "")] = kv.get(2, "")
        return props
    except (ValueError, UnicodeDecodeError) as exc:
        raise DataFormatError(p, f"not an ONNX model file ({exc})") from None


def default_model_path() -> Path:
    """The shipped network (``visnav/data/button_cnn.onnx``)."""
    ref = resources.files("visnav") / "data" / _PACKAGED
    with resources.as_file(ref) as p:
        return Path(p)


def _load(path: Path) -> tuple[Any, CnnSettings, dict[str, Any]]:
    if not path.is_file():
        raise DataNotFoundError(f"button network {path} not found")
    props = read_onnx_metadata(path)
    if METADATA_KEY not in props:
        raise DataFormatError(
            path, f"ONNX file without the '{METADATA_KEY}' metadata (not a visnav button network)"
        )
    try:
        meta = json.loads(props[METADATA_KEY])
        settings = CnnSettings(**meta["settings"])
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise DataFormatError(path, f"bad '{METADATA_KEY}' metadata ({exc})") from None
    try:
        net = cv2.dnn.readNetFromONNX(str(path))
    except cv2.error as exc:
        raise DataFormatError(
            path, f"OpenCV cannot read this ONNX network ({str(exc).strip()[-120:]})"
        ) from None
    meta.setdefault("attribution", props.get("attribution", ""))
    return net, settings, meta


@dataclass(kw_only=True)
class CnnButtonDetector:
    """Detect buttons with the convolutional network through ``cv2.dnn`` (module docstring).

    Parameters
    ----------
    model_path : path or None, default=None
        An ONNX file written by ``visnav train-buttons --method cnn``; ``None``: the shipped network.
    score_threshold, nms_iou : float or None, default=None
    flip_tta : bool or None, default=None
        Override the model file's settings.

    Attributes
    ----------
    settings_ : CnnSettings, the decoding settings in use.
    metadata_ : dict, the model file's provenance (training data, attribution, held-out figures).
    """

    model_path: str | Path | None = None
    score_threshold: float | None = None
    nms_iou: float | None = None
    flip_tta: bool | None = None
    settings_: CnnSettings = field(init=False, repr=False)
    metadata_: dict[str, Any] = field(init=False, repr=False)
    _net: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        path = Path(self.model_path) if self.model_path is not None else default_model_path()
        self._net, settings, self.metadata_ = _load(path)
        over = {
            k: v
            for k, v in (
                ("score_threshold", self.score_threshold),
                ("nms_iou", self.nms_iou),
                ("flip_tta", self.flip_tta),
            )
            if v is not None
        }
        self.settings_ = CnnSettings(**{**settings.__dict__, **over})

    def forward(self, work: NDArray[np.uint8]) -> NDArray[np.float32]:
        """The network's output (5, h, w) on a BGR work image (``work_px`` squared); with ``flip_tta``
        merged with the mirror image's (:func:`merge_flipped`)."""
        out = self._pass(work)
        return merge_flipped(out, self._pass(work[:, ::-1])) if self.settings_.flip_tta else out

    def _pass(self, work: NDArray[np.uint8]) -> NDArray[np.float32]:
        self._net.setInput(cv2.dnn.blobFromImage(np.ascontiguousarray(work), 1.0 / 255.0))
        return np.asarray(self._net.forward()[0], np.float32)

    def detect(self, image: ArrayLike, roi_xyxy: ArrayLike | None = None) -> ButtonDetections:
        """Buttons in ``image`` (grey or BGR), searched inside ``roi_xyxy`` (default: all); best first."""
        from visnav.vision.button_learned import LearnedButtonDetector

        img = np.asarray(image)
        x0, y0 = 0.0, 0.0
        if roi_xyxy is not None:
            xa, ya, xb, yb = ButtonDetector._roi(img.shape, roi_xyxy)
            img, x0, y0 = img[ya:yb, xa:xb], float(xa), float(ya)
        st = self.settings_
        work, s = LearnedButtonDetector.work_image(img, st.work_px)
        boxes, scores = decode_outputs(
            self.forward(work),
            stride=st.stride,
            score_threshold=st.score_threshold,
            nms_iou=st.nms_iou,
            max_detections=st.max_detections,
        )
        boxes = np.clip(boxes, 0.0, float(st.work_px))
        boxes = boxes / np.array([s[0], s[1], s[0], s[1]]) + np.array([x0, y0, x0, y0])
        return ButtonDetections(boxes.reshape(-1, 4), scores, ("cnn",) * int(scores.shape[0]))
