"""The rough map of paper 000-1 ("Rough map"): a 2-D segment map of buildings with approximate metrics.

A :class:`RoughMap` holds building outlines (polygons, metres, world frame: x east, y north), an
uncertainty per building (position and orientation of the whole outline) and optionally per vertex,
a start pose with its uncertainty and a goal. Wall directions (:class:`MapWall`) and corners
(:class:`MapCorner`) are derived from the outlines.

Storage: GeoJSON (RFC 7946 ``FeatureCollection``) with a foreign member ``properties`` on the
collection that declares the coordinate system::

    {"type": "FeatureCollection",
     "properties": {"format": "visnav-rough-map", "version": 1, "crs": "local", "units": "m"},
     "features": [
       {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [[[x, y], ..., [x0, y0]]]},
        "properties": {"kind": "building", "id": "B1", "height_m": 12.0,
                       "sigma_position_m": 1.0, "sigma_orientation_deg": 1.0,
                       "sigma_vertex_m": 0.3}},            # optional; a number or one per vertex
       {"type": "Feature", "geometry": {"type": "Point", "coordinates": [x, y]},
        "properties": {"kind": "start", "heading_deg": 140, "sigma_position_m": 10,
                       "sigma_heading_deg": 10}},
       {"type": "Feature", "geometry": {"type": "Point", "coordinates": [x, y]},
        "properties": {"kind": "goal"}},
       {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[x, y], ...]},
        "properties": {"kind": "street", "id": "way/42", "highway": "residential", "name": "",
                       "oneway": false}}]}

Optional collection properties: ``"attribution"`` (a licence notice that every plot of the map shows,
e.g. "(c) OpenStreetMap contributors, ODbL 1.0" for an OSM import), ``"license"``, ``"projection"``
(the PROJ string that took (lon, lat) to these metres, so that GPS fixes can be projected alike).

* ``"crs": "local", "units": "m"``: coordinates are local metric east/north [m] (the default, and what
  :func:`write_geojson` writes).
* ``"crs": "EPSG:4326", "units": "deg"``: coordinates are (longitude, latitude) degrees as in plain
  GeoJSON; they are projected to local east/north metres by the equirectangular projection about
  ``"origin_lonlat"`` (if given) or the centroid of all coordinates (:func:`lonlat_to_local`).

Validation names the file, the feature (index and id) and the field: unclosed rings, self-intersecting
outlines, missing or ill-typed fields and unknown units raise :class:`~visnav.errors.DataFormatError`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.io import atomic_write_text

FloatArray = NDArray[np.float64]

__all__ = [
    "Building",
    "MapCorner",
    "MapWall",
    "RoughMap",
    "StartPose",
    "Street",
    "example_map_path",
    "load_example_map",
    "lonlat_to_local",
    "polygon_area",
    "polygon_is_simple",
    "read_geojson",
    "write_geojson",
]

EARTH_RADIUS_M = 6_371_008.8  # mean Earth radius (IUGG)
FORMAT_NAME: Final = "visnav-rough-map"


# ----------------------------------------------------------------------------- data types
@dataclass(frozen=True, kw_only=True)
class Building:
    """One building outline.

    Attributes
    ----------
    building_id : str
    polygon_xy : ndarray of shape (N >= 3, 2), counter-clockwise, not repeated at the end [m].
    height_m : float, roof height above the ground [m].
    sigma_position_m : float, std of the outline's position (each axis) [m].
    sigma_orientation_rad : float, std of the outline's orientation about its centroid [rad].
    sigma_vertex_m : ndarray of shape (N,), extra independent std of each vertex (each axis) [m].
    name : str
    height_source : str, where the height came from (e.g. ``height``, ``levels``, ``default``; OSM import).
    sigma_height_m : float, std of the height [m] (0: not given).
    """

    building_id: str
    polygon_xy: FloatArray
    height_m: float
    sigma_position_m: float
    sigma_orientation_rad: float
    sigma_vertex_m: FloatArray
    name: str = ""
    height_source: str = ""
    sigma_height_m: float = 0.0

    @property
    def centroid_xy(self) -> FloatArray:
        """Area centroid of the outline [m], shape (2,)."""
        p, q = self.polygon_xy, np.roll(self.polygon_xy, -1, axis=0)
        cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
        a = cross.sum() / 2.0
        return np.array([((p[:, 0] + q[:, 0]) * cross).sum(), ((p[:, 1] + q[:, 1]) * cross).sum()]) / (6 * a)

    @property
    def pose_cov(self) -> FloatArray:
        """Covariance of the outline's pose offset ``(dx_m, dy_m, dphi_rad)``, shape (3, 3)."""
        s = max(self.sigma_position_m, 1e-6)
        return np.diag([s**2, s**2, max(self.sigma_orientation_rad, 1e-6) ** 2])


