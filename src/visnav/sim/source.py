"""A simulated run as a :class:`~visnav.sensors.SensorSource`: what the robot's sensors report, and the truth.

:class:`SimulatorSource` wraps a :class:`~visnav.sim.scenario.SimulationResult` of any world with visual
objects. Its camera (:class:`~visnav.sim.camera.CameraRenderer`, 320 x 240, 60 degrees) renders a frame
from the *true* pose at every ``1 / camera_rate_hz`` seconds when :meth:`frames` is iterated (one frame
in memory at a time); each frame carries the renderer's visibility of every poster as ``truth`` for
evaluation. ``bearings="geometry"`` gives instead the true bearings of the well-visible posters plus
Gaussian noise (:func:`geometric_bearings`, no rendering), as the source's own detector.

Randomness: the rendering noise is drawn from ``numpy.random.default_rng(seed)`` created anew at each
iteration of :meth:`frames` (the same frames every time), the geometric bearings' noise from another
``default_rng(seed)``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.geometry import segment_intersection, wrap_angle
from visnav.sensors import CameraFrame, CameraInfo, OdometryLog, RangeBearingLog, ScanLog
from visnav.sim.camera import CameraRenderer, ObjectImage, object_images
from visnav.sim.scenario import SimulationResult
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]

__all__ = ["SimulatorSource", "frame_times", "geometric_bearings"]


def frame_times(truth: Trajectory, rate_hz: float, max_time_s: float | None) -> FloatArray:
    """Camera times ``t0, t0 + 1/rate_hz, ...`` up to the end of ``truth`` (or ``t0 + max_time_s``)."""
    if not rate_hz > 0:
        raise ConfigError(f"camera_rate_hz ({rate_hz!r}) must be > 0")
    t_end = truth.t_s[-1] if max_time_s is None else min(truth.t_s[-1], truth.t_s[0] + max_time_s)
    return np.arange(truth.t_s[0], t_end, 1.0 / rate_hz)


def geometric_bearings(
    sim: SimulationResult,
    *,
    camera_rate_hz: float = 5.0,
    sigma_rad: float = 0.003,
    seed: int = 0,
    max_time_s: float | None = None,
    fov_deg: float = 56.0,
    max_range_m: float = 8.0,
    max_incidence_deg: float = 70.0,
) -> RangeBearingLog:
    """True bearings of the posters in view plus Gaussian noise (no rendering): a fast stand-in for pixels.

    A poster is seen when its centre is within ``fov_deg / 2`` of the optical axis, within
    ``max_range_m``, faces the camera at less than ``max_incidence_deg`` and no wall or furniture edge
    crosses the line of sight. ``range_m`` is NaN (bearing-only).
    """
    rng = np.random.default_rng(seed)
    world = sim.world
    times = frame_times(sim.ground_truth, camera_rate_hz, max_time_s)
    poses = sim.ground_truth.interpolate(times).poses
    centres = world.object_centres_xy()
    ids = world.object_ids()
    normals = np.array([o.normal_xy for o in world.visual_objects])
    # what blocks the view of a poster hung ~1 m high from a camera 0.8 m high: walls and tall furniture
    tall = [f.edges() for f in world.furniture if f.height_m >= 0.75]
    obstacles = np.vstack([world.walls, *tall])
    half_fov = np.deg2rad(fov_deg) / 2
    t_out, id_out, b_out = [], [], []
    for t, pose in zip(times, poses, strict=True):
        d = centres - pose[:2]
        rng_m = np.hypot(d[:, 0], d[:, 1])
        bearing = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[2])
        facing = -(d * normals).sum(axis=1) / np.maximum(rng_m, 1e-9) > np.cos(np.deg2rad(max_incidence_deg))
        for i in np.flatnonzero((np.abs(bearing) < half_fov) & (rng_m < max_range_m) & facing):
            # shorten the sight line a little so the poster's own wall does not occlude it
            end = pose[:2] + d[i] * (1 - 0.05 / rng_m[i])
            sight = np.concatenate([pose[:2], end])
            if any(segment_intersection(sight, seg) is not None for seg in obstacles):
                continue
            t_out.append(t)
            id_out.append(int(ids[i]))
            b_out.append(float(wrap_angle(bearing[i] + sigma_rad * rng.standard_normal())))
    n = len(t_out)
    return RangeBearingLog(np.asarray(t_out, float), np.asarray(id_out, np.int64), np.full(n, np.nan),
                           np.asarray(b_out, float))


class SimulatorSource:
    """A simulated run as a sensor source (module notes).

    Parameters
    ----------
    sim : SimulationResult
    camera_rate_hz : float, default=5.0
    seed : int, default=0
        Seed of the rendering noise (and of the geometric bearings' noise).
    max_time_s : float, optional
        Only the first ``max_time_s`` seconds (odometry and frames).
    bearings : {"pixels", "geometry"}, default="pixels"
        ``geometry``: :meth:`bearings` returns :func:`geometric_bearings`; ``pixels``: None (recognise
        the :meth:`frames`).
    bearing_sigma_rad : float, default=0.003
        Noise of the geometric bearings.
    renderer : CameraRenderer, optional
        Default: ``CameraRenderer(sim.world)``.
    """

    def __init__(
        self,
        sim: SimulationResult,
        *,
        camera_rate_hz: float = 5.0,
        seed: int = 0,
        max_time_s: float | None = None,
        bearings: str = "pixels",
        bearing_sigma_rad: float = 0.003,
        renderer: CameraRenderer | None = None,
        name: str = "simulator",
    ) -> None:
        if bearings not in ("pixels", "geometry"):
            raise ConfigError(f"bearings ({bearings!r}) must be 'pixels' or 'geometry'")
        self.sim = sim
        self.name = name
        self.camera_rate_hz = camera_rate_hz
        self.seed = seed
        self.max_time_s = max_time_s
        self.bearing_mode = bearings
        self.bearing_sigma_rad = bearing_sigma_rad
        self._renderer = renderer
        self.times_s = frame_times(sim.ground_truth, camera_rate_hz, max_time_s)

    @property
    def renderer(self) -> CameraRenderer:
        if self._renderer is None:
            self._renderer = CameraRenderer(self.sim.world)
        return self._renderer

    # ------------------------------------------------------------------ robot side
    def odometry(self) -> OdometryLog:
        odo = self.sim.odometry
        if self.max_time_s is None:
            return odo
        keep = odo.t_s <= odo.t_s[0] + self.max_time_s
        return OdometryLog(odo.t_s[keep], odo.v_mps[keep], odo.omega_radps[keep])

    def scans(self) -> ScanLog | None:
        return self.sim.scans

    def camera(self) -> CameraInfo:
        cam = self.renderer.camera
        return CameraInfo(cam.width, cam.height, cam.K)

    def frames(self, on_frame: Callable[[int, int], None] | None = None) -> Iterator[CameraFrame]:
        """Rendered grey frames along the true trajectory, each with the posters' visibility as ``truth``."""
        rng = np.random.default_rng(self.seed)
        poses = self.sim.ground_truth.interpolate(self.times_s).poses
        for k, (t, pose) in enumerate(zip(self.times_s, poses, strict=True)):
            image, visibility = self.renderer.render_with_truth(pose, rng)
            yield CameraFrame(float(t), image, visibility)
            if on_frame is not None:
                on_frame(k, len(self.times_s))

    def bearings(self) -> RangeBearingLog | None:
        if self.bearing_mode != "geometry":
            return None
        return geometric_bearings(
            self.sim, camera_rate_hz=self.camera_rate_hz, sigma_rad=self.bearing_sigma_rad, seed=self.seed,
            max_time_s=self.max_time_s,
        )

    def start_pose(self) -> FloatArray:
        """The true start pose: the known start that defines the map frame (as in the paper)."""
        return self.sim.ground_truth.poses[0].copy()

    def object_photos(self) -> list[ObjectImage]:
        """Frontal images of the world's posters (the database a user would photograph)."""
        return object_images(self.sim.world)

    # ------------------------------------------------------------------ evaluation only
    def ground_truth(self) -> Trajectory:
        return self.sim.ground_truth

    def landmarks_true(self) -> dict[int, FloatArray]:
        return {int(o.object_id): o.centre_xy for o in self.sim.world.visual_objects}

    def visibility_truth(self) -> Any:
        """The renderer's camera (for :func:`visnav.sim.camera.select_visible` on a frame's ``truth``)."""
        return self.renderer.camera
