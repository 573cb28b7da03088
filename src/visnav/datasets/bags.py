"""ROS bags in: ROS 1 ``.bag``, ROS 2 ``.db3`` (SQLite) and ``.mcap``, read with ``rosbags`` (no ROS install).

Reading streams: :meth:`Bag.messages` yields one decoded message at a time, so a camera recording of
any length is never held in memory (a 30-minute, 10 Hz camera bag is read in well under 500 MB, see
the README). Message types are decoded from the definitions stored in the bag itself, so custom types
(a ``fiducial_msgs/FiducialTransformArray``) need no ROS package either.

Decoders, each from one message to visnav's plain types (:mod:`visnav.sensors`):

* ``sensor_msgs/Image`` (``mono8``, ``rgb8``, ``bgr8``, any row padding) and ``sensor_msgs/CompressedImage``
  (JPEG, PNG): :func:`decode_image` -> uint8 ``(H, W)`` or BGR ``(H, W, 3)``;
* ``sensor_msgs/CameraInfo`` (``plumb_bob``): :func:`decode_camera_info` ->
  :class:`~visnav.sensors.CameraInfo`;
* ``nav_msgs/Odometry``: :func:`odometry_arrays` -> times, planar poses, body velocities;
* ``tf2_msgs/TFMessage`` (``/tf``, ``/tf_static``): :func:`decode_transforms` -> planar transforms;
* ``sensor_msgs/LaserScan``: :func:`decode_scans` -> :class:`~visnav.sensors.ScanLog` (readings outside
  ``[range_min, range_max]``, NaN and inf become ``inf``: no return);
* ``sensor_msgs/NavSatFix``: :func:`navsat_arrays` -> times, latitude, longitude, altitude, status, the
  horizontal standard deviation.

Times: a message's time is its ``header.stamp`` when it has a non-zero one, else the time the bag
recorded it; :class:`BagSource` turns them into seconds since the bag's start.

Bad bags fail with one line (:class:`~visnav.errors.DataFormatError` naming the file): a truncated
file, an unknown format, a ROS 1 bag in the pre-2010 ``#ROSRECORD V1.2`` format (rosbags reads only
V2.0), and a bag whose index is damaged. The last can be read anyway with ``recover=True``
(``--recover`` on the command line): the chunks are then read at the positions the bag's chunk-info
records give and their records parsed directly, ignoring the IndexData records (:class:`_Ros1Chunks`).
"""

from __future__ import annotations

import bz2
import struct
from collections.abc import Iterable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.sensors import CameraFrame, CameraInfo, OdometryLog, RangeBearingLog, ScanLog
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]

__all__ = [
    "BAG_SUFFIXES",
    "Bag",
    "BagInfo",
    "BagMessage",
    "BagSource",
    "TopicSummary",
    "bag_info",
    "decode_camera_info",
    "decode_image",
    "decode_scans",
    "decode_transforms",
    "navsat_arrays",
    "odometry_arrays",
    "open_bag",
    "planar_mount",
    "read_camera_yaml",
    "to_grey",
    "yaw_of_quaternion",
]

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_OLD_MAGIC = b"#ROSRECORD V1.2"


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: ``name``, ROS ``msgtype`` (``sensor_msgs/msg/Image``), message ``count``,
    first and last message time [s since the bag's start] and the mean rate [Hz] (0 for one message)."""

    name: str
    msgtype: str
    count: int
    first_s: float
    last_s: float

    @property
    def rate_hz(self) -> float:
        span = self.last_s - self.first_s
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass(frozen=True)
class BagInfo:
    """What ``visnav bag info`` prints: format, size, start time [ns since the epoch], duration, topics."""

    path: Path
    format: str
    size_bytes: int
    start_ns: int
    duration_s: float
    n_messages: int
    topics: tuple[TopicSummary, ...]
    recovered: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "format": self.format,
            "size_bytes": self.size_bytes,
            "start_ns": self.start_ns,
            "duration_s": self.duration_s,
            "n_messages": self.n_messages,
            "recovered": self.recovered,
            "topics": [
                {"name": t.name, "msgtype": t.msgtype, "count": t.count, "first_s": t.first_s,
                 "last_s": t.last_s, "rate_hz": t.rate_hz}
                for t in self.topics
            ],
        }


@dataclass(frozen=True)
class BagMessage:
    """A decoded message: ``topic``, ``msgtype``, ``t_ns`` (the bag's record time) and the message."""

    topic: str
    msgtype: str
    t_ns: int
    msg: Any

    @property
    def stamp_ns(self) -> int:
        """``header.stamp`` in ns when the message has a non-zero one, else :attr:`t_ns`."""
        header = getattr(self.msg, "header", None)
        stamp = getattr(header, "stamp", None)
        if stamp is None:
            return self.t_ns
        ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        return ns if ns > 0 else self.t_ns


