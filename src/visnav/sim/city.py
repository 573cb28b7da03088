"""A city built from a real rough map (e.g. an OpenStreetMap import), *with the errors real maps have*.

The true world (:class:`CityWorld`) is drawn from the map by :class:`MapErrorModel`, a documented model
that the localiser is never told (it sees only the map and its own, calibrated, noise models):

* every building is moved by an offset ``N(0, sigma_offset_m^2)`` per axis and turned by
  ``N(0, sigma_rotation_deg^2)`` about its centroid, and every vertex moves by ``N(0, sigma_vertex_m^2)``
  per axis (outlines stay simple: a draw that would make one self-intersecting is redrawn smaller);
* a share ``p_demolished`` of the map's buildings is not there (demolished, or mapped wrongly);
* ``unmapped_per_km`` small buildings (kiosks, sheds, new blocks) per km of street stand beside the
  streets but are not in the map;
* merged and split blocks: a share ``p_merge`` of buildings that touch a neighbour (gap below 1.5 m) look
  like one block with it (same height and facade, so the map corner between them is no silhouette), and
  a share ``p_split`` of the larger ones are two blocks of different heights (an extra vertical skyline
  that is no map corner);
* heights other than the map's: a tagged height times ``exp(N(0, height_log_std^2))``, an untagged one
  (``height_source == "default"``) drawn as 1-8 storeys of 3.0-3.6 m;
* occluders the map does not hold: street trees (trunk and crown) on average every ``tree_every_m`` on each
  side of the streets near the route, parked vehicles every ``vehicle_every_m``;
* streets where the map does not quite have them: a robot on a street drives in its lane, ``lane_offset_m``
  to the right of the map's centre line, and the centre line itself is off by a lateral error that varies
  smoothly along the street (std ``sigma_street_m``, correlation length ``street_error_length_m``;
  :func:`driving_line`); the driven line keeps 1.5 m from the map's buildings;
* a sky with a vertical gradient and soft clouds (fixed to directions, so both cameras see them alike), and
  textured facades with a window grid whose floor height, spacing and contrast vary per building.

Rendering (:func:`render_city_stereo`) extends :func:`visnav.sim.campus.render_view`'s column ray cast
to prisms with a bottom (tree crowns) and to tilted cameras (pitch and roll, by rendering a level view
with a margin and warping it with the rotation homography ``K R K^-1``, exact for a pinhole camera).
:func:`street_route` plans a 1-2 km tour along the map's drivable streets.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_non_negative, check_positive
from visnav.geometry import densify_polyline
from visnav.maps.rough_map import RoughMap, polygon_is_simple
from visnav.sim.campus import CampusRig, _atlas, _noise_texture, _wrap
from visnav.vision.stereo import CameraTilt

FloatArray = NDArray[np.float64]

__all__ = [
    "KIND_BUILDING",
    "KIND_CROWN",
    "KIND_TRUNK",
    "KIND_VEHICLE",
    "CityWorld",
    "MapErrorModel",
    "kitti_rig",
    "paper_rig",
    "render_city_stereo",
    "render_city_view",
    "street_graph",
    "street_route",
]

KIND_BUILDING, KIND_TRUNK, KIND_CROWN, KIND_VEHICLE = 0, 1, 2, 3
_TEX = 512


def kitti_rig() -> CampusRig:
    """KITTI's grey stereo pair (rectified 1242 x 375, f = 721.5 px, i.e. 81.4 deg, baseline 0.54 m,
    camera 1.65 m above the road)."""
    return CampusRig(
        width_px=1242,
        height_px=375,
        hfov_deg=float(np.rad2deg(2 * np.arctan(621 / 721.5377))),
        baseline_m=0.54,
        camera_height_m=1.65,
    )


def paper_rig(width_px: int = 320, height_px: int = 240) -> CampusRig:
    """The paper's robot head (70 deg, 0.5 m baseline, 1.2 m high), at a small image size by default."""
    return CampusRig(width_px=width_px, height_px=height_px)


