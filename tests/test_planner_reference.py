"""Reference paths: arc length, projection, the intersection's three routes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import ReferencePath, straight_path
from prediction.errors import InputError
from scenarios.routes import intersection_paths


def test_straight_path_projection_and_pose() -> None:
    path = straight_path((2.0, -50.0), math.pi / 2, 100.0)
    assert path.length == pytest.approx(100.0)
    assert path.project(np.array([3.0, -40.0])) == pytest.approx(10.0)
    assert path.lateral_error(np.array([3.0, -40.0])) == pytest.approx(-1.0)  # right is negative
    np.testing.assert_allclose(path.pose_at(10.0), [2.0, -40.0, math.pi / 2], atol=1e-12)
    # beyond the ends the tangent is extended
    assert path.project(np.array([2.0, -55.0])) == pytest.approx(-5.0)
    np.testing.assert_allclose(path.pose_at(105.0)[:2], [2.0, 55.0], atol=1e-9)


def test_intersection_routes_match_highway_env_geometry() -> None:
    paths = intersection_paths()
    for name, p in paths.items():
        np.testing.assert_allclose(p.points[0], [2.0, -111.0], err_msg=name)
        assert p.headings[0] == pytest.approx(math.pi / 2)
    right, left, straight = paths["right"], paths["left"], paths["straight"]
    # right: 9 m arc centred (11, -11), exit east along y = -2
    assert right.points[-1, 1] == pytest.approx(-2.0)
    assert right.headings[-1] == pytest.approx(0.0, abs=1e-9)
    arc = right.points[(right.points[:, 1] > -11) & (right.points[:, 0] < 11)]
    np.testing.assert_allclose(np.hypot(arc[:, 0] - 11, arc[:, 1] + 11), 9.0, atol=1e-9)
    # left: 13 m arc centred (-11, -11), exit west along y = +2
    assert left.points[-1, 1] == pytest.approx(2.0)
    assert left.headings[-1] == pytest.approx(math.pi, abs=1e-9)
    arc = left.points[(left.points[:, 1] > -11) & (left.points[:, 0] > -11)]
    np.testing.assert_allclose(np.hypot(arc[:, 0] + 11, arc[:, 1] + 11), 13.0, atol=1e-9)
    # arc length: approach + quarter circle (polyline chords, spacing 0.5 m) + exit
    assert left.length == pytest.approx(100 + 13 * math.pi / 2 + 100, rel=1e-3)
    assert straight.length == pytest.approx(100 + 22 + 100)
    # y-down (highway-env screen frame) mirrors y
    hw = intersection_paths(y_down=True)["right"]
    np.testing.assert_allclose(hw.points, right.points * [1, -1])


def test_custom_geometry_is_used() -> None:
    p = intersection_paths(lane_width=3.5, right_turn_radius=6.0, approach_length=20.0)["right"]
    np.testing.assert_allclose(p.points[0], [1.75, -(6.0 + 1.75) - 20.0])
    assert p.points[-1, 1] == pytest.approx(-1.75)


def test_bad_paths_are_rejected() -> None:
    with pytest.raises(InputError, match="at least 2 points"):
        ReferencePath(np.zeros((1, 2)))
    with pytest.raises(InputError, match="distinct"):
        ReferencePath(np.zeros((3, 2)))
    with pytest.raises(InputError, match="non-finite"):
        ReferencePath(np.array([[0.0, 0.0], [np.nan, 1.0]]))
