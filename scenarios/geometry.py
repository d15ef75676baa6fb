"""One geometry definition for the simulated intersection: road, walk graph and ego routes.

highway-env's ``intersection-v0`` has 4 m lanes (one per direction), right-turn radius 9 m,
left-turn radius 13 m and the turning box ``[-11, 11]^2``. Its right-turn lane passes within
4.6 m of the centre along the diagonal, so sidewalks at the kerb of an 8 m road (corner
squares ``[4, 6.5]^2``) would lie under the turning cars. The scenarios therefore use a 12 m
kerb-to-kerb carriageway (the two 4 m lanes plus a
2 m shoulder on each side, drawn as asphalt): the corner squares ``[6, 8.5]^2`` clear the
right-turn lane (its inner edge is 7 m from the turn centre ``(11, 11)``; the corner square's
nearest point is 7.07 m away) and the zebra crossings lie on the straight arms just outside the
turning box.

The ego car's body is the ``length x width`` rectangle of :data:`EGO_VEHICLE` (highway-env's
``Vehicle``, 5 x 2 m) centred on its position: :func:`body_corners` and :func:`body_clearance`
are the one definition the closed loop's clearance, the drawings and the yield reference use.

Frame: y-up world frame, origin at the intersection centre, the ego approaching from the south
on the lane centre ``x = +2`` heading north (``+y``). highway-env uses the mirrored y-down
frame; :mod:`scenarios.env` converts at its boundary (``y_hw = -y``, ``psi_hw = -psi``,
``delta_hw = -delta``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from planner.vehicle import VehicleParams
from prediction.graph import WalkGraph
from prediction.maps import HIGHWAY_GEOMETRY, IntersectionGeometry, four_way_intersection

LANE_WIDTH = 4.0
"""highway-env's lane width [m]."""
RIGHT_TURN_RADIUS = 9.0
"""Right-turn radius of the lane centre line [m] (highway-env: ``lane_width + 5``)."""
LEFT_TURN_RADIUS = 13.0
"""Left-turn radius of the lane centre line [m] (highway-env: right radius + lane width)."""
BOX_HALF = RIGHT_TURN_RADIUS + LANE_WIDTH / 2
"""Half size of the turning box [m]; the approaches end at ``|y| = 11``."""
ACCESS_LENGTH = 100.0
"""Length of highway-env's approach and exit lanes beyond the box [m]."""

SCENARIO_GEOMETRY = HIGHWAY_GEOMETRY
"""Walk-graph geometry of the simulated intersection: kerbs at +-6 m, sidewalk centre lines at
+-7.25 m, zebra crossings centred 12.75 m from the centre (spanning 11.25-14.25 m)."""


@dataclass(frozen=True)
class RoadLayout:
    """Drawing and clearance data derived from :data:`SCENARIO_GEOMETRY` (all in [m]).

    Attributes
    ----------
    kerb : float
        Half carriageway width (kerb line ``|x| = kerb`` on the north-south road).
    lane_width : float
    box_half : float
        Half size of the turning box.
    crosswalk_center : float
        Distance of each zebra crossing's centre line from the intersection centre.
    crosswalk_width : float
    sidewalk_width : float
    arm_length : float
        Extent of the drawn arms from the centre.
    """

    kerb: float
    lane_width: float
    box_half: float
    crosswalk_center: float
    crosswalk_width: float
    sidewalk_width: float
    arm_length: float


def road_layout(geometry: IntersectionGeometry = SCENARIO_GEOMETRY) -> RoadLayout:
    """The :class:`RoadLayout` of a geometry."""
    return RoadLayout(
        kerb=geometry.kerb,
        lane_width=LANE_WIDTH,
        box_half=BOX_HALF,
        crosswalk_center=geometry.corner + geometry.crosswalk_offset,
        crosswalk_width=geometry.crosswalk_width,
        sidewalk_width=geometry.sidewalk_width,
        arm_length=geometry.arm_length,
    )


@lru_cache(maxsize=4)
def walk_graph(geometry: IntersectionGeometry = SCENARIO_GEOMETRY) -> WalkGraph:
    """The walk graph of the simulated intersection (cached; graphs are immutable)."""
    return four_way_intersection(geometry, name="pedmpc_intersection")


EGO_VEHICLE = VehicleParams()
"""The simulated ego car: ``planner.VehicleParams`` defaults, i.e. highway-env's ``Vehicle``
(body ``LENGTH x WIDTH`` = 5 x 2 m, axles at half the length)."""


def body_corners(poses: np.ndarray, vehicle: VehicleParams = EGO_VEHICLE) -> np.ndarray:
    """Corners of the body rectangle at poses ``(..., >= 3)`` ``[x, y, psi, ...]``.

    Parameters
    ----------
    poses : ndarray, shape (..., k), k >= 3
        Centre [m] and heading [rad] (further columns, e.g. the speed, are ignored).
    vehicle : VehicleParams
        Its ``length`` and ``width`` [m] give the rectangle.

    Returns
    -------
    ndarray, shape (..., 4, 2)
        Front-left, rear-left, rear-right, front-right corners [m] (boundary order).
    """
    p = np.asarray(poses, float)
    lon = 0.5 * vehicle.length * np.array([1.0, -1.0, -1.0, 1.0])
    lat = 0.5 * vehicle.width * np.array([1.0, 1.0, -1.0, -1.0])
    c, s = np.cos(p[..., 2:3]), np.sin(p[..., 2:3])
    x = p[..., 0:1] + c * lon - s * lat
    y = p[..., 1:2] + s * lon + c * lat
    return np.stack([x, y], axis=-1)


def body_clearance(
    pose: np.ndarray, points: np.ndarray, radii: np.ndarray, vehicle: VehicleParams = EGO_VEHICLE
) -> np.ndarray:
    """Distance [m] from the body rectangle at ``pose`` to discs.

    Parameters
    ----------
    pose : ndarray, shape (>= 3,)
        ``[x, y, psi, ...]`` [m, m, rad].
    points : ndarray, shape (n, 2)
        Disc centres [m].
    radii : ndarray, shape (n,)
        Disc radii [m].
    vehicle : VehicleParams
        Its ``length`` and ``width`` [m] give the rectangle.

    Returns
    -------
    ndarray, shape (n,)
        Euclidean distance between the rectangle and each disc, negative when they overlap
        (minus the penetration depth of the centre, less the radius).
    """
    if len(points) == 0:
        return np.zeros(0)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = points - pose[:2]
    lon = np.abs(c * d[:, 0] + s * d[:, 1]) - vehicle.length / 2
    lat = np.abs(-s * d[:, 0] + c * d[:, 1]) - vehicle.width / 2
    outside = np.hypot(np.maximum(lon, 0), np.maximum(lat, 0))
    inside = np.minimum(np.maximum(lon, lat), 0.0)
    return outside + inside - radii
