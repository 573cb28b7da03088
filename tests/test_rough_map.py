"""Rough map: GeoJSON validation with clear messages, round trip, derived walls/corners, OSM import."""

from __future__ import annotations

import json

import numpy as np
import pytest

from visnav.errors import DataFormatError
from visnav.maps.osm import read_osm
from visnav.maps.rough_map import load_example_map, lonlat_to_local, read_geojson, write_geojson

OSM_FIXTURE = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6" generator="visnav test fixture (hand written)">
  <node id="1" lat="34.82000" lon="135.52000"/>
  <node id="2" lat="34.82000" lon="135.52020"/>
  <node id="3" lat="34.82010" lon="135.52020"/>
  <node id="4" lat="34.82010" lon="135.52000"/>
  <node id="5" lat="34.82030" lon="135.52040"/>
  <node id="6" lat="34.82030" lon="135.52060"/>
  <node id="7" lat="34.82050" lon="135.52060"/>
  <node id="8" lat="34.82050" lon="135.52040"/>
  <node id="9" lat="34.82060" lon="135.52000"/>
  <node id="10" lat="34.82070" lon="135.52000"/>
  <way id="100">
    <nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/><nd ref="1"/>
    <tag k="building" v="university"/><tag k="name" v="Hall A"/><tag k="building:levels" v="3"/>
  </way>
  <way id="101">
    <nd ref="5"/><nd ref="8"/><nd ref="7"/><nd ref="6"/><nd ref="5"/>
    <tag k="building" v="yes"/><tag k="height" v="12.5"/>
  </way>
  <way id="102">
    <nd ref="9"/><nd ref="10"/><nd ref="4"/>
    <tag k="building" v="yes"/>
  </way>
  <way id="103">
    <nd ref="1"/><nd ref="5"/>
    <tag k="highway" v="footway"/>
  </way>
