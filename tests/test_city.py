"""City worlds from real OpenStreetMap extracts: import, map-error world, tilt, global start, KITTI layout."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.maps.rough_map import polygon_area

OSM_DIR = (
    Path(os.environ.get("VISNAV_DATA", Path(__file__).resolve().parents[2] / "shared" / "datasets")) / "osm"
)
KARLSRUHE = OSM_DIR / "karlsruhe_kitti_2011_09_26_drive_0005.osm"
MILAN = OSM_DIR / "milan_bicocca.osm"


def _need(path: Path) -> Path:
    if not path.is_file():
        if os.environ.get("VISNAV_REQUIRE_DATA") == "1":
            pytest.fail(f"dataset file {path} is missing (VISNAV_REQUIRE_DATA=1)")
        pytest.skip(f"{path} not present")
    return path


if os.environ.get("VISNAV_REQUIRE_DATA") != "1":  # under CI the geo extra must be there: no skip
    pytest.importorskip("pyproj")


@pytest.fixture(scope="module")
def karlsruhe():
    from visnav.maps.osm import read_osm

    return read_osm(_need(KARLSRUHE))


def test_import_karlsruhe_buildings_streets_projection_and_licence(karlsruhe):
    m = karlsruhe
    assert len(m.buildings) == 170  # SOURCE.md: 170 building ways, all closed and resolvable
    assert m.metadata["skipped"] == []
    assert m.attribution == "(c) OpenStreetMap contributors, ODbL 1.0" and m.metadata["license"] == "ODbL-1.0"
    assert "+proj=tmerc" in m.projection
    total = sum(s.length_m for s in m.streets)
    assert 3000 < total < 6000 and {s.highway for s in m.streets} >= {"secondary", "tertiary"}
    x0, y0, x1, y1 = m.bounds()
    assert 300 < x1 - x0 < 420 and 280 < y1 - y0 < 380  # 0.0128 deg lon x 0.0116 deg lat around 49 N
    sources = {b.height_source for b in m.buildings}
    assert sources == {"default", "levels"}
    b = next(b for b in m.buildings if b.height_source == "levels")
    assert b.height_m in (3.0, 6.0, 18.0, 24.0)
    # per-building orientation std: small buildings are less sure (least-squares rotation under vertex noise)
    sig = np.array([b.sigma_orientation_rad for b in m.buildings])
    area = np.array([abs(polygon_area(b.polygon_xy)) for b in m.buildings])
    assert np.corrcoef(np.log(area), sig)[0, 1] < -0.5 and sig.min() >= np.deg2rad(1.0) - 1e-12


def test_projection_matches_the_geodesic_distance():
    from visnav.maps.osm import lonlat_projector

    f, _ = lonlat_projector((49.011212804408, 8.4228850417969))  # the KITTI drive's first fix
    xy = f(
        np.array(
            [
                [8.4228850417969, 49.011212804408],
                [8.4228850417969, 49.021212804408],
                [8.4328850417969, 49.011212804408],
            ]
        )
    )
    np.testing.assert_allclose(xy[0], [0, 0], atol=1e-6)
    # on WGS 84 at 49 N: 0.01 deg of latitude is M * pi / 18000 = 1112.1 m (meridian radius M = 6 371 840 m),
    # 0.01 deg of longitude N cos(lat) pi / 18000 = 731.6 m (N = 6 390 330 m)
    assert xy[1, 1] == pytest.approx(1112.1, abs=0.5) and abs(xy[1, 0]) < 1e-6
    assert xy[2, 0] == pytest.approx(731.6, abs=0.5)


def test_multipolygon_relations_become_buildings():
    from visnav.maps.osm import read_osm

    m = read_osm(_need(MILAN))
    rel = [b for b in m.buildings if b.building_id.startswith("relation/")]
    assert len(rel) >= 4 and len(m.buildings) > 445  # the ways plus the outer rings of the relations


OSM_HEAD = '<?xml version="1.0"?>\n<osm version="0.6">\n'


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('<node id="1" lat="1" lon="2"/>\n<way id="5"><nd ref="1"/>', "truncated"),
        (
            '<node id="1" lat="0" lon="0"/><node id="2" lat="0" lon="0.001"/>'
            '<node id="3" lat="0.001" lon="0"/>'
            '<way id="7"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="9"/><nd ref="1"/>'
            '<tag k="building" v="yes"/></way></osm>',
            "way 7: references node 9",
        ),
        ('<node id="1" lat="1" lon="2"/></osm>', "no building outline"),
        ('<node id="1" lat="100" lon="2"/></osm>', "node 1: lat/lon"),
    ],
    ids=["truncated", "missing-node", "empty-area", "bad-lat"],
)
def test_bad_osm_is_a_one_line_error(tmp_path, capsys, body, message):
    from visnav.cli import main

    bad = tmp_path / "bad.osm"
    bad.write_text(OSM_HEAD + body)
    with pytest.raises(SystemExit) as info:
        main(["map", "import", "--osm", str(bad), "--out", str(tmp_path / "m.geojson")])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("visnav: error:") and "bad.osm" in err and message in err and "\n" not in err
    assert not (tmp_path / "m.geojson").exists()


def test_map_import_cli_round_trip(tmp_path, karlsruhe):
    from visnav.cli import main
    from visnav.maps.rough_map import read_geojson

    out = tmp_path / "ka.geojson"
    with pytest.raises(SystemExit) as info:
        main(
            [
                "map",
                "import",
                "--osm",
                str(KARLSRUHE),
                "--origin",
                "49.011212804408,8.4228850417969",
                "--out",
                str(out),
                "--plot",
                str(tmp_path / "ka.png"),
            ]
        )
    assert info.value.code == 0
    data = json.loads(out.read_text())
    assert (
        data["properties"]["attribution"].startswith("(c) OpenStreetMap") and (tmp_path / "ka.png").is_file()
    )
    m = read_geojson(out)
    assert len(m.buildings) == 170 and len(m.streets) == len(karlsruhe.streets)
    assert m.origin_lonlat == pytest.approx((8.4228850417969, 49.011212804408))
    with pytest.raises(SystemExit) as info:  # refuses to overwrite silently
        main(["map", "import", "--osm", str(KARLSRUHE), "--out", str(out)])
    assert info.value.code == 2


def test_city_world_holds_the_errors_of_a_real_map(karlsruhe):
    from visnav.sim.city import (
        KIND_BUILDING,
        KIND_CROWN,
        KIND_VEHICLE,
        CityWorld,
        MapErrorModel,
        street_route,
    )

    rng = np.random.default_rng(3)
    wp = street_route(karlsruhe, rng)
    length = float(np.hypot(*np.diff(wp, axis=0).T).sum())
    assert 1000 <= length <= 2400
    err = MapErrorModel()
    w = CityWorld.from_rough_map(karlsruhe, rng, err, route_xy=wp)
    off = w.offsets[np.all(np.isfinite(w.offsets), axis=1)]
    assert 0.8 * err.sigma_offset_m < off[:, :2].std() < 1.25 * err.sigma_offset_m
    n_demolished = int(np.sum(~np.isfinite(w.offsets[:, 0])))
    assert 1 <= n_demolished <= 20  # 4% of 170
    unmapped = np.sum((w.kinds == KIND_BUILDING) & (w.map_index < 0))
    assert unmapped >= 1 and np.sum(w.kinds == KIND_CROWN) > 10 and np.sum(w.kinds == KIND_VEHICLE) > 5
    exact = CityWorld.from_rough_map(karlsruhe, rng, MapErrorModel.exact())
    np.testing.assert_allclose(exact.offsets, 0.0)
    assert exact.n_buildings == len(karlsruhe.buildings)


def test_tilted_head_gives_the_level_vanishing_point_and_horizon(karlsruhe):
    """The same view rendered level and pitched 1.5 deg / rolled 1 deg: with the tilt known, the
    skyline detector's vanishing-point angles agree with the level ones (a tilt ignored shifts them)."""
    from visnav.pipelines.city import city_frontend, make_rig
    from visnav.sim.city import CityWorld, MapErrorModel, render_city_stereo
    from visnav.vision.stereo import CameraTilt

    rig = make_rig("paper")
    world = CityWorld.from_rough_map(karlsruhe, np.random.default_rng(0), MapErrorModel.exact())
    b = karlsruhe.buildings[int(np.argmax([abs(polygon_area(b.polygon_xy)) for b in karlsruhe.buildings]))]
    c = b.centroid_xy
    pose = np.array([c[0] - 45.0, c[1] - 30.0, np.arctan2(30.0, 45.0)])
    tilt = CameraTilt(np.deg2rad(1.5), np.deg2rad(1.0))
    level_img = render_city_stereo(world, pose, rig)
    tilt_img = render_city_stereo(world, pose, rig, pitch_rad=tilt.pitch_rad, roll_rad=tilt.roll_rad)
    fe = city_frontend(rig)
    lv = fe.process(*level_img).vanishing_points
    tv = fe.process(*tilt_img, tilt=tilt).vanishing_points
    naive = fe.process(*tilt_img).vanishing_points
    assert lv and tv
    best = [
        min(abs((t.theta_vp_rad - v.theta_vp_rad + np.pi / 2) % np.pi - np.pi / 2) for v in lv) for t in tv
    ]
    assert np.median(best) < np.deg2rad(1.0)
    if naive:
        off = [
            min(abs((t.theta_vp_rad - v.theta_vp_rad + np.pi / 2) % np.pi - np.pi / 2) for v in lv)
            for t in naive
        ]
        assert np.median(off) > np.median(best)


