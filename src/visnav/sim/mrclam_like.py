"""A MRCLAM-like start that can rotate a bearing-only map: a robot turning on the spot with slipping odometry.

The failure of issue 12 on an unseen MRCLAM sequence, made reproducible: the robot stands next to its
start pose and turns on the spot for a minute while its commanded-velocity odometry over-turns (the
heading it reports drifts by about 45 degrees), the only landmarks in view are two next to the start
(seen from one place: no baseline), it then drives off and maps the rest of the arena, and it sees
those two again only after about 166 s. An estimator that cannot use bearings without a baseline, or
that throws away the early bearings when the two return, builds the whole map rotated.

The true motion is integrated with exact arcs (:func:`visnav.geometry.arc_step`); the odometry is the
*commanded* velocities, as MRCLAM's are: the true turn rate divided by ``spin_turn_scale`` while turning
on the spot (and by ``drive_turn_scale`` while driving), the true speed by ``drive_speed_scale``, plus
random-walk noise of the :class:`visnav.slam.models.RateOdometryModel` form (variance per radian turned,
per metre driven, per second). An optional ``stall_s`` lets the robot stand still for that long in the
middle of the spin while its command keeps turning: a slip no random-walk noise model explains.
Bearings: the true bearing of every landmark within ``fov_rad`` of the optical axis and closer than
``max_range_m``, plus Gaussian noise, at ``camera_rate_hz``; ranges are not produced.

Layout (metres, start at the origin facing -x): landmarks 1 and 2 at (-2.5, +-0.7); seven more on an arc
of radius 4.2 about (5, 1.5), all farther than ``max_range_m`` from the start. Path: 5 s standing,
``spin_s`` turning on the spot through ``spin_turn_rad`` (two turns, ending facing landmarks 1 and 2
again), a 0.5 m-radius U-turn, 5 m straight, a 2.5 m-radius loop around the far landmarks, a U-turn,
and 8.5 m straight back through the start, between landmarks 1 and 2 (in view again from about 170 s,
with parallax as the robot passes them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, check_non_negative, check_positive
from visnav.geometry import arc_step, wrap_angle
from visnav.sensors import OdometryLog
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]

__all__ = ["SpinStartRun", "SpinStartScenario", "simulate_spin_start"]


@dataclass(frozen=True, kw_only=True)
class SpinStartScenario:
    """Configuration of :func:`simulate_spin_start` (module docstring).

    Parameters
    ----------
    spin_s : float, default=60.0
        Duration of the turn on the spot, s.
    spin_turn_rad : float, default=4 pi
        True angle turned on the spot (two turns: landmarks 1 and 2 pass through the view three times).
    spin_turn_scale : float, default=0.94
        True turn / commanded turn while turning on the spot: 0.94 makes the odometry heading drift
        by 46 degrees over the spin.
    stall_s : float, default=0.0
        Seconds in the middle of the spin during which the robot stands still while the command turns.
    drive_turn_scale, drive_speed_scale : float, default=1.0
        True / commanded turn rate and speed while driving.
    speed_mps : float, default=0.25
        Driving speed.
    k_dth : float, default=0.02, rad / rad^(1/2); k_ds : float, default=0.01, m / m^(1/2);
    k_dt_w : float, default=0.002, rad / s^(1/2)
        Random-walk odometry noise added to the commands (per radian turned, metre driven, second); small
        by default, so that the slip on the spot is what the estimators have to explain.
    bearing_sigma_rad : float, default=0.015
    camera_rate_hz : float, default=2.0
    fov_rad : float, default=0.55
        Half field of view (MRCLAM's bearings lie within +-0.58 rad).
    max_range_m : float, default=5.0
    dt_s : float, default=0.05
        Odometry period.
    """

    spin_s: float = 60.0
    spin_turn_rad: float = 4.0 * np.pi
    spin_turn_scale: float = 0.94
    stall_s: float = 0.0
    drive_turn_scale: float = 1.0
    drive_speed_scale: float = 1.0
    speed_mps: float = 0.25
    k_dth: float = 0.02
    k_ds: float = 0.01
    k_dt_w: float = 0.002
    bearing_sigma_rad: float = 0.015
    camera_rate_hz: float = 2.0
    fov_rad: float = 0.55
    max_range_m: float = 5.0
    dt_s: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "spin_s",
            "spin_turn_rad",
            "spin_turn_scale",
            "drive_turn_scale",
            "drive_speed_scale",
            "speed_mps",
            "bearing_sigma_rad",
            "camera_rate_hz",
            "fov_rad",
            "max_range_m",
            "dt_s",
        ):
            check_positive(name, getattr(self, name))
        for name in ("stall_s", "k_dth", "k_ds", "k_dt_w"):
            check_non_negative(name, getattr(self, name))
        if self.stall_s >= self.spin_s:
            raise ConfigError(f"stall_s ({self.stall_s}) must be shorter than spin_s ({self.spin_s})")

    def landmarks(self) -> dict[int, FloatArray]:
        """Landmark id -> true position (2,), metres."""
        out = {1: np.array([-2.5, 0.7]), 2: np.array([-2.5, -0.7])}
        centre = np.array([5.0, 1.5])
        for j, a in enumerate(np.radians([-90.0, -60.0, -30.0, 0.0, 30.0, 60.0, 90.0])):
            out[10 + j] = centre + 4.2 * np.array([np.cos(a), np.sin(a)])
        return out

    def segments(self) -> list[tuple[float, float, float, bool]]:
        """``(duration_s, v_mps, omega_radps, on_the_spot)`` of the true motion."""
        v = self.speed_mps
        spin_rate = self.spin_turn_rad / (self.spin_s - self.stall_s)
        half = 0.5 * (self.spin_s - self.stall_s)
        spin = [(half, 0.0, spin_rate, True)]
        if self.stall_s > 0:
            spin.append((self.stall_s, 0.0, 0.0, True))
        spin.append((half, 0.0, spin_rate, True))
        return [
            (5.0, 0.0, 0.0, False),
            *spin,
            (np.pi * 0.5 / v, v, v / 0.5, False),
            (5.0 / v, v, 0.0, False),
            (2 * np.pi * 2.5 / v, v, v / 2.5, False),
            (np.pi * 0.5 / v, v, v / 0.5, False),
            (8.5 / v, v, 0.0, False),
        ]


@dataclass(frozen=True)
class SpinStartRun:
    """A simulated run: ground truth, commanded odometry, bearings ``(t_s, ids, bearing_rad)``, landmarks."""

    truth: Trajectory
    odometry: OdometryLog
    obs_t_s: FloatArray
    obs_ids: NDArray[np.int64]
    obs_bearing_rad: FloatArray
    landmarks: dict[int, FloatArray]
    spin_end_s: float


def simulate_spin_start(scenario: SpinStartScenario, rng: np.random.Generator) -> SpinStartRun:
    """Simulate the run of ``scenario`` (module docstring); every random draw from ``rng``."""
    sc = scenario
    dt = sc.dt_s
    segs = sc.segments()
    steps = [int(round(d / dt)) for d, _, _, _ in segs]
    v = np.concatenate([np.full(n, s[1]) for n, s in zip(steps, segs, strict=True)])
    w = np.concatenate([np.full(n, s[2]) for n, s in zip(steps, segs, strict=True)])
    spot = np.concatenate([np.full(n, s[3]) for n, s in zip(steps, segs, strict=True)])
    n = v.size
    t = np.arange(n + 1) * dt
    poses = np.zeros((n + 1, 3))
    poses[0] = [0.0, 0.0, np.pi]
    for i in range(n):
        poses[i + 1] = arc_step(poses[i], v[i] * dt, w[i] * dt)
    # commands: the true motion through the scales; a stall turns in the command only
    stalled = spot & (w == 0.0)
    w_cmd = np.where(spot, w / sc.spin_turn_scale, w / sc.drive_turn_scale)
    w_cmd[stalled] = sc.spin_turn_rad / (sc.spin_s - sc.stall_s) / sc.spin_turn_scale
    v_cmd = v / sc.drive_speed_scale
    var_w = (sc.k_dth**2 * np.abs(w_cmd) * dt + sc.k_dt_w**2 * dt) / dt**2
    var_v = sc.k_ds**2 * np.abs(v_cmd) * dt / dt**2
    w_cmd = w_cmd + np.sqrt(var_w) * rng.standard_normal(n)
    v_cmd = v_cmd + np.sqrt(var_v) * rng.standard_normal(n)
    odometry = OdometryLog(t, np.append(v_cmd, 0.0), np.append(w_cmd, 0.0))
    landmarks = sc.landmarks()
    ids = np.array(sorted(landmarks), dtype=np.int64)
    pts = np.array([landmarks[i] for i in ids])
    frame = np.arange(0, n + 1, max(int(round(1.0 / (sc.camera_rate_hz * dt))), 1))
    d = pts[None, :, :] - poses[frame, None, :2]  # (F, L, 2)
    bearing = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - poses[frame, 2, None])
    seen = (np.abs(bearing) < sc.fov_rad) & (np.hypot(d[..., 0], d[..., 1]) < sc.max_range_m)
    fi, li = np.nonzero(seen)
    z = wrap_angle(bearing[fi, li] + sc.bearing_sigma_rad * rng.standard_normal(fi.size))
    spin_end = 5.0 + sc.spin_s
    return SpinStartRun(Trajectory(t, poses), odometry, t[frame[fi]], ids[li], z, landmarks, spin_end)
