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

Frame: y-up world frame, origin at the intersection centre, the ego approaching from the south
on the lane centre ``x = +2`` heading north (``+y``). highway-env uses the mirrored y-down
frame; :mod:`scenarios.env` converts at its boundary (``y_hw = -y``, ``psi_hw = -psi``,
``delta_hw = -delta``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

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