@dataclass(frozen=True, kw_only=True)
class MapErrorModel:
    """How a real city differs from its map (see the module docstring); drawn once per world."""

    sigma_offset_m: float = 1.0
    sigma_rotation_deg: float = 1.0
    sigma_vertex_m: float = 0.3
    p_demolished: float = 0.04
    unmapped_per_km: float = 3.0
    p_merge: float = 0.3
    p_split: float = 0.1
    height_log_std: float = 0.2
    tree_every_m: float = 45.0
    vehicle_every_m: float = 50.0
    lane_offset_m: float = 1.5
    sigma_street_m: float = 1.0
    street_error_length_m: float = 50.0

    def __post_init__(self) -> None:
        for name in (
            "sigma_offset_m",
            "sigma_rotation_deg",
            "sigma_vertex_m",
            "unmapped_per_km",
            "height_log_std",
            "lane_offset_m",
            "sigma_street_m",
        ):
            check_non_negative(name, getattr(self, name))
        check_positive("street_error_length_m", self.street_error_length_m)
        for name in ("p_demolished", "p_merge", "p_split"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{name} ({v!r}) must be in [0, 1]")
        check_positive("tree_every_m", self.tree_every_m)
        check_positive("vehicle_every_m", self.vehicle_every_m)

    @classmethod
    def exact(cls) -> MapErrorModel:
        """No map error and no occluders (the map is the world)."""
        return cls(
            sigma_offset_m=0,
            sigma_rotation_deg=0,
            sigma_vertex_m=0,
            p_demolished=0,
            unmapped_per_km=0,
            p_merge=0,
            p_split=0,
            height_log_std=0,
            tree_every_m=1e9,
            vehicle_every_m=1e9,
            lane_offset_m=0,
            sigma_street_m=0,
        )


@dataclass(frozen=True)
class CityWorld:
    """The true city: vertical prisms (outline, bottom and top height) with a kind and a look.

    ``map_index[i]`` is the map building prism ``i`` was made from (-1: not in the map, or an occluder);
    ``offsets[b]`` the true ``(dx_m, dy_m, dphi_rad)`` of map building ``b`` (NaN when demolished).
    """

    polygons: tuple[FloatArray, ...]
    bottoms_m: FloatArray
    tops_m: FloatArray
    kinds: NDArray[np.int64]
    shades: FloatArray
    looks: FloatArray  # (P, 4): floor height [m], window spacing [m], window darkness, texture amplitude
    map_index: NDArray[np.int64]
    offsets: FloatArray
    texture: NDArray[np.float32] = field(repr=False)
    ground_texture: NDArray[np.float32] = field(repr=False)
    cloud_texture: NDArray[np.float32] = field(repr=False)
    error_model: MapErrorModel = field(default_factory=MapErrorModel)

    @property
    def n_buildings(self) -> int:
        return int(np.sum(self.kinds == KIND_BUILDING))

    def segments(self) -> tuple[FloatArray, NDArray[np.int64]]:
        """Wall segments ``(M, 4)`` and the prism index of each (cached)."""
        cached = _SEGS.get(id(self))
        if cached is not None and cached[0] is self:
            return cached[1], cached[2]
        segs = np.vstack([np.hstack([p, np.roll(p, -1, axis=0)]) for p in self.polygons])
        owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(self.polygons)])
        if len(_SEGS) > 8:
            _SEGS.clear()
        _SEGS[id(self)] = (self, segs, owner)
        return segs, owner

    @classmethod
    def from_rough_map(
        cls,
        rough: RoughMap,
        rng: np.random.Generator,
        errors: MapErrorModel | None = None,
        *,
        route_xy: FloatArray | None = None,
    ) -> CityWorld:
        """Draw the true city of ``rough`` (see :class:`MapErrorModel`); occluders and unmapped buildings
        are placed along the streets (and along ``route_xy``, when given)."""
        err = MapErrorModel() if errors is None else errors
        polys, bottoms, tops, kinds, mapidx = [], [], [], [], []
        offsets = np.full((len(rough.buildings), 3), np.nan)
        alive = rng.random(len(rough.buildings)) >= err.p_demolished
        heights = np.array([_true_height(b.height_m, b.height_source, err, rng) for b in rough.buildings])
        merged = _merge_groups(rough, rng, err.p_merge)
        for g in merged:  # one height for every member of a merged block
            heights[g] = heights[g[0]]
        for bi, b in enumerate(rough.buildings):
            if not alive[bi]:
                continue
            o = np.array(
                [
                    rng.normal(0, err.sigma_offset_m),
                    rng.normal(0, err.sigma_offset_m),
                    np.deg2rad(rng.normal(0, err.sigma_rotation_deg)),
                ]
            )
            offsets[bi] = o
            c = b.centroid_xy
            cr, sr = np.cos(o[2]), np.sin(o[2])
            p = (b.polygon_xy - c) @ np.array([[cr, sr], [-sr, cr]]) + c + o[:2]
            p = _jitter(p, err.sigma_vertex_m, rng)
            for piece, h in _maybe_split(p, heights[bi], err.p_split, rng):
                polys.append(piece)
                bottoms.append(0.0)
                tops.append(h)
                kinds.append(KIND_BUILDING)
                mapidx.append(bi)
        occ = _street_occluders(
            rough, rng, err, [p for p, k in zip(polys, kinds, strict=True) if k == KIND_BUILDING], route_xy
        )
        for p, lo, hi, k in occ:
            polys.append(p)
            bottoms.append(lo)
            tops.append(hi)
            kinds.append(k)
            mapidx.append(-1)
        n = len(polys)
        kinds_a = np.array(kinds, dtype=np.int64)
        shades = np.where(
            kinds_a == KIND_BUILDING,
            rng.uniform(90.0, 170.0, n),
            np.where(
                kinds_a == KIND_TRUNK,
                55.0,
                np.where(kinds_a == KIND_CROWN, rng.uniform(60.0, 95.0, n), rng.uniform(40.0, 200.0, n)),
            ),
        )
        looks = np.column_stack(
            [
                rng.uniform(3.0, 3.6, n),
                rng.uniform(2.4, 4.0, n),
                rng.uniform(0.45, 0.8, n),
                rng.uniform(12.0, 30.0, n),
            ]
        )
        for g in merged:  # merged blocks share the facade
            members = [i for i, m in enumerate(mapidx) if m in set(g) and kinds[i] == KIND_BUILDING]
            if members:
                shades[members] = shades[members[0]]
                looks[members] = looks[members[0]]
        return cls(
            tuple(polys),
            np.array(bottoms),
            np.array(tops),
            kinds_a,
            shades,
            looks,
            np.array(mapidx, dtype=np.int64),
            offsets,
            _noise_texture(rng, 1.5),
            _noise_texture(rng, 1.5),
            _noise_texture(rng, 14.0),
            err,
        )


