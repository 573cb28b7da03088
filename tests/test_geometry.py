import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from visnav import geometry as g

coord = st.floats(-100, 100, allow_nan=False)
angle = st.floats(-20, 20, allow_nan=False)
pose = st.tuples(coord, coord, angle).map(np.array)


@given(angle)
def test_wrap_angle_range(a):
    w = float(g.wrap_angle(a))
    assert -np.pi <= w < np.pi
    assert np.isclose(np.cos(w), np.cos(a), atol=1e-9) and np.isclose(np.sin(w), np.sin(a), atol=1e-9)


@given(pose, pose, pose)
@settings(max_examples=200)
def test_compose_associative(a, b, c):
    left = g.compose(g.compose(a, b), c)
    right = g.compose(a, g.compose(b, c))
    assert np.allclose(left[:2], right[:2], atol=1e-7)
    assert abs(float(g.angle_diff(left[2], right[2]))) < 1e-9


@given(pose)
def test_inverse_identity(a):
    e1 = g.compose(a, g.inverse(a))
    e2 = g.compose(g.inverse(a), a)
    for e in (e1, e2):
        assert np.allclose(e[:2], 0, atol=1e-9)
        assert abs(float(g.wrap_angle(e[2]))) < 1e-12


@given(pose, pose)
def test_relative_recovers_second_pose(a, b):
    assert np.allclose(g.compose(a, g.relative(a, b))[:2], b[:2], atol=1e-7)


def test_compose_broadcasts_over_stacks():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    stacked = g.compose(a, b)
    for i in range(5):
        assert np.allclose(stacked[i], g.compose(a[i], b[i]))


@given(pose, st.tuples(coord, coord).map(np.array))
def test_transform_points_matches_compose(T, p):
    via_points = g.transform_points(T, p[None, :])[0]
    via_pose = g.compose(T, np.array([p[0], p[1], 0.0]))[:2]
    assert np.allclose(via_points, via_pose, atol=1e-9)


def test_point_segment_distance_cases():
    seg = np.array([[0.0, 0.0, 2.0, 0.0]])
    pts = np.array([[1.0, 1.0], [-1.0, 0.0], [3.0, 4.0], [1.0, 0.0]])
    assert np.allclose(g.point_segment_distance(pts, seg)[:, 0], [1.0, 1.0, np.hypot(1, 4), 0.0])


def test_segment_intersection():
    assert np.allclose(g.segment_intersection([0, 0, 2, 2], [0, 2, 2, 0]), [1, 1])
    assert g.segment_intersection([0, 0, 1, 0], [0, 1, 1, 1]) is None
    assert g.segment_intersection([0, 0, 1, 1], [2, 0, 3, -1]) is None


def test_ray_segment_intersection_square_room():
    room = np.array([[-1, -1, 1, -1], [1, -1, 1, 1], [1, 1, -1, 1], [-1, 1, -1, -1]], dtype=float)
    angles = np.array([0.0, np.pi / 2, np.pi / 4, 0.3])
    r = g.ray_segment_intersection([0.0, 0.0], angles, room)
    assert np.allclose(r, [1.0, 1.0, np.sqrt(2), 1 / np.cos(0.3)])
    assert np.isinf(g.ray_segment_intersection([5.0, 5.0], [0.0], room)[0])


@given(st.floats(-3, 3), st.floats(-5, 5), st.integers(0, 2**32 - 1))
def test_fit_line_tls_recovers_line(angle_rad, offset, seed):
    rng = np.random.default_rng(seed)
    n = np.array([np.cos(angle_rad), np.sin(angle_rad)])
    t = rng.uniform(-5, 5, 50)
    pts = offset * n + t[:, None] * np.array([-n[1], n[0]])
    line, rms = g.fit_line_tls(pts)
    assert rms < 1e-9
    assert np.allclose(np.abs(g.line_point_distance(line, pts)), 0, atol=1e-8)


def test_fit_line_tls_rejects_one_point():
    with pytest.raises(ValueError, match="N >= 2"):
        g.fit_line_tls([[0.0, 1.0]])


def test_line_intersection():
    assert np.allclose(g.line_intersection([1, 0, 2], [0, 1, 3]), [2, 3])
    assert g.line_intersection([1, 0, 2], [1, 0, 5]) is None


def test_densify_polyline_keeps_vertices_and_bounds_the_spacing():
    from visnav.geometry import densify_polyline

    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 3.0]])
    dense = densify_polyline(line, 0.75)
    assert np.hypot(*np.diff(dense, axis=0).T).max() <= 0.75 + 1e-12
    for v in line:
        assert np.min(np.hypot(*(dense - v).T)) < 1e-12
    np.testing.assert_array_equal(densify_polyline(line[:1], 1.0), line[:1])