def _format_of(path: Path) -> str:
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise DataFormatError(path, "a folder but not a ROS 2 bag (no metadata.yaml)")
        return "rosbag2"
    suffix = path.suffix.lower()
    if suffix not in BAG_SUFFIXES:
        raise DataFormatError(path, f"not a ROS bag: expected a file ending in {', '.join(BAG_SUFFIXES)}")
    return {".bag": "rosbag1", ".db3": "rosbag2 (sqlite3)", ".mcap": "rosbag2 (mcap)"}[suffix]


def _check_ros1_magic(path: Path) -> None:
    with open(path, "rb") as fh:
        head = fh.read(len(_OLD_MAGIC) + 1)
    if head.startswith(_OLD_MAGIC):
        raise DataFormatError(
            path,
            "ROS bag format V1.2 (#ROSRECORD, before ROS C Turtle) is not read here (rosbags reads V2.0); "
            "rewrite it as V2.0 with ROS 1's `rosbag fix IN OUT`",
        )
    if not head:
        raise DataFormatError(path, "the file is empty")
    if not head.startswith(_ROS1_MAGIC):
        raise DataFormatError(path, "not a ROS 1 bag (no #ROSBAG V2.0 header)")


class Bag:
    """An open bag (:func:`open_bag`); a context manager. Streams decoded messages, one at a time."""

    def __init__(self, path: Path, *, recover: bool = False) -> None:
        self.path = path
        self.format = _format_of(path)
        self.recovered = False
        self._stack = ExitStack()
        self._reader: Any = None
        self._recovered: _Ros1Chunks | None = None
        if self.format == "rosbag1":
            _check_ros1_magic(path)
        try:
            from rosbags.highlevel import AnyReader
        except ImportError as exc:  # the `bags` extra
            raise ConfigError("reading ROS bags needs rosbags: pip install 'visnav[bags]'") from exc
        try:
            self._reader = self._stack.enter_context(AnyReader([path]))
        except AssertionError as exc:  # rosbags' rosbag1 index reader asserts on malformed IndexData
            self._stack.close()
            if not recover:
                raise DataFormatError(
                    path, f"the bag's index is damaged ({_index_problem(path) or exc}); "
                    "--recover reads its chunks without the index",
                ) from None
            self._recovered = _Ros1Chunks(path)
            self.recovered = True
        except Exception as exc:  # noqa: BLE001 - rosbags raises many types for a damaged file
            self._stack.close()
            raise DataFormatError(path, f"cannot read the bag, is it truncated? ({_short(exc)})") from None

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stack.close()

    # ------------------------------------------------------------------ topics
    def topics(self) -> dict[str, str]:
        """``{topic: msgtype}`` of every topic (``sensor_msgs/msg/Image``)."""
        if self._recovered is not None:
            return dict(self._recovered.topics)
        return {c.topic: c.msgtype for c in self._reader.connections}

    def require_topic(self, topic: str, flag: str, msgtypes: Sequence[str] = ()) -> str:
        """``topic`` if the bag has it (of one of ``msgtypes``), else a one-line error listing the topics."""
        topics = self.topics()
        if topic not in topics:
            listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
            raise DataFormatError(self.path, f"{flag} {topic}: no such topic; the bag has: {listing}")
        if msgtypes and topics[topic] not in msgtypes:
            want = " or ".join(msgtypes)
            raise DataFormatError(self.path, f"{flag} {topic}: is {topics[topic]}, expected {want}")
        return topic

    def info(self) -> BagInfo:
        """Topics with counts, times and rates (counts from the bag's index, or by a scan when recovered)."""
        size = sum(p.stat().st_size for p in self.path.rglob("*")) if self.path.is_dir() else (
            self.path.stat().st_size
        )
        if self._recovered is not None:
            rows = self._recovered.summary()
            start = min((r[2] for r in rows.values()), default=0)
            end = max((r[3] for r in rows.values()), default=0)
            topics = tuple(
                TopicSummary(t, m, n, (a - start) / 1e9, (b - start) / 1e9)
                for t, (m, n, a, b) in sorted(rows.items())
            )
            return BagInfo(self.path, self.format, size, start, (end - start) / 1e9,
                           sum(t.count for t in topics), topics, recovered=True)
        r = self._reader
        start = int(r.start_time) if r.message_count else 0
        firsts, lasts = self._topic_spans()
        topics = tuple(
            TopicSummary(
                name, info.msgtype or "?", int(info.msgcount),
                (firsts.get(name, start) - start) / 1e9, (lasts.get(name, start) - start) / 1e9,
            )
            for name, info in sorted(r.topics.items())
        )
        return BagInfo(self.path, self.format, size, start, int(r.duration) / 1e9 if r.message_count else 0.0,
                       int(r.message_count), topics)

    def _topic_spans(self) -> tuple[dict[str, int], dict[str, int]]:
        """First and last record time of each topic, from the index where the reader has one."""
        firsts: dict[str, int] = {}
        lasts: dict[str, int] = {}
        for reader in self._reader.readers:
            indexes = getattr(reader, "indexes", None)
            if indexes is None:  # rosbag2: one pass over the record times (no payload decoding)
                for conn, t_ns, _ in reader.messages():
                    firsts.setdefault(conn.topic, t_ns)
                    lasts[conn.topic] = t_ns
                continue
            for conn in reader.connections:
                idx = indexes.get(conn.id) or []
                if idx:
                    firsts[conn.topic] = min(firsts.get(conn.topic, idx[0].time), idx[0].time)
                    lasts[conn.topic] = max(lasts.get(conn.topic, idx[-1].time), idx[-1].time)
        return firsts, lasts

    # ---------------------------------------------------------------- messages
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Decoded messages of ``topics`` (all when None) in record-time order, one at a time."""
        wanted = None if topics is None else set(topics)
        if self._recovered is not None:
            yield from self._recovered.messages(wanted)
            return
        r = self._reader
        conns = [c for c in r.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        try:
            for conn, t_ns, raw in r.messages(connections=conns):
                yield BagMessage(conn.topic, conn.msgtype, int(t_ns), r.deserialize(raw, conn.msgtype))
        except DataFormatError:
            raise
        except Exception as exc:  # noqa: BLE001 - a damaged chunk or record
            raise DataFormatError(
                self.path, f"cannot read the messages, is it truncated? ({_short(exc)})"
            ) from None

    def start_ns(self) -> int:
        """The bag's first record time [ns since the epoch]."""
        if self._recovered is not None:
            return min((r[2] for r in self._recovered.summary().values()), default=0)
        return int(self._reader.start_time) if self._reader.message_count else 0


