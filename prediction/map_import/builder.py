"""Turn walking polylines into one connected :class:`~prediction.graph.WalkGraph`.

Steps (:func:`build_walk_graph`):

1. **Strips.** Every polyline is simplified with Douglas-Peucker (``simplify_tol``) so a kerb
   with many vertices becomes a few straight strips, one per remaining segment.
2. **Junctions.** Strips are split where they cross, and where an end point lies within
   ``snap_tol`` of another strip's interior (a T-junction).
3. **Snapping.** End and split points closer than ``snap_tol`` become one node. The node sits at
   the mean of its points of the highest priority: points of crosswalks first (zebra crossings
   are mapped precisely), then split points inside a strip (so a T-junction does not bend the
   through strip), then plain end points.
4. **Stubs.** Dangling strips shorter than ``min_stub`` that leave a junction (the overshoot
   of two strips that cross near their ends) are removed.
5. **Joins.** Every dangling end is joined to the nearest node, or the nearest point of
   another strip, within ``join_dist`` (corners, crosswalk ends at a kerb next to a sidewalk).
   The connector is a new ``"sidewalk"`` strip (``"crosswalk"`` between two crosswalks) as
   wide as the narrower of the two.
6. **Parts.** Only the largest connected part (by total strip length) is kept unless
   ``keep="all"``; the dropped parts are returned and reported in a warning.
7. **Names.** Nodes are named ``N0000, N0001, ...`` in order of ``(x, y)`` rounded to 1 mm,
   so the same input gives the same graph; edges are ``"A->B"`` (both directions for
   bidirectional strips).
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from prediction.errors import MapError
from prediction.graph import DEFAULT_V_REF, Edge, Node, WalkGraph
from prediction.map_import.geometry import douglas_peucker, points_segments_distance, polyline_length
from prediction.map_import.projection import GeoOrigin

CROSSWALK = "crosswalk"
SIDEWALK = "sidewalk"


@dataclass(frozen=True)
class Polyline:
    """A walking line to turn into strips.

    Attributes
    ----------
    points : ndarray, shape (N, 2)
        Vertices [m], ``N >= 2``.
    width : float
        Strip width [m].
    kind : str
        ``"sidewalk"``, ``"crosswalk"`` or another label.
    bidirectional : bool
        False: only the direction from the first to the last vertex is walkable.
    source : str
        Where it came from (e.g. ``"lanelet 45174"``), kept in :attr:`BuildResult.sources`.
    """

    points: np.ndarray
    width: float
    kind: str = SIDEWALK
    bidirectional: bool = True
    source: str = ""


@dataclass(frozen=True)
class BuildOptions:
    """Tolerances of :func:`build_walk_graph` (all lengths [m]).

    Attributes
    ----------
    simplify_tol : float
        Douglas-Peucker tolerance of the polylines.
    snap_tol : float
        Points closer than this become one node; an end this close to a strip splits it.
    join_dist : float
        Largest gap a dangling end is joined across.
    min_length : float
        Polylines shorter than this are ignored.
    min_stub : float
        Dangling strips shorter than this that leave a junction are removed.
    width_range : tuple of float
        Widths are clipped into this range.
    keep : {"largest", "all"}
        Keep the largest connected part only, or every part (a disconnected graph).
    v_ref : float
        Reference walking speed of every strip [m/s].
    """

    simplify_tol: float = 0.3
    snap_tol: float = 0.5
    join_dist: float = 4.0
    min_length: float = 0.3
    min_stub: float = 1.0
    width_range: tuple[float, float] = (0.5, 20.0)
    keep: Literal["largest", "all"] = "largest"
    v_ref: float = DEFAULT_V_REF

    def check(self) -> BuildOptions:
        """Raise :class:`MapError` for a non-positive tolerance or an unknown ``keep``."""
        for key in ("simplify_tol", "snap_tol", "min_length", "v_ref"):
            if not getattr(self, key) > 0:
                raise MapError(f"build option {key} must be > 0, got {getattr(self, key)!r}")
        if not (self.join_dist >= 0 and self.min_stub >= 0):
            raise MapError(f"join_dist and min_stub must be >= 0, got {self.join_dist}, {self.min_stub}")
        lo, hi = self.width_range
        if not 0 < lo <= hi:
            raise MapError(f"width_range must be 0 < low <= high, got {self.width_range}")
        if self.keep not in ("largest", "all"):
            raise MapError(f"keep must be 'largest' or 'all', got {self.keep!r}")
        return self


@dataclass(frozen=True)
class DroppedPart:
    """A connected part left out of the graph (``keep="largest"``).

    Attributes
    ----------
    n_nodes, n_strips : int
        Size of the part (strips counted once per direction pair).
    length : float
        Total strip length [m].
    centre : tuple of float
        Mean node position [m].
    sources : tuple of str
        The polylines it came from.
    """

    n_nodes: int
    n_strips: int
    length: float
    centre: tuple[float, float]
    sources: tuple[str, ...]


@dataclass
class BuildResult:
    """Output of :func:`build_walk_graph`.

    Attributes
    ----------
    graph : WalkGraph
    dropped : list of DroppedPart
        Parts left out, largest first (empty with ``keep="all"``).
    sources : dict
        Edge id -> the sources of the polylines the strip came from (``("join",)`` for the
        connectors added in step 5).
    n_joins : int
        Number of connectors added.
    """

    graph: WalkGraph
    dropped: list[DroppedPart] = field(default_factory=list)
    sources: dict[str, tuple[str, ...]] = field(default_factory=dict)
    n_joins: int = 0


@dataclass
class ImportResult:
    """A walk graph imported from a map file, with how it was made.

    Attributes
    ----------
    build : BuildResult
        The graph (also :attr:`graph`), the dropped parts and the source element of every
        edge (e.g. ``"lanelet 45174"``).
    origin : GeoOrigin
        The projection origin [deg] and where it came from.
    mode : str
        ``"explicit"``, ``"curbstone"`` (lanelet2) or ``"osm"``.
    counts : dict
        Elements used, by type.
    """

    build: BuildResult
    origin: GeoOrigin
    mode: str
    counts: dict[str, int]

    @property
    def graph(self) -> WalkGraph:
        """The imported walk graph."""
        return self.build.graph


@dataclass
class _Strip:
    """An undirected strip between node indices ``a`` and ``b`` while building."""

    a: int
    b: int
    width: float
    kind: str
    fwd: bool  # walkable a -> b
    bwd: bool  # walkable b -> a
    sources: frozenset[str]

    def flipped(self) -> _Strip:
        """The same strip seen from ``b`` to ``a``."""
        return _Strip(self.b, self.a, self.width, self.kind, self.bwd, self.fwd, self.sources)


@dataclass
class _Segments:
    """Straight pieces of all polylines: start ``a`` (S, 2), end ``b`` (S, 2) [m] and attributes."""

    a: np.ndarray
    b: np.ndarray
    width: np.ndarray
    kind: list[str]
    bidirectional: list[bool]
    source: list[str]


# ---------------------------------------------------------------------------- 1. strips
def _segments(polylines: Sequence[Polyline], opts: BuildOptions) -> _Segments:
    """Douglas-Peucker simplified pieces of every polyline at least ``min_length`` long."""
    a, b, w, kind, bidir, src = [], [], [], [], [], []
    lo, hi = opts.width_range
    for pl in polylines:
        pts = np.asarray(pl.points, float)[:, :2]
        if len(pts) < 2 or not np.isfinite(pts).all() or polyline_length(pts) < opts.min_length:
            continue
        pts = douglas_peucker(pts, opts.simplify_tol)
        for p, q in zip(pts[:-1], pts[1:], strict=True):
            if np.hypot(*(q - p)) > 1e-6:
                a.append(p)
                b.append(q)
                w.append(float(np.clip(pl.width, lo, hi)))
                kind.append(pl.kind)
                bidir.append(pl.bidirectional)
                src.append(pl.source)
    if not a:
        raise MapError(
            "no walking line is long enough to make a strip "
            f"(need >= {opts.min_length} m, got {len(polylines)} lines)"
        )
    return _Segments(np.array(a), np.array(b), np.array(w), kind, bidir, src)


# ---------------------------------------------------------------------------- 2. junctions
def _cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z-component of the cross product of 2-d vectors (broadcast)."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _crossings(seg: _Segments, i: int, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Proper crossings of segment ``i`` with the segments after it, both hit more than
    ``tol`` [m] from their ends: indices ``j``, parameters on ``i`` and on ``j``."""
    p, r = seg.a[i], seg.b[i] - seg.a[i]
    q, s = seg.a[i + 1 :], seg.b[i + 1 :] - seg.a[i + 1 :]
    den = _cross2(r[None], s)
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    t = _cross2(q - p, s) / den
    u = _cross2(q - p, r[None]) / den
    li, lj = np.hypot(*r), np.hypot(*s.T)
    hit = ok & (t * li > tol) & ((1 - t) * li > tol) & (u * lj > tol) & ((1 - u) * lj > tol)
    j = np.flatnonzero(hit)
    return j + i + 1, t[j], u[j]


