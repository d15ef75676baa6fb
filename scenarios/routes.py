"""The ego's three routes through highway-env's 4-way intersection, as planner reference paths.

The routes use a y-up world frame with the origin at the intersection centre, driving on the
right, the ego approaching from the south (``y < 0``) heading north (``+y``). highway-env's
``intersection-v0`` uses the same layout in a y-down (screen) frame: pass ``y_down=True`` to get
its coordinates (``y_hw = -y``, headings negated).
"""

from __future__ import annotations

import math

import numpy as np

from planner import ReferencePath
from prediction.errors import ParameterError
from prediction.validation import check_positive


def _arc(center: np.ndarray, radius: float, a0: float, a1: float, spacing: float) -> np.ndarray:
    n = max(int(math.ceil(abs(a1 - a0) * radius / spacing)), 2)
    ang = np.linspace(a0, a1, n + 1)
    return center + radius * np.stack([np.cos(ang), np.sin(ang)], axis=-1)


def _route_points(
    half: float,
    right_turn_radius: float,
    left_turn_radius: float,
    approach_length: float,
    exit_length: float,
    spacing: float,
) -> dict[str, np.ndarray]:
    """Vertices [m] of the three routes (see :func:`intersection_paths`; ``half`` is half the
    lane width)."""
    outer_r = right_turn_radius + half
    # the approach ends where the right turn starts (box edge of highway-env)
    y_in = -outer_r
    approach = np.array([[half, y_in - approach_length], [half, y_in]])
    routes: dict[str, np.ndarray] = {}
    # straight: through the box, then the exit north
    routes["straight"] = np.vstack([approach, [[half, -y_in + exit_length]]])
    # right: arc centred (outer_r, -outer_r) from angle pi to pi/2 (clockwise), exit east at y=-half
    arc = _arc(np.array([outer_r, -outer_r]), right_turn_radius, math.pi, math.pi / 2, spacing)
    routes["right"] = np.vstack([approach, arc[1:], [[outer_r + exit_length, -half]]])
    # left: the arc starts where the approach ends (y_in) if the radii match highway-env's
    # layout; centre (-outer_l, y_in), from angle 0 to pi/2 (counter-clockwise), exit west at y=+half
    centre = np.array([half - left_turn_radius, y_in])
    arc = _arc(centre, left_turn_radius, 0.0, math.pi / 2, spacing)
    end = arc[-1]
    routes["left"] = np.vstack([approach, arc[1:], [[end[0] - exit_length, end[1]]]])
    return routes


def intersection_paths(
    *,
    lane_width: float = 4.0,
    right_turn_radius: float = 9.0,
    left_turn_radius: float = 13.0,
    approach_length: float = 100.0,
    exit_length: float = 100.0,
    speed: float = 8.0,
    spacing: float = 0.5,
    y_down: bool = False,
) -> dict[str, ReferencePath]:
    """The ego's three routes through a 4-way intersection: ``straight``, ``left``, ``right``.

    Defaults are highway-env's ``intersection-v0``: 4 m lanes, one per direction, right-turn
    radius 9 m, left-turn 13 m (``right + lane_width``), the box edge at
    ``outer = right_turn_radius + lane_width / 2 = 11 m`` from the centre, 100 m approaches.

    Parameters
    ----------
    lane_width : float
        Lane width [m]; the ego's lane centre is at ``x = +lane_width / 2`` (drive on the right).
    right_turn_radius, left_turn_radius : float
        Turn radii [m] of the lane centre lines, tangent to the approach and exit lanes.
    approach_length, exit_length : float
        Lengths [m] of the straight approach (south) and exit segments beyond the box.
    speed : float
        Reference speed [m/s] stored on the paths.
    spacing : float
        Vertex spacing of the arcs [m].
    y_down : bool
        Return coordinates in highway-env's y-down frame.
    """
    for name, val in (
        ("lane_width", lane_width),
        ("right_turn_radius", right_turn_radius),
        ("left_turn_radius", left_turn_radius),
        ("approach_length", approach_length),
        ("exit_length", exit_length),
        ("spacing", spacing),
    ):
        check_positive(name, val)
    half = 0.5 * lane_width
    if right_turn_radius <= half:
        raise ParameterError(
            f"right_turn_radius must exceed lane_width / 2 = {half} m, got {right_turn_radius}"
        )
    routes = _route_points(half, right_turn_radius, left_turn_radius, approach_length, exit_length, spacing)
    out = {}
    for name, pts in routes.items():
        if y_down:
            pts = pts * np.array([1.0, -1.0])
        out[name] = ReferencePath(pts, speed=speed, name=name)
    return out