def open_bag(path: str | Path, *, recover: bool = False, flag: str | None = None) -> Bag:
    """Open a ROS 1 ``.bag``, a ROS 2 ``.db3`` / ``.mcap`` file or a ROS 2 bag folder for reading.

    ``recover``: read a ROS 1 bag with a damaged index by scanning its chunks (module notes).
    ``flag`` names the option the path came from in a not-found error.
    """
    p = Path(path)
    if not p.exists():
        where = f"{flag} {p}" if flag else f"bag {p}"
        raise DataNotFoundError(f"{where}: not found" + (" (ROS bag)" if flag else ""))
    return Bag(p, recover=recover)


def bag_info(path: str | Path, *, recover: bool = False) -> BagInfo:
    """Topics, types, counts, duration and rates of a bag (:class:`BagInfo`)."""
    with open_bag(path, recover=recover) as bag:
        return bag.info()


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text and text[0] else type(exc).__name__


# --------------------------------------------------------------------------------- ROS 1 recovery
def _record(data: bytes | memoryview, pos: int) -> tuple[dict[str, bytes], int, int]:
    """The ROS 1 record at ``pos``: (header fields, data start, data length)."""
    (hlen,) = struct.unpack_from("<I", data, pos)
    fields: dict[str, bytes] = {}
    i, end = pos + 4, pos + 4 + hlen
    while i < end:
        (flen,) = struct.unpack_from("<I", data, i)
        key, _, value = bytes(data[i + 4 : i + 4 + flen]).partition(b"=")
        fields[key.decode()] = value
        i += 4 + flen
    (dlen,) = struct.unpack_from("<I", data, end)
    if end + 4 + dlen > len(data):
        raise ValueError(f"record at byte {pos} runs past the end of the data")
    return fields, end + 4, dlen


def _index_problem(path: Path) -> str | None:
    """Where the first IndexData record breaks the specification (12 bytes per entry), if it does."""
    import mmap

    try:
        with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
            return _first_bad_index(data)
    except (OSError, ValueError):
        return None


def _first_bad_index(data: Any) -> str | None:
    try:
        fields, start, dlen = _record(data, len(_ROS1_MAGIC))
        pos = start + dlen
        while pos < len(data):
            fields, start, dlen = _record(data, pos)
            if fields.get("op") == b"\x04":
                (count,) = struct.unpack("<I", fields["count"])
                if dlen != 12 * count:
                    return (
                        f"IndexData record at byte {pos}: {count} entries in {dlen} bytes, "
                        f"expected {12 * count}"
                    )
            pos = start + dlen
    except (ValueError, KeyError, struct.error):
        return None
    return None


