"""Reference paths as polylines with arc length, projection and per-segment constants.

The routes of a particular road layout (the highway-env intersection's three) are built by the
scenarios (:func:`scenarios.routes.intersection_paths`) from these paths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner import _kernels
from planner._kernels import COS, SIN
from prediction.errors import InputError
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
    s : ndarray, shape (P,)
        Arc length [m] at each vertex.
    headings : ndarray, shape (P - 1,)
        Segment headings [rad], unwrapped.
    geo : ndarray, shape (P - 1, 11)
        Per-segment constants of the projections (columns
        :data:`planner._kernels.GEO_COLUMNS`).
    ends : ndarray, shape (9,)
        The extensions beyond the ends (:data:`planner._kernels.END_FIELDS`).
    """

    points: np.ndarray
    speed: float = 8.0
    name: str = "path"
    s: np.ndarray = field(init=False, repr=False)
    headings: np.ndarray = field(init=False, repr=False)
    geo: np.ndarray = field(init=False, repr=False, compare=False)
    ends: np.ndarray = field(init=False, repr=False, compare=False)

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
        s = np.concatenate([[0.0], np.cumsum(ds)])
        headings = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        l2 = np.einsum("ij,ij->i", seg, seg)
        geo = np.column_stack(
            [pts[:-1], seg, l2, np.sqrt(l2), s[:-1], s[1:], np.cos(headings), np.sin(headings), headings]
        )
        ends = np.array(
            [
                math.cos(headings[0]),
                math.sin(headings[0]),
                math.cos(headings[-1]),
                math.sin(headings[-1]),
                s[-1],
                *pts[0],
                *pts[-1],
            ]
        )
        for name, value in (("points", pts), ("s", s), ("headings", headings), ("geo", geo), ("ends", ends)):
            object.__setattr__(self, name, value)

    @property
    def length(self) -> float:
        """Total arc length [m]."""
        return float(self.s[-1])

    def segment_index(self, s: np.ndarray | float) -> np.ndarray:
        """Index of the segment holding each arc length ``s`` [m] (the end ones beyond)."""
        i = np.searchsorted(self.s, s, side="right") - 1
        return np.minimum(np.maximum(i, 0), len(self.headings) - 1)

    def pose_at(self, s: np.ndarray | float) -> np.ndarray:
        """Poses ``(..., 3)`` ``[x, y, psi]`` at arc lengths ``s`` [m], clamped to the path.

        Beyond the ends the path is extended along its end tangent (for look-ahead).
        """
        x, y, i = self.position_at(np.asarray(s, dtype=float))
        return np.stack([x, y, self.headings[i]], axis=-1)

    def position_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position ``x, y`` [m] at arc lengths ``s`` [m] (an array) and the index of the
        segment of each (see :meth:`pose_at`)."""
        i = self.segment_index(s)
        t = s - self.s[i]
        return self.points[i, 0] + t * self.geo[i, COS], self.points[i, 1] + t * self.geo[i, SIN], i

    def project(
        self, p: np.ndarray, s_hint: np.ndarray | float | None = None, window: float = 15.0
    ) -> np.ndarray:
        """Arc length [m] of the closest path point to each point ``p`` ``(..., 2)``.

        With ``s_hint`` only segments within ``window`` [m] of the hint are searched, which
        keeps the projection on the right branch where the path comes back near itself.
        Beyond the ends, the projection on the end tangent (below 0 or above the length).
        """
        p = np.asarray(p, dtype=float)
        flat = np.ascontiguousarray(p.reshape(-1, 2))
        if s_hint is None:
            hints = np.zeros(1)
        elif np.ndim(s_hint) == 0:
            hints = np.array([float(s_hint)])
        else:
            hints = np.ascontiguousarray(np.broadcast_to(np.asarray(s_hint, float), p.shape[:-1]).ravel())
        out = np.empty(flat.shape[0])
        _kernels.project_points(flat, self.geo, self.ends, hints, float(window), s_hint is not None, out)
        return out.reshape(p.shape[:-1])

    def lateral_error(self, p: np.ndarray) -> np.ndarray:
        """Signed lateral offset [m] of points ``(..., 2)`` from the path (left positive)."""
        p = np.asarray(p, dtype=float)
        flat = np.ascontiguousarray(p.reshape(-1, 2))
        out = np.empty(flat.shape[0])
        _kernels.lateral_offsets(flat, self.geo, self.ends, out)
        return out.reshape(p.shape[:-1])

    def project_point(self, xy: np.ndarray, s_hint: float | None = None, window: float = 15.0) -> float:
        """:meth:`project` of one point ``xy`` ``(2,)`` [m] (no arrays made)."""
        x, y = float(xy[0]), float(xy[1])
        if s_hint is None:
            return float(
                _kernels.arc_length(x, y, self.geo, self.ends, 0, len(self.headings), 0.0, 0.0, False)
            )
        h = float(s_hint)
        return float(
            _kernels.arc_length(
                x, y, self.geo, self.ends, 0, len(self.headings), h - window, h + window, True
            )
        )

    def window_segments(self, s_hint: float, window: float) -> tuple[int, int]:
        """Segments ``i0 .. i1 - 1`` within ``window`` [m] of the arc length ``s_hint`` [m]
        (a projection searching only them gives :meth:`project`'s result; all for a NaN
        hint; the first one alone when none is, as :meth:`project`'s search falls back to
        it)."""
        h = float(s_hint)
        i0, i1 = _kernels.window_segments(self.geo, h - window, h + window)
        return int(i0), int(i1)


def straight_path(
    start: tuple[float, float], heading: float, length: float, *, speed: float = 8.0
) -> ReferencePath:
    """A straight path from ``start`` [m] along ``heading`` [rad] for ``length`` [m]."""
    check_positive("length", length)
    x0, y0 = start
    end = (x0 + length * math.cos(heading), y0 + length * math.sin(heading))
    return ReferencePath(np.array([start, end], dtype=float), speed=speed, name="straight")
