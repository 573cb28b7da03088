"""Synthetic elevator-panel photos with known button boxes, to train a button verifier without real photos.

:func:`render_panel` draws one random panel (a photo-like image and the Pascal-VOC-style boxes of its
buttons): a brushed-metal or painted plate under a lighting gradient; a grid of buttons of one style
per panel, round or square, with a bezel, a face and a printed symbol (digits, letters), with or
without a dark label plate on the left (the ADA layout, with round buttons; the box then covers plate
and button, as the annotators of the real photos did); one button may be lit. Distractors that are not
buttons, never touching a button: signs with text, a floor display with seven-segment digits, screws,
key switches, a speaker grille. Then a random perspective warp, blur, sensor noise and JPEG compression.

With ``variety=True`` (the training panels of the learned detector) the draws widen: all eight
Hershey fonts, upright or italic; round, square, rounded-square and wide-rectangle buttons; brushed metal,
matt paint, dark glass or wood-grain plates; a specular highlight and a vignette over the lighting
gradient; stronger perspective and blur. ``box="button"`` gives the box of the push button alone (the
Sun Moon University annotation), ``box="unit"`` (default) plate and button together (the Pascal-VOC
photos' annotation); ``stretch_px`` resizes the result to a square of that side, as the YOLO export did.

Everything is drawn from the ``numpy.random.Generator`` passed in. No I/O.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError

FloatArray = NDArray[np.float64]

__all__ = ["render_panel", "render_panels"]

_FONTS = (cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_TRIPLEX)
_ALL_FONTS = (
    cv2.FONT_HERSHEY_SIMPLEX,
    cv2.FONT_HERSHEY_PLAIN,
    cv2.FONT_HERSHEY_DUPLEX,
    cv2.FONT_HERSHEY_COMPLEX,
    cv2.FONT_HERSHEY_TRIPLEX,
    cv2.FONT_HERSHEY_COMPLEX_SMALL,
    cv2.FONT_HERSHEY_SCRIPT_SIMPLEX,
    cv2.FONT_HERSHEY_SCRIPT_COMPLEX,
)
_SYMBOLS = [str(k) for k in range(1, 20)] + ["G", "L", "M", "P1", "P2", "B", "R", "-1", "LL", "FA"]


_VARIETY = [False]  # set for the duration of one render_panel(variety=True) call


def _grey(rng: np.random.Generator, lo: int, hi: int) -> tuple[int, int, int]:
    g = int(rng.integers(lo, hi))
    tint = rng.integers(-8, 9, 3)
    return tuple(int(np.clip(g + t, 0, 255)) for t in tint)  # type: ignore[return-value]


def _background(rng: np.random.Generator, h: int, w: int) -> NDArray[np.uint8]:
    if _VARIETY[0]:
        material = int(rng.integers(4))
        if material > 0:
            return _material(rng, h, w, material)
    base = float(rng.uniform(90, 200))
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    gx, gy = rng.uniform(-60, 60, 2)
    light = base + gx * (xx / w - 0.5) + gy * (yy / h - 0.5)
    brushed = cv2.GaussianBlur(
        rng.standard_normal((h, w)).astype(np.float32), (0, 0), sigmaX=float(rng.uniform(4, 25)), sigmaY=0.6
    )
    img = light + 25.0 * np.asarray(brushed, dtype=float) * rng.uniform(0.2, 1.0)
    tint = rng.uniform(-10, 10, 3)
    return np.clip(img[..., None] + tint[None, None, :], 0, 255).astype(np.uint8)


def _material(rng: np.random.Generator, h: int, w: int, material: int) -> NDArray[np.uint8]:
    """Matt paint (1), dark glass with a reflection band (2) or wood grain (3), under a light gradient."""
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    gx, gy = rng.uniform(-50, 50, 2)
    grad = gx * (xx / w - 0.5) + gy * (yy / h - 0.5)
    if material == 1:
        colour = rng.uniform(40, 230, 3)
        img = colour[None, None, :] + grad[..., None] + rng.normal(0, 2, (h, w, 1))
    elif material == 2:
        band = 60 * np.exp(-(((xx - rng.uniform(0, w)) + 0.5 * (yy - h / 2)) ** 2) / (2 * (0.1 * w) ** 2))
        img = rng.uniform(15, 50) + grad[..., None] * 0.4 + band[..., None] + np.zeros((h, w, 3))
    else:
        freq = rng.uniform(0.05, 0.2)
        grain = np.sin(freq * xx + 3 * np.sin(0.02 * yy + rng.uniform(0, 6))) * 18
        img = np.array([40, 90, 150])[None, None, :] * rng.uniform(0.6, 1.3) + (grain + grad)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _text(
    img: NDArray[np.uint8], s: str, box: FloatArray, colour: tuple[int, int, int], rng: np.random.Generator
) -> None:
    x0, y0, x1, y1 = box
    font = _FONTS[int(rng.integers(len(_FONTS)))]
    if _VARIETY[0]:
        font = _ALL_FONTS[int(rng.integers(len(_ALL_FONTS)))] | (cv2.FONT_ITALIC if rng.random() < 0.3 else 0)
    (tw, th), _ = cv2.getTextSize(s, font, 1.0, 2)
    scale = 0.6 * min((x1 - x0) / max(tw, 1), (y1 - y0) / max(th, 1))
    (tw, th), _ = cv2.getTextSize(s, font, scale, 2)
    org = (int((x0 + x1 - tw) / 2), int((y0 + y1 + th) / 2))
    cv2.putText(img, s, org, font, scale, colour, max(1, int(round(scale * 2))), cv2.LINE_AA)


def _button(
    img: NDArray[np.uint8], rng: np.random.Generator, style: dict, c: tuple[float, float], d: float, lit: bool
) -> None:
    cx, cy = c
    bezel, face = style["bezel"], ((40, 170, 255) if lit and style["lit_orange"] else style["face"])
    r = d / 2
    if style["round"]:
        cv2.circle(img, (int(cx), int(cy)), int(r), bezel, -1, cv2.LINE_AA)
        cv2.circle(img, (int(cx), int(cy)), int(r * style["inner"]), face, -1, cv2.LINE_AA)
        if style["ring"]:
            cv2.circle(img, (int(cx), int(cy)), int(r * style["inner"]), _grey(rng, 200, 255), 1, cv2.LINE_AA)
    else:
        ax = r * style.get("wide", 1.0)
        _rect(img, cx, cy, ax, r, bezel, style.get("rounded", 0.0))
        q = style["inner"]
        _rect(img, cx, cy, ax * q, r * q, face, style.get("rounded", 0.0))
    if style["symbol_on_button"]:
        q = r * style["inner"] * 0.8
        _text(img, str(rng.choice(_SYMBOLS)), np.array([cx - q, cy - q, cx + q, cy + q]), style["ink"], rng)
    if lit and not style["lit_orange"]:
        cv2.circle(img, (int(cx), int(cy)), max(int(r * 0.15), 1), (40, 40, 255), -1, cv2.LINE_AA)


def _rect(
    img: NDArray[np.uint8], cx: float, cy: float, ax: float, ay: float, colour: tuple, rounded: float
) -> None:
    """A filled rectangle of half sides ``ax, ay``, corners rounded by ``rounded`` of the shorter one."""
    rr = int(rounded * min(ax, ay))
    x0, y0, x1, y1 = int(cx - ax), int(cy - ay), int(cx + ax), int(cy + ay)
    if rr < 2:
        cv2.rectangle(img, (x0, y0), (x1, y1), colour, -1, cv2.LINE_AA)
        return
    cv2.rectangle(img, (x0 + rr, y0), (x1 - rr, y1), colour, -1, cv2.LINE_AA)
    cv2.rectangle(img, (x0, y0 + rr), (x1, y1 - rr), colour, -1, cv2.LINE_AA)
    for px, py in ((x0 + rr, y0 + rr), (x1 - rr, y0 + rr), (x0 + rr, y1 - rr), (x1 - rr, y1 - rr)):
        cv2.circle(img, (px, py), rr, colour, -1, cv2.LINE_AA)


def _style(rng: np.random.Generator) -> dict:
    dark_face = rng.random() < 0.3
    label = bool(rng.random() < 0.45)
    style = {
        "round": label or bool(rng.random() < 0.3),  # a label plate goes with a round button (ADA panels)
        "label": label,
        "inner": float(rng.uniform(0.6, 0.9)),
        "ring": bool(rng.random() < 0.5),
        "bezel": _grey(rng, 30, 230),
        "face": _grey(rng, 20, 70) if dark_face else _grey(rng, 150, 245),
        "ink": _grey(rng, 200, 255) if dark_face else _grey(rng, 10, 80),
        "symbol_on_button": bool(rng.random() < 0.75),
        "lit_orange": bool(rng.random() < 0.5),
        "plate": _grey(rng, 10, 60),
    }
    if _VARIETY[0] and not style["round"]:
        style["rounded"] = float(rng.choice([0.0, 0.3, 0.6]))
        style["wide"] = float(rng.choice([1.0, 1.0, 1.4, 1.8]))
    return style


def _distractors(img: NDArray[np.uint8], rng: np.random.Generator, d: float, buttons: FloatArray) -> None:
    """Draw 1-4 distractors, each kept only where it leaves every button box (plus 10%) untouched."""
    h, w = img.shape[:2]
    guard = np.zeros((h, w), dtype=bool)
    for x0, y0, x1, y1 in buttons:
        mx, my = 0.1 * (x1 - x0), 0.1 * (y1 - y0)
        guard[max(int(y0 - my), 0) : int(y1 + my) + 1, max(int(x0 - mx), 0) : int(x1 + mx) + 1] = True
    for _ in range(int(rng.integers(2, 7))):
        trial = img.copy()
        _one_distractor(trial, rng, d)
        if not np.any((trial != img).any(axis=2) & guard):
            img[...] = trial


def _one_distractor(img: NDArray[np.uint8], rng: np.random.Generator, d: float) -> None:
    h, w = img.shape[:2]
    kind = int(rng.integers(5))
    x, y = float(rng.uniform(0.05, 0.85) * w), float(rng.uniform(0.05, 0.9) * h)
    if kind == 0:  # a sign with text
        sw, sh = d * rng.uniform(2.0, 5.0), d * rng.uniform(0.5, 1.1)
        cv2.rectangle(img, (int(x), int(y)), (int(x + sw), int(y + sh)), _grey(rng, 150, 250), -1)
        word = "".join(rng.choice(list("ABCDEFGHLMNOPRST"), int(rng.integers(3, 9))))
        _text(img, word, np.array([x, y, x + sw, y + sh]), _grey(rng, 0, 60), rng)
    elif kind == 1:  # floor display, seven-segment digits
        dw, dh = d * rng.uniform(1.5, 3.0), d * rng.uniform(0.7, 1.2)
        cv2.rectangle(img, (int(x), int(y)), (int(x + dw), int(y + dh)), (25, 25, 25), -1)
        seg = (
            (40, int(rng.integers(150, 255)), 40)
            if rng.random() < 0.5
            else (40, 40, int(rng.integers(150, 255)))
        )
        for k in range(int(rng.integers(1, 3))):
            sx = x + dw * (0.55 + 0.2 * k)
            cv2.rectangle(
                img, (int(sx), int(y + 0.15 * dh)), (int(sx + 0.06 * dw), int(y + 0.85 * dh)), seg, -1
            )
    elif kind == 2:  # screws
        rr = max(int(d * rng.uniform(0.08, 0.2)), 2)
        cv2.circle(img, (int(x), int(y)), rr, _grey(rng, 40, 120), -1, cv2.LINE_AA)
        cv2.line(img, (int(x - rr), int(y)), (int(x + rr), int(y)), (20, 20, 20), 1)
    elif kind == 3:  # key switch: a metal disc with a dark slot
        rr = int(d * rng.uniform(0.35, 0.55))
        cv2.circle(img, (int(x), int(y)), rr, _grey(rng, 150, 230), -1, cv2.LINE_AA)
        cv2.circle(img, (int(x), int(y)), rr, _grey(rng, 40, 90), 2, cv2.LINE_AA)
        cv2.rectangle(
            img,
            (int(x - 0.12 * rr), int(y - 0.6 * rr)),
            (int(x + 0.12 * rr), int(y + 0.6 * rr)),
            (15, 15, 15),
            -1,
        )
    else:  # speaker grille
        gw = d * rng.uniform(1.5, 3.0)
        for k in range(int(rng.integers(4, 9))):
            yy = int(y + k * d * 0.12)
            cv2.line(img, (int(x), yy), (int(x + gw), yy), (20, 20, 20), max(1, int(d * 0.04)))


def render_panel(
    rng: np.random.Generator,
    *,
    size_px: int = 480,
    variety: bool = False,
    box: str = "unit",
    stretch_px: int | None = None,
) -> tuple[NDArray[np.uint8], FloatArray]:
    """One synthetic panel photo (H, W, 3) BGR ``uint8`` and its button boxes (N, 4) ``(x0, y0, x1, y1)``.

    ``variety``, ``box`` and ``stretch_px``: module docstring.
    """
    if box not in ("unit", "button"):
        raise ConfigError(f"box ({box!r}) must be 'unit' or 'button'")
    _VARIETY[0] = variety
    try:
        img, b = _draw_panel(rng, size_px, box)
        img, b = _warp(img, b, rng, 0.1 if variety else 0.06)
        img = _degrade(img, rng, 2.5 if variety else 1.8)
    finally:
        _VARIETY[0] = False
    if stretch_px is not None:
        h, w = img.shape[:2]
        img = np.asarray(cv2.resize(img, (stretch_px, stretch_px), interpolation=cv2.INTER_AREA), np.uint8)
        b = b * np.array([stretch_px / w, stretch_px / h, stretch_px / w, stretch_px / h])
    return img, b


def _draw_panel(rng: np.random.Generator, size_px: int, box: str) -> tuple[NDArray[np.uint8], FloatArray]:
    aspect = float(rng.uniform(0.5, 1.3))
    h, w = (size_px, int(size_px * aspect)) if aspect < 1 else (int(size_px / aspect), size_px)
    img = _background(rng, h, w)
    style = _style(rng)
    wide = style.get("wide", 1.0)
    rows, cols = int(rng.integers(2, 8)), int(rng.integers(1, 4))
    unit_w_d = float(rng.uniform(1.9, 2.6)) if style["label"] else wide
    d = float(
        min(0.8 * h / (rows * rng.uniform(1.3, 1.8)), 0.8 * w / (cols * unit_w_d * rng.uniform(1.2, 1.7)))
    )
    d = max(d, 14.0)
    pitch_y, pitch_x = d * rng.uniform(1.25, 1.8), d * unit_w_d * rng.uniform(1.15, 1.6)
    x_start = rng.uniform(0.05, 0.95) * max(w - cols * pitch_x, 1.0)
    y_start = rng.uniform(0.05, 0.95) * max(h - rows * pitch_y, 1.0)
    lit_k = int(rng.integers(-1, rows * cols))
    boxes = []
    for k in range(rows * cols):
        r, c = divmod(k, cols)
        ux0 = x_start + c * pitch_x + 0.5 * (pitch_x - d * unit_w_d)
        uy0 = y_start + r * pitch_y + 0.5 * (pitch_y - d)
        bx = ux0 + d * unit_w_d - d * wide / 2
        if style["label"]:
            pw = d * (unit_w_d - 1.0) - d * 0.1
            cv2.rectangle(
                img,
                (int(ux0), int(uy0 + 0.05 * d)),
                (int(ux0 + pw), int(uy0 + 0.95 * d)),
                style["plate"],
                -1,
                cv2.LINE_AA,
            )
            _text(
                img,
                str(rng.choice(_SYMBOLS)),
                np.array([ux0, uy0 + 0.05 * d, ux0 + pw, uy0 + 0.7 * d]),
                style["ink"] if style["ink"][0] > 128 else (235, 235, 235),
                rng,
            )
        _button(img, rng, style, (bx, uy0 + d / 2), d, k == lit_k)
        left = ux0 if box == "unit" else bx - d * wide / 2
        boxes.append([left, uy0, ux0 + d * unit_w_d, uy0 + d])
    b = np.asarray(boxes, dtype=float)
    _distractors(img, rng, d, b)
    if _VARIETY[0]:
        img = _lighting(img, rng)
    return img, b


def _lighting(img: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """A specular highlight (a bright Gaussian blob) and a vignette over the whole panel."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    sig = rng.uniform(0.1, 0.4) * max(h, w)
    spec = rng.uniform(0, 90) * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sig**2))
    r2 = ((xx / w - 0.5) ** 2 + (yy / h - 0.5) ** 2) / 0.5
    vignette = 1.0 - rng.uniform(0, 0.5) * r2
    out = img.astype(float) * vignette[..., None] + spec[..., None]
    return np.clip(out, 0, 255).astype(np.uint8)