class _Ros1Chunks:
    """A ROS 1 V2.0 bag read chunk by chunk from its chunk-info records, ignoring its IndexData records."""

    def __init__(self, path: Path) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.path = path
        self.typestore = get_typestore(Stores.EMPTY)
        self.topics: dict[str, str] = {}
        self._conn: dict[int, tuple[str, str]] = {}
        self._types = get_types_from_msg
        self._summary: dict[str, list[Any]] | None = None
        for _ in self._raw():  # connections are registered on the way
            pass

    def _chunks(self) -> Iterator[bytes]:
        """The chunks at the positions of the chunk-info records (the index section at ``index_pos``)."""
        import mmap

        with open(self.path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
            yield from self._chunks_of(data)

    def _chunks_of(self, data: Any) -> Iterator[bytes]:
        pos = len(_ROS1_MAGIC)
        try:
            header, _, _ = _record(data, pos)
            pos = int(struct.unpack("<Q", header["index_pos"])[0])
            chunk_pos = []
            while pos < len(data):
                fields, start, dlen = _record(data, pos)
                if fields.get("op") == b"\x07":
                    self._connection(fields, data[start : start + dlen])
                elif fields.get("op") == b"\x06":
                    chunk_pos.append(int(struct.unpack("<Q", fields["chunk_pos"])[0]))
                pos = start + dlen
            for pos in chunk_pos:
                fields, start, dlen = _record(data, pos)
                if fields.get("op") != b"\x05":
                    raise ValueError("no chunk record where the chunk info points")
                yield self._decompress(fields, bytes(data[start : start + dlen]), pos)
        except (ValueError, KeyError, struct.error) as exc:
            raise DataFormatError(self.path, f"cannot recover the bag at byte {pos}: {exc}") from None

    def _decompress(self, fields: dict[str, bytes], body: bytes, pos: int) -> bytes:
        kind = fields.get("compression", b"none")
        if kind == b"bz2":
            return bz2.decompress(body)
        if kind == b"lz4":
            import lz4.frame

            return bytes(lz4.frame.decompress(body))
        if kind != b"none":
            raise DataFormatError(self.path, f"chunk at byte {pos}: unknown compression {kind!r}")
        return body

    def _connection(self, fields: dict[str, bytes], body: bytes) -> None:
        conn = struct.unpack("<I", fields["conn"])[0]
        topic = fields["topic"].decode()
        inner: dict[str, bytes] = {}
        i = 0
        while i < len(body):
            (flen,) = struct.unpack_from("<I", body, i)
            key, _, value = body[i + 4 : i + 4 + flen].partition(b"=")
            inner[key.decode()] = value
            i += 4 + flen
        ros1_type = inner["type"].decode()
        msgtype = ros1_type.replace("/", "/msg/", 1) if "/msg/" not in ros1_type else ros1_type
        if conn not in self._conn:
            types = self._types(inner["message_definition"].decode(), msgtype)
            if "roslib/msg/Header" in types:  # bags before ROS 1.0 named std_msgs/Header roslib/Header
                types.setdefault("std_msgs/msg/Header", types["roslib/msg/Header"])
            self.typestore.register(types)
        self._conn[conn] = (topic if topic.startswith("/") or not topic else topic, msgtype)
        self.topics[topic] = msgtype

    def _raw(self) -> Iterator[tuple[str, str, int, bytes]]:
        """The message records, chunk after chunk, each chunk's in time order."""
        for body in self._chunks():
            yield from sorted(self._records(body), key=lambda r: r[2])

    def _records(self, body: bytes) -> Iterator[tuple[str, str, int, bytes]]:
        """``(topic, msgtype, t_ns, raw)`` of the message records of one chunk (connections registered)."""
        pos = 0
        while pos < len(body):
            fields, start, dlen = _record(body, pos)
            op = fields.get("op")
            if op == b"\x07":
                self._connection(fields, body[start : start + dlen])
            elif op == b"\x02":
                conn = struct.unpack("<I", fields["conn"])[0]
                sec, nsec = struct.unpack("<II", fields["time"])
                topic, msgtype = self._conn[conn]
                yield topic, msgtype, sec * 1_000_000_000 + nsec, body[start : start + dlen]
            pos = start + dlen

    def summary(self) -> dict[str, tuple[str, int, int, int]]:
        """``{topic: (msgtype, count, first_ns, last_ns)}`` from one scan of the chunks."""
        if self._summary is None:
            rows: dict[str, list[Any]] = {}
            for topic, msgtype, t_ns, _ in self._raw():
                row = rows.setdefault(topic, [msgtype, 0, t_ns, t_ns])
                row[1] += 1
                row[2], row[3] = min(row[2], t_ns), max(row[3], t_ns)
            self._summary = rows
        return {k: (v[0], v[1], v[2], v[3]) for k, v in self._summary.items()}

    def messages(self, wanted: set[str] | None) -> Iterator[BagMessage]:
        """Decoded messages chunk by chunk (one chunk in memory at a time; a recorder writes its chunks
        in time order, and within a chunk they are sorted)."""
        for topic, msgtype, t_ns, raw in self._raw():
            if wanted is None or topic in wanted:
                yield BagMessage(topic, msgtype, t_ns, self.typestore.deserialize_ros1(raw, msgtype))


# --------------------------------------------------------------------------------- decoders
def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] (rotation about +z) of a unit quaternion ``(x, y, z, w)``."""
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def decode_image(msg: Any, msgtype: str) -> NDArray[np.uint8]:
    """``sensor_msgs/Image`` (mono8, rgb8, bgr8) or ``CompressedImage`` (JPEG, PNG) -> uint8 image.

    Grey images come back ``(H, W)``, colour ones as BGR ``(H, W, 3)`` (OpenCV's order). Raises
    ValueError for another encoding or a buffer of the wrong size.
    """
    import cv2

    if msgtype.endswith("CompressedImage"):
        buf = np.frombuffer(bytes(msg.data), np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        if img is None:
            raise ValueError(f"CompressedImage ({msg.format!r}) could not be decoded as JPEG or PNG")
        if img.dtype != np.uint8:
            raise ValueError(f"CompressedImage ({msg.format!r}) is not 8-bit")
        return np.asarray(img[..., :3] if img.ndim == 3 else img, dtype=np.uint8)
    channels = {"mono8": 1, "8uc1": 1, "rgb8": 3, "bgr8": 3, "8uc3": 3}.get(str(msg.encoding).lower())
    if channels is None:
        raise ValueError(f"Image encoding {msg.encoding!r} is not read (mono8, rgb8, bgr8)")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data, np.uint8)
    if step < w * channels or data.size < h * step:
        raise ValueError(f"Image {w}x{h} {msg.encoding}: {data.size} bytes with step {step} is too short")
    rows = data[: h * step].reshape(h, step)[:, : w * channels]
    img = rows.reshape(h, w) if channels == 1 else rows.reshape(h, w, 3)
    if str(msg.encoding).lower() == "rgb8":
        img = img[..., ::-1]
    return np.ascontiguousarray(img)


def to_grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A decoded image as grey ``(H, W)`` (BGR weights of ``cv2.cvtColor``)."""
    import cv2

    return image if image.ndim == 2 else np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))


