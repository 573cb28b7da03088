"""Walls as lines d = alpha + beta * u in disparity space: fit, RANSAC extraction, rendered pairs."""

from __future__ import annotations

import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.vision.stereo import DisparityMap, SADStereo, StereoCamera
from visnav.vision.walls import WallExtractor, WallObservation, fit_disparity_line

CAM = StereoCamera(focal_px=400.0, baseline_m=0.3, cx_px=320.0, cy_px=240.0, width_px=640, height_px=480)


def _wall_line(p0, p1) -> tuple[float, float]:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    e = p1 - p0
    n = np.array([e[1], -e[0]])
    return CAM.vertical_plane_line(n, float(n @ p0))


def render(walls, cam_x=0.0, cam_h=1.5, height_m=6.0, seed=0) -> np.ndarray:
    """Grey image of textured vertical walls ((x0, z0), (x1, z1)) and a ground plane, camera at x=cam_x."""
    import cv2

    tex = cv2.GaussianBlur(np.random.default_rng(seed).random((256, 1024)).astype(np.float32), (0, 0), 1.2)
    tex = (tex - tex.min()) / np.ptp(tex)
    v, u = np.mgrid[0 : CAM.height_px, 0 : CAM.width_px].astype(float)
    rx, ry = (u - CAM.cx_px) / CAM.focal_px, (v - CAM.cy_px) / CAM.focal_px
    img = np.full(u.shape, 0.9, np.float32)  # sky
    down = ry > 1e-9
    depth = np.where(down, cam_h / np.where(down, ry, 1.0), np.inf)  # ground plane y = cam_h
    gi = np.floor(np.where(down, depth, 0) * 20).astype(int) % 256
    gj = np.floor((cam_x + rx * np.where(down, depth, 0)) * 20).astype(int) % 1024
    img[down] = 0.3 + 0.4 * tex[gi[down], gj[down]]
    for (x0, z0), (x1, z1) in walls:
        ex, ez = x1 - x0, z1 - z0
        den = rx * ez - ex
        ok = np.abs(den) > 1e-12
        s = np.where(ok, (x0 - cam_x - rx * z0) / np.where(ok, den, 1.0), -1.0)
        t = z0 + s * ez
        y = ry * t
        hit = ok & (t > 0) & (s >= 0) & (s <= 1) & (y <= cam_h) & (y >= cam_h - height_m) & (t < depth)
        ti = np.floor((cam_h - y) * 40).astype(int) % 256
        tj = np.floor(s * np.hypot(ex, ez) * 40).astype(int) % 1024
        img[hit] = tex[ti[hit], tj[hit]]
        depth = np.where(hit, t, depth)
    return (img * 255).astype(np.uint8)


def test_fit_disparity_line_recovers_line_and_covariance(rng):
    u = np.linspace(-200, 200, 400)
    alphas = []
    for _ in range(200):
        d = 7.0 - 0.01 * u + rng.normal(0, 0.2, u.size)
        fit = fit_disparity_line(u, d, sigma_floor_px=1e-6)
        alphas.append([fit.alpha, fit.beta])
    a = np.asarray(alphas)
    assert a[:, 0].mean() == pytest.approx(7.0, abs=0.01)
    assert a[:, 1].mean() == pytest.approx(-0.01, abs=1e-4)
    # predicted covariance matches the spread of the estimates (within 25 %)
    np.testing.assert_allclose(np.sqrt(np.diag(fit.cov)), a.std(axis=0), rtol=0.25)
    with pytest.raises(ConfigError):
        fit_disparity_line(np.ones(5), np.ones(5))


def test_extractor_on_synthetic_disparity_two_walls(rng):
    h, w = 200, 640
    cols = np.arange(w) - CAM.cx_px
    d = np.where(cols < 40, 9.0 - 0.006 * cols, 8.52 + 0.006 * (cols - 40))
    disp = np.tile(d, (h, 1)) + rng.normal(0, 0.1, (h, w))
    valid = np.ones((h, w), bool)
    valid[:, :30] = False
    walls = WallExtractor(CAM).extract(DisparityMap(disp.astype(np.float32), valid), rng=rng)
    assert len(walls) == 2
    left, right = walls
    assert isinstance(left, WallObservation) and left.z.shape == (2,)
    assert left.alpha == pytest.approx(9.0, abs=0.05) and left.beta == pytest.approx(-0.006, abs=3e-4)
    assert right.beta == pytest.approx(0.006, abs=3e-4)
    assert right.disparity_at(40.0) == pytest.approx(8.52, abs=0.05)
    assert left.u_max < 60 and right.u_min > 20  # split at the corner u = 40
    for wall in walls:
        assert np.all(np.linalg.eigvalsh(wall.cov) > 0) and wall.n_inliers >= 20


def test_extractor_deterministic_for_seed(rng):
    disp = np.tile(np.linspace(5, 9, 640), (100, 1)).astype(np.float32)
    dm = DisparityMap(disp, np.ones(disp.shape, bool))
    a = WallExtractor(CAM).extract(dm, rng=np.random.default_rng(3))
    b = WallExtractor(CAM).extract(dm, rng=np.random.default_rng(3))
    assert [(x.alpha, x.beta) for x in a] == [(x.alpha, x.beta) for x in b]