def _touches(seg: _Segments, tol: float, chunk: int = 256) -> list[tuple[int, float]]:
    """``(segment, parameter)`` splits where an end point of another segment lies within
    ``tol`` [m] of the segment's interior (more than ``tol`` from its ends)."""
    ends = np.vstack([seg.a, seg.b])
    n = len(seg.a)
    owner = np.concatenate([np.arange(n), np.arange(n)])
    length = np.hypot(*(seg.b - seg.a).T)
    lo, hi = np.minimum(seg.a, seg.b) - tol, np.maximum(seg.a, seg.b) + tol
    out: set[tuple[int, float]] = set()
    for c in range(0, len(ends), chunk):
        p = ends[c : c + chunk]
        near = ((p[:, None] >= lo[None]) & (p[:, None] <= hi[None])).all(axis=2)
        near &= owner[c : c + chunk, None] != np.arange(n)[None]
        cols = np.flatnonzero(near.any(axis=0))
        if cols.size == 0:
            continue
        dist, t = points_segments_distance(p, seg.a[cols], seg.b[cols])
        li = length[cols][None]
        hit = near[:, cols] & (dist <= tol) & (t * li > tol) & ((1 - t) * li > tol)
        k, s = np.nonzero(hit)
        out.update((int(cols[si]), round(float(t[ki, si]), 9)) for ki, si in zip(k, s, strict=True))
    return sorted(out)