def decode_camera_info(msg: Any) -> CameraInfo:
    """``sensor_msgs/CameraInfo`` -> :class:`~visnav.sensors.CameraInfo` (``plumb_bob`` or no distortion).

    ROS 1 names the fields ``K``/``D``, ROS 2 ``k``/``d``; both are read. Raises ValueError for another
    distortion model with non-zero coefficients.
    """
    K = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, dtype=float)
    D = np.asarray(getattr(msg, "d", None) if hasattr(msg, "d") else msg.D, dtype=float)
    model = str(msg.distortion_model)
    if model not in ("plumb_bob", "") and np.any(D != 0):
        raise ValueError(f"CameraInfo distortion_model {model!r} is not read (plumb_bob)")
    return CameraInfo(int(msg.width), int(msg.height), K.reshape(3, 3), D, model or "plumb_bob")


def odometry_arrays(messages: Iterable[BagMessage], origin_ns: int) -> dict[str, FloatArray]:
    """``nav_msgs/Odometry`` messages -> ``t_s`` (N,) since ``origin_ns``, ``poses`` (N, 3) planar
    ``(x, y, yaw)`` of the pose in its frame, ``v_mps`` / ``omega_radps`` (N,) body twist."""
    t, poses, v, w = [], [], [], []
    for m in messages:
        p, q, tw = m.msg.pose.pose.position, m.msg.pose.pose.orientation, m.msg.twist.twist
        t.append((m.stamp_ns - origin_ns) / 1e9)
        poses.append((p.x, p.y, yaw_of_quaternion(q.x, q.y, q.z, q.w)))
        v.append(tw.linear.x)
        w.append(tw.angular.z)
    return {
        "t_s": np.asarray(t, float),
        "poses": np.asarray(poses, float).reshape(-1, 3),
        "v_mps": np.asarray(v, float),
        "omega_radps": np.asarray(w, float),
    }