</osm>
"""


def _square(x0=0.0, y0=0.0, s=10.0):
    return [[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s], [x0, y0]]


def _map(features, **props):
    p = {"format": "visnav-rough-map", "version": 1, "crs": "local", "units": "m"}
    p.update(props)
    return {"type": "FeatureCollection", "properties": p, "features": features}


def _building(ring, **props):
    p = {
        "kind": "building",
        "id": "B1",
        "height_m": 8.0,
        "sigma_position_m": 1.0,
        "sigma_orientation_deg": 2.0,
    }
    p.update(props)
    return {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]}, "properties": p}


def _write(tmp_path, data):
    path = tmp_path / "map.geojson"
    path.write_text(json.dumps(data))
    return path


def test_example_map_loads_and_derives_walls_and_corners():
    m = load_example_map()
    assert len(m.buildings) == 10
    assert len(m.walls) == sum(len(b.polygon_xy) for b in m.buildings)
    assert all(c.convex for c in m.corners)  # box buildings
    w = m.walls[0]
    n = np.array([-np.sin(w.theta_b_rad), np.cos(w.theta_b_rad)])
    assert n @ w.p1_xy == pytest.approx(w.rho_m) and n @ w.p2_xy == pytest.approx(w.rho_m)
    A, B = w.slope_intercept
    assert w.p1_xy[1] == pytest.approx(A + B * w.p1_xy[0])  # the paper's y = A + B x
    assert m.start is not None and m.goal_xy is not None


def test_round_trip(tmp_path):
    m = load_example_map()
    path = write_geojson(tmp_path / "campus.geojson", m)
    m2 = read_geojson(path)
    for a, b in zip(m.buildings, m2.buildings, strict=True):
        np.testing.assert_allclose(a.polygon_xy, b.polygon_xy, atol=1e-4)
        assert a.sigma_orientation_rad == pytest.approx(b.sigma_orientation_rad)


def test_clockwise_outline_is_stored_counter_clockwise(tmp_path):
    m = read_geojson(_write(tmp_path, _map([_building(_square()[::-1])])))
    p = m.buildings[0].polygon_xy
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    assert area > 0


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda d: d["features"][0]["geometry"]["coordinates"][0].pop(),
            r"feature 0 \(B1\): polygon ring is not closed",
        ),
        (
            lambda d: d["features"][0]["geometry"].update(
                coordinates=[[[0, 0], [10, 10], [10, 0], [0, 10], [0, 0]]]
            ),
            r"feature 0 \(B1\): polygon is self-intersecting: edge 0 crosses edge 2",
        ),
        (
            lambda d: d["features"][0]["properties"].pop("height_m"),
            r"feature 0 \(B1\): properties: missing field 'height_m'",
        ),
        (lambda d: d["features"][0]["properties"].update(sigma_position_m=-1), r"field 'sigma_position_m'"),
        (
            lambda d: d["properties"].update(units="ft"),
            r"field 'properties.units': 'ft' is not the unit of crs 'local'",
        ),
        (lambda d: d["properties"].pop("units"), r"missing field 'units'"),
        (
            lambda d: d["features"][0]["properties"].update(kind="tree"),
            r"'tree' is not one of building, start, goal",
        ),
        (lambda d: d.pop("properties"), r"missing field 'properties'"),
    ],
)
def test_bad_maps_are_refused_with_clear_messages(tmp_path, mutate, message):
    data = _map([_building(_square())])
    mutate(data)
    path = _write(tmp_path, data)
    with pytest.raises(DataFormatError, match=message) as info:
        read_geojson(path)
    assert str(path) in str(info.value)


def test_lonlat_map_is_projected_to_metres(tmp_path):
    lon0, lat0 = 135.52, 34.82
    dlat = 10.0 / 6_371_008.8 * 180 / np.pi
    dlon = dlat / np.cos(np.deg2rad(lat0))
    ring = [[lon0, lat0], [lon0 + dlon, lat0], [lon0 + dlon, lat0 + dlat], [lon0, lat0 + dlat], [lon0, lat0]]
    m = read_geojson(_write(tmp_path, _map([_building(ring)], crs="EPSG:4326", units="deg")))
    p = m.buildings[0].polygon_xy
    np.testing.assert_allclose(np.ptp(p, axis=0), [10.0, 10.0], rtol=1e-6)
    bad = _map([_building(_square(1000, 2000))], crs="EPSG:4326", units="deg")
    with pytest.raises(DataFormatError, match="exceed lon/lat ranges"):
        read_geojson(_write(tmp_path, bad))


def test_osm_import(tmp_path):
    path = tmp_path / "small.osm"
    path.write_text(OSM_FIXTURE)
    m = read_osm(path, sigma_position_m=1.5)
    assert [b.building_id for b in m.buildings] == ["way/100", "way/101"]
    assert m.metadata["skipped"] == ["way 102: not closed"]
    a, b = m.buildings
    assert a.name == "Hall A" and a.height_m == pytest.approx(9.0) and b.height_m == pytest.approx(12.5)
    # 0.0002 deg of longitude at 34.82 N and 0.0001 deg of latitude, in metres: the WGS 84 geodesic lengths
    # (pyproj.Geod), which the transverse Mercator projection keeps to 1e-6 this close to its origin
    from pyproj import Geod

    ext = np.ptp(a.polygon_xy, axis=0)
    g = Geod(ellps="WGS84")
    along_lon = g.inv(135.52, 34.82, 135.5202, 34.82)[2]
    along_lat = g.inv(135.52, 34.82, 135.52, 34.8201)[2]
    np.testing.assert_allclose(ext, [along_lon, along_lat], rtol=1e-5)
    assert a.height_source == "levels" and b.height_source == "height"
    for bb in m.buildings:  # counter-clockwise even though way 101 is clockwise
        p = bb.polygon_xy
        assert np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]) > 0
    xy, origin = lonlat_to_local([[135.52, 34.82]], m.origin_lonlat)
    assert np.all(np.isfinite(xy))


def test_osm_without_buildings_is_refused(tmp_path):
    path = tmp_path / "empty.osm"
    path.write_text('<osm version="0.6"><node id="1" lat="1" lon="2"/></osm>')
    with pytest.raises(DataFormatError, match="no building outline"):
        read_osm(path)
