"""Loader for YOLO detection splits of elevator-panel photos, and a loader that takes either layout.

A YOLO split folder (as ``$VISNAV_DATA/elevator_buttons_sunmoon/train`` or ``valid``, its SOURCE.md)::

    <dir>/images/<stem>.jpg      photos (also .jpeg, .png, .bmp)
    <dir>/labels/<stem>.txt      one line per box: ``class cx cy w h``, normalised to [0, 1]
    <dir>/data.yaml or <dir>/../data.yaml     ``names``: the class names (a list or an index map)

A photo without a label file has no boxes. Boxes are returned in pixels of the image file,
``(x_min, y_min, x_max, y_max)`` (``x`` = column), so the image size is read from the file.

**Class mapping to "button"** (:data:`NON_BUTTON_CLASSES`): the Sun Moon University export labels each
box with the text printed on it (``'1'``, ``'B1'``, ``'open'``, ``'alarm'``, ``'text_open door'``) or
with ``'blur'`` / ``'empty'`` / ``'unknown'`` for a button whose label is unreadable, absent or a symbol;
all of these are pressable buttons. The classes that are not buttons are the floor display (``led``),
key switches (``keyhole``, ``bt_keyhole``, ``key``), toggle switches (``switch``, ``bt_switch``), the
intercom (``speaker``) and lamps (``indicator``). The decision was made on the training split's crops.
Other YOLO folders with a class literally named ``button`` map that class alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from visnav.datasets.elevator_buttons import AnnotatedImage, load_elevator_buttons
from visnav.errors import DataFormatError, DataNotFoundError

__all__ = [
    "NON_BUTTON_CLASSES",
    "button_class_ids",
    "find_data_yaml",
    "is_yolo_folder",
    "load_button_photos",
    "load_yolo_names",
    "load_yolo_split",
    "training_data_attribution",
    "button_classes_note",
]

NON_BUTTON_CLASSES = frozenset(
    {"led", "keyhole", "bt_keyhole", "key", "switch", "bt_switch", "speaker", "indicator"}
)
_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def find_data_yaml(folder: str | Path) -> Path:
    """``folder/data.yaml`` or ``folder/../data.yaml``; a one-line error when neither exists."""
    root = Path(folder)
    for p in (root / "data.yaml", root.parent / "data.yaml"):
        if p.is_file():
            return p
    raise DataNotFoundError(f"{root}: no data.yaml in the folder or its parent (YOLO class names)")


def load_yolo_names(yaml_path: str | Path) -> tuple[str, ...]:
    """The class names of a YOLO ``data.yaml`` (``names`` as a list or as an ``{index: name}`` map)."""
    path = Path(yaml_path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        raise DataFormatError(path, f"not valid YAML ({str(exc).splitlines()[0]})", line=line) from None
    names = doc.get("names") if isinstance(doc, dict) else None
    if isinstance(names, dict):
        try:
            names = [names[k] for k in sorted(names, key=int)]
        except (TypeError, ValueError):
            raise DataFormatError(path, "'names' map keys must be class indices 0..N-1") from None
    if not isinstance(names, list) or not names:
        raise DataFormatError(path, "missing field 'names' (a list of class names)")
    nc = doc.get("nc")
    if nc is not None and nc != len(names):
        raise DataFormatError(path, f"field 'nc' ({nc!r}) disagrees with the {len(names)} entries of 'names'")
    return tuple(str(n) for n in names)


def training_data_attribution(folder: str | Path) -> str:
    """Who to credit for weights trained on the photos of ``folder`` (written into the model file).

    A Roboflow export (a ``roboflow:`` block with ``workspace``, ``project`` and ``license`` in the
    ``data.yaml`` of the folder or its parent) is credited as Roboflow Universe asks: for
    ``elevator_buttons_sunmoon``, "Sun Moon University, Elevator Button Recognition, Roboflow Universe
    (CC BY 4.0)". Any other folder records only where the photos came from: their licence is not known
    here, and it is theirs, not the Sun Moon photos', that governs the weights.
    """
    root = Path(folder)
    credit = _roboflow_credit(root / "data.yaml") or _roboflow_credit(root.parent / "data.yaml")
    where = f"{root.resolve().parent.name}/{root.resolve().name}"
    return credit or f"the annotated photos of {where}/ (their licence, not recorded there, applies)"


def _roboflow_credit(path: Path) -> str | None:
    """The Roboflow Universe credit of a ``data.yaml``'s ``roboflow:`` block; ``None`` without one."""
    if not path.is_file():
        return None
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError):
        return None
    rf = doc.get("roboflow") if isinstance(doc, dict) else None
    fields = ("workspace", "project", "license")
    if not isinstance(rf, dict) or not all(isinstance(rf.get(k), str) for k in fields):
        return None
    workspace, project = (rf[k].replace("-", " ").replace("_", " ").title() for k in ("workspace", "project"))
    return f"{workspace}, {project}, Roboflow Universe ({rf['license']})"


