"""Learn a walk graph from pedestrian tracks alone (no map, no image).

The graph is made of the dominant straight *desire lines* of the tracks:

1. **Pieces.** Every track is cut into runs of moving samples (speed >= ``min_speed``); each run
   is simplified with Douglas-Peucker (tolerance ``simplify_tol``) into near-straight pieces.
   Pieces shorter than ``min_piece`` are ignored for the geometry.
2. **Lines.** A deterministic sequential consensus: each of the longest pieces proposes its line;
   a piece supports a line when its direction agrees within ``angle_tol`` (either way) and both
   its end points lie within ``cell`` of the line. The line with the most supporting moving
   samples is refitted (total least squares on those samples), its pieces are taken out, and the
   search repeats until a line would explain less than ``min_support`` of the moving samples or
   ``max_lines`` are found. The lines are polished (pieces reassigned to the nearest line,
   refitted, twice); parallel lines whose strips touch are merged (closest pair first, while the
   merged strip stays within ``width_range``); finally every piece goes to its nearest line within
   half the widest strip width, so a strip's samples are all the walking along it.
3. **Strips.** The samples of a line are split at along-track gaps longer than ``2 * cell``; every
   chunk becomes a straight strip from its 2nd to its 98th along-track percentile, with a width of
   2 x the ``width_percentile`` of the samples' absolute lateral offsets (from their median),
   clipped to ``width_range``.
4. **Junctions.** Two strips whose centre lines cross inside both (each may be extended by
   ``cell`` plus the other strip's half width) are split at the crossing; end points and crossings
   closer than ``cell`` are snapped into one node; dangling stubs shorter than their half width
   are dropped. Parts that do not meet are linked to the main part (the one covering the most
   samples) by a connector strip from the closest node to the nearest strip if that gap is at
   most ``max_link``; parts further away are dropped, so the result is always a *connected*
   :class:`~prediction.graph.WalkGraph`.
5. **Directions.** A strip gets a directed edge for each direction walked by at least
   ``min_direction_share`` of the moving samples on it (heading within 45 deg of its axis; the
   busier direction always); ``v_ref`` is their median speed clipped to ``v_ref_range``. Where
   an edge arrives at a junction node with no other strip to leave by, the busiest other strip
   gets the missing outward direction, so the predictor never dead-ends inside the graph.

Everything is deterministic: tracks are sorted by id, line scores are integer sample counts
(exact sums, ties broken by index), there is no randomness. Run time is about 0.3 s for the
1,068 VRU tracks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from prediction.errors import DataError, MapError, ParameterError
from prediction.evaluation.datasets import Track
from prediction.graph import Edge, Node, WalkGraph
from prediction.map_check import map_check
from prediction.map_import.geometry import douglas_peucker_indices

MIN_MOVING_SAMPLES = 50
"""Fewest moving samples :func:`learn_walk_graph` accepts."""
_MAX_CANDIDATES = 1000  # lines proposed per search: those of the longest pieces
_DIRECTION_COS = math.cos(math.radians(45.0))  # a sample walks along a strip within 45 deg


@dataclass(frozen=True)
class LearnParams:
    """Parameters of :func:`learn_walk_graph`.

    Attributes
    ----------
    min_speed : float
        Samples slower than this [m/s] are ignored (standing people define no direction).
    cell : float
        Spatial tolerance [m]: a piece supports a line when both its ends lie within ``cell`` of
        it; strips are cut at along-track gaps above ``2 * cell``; junction points closer than
        ``cell`` are snapped together; a strip may be extended by ``cell`` (plus the other
        strip's half width) to meet a crossing strip.
    simplify_tol : float
        Douglas-Peucker tolerance [m] that cuts tracks into near-straight pieces.
    min_piece : float
        Shortest piece [m] used for the geometry.
    angle_tol : float
        Direction tolerance [deg] of a piece supporting a line (and of merging lines).
    min_support : float
        A line must explain at least this share of the moving samples.
    max_lines : int
        Most straight lines searched for (each can give several strips and edges).
    width_percentile : float
        Strip width = 2 x this percentile [%] of the absolute lateral offsets of its samples.
    width_range : (float, float)
        Clip range of the strip widths [m].
    min_direction_share : float
        An edge direction is emitted when at least this share of the strip's samples walk it.
    v_ref_range : (float, float)
        Clip range of the edges' reference speeds [m/s] (median speed of their samples).
    kind : str
        ``kind`` of every edge (tracks cannot tell a crosswalk from a sidewalk).
    max_link : float
        Parts of the graph that do not meet are linked by a connector strip from a node of one
        to the nearest strip of the other if that gap is at most ``max_link`` [m]; parts
        further from the main part (the one covering the most samples) are dropped.
    """

    min_speed: float = 0.3
    cell: float = 1.5
    simplify_tol: float = 0.4
    min_piece: float = 1.5
    angle_tol: float = 15.0
    min_support: float = 0.01
    max_lines: int = 16
    width_percentile: float = 95.0
    width_range: tuple[float, float] = (1.0, 8.0)
    min_direction_share: float = 0.1
    v_ref_range: tuple[float, float] = (0.5, 2.0)
    kind: str = "sidewalk"
    max_link: float = 8.0

    def check(self) -> LearnParams:
        """Raise :class:`ParameterError` if a parameter is out of range; returns self."""
        for name in ("min_speed", "cell", "simplify_tol", "min_piece", "max_link"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ParameterError(f"{name} must be a positive number, got {getattr(self, name)!r}")
        if not 0 < self.angle_tol < 90:
            raise ParameterError(f"angle_tol must be in (0, 90) deg, got {self.angle_tol!r}")
        if not 0 < self.min_support < 1 or not 0 <= self.min_direction_share < 1:
            raise ParameterError(
                "min_support must be in (0, 1) and min_direction_share in [0, 1), "
                f"got {self.min_support!r} and {self.min_direction_share!r}"
            )
        if self.max_lines < 1 or not 0 < self.width_percentile <= 100:
            raise ParameterError(
                f"max_lines must be >= 1 and width_percentile in (0, 100], got "
                f"{self.max_lines!r} and {self.width_percentile!r}"
            )
        for name in ("width_range", "v_ref_range"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ParameterError(f"{name} must be (low, high) with 0 < low <= high, got {(lo, hi)}")
        return self


def _params(params: LearnParams | None, overrides: dict[str, Any]) -> LearnParams:
    """``params`` (or the defaults) with ``overrides`` applied, checked."""
    base = params or LearnParams()
    unknown = sorted(set(overrides) - {f.name for f in fields(LearnParams)})
    if unknown:
        raise ParameterError(
            f"learn_walk_graph: unknown parameters {unknown}; known: {[f.name for f in fields(LearnParams)]}"
        )
    return replace(base, **overrides).check()


@dataclass(frozen=True)
class _Samples:
    """Moving samples of all tracks, concatenated: position, speed, heading and the piece of
    each sample (-1 outside pieces long enough for the geometry)."""

    xy: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    piece: np.ndarray


@dataclass(frozen=True)
class _Pieces:
    """Near-straight pieces: end points ``a, b (P, 2)`` [m] and moving-sample counts ``w``."""

    a: np.ndarray
    b: np.ndarray
    w: np.ndarray

    @property
    def direction(self) -> np.ndarray:
        """Unit vectors from ``a`` to ``b``, shape (P, 2)."""
        d = self.b - self.a
        return d / np.hypot(d[:, 0], d[:, 1])[:, None]

    @property
    def length(self) -> np.ndarray:
        """Lengths [m], shape (P,)."""
        return np.hypot(*(self.b - self.a).T)


@dataclass(frozen=True)
class _Segment:
    """A straight strip before junctions: centre line ``p0 -> p1`` [m] and width [m]."""

    p0: np.ndarray
    p1: np.ndarray
    width: float


# ---------------------------------------------------------------------------- public API
def learn_walk_graph(
    tracks: Sequence[Track],
    *,
    name: str = "learned",
    params: LearnParams | None = None,
    **overrides: Any,
) -> WalkGraph:
    """Learn a connected walk graph of straight strips from pedestrian tracks.

    See the module docstring for the algorithm.

    Parameters
    ----------
    tracks : sequence of Track
        Tracks in one metric frame (their ``xy`` [m], ``speed`` [m/s] and ``heading`` [rad]).
    name : str
        Name of the graph.
    params : LearnParams, optional
        All parameters at once (default :class:`LearnParams`'s defaults).
    **overrides
        Single :class:`LearnParams` fields replacing those of ``params``, e.g. ``cell=2.0``
        (see :class:`LearnParams` for their meaning and units).

    Returns
    -------
    WalkGraph
        Connected: parts that do not meet are linked by connector strips (gaps up to
        ``max_link``) or dropped (only the part covering the most moving samples and the parts
        linked to it are kept). Nodes ``N01, N02, ...`` sorted by (x, y); edge ids ``"A->B"``;
        coordinates [m], widths [m] and ``v_ref`` [m/s] rounded to 0.01.

    Raises
    ------
    DataError
        No tracks, fewer than :data:`MIN_MOVING_SAMPLES` moving samples (the message says how
        many were found), no straight piece of at least ``min_piece`` metres, or no line
        explaining ``min_support`` of the samples.
    ParameterError
        A parameter out of range.
    """
    p = _params(params, overrides)
    samples, pieces = _collect(tracks, p)
    nodes, strips = _junctions(_strip_segments(samples, pieces, p), p.cell, p.angle_tol)
    nodes, strips = _link_parts(nodes, strips, samples, p)
    return _build_graph(nodes, strips, samples, p, name)


def _strip_segments(samples: _Samples, pieces: _Pieces, p: LearnParams) -> list[_Segment]:
    """The straight strips of the dominant lines (steps 2 and 3 of the module docstring);
    DataError when no line explains ``min_support`` of the moving samples."""
    labels = _find_lines(samples, pieces, p)
    n_min = p.min_support * len(samples.speed)
    segments = [
        seg
        for lab in range(labels.max() + 1)
        for seg in _line_segments(_piece_samples(labels == lab, samples), 0.5 * n_min, p)
    ]
    if not segments:
        raise DataError(
            f"learn_walk_graph: no straight walking line explains {p.min_support:.1%} "
            f"of the {len(samples.speed)} moving samples; lower min_support"
        )
    return segments


def map_fit_report(
    graph: WalkGraph, tracks: Sequence[Track], *, min_speed: float = 0.3, chunk: int = 20000
) -> dict[str, float | int]:
    """How well a map fits tracks: the share of moving samples on a strip with agreeing heading.

    Parameters
    ----------
    graph : WalkGraph
    tracks : sequence of Track
        In the map's frame.
    min_speed : float
        Only samples at least this fast [m/s] are counted.
    chunk : int
        Samples processed at once (memory bound).

    Returns
    -------
    dict
        ``n_moving`` (samples counted), ``on_map_share`` (share on a strip whose heading agrees
        within 90 deg, as in :func:`prediction.map_check.map_check`), ``off_distance_median``
        and ``off_distance_p90`` [m] (distance of the other samples to the nearest strip, 0 for
        samples on a strip with the wrong heading; NaN if there are none), ``n_nodes``,
        ``n_edges``.
    """
    del chunk  # kept for callers; map_check bounds its memory itself
    report = map_check(graph, tracks, min_speed=min_speed)
    return {
        "n_moving": report.n_moving,
        "on_map_share": report.on_map_share,
        "off_distance_median": report.off_distance_m["p50"],
        "off_distance_p90": report.off_distance_m["p90"],
        "n_nodes": len(graph.nodes),
        "n_edges": len(graph.edges),
    }


# ---------------------------------------------------------------------------- pieces
def _moving_runs(track: Track, min_speed: float) -> list[slice]:
    """Slices of the runs of at least two consecutive finite samples with speed >= ``min_speed``
    [m/s]."""
    finite = np.isfinite(track.xy).all(axis=1) & np.isfinite(track.heading)
    moving = finite & (np.asarray(track.speed) >= min_speed)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(int), [0]])))
    return [slice(s, e) for s, e in zip(edges[::2], edges[1::2], strict=True) if e - s >= 2]


def _collect(tracks: Sequence[Track], p: LearnParams) -> tuple[_Samples, _Pieces]:
    """Moving samples and near-straight pieces of all tracks (sorted by track id)."""
    if len(tracks) == 0:
        raise DataError("learn_walk_graph: no tracks given; pass at least one Track with moving samples")
    xy, speed, heading, piece, b, w = [], [], [], [], [], []
    a: list[np.ndarray] = []  # piece start points [m]; its length numbers the pieces
    n = 0
    for tr in sorted(tracks, key=lambda t: str(t.id)):
        for run in _moving_runs(tr, p.min_speed):
            pts = np.asarray(tr.xy, float)[run]
            lab = np.full(len(pts), -1)
            verts = douglas_peucker_indices(pts, p.simplify_tol)
            for i, j in zip(verts[:-1], verts[1:], strict=True):
                if math.hypot(*(pts[j] - pts[i])) >= p.min_piece:
                    lab[i : j + 1] = len(a)
                    a.append(pts[i])
                    b.append(pts[j])
                    w.append(j + 1 - i)
            xy.append(pts)
            speed.append(np.asarray(tr.speed, float)[run])
            heading.append(np.asarray(tr.heading, float)[run])
            piece.append(lab)
            n += len(pts)
    if n < MIN_MOVING_SAMPLES:
        raise DataError(
            f"learn_walk_graph: found {n} moving samples (speed >= {p.min_speed} m/s) in "
            f"{len(tracks)} tracks; at least {MIN_MOVING_SAMPLES} are needed"
        )
    if not a:
        raise DataError(
            f"learn_walk_graph: no straight walking piece of at least {p.min_piece} m "
            f"among {n} moving samples; the tracks are too short or too erratic"
        )
    samples = _Samples(
        np.concatenate(xy), np.concatenate(speed), np.concatenate(heading), np.concatenate(piece)
    )
    return samples, _Pieces(np.array(a), np.array(b), np.array(w, float))


# ---------------------------------------------------------------------------- lines
def _fit_line(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares line through points: centre (2,) and unit direction (2,) with a
    canonical sign (x component positive, or y positive if x is zero)."""
    c = pts.mean(axis=0)
    d = pts - c
    _, vecs = np.linalg.eigh(d.T @ d)
    u = vecs[:, 1]
    if u[0] < -1e-12 or (abs(u[0]) <= 1e-12 and u[1] < 0):
        u = -u
    return c, u


def _support(
    c: np.ndarray, u: np.ndarray, pieces: _Pieces, p: LearnParams, lat_tol: float | None = None
) -> np.ndarray:
    """Pieces supporting the lines through ``c (K, 2)`` along ``u (K, 2)``: direction within
    ``angle_tol`` either way, both ends within ``lat_tol`` (default ``cell``) [m]; bool (K, P)."""
    tol = p.cell if lat_tol is None else lat_tol
    agree = np.abs(u @ pieces.direction.T) >= math.cos(math.radians(p.angle_tol))
    return agree & (_offsets(c, u, pieces.a) <= tol) & (_offsets(c, u, pieces.b) <= tol)


def _offsets(c: np.ndarray, u: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Absolute lateral offsets [m] of points ``q (P, 2)`` from lines ``(c, u) (K, 2)``: (K, P)."""
    const = u[:, 0] * c[:, 1] - u[:, 1] * c[:, 0]
    return np.abs(np.outer(u[:, 0], q[:, 1]) - np.outer(u[:, 1], q[:, 0]) - const[:, None])


def _piece_samples(members: np.ndarray, samples: _Samples) -> np.ndarray:
    """Positions of the samples of the pieces ``members`` (bool (P,)), shape (n, 2)."""
    return samples.xy[(samples.piece >= 0) & members[np.maximum(samples.piece, 0)]]


def _find_lines(samples: _Samples, pieces: _Pieces, p: LearnParams) -> np.ndarray:
    """Line label (0, 1, ...) of every piece, -1 for none: the consensus lines, polished,
    parallel touching lines merged, then every piece given to its nearest line within half the
    widest strip width."""
    n_min = p.min_support * len(samples.speed)
    lines = _consensus(samples, pieces, p)
    for _ in range(2):
        lab = _assign(lines, pieces, p)
        lines = [
            _fit_line(_piece_samples(lab == i, samples))
            for i in range(len(lines))
            if pieces.w[lab == i].sum() >= n_min
        ]
    lab = _merge_parallel(_assign(lines, pieces, p), samples, p)
    lines = [
        _fit_line(_piece_samples(lab == i, samples)) for i in range(lab.max() + 1) if (lab == i).any()
    ]  # a label emptied by the merge has no line
    lab = _assign(lines, pieces, p, 0.5 * p.width_range[1])
    keep = [i for i in range(len(lines)) if pieces.w[lab == i].sum() >= n_min]
    remap = np.full(len(lines) + 1, -1)
    remap[keep] = np.arange(len(keep))
    return remap[lab]


def _consensus(samples: _Samples, pieces: _Pieces, p: LearnParams) -> list[tuple[np.ndarray, np.ndarray]]:
    """Sequential consensus search: the line proposed by a long piece that the most moving
    samples (of pieces not yet taken) support, refitted twice; repeated until a line would
    explain less than ``min_support`` of the samples or ``max_lines`` are found."""
    n_min = p.min_support * len(samples.speed)
    order = np.lexsort((np.arange(len(pieces.w)), -pieces.length))[:_MAX_CANDIDATES]
    mid = 0.5 * (pieces.a + pieces.b)
    sup = _support(mid[order], pieces.direction[order], pieces, p).astype(float)
    free = np.ones(len(pieces.w), bool)
    lines: list[tuple[np.ndarray, np.ndarray]] = []
    while len(lines) < p.max_lines:
        score = sup @ (pieces.w * free)  # integer-valued: exact, so ties break by index
        k = int(np.argmax(score))
        if score[k] < n_min:
            break
        members = sup[k].astype(bool) & free
        for _ in range(2):
            c, u = _fit_line(_piece_samples(members, samples))
            members = _support(c[None], u[None], pieces, p)[0] & free
            if pieces.w[members].sum() < n_min:
                break
        if pieces.w[members].sum() < n_min:
            sup[k] = 0.0  # its refitted line explains too little: never propose it again
            continue
        lines.append((c, u))
        free &= ~members
    return lines


def _assign(
    lines: list[tuple[np.ndarray, np.ndarray]], pieces: _Pieces, p: LearnParams, lat_tol: float | None = None
) -> np.ndarray:
    """Label of the supporting line (tolerance ``lat_tol``, default ``cell``) with the smallest
    summed end-point offset, per piece (-1: none)."""
    if not lines:
        return np.full(len(pieces.w), -1)
    c = np.array([ln[0] for ln in lines])
    u = np.array([ln[1] for ln in lines])
    off = _offsets(c, u, pieces.a) + _offsets(c, u, pieces.b)
    off = np.where(_support(c, u, pieces, p, lat_tol), off, np.inf)
    return np.where(np.isfinite(off.min(axis=0)), np.argmin(off, axis=0), -1)


def _merge_parallel(lab: np.ndarray, samples: _Samples, p: LearnParams) -> np.ndarray:
    """Merge parallel lines whose strips touch (see :func:`_merge_offset`), the closest pair
    first, until no pair merges; returns relabelled pieces."""
    while lab.max() >= 1:
        groups = [_piece_samples(lab == i, samples) for i in range(lab.max() + 1)]
        costs = [
            (off, i, j)
            for i in range(len(groups))
            for j in range(i + 1, len(groups))
            if (off := _merge_offset(groups[i], groups[j], p)) is not None
        ]
        if not costs:
            break
        _, i, j = min(costs)
        lab = np.where(lab == j, i, lab)
        lab = np.where(lab > j, lab - 1, lab)
    return lab


def _merge_offset(gi: np.ndarray, gj: np.ndarray, p: LearnParams) -> float | None:
    """Offset [m] between two lines' samples ``gi, gj (n, 2)`` if they should merge: directions
    within ``angle_tol``, overlapping along-track ranges, centre lines closer than the sum of
    their half widths plus ``cell / 2`` (the strips touch), and the merged strip no wider than
    ``width_range[1]``; else None."""
    if len(gi) < 2 or len(gj) < 2:
        return None
    (ci, ui), (cj, uj) = _fit_line(gi), _fit_line(gj)
    if abs(ui @ uj) < math.cos(math.radians(p.angle_tol)):
        return None
    si, sj = np.percentile((gi - ci) @ ui, [2, 98]), np.percentile((gj - ci) @ ui, [2, 98])
    if si[0] >= sj[1] or sj[0] >= si[1]:
        return None
    off = max(abs(float(_cross(ui, cj - ci))), abs(float(_cross(uj, ci - cj))))
    hw = 0.5 * (_spread(_cross(ui, gi - ci), p) + _spread(_cross(uj, gj - cj), p))
    if off > hw + 0.5 * p.cell:
        return None
    g = np.concatenate([gi, gj])
    c, u = _fit_line(g)
    return off if _spread(_cross(u, g - c), p) <= p.width_range[1] else None


def _cross(u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Signed lateral offset (left positive) of offsets ``d (n, 2)`` from direction ``u``."""
    d = np.asarray(d, float)
    return u[0] * d[..., 1] - u[1] * d[..., 0]


def _spread(lateral: np.ndarray, p: LearnParams) -> float:
    """2 x the ``width_percentile`` of ``|lateral - median(lateral)|`` [m]."""
    return 2.0 * float(np.percentile(np.abs(lateral - np.median(lateral)), p.width_percentile))


def _width(lateral: np.ndarray, p: LearnParams) -> float:
    """Strip width [m]: :func:`_spread` clipped to ``width_range``."""
    return float(np.clip(_spread(lateral, p), *p.width_range))


# ---------------------------------------------------------------------------- strips
def _line_segments(pts: np.ndarray, min_samples: float, p: LearnParams) -> list[_Segment]:
    """Strips of one line's samples ``pts (n, 2)``: split at along-track gaps above
    ``2 * cell``; each chunk of at least ``min_samples`` (and 10) samples is refitted and spans
    its 2nd to 98th along-track percentile."""
    if len(pts) < 2:
        return []
    c, u = _fit_line(pts)
    s = (pts - c) @ u
    order = np.argsort(s, kind="stable")
    cuts = np.flatnonzero(np.diff(s[order]) > 2 * p.cell) + 1
    out = []
    for chunk in np.split(order, cuts):
        if len(chunk) < max(10.0, min_samples):
            continue
        q = pts[chunk]
        cq, uq = _fit_line(q)
        lat = _cross(uq, q - cq)
        centre = cq + np.median(lat) * np.array([-uq[1], uq[0]])
        sq = (q - centre) @ uq
        lo, hi = np.percentile(sq, [2, 98])
        if hi - lo > 1e-3:
            out.append(_Segment(centre + lo * uq, centre + hi * uq, _width(lat, p)))
    return out


def _crossings(
    segments: list[_Segment], cell: float, angle_tol: float
) -> list[tuple[int, int, float, float]]:
    """Crossings ``(i, j, t_i, t_j)`` of pairs of strips (``t`` [m] along each from ``p0``),
    allowing each to be extended by ``cell`` plus the other's half width; near-parallel pairs
    (within ``angle_tol`` [deg]) do not cross."""
    out = []
    for i in range(len(segments)):
        for j in range(i + 1, len(segments)):
            si, sj = segments[i], segments[j]
            di, dj = si.p1 - si.p0, sj.p1 - sj.p0
            li, lj = float(np.hypot(*di)), float(np.hypot(*dj))
            ui, uj = di / li, dj / lj
            den = float(_cross(ui, uj))
            if abs(den) < math.sin(math.radians(angle_tol)):
                continue
            r = sj.p0 - si.p0
            ti, tj = float(_cross(r, uj)) / den, float(_cross(r, ui)) / den
            ei, ej = cell + 0.5 * sj.width, cell + 0.5 * si.width
            if -ei <= ti <= li + ei and -ej <= tj <= lj + ej:
                out.append((i, j, ti, tj))
    return out


# ---------------------------------------------------------------------------- junctions
def _snap(points: np.ndarray, cell: float) -> np.ndarray:
    """Cluster label of every point: points closer than ``cell`` [m] (transitively) share one."""
    parent = list(range(len(points)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    d = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1))
    for i, j in zip(*np.nonzero(np.triu(d < cell, 1)), strict=True):
        ri, rj = root(int(i)), root(int(j))
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = np.array([root(i) for i in range(len(points))])
    _, lab = np.unique(roots, return_inverse=True)
    return lab


def _junctions(
    segments: list[_Segment], cell: float, angle_tol: float
) -> tuple[np.ndarray, list[tuple[int, int, float]]]:
    """Nodes (N, 2) [m] and undirected strips ``(node_a, node_b, width)`` from straight strips:
    split at crossings, ends extended to crossings just beyond them, close points snapped."""
    pts = [s.p0 for s in segments] + [s.p1 for s in segments]
    stops: list[list[tuple[float, int]]] = [[] for _ in segments]
    for i, j, ti, tj in _crossings(segments, cell, angle_tol):
        stops[i].append((ti, len(pts)))
        stops[j].append((tj, len(pts)))
        pts.append(segments[i].p0 + ti * _unit(segments[i]))
    n = len(segments)
    for i, s in enumerate(segments):
        length = float(np.hypot(*(s.p1 - s.p0)))
        ts = [t for t, _ in stops[i]]
        if not ts or min(ts) > 0:  # the start is kept unless a crossing lies at or beyond it
            stops[i].append((0.0, i))
        if not ts or max(ts) < length:
            stops[i].append((length, n + i))
    used = sorted({k for st in stops for _, k in st})  # dropped ends take no part in snapping
    cluster = _snap(np.array([pts[k] for k in used]), cell)
    lab = {k: int(c) for k, c in zip(used, cluster, strict=True)}
    nodes = np.array(
        [np.mean([pts[k] for k in used if lab[k] == c], axis=0) for c in range(cluster.max() + 1)]
    )
    best: dict[tuple[int, int], float] = {}
    for i, s in enumerate(segments):
        seq = [lab[k] for _, k in sorted(stops[i])]
        for u, v in zip(seq[:-1], seq[1:], strict=True):
            if u != v:
                key = (min(u, v), max(u, v))
                best[key] = max(best.get(key, 0.0), s.width)
    strips = [(u, v, w) for (u, v), w in sorted(best.items())]
    return nodes, _prune_stubs(nodes, strips)


def _unit(s: _Segment) -> np.ndarray:
    """Unit vector from ``s.p0`` to ``s.p1``."""
    d = s.p1 - s.p0
    return d / np.hypot(*d)


def _prune_stubs(nodes: np.ndarray, strips: list[tuple[int, int, float]]) -> list[tuple[int, int, float]]:
    """Drop dangling strips (one end on no other strip) shorter than their half width: the
    overshoot of a strip past a crossing, covered by the crossing strip or by the end extension
    of the strip it continues."""
    deg = np.zeros(len(nodes), int)
    for u, v, _ in strips:
        deg[[u, v]] += 1
    out = []
    for u, v, w in strips:
        short = float(np.hypot(*(nodes[u] - nodes[v]))) < 0.5 * w
        dangling = (deg[u] == 1) != (deg[v] == 1)
        if not (short and dangling):
            out.append((u, v, w))
    return out if out else strips


def _on_strip(xy: np.ndarray, a: np.ndarray, b: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Mask of the samples inside the strip ``a -> b`` (extended by half a width at both ends,
    as :meth:`WalkGraph.on_strip_mask`) and the strip's unit direction."""
    u = (b - a) / np.hypot(*(b - a))
    d = xy - a
    along, lat = d @ u, _cross(u, d)
    hw, length = 0.5 * width, float(np.hypot(*(b - a)))
    return (np.abs(lat) <= hw) & (along >= -hw) & (along <= length + hw), u


def _coverage(nodes: np.ndarray, strips: list[tuple[int, int, float]], samples: _Samples) -> int:
    """Number of moving samples inside the union of ``strips``."""
    inside = np.zeros(len(samples.speed), bool)
    for u, v, w in strips:
        inside |= _on_strip(samples.xy, nodes[u], nodes[v], w)[0]
    return int(inside.sum())


def _link_parts(
    nodes: np.ndarray, strips: list[tuple[int, int, float]], samples: _Samples, p: LearnParams
) -> tuple[np.ndarray, list[tuple[int, int, float]]]:
    """Make the strips connected: the part covering the most moving samples is the main part;
    the other part with a node closest to a main strip (or the reverse) is linked to it by a
    connector strip while that distance is at most ``max_link``; parts further away are
    dropped. Unused nodes are removed and the rest renumbered."""
    while True:
        lab = _snap_parts(len(nodes), strips)
        parts = sorted({int(lab[u]) for u, _, _ in strips})
        if len(parts) == 1:
            break
        cover = [_coverage(nodes, [s for s in strips if lab[s[0]] == q], samples) for q in parts]
        main = parts[int(np.argmax(cover))]
        link = _closest_link(nodes, strips, lab == main, lab)
        if link is None or link[0] > p.max_link:
            strips = [s for s in strips if lab[s[0]] == main]
            break
        nodes, strips = _connect(nodes, strips, link[1], link[2], samples, p)
    used = sorted({k for u, v, _ in strips for k in (u, v)})
    new = {old: i for i, old in enumerate(used)}
    return nodes[used], [(new[u], new[v], w) for u, v, w in strips]


def _closest_link(
    nodes: np.ndarray, strips: list[tuple[int, int, float]], in_main: np.ndarray, lab: np.ndarray
) -> tuple[float, int, int] | None:
    """``(distance [m], node, strip)`` of the closest pair of a node and a strip in different
    parts, one of them in the main part (``in_main``: bool per node); None if there is none."""
    best = None
    used = sorted({k for u, v, _ in strips for k in (u, v)})
    for i, (u, v, _) in enumerate(strips):
        a, b = nodes[u], nodes[v]
        d = b - a
        for k in used:
            if lab[k] == lab[u] or not (in_main[k] or in_main[u]):
                continue
            t = float(np.clip((nodes[k] - a) @ d / (d @ d), 0.0, 1.0))
            dist = float(np.hypot(*(nodes[k] - a - t * d)))
            if best is None or (dist, k, i) < best:
                best = (dist, k, i)
    return best


def _connect(
    nodes: np.ndarray, strips: list[tuple[int, int, float]], k: int, i: int, samples: _Samples, p: LearnParams
) -> tuple[np.ndarray, list[tuple[int, int, float]]]:
    """Link node ``k`` to strip ``i``. Its foot point on the strip is replaced by the strip's
    nearer end node if within ``cell`` of it, else becomes a new node splitting the strip. If
    ``k`` itself lies within ``cell`` of the strip it is merged into that node (an end node) or
    splits the strip (a foot point); otherwise a connector strip joins the two, as wide as the
    spread of the moving samples walking along it (at least ``width_range[0]``)."""
    u, v, w = strips[i]
    a, b = nodes[u], nodes[v]
    foot = a + float(np.clip((nodes[k] - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)) * (b - a)
    near_end = u if np.hypot(*(foot - a)) < p.cell else v if np.hypot(*(foot - b)) < p.cell else None
    close = float(np.hypot(*(nodes[k] - foot))) < p.cell
    strips = list(strips)
    if close and near_end is not None:
        return nodes, _merge_nodes(strips, k, near_end)
    if close:
        strips[i : i + 1] = [(min(u, k), max(u, k), w), (min(k, v), max(k, v), w)]
        return nodes, strips
    target = near_end
    if target is None:
        target = len(nodes)
        nodes = np.vstack([nodes, foot])
        strips[i : i + 1] = [(u, target, w), (v, target, w)]
    a, b = nodes[k], nodes[target]
    axis = (b - a) / np.hypot(*(b - a))
    along = np.abs(np.cos(samples.heading) * axis[0] + np.sin(samples.heading) * axis[1])
    near = _on_strip(samples.xy, a, b, p.width_range[1])[0] & (along >= _DIRECTION_COS)
    lat = _cross(axis, samples.xy[near] - a)
    width = _width(lat, p) if lat.size >= 10 else p.width_range[0]
    return nodes, strips + [(min(k, target), max(k, target), width)]


def _merge_nodes(strips: list[tuple[int, int, float]], old: int, new: int) -> list[tuple[int, int, float]]:
    """Strips with node ``old`` replaced by ``new`` (duplicates keep the widest, loops dropped)."""
    best: dict[tuple[int, int], float] = {}
    for u, v, w in strips:
        u, v = (new if u == old else u), (new if v == old else v)
        if u != v:
            key = (min(u, v), max(u, v))
            best[key] = max(best.get(key, 0.0), w)
    return [(u, v, w) for (u, v), w in sorted(best.items())]


def _snap_parts(n: int, strips: list[tuple[int, int, float]]) -> np.ndarray:
    """Connected-part label of each of ``n`` nodes under the undirected ``strips``."""
    lab = np.arange(n)
    changed = True
    while changed:
        changed = False
        for u, v, _ in strips:
            m = min(lab[u], lab[v])
            if lab[u] != m or lab[v] != m:
                lab[lab == lab[u]] = m
                lab[lab == lab[v]] = m
                changed = True
    return lab


# ---------------------------------------------------------------------------- directed graph
def _flows(
    nodes: np.ndarray, strips: list[tuple[int, int, float]], samples: _Samples
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Speeds [m/s] of the moving samples on each strip walking ``a -> b`` and ``b -> a``
    (heading within 45 deg of the strip's axis)."""
    out = []
    for u, v, w in strips:
        inside, d = _on_strip(samples.xy, nodes[u], nodes[v], w)
        c = np.cos(samples.heading) * d[0] + np.sin(samples.heading) * d[1]
        out.append(
            (samples.speed[inside & (c >= _DIRECTION_COS)], samples.speed[inside & (c <= -_DIRECTION_COS)])
        )
    return out


def _directions(
    strips: list[tuple[int, int, float]], flows: list[tuple[np.ndarray, np.ndarray]], share: float
) -> list[list[bool]]:
    """Which directions ``[a -> b, b -> a]`` every strip gets: those walked by at least ``share``
    of its samples (the busier one always; both if no sample walks it), then
    :func:`_ensure_continuations`."""
    dirs = []
    for fwd, bwd in flows:
        n = len(fwd) + len(bwd)
        if n == 0:  # no sample walks it (snapping moved it): no evidence against either way
            dirs.append([True, True])
            continue
        f, b = len(fwd) >= max(1.0, share * n), len(bwd) >= max(1.0, share * n)
        dirs.append([f or len(fwd) >= len(bwd), b])
    busy = [len(f) + len(b) for f, b in flows]
    return _ensure_continuations(strips, dirs, busy)


def _ensure_continuations(
    strips: list[tuple[int, int, float]], dirs: list[list[bool]], busy: list[int]
) -> list[list[bool]]:
    """Add directions until every edge arriving at a junction node (two or more strips) can
    leave it along another strip (no U-turn needed): the busiest other strip gets the missing
    outward direction."""
    while True:
        fix = None
        for i, (u, v, _) in enumerate(strips):
            for node, arriving in ((v, dirs[i][0]), (u, dirs[i][1])):
                others = [j for j, s in enumerate(strips) if j != i and node in s[:2]]
                leaving = [j for j in others if dirs[j][0 if strips[j][0] == node else 1]]
                if arriving and others and not leaving:
                    fix = (max(others, key=lambda j: (busy[j], -j)), node)
                    break
            if fix:
                break
        if fix is None:
            return dirs
        j, node = fix
        dirs[j][0 if strips[j][0] == node else 1] = True


def _build_graph(
    nodes: np.ndarray, strips: list[tuple[int, int, float]], samples: _Samples, p: LearnParams, name: str
) -> WalkGraph:
    """The directed :class:`WalkGraph`: node names ``N01, N02, ...`` sorted by position, edge
    ``v_ref`` the median speed of its samples (of the strip's if none), widths and coordinates
    rounded to cm."""
    nodes = np.round(nodes, 2)
    order = np.lexsort((nodes[:, 1], nodes[:, 0]))
    names = {int(k): f"N{i + 1:02d}" for i, k in enumerate(order)}
    flows = _flows(nodes, strips, samples)
    dirs = _directions(strips, flows, p.min_direction_share)
    edges = []
    for (u, v, w), (fwd, bwd), (df, db) in sorted(
        zip(strips, flows, dirs, strict=True), key=lambda s: (names[s[0][0]], names[s[0][1]])
    ):
        both = np.concatenate([fwd, bwd])
        for go, a, b, spd in ((df, u, v, fwd), (db, v, u, bwd)):
            if go:
                ref = np.median(spd) if spd.size else (np.median(both) if both.size else 1.3)
                vref = round(float(np.clip(ref, *p.v_ref_range)), 2)
                edges.append(
                    Edge(f"{names[a]}->{names[b]}", names[a], names[b], round(float(w), 2), vref, p.kind)
                )
    used = sorted({n for e in edges for n in (e.start, e.end)})
    inv = {v: k for k, v in names.items()}
    node_objs = [Node(n, float(nodes[inv[n], 0]), float(nodes[inv[n], 1])) for n in used]
    try:
        return WalkGraph(node_objs, edges, name=name)
    except MapError as exc:
        raise MapError(f"learn_walk_graph built an invalid graph (please report): {exc}") from None