def test_vanishing_points_carry_the_disparity_of_their_facade(karlsruhe):
    """Each vanishing point's ``disparity_px`` is the disparity of the facade its roof line tops: at the
    segment's middle column it matches the nearest building the ray hits (this view's roof lines are
    the front facades'); without a disparity map it is None."""
    from visnav.geometry import ray_segment_intersection
    from visnav.pipelines.city import city_frontend, make_rig
    from visnav.sim.city import CityWorld, MapErrorModel, render_city_stereo

    rig = make_rig("paper")
    world = CityWorld.from_rough_map(karlsruhe, np.random.default_rng(0), MapErrorModel.exact())
    b = karlsruhe.buildings[int(np.argmax([abs(polygon_area(b.polygon_xy)) for b in karlsruhe.buildings]))]
    c = b.centroid_xy
    pose = np.array([c[0] - 45.0, c[1] - 30.0, np.arctan2(30.0, 45.0)])
    left, right = render_city_stereo(world, pose, rig)
    fe = city_frontend(rig)
    vps = [v for v in fe.process(left, right).vanishing_points if np.isfinite(v.disparity_px)]
    assert vps
    cam = rig.camera
    segs, _ = world.segments()
    err = []
    for v in vps:
        u = 0.5 * (v.segment.u0 + v.segment.u1) - cam.cx_px
        rng = ray_segment_intersection(pose[:2], [pose[2] - np.arctan(u / cam.focal_px)], segs)[0]
        depth = rng * np.cos(np.arctan(u / cam.focal_px))
        err.append(abs(v.disparity_px - cam.focal_px * cam.baseline_m / depth))
    assert np.median(err) < 0.5, err
    assert all(v.disparity_px is None for v in fe.skyline.detect(left).vanishing_points)


