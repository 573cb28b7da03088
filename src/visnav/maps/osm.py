"""Import an OpenStreetMap XML extract (``.osm``) as a :class:`~visnav.maps.rough_map.RoughMap`.

What becomes what:

* **Buildings**: closed ways tagged ``building=*`` (not ``no``; ``building:part`` ways are parts of an
  outline and are left out) and ``type=multipolygon`` relations tagged ``building=*``, whose ``outer``
  member ways are joined end to end into rings (each closed outer ring is one building; ``inner`` rings,
  courtyards, are dropped: the rough map holds outlines, and a courtyard wall is never seen from the
  street). Consecutive repeated nodes are removed and vertices within ``simplify_m`` of the chord of their
  neighbours are dropped (OSM outlines often carry many nearly collinear nodes, which would make walls of
  a few centimetres). Outlines that are degenerate (fewer than 3 vertices or no area after that) or
  self-intersecting are skipped and listed in ``metadata["skipped"]``.
* **Heights** (``height_m``): the ``height`` (or ``building:height``) tag in metres (``"12"``,
  ``"12 m"``, ``"40 ft"``/``40'``), else ``building:levels`` x ``level_height_m`` (3 m), else
  ``default_height_m`` (9 m, three storeys). ``height_source`` records which, and ``sigma_height_m`` is
  1 m for a tagged height, 2 m for one from levels, 5 m for the default.
* **Uncertainty per building** (the map's own error model, documented here so a user can change it):
  ``sigma_position_m`` (default 1.5 m: outlines traced from aerial imagery are offset by 1-3 m),
  ``sigma_vertex_m`` (0.5 m, each vertex independently) and the orientation std of the outline's
  least-squares rotation about its centroid under that vertex noise plus a floor for the imagery's own
  rotation: ``sigma_phi = sqrt(sigma_rot0^2 + sigma_vertex^2 / sum_i |p_i - c|^2)``
  (``sigma_rot0`` = 1 deg), so a small hut is less sure of its orientation than a long block.
* **Streets**: ways tagged ``highway=*`` of a drivable class (:data:`DRIVABLE`) as
  :class:`~visnav.maps.rough_map.Street` centre lines (``oneway`` kept), the routes a robot may drive.
* **Projection**: (lon, lat) to local east/north metres by a transverse Mercator projection on WGS 84
  about ``origin_latlon`` (default: the centre of the file's ``<bounds>``, else of its nodes), done by
  pyproj (the optional ``geo`` extra); the PROJ string is stored in the map (``projection``) so GPS
  fixes can be projected the same way (:func:`lonlat_projector`).
* **Licence**: the map carries ``attribution`` "(c) OpenStreetMap contributors, ODbL 1.0" and
  ``license`` "ODbL-1.0"; every plot of the map shows the attribution.

Errors (:class:`~visnav.errors.DataFormatError`, one line naming the file and, where known, the line or
the element): malformed or truncated XML, a root that is not ``<osm>``, a node without valid
coordinates, a building or street way referring to a node that is not in the file, a file with no
usable building (an empty area).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError, check_non_negative
from visnav.maps.rough_map import Building, RoughMap, Street, polygon_area, polygon_is_simple

FloatArray = NDArray[np.float64]

__all__ = ["DRIVABLE", "OSM_ATTRIBUTION", "OsmImportOptions", "lonlat_projector", "read_osm"]

OSM_ATTRIBUTION = "(c) OpenStreetMap contributors, ODbL 1.0"
OSM_LICENSE = "ODbL-1.0"

#: ``highway=*`` values kept as drivable streets.
DRIVABLE = frozenset(
    {
        "motorway", "trunk", "primary", "secondary", "tertiary", "unclassified", "residential",
        "service", "living_street", "road", "motorway_link", "trunk_link", "primary_link",
        "secondary_link", "tertiary_link",
    }
)  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class OsmImportOptions:
    """The documented defaults of the import (see the module docstring)."""

    sigma_position_m: float = 1.5
    sigma_vertex_m: float = 0.5
    sigma_rotation_floor_deg: float = 1.0
    default_height_m: float = 9.0
    level_height_m: float = 3.0
    simplify_m: float = 0.2

    def __post_init__(self) -> None:
        for name in ("sigma_position_m", "sigma_vertex_m", "sigma_rotation_floor_deg", "simplify_m"):
            check_non_negative(name, getattr(self, name))
        for name in ("default_height_m", "level_height_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} ({getattr(self, name)!r}) must be > 0")


def lonlat_projector(origin_latlon: tuple[float, float]) -> tuple[Callable[[FloatArray], FloatArray], str]:
    """``(f, proj)``: ``f`` maps ``(N, 2)`` (lon, lat) degrees to local east/north metres by the transverse
    Mercator projection about ``origin_latlon``; ``proj`` is its PROJ string."""
    try:
        from pyproj import Transformer
    except ImportError:  # pragma: no cover - the geo extra is part of dev
        raise ConfigError("importing OpenStreetMap needs pyproj: pip install 'visnav[geo]'") from None
    lat0, lon0 = origin_latlon
    if not (abs(lat0) <= 90 and abs(lon0) <= 180):
        raise ConfigError(
            f"--origin ({lat0}, {lon0}) must be a latitude in [-90, 90] and a longitude in [-180, 180]"
        )
    proj = f"+proj=tmerc +lat_0={lat0:.10f} +lon_0={lon0:.10f} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"
    tr = Transformer.from_crs("EPSG:4326", proj, always_xy=True)

    def f(lonlat: FloatArray) -> FloatArray:
        ll = np.atleast_2d(np.asarray(lonlat, dtype=float))
        x, y = tr.transform(ll[:, 0], ll[:, 1])
        return np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])

    return f, proj


_NUMBER = re.compile(r"^\s*([0-9]+(?:[.,][0-9]+)?)\s*(m|meters?|metres?|ft|feet|')?\s*$", re.IGNORECASE)


def _tag_height(text: str) -> float | None:
    m = _NUMBER.match(text or "")
    if m is None:
        return None
    value = float(m.group(1).replace(",", "."))
    unit = (m.group(2) or "m").lower()
    if unit in ("ft", "feet", "'"):
        value *= 0.3048
    return value if value > 0 else None


def _height(tags: dict[str, str], opt: OsmImportOptions) -> tuple[float, str, float]:
    """``(height_m, source, sigma_m)`` of a building's tags (see the module docstring)."""
    for key in ("height", "building:height"):
        h = _tag_height(tags.get(key, ""))
        if h is not None:
            return h, "height", 1.0
    levels = _tag_height(tags.get("building:levels", ""))
    if levels is not None:
        return levels * opt.level_height_m, "levels", 2.0
    return opt.default_height_m, "default", 5.0


