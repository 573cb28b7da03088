"""Task families for the visual-attention benchmark: corridors with junctions, cues and distractors.

The attention paper (seed 000, third paper) selects feature extractors by their information about
the action *in the local part of the task* ("optimality in a local part of the task is lost" if all
instances are used). These tasks are built so that this matters: every task is a route through
T-junctions whose two branches look the same, and the branch (or the place to stop) is given by a
cue that only some extractors can see; each task needs two cues of different kinds in turn, so
no single extractor suffices and the one that matters changes along the way.

Cue kinds (each pair a target and a distractor placed at random, drawn per episode):

* ``"poster"``: on the junction's far wall, a striped poster marks the branch, a poster of the same
  size and mean grey but smooth blotches marks the other (only texture/edge filters tell them apart;
  a blurred intensity image sees the same grey);
* ``"door"``: a dark door marks the branch, a light door the other, their contrast to the wall
  equal and opposite (only intensity tells them apart; edge, gradient and Gabor energy see two
  identical outlines);
* ``"light"``: the branch is lit, the other dim, the light ramping smoothly across the junction
  (intensity, not edges);
* ``"tiles"`` (a place to stop): a tiled floor of the same mean grey as the floor starts at a random
  distance along the corridor; stop ``stop_before_tiles_m`` before it (texture of the floor).

Distractors in every world: posters of natural images at random places on the side walls, light
that changes along the way (a smooth random field and a random overall level), the procedural
floor texture of :class:`~visnav.sim.camera.CameraRenderer`.

Layout (metres, world frame): a main corridor along ``+x`` from a closed end behind the start;
junction ``J1``; for two-junction tasks each branch of ``J1`` leads to a second junction ``J2``,
both of whose branches end in a wall; for a ``"tiles"`` task the branches of ``J1`` are long dead
ends. The floor plan is a set of non-overlapping rectangles; the walls are their outer edges
(:func:`walls_from_rectangles`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.sim.attention_episodes import Episode, NavigationTask, record_episodes, run_closed_loop
from visnav.sim.camera import CameraRenderer, FloorPatch
from visnav.sim.living_room import living_room_texture
from visnav.sim.world import VisualObject, World

FloatArray = NDArray[np.float64]

__all__ = [
    "CUE_KINDS",
    "TASKS",
    "CorridorLighting",
    "TaskSpec",
    "TaskVariant",
    "record_policy_episodes",
    "record_task_episodes",
    "sample_variant",
    "task_spec",
    "walls_from_rectangles",
]

CUE_KINDS = ("poster", "door", "light")
STOP_KINDS = ("end", "tiles")
HALF_WIDTH_M = 1.0
WALL_GREY = 170.0  # the base grey of the renderer's wall texture
FLOOR_GREY = 105.0
_DECOY_TEXTURES = ("astronaut", "coffee", "camera", "chelsea", "rocket", "coins", "page", "text")


@dataclass(frozen=True, kw_only=True)
class TaskSpec:
    """A task family: the cue at each junction and how the route ends.

    Parameters
    ----------
    name : str
    junction_cues : tuple of str
        One or two of :data:`CUE_KINDS`, for ``J1`` (and ``J2``).
    stop : {"end", "tiles"}
        Stop at the end wall of the last branch, or before the tiled floor along it.
    description : str
    """

    name: str
    junction_cues: tuple[str, ...]
    stop: str
    description: str

    def __post_init__(self) -> None:
        if not 1 <= len(self.junction_cues) <= 2 or any(c not in CUE_KINDS for c in self.junction_cues):
            raise ConfigError(f"junction_cues ({self.junction_cues!r}) must be 1 or 2 of {CUE_KINDS}")
        if self.stop not in STOP_KINDS:
            raise ConfigError(f"stop ({self.stop!r}) must be one of {STOP_KINDS}")
        if self.stop == "tiles" and len(self.junction_cues) != 1:
            raise ConfigError("a 'tiles' stop follows exactly one junction")


#: The benchmark's tasks (``visnav attend eval --task NAME``).
TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec(
            name="poster-door",
            junction_cues=("poster", "door"),
            stop="end",
            description="turn toward the striped poster, then toward the dark door; stop at the end",
        ),
        TaskSpec(
            name="door-tiles",
            junction_cues=("door",),
            stop="tiles",
            description="turn toward the dark door, then stop before the tiled floor",
        ),
        TaskSpec(
            name="light-poster",
            junction_cues=("light", "poster"),
            stop="end",
            description="turn into the lit corridor, then toward the striped poster; stop at the end",
        ),
    )
}


def task_spec(name: str) -> TaskSpec:
    """The :data:`TASKS` entry called ``name`` (a one-line error naming the choices otherwise)."""
    if name not in TASKS:
        raise ConfigError(f"--task ({name!r}) must be one of {', '.join(TASKS)} or 'all'")
    return TASKS[name]


# ------------------------------------------------------------------------------------------ layout
@dataclass(frozen=True)
class _Rect:
    x0: float
    y0: float
    x1: float
    y1: float


def walls_from_rectangles(rects: list[tuple[float, float, float, float]], tol: float = 1e-6) -> FloatArray:
    """Outer edges of a union of non-overlapping axis-aligned rectangles ``(x0, y0, x1, y1)``.

    An edge part is a wall unless another rectangle continues beyond it (a doorway between two
    rectangles of the floor plan). Returns segments ``(M, 4)``.
    """
    rs = [_Rect(*map(float, r)) for r in rects]
    for r in rs:
        if not (r.x1 > r.x0 and r.y1 > r.y0):
            raise ConfigError(f"rectangle {r} must have x1 > x0 and y1 > y0")
    out: list[list[float]] = []
    for r in rs:
        # (fixed coordinate, along-axis interval, axis, outward sign)
        for fixed, lo, hi, axis, sign in (
            (r.y0, r.x0, r.x1, "x", -1),
            (r.y1, r.x0, r.x1, "x", +1),
            (r.x0, r.y0, r.y1, "y", -1),
            (r.x1, r.y0, r.y1, "y", +1),
        ):
            cuts = []
            for o in rs:
                if o is r:
                    continue
                if axis == "x":
                    beyond = (
                        (o.y0 <= fixed + tol and o.y1 > fixed + tol)
                        if sign > 0
                        else (o.y1 >= fixed - tol and o.y0 < fixed - tol)
                    )
                    a, b = max(lo, o.x0), min(hi, o.x1)
                else:
                    beyond = (
                        (o.x0 <= fixed + tol and o.x1 > fixed + tol)
                        if sign > 0
                        else (o.x1 >= fixed - tol and o.x0 < fixed - tol)
                    )
                    a, b = max(lo, o.y0), min(hi, o.y1)
                if beyond and b > a + tol:
                    cuts.append((a, b))
            for a, b in _subtract(lo, hi, cuts, tol):
                out.append([a, fixed, b, fixed] if axis == "x" else [fixed, a, fixed, b])
    return np.array(out, dtype=float).reshape(-1, 4)


def _subtract(lo: float, hi: float, cuts: list[tuple[float, float]], tol: float) -> list[tuple[float, float]]:
    """``[lo, hi]`` minus the union of ``cuts``."""
    pieces, start = [], lo
    for a, b in sorted(cuts):
        if a > start + tol:
            pieces.append((start, a))
        start = max(start, b)
    if hi > start + tol:
        pieces.append((start, hi))
    return pieces


def _rot90(d: FloatArray) -> FloatArray:
    return np.array([-d[1], d[0]])


def _corridor(a: FloatArray, b: FloatArray, w: float) -> tuple[float, float, float, float]:
    """The rectangle of half-width ``w`` around the axis-aligned centreline ``a -> b``."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    if abs(a[1] - b[1]) < 1e-9:
        return (lo[0], a[1] - w, hi[0], a[1] + w)
    return (a[0] - w, lo[1], a[0] + w, hi[1])


