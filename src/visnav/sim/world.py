"""A planar world: walls, furniture footprints (obstacles for the scanner) and textured visual objects.

Frames and units: everything is in the world frame, metres and radians; heights ``z`` are metres
above the floor. Textures are grey ``uint8`` images indexed ``(row, col)``: row 0 is the top edge of
the poster, col 0 its left edge as seen by a viewer standing in front of it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from skimage.measure import points_in_poly

from visnav.errors import ConfigError, check_positive
from visnav.geometry import point_segment_distance

FloatArray = NDArray[np.float64]

__all__ = ["VisualObject", "Furniture", "World", "polygon_edges"]


def polygon_edges(polygon_xy: ArrayLike) -> FloatArray:
    """The closed edges of a polygon ``(K, 2)`` as segments ``(K, 4)`` ``(x0, y0, x1, y1)``."""
    p = np.asarray(polygon_xy, dtype=float)
    return np.hstack([p, np.roll(p, -1, axis=0)])


@dataclass(frozen=True, kw_only=True)
class VisualObject:
    """A flat, textured, vertical rectangle (a poster) that the camera can recognise.

    Parameters
    ----------
    object_id : int
        Identity, unique in a world (the ``subject`` of a :class:`~visnav.sensors.RangeBearingLog`).
    name : str
    centre_xy : array of shape (2,)
        Centre of the poster in the world frame [m].
    normal_rad : float
        Direction the printed side faces, world frame [rad].
    width_m, height_m : float
        Size of the poster [m].
    centre_height_m : float
        Height of the poster centre above the floor [m].
    texture : ndarray of shape (H, W), uint8
        The printed image, row 0 at the top.
    """

    object_id: int
    name: str
    centre_xy: FloatArray
    normal_rad: float
    width_m: float
    height_m: float
    centre_height_m: float
    texture: NDArray[np.uint8] = field(repr=False)

    def __post_init__(self) -> None:
        c = np.asarray(self.centre_xy, dtype=float).reshape(-1)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ConfigError(f"centre_xy ({self.centre_xy!r}) must be 2 finite numbers")
        object.__setattr__(self, "centre_xy", c)
        if not np.isfinite(self.normal_rad):
            raise ConfigError(f"normal_rad ({self.normal_rad!r}) must be finite")
        check_positive("width_m", self.width_m)
        check_positive("height_m", self.height_m)
        check_positive("centre_height_m", self.centre_height_m)
        tex = np.asarray(self.texture)
        if tex.ndim != 2 or tex.dtype != np.uint8 or min(tex.shape) < 2:
            raise ConfigError(
                f"texture of {self.name!r} must be a grey uint8 image (H, W), got {tex.dtype} {tex.shape}"
            )
        object.__setattr__(self, "texture", tex)

    @property
    def normal_xy(self) -> FloatArray:
        """Unit vector the poster faces, shape (2,)."""
        return np.array([np.cos(self.normal_rad), np.sin(self.normal_rad)])

    @property
    def right_xy(self) -> FloatArray:
        """Unit vector along the poster from its left to its right edge (texture columns), shape (2,).

        For a viewer facing the poster (looking along ``-normal``) this points to their right.
        """
        return np.array([-np.sin(self.normal_rad), np.cos(self.normal_rad)])

    def segment(self) -> FloatArray:
        """The poster's footprint on the floor plan, left edge to right edge: ``(x0, y0, x1, y1)``."""
        half = 0.5 * self.width_m * self.right_xy
        return np.concatenate([self.centre_xy - half, self.centre_xy + half])

    def corners_xyz(self) -> FloatArray:
        """The four corners in the world frame, shape (4, 3): top-left, top-right, bottom-right,
        bottom-left, matching texture pixels ``(0, 0)``, ``(0, W-1)``, ``(H-1, W-1)``, ``(H-1, 0)``."""
        x0, y0, x1, y1 = self.segment()
        top = self.centre_height_m + 0.5 * self.height_m
        bottom = self.centre_height_m - 0.5 * self.height_m
        return np.array([[x0, y0, top], [x1, y1, top], [x1, y1, bottom], [x0, y0, bottom]])


