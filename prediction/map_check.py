"""How well a walk graph fits a set of pedestrian tracks (``pedmpc map check``).

A moving sample (speed at least ``min_speed``) is *on the map* when it lies inside a strip
(the rectangle of :meth:`~prediction.graph.WalkGraph.on_strip_mask`: within half the width of
the centre line, and within half the width past either end) whose directed edge heading agrees
with the sample's heading within 90 deg. That is the test the predictors use to decide whether a
pedestrian follows the graph. For the other samples the report gives the distance to the nearest
strip (0 for a sample inside a strip walked against every direction it has). Per strip (an
undirected pair of edges) it counts the on-map samples that strip explains: each sample goes to
the agreeing edge with the smallest lateral offset, and the counts are split by direction.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from prediction.errors import DataError
from prediction.graph import WalkGraph

CHUNK = 20_000
"""Samples handled at once (bounds memory to about CHUNK x edges x 8 bytes x a few arrays)."""


@dataclass(frozen=True)
class StripUsage:
    """On-map samples explained by one strip."""

    strip: str
    kind: str
    width: float
    length: float
    forward: int
    backward: int
    share: float


@dataclass(frozen=True)
class MapCheckReport:
    """Fit of a map to tracks; see the module docstring for the definitions.

    Attributes
    ----------
    map_name : str
    n_tracks, n_moving : int
        Tracks given and moving samples counted.
    on_map_share : float
        Share of the moving samples on a strip with heading agreement.
    off_distance_m : dict
        Percentiles ``p50, p90, p99, max`` of the distance [m] of the other samples to the
        nearest strip (NaN when there are none).
    strips : tuple of StripUsage
        Per strip, busiest first.
    """

    map_name: str
    n_tracks: int
    n_moving: int
    on_map_share: float
    off_distance_m: dict[str, float]
    strips: tuple[StripUsage, ...]

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        return asdict(self)

    def format_table(self) -> str:
        """A plain-text summary and the per-strip table."""
        d = self.off_distance_m
        lines = [
            f"map {self.map_name!r}: {self.n_moving} moving samples of {self.n_tracks} "
            f"tracks, {self.on_map_share:.1%} on a strip with heading agreement",
            f"off-map distance to the nearest strip [m]: p50 {d['p50']:.2f}, "
            f"p90 {d['p90']:.2f}, p99 {d['p99']:.2f}, max {d['max']:.2f}",
            "",
            f"{'strip':28s} {'kind':10s} {'width':>6s} {'length':>7s} {'fwd':>7s} {'back':>7s} {'share':>6s}",
        ]
        lines += [
            f"{s.strip:28s} {s.kind:10s} {s.width:6.2f} {s.length:7.2f} {s.forward:7d} "
            f"{s.backward:7d} {s.share:6.1%}"
            for s in self.strips
        ]
        unused = [s.strip for s in self.strips if s.forward + s.backward == 0]
        if unused:
            lines.append(f"unused strips: {', '.join(unused)}")
        return "\n".join(lines)


def _moving_states(tracks: Sequence, min_speed: float) -> np.ndarray:
    parts = [tr.states[np.isfinite(tr.states).all(axis=1) & (tr.speed >= min_speed)] for tr in tracks]
    return np.concatenate(parts) if parts else np.zeros((0, 4))


def _assign(graph: WalkGraph, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: the agreeing edge with the smallest lateral offset (-1: none), and the
    distance to the nearest strip [m] (0 inside one)."""
    arr = graph.arrays()
    d = states[:, None, :2] - arr["p0"][None]
    along = np.einsum("nej,ej->ne", d, arr["direction"])
    lateral = arr["direction"][:, 0] * d[..., 1] - arr["direction"][:, 1] * d[..., 0]
    hw, length = arr["half_width"], arr["length"]
    inside = (np.abs(lateral) <= hw + 1e-9) & (along >= -hw - 1e-9) & (along <= length + hw + 1e-9)
    agree = np.cos(states[:, 3:4] - arr["heading"][None]) >= -1e-9
    score = np.where(inside & agree, np.abs(lateral), np.inf)
    edge = np.where(np.isfinite(score).any(axis=1), np.argmin(score, axis=1), -1)
    out_along = np.maximum(np.maximum(-hw - along, along - length - hw), 0.0)
    out_lat = np.maximum(np.abs(lateral) - hw, 0.0)
    return edge, np.hypot(out_along, out_lat).min(axis=1)


def _usage(graph: WalkGraph, edge: np.ndarray) -> tuple[StripUsage, ...]:
    ids = graph.edge_ids
    counts = np.bincount(edge[edge >= 0], minlength=len(ids))
    total = max(int(counts.sum()), 1)
    out, done = [], set()
    for i, eid in enumerate(ids):
        if eid in done:
            continue
        e = graph.edge(eid)
        rev = next(
            (j for j, r in enumerate(ids) if r not in done and j != i and graph.is_reverse(eid, r)), None
        )
        done.update({eid} | ({ids[rev]} if rev is not None else set()))
        back = int(counts[rev]) if rev is not None else 0
        out.append(
            StripUsage(
                f"{e.start}-{e.end}",
                e.kind,
                float(e.width),
                float(graph.geometry(eid).length),
                int(counts[i]),
                back,
                (int(counts[i]) + back) / total,
            )
        )
    return tuple(sorted(out, key=lambda s: (-(s.forward + s.backward), s.strip)))


def map_check(graph: WalkGraph, tracks: Sequence, *, min_speed: float = 0.3) -> MapCheckReport:
    """Score how well ``graph`` fits ``tracks`` (in the map's frame).

    Parameters
    ----------
    graph : WalkGraph
    tracks : sequence of Track
        ``prediction.evaluation.datasets.Track`` objects (``states`` ``(n, 4)`` ``[x, y, v,
        theta]``, ``speed``).
    min_speed : float
        Samples at least this fast [m/s] are counted.

    Raises
    ------
    DataError
        No finite sample at or above ``min_speed``.
    """
    states = _moving_states(tracks, min_speed)
    if len(states) == 0:
        raise DataError(
            f"map check: no finite sample at or above min_speed = {min_speed} m/s in {len(tracks)} tracks"
        )
    edge = np.empty(len(states), int)
    dist = np.empty(len(states))
    for i in range(0, len(states), CHUNK):
        edge[i : i + CHUNK], dist[i : i + CHUNK] = _assign(graph, states[i : i + CHUNK])
    off = dist[edge < 0]
    pct = (
        dict(zip(("p50", "p90", "p99"), np.percentile(off, [50, 90, 99]).tolist(), strict=True))
        | {"max": float(off.max())}
        if off.size
        else dict.fromkeys(("p50", "p90", "p99", "max"), float("nan"))
    )
    return MapCheckReport(
        graph.name,
        len(tracks),
        len(states),
        float((edge >= 0).mean()),
        {k: float(v) for k, v in pct.items()},
        _usage(graph, edge),
    )