def test_global_start_weights_the_true_pose_highest(karlsruhe):
    from types import SimpleNamespace

    from visnav.localization.global_start import GlobalStart
    from visnav.pipelines.city import make_rig

    rig = make_rig("paper-small")
    cam = rig.camera
    pf = GlobalStart(karlsruhe, cam, n_particles=400)
    rng = np.random.default_rng(0)
    pf.start((0.0, 0.0), 60.0, rng)
    true = pf.particles[0].copy()
    pf.particles[1] = true + [3.0, 0.0, 0.0]
    pf.particles[2] = true + [0.0, 0.0, np.deg2rad(8.0)]
    u = np.linspace(-cam.cx_px + 2, cam.cx_px - 2, pf.n_columns)
    pf.particles = pf.particles[:1]
    d = pf.predicted_disparity(u)[0]
    pf.start((0.0, 0.0), 60.0, rng)
    pf.particles[0] = true
    pf.particles[1] = true + [3.0, 0.0, 0.0]
    pf.particles[2] = true + [0.0, 0.0, np.deg2rad(8.0)]
    ok = d > 0
    if ok.sum() < 5:
        pytest.skip("random pose sees too few walls")
    # walls as the front end reports them: piecewise lines through the predicted disparities
    walls = [
        SimpleNamespace(alpha=float(di), beta=0.0, u_min=float(ui) - 0.5, u_max=float(ui) + 0.5)
        for ui, di in zip(u[ok], d[ok], strict=True)
    ]
    ll, n_columns = pf.log_likelihood(walls)
    assert n_columns == ok.sum()
    pf.likelihood_power = 1.0
    ll_full, _ = pf.log_likelihood(walls)
    finite = np.isfinite(ll_full)
    np.testing.assert_allclose(ll[finite], 0.1 * ll_full[finite])  # the default tempering
    pf.update(walls)
    w = pf.log_w
    assert w[0] >= w[1] and w[0] >= w[2] and w[0] >= np.quantile(w, 0.99)


