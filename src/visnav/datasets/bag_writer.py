"""ROS bags out: write plain arrays as ROS 1 ``.bag`` or ROS 2 ``.db3`` / ``.mcap`` files with ``rosbags``.

:class:`BagWriter` takes visnav's arrays (times in seconds, planar poses, grey images, scans) and writes
the standard messages (``sensor_msgs/Image`` mono8, ``CameraInfo`` plumb_bob, ``nav_msgs/Odometry``,
``sensor_msgs/LaserScan``, ``tf2_msgs/TFMessage``, ``visualization_msgs/MarkerArray``). The format
follows the file's suffix. A ROS 2 bag is written as the single storage file (``.db3`` or ``.mcap``,
which hold their own metadata and type definitions) rather than a folder with ``metadata.yaml``;
:func:`visnav.datasets.bags.open_bag` reads either. The file appears only once complete (written
beside it under a temporary name, then renamed), so an interrupted recording leaves nothing.

Times: message ``t_s`` [s] are written as ``origin_ns + round(t_s * 1e9)`` ns, both as the record
time and as ``header.stamp``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError
from visnav.sensors import CameraInfo

__all__ = ["BagWriter", "DEFAULT_ORIGIN_NS", "quaternion_of_yaw"]

#: Record times start here unless told otherwise: 2024-01-01T00:00:00Z (a plausible wall-clock time).
DEFAULT_ORIGIN_NS = 1_704_067_200_000_000_000
#: Rotation from a robot-style frame (x forward, z up) to a camera optical frame (z forward, x right,
#: y down), as the quaternion (x, y, z, w) of ``base_link -> camera_optical_frame`` (REP 103).
OPTICAL_QUATERNION = (-0.5, 0.5, -0.5, 0.5)


def quaternion_of_yaw(yaw_rad: float) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation by ``yaw_rad`` about +z."""
    return (0.0, 0.0, float(np.sin(0.5 * yaw_rad)), float(np.cos(0.5 * yaw_rad)))


