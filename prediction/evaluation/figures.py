"""Figures of the evaluation: map overlays and the analogues of the paper's Figs. 8-12.

matplotlib is imported inside the functions; every function takes ``ax=None`` (or writes a file)
and returns the axes / figure path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from prediction.contract import Prediction
from prediction.evaluation.datasets import Track
from prediction.graph import WalkGraph

COLOURS = {"lqr": "tab:blue", "lqr-relinearised": "tab:purple", "cv": "tab:orange", "rl": "tab:green"}
"""Line colours of registry predictors (:mod:`prediction.registry`); others take ``C<i>``."""


def _colour(name: str, i: int) -> str:
    return COLOURS.get(name, f"C{i % 10}")


def plot_dut_overlay(
    graph: WalkGraph,
    tracks: Sequence[Track],
    path: str | Path | None = None,
    *,
    root: str | Path | None = None,
    clip: str = "intersection_01",
    ax: Any = None,
) -> Any:
    """Map (strips, centre lines, nodes) and aligned tracks over a DUT background image.

    The background is drawn in the map frame (y down, so the y axis is inverted); road-crossing
    tracks are drawn in red, others in cyan. ``docs/figures/dut_map_overlay.png`` is::

        python -c "from prediction.evaluation import load_dut; \\
          from prediction.evaluation.figures import plot_dut_overlay; \\
          from prediction.maps import get_map; \\
          plot_dut_overlay(get_map('dut_intersection'), load_dut(), \\
                           'docs/figures/dut_map_overlay.png')"
    """
    import matplotlib.pyplot as plt

    from prediction.evaluation.datasets import dut_background
    from prediction.plotting import plot_map

    if ax is None:
        _, ax = plt.subplots(figsize=(10, 9))
    im, ext = dut_background(clip, root)
    ax.imshow(im, extent=ext, zorder=-2)
    plot_map(graph, ax=ax)
    for p in ax.patches:
        p.set_alpha(0.45)
    for tr in tracks:
        cross = "road_crossing" in tr.labels
        ax.plot(tr.x, tr.y, lw=0.35, alpha=0.6, color="red" if cross else "cyan", zorder=3)
    for name, n in graph.nodes.items():
        ax.annotate(name, n.xy, fontsize=7, xytext=(3, 3), textcoords="offset points", zorder=6)
    xy = np.concatenate([t.xy for t in tracks]) if tracks else np.zeros((1, 2))
    ax.set_xlim(min(ext[0], xy[:, 0].min()) - 1, max(ext[1], xy[:, 0].max()) + 1)
    ax.set_ylim(max(ext[2], xy[:, 1].max()) + 1, min(ext[3], xy[:, 1].min()) - 1)
    ax.set_title(
        f"{graph.name}: map over background {clip}, {len(tracks)} aligned tracks (red: road crossing)",
        fontsize=9,
    )
    if path is not None:
        ax.figure.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(ax.figure)
    return ax


def plot_prediction_vs_track(
    predictions: dict[str, Prediction],
    track: Track,
    start: int,
    graph: WalkGraph | None = None,
    path: str | Path | None = None,
    *,
    every: int = 10,
    y_down: bool = False,
    ax: Any = None,
) -> Any:
    """Analogue of Figs. 8/9: predictions from sample ``start`` of ``track`` against the
    measured track (dotted black); one panel per predictor when ``ax`` is None."""
    import matplotlib.pyplot as plt

    from prediction.plotting import plot_map, plot_prediction

    names = list(predictions)
    if ax is None:
        ncol = 2 if len(names) > 2 else len(names)
        nrow = -(-len(names) // ncol)
        fig, grid = plt.subplots(nrow, ncol, figsize=(7 * ncol, 5.5 * nrow), squeeze=False)
        axes = list(grid.ravel()[: len(names)])
        for extra in grid.ravel()[len(names) :]:
            extra.set_visible(False)
    else:
        axes = [ax] * len(names)
        fig = ax.figure
    for i, (name, a) in enumerate(zip(names, axes, strict=True)):
        if graph is not None:
            plot_map(graph, ax=a, show_nodes=False)
        plot_prediction(predictions[name], ax=a, every=every, mean_colour=_colour(name, i), label=name)
        a.plot(track.x, track.y, "k:", lw=1.2, label="measured")
        a.plot(track.x[start], track.y[start], "ko", ms=4)
        a.set_title(f"{name}: {track.id}, t = {track.t[start]:.1f} s", fontsize=9)
        a.legend(fontsize=7, loc="best")
        pad = 3.0
        allxy = np.concatenate([track.xy] + [b.means[:, :2] for b in predictions[name].branches])
        a.set_xlim(allxy[:, 0].min() - pad, allxy[:, 0].max() + pad)
        lo, hi = allxy[:, 1].min() - pad, allxy[:, 1].max() + pad
        a.set_ylim((hi, lo) if y_down else (lo, hi))
    if path is not None:
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
    return axes


def plot_metric_vs_horizon(
    table: list[dict],
    metric: str,
    path: str | Path | None = None,
    *,
    mode: str = "pruned",
    subset: str = "all",
    ylabel: str | None = None,
    reference: float | None = None,
    ax: Any = None,
) -> Any:
    """Analogue of Figs. 10-12 (and coverage): one line per predictor of ``metric`` against the
    horizon, from the runner's result rows."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4))
    rows = [r for r in table if r["mode"] == mode and r["subset"] == subset]
    names = list(dict.fromkeys(r["predictor"] for r in rows))
    for i, name in enumerate(names):
        rr = sorted((r for r in rows if r["predictor"] == name), key=lambda r: r["horizon_s"])
        ax.plot(
            [r["horizon_s"] for r in rr],
            [r[metric] for r in rr],
            "o-",
            ms=3,
            color=_colour(name, i),
            label=name,
        )
    if reference is not None:
        ax.axhline(reference, color="k", lw=0.8, ls="--")
    ax.set_xlabel("prediction horizon [s]")
    ax.set_ylabel(ylabel or metric)
    ax.set_title(f"{ylabel or metric} ({mode}, {subset})", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if path is not None:
        ax.figure.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(ax.figure)
    return ax
