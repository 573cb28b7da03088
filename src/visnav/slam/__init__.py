"""Bearing-only EKF SLAM with particle-filter landmark initialisation (Kim et al., URAI 2006).

:class:`BearingOnlySlam` runs the EKF of :mod:`visnav.estimation` over ``[x, y, theta, landmarks]``;
the landmark initialisation strategies (``"paper"``, ``"consistent"``, ``"inverse-depth"``) live in
:mod:`visnav.slam.initialization`, the inverse-depth bearing model and the rate-based odometry noise
in :mod:`visnav.slam.models` (with :class:`CalibratedOdometryModel`, odometry whose turn-rate
(and optionally speed) scale is estimated online as extra robot states).

:class:`BearingOnlySmoother` (:mod:`visnav.slam.smoother`) is the smoothing alternative: a factor graph
of keyframe poses and landmarks with odometry and bearing factors (:mod:`visnav.slam.factors`), solved by
Levenberg-Marquardt and re-solved as the data arrives.
"""

from visnav.slam.ekf_slam import BearingOnlySlam, LandmarkEstimate, SlamResult, SlamStats
from visnav.slam.initialization import (
    INIT_MODES,
    InverseDepthInitializer,
    LandmarkInitializer,
    ParticleInitializer,
    landmark_point,
    make_initializer,
)
from visnav.slam.models import (
    CalibratedOdometryModel,
    InverseDepthBearingModel,
    RateOdometryModel,
    inverse_depth_to_point,
)
from visnav.slam.smoother import BearingOnlySmoother

__all__ = [
    "INIT_MODES",
    "BearingOnlySlam",
    "BearingOnlySmoother",
    "CalibratedOdometryModel",
    "InverseDepthBearingModel",
    "InverseDepthInitializer",
    "LandmarkEstimate",
    "LandmarkInitializer",
    "ParticleInitializer",
    "RateOdometryModel",
    "SlamResult",
    "SlamStats",
    "inverse_depth_to_point",
    "landmark_point",
    "make_initializer",
]
