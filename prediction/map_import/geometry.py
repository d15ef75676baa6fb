"""Planar geometry helpers of the map importers (numpy and scipy only).

All coordinates are metric ``(x, y)`` [m] in one local frame; polylines are arrays of shape
``(N, 2)``, rings (polygon outlines) are ``(N, 2)`` without the closing point repeated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def douglas_peucker(xy: np.ndarray, tol: float) -> np.ndarray:
    """Simplify a polyline with the Douglas-Peucker algorithm.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
        Vertices [m].
    tol : float
        Largest allowed distance [m] of a dropped vertex from the kept chord segment.

    Returns
    -------
    ndarray, shape (M, 2)
        The kept vertices (first and last always kept), ``M <= N``.
    """
    xy = np.asarray(xy, float)
    return xy[douglas_peucker_indices(xy, tol)] if len(xy) > 2 else xy.copy()


def douglas_peucker_indices(xy: np.ndarray, tol: float) -> np.ndarray:
    """Indices (sorted) of the vertices :func:`douglas_peucker` keeps; first and last always."""
    n = len(xy)
    keep = np.zeros(n, bool)
    keep[[0, n - 1]] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        dist = point_segment_distance(xy[i + 1 : j], xy[i], xy[j])
        k = int(np.argmax(dist))
        if dist[k] > tol:
            m = i + 1 + k
            keep[m] = True
            stack += [(i, m), (m, j)]
    return np.flatnonzero(keep)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances [m] of points ``p`` (K, 2) to the segment from ``a`` to ``b`` (each (2,))."""
    p = np.atleast_2d(np.asarray(p, float))
    ab = np.asarray(b, float) - a
    c2 = float(ab @ ab)
    t = np.clip((p - a) @ ab / c2, 0.0, 1.0) if c2 > 1e-18 else np.zeros(len(p))
    return np.hypot(*(p - a - t[:, None] * ab).T)


def points_segments_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances [m] and segment parameters of points to many segments.

    Parameters
    ----------
    p : ndarray, shape (K, 2)
        Query points [m].
    a, b : ndarray, shape (S, 2)
        Segment start and end points [m].

    Returns
    -------
    dist : ndarray, shape (K, S)
        Distance of every point to every segment [m].
    t : ndarray, shape (K, S)
        Parameter in [0, 1] of the closest point along each segment.
    """
    p = np.atleast_2d(np.asarray(p, float))
    ab = b - a
    c2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    d = p[:, None, :] - a[None]
    t = np.clip(np.einsum("ksj,sj->ks", d, ab) / c2, 0.0, 1.0)
    diff = d - t[..., None] * ab[None]
    return np.hypot(diff[..., 0], diff[..., 1]), t


def polyline_length(xy: np.ndarray) -> float:
    """Length [m] of a polyline ``(N, 2)``."""
    xy = np.asarray(xy, float)
    return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0


def resample(xy: np.ndarray, spacing: float, *, closed: bool = False) -> np.ndarray:
    """Points every ``spacing`` [m] along a polyline (or ring when ``closed``), vertices included.

    Returns
    -------
    ndarray, shape (M, 2)
        The original vertices with extra points inserted so no gap exceeds ``spacing``.
    """
    xy = np.asarray(xy, float)
    if closed:
        xy = np.vstack([xy, xy[:1]])
    out = [xy[:1]]
    for a, b in zip(xy[:-1], xy[1:], strict=True):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / spacing)))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    pts = np.vstack(out)
    return pts[:-1] if closed else pts


def offset_polyline(xy: np.ndarray, distance: float) -> np.ndarray:
    """Parallel polyline at ``distance`` [m] to the left (negative: right) of the direction of
    travel, with mitred joins (the mitre is limited to 3 x ``distance`` at sharp turns)."""
    xy = np.asarray(xy, float)
    seg = np.diff(xy, axis=0)
    seg /= np.maximum(np.hypot(*seg.T), 1e-12)[:, None]
    normals = np.column_stack([-seg[:, 1], seg[:, 0]])
    vn = np.vstack([normals[:1], normals[:-1] + normals[1:], normals[-1:]])
    vn /= np.maximum(np.hypot(*vn.T), 1e-12)[:, None]
    # mitre factor 1 / cos(half turn angle), limited so a hairpin does not shoot away
    ref = np.vstack([normals[:1], normals])
    cos_half = np.clip(np.einsum("ij,ij->i", vn, ref), 1.0 / 3.0, 1.0)
    return xy + vn * (distance / cos_half)[:, None]


def polygon_area(ring: np.ndarray) -> float:
    """Unsigned area [m^2] of a ring (shoelace formula)."""
    x, y = np.asarray(ring, float).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def points_in_polygon(p: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Boolean mask, shape (K,), of the points ``p`` (K, 2) inside the ring (even-odd rule)."""
    p = np.atleast_2d(np.asarray(p, float))
    ring = np.asarray(ring, float)
    x0, y0 = ring.T
    x1, y1 = np.roll(ring, -1, axis=0).T
    px, py = p[:, :1], p[:, 1:]
    straddle = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    return (np.count_nonzero(straddle & (px < xc), axis=1) % 2) == 1


@dataclass(frozen=True)
class AxisBox:
    """Principal-axis box of a point set.

    Attributes
    ----------
    centre : ndarray, shape (2,)
        Centre of the box [m].
    axis : ndarray, shape (2,)
        Unit vector along the long side.
    length, breadth : float
        Extent along and across ``axis`` [m], ``length >= breadth``.
    """

    centre: np.ndarray
    axis: np.ndarray
    length: float
    breadth: float

    @property
    def ends(self) -> tuple[np.ndarray, np.ndarray]:
        """The two ends of the box's long centre line [m]."""
        half = 0.5 * self.length * self.axis
        return self.centre - half, self.centre + half


def axis_box(points: np.ndarray) -> AxisBox:
    """Box aligned with the principal axis (largest variance) of ``points`` (N, 2) [m]."""
    pts = np.asarray(points, float)
    mean = pts.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((pts - mean).T) + 1e-12 * np.eye(2))
    u = vecs[:, 1]
    u = u if (u[0], u[1]) >= (0.0, 0.0) else -u
    v = np.array([-u[1], u[0]])
    su, sv = (pts - mean) @ u, (pts - mean) @ v
    centre = mean + u * 0.5 * (su.min() + su.max()) + v * 0.5 * (sv.min() + sv.max())
    return AxisBox(centre, u, float(np.ptp(su)), float(np.ptp(sv)))