_SEGS: dict[int, tuple[CityWorld, FloatArray, NDArray[np.int64]]] = {}


def _true_height(h_map: float, source: str, err: MapErrorModel, rng: np.random.Generator) -> float:
    if source == "default":
        return float(rng.integers(1, 9) * rng.uniform(3.0, 3.6))
    return float(h_map * np.exp(rng.normal(0.0, err.height_log_std)))


def _jitter(p: FloatArray, sigma: float, rng: np.random.Generator) -> FloatArray:
    """Per-vertex noise; halved until the outline stays simple."""
    for k in range(6):
        q = p + rng.normal(0.0, sigma / 2**k, p.shape)
        if polygon_is_simple(q):
            return q
    return p


def _merge_groups(rough: RoughMap, rng: np.random.Generator, p_merge: float) -> list[list[int]]:
    """Pairs of touching buildings (vertex-to-outline gap < 1.5 m) that look like one block."""
    if p_merge <= 0 or len(rough.buildings) < 2:
        return []
    cents = np.array([b.centroid_xy for b in rough.buildings])
    radii = np.array([np.hypot(*(b.polygon_xy - b.centroid_xy).T).max() for b in rough.buildings])
    used: set[int] = set()
    groups = []
    for i in range(len(cents)):
        if i in used or rng.random() >= p_merge:
            continue
        d = np.hypot(*(cents - cents[i]).T) - radii - radii[i]
        for j in np.flatnonzero(d < 1.5):
            if j == i or j in used:
                continue
            if _gap_m(rough.buildings[i].polygon_xy, rough.buildings[j].polygon_xy) < 1.5:
                groups.append([i, int(j)])
                used.update((i, int(j)))
                break
    return groups


def _gap_m(a: FloatArray, b: FloatArray) -> float:
    """Smallest vertex-to-edge distance between two outlines [m]."""

    def vert_edge(p: FloatArray, q: FloatArray) -> float:
        q0, q1 = q, np.roll(q, -1, axis=0)
        e = q1 - q0
        t = np.clip(
            np.einsum("ijk,jk->ij", p[:, None] - q0[None], e) / np.maximum((e * e).sum(1), 1e-12), 0, 1
        )
        closest = q0[None] + t[..., None] * e[None]
        return float(np.hypot(*(p[:, None] - closest).transpose(2, 0, 1)).min())

    return min(vert_edge(a, b), vert_edge(b, a))


def _maybe_split(
    p: FloatArray, h: float, p_split: float, rng: np.random.Generator
) -> list[tuple[FloatArray, float]]:
    """A building seen as two blocks of different heights, cut across its long axis (convex-ish ones)."""
    from visnav.maps.rough_map import polygon_area

    area = abs(polygon_area(p))
    if area < 150.0 or rng.random() >= p_split:
        return [(p, h)]
    hull = cv2.convexHull(p.astype(np.float32)).reshape(-1, 2)
    if area < 0.9 * abs(polygon_area(hull)):
        return [(p, h)]
    c = p.mean(axis=0)
    w, v = np.linalg.eigh(np.cov((p - c).T))
    axis = v[:, 1]
    cut = float(rng.uniform(-0.2, 0.2)) * np.sqrt(w[1])
    pieces = []
    for sign in (1.0, -1.0):
        q = _clip_half_plane(p, sign * axis, sign * (axis @ c + cut))
        if len(q) >= 3 and polygon_is_simple(q):
            pieces.append(q)
    if len(pieces) != 2:
        return [(p, h)]
    h2 = max(3.0, h * float(rng.uniform(0.5, 1.6)))
    return [(pieces[0], h), (pieces[1], h2)]


