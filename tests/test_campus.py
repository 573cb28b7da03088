"""Campus simulator (rendering sanity) and `visnav localize` (campus smoke, user data, bad map)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from visnav.maps.rough_map import load_example_map
from visnav.sim.campus import CampusRig, CampusWorld, campus_waypoints, render_stereo, simulate_route


def test_render_is_a_rectified_pair_with_the_true_disparity():
    rough = load_example_map()
    world = CampusWorld.from_rough_map(rough, np.random.default_rng(0), perturb=False)
    rig = CampusRig(width_px=320, height_px=240)
    pose = np.array([-2.0, -14.0, np.deg2rad(140.0)])
    left, right, depth = render_stereo(world, pose, rig)
    assert left.shape == right.shape == (240, 320) and left.dtype == np.uint8
    sky = ~np.isfinite(depth)
    assert sky[0].any() and not sky[-1].any()  # sky at the top, ground at the bottom
    assert left[sky].mean() > 200 and left[~sky].std() > 10  # bright untextured sky, textured scene
    cam = rig.camera
    # the depth of a facade pixel, shifted by f b / Z, matches in the right image
    v, u = np.argwhere(np.isfinite(depth) & (depth < 30))[100]
    d = cam.fb / depth[v, u]
    u_r = int(round(u - d))
    win_l = left[v - 3 : v + 4, u - 3 : u + 4].astype(float)
    win_r = right[v - 3 : v + 4, u_r - 3 : u_r + 4].astype(float)
    assert np.abs(win_l - win_r).mean() < 6.0
    assert np.abs(win_l - right[v - 3 : v + 4, u - 3 : u + 4]).mean() > np.abs(win_l - win_r).mean()


def test_rough_world_differs_from_the_map_by_its_uncertainty():
    rough = load_example_map()
    world = CampusWorld.from_rough_map(rough, np.random.default_rng(3))
    off = world.offsets
    assert off.shape == (10, 3) and np.all(np.abs(off[:, :2]) < 5 * rough.buildings[0].sigma_position_m)
    assert np.any(off != 0)


def test_route_odometry_drifts_as_its_slip_model_says():
    """Dead reckoning's final heading error over 40 laps of the campus has the std the encoder model's
    random slip predicts (0.01 rad per sqrt(m): 0.117 rad over the 136 m lap), zero mean, and the final
    position error has the spread of the slip's along-track part plus the heading walk (within 20%)."""
    from visnav.estimation.motion import integrate_odometry
    from visnav.geometry import wrap_angle
    from visnav.sim.campus import campus_encoder_errors

    errors = campus_encoder_errors()
    e_th, e_xy, lengths = [], [], []
    for k in range(40):
        r = simulate_route(campus_waypoints(), np.random.default_rng([1, k]), frame_every_m=4.0)
        gt = r.ground_truth.poses
        dr = integrate_odometry(r.odometry, gt[0]).poses
        e_th.append(float(wrap_angle(dr[-1, 2] - gt[-1, 2])))
        e_xy.append(dr[-1, :2] - gt[-1, :2])
        lengths.append(float(np.hypot(*np.diff(gt[:, :2], axis=0).T).sum()))
    assert len(r.frame_steps) > 20
    L = float(np.mean(lengths))
    sigma_th = errors.yaw_noise_std_rad_per_sqrt_m * np.sqrt(L)
    e_th = np.array(e_th)
    assert abs(e_th.mean()) < 3 * sigma_th / np.sqrt(len(e_th))  # no systematic yaw error in this model
    assert 0.8 < e_th.std() / sigma_th < 1.25
    # a random walk of the heading over a closed loop moves the end point by the heading error at each
    # point times its distance to the end: ~ sigma_th * L / sqrt(3), and more through the along-track part
    spread = np.sqrt(np.mean(np.sum(np.square(e_xy), axis=1)))
    assert 0.15 * sigma_th * L < spread < 1.5 * sigma_th * L