def decode_transforms(messages: Iterable[BagMessage]) -> dict[tuple[str, str], FloatArray]:
    """The last transform per ``(parent, child)`` of ``tf2_msgs/TFMessage``s, ``(x, y, z, qx, qy, qz, qw)``
    each."""
    out: dict[tuple[str, str], FloatArray] = {}
    for m in messages:
        for tf in m.msg.transforms:
            tr, q = tf.transform.translation, tf.transform.rotation
            key = (tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/"))
            out[key] = np.array([tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w])
    return out


def planar_mount(transform: FloatArray, *, optical: bool = False) -> FloatArray:
    """``(x, y, yaw)`` in the parent's plane of a transform ``(x, y, z, qx, qy, qz, qw)``.

    ``yaw`` is the heading of the child's x axis, or with ``optical`` of its viewing axis: the z axis
    when that is near-horizontal (an optical frame: z forward, x right, y down), else the x axis.
    """
    x, y, _, qx, qy, qz, qw = (float(v) for v in transform)
    yaw = yaw_of_quaternion(qx, qy, qz, qw)
    if optical:
        z_axis = np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)])
        if abs(z_axis[2]) < 0.5:
            yaw = float(np.arctan2(z_axis[1], z_axis[0]))
    return np.array([x, y, yaw])


def decode_scans(
    messages: Iterable[BagMessage], origin_ns: int, T_robot_sensor: FloatArray | None = None
) -> ScanLog:
    """``sensor_msgs/LaserScan`` messages -> :class:`~visnav.sensors.ScanLog` (one beam layout).

    Readings outside ``[range_min, range_max]``, NaN or inf are ``inf`` (no return); ``max_range_m`` is
    the largest ``range_max``. Raises ValueError when the beam count or angles change within the topic.
    """
    t, rows = [], []
    angles: Any = None
    max_range = 0.0
    for m in messages:
        s = m.msg
        r = np.asarray(s.ranges, dtype=float)
        a = float(s.angle_min) + float(s.angle_increment) * np.arange(r.size)
        if angles is None:
            angles = a
        elif a.shape != angles.shape or not np.allclose(a, angles, atol=1e-6):
            raise ValueError(f"LaserScan beams change at t = {m.t_ns} ns ({angles.size} -> {a.size})")
        bad = ~np.isfinite(r) | (r < float(s.range_min)) | (r > float(s.range_max))
        r[bad] = np.inf
        rows.append(r)
        t.append((m.stamp_ns - origin_ns) / 1e9)
        max_range = max(max_range, float(s.range_max))
    if angles is None:
        raise ValueError("no LaserScan message")
    order = np.argsort(np.asarray(t), kind="stable")
    return ScanLog(
        np.asarray(t)[order], angles, np.asarray(rows)[order], max_range,
        np.zeros(3) if T_robot_sensor is None else T_robot_sensor,
    )


def navsat_arrays(messages: Iterable[BagMessage], origin_ns: int) -> dict[str, FloatArray]:
    """``sensor_msgs/NavSatFix`` -> ``t_s``, ``lat_deg``, ``lon_deg``, ``alt_m``, ``status`` (-1: no fix)
    and ``horizontal_std_m`` (from the position covariance; NaN when its type is unknown)."""
    cols: dict[str, list[float]] = {k: [] for k in ("t_s", "lat_deg", "lon_deg", "alt_m", "status", "std")}
    for m in messages:
        f = m.msg
        cov = np.asarray(f.position_covariance, dtype=float).reshape(3, 3)
        cols["t_s"].append((m.stamp_ns - origin_ns) / 1e9)
        cols["lat_deg"].append(float(f.latitude))
        cols["lon_deg"].append(float(f.longitude))
        cols["alt_m"].append(float(f.altitude))
        cols["status"].append(float(f.status.status))
        known = int(f.position_covariance_type) > 0
        cols["std"].append(float(np.sqrt(0.5 * (cov[0, 0] + cov[1, 1]))) if known else float("nan"))
    out = {k: np.asarray(v, float) for k, v in cols.items() if k != "std"}
    out["horizontal_std_m"] = np.asarray(cols["std"], float)
    return out


