"""Supervised navigation episodes for the visual-attention experiment (seed 000, third paper).

A T-shaped corridor (built here from :class:`~visnav.sim.world.World` walls and posters): the robot
starts near the closed end of a 7 m main corridor, drives to the junction and turns into the left
(``branch="left"``) or right (``branch="right"``) arm, and must stop in front of the poster at the
arm's end. Camera images come from :class:`visnav.sim.camera.CameraRenderer`.

Actions are discrete, as in the paper: ``forward`` (``step_m`` ahead), ``left`` / ``right`` (turn
by ``turn_rad`` in place), ``stop`` (end of the episode). The *expert* knows the pose and the route
(pure pursuit on the route polyline, discretised): it turns when the heading error to the look-ahead
point exceeds ``turn_threshold_rad``, stops inside ``stop_radius_m`` of the goal, else goes forward.

Supervised episodes (:func:`record_episodes`) record the image, the expert's action and the pose
at every step; to show the learner states off the ideal path, the executed action is, with
probability ``perturb_prob``, a random turn instead of the expert's (the label stays the expert's).
:func:`run_closed_loop` lets any policy (a callable image -> action) drive the robot; success means
stopping within ``goal_radius_m`` of the goal without touching a wall, within ``max_steps``.

Frames and units: world frame, metres, radians; poses ``(x, y, theta)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_positive
from visnav.geometry import wrap_angle
from visnav.sim.camera import CameraRenderer
from visnav.sim.living_room import POSTER_HEIGHT_M, POSTER_WIDTH_M, living_room_texture
from visnav.sim.world import VisualObject, World

FloatArray = NDArray[np.float64]

__all__ = [
    "ACTIONS",
    "ClosedLoopResult",
    "Episode",
    "NavigationTask",
    "corridor_task",
    "corridor_world",
    "expert_action",
    "record_episodes",
    "run_closed_loop",
]


class Renders(Protocol):
    """What a closed loop needs of a camera: ``render(T_world_robot, rng) -> image`` (H, W) uint8."""

    def render(self, T_world_robot: ArrayLike, rng: np.random.Generator) -> NDArray[np.uint8]: ...


#: The discrete actions, in code order.
ACTIONS: tuple[str, ...] = ("forward", "left", "right", "stop")
FORWARD, LEFT, RIGHT, STOP = range(4)

_MAIN_END_X = 7.0  # main corridor x in [0, 7], y in [-0.8, 0.8]
_CROSS_X = (7.0, 8.6)  # cross corridor x in [7, 8.6], y in [-5, 5]
_HALF_W = 0.8
_ARM_Y = 5.0


def corridor_world() -> World:
    """The T-shaped corridor (1.6 m wide): main corridor ``x in [0, 7]``, cross corridor ``x in [7, 8.6]``,
    ``y in [-5, 5]``; eight posters (ids 0..7), the goals at the two arm ends (ids 0 left, 1 right)."""
    x0, x1 = _CROSS_X
    w, y = _HALF_W, _ARM_Y
    walls = np.array(
        [
            [0.0, -w, _MAIN_END_X, -w],
            [0.0, w, _MAIN_END_X, w],
            [0.0, -w, 0.0, w],
            [x0, w, x0, y],
            [x0, -y, x0, -w],
            [x1, -y, x1, y],
            [x0, y, x1, y],
            [x0, -y, x1, -y],
        ]
    )
    eps = 0.01
    # (texture, centre_xy, normal_rad, centre_height_m)
    posters = (
        ("astronaut", (0.5 * (x0 + x1), y - eps), -0.5 * np.pi, 1.0),  # left arm end (goal of "left")
        ("coffee", (0.5 * (x0 + x1), -y + eps), 0.5 * np.pi, 1.0),  # right arm end (goal of "right")
        ("camera", (x1 - eps, 0.0), np.pi, 1.0),  # facing the main corridor at the junction
        ("chelsea", (2.5, w - eps), -0.5 * np.pi, 1.1),
        ("rocket", (4.5, -w + eps), 0.5 * np.pi, 1.1),
        ("coins", (x0 + eps, 2.8), 0.0, 1.0),
        ("page", (x0 + eps, -2.8), 0.0, 1.0),
        ("text", (x1 - eps, 3.0), np.pi, 1.0),
    )
    objects = tuple(
        VisualObject(
            object_id=i,
            name=name,
            centre_xy=np.array(xy),
            normal_rad=float(normal),
            width_m=POSTER_WIDTH_M * 1.6,
            height_m=POSTER_HEIGHT_M * 1.6,
            centre_height_m=z,
            texture=living_room_texture(name),
        )
        for i, (name, xy, normal, z) in enumerate(posters)
    )
    return World(bounds_m=np.array([0.0, -y, x1, y]), walls=walls, visual_objects=objects)


@dataclass(frozen=True, kw_only=True)
class NavigationTask:
    """A route to a goal in a world, the action model and the expert's parameters.

    Parameters
    ----------
    name : str
    world : World
    route_xy : array of shape (K, 2)
        The expert's path polyline, start to goal [m].
    start_xy, start_sigma : (2,) and (3,)
        Mean start position and the std of the start pose ``(x, y, theta)`` [m, m, rad] (uniform
        +-2 sigma, truncated to keep clear of the walls).
    step_m : float, default=0.25
        Distance of a ``forward`` action [m].
    turn_rad : float, default=0.26
        Rotation of a ``left`` / ``right`` action [rad].
    motion_noise : (2,), default=(0.02, 0.02)
        Std of the executed step [m] and turn [rad].
    goal_radius_m : float, default=0.7
        A ``stop`` this close to the goal is a success.
    stop_radius_m : float, default=0.45
        The expert stops this close to the goal.
    lookahead_m : float, default=0.9
        Pure-pursuit look-ahead along the route.
    turn_threshold_rad : float, default=0.2
    clearance_m : float, default=0.15
        Closer to a wall than this is a collision.
    max_steps : int, default=120
    corner_radius_m : float or None, default=None
        ``None``: the expert is pure pursuit on the route. A number: the expert follows the route's
        segments one by one (heading toward the segment's line, ``approach_m`` ahead), switching to
        the next segment within this distance of its first point, so that it turns in place at the
        corners (:func:`expert_action`).
    approach_m : float, default=0.8
        How far ahead the segment-following expert rejoins the segment's line.
    """

    name: str
    world: World = field(repr=False)
    route_xy: FloatArray
    start_sigma: FloatArray = field(default_factory=lambda: np.array([0.25, 0.15, 0.2]))
    step_m: float = 0.25
    turn_rad: float = 0.26
    motion_noise: FloatArray = field(default_factory=lambda: np.array([0.02, 0.02]))
    goal_radius_m: float = 0.7
    stop_radius_m: float = 0.45
    lookahead_m: float = 0.9
    turn_threshold_rad: float = 0.2
    clearance_m: float = 0.15
    max_steps: int = 120
    corner_radius_m: float | None = None
    approach_m: float = 0.8

    def __post_init__(self) -> None:
        r = np.asarray(self.route_xy, dtype=float)
        if r.ndim != 2 or r.shape[1] != 2 or r.shape[0] < 2:
            raise ConfigError(f"route_xy must be (K >= 2, 2), got {r.shape}")
        object.__setattr__(self, "route_xy", r)
        for name in ("step_m", "turn_rad", "goal_radius_m", "stop_radius_m", "lookahead_m"):
            check_positive(name, getattr(self, name))
        if self.max_steps < 1:
            raise ConfigError(f"max_steps ({self.max_steps!r}) must be >= 1")

    @property
    def goal_xy(self) -> FloatArray:
        return self.route_xy[-1]

    def start_pose(self, rng: np.random.Generator) -> FloatArray:
        """A random start pose near the route's first point, heading along the first segment."""
        d = self.route_xy[1] - self.route_xy[0]
        base = np.array([*self.route_xy[0], np.arctan2(d[1], d[0])])
        for _ in range(100):
            pose = base + rng.uniform(-2.0, 2.0, 3) * self.start_sigma
            if self.world.is_free(pose[None, :2], 2.0 * self.clearance_m)[0]:
                return pose
        return base


def corridor_task(branch: str = "left", **overrides) -> NavigationTask:
    """Drive down the main corridor and into the ``"left"`` (+y) or ``"right"`` (-y) arm to its end."""
    if branch not in ("left", "right"):
        raise ConfigError(f"branch ({branch!r}) must be 'left' or 'right'")
    xm = 0.5 * sum(_CROSS_X)
    sign = 1.0 if branch == "left" else -1.0
    route = np.array([[0.6, 0.0], [xm, 0.0], [xm, sign * (_ARM_Y - 0.9)]])
    return NavigationTask(name=f"corridor-{branch}", world=corridor_world(), route_xy=route, **overrides)


def _lookahead_point(route: FloatArray, xy: FloatArray, lookahead_m: float) -> FloatArray:
    """The point ``lookahead_m`` along the route beyond the closest point to ``xy``."""
    a, b = route[:-1], route[1:]
    ab = b - a
    seg_len = np.linalg.norm(ab, axis=1)
    t = np.clip(np.einsum("ij,ij->i", xy - a, ab) / np.maximum(seg_len**2, 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * ab - xy, axis=1)
    k = int(np.argmin(dist))
    s = np.concatenate([[0.0], np.cumsum(seg_len)])
    target = min(s[k] + t[k] * seg_len[k] + lookahead_m, s[-1])
    j = int(np.clip(np.searchsorted(s, target, side="right") - 1, 0, len(seg_len) - 1))
    return a[j] + ab[j] * ((target - s[j]) / max(seg_len[j], 1e-12))


def expert_action(task: NavigationTask, pose: ArrayLike) -> int:
    """The expert's discrete action at ``pose``: ``stop`` inside ``stop_radius_m`` of the goal; else
    pure pursuit on ``task.route_xy`` (discretised), or, with ``task.corner_radius_m``, segment
    following that turns in place at the corners (:class:`NavigationTask`)."""
    p = np.asarray(pose, dtype=float)
    if np.linalg.norm(p[:2] - task.goal_xy) < task.stop_radius_m:
        return STOP
    if task.corner_radius_m is None:
        target = _lookahead_point(task.route_xy, p[:2], task.lookahead_m)
        err = float(wrap_angle(np.arctan2(target[1] - p[1], target[0] - p[0]) - p[2]))
    else:
        err = _segment_heading_error(task, p)
    if err > task.turn_threshold_rad:
        return LEFT
    if err < -task.turn_threshold_rad:
        return RIGHT
    return FORWARD


def _segment_heading_error(task: NavigationTask, pose: FloatArray) -> float:
    """Heading error toward the current segment: the nearest one (the later one on a tie), or the
    next one within ``corner_radius_m`` of its first point; the desired heading is the segment's
    direction turned toward its line, which it rejoins ``approach_m`` ahead."""
    route, xy = task.route_xy, pose[:2]
    a, b = route[:-1], route[1:]
    ab = b - a
    seg_len = np.linalg.norm(ab, axis=1)
    t = np.clip(np.einsum("ij,ij->i", xy - a, ab) / np.maximum(seg_len**2, 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * ab - xy, axis=1)
    k = int(np.flatnonzero(dist <= dist.min() + 0.05).max())
    assert task.corner_radius_m is not None
    if k + 1 < len(seg_len) and np.linalg.norm(xy - b[k]) < task.corner_radius_m:
        k += 1
    d = ab[k] / max(seg_len[k], 1e-12)
    rel = xy - a[k]
    lateral = float(d[0] * rel[1] - d[1] * rel[0])  # left of the segment's line is positive
    desired = np.arctan2(d[1], d[0]) - np.arctan2(lateral, task.approach_m)
    return float(wrap_angle(desired - pose[2]))


def _execute(task: NavigationTask, pose: FloatArray, action: int, rng: np.random.Generator) -> FloatArray:
    n_step, n_turn = task.motion_noise * rng.standard_normal(2)
    x, y, th = pose
    if action == FORWARD:
        d = task.step_m + n_step
        return np.array([x + d * np.cos(th), y + d * np.sin(th), float(wrap_angle(th + n_turn))])
    if action in (LEFT, RIGHT):
        sign = 1.0 if action == LEFT else -1.0
        return np.array([x, y, float(wrap_angle(th + sign * task.turn_rad + n_turn))])
    return pose.copy()


@dataclass(frozen=True)
class Episode:
    """One supervised run: per step the camera image, the expert's action and the true pose.

    Attributes
    ----------
    images : ndarray of shape (T, H, W), uint8
    actions : ndarray of shape (T,), int64
        Expert action codes (indices into :data:`ACTIONS`); the last one is ``stop`` for a success.
    poses : ndarray of shape (T, 3)
        ``T_world_robot`` when the image was taken (ground truth, for evaluation and plots only).
    success : bool
        Whether the expert reached the goal.
    """

    images: NDArray[np.uint8] = field(repr=False)
    actions: NDArray[np.int64]
    poses: FloatArray
    success: bool

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    @property
    def time_fraction(self) -> FloatArray:
        """``t^u / L`` of each instance, in [0, 1]."""
        n = len(self)
        return np.arange(n) / max(n - 1, 1)


def record_episodes(
    task: NavigationTask,
    renderer: CameraRenderer,
    n_episodes: int,
    rng: np.random.Generator,
    *,
    perturb_prob: float = 0.2,
    n_stop_views: int = 4,
    tries: int | None = None,
) -> list[Episode]:
    """Record ``n_episodes`` expert runs (module docstring); only successful ones are kept (the paper
    collects "supervised successful instances"), trying up to ``tries`` (default ``3 n_episodes``) times.

    After the expert's ``stop``, up to ``n_stop_views`` more images from poses jittered inside the stop
    radius are added, labelled ``stop`` (the expert would stop there too; one stop per run is too
    rare an action to learn from)."""
    if n_episodes < 1:
        raise ConfigError(f"n_episodes ({n_episodes!r}) must be >= 1")
    if not 0.0 <= perturb_prob < 1.0:
        raise ConfigError(f"perturb_prob ({perturb_prob!r}) must be in [0, 1)")
    out: list[Episode] = []
    for _ in range(3 * n_episodes if tries is None else tries):
        ep = _expert_episode(task, renderer, rng, perturb_prob, n_stop_views)
        if ep.success:
            out.append(ep)
        if len(out) == n_episodes:
            break
    return out


def _expert_episode(
    task: NavigationTask,
    renderer: CameraRenderer,
    rng: np.random.Generator,
    perturb_prob: float,
    n_stop_views: int,
) -> Episode:
    pose = task.start_pose(rng)
    images, actions, poses = [], [], []
    success = False
    for _ in range(task.max_steps):
        images.append(renderer.render(pose, rng))
        a = expert_action(task, pose)
        actions.append(a)
        poses.append(pose)
        if a == STOP:
            success = True
            for _ in range(n_stop_views):  # the expert would stop anywhere in the stop radius
                jitter = pose + rng.uniform(-1.0, 1.0, 3) * np.array([0.2, 0.2, 0.15])
                if np.linalg.norm(jitter[:2] - task.goal_xy) < task.stop_radius_m:
                    images.append(renderer.render(jitter, rng))
                    actions.append(STOP)
                    poses.append(jitter)
            break
        executed = a
        if rng.random() < perturb_prob:
            executed = int(rng.choice([LEFT, RIGHT]))
        pose = _execute(task, pose, executed, rng)
        if not task.world.is_free(pose[None, :2], task.clearance_m)[0]:
            break
    return Episode(np.array(images), np.array(actions, dtype=np.int64), np.array(poses), success)


@dataclass(frozen=True)
class ClosedLoopResult:
    """A run driven by a policy: poses ``(T, 3)`` and actions ``(T,)`` per step, and the outcome."""

    poses: FloatArray
    actions: NDArray[np.int64]
    expert_actions: NDArray[np.int64]
    success: bool
    collided: bool
    final_distance_m: float

    @property
    def n_steps(self) -> int:
        return int(self.actions.shape[0])


def run_closed_loop(
    task: NavigationTask,
    renderer: Renders,
    policy: Callable[[NDArray[np.uint8]], int],
    rng: np.random.Generator,
    *,
    start_pose: ArrayLike | None = None,
) -> ClosedLoopResult:
    """Let ``policy(image) -> action code`` drive from ``start_pose`` (random if ``None``).

    The expert's action at each visited pose is recorded too (``expert_actions``), for the
    agreement measure. Stops at ``stop``, a collision or ``task.max_steps``.
    """
    pose = task.start_pose(rng) if start_pose is None else np.asarray(start_pose, dtype=float).copy()
    poses, actions, experts = [], [], []
    collided = False
    for _ in range(task.max_steps):
        image = renderer.render(pose, rng)
        a = int(policy(image))
        if not 0 <= a < len(ACTIONS):
            raise ConfigError(f"policy returned action {a!r}; expected 0..{len(ACTIONS) - 1}")
        poses.append(pose)
        actions.append(a)
        experts.append(expert_action(task, pose))
        if a == STOP:
            break
        pose = _execute(task, pose, a, rng)
        if not task.world.is_free(pose[None, :2], task.clearance_m)[0]:
            collided = True
            break
    dist = float(np.linalg.norm(pose[:2] - task.goal_xy))
    success = bool(actions and actions[-1] == STOP and dist < task.goal_radius_m and not collided)
    return ClosedLoopResult(
        np.array(poses),
        np.array(actions, dtype=np.int64),
        np.array(experts, dtype=np.int64),
        success,
        collided,
        dist,
    )