@dataclass(frozen=True, kw_only=True)
class Furniture:
    """An obstacle with a polygonal footprint ``(K >= 3, 2)`` [m] and a height [m]."""

    name: str
    footprint_xy: FloatArray
    height_m: float

    def __post_init__(self) -> None:
        p = np.asarray(self.footprint_xy, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3 or not np.all(np.isfinite(p)):
            raise ConfigError(f"footprint_xy of {self.name!r} must be finite (K >= 3, 2), got {p.shape}")
        object.__setattr__(self, "footprint_xy", p)
        check_positive("height_m", self.height_m)

    def edges(self) -> FloatArray:
        """The footprint's edges as segments, shape (K, 4)."""
        return polygon_edges(self.footprint_xy)


@dataclass(frozen=True, kw_only=True)
class World:
    """Everything the simulated sensors can see.

    Parameters
    ----------
    bounds_m : array of shape (4,)
        ``(x_min, y_min, x_max, y_max)`` of the room [m].
    walls : array of shape (M, 4)
        Wall segments ``(x0, y0, x1, y1)`` [m].
    furniture : tuple of Furniture
        Obstacles; their footprint edges block the range scanner.
    visual_objects : tuple of VisualObject
        Posters (not obstacles: they hang on walls or furniture faces).
    """

    bounds_m: FloatArray
    walls: FloatArray
    furniture: tuple[Furniture, ...] = ()
    visual_objects: tuple[VisualObject, ...] = ()

    def __post_init__(self) -> None:
        b = np.asarray(self.bounds_m, dtype=float).reshape(-1)
        if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
            raise ConfigError(f"bounds_m ({self.bounds_m!r}) must be (x_min, y_min, x_max, y_max), max > min")
        object.__setattr__(self, "bounds_m", b)
        w = np.asarray(self.walls, dtype=float).reshape(-1, 4)
        if not np.all(np.isfinite(w)):
            raise ConfigError("walls must be finite segments (M, 4)")
        object.__setattr__(self, "walls", w)
        object.__setattr__(self, "furniture", tuple(self.furniture))
        object.__setattr__(self, "visual_objects", tuple(self.visual_objects))
        ids = [o.object_id for o in self.visual_objects]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"visual object ids must be unique, got {ids}")

    @classmethod
    def box(cls, width_m: float, depth_m: float, **kwargs: Any) -> World:
        """An empty rectangular room ``[0, width_m] x [0, depth_m]`` with its four walls."""
        check_positive("width_m", width_m)
        check_positive("depth_m", depth_m)
        corners = np.array([[0.0, 0.0], [width_m, 0.0], [width_m, depth_m], [0.0, depth_m]])
        return cls(bounds_m=np.array([0.0, 0.0, width_m, depth_m]), walls=polygon_edges(corners), **kwargs)

    def obstacle_segments(self) -> FloatArray:
        """All wall and furniture edges, shape (M, 4): what blocks the range scanner."""
        parts = [self.walls] + [f.edges() for f in self.furniture]
        return np.vstack(parts)

    def object_ids(self) -> NDArray[np.int64]:
        """Ids of the visual objects, shape (L,)."""
        return np.array([o.object_id for o in self.visual_objects], dtype=np.int64)

    def object_centres_xy(self) -> FloatArray:
        """Centres of the visual objects, shape (L, 2) [m]."""
        return np.array([o.centre_xy for o in self.visual_objects]).reshape(-1, 2)

    def contains(self, points_xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether each point ``(N, 2)`` lies inside the room bounds, shape (N,)."""
        p = np.atleast_2d(np.asarray(points_xy, dtype=float))
        b = self.bounds_m
        return (p[:, 0] >= b[0]) & (p[:, 0] <= b[2]) & (p[:, 1] >= b[1]) & (p[:, 1] <= b[3])

    def clearance(self, points_xy: ArrayLike) -> FloatArray:
        """Distance of each point ``(N, 2)`` to the nearest obstacle segment, shape (N,) [m]."""
        return point_segment_distance(points_xy, self.obstacle_segments()).min(axis=1)

    def is_free(self, points_xy: ArrayLike, clearance_m: float = 0.0) -> NDArray[np.bool_]:
        """Points ``(N, 2)`` inside the room, outside all furniture and at least ``clearance_m`` from
        every obstacle segment; shape (N,)."""
        p = np.atleast_2d(np.asarray(points_xy, dtype=float))
        free = self.contains(p) & (self.clearance(p) >= clearance_m)
        for f in self.furniture:
            free &= ~points_in_poly(p, f.footprint_xy)
        return free
