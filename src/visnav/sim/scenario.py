"""Run a simulation: drive a loop of waypoints, record ground truth, encoder odometry and range scans.

Per step ``k`` (``t_s[k] = k * dt_s``): the driver turns the true pose into ``(v, omega)``, the nominal
inverse kinematics turn that into wheel speeds, the wheels rotate by ``speed * dt_s``, and the pose
advances by the *true* increment (error model + slip, exact arc). Afterwards the encoders convert
the same wheel rotations with the nominal geometry, and the scanner casts rays from the true poses
of every ``scan_every_n_steps``-th step.

Randomness: ``rng`` is split with ``rng.spawn(2)`` into a stream for slip and one for scanner noise,
so changing the scanner leaves the trajectory unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_positive
from visnav.sensors import OdometryLog, ScanLog
from visnav.sim.driver import DriverConfig, WaypointDriver
from visnav.sim.odometry import EncoderErrorModel, encoder_odometry
from visnav.sim.robot import DiffDriveParams, arc_step, body_to_wheel
from visnav.sim.scanner import RangeScanner
from visnav.sim.world import World
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]

__all__ = ["SimulationConfig", "SimulationResult", "simulate"]


@dataclass(frozen=True, kw_only=True)
class SimulationConfig:
    """Everything :func:`simulate` needs besides the world, the waypoints and the random generator.

    Parameters
    ----------
    dt_s : float, default=0.1
        Control / odometry period [s].
    scan_every_n_steps : int, default=1
        A scan is taken at steps ``0, n, 2n, ...`` (the PBS-03JN scans every 100 ms).
    max_duration_s : float, default=3600.0
        The run stops here even if the laps are not done (see ``SimulationResult.laps_completed``).
    robot : DiffDriveParams
        Nominal robot geometry (what the encoder odometry assumes).
    encoder_errors : EncoderErrorModel, default=ideal
    driver : DriverConfig
    scanner : RangeScanner
    """

    dt_s: float = 0.1
    scan_every_n_steps: int = 1
    max_duration_s: float = 3600.0
    robot: DiffDriveParams = field(default_factory=DiffDriveParams)
    encoder_errors: EncoderErrorModel = field(default_factory=EncoderErrorModel)
    driver: DriverConfig = field(default_factory=DriverConfig)
    scanner: RangeScanner = field(default_factory=RangeScanner)

    def __post_init__(self) -> None:
        check_positive("dt_s", self.dt_s)
        n = self.scan_every_n_steps
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ConfigError(f"scan_every_n_steps ({n!r}) must be an integer >= 1")
        check_positive("max_duration_s", self.max_duration_s)
        if self.max_duration_s < self.dt_s:
            raise ConfigError(f"max_duration_s ({self.max_duration_s!r}) must be >= dt_s ({self.dt_s!r})")


@dataclass(frozen=True)
class SimulationResult:
    """The output of :func:`simulate`.

    Attributes
    ----------
    ground_truth : Trajectory
        True ``T_world_robot`` at every step, N + 1 poses.
    odometry : OdometryLog
        Encoder odometry at the same N + 1 times (body frame).
    scans : ScanLog
        Range scans from the true poses at every ``scan_every_n_steps``-th time.
    world : World
    waypoints : ndarray of shape (W, 2)
    wheel_speed_cmd_radps : ndarray of shape (N, 2)
        Commanded (and realised) wheel angular velocities ``(left, right)`` of each step [rad/s].
    laps_completed : int
    config : SimulationConfig
    """

    ground_truth: Trajectory
    odometry: OdometryLog
    scans: ScanLog
    world: World
    waypoints: FloatArray
    wheel_speed_cmd_radps: FloatArray
    laps_completed: int
    config: SimulationConfig


def simulate(
    world: World,
    waypoints: ArrayLike,
    config: SimulationConfig,
    rng: np.random.Generator,
    *,
    start_pose: ArrayLike | None = None,
) -> SimulationResult:
    """Drive ``config.driver.laps`` laps of ``waypoints`` (W, 2) in ``world`` and record the sensors.

    ``start_pose`` (3,) defaults to ``waypoints[0]`` facing ``waypoints[1]``. The result is a function
    of the inputs and the state of ``rng`` only.
    """
    if not isinstance(rng, np.random.Generator):
        raise ConfigError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    driver = WaypointDriver(waypoints, config.driver)
    rng_slip, rng_scan = rng.spawn(2)
    dt = float(config.dt_s)
    max_steps = int(np.floor(config.max_duration_s / dt + 1e-9))
    slip_normals = rng_slip.standard_normal((max_steps, 2))
    errors, robot = config.encoder_errors, config.robot

    pose = driver.start_pose() if start_pose is None else np.asarray(start_pose, dtype=float).reshape(3)
    poses = np.empty((max_steps + 1, 3))
    wheel = np.empty((max_steps, 2))
    poses[0] = pose
    n = 0
    while n < max_steps:
        v, omega = driver.command(pose)
        if driver.finished:
            break
        wl, wr = body_to_wheel(v, omega, robot)
        wheel[n] = wl, wr
        ds, dth = errors.true_increments(wl * dt, wr * dt, robot, slip_normals[n])
        pose = arc_step(pose, ds, dth)
        n += 1
        poses[n] = pose

    if n == 0:
        raise ConfigError("the simulation made no step (is the start already the last waypoint?)")
    t_s = np.arange(n + 1, dtype=np.float64) * dt
    wheel = wheel[:n]
    odometry = encoder_odometry(t_s, wheel[:, 0] * dt, wheel[:, 1] * dt, robot, errors)
    idx = np.arange(0, n + 1, config.scan_every_n_steps)
    scans = config.scanner.scan_log(world.obstacle_segments(), t_s[idx], poses[idx], rng_scan)
    return SimulationResult(
        ground_truth=Trajectory(t_s, poses[: n + 1]),
        odometry=odometry,
        scans=scans,
        world=world,
        waypoints=np.asarray(waypoints, dtype=float).copy(),
        wheel_speed_cmd_radps=wheel.copy(),
        laps_completed=int(driver.laps_done),
        config=config,
    )