def _clip_half_plane(p: FloatArray, n: FloatArray, c: float) -> FloatArray:
    """Sutherland-Hodgman: the part of polygon ``p`` with ``n . x >= c``."""
    out = []
    m = len(p)
    for k in range(m):
        a, b = p[k], p[(k + 1) % m]
        da, db = n @ a - c, n @ b - c
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            out.append(a + (b - a) * (da / (da - db)))
    if not out:
        return np.zeros((0, 2))
    q = np.array(out)
    keep = np.ones(len(q), dtype=bool)
    keep[1:] = np.hypot(*np.diff(q, axis=0).T) > 1e-6
    return q[keep]


class _Footprints:
    """Building footprints rasterised at ``res_m`` (``cv2.fillPoly``) for O(1) point tests."""

    def __init__(self, polys: list[FloatArray], res_m: float = 0.5, pad_m: float = 20.0) -> None:
        allp = np.vstack(polys) if polys else np.zeros((1, 2))
        self.lo = allp.min(axis=0) - pad_m
        hi = allp.max(axis=0) + pad_m
        self.res = res_m
        shape = tuple(int(np.ceil(v / res_m)) + 1 for v in (hi - self.lo)[::-1])
        mask = np.zeros(shape, dtype=np.uint8)
        cv2.fillPoly(mask, [np.rint((p - self.lo) / res_m).astype(np.int32) for p in polys], 1)
        self.dist = cv2.distanceTransform(1 - mask, cv2.DIST_L2, 5) * res_m  # metres to a footprint

    def near(self, pts: FloatArray, margin_m: float | FloatArray) -> NDArray[np.bool_]:
        ij = np.rint((np.asarray(pts, dtype=float) - self.lo) / self.res).astype(int)
        inside = (
            (ij[:, 0] >= 0)
            & (ij[:, 1] >= 0)
            & (ij[:, 0] < self.dist.shape[1])
            & (ij[:, 1] < self.dist.shape[0])
        )
        out = np.zeros(len(ij), dtype=bool)
        d = self.dist[ij[inside, 1], ij[inside, 0]]
        m = np.broadcast_to(np.asarray(margin_m, dtype=float), (len(ij),))[inside]
        out[inside] = d <= m
        return out


def _inside_any(
    pts: FloatArray, polys: list[FloatArray] | _Footprints, margin_m: float | FloatArray
) -> NDArray[np.bool_]:
    """Points inside (or within ``margin_m`` of) any polygon (to the raster's 0.5 m)."""
    fp = polys if isinstance(polys, _Footprints) else _Footprints(polys)
    return fp.near(pts, margin_m)


def _box(c: FloatArray, heading: float, length: float, width: float) -> FloatArray:
    d = np.array([np.cos(heading), np.sin(heading)])
    n = np.array([-d[1], d[0]])
    return np.array(
        [
            c - d * length / 2 - n * width / 2,
            c + d * length / 2 - n * width / 2,
            c + d * length / 2 + n * width / 2,
            c - d * length / 2 + n * width / 2,
        ]
    )


def _ngon(c: FloatArray, r: float, k: int = 8) -> FloatArray:
    a = np.arange(k) * 2 * np.pi / k + np.pi / k
    return c + r * np.column_stack([np.cos(a), np.sin(a)])