@dataclass(frozen=True)
class MapWall:
    """A wall: the polygon edge ``p1 -> p2`` of building ``building``.

    The line is ``n . p = rho`` with ``n = (-sin theta_b, cos theta_b)`` (the paper writes the same line
    as ``y = A + B x`` with ``B = tan theta_b``, ``A = rho / cos theta_b``; the normal form also holds
    for walls along y). ``theta_b`` is the wall's direction angle (the paper's theta_b), in (-pi, pi].
    For a counter-clockwise outline ``n`` points into the building.
    """

    wall_id: int
    building: int
    p1_xy: FloatArray
    p2_xy: FloatArray
    theta_b_rad: float
    rho_m: float
    length_m: float
    height_m: float

    @property
    def outward_normal(self) -> FloatArray:
        return np.array([np.sin(self.theta_b_rad), -np.cos(self.theta_b_rad)])

    @property
    def midpoint_xy(self) -> FloatArray:
        return 0.5 * (self.p1_xy + self.p2_xy)

    @property
    def slope_intercept(self) -> tuple[float, float]:
        """The paper's ``(A, B)`` of ``y = A + B x`` (infinite for a wall along y)."""
        c = np.cos(self.theta_b_rad)
        if abs(c) < 1e-12:
            return float("inf"), float("inf")
        return float(self.rho_m / c), float(np.tan(self.theta_b_rad))


@dataclass(frozen=True)
class MapCorner:
    """A vertex of a building outline; ``convex`` corners are the ones seen as vertical skylines."""

    corner_id: int
    building: int
    vertex: int
    xy: FloatArray
    convex: bool
    sigma_m: float
    height_m: float
    wall_ids: tuple[int, int]  # (incoming edge, outgoing edge)


@dataclass(frozen=True, kw_only=True)
class StartPose:
    """The start of the route: a prior on the robot pose ``(x_m, y_m, theta_rad)``."""

    xy: FloatArray
    heading_rad: float
    sigma_position_m: float
    sigma_heading_rad: float

    @property
    def mean(self) -> FloatArray:
        return np.array([self.xy[0], self.xy[1], self.heading_rad])

    @property
    def cov(self) -> FloatArray:
        return np.diag([self.sigma_position_m**2, self.sigma_position_m**2, self.sigma_heading_rad**2])


@dataclass(frozen=True, kw_only=True)
class Street:
    """A drivable street centre line ``(N >= 2, 2)`` [m] (an OSM ``highway=*`` way)."""

    street_id: str
    line_xy: FloatArray
    highway: str = ""
    name: str = ""
    oneway: bool = False

    @property
    def length_m(self) -> float:
        return float(np.hypot(*np.diff(self.line_xy, axis=0).T).sum())


