"""Figures of one evaluation run: the analogues of the paper's Figs. 8-12 plus coverage."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from prediction.contract import Predictor
from prediction.evaluation.datasets import Track
from prediction.evaluation.figures import plot_metric_vs_horizon, plot_prediction_vs_track
from prediction.evaluation.runner import EvaluationResult
from prediction.graph import WalkGraph


def example_track(
    tracks: Sequence[Track],
    *,
    label: str = "road_crossing",
    min_duration: float = 8.0,
    graph: WalkGraph | None = None,
    start_s: float = 1.0,
) -> Track:
    """A deterministic example: the road-crossing (else any) track closest to ``min_duration``
    seconds long among the longer ones, ties broken by id; with a ``graph``, only tracks
    whose state ``start_s`` after their start is on the map."""
    from prediction.evaluation.runner import off_map_mask

    pool = [t for t in tracks if label in t.labels] or list(tracks)
    if graph is not None:
        k = [min(round(start_s / t.ts), len(t) - 1) if len(t) > 1 else 0 for t in pool]
        on = [not off_map_mask(graph, t.states[i : i + 1])[0] for t, i in zip(pool, k, strict=True)]
        pool = [t for t, o in zip(pool, on, strict=True) if o] or pool
    longer = [t for t in pool if t.duration >= min_duration] or pool
    return sorted(longer, key=lambda t: (t.duration, t.id))[0]


def jaywalk_example(tracks: Sequence[Track], graph: WalkGraph, *, min_duration: float = 8.0) -> Track:
    """A road-crossing track of at least ``min_duration`` s that spends the largest share of
    its samples off the map (the paper's Fig. 9: a non road-code-abiding crossing)."""
    from prediction.evaluation.runner import off_map_mask

    pool = [t for t in tracks if "road_crossing" in t.labels and t.duration >= min_duration]
    pool = pool or list(tracks)
    share = [float(off_map_mask(graph, t.states).mean()) for t in pool]
    return pool[int(np.argmax(share))]


def draw_figures(
    result: EvaluationResult,
    tracks: Sequence[Track],
    predictors: dict[str, Predictor],
    graph: WalkGraph | None,
    folder: str | Path,
    *,
    prefix: str = "eval",
    horizon_s: float = 5.0,
    y_down: bool = False,
) -> list[Path]:
    """Write the figures of a run into ``folder``; returns their paths.

    * ``<prefix>_fig08_prediction.png``: every predictor's prediction (``horizon_s``) from one
      start point of an example track, against the measured track;
    * ``<prefix>_fig09_lqr_times.png``: the LQR prediction from three start times of a
      jaywalking track (:func:`jaywalk_example`);
    * ``<prefix>_fig10_l2.png``: eq. 8 l2 error and mean Euclidean error against horizon;
    * ``<prefix>_fig11_delta_f.png``, ``<prefix>_fig12_delta_lambda.png``: eqs. 9, 10;
    * ``<prefix>_coverage.png``: 99 % ellipse coverage against horizon.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ts = result.config.ts
    H = round(horizon_s / ts)
    tr = example_track(tracks, graph=graph)
    k0 = min(round(1.0 / ts), len(tr) - 2)
    preds = {n: p.predict(tr.states[k0], horizon=H) for n, p in predictors.items()}
    p8 = folder / f"{prefix}_fig08_prediction.png"
    plot_prediction_vs_track(preds, tr, k0, graph, p8, y_down=y_down)
    paths = [p8]
    lqr_name = next((n for n in predictors if n.startswith("lqr")), None)
    if lqr_name is not None:
        tr = jaywalk_example(tracks, graph) if graph is not None else tr
        paths.append(
            _draw_lqr_times(
                predictors[lqr_name],
                lqr_name,
                tr,
                graph,
                H,
                ts,
                folder / f"{prefix}_fig09_lqr_times.png",
                y_down=y_down,
            )
        )
    subsets = [s for s in dict.fromkeys(r["subset"] for r in result.rows) if "[" not in s]
    paths.append(_draw_errors(result.rows, subsets, folder / f"{prefix}_fig10_l2.png"))
    for metric, fig_name, label, ref in (
        ("delta_f", "fig11_delta_f", "eq. 9 Delta_F [m^2]", None),
        ("delta_lambda", "fig12_delta_lambda", "eq. 10 Delta_Lambda [m^4]", 0.0),
        ("coverage", "coverage", "99 % ellipse coverage", 0.99),
    ):
        paths.append(
            _draw_metric(result.rows, subsets, metric, label, ref, folder / f"{prefix}_{fig_name}.png")
        )
    return paths


def _save(fig: Any, path: Path) -> Path:
    """Write ``fig`` to ``path`` (110 dpi, tight) and close it."""
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _draw_lqr_times(
    predictor: Predictor,
    name: str,
    tr: Track,
    graph: WalkGraph | None,
    horizon: int,
    ts: float,
    path: Path,
    *,
    y_down: bool,
) -> Path:
    """Fig. 9: the prediction of ``predictor`` from three start times (10, 40, 70 % of the
    track, at least 0.4 s in) of ``tr``, ``horizon`` steps of ``ts`` [s]."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(18, 5.5))
    for a, frac in zip(axes, (0.1, 0.4, 0.7), strict=True):
        k = max(round(0.4 / ts), int(frac * (len(tr) - 1)))
        plot_prediction_vs_track(
            {name: predictor.predict(tr.states[k], horizon=horizon)}, tr, k, graph, None, ax=a, y_down=y_down
        )
    return _save(fig, path)


def _draw_errors(rows: list[dict[str, Any]], subsets: list[str], path: Path) -> Path:
    """Fig. 10: eq. 8 l2 error and mean Euclidean error against horizon, a row per subset."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(subsets), 2, figsize=(12, 4 * len(subsets)), squeeze=False)
    for i, sub in enumerate(subsets):
        plot_metric_vs_horizon(
            rows, "l2", subset=sub, ax=axes[i, 0], ylabel="eq. 8 l2 error (norm of mean error) [m]"
        )
        plot_metric_vs_horizon(
            rows, "mean_euclidean", subset=sub, ax=axes[i, 1], ylabel="mean Euclidean error [m]"
        )
    return _save(fig, path)


def _draw_metric(
    rows: list[dict[str, Any]],
    subsets: list[str],
    metric: str,
    label: str,
    reference: float | None,
    path: Path,
) -> Path:
    """One metric against horizon, a panel per subset (symlog for ``delta_lambda``, the
    0.97-1 band for ``coverage``)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(subsets), figsize=(6 * len(subsets), 4), squeeze=False)
    for a, sub in zip(axes[0], subsets, strict=True):
        plot_metric_vs_horizon(rows, metric, subset=sub, ax=a, ylabel=label, reference=reference)
        if metric == "delta_lambda":
            a.set_yscale("symlog", linthresh=0.1)
        if metric == "coverage":
            a.axhspan(0.97, 1.0, color="g", alpha=0.1)
            lo = min(0.5, float(np.nanmin([r["coverage"] for r in rows])))
            a.set_ylim(lo, 1.01)
    return _save(fig, path)


