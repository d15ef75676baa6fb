"""ETH/UCY benchmark of the IMM predictor on walk graphs learned from the test scene itself.

The benchmark files have no map, so each test file is split **in time**: the first
``map_fraction`` of its frame numbers (the *map span*) is used only to learn a walk graph
(:func:`~prediction.learned_map.learn_walk_graph`) and a map walking speed; the rest (the *test
span*, disjoint) gives the benchmark windows. Windows follow the constant-velocity paper's
loader (``eth_ucy_windows(protocol="schoeller")``): per pedestrian, its samples of the test span
in time order, a sliding window of ``obs_len + pred_len`` samples with step 1, windows shorter
than ``min_len = 10`` samples dropped, shorter futures masked with NaN. Every window therefore
starts at or after the split frame.

Each window is predicted by

* constant velocity, exactly as :func:`~prediction.evaluation.runner.constant_velocity_benchmark`
  (state ``[x, y, |d| / 0.4, atan2(d)]`` from the last observed displacement ``d``);
* :class:`~prediction.imm.IMMPredictor` on the file's learned graph, with the parameter set
  resampled to 0.4 s and ``map_speed`` set to the median speed of the map span's moving samples
  (>= 0.3 m/s), from the same state and the ``obs_len`` observed positions as history.

Scores (ADE/FDE [m], masked futures as in :func:`~prediction.evaluation.metrics.ade_fde`): CV,
the IMM's most likely branch, the IMM's best branch per window (minADE/minFDE, each minimised
separately over the branches), and the IMM mixture mean. The sample interval is the benchmark
convention, 0.4 s, for every file (biwi_eth's true interval is 2/3 s; see the data README).

Example::

    from prediction.evaluation.eth_ucy_protocol import imm_benchmark, format_markdown
    print(format_markdown(imm_benchmark(progress=True)))
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from prediction.errors import ParameterError
from prediction.evaluation.datasets import (
    ETH_UCY_BENCHMARK_DT,
    ETH_UCY_SCENES,
    Track,
    eth_ucy_path,
    read_eth_ucy_file,
    split_tracks,
)
from prediction.evaluation.metrics import ade_fde
from prediction.imm.params import IMMParams

MIN_WINDOW_LEN = 10
"""Shortest window [samples] kept (Schoeller et al.'s loader)."""
MOVING_SPEED = 0.3
"""Samples at least this fast [m/s] define the map span's walking speed."""
METRICS = ("cv", "imm_most_likely", "imm_min", "imm_mixture")
"""Keys of the (ADE, FDE) pairs of a scene's result."""


@dataclass(frozen=True)
class FileSpans:
    """One benchmark file split into a map span and a test span.

    Attributes
    ----------
    name : str
        File stem, e.g. ``"biwi_hotel"``.
    split_frame : float
        First frame number of the test span; map-span rows have smaller frame numbers.
    n_frames : int
        Distinct frame numbers of the whole file.
    map_tracks : list of Track
        Tracks of the map span at 0.4 s (positions [m], speed [m/s], heading [rad]).
    observed : ndarray (n, obs_len, 2)
        Observed positions [m] of the test-span windows.
    future : ndarray (n, pred_len, 2)
        Future positions [m]; NaN where a window ends early.
    first_frame : ndarray (n,)
        Frame number of each window's first sample.
    """

    name: str
    split_frame: float
    n_frames: int
    map_tracks: list[Track]
    observed: np.ndarray
    future: np.ndarray
    first_frame: np.ndarray


# ---------------------------------------------------------------------------- spans and windows
def split_frame(frames: np.ndarray, map_fraction: float) -> float:
    """Frame number where the test span starts.

    Parameters
    ----------
    frames : ndarray (m,)
        Frame numbers of a file's rows (any order, repeats allowed).
    map_fraction : float
        Share (0, 1) of the distinct frame numbers given to the map span.

    Returns
    -------
    float
        The ``floor(map_fraction * n)``-th smallest distinct frame (0-based, clipped so that
        both spans hold at least one frame): rows with ``frame < split`` form the map span, the
        others the test span.
    """
    if not 0.0 < float(map_fraction) < 1.0:
        raise ParameterError(f"map_fraction must lie in (0, 1), got {map_fraction!r}")
    uniq = np.unique(np.asarray(frames, float))
    if len(uniq) < 2:
        raise ParameterError(f"a file needs at least 2 distinct frames to split, got {len(uniq)}")
    k = min(max(math.floor(map_fraction * len(uniq)), 1), len(uniq) - 1)
    return float(uniq[k])


def schoeller_windows(
    rows: np.ndarray, *, obs_len: int = 8, pred_len: int = 12, min_len: int = MIN_WINDOW_LEN
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Schoeller-style windows of benchmark rows (the rules of ``eth_ucy_windows``).

    Parameters
    ----------
    rows : ndarray (m, 4)
        ``frame, pedestrian id, x [m], y [m]`` rows (e.g. one span of a file).
    obs_len, pred_len : int
        Observed and predicted samples per window.
    min_len : int
        Windows with fewer samples are dropped.

    Returns
    -------
    observed : ndarray (n, obs_len, 2)
        Positions [m].
    future : ndarray (n, pred_len, 2)
        Positions [m], NaN where the pedestrian's samples end before the window does.
    first_frame : ndarray (n,)
        Frame number of each window's first sample.
    """
    seq_len = obs_len + pred_len
    a = rows[np.lexsort((rows[:, 0], rows[:, 1]))]
    bounds = np.flatnonzero(a[1:, 1] != a[:-1, 1]) + 1
    wins, first = [], []
    for p in np.split(a, bounds):
        for s in range(max(0, len(p) - min_len + 1)):
            w = np.full((seq_len, 2), np.nan)
            chunk = p[s : s + seq_len, 2:4]
            w[: len(chunk)] = chunk
            wins.append(w)
            first.append(p[s, 0])
    arr = np.array(wins).reshape(-1, seq_len, 2)
    return arr[:, :obs_len], arr[:, obs_len:], np.array(first, float)


def file_spans(
    name: str,
    root: str | Path | None = None,
    *,
    map_fraction: float = 0.5,
    obs_len: int = 8,
    pred_len: int = 12,
) -> FileSpans:
    """Split one ``all_data`` benchmark file into map-span tracks and test-span windows.

    Tracks use the benchmark time base ``t = frame / 10 * 0.4`` s, a 0.4 s velocity window and
    split at gaps above 1.5 samples (as :func:`~prediction.evaluation.datasets.load_eth_ucy`).
    """
    a = read_eth_ucy_file(eth_ucy_path(name, root=root))
    split = split_frame(a[:, 0], map_fraction)
    in_map = a[:, 0] < split
    m = a[in_map]
    dt = ETH_UCY_BENCHMARK_DT
    tracks = split_tracks(
        m[:, 1],
        m[:, 0] / 10.0 * dt,
        m[:, 2:4],
        prefix=f"eth_ucy/{name}/map",
        ts=dt,
        velocity_window=dt,
        dataset="eth_ucy",
        clip=name,
        max_gap=1.5 * dt + 1e-6,
    )
    obs, fut, first = schoeller_windows(a[~in_map], obs_len=obs_len, pred_len=pred_len)
    return FileSpans(name, split, len(np.unique(a[:, 0])), tracks, obs, fut, first)


def map_speed(tracks: Sequence[Track], min_speed: float = MOVING_SPEED) -> float:
    """Median speed [m/s] of the samples at least ``min_speed`` [m/s] fast (NaN if none)."""
    v = np.concatenate([tr.speed for tr in tracks]) if tracks else np.zeros(0)
    v = v[v >= min_speed]
    return float(np.median(v)) if v.size else float("nan")


# ---------------------------------------------------------------------------- predictions
def cv_states(observed: np.ndarray, dt: float = ETH_UCY_BENCHMARK_DT) -> np.ndarray:
    """States ``[x, y, v, theta]`` (m, m, m/s, rad) from the last observed displacement,
    shape (n, 4) for ``observed (n, k, 2)`` (``dt`` [s] per sample)."""
    d = observed[:, -1] - observed[:, -2]
    return np.column_stack([observed[:, -1], np.hypot(d[:, 0], d[:, 1]) / dt, np.arctan2(d[:, 1], d[:, 0])])


def cv_positions(states: np.ndarray, pred_len: int) -> np.ndarray:
    """Constant-velocity positions [m] at steps 1..pred_len, shape (n, pred_len, 2), from
    :class:`~prediction.baselines.constant_velocity.ConstantVelocityPredictor` at 0.4 s (as
    ``constant_velocity_benchmark``)."""
    from prediction.baselines.constant_velocity import ConstantVelocityPredictor

    cv = ConstantVelocityPredictor(ETH_UCY_BENCHMARK_DT, 0.0)
    return np.array([cv.predict(s, horizon=pred_len).branches[0].means[1:, :2] for s in states]).reshape(
        -1, pred_len, 2
    )


def branch_errors(future: np.ndarray, means: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-branch ADE and FDE [m] of one window.

    Parameters
    ----------
    future : ndarray (H, 2)
        Measured positions [m] at steps 1..H, NaN rows masked (as in ``ade_fde``).
    means : ndarray (B, H, 2)
        Branch mean positions [m] at the same steps.

    Returns
    -------
    ade, fde : ndarray (B,)
    """
    valid = np.isfinite(future).all(axis=1)
    d = np.hypot(*(means[:, valid] - future[valid][None]).transpose(2, 0, 1))
    return d.mean(axis=1), d[:, -1]


def imm_scores(
    predictor: Any,
    states: np.ndarray,
    observed: np.ndarray,
    future: np.ndarray,
    *,
    chunk: int = 512,
    bar: Any = None,
) -> dict[str, np.ndarray]:
    """Batched IMM predictions of windows, reduced to what the scores need.

    Returns
    -------
    dict
        ``most_likely`` and ``mixture`` positions [m] (n, H, 2) at steps 1..H, and per-window
        ``min_ade``, ``min_fde`` [m] (n,) over the branches.
    """
    n, horizon = len(states), future.shape[1]
    out = {
        "most_likely": np.empty((n, horizon, 2)),
        "mixture": np.empty((n, horizon, 2)),
        "min_ade": np.empty(n),
        "min_fde": np.empty(n),
    }
    for i0 in range(0, n, chunk):
        sl = slice(i0, min(i0 + chunk, n))
        preds = predictor.predict_many(states[sl], horizon=horizon, histories=list(observed[sl]))
        for i, p in zip(range(sl.start, sl.stop), preds, strict=True):
            means = p.means[:, 1:, :2]
            w = p.weights / p.weights.sum()
            out["most_likely"][i] = means[int(np.argmax(p.weights))]
            out["mixture"][i] = np.einsum("b,bkj->kj", w, means)
            ade, fde = branch_errors(future[i], means)
            out["min_ade"][i], out["min_fde"][i] = ade.min(), fde.min()
        if bar is not None:
            bar.update(sl.stop - sl.start)
    return out


# ---------------------------------------------------------------------------- one scene
def resolve_imm_params(imm_set: str = "dut") -> tuple[IMMParams, str]:
    """The named IMM parameter set (at its identification sampling time) and the name used:
    ``"dut"`` falls back to ``"default"`` when it is not shipped; other names must exist."""
    from prediction.imm import imm_params

    try:
        return imm_params(imm_set), imm_set
    except ParameterError:
        if imm_set != "dut":
            raise
        return imm_params("default"), "default"


def _learn(spans: FileSpans) -> tuple[Any, str | None]:
    """The walk graph of a file's map span, or None and the error message.

    Any exception of the learner is caught and reported (the benchmark records the scene as
    failed instead of aborting the other scenes)."""
    from prediction.learned_map import learn_walk_graph

    try:
        return learn_walk_graph(spans.map_tracks, name=f"learned_{spans.name}"), None
    except Exception as exc:  # noqa: BLE001 - reported per scene, see docstring
        return None, f"{spans.name}: learn_walk_graph raised {type(exc).__name__}: {exc}"


def _file_info(spans: FileSpans, graph: Any, speed: float) -> dict[str, Any]:
    """Bookkeeping of one file (frames, span sizes, graph size, map speed)."""
    return {
        "split_frame": spans.split_frame,
        "n_frames": spans.n_frames,
        "map_tracks": len(spans.map_tracks),
        "map_samples": int(sum(len(t) for t in spans.map_tracks)),
        "windows": len(spans.observed),
        "first_window_frame": float(spans.first_frame.min()) if len(spans.first_frame) else math.nan,
        "edges": len(graph.edges) if graph is not None else 0,
        "map_speed": speed,
    }


def _scene(spans_list: list[FileSpans], params: IMMParams, *, chunk: int, bar: Any) -> dict[str, Any]:
    """Scores of one scene (its files' windows pooled; one graph per file)."""
    from prediction.imm import IMMPredictor

    files, failed = {}, []
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("fut", "cv", "ml", "mix", "min_ade", "min_fde")}
    for sp in spans_list:
        graph, err = _learn(sp)
        speed = map_speed(sp.map_tracks)
        files[sp.name] = _file_info(sp, graph, speed)
        if err is not None:
            failed.append(err)
            continue
        states = cv_states(sp.observed)
        pred = IMMPredictor(graph, params.with_(map_speed=speed))
        imm = imm_scores(pred, states, sp.observed, sp.future, chunk=chunk, bar=bar)
        for key, val in (
            ("fut", sp.future),
            ("cv", cv_positions(states, sp.future.shape[1])),
            ("ml", imm["most_likely"]),
            ("mix", imm["mixture"]),
            ("min_ade", imm["min_ade"]),
            ("min_fde", imm["min_fde"]),
        ):
            parts[key].append(val)
    out: dict[str, Any] = {
        "files": files,
        "windows": sum(f["windows"] for f in files.values()),
        "edges": sum(f["edges"] for f in files.values()),
        "failed": "; ".join(failed) or None,
    }
    if failed:
        return out
    fut = np.concatenate(parts["fut"])
    out["cv"] = ade_fde(fut, np.concatenate(parts["cv"]))
    out["imm_most_likely"] = ade_fde(fut, np.concatenate(parts["ml"]))
    out["imm_mixture"] = ade_fde(fut, np.concatenate(parts["mix"]))
    out["imm_min"] = (
        float(np.concatenate(parts["min_ade"]).mean()),
        float(np.concatenate(parts["min_fde"]).mean()),
    )
    return out


# ---------------------------------------------------------------------------- the benchmark
def imm_benchmark(
    root: str | Path | None = None,
    *,
    imm_set: str = "dut",
    map_fraction: float = 0.5,
    obs_len: int = 8,
    pred_len: int = 12,
    progress: bool = False,
    scenes: Iterable[str] | None = None,
    chunk: int = 512,
) -> dict[str, Any]:
    """CV and IMM ADE/FDE [m] on the test spans of the ETH/UCY test scenes (module docstring).

    Parameters
    ----------
    root : path, optional
        Folder holding ``eth_ucy/`` (default :func:`~prediction.evaluation.datasets.data_root`).
    imm_set : str
        IMM parameter set (:func:`resolve_imm_params`; ``"dut"`` falls back to ``"default"``).
    map_fraction : float
        Share (0, 1) of each file's distinct frames used to learn its walk graph.
    obs_len, pred_len : int
        Observed and predicted samples (0.4 s each) per window.
    progress : bool
        Show a tqdm bar over the IMM-predicted windows.
    scenes : iterable of str, optional
        Subset of :data:`ETH_UCY_SCENES` (default all five).
    chunk : int
        Windows per ``predict_many`` call.

    Returns
    -------
    dict
        ``"scenes"``: per scene ``windows``, ``edges`` (summed over its files), ``files`` (per
        file: ``split_frame``, ``first_window_frame``, ``edges``, ``map_speed`` [m/s], ...),
        ``failed`` (None or the message) and, unless failed, the (ADE, FDE) pairs of
        :data:`METRICS`. ``"mean"``: the same pairs averaged over the scenes that did not fail
        (``n_scenes`` of them). ``"cv_full_file"``: ``constant_velocity_benchmark(root)``
        (whole files, all five scenes). ``"settings"`` and ``"wall_time_s"`` [s].
    """
    from tqdm.auto import tqdm

    from prediction.evaluation.runner import constant_velocity_benchmark

    t0 = time.perf_counter()
    names = list(ETH_UCY_SCENES) if scenes is None else list(scenes)
    unknown = sorted(set(names) - set(ETH_UCY_SCENES))
    if unknown:
        raise ParameterError(f"unknown ETH/UCY scenes {unknown}; expected some of {list(ETH_UCY_SCENES)}")
    base, used = resolve_imm_params(imm_set)
    params = base.resampled(ETH_UCY_BENCHMARK_DT)
    spans = {
        s: [
            file_spans(f, root, map_fraction=map_fraction, obs_len=obs_len, pred_len=pred_len)
            for f in ETH_UCY_SCENES[s]
        ]
        for s in names
    }
    total = sum(len(sp.observed) for lst in spans.values() for sp in lst)
    with tqdm(total=total, desc="imm eth/ucy", unit="win", disable=not progress) as bar:
        res = {s: _scene(spans[s], params, chunk=chunk, bar=bar) for s in names}
    full = constant_velocity_benchmark(root)
    for s in names:
        res[s]["cv_full_file"] = full[s]
    return {
        "scenes": res,
        "mean": _mean(res),
        "cv_full_file": full,
        "settings": {
            "imm_set": imm_set,
            "imm_set_used": used,
            "map_fraction": map_fraction,
            "obs_len": obs_len,
            "pred_len": pred_len,
            "dt": ETH_UCY_BENCHMARK_DT,
        },
        "wall_time_s": time.perf_counter() - t0,
    }


def _mean(scenes: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Mean (ADE, FDE) of every metric over the scenes that did not fail."""
    ok = [r for r in scenes.values() if r["failed"] is None]
    out: dict[str, Any] = {
        "n_scenes": len(ok),
        "windows": sum(r["windows"] for r in ok),
        "edges": sum(r["edges"] for r in ok),
    }
    for key in (*METRICS, "cv_full_file"):
        out[key] = tuple(np.mean([r[key] for r in ok], axis=0).tolist()) if ok else (math.nan, math.nan)
    return out


def format_markdown(result: dict[str, Any]) -> str:
    """A markdown table of :func:`imm_benchmark`'s result (ADE/FDE in metres)."""
    head = (
        "| scene | windows | edges | CV ADE/FDE | IMM most-likely ADE/FDE | IMM minADE/minFDE "
        "| IMM mixture ADE/FDE |"
    )
    lines = [head, "|" + " --- |" * 7]

    def pair(v: tuple[float, float]) -> str:
        return f"{v[0]:.3f} / {v[1]:.3f}"

    rows = [*result["scenes"].items(), (f"mean ({result['mean']['n_scenes']} scenes)", result["mean"])]
    for name, r in rows:
        if r.get("failed"):
            lines.append(f"| {name} | {r['windows']} | {r['edges']} | failed: {r['failed']} | | | |")
            continue
        cells = " | ".join(pair(r[k]) for k in METRICS)
        lines.append(f"| {name} | {r['windows']} | {r['edges']} | {cells} |")
    full = result["cv_full_file"]["mean"]
    s = result["settings"]
    lines.append("")
    lines.append(
        f"CV on the full files (published protocol): {pair(full)} m mean. IMM set "
        f"{s['imm_set_used']!r}, map span = first {s['map_fraction']:.0%} of each file's "
        f"frames; {s['obs_len']} observed, {s['pred_len']} predicted samples of {s['dt']} s."
    )
    return "\n".join(lines)