@dataclass(frozen=True)
class RoughMap:
    """A rough map: buildings, an optional start prior and goal, streets, and where it came from.

    ``attribution`` is the licence notice of the map's source (shown on every plot of it);
    ``projection`` the PROJ string of the (lon, lat) -> local metres projection, when known.
    """

    buildings: tuple[Building, ...]
    start: StartPose | None = None
    goal_xy: FloatArray | None = None
    name: str = ""
    origin_lonlat: tuple[float, float] | None = None
    source: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)
    streets: tuple[Street, ...] = ()
    attribution: str = ""
    projection: str = ""

    @cached_property
    def walls(self) -> tuple[MapWall, ...]:
        out: list[MapWall] = []
        for bi, b in enumerate(self.buildings):
            p = b.polygon_xy
            for k in range(len(p)):
                p1, p2 = p[k], p[(k + 1) % len(p)]
                d = p2 - p1
                th = float(np.arctan2(d[1], d[0]))
                n = np.array([-np.sin(th), np.cos(th)])
                out.append(
                    MapWall(
                        len(out), bi, p1.copy(), p2.copy(), th, float(n @ p1), float(np.hypot(*d)), b.height_m
                    )
                )
        return tuple(out)

    @cached_property
    def corners(self) -> tuple[MapCorner, ...]:
        out: list[MapCorner] = []
        first_wall = 0
        for bi, b in enumerate(self.buildings):
            p = b.polygon_xy
            n = len(p)
            for k in range(n):
                a, c = p[k - 1], p[(k + 1) % n]
                turn = (p[k, 0] - a[0]) * (c[1] - p[k, 1]) - (p[k, 1] - a[1]) * (c[0] - p[k, 0])
                out.append(
                    MapCorner(
                        len(out),
                        bi,
                        k,
                        p[k].copy(),
                        bool(turn > 0),
                        float(b.sigma_vertex_m[k]),
                        b.height_m,
                        (first_wall + (k - 1) % n, first_wall + k),
                    )
                )
            first_wall += n
        return tuple(out)

    def segments(self) -> FloatArray:
        """All walls as segments ``(M, 4)`` ``(x0, y0, x1, y1)`` [m]."""
        if not self.walls:
            return np.zeros((0, 4))
        return np.array([[*w.p1_xy, *w.p2_xy] for w in self.walls])

    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the buildings, start and goal [m]."""
        pts = [b.polygon_xy for b in self.buildings]
        if self.start is not None:
            pts.append(self.start.xy[None])
        if self.goal_xy is not None:
            pts.append(np.asarray(self.goal_xy)[None])
        allp = np.vstack(pts)
        return (
            float(allp[:, 0].min()),
            float(allp[:, 1].min()),
            float(allp[:, 0].max()),
            float(allp[:, 1].max()),
        )

    def building_index(self, building_id: str) -> int:
        for i, b in enumerate(self.buildings):
            if b.building_id == building_id:
                return i
        raise KeyError(f"no building {building_id!r} in the map")


# ----------------------------------------------------------------------------- projection
def lonlat_to_local(
    lonlat_deg: ArrayLike, origin_lonlat_deg: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """Equirectangular projection of ``(lon, lat)`` degrees ``(N, 2)`` to local east/north metres.

    ``x = R cos(lat0) (lon - lon0)``, ``y = R (lat - lat0)`` (angles in radians, R = 6 371 008.8 m)
    about ``origin`` (default: the mean of the points). Errors stay below 0.1% over a few km, far
    below a rough map's own uncertainty. Returns ``(xy_m (N, 2), origin_lonlat (2,))``.
    """
    ll = np.atleast_2d(np.asarray(lonlat_deg, dtype=float))
    origin = ll.mean(axis=0) if origin_lonlat_deg is None else np.asarray(origin_lonlat_deg, dtype=float)
    lat0 = np.deg2rad(origin[1])
    x = EARTH_RADIUS_M * np.cos(lat0) * np.deg2rad(ll[:, 0] - origin[0])
    y = EARTH_RADIUS_M * np.deg2rad(ll[:, 1] - origin[1])
    return np.column_stack([x, y]), origin


# ----------------------------------------------------------------------------- schema
class _MapProps(BaseModel):
    model_config = ConfigDict(extra="allow")
    format: Literal["visnav-rough-map"] = FORMAT_NAME
    version: int = 1
    crs: Literal["local", "EPSG:4326"]
    units: str
    name: str = ""
    origin_lonlat: tuple[float, float] | None = None
    attribution: str = ""
    projection: str = ""


class _StreetProps(BaseModel):
    model_config = ConfigDict(extra="allow")
    kind: Literal["street"]
    id: str = ""
    highway: str = ""
    name: str = ""
    oneway: bool = False


class _BuildingProps(BaseModel):
    model_config = ConfigDict(extra="allow")
    kind: Literal["building"]
    id: str = Field(min_length=1)
    name: str = ""
    height_m: float = Field(gt=0, allow_inf_nan=False)
    sigma_position_m: float = Field(ge=0, allow_inf_nan=False)
    sigma_orientation_deg: float = Field(ge=0, allow_inf_nan=False)
    sigma_vertex_m: float | list[float] = 0.0
    height_source: str = ""
    sigma_height_m: float = Field(default=0.0, ge=0, allow_inf_nan=False)


class _StartProps(BaseModel):
    model_config = ConfigDict(extra="allow")
    kind: Literal["start"]
    heading_deg: float = Field(allow_inf_nan=False)
    sigma_position_m: float = Field(gt=0, allow_inf_nan=False)
    sigma_heading_deg: float = Field(gt=0, allow_inf_nan=False)


class _GoalProps(BaseModel):
    model_config = ConfigDict(extra="allow")
    kind: Literal["goal"]


_UNITS = {"local": "m", "EPSG:4326": "deg"}


def _pydantic_message(exc: ValidationError, prefix: str) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or "(root)"
    what = "missing field" if err["type"] == "missing" else "field"
    extra = f" (got {err['input']!r})" if err["type"] != "missing" and "input" in err else ""
    return f"{prefix}{what} {loc!r}: {err['msg']}{extra}"


def _where(i: int, feat: Any) -> str:
    fid = None
    if isinstance(feat, dict) and isinstance(feat.get("properties"), dict):
        fid = feat["properties"].get("id")
    return f"feature {i}" + (f" ({fid})" if fid else "") + ": "


def _ring(path: Path, where: str, geometry: Any) -> FloatArray:
    if not isinstance(geometry, dict) or geometry.get("type") != "Polygon":
        raise DataFormatError(path, f"{where}field 'geometry.type': a building needs a Polygon")
    coords: Any = geometry.get("coordinates")
    try:
        ring = np.asarray(coords[0], dtype=np.float64)
    except (TypeError, ValueError, IndexError):
        raise DataFormatError(
            path, f"{where}field 'geometry.coordinates': not a list of [x, y] rings"
        ) from None
    if ring.ndim != 2 or ring.shape[1] != 2 or not np.all(np.isfinite(ring)):
        raise DataFormatError(
            path, f"{where}field 'geometry.coordinates': the outer ring must be finite [x, y] pairs"
        )
    if len(ring) < 4:
        raise DataFormatError(path, f"{where}polygon has {len(ring)} positions; a closed ring needs >= 4")
    if not np.array_equal(ring[0], ring[-1]):
        raise DataFormatError(
            path,
            f"{where}polygon ring is not closed: first position {ring[0].tolist()} "
            f"!= last {ring[-1].tolist()}",
        )
    return ring[:-1]


def polygon_area(poly: ArrayLike) -> float:
    """Signed area of a polygon ``(N, 2)`` (shoelace; > 0 counter-clockwise) [m^2]."""
    a = np.asarray(poly, dtype=float)
    b = np.roll(a, -1, axis=0)
    return float(0.5 * np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]))


def _first_crossing(poly: FloatArray) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges that touch or cross (O(N^2) segment tests, vectorised)."""
    n = len(poly)
    a, b = poly, np.roll(poly, -1, axis=0)
    i, j = np.triu_indices(n, 2)
    keep = ~((i == 0) & (j == n - 1))  # neighbours share a vertex
    i, j = i[keep], j[keep]
    r, s = b[i] - a[i], b[j] - a[j]
    qp = a[j] - a[i]
    den = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    ok = np.abs(den) > 1e-12
    t = np.where(ok, (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / np.where(ok, den, 1), -1)
    u = np.where(ok, (qp[:, 0] * r[:, 1] - qp[:, 1] * r[:, 0]) / np.where(ok, den, 1), -1)
    hit = ok & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    if np.any(hit):
        k = int(np.flatnonzero(hit)[0])
        return int(i[k]), int(j[k])
    return None


def polygon_is_simple(poly: ArrayLike) -> bool:
    """True for a polygon ``(N >= 3, 2)`` without repeated vertices, crossing edges or zero area."""
    p = np.asarray(poly, dtype=float)
    return (
        len(p) >= 3
        and len(np.unique(p, axis=0)) == len(p)
        and _first_crossing(p) is None
        and abs(polygon_area(p)) >= 1e-6
    )


def _check_simple(path: Path, where: str, poly: FloatArray) -> None:
    """Refuse repeated vertices, crossing edges and zero area, naming the edges."""
    n = len(poly)
    if len(np.unique(poly, axis=0)) != n:
        raise DataFormatError(path, f"{where}polygon has repeated vertices")
    cross = _first_crossing(poly)
    if cross is not None:
        raise DataFormatError(
            path, f"{where}polygon is self-intersecting: edge {cross[0]} crosses edge {cross[1]}"
        )
    if abs(polygon_area(poly)) < 1e-6:
        raise DataFormatError(path, f"{where}polygon has zero area")


def _line(path: Path, where: str, geometry: Any) -> FloatArray:
    if not isinstance(geometry, dict) or geometry.get("type") != "LineString":
        raise DataFormatError(path, f"{where}field 'geometry.type': a street needs a LineString")
    try:
        line = np.asarray(geometry.get("coordinates"), dtype=float)
    except (TypeError, ValueError):
        line = np.zeros(0)
    if line.ndim != 2 or line.shape[1:] != (2,) or len(line) < 2 or not np.all(np.isfinite(line)):
        raise DataFormatError(
            path, f"{where}field 'geometry.coordinates': a street needs >= 2 finite [x, y] positions"
        )
    return line


def _point(path: Path, where: str, geometry: Any) -> FloatArray:
    if not isinstance(geometry, dict) or geometry.get("type") != "Point":
        raise DataFormatError(path, f"{where}field 'geometry.type': start and goal need a Point")
    try:
        p = np.asarray(geometry.get("coordinates"), dtype=float)
    except (TypeError, ValueError):
        p = np.zeros(0)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise DataFormatError(path, f"{where}field 'geometry.coordinates': a Point needs finite [x, y]")
    return p


def parse_geojson(data: Any, path: str | Path = "<geojson>") -> RoughMap:
    """Validate a parsed GeoJSON object and build the :class:`RoughMap` (see the module docstring)."""
    path = Path(path)
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise DataFormatError(path, "field 'type': a rough map is a GeoJSON FeatureCollection")
    if "properties" not in data:
        raise DataFormatError(
            path, "missing field 'properties' (with 'crs' and 'units') on the FeatureCollection"
        )
    try:
        props = _MapProps.model_validate(data["properties"])
    except ValidationError as exc:
        raise DataFormatError(path, _pydantic_message(exc, "collection properties: ")) from None
    if props.units != _UNITS[props.crs]:
        raise DataFormatError(
            path,
            f"field 'properties.units': {props.units!r} is not the unit of crs {props.crs!r} "
            f"(expected {_UNITS[props.crs]!r}; convert lengths to metres)",
        )
    features = data.get("features")
    if not isinstance(features, list):
        raise DataFormatError(path, "missing field 'features': a list of GeoJSON Features")
    rings: list[tuple[FloatArray, _BuildingProps, str]] = []
    start: tuple[FloatArray, _StartProps] | None = None
    goal: FloatArray | None = None
    streets: list[tuple[FloatArray, _StreetProps]] = []
    for i, feat in enumerate(features):
        where = _where(i, feat)
        if not isinstance(feat, dict) or not isinstance(feat.get("properties"), dict):
            raise DataFormatError(path, f"{where}missing field 'properties'")
        kind = feat["properties"].get("kind")
        models: dict[str, type[BaseModel]] = {
            "building": _BuildingProps,
            "start": _StartProps,
            "goal": _GoalProps,
            "street": _StreetProps,
        }
        model = models.get(kind)
        if model is None:
            raise DataFormatError(
                path, f"{where}field 'properties.kind': {kind!r} is not one of building, start, goal, street"
            )
        try:
            p = model.model_validate(feat["properties"])
        except ValidationError as exc:
            raise DataFormatError(path, _pydantic_message(exc, where + "properties: ")) from None
        if kind == "building":
            rings.append((_ring(path, where, feat.get("geometry")), p, where))  # type: ignore[arg-type]
        elif kind == "start":
            start = (_point(path, where, feat.get("geometry")), p)  # type: ignore[assignment]
        elif kind == "street":
            streets.append((_line(path, where, feat.get("geometry")), p))  # type: ignore[arg-type]
        else:
            goal = _point(path, where, feat.get("geometry"))
    if not rings:
        raise DataFormatError(path, "the map has no building features")
    origin = None
    if props.crs == "EPSG:4326":
        every = np.vstack(
            [r for r, _, _ in rings]
            + ([start[0][None]] if start else [])
            + ([goal[None]] if goal is not None else [])
        )
        if np.any(np.abs(every[:, 0]) > 180) or np.any(np.abs(every[:, 1]) > 90):
            raise DataFormatError(
                path, "crs 'EPSG:4326' but coordinates exceed lon/lat ranges: are they metres?"
            )
        _, origin = lonlat_to_local(every, props.origin_lonlat)
        rings = [(lonlat_to_local(r, origin)[0], p, w) for r, p, w in rings]
        if start is not None:
            start = (lonlat_to_local(start[0], origin)[0][0], start[1])
        if goal is not None:
            goal = lonlat_to_local(goal, origin)[0][0]
        streets = [(lonlat_to_local(line, origin)[0], sp) for line, sp in streets]
    seen: set[str] = set()
    buildings = []
    for ring, p, where in rings:
        if p.id in seen:
            raise DataFormatError(path, f"{where}field 'properties.id': duplicate building id {p.id!r}")
        seen.add(p.id)
        buildings.append(_building(path, where, ring, p))
    start_pose = None
    if start is not None:
        xy, sp = start
        start_pose = StartPose(
            xy=xy,
            heading_rad=float(np.deg2rad(sp.heading_deg)),
            sigma_position_m=sp.sigma_position_m,
            sigma_heading_rad=float(np.deg2rad(sp.sigma_heading_deg)),
        )
    return RoughMap(
        tuple(buildings),
        start_pose,
        goal,
        props.name,
        (float(origin[0]), float(origin[1])) if origin is not None else props.origin_lonlat,
        str(path),
        {k: v for k, v in (props.model_extra or {}).items() if k in ("license", "source_file", "import")},
        streets=tuple(
            Street(street_id=sp.id or f"street/{k}", line_xy=line, highway=sp.highway, name=sp.name,
                   oneway=sp.oneway)
            for k, (line, sp) in enumerate(streets)
        ),
        attribution=props.attribution,
        projection=props.projection,
    )


def _building(path: Path, where: str, ring: FloatArray, p: _BuildingProps) -> Building:
    _check_simple(path, where, ring)
    n = len(ring)
    sv = (
        np.broadcast_to(np.asarray(p.sigma_vertex_m, dtype=float), (n,))
        if np.ndim(p.sigma_vertex_m) == 0
        else np.asarray(p.sigma_vertex_m, dtype=float)
    )
    if sv.shape != (n,):
        raise DataFormatError(
            path, f"{where}field 'properties.sigma_vertex_m': {sv.size} values for {n} vertices"
        )
    if np.any(sv < 0) or not np.all(np.isfinite(sv)):
        raise DataFormatError(
            path, f"{where}field 'properties.sigma_vertex_m': values must be finite and >= 0"
        )
    area = 0.5 * np.sum(ring[:, 0] * np.roll(ring[:, 1], -1) - np.roll(ring[:, 0], -1) * ring[:, 1])
    if area < 0:  # store counter-clockwise
        ring, sv = ring[::-1].copy(), sv[::-1].copy()
    return Building(
        building_id=p.id,
        polygon_xy=np.ascontiguousarray(ring),
        height_m=p.height_m,
        sigma_position_m=p.sigma_position_m,
        sigma_orientation_rad=float(np.deg2rad(p.sigma_orientation_deg)),
        sigma_vertex_m=np.array(sv, dtype=float),
        name=p.name,
        height_source=p.height_source,
        sigma_height_m=p.sigma_height_m,
    )


def read_geojson(path: str | Path) -> RoughMap:
    """Read and validate a rough-map GeoJSON file (errors name the file, feature and field)."""
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"map file {path} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DataFormatError(path, f"not valid JSON: {exc.msg}", line=exc.lineno) from None
    except UnicodeDecodeError:
        raise DataFormatError(path, "not a UTF-8 text file") from None
    return parse_geojson(data, path)


def to_geojson(rough: RoughMap) -> dict[str, Any]:
    """The GeoJSON object of a map, in local metric coordinates (``crs: local``, ``units: m``)."""
    feats: list[dict[str, Any]] = []
    for b in rough.buildings:
        ring = np.vstack([b.polygon_xy, b.polygon_xy[:1]]).round(4).tolist()
        sv = b.sigma_vertex_m
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {
                    "kind": "building",
                    "id": b.building_id,
                    "name": b.name,
                    "height_m": b.height_m,
                    "sigma_position_m": b.sigma_position_m,
                    "sigma_orientation_deg": round(float(np.rad2deg(b.sigma_orientation_rad)), 9),
                    "sigma_vertex_m": float(sv[0]) if np.all(sv == sv[0]) else sv.tolist(),
                    **({"height_source": b.height_source} if b.height_source else {}),
                    **({"sigma_height_m": b.sigma_height_m} if b.sigma_height_m else {}),
                },
            }
        )
    if rough.start is not None:
        s = rough.start
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": s.xy.tolist()},
                "properties": {
                    "kind": "start",
                    "heading_deg": round(float(np.rad2deg(s.heading_rad)), 9),
                    "sigma_position_m": s.sigma_position_m,
                    "sigma_heading_deg": round(float(np.rad2deg(s.sigma_heading_rad)), 9),
                },
            }
        )
    if rough.goal_xy is not None:
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": list(map(float, rough.goal_xy))},
                "properties": {"kind": "goal"},
            }
        )
    for st in rough.streets:
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": st.line_xy.round(3).tolist()},
                "properties": {
                    "kind": "street",
                    "id": st.street_id,
                    "highway": st.highway,
                    "name": st.name,
                    "oneway": st.oneway,
                },
            }
        )
    props: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": 1,
        "crs": "local",
        "units": "m",
        "name": rough.name,
    }
    if rough.origin_lonlat is not None:
        props["origin_lonlat"] = list(rough.origin_lonlat)
    if rough.attribution:
        props["attribution"] = rough.attribution
    if rough.projection:
        props["projection"] = rough.projection
    for key in ("license", "source_file", "import"):
        if key in rough.metadata:
            props[key] = rough.metadata[key]
    return {"type": "FeatureCollection", "properties": props, "features": feats}


def write_geojson(path: str | Path, rough: RoughMap) -> Path:
    """Write a map as GeoJSON in local metres (atomically)."""
    return atomic_write_text(path, json.dumps(to_geojson(rough), indent=1) + "\n")


def example_map_path(name: str = "campus") -> Path:
    """Path of a map shipped with visnav (``campus``)."""
    if name != "campus":
        raise ConfigError(f"example map ({name!r}) must be one of: campus")
    return Path(str(resources.files("visnav") / "data" / "maps" / f"{name}.geojson"))


def load_example_map(name: str = "campus") -> RoughMap:
    """The shipped campus-like rough map (10 box buildings, start and goal)."""
    return read_geojson(example_map_path(name))