def _split_params(seg: _Segments, tol: float) -> list[list[float]]:
    """Per segment, the sorted parameters in (0, 1) where it must be split."""
    stops: list[list[float]] = [[] for _ in range(len(seg.a))]
    for i in range(len(seg.a) - 1):
        for j, ti, tj in zip(*_crossings(seg, i, tol), strict=True):
            stops[i].append(float(ti))
            stops[int(j)].append(float(tj))
    for s, t in _touches(seg, tol):
        stops[s].append(t)
    return [sorted(set(st)) for st in stops]


# ---------------------------------------------------------------------------- 3. snapping
def _cluster(points: np.ndarray, priority: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge points closer than ``tol`` [m] (transitively).

    Returns
    -------
    label : ndarray, shape (P,)
        Cluster index of every point, clusters numbered in order of first appearance.
    centres : ndarray, shape (C, 2)
        Mean of each cluster's points of the highest ``priority`` [m].
    """
    parent = np.arange(len(points))

    def root(i: int) -> int:
        """Union-find root of ``i`` (with path halving)."""
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = int(parent[i])
        return i

    for i, j in sorted(cKDTree(points).query_pairs(tol)):
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = np.array([root(i) for i in range(len(points))])
    _, first, label = np.unique(roots, return_index=True, return_inverse=True)
    order = np.argsort(np.argsort(first))
    label = order[label]
    centres = np.zeros((len(first), 2))
    for c in range(len(first)):
        members = np.flatnonzero(label == c)
        top = members[priority[members] == priority[members].max()]
        centres[c] = points[top].mean(axis=0)
    return label, centres


def _strips_from_segments(seg: _Segments, opts: BuildOptions) -> tuple[np.ndarray, list[_Strip]]:
    """Split, snap and deduplicate the segments: node positions (N, 2) [m] and strips."""
    stops = _split_params(seg, opts.snap_tol)
    pts: list[np.ndarray] = []
    prio: list[int] = []
    chains: list[list[int]] = []
    for i, st in enumerate(stops):
        ts = [0.0, *st, 1.0]
        idx = list(range(len(pts), len(pts) + len(ts)))
        pts += [seg.a[i] + t * (seg.b[i] - seg.a[i]) for t in ts]
        base = 2 if seg.kind[i] == CROSSWALK else 0
        prio += [base] + [base + 1] * len(st) + [base]
        chains.append(idx)
    label, nodes = _cluster(np.array(pts), np.array(prio), opts.snap_tol)
    merged: dict[tuple[int, int], _Strip] = {}
    for i, chain in enumerate(chains):
        ids = [int(label[k]) for k in chain]
        for u, v in zip(ids[:-1], ids[1:], strict=True):
            if u != v:
                _add_strip(
                    merged,
                    _Strip(
                        u,
                        v,
                        float(seg.width[i]),
                        seg.kind[i],
                        True,
                        seg.bidirectional[i],
                        frozenset([seg.source[i]]),
                    ),
                )
    return nodes, list(merged.values())


def _add_strip(merged: dict[tuple[int, int], _Strip], s: _Strip) -> None:
    """Insert a strip, merging it with an existing one between the same nodes (widest width,
    crosswalk wins over other kinds, union of directions and sources)."""
    if s.a > s.b:
        s = s.flipped()
    old = merged.get((s.a, s.b))
    if old is None:
        merged[(s.a, s.b)] = s
        return
    kind = CROSSWALK if CROSSWALK in (old.kind, s.kind) else old.kind
    merged[(s.a, s.b)] = _Strip(
        s.a, s.b, max(old.width, s.width), kind, old.fwd or s.fwd, old.bwd or s.bwd, old.sources | s.sources
    )


# ---------------------------------------------------------------------------- 4. stubs
def _degrees(n: int, strips: list[_Strip]) -> np.ndarray:
    """Number of strips at every node."""
    deg = np.zeros(n, int)
    for s in strips:
        deg[s.a] += 1
        deg[s.b] += 1
    return deg


def _prune_stubs(nodes: np.ndarray, strips: list[_Strip], min_stub: float) -> list[_Strip]:
    """Drop dangling strips shorter than ``min_stub`` [m] whose other end is a junction."""
    deg = _degrees(len(nodes), strips)
    out = []
    for s in strips:
        length = float(np.hypot(*(nodes[s.a] - nodes[s.b])))
        stub = length < min_stub and min(deg[s.a], deg[s.b]) == 1 and max(deg[s.a], deg[s.b]) >= 3
        if not stub:
            out.append(s)
    return out


# ---------------------------------------------------------------------------- 5. joins
Blocked = Callable[[np.ndarray, np.ndarray], bool]
"""``blocked(p, q)`` is True when a connector from ``p`` to ``q`` [m] must not be built."""


@dataclass(frozen=True)
class _Target:
    """Where a dangling end is joined to: a node, or a point on a strip."""

    dist: float
    node: int | None = None
    strip: int | None = None
    foot: np.ndarray | None = None

    def point(self, nodes: np.ndarray) -> np.ndarray:
        """The target's position (2,) [m]: the node's, or the foot on the strip."""
        if self.node is not None:
            return nodes[self.node]
        assert self.foot is not None  # a strip target always has its foot point
        return self.foot


def _node_targets(
    n: int, nodes: np.ndarray, back: np.ndarray, exclude: set[int], join_dist: float, alive: np.ndarray
) -> list[_Target]:
    """Nodes with strips (``alive``) within ``join_dist`` [m] of node ``n``, not back along
    its own strip."""
    d = nodes - nodes[n]
    dist = np.hypot(*d.T)
    ok = (dist <= join_dist) & alive
    ok &= (d @ back) < 0.5 * dist * max(np.hypot(*back), 1e-12)  # > 60 deg from the strip
    return [_Target(float(dist[k]), node=int(k)) for k in np.flatnonzero(ok) if int(k) not in exclude]


def _strip_targets(
    n: int, nodes: np.ndarray, strips: list[_Strip], back: np.ndarray, opts: BuildOptions
) -> list[_Target]:
    """Interior points of strips not touching node ``n`` within ``join_dist`` [m] of it."""
    a = nodes[[s.a for s in strips]]
    b = nodes[[s.b for s in strips]]
    dist, t = points_segments_distance(nodes[n][None], a, b)
    dist, t = dist[0], t[0]
    length = np.hypot(*(b - a).T)
    ok = (dist <= opts.join_dist) & (t * length > opts.snap_tol) & ((1 - t) * length > opts.snap_tol)
    out = []
    for i in np.flatnonzero(ok):
        if n in (strips[i].a, strips[i].b):
            continue
        foot = a[i] + t[i] * (b[i] - a[i])
        d = foot - nodes[n]
        if float(d @ back) < 0.5 * dist[i] * max(np.hypot(*back), 1e-12):
            out.append(_Target(float(dist[i]), strip=int(i), foot=foot))
    return out


def _best_target(
    n: int,
    nodes: np.ndarray,
    strips: list[_Strip],
    back: np.ndarray,
    opts: BuildOptions,
    blocked: Blocked | None,
) -> _Target | None:
    """The nearest admissible join target of the dangling node ``n`` whose own strip points
    along ``back`` (a node is preferred to a strip point less than ``snap_tol`` nearer)."""
    alive = _degrees(len(nodes), strips) > 0
    cands = _node_targets(n, nodes, back, {n}, opts.join_dist, alive)
    cands += _strip_targets(n, nodes, strips, back, opts)
    cands.sort(
        key=lambda c: (
            c.dist - (opts.snap_tol if c.node is not None else 0.0),
            c.node if c.node is not None else -1,
            c.strip or -1,
        )
    )
    for c in cands:
        if blocked is None or not blocked(nodes[n], c.point(nodes)):
            return c
    return None


def _split_strip(nodes: list[np.ndarray], strips: list[_Strip], i: int, foot: np.ndarray) -> int:
    """Split strip ``i`` at ``foot`` [m]; returns the new node's index."""
    k = len(nodes)
    nodes.append(np.asarray(foot, float))
    s = strips[i]
    strips[i] = _Strip(s.a, k, s.width, s.kind, s.fwd, s.bwd, s.sources)
    strips.append(_Strip(k, s.b, s.width, s.kind, s.fwd, s.bwd, s.sources))
    return k


def _join_ends(
    nodes_arr: np.ndarray, strips: list[_Strip], opts: BuildOptions, blocked: Blocked | None
) -> tuple[np.ndarray, list[_Strip], int]:
    """Join every dangling end (in order of position) to its best target, unless that target
    is already its neighbour (the other end of a corner joined it first); returns the nodes
    (N', 2) [m], the strips and the number of connectors."""
    nodes = [p for p in nodes_arr]
    strips = list(strips)
    deg = _degrees(len(nodes), strips)
    ends = {}
    for s in strips:
        for n, other in ((s.a, s.b), (s.b, s.a)):
            if deg[n] == 1:
                ends[n] = (nodes[other] - nodes[n], s)
    joins = 0
    for n in sorted(ends, key=lambda k: (round(nodes[k][0], 3), round(nodes[k][1], 3))):
        back, own = ends[n]
        target = _best_target(int(n), np.array(nodes), strips, back, opts, blocked)
        if target is None:
            continue
        if target.node is not None:
            k = target.node
            touching = [s for s in strips if k in (s.a, s.b)]
            if any(n in (s.a, s.b) for s in touching):
                continue
            width = min([own.width] + [s.width for s in touching])
            kinds = {own.kind} | {s.kind for s in touching}
        else:
            assert target.strip is not None and target.foot is not None  # a strip target
            tgt = strips[target.strip]
            width, kinds = min(own.width, tgt.width), {own.kind, tgt.kind}
            k = _split_strip(nodes, strips, target.strip, target.foot)
        kind = CROSSWALK if kinds == {CROSSWALK} else SIDEWALK
        strips.append(_Strip(int(n), k, width, kind, True, True, frozenset(["join"])))
        joins += 1
    return np.array(nodes), strips, joins


# ---------------------------------------------------------------------------- 6. parts
def _parts(n: int, strips: list[_Strip]) -> list[list[int]]:
    """Strip indices of each connected part."""
    parent = list(range(n))

    def root(i: int) -> int:
        """Union-find root of ``i`` (with path halving)."""
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for s in strips:
        ra, rb = root(s.a), root(s.b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[int]] = {}
    for i, s in enumerate(strips):
        groups.setdefault(root(s.a), []).append(i)
    return list(groups.values())


def _part_summary(nodes: np.ndarray, strips: list[_Strip], part: list[int]) -> DroppedPart:
    """Size, length [m], centre [m] and sources of a connected part."""
    ids = sorted({k for i in part for k in (strips[i].a, strips[i].b)})
    length = sum(float(np.hypot(*(nodes[strips[i].a] - nodes[strips[i].b]))) for i in part)
    centre = nodes[ids].mean(axis=0)
    sources = sorted({src for i in part for src in strips[i].sources})
    return DroppedPart(len(ids), len(part), length, (float(centre[0]), float(centre[1])), tuple(sources))


def _select_parts(
    nodes: np.ndarray, strips: list[_Strip], keep: str
) -> tuple[list[_Strip], list[DroppedPart]]:
    """The strips kept and a summary of the parts dropped (largest total length kept)."""
    parts = _parts(len(nodes), strips)
    summaries = [_part_summary(nodes, strips, p) for p in parts]
    order = sorted(range(len(parts)), key=lambda i: (-summaries[i].length, summaries[i].centre))
    if keep == "all":
        return strips, []
    kept = parts[order[0]]
    return [strips[i] for i in sorted(kept)], [summaries[i] for i in order[1:]]


class MapImportWarning(UserWarning):
    """Something of an imported map was left out or guessed (dropped parts, bad tags)."""


def warn(message: str) -> None:
    """Emit a :class:`MapImportWarning` attributed to the first caller outside this package."""
    package = os.path.dirname(os.path.abspath(__file__))
    frame: FrameType | None = sys._getframe(1)
    level = 2
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(package):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, MapImportWarning, stacklevel=level)