def _simplify(xy: FloatArray, tol_m: float) -> FloatArray:
    """Drop repeated vertices, then (repeatedly) the vertex closest to its neighbours' chord while that
    distance is below ``tol_m``."""
    keep = np.ones(len(xy), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(xy, axis=0)) > 1e-9, axis=1)
    p = xy[keep]
    if len(p) > 1 and np.allclose(p[0], p[-1]):
        p = p[:-1]
    while len(p) > 3:
        a, c = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
        chord = c - a
        n = np.hypot(chord[:, 0], chord[:, 1])
        cross = np.abs(chord[:, 0] * (p[:, 1] - a[:, 1]) - chord[:, 1] * (p[:, 0] - a[:, 0]))
        dist = np.where(n > 1e-9, cross / np.where(n > 1e-9, n, 1.0), np.hypot(*(p - a).T))
        k = int(np.argmin(dist))
        if dist[k] >= tol_m:
            break
        p = np.delete(p, k, axis=0)
    return p


def _join_rings(ways: list[list[str]]) -> tuple[list[list[str]], int]:
    """Join member ways (node-id lists) end to end into closed rings; returns the rings and how many
    pieces could not be closed."""
    pieces = [list(w) for w in ways if len(w) >= 2]
    rings: list[list[str]] = []
    open_left = 0
    while pieces:
        ring = pieces.pop(0)
        while ring[0] != ring[-1]:
            for k, w in enumerate(pieces):
                if w[0] == ring[-1]:
                    ring += w[1:]
                elif w[-1] == ring[-1]:
                    ring += w[::-1][1:]
                else:
                    continue
                pieces.pop(k)
                break
            else:
                open_left += 1
                break
        else:
            rings.append(ring)
    return rings, open_left


