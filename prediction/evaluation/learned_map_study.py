"""Walk graphs learned from tracks, scored on tracks they were not learned from.

A map is prior knowledge of a place, so a learned map is always scored on a part of the
recording disjoint from the part it was learned from:

* **DUT**: clip-wise folds (:func:`~prediction.evaluation.identification.clip_folds`, 4 folds
  by default): learned from the other folds' clips, scored on the held-out clips. The hand-made
  map ``dut_intersection`` is scored on the same held-out clips, and the paper's LQR predictor
  (default parameters) runs on both maps over the held-out start points: mean Euclidean error
  [m] and 99 % coverage of the pruned mixture at 1-5 s, pooled over the folds (weighted by the
  number of start points).
* **VRU**: the files are named ``<a>_<b>.csv`` with ``a`` the recording's sequence number;
  the map is learned from the recordings with ``a`` below the median (the earlier half) and
  scored on the rest (each file starts at t = 0, so there is no common clock).
* **ETH/UCY**: one scene per file, split in time at the median frame number (as
  :mod:`~prediction.evaluation.eth_ucy_protocol`): learned from the first half, scored on the
  second.

The score of a map on tracks is :func:`~prediction.map_check.map_check`'s share of moving
samples on a strip with heading agreement. :func:`ship_learned_maps` writes the VRU and ETH/UCY
maps (learned from their map spans) as ``pedmpc-map/1`` files with overlay figures.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from prediction.evaluation.datasets import (
    ETH_UCY_BENCHMARK_DT,
    ETH_UCY_FILES,
    Track,
    eth_ucy_path,
    load_dut,
    load_vru,
    read_eth_ucy_file,
    split_tracks,
)
from prediction.graph import WalkGraph
from prediction.learned_map import learn_walk_graph
from prediction.map_check import map_check

LQR_HORIZONS_S = (1.0, 2.0, 3.0, 4.0, 5.0)


@dataclass(frozen=True)
class Split:
    """Tracks of one place split into a part to learn from and a disjoint part to test on."""

    scene: str
    learn: list[Track]
    test: list[Track]
    how: str


def vru_split(tracks: Sequence[Track] | None = None) -> Split:
    """VRU split by recording sequence number (the ``a`` of ``<a>_<b>.csv``) at its median."""
    tracks = list(tracks if tracks is not None else load_vru())
    seq = np.array([int(t.clip.split("/")[-1].split("_")[0]) for t in tracks])
    cut = float(np.median(seq))
    return Split(
        "vru",
        [t for t, s in zip(tracks, seq, strict=True) if s < cut],
        [t for t, s in zip(tracks, seq, strict=True) if s >= cut],
        f"recordings numbered < {cut:g} learn, the rest test",
    )


def eth_ucy_split(name: str, root: str | Path | None = None) -> Split:
    """One ETH/UCY file split in time at its median frame (benchmark time base, 0.4 s)."""
    from prediction.evaluation.eth_ucy_protocol import split_frame

    a = read_eth_ucy_file(eth_ucy_path(name, root=root))
    cut = split_frame(a[:, 0], 0.5)
    dt = ETH_UCY_BENCHMARK_DT

    def tracks(rows: np.ndarray, tag: str) -> list[Track]:
        return split_tracks(
            rows[:, 1],
            rows[:, 0] / 10.0 * dt,
            rows[:, 2:4],
            prefix=f"eth_ucy/{name}/{tag}",
            ts=dt,
            velocity_window=dt,
            dataset="eth_ucy",
            clip=name,
            max_gap=1.5 * dt + 1e-6,
        )

    return Split(
        name,
        tracks(a[a[:, 0] < cut], "learn"),
        tracks(a[a[:, 0] >= cut], "test"),
        f"frames < {cut:g} learn, the rest test",
    )


def dut_splits(tracks: Sequence[Track] | None = None, n_folds: int = 4) -> list[Split]:
    """DUT clip-wise folds: each fold's clips test, the other clips learn."""
    from prediction.evaluation.identification import clip_folds

    tracks = list(tracks if tracks is not None else load_dut())
    out = []
    for k, test in enumerate(clip_folds(tracks, n_folds)):
        held = set(test)
        out.append(
            Split(
                f"dut_fold{k}",
                [t for t in tracks if t.clip not in held],
                [t for t in tracks if t.clip in held],
                f"clips {', '.join(test)} test",
            )
        )
    return out


