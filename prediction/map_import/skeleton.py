"""Centre lines of walkway areas: an approximate medial axis (skeleton) of a polygon.

The boundary is sampled densely; the Voronoi vertices of the samples that lie inside the
polygon approximate its medial axis, and each vertex's distance to the nearest sample is the
local half width (clearance). Short side branches that only run into corners (shorter than
``prune_factor`` times the clearance where they leave the main line) are pruned; the remaining
tree is cut into polylines between junctions and ends, and each free end is extended by its
clearance so the line reaches the area's short edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import QhullError, Voronoi, cKDTree

from prediction.map_import.geometry import axis_box, points_in_polygon, polygon_area, resample


@dataclass(frozen=True)
class SkeletonLine:
    """One centre line of an area.

    Attributes
    ----------
    points : ndarray, shape (N, 2)
        Vertices [m].
    width : float
        Twice the lower quartile of the clearance along the line [m]: the area's width where
        it is a strip, conservative where the line crosses a wider plaza.
    """

    points: np.ndarray
    width: float


def _clean_ring(ring: np.ndarray) -> np.ndarray:
    """The ring without its closing point and without repeated points."""
    ring = np.asarray(ring, float)[:, :2]
    if len(ring) > 1 and np.allclose(ring[0], ring[-1]):
        ring = ring[:-1]
    step = np.hypot(*(np.roll(ring, -1, axis=0) - ring).T)
    return ring[step > 1e-6]


def _graph(vor: Voronoi, ring: np.ndarray) -> tuple[dict[int, set[int]], np.ndarray]:
    """Adjacency of the Voronoi vertices inside the ring, and the inside mask."""
    inside = points_in_polygon(vor.vertices, ring)
    adj: dict[int, set[int]] = {}
    for a, b in vor.ridge_vertices:
        if a >= 0 and b >= 0 and inside[a] and inside[b]:
            adj.setdefault(a, set()).add(b)
            adj.setdefault(b, set()).add(a)
    return adj, inside


def _walk(adj: dict[int, set[int]], start: int, nxt: int) -> list[int]:
    """Vertices from ``start`` through ``nxt`` until a vertex whose degree is not 2."""
    chain = [start, nxt]
    while len(adj[chain[-1]]) == 2:
        a, b = adj[chain[-1]]
        step = a if a != chain[-2] else b
        if step == chain[0]:  # a closed loop
            break
        chain.append(step)
    return chain


def _chain_length(xy: np.ndarray, chain: list[int]) -> float:
    """Length [m] of a vertex chain."""
    return float(np.hypot(*np.diff(xy[chain], axis=0).T).sum())


def _prune(
    adj: dict[int, set[int]], xy: np.ndarray, clearance: np.ndarray, prune_factor: float, slack: float
) -> None:
    """Remove, in place and repeatedly, leaf branches shorter than ``prune_factor`` times the
    clearance [m] at the junction they leave (plus ``slack`` [m])."""
    while True:
        doomed: set[int] = set()
        for leaf in sorted(v for v, nb in adj.items() if len(nb) == 1):
            chain = _walk(adj, leaf, next(iter(adj[leaf])))
            junction = chain[-1]
            if len(adj[junction]) >= 3 and (
                _chain_length(xy, chain) < prune_factor * clearance[junction] + slack
            ):
                doomed.update(chain[:-1])
        if not doomed:
            return
        for v in doomed:
            for nb in adj.pop(v):
                if nb in adj:
                    adj[nb].discard(v)


def _chains(adj: dict[int, set[int]]) -> list[list[int]]:
    """The tree cut into vertex chains between vertices of degree other than 2."""
    out: list[list[int]] = []
    seen: set[tuple[int, int]] = set()
    ends = sorted(v for v, nb in adj.items() if len(nb) != 2)
    for v in ends:
        for nb in sorted(adj[v]):
            if (v, nb) in seen:
                continue
            chain = _walk(adj, v, nb)
            seen.add((v, nb))
            seen.add((chain[-1], chain[-2]))
            out.append(chain)
    return out


def _extend(points: np.ndarray, r_start: float, r_end: float, grow_start: bool, grow_end: bool) -> np.ndarray:
    """Extend the free ends of a polyline along its end directions by the end clearances."""
    pts = points.copy()
    for flag, idx, r, sign in ((grow_start, 0, r_start, -1), (grow_end, -1, r_end, 1)):
        if not flag or len(pts) < 2:
            continue
        end = pts[idx]
        back = pts[::-1] if sign > 0 else pts
        d = np.hypot(*(back - end).T)
        ref = back[int(np.argmax(d >= min(r, d.max())))]
        u = end - ref
        n = np.hypot(*u)
        if n > 1e-9:
            new = end + u / n * r
            pts = np.vstack([pts, new]) if sign > 0 else np.vstack([new, pts])
    return pts


def polygon_skeleton(
    ring: np.ndarray, *, spacing: float = 0.25, prune_factor: float = 2.0, min_length: float = 1.0
) -> list[SkeletonLine]:
    """Centre lines of a polygon (approximate medial axis).

    Parameters
    ----------
    ring : ndarray, shape (N, 2)
        Outline [m] (closing point optional).
    spacing : float
        Boundary sampling step [m]; the skeleton is accurate to about this.
    prune_factor : float
        Side branches shorter than this times the clearance at their junction are removed.
    min_length : float
        When the pruned skeleton is shorter than this [m] (square-ish areas), the principal
        axis of the polygon is used instead, end to end, width = area / length.

    Returns
    -------
    list of SkeletonLine
        At least one line for a polygon with positive area, empty for a degenerate one.
    """
    ring = _clean_ring(ring)
    if len(ring) < 3 or polygon_area(ring) < 1e-6:
        return []
    samples = resample(ring, spacing, closed=True)
    try:
        vor = Voronoi(samples)
    except QhullError:
        return _axis_line(ring)
    adj, _ = _graph(vor, ring)
    xy = vor.vertices
    clearance = cKDTree(samples).query(xy)[0]
    _prune(adj, xy, clearance, prune_factor, spacing)
    lines = []
    for chain in _chains(adj):
        pts = _extend(
            xy[chain],
            clearance[chain[0]],
            clearance[chain[-1]],
            len(adj[chain[0]]) == 1,
            len(adj[chain[-1]]) == 1,
        )
        lines.append(SkeletonLine(pts, float(2.0 * np.percentile(clearance[chain], 25))))
    if sum(float(np.hypot(*np.diff(s.points, axis=0).T).sum()) for s in lines) < min_length:
        return _axis_line(ring)
    return lines


def _axis_line(ring: np.ndarray) -> list[SkeletonLine]:
    """One line along the principal axis, end to end, width = area / length."""
    box = axis_box(ring)
    if box.length < 1e-6:
        return []
    width = min(box.breadth, polygon_area(ring) / box.length)
    return [SkeletonLine(np.array(box.ends), float(width))]