def _street_occluders(
    rough: RoughMap,
    rng: np.random.Generator,
    err: MapErrorModel,
    buildings: list[FloatArray],
    route_xy: FloatArray | None,
) -> list[tuple[FloatArray, float, float, int]]:
    """Trees, parked vehicles and unmapped buildings beside the streets (never on the driving line)."""
    lines = [s.line_xy for s in rough.streets]
    if route_xy is not None and len(route_xy) >= 2:
        from scipy.spatial import cKDTree

        route = np.asarray(route_xy, dtype=float)
        tree = cKDTree(densify_polyline(route, 2.0))
        lines = [ln for ln in lines if tree.query(ln)[0].min() < 150.0] or [route]
    out: list[tuple[FloatArray, float, float, int]] = []
    from scipy.spatial import cKDTree

    with_route = route_xy is not None and len(route_xy) >= 2
    drive_lines = lines + ([np.asarray(route_xy, dtype=float)] if with_route else [])
    drive = np.vstack([densify_polyline(ln, 1.0) for ln in drive_lines]) if drive_lines else np.zeros((0, 2))
    drive_tree = cKDTree(drive) if len(drive) else None
    foot = _Footprints(buildings)
    for line in lines:
        seg = np.diff(line, axis=0)
        length = np.hypot(*seg.T)
        total = float(length.sum())
        if total < 5.0:
            continue
        cum = np.concatenate([[0.0], np.cumsum(length)])

        def at(
            s: FloatArray,
            line: FloatArray = line,
            cum: FloatArray = cum,
            seg: FloatArray = seg,
            length: FloatArray = length,
        ) -> tuple[FloatArray, FloatArray]:
            k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
            t = (s - cum[k]) / np.maximum(length[k], 1e-9)
            d = seg[k] / np.maximum(length[k], 1e-9)[:, None]
            return line[k] + t[:, None] * seg[k], d

        for every, kind in ((err.tree_every_m, KIND_TRUNK), (err.vehicle_every_m, KIND_VEHICLE)):
            n = rng.poisson(2 * total / every) if every < 1e8 else 0
            if n == 0:
                continue
            s = rng.uniform(0, total, n)
            side = rng.choice([-1.0, 1.0], n)
            off = rng.uniform(5.0, 7.5, n) if kind == KIND_TRUNK else rng.uniform(3.6, 4.4, n)
            pos, d = at(s)
            pts = pos + (side * off)[:, None] * np.column_stack([-d[:, 1], d[:, 0]])
            ok = ~_inside_any(pts, foot, 1.5) & (_min_dist(pts, drive_tree) > 2.5)
            for p, dd in zip(pts[ok], d[ok], strict=True):
                if kind == KIND_TRUNK:
                    r = float(rng.uniform(1.2, 2.4))
                    out.append((_ngon(p, 0.2, 6), 0.0, float(rng.uniform(2.5, 3.5)), KIND_TRUNK))
                    lo = float(rng.uniform(2.5, 3.5))
                    out.append((_ngon(p, r, 8), lo, lo + float(rng.uniform(2.0, 4.0)), KIND_CROWN))
                else:
                    hd = float(np.arctan2(dd[1], dd[0]))
                    out.append(
                        (
                            _box(p, hd, float(rng.uniform(3.8, 5.0)), float(rng.uniform(1.7, 2.0))),
                            0.0,
                            float(rng.uniform(1.4, 1.9)),
                            KIND_VEHICLE,
                        )
                    )
        n_new = rng.poisson(err.unmapped_per_km * total / 1000.0) if err.unmapped_per_km > 0 else 0
        if n_new:
            s = rng.uniform(0, total, n_new)
            pos, d = at(s)
            side = rng.choice([-1.0, 1.0], n_new)
            size = rng.uniform(4.0, 12.0, (n_new, 2))
            off = 4.0 + size.max(axis=1) / 2 + rng.uniform(1.0, 4.0, n_new)
            pts = pos + (side * off)[:, None] * np.column_stack([-d[:, 1], d[:, 0]])
            ok = ~_inside_any(pts, foot, 1.0 + size.max(axis=1) / 2) & (
                _min_dist(pts, drive_tree) > size.max(axis=1) / 2 + 2
            )
            for p, dd, sz in zip(pts[ok], d[ok], size[ok], strict=True):
                box = _box(p, float(np.arctan2(dd[1], dd[0])), float(sz[0]), float(sz[1]))
                out.append((box, 0.0, float(rng.uniform(3.0, 7.0)), KIND_BUILDING))
    return out


def _min_dist(pts: FloatArray, tree: Any) -> FloatArray:
    """Distance of each point to the nearest point of the (densified) drivable lines [m]."""
    if tree is None or len(pts) == 0:
        return np.full(len(pts), np.inf)
    return tree.query(pts)[0]


