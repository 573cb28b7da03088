"""SIFT object recognition (seed 001, Sec. 2): affine from pairs (Eq. 1-3), RANSAC, database, recogniser."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from visnav.errors import ConfigError, DataFormatError
from visnav.sim.camera import CameraRenderer, object_images
from visnav.sim.living_room import living_room_world, run_living_room
from visnav.vision.camera_model import PinholeCamera
from visnav.vision.recognition import (
    ObjectDatabase,
    ObjectRecognizer,
    SiftExtractor,
    affine_from_pairs,
    centre_std_px,
    ransac_affine,
)


def test_affine_from_three_pairs_is_exact_and_pinv_matches_lstsq(rng):
    A = np.array([[0.7, -0.2, 12.0], [0.1, 1.3, -4.0]])
    xy = rng.uniform(0, 100, (3, 2))
    uv = xy @ A[:, :2].T + A[:, 2]
    np.testing.assert_allclose(affine_from_pairs(xy, uv), A, atol=1e-9)
    # over-determined, noisy: Eq. 3 is the least-squares solution of the stacked system
    xy = rng.uniform(0, 100, (30, 2))
    uv = xy @ A[:, :2].T + A[:, 2] + rng.normal(0, 0.5, (30, 2))
    X = np.column_stack([xy, np.ones(30)])
    ref = np.linalg.lstsq(X, uv, rcond=None)[0].T
    np.testing.assert_allclose(affine_from_pairs(xy, uv), ref, atol=1e-9)
    with pytest.raises(ConfigError, match="3 pairs"):
        affine_from_pairs(xy[:2], uv[:2])


def test_ransac_affine_rejects_outliers_and_is_reproducible(rng):
    A = np.array([[0.5, 0.1, 40.0], [-0.05, 0.55, 10.0]])
    xy = rng.uniform(0, 200, (60, 2))
    uv = xy @ A[:, :2].T + A[:, 2] + rng.normal(0, 0.3, (60, 2))
    bad = rng.choice(60, 25, replace=False)
    uv[bad] = rng.uniform(0, 200, (25, 2))
    fit, mask = ransac_affine(xy, uv, np.random.default_rng(1))
    np.testing.assert_allclose(fit, A, atol=0.05 * np.abs(A).max())
    truth = np.ones(60, bool)
    truth[bad] = False
    assert (mask == truth).mean() > 0.95
    fit2, mask2 = ransac_affine(xy, uv, np.random.default_rng(1))
    np.testing.assert_array_equal(fit, fit2)
    assert ransac_affine(np.zeros((5, 2)), np.zeros((5, 2)), rng) is None  # all collinear: degenerate


# Hand-checked correspondences box.png (x, y) -> box_in_scene.png (u, v), on distinct structures:
# the box's top-left corner, the B of BASTONCINI, letters of "Almond"/"Cookies", the photo's top-left
# and bottom-left corners and top edge, the label's left edge. The scene positions were proposed by a
# SIFT homography and each pair was then inspected by eye in zoomed crops of both images, side by side,
# keeping only pairs whose structure coincides to about a pixel (occluded corners were dropped).
BOX_PAIRS = np.array(
    [
        [5, 3, 120.8, 162.5],  # box top-left corner
        [73, 46, 148.7, 186.0],  # serif of the B
        [54, 102, 132.6, 212.7],
        [141, 56, 181.9, 194.3],  # photo left edge meets the label
        [141, 20, 185.7, 176.5],  # photo top-left corner
        [139, 202, 164.6, 271.4],  # photo bottom-left corner
        [53, 143, 127.0, 233.7],
        [132, 81, 174.6, 206.4],  # left edge of the PAN DUCALE label
        [239, 23, 236.5, 182.6],  # photo top edge
    ]
)


@pytest.mark.parametrize("upright", [True, False])
def test_box_found_in_box_in_scene(require_dataset, upright):
    folder = require_dataset("opencv_samples")
    box = cv2.imread(str(folder / "box.png"), cv2.IMREAD_GRAYSCALE)
    scene = cv2.imread(str(folder / "box_in_scene.png"), cv2.IMREAD_GRAYSCALE)
    assert box.shape == (223, 324) and scene.shape == (384, 512)
    H, _ = cv2.findHomography(BOX_PAIRS[:, :2], BOX_PAIRS[:, 2:], 0)
    centre_box = np.array([(324 - 1) / 2, (223 - 1) / 2])
    want = cv2.perspectiveTransform(centre_box.reshape(1, 1, 2), H).reshape(2)

    db = ObjectDatabase(upright=upright).add(3, box, centre_box)
    rec = ObjectRecognizer(db, PinholeCamera.from_hfov(512, 384, 60.0))
    dets = rec.detect(scene)
    assert [d.object_id for d in dets] == [3]
    d = dets[0]
    assert np.linalg.norm(d.centre_px - want) < 3.0
    assert d.n_inliers >= 30 and 0 < d.confidence < 1
    assert d.bearing_rad == pytest.approx(float(rec.camera.bearing_of_u(d.centre_px[0])))
    # with many inliers the centre is the homography's over them, within inlier_px of the affine's
    affine_centre = d.affine[:, :2] @ centre_box + d.affine[:, 2]
    assert d.n_inliers >= rec.homography_min_inliers
    assert np.linalg.norm(affine_centre - d.centre_px) <= rec.inlier_px
    # measured: 0.19 / 0.18 px (upright / full SIFT) against 0.53 / 0.61 px for the affine's centre
    assert np.linalg.norm(d.centre_px - want) < np.linalg.norm(affine_centre - want)


def _textured(rng, shape=(160, 200)) -> np.ndarray:
    img = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 2.0)
    img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)
    return img.astype(np.uint8)


def test_upright_sift_is_not_rotation_invariant_full_sift_is(rng):
    """The orientation step is really skipped by default: a 90-degree-rotated view defeats upright SIFT."""
    obj = _textured(rng)
    scene = np.full((240, 320), 128, np.uint8)
    rotated = cv2.rotate(obj, cv2.ROTATE_90_CLOCKWISE)  # (200, 160)
    scene[20:220, 80:240] = rotated
    # object centre (x=99.5, y=79.5) -> after clockwise rotation (u = H-1-y, v = x) + offset
    centre_scene = np.array([80 + (160 - 1 - 79.5), 20 + 99.5])
    cam = PinholeCamera.from_hfov()
    for upright, expect in ((False, True), (True, False)):
        db = ObjectDatabase(upright=upright, scales=(1.0,)).add(1, obj, [99.5, 79.5])
        dets = ObjectRecognizer(db, cam).detect(scene)
        assert bool(dets) is expect
        if dets:
            assert np.linalg.norm(dets[0].centre_px - centre_scene) < 1.0
    # unrotated, upright works
    scene[20:180, 60:260] = obj
    db = ObjectDatabase(scales=(1.0,)).add(1, obj, [99.5, 79.5])
    (d,) = ObjectRecognizer(db, cam).detect(scene)
    np.testing.assert_allclose(d.centre_px, [60 + 99.5, 20 + 79.5], atol=0.5)


def test_upright_extractor_merges_orientation_copies(rng):
    img = _textured(rng)
    up, full = SiftExtractor().extract(img), SiftExtractor(upright=False).extract(img)
    assert up.descriptors.shape[1] == 128 and up.descriptors.dtype == np.float32
    assert len(np.unique(np.column_stack([up.xy, up.size]), axis=0)) == len(up)
    assert len(up) <= len(full)


def test_bad_inputs_are_clear_errors(rng, tmp_path):
    with pytest.raises(ConfigError, match="empty"):
        ObjectRecognizer(ObjectDatabase())
    db = ObjectDatabase(scales=(1.0,)).add(1, _textured(rng), [100, 80])
    rec = ObjectRecognizer(db)
    with pytest.raises(ConfigError, match=r"uint8 image of shape \(240, 320\)"):
        rec.detect(np.zeros((240, 320), np.float64))
    with pytest.raises(ConfigError, match=r"\(240, 320\).*\(120, 160\)"):
        rec.detect(np.zeros((120, 160), np.uint8))
    with pytest.raises(ConfigError, match="already"):
        db.add(1, _textured(rng), [1, 1])
    with pytest.raises(ConfigError, match="keypoints"):
        db.add(2, np.full((50, 50), 7, np.uint8), [25, 25])
    with pytest.raises(ConfigError, match="centre_px"):
        db.add(3, _textured(rng), [np.nan, 1])
    with pytest.raises(ConfigError, match="min_inliers"):
        ObjectRecognizer(db, min_inliers=2)
    bad = tmp_path / "db.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(DataFormatError, match="db.npz"):
        ObjectDatabase.load(bad)
    assert rec.detect(np.full((240, 320), 90, np.uint8)) == []  # a blank frame: no detection, no crash


@pytest.fixture(scope="module")
def living_room():
    world = living_room_world()
    db = ObjectDatabase()
    for o in object_images(world):
        db.add(o.object_id, o.image, o.centre_px)
    return world, db


def test_database_save_load_round_trip(living_room, tmp_path):
    world, db = living_room
    path = db.save(tmp_path / "objects.npz")
    db2 = ObjectDatabase.load(path)
    assert db2.upright and db2.scales == db.scales
    np.testing.assert_array_equal(db2.descriptors_, db.descriptors_)
    frame = CameraRenderer(world).render([5.04, 8.24, 3.12], np.random.default_rng(0))
    a, b = ObjectRecognizer(db).detect(frame), ObjectRecognizer(db2).detect(frame)
    assert [d.object_id for d in a] == [d.object_id for d in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.centre_px, y.centre_px)


def test_living_room_lap_recall_and_false_detections(living_room):
    """Every 5th frame of a lap at 5 Hz (71 frames): recall of posters >= 40 px wide and >= 80 % in view
    and unoccluded; a detection is false if its object is not in the image at all or its centre is more
    than 5 px from the projected poster centre. The issue's target is recall >= 95 % and <= 1 % false;
    the full laps of benchmarks/recognition.py give 98.0-100 % (seeds 0-2) with 0 false in 1119
    detections, the misses being the dark, sparse hubble_deep_field poster. This subsample (~70
    detections) checks recall >= 90 % and at most one false detection, so that a regression fails;
    the full-lap figures stay in the benchmark."""
    world, db = living_room
    renderer = CameraRenderer(world)
    rec = ObjectRecognizer(db, renderer.camera)
    poses = run_living_room(0, laps=1).ground_truth.poses[::2][::5]
    rng = np.random.default_rng(0)
    n_visible = n_hit = n_det = n_false = multi = 0
    errors = []
    for pose in poses:
        img, truth = renderer.render_with_truth(pose, rng)
        dets = rec.detect(img)
        by_id = {o.object_id: o for o in truth}
        correct = set()
        for d in dets:
            o = by_id[d.object_id]
            err = float(np.linalg.norm(d.centre_px - o.centre_px)) if o.visible_fraction > 0 else np.inf
            if err <= 5.0:
                correct.add(d.object_id)
                errors.append(err)
                expected = float(
                    renderer.mount.bearing_in_robot(renderer.camera.bearing_of_u(d.centre_px[0]))
                )
                assert d.bearing_rad == pytest.approx(expected)
            else:
                n_false += 1
        n_det += len(dets)
        multi += len(correct) >= 2
        visible = {v.object_id for v in renderer.visible_objects(pose, min_width_px=40.0)}
        n_visible += len(visible)
        n_hit += len(visible & correct)
    assert n_visible >= 8
    assert n_hit / n_visible >= 0.90
    assert n_det >= 50
    assert n_false <= 1
    assert multi >= 1  # several objects recognised in one frame
    assert np.median(errors) < 1.0


def test_centre_std_and_appearance_check(living_room, rng):
    world, db = living_room
    # centre_std_px: the leverage of the stored centre grows when the inliers sit far from it
    A = np.array([[0.2, 0.0, 10.0], [0.0, 0.2, 20.0]])
    near = rng.uniform(100, 180, (8, 2))
    far = rng.uniform(0, 30, (8, 2))
    c = np.array([140.0, 110.0])
    s_near = centre_std_px(near, near @ A[:, :2].T + A[:, 2], A, c)
    s_far = centre_std_px(far, far @ A[:, :2].T + A[:, 2], A, c)
    assert s_near < s_far
    assert s_near == pytest.approx(
        0.5
        * np.sqrt(
            np.r_[c, 1] @ np.linalg.solve(np.c_[near, np.ones(8)].T @ np.c_[near, np.ones(8)], np.r_[c, 1])
        )
    )
    # appearance: the true pose of a poster correlates, a wrong object at the same place does not
    renderer = CameraRenderer(world, noise_sigma=0.0)
    frame = renderer.render([5.04, 8.24, 3.12], np.random.default_rng(0))
    rec = ObjectRecognizer(db)
    (d1,) = [d for d in rec.detect(frame) if d.object_id == 1]
    assert rec.appearance_score(1, d1.affine, frame) > 0.8
    assert rec.appearance_score(8, d1.affine, frame) < 0.3
    assert d1.centre_std_px < 1.0


def test_detect_is_deterministic(living_room):
    world, db = living_room
    frame = CameraRenderer(world).render([1.586, 6.57, -1.59], np.random.default_rng(1))
    a = ObjectRecognizer(db).detect(frame)
    b = ObjectRecognizer(db).detect(frame)
    assert [(d.object_id, d.n_inliers) for d in a] == [(d.object_id, d.n_inliers) for d in b]
    rec = ObjectRecognizer(db, random_state=np.random.default_rng(5))
    assert {d.object_id for d in rec.detect(frame)} == {d.object_id for d in a}


@pytest.mark.parametrize("pose", [[1.557, 5.2, -1.591], [1.561, 5.385, -1.593]])
def test_tilted_views_recognise_a_poster_seen_60_degrees_off_its_normal(living_room, pose):
    """The astronaut poster (id 0) seen ~62 degrees off its normal from the lap: upright SIFT of the
    frontal image alone misses it in each of 2 noise draws; with the simulated 0.55 tilt of the
    default database it is found, its centre within 3 px of the projected one, in each."""
    world, db = living_room
    assert db.tilts == (1.0, 0.55) and set(np.unique(db.view_)) == {0, 1}
    flat = ObjectDatabase(tilts=(1.0,))
    for o in object_images(world):
        flat.add(o.object_id, o.image, o.centre_px)
    renderer = CameraRenderer(world)
    with_tilts, without = ObjectRecognizer(db, renderer.camera), ObjectRecognizer(flat, renderer.camera)
    for seed in range(2):
        img, truth = renderer.render_with_truth(pose, np.random.default_rng(seed))
        assert truth[0].facing and truth[0].visible_fraction > 0.5  # at the edge of the image
        assert 0 not in {d.object_id for d in without.detect(img)}
        found = [d for d in with_tilts.detect(img) if d.object_id == 0]
        assert found and np.linalg.norm(found[0].centre_px - truth[0].centre_px) < 3.0


def test_tilts_and_precise_upscale_are_options_that_round_trip(living_room, tmp_path):
    _, db = living_room
    assert db.extractor.params()["precise_upscale"] is False
    db2 = ObjectDatabase.load(db.save(tmp_path / "objects.npz"))
    assert db2.tilts == db.tilts and not db2.extractor.precise_upscale
    np.testing.assert_array_equal(db2.view_, db.view_)
    with pytest.raises(ConfigError, match="tilts"):
        ObjectDatabase(tilts=(1.0, 1.5))


@pytest.mark.parametrize("precise", [False, True])
def test_keypoint_positions_are_unbiased(living_room, precise):
    """Mirroring an image maps a keypoint at x to W - 1 - x: half the sum minus (W - 1) / 2 is the
    extractor's offset. OpenCV's legacy up-scaling reports +0.25 px; the extractor removes it."""
    _, db = living_room
    img = db.images_[0]
    ext = SiftExtractor(contrast_threshold=0.012, precise_upscale=precise)
    a, b = ext.extract(img).xy, ext.extract(np.ascontiguousarray(img[:, ::-1])).xy
    mirrored = b.copy()
    mirrored[:, 0] = img.shape[1] - 1 - mirrored[:, 0]
    d = np.linalg.norm(a[:, None] - mirrored[None], axis=2)
    j = d.argmin(axis=1)
    pair = d[np.arange(len(a)), j] < 1.0
    assert pair.sum() > 100
    offset = np.median((a[pair, 0] + b[j[pair], 0] - (img.shape[1] - 1)) / 2)
    assert abs(offset) < 0.05


def test_homography_centre_removes_the_affine_bias_of_a_perspective_view():
    """A textured plane seen in strong perspective (one side 1.6x taller than the other): the affine's
    centre is biased by the perspective; the homography over the same inliers maps it to < 0.3 px."""
    rng = np.random.default_rng(3)
    obj = _textured(rng, (160, 200))
    corners = np.array([[0, 0], [199, 0], [199, 159], [0, 159]], np.float32)
    quad = np.array([[90, 50], [230, 80], [230, 160], [90, 190]], np.float32)
    H = cv2.getPerspectiveTransform(corners, quad)
    scene = cv2.warpPerspective(obj, H, (320, 240), borderValue=128)
    centre = np.array([99.5, 79.5])
    p = H @ [*centre, 1.0]
    truth = p[:2] / p[2]
    db = ObjectDatabase(scales=(1.0, 0.5)).add(1, obj, centre)
    cam = PinholeCamera.from_hfov()
    (aff,) = ObjectRecognizer(db, cam, homography_min_inliers=None).detect(scene)
    (hom,) = ObjectRecognizer(db, cam).detect(scene)
    assert hom.n_inliers >= 16
    err_aff, err_hom = np.linalg.norm(aff.centre_px - truth), np.linalg.norm(hom.centre_px - truth)
    assert err_hom < 0.3 and err_hom < err_aff
    with pytest.raises(ConfigError, match="homography_min_inliers"):
        ObjectRecognizer(db, cam, homography_min_inliers=3)