def button_classes_note(folder: str | Path) -> str:
    """Which annotations of ``folder`` count as buttons, in words (written into the model file)."""
    if not is_yolo_folder(folder):
        return "Pascal-VOC objects named 'button'"
    names = load_yolo_names(find_data_yaml(folder))
    if "button" in names:
        return "the YOLO class 'button'"
    return "every YOLO class but " + ", ".join(sorted(NON_BUTTON_CLASSES))


def button_class_ids(names: tuple[str, ...]) -> frozenset[int]:
    """Indices of the classes that count as "button" (module docstring)."""
    if "button" in names:
        return frozenset({names.index("button")})
    return frozenset(i for i, n in enumerate(names) if n not in NON_BUTTON_CLASSES)


def is_yolo_folder(folder: str | Path) -> bool:
    """Whether ``folder`` has the YOLO split layout (``images/`` and ``labels/`` side by side)."""
    root = Path(folder)
    return (root / "images").is_dir() and (root / "labels").is_dir()


def _read_labels(
    path: Path, n_classes: int, button_ids: frozenset[int], width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    keep, other = [], []
    for k, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) != 5:
            raise DataFormatError(path, f"expected 'class cx cy w h', got {len(parts)} fields", line=k)
        try:
            cls = int(parts[0])
            cx, cy, w, h = (float(v) for v in parts[1:])
        except ValueError:
            raise DataFormatError(path, f"not numbers: {raw.strip()!r}", line=k) from None
        vals = np.array([cx, cy, w, h])
        if not (0 <= cls < n_classes):
            raise DataFormatError(path, f"class {cls} is not in data.yaml's {n_classes} names", line=k)
        if not np.all(np.isfinite(vals)) or np.any(vals < 0) or np.any(vals > 1) or w <= 0 or h <= 0:
            raise DataFormatError(path, f"box {raw.strip()!r} must be normalised to [0, 1], w, h > 0", line=k)
        box = [(cx - w / 2) * width, (cy - h / 2) * height, (cx + w / 2) * width, (cy + h / 2) * height]
        (keep if cls in button_ids else other).append(box)
    return np.asarray(keep, float).reshape(-1, 4), np.asarray(other, float).reshape(-1, 4)


def _image_size(path: Path) -> tuple[int, int]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataFormatError(path, "not a readable image (OpenCV could not decode it)")
    return int(img.shape[1]), int(img.shape[0])


def load_yolo_split(folder: str | Path, names: tuple[str, ...] | None = None) -> list[AnnotatedImage]:
    """Every photo of a YOLO split folder with its "button" boxes [px], sorted by file name.

    ``names`` defaults to the ``data.yaml`` of the folder or its parent. Errors name the file and line.
    """
    root = Path(folder)
    if not root.is_dir():
        raise DataNotFoundError(f"folder {root} not found")
    if not is_yolo_folder(root):
        raise DataFormatError(root, "not a YOLO split folder (expected images/ and labels/ inside)")
    names = names if names is not None else load_yolo_names(find_data_yaml(root))
    ids = button_class_ids(names)
    photos = sorted(p for p in (root / "images").iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
    if not photos:
        raise DataFormatError(root / "images", "no photo (.jpg, .jpeg, .png, .bmp) found")
    out = []
    for p in photos:
        width, height = _image_size(p)
        label = root / "labels" / (p.stem + ".txt")
        boxes, other = (
            _read_labels(label, len(names), ids, width, height)
            if label.is_file()
            else (np.empty((0, 4)), np.empty((0, 4)))
        )
        out.append(AnnotatedImage(p, width, height, boxes, ("button",) * boxes.shape[0], other))
    return out


def load_button_photos(folder: str | Path) -> list[AnnotatedImage]:
    """Annotated panel photos of either layout: a YOLO split folder or a Pascal-VOC folder."""
    root = Path(folder)
    if not root.is_dir():
        raise DataNotFoundError(f"folder {root} not found")
    return load_yolo_split(root) if is_yolo_folder(root) else load_elevator_buttons(root)
