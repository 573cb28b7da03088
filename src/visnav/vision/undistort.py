"""Camera intrinsics from a recording: a :class:`~visnav.vision.camera_model.PinholeCamera` and undistortion.

A ROS ``CameraInfo`` (:class:`visnav.sensors.CameraInfo`) gives ``K`` and the plumb-bob (Brown-Conrady)
coefficients ``D = (k1, k2, p1, p2, k3)``. :class:`Undistorter` removes the distortion once per frame with
a remap table built at construction (``cv2.initUndistortRectifyMap``, the new camera matrix kept equal
to ``K``), so the undistorted frames follow the ideal pinhole model of ``K`` and bearings come from
:meth:`PinholeCamera.bearing_of_u`. Without distortion the frames pass through unchanged.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.sensors import CameraInfo
from visnav.vision.camera_model import PinholeCamera

__all__ = ["Undistorter", "pinhole_from_info"]


def pinhole_from_info(info: CameraInfo) -> PinholeCamera:
    """The ideal pinhole camera of ``info.K`` and ``info``'s image size."""
    K = info.K
    return PinholeCamera(
        width=info.width, height=info.height, fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]),
        cy=float(K[1, 2]),
    )


class Undistorter:
    """Undistorts grey frames of a camera ``info`` (module notes); ``camera`` is the pinhole model after."""

    def __init__(self, info: CameraInfo) -> None:
        self.info = info
        self.camera = pinhole_from_info(info)
        self._maps = None
        if info.distorted:
            self._maps = cv2.initUndistortRectifyMap(
                info.K, info.D, None, info.K, (info.width, info.height), cv2.CV_16SC2
            )

    def __call__(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The undistorted frame (the frame itself when the camera has no distortion)."""
        if image.shape[:2] != self.camera.shape:
            raise ConfigError(
                f"frame of shape {image.shape[:2]} does not match the camera's {self.camera.shape} "
                "(CameraInfo)"
            )
        if self._maps is None:
            return image
        return np.asarray(cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR))