def read_camera_yaml(path: str | Path) -> CameraInfo:
    """A camera calibration file as ROS's ``camera_calibration`` writes it (``image_width``,
    ``image_height``, ``camera_matrix.data`` (9), ``distortion_model``, ``distortion_coefficients.data``).

    Raises DataFormatError naming the file and the field for a missing or malformed entry.
    """
    import yaml

    p = Path(path)
    if not p.is_file():
        raise DataNotFoundError(f"--camera {p}: not found (camera calibration YAML)")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise DataFormatError(p, f"not valid YAML ({_short(exc)})") from None
    if not isinstance(data, dict):
        raise DataFormatError(p, "expected a mapping with image_width, image_height, camera_matrix")

    def field(name: str, n: int | None = None) -> Any:
        value = data.get(name)
        if value is None:
            raise DataFormatError(p, f"missing field {name}")
        if n is None:
            return value
        values = value.get("data") if isinstance(value, dict) else value
        try:
            arr = np.asarray(values, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise DataFormatError(p, f"{name}: expected {n} numbers") from None
        if arr.size != n or not np.all(np.isfinite(arr)):
            raise DataFormatError(p, f"{name}: expected {n} finite numbers, got {arr.size}")
        return arr

    model = str(data.get("distortion_model", "plumb_bob"))
    D = field("distortion_coefficients", 5) if "distortion_coefficients" in data else np.zeros(5)
    if model not in ("plumb_bob", "") and np.any(D != 0):
        raise DataFormatError(p, f"distortion_model {model!r}: only plumb_bob is read")
    try:
        return CameraInfo(int(field("image_width")), int(field("image_height")), field("camera_matrix", 9), D)
    except (TypeError, ValueError) as exc:
        raise DataFormatError(p, str(exc)) from None


# --------------------------------------------------------------------------------- the source
ODOMETRY_TYPES = ("nav_msgs/msg/Odometry",)
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)
SCAN_TYPES = ("sensor_msgs/msg/LaserScan",)
MARKER_TYPES = ("visualization_msgs/msg/MarkerArray",)


