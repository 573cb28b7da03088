"""SIFT-based object recognition with centre points (seed 001, Section 2).

Pipeline, per frame (:meth:`ObjectRecognizer.detect`):

1. **SIFT** keypoints and 128-D descriptors (OpenCV). Default *upright* SIFT: the paper skips the
   dominant-orientation step because a robot that only yaws never sees the image rotate (Sec. 2.1).
   OpenCV 4.13 has no upright switch, so :class:`SiftExtractor` detects keypoints, merges the copies
   made for secondary orientations, sets every angle to 0 and computes the descriptors in that fixed
   frame. ``upright=False`` gives full, rotation-invariant SIFT (``detectAndCompute``).
2. **Best-bin-first matching**: all database descriptors (every object, at several scales) sit in one
   FLANN randomised k-d forest (``cv2.FlannBasedMatcher``, ``checks`` leaves visited in best-bin-first
   order); one k-NN query per frame, then Lowe's ratio test against the nearest *different* feature.
3. **Per object, an affine transform** (Eq. 1) ``[u, v]^T = [[m1, m2], [m3, m4]] [x, y]^T + [tx, ty]^T``
   from database keypoints ``(x, y)`` to frame keypoints ``(u, v)``: exact from 3 pairs (Eq. 2) inside a
   vectorised RANSAC, then refitted by least squares with the pseudo-inverse ``p = (A^T A)^-1 A^T b``
   (Eq. 3) on the inliers; at least ``min_inliers``, no mirror, bounded anisotropy.
4. **Centre**: the affine applied to the object's stored centre point (Sec. 2.2), with its standard
   deviation from the fit (:func:`centre_std_px`); **bearing** from the camera intrinsics
   (:meth:`~visnav.vision.camera_model.PinholeCamera.bearing_of_u`).
5. Beyond the paper: an appearance check (normalised cross-correlation of the warped object image
   with the frame) drops the few geometric false positives; the database also holds horizontally
   compressed views of each object (ASIFT's tilts, for posters seen obliquely); with many inliers the
   centre comes from a homography over them (perspective); and SIFT's keypoints are corrected for
   OpenCV's quarter-pixel up-scaling offset (see :class:`SiftExtractor`).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError, check_positive
from visnav.io import atomic_write_bytes
from visnav.vision.camera_model import PinholeCamera

FloatArray = NDArray[np.float64]

__all__ = [
    "Detection",
    "Features",
    "ObjectDatabase",
    "ObjectRecognizer",
    "SiftExtractor",
    "affine_from_pairs",
    "centre_std_px",
    "ransac_affine",
]

_FLANN_INDEX_KDTREE = 1
#: OpenCV SIFT's legacy 2x up-scaling reports keypoints this far right of and below their true
#: position, in pixels, at every octave (see :class:`SiftExtractor`).
_LEGACY_UPSCALE_OFFSET_PX = 0.25


def _check_grey(image: ArrayLike, what: str, shape: tuple[int, int] | None = None) -> NDArray[np.uint8]:
    img = np.asarray(image)
    want = f"({shape[0]}, {shape[1]})" if shape else "(H, W)"
    if img.ndim != 2 or img.dtype != np.uint8 or (shape is not None and img.shape != shape):
        raise ConfigError(f"{what} must be a grey uint8 image of shape {want}, got {img.dtype} {img.shape}")
    if min(img.shape) < 8:
        raise ConfigError(f"{what} is too small for SIFT: {img.shape}")
    return np.ascontiguousarray(img)


@dataclass(frozen=True)
class Features:
    """SIFT features of one image.

    Attributes
    ----------
    xy : ndarray of shape (N, 2), float32 -- keypoint positions ``(u, v)`` [px]
    size : ndarray of shape (N,), float32 -- keypoint diameters [px]
    descriptors : ndarray of shape (N, 128), float32
    """

    xy: NDArray[np.float32]
    size: NDArray[np.float32]
    descriptors: NDArray[np.float32]

    def __len__(self) -> int:
        return int(self.xy.shape[0])


class SiftExtractor:
    """SIFT keypoints and descriptors; upright (orientation fixed to 0) by default.

    Parameters
    ----------
    upright : bool, default=True
        Skip the orientation assignment (the paper's choice); False: full SIFT.
    n_features : int, default=0
        Keep the best ``n_features`` keypoints (0: all).
    contrast_threshold : float, default=0.04
    edge_threshold : float, default=10.0
    sigma : float, default=1.6
        OpenCV's SIFT parameters (Lowe 2004 defaults).
    precise_upscale : bool, default=False
        OpenCV's ``enable_precise_upscale``. SIFT doubles the image for its first octave; the legacy
        up-scaling (the default) reports every keypoint +0.25 px off in u and v (measured here by
        mirroring an image: ``(x + x_mirrored - (W - 1)) / 2`` is 0.25 px at every octave, 0.00 with
        the precise up-scaling). An offset common to the object and the frame does not cancel in the
        affine: the mapped centre moves by ``0.25 (1 - scale)``, so small posters came out ~0.2 px to
        the right. :meth:`extract` subtracts the 0.25 px. The legacy mode is kept as the default
        because it finds more keypoints at fine scales: on a living-room lap (seed 0, 5 Hz) it
        recognised 98/98 posters >= 40 px wide against 92/98 with the precise up-scaling.
    """

    def __init__(
        self,
        *,
        upright: bool = True,
        n_features: int = 0,
        contrast_threshold: float = 0.04,
        edge_threshold: float = 10.0,
        sigma: float = 1.6,
        precise_upscale: bool = False,
    ) -> None:
        self.upright = bool(upright)
        self.precise_upscale = bool(precise_upscale)
        self.n_features = int(n_features)
        self.contrast_threshold = check_positive("contrast_threshold", contrast_threshold)
        self.edge_threshold = check_positive("edge_threshold", edge_threshold)
        self.sigma = check_positive("sigma", sigma)
        if self.n_features < 0:
            raise ConfigError(f"n_features ({n_features!r}) must be >= 0")
        self._sift = cv2.SIFT_create(  # type: ignore[attr-defined]
            nfeatures=self.n_features,
            contrastThreshold=self.contrast_threshold,
            edgeThreshold=self.edge_threshold,
            sigma=self.sigma,
            enable_precise_upscale=self.precise_upscale,
        )

    def params(self) -> dict[str, float | int | bool]:
        return {
            "upright": self.upright,
            "n_features": self.n_features,
            "contrast_threshold": self.contrast_threshold,
            "edge_threshold": self.edge_threshold,
            "sigma": self.sigma,
            "precise_upscale": self.precise_upscale,
        }

    def extract(self, image: ArrayLike) -> Features:
        """Features of a grey uint8 image ``(H, W)``."""
        img = _check_grey(image, "image")
        if self.upright:
            kps = self._sift.detect(img, None)
            kps = _merge_orientations(kps)
            kps, desc = self._sift.compute(img, kps) if kps else ((), None)
        else:
            kps, desc = self._sift.detectAndCompute(img, None)
        if desc is None or len(kps) == 0:
            return Features(
                np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros((0, 128), np.float32)
            )
        xy = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
        if not self.precise_upscale:
            xy -= np.float32(_LEGACY_UPSCALE_OFFSET_PX)
        size = np.array([k.size for k in kps], dtype=np.float32)
        return Features(xy, size, np.ascontiguousarray(desc, dtype=np.float32))


def _template_pyramid(
    db: ObjectDatabase, index: int
) -> list[tuple[NDArray[np.float32], NDArray[np.float32]]]:
    """Pyramid of (object image, mask of its keypoints' convex hull, eroded) as float32, for NCC."""
    img = db.images_[index]
    mask: NDArray[np.uint8] = np.zeros(img.shape, np.uint8)
    hull = cv2.convexHull(db.keypoints_xy_[db.owner_ == index].astype(np.float32)).astype(np.int32)
    cv2.fillConvexPoly(mask, hull, 1)
    mask = np.asarray(cv2.erode(mask, np.ones((5, 5), np.uint8)), dtype=np.uint8)
    levels: list[tuple[NDArray[np.float32], NDArray[np.float32]]] = [
        (img.astype(np.float32), mask.astype(np.float32))
    ]
    while min(levels[-1][0].shape) >= 16:
        levels.append(
            (
                np.asarray(cv2.pyrDown(levels[-1][0]), dtype=np.float32),
                np.asarray(cv2.pyrDown(levels[-1][1]), dtype=np.float32),
            )
        )
    return levels


def _merge_orientations(kps: tuple[cv2.KeyPoint, ...]) -> list[cv2.KeyPoint]:
    """One keypoint per (position, scale), angle 0: SIFT repeats a keypoint for each orientation peak."""
    if not kps:
        return []
    key = np.array([(k.pt[0], k.pt[1], k.size) for k in kps], dtype=np.float32)
    _, first = np.unique(key, axis=0, return_index=True)
    first.sort()
    out = []
    for i in first:
        k = kps[i]
        out.append(cv2.KeyPoint(k.pt[0], k.pt[1], k.size, 0.0, k.response, k.octave, k.class_id))
    return out


class ObjectDatabase:
    """Objects to recognise: SIFT features of an image of each, and each one's centre point.

    Parameters
    ----------
    upright : bool, default=True
        Upright SIFT (see :class:`SiftExtractor`); frames must be described the same way, so the
        recogniser uses this database's extractor.
    scales : tuple of float, default=(1.0, 0.5, 0.25)
        Each object image is also described at these scales (resized with area averaging) and the
        keypoints mapped back to the full-size image, so that objects seen much smaller than
        photographed still find descriptors of their size (SIFT's scale invariance degrades when an
        object spans only tens of pixels).
    tilts : tuple of float, default=(1.0, 0.55)
        Simulated views (the tilt step of ASIFT, Morel & Yu 2009, restricted to the one axis a yawing
        robot sees): the image is also described compressed horizontally by each factor ``t``, as a
        poster on a wall looks from ``arccos(t)`` off its normal (0.55: 57 degrees). Upright SIFT
        descriptors are not affine invariant, so without this, posters seen 55-65 degrees off their
        normal were never recognised in the living room. Measured on a 1-lap living-room run (seed 0,
        5 Hz, precise up-scaling, recogniser ``neighbours`` 3 -> 6 so that the copies do not fill the
        k-NN list): recall over posters >= 20 px wide 0.607 -> 0.675, false detections 0/332 -> 0/369;
        with the current defaults 0.693 and 0/379 (0.585 and 2/320 before tilts, the keypoint offset
        correction and the homography centre). Keypoints are mapped back to the full-size, untilted
        image; ``view_`` records which tilt each came from (copies are not rivals in the ratio test).
    **sift_params
        ``n_features``, ``contrast_threshold`` (default here 0.012, a third of OpenCV's 0.04, so that
        posters a few tens of pixels wide still give keypoints), ``edge_threshold``, ``sigma``,
        ``precise_upscale`` of :class:`SiftExtractor`.

    Attributes
    ----------
    object_ids_ : ndarray of shape (L,), int64 -- one per photo (an id repeats for several photos)
    centres_px_ : ndarray of shape (L, 2) -- centre ``(x, y)`` of each object in its image [px]
    keypoints_xy_ : ndarray of shape (N, 2), float32 -- all keypoints, in their object's image [px]
    descriptors_ : ndarray of shape (N, 128), float32
    owner_ : ndarray of shape (N,), int64 -- index into ``object_ids_`` of each keypoint
    view_ : ndarray of shape (N,), int64 -- index into ``tilts`` of the simulated view each keypoint
        was found in
    image_areas_px_ : ndarray of shape (L,) -- area of each object's image [px^2]
    images_ : list of L uint8 images -- the object images (for the appearance check of the recogniser)
    """

    def __init__(
        self,
        *,
        upright: bool = True,
        scales: tuple[float, ...] = (1.0, 0.5, 0.25),
        tilts: tuple[float, ...] = (1.0, 0.55),
        **sift_params: float,
    ) -> None:
        sift_params.setdefault("contrast_threshold", 0.012)
        self.extractor = SiftExtractor(upright=upright, **sift_params)  # type: ignore[arg-type]
        self.scales = tuple(float(check_positive("scales", s)) for s in scales)
        if not self.scales or max(self.scales) > 1.0:
            raise ConfigError(f"scales ({scales!r}) must be a non-empty tuple of numbers in (0, 1]")
        self.tilts = tuple(float(check_positive("tilts", t)) for t in tilts)
        if not self.tilts or max(self.tilts) > 1.0:
            raise ConfigError(f"tilts ({tilts!r}) must be a non-empty tuple of numbers in (0, 1]")
        self.object_ids_ = np.zeros(0, np.int64)
        self.centres_px_ = np.zeros((0, 2))
        self.keypoints_xy_ = np.zeros((0, 2), np.float32)
        self.descriptors_ = np.zeros((0, 128), np.float32)
        self.owner_ = np.zeros(0, np.int64)
        self.view_ = np.zeros(0, np.int64)
        self.image_areas_px_ = np.zeros(0)
        self.images_: list[NDArray[np.uint8]] = []

    def __len__(self) -> int:
        return int(self.object_ids_.shape[0])

    @property
    def upright(self) -> bool:
        return self.extractor.upright

    def add(
        self, object_id: int, image: ArrayLike, centre_px: ArrayLike, *, another_photo: bool = False
    ) -> ObjectDatabase:
        """Add an object from a grey uint8 image of it and its centre ``(x, y)`` in that image [px].

        ``another_photo``: the id may already be in the database; this image is one more photo of that
        object (another entry: its features do not compete with the other photos' in the ratio test, and
        the recogniser reports the object once, from the photo that matches best).

        Raises ConfigError for a duplicate id (without ``another_photo``), a bad image, a centre that is
        not finite, or an image without SIFT keypoints (too plain to be recognised).
        """
        oid = int(object_id)
        if not another_photo and oid in set(self.object_ids_.tolist()):
            raise ConfigError(f"object_id {oid} is already in the database")
        c = np.asarray(centre_px, dtype=float).reshape(-1)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ConfigError(f"centre_px ({centre_px!r}) of object {oid} must be 2 finite numbers (x, y)")
        img = _check_grey(image, f"image of object {oid}")
        xy, desc, view = [], [], []
        for k, (t, s) in enumerate((t, s) for t in self.tilts for s in self.scales):
            small = (
                img
                if s == 1.0 and t == 1.0
                else cv2.resize(img, None, fx=s * t, fy=s, interpolation=cv2.INTER_AREA)
            )
            if min(small.shape) < 16:
                continue
            feats = self.extractor.extract(small)
            # pixel centres: x_full = (x_small + 0.5) * (W_full / W_small) - 0.5
            ratio = np.array([img.shape[1] / small.shape[1], img.shape[0] / small.shape[0]], np.float32)
            xy.append((feats.xy + 0.5) * ratio - 0.5)
            desc.append(feats.descriptors)
            view.append(np.full(len(feats), k // len(self.scales), np.int64))
        n = sum(len(d) for d in desc)
        if n < 3:
            raise ConfigError(f"image of object {oid} has {n} SIFT keypoints; at least 3 are needed")
        self._append(oid, c, np.vstack(xy), np.vstack(desc), img, np.concatenate(view))
        return self

    def _append(
        self,
        oid: int,
        centre: FloatArray,
        xy: NDArray,
        desc: NDArray,
        img: NDArray[np.uint8],
        view: NDArray[np.int64] | None = None,
    ) -> None:
        index = len(self)
        self.images_.append(img.copy())
        self.image_areas_px_ = np.append(self.image_areas_px_, float(img.shape[0] * img.shape[1]))
        self.object_ids_ = np.append(self.object_ids_, np.int64(oid))
        self.centres_px_ = np.vstack([self.centres_px_, centre[None, :]])
        self.keypoints_xy_ = np.vstack([self.keypoints_xy_, xy.astype(np.float32)])
        self.descriptors_ = np.vstack([self.descriptors_, desc.astype(np.float32)])
        self.owner_ = np.append(self.owner_, np.full(xy.shape[0], index, np.int64))
        view = np.zeros(xy.shape[0], np.int64) if view is None else view
        self.view_ = np.append(self.view_, view.astype(np.int64))

    def save(self, path: str | Path) -> Path:
        """Write the database to an ``.npz`` file (atomically)."""
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            object_ids=self.object_ids_,
            centres_px=self.centres_px_,
            keypoints_xy=self.keypoints_xy_,
            descriptors=self.descriptors_,
            owner=self.owner_,
            view=self.view_,
            image_areas_px=self.image_areas_px_,
            **cast("dict[str, Any]", {f"image_{i}": im for i, im in enumerate(self.images_)}),
            sift_params=np.array(
                repr({**self.extractor.params(), "scales": self.scales, "tilts": self.tilts})
            ),
        )
        return atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> ObjectDatabase:
        """Read a database written by :meth:`save`; DataFormatError if the file is not one."""
        p = Path(path)
        if not p.is_file():
            raise DataNotFoundError(f"object database {p} not found")
        try:
            with np.load(p, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable file is a format error
            raise DataFormatError(p, f"not an object database (.npz): {exc}") from exc
        need = {
            "object_ids",
            "centres_px",
            "keypoints_xy",
            "descriptors",
            "owner",
            "image_areas_px",
            "sift_params",
        }
        if missing := need - set(arrays):
            raise DataFormatError(p, f"missing arrays {sorted(missing)}")
        import ast

        params = ast.literal_eval(str(arrays["sift_params"]))
        params.setdefault("tilts", (1.0,))  # files written before tilts existed hold frontal views only
        db = cls(**params)
        n = arrays["descriptors"].shape[0]
        if arrays["descriptors"].shape != (n, 128) or arrays["keypoints_xy"].shape != (n, 2):
            raise DataFormatError(p, "descriptors must be (N, 128) and keypoints_xy (N, 2)")
        db.object_ids_ = arrays["object_ids"].astype(np.int64)
        db.centres_px_ = arrays["centres_px"].astype(float).reshape(-1, 2)
        db.keypoints_xy_ = arrays["keypoints_xy"].astype(np.float32)
        db.descriptors_ = arrays["descriptors"].astype(np.float32)
        db.owner_ = arrays["owner"].astype(np.int64)
        db.view_ = arrays["view"].astype(np.int64) if "view" in arrays else np.zeros(n, np.int64)
        db.image_areas_px_ = arrays["image_areas_px"].astype(float).reshape(-1)
        if db.image_areas_px_.shape != db.object_ids_.shape or db.centres_px_.shape[0] != len(db):
            raise DataFormatError(p, "object_ids, centres_px and image_areas_px must have one row per object")
        db.images_ = cast("list[NDArray[np.uint8]]", [arrays.get(f"image_{i}") for i in range(len(db))])
        if any(im is None or im.dtype != np.uint8 or im.ndim != 2 for im in db.images_):
            raise DataFormatError(p, f"need a grey uint8 image_<k> for each of the {len(db)} objects")
        if db.owner_.shape != (n,) or (n and (db.owner_.min() < 0 or db.owner_.max() >= len(db))):
            raise DataFormatError(p, "owner must index object_ids for every keypoint")
        return db


@dataclass(frozen=True)
class Detection:
    """One recognised object in a frame.

    Attributes
    ----------
    object_id : int
    centre_px : ndarray of shape (2,) -- the stored centre mapped by ``affine`` (or, with at least
        ``homography_min_inliers`` inliers, by the homography over them): ``(u, v)`` [px]
    bearing_rad : float -- bearing of ``centre_px`` in the camera frame, counter-clockwise (left)
        positive; equal to the robot-frame bearing for a camera on the axle looking forward
    n_inliers : int -- matches consistent with the affine within ``inlier_px``
    n_matches : int -- ratio-test matches that voted for this object
    confidence : float -- ``(n_inliers / n_matches) * (1 - exp(-n_inliers / min_inliers))``, in [0, 1)
    affine : ndarray of shape (2, 3) -- ``[[m1, m2, tx], [m3, m4, ty]]`` (Eq. 1), database px -> frame px
    centre_std_px : float -- standard deviation of ``centre_px`` (per axis) from the least-squares fit,
        see :func:`centre_std_px`; ``centre_std_px / camera.fx`` approximates the bearing's [rad]
    """

    object_id: int
    centre_px: FloatArray
    bearing_rad: float
    n_inliers: int
    n_matches: int
    confidence: float
    affine: FloatArray
    centre_std_px: float


def affine_from_pairs(xy: ArrayLike, uv: ArrayLike) -> FloatArray:
    """Least-squares affine (Eq. 1) from ``n >= 3`` pairs ``xy -> uv`` (each (n, 2)), shape (2, 3).

    Builds Eq. 2's system ``A p = b`` with rows ``[x, y, 0, 0, 1, 0]`` and ``[0, 0, x, y, 0, 1]`` and
    ``p = [m1, m2, m3, m4, tx, ty]``, and solves it with the pseudo-inverse, ``p = A^+ b`` (Eq. 3,
    ``(A^T A)^-1 A^T b`` when A has full column rank; exact for 3 non-collinear pairs).
    """
    src = np.asarray(xy, dtype=float).reshape(-1, 2)
    dst = np.asarray(uv, dtype=float).reshape(-1, 2)
    n = src.shape[0]
    if n < 3 or dst.shape[0] != n:
        raise ConfigError(f"affine_from_pairs needs >= 3 pairs of equal count, got {n} and {dst.shape[0]}")
    A = np.zeros((2 * n, 6))
    A[0::2, 0:2] = src
    A[0::2, 4] = 1.0
    A[1::2, 2:4] = src
    A[1::2, 5] = 1.0
    b = dst.reshape(-1)
    m1, m2, m3, m4, tx, ty = np.linalg.pinv(A) @ b
    return np.array([[m1, m2, tx], [m3, m4, ty]])


def centre_std_px(
    xy: ArrayLike, uv: ArrayLike, affine: FloatArray, centre_xy: ArrayLike, floor_px: float = 0.5
) -> float:
    """Standard deviation [px] of the centre mapped by an affine fitted by least squares to ``n`` pairs.

    With rows ``X = [x, y, 1]`` of the inliers, the centre ``c = [xc, yc, 1]`` is predicted with variance
    ``sigma^2 c^T (X^T X)^-1 c`` per image axis (the Eq. 3 estimator is linear in ``b``); ``sigma^2`` is
    the residual variance ``sum |r|^2 / (2n - 6)``, floored at ``floor_px^2`` (keypoint localisation),
    and for ``n = 3`` (no residual degrees of freedom) the floor alone.
    """
    src = np.asarray(xy, dtype=float).reshape(-1, 2)
    dst = np.asarray(uv, dtype=float).reshape(-1, 2)
    n = src.shape[0]
    X = np.column_stack([src, np.ones(n)])
    r2 = float((((X @ affine.T) - dst) ** 2).sum())
    sigma2 = max(r2 / (2 * n - 6), floor_px**2) if n > 3 else floor_px**2
    c = np.array([*np.asarray(centre_xy, dtype=float).reshape(2), 1.0])
    try:
        lev = float(c @ np.linalg.solve(X.T @ X, c))
    except np.linalg.LinAlgError:
        return float("inf")
    return float(np.sqrt(sigma2 * max(lev, 0.0)))


def ransac_affine(
    xy: ArrayLike,
    uv: ArrayLike,
    rng: np.random.Generator,
    *,
    n_hypotheses: int = 128,
    inlier_px: float = 3.0,
    refine_steps: int = 2,
) -> tuple[FloatArray, NDArray[np.bool_]] | None:
    """Robust affine ``xy -> uv`` (each (n, 2), n >= 3): RANSAC over minimal 3-pair samples, vectorised.

    ``n_hypotheses`` samples are drawn from ``rng``; each gives the exact affine of Eq. 2 (batched 3x3
    solves for the u and v rows), all residuals are evaluated at once, and the hypothesis with most
    inliers (``|residual| <= inlier_px``) is refitted with Eq. 3 on its inliers ``refine_steps`` times.
    Returns ``(affine (2, 3), inlier mask (n,))`` or None when no sample is non-degenerate.
    """
    src = np.asarray(xy, dtype=float).reshape(-1, 2)
    dst = np.asarray(uv, dtype=float).reshape(-1, 2)
    n = src.shape[0]
    if n < 3:
        return None
    thr2 = float(inlier_px) ** 2
    if n == 3:
        samples = np.arange(3)[None, :]
    else:
        samples = np.argpartition(rng.random((n_hypotheses, n)), 3, axis=1)[:, :3]
    X = np.concatenate([src[samples], np.ones((*samples.shape, 1))], axis=2)  # (S, 3, 3)
    det = np.linalg.det(X)
    spread = np.ptp(src, axis=0).prod() + 1e-12
    ok = np.abs(det) > 1e-4 * spread  # triangle area not negligible: not collinear
    if not ok.any():
        return None
    P = np.linalg.solve(X[ok], dst[samples[ok]])  # (S', 3, 2): [x y 1] @ P = [u v]
    Xall = np.column_stack([src, np.ones(n)])
    err2 = ((np.einsum("nk,skd->snd", Xall, P) - dst[None]) ** 2).sum(axis=2)  # (S', n)
    inliers = err2 <= thr2
    best = int(np.argmax(inliers.sum(axis=1)))
    mask = inliers[best]
    affine = P[best].T
    for _ in range(refine_steps):
        if mask.sum() < 3:
            break
        affine = affine_from_pairs(src[mask], dst[mask])
        new_mask = ((Xall @ affine.T - dst) ** 2).sum(axis=1) <= thr2
        if np.array_equal(new_mask, mask):
            break
        mask = new_mask
    return affine, mask


class ObjectRecognizer:
    """Recognises the database's objects in camera frames and measures their bearings.

    Parameters
    ----------
    database : ObjectDatabase
        Must hold at least one object (else ConfigError).
    camera : PinholeCamera, default=PinholeCamera.from_hfov()
        Frames must have its shape; bearings use its intrinsics.
    ratio : float, default=0.85
        Lowe's ratio test threshold (Lowe 2004: 0.8 rejects ~90 % of false matches); a little looser
        here because RANSAC and the appearance check follow and small objects give few matches.
    min_inliers : int, default=5
        Fewest RANSAC inliers for a detection.
    inlier_px : float, default=3.0
        RANSAC inlier tolerance [px] (the affine is a local model of a perspective view).
    n_hypotheses : int, default=128
        RANSAC samples per object.
    max_anisotropy : float, default=8.0
        Reject affines whose singular values differ more than this (or that mirror the image).
    trees : int, default=4
        Randomised k-d trees in the FLANN forest.
    checks : int, default=32
        Leaves visited per query in best-bin-first order (more: exacter and slower).
    neighbours : int, default=6
        Extra nearest neighbours searched to find the nearest one of *another* object for the ratio
        test (see :meth:`match`).
    same_feature_px : float, default=6.0
        Database keypoints of one object closer than this [px, in its image] count as the same feature
        in the ratio test.
    max_centre_std_px : float, default=1.5
        Reject a detection whose centre is this uncertain: ``centre_std_px`` of :class:`Detection`, the
        standard deviation of the centre predicted by the least-squares affine (Eq. 3). A few inliers
        bunched far from the centre extrapolate it badly -- the typical false detection.
    min_ncc : float or None, default=0.1
        Appearance check (beyond the paper): the object image, warped into the frame by the detection's
        affine (from the pyramid level of its scale), must correlate with the frame (normalised
        cross-correlation over the object's keypoint hull) at least this much. It rejects the false
        detections that survive the geometric test (a handful of consistent wrong matches). None: off;
        :meth:`detect_features` without an image skips it.
    homography_min_inliers : int or None, default=16
        Beyond the paper: with at least this many RANSAC inliers, the centre is mapped by a
        least-squares homography over the affine's inliers instead (a flat poster seen in perspective
        is a homography; the affine's centre is biased when the poster is seen obliquely), unless the
        two differ by more than ``inlier_px``. 16 = twice the homography's 8 parameters. Measured on a
        living-room lap (seed 0, 5 Hz, 379 detections): mean / rms error of the centre's u
        0.083 / 0.359 px with the affine alone, 0.060 / 0.333 px with this; on the astronaut and coins
        posters (seen 40-65 degrees off their normal) the mean bias fell from 0.27 and 0.30 px to 0.27
        and 0.23 px (0.14 and 0.16 px with 8). None: the affine's centre (the paper's).
    random_state : int or numpy.random.Generator, default=0
        RANSAC randomness: an int seeds a fresh generator for every frame (the same frame always gives
        the same detections); a Generator is drawn from in turn. The FLANN forest is built after
        ``cv2.setRNGSeed`` with the int (0 for a Generator), so it is reproducible too.
    """

    def __init__(
        self,
        database: ObjectDatabase,
        camera: PinholeCamera | None = None,
        *,
        ratio: float = 0.85,
        min_inliers: int = 5,
        inlier_px: float = 3.0,
        n_hypotheses: int = 128,
        max_anisotropy: float = 8.0,
        trees: int = 4,
        checks: int = 32,
        neighbours: int = 6,
        same_feature_px: float = 6.0,
        max_centre_std_px: float = 1.5,
        min_ncc: float | None = 0.1,
        random_state: int | np.random.Generator = 0,
        homography_min_inliers: int | None = 16,
    ) -> None:
        if not isinstance(database, ObjectDatabase):
            raise ConfigError(f"database must be an ObjectDatabase, got {type(database).__name__}")
        if len(database) == 0:
            raise ConfigError("the object database is empty: add at least one object before recognising")
        if not (0.0 < ratio <= 1.0):
            raise ConfigError(f"ratio ({ratio!r}) must be in (0, 1]")
        if int(min_inliers) < 3:
            raise ConfigError(f"min_inliers ({min_inliers!r}) must be >= 3 (an affine needs 3 pairs)")
        self.database = database
        self.camera = PinholeCamera.from_hfov() if camera is None else camera
        self.ratio = float(ratio)
        self.min_inliers = int(min_inliers)
        self.inlier_px = check_positive("inlier_px", inlier_px)
        self.n_hypotheses = int(check_positive("n_hypotheses", n_hypotheses))
        self.max_anisotropy = check_positive("max_anisotropy", max_anisotropy)
        self.trees = int(check_positive("trees", trees))
        self.checks = int(check_positive("checks", checks))
        self.neighbours = int(check_positive("neighbours", neighbours))
        self.same_feature_px = check_positive("same_feature_px", same_feature_px)
        self.max_centre_std_px = check_positive("max_centre_std_px", max_centre_std_px)
        if homography_min_inliers is not None and int(homography_min_inliers) < 4:
            raise ConfigError(f"homography_min_inliers ({homography_min_inliers!r}) must be >= 4 or None")
        self.homography_min_inliers = homography_min_inliers
        if min_ncc is not None and not (-1.0 <= min_ncc <= 1.0):
            raise ConfigError(f"min_ncc ({min_ncc!r}) must be in [-1, 1] or None")
        self.min_ncc = min_ncc
        self._templates = [_template_pyramid(database, i) for i in range(len(database))]
        self.random_state = random_state
        self._matcher = cv2.FlannBasedMatcher(
            {"algorithm": _FLANN_INDEX_KDTREE, "trees": self.trees}, {"checks": self.checks}
        )
        self._matcher.add([database.descriptors_])
        # FLANN draws its randomised k-d trees from OpenCV's global RNG: seed it so that the same
        # database always gives the same forest (and the same detections).
        cv2.setRNGSeed(random_state if isinstance(random_state, int) else 0)
        self._matcher.train()

    def _rng(self) -> np.random.Generator:
        rs = self.random_state
        return rs if isinstance(rs, np.random.Generator) else np.random.default_rng(rs)

    def match(self, features: Features) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Ratio-test matches of frame features to the database: ``(frame index (M,), database index (M,))``.

        One ``k``-NN query per frame (``k = 1 + neighbours``). The ratio test compares the nearest
        distance with the nearest distance to a *different feature* (Lowe 2004, Sec. 7.1): another
        object's, or the same object's more than ``same_feature_px`` away in its image. So the copies of
        one feature at the database's several scales are not rivals, while repeated texture (a sheet of
        coins) still fails the test. When no rival is among the ``k``, the ``k``-th distance stands in.
        """
        n_db = self.database.descriptors_.shape[0]
        if len(features) < 1 or n_db < 2:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        k = min(self.neighbours + 1, n_db)
        knn = self._matcher.knnMatch(features.descriptors, k=k)
        rows = [m for m in knn if len(m) == k]
        if not rows:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        q = np.array([m[0].queryIdx for m in rows], np.int64)
        train = np.array([[x.trainIdx for x in m] for m in rows], np.int64)  # (M, k)
        dist = np.array([[x.distance for x in m] for m in rows], np.float64)
        owner = self.database.owner_[train]
        view = self.database.view_[train]
        xy = self.database.keypoints_xy_[train]  # (M, k, 2)
        far = ((xy - xy[:, :1]) ** 2).sum(axis=2) > self.same_feature_px**2
        # one object's features in another simulated tilt are copies, not rivals (their positions,
        # mapped back from a compressed image, scatter by more than same_feature_px)
        # photos of one object (several database entries with its id) are not rivals either
        oid = self.database.object_ids_[owner]
        rival = (oid != oid[:, :1]) | (far & (view == view[:, :1]) & (owner == owner[:, :1]))
        rival[:, -1] = True  # fallback: the k-th distance
        second = dist[np.arange(len(rows)), np.argmax(rival, axis=1)]
        keep = dist[:, 0] < self.ratio * second
        return q[keep], train[keep, 0]

    def detect(self, image: ArrayLike) -> list[Detection]:
        """Objects recognised in a grey uint8 frame of the camera's shape, most confident first."""
        img = _check_grey(image, "frame", self.camera.shape)
        return self.detect_features(self.database.extractor.extract(img), img)

    def detect_features(self, features: Features, image: NDArray[np.uint8] | None = None) -> list[Detection]:
        """:meth:`detect` on already extracted frame features (``image``: for the appearance check)."""
        q_idx, db_idx = self.match(features)
        if q_idx.size == 0:
            return []
        db = self.database
        owner = db.owner_[db_idx]
        rng = self._rng()
        counts = np.bincount(owner, minlength=len(db))
        out = []
        for obj in np.flatnonzero(counts >= self.min_inliers):
            sel = owner == obj
            det = self._verify(int(obj), db.keypoints_xy_[db_idx[sel]], features.xy[q_idx[sel]], rng)
            if det is not None and image is not None and self.min_ncc is not None:
                if self.appearance_score(int(obj), det.affine, image) < self.min_ncc:
                    det = None
            if det is not None:
                out.append(det)
        out.sort(key=lambda d: -d.confidence)
        if len(db.object_ids_) != len(set(db.object_ids_.tolist())):  # several photos of an object: the best
            seen: set[int] = set()
            out = [d for d in out if not (d.object_id in seen or seen.add(d.object_id))]
        return out

    def _verify(self, obj: int, xy: NDArray, uv: NDArray, rng: np.random.Generator) -> Detection | None:
        fit = ransac_affine(xy, uv, rng, n_hypotheses=self.n_hypotheses, inlier_px=self.inlier_px)
        if fit is None:
            return None
        affine, mask = fit
        n_in = int(mask.sum())
        if n_in < self.min_inliers or not self._plausible(affine):
            return None
        c = self.database.centres_px_[obj]
        centre = affine[:, :2] @ c + affine[:, 2]
        std = centre_std_px(xy[mask], uv[mask], affine, c)
        if self.homography_min_inliers is not None and n_in >= self.homography_min_inliers:
            centre = self._homography_centre(xy[mask], uv[mask], c, centre)
        if not (np.all(np.isfinite(centre)) and std <= self.max_centre_std_px):
            return None
        n_match = int(mask.size)
        conf = (n_in / n_match) * (1.0 - np.exp(-n_in / self.min_inliers))
        return Detection(
            object_id=int(self.database.object_ids_[obj]),
            centre_px=centre,
            bearing_rad=float(self.camera.bearing_of_u(centre[0])),
            n_inliers=n_in,
            n_matches=n_match,
            confidence=float(conf),
            affine=affine,
            centre_std_px=std,
        )

    def _homography_centre(self, xy: NDArray, uv: NDArray, c: FloatArray, centre: FloatArray) -> FloatArray:
        """The centre mapped by a least-squares homography over the affine's inliers (a flat object in
        perspective), if it stays within ``inlier_px`` of the affine's; else the affine's."""
        H, _ = cv2.findHomography(xy.astype(np.float64), uv.astype(np.float64), 0)
        if H is None or not np.all(np.isfinite(H)):
            return centre
        p = H @ np.array([c[0], c[1], 1.0])
        if abs(p[2]) < 1e-12:
            return centre
        refined = p[:2] / p[2]
        return refined if np.linalg.norm(refined - centre) <= self.inlier_px else centre

    def appearance_score(self, obj: int, affine: FloatArray, image: NDArray[np.uint8]) -> float:
        """Normalised cross-correlation of object ``obj`` (database index) warped by ``affine`` with
        ``image``, over the part of its keypoint hull inside the image; -1 when under 16 pixels overlap."""
        levels = self._templates[obj]
        scale = np.sqrt(abs(np.linalg.det(affine[:, :2])))
        level = int(np.clip(np.floor(np.log2(max(1.0 / max(scale, 1e-9), 1.0))), 0, len(levels) - 1))
        tmpl, mask = levels[level]
        A = affine.copy()
        A[:, :2] *= 2.0**level
        # warp only into the bounding box of the object's projection, clipped to the image
        h, w = mask.shape
        corners = (
            np.array([[0, 0], [w, 0], [w, h], [0, h]], float) * 2.0**level @ affine[:, :2].T + affine[:, 2]
        )
        u0, v0 = np.maximum(np.floor(corners.min(axis=0)).astype(int), 0)
        u1 = min(int(np.ceil(corners[:, 0].max())) + 1, image.shape[1])
        v1 = min(int(np.ceil(corners[:, 1].max())) + 1, image.shape[0])
        if u1 - u0 < 4 or v1 - v0 < 4:
            return -1.0
        A[:, 2] -= (u0, v0)
        size = (u1 - u0, v1 - v0)
        warped = cv2.warpAffine(tmpl, A, size, flags=cv2.INTER_LINEAR)
        inside = cv2.warpAffine(mask, A, size, flags=cv2.INTER_LINEAR) > 0.8
        if inside.sum() < 16:
            return -1.0
        a = warped[inside]
        b = image[v0:v1, u0:u1][inside].astype(np.float32)
        a = a - a.mean()
        b = b - b.mean()
        den = float(np.sqrt((a * a).sum() * (b * b).sum()))
        return float((a * b).sum() / den) if den > 0 else -1.0

    def _plausible(self, affine: FloatArray) -> bool:
        M = affine[:, :2]
        if np.linalg.det(M) <= 0:  # a mirror image is not a view of a flat object
            return False
        s = np.linalg.svd(M, compute_uv=False)
        return bool(s[1] > 1e-3 and s[0] / s[1] <= self.max_anisotropy)
