"""Matplotlib drawings of maps and predictions (matplotlib is imported lazily)."""

from __future__ import annotations

from typing import Any

import numpy as np

from prediction.contract import Prediction
from prediction.graph import WalkGraph

STRIP_COLOURS = {"sidewalk": "#c9c9c9", "crosswalk": "#f2e6a0"}


def strips(graph: WalkGraph) -> list[tuple[Any, np.ndarray]]:
    """One ``(edge, corners (4, 2))`` per walking strip (the two directions of a strip give one
    polygon): the rectangle of the edge's width around its centre line, extended by half a
    width at both ends, as used for locating states (:meth:`WalkGraph.on_strip_mask`)."""
    out = []
    drawn: set[frozenset[str]] = set()
    for e in graph.edges.values():
        key = frozenset((e.start, e.end))
        if key in drawn:
            continue
        drawn.add(key)
        g = graph.geometry(e.id)
        u = g.direction
        n = np.array([-u[1], u[0]]) * e.width / 2
        ext = u * e.width / 2
        a, b = g.p0 - ext, g.p1 + ext
        out.append((e, np.array([a + n, b + n, b - n, a - n])))
    return out


def _axes(ax: Any) -> Any:
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(7, 7))
    return ax


def plot_map(
    graph: WalkGraph, ax: Any = None, *, show_nodes: bool = True, show_switch_distance: float | None = None
) -> Any:
    """Draw the walking strips (filled by kind), centre lines and nodes; returns the axes.

    Parameters
    ----------
    show_switch_distance : float, optional
        Draw circles of this radius [m] around the nodes (the paper's switching distance ``d``).
    """
    from matplotlib.patches import Circle, Polygon

    ax = _axes(ax)
    for e, poly in strips(graph):
        g = graph.geometry(e.id)
        ax.add_patch(Polygon(poly, closed=True, fc=STRIP_COLOURS.get(e.kind, "#dddddd"), ec="none", zorder=0))
        ax.plot([g.p0[0], g.p1[0]], [g.p0[1], g.p1[1]], color="#8e44ad", lw=0.8, zorder=1)
    if show_nodes:
        xy = np.array([n.xy for n in graph.nodes.values()])
        ax.plot(xy[:, 0], xy[:, 1], "o", ms=4, mfc="white", mec="k", zorder=2)
        if show_switch_distance:
            for p in xy:
                ax.add_patch(Circle(p, show_switch_distance, fill=False, ec="k", lw=0.4))
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return ax


def plot_prediction(
    pred: Prediction,
    ax: Any = None,
    *,
    confidence: float = 0.99,
    every: int = 10,
    colour: str = "tab:red",
    mean_colour: str = "tab:blue",
    label: str | None = None,
    mark_switches: bool = True,
) -> Any:
    """Draw every branch's mean path and its ``confidence`` ellipses every ``every`` steps."""
    from matplotlib.patches import Ellipse

    ax = _axes(ax)
    ell = pred.ellipses(confidence)
    for i, b in enumerate(pred.branches):
        if b.samples is not None:
            for smp in b.samples[: min(len(b.samples), 100)]:
                ax.plot(smp[:, 0], smp[:, 1], color="gold", lw=0.3, alpha=0.5, zorder=2)
        ax.plot(
            b.means[:, 0], b.means[:, 1], color=mean_colour, lw=1.2, zorder=4, label=label if i == 0 else None
        )
        for k in range(every, pred.horizon + 1, every):
            ax.add_patch(
                Ellipse(
                    ell.centers[i, k],
                    2 * ell.semi_axes[i, k, 0],
                    2 * ell.semi_axes[i, k, 1],
                    angle=float(np.degrees(ell.angles[i, k])),
                    fill=False,
                    ec=colour,
                    lw=0.6,
                    zorder=3,
                )
            )
        if mark_switches and b.switch_steps:
            sw = b.means[list(b.switch_steps), :2]
            ax.plot(sw[:, 0], sw[:, 1], "k*", ms=5, zorder=5)
    x0 = pred.branches[0].means[0]
    ax.plot(x0[0], x0[1], "g*", ms=10, zorder=6)
    ax.set_aspect("equal")
    return ax


def plot_tracks(
    tracks: Any,
    ax: Any = None,
    *,
    max_tracks: int = 3000,
    color: str = "#1f77b4",
    lw: float = 0.4,
    alpha: float = 0.5,
) -> Any:
    """Draw pedestrian tracks as thin lines over a map; returns the axes.

    Parameters
    ----------
    tracks : sequence of Track
        Objects with ``xy`` ``(n, 2)`` positions [m] in the map's frame.
    max_tracks : int
        Draw at most this many, evenly spaced through the sequence (a large dataset stays
        readable and fast to draw).
    """
    ax = _axes(ax)
    step = max(1, -(-len(tracks) // max_tracks))
    for tr in list(tracks)[::step]:
        ax.plot(tr.xy[:, 0], tr.xy[:, 1], color=color, lw=lw, alpha=alpha, zorder=3)
    ax.set_aspect("equal")
    return ax