def _warp(
    img: NDArray[np.uint8], boxes: FloatArray, rng: np.random.Generator, jitter: float = 0.06
) -> tuple[NDArray[np.uint8], FloatArray]:
    h, w = img.shape[:2]
    src = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float32)
    jit = rng.uniform(-jitter, jitter, (4, 2)) * np.array([w, h])
    dst = (src + jit).astype(np.float32)
    H = cv2.getPerspectiveTransform(src, dst)
    out = cv2.warpPerspective(img, H, (w, h), borderMode=cv2.BORDER_REFLECT)
    corners = np.stack([boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [2, 3]], boxes[:, [0, 3]]], axis=1)
    p = cv2.perspectiveTransform(corners.reshape(-1, 1, 2).astype(np.float32), H).reshape(-1, 4, 2)
    nb = np.column_stack([p[..., 0].min(1), p[..., 1].min(1), p[..., 0].max(1), p[..., 1].max(1)])
    return np.asarray(out, dtype=np.uint8), nb.astype(float)


def _degrade(img: NDArray[np.uint8], rng: np.random.Generator, max_blur: float = 1.8) -> NDArray[np.uint8]:
    s = float(rng.uniform(0.0, max_blur))
    f = cv2.GaussianBlur(img, (0, 0), s).astype(float) if s > 0.3 else img.astype(float)
    f = f + rng.normal(0.0, rng.uniform(1.0, 6.0), f.shape)
    out = np.clip(f, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(40, 95))])
    return np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR), dtype=np.uint8) if ok else out


def render_panels(
    n: int, rng: np.random.Generator, *, size_px: int = 480, **kwargs: object
) -> list[tuple[NDArray[np.uint8], FloatArray]]:
    """``n`` panels from :func:`render_panel` (keyword arguments passed on)."""
    return [render_panel(rng, size_px=size_px, **kwargs) for _ in range(n)]  # type: ignore[arg-type]