def test_walls_from_rendered_stereo_pair():
    walls = [((-8.0, 12.0), (2.0, 16.0)), ((2.0, 16.0), (10.0, 10.0))]
    left, right = render(walls), render(walls, cam_x=CAM.baseline_m)
    dm = SADStereo(num_disparities=32, block_size=9).compute(left, right)
    found = WallExtractor(CAM, camera_height_m=1.5, floor_height_m=3.0).extract(dm)
    assert len(found) == 2
    for obs, (p0, p1) in zip(found, walls, strict=True):
        alpha, beta = _wall_line(p0, p1)
        assert obs.alpha == pytest.approx(alpha, abs=0.15)
        assert obs.beta == pytest.approx(beta, abs=5e-4)
        # the true line lies within 3 sigma of the estimate (Mahalanobis)
        r = obs.z - np.array([alpha, beta])
        assert float(r @ np.linalg.solve(obs.cov, r)) < 11.8  # chi2(2) 99.7 %


def test_ground_cut_and_floor_prior():
    h, w = 480, 640
    rows = np.arange(h, dtype=float)[:, None]
    # ground plane at 1.5 m below the camera: d = b (v - cy) / h_cam ; a short box (1 m) above it
    ground = np.where(rows > CAM.cy_px, CAM.baseline_m * (rows - CAM.cy_px) / 1.5, 0.0) * np.ones((1, w))
    dm = DisparityMap(ground.astype(np.float32), ground > 1.0)
    ex = WallExtractor(CAM, camera_height_m=1.5)
    assert not ex.candidates(dm).any()  # all ground: nothing above 0.3 m
    short = np.zeros((h, w), np.float32)
    short[240:255, 100:400] = 6.0  # 15 rows at d=6 (Z = 20 m): 0.75 m tall
    dm2 = DisparityMap(short, short > 0)
    assert WallExtractor(CAM, floor_height_m=3.0, min_region_px=50).regions(dm2)[1] == 0
    assert WallExtractor(CAM, floor_height_m=0.5, min_region_px=50).regions(dm2)[1] == 1


def test_foot_test_drops_a_floating_region_and_keeps_a_grounded_wall():
    """A grounded wall (rows from 0.5 m up to 6.5 m) and a floating crown (3-6 m) at the same depth, side by
    side: the foot test drops only the crown; without it both are walls."""
    h, w = 480, 640
    z = 10.0
    d = CAM.fb / z
    disp = np.zeros((h, w), np.float32)

    def row(height_m: float) -> int:  # image row of a point height_m above the ground at depth z
        return int(round(CAM.cy_px + (1.5 - height_m) * CAM.focal_px / z))

    disp[row(6.5) : row(0.5), 40:280] = d  # the wall reaches below the 1 m ground cut
    disp[row(6.0) : row(3.0), 360:600] = d + 0.004 * (np.arange(360, 600) - CAM.cx_px)
    dm = DisparityMap(disp, disp > 0)
    kwargs = {"camera_height_m": 1.5, "min_height_m": 1.0, "floor_height_m": 2.5}
    both = WallExtractor(CAM, **kwargs).extract(dm)
    grounded = WallExtractor(CAM, max_bottom_height_m=2.0, **kwargs).extract(dm)
    assert len(both) == 2
    assert len(grounded) == 1 and grounded[0].u_max < 0  # the left (grounded) one
    with pytest.raises(ConfigError, match="camera_height_m"):
        WallExtractor(CAM, max_bottom_height_m=2.0)


def test_foot_hidden_by_a_nearer_object_is_not_a_floating_wall():
    """A facade at 20 m whose lower rows a parked car (at 6 m, 1.8 m high) hides, beside a crown (3-6 m
    up, at 8 m) with a facade at 20 m behind and below it: with ``hidden_foot_rows`` the foot test keeps
    the hidden facade and drops the crown; without the exemption the hidden facade floats too."""
    h, w = 480, 640
    far, near = CAM.fb / 20.0, CAM.fb / 6.0

    def row(height_m: float, z: float) -> int:
        return int(round(CAM.cy_px + (1.5 - height_m) * CAM.focal_px / z))

    disp = np.zeros((h, w), np.float32)
    disp[row(9.0, 20.0) : row(0.0, 20.0), 40:280] = far  # a facade, its foot on the ground
    disp[row(1.8, 6.0) : row(0.0, 6.0), 20:300] = near  # a parked car in front of it, down to the ground
    crown = slice(row(6.0, 8.0), row(3.0, 8.0))
    disp[row(9.0, 20.0) : row(0.0, 20.0), 340:620] = far  # another facade ...
    disp[crown, 360:600] = CAM.fb / 8.0  # ... with a tree crown in front of it
    dm = DisparityMap(disp, disp > 0)
    kwargs = {"camera_height_m": 1.5, "min_height_m": 1.0, "floor_height_m": 2.5, "max_bottom_height_m": 2.0}
    plain = WallExtractor(CAM, **kwargs).extract(dm)
    exempt = WallExtractor(CAM, hidden_foot_rows=4, **kwargs).extract(dm)
    behind_car = [w for w in exempt if w.u_max < 0 and abs(w.alpha - far) < 0.2]
    crowns = [w for w in exempt if w.u_min > 30 and w.alpha > far + 1.0]
    assert behind_car and not crowns
    assert not [w for w in plain if w.u_max < 0 and abs(w.alpha - far) < 0.2]
    with pytest.raises(ConfigError, match="hidden_foot_rows"):
        WallExtractor(CAM, hidden_foot_rows=-1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"inlier_px": 0}, "inlier_px"),
        ({"min_columns": 2}, "min_columns"),
        ({"camera_height_m": -1}, "camera"),
    ],
)
def test_extractor_config_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        WallExtractor(CAM, **kwargs)
    with pytest.raises(ConfigError, match="StereoCamera"):
        WallExtractor("cam")  # type: ignore[arg-type]