def held_out_fit(split: Split, **learn_options: Any) -> tuple[WalkGraph, dict[str, Any]]:
    """Learn from ``split.learn``, score on ``split.test``; the graph and a result row."""
    t0 = time.perf_counter()
    graph = learn_walk_graph(split.learn, name=f"learned_{split.scene}", **learn_options)
    learn_s = time.perf_counter() - t0
    test = map_check(graph, split.test)
    own = map_check(graph, split.learn)
    return graph, {
        "scene": split.scene,
        "split": split.how,
        "n_learn_tracks": len(split.learn),
        "n_test_tracks": len(split.test),
        "n_nodes": len(graph.nodes),
        "n_edges": len(graph.edges),
        "learn_s": learn_s,
        "on_map_share_learn": own.on_map_share,
        "on_map_share_test": test.on_map_share,
        "n_test_moving": test.n_moving,
        "off_p90_test": test.off_distance_m["p90"],
    }


def _lqr_rows(tracks: Sequence[Track], graph: WalkGraph) -> list[dict[str, Any]]:
    from prediction.evaluation.runner import EvaluationConfig, build_predictors, evaluate

    config = EvaluationConfig(horizons_s=LQR_HORIZONS_S)
    result = evaluate(tracks, build_predictors(["lqr"], graph), graph=graph, config=config, progress=False)
    return result.select(mode="pruned")


def _pool(rows_per_fold: list[list[dict[str, Any]]]) -> list[dict[str, float]]:
    """Start-point-weighted means of error and coverage per horizon over folds."""
    out = []
    for h in LQR_HORIZONS_S:
        at = [r for rows in rows_per_fold for r in rows if abs(r["horizon_s"] - h) < 1e-9]
        n = np.array([r["n"] for r in at], float)
        out.append(
            {
                "horizon_s": h,
                "n": int(n.sum()),
                "mean_euclidean": float(np.average([r["mean_euclidean"] for r in at], weights=n)),
                "coverage": float(np.average([r["coverage"] for r in at], weights=n)),
            }
        )
    return out


def dut_study(
    tracks: Sequence[Track] | None = None, *, n_folds: int = 4, **learn_options: Any
) -> dict[str, Any]:
    """Learned vs hand-made DUT map on held-out clips: map fit and LQR error/coverage.

    Returns
    -------
    dict
        ``folds`` (per fold: the learned map's fit row plus the hand map's held-out share),
        ``on_map_share_test`` for both maps pooled over all held-out moving samples, and
        ``lqr`` (per map: pooled rows ``horizon_s, n, mean_euclidean [m], coverage``).
    """
    from prediction.maps import get_map

    hand = get_map("dut_intersection")
    folds = []
    lqr: dict[str, list[list[dict[str, Any]]]] = {"hand": [], "learned": []}
    shares: dict[str, list[tuple[float, int]]] = {"hand": [], "learned": []}
    for split in dut_splits(tracks, n_folds):
        graph, row = held_out_fit(split, **learn_options)
        hand_check = map_check(hand, split.test)
        row["hand_on_map_share_test"] = hand_check.on_map_share
        folds.append(row)
        shares["learned"].append((row["on_map_share_test"], row["n_test_moving"]))
        shares["hand"].append((hand_check.on_map_share, hand_check.n_moving))
        lqr["hand"].append(_lqr_rows(split.test, hand))
        lqr["learned"].append(_lqr_rows(split.test, graph))
    pooled = {k: float(np.average([s for s, _ in v], weights=[n for _, n in v])) for k, v in shares.items()}
    return {"folds": folds, "on_map_share_test": pooled, "lqr": {k: _pool(v) for k, v in lqr.items()}}