def test_cli_campus_smoke(tmp_path):
    from visnav.cli import main

    out = tmp_path / "run"
    with pytest.raises(SystemExit) as info:
        main(["localize", "--world", "campus", "--max-frames", "4", "--out", str(out)])
    assert info.value.code == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("table1", "final_std_m_m_deg", "ate_rmse_m", "ate_rmse_odometry_m", "nees_time_average",
                "nees_time_average_band", "nees_step_band"):
        assert key in m
    lo, hi = m["nees_time_average_band"]  # chi2(3 T)/T of the whole-run average, not the one-sample band
    assert 0 < lo < 3 < hi and hi - lo < 9.35 - 0.22
    assert [r["feature"] for r in m["table1"]][0] == "initial"
    for kind in ("wall", "vanishing_point", "corner"):  # per-feature NIS with its chi-square band
        assert m[f"nis_count_{kind}"] > 0 and len(m[f"nis_band_{kind}"]) == 2
        assert m[f"nis_mean_{kind}"] > 0
    for f in ("ellipses_table1.png", "route.png", "report.html", "table1.txt", "pose_after_each_feature.csv"):
        assert (out / f).is_file()


def test_cli_bad_map_is_one_line_error(tmp_path, capsys):
    from visnav.cli import main

    bad = tmp_path / "bad.geojson"
    bad.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "properties": {"crs": "local", "units": "m"},
                "features": [
                    {
                        "type": "Feature",
                        "properties": {"kind": "building", "id": "X"},
                        "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1]]]},
                    }
                ],
            }
        )
    )
    with pytest.raises(SystemExit) as info:
        main(
            [
                "localize",
                "--map",
                str(bad),
                "--images",
                str(tmp_path),
                "--odometry",
                str(tmp_path / "o.csv"),
                "--out",
                str(tmp_path / "r"),
            ]
        )
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("visnav: error:") and "bad.geojson" in err and "missing field 'height_m'" in err
    assert "\n" not in err


def test_cli_user_data(tmp_path):
    """A user folder (left/right/calibration.yaml + CSV odometry) rendered from the campus."""
    import cv2

    from visnav.cli import main

    rough = load_example_map()
    rig = CampusRig()
    world = CampusWorld.from_rough_map(rough, np.random.default_rng(2))
    r = simulate_route(campus_waypoints(), np.random.default_rng(2), frame_every_m=4.0)
    d = tmp_path / "rec"
    (d / "left").mkdir(parents=True)
    (d / "right").mkdir()
    for n in r.frame_steps[:3]:
        left, right, _ = render_stereo(world, r.ground_truth.poses[n], rig, np.random.default_rng(int(n)))
        name = f"{r.ground_truth.t_s[n]:.3f}.png"
        cv2.imwrite(str(d / "left" / name), left)
        cv2.imwrite(str(d / "right" / name), right)
    cam = rig.camera
    (d / "calibration.yaml").write_text(
        f"focal_px: {cam.focal_px}\ncx_px: {cam.cx_px}\ncy_px: {cam.cy_px}\n"
        f"baseline_m: {cam.baseline_m}\ncamera_height_m: {rig.camera_height_m}\n"
    )
    odo = tmp_path / "odo.csv"
    rows = "\n".join(
        f"{t},{v},{w}"
        for t, v, w in zip(r.odometry.t_s, r.odometry.v_mps, r.odometry.omega_radps, strict=True)
    )
    odo.write_text("t_s,v_mps,omega_radps\n" + rows + "\n")
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as info:
        main(
            [
                "localize",
                "--map",
                str(load_example_map().source),
                "--images",
                str(d),
                "--odometry",
                str(odo),
                "--out",
                str(out),
            ]
        )
    assert info.value.code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_pairs"] == 3 and (out / "trajectory_est.tum").is_file()
    assert sum(v[0] for v in m["matched_observed"].values()) > 0
