"""Simulator layer: robot kinematics, encoder odometry, worlds, range scanner, driver, scenarios.

Imports only ``numpy``/``scipy``/``skimage`` and the lower visnav layers (``errors``, ``geometry``,
``sensors``, ``trajectory``). Every random draw comes from a ``numpy.random.Generator`` passed in;
only :func:`run_living_room` takes a ``seed``.
"""

from visnav.sim.driver import DriverConfig, WaypointDriver
from visnav.sim.living_room import (
    LIVING_ROOM_TEXTURES,
    LivingRoomScenario,
    living_room_texture,
    living_room_waypoints,
    living_room_world,
    run_living_room,
)
from visnav.sim.odometry import EncoderErrorModel, encoder_increments, encoder_odometry
from visnav.sim.robot import (
    DiffDriveParams,
    advance_pose,
    arc_displacement,
    arc_step,
    body_to_wheel,
    wheel_distances_to_increment,
    wheel_to_body,
)
from visnav.sim.scanner import RangeScanner
from visnav.sim.scenario import SimulationConfig, SimulationResult, simulate
from visnav.sim.world import Furniture, VisualObject, World, polygon_edges

__all__ = [
    "DiffDriveParams",
    "DriverConfig",
    "EncoderErrorModel",
    "Furniture",
    "LIVING_ROOM_TEXTURES",
    "LivingRoomScenario",
    "RangeScanner",
    "SimulationConfig",
    "SimulationResult",
    "VisualObject",
    "WaypointDriver",
    "World",
    "advance_pose",
    "arc_displacement",
    "arc_step",
    "body_to_wheel",
    "encoder_increments",
    "encoder_odometry",
    "living_room_texture",
    "living_room_waypoints",
    "living_room_world",
    "polygon_edges",
    "run_living_room",
    "simulate",
    "wheel_distances_to_increment",
    "wheel_to_body",
]
