"""The per-frame vision front end of paper 000-1:
stereo pair -> disparity -> walls, skylines, VPs, corners."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.vision.skyline import CornerObservation, SkylineDetector, SkylineResult, VanishingPointObservation
from visnav.vision.stereo import CameraTilt, DisparityMap, SADStereo, StereoCamera
from visnav.vision.walls import WallExtractor, WallObservation

__all__ = ["FrameFeatures", "StereoFrontEnd", "corners_at_wall_ends"]


@dataclass(frozen=True)
class FrameFeatures:
    """Everything extracted from one stereo pair."""

    disparity: DisparityMap = field(repr=False)
    walls: list[WallObservation]
    skyline: SkylineResult = field(repr=False)

    @property
    def corners(self) -> list[CornerObservation]:
        return self.skyline.corners

    @property
    def vanishing_points(self) -> list[VanishingPointObservation]:
        return self.skyline.vanishing_points


class StereoFrontEnd:
    """SAD disparity (:class:`SADStereo`), walls (:class:`WallExtractor`), skylines
    (:class:`SkylineDetector`).

    Parameters
    ----------
    camera : StereoCamera
    camera_height_m : float or None, default=None
        Enables the ground cut of the wall extractor.
    floor_height_m : float, default=3.0
        The one-floor height prior of the paper (building regions must be at least this tall).
    stereo, walls, skyline : optional
        Replace the default stages.
    corner_wall_px : float or None, default=None
        Keep a corner only where an observed wall on its building's side ends within this many columns
        of it (:func:`corners_at_wall_ends`); None keeps every corner the skyline gives.
    """

    def __init__(
        self,
        camera: StereoCamera,
        *,
        camera_height_m: float | None = None,
        floor_height_m: float = 3.0,
        stereo: SADStereo | None = None,
        walls: WallExtractor | None = None,
        skyline: SkylineDetector | None = None,
        corner_wall_px: float | None = None,
    ) -> None:
        if corner_wall_px is not None and not corner_wall_px > 0:
            raise ConfigError(f"corner_wall_px ({corner_wall_px!r}) must be > 0 or None")
        self.camera = camera
        self.corner_wall_px = corner_wall_px
        self.stereo = (
            stereo
            if stereo is not None
            else SADStereo(
                num_disparities=64,
                block_size=11,
                uniqueness_ratio=15,
                speckle_window_size=100,
                speckle_range=2,
            )
        )
        self.walls = (
            walls
            if walls is not None
            else WallExtractor(
                camera,
                camera_height_m=camera_height_m,
                floor_height_m=floor_height_m,
                min_height_m=1.0,
                min_disparity_px=2.0,
                jump_px=1.0,
                min_columns=25,
            )
        )
        self.skyline = skyline if skyline is not None else SkylineDetector(camera)

    def process(
        self,
        left: NDArray,
        right: NDArray,
        rng: np.random.Generator | None = None,
        tilt: CameraTilt | None = None,
    ) -> FrameFeatures:
        """Run all stages on a rectified pair (images of different sizes raise ConfigError). ``tilt``
        (pitch and roll of the head in this frame, e.g. from an IMU) overrides the stages' own."""
        disp = self.stereo.compute(left, right)
        walls = self.walls.extract(disp, rng, tilt)
        sky = self.skyline.detect(left, disp, tilt)
        if self.corner_wall_px is not None:
            kept = corners_at_wall_ends(sky.corners, walls, self.camera.cx_px, self.corner_wall_px)
            sky = replace(sky, corners=kept)
        return FrameFeatures(disp, walls, sky)


def corners_at_wall_ends(
    corners: list[CornerObservation], walls: list[WallObservation], cx_px: float, tol_px: float
) -> list[CornerObservation]:
    """The corners where a wall of the frame ends: a building's vertical edge is where its wall stops.

    A corner with the building on its left (``side = -1``) needs a wall whose right end ``u_max`` lies
    within ``tol_px`` columns of it, one with the building on its right a wall whose ``u_min`` does (wall
    columns are principal-point relative, corner columns raw). A jump of the skyline with no wall ending
    under it is a tree crown, a vehicle or the border of a cloud, not a building corner.
    """
    kept = []
    for c in corners:
        u = c.u_px - cx_px
        ends = [w.u_max if c.side < 0 else w.u_min for w in walls]
        if any(abs(e - u) <= tol_px for e in ends):
            kept.append(c)
    return kept
