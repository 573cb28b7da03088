"""Inference: EKF over a growing state, particle sets, consistency statistics; models kept apart."""

from visnav.estimation.consistency import ConsistencyResult, chi2_band, consistency_test, nees, nis
from visnav.estimation.ekf import EKF, UpdateResult, chi2_gate
from visnav.estimation.models import (
    BearingModel,
    MeasurementModel,
    MotionModel,
    RangeBearingModel,
    UnicycleModel,
)
from visnav.estimation.motion import integrate_odometry
from visnav.estimation.noise import Noise
from visnav.estimation.particles import ParticleSet, systematic_resample

__all__ = [
    "EKF",
    "BearingModel",
    "ConsistencyResult",
    "MeasurementModel",
    "MotionModel",
    "Noise",
    "ParticleSet",
    "RangeBearingModel",
    "UnicycleModel",
    "UpdateResult",
    "chi2_band",
    "chi2_gate",
    "consistency_test",
    "integrate_odometry",
    "nees",
    "nis",
    "systematic_resample",
]