class BagWriter:
    """Write one bag (a context manager); ``path`` ends in ``.bag``, ``.db3`` or ``.mcap``.

    Parameters
    ----------
    path : str or Path
        The bag to create; an existing file is replaced only with ``overwrite``.
    origin_ns : int, default=DEFAULT_ORIGIN_NS
        Epoch time [ns] of ``t_s = 0``.
    overwrite : bool, default=False
    """

    def __init__(
        self, path: str | Path, *, origin_ns: int = DEFAULT_ORIGIN_NS, overwrite: bool = False
    ) -> None:
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in (".bag", ".db3", ".mcap"):
            raise ConfigError(f"--out {self.path}: a bag must end in .bag, .db3 or .mcap")
        if self.path.exists() and not overwrite:
            raise ConfigError(f"--out {self.path}: exists (give --overwrite to replace it)")
        if self.path.is_dir():
            raise ConfigError(f"--out {self.path}: is a folder, expected a bag file")
        self.ros1 = suffix == ".bag"
        self.origin_ns = int(origin_ns)
        self._connections: dict[str, Any] = {}
        self._counts: dict[str, int] = {}
        try:
            from rosbags.typesys import Stores, get_typestore
        except ImportError as exc:
            raise ConfigError("writing ROS bags needs rosbags: pip install 'visnav[bags]'") from exc
        self.typestore = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.typestore.fielddefs:  # rosbags' ROS 1 store lacks tf2_msgs
            from rosbags.typesys import get_types_from_msg

            self.typestore.register(
                get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent))
        self._writer = self._open_writer()

    def _open_writer(self) -> Any:
        writer: Any
        if self.ros1:
            from rosbags.rosbag1 import Writer as Writer1

            writer = Writer1(self._tmp / self.path.name)
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            plugin = StoragePlugin.MCAP if self.path.suffix.lower() == ".mcap" else StoragePlugin.SQLITE3
            writer = Writer2(self._tmp / "bag", version=9, storage_plugin=plugin)
        writer.open()
        return writer

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> Path:
        """Finish the bag and move it into place; returns its path."""
        self._writer.close()
        inner = (
            self._tmp / self.path.name if self.ros1 else self._tmp / "bag" / f"bag{self.path.suffix.lower()}"
        )
        os.replace(inner, self.path)
        shutil.rmtree(self._tmp, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Drop the partial bag."""
        try:
            if self.ros1:
                self._writer.close()
            else:
                self._writer.abort()
        except Exception:  # noqa: BLE001 - the bag is thrown away anyway
            pass
        shutil.rmtree(self._tmp, ignore_errors=True)

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return dict(self._counts)

    # ------------------------------------------------------------------ messages
    def _make(self, msgtype: str, **fields: Any) -> Any:
        """A message of ``msgtype`` with ``fields`` set and every other field at its zero value."""
        from rosbags.interfaces import Nodetype

        ts = self.typestore

        def default(desc: Any) -> Any:
            kind, sub = desc
            if kind == Nodetype.BASE:
                name = sub[0]
                return "" if name == "string" else False if name == "bool" else 0
            if kind == Nodetype.NAME:
                return self._make(sub)
            inner, length = sub
            if inner[0] == Nodetype.BASE and inner[1][0] not in ("string", "bool"):
                return np.zeros(length if kind == Nodetype.ARRAY else 0, dtype=_NUMPY[inner[1][0]])
            return [default(inner) for _ in range(length)] if kind == Nodetype.ARRAY else []

        values = {
            name: fields[name] if name in fields else default(desc) for name, desc in ts.fielddefs[msgtype][1]
        }
        unknown = set(fields) - set(values)
        if unknown:
            raise ConfigError(f"{msgtype} has no field(s) {sorted(unknown)}")
        return ts.types[msgtype](**values)

    def _stamp(self, t_s: float) -> tuple[int, Any]:
        ns = self.origin_ns + int(round(float(t_s) * 1e9))
        return ns, self._make(
            "builtin_interfaces/msg/Time", sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
        )

    def _header(self, stamp: Any, frame_id: str) -> Any:
        return self._make("std_msgs/msg/Header", stamp=stamp, frame_id=frame_id)

    def write(self, topic: str, msgtype: str, t_ns: int, msg: Any) -> None:
        """Write one message ``msg`` of ``msgtype`` on ``topic`` at record time ``t_ns``."""
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
            self._connections[topic] = conn
        ts = self.typestore
        data = ts.serialize_ros1(msg, msgtype) if self.ros1 else ts.serialize_cdr(msg, msgtype)
        self._writer.write(conn, t_ns, data)
        self._counts[topic] = self._counts.get(topic, 0) + 1

    def _xyz(self, msgtype: str, x: float, y: float, z: float) -> Any:
        return self._make(msgtype, x=float(x), y=float(y), z=float(z))

    def _pose(self, x: float, y: float, z: float, q: tuple[float, float, float, float]) -> Any:
        return self._make(
            "geometry_msgs/msg/Pose",
            position=self._xyz("geometry_msgs/msg/Point", x, y, z),
            orientation=self._make("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    def image(self, topic: str, t_s: float, image: NDArray[np.uint8], frame_id: str) -> None:
        """A grey uint8 ``(H, W)`` image as ``sensor_msgs/Image`` (mono8)."""
        img = np.ascontiguousarray(image, dtype=np.uint8)
        if img.ndim != 2:
            raise ConfigError(f"image for {topic} must be grey (H, W), got {img.shape}")
        ns, stamp = self._stamp(t_s)
        h, w = img.shape
        msg = self._make(
            "sensor_msgs/msg/Image",
            header=self._header(stamp, frame_id),
            height=h,
            width=w,
            encoding="mono8",
            step=w,
            data=img.reshape(-1),
        )
        self.write(topic, "sensor_msgs/msg/Image", ns, msg)

    def camera_info(self, topic: str, t_s: float, info: CameraInfo, frame_id: str) -> None:
        """``sensor_msgs/CameraInfo`` (plumb_bob; R the identity, P = [K | 0])."""
        ns, stamp = self._stamp(t_s)
        P = np.hstack([info.K, np.zeros((3, 1))]).reshape(-1)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        arrays = dict(
            zip(names, (info.D[:5].copy(), info.K.reshape(-1).copy(), np.eye(3).reshape(-1), P), strict=True)
        )
        msg = self._make(
            "sensor_msgs/msg/CameraInfo",
            header=self._header(stamp, frame_id),
            height=info.height,
            width=info.width,
            distortion_model="plumb_bob",
            **arrays,
        )
        self.write(topic, "sensor_msgs/msg/CameraInfo", ns, msg)

    def odometry(
        self,
        topic: str,
        t_s: float,
        pose: ArrayLike,
        v_mps: float,
        omega_radps: float,
        *,
        frame_id: str = "odom",
        child_frame_id: str = "base_link",
    ) -> None:
        """``nav_msgs/Odometry``: planar ``pose`` (x, y, yaw) in ``frame_id``, body twist (v, omega)."""
        x, y, yaw = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
        ns, stamp = self._stamp(t_s)
        twist = self._make(
            "geometry_msgs/msg/Twist",
            linear=self._xyz("geometry_msgs/msg/Vector3", v_mps, 0, 0),
            angular=self._xyz("geometry_msgs/msg/Vector3", 0, 0, omega_radps),
        )
        msg = self._make(
            "nav_msgs/msg/Odometry",
            header=self._header(stamp, frame_id),
            child_frame_id=child_frame_id,
            pose=self._make(
                "geometry_msgs/msg/PoseWithCovariance", pose=self._pose(x, y, 0.0, quaternion_of_yaw(yaw))
            ),
            twist=self._make("geometry_msgs/msg/TwistWithCovariance", twist=twist),
        )
        self.write(topic, "nav_msgs/msg/Odometry", ns, msg)

    def scan(
        self,
        topic: str,
        t_s: float,
        angles_rad: ArrayLike,
        ranges_m: ArrayLike,
        *,
        range_min_m: float,
        range_max_m: float,
        frame_id: str = "laser",
    ) -> None:
        """``sensor_msgs/LaserScan`` from evenly spaced ``angles_rad`` (B,), ``ranges_m`` (B,) (inf: none)."""
        a = np.asarray(angles_rad, dtype=float).reshape(-1)
        r = np.asarray(ranges_m, dtype=np.float32).reshape(-1)
        ns, stamp = self._stamp(t_s)
        inc = float((a[-1] - a[0]) / max(a.size - 1, 1))
        msg = self._make(
            "sensor_msgs/msg/LaserScan",
            header=self._header(stamp, frame_id),
            angle_min=float(a[0]),
            angle_max=float(a[-1]),
            angle_increment=inc,
            range_min=float(range_min_m),
            range_max=float(range_max_m),
            ranges=r,
        )
        self.write(topic, "sensor_msgs/msg/LaserScan", ns, msg)

    def transforms(
        self,
        topic: str,
        t_s: float,
        transforms: list[tuple[str, str, tuple[float, float, float], tuple[float, float, float, float]]],
    ) -> None:
        """``tf2_msgs/TFMessage``: ``(parent, child, (x, y, z), (qx, qy, qz, qw))`` each."""
        ns, stamp = self._stamp(t_s)
        items = [
            self._make(
                "geometry_msgs/msg/TransformStamped",
                header=self._header(stamp, parent),
                child_frame_id=child,
                transform=self._make(
                    "geometry_msgs/msg/Transform",
                    translation=self._xyz("geometry_msgs/msg/Vector3", *xyz),
                    rotation=self._make("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
            )
            for parent, child, xyz, q in transforms
        ]
        self.write(
            topic, "tf2_msgs/msg/TFMessage", ns, self._make("tf2_msgs/msg/TFMessage", transforms=items)
        )

    def landmarks(
        self,
        topic: str,
        t_s: float,
        ids: ArrayLike,
        xy_m: ArrayLike,
        names: list[str],
        *,
        frame_id: str = "map",
        z_m: ArrayLike | None = None,
    ) -> None:
        """``visualization_msgs/MarkerArray``: a sphere per landmark (``id``: object id, ``text``: name)."""
        ns, stamp = self._stamp(t_s)
        xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        z = np.zeros(len(xy)) if z_m is None else np.asarray(z_m, dtype=float).reshape(-1)
        markers = [
            self._make(
                "visualization_msgs/msg/Marker",
                header=self._header(stamp, frame_id),
                ns="landmarks",
                id=int(i),
                type=2,
                pose=self._pose(p[0], p[1], zz, (0.0, 0.0, 0.0, 1.0)),
                scale=self._xyz("geometry_msgs/msg/Vector3", 0.2, 0.2, 0.2),
                color=self._make("std_msgs/msg/ColorRGBA", r=1.0, g=0.6, b=0.0, a=1.0),
                text=name,
            )
            for i, p, zz, name in zip(np.asarray(ids).reshape(-1), xy, z, names, strict=True)
        ]
        self.write(
            topic,
            "visualization_msgs/msg/MarkerArray",
            ns,
            self._make("visualization_msgs/msg/MarkerArray", markers=markers),
        )


_NUMPY = {
    "float64": np.float64,
    "float32": np.float32,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "byte": np.uint8,
    "char": np.uint8,
    "octet": np.uint8,
}