def test_kitti_layout_written_by_the_simulator_reads_back_rectified(tmp_path, karlsruhe):
    """The simulator writes an unrectified KITTI drive (distorted, another size); the reader rectifies it
    with OpenCV back to the rendered pair, and OXTS projects back onto the route."""
    from visnav.datasets.kitti import read_kitti_drive
    from visnav.pipelines.city import build_city, make_rig
    from visnav.pipelines.kitti import kitti_ground_truth
    from visnav.sim.city import render_city_stereo
    from visnav.sim.kitti_writer import road_tilt, write_kitti_drive

    city = build_city(karlsruhe, np.random.default_rng(4), frame_every_m=8.0)
    rig = make_rig("kitti")
    steps = city.frame_steps[3:5]
    write_kitti_drive(
        tmp_path / "drive",
        city.world,
        karlsruhe,
        city.ground_truth,
        steps,
        rig,
        np.random.default_rng(0),
        unrectified=True,
    )
    drive = read_kitti_drive(tmp_path / "drive")
    assert len(drive) == 2 and drive.calibration.raw_size != drive.calibration.rect_size
    cam = drive.camera
    assert cam.focal_px == pytest.approx(721.5377, rel=1e-4) and cam.baseline_m == pytest.approx(0.54)
    left, _ = drive.pair(0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(city.ground_truth.poses[:, :2], axis=0).T))])
    roll, pitch = road_tilt(s)
    n = int(steps[0])
    ref, _ = render_city_stereo(
        city.world, city.ground_truth.poses[n], rig, pitch_rad=-pitch[n], roll_rad=roll[n]
    )
    inner = (slice(20, -20), slice(30, -30))
    r = np.corrcoef(left[inner].ravel().astype(float), ref[inner].ravel().astype(float))[0, 1]
    assert r > 0.9
    gt = kitti_ground_truth(karlsruhe, drive)
    np.testing.assert_allclose(gt.poses[:, :2], city.ground_truth.poses[steps, :2], atol=0.01)


def test_cli_localize_kitti_folder_written_by_the_simulator(tmp_path, karlsruhe):
    """`visnav localize --kitti DIR --map MAP` on a drive the city simulator wrote (rectified pairs,
    undulating road: the per-frame tilt comes from OXTS); the joint association matches walls."""
    from visnav.cli import main
    from visnav.maps.rough_map import write_geojson
    from visnav.pipelines.city import build_city, make_rig
    from visnav.sim.kitti_writer import write_kitti_drive

    city = build_city(karlsruhe, np.random.default_rng(6), frame_every_m=4.0)
    steps = city.frame_steps[5:8]
    write_kitti_drive(
        tmp_path / "drive",
        city.world,
        karlsruhe,
        city.ground_truth,
        steps,
        make_rig("kitti"),
        np.random.default_rng(1),
    )
    map_path = write_geojson(tmp_path / "ka.geojson", karlsruhe)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as info:
        main(["localize", "--kitti", str(tmp_path / "drive"), "--map", str(map_path), "--out", str(out)])
    assert info.value.code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_pairs"] == 3 and m["matched_observed"]["wall"][0] >= 1
    # the estimate stays within the prior's reach (2 m / 5 deg) of the OXTS truth: a wrong frame (projection,
    # yaw sign, tilt sign) sends it tens of metres away. (Its NEES is not yet consistent: see the note.)
    assert m["ate_rmse_m"] < 6.0 and len(m["nees_per_frame"]) == 3
    for f in ("trajectory_gt.tum", "trajectory_est.tum", "trajectory_odom.tum"):
        assert (out / f).is_file()


