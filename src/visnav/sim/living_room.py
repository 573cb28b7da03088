"""The living-room experiment of seed 001 (Sec. 5): an 8 m x 10 m room, furniture, 12 visual objects.

The paper's room is "constructed to mimic the living room of 8m x 10m in size with several pieces
of furniture" (Fig. 5a), with 12 visual objects recognised by SIFT (Fig. 5b), and the robot drives
3 laps. The exact layout is not published, so this one is made up: the room spans
``x in [0, 8]``, ``y in [0, 10]`` (world frame, metres), furniture stands along the walls and a
coffee table in the middle, and the robot drives a ~21 m counter-clockwise loop around the table.

The 12 posters carry distinct photographs shipped with scikit-image (no download), converted to
grey, centre-cropped to 3:4 and resized to 192 x 256 px; each poster is 0.5 m x 0.375 m.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cache

import numpy as np
from numpy.typing import NDArray
from skimage import data as skdata
from skimage.color import rgb2gray
from skimage.transform import resize
from skimage.util import img_as_float

from visnav.sim.driver import DriverConfig
from visnav.sim.odometry import EncoderErrorModel
from visnav.sim.robot import DiffDriveParams
from visnav.sim.scanner import RangeScanner
from visnav.sim.scenario import SimulationConfig, SimulationResult, simulate
from visnav.sim.world import Furniture, VisualObject, World

FloatArray = NDArray[np.float64]

__all__ = [
    "LIVING_ROOM_TEXTURES",
    "LivingRoomScenario",
    "living_room_texture",
    "living_room_waypoints",
    "living_room_world",
    "poster_photo",
    "run_living_room",
]

TEXTURE_SHAPE_PX = (192, 256)  # (rows, cols)
POSTER_WIDTH_M = 0.5
POSTER_HEIGHT_M = POSTER_WIDTH_M * TEXTURE_SHAPE_PX[0] / TEXTURE_SHAPE_PX[1]


# Sample images whose loader is not simply ``skimage.data.<name>()``.
_LOADERS = {"motorcycle": lambda: skdata.stereo_motorcycle()[0]}


def _full_resolution_crop(name: str) -> FloatArray:
    """The sample image ``name`` in grey [0, 1], centre-cropped to the texture's 3:4 (rows:cols) aspect."""
    loader = _LOADERS.get(name) or getattr(skdata, name)
    img = np.asarray(loader())
    grey = rgb2gray(img[..., :3]) if img.ndim == 3 else img_as_float(img)
    rows, cols = grey.shape
    want_rows, want_cols = TEXTURE_SHAPE_PX
    if rows * want_cols > cols * want_rows:  # too tall: crop rows
        keep = int(round(cols * want_rows / want_cols))
        r0 = (rows - keep) // 2
        return grey[r0 : r0 + keep]
    keep = int(round(rows * want_cols / want_rows))  # too wide: crop columns
    c0 = (cols - keep) // 2
    return grey[:, c0 : c0 + keep]


@cache
def living_room_texture(name: str) -> NDArray[np.uint8]:
    """A scikit-image sample image as a read-only grey uint8 texture of shape ``TEXTURE_SHAPE_PX``.

    ``name`` is a ``skimage.data`` function name, or ``"motorcycle"`` (the left stereo image).

    The image is converted to grey, centre-cropped to the 3:4 (rows:cols) aspect and resized with
    anti-aliasing. Only the sample images shipped inside scikit-image are used (no download).
    """
    grey = _full_resolution_crop(name)
    small = resize(grey, TEXTURE_SHAPE_PX, anti_aliasing=True)
    tex = np.clip(np.round(small * 255.0), 0, 255).astype(np.uint8)
    tex.setflags(write=False)
    return tex


