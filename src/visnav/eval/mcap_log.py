"""Logs a viewer opens: a run's poses, landmarks, grid, frames and scans for Foxglove (MCAP) or rerun.

A small writer API over plain arrays, the same for every command (``--log FILE.mcap``, ``--rerun FILE.rrd``):

    with open_log(mcap="run.mcap", rerun=None, origin_ns=0) as log:
        log.pose("/slam/pose", t_s, [x, y, theta])                 # + the map -> base_link transform
        log.path("/slam/path", t_s, poses)                          # (N, 3) as one polyline
        log.landmarks("/slam/landmarks", t_s, ids, means, covs)     # (L,), (L, 2), (L, 2, 2): 95 % ellipses
        log.grid("/map/grid", t_s, occupancy, origin_xy_m, resolution_m)  # (rows, cols), NaN: unknown
        log.image("/camera/image", t_s, grey, outlines=[corners], labels=["astronaut"])
        log.scan("/scan", t_s, angles_rad, ranges_m, frame_id="laser")
        log.transform(t_s, "base_link", "laser", [0.1, 0.0, 0.0])

Times ``t_s`` are seconds from ``origin_ns`` (ns since the epoch; pass a bag's start to line the log up
with the bag). Frames: ``map`` (the world / map frame), ``odom``, ``base_link``, sensor frames; poses
``(x, y, theta)`` are planar, ``z = 0``.

:class:`McapLog` writes Foxglove's schemas (``foxglove.PoseInFrame``, ``PosesInFrame``, ``SceneUpdate``
with line primitives for the ellipses, ``Grid``, ``RawImage`` + ``ImageAnnotations``, ``LaserScan``,
``FrameTransform``; protobuf-encoded, schemas embedded) with ``foxglove-sdk`` into an MCAP file, readable
by Foxglove and by the ``mcap`` reader. :class:`RerunLog` logs the same through ``rerun-sdk`` into an
``.rrd`` recording. Both are optional extras (``visnav[bags]``, ``visnav[viz]``), imported only when a
log is asked for; :class:`NullLog` is the no-op used otherwise, so callers log unconditionally.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError
from visnav.eval.plots import covariance_ellipses

FloatArray = NDArray[np.float64]

__all__ = ["McapLog", "MultiLog", "NullLog", "RerunLog", "RunLog", "open_log"]


class RunLog(AbstractContextManager["RunLog"]):
    """The logging interface (module notes); every method is a no-op here."""

    def pose(
        self,
        topic: str,
        t_s: float,
        pose: ArrayLike,
        *,
        frame_id: str = "map",
        child_frame_id: str | None = "base_link",
    ) -> None:
        """One planar pose ``(x, y, theta)`` in ``frame_id`` and, unless None, the transform to the robot."""

    def path(self, topic: str, t_s: float, poses: ArrayLike, *, frame_id: str = "map") -> None:
        """A whole trajectory ``(N, 3)`` as one message (Foxglove draws it as a line)."""

    def landmarks(
        self,
        topic: str,
        t_s: float,
        ids: ArrayLike,
        means_xy_m: ArrayLike,
        covs_m2: ArrayLike,
        *,
        frame_id: str = "map",
        probability: float = 0.95,
    ) -> None:
        """Landmarks ``(L, 2)`` with their covariance ellipses (``(L, 2, 2)``, at ``probability``)."""

    def grid(
        self,
        topic: str,
        t_s: float,
        occupancy: ArrayLike,
        origin_xy_m: ArrayLike,
        resolution_m: float,
        *,
        frame_id: str = "map",
    ) -> None:
        """An occupancy grid: probabilities ``(rows, cols)`` in [0, 1] (row 0 at ``origin_xy_m``'s y, NaN:
        unknown), cell size ``resolution_m``."""

    def image(
        self,
        topic: str,
        t_s: float,
        image: ArrayLike,
        *,
        outlines: Sequence[ArrayLike] = (),
        labels: Sequence[str] = (),
        frame_id: str = "camera",
    ) -> None:
        """A grey uint8 image ``(H, W)`` with detection outlines (each ``(K, 2)`` pixels ``(u, v)``)."""

    def scan(
        self, topic: str, t_s: float, angles_rad: ArrayLike, ranges_m: ArrayLike, *, frame_id: str = "laser"
    ) -> None:
        """A planar scan: evenly spaced ``angles_rad`` (B,), ``ranges_m`` (B,) (inf: no return)."""

    def transform(self, t_s: float, parent: str, child: str, pose: ArrayLike) -> None:
        """The planar transform ``parent -> child`` ``(x, y, theta)``."""

    def close(self) -> None:
        """Finish the file."""

    def __exit__(self, *exc: object) -> None:
        self.close()


class NullLog(RunLog):
    """Logs nothing (no ``--log`` given); false in a boolean context, so ``if log:`` skips the work."""

    def __bool__(self) -> bool:
        return False


def _quaternion(theta: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(0.5 * theta)), float(np.cos(0.5 * theta)))


class McapLog(RunLog):
    """Foxglove MCAP log (module notes); ``path`` must end in ``.mcap``; an existing file is replaced."""

    def __init__(self, path: str | Path, *, origin_ns: int = 0) -> None:
        self.file = Path(path)
        if self.file.suffix.lower() != ".mcap":
            raise ConfigError(f"--log {self.file}: must end in .mcap")
        if self.file.is_dir():
            raise ConfigError(f"--log {self.file}: is a folder, expected a file")
        try:
            import foxglove
            from foxglove import channels, messages
        except ImportError as exc:
            raise ConfigError("--log needs foxglove-sdk: pip install 'visnav[bags]'") from exc
        self.origin_ns = int(origin_ns)
        self._m = messages
        self._c = channels
        self._context = foxglove.Context()
        self.file.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.file.with_name(f".{self.file.name}.tmp")
        self._writer: Any = foxglove.open_mcap(self._tmp, allow_overwrite=True, context=self._context)
        self._channels: dict[tuple[str, str], Any] = {}
        self.counts: dict[str, int] = {}

    # ------------------------------------------------------------------ plumbing
    def _ns(self, t_s: float) -> int:
        return self.origin_ns + int(round(float(t_s) * 1e9))

    def _stamp(self, t_s: float) -> Any:
        ns = self._ns(t_s)
        return self._m.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)

    def _log(self, topic: str, kind: str, msg: Any, t_s: float) -> None:
        key = (topic, kind)
        if key not in self._channels:
            self._channels[key] = getattr(self._c, f"{kind}Channel")(topic, context=self._context)
        self._channels[key].log(msg, log_time=self._ns(t_s))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _pose_msg(self, x: float, y: float, theta: float) -> Any:
        m = self._m
        qx, qy, qz, qw = _quaternion(theta)
        return m.Pose(
            position=m.Vector3(x=float(x), y=float(y), z=0.0),
            orientation=m.Quaternion(x=qx, y=qy, z=qz, w=qw),
        )

    # ------------------------------------------------------------------ the API
    def pose(
        self,
        topic: str,
        t_s: float,
        pose: ArrayLike,
        *,
        frame_id: str = "map",
        child_frame_id: str | None = "base_link",
    ) -> None:
        x, y, th = np.asarray(pose, dtype=float).reshape(3)
        self._log(
            topic,
            "PoseInFrame",
            self._m.PoseInFrame(timestamp=self._stamp(t_s), frame_id=frame_id, pose=self._pose_msg(x, y, th)),
            t_s,
        )
        if child_frame_id is not None:
            self.transform(t_s, frame_id, child_frame_id, (x, y, th))

    def path(self, topic: str, t_s: float, poses: ArrayLike, *, frame_id: str = "map") -> None:
        p = np.asarray(poses, dtype=float).reshape(-1, 3)
        self._log(
            topic,
            "PosesInFrame",
            self._m.PosesInFrame(
                timestamp=self._stamp(t_s), frame_id=frame_id, poses=[self._pose_msg(*row) for row in p]
            ),
            t_s,
        )

    def landmarks(
        self,
        topic: str,
        t_s: float,
        ids: ArrayLike,
        means_xy_m: ArrayLike,
        covs_m2: ArrayLike,
        *,
        frame_id: str = "map",
        probability: float = 0.95,
    ) -> None:
        m = self._m
        ids_a = np.asarray(ids).reshape(-1)
        means = np.asarray(means_xy_m, dtype=float).reshape(-1, 2)
        covs = np.asarray(covs_m2, dtype=float).reshape(-1, 2, 2)
        ellipses = (
            covariance_ellipses(means, 0.5 * (covs + np.swapaxes(covs, 1, 2)), probability=probability)
            if len(means)
            else np.zeros((0, 0, 2))
        )
        stamp = self._stamp(t_s)
        identity = self._pose_msg(0.0, 0.0, 0.0)
        entities = []
        for lid, mean, ring in zip(ids_a, means, ellipses, strict=True):
            entities.append(
                m.SceneEntity(
                    timestamp=stamp,
                    frame_id=frame_id,
                    id=f"landmark-{int(lid)}",
                    spheres=[
                        m.SpherePrimitive(
                            pose=self._pose_msg(mean[0], mean[1], 0.0),
                            size=m.Vector3(x=0.1, y=0.1, z=0.1),
                            color=m.Color(r=0.1, g=0.4, b=0.9, a=1.0),
                        )
                    ],
                    lines=[
                        m.LinePrimitive(
                            type=m.LinePrimitiveLineType.LineLoop,
                            pose=identity,
                            thickness=0.02,
                            points=[m.Point3(x=float(u), y=float(v), z=0.0) for u, v in ring],
                            color=m.Color(r=0.1, g=0.4, b=0.9, a=1.0),
                        )
                    ],
                    texts=[
                        m.TextPrimitive(
                            pose=self._pose_msg(mean[0], mean[1] + 0.15, 0.0),
                            billboard=True,
                            font_size=12.0,
                            scale_invariant=True,
                            color=m.Color(r=0, g=0, b=0, a=1),
                            text=str(int(lid)),
                        )
                    ],
                )
            )
        self._log(topic, "SceneUpdate", m.SceneUpdate(entities=entities), t_s)

    def grid(
        self,
        topic: str,
        t_s: float,
        occupancy: ArrayLike,
        origin_xy_m: ArrayLike,
        resolution_m: float,
        *,
        frame_id: str = "map",
    ) -> None:
        m = self._m
        p = np.asarray(occupancy, dtype=float)
        if p.ndim != 2:
            raise ConfigError(f"grid occupancy must be (rows, cols), got {p.shape}")
        cells = np.where(np.isnan(p), 255, np.clip(np.round(100 * np.nan_to_num(p)), 0, 100)).astype(np.uint8)
        ox, oy = np.asarray(origin_xy_m, dtype=float).reshape(2)
        rows, cols = cells.shape
        self._log(
            topic,
            "Grid",
            m.Grid(
                timestamp=self._stamp(t_s),
                frame_id=frame_id,
                pose=self._pose_msg(ox, oy, 0.0),
                column_count=cols,
                cell_size=m.Vector2(x=float(resolution_m), y=float(resolution_m)),
                row_stride=cols,
                cell_stride=1,
                fields=[
                    m.PackedElementField(
                        name="occupancy", offset=0, type=m.PackedElementFieldNumericType.Uint8
                    )
                ],
                data=np.ascontiguousarray(cells).tobytes(),
            ),
            t_s,
        )

    def image(
        self,
        topic: str,
        t_s: float,
        image: ArrayLike,
        *,
        outlines: Sequence[ArrayLike] = (),
        labels: Sequence[str] = (),
        frame_id: str = "camera",
    ) -> None:
        m = self._m
        img = np.ascontiguousarray(np.asarray(image, dtype=np.uint8))
        if img.ndim != 2:
            raise ConfigError(f"image must be grey (H, W), got {img.shape}")
        h, w = img.shape
        stamp = self._stamp(t_s)
        self._log(
            topic,
            "RawImage",
            m.RawImage(
                timestamp=stamp,
                frame_id=frame_id,
                width=w,
                height=h,
                encoding="mono8",
                step=w,
                data=img.tobytes(),
            ),
            t_s,
        )
        colour = m.Color(r=1.0, g=0.2, b=0.1, a=1.0)
        points = [
            m.PointsAnnotation(
                timestamp=stamp,
                type=m.PointsAnnotationType.LineLoop,
                thickness=2.0,
                outline_color=colour,
                points=[m.Point2(x=float(u), y=float(v)) for u, v in np.asarray(o, float).reshape(-1, 2)],
            )
            for o in outlines
        ]
        texts = [
            m.TextAnnotation(
                timestamp=stamp,
                position=m.Point2(
                    x=float(np.asarray(o, float).reshape(-1, 2)[0, 0]),
                    y=float(np.asarray(o, float).reshape(-1, 2)[0, 1]),
                ),
                text=str(label),
                font_size=12.0,
                text_color=colour,
                background_color=m.Color(r=1, g=1, b=1, a=0.6),
            )
            for o, label in zip(outlines, labels, strict=False)
        ]
        self._log(
            topic + "/detections", "ImageAnnotations", m.ImageAnnotations(points=points, texts=texts), t_s
        )

    def scan(
        self, topic: str, t_s: float, angles_rad: ArrayLike, ranges_m: ArrayLike, *, frame_id: str = "laser"
    ) -> None:
        a = np.asarray(angles_rad, dtype=float).reshape(-1)
        r = np.asarray(ranges_m, dtype=float).reshape(-1)
        self._log(
            topic,
            "LaserScan",
            self._m.LaserScan(
                timestamp=self._stamp(t_s),
                frame_id=frame_id,
                pose=self._pose_msg(0.0, 0.0, 0.0),
                start_angle=float(a[0]),
                end_angle=float(a[-1]),
                ranges=[float(v) for v in r],
            ),
            t_s,
        )

    def transform(self, t_s: float, parent: str, child: str, pose: ArrayLike) -> None:
        m = self._m
        x, y, th = np.asarray(pose, dtype=float).reshape(3)
        qx, qy, qz, qw = _quaternion(th)
        self._log(
            "/tf",
            "FrameTransform",
            m.FrameTransform(
                timestamp=self._stamp(t_s),
                parent_frame_id=parent,
                child_frame_id=child,
                translation=m.Vector3(x=float(x), y=float(y), z=0.0),
                rotation=m.Quaternion(x=qx, y=qy, z=qz, w=qw),
            ),
            t_s,
        )

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            self._tmp.replace(self.file)


class RerunLog(RunLog):
    """The same log through rerun-sdk, saved as an ``.rrd`` recording (``visnav[viz]``)."""

    def __init__(self, path: str | Path, *, origin_ns: int = 0, application_id: str = "visnav") -> None:
        self.file = Path(path)
        if self.file.suffix.lower() != ".rrd":
            raise ConfigError(f"--rerun {self.file}: must end in .rrd")
        try:
            import rerun as rr
        except ImportError as exc:
            raise ConfigError("--rerun needs rerun-sdk: pip install 'visnav[viz]'") from exc
        self.rr = rr
        self.origin_ns = int(origin_ns)
        self.file.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.file.with_name(f".{self.file.name}.tmp.rrd")
        self.rec = rr.RecordingStream(application_id)
        self.rec.save(str(self._tmp))
        self.counts: dict[str, int] = {}
        self._open = True

    def _at(self, t_s: float, entity: str) -> str:
        self.rec.set_time("time", timestamp=(self.origin_ns + int(round(float(t_s) * 1e9))) * 1e-9)
        self.counts[entity] = self.counts.get(entity, 0) + 1
        return entity.strip("/") or "root"

    def pose(
        self,
        topic: str,
        t_s: float,
        pose: ArrayLike,
        *,
        frame_id: str = "map",
        child_frame_id: str | None = "base_link",
    ) -> None:
        x, y, th = np.asarray(pose, dtype=float).reshape(3)
        e = self._at(t_s, topic)
        self.rec.log(f"{frame_id}/{e}", self.rr.Points2D([[x, y]], radii=0.05))
        self.rec.log(
            f"{frame_id}/{e}/heading",
            self.rr.Arrows2D(origins=[[x, y]], vectors=[[0.3 * np.cos(th), 0.3 * np.sin(th)]]),
        )

    def path(self, topic: str, t_s: float, poses: ArrayLike, *, frame_id: str = "map") -> None:
        p = np.asarray(poses, dtype=float).reshape(-1, 3)
        self.rec.log(f"{frame_id}/{self._at(t_s, topic)}", self.rr.LineStrips2D([p[:, :2]]))

    def landmarks(
        self,
        topic: str,
        t_s: float,
        ids: ArrayLike,
        means_xy_m: ArrayLike,
        covs_m2: ArrayLike,
        *,
        frame_id: str = "map",
        probability: float = 0.95,
    ) -> None:
        means = np.asarray(means_xy_m, dtype=float).reshape(-1, 2)
        covs = np.asarray(covs_m2, dtype=float).reshape(-1, 2, 2)
        e = f"{frame_id}/{self._at(t_s, topic)}"
        labels = [str(int(i)) for i in np.asarray(ids).reshape(-1)]
        self.rec.log(e, self.rr.Points2D(means, labels=labels, radii=0.05))
        if len(means):
            rings = covariance_ellipses(
                means, 0.5 * (covs + np.swapaxes(covs, 1, 2)), probability=probability
            )
            self.rec.log(f"{e}/ellipses", self.rr.LineStrips2D([np.vstack([r, r[:1]]) for r in rings]))

    def grid(
        self,
        topic: str,
        t_s: float,
        occupancy: ArrayLike,
        origin_xy_m: ArrayLike,
        resolution_m: float,
        *,
        frame_id: str = "map",
    ) -> None:
        p = np.asarray(occupancy, dtype=float)
        img = np.where(np.isnan(p), 128, np.round(255 * (1 - np.nan_to_num(p)))).astype(np.uint8)[::-1]
        self.rec.log(f"{frame_id}/{self._at(t_s, topic)}", self.rr.Image(img))

    def image(
        self,
        topic: str,
        t_s: float,
        image: ArrayLike,
        *,
        outlines: Sequence[ArrayLike] = (),
        labels: Sequence[str] = (),
        frame_id: str = "camera",
    ) -> None:
        e = self._at(t_s, topic)
        self.rec.log(e, self.rr.Image(np.asarray(image, dtype=np.uint8)))
        if outlines:
            strips = [
                np.vstack([np.asarray(o, float).reshape(-1, 2), np.asarray(o, float).reshape(-1, 2)[:1]])
                for o in outlines
            ]
            self.rec.log(f"{e}/detections", self.rr.LineStrips2D(strips, labels=list(labels) or None))

    def scan(
        self, topic: str, t_s: float, angles_rad: ArrayLike, ranges_m: ArrayLike, *, frame_id: str = "laser"
    ) -> None:
        a = np.asarray(angles_rad, dtype=float).reshape(-1)
        r = np.asarray(ranges_m, dtype=float).reshape(-1)
        ok = np.isfinite(r)
        pts = np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])])
        self.rec.log(f"{frame_id}/{self._at(t_s, topic)}", self.rr.Points2D(pts, radii=0.02))

    def transform(self, t_s: float, parent: str, child: str, pose: ArrayLike) -> None:
        x, y, th = np.asarray(pose, dtype=float).reshape(3)
        self._at(t_s, f"/tf/{parent}/{child}")
        self.rec.log(
            f"tf/{parent}/{child}",
            self.rr.Transform3D(
                translation=[x, y, 0.0],
                rotation_axis_angle=self.rr.RotationAxisAngle(axis=[0, 0, 1], radians=th),
            ),
        )

    def close(self) -> None:
        if self._open:
            self.rec.flush()
            self.rec.disconnect()
            self._open = False
            self._tmp.replace(self.file)


class MultiLog(RunLog):
    """Several logs at once (``--log`` and ``--rerun``)."""

    def __init__(self, logs: Sequence[RunLog]) -> None:
        self.logs = list(logs)

    def __getattribute__(self, name: str) -> Any:
        if name in ("pose", "path", "landmarks", "grid", "image", "scan", "transform", "close"):
            logs = object.__getattribute__(self, "logs")

            def call(*args: Any, **kwargs: Any) -> None:
                for log in logs:
                    getattr(log, name)(*args, **kwargs)

            return call
        return object.__getattribute__(self, name)


def open_log(
    mcap: str | Path | None = None, rerun: str | Path | None = None, *, origin_ns: int = 0
) -> RunLog:
    """The log of ``--log FILE.mcap`` and/or ``--rerun FILE.rrd``; a :class:`NullLog` when neither."""
    logs: list[RunLog] = []
    if mcap is not None:
        logs.append(McapLog(mcap, origin_ns=origin_ns))
    if rerun is not None:
        logs.append(RerunLog(rerun, origin_ns=origin_ns))
    if not logs:
        return NullLog()
    return logs[0] if len(logs) == 1 else MultiLog(logs)