def test_cli_localize_city_smoke(tmp_path):
    from visnav.cli import main

    out = tmp_path / "city"
    with pytest.raises(SystemExit) as info:
        main(
            [
                "localize",
                "--world",
                "city",
                "--map",
                str(_need(KARLSRUHE)),
                "--starts",
                "1",
                "--global-starts",
                "0",
                "--max-frames",
                "3",
                "--out",
                str(out),
            ]
        )
    assert info.value.code == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in (
        "table1",
        "final_std_m_m_deg",
        "ate_rmse_m",
        "ate_rmse_odometry_m",
        "inside_95_pct",
        "nees_time_average",
        "nees_time_average_band",
    ):
        assert key in m
    assert [r["feature"] for r in m["table1"]] == [
        "initial",
        "walls",
        "vanishing point 1",
        "vanishing point 2",
        "corner",
    ]
    assert m["attribution"].startswith("(c) OpenStreetMap")
    for f in ("map.png", "route.png", "report.html", "trajectory_est.tum"):
        assert (out / f).is_file()


def test_cli_localize_city_bad_inputs(tmp_path, capsys):
    from visnav.cli import main

    for argv, msg in (
        (["--world", "city"], "--world city needs --map"),
        (["--world", "city", "--map", str(_need(KARLSRUHE)), "--rig", "gopro"], "--rig ('gopro')"),
        (["--world", "city", "--map", str(tmp_path / "none.osm")], "--map"),
    ):
        with pytest.raises(SystemExit) as info:
            main(["localize", *argv, "--out", str(tmp_path / "r")])
        assert info.value.code == 2
        err = capsys.readouterr().err.strip()
        assert msg in err and "\n" not in err
        assert not (tmp_path / "r").exists()