def draw_cv_figures(rows: list[dict], folder: str | Path, *, prefix: str = "dut_cv") -> list[Path]:
    """Held-out (cross-validated) before/after figures: mean Euclidean error, NLL and 99 %
    coverage against horizon, for all tracks and road-crossing ones (pruned mode).

    ``rows`` are :attr:`~prediction.evaluation.identification.CrossValidation.rows`;
    ``docs/figures/dut_cv_before_after.png`` is::

        python -c "from prediction.evaluation.identification import cross_validate; \\
          from prediction.evaluation import load_dut; from prediction.maps import get_map; \\
          from prediction.evaluation.report import draw_cv_figures; \\
          cv = cross_validate(load_dut(), get_map('dut_intersection'), n_jobs=2); \\
          draw_cv_figures(cv.rows, 'docs/figures')"
    """
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    subsets = list(dict.fromkeys(r["subset"] for r in rows))
    metrics = (
        ("mean_euclidean", "mean Euclidean error [m]", None),
        ("nll", "NLL [nats]", None),
        ("coverage", "99 % ellipse coverage", 0.99),
    )
    fig, axes = plt.subplots(len(subsets), len(metrics), figsize=(18, 4.2 * len(subsets)), squeeze=False)
    for i, sub in enumerate(subsets):
        for j, (m, label, ref) in enumerate(metrics):
            plot_metric_vs_horizon(rows, m, subset=sub, ax=axes[i, j], ylabel=label, reference=ref)
            if m == "coverage":
                axes[i, j].axhspan(0.97, 1.0, color="g", alpha=0.1)
    return [_save(fig, folder / f"{prefix}_before_after.png")]