def _parse(path: Path) -> ET.Element:
    if not path.is_file():
        raise DataNotFoundError(
            f"OSM file {path} does not exist"
            if not path.is_dir()
            else f"OSM file {path} is a directory, not a file"
        )
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        what = "truncated" if "no element found" in str(exc) or "unclosed token" in str(exc) else "malformed"
        raise DataFormatError(path, f"not valid OSM XML ({what}): {exc}", line=exc.position[0]) from None
    except UnicodeDecodeError:
        raise DataFormatError(path, "not a UTF-8 XML file") from None
    if root.tag != "osm":
        raise DataFormatError(path, f"root element is <{root.tag}>, expected <osm>")
    return root


def _nodes(path: Path, root: ET.Element) -> dict[str, tuple[float, float]]:
    nodes: dict[str, tuple[float, float]] = {}
    for nd in root.iter("node"):
        nid = nd.attrib.get("id", "?")
        try:
            lat, lon = float(nd.attrib["lat"]), float(nd.attrib["lon"])
        except (KeyError, ValueError):
            raise DataFormatError(path, f"node {nid}: missing or bad lat/lon") from None
        if not (abs(lat) <= 90 and abs(lon) <= 180):
            raise DataFormatError(path, f"node {nid}: lat/lon ({lat}, {lon}) out of range")
        nodes[nid] = (lon, lat)
    return nodes


def _tags(el: ET.Element) -> dict[str, str]:
    return {t.attrib.get("k", ""): t.attrib.get("v", "") for t in el.findall("tag")}


def _origin(root: ET.Element, lonlat: FloatArray) -> tuple[float, float]:
    b = root.find("bounds")
    if b is not None:
        try:
            lat = 0.5 * (float(b.attrib["minlat"]) + float(b.attrib["maxlat"]))
            lon = 0.5 * (float(b.attrib["minlon"]) + float(b.attrib["maxlon"]))
            return lat, lon
        except (KeyError, ValueError):
            pass
    mid = 0.5 * (lonlat.min(axis=0) + lonlat.max(axis=0))
    return float(mid[1]), float(mid[0])


def _outlines(
    path: Path, root: ET.Element, nodes: dict[str, tuple[float, float]]
) -> tuple[list[tuple[str, list[str], dict[str, str]]], list[str]]:
    """``(id, node ids of the closed ring without the repeated end, tags)`` of every building outline."""
    ways = {w.attrib.get("id", "?"): w for w in root.iter("way")}
    out: list[tuple[str, list[str], dict[str, str]]] = []
    skipped: list[str] = []
    for wid, way in ways.items():
        tags = _tags(way)
        if tags.get("building", "no") == "no":
            continue
        refs = [nd.attrib.get("ref", "") for nd in way.findall("nd")]
        missing = [r for r in refs if r not in nodes]
        if missing:
            raise DataFormatError(path, f"way {wid}: references node {missing[0]}, which is not in the file")
        if len(refs) < 4 or refs[0] != refs[-1]:
            skipped.append(f"way {wid}: not closed")
            continue
        out.append((f"way/{wid}", refs[:-1], tags))
    for rel in root.iter("relation"):
        tags = _tags(rel)
        rid = rel.attrib.get("id", "?")
        if tags.get("type") != "multipolygon" or tags.get("building", "no") == "no":
            continue
        outer = [
            m.attrib.get("ref", "")
            for m in rel.findall("member")
            if m.attrib.get("type") == "way" and m.attrib.get("role", "outer") in ("outer", "")
        ]
        absent = [r for r in outer if r not in ways]
        members = []
        for r in outer:
            if r in ways:
                refs = [nd.attrib.get("ref", "") for nd in ways[r].findall("nd")]
                if any(x not in nodes for x in refs):
                    raise DataFormatError(
                        path, f"way {r} (outer of relation {rid}): references a node that is not in the file"
                    )
                members.append(refs)
        rings, n_open = _join_rings(members)
        if absent or n_open:
            skipped.append(
                f"relation {rid}: {len(absent)} outer ways not in the extract"
                + (f", {n_open} ring(s) left open" if n_open else "")
            )
        for k, ring in enumerate(rings):
            rtags = dict(tags)
            if len(rings) == 1:
                out.append((f"relation/{rid}", ring[:-1], rtags))
            else:
                out.append((f"relation/{rid}#{k}", ring[:-1], rtags))
    return out, skipped