def ship_learned_maps(
    map_dir: str | Path,
    figure_dir: str | Path | None = None,
    *,
    root: str | Path | None = None,
    **learn_options: Any,
) -> list[dict[str, Any]]:
    """Learn the VRU and each ETH/UCY scene's map from its learn span, write map files
    ``<map_dir>/learned_<scene>.json`` and (optionally) overlay figures over the test span;
    returns the fit rows."""
    import json

    from prediction.maps import map_to_dict

    map_dir = Path(map_dir)
    rows = []
    for split in [vru_split(load_vru(root))] + [eth_ucy_split(n, root) for n in ETH_UCY_FILES]:
        graph, row = held_out_fit(split, **learn_options)
        data = map_to_dict(graph)
        data["description"] = _provenance(split, row, learn_options)
        (map_dir / f"{graph.name}.json").write_text(json.dumps(data, indent=1) + "\n")
        if figure_dir is not None:
            overlay_figure(graph, split, row, Path(figure_dir) / f"{graph.name}.png")
        rows.append(row)
    return rows


def _provenance(split: Split, row: dict[str, Any], learn_options: dict[str, Any]) -> str:
    frame = (
        "the VRU dataset's metric frame"
        if split.scene == "vru"
        else f"the ETH/UCY file {split.scene}'s world frame [m]"
    )
    options = ", ".join(f"{k}={v!r}" for k, v in sorted(learn_options.items())) or "defaults"
    return (
        f"Learned from tracks alone by prediction.learned_map.learn_walk_graph ({options}) "
        f"on the learn span of {split.scene} ({split.how}; {row['n_learn_tracks']} tracks), "
        f"in {frame}. On the disjoint test span ({row['n_test_tracks']} tracks) "
        f"{row['on_map_share_test']:.1%} of the moving samples lie on a strip with heading "
        "agreement. Every strip has kind 'sidewalk': tracks cannot tell a crossing. "
        "Regenerate with: pedmpc map study."
    )


def overlay_figure(graph: WalkGraph, split: Split, row: dict[str, Any], path: Path) -> Path:
    """The learned map over the learn-span tracks (grey) and the test-span tracks (blue)."""
    import matplotlib.pyplot as plt

    from prediction.plotting import plot_map, plot_tracks

    fig, ax = plt.subplots(figsize=(7, 7))
    plot_tracks(split.learn, ax, color="#999999", lw=0.3, alpha=0.35, max_tracks=800)
    plot_tracks(split.test, ax, color="#1f77b4", lw=0.3, alpha=0.45, max_tracks=800)
    plot_map(graph, ax)
    for patch in ax.patches:
        patch.set_alpha(0.55)
    ax.set_title(
        f"{graph.name}: {row['n_edges']} edges; test span {row['on_map_share_test']:.1%} "
        f"on a strip\n({split.how}; grey: learn span, blue: test span)",
        fontsize=9,
    )
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def format_study(result: dict[str, Any]) -> str:
    """Markdown tables of :func:`ship_learned_maps` rows (``result["scenes"]``) and
    :func:`dut_study` (``result["dut"]``)."""
    lines = [
        "| scene | split | learn / test tracks | edges | on a strip, learn span | "
        "on a strip, test span | learn time [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['scene']} | {r['split']} | {r['n_learn_tracks']} / {r['n_test_tracks']} | "
        f"{r['n_edges']} | {r['on_map_share_learn']:.1%} | {r['on_map_share_test']:.1%} | "
        f"{r['learn_s']:.2f} |"
        for r in result["scenes"]
    ]
    dut = result["dut"]
    lines += [
        "",
        "DUT, held-out clips (4 folds): on a strip with heading agreement: learned "
        f"{dut['on_map_share_test']['learned']:.1%}, hand-made "
        f"{dut['on_map_share_test']['hand']:.1%}",
        "",
        "| horizon [s] | n | LQR error hand [m] | LQR error learned [m] | ratio | "
        "coverage hand | coverage learned |",
        "|---|---|---|---|---|---|---|",
    ]
    for h, l in zip(dut["lqr"]["hand"], dut["lqr"]["learned"], strict=True):
        lines.append(
            f"| {h['horizon_s']:g} | {h['n']} | {h['mean_euclidean']:.3f} | "
            f"{l['mean_euclidean']:.3f} | {l['mean_euclidean'] / h['mean_euclidean']:.3f} | "
            f"{h['coverage']:.3f} | {l['coverage']:.3f} |"
        )
    return "\n".join(lines)
