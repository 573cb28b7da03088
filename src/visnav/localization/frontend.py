"""The per-frame vision front end of paper 000-1:
stereo pair -> disparity -> walls, skylines, VPs, corners."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from visnav.vision.skyline import CornerObservation, SkylineDetector, SkylineResult, VanishingPointObservation
from visnav.vision.stereo import CameraTilt, DisparityMap, SADStereo, StereoCamera
from visnav.vision.walls import WallExtractor, WallObservation

__all__ = ["FrameFeatures", "StereoFrontEnd"]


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
    ) -> None:
        self.camera = camera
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
        return FrameFeatures(disp, walls, sky)