def poster_photo(
    name: str,
    rng: np.random.Generator,
    *,
    scale: float = 1.5,
    blur_sigma: float = 1.0,
    gain: float = 1.0,
    gamma: float = 1.0,
    gradient: float = 0.0,
    rotation_deg: float = 0.0,
    noise_sigma: float = 2.0,
    jpeg_quality: int = 85,
) -> NDArray[np.uint8]:
    """Another photograph of a poster than its rendered texture, as a user would take it for the database.

    From the *full-resolution* sample image (the texture is a 192 x 256 down-sampling of it), the same
    3:4 centre crop, resized to ``scale`` times the texture's size (area averaging), turned by
    ``rotation_deg`` in the image plane about its centre (a hand-held camera), blurred by ``blur_sigma``
    px (focus), lit differently (``gain * I^gamma`` on [0, 1], plus a left-to-right brightness ramp of
    ``+/- gradient``), with Gaussian sensor noise of ``noise_sigma`` grey levels drawn from ``rng`` and a
    JPEG round trip at ``jpeg_quality``. The poster fills the photo, centred (the object folder's
    convention). Grey uint8 ``(round(192 scale), round(256 scale))``.
    """
    import cv2

    grey = _full_resolution_crop(name)
    want_rows, want_cols = TEXTURE_SHAPE_PX
    size = (int(round(want_cols * scale)), int(round(want_rows * scale)))  # (width, height)
    photo = cv2.resize(grey.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    if rotation_deg:
        M = cv2.getRotationMatrix2D(((size[0] - 1) / 2, (size[1] - 1) / 2), rotation_deg, 1.0)
        photo = cv2.warpAffine(photo, M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    if blur_sigma > 0:
        photo = cv2.GaussianBlur(photo, (0, 0), blur_sigma)
    ramp = np.linspace(-gradient, gradient, size[0], dtype=np.float32)[None, :]
    photo = gain * np.clip(photo, 0, 1) ** gamma + ramp
    photo = 255.0 * photo + noise_sigma * rng.standard_normal(photo.shape).astype(np.float32)
    photo = np.clip(np.round(photo), 0, 255).astype(np.uint8)
    ok, jpeg = cv2.imencode(".jpg", photo, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    return np.asarray(cv2.imdecode(jpeg, cv2.IMREAD_GRAYSCALE), dtype=np.uint8)


def _rect(x0: float, y0: float, x1: float, y1: float) -> FloatArray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def _rotated_rect(cx: float, cy: float, w: float, d: float, angle_rad: float) -> FloatArray:
    half = 0.5 * np.array([[-w, -d], [w, -d], [w, d], [-w, d]])
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return half @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


def _regular_polygon(cx: float, cy: float, radius: float, k: int) -> FloatArray:
    a = np.arange(k) * (2.0 * np.pi / k)
    return np.column_stack([cx + radius * np.cos(a), cy + radius * np.sin(a)])


# (name, footprint, height_m)
_FURNITURE: tuple[tuple[str, FloatArray, float], ...] = (
    ("sofa", _rect(0.05, 3.5, 0.95, 6.5), 0.8),
    ("side table", _rect(0.1, 6.8, 0.6, 7.3), 0.55),
    ("armchair", _rotated_rect(0.75, 0.8, 0.8, 0.8, np.deg2rad(30.0)), 0.8),
    ("coffee table", _rect(3.4, 4.4, 4.6, 5.6), 0.45),
    ("tv stand", _rect(7.5, 4.0, 7.95, 6.0), 0.5),
    ("bookshelf", _rect(2.0, 9.6, 4.0, 9.95), 1.8),
    ("sideboard", _rect(6.0, 9.5, 7.6, 9.95), 0.9),
    ("dining table", _rect(5.3, 0.4, 7.0, 1.2), 0.75),
    ("plant", _regular_polygon(7.4, 8.6, 0.25, 8), 1.2),
)

_EPS = 0.01  # posters hang 1 cm in front of their wall or furniture face
# (texture, centre_xy, normal_rad, centre_height_m): walls left x=0, top y=10, right x=8, bottom y=0
_POSTERS: tuple[tuple[str, tuple[float, float], float, float], ...] = (
    ("astronaut", (_EPS, 2.4), 0.0, 1.0),
    ("coffee", (_EPS, 7.9), 0.0, 1.0),
    ("chelsea", (1.1, 10.0 - _EPS), -0.5 * np.pi, 1.0),
    ("rocket", (2.5, 9.6 - _EPS), -0.5 * np.pi, 1.0),  # bookshelf front
    ("coins", (3.5, 9.6 - _EPS), -0.5 * np.pi, 0.6),  # bookshelf front
    ("motorcycle", (6.8, 9.5 - _EPS), -0.5 * np.pi, 0.5),  # sideboard front
    ("page", (8.0 - _EPS, 8.0), np.pi, 1.0),
    ("text", (8.0 - _EPS, 5.0), np.pi, 1.0),  # above the (0.5 m high) tv stand
    ("immunohistochemistry", (8.0 - _EPS, 2.5), np.pi, 1.0),
    ("camera", (4.9, _EPS), 0.5 * np.pi, 1.0),
    ("hubble_deep_field", (3.6, _EPS), 0.5 * np.pi, 1.0),
    ("logo", (2.3, _EPS), 0.5 * np.pi, 1.0),
)


#: The scikit-image sample images used as poster textures, in object-id order.
LIVING_ROOM_TEXTURES: tuple[str, ...] = tuple(p[0] for p in _POSTERS)


def living_room_world() -> World:
    """The 8 m x 10 m living room: 4 walls, 9 pieces of furniture, 12 textured posters (ids 0..11).

    Deterministic (no randomness): the same world every call.
    """
    furniture = tuple(Furniture(name=n, footprint_xy=p, height_m=h) for n, p, h in _FURNITURE)
    objects = tuple(
        VisualObject(
            object_id=i,
            name=name,
            centre_xy=np.array(xy),
            normal_rad=float(normal),
            width_m=POSTER_WIDTH_M,
            height_m=POSTER_HEIGHT_M,
            centre_height_m=z,
            texture=living_room_texture(name),
        )
        for i, (name, xy, normal, z) in enumerate(_POSTERS)
    )
    box = World.box(8.0, 10.0)
    return World(bounds_m=box.bounds_m, walls=box.walls, furniture=furniture, visual_objects=objects)


def living_room_waypoints() -> FloatArray:
    """The lap: a counter-clockwise chamfered rectangle around the coffee table, shape (9, 2) [m].

    Corners ``x in [1.5, 6.5]``, ``y in [1.7, 8.3]`` cut by 0.8 m chamfers; about 21.3 m per lap.
    The first waypoint (bottom middle) is the start and the end of each lap.
    """
    x0, x1, y0, y1, c = 1.5, 6.5, 1.7, 8.3, 0.8
    return np.array(
        [
            [0.5 * (x0 + x1), y0],
            [x1 - c, y0],
            [x1, y0 + c],
            [x1, y1 - c],
            [x1 - c, y1],
            [x0 + c, y1],
            [x0, y1 - c],
            [x0, y0 + c],
            [x0 + c, y0],
        ]
    )


def _pbs03jn_like() -> RangeScanner:
    # PBS-03JN datasheet: 180 deg, 0.2-3 m; the paper keeps readings < 3 m. We return up to 4 m so
    # that the 3 m cut is the consumer's choice; 1 deg beams; noise milder than the datasheet's
    # worst-case accuracy (+/-0.1 m, +/-10 %).
    return RangeScanner(
        max_range_m=4.0,
        fov_rad=np.pi,
        angular_resolution_rad=float(np.deg2rad(1.0)),
        min_range_m=0.2,
        range_noise_std_m=0.02,
        range_noise_fraction=0.01,
        T_robot_sensor=np.array([0.1, 0.0, 0.0]),
    )


@dataclass(frozen=True, kw_only=True)
class LivingRoomScenario(SimulationConfig):
    """:class:`SimulationConfig` with the living-room defaults.

    Differences from the generic defaults: the encoder error model reproduces the ~80 deg rotation of
    Fig. 6 (:meth:`EncoderErrorModel.living_room`), and the scanner mimics the Hokuyo PBS-03JN
    (180 deg, 1 deg beams, 0.2-4 m, 2 cm + 1 % noise, 10 cm ahead of the axle, a scan every 100 ms).
    """

    dt_s: float = 0.1
    scan_every_n_steps: int = 1
    max_duration_s: float = 1800.0
    robot: DiffDriveParams = field(default_factory=DiffDriveParams)
    encoder_errors: EncoderErrorModel = field(default_factory=EncoderErrorModel.living_room)
    driver: DriverConfig = field(default_factory=lambda: DriverConfig(laps=3))
    scanner: RangeScanner = field(default_factory=_pbs03jn_like)


def run_living_room(
    seed: int = 0, laps: int = 3, *, scenario: SimulationConfig | None = None
) -> SimulationResult:
    """Simulate ``laps`` laps of the living room with ``np.random.default_rng(seed)``.

    ``scenario`` defaults to :class:`LivingRoomScenario`; ``laps`` overrides its ``driver.laps``.
    """
    cfg = LivingRoomScenario() if scenario is None else scenario
    if cfg.driver.laps != laps:
        cfg = dataclasses.replace(cfg, driver=dataclasses.replace(cfg.driver, laps=laps))
    return simulate(living_room_world(), living_room_waypoints(), cfg, np.random.default_rng(seed))