def test_global_start_particles_start_on_the_streets(karlsruhe):
    """With the street prior the particles lie across the map's streets by about
    ``street_lateral_std_m`` and head along them (either way); uniform in the disc they do not."""
    from visnav.geometry import wrap_angle
    from visnav.localization.global_start import GlobalStart
    from visnav.pipelines.city import make_rig

    cam = make_rig("paper-small").camera
    segments = np.array(
        [[*a, *b] for st in karlsruhe.streets for a, b in zip(st.line_xy[:-1], st.line_xy[1:], strict=True)]
    )
    centre = segments[len(segments) // 2, :2]

    def nearest(p):
        a, e = segments[:, :2], segments[:, 2:] - segments[:, :2]
        t = np.clip(
            np.einsum("ij,ij->i", p[:2] - a, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-12), 0, 1
        )
        d = np.hypot(*(a + t[:, None] * e - p[:2]).T)
        k = int(np.argmin(d))
        return d[k], np.arctan2(e[k, 1], e[k, 0])

    spread = {}
    for on_streets in (True, False):
        pf = GlobalStart(karlsruhe, cam, n_particles=600, on_streets=on_streets)
        pf.start(centre, 50.0, np.random.default_rng(1))
        dist, turn = zip(*(nearest(p) for p in pf.particles), strict=True)
        off = (
            np.abs(wrap_angle(2 * (pf.particles[:, 2] - np.array(turn)))) / 2
        )  # along the street, either way
        spread[on_streets] = (np.median(dist), np.median(np.rad2deg(off)))
        assert np.all(np.hypot(*(pf.particles[:, :2] - centre).T) <= 50.0 + 4 * pf.street_lateral_std_m)
    assert 1.0 < spread[True][0] < 3.5 and spread[True][1] < 12.0
    assert spread[False][0] > 2 * spread[True][0] and spread[False][1] > 25.0


def test_driving_line_keeps_its_lane_off_the_map_centre_line(karlsruhe):
    """The simulated robot drives to the right of the map's street centre line (lane offset plus a smooth
    street error), never within 1.5 m of a map building; the exact model drives the centre line."""
    from visnav.localization.global_start import StreetDistance
    from visnav.sim.city import MapErrorModel, _Footprints, driving_line, street_route

    on_map = street_route(karlsruhe, np.random.default_rng(3), length_m=800.0)
    err = MapErrorModel(lane_offset_m=1.5, sigma_street_m=1.0)
    line = driving_line(karlsruhe, on_map, err, np.random.default_rng(4))
    step = line - on_map
    seg = np.diff(on_map, axis=0)
    side = np.sign(seg[:, 0] * step[1:, 1] - seg[:, 1] * step[1:, 0])  # cross > 0: left of travel
    assert np.mean(side < 0) > 0.8  # mostly right of the direction of travel
    offset = np.hypot(*step.T)
    assert 0.7 < np.median(offset) < 2.5 and offset.max() < 6.0
    foot = _Footprints([b.polygon_xy for b in karlsruhe.buildings])
    assert not foot.near(line, 1.4).any()
    assert np.median(np.abs(np.diff(offset))) < 0.5  # smooth along the street, not a per-vertex jitter
    exact = driving_line(karlsruhe, on_map, MapErrorModel.exact(), np.random.default_rng(4))
    np.testing.assert_array_equal(exact, on_map)
    d = StreetDistance(karlsruhe.streets)(line)
    assert np.median(d) > 0.5


def test_street_distance_matches_the_exact_segment_distance(karlsruhe):
    from visnav.geometry import point_segment_distance
    from visnav.localization.global_start import StreetDistance

    segs = np.concatenate([np.column_stack([s.line_xy[:-1], s.line_xy[1:]]) for s in karlsruhe.streets])
    rng = np.random.default_rng(0)
    lo, hi = segs[:, :2].min(axis=0), segs[:, :2].max(axis=0)
    pts = lo + rng.random((300, 2)) * (hi - lo)
    exact = point_segment_distance(pts, segs).min(axis=1)
    field = StreetDistance(karlsruhe.streets, spacing_m=0.5)
    assert np.all(field(pts) >= exact - 1e-9) and np.all(field(pts) <= exact + 0.25 + 1e-9)


def test_global_start_street_and_sky_evidence(karlsruhe):
    """Off the streets a particle loses weight (down to the off-street floor); a particle that would see
    a map building where the image shows sky loses weight against one that sees open sky there."""
    from visnav.localization.global_start import GlobalStart
    from visnav.pipelines.city import make_rig

    rig = make_rig("paper-small")
    cam = rig.camera
    pf = GlobalStart(
        karlsruhe, cam, n_particles=50, street_off_share=0.05, camera_height_m=rig.camera_height_m,
        sky_miss_share=0.05,
    )
    pf.start((0.0, 0.0), 60.0, np.random.default_rng(1))
    on = pf.particles[0].copy()
    normal = np.array([1.0, 0.0])
    pf.particles = np.array([on, [*on[:2] + 30.0 * normal, on[2]]])
    far = pf._street_distance(pf.particles[:, :2])
    ll_street = pf.street_log_likelihood()
    if far[1] < 12.0:
        pytest.skip("the shifted particle is still near a street")
    assert ll_street[0] > ll_street[1] and ll_street[1] >= np.log(0.05) - 1e-9
    # sky down to the horizon in every column: only a pose facing no map building within range keeps weight
    grid = [(x, y, th) for x in (-40.0, 0.0, 40.0) for y in (-40.0, 0.0, 40.0) for th in (0, 1.6, 3.1, 4.7)]
    poses = np.array(grid)
    pf.particles = poses
    sky_rows = np.full(cam.width_px, cam.cy_px - 1.0)
    u, _ = pf.sky_columns(sky_rows)
    _, elev = pf._cast(u)
    through = (elev > (1.0 + pf.sky_margin_px) / cam.focal_px).sum(axis=1)
    ll, n = pf.log_likelihood([], sky_rows)
    assert n == pf.n_columns
    free = np.isfinite(ll)
    assert through[free].max() > through[free].min()  # some poses see buildings, some fewer
    order = np.argsort(through[free])
    assert np.all(np.diff(ll[free][order]) <= 1e-9)  # more seen-through columns, lower likelihood
    assert pf.sky_columns(np.full(cam.width_px, -1.0))[0].size == 0  # no sky, no evidence


def test_global_start_hands_over_only_after_the_spread_stays_small(karlsruhe):
    """``handover_frames`` = K: converged only once the spread has been below the hand-over limits after
    K updates in a row; a frame with a wide spread starts the count again; K < 1 is refused."""
    from visnav.localization.global_start import GlobalStart
    from visnav.pipelines.city import make_rig

    cam = make_rig("paper-small").camera
    pf = GlobalStart(karlsruhe, cam, n_particles=50, handover_frames=3, street_off_share=None)
    pf.start((0.0, 0.0), 60.0, np.random.default_rng(2))
    assert not pf.estimate().converged  # wide cloud
    tight = pf.particles[0] + np.random.default_rng(3).normal(0.0, [0.2, 0.2, 0.005], (50, 3))
    pf.particles = tight.copy()
    states = []
    for _ in range(3):
        pf.update([])  # no evidence: the cloud stays as it is
        states.append(pf.estimate().converged)
    assert states == [False, False, True]
    pf.particles[:25, 0] += 20.0  # the cloud splits: the count starts again
    pf.update([])
    assert not pf.estimate().converged
    pf.particles = tight.copy()
    pf.update([])
    assert not pf.estimate().converged
    one = GlobalStart(karlsruhe, cam, n_particles=50, street_off_share=None)
    one.start((0.0, 0.0), 60.0, np.random.default_rng(2))
    one.particles = tight.copy()
    one.update([])
    assert one.estimate().converged  # the default: hand over at the first tight frame
    with pytest.raises(ConfigError, match="handover_frames"):
        GlobalStart(karlsruhe, cam, n_particles=50, handover_frames=0)


def test_global_start_hand_over_covariance(karlsruhe):
    """The EKF starts from the particles' covariance scaled, plus the floor; bad values are refused."""
    from visnav.localization.global_start import GlobalStart
    from visnav.pipelines.city import make_rig

    cam = make_rig("paper-small").camera
    cov = np.diag([0.5, 2.0, 1e-4])
    cov[0, 1] = cov[1, 0] = 0.3
    pf = GlobalStart(karlsruhe, cam, n_particles=50, handover_cov_scale=3.0, handover_floor_m=2.0,
                     handover_floor_deg=1.0)
    expected = 3.0 * cov + np.diag([4.0, 4.0, np.deg2rad(1.0) ** 2])
    np.testing.assert_allclose(pf.handover_covariance(cov), expected)
    default = GlobalStart(karlsruhe, cam, n_particles=50)
    np.testing.assert_allclose(
        default.handover_covariance(cov), 2.0 * cov + np.diag([1.0, 1.0, np.deg2rad(2.0) ** 2])
    )
    with pytest.raises(ConfigError, match="handover_cov_scale"):
        GlobalStart(karlsruhe, cam, n_particles=50, handover_cov_scale=0.0)
    with pytest.raises(ConfigError, match="handover_floor_m"):
        GlobalStart(karlsruhe, cam, n_particles=50, handover_floor_m=-1.0)


def test_street_distance_without_a_usable_street_is_infinite():
    from types import SimpleNamespace

    from visnav.localization.global_start import StreetDistance

    field = StreetDistance([SimpleNamespace(line_xy=np.zeros((1, 2)))])
    assert np.all(np.isinf(field(np.zeros((3, 2)))))


def test_table1_rows_are_recorded_after_their_own_update():
    """Each Table 1 row is the std right after its feature type is fused: where a vanishing point is
    paired, its row's heading std is below the previous row's (the rows were once all marked at the
    end)."""
    from visnav.pipelines.city import table1_task

    task = {"map": str(_need(KARLSRUHE)), "route": None, "seed": 1, "rig": "paper-small"}
    runs = [table1_task({**task, "k": k}) for k in range(3)]
    rows = {"vanishing_point_1": 2, "vanishing_point_2": 3}  # index into stds (row 0: the prior)
    paired = [(r, i) for r in runs for key, i in rows.items() if r.matches[key][0] > 0]
    assert paired, "no start paired a vanishing point: the test would not test anything"
    for r, i in paired:
        assert r.stds[i, 2] < r.stds[i - 1, 2]
    for r in runs:
        assert np.all(np.diff(r.stds, axis=0) <= 1e-9)  # a row never widens a std
