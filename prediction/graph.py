"""WalkGraph: the directed graph of walking strips (sidewalks, zebra crossings) of a map.

Each directed edge is a straight strip from its start node to its end node with a width [m], a
reference walking speed ``v_ref`` [m/s] and a kind (``"sidewalk"``, ``"crosswalk"`` or any
label). Both directions of a strip are separate edges.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from prediction.errors import MapError
from prediction.validation import check_positive, check_state

DEFAULT_V_REF = 1.3  # [m/s], typical adult walking speed


@dataclass(frozen=True)
class Node:
    """A graph node at ``(x, y)`` [m] in the world frame."""

    name: str
    x: float
    y: float

    @property
    def xy(self) -> np.ndarray:
        """Position, shape (2,) [m]."""
        return np.array([self.x, self.y])


@dataclass(frozen=True)
class Edge:
    """A directed walking strip.

    Attributes
    ----------
    id : str
        Unique id (by convention ``"start->end"``).
    start, end : str
        Node names.
    width : float
        Strip width [m]; a state is on the strip when its lateral offset is <= width / 2.
    v_ref : float
        Reference walking speed along the edge [m/s].
    kind : str
        ``"sidewalk"``, ``"crosswalk"`` or another label (plots, rasterisation).
    """

    id: str
    start: str
    end: str
    width: float = 2.0
    v_ref: float = DEFAULT_V_REF
    kind: str = "sidewalk"


@dataclass(frozen=True)
class EdgeGeometry:
    """Derived straight-line geometry of an edge (cached by :class:`WalkGraph`)."""

    p0: np.ndarray = field(repr=False)
    p1: np.ndarray = field(repr=False)
    length: float
    heading: float

    @property
    def direction(self) -> np.ndarray:
        """Unit vector from start to end."""
        return np.array([math.cos(self.heading), math.sin(self.heading)])


@dataclass(frozen=True)
class Location:
    """Where a state lies on an edge: along-track ``s`` [m] from the start and lateral offset."""

    edge: Edge
    along: float
    lateral: float


class WalkGraph:
    """Directed graph of walking strips with validation and state location.

    Parameters
    ----------
    nodes : iterable of Node or mapping name -> (x, y)
    edges : iterable of Edge
    name : str
        Map name used in messages.
    allow_disconnected : bool
        If False (default), a graph whose strips form more than one connected part is rejected
        with the parts listed.

    Raises
    ------
    MapError
        Empty graph, duplicate node or edge id, edge referring to an unknown node, zero-length
        edge, non-positive width or speed, or disconnected parts.
    """

    def __init__(
        self,
        nodes: Iterable[Node] | Mapping[str, Sequence[float]],
        edges: Iterable[Edge],
        *,
        name: str = "map",
        allow_disconnected: bool = False,
    ) -> None:
        self.name = name
        if isinstance(nodes, Mapping):
            nodes = [Node(k, float(v[0]), float(v[1])) for k, v in nodes.items()]
        self._nodes: dict[str, Node] = {}
        for n in nodes:
            if n.name in self._nodes:
                raise MapError(f"map '{name}': duplicate node name '{n.name}'")
            if not (math.isfinite(n.x) and math.isfinite(n.y)):
                raise MapError(f"map '{name}': node '{n.name}' has non-finite position")
            self._nodes[n.name] = n
        self._edges: dict[str, Edge] = {}
        self._geom: dict[str, EdgeGeometry] = {}
        for e in edges:
            self._add_edge(e)
        if not self._edges:
            raise MapError(f"map '{name}' has no edges: a walk graph needs at least one strip")
        self._out: dict[str, list[str]] = {n: [] for n in self._nodes}
        for e in self._edges.values():
            self._out[e.start].append(e.id)
        parts = self.connected_parts()
        if len(parts) > 1 and not allow_disconnected:
            listing = "; ".join("{" + ", ".join(sorted(p)) + "}" for p in parts)
            raise MapError(
                f"map '{name}' is disconnected: {len(parts)} parts that cannot reach each other: "
                f"{listing} (pass allow_disconnected=True to accept)"
            )
        self._build_arrays()

    def _add_edge(self, e: Edge) -> None:
        where = f"map '{self.name}', edge '{e.id}'"
        if e.id in self._edges:
            raise MapError(f"{where}: duplicate edge id")
        for role, node in (("start", e.start), ("end", e.end)):
            if node not in self._nodes:
                raise MapError(f"{where}: unknown {role} node '{node}' (known: {sorted(self._nodes)})")
        try:
            check_positive("width", e.width)
            check_positive("v_ref", e.v_ref)
        except ValueError as exc:
            raise MapError(f"{where}: {exc}") from None
        p0, p1 = self._nodes[e.start].xy, self._nodes[e.end].xy
        length = float(np.hypot(*(p1 - p0)))
        if length < 1e-6:
            raise MapError(f"{where}: zero-length edge (start and end nodes coincide)")
        heading = math.atan2(p1[1] - p0[1], p1[0] - p0[0])
        self._edges[e.id] = e
        self._geom[e.id] = EdgeGeometry(p0, p1, length, heading)

    def _build_arrays(self) -> None:
        ids = list(self._edges)
        self._ids = ids
        self._index = {eid: i for i, eid in enumerate(ids)}
        self._p0 = np.array([self._geom[i].p0 for i in ids])
        self._dir = np.array([self._geom[i].direction for i in ids])
        self._len = np.array([self._geom[i].length for i in ids])
        self._halfw = np.array([self._edges[i].width / 2 for i in ids])
        self._heading = np.array([self._geom[i].heading for i in ids])
        self._vref = np.array([self._edges[i].v_ref for i in ids])

    # ------------------------------------------------------------------ queries
    @property
    def nodes(self) -> dict[str, Node]:
        """Nodes by name (a copy)."""
        return dict(self._nodes)

    @property
    def edges(self) -> dict[str, Edge]:
        """Edges by id (a copy)."""
        return dict(self._edges)

    def edge(self, edge_id: str) -> Edge:
        """The edge with id ``edge_id``."""
        try:
            return self._edges[edge_id]
        except KeyError:
            raise MapError(f"map '{self.name}' has no edge '{edge_id}'") from None

    def geometry(self, edge_id: str) -> EdgeGeometry:
        """Straight-line geometry (endpoints, length [m], heading [rad]) of an edge."""
        self.edge(edge_id)
        return self._geom[edge_id]

    def edge_index(self, edge_id: str) -> int:
        """Row of the edge in the vectorised arrays."""
        return self._index[edge_id]

    @property
    def edge_ids(self) -> list[str]:
        """Edge ids in array order."""
        return list(self._ids)

    def arrays(self) -> dict[str, np.ndarray]:
        """Vectorised edge data: ``p0 (E,2)``, ``direction (E,2)``, ``length``, ``half_width``,
        ``heading``, ``v_ref`` (each ``(E,)``), rows in :attr:`edge_ids` order."""
        return {
            "p0": self._p0,
            "direction": self._dir,
            "length": self._len,
            "half_width": self._halfw,
            "heading": self._heading,
            "v_ref": self._vref,
        }

    def is_reverse(self, a: str, b: str) -> bool:
        """True if edge ``b`` runs back along edge ``a`` (``b.start == a.end``, ``b.end == a.start``)."""
        ea, eb = self.edge(a), self.edge(b)
        return ea.start == eb.end and ea.end == eb.start

    def successors(self, edge_id: str, *, allow_u_turn: bool = False) -> tuple[Edge, ...]:
        """Edges leaving the end node of ``edge_id`` (the reverse edge excluded by default)."""
        e = self.edge(edge_id)
        out = [self._edges[i] for i in self._out[e.end]]
        if not allow_u_turn:
            out = [o for o in out if o.end != e.start]
        return tuple(out)

    def connected_parts(self) -> list[set[str]]:
        """Node sets of the weakly connected parts (isolated nodes count as parts)."""
        adj: dict[str, set[str]] = {n: set() for n in self._nodes}
        for e in self._edges.values():
            adj[e.start].add(e.end)
            adj[e.end].add(e.start)
        seen: set[str] = set()
        parts = []
        for n in self._nodes:
            if n in seen:
                continue
            stack, part = [n], set()
            while stack:
                m = stack.pop()
                if m in part:
                    continue
                part.add(m)
                stack.extend(adj[m] - part)
            seen |= part
            parts.append(part)
        return parts

    # ------------------------------------------------------------------ location
    def project(self, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Along-track ``(E,)`` [m] and signed lateral ``(E,)`` [m] offsets of a point on every
        edge's centre line (left of the direction of travel is positive)."""
        d = np.asarray(point, float)[:2] - self._p0
        along = np.einsum("ij,ij->i", d, self._dir)
        lateral = self._dir[:, 0] * d[:, 1] - self._dir[:, 1] * d[:, 0]
        return along, lateral

    def on_strip_mask(self, point: np.ndarray) -> np.ndarray:
        """Edges whose strip (the rectangle extended by half a width at both ends, so corner
        squares are covered) contains the point, shape (E,) bool."""
        along, lateral = self.project(point)
        return (
            (np.abs(lateral) <= self._halfw + 1e-9)
            & (along >= -self._halfw - 1e-9)
            & (along <= self._len + self._halfw + 1e-9)
        )

    def locate(self, state: np.ndarray, *, nearest_if_off_map: bool = False) -> list[Location]:
        """Edges a state ``[x, y, v, theta]`` lies on: strip containment and heading within
        90 degrees of the edge's heading.

        Parameters
        ----------
        state : array_like, shape (4,)
        nearest_if_off_map : bool
            If True, a state on no strip is assigned to the nearest edge whose heading agrees
            (instead of raising).

        Returns
        -------
        list of Location
            Sorted by absolute lateral offset (best first).

        Raises
        ------
        MapError
            If the state is on no strip (with the nearest edge and its distance) or its heading
            disagrees with every strip it is on.
        """
        state = check_state("state", state)
        along, lateral = self.project(state)
        heading_ok = np.cos(state[3] - self._heading) >= -1e-9
        on = self.on_strip_mask(state)
        hits = np.flatnonzero(on & heading_ok)
        if hits.size == 0:
            dist = self._distance_to_strips(along, lateral)
            if nearest_if_off_map:
                cand = np.flatnonzero(heading_ok) if heading_ok.any() else np.arange(len(dist))
                hits = cand[[int(np.argmin(dist[cand]))]]
            elif on.any():
                names = ", ".join(self._ids[i] for i in np.flatnonzero(on))
                raise MapError(
                    f"state ({state[0]:.2f}, {state[1]:.2f}) with heading "
                    f"{math.degrees(state[3]):.0f} deg on map '{self.name}' lies on strips "
                    f"{names} but its heading is more than 90 deg from all of them"
                )
            else:
                i = int(np.argmin(dist))
                raise MapError(
                    f"state ({state[0]:.2f}, {state[1]:.2f}) is on no walking strip of map "
                    f"'{self.name}' (nearest edge '{self._ids[i]}' is {dist[i]:.2f} m away); "
                    "pass an off-map option to predict anyway"
                )
        locs = [Location(self._edges[self._ids[i]], float(along[i]), float(lateral[i])) for i in hits]
        return sorted(locs, key=lambda loc: abs(loc.lateral))

    def _distance_to_strips(self, along: np.ndarray, lateral: np.ndarray) -> np.ndarray:
        da = np.maximum(0.0, np.maximum(-self._halfw - along, along - self._len - self._halfw))
        dl = np.maximum(0.0, np.abs(lateral) - self._halfw)
        return np.hypot(da, dl)

    def distance_to_map(self, point: np.ndarray) -> float:
        """Distance [m] from a point to the nearest strip (0 inside one)."""
        along, lateral = self.project(np.asarray(point, float)[:2])
        return float(self._distance_to_strips(along, lateral).min())

    # ------------------------------------------------------------------ paths
    def shortest_paths(self, source_edge: str, target_edge: str) -> list[tuple[str, ...]]:
        """All shortest edge sequences (by length, no U-turns) from ``source_edge`` to
        ``target_edge``, both included. Ties within 1 mm are all returned."""
        self.edge(source_edge)
        self.edge(target_edge)
        best: dict[str, float] = {source_edge: 0.0}
        preds: dict[str, list[str]] = {source_edge: []}
        heap = [(0.0, source_edge)]
        while heap:
            dist, eid = heapq.heappop(heap)
            if dist > best.get(eid, math.inf) + 1e-9:
                continue
            for nxt in self.successors(eid):
                nd = dist + self._geom[nxt.id].length
                old = best.get(nxt.id, math.inf)
                if nd < old - 1e-3:
                    best[nxt.id] = nd
                    preds[nxt.id] = [eid]
                    heapq.heappush(heap, (nd, nxt.id))
                elif abs(nd - old) <= 1e-3 and eid not in preds[nxt.id]:
                    preds[nxt.id].append(eid)
        if target_edge not in best:
            return []

        def unwind(eid: str) -> list[tuple[str, ...]]:
            if eid == source_edge:
                return [(eid,)]
            return [p + (eid,) for q in preds[eid] for p in unwind(q)]

        return unwind(target_edge)

    def __repr__(self) -> str:
        return f"WalkGraph({self.name!r}, {len(self._nodes)} nodes, {len(self._edges)} edges)"