# ----------------------------------------------------------------------------- rendering
def render_city_view(
    world: CityWorld,
    cam_pose: ArrayLike,
    rig: CampusRig,
    *,
    camera_height_m: float | None = None,
    margin_px: int = 0,
    max_range_m: float = 150.0,
) -> NDArray[np.float32]:
    """A level, noise-free grey view ``(H + 2 margin, W + 2 margin)`` float32 from ``cam_pose``
    ``(x_m, y_m, theta_rad)`` of the camera centre (principal point moved by ``margin_px``)."""
    cam = rig.camera
    x, y, th = np.asarray(cam_pose, dtype=float).reshape(3)
    H, W, f = rig.height_px + 2 * margin_px, rig.width_px + 2 * margin_px, cam.focal_px
    cx, cy = cam.cx_px + margin_px, cam.cy_px + margin_px
    hc = rig.camera_height_m if camera_height_m is None else float(camera_height_m)
    fwd = np.array([np.cos(th), np.sin(th)])
    right = np.array([np.sin(th), -np.cos(th)])
    k = (np.arange(W) - cx) / f
    dirs = fwd[None] + k[:, None] * right[None]
    segs, owner = world.segments()
    # cull: segments within range and not wholly behind the camera
    rel0, rel1 = segs[:, :2] - (x, y), segs[:, 2:] - (x, y)
    near = np.minimum(np.hypot(*rel0.T), np.hypot(*rel1.T)) < max_range_m
    front = (rel0 @ fwd > -1.0) | (rel1 @ fwd > -1.0)
    sel = np.flatnonzero(near & front)
    segs, owner = segs[sel], owner[sel]
    q, e = segs[:, :2], segs[:, 2:] - segs[:, :2]
    qo = q - np.array([x, y])
    den = dirs[:, None, 0] * e[None, :, 1] - dirs[:, None, 1] * e[None, :, 0]
    ok = np.abs(den) > 1e-12
    sden = np.where(ok, den, 1.0)
    Z = (qo[None, :, 0] * e[None, :, 1] - qo[None, :, 1] * e[None, :, 0]) / sden
    s = (qo[None, :, 0] * dirs[:, None, 1] - qo[None, :, 1] * dirs[:, None, 0]) / sden
    Z = np.where(ok & (Z > 0.05) & (s >= 0) & (s <= 1), Z, np.inf)
    K = min(6, Z.shape[1]) if Z.shape[1] else 0
    tv = ((np.arange(H) - cy) / f).astype(np.float32)[:, None]
    first = np.full((H, W), -1, dtype=np.int8)
    if K:
        order = np.argpartition(Z, K - 1, axis=1)[:, :K] if Z.shape[1] > K else np.argsort(Z, axis=1)
        Zk0 = np.take_along_axis(Z, order, axis=1)
        srt = np.argsort(Zk0, axis=1)
        order = np.take_along_axis(order, srt, axis=1)
        Zk = np.take_along_axis(Z, order, axis=1)
        sk = np.take_along_axis(s, order, axis=1)
        own = owner[order]
        fin = np.isfinite(Zk)
        Zs = np.where(fin, Zk, 1.0)
        top = np.where(fin, (hc - world.tops_m[own]) / Zs, np.inf).astype(np.float32)
        bot = np.where(fin, (hc - world.bottoms_m[own]) / Zs, -np.inf).astype(np.float32)
        for j in range(K):
            cover = (first < 0) & (tv >= top[None, :, j]) & (tv <= bot[None, :, j])
            first[cover] = j
    else:
        order = np.zeros((W, 1), dtype=np.int64)
        Zs = np.ones((W, 1))
        sk = np.zeros((W, 1))
        own = np.zeros((W, 1), dtype=np.int64)
        K = 1
    any_hit = first >= 0
    flat = np.maximum(first, 0).astype(np.intp) * W + np.arange(W)[None, :]
    seg_len = np.hypot(e[:, 0], e[:, 1]) if len(e) else np.ones(1)
    s_wk = (sk * seg_len[order]).T.astype(np.float32)
    z_hit = Zs.T.astype(np.float32).ravel()[flat]
    own_f = own.T.ravel()[flat]
    kind = world.kinds[own_f]
    shade = world.shades.astype(np.float32)[own_f]
    look = world.looks.astype(np.float32)[own_f]
    segf = order.T.astype(np.float32).ravel()[flat] + sel.size * 0
    s_m = s_wk.ravel()[flat]
    h_hit = np.float32(hc) - tv * z_hit
    ground = ~any_hit & (tv > 0)
    z_g = np.float32(hc) / np.where(tv > 0, tv, np.float32(1.0))
    # texture: facades 10 texels/m, leaves 40/m, ground 6/m
    tpm = np.where(kind == KIND_CROWN, np.float32(40.0), np.float32(10.0))
    gz = np.where(ground, z_g, np.float32(0.0))
    dx = dirs[:, 0].astype(np.float32)[None, :]
    dy = dirs[:, 1].astype(np.float32)[None, :]
    segid = sel[order.T.ravel()[flat]].astype(np.float32) if sel.size else segf
    mx = np.where(any_hit, s_m * tpm + 37.0 * segid, (np.float32(x) + gz * dx) * 6.0)
    my = np.where(any_hit, h_hit * tpm + 53.0 * segid, (np.float32(y) + gz * dy) * 6.0)
    mx = _wrap(mx, float(_TEX))
    my = _wrap(my, float(_TEX)) + np.where(any_hit, np.float32(0.0), np.float32(_TEX + 1.0))
    noise = cv2.remap(_atlas(world), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    floor_h, spacing, dark, amp = look[..., 0], look[..., 1], look[..., 2], look[..., 3]
    sw = s_m - np.floor(s_m / spacing) * spacing
    hw = h_hit - np.floor(h_hit / floor_h) * floor_h
    tops = world.tops_m.astype(np.float32)[own_f]
    win = (
        (kind == KIND_BUILDING)
        & (sw > 0.3 * spacing)
        & (sw < 0.7 * spacing)
        & (hw > 0.9)
        & (hw < 2.2)
        & (h_hit > 0.8)
        & (h_hit < tops - 0.6)
    )
    facade = shade * np.where(win, dark, np.float32(1.0)) + amp * noise
    facade = np.where(kind == KIND_CROWN, shade + np.float32(38.0) * noise, facade)
    facade = np.where(kind == KIND_TRUNK, shade + np.float32(10.0) * noise, facade)
    facade = np.where(
        kind == KIND_VEHICLE,
        np.where(h_hit > 0.95, np.float32(45.0), shade) + np.float32(8.0) * noise,
        facade,
    )
    ground_val = np.float32(85.0) + np.float32(18.0) * noise
    img = np.where(any_hit, facade, np.where(ground, ground_val, _sky(world, th, k, tv)))
    return img.astype(np.float32)


def _sky(world: CityWorld, theta: float, k: FloatArray, tv: NDArray[np.float32]) -> NDArray[np.float32]:
    """Sky grey level per direction: brighter towards the horizon, soft clouds fixed to directions."""
    az = (theta - np.arctan(k)).astype(np.float32)[None, :]  # (1, W) azimuth of each column [rad]
    el = -np.arctan(tv)  # (H, 1) elevation [rad]
    base = np.float32(236.0) - np.float32(40.0) * np.clip(el / np.float32(0.9), 0, 1)
    u = _wrap(az * np.float32(_TEX / (2 * np.pi)) * 4.0, float(_TEX))
    v = _wrap(np.broadcast_to(el * np.float32(_TEX / np.pi) * 3.0, (el.shape[0], az.shape[1])), float(_TEX))
    cl = cv2.remap(
        world.cloud_texture,
        np.broadcast_to(u, v.shape).astype(np.float32),
        v.astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_WRAP,
    )
    clouds = np.float32(22.0) * np.clip(cl - np.float32(0.2), 0, 1.5)
    return np.minimum(base + clouds, np.float32(252.0))


def render_city_stereo(
    world: CityWorld,
    pose: ArrayLike,
    rig: CampusRig,
    rng: np.random.Generator | None = None,
    *,
    pitch_rad: float = 0.0,
    roll_rad: float = 0.0,
) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """Left and right uint8 images of a rectified pair from robot pose ``(x, y, theta)`` (left camera at
    the robot origin), optionally pitched and rolled (both cameras alike: still a rectified pair)."""
    p = np.asarray(pose, dtype=float).reshape(3)
    tilted = abs(pitch_rad) > 1e-9 or abs(roll_rad) > 1e-9
    R = CameraTilt(pitch_rad, roll_rad).R
    # the right camera sits baseline_m along the tilted camera's x axis: in the level frame R^T e_x
    bx = R.T @ np.array([rig.baseline_m, 0.0, 0.0])  # (x right, y down, z forward), level frame
    right_xy = (
        p[:2]
        + bx[0] * np.array([np.sin(p[2]), -np.cos(p[2])])
        + bx[2] * np.array([np.cos(p[2]), np.sin(p[2])])
    )
    margin = 0
    if tilted:
        cam = rig.camera
        ang = abs(pitch_rad) + abs(roll_rad) * max(rig.width_px, rig.height_px) / (2 * cam.focal_px)
        margin = int(np.ceil(cam.focal_px * np.tan(ang) + 0.5 * abs(roll_rad) * rig.width_px)) + 4
    views = [
        render_city_view(world, p, rig, margin_px=margin),
        render_city_view(
            world,
            np.array([right_xy[0], right_xy[1], p[2]]),
            rig,
            camera_height_m=rig.camera_height_m - bx[1],
            margin_px=margin,
        ),
    ]
    if tilted:
        cam = rig.camera
        K = np.array([[cam.focal_px, 0, cam.cx_px], [0, cam.focal_px, cam.cy_px], [0, 0, 1]])
        Kb = K.copy()
        Kb[0, 2] += margin
        Kb[1, 2] += margin
        Hm = K @ R @ np.linalg.inv(Kb)
        views = [
            cv2.warpPerspective(
                v, Hm, (rig.width_px, rig.height_px), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
            for v in views
        ]
    out = []
    for img in views:
        if rng is not None and rig.pixel_noise_std > 0:
            img = img + np.float32(rig.pixel_noise_std) * rng.standard_normal(img.shape, dtype=np.float32)
        out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return out[0], out[1]


# ----------------------------------------------------------------------------- routes
def street_graph(rough: RoughMap, *, clearance_m: float = 2.0):  # noqa: ANN201 - networkx.Graph
    """Undirected graph of the drivable streets: nodes are street vertices (merged within 0.5 m), edges
    carry ``length_m``; edges passing within ``clearance_m`` of a map building are left out."""
    import networkx as nx

    g = nx.Graph()
    polys = _Footprints([b.polygon_xy for b in rough.buildings])
    for st in rough.streets:
        pts = st.line_xy
        keys = [tuple(np.round(p / 0.5).astype(int)) for p in pts]
        for a, b, ka, kb in zip(pts[:-1], pts[1:], keys[:-1], keys[1:], strict=True):
            if ka == kb:
                continue
            mids = a + np.linspace(0.1, 0.9, max(2, int(np.hypot(*(b - a)) / 3)))[:, None] * (b - a)
            if _inside_any(mids, polys, clearance_m).any():
                continue
            g.add_node(ka, xy=a)
            g.add_node(kb, xy=b)
            g.add_edge(ka, kb, length_m=float(np.hypot(*(b - a))))
    return g


def driving_line(
    rough: RoughMap, waypoints: FloatArray, err: MapErrorModel, rng: np.random.Generator
) -> FloatArray:
    """Where a robot drives along ``waypoints`` on the map's street centre lines (:class:`MapErrorModel`):
    each waypoint moved to the right of the direction of travel by ``lane_offset_m`` plus a smooth lateral
    error (white noise on a 5 m grid, Gaussian-smoothed to ``street_error_length_m``, scaled to std
    ``sigma_street_m``); where that comes within 1.5 m of a map building, the offset is halved until clear
    (at most five times, then none)."""
    from scipy.ndimage import gaussian_filter1d

    wp = np.asarray(waypoints, dtype=float)
    if len(wp) < 2 or (err.lane_offset_m == 0 and err.sigma_street_m == 0):
        return wp.copy()
    seg = np.diff(wp, axis=0)
    seg /= np.maximum(np.hypot(*seg.T), 1e-9)[:, None]
    tangent = np.vstack([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
    tangent /= np.maximum(np.hypot(*tangent.T), 1e-9)[:, None]
    right = np.column_stack([tangent[:, 1], -tangent[:, 0]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(wp, axis=0).T))])
    grid = np.arange(0.0, s[-1] + 5.0, 5.0)
    white = rng.standard_normal(len(grid) + 40)
    smooth = gaussian_filter1d(white, err.street_error_length_m / 5.0 / 2.0, mode="wrap")[20:-20]
    smooth *= err.sigma_street_m / max(float(np.std(smooth)), 1e-9)
    offset = err.lane_offset_m + np.interp(s, grid, smooth)
    foot = _Footprints([b.polygon_xy for b in rough.buildings]) if rough.buildings else None
    for _ in range(5):
        line = wp + offset[:, None] * right
        if foot is None:
            break
        bad = foot.near(line, 1.5)
        if not bad.any():
            break
        offset[bad] *= 0.5
    else:
        offset[foot.near(wp + offset[:, None] * right, 1.5)] = 0.0
    return wp + offset[:, None] * right


def street_route(
    rough: RoughMap, rng: np.random.Generator, *, length_m: float = 1200.0, min_leg_m: float = 120.0
) -> FloatArray:
    """Waypoints ``(N, 2)`` [m] of a tour of about ``length_m`` (>= that, < 2x) along the streets: shortest
    paths between random street vertices of the largest connected street network, each leg at least
    ``min_leg_m`` long, back to the start at the end. Refuses a map without a connected street network
    of a few hundred metres."""
    import networkx as nx

    g = street_graph(rough)
    if g.number_of_edges() == 0:
        raise ConfigError(f"map {rough.name!r} has no drivable street clear of its buildings (--route auto)")
    comp = max(
        nx.connected_components(g),
        key=lambda c: sum(d["length_m"] for _, _, d in g.subgraph(c).edges(data=True)),
    )
    sub = g.subgraph(comp)
    total = sum(d["length_m"] for _, _, d in sub.edges(data=True))
    if total < 200.0:
        raise ConfigError(f"map {rough.name!r}: the largest street network is only {total:.0f} m long")
    nodes = list(sub.nodes)
    xy = np.array([sub.nodes[n]["xy"] for n in nodes])
    centre = xy.mean(axis=0)
    start = nodes[int(np.argmin(np.hypot(*(xy - centre).T)))]
    dist_from = nx.single_source_dijkstra_path_length(sub, start, weight="length_m")
    path = [start]
    length = 0.0
    current = start
    for _ in range(60):
        lengths = nx.single_source_dijkstra_path_length(sub, current, weight="length_m")
        far = [n for n, d in lengths.items() if d >= min_leg_m]
        if not far:
            break
        back = length + np.array([lengths[n] + dist_from.get(n, 0.0) for n in far])
        ok = (
            [n for n, b in zip(far, back, strict=True) if b <= 1.6 * length_m]
            if length > 0.4 * length_m
            else far
        )
        if not ok:
            break
        target = ok[int(rng.integers(len(ok)))]
        leg = nx.shortest_path(sub, current, target, weight="length_m")
        path += leg[1:]
        length += lengths[target]
        current = target
        if length >= length_m - dist_from.get(current, 0.0):
            break
    leg = nx.shortest_path(sub, current, start, weight="length_m")
    path += leg[1:]
    wp = np.array([sub.nodes[n]["xy"] for n in path])
    keep = np.ones(len(wp), dtype=bool)
    keep[1:] = np.hypot(*np.diff(wp, axis=0).T) > 0.5
    return wp[keep]