def _streets(
    path: Path, root: ET.Element, nodes: dict[str, tuple[float, float]]
) -> list[tuple[str, list[str], dict[str, str]]]:
    out = []
    for way in root.iter("way"):
        tags = _tags(way)
        if tags.get("highway") not in DRIVABLE or tags.get("area") == "yes":
            continue
        wid = way.attrib.get("id", "?")
        refs = [nd.attrib.get("ref", "") for nd in way.findall("nd")]
        missing = [r for r in refs if r not in nodes]
        if missing:
            raise DataFormatError(path, f"way {wid}: references node {missing[0]}, which is not in the file")
        if len(refs) >= 2:
            out.append((f"way/{wid}", refs, tags))
    return out


def _building(bid: str, xy: FloatArray, tags: dict[str, str], opt: OsmImportOptions) -> Building:
    if polygon_area(xy) < 0:
        xy = xy[::-1].copy()
    h, source, sigma_h = _height(tags, opt)
    c = xy.mean(axis=0)
    r2 = float(np.sum((xy - c) ** 2))
    sig_phi = np.sqrt(np.deg2rad(opt.sigma_rotation_floor_deg) ** 2 + opt.sigma_vertex_m**2 / max(r2, 1e-6))
    return Building(
        building_id=bid,
        polygon_xy=np.ascontiguousarray(xy),
        name=tags.get("name", ""),
        height_m=h,
        sigma_position_m=opt.sigma_position_m,
        sigma_orientation_rad=float(sig_phi),
        sigma_vertex_m=np.full(len(xy), opt.sigma_vertex_m),
        height_source=source,
        sigma_height_m=sigma_h,
    )


def read_osm(
    path: str | Path,
    *,
    origin_latlon: tuple[float, float] | None = None,
    options: OsmImportOptions | None = None,
    sigma_position_m: float | None = None,
    sigma_vertex_m: float | None = None,
    default_height_m: float | None = None,
) -> RoughMap:
    """Read an OSM XML extract as a rough map in local metres (see the module docstring).

    The keyword shortcuts override the matching field of ``options``.
    """
    opt = options or OsmImportOptions()
    over: dict[str, Any] = {
        k: v
        for k, v in (
            ("sigma_position_m", sigma_position_m),
            ("sigma_vertex_m", sigma_vertex_m),
            ("default_height_m", default_height_m),
        )
        if v is not None
    }
    if over:
        opt = OsmImportOptions(**{**opt.__dict__, **over})

    path = Path(path)
    root = _parse(path)
    nodes = _nodes(path, root)
    outlines, skipped = _outlines(path, root, nodes)
    if not outlines:
        raise DataFormatError(
            path, "no building outline (closed way or multipolygon tagged building=*) in this area"
        )
    used = np.array([nodes[r] for _, refs, _ in outlines for r in refs])
    origin = origin_latlon if origin_latlon is not None else _origin(root, used)
    project, proj = lonlat_projector(origin)
    buildings = []
    for bid, refs, tags in outlines:
        xy = _simplify(project(np.array([nodes[r] for r in refs])), opt.simplify_m)
        if len(xy) < 3 or abs(polygon_area(xy)) < 1.0:
            skipped.append(f"{bid}: no area after removing repeated and collinear nodes")
            continue
        if not polygon_is_simple(xy):
            skipped.append(f"{bid}: self-intersecting outline")
            continue
        buildings.append(_building(bid, xy, tags, opt))
    if not buildings:
        raise DataFormatError(path, "no usable building outline in this area (all were degenerate)")
    streets = []
    for sid, refs, tags in _streets(path, root, nodes):
        line = project(np.array([nodes[r] for r in refs]))
        keep = np.ones(len(line), dtype=bool)
        keep[1:] = np.hypot(*np.diff(line, axis=0).T) > 1e-6
        if keep.sum() >= 2:
            streets.append(
                Street(
                    street_id=sid,
                    line_xy=line[keep],
                    highway=tags.get("highway", ""),
                    name=tags.get("name", ""),
                    oneway=tags.get("oneway") in ("yes", "1", "true"),
                )
            )
    return RoughMap(
        tuple(buildings),
        None,
        None,
        path.stem,
        (float(origin[1]), float(origin[0])),
        str(path),
        {
            "skipped": skipped,
            "license": OSM_LICENSE,
            "source_file": path.name,
            "import": {k: v for k, v in opt.__dict__.items()},
        },
        streets=tuple(streets),
        attribution=OSM_ATTRIBUTION,
        projection=proj,
    )