class BagSource:
    """A ROS bag as a :class:`~visnav.sensors.SensorSource` (topics named by the caller).

    Parameters
    ----------
    path : bag file or ROS 2 bag folder.
    odom_topic : nav_msgs/Odometry; the robot's odometry (twist) and, without a truth topic, its start pose.
    image_topic, camera_info_topic : the camera (Image or CompressedImage) and its CameraInfo; None: none.
    camera : CameraInfo, optional, instead of ``camera_info_topic`` (a calibration file).
    scan_topic : LaserScan, optional.
    truth_topic : nav_msgs/Odometry with the true pose (evaluation only), optional.
    landmarks_topic : visualization_msgs/MarkerArray with the true landmark positions (marker ``id`` =
        object id; evaluation only), optional.
    recover : read a ROS 1 bag with a damaged index (see the module notes).
    flags : option names for the error messages, e.g. ``{"odom_topic": "--odom-topic"}``.

    Times are seconds since the bag's first record (``origin_ns``). The laser's and the camera's
    mounting come from ``/tf_static`` or ``/tf`` (``base_link`` or the odometry's ``child_frame_id`` to
    the scan's / image's ``frame_id``) when the bag has them, else the robot origin.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        odom_topic: str | None = "/odom",
        image_topic: str | None = None,
        camera_info_topic: str | None = None,
        camera: CameraInfo | None = None,
        scan_topic: str | None = None,
        truth_topic: str | None = None,
        landmarks_topic: str | None = None,
        recover: bool = False,
        flags: dict[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.name = self.path.name
        flags = flags or {}
        self.recover = recover
        with open_bag(self.path, recover=recover, flag=flags.get("path")) as bag:
            self.origin_ns = bag.start_ns()
            self.format = bag.format

            def check(topic: str | None, key: str, types: Sequence[str]) -> str | None:
                return None if topic is None else bag.require_topic(topic, flags.get(key, key), types)

            self.odom_topic = check(odom_topic, "odom_topic", ODOMETRY_TYPES)
            self.image_topic = check(image_topic, "image_topic", IMAGE_TYPES)
            self.camera_info_topic = check(camera_info_topic, "camera_info_topic", CAMERA_INFO_TYPES)
            self.scan_topic = check(scan_topic, "scan_topic", SCAN_TYPES)
            self.truth_topic = check(truth_topic, "truth_topic", ODOMETRY_TYPES)
            self.landmarks_topic = check(landmarks_topic, "landmarks_topic", MARKER_TYPES)
            tf_topics = [t for t in ("/tf_static", "/tf") if t in bag.topics()]
            self._tf = decode_transforms(bag.messages(tf_topics)) if tf_topics else {}
        self._camera = camera
        self._odom: dict[str, FloatArray] | None = None

    def _bag(self) -> Bag:
        return open_bag(self.path, recover=self.recover)

    def _read(self, topic: str) -> list[BagMessage]:
        with self._bag() as bag:
            return list(bag.messages([topic]))

    def _odometry_arrays(self) -> dict[str, FloatArray]:
        if self._odom is None:
            if self.odom_topic is None:
                raise ConfigError("this bag source has no odometry topic")
            arrays = odometry_arrays(self._read(self.odom_topic), self.origin_ns)
            if arrays["t_s"].size < 2:
                raise DataFormatError(self.path, f"{self.odom_topic}: fewer than 2 odometry messages")
            self._odom = _strictly_increasing(arrays)
        return self._odom

    def odometry(self) -> OdometryLog:
        """Body velocities (the twist) of the odometry topic, as recorded."""
        a = self._odometry_arrays()
        return OdometryLog(a["t_s"], a["v_mps"], a["omega_radps"])

    def odometry_trajectory(self) -> Trajectory:
        """The poses the odometry topic reports (its own frame, e.g. ``odom``)."""
        a = self._odometry_arrays()
        return Trajectory(a["t_s"], a["poses"])

    def mount(self, frame_id: str, *, optical: bool = False) -> FloatArray:
        """Planar pose ``(x, y, yaw)`` of ``frame_id`` in the robot frame from the bag's tf (zeros if none);
        ``optical``: the yaw of its viewing axis (:func:`planar_mount`)."""
        for base in ("base_link", "base_footprint"):
            if (base, frame_id) in self._tf:
                return planar_mount(self._tf[(base, frame_id)], optical=optical)
        return np.zeros(3)

    def scans(self) -> ScanLog | None:
        if self.scan_topic is None:
            return None
        msgs = self._read(self.scan_topic)
        frame = msgs[0].msg.header.frame_id.lstrip("/") if msgs else ""
        try:
            return decode_scans(msgs, self.origin_ns, self.mount(frame))
        except ValueError as exc:
            raise DataFormatError(self.path, f"{self.scan_topic}: {exc}") from None

    def camera(self) -> CameraInfo | None:
        if self._camera is None and self.camera_info_topic is not None:
            with self._bag() as bag:
                first = next(bag.messages([self.camera_info_topic]), None)
            if first is None:
                raise DataFormatError(self.path, f"{self.camera_info_topic}: no CameraInfo message")
            try:
                self._camera = decode_camera_info(first.msg)
            except ValueError as exc:
                raise DataFormatError(self.path, f"{self.camera_info_topic}: {exc}") from None
        return self._camera

    def camera_yaw_rad(self) -> float:
        """Yaw of the camera's viewing axis in the robot frame from tf (0 without tf: straight ahead)."""
        if self.image_topic is None:
            return 0.0
        with self._bag() as bag:
            first = next(bag.messages([self.image_topic]), None)
        frame = first.msg.header.frame_id.lstrip("/") if first is not None else ""
        return float(self.mount(frame, optical=True)[2])

    def frames(self) -> Iterator[CameraFrame]:
        """The camera's images as grey frames, streamed one at a time."""
        if self.image_topic is None:
            return
        with self._bag() as bag:
            for m in bag.messages([self.image_topic]):
                try:
                    image = to_grey(decode_image(m.msg, m.msgtype))
                except ValueError as exc:
                    raise DataFormatError(self.path, f"{self.image_topic} at {m.t_ns} ns: {exc}") from None
                yield CameraFrame((m.stamp_ns - self.origin_ns) / 1e9, image)

    def bearings(self) -> RangeBearingLog | None:
        return None  # a bag has camera images; bearings come from recognising them

    def start_pose(self) -> FloatArray:
        """The truth at the first odometry time when the bag has a truth topic, else the odometry's pose."""
        t0 = float(self._odometry_arrays()["t_s"][0])
        truth = self.ground_truth()
        if truth is not None and truth.t_s[0] <= t0 <= truth.t_s[-1]:
            return truth.interpolate([t0]).poses[0]
        return self._odometry_arrays()["poses"][0].copy()

    def ground_truth(self) -> Trajectory | None:
        if self.truth_topic is None:
            return None
        if not hasattr(self, "_truth"):
            a = _strictly_increasing(odometry_arrays(self._read(self.truth_topic), self.origin_ns))
            self._truth = Trajectory(a["t_s"], a["poses"])
        return self._truth

    def landmarks_true(self) -> dict[int, FloatArray] | None:
        if self.landmarks_topic is None:
            return None
        msgs = self._read(self.landmarks_topic)
        if not msgs:
            return None
        return {int(mk.id): np.array([mk.pose.position.x, mk.pose.position.y]) for mk in msgs[-1].msg.markers}


def _strictly_increasing(arrays: dict[str, FloatArray]) -> dict[str, FloatArray]:
    """Sort by time and keep the last of equal time stamps (a message repeated at one time)."""
    t = arrays["t_s"]
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.append(np.diff(t) > 0, True)
    return {k: v[order][keep] for k, v in arrays.items()}
