"""The paper's qualitative comparison figures of the RL baseline and the LQR model (Figs. 4, 5).

:func:`fig4_rl_vs_lqr` (goal ``g = [10, 3.5]``, start ``x0 = [-3.5, -10, 1, pi/2]``: RL samples,
means and 99 % ellipses beside the LQR prediction pruned to the branches reaching ``g``) and
:func:`fig5_symmetric_goal` (a goal reached by two symmetric shortest paths: the RL's single
sample covariance spans both, the LQR branches). ``pedmpc compare`` draws both.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from prediction.baselines.rl import RLParams, RLPredictor
    from prediction.contract import Branch, Prediction
    from prediction.graph import WalkGraph
    from prediction.lqr import LQRPredictor

FIG4_START = (-3.5, -10.0, 1.0, math.pi / 2)
FIG4_GOAL = (10.0, 3.5)
FIG5_START = (-3.5, -3.5, 1.0, math.pi / 4)
FIG5_GOAL = (3.5, 3.5)


def _with_branches(pred: Prediction, keep: list[Branch]) -> Prediction:
    """``pred`` restricted to the branches ``keep``, weights renormalised."""
    from prediction.contract import Branch, Prediction

    total = sum(b.weight for b in keep)
    return Prediction(
        pred.ts,
        pred.horizon,
        tuple(Branch(b.edges, b.means, b.covs, b.switch_steps, b.weight / total, b.samples) for b in keep),
    )


def branches_reaching(pred: Prediction, graph: WalkGraph, goal: tuple[float, float]) -> Prediction:
    """The LQR prediction restricted to branches following an edge whose strip contains
    ``goal`` (weights renormalised)."""

    on = set(np.asarray(graph.edge_ids)[graph.on_strip_mask(np.asarray(goal, float))])
    keep = [b for b in pred.branches if on & set(b.edges)]
    if not keep:
        return pred
    return _with_branches(pred, keep)


def _two_panels(
    graph: WalkGraph,
    rl_pred: Prediction,
    lqr_pred: Prediction,
    goal: tuple[float, float],
    limits: tuple[float, float, float, float],
    title: str,
    path: Path,
) -> Path:
    """RL (left) and LQR (right) predictions on the map, with the goal, written to ``path``."""
    import matplotlib.pyplot as plt

    from prediction.contract import Branch, Prediction
    from prediction.plotting import plot_map, plot_prediction

    fig, axes = plt.subplots(1, 2, figsize=(12.5, 7.0), constrained_layout=True)
    for ax, pred, name in ((axes[0], rl_pred, "RL-based model [17]"), (axes[1], lqr_pred, "LQR-based model")):
        plot_map(graph, ax, show_nodes=False)
        for b in pred.branches:  # samples drawn here, darker than the crosswalk colour
            if b.samples is not None:
                for smp in b.samples:
                    ax.plot(smp[:, 0], smp[:, 1], color="orange", lw=0.4, alpha=0.6, zorder=2)
        bare = Prediction(
            pred.ts,
            pred.horizon,
            tuple(Branch(b.edges, b.means, b.covs, b.switch_steps, b.weight) for b in pred.branches),
        )
        plot_prediction(bare, ax, every=10, mark_switches=False)
        ax.plot(*goal, "r*", ms=12, zorder=7)
        ax.set_xlim(limits[0], limits[1])
        ax.set_ylim(limits[2], limits[3])
        n = pred.n_branches
        ax.set_title(f"{name}: {n} branch{'es' if n > 1 else ''}, {pred.horizon * pred.ts:.0f} s")
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color="orange", lw=1, label="samples (RL)"),
        Line2D([], [], color="tab:blue", lw=1.2, label="mean"),
        Line2D([], [], color="tab:red", lw=0.8, label="99 % ellipse (every 1 s)"),
        Line2D([], [], color="g", marker="*", ls="", ms=10, label="start"),
        Line2D([], [], color="r", marker="*", ls="", ms=10, label="goal"),
    ]
    axes[1].legend(handles=handles, loc="lower right", fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _predictors(
    goal: tuple[float, float], params: RLParams | None, seed: int, **cache: Any
) -> tuple[WalkGraph, RLPredictor, LQRPredictor]:
    """The paper map, the RL predictor heading to ``goal`` and the LQR predictor."""
    from prediction.baselines.rl import RLPredictor
    from prediction.lqr import LQRPredictor
    from prediction.maps import paper_intersection

    graph = paper_intersection()
    rl = RLPredictor(graph, goals={"g": goal}, params=params, seed=seed, **cache)
    return graph, rl, LQRPredictor(graph)


def fig4_rl_vs_lqr(
    path: str | Path, *, params: RLParams | None = None, horizon: int = 200, seed: int = 0, **cache: Any
) -> Path:
    """The paper's Fig. 4: RL (left) and LQR pruned to the branches reaching ``g`` (right).

    Parameters
    ----------
    path : str or Path
        PNG to write.
    params : RLParams, optional
    horizon : int
        Steps of 0.1 s.
    seed : int
        RL sampling seed.
    **cache
        ``cache_dir=`` passed to :class:`RLPredictor`.
    """
    graph, rl, lqr = _predictors(FIG4_GOAL, params, seed, **cache)
    x0 = np.array(FIG4_START)
    rl_pred = rl.predict(x0, horizon=horizon)
    lqr_pred = branches_reaching(lqr.predict(x0, horizon=horizon), graph, FIG4_GOAL)
    return _two_panels(
        graph,
        rl_pred,
        lqr_pred,
        FIG4_GOAL,
        (-9.0, 14.0, -14.0, 8.0),
        f"Fig. 4: x0 = [-3.5, -10, 1, pi/2], goal g = [10, 3.5] "
        f"(RL alpha = {rl.params.alpha:g}, {rl.params.n_samples} samples)",
        Path(path),
    )


def fig5_symmetric_goal(
    path: str | Path, *, params: RLParams | None = None, horizon: int = 100, seed: int = 0, **cache: Any
) -> Path:
    """The paper's Fig. 5: a goal reached by two symmetric shortest paths.

    The pedestrian stands at the south-west corner heading north-east; the goal is the
    north-east corner, reached equally fast through the south and east crossings or through the
    west and north ones. The RL's single sample covariance spans both routes; the LQR prediction
    (pruned to the branches reaching the goal) has one branch per route.
    """
    graph, rl, lqr = _predictors(FIG5_GOAL, params, seed, **cache)
    x0 = np.array(FIG5_START)
    rl_pred = rl.predict(x0, horizon=horizon)
    lqr_pred = branches_reaching(lqr.predict(x0, horizon=horizon), graph, FIG5_GOAL)
    lqr_pred = _one_per_route(lqr_pred, graph, FIG5_GOAL)
    return _two_panels(
        graph,
        rl_pred,
        lqr_pred,
        FIG5_GOAL,
        (-9.0, 9.0, -9.0, 9.0),
        "Fig. 5: symmetric shortest paths, x0 = [-3.5, -3.5, 1, pi/4], goal "
        f"[3.5, 3.5] (RL alpha = {rl.params.alpha:g})",
        Path(path),
    )


def _one_per_route(pred: Prediction, graph: WalkGraph, goal: tuple[float, float]) -> Prediction:
    """Per route to the node nearest ``goal`` (edge prefix up to the first edge ending there),
    keep the branch whose final mean is closest to the goal (weights renormalised)."""

    g = np.asarray(goal, float)
    nodes = graph.nodes
    node = min(nodes, key=lambda n: float(np.hypot(*(nodes[n].xy - g))))
    best: dict[tuple[str, ...], tuple[float, Branch]] = {}
    for b in pred.branches:
        ends = [k for k, e in enumerate(b.edges) if graph.edge(e).end == node]
        if not ends:
            continue
        route = b.edges[: ends[0] + 1]
        dist = float(np.hypot(*(b.means[-1, :2] - g)))
        if route not in best or dist < best[route][0]:
            best[route] = (dist, b)
    keep = [b for _, b in best.values()]
    if not keep:
        return pred
    return _with_branches(pred, keep)