def _warn_dropped(name: str, kept: list[_Strip], nodes: np.ndarray, dropped: list[DroppedPart]) -> None:
    """Warn about the parts left out, naming the largest."""
    if not dropped:
        return
    length = sum(float(np.hypot(*(nodes[s.a] - nodes[s.b]))) for s in kept)
    lost = sum(p.length for p in dropped)
    big = dropped[0]
    warn(
        f"map '{name}': kept the largest connected part ({len(kept)} strips, {length:.0f} m); "
        f"dropped {len(dropped)} other parts ({sum(p.n_strips for p in dropped)} strips, {lost:.0f} m), "
        f"the largest near ({big.centre[0]:.0f}, {big.centre[1]:.0f}) m from "
        f"{', '.join(big.sources[:4])}{' ...' if len(big.sources) > 4 else ''} "
        "(pass keep='all' to keep every part)"
    )


# ---------------------------------------------------------------------------- 7. names
def _to_graph(
    nodes: np.ndarray, strips: list[_Strip], name: str, opts: BuildOptions
) -> tuple[WalkGraph, dict[str, tuple[str, ...]]]:
    """The WalkGraph of the strips, nodes named in order of position."""
    used = sorted(
        {k for s in strips for k in (s.a, s.b)},
        key=lambda k: (round(float(nodes[k][0]), 3), round(float(nodes[k][1]), 3)),
    )
    digits = max(4, len(str(len(used) - 1)))
    names = {k: f"N{i:0{digits}d}" for i, k in enumerate(used)}
    node_objs = [Node(names[k], float(nodes[k][0]), float(nodes[k][1])) for k in used]
    edges, sources = [], {}
    for s in sorted(strips, key=lambda s: tuple(sorted((names[s.a], names[s.b])))):
        na, nb = names[s.a], names[s.b]
        for ok, u, v in ((s.fwd, na, nb), (s.bwd, nb, na)):
            if ok:
                edges.append(Edge(f"{u}->{v}", u, v, s.width, opts.v_ref, s.kind))
                sources[f"{u}->{v}"] = tuple(sorted(s.sources))
    graph = WalkGraph(node_objs, edges, name=name, allow_disconnected=opts.keep == "all")
    return graph, sources


