"""Figures of the IMM predictor's evaluation: error, NLL and coverage against the horizon per
subset, and a waiting pedestrian's prediction before it starts."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from prediction.contract import Prediction
from prediction.evaluation.datasets import Track
from prediction.graph import WalkGraph

MODE_COLOURS = {"graph": "tab:blue", "free": "tab:green", "stand": "tab:purple", "start": "tab:orange"}


def plot_horizon_curves(
    rows: Sequence[dict],
    path: str | Path,
    *,
    subsets: Sequence[str],
    predictors: Sequence[str],
    mode: str = "mixture",
    title: str = "",
) -> Path:
    """Mean Euclidean error, NLL and 99 % coverage against the horizon, one column per subset,
    one line per predictor (``rows`` as the evaluation writes them). The coverage panel shades
    the target band [0.97, 1.00]."""
    import matplotlib.pyplot as plt

    metrics = (
        ("mean_euclidean", "mean Euclidean error [m]"),
        ("nll", "NLL [nats]"),
        ("coverage", "99 % coverage"),
    )
    fig, axes = plt.subplots(
        len(metrics), len(subsets), figsize=(3.2 * len(subsets), 7.5), squeeze=False, sharex=True
    )
    for j, sub in enumerate(subsets):
        for name in predictors:
            sel = sorted(
                (r for r in rows if r["mode"] == mode and r["subset"] == sub and r["predictor"] == name),
                key=lambda r: r["horizon_s"],
            )
            if not sel:
                continue
            h = [r["horizon_s"] for r in sel]
            for i, (key, _) in enumerate(metrics):
                axes[i, j].plot(h, [r[key] for r in sel], marker="o", ms=3, label=name)
        n = next((r["n"] for r in rows if r["subset"] == sub and r["mode"] == mode), 0)
        axes[0, j].set_title(f"{sub} (n = {n} at the first horizon)", fontsize=9)
        axes[2, j].axhspan(0.97, 1.0, color="tab:green", alpha=0.12, lw=0)
        axes[2, j].set_ylim(0.9, 1.005)
        axes[-1, j].set_xlabel("horizon [s]")
    for i, (_, label) in enumerate(metrics):
        axes[i, 0].set_ylabel(label)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title or f"{mode} mode", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_modes(
    pred: Prediction,
    graph: WalkGraph,
    path: str | Path,
    *,
    track: Track | None = None,
    step: int | None = None,
    title: str = "",
    every: int = 10,
    confidence: float = 0.99,
) -> Path:
    """Every branch of one prediction coloured by its mode, line width by weight, with its
    ``confidence`` ellipses every ``every`` steps; optionally the measured track (past grey,
    future black) around sample ``step``."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    from prediction.plotting import plot_map

    fig, ax = plt.subplots(figsize=(7, 7))
    plot_map(graph, ax, show_nodes=False)
    ell = pred.ellipses(confidence)
    for i, b in enumerate(pred.branches):
        col = MODE_COLOURS.get(b.mode, "tab:red")
        ax.plot(b.means[:, 0], b.means[:, 1], color=col, lw=0.6 + 6 * b.weight, zorder=4)
        for k in range(every, pred.horizon + 1, every):
            ax.add_patch(
                Ellipse(
                    ell.centers[i, k],
                    2 * ell.semi_axes[i, k, 0],
                    2 * ell.semi_axes[i, k, 1],
                    angle=float(np.degrees(ell.angles[i, k])),
                    fill=False,
                    ec=col,
                    lw=0.4,
                    alpha=0.35 + 0.65 * min(1.0, 4 * b.weight),
                )
            )
    if track is not None and step is not None:
        ax.plot(*track.xy[: step + 1].T, color="0.5", lw=1.5, label="observed")
        ax.plot(*track.xy[step : step + pred.horizon + 1].T, "k--", lw=1.5, label="measured future")
    for mode, col in MODE_COLOURS.items():
        w = sum(b.weight for b in pred.branches if b.mode == mode)
        ax.plot([], [], color=col, lw=3, label=f"{mode}: {w:.2f}")
    x0 = pred.branches[0].means[0]
    ax.plot(x0[0], x0[1], "g*", ms=12, zorder=6)
    pad = 6.0
    ax.set_xlim(x0[0] - pad * 1.5, x0[0] + pad * 1.5)
    ax.set_ylim(x0[1] - pad * 1.5, x0[1] + pad * 1.5)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def waiting_example(
    tracks: Sequence[Track], *, before_start_s: float = 1.5, min_wait_s: float = 2.0
) -> tuple[Track, int] | None:
    """The first track that stands at least ``min_wait_s`` and then walks away, and the sample
    ``before_start_s`` before it starts (None if there is none)."""
    for t in tracks:
        slow = t.speed < 0.3
        n_wait = round(min_wait_s / t.ts)
        for k in range(n_wait, len(t) - 40):
            if slow[k - n_wait : k].all() and not slow[k : k + 20].any():
                j = k - round(before_start_s / t.ts)
                return t, j
    return None


def draw_imm_figures(
    rows: Sequence[dict],
    out: str | Path,
    *,
    prefix: str,
    subsets: Sequence[str],
    predictors: Sequence[str] = ("imm", "cv"),
    example: tuple[Any, Track, int, WalkGraph] | None = None,
) -> list[Path]:
    """The horizon curves (mixture and pruned modes) and, given ``(predictor, track, step,
    graph)``, the waiting pedestrian's prediction."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        plot_horizon_curves(
            rows,
            out / f"{prefix}_curves_{m}.png",
            subsets=subsets,
            predictors=predictors,
            mode=m,
            title=f"{prefix}: {m} mode",
        )
        for m in ("mixture", "pruned")
    ]
    if example is not None:
        pred_, tr, k, graph = example
        h = max(1, round(pred_.history_s / tr.ts))
        pred = pred_.predict(tr.states[k], horizon=60, history=tr.xy[max(0, k - h) : k + 1])
        paths.append(
            plot_modes(
                pred,
                graph,
                out / f"{prefix}_waiting_pedestrian.png",
                track=tr,
                step=k,
                title=f"{tr.id}: standing, {k * tr.ts:.1f} s into the track; "
                "6 s prediction (line width = weight)",
            )
        )
    return paths