def _square(c: FloatArray, w: float) -> tuple[float, float, float, float]:
    return (c[0] - w, c[1] - w, c[0] + w, c[1] + w)


@dataclass(frozen=True)
class _Junction:
    centre: FloatArray  # (2,)
    arrival: FloatArray  # (2,) unit heading of a robot arriving on the route


# --------------------------------------------------------------------------------------- textures
def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> FloatArray:
    n = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma_px)
    return (n / (n.std() + 1e-6)).astype(float)


def _to_uint8(img: FloatArray) -> NDArray[np.uint8]:
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def striped_poster(rng: np.random.Generator, size_px: int = 96, period_px: int = 12) -> NDArray[np.uint8]:
    """Vertical stripes around the wall grey (contrast +-50), mean grey ``WALL_GREY``."""
    cols = np.arange(size_px)
    stripes = np.where((cols // (period_px // 2)) % 2 == 0, 50.0, -50.0)[None, :].repeat(size_px, 0)
    return _to_uint8(WALL_GREY + stripes + 3.0 * rng.standard_normal((size_px, size_px)))


def blotched_poster(rng: np.random.Generator, size_px: int = 96) -> NDArray[np.uint8]:
    """Smooth blotches (no fine texture) of the same mean grey as the striped poster."""
    blot = _smooth_noise(rng, (size_px, size_px), size_px / 10.0)
    img = np.clip(30.0 * (blot - blot.mean()) + 3.0 * rng.standard_normal((size_px, size_px)), -165, 80)
    return _to_uint8(WALL_GREY + img - img.mean())


def door_texture(
    rng: np.random.Generator, dark: bool, shape_px: tuple[int, int] = (95, 35)
) -> NDArray[np.uint8]:
    """A plain door, ``WALL_GREY -+ 50`` (dark / light: equal and opposite contrast to the wall)."""
    level = WALL_GREY + (-50.0 if dark else 50.0)
    return _to_uint8(level + 3.0 * rng.standard_normal(shape_px))


def tiles_texture(
    rng: np.random.Generator, size_m: tuple[float, float], tile_m: float = 0.25, px_per_m: float = 40.0
) -> NDArray[np.uint8]:
    """A checkerboard of ``tile_m`` squares around the floor grey (+-40): mean ``FLOOR_GREY``."""
    rows, cols = int(size_m[1] * px_per_m), int(size_m[0] * px_per_m)
    r, c = np.mgrid[0:rows, 0:cols]
    n = max(1, int(round(tile_m * px_per_m)))
    board = np.where(((r // n) + (c // n)) % 2 == 0, 40.0, -40.0)
    return _to_uint8(FLOOR_GREY + board + 3.0 * rng.standard_normal((rows, cols)))


# --------------------------------------------------------------------------------------- lighting
@dataclass(frozen=True)
class CorridorLighting:
    """Light gain at world points, ``level * (1 + amplitude sin(k . xy + phase)) * cue``.

    ``cue`` is 1, except behind a ``"light"`` junction (points beyond the main-corridor side of its
    tile): there it ramps with the lateral offset ``s = (xy - centre) . left`` from ``dim`` on the
    dim side to 1 on the lit side over ``[-w, w]``.

    Parameters
    ----------
    level : float
        Overall light level (a random exposure).
    amplitude : float
        Relative amplitude of the smooth variation along the way.
    wavevector : (2,) [rad/m]; phase : float [rad]
    light_junction : (centre (2,), arrival (2,), lit_side +1 left / -1 right) or None
    dim : float, default=0.4
    half_width_m : float
    """

    level: float
    amplitude: float
    wavevector: tuple[float, float]
    phase: float
    light_junction: tuple[tuple[float, float], tuple[float, float], int] | None = None
    dim: float = 0.4
    half_width_m: float = HALF_WIDTH_M

    def __call__(self, points_xyz: FloatArray) -> FloatArray:
        pts = np.asarray(points_xyz)
        x, y = pts[:, 0], pts[:, 1]
        kx, ky = self.wavevector
        g = self.level * (1.0 + self.amplitude * np.sin(kx * x + ky * y + self.phase))
        if self.light_junction is not None:
            (cx, cy), (dx, dy), side = self.light_junction
            rx, ry = x - cx, y - cy
            along = rx * dx + ry * dy
            s = side * (rx * -dy + ry * dx)
            w = self.half_width_m
            ramp = self.dim + (1.0 - self.dim) * np.clip((s + w) / (2.0 * w), 0.0, 1.0)
            g = g * np.where(along > -w, ramp, 1.0)
        return g


# --------------------------------------------------------------------------------------- variants
@dataclass(frozen=True)
class TaskVariant:
    """One episode's world: the task (route, expert, goal), what the renderer draws, the choices.

    Attributes
    ----------
    spec : TaskSpec
    task : NavigationTask
        World, the expert's route (through the cued branches) and the goal.
    floor_patches : tuple of FloorPatch
    lighting : CorridorLighting
    choices : tuple of str
        ``"left"`` / ``"right"`` per junction (the cued branch).
    tiles_start_m : float or None
        Distance of the tiled floor from ``J1``'s centre along the chosen branch.
    """

    spec: TaskSpec
    task: NavigationTask
    floor_patches: tuple[FloorPatch, ...] = field(repr=False)
    lighting: CorridorLighting = field(repr=False)
    choices: tuple[str, ...]
    tiles_start_m: float | None = None

    def renderer(self, *, noise_sigma: float = 2.0, texture_seed: int = 0) -> CameraRenderer:
        """The camera for this world (floor patches and lighting included)."""
        return CameraRenderer(
            self.task.world,
            noise_sigma=noise_sigma,
            texture_seed=texture_seed,
            floor_patches=self.floor_patches,
            illumination=self.lighting,
        )


@dataclass(frozen=True, kw_only=True)
class _Geometry:
    w: float = HALF_WIDTH_M
    start_x: float = 0.7
    main_len: float = 3.0  # closed end (x = 0) to the J1 tile
    gap: float = 2.4  # J1 tile to J2 tile
    end_len: float = 2.6  # J2 tile to the end wall
    dead_end_len: float = 6.0  # J1 tile to the end wall (tiles tasks)
    end_margin: float = 0.9  # goal this far before an end wall


def sample_variant(
    spec: TaskSpec,
    rng: np.random.Generator,
    *,
    step_m: float = 0.35,
    turn_rad: float = 0.3,
    max_steps: int = 90,
    goal_radius_m: float = 0.8,
    turn_threshold_rad: float = 0.25,
    corner_radius_m: float = 0.35,
    n_decoys: int = 3,
    stop_before_tiles_m: float = 1.2,
    choices: Sequence[str] | None = None,
) -> TaskVariant:
    """Draw one world of ``spec``: which branch each cue marks (unless ``choices`` gives them), the
    tiles' place, decoys, lighting."""
    g = _Geometry()
    w = g.w
    d0 = np.array([1.0, 0.0])
    c1 = np.array([g.main_len + w, 0.0])
    rects = [(0.0, -w, g.main_len, w), _square(c1, w)]
    junctions = [_Junction(c1, d0)]
    drawn = tuple(str(rng.choice(["left", "right"])) for _ in spec.junction_cues)
    if choices is not None and (
        len(choices) != len(drawn) or any(c not in ("left", "right") for c in choices)
    ):
        raise ConfigError(f"choices ({choices!r}) must be {len(drawn)} of 'left' / 'right'")
    choices = drawn if choices is None else tuple(choices)
    sign1 = 1.0 if choices[0] == "left" else -1.0
    route = [np.array([g.start_x, 0.0]), c1]
    tiles_start = None
    patches: list[FloorPatch] = []
    ends: list[tuple[FloatArray, FloatArray]] = []  # (centre of an end wall, heading toward it)
    if len(spec.junction_cues) == 2:
        for s in (1.0, -1.0):
            d1 = s * _rot90(d0)
            c2 = c1 + d1 * (2 * w + g.gap)
            rects += [_corridor(c1 + d1 * w, c2 - d1 * w, w), _square(c2, w)]
            for side in (1.0, -1.0):
                d2 = side * _rot90(d1)
                rects.append(_corridor(c2 + d2 * w, c2 + d2 * (w + g.end_len), w))
                ends.append((c2 + d2 * (w + g.end_len), d2))
            if s == sign1:
                junctions.append(_Junction(c2, d1))
                sign2 = 1.0 if choices[1] == "left" else -1.0
                d2 = sign2 * _rot90(d1)
                route += [c2, c2 + d2 * (w + g.end_len - g.end_margin)]
    else:
        for s in (1.0, -1.0):
            d1 = s * _rot90(d0)
            rects.append(_corridor(c1 + d1 * w, c1 + d1 * (w + g.dead_end_len), w))
            ends.append((c1 + d1 * (w + g.dead_end_len), d1))
        d1 = sign1 * _rot90(d0)
        if spec.stop == "tiles":
            tiles_start = float(rng.uniform(w + 2.2, w + 3.8))
            tiles_len = min(1.8, w + g.dead_end_len - tiles_start)
            a, b = c1 + d1 * tiles_start, c1 + d1 * (tiles_start + tiles_len)
            x0, y0, x1, y1 = _corridor(a, b, w - 0.02)
            patches.append(
                FloorPatch(
                    x_range_m=(x0, x1),
                    y_range_m=(y0, y1),
                    texture=tiles_texture(rng, (x1 - x0, y1 - y0)),
                )
            )
            route.append(c1 + d1 * (tiles_start - stop_before_tiles_m))
        else:
            route.append(c1 + d1 * (w + g.dead_end_len - g.end_margin))
    walls = walls_from_rectangles(rects)
    objects: list[VisualObject] = []
    light_junction = None
    for k, (cue, junction) in enumerate(zip(spec.junction_cues, junctions, strict=False)):
        side = 1 if choices[k] == "left" else -1
        if cue == "light":
            light_junction = (tuple(junction.centre), tuple(junction.arrival), side)
        else:
            objects += _junction_panels(cue, junction, side, w, rng, first_id=len(objects))
    objects += [_end_sign(c, d, len(objects) + k) for k, (c, d) in enumerate(ends)]
    objects += _decoys(rects[0], w, n_decoys, rng, first_id=len(objects))
    arr = np.array(rects)
    world = World(
        bounds_m=np.array([arr[:, 0].min(), arr[:, 1].min(), arr[:, 2].max(), arr[:, 3].max()]),
        walls=walls,
        visual_objects=tuple(objects),
    )
    k = rng.uniform(2 * np.pi / 6.0, 2 * np.pi / 3.0) * np.array([1.0, rng.uniform(-1, 1)])
    lighting = CorridorLighting(
        level=float(rng.uniform(0.7, 1.0)),
        amplitude=float(rng.uniform(0.0, 0.12)),
        wavevector=(float(k[0]), float(k[1])),
        phase=float(rng.uniform(0, 2 * np.pi)),
        light_junction=light_junction,  # type: ignore[arg-type]
    )
    task = NavigationTask(
        name=spec.name,
        world=world,
        route_xy=np.array(route),
        step_m=step_m,
        turn_rad=turn_rad,
        max_steps=max_steps,
        goal_radius_m=goal_radius_m,
        turn_threshold_rad=turn_threshold_rad,
        corner_radius_m=corner_radius_m,
        start_sigma=np.array([0.2, 0.25, 0.15]),
    )
    return TaskVariant(spec, task, tuple(patches), lighting, choices, tiles_start)


def _junction_panels(
    cue: str, junction: _Junction, side: int, w: float, rng: np.random.Generator, first_id: int
) -> list[VisualObject]:
    """The target and the distractor on the far wall of a junction, 0.35 m left and right of its
    centre (in view from the junction's centre, where the expert turns)."""
    d = junction.arrival
    left = _rot90(d)
    normal = float(np.arctan2(-d[1], -d[0]))
    out = []
    for k, s in enumerate((1, -1)):
        target = s == side
        centre = junction.centre + d * (w - 0.01) + left * (0.35 * s)
        if cue == "poster":
            tex = striped_poster(rng) if target else blotched_poster(rng)
            size, z = (0.45, 0.45), 1.15
            name = "striped-poster" if target else "blotched-poster"
        else:
            tex = door_texture(rng, dark=target)
            size, z = (0.5, 1.9), 0.95
            name = "dark-door" if target else "light-door"
        out.append(
            VisualObject(
                object_id=first_id + k,
                name=name,
                centre_xy=centre,
                normal_rad=normal,
                width_m=size[0],
                height_m=size[1],
                centre_height_m=z,
                texture=tex,
            )
        )
    return out


def end_sign_texture() -> NDArray[np.uint8]:
    """The sign on every end wall: a dark disc on a light square (the same everywhere)."""
    r, c = np.mgrid[0:80, 0:100]
    disc = (r - 39.5) ** 2 + (c - 49.5) ** 2 < 30.0**2
    return np.where(disc, 50, 235).astype(np.uint8)


def _end_sign(centre: FloatArray, heading: FloatArray, object_id: int) -> VisualObject:
    return VisualObject(
        object_id=object_id,
        name="end-sign",
        centre_xy=centre - heading * 0.01,
        normal_rad=float(np.arctan2(-heading[1], -heading[0])),
        width_m=1.0,
        height_m=0.8,
        centre_height_m=1.2,
        texture=end_sign_texture(),
    )


def _decoys(
    main: tuple[float, float, float, float], w: float, n: int, rng: np.random.Generator, first_id: int
) -> list[VisualObject]:
    """``n`` natural-image posters at random places on the main corridor's side walls."""
    x0, _, x1, _ = main
    out = []
    names = rng.choice(_DECOY_TEXTURES, size=n, replace=False) if n else []
    xs = np.sort(rng.uniform(x0 + 0.8, x1 - 0.4, size=n))
    for k, (name, x) in enumerate(zip(names, xs, strict=True)):
        s = 1.0 if rng.random() < 0.5 else -1.0
        out.append(
            VisualObject(
                object_id=first_id + k,
                name=str(name),
                centre_xy=np.array([x, s * (w - 0.01)]),
                normal_rad=float(-s * 0.5 * np.pi),
                width_m=0.5,
                height_m=0.4,
                centre_height_m=float(rng.uniform(1.1, 1.5)),
                texture=living_room_texture(str(name)),
            )
        )
    return out


def record_task_episodes(
    spec: TaskSpec,
    n_episodes: int,
    rng: np.random.Generator,
    *,
    perturb_prob: float = 0.2,
    n_stop_views: int = 4,
    **variant_options,
) -> list[Episode]:
    """``n_episodes`` successful expert runs of ``spec``, each in a freshly drawn world
    (:func:`sample_variant`; options passed on), as :func:`~visnav.sim.attention_episodes.record_episodes`
    records them (perturbed executions, the expert's labels, extra stop views); up to
    ``3 n_episodes`` tries."""
    if n_episodes < 1:
        raise ConfigError(f"n_episodes ({n_episodes!r}) must be >= 1")
    out: list[Episode] = []
    for _ in range(3 * n_episodes):
        variant = sample_variant(spec, rng, **variant_options)
        out += record_episodes(
            variant.task,
            variant.renderer(),
            1,
            rng,
            perturb_prob=perturb_prob,
            n_stop_views=n_stop_views,
            tries=1,
        )
        if len(out) == n_episodes:
            break
    return out


class _RecordingRenderer:
    """A renderer that keeps every image it renders (in order)."""

    def __init__(self, renderer: CameraRenderer) -> None:
        self.renderer = renderer
        self.images: list[NDArray[np.uint8]] = []

    def render(self, pose: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.uint8]:
        image = self.renderer.render(pose, rng)
        self.images.append(image)
        return image


def record_policy_episodes(
    spec: TaskSpec,
    policy: Callable[[NDArray[np.uint8]], int],
    n_episodes: int,
    rng: np.random.Generator,
    *,
    reset: Callable[[], None] | None = None,
    **variant_options,
) -> list[Episode]:
    """``n_episodes`` runs of ``spec`` driven by ``policy`` (image -> action code), each in a freshly
    drawn world, with the images it saw labelled by the expert's action at the visited poses: the
    states a learnt policy reaches, for data aggregation (Ross, Gordon & Bagnell 2011, "DAgger").

    Every run is kept, failures included (its states are the ones the expert's runs lack); ``success``
    is the policy's. ``reset`` is called before each run (a policy with memory)."""
    if n_episodes < 1:
        raise ConfigError(f"n_episodes ({n_episodes!r}) must be >= 1")
    out: list[Episode] = []
    for _ in range(n_episodes):
        variant = sample_variant(spec, rng, **variant_options)
        renderer = _RecordingRenderer(variant.renderer())
        if reset is not None:
            reset()
        res = run_closed_loop(variant.task, renderer, policy, rng)
        n = res.n_steps
        out.append(
            Episode(np.array(renderer.images[:n]), res.expert_actions, res.poses[:n], res.success)
        )
    return out
