"""Reference paths as polylines with arc length, and the 4-way intersection's three routes.

The intersection helper uses a y-up world frame with the origin at the intersection centre,
driving on the right, the ego approaching from the south (``y < 0``) heading north (``+y``).
highway-env's ``intersection-v0`` uses the same layout in a y-down (screen) frame: pass
``y_down=True`` to get its coordinates (``y_hw = -y``, headings negated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from prediction.errors import InputError, ParameterError
from prediction.validation import check_finite, check_positive, check_shape


@dataclass(frozen=True)
class ReferencePath:
    """A polyline reference path.

    Attributes
    ----------
    points : ndarray, shape (P, 2)
        Vertices [m], at least two, consecutive ones distinct.
    speed : float
        Reference speed along the path [m/s].
    name : str
    """

    points: np.ndarray
    speed: float = 8.0
    name: str = "path"
    s: np.ndarray = field(init=False, repr=False)
    headings: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = check_finite("points", check_shape("points", self.points, (None, 2)))
        if pts.shape[0] < 2:
            raise InputError(f"a ReferencePath needs at least 2 points, got {pts.shape[0]}")
        seg = np.diff(pts, axis=0)
        ds = np.hypot(seg[:, 0], seg[:, 1])
        if np.any(ds <= 1e-9):
            raise InputError(
                f"ReferencePath points must be distinct, segment {int(np.argmin(ds))} has length 0"
            )
        check_positive("speed", self.speed, allow_zero=True)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "s", np.concatenate([[0.0], np.cumsum(ds)]))
        object.__setattr__(self, "headings", np.unwrap(np.arctan2(seg[:, 1], seg[:, 0])))

    @property
    def length(self) -> float:
        """Total arc length [m]."""
        return float(self.s[-1])

    def pose_at(self, s: np.ndarray | float) -> np.ndarray:
        """Poses ``(..., 3)`` ``[x, y, psi]`` at arc lengths ``s`` [m], clamped to the path.

        Beyond the ends the path is extended along its end tangent (for look-ahead).
        """
        s = np.asarray(s, dtype=float)
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.headings) - 1)
        psi = self.headings[i]
        t = s - self.s[i]
        x = self.points[i, 0] + t * np.cos(psi)
        y = self.points[i, 1] + t * np.sin(psi)
        return np.stack([x, y, psi], axis=-1)

    def project(self, p: np.ndarray, s_hint: np.ndarray | None = None, window: float = 15.0) -> np.ndarray:
        """Arc length [m] of the closest path point to each point ``p`` ``(..., 2)``.

        With ``s_hint`` only segments within ``window`` [m] of the hint are searched, which
        keeps the projection on the right branch where the path comes back near itself.
        """
        p = np.asarray(p, dtype=float)
        flat = p.reshape(-1, 2)
        a = self.points[:-1]
        seg = self.points[1:] - a
        L2 = np.einsum("ij,ij->i", seg, seg)
        rel = flat[:, None, :] - a[None]
        t = np.clip(np.einsum("kij,ij->ki", rel, seg) / L2, 0.0, 1.0)
        d2 = np.sum((rel - t[..., None] * seg[None]) ** 2, axis=-1)
        s_cand = self.s[:-1][None] + t * np.sqrt(L2)[None]
        # beyond the ends: extend along the end tangents
        first, last = self._beyond_ends(flat)
        if s_hint is not None:
            hint = np.broadcast_to(np.asarray(s_hint, float), p.shape[:-1]).reshape(-1)
            far = (self.s[1:][None] < hint[:, None] - window) | (
                self.s[:-1][None] > hint[:, None] + window
            )
            d2 = np.where(far, np.inf, d2)
        i = np.argmin(d2, axis=1)
        s_out = s_cand[np.arange(len(flat)), i]
        s_out = np.where(first < 0, first, s_out)
        s_out = np.where(last > self.length, last, s_out)
        return s_out.reshape(p.shape[:-1])

    def _beyond_ends(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c0, s0 = math.cos(self.headings[0]), math.sin(self.headings[0])
        c1, s1 = math.cos(self.headings[-1]), math.sin(self.headings[-1])
        first = (flat[:, 0] - self.points[0, 0]) * c0 + (flat[:, 1] - self.points[0, 1]) * s0
        last = self.length + (flat[:, 0] - self.points[-1, 0]) * c1 + (
            flat[:, 1] - self.points[-1, 1]
        ) * s1
        return first, last

    def lateral_error(self, p: np.ndarray) -> np.ndarray:
        """Signed lateral offset [m] of points ``(..., 2)`` from the path (left positive)."""
        s = self.project(p)
        pose = self.pose_at(s)
        d = np.asarray(p, float) - pose[..., :2]
        return -np.sin(pose[..., 2]) * d[..., 0] + np.cos(pose[..., 2]) * d[..., 1]


def straight_path(
    start: tuple[float, float], heading: float, length: float, *, speed: float = 8.0
) -> ReferencePath:
    """A straight path from ``start`` [m] along ``heading`` [rad] for ``length`` [m]."""
    check_positive("length", length)
    x0, y0 = start
    end = (x0 + length * math.cos(heading), y0 + length * math.sin(heading))
    return ReferencePath(np.array([start, end], dtype=float), speed=speed, name="straight")


def _arc(center: np.ndarray, radius: float, a0: float, a1: float, spacing: float) -> np.ndarray:
    n = max(int(math.ceil(abs(a1 - a0) * radius / spacing)), 2)
    ang = np.linspace(a0, a1, n + 1)
    return center + radius * np.stack([np.cos(ang), np.sin(ang)], axis=-1)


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
        ("lane_width", lane_width), ("right_turn_radius", right_turn_radius),
        ("left_turn_radius", left_turn_radius), ("approach_length", approach_length),
        ("exit_length", exit_length), ("spacing", spacing),
    ):
        check_positive(name, val)
    half = 0.5 * lane_width
    outer_r = right_turn_radius + half
    if right_turn_radius <= half:
        raise ParameterError(
            f"right_turn_radius must exceed lane_width / 2 = {half} m, got {right_turn_radius}"
        )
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
    out = {}
    for name, pts in routes.items():
        if y_down:
            pts = pts * np.array([1.0, -1.0])
        out[name] = ReferencePath(pts, speed=speed, name=name)
    return out
