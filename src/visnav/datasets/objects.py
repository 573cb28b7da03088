"""The user's objects: a folder of photos that becomes the SIFT object database of the recogniser.

Layout (what ``visnav objects add`` writes and ``visnav slam --objects`` reads)::

    DIR/objects.json        {"format": "visnav-objects", "version": 1,
                             "objects": [{"id": 0, "name": "astronaut", "photos": ["astronaut/0.png"]}, ...]}
    DIR/<name>/<k>.png      the photos, grey, as given (one object may have several)

Each photo shows the object filling the frame (cropped to it); its centre point (the bearing the robot
measures, seed 001 Sec. 2.2) is the photo's centre. Ids are given in the order the objects are added,
from 0. :func:`load_object_database` builds :class:`~visnav.vision.recognition.ObjectDatabase` from the
photos, with its generated views (scales and the tilted views of ASIFT).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.io import atomic_write_bytes, save_json
from visnav.vision.recognition import ObjectDatabase

__all__ = ["ObjectEntry", "add_object", "list_objects", "load_object_database", "read_photo"]

INDEX = "objects.json"
_FORMAT = "visnav-objects"


@dataclass(frozen=True)
class ObjectEntry:
    """One object of the folder: ``object_id``, ``name`` and its photos (paths inside the folder)."""

    object_id: int
    name: str
    photos: tuple[Path, ...]


def read_photo(path: str | Path) -> NDArray[np.uint8]:
    """A photo as a grey uint8 image; DataFormatError naming the file when it is not an image."""
    p = Path(path)
    if not p.is_file():
        raise DataNotFoundError(f"photo {p}: not found")
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DataFormatError(p, "not a readable image (PNG, JPEG, ...)")
    return np.asarray(img, dtype=np.uint8)


def _check_name(name: str) -> str:
    if not name or name.startswith(".") or any(c in name for c in "/\\\0") or name != name.strip():
        raise ConfigError(f"NAME ({name!r}) must be a plain name (no slashes, not starting with '.')")
    return name


def _read_index(folder: Path) -> list[dict[str, Any]]:
    index = folder / INDEX
    if not index.is_file():
        raise DataNotFoundError(
            f"--db {folder}: no {INDEX} (not an object folder; `visnav objects add` makes one)"
        )
    try:
        data = json.loads(index.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataFormatError(index, f"not valid JSON ({exc})") from None
    if (
        not isinstance(data, dict)
        or data.get("format") != _FORMAT
        or not isinstance(data.get("objects"), list)
    ):
        raise DataFormatError(index, f'expected {{"format": "{_FORMAT}", "objects": [...]}}')
    for k, obj in enumerate(data["objects"]):
        if not (
            isinstance(obj, dict)
            and isinstance(obj.get("id"), int)
            and isinstance(obj.get("name"), str)
            and isinstance(obj.get("photos"), list)
            and obj["photos"]
        ):
            raise DataFormatError(
                index, f"objects[{k}] needs an integer id, a name and a non-empty photos list"
            )
    return data["objects"]


def list_objects(folder: str | Path) -> list[ObjectEntry]:
    """The objects of a folder, in id order."""
    f = Path(folder)
    if not f.is_dir():
        raise DataNotFoundError(f"--db {f}: not found (object folder)")
    rows = _read_index(f)
    return sorted(
        (ObjectEntry(int(r["id"]), str(r["name"]), tuple(f / str(p) for p in r["photos"])) for r in rows),
        key=lambda e: e.object_id,
    )


def add_object(folder: str | Path, name: str, photos: list[NDArray[np.uint8]]) -> ObjectEntry:
    """Add ``photos`` (grey uint8 images) of the object ``name`` to ``folder`` (created when missing).

    A new name gets the next id; photos of a name already there are appended to it. Every photo must
    give SIFT keypoints (checked by building its database entry) before anything is written.
    """
    f = Path(folder)
    _check_name(name)
    if not photos:
        raise ConfigError("give at least one PHOTO")
    rows = _read_index(f) if (f / INDEX).exists() else []
    for img in photos:  # fails on a photo too plain or too small to recognise
        ObjectDatabase().add(0, img, _centre(img))
    entry = next((r for r in rows if r["name"] == name), None)
    if entry is None:
        entry = {"id": max((int(r["id"]) for r in rows), default=-1) + 1, "name": name, "photos": []}
        rows.append(entry)
    start = len(entry["photos"])
    for k, img in enumerate(photos, start=start):
        rel = f"{name}/{k}.png"
        ok, png = cv2.imencode(".png", img)
        if not ok:
            raise ConfigError(f"could not encode the photo of {name!r} as PNG")
        atomic_write_bytes(f / rel, png.tobytes())
        entry["photos"].append(rel)
    save_json(f / INDEX, {"format": _FORMAT, "version": 1, "objects": rows})
    return ObjectEntry(int(entry["id"]), name, tuple(f / p for p in entry["photos"]))


def _centre(image: NDArray[np.uint8]) -> NDArray[np.float64]:
    """The photo's centre ``(x, y)`` [px] (pixel centres at integer coordinates)."""
    h, w = image.shape[:2]
    return np.array([0.5 * (w - 1), 0.5 * (h - 1)])


def load_object_database(folder: str | Path, **database_params: Any) -> tuple[ObjectDatabase, dict[int, str]]:
    """The :class:`ObjectDatabase` of a folder's photos (each photo centred on its object) and the names.

    ``database_params`` go to :class:`ObjectDatabase` (its defaults otherwise).
    """
    entries = list_objects(folder)
    if not entries:
        raise DataFormatError(Path(folder) / INDEX, "holds no object")
    db = ObjectDatabase(**database_params)
    for e in entries:
        for k, photo in enumerate(e.photos):
            img = read_photo(photo)
            db.add(e.object_id, img, _centre(img), another_photo=k > 0)
    return db, {e.object_id: e.name for e in entries}
