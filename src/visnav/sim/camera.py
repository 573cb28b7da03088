"""A simulated grey camera: renders 320 x 240 images of a :class:`~visnav.sim.world.World` from a robot pose.

Every surface of the world is a textured planar polygon: the floor (the room bounds at ``z = 0``), the
ceiling, the walls (vertical, ``wall_height_m`` tall), the furniture (vertical faces and a top) and the
posters (:class:`~visnav.sim.world.VisualObject`). Each frame, per polygon:

1. transform its corners to the camera frame (:class:`~visnav.vision.camera_model.CameraMount`), cull
   it if it faces away, clip it against the near plane ``z_c >= near_m`` (so polygons partly behind the
   camera are drawn correctly), project it;
2. rasterise it in its bounding box (``cv2.fillPoly``) and z-test it with a per-pixel inverse-depth
   buffer, ``1/z_c`` being linear in ``(u, v)`` on a plane (exact occlusion, no painter's-order errors);
3. sample its texture with ``cv2.warpPerspective`` through the plane's homography
   ``H = K [R e1, R e2, R p0 + t]`` (texture pixel -> image pixel), from a mip level that matches the
   projected scale (no aliasing of far posters).

Then optional Gaussian blur (optics) and Gaussian sensor noise (``rng`` passed to :meth:`render`).
Optionally (both off by default): textured rectangles lying on the floor (:class:`FloorPatch`: mats,
tiles) and an ``illumination`` gain as a function of the world point each pixel sees (light that
changes along a corridor), applied before the blur and the noise.
Walls, floor, ceiling and furniture get mild procedural textures (smoothed noise, drawn once from
``texture_seed``), so the images are not piecewise flat.

Ground truth for evaluation: :meth:`CameraRenderer.object_visibility` gives, per poster, the projected
centre, the robot-frame bearing, the projected width and the fraction of the poster's area that is in
the image and not occluded; :meth:`CameraRenderer.visible_objects` keeps the well-visible ones.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_non_negative, check_positive
from visnav.sim.world import World
from visnav.vision.camera_model import CameraMount, PinholeCamera

FloatArray = NDArray[np.float64]

__all__ = [
    "CameraRenderer",
    "FloorPatch",
    "ObjectImage",
    "ObjectVisibility",
    "VisibleObject",
    "object_images",
    "select_visible",
]

_NO_SURFACE = -1


class VisibleObject(NamedTuple):
    """Ground truth of a well-visible poster: id, projected centre ``(u, v)`` [px], robot bearing [rad]."""

    object_id: int
    centre_px: FloatArray
    bearing_rad: float


@dataclass(frozen=True)
class ObjectVisibility:
    """How a poster appears in one frame.

    Attributes
    ----------
    object_id : int
    centre_px : ndarray of shape (2,)
        Projection ``(u, v)`` of the poster centre [px]; NaN when the centre is behind the camera.
    bearing_rad : float
        Robot-frame bearing of the centre (counter-clockwise positive), from the camera position; NaN
        when behind.
    width_px : float
        Horizontal extent of the poster's projection (near-clipped) [px].
    visible_fraction : float
        Pixels of the poster actually drawn (in the image, facing the camera, not occluded) divided by
        the area of its whole projection [0, 1].
    facing : bool
        Whether the printed side faces the camera.
    """

    object_id: int
    centre_px: FloatArray
    bearing_rad: float
    width_px: float
    visible_fraction: float
    facing: bool


@dataclass(frozen=True)
class ObjectImage:
    """A frontal image of a poster, as a user would photograph it for the object database."""

    object_id: int
    name: str
    image: NDArray[np.uint8]
    centre_px: FloatArray


@dataclass(frozen=True, kw_only=True)
class FloorPatch:
    """A textured axis-aligned rectangle lying on the floor (a mat, a tiled area).

    Parameters
    ----------
    x_range_m, y_range_m : (float, float)
        ``(min, max)`` extent in the world frame [m].
    texture : ndarray of shape (H, W), uint8
        Texture row ``r`` runs along ``+y`` from ``y_min``, column ``c`` along ``+x`` from ``x_min``.
    height_m : float, default=0.002
        Height above the floor (it must win the depth test against the floor itself).
    """

    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]
    texture: NDArray[np.uint8] = field(repr=False)
    height_m: float = 0.002

    def __post_init__(self) -> None:
        (x0, x1), (y0, y1) = self.x_range_m, self.y_range_m
        if not (np.isfinite([x0, x1, y0, y1]).all() and x1 > x0 and y1 > y0):
            raise ConfigError(
                f"floor patch ranges {self.x_range_m!r}, {self.y_range_m!r} must be (min < max)"
            )
        tex = np.asarray(self.texture)
        if tex.ndim != 2 or tex.dtype != np.uint8 or min(tex.shape) < 2:
            raise ConfigError(
                f"floor patch texture must be a grey uint8 image (H, W), got {tex.dtype} {tex.shape}"
            )
        check_positive("height_m", self.height_m)


@dataclass(frozen=True)
class _Surface:
    """A planar polygon with a texture: ``X(col, row) = p0 + col * e1 + row * e2`` (world, metres)."""

    corners: FloatArray  # (K, 3) world
    p0: FloatArray  # (3,)
    e1: FloatArray  # (3,) world displacement per texture column
    e2: FloatArray  # (3,) per texture row
    normal: FloatArray  # (3,) unit; the side that is drawn
    two_sided: bool
    mips: tuple[NDArray[np.uint8], ...] = field(repr=False)
    object_index: int  # index into world.visual_objects, or -1


def object_images(world: World, *, margin_px: int = 16, background: int = 128) -> list[ObjectImage]:
    """Frontal images of every poster of ``world`` with their centres, to build an object database.

    Each image is the poster's texture framed by ``margin_px`` of uniform ``background`` grey (as if
    photographed straight on against a plain wall); ``centre_px = ((W - 1) / 2 + margin, (H - 1) / 2 +
    margin)`` is the poster centre in ``(u, v)``.
    """
    if margin_px < 0:
        raise ConfigError(f"margin_px ({margin_px!r}) must be >= 0")
    out = []
    for obj in world.visual_objects:
        tex = obj.texture
        m = int(margin_px)
        img = cv2.copyMakeBorder(tex, m, m, m, m, cv2.BORDER_CONSTANT, value=int(background))
        h, w = tex.shape
        centre = np.array([0.5 * (w - 1) + margin_px, 0.5 * (h - 1) + margin_px])
        out.append(ObjectImage(obj.object_id, obj.name, cast(NDArray[np.uint8], img), centre))
    return out


def _mip_levels(texture: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], ...]:
    levels: list[NDArray[np.uint8]] = [np.ascontiguousarray(texture)]
    while min(levels[-1].shape) >= 16:
        levels.append(cast(NDArray[np.uint8], cv2.pyrDown(levels[-1])))
    return tuple(levels)


def _procedural_texture(
    rng: np.random.Generator, shape: tuple[float, float], base: float, contrast: float
) -> NDArray[np.uint8]:
    """Mild texture: smoothed noise at two scales around a base grey."""
    rows, cols = max(2, int(shape[0])), max(2, int(shape[1]))
    coarse = cv2.GaussianBlur(rng.standard_normal((rows, cols)).astype(np.float32), (0, 0), 6.0)
    fine = cv2.GaussianBlur(rng.standard_normal((rows, cols)).astype(np.float32), (0, 0), 1.2)
    tex = coarse / (coarse.std() + 1e-6) + 0.5 * fine / (fine.std() + 1e-6)
    return np.clip(base + contrast * tex, 0, 255).astype(np.uint8)


def _clip_near(points_c: FloatArray, near_m: float) -> FloatArray:
    """Sutherland-Hodgman clip of a polygon ``(K, 3)`` (camera frame) to ``z >= near_m``."""
    z = points_c[:, 2]
    if np.all(z >= near_m):
        return points_c
    if np.all(z < near_m):
        return points_c[:0]
    out = []
    k = points_c.shape[0]
    for i in range(k):
        a, b = points_c[i], points_c[(i + 1) % k]
        a_in, b_in = a[2] >= near_m, b[2] >= near_m
        if a_in:
            out.append(a)
        if a_in != b_in:
            s = (near_m - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


def _polygon_area(uv: FloatArray) -> float:
    x, y = uv[:, 0], uv[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


class CameraRenderer:
    """Renders grey camera images of a world (any :class:`~visnav.sim.world.World`).

    Parameters
    ----------
    world : World
    camera : PinholeCamera, default=PinholeCamera.from_hfov() (320 x 240, 60 deg)
    mount : CameraMount, default=CameraMount() (on the axle centre, 0.8 m high, looking along +x)
    noise_sigma : float, default=2.0
        Standard deviation of the additive Gaussian sensor noise [grey levels].
    blur_sigma : float, default=0.0
        Gaussian blur of the optics [px] (0: none).
    wall_height_m : float, default=2.5
        Height of the walls and of the ceiling.
    texture_px_per_m : float, default=50.0
        Resolution of the procedural wall / floor / furniture textures.
    texture_seed : int, default=0
        Seed of the procedural textures (drawn once here; the per-frame noise uses ``render``'s rng).
    near_m : float, default=0.05
        Near clipping plane.
    floor_patches : sequence of FloorPatch, default=()
        Textured rectangles drawn on the floor.
    illumination : callable or None, default=None
        ``illumination(points_xyz) -> gain``: for world points ``(N, 3)`` [m], the factor ``(N,)``
        (>= 0) that multiplies the grey level of the pixel seeing each point; ``None``: uniform light.

    Examples
    --------
    >>> from visnav.sim.living_room import living_room_world
    >>> r = CameraRenderer(living_room_world())
    >>> r.render([4.0, 1.7, 0.0], np.random.default_rng(0)).shape
    (240, 320)
    """

    def __init__(
        self,
        world: World,
        camera: PinholeCamera | None = None,
        *,
        mount: CameraMount | None = None,
        noise_sigma: float = 2.0,
        blur_sigma: float = 0.0,
        wall_height_m: float = 2.5,
        texture_px_per_m: float = 50.0,
        texture_seed: int = 0,
        near_m: float = 0.05,
        floor_patches: Sequence[FloorPatch] = (),
        illumination: Callable[[FloatArray], FloatArray] | None = None,
    ) -> None:
        if not isinstance(world, World):
            raise ConfigError(f"world must be a visnav.sim.world.World, got {type(world).__name__}")
        self.world = world
        self.camera = PinholeCamera.from_hfov() if camera is None else camera
        self.mount = CameraMount() if mount is None else mount
        self.noise_sigma = check_non_negative("noise_sigma", noise_sigma)
        self.blur_sigma = check_non_negative("blur_sigma", blur_sigma)
        self.wall_height_m = check_positive("wall_height_m", wall_height_m)
        self.texture_px_per_m = check_positive("texture_px_per_m", texture_px_per_m)
        self.texture_seed = texture_seed
        self.near_m = check_positive("near_m", near_m)
        self.floor_patches = tuple(floor_patches)
        if not all(isinstance(p, FloorPatch) for p in self.floor_patches):
            raise ConfigError("floor_patches must be visnav.sim.camera.FloorPatch objects")
        if illumination is not None and not callable(illumination):
            raise ConfigError(f"illumination must be callable or None, got {type(illumination).__name__}")
        self.illumination = illumination
        self._surfaces = self._build_surfaces(np.random.default_rng(texture_seed))
        cam = self.camera
        self._u = ((np.arange(cam.width) - cam.cx) / cam.fx).astype(np.float32)
        self._v = ((np.arange(cam.height) - cam.cy) / cam.fy).astype(np.float32)

    # ------------------------------------------------------------------ scene
    def _build_surfaces(self, rng: np.random.Generator) -> list[_Surface]:
        ppm, h_wall = self.texture_px_per_m, self.wall_height_m
        out: list[_Surface] = []
        x0, y0, x1, y1 = self.world.bounds_m
        up = np.array([0.0, 0.0, 1.0])
        for z, normal, base in ((0.0, up, 105.0), (h_wall, -up, 200.0)):
            corners = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
            shape = (min(4096, (y1 - y0) * ppm), min(4096, (x1 - x0) * ppm))
            tex = _procedural_texture(rng, shape, base, 10.0)
            e1 = np.array([(x1 - x0) / (tex.shape[1] - 1), 0.0, 0.0])
            e2 = np.array([0.0, (y1 - y0) / (tex.shape[0] - 1), 0.0])
            out.append(_Surface(corners, corners[0], e1, e2, normal, False, _mip_levels(tex), -1))
        for seg in self.world.walls:
            out.append(self._vertical_quad(rng, seg, 0.0, h_wall, 170.0, two_sided=True))
        for k, furn in enumerate(self.world.furniture):
            fp = furn.footprint_xy
            ccw = float(np.sum(fp[:, 0] * np.roll(fp[:, 1], -1) - np.roll(fp[:, 0], -1) * fp[:, 1])) > 0
            base = 70.0 + 25.0 * (k % 4)
            for p, q in zip(fp, np.roll(fp, -1, axis=0), strict=True):
                seg = np.concatenate([p, q]) if ccw else np.concatenate([q, p])
                out.append(self._vertical_quad(rng, seg, 0.0, furn.height_m, base, two_sided=False))
            corners = np.column_stack([fp, np.full(len(fp), furn.height_m)])
            lo, hi = fp.min(axis=0), fp.max(axis=0)
            shape = (max(2, (hi[1] - lo[1]) * ppm), max(2, (hi[0] - lo[0]) * ppm))
            tex = _procedural_texture(rng, shape, base + 20.0, 8.0)
            e1 = np.array([(hi[0] - lo[0]) / (tex.shape[1] - 1), 0.0, 0.0])
            e2 = np.array([0.0, (hi[1] - lo[1]) / (tex.shape[0] - 1), 0.0])
            p0 = np.array([lo[0], lo[1], furn.height_m])
            out.append(_Surface(corners, p0, e1, e2, up, False, _mip_levels(tex), -1))
        for patch in self.floor_patches:  # before the posters: _visibility counts those last
            (px0, px1), (py0, py1), z = patch.x_range_m, patch.y_range_m, patch.height_m
            corners = np.array([[px0, py0, z], [px1, py0, z], [px1, py1, z], [px0, py1, z]])
            rows, cols = patch.texture.shape
            e1 = np.array([(px1 - px0) / (cols - 1), 0.0, 0.0])
            e2 = np.array([0.0, (py1 - py0) / (rows - 1), 0.0])
            out.append(_Surface(corners, corners[0], e1, e2, up, False, _mip_levels(patch.texture), -1))
        for i, obj in enumerate(self.world.visual_objects):
            c = obj.corners_xyz()  # TL, TR, BR, BL = texture (0,0), (0,W-1), (H-1,W-1), (H-1,0)
            rows, cols = obj.texture.shape
            e1 = (c[1] - c[0]) / (cols - 1)
            e2 = (c[3] - c[0]) / (rows - 1)
            normal = np.array([*obj.normal_xy, 0.0])
            out.append(_Surface(c, c[0], e1, e2, normal, False, _mip_levels(obj.texture), i))
        return out

    def _vertical_quad(
        self, rng: np.random.Generator, seg: FloatArray, z0: float, z1: float, base: float, *, two_sided: bool
    ) -> _Surface:
        """Vertical rectangle over segment ``(x0, y0, x1, y1)``; normal to the segment's right... left."""
        a, b = np.asarray(seg[:2], dtype=float), np.asarray(seg[2:], dtype=float)
        length = float(np.linalg.norm(b - a))
        ppm = self.texture_px_per_m
        tex = _procedural_texture(rng, (max(2, (z1 - z0) * ppm), max(2, min(4096, length * ppm))), base, 9.0)
        corners = np.array([[*a, z1], [*b, z1], [*b, z0], [*a, z0]])
        d = (b - a) / max(length, 1e-12)
        normal = np.array([d[1], -d[0], 0.0])  # right of a->b: outward for a counter-clockwise footprint
        e1 = (corners[1] - corners[0]) / (tex.shape[1] - 1)
        e2 = (corners[3] - corners[0]) / (tex.shape[0] - 1)
        return _Surface(corners, corners[0], e1, e2, normal, two_sided, _mip_levels(tex), -1)

    # ----------------------------------------------------------------- raster
    def _rasterise(
        self, T_world_robot: ArrayLike, textured: bool
    ) -> tuple[NDArray[np.uint8] | None, NDArray[np.int16], list[tuple[float, float]]]:
        """Draw every surface with a z-buffer; returns (image or None, surface index per pixel,
        per poster ``(projected area, width)`` in px)."""
        pose = np.asarray(T_world_robot, dtype=float).reshape(-1)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ConfigError(f"pose ({T_world_robot!r}) must be 3 finite numbers (x, y, theta)")
        cam = self.camera
        R, t = self.mount.world_to_camera(pose)
        K = cam.K
        height, width = cam.shape
        inv_z = np.zeros((height, width), np.float32)
        ids = np.full((height, width), _NO_SURFACE, np.int16)
        image = np.full((height, width), 128, np.uint8) if textured else None
        poster_geom = [(0.0, 0.0)] * len(self.world.visual_objects)
        for k, s in enumerate(self._surfaces):
            pc = s.corners @ R.T + t
            n_c = R @ s.normal
            d_c = float(n_c @ pc[0])  # plane: n_c . X = d_c ; facing the camera iff d_c < 0
            if abs(d_c) < 1e-9 or (d_c > 0 and not s.two_sided):
                continue
            clipped = _clip_near(pc, self.near_m)
            if clipped.shape[0] < 3:
                continue
            uv = clipped[:, :2] / clipped[:, 2:3] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
            if s.object_index >= 0:
                poster_geom[s.object_index] = (_polygon_area(uv), float(np.ptp(uv[:, 0])))
            u0, v0 = max(0, int(np.floor(uv[:, 0].min()))), max(0, int(np.floor(uv[:, 1].min())))
            u1, v1 = (
                min(width, int(np.ceil(uv[:, 0].max())) + 1),
                min(height, int(np.ceil(uv[:, 1].max())) + 1),
            )
            if u1 <= u0 or v1 <= v0:
                continue
            mask = np.zeros((v1 - v0, u1 - u0), np.uint8)
            pts = np.round((uv - [u0, v0]) * 16.0).astype(np.int32)
            cv2.fillPoly(mask, [pts], 1, lineType=cv2.LINE_8, shift=4)
            a, b, c = (n_c / d_c).astype(np.float32)  # X = z (x_n, y_n, 1) on the plane: 1/z = n . ray / d
            plane_inv_z = a * self._u[None, u0:u1] + b * self._v[v0:v1, None] + c
            win = (mask > 0) & (plane_inv_z > inv_z[v0:v1, u0:u1])
            if not win.any():
                continue
            inv_z[v0:v1, u0:u1][win] = plane_inv_z[win]
            ids[v0:v1, u0:u1][win] = k
            if image is not None:
                patch = self._warp_texture(s, R, t, K, float(clipped[:, 2].min()), (u0, v0, u1, v1))
                image[v0:v1, u0:u1][win] = patch[win]
        if image is not None and self.illumination is not None:
            image = self._illuminate(image, inv_z, R, t)
        return image, ids, poster_geom

    def _illuminate(
        self, image: NDArray[np.uint8], inv_z: NDArray[np.float32], R: FloatArray, t: FloatArray
    ) -> NDArray[np.uint8]:
        """Multiply every pixel by ``illumination`` of the world point it sees (vectorised): the point
        is ``C + z R^T (x_n, y_n, 1)`` with ``C = -R^T t`` the camera centre and ``z = 1 / inv_z``."""
        assert self.illumination is not None
        z = 1.0 / np.maximum(inv_z, np.float32(1e-6))
        Rt = R.T.astype(np.float32)
        centre = (-R.T @ t).astype(np.float32)
        pts = np.empty(image.shape + (3,), np.float32)
        for k in range(3):  # world coordinate k of every pixel's point
            ray = Rt[k, 0] * self._u[None, :] + Rt[k, 1] * self._v[:, None] + Rt[k, 2]
            pts[..., k] = centre[k] + z * ray
        gain = np.asarray(self.illumination(pts.reshape(-1, 3)), dtype=np.float32).reshape(image.shape)
        if not np.all(np.isfinite(gain)) or gain.min() < 0:
            raise ConfigError("illumination must return one finite gain >= 0 per point")
        gain[inv_z <= 0] = 1.0  # pixels that see no surface
        return cv2.convertScaleAbs(image.astype(np.float32) * gain)

    def _warp_texture(
        self, s: _Surface, R: FloatArray, t: FloatArray, K: FloatArray, z_near: float, box: tuple[int, ...]
    ) -> NDArray[np.uint8]:
        """The surface's texture warped into the image box ``(u0, v0, u1, v1)``; the mip level is chosen
        so that one texel covers about one pixel at the nearest visible depth ``z_near``."""
        u0, v0, u1, v1 = box
        texel_m = cast(float, min(np.linalg.norm(s.e1), np.linalg.norm(s.e2)))
        scale = self.camera.fx * texel_m / z_near  # image px per texel
        level = int(np.clip(np.floor(np.log2(max(1.0 / max(scale, 1e-9), 1.0))), 0, len(s.mips) - 1))
        f = float(2**level)
        H = K @ np.column_stack([R @ s.e1 * f, R @ s.e2 * f, R @ s.p0 + t])
        H = np.array([[1.0, 0.0, -u0], [0.0, 1.0, -v0], [0.0, 0.0, 1.0]]) @ H
        warped = cv2.warpPerspective(
            s.mips[level], H, (u1 - u0, v1 - v0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        return cast(NDArray[np.uint8], warped)

    def _finish(self, image: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        img = image.astype(np.float32)
        if self.blur_sigma > 0:
            img = cast(NDArray[np.float32], cv2.GaussianBlur(img, (0, 0), self.blur_sigma))
        if self.noise_sigma > 0:
            img += np.float32(self.noise_sigma) * rng.standard_normal(img.shape, dtype=np.float32)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    # ----------------------------------------------------------------- public
    def render(self, T_world_robot: ArrayLike, rng: np.random.Generator) -> NDArray[np.uint8]:
        """The grey image seen from robot pose ``T_world_robot = (x, y, theta)``, shape (height, width) uint8.

        ``rng`` draws the sensor noise (it is not used when ``noise_sigma == 0``).
        """
        if not isinstance(rng, np.random.Generator):
            raise ConfigError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        image, _, _ = self._rasterise(T_world_robot, textured=True)
        assert image is not None
        return self._finish(image, rng)

    def render_with_truth(
        self, T_world_robot: ArrayLike, rng: np.random.Generator
    ) -> tuple[NDArray[np.uint8], list[ObjectVisibility]]:
        """:meth:`render` plus :meth:`object_visibility` from the same rasterisation (no extra cost)."""
        if not isinstance(rng, np.random.Generator):
            raise ConfigError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        image, ids, geom = self._rasterise(T_world_robot, textured=True)
        assert image is not None
        return self._finish(image, rng), self._visibility(T_world_robot, ids, geom)

    def object_visibility(self, T_world_robot: ArrayLike) -> list[ObjectVisibility]:
        """Per poster (world order): projected centre, bearing, width and visible fraction; see module doc."""
        _, ids, geom = self._rasterise(T_world_robot, textured=False)
        return self._visibility(T_world_robot, ids, geom)

    def visible_objects(
        self, T_world_robot: ArrayLike, *, min_visible_fraction: float = 0.8, min_width_px: float = 20.0
    ) -> list[VisibleObject]:
        """Posters that are mostly in view and unoccluded: ``visible_fraction >= min_visible_fraction``,
        projected width ``>= min_width_px`` and centre inside the image; ``(object_id, centre_px,
        bearing_rad)`` each, the ground truth for evaluating recognition."""
        return select_visible(
            self.object_visibility(T_world_robot), self.camera, min_visible_fraction, min_width_px
        )

    def _visibility(
        self, T_world_robot: ArrayLike, ids: NDArray[np.int16], geom: list[tuple[float, float]]
    ) -> list[ObjectVisibility]:
        objects = self.world.visual_objects
        if not objects:
            return []
        R, t = self.mount.world_to_camera(T_world_robot)
        counts = np.bincount(ids.ravel().astype(np.int64) + 1, minlength=len(self._surfaces) + 1)[1:]
        first = len(self._surfaces) - len(objects)
        centres = np.array([[*o.centre_xy, o.centre_height_m] for o in objects]) @ R.T + t
        uv, front = self.camera.project(centres)
        bearings = np.where(front, self.mount.bearing_in_robot(self.camera.bearing_of_u(uv[:, 0])), np.nan)
        cam_xy = self.mount.camera_pose_world(T_world_robot)[:2]
        out = []
        for i, obj in enumerate(objects):
            area, width_px = geom[i]
            facing = bool(np.dot(cam_xy - obj.centre_xy, obj.normal_xy) > 0)
            frac = float(min(1.0, counts[first + i] / area)) if area > 0 else 0.0
            out.append(ObjectVisibility(obj.object_id, uv[i], float(bearings[i]), width_px, frac, facing))
        return out


def select_visible(
    visibility: list[ObjectVisibility],
    camera: PinholeCamera,
    min_visible_fraction: float,
    min_width_px: float,
) -> list[VisibleObject]:
    """The entries of ``visibility`` that pass the thresholds of :meth:`CameraRenderer.visible_objects`."""
    return [
        VisibleObject(o.object_id, o.centre_px, o.bearing_rad)
        for o in visibility
        if o.facing
        and o.visible_fraction >= min_visible_fraction
        and o.width_px >= min_width_px
        and bool(camera.in_image(o.centre_px[None, :])[0])
    ]
