"""Read the elevator car's floor display (one seven-segment digit) from a camera image.

The teaching paper's robot gets off when the door opens after it pushed the floor button; it does not
check where it is ("arrival is not verified"). Here the robot may check: it pans its camera to where the
task model's ``floor_display`` object model says the display hangs, and reads the digit from the pixels.

Segments (the usual names, on a unit cell ``(x right, y down)``, width ``ASPECT`` of the height)::

     -a-
    f   b
     -g-
    e   c
     -d-

Reading (:func:`read_digit`): in the searched area, the lit pixels are those both bright and saturated (HSV
value >= ``min_value``, saturation >= ``min_saturation``); their bounding box is the digit. A box narrower
than ``one_fraction`` of a whole digit's expected width is a "1" (segments b and c only). Otherwise each
segment's zone of the box is on when at least ``on_fraction`` of its pixels are lit (the zones scale with
the box, so a display seen obliquely, compressed sideways, reads the same; ``expected_aspect`` is then the
width / height a whole digit has in the image, which sets where a "1" ends); the seven on/off bits are
looked up in :data:`DIGIT_SEGMENTS`. No lit pixels, or a pattern that is no digit, is a falsy
:class:`NoDigit` with the reason: the robot then does not know the floor (it never guesses).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError

FloatArray = NDArray[np.float64]

__all__ = [
    "SEGMENT_BOXES", "DIGIT_SEGMENTS", "ASPECT", "DigitReading", "NoDigit", "read_digit", "segments_of"
]

ASPECT = 0.55  # digit width / height
THICK = 0.16  # segment thickness as a fraction of the digit height
# segment -> (x0, y0, x1, y1) on the unit cell (x in [0, ASPECT], y in [0, 1], y down)
_T, _W = THICK, ASPECT
SEGMENT_BOXES: dict[str, tuple[float, float, float, float]] = {
    "a": (_T * 0.6, 0.0, _W - _T * 0.6, _T),
    "b": (_W - _T, _T * 0.6, _W, 0.5 - _T * 0.3),
    "c": (_W - _T, 0.5 + _T * 0.3, _W, 1.0 - _T * 0.6),
    "d": (_T * 0.6, 1.0 - _T, _W - _T * 0.6, 1.0),
    "e": (0.0, 0.5 + _T * 0.3, _T, 1.0 - _T * 0.6),
    "f": (0.0, _T * 0.6, _T, 0.5 - _T * 0.3),
    "g": (_T * 0.6, 0.5 - _T / 2, _W - _T * 0.6, 0.5 + _T / 2),
}
DIGIT_SEGMENTS: dict[int, str] = {
    0: "abcdef",
    1: "bc",
    2: "abdeg",
    3: "abcdg",
    4: "bcfg",
    5: "acdfg",
    6: "acdefg",
    7: "abc",
    8: "abcdefg",
    9: "abcdfg",
}
_ORDER = "abcdefg"
_LOOKUP = {tuple(s in segs for s in _ORDER): d for d, segs in DIGIT_SEGMENTS.items()}


def segments_of(digit: int) -> str:
    """The lit segments of ``digit`` (0-9)."""
    if digit not in DIGIT_SEGMENTS:
        raise ConfigError(f"a seven-segment display shows 0-9, not {digit!r}")
    return DIGIT_SEGMENTS[digit]


@dataclass(frozen=True)
class DigitReading:
    """The digit read, the fraction of lit pixels per segment zone (a..g) and the digit's box [px]."""

    digit: int
    fill: tuple[float, ...]
    box_xyxy: tuple[float, float, float, float]

    def __bool__(self) -> bool:
        return True


@dataclass(frozen=True)
class NoDigit:
    """Nothing readable; falsy, with the reason."""

    reason: str

    def __bool__(self) -> bool:
        return False


def _lit_mask(image: NDArray[np.uint8], min_value: int, min_saturation: int) -> NDArray[np.bool_]:
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    return (hsv[..., 2] >= min_value) & (hsv[..., 1] >= min_saturation)


def read_digit(
    image: ArrayLike,
    roi_xyxy: ArrayLike,
    *,
    min_value: int = 150,
    min_saturation: int = 110,
    on_fraction: float = 0.45,
    one_fraction: float = 0.6,
    expected_aspect: float = ASPECT,
    min_height_px: int = 7,
) -> DigitReading | NoDigit:
    """Read one seven-segment digit inside ``roi_xyxy`` = (x0, y0, x1, y1) [px] of a BGR ``uint8`` image.

    See the module docstring for the rule. ``min_height_px`` is the least digit height that is read.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ConfigError(f"image must be BGR uint8 (H, W, 3), got {img.dtype} {img.shape}")
    h, w = img.shape[:2]
    x0, y0, x1, y1 = (float(v) for v in np.asarray(roi_xyxy, dtype=float).reshape(4))
    c0, r0 = int(np.clip(np.floor(x0), 0, w)), int(np.clip(np.floor(y0), 0, h))
    c1, r1 = int(np.clip(np.ceil(x1), 0, w)), int(np.clip(np.ceil(y1), 0, h))
    if c1 - c0 < 3 or r1 - r0 < 3:
        return NoDigit("the display's expected place is outside the image")
    mask = _lit_mask(img[r0:r1, c0:c1], min_value, min_saturation)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return NoDigit("no lit segment where the display should be")
    # the digit: the components within one digit height of the largest one (segments are separate blobs)
    areas = stats[1:, cv2.CC_STAT_AREA]
    big = 1 + int(np.argmax(areas))
    bx, by, bw, bh = stats[big, :4]
    keep = [
        k
        for k in range(1, n)
        if stats[k, cv2.CC_STAT_AREA] >= 2
        and abs((stats[k, 0] + stats[k, 2] / 2) - (bx + bw / 2)) < 1.5 * max(bw, bh)
        and abs((stats[k, 1] + stats[k, 3] / 2) - (by + bh / 2)) < 1.5 * max(bw, bh)
    ]
    lit = np.isin(labels, keep)
    rows, cols = np.nonzero(lit)
    top, bottom, left, right = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    height, width = bottom - top, right - left
    box = (float(c0 + left), float(r0 + top), float(c0 + right), float(r0 + bottom))
    if height < min_height_px:
        return NoDigit(f"the display is too small to read ({height} px high)")
    if width < one_fraction * expected_aspect * height:
        return DigitReading(1, (0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0), box)
    cell = lit[top:bottom, left:right]
    fill = []
    for s in _ORDER:
        sx0, sy0, sx1, sy1 = SEGMENT_BOXES[s]
        zc0 = int(round(sx0 / ASPECT * width))
        zc1 = max(int(round(sx1 / ASPECT * width)), zc0 + 1)
        zr0 = int(round(sy0 * height))
        zr1 = max(int(round(sy1 * height)), zr0 + 1)
        fill.append(float(cell[zr0:zr1, zc0:zc1].mean()))
    bits = tuple(f >= on_fraction for f in fill)
    digit = _LOOKUP.get(bits)
    if digit is None:
        pattern = "".join(s for s, b in zip(_ORDER, bits, strict=True) if b) or "none"
        return NoDigit(f"segments {pattern} lit: no digit")
    return DigitReading(digit, tuple(round(f, 3) for f in fill), box)
