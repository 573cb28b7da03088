"""The source interface, the user's object folders, and GNSS as a reference."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from visnav.datasets.gnss import geodetic_to_enu, navsat_reference
from visnav.datasets.objects import add_object, list_objects, load_object_database
from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.pipelines.evaluate import position_metrics
from visnav.sensors import SensorSource
from visnav.trajectory import Trajectory


# ------------------------------------------------------------------------------ sources
def test_every_source_is_a_sensor_source(require_dataset):
    from visnav.datasets.sources import MrclamSource
    from visnav.sim import run_living_room
    from visnav.sim.source import SimulatorSource

    sim = SimulatorSource(run_living_room(seed=0, laps=1), camera_rate_hz=1.0, max_time_s=3.0)
    mrclam = MrclamSource(require_dataset("MRCLAM_Dataset6"), 1, max_time_s=30.0)
    for source in (sim, mrclam):
        assert isinstance(source, SensorSource)
        assert len(source.odometry()) > 2 and source.start_pose().shape == (3,)
        assert source.ground_truth() is not None and source.landmarks_true()
    frames = list(sim.frames())
    assert [f.t_s for f in frames] == [0.0, 1.0, 2.0] and frames[0].image.shape == (240, 320)
    assert frames[0].truth is not None  # the renderer's visibility, for evaluation only
    np.testing.assert_array_equal(frames[1].image, list(sim.frames())[1].image)  # same frames every pass
    assert sim.bearings() is None and len(mrclam.bearings()) > 0 and list(mrclam.frames()) == []
    assert mrclam.odometry().t_s[-1] <= mrclam.odometry().t_s[0] + 30.0


# ------------------------------------------------------------------------------ objects
def _poster(seed: int) -> np.ndarray:
    from visnav.sim import living_room_texture

    return np.asarray(living_room_texture(["astronaut", "coffee", "chelsea"][seed]))


def test_object_folder_add_and_list(tmp_path):
    db = tmp_path / "objects"
    a = add_object(db, "astronaut", [_poster(0)])
    b = add_object(db, "coffee", [_poster(1)])
    again = add_object(db, "astronaut", [cv2.resize(_poster(0), None, fx=0.7, fy=0.7)])
    assert (a.object_id, b.object_id, again.object_id) == (0, 1, 0) and len(again.photos) == 2
    entries = list_objects(db)
    assert [(e.object_id, e.name, len(e.photos)) for e in entries] == [(0, "astronaut", 2), (1, "coffee", 1)]
    database, names = load_object_database(db)
    assert names == {0: "astronaut", 1: "coffee"} and list(database.object_ids_) == [0, 0, 1]
    # every photo is described at the generated scales and tilts
    assert set(np.unique(database.view_)) == {0, 1}


def test_object_folder_errors(tmp_path):
    db = tmp_path / "objects"
    with pytest.raises(ConfigError, match="NAME"):
        add_object(db, "a/b", [_poster(0)])
    with pytest.raises(ConfigError, match="keypoints|too small"):
        add_object(db, "plain", [np.full((64, 64), 128, np.uint8)])
    assert not (db / "objects.json").exists()  # nothing written for a refused photo
    with pytest.raises(DataNotFoundError, match="objects.json"):
        list_objects(tmp_path)
    (db / "objects.json").parent.mkdir(parents=True, exist_ok=True)
    (db / "objects.json").write_text("{oops")
    with pytest.raises(DataFormatError, match="objects.json: not valid JSON"):
        list_objects(db)


def test_objects_cli(tmp_path, capsys):
    from visnav.cli import main

    photo = tmp_path / "chelsea.png"
    cv2.imwrite(str(photo), _poster(2))
    with pytest.raises(SystemExit) as done:
        main(["objects", "add", "--db", str(tmp_path / "db"), "chelsea", str(photo)])
    assert done.value.code == 0
    with pytest.raises(SystemExit):
        main(["objects", "list", "--db", str(tmp_path / "db")])
    assert "chelsea" in capsys.readouterr().out
    with pytest.raises(SystemExit) as done:
        main(["objects", "add", "--db", str(tmp_path / "db"), "x", str(tmp_path / "missing.png")])
    assert done.value.code == 2 and "missing.png: not found" in capsys.readouterr().err


def test_several_photos_of_one_object_are_reported_once():
    from visnav.vision.camera_model import PinholeCamera
    from visnav.vision.recognition import ObjectDatabase, ObjectRecognizer

    tex = _poster(0)
    frame = np.full((240, 320), 90, np.uint8)
    small = cv2.resize(tex, (128, 96), interpolation=cv2.INTER_AREA)
    frame[60:156, 100:228] = small
    db = ObjectDatabase()
    db.add(5, tex, [(tex.shape[1] - 1) / 2, (tex.shape[0] - 1) / 2])
    db.add(5, cv2.GaussianBlur(tex, (0, 0), 1.0), [(tex.shape[1] - 1) / 2, (tex.shape[0] - 1) / 2],
           another_photo=True)
    with pytest.raises(ConfigError, match="already"):
        db.add(5, tex, [0, 0])
    found = ObjectRecognizer(db, PinholeCamera.from_hfov()).detect(frame)
    assert [d.object_id for d in found] == [5]
    assert found[0].centre_px == pytest.approx([163.5, 107.5], abs=1.5)


# ------------------------------------------------------------------------------ GNSS
def test_geodetic_to_enu_against_the_ellipsoid_radii():
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    lat0, lon0 = 45.0, 7.0
    s = np.sin(np.deg2rad(lat0))
    meridian = a * (1 - e2) / (1 - e2 * s**2) ** 1.5  # radius of curvature north-south
    normal = a / np.sqrt(1 - e2 * s**2)  # east-west
    d = 1e-4  # degrees: ~11 m, where the tangent plane is exact to well under a millimetre
    enu = geodetic_to_enu([lat0 + d, lat0, lat0], [lon0, lon0 + d, lon0], [0.0, 0.0, 10.0], lat0, lon0, 0.0)
    np.testing.assert_allclose(enu[0], [0.0, meridian * np.deg2rad(d), 0.0], atol=1e-3)
    east = normal * np.cos(np.deg2rad(lat0)) * np.deg2rad(d)
    np.testing.assert_allclose(enu[1], [east, 0.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(enu[2], [0.0, 0.0, 10.0], atol=1e-6)


def test_navsat_reference_drops_fixes_without_position():
    fixes = {
        "t_s": np.array([0.0, 1.0, 2.0, 3.0]), "lat_deg": np.array([45.0, 45.0001, np.nan, 45.0002]),
        "lon_deg": np.full(4, 7.0), "alt_m": np.zeros(4), "status": np.array([0.0, 0.0, 0.0, -1.0]),
        "horizontal_std_m": np.full(4, 2.0),
    }
    ref = navsat_reference(fixes)
    assert ref.n_dropped == 2 and len(ref.t_s) == 2 and ref.xy_m[1, 1] == pytest.approx(11.11, abs=0.01)
    fixes["status"][:] = -1
    with pytest.raises(ConfigError, match="valid fixes"):
        navsat_reference(fixes)


def test_position_metrics_fit_the_unknown_start():
    t = np.linspace(0, 60, 121)
    truth_xy = np.column_stack([10 * np.cos(t / 10), 5 * np.sin(t / 10)])
    c, s = np.cos(0.8), np.sin(0.8)
    est_xy = (truth_xy - [3.0, -2.0]) @ np.array([[c, -s], [s, c]])  # another start frame
    est = Trajectory(t, np.column_stack([est_xy, np.zeros_like(t)]))
    metrics, aligned = position_metrics(t[::4], truth_xy[::4], est)
    assert metrics["ate_rmse_aligned_m"] < 1e-9 and metrics["n_matched"] == len(t[::4])
    np.testing.assert_allclose(aligned.xy, truth_xy, atol=1e-9)
    noisy, _ = position_metrics(t, truth_xy + [[0.5, 0.0]] * (t[:, None] > 30), est)
    assert 0.1 < noisy["ate_rmse_aligned_m"] < 0.5