def build_walk_graph(
    polylines: Sequence[Polyline],
    *,
    name: str = "imported",
    options: BuildOptions | None = None,
    blocked: Blocked | None = None,
) -> BuildResult:
    """Build a walk graph from walking polylines (see the module docstring for the steps).

    Parameters
    ----------
    polylines : sequence of Polyline
        Centre lines [m] with width, kind and direction.
    name : str
        Name of the graph.
    options : BuildOptions, optional
        Tolerances [m]; the defaults suit kerb-side sidewalks and zebra crossings.
    blocked : callable, optional
        ``blocked(p, q) -> bool``: connectors for which it returns True are not built (e.g.
        because they would run over a road).

    Returns
    -------
    BuildResult
        The graph, the dropped parts and the source of every edge.

    Raises
    ------
    MapError
        No polyline long enough, or bad options.
    """
    opts = (options or BuildOptions()).check()
    seg = _segments(polylines, opts)
    nodes, strips = _strips_from_segments(seg, opts)
    strips = _prune_stubs(nodes, strips, opts.min_stub)
    joins = 0
    if opts.join_dist > 0:
        nodes, strips, joins = _join_ends(nodes, strips, opts, blocked)
    kept, dropped = _select_parts(nodes, strips, opts.keep)
    _warn_dropped(name, kept, nodes, dropped)
    graph, sources = _to_graph(nodes, kept, name, opts)
    return BuildResult(graph, dropped, sources, joins)
