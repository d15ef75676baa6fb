"""Experiment runner: predictions from many start points of real tracks, scored per horizon.

A *start point* is a sample ``k`` of a track (every ``stride_s`` seconds, after
``min_history_s`` so that the speed/heading estimate is causal); the predictor gets the track's
estimated state ``[x, y, v, theta]`` at ``k`` and predicts ``max(horizons)`` ahead; each horizon
``tau`` is scored on the start points whose track still has a sample at ``t + tau`` (the
paper's sums over ``t = 1..T - tau``). Off-map start points (on no strip of the map, or on strips
whose heading disagrees by more than 90 deg) are counted; they are either predicted from the
nearest strip (``off_map="nearest"``, the default; :func:`build_predictors` builds the LQR
predictors with the registry option ``off_map=``:data:`PROTOCOL_OFF_MAP` for this) or dropped
for every predictor (``off_map="skip"``). Start points farther than ``max_off_map_m`` (default
:data:`DEFAULT_MAX_OFF_MAP_M`, 10 m) from every strip are never scored: such positions are in
another frame than the map (or not in metres), and snapping them onto a strip would score the
map, not the predictor; they are counted in :class:`StartPointReport`. An evaluation with no
start point left to score raises :class:`~prediction.errors.DataError`.

Example::

    from prediction.evaluation import EvaluationConfig, evaluate, build_predictors, load_dut
    from prediction.maps import get_map
    graph = get_map("dut_intersection")
    result = evaluate(load_dut(), build_predictors(["lqr", "cv"], graph), graph=graph)
    print(result.to_markdown())
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from prediction.contract import Prediction, Predictor, as_batch_predictor
from prediction.errors import DataError, ParameterError
from prediction.evaluation.datasets import MAX_LISTED, Track
from prediction.evaluation.metrics import MODES, prune_to_track, score_horizon
from prediction.fallback import accepts_keyword
from prediction.graph import WalkGraph
from prediction.parallel import SerialExecutor, TaskExecutor
from prediction.registry import OffMapPolicy, PredictorOptions, make_predictor
from prediction.validation import check_positive, check_probability

DEFAULT_MAX_OFF_MAP_M = 10.0
"""Default :attr:`EvaluationConfig.max_off_map_m` [m]. Measured on DUT (2026-12-17): the
farthest start point (stride 0.5 s) lies 6.36 m from the nearest strip of
``dut_intersection`` (diagonal jaywalkers mid-road; 99th percentile 2.9 m), so 10 m keeps every
real start point with a margin of 1.6x; 5 m would drop 21 of 9958 and change the published
numbers. Wrong frames or units put tracks hundreds of metres away or more."""


@dataclass(frozen=True)
class EvaluationConfig:
    """Options of :func:`evaluate`.

    Attributes
    ----------
    horizons_s : tuple of float
        Horizons ``tau`` [s] to score (multiples of ``ts``).
    ts : float
        Sampling time of tracks and predictors [s].
    stride_s : float
        Spacing of start points along a track [s].
    min_history_s : float
        First start point after the track's start [s] (>= the velocity window).
    confidence : float
        Probability of the coverage ellipses.
    off_map : {"nearest", "skip"}
        What to do with start points off the map (see module docstring).
    modes : tuple of str
        Scoring modes (:data:`~prediction.evaluation.metrics.MODES`).
    max_branches : int
        Branches kept per prediction when scoring (the most likely ones).
    chunk : int
        Start points per ``predict_many`` call.
    history_s : float
        Observed past [s] passed as ``history`` to predictors that take one (RL goal filter),
        unless the predictor says how much it uses (attribute ``history_s``, e.g. the IMM
        predictor's 2 s).
    max_start_points : dict
        Optional per-predictor cap (name -> n): a deterministic, evenly spaced subset of the
        start points is used for slow predictors (e.g. ``lqr-relinearised``).
    start_subsets : bool
        Also score the subsets of :func:`start_subsets` (standing, fast, off-map starts).
    max_off_map_m : float or None
        Start points farther than this [m] from every strip of the map are excluded (never
        scored) and counted in :class:`StartPointReport`; None: no limit (every start point
        is scored, snapped to the nearest strip with ``off_map="nearest"``). Without a map
        there is no limit.

    Raises
    ------
    ParameterError
        A value out of range, naming the attribute: ``ts``, ``stride_s`` (at least ``ts``),
        ``history_s``, ``max_off_map_m`` not finite and positive; a horizon not a finite
        positive multiple of ``ts``; ``min_history_s`` negative; ``confidence`` outside
        (0, 1); ``max_branches``, ``chunk`` or a ``max_start_points`` cap not an integer >= 1;
        unknown ``off_map`` or ``modes``.
    """

    horizons_s: tuple[float, ...] = tuple(float(h) for h in range(1, 11))
    ts: float = 0.1
    stride_s: float = 0.5
    min_history_s: float = 0.4
    confidence: float = 0.99
    off_map: str = "nearest"
    modes: tuple[str, ...] = MODES
    max_branches: int = 16
    chunk: int = 512
    history_s: float = 1.0
    max_start_points: dict = field(default_factory=dict)
    start_subsets: bool = True
    max_off_map_m: float | None = DEFAULT_MAX_OFF_MAP_M

    def __post_init__(self) -> None:
        ts = check_positive("ts", self.ts)
        if not self.horizons_s:
            raise ParameterError("horizons_s must list at least one horizon [s], got none")
        for h in self.horizons_s:
            k = check_positive("horizons_s", h) / ts
            if abs(k - round(k)) > 1e-6:
                raise ParameterError(f"horizon {h} s must be a positive multiple of ts = {self.ts} s")
        if check_positive("stride_s", self.stride_s) < ts - 1e-9:
            raise ParameterError(
                f"stride_s must be at least ts = {ts:g} s (start points are samples), got {self.stride_s!r}"
            )
        check_positive("min_history_s", self.min_history_s, allow_zero=True)
        check_positive("history_s", self.history_s)
        check_probability("confidence", self.confidence)
        _check_count("max_branches", self.max_branches)
        _check_count("chunk", self.chunk)
        for name, cap in self.max_start_points.items():
            _check_count(f"max_start_points[{name!r}]", cap)
        if self.max_off_map_m is not None:
            check_positive("max_off_map_m", self.max_off_map_m)
        if self.off_map not in ("nearest", "skip"):
            raise ParameterError(f"off_map must be 'nearest' or 'skip', got {self.off_map!r}")
        bad = set(self.modes) - set(MODES)
        if bad:
            raise ParameterError(f"unknown scoring modes {sorted(bad)}; expected {MODES}")

    @property
    def horizon_steps(self) -> np.ndarray:
        """Horizons in steps, shape (n_h,)."""
        return np.array([round(h / self.ts) for h in self.horizons_s])


def _check_count(name: str, value: object) -> int:
    """An integer option >= 1 (``bool`` is not a count)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ParameterError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class StartPoints:
    """Start points of an evaluation.

    Attributes
    ----------
    track : ndarray (m,) int
        Index of the track.
    step : ndarray (m,) int
        Sample index in the track.
    states : ndarray (m, 4)
        ``[x, y, v, theta]`` at the start.
    future_steps : ndarray (m,) int
        Samples left after the start.
    off_map : ndarray (m,) bool
        True when the state is on no strip of the map with an agreeing heading.
    """

    track: np.ndarray
    step: np.ndarray
    states: np.ndarray
    future_steps: np.ndarray
    off_map: np.ndarray

    def __len__(self) -> int:
        return len(self.track)

    def subset(self, mask: np.ndarray | slice) -> StartPoints:
        """The start points where ``mask`` is True (or those of a slice)."""
        return StartPoints(
            self.track[mask], self.step[mask], self.states[mask], self.future_steps[mask], self.off_map[mask]
        )


def off_map_mask(graph: WalkGraph, states: np.ndarray) -> np.ndarray:
    """True for states on no strip whose heading agrees within 90 deg, shape (m,)."""
    arr = graph.arrays()
    d = states[:, None, :2] - arr["p0"][None]
    along = np.einsum("nej,ej->ne", d, arr["direction"])
    lateral = arr["direction"][:, 0] * d[..., 1] - arr["direction"][:, 1] * d[..., 0]
    hw, L = arr["half_width"], arr["length"]
    on = (np.abs(lateral) <= hw + 1e-9) & (along >= -hw - 1e-9) & (along <= L + hw + 1e-9)
    ok = np.cos(states[:, 3:4] - arr["heading"][None]) >= -1e-9
    return ~(on & ok).any(axis=1)


def map_distance(graph: WalkGraph, points: np.ndarray, *, chunk: int = 4096) -> np.ndarray:
    """Distance [m] of points ``(m, 2)`` to the nearest strip of the map (0 inside one, the
    strips extended by half a width at both ends as in :func:`off_map_mask`), shape (m,)."""
    arr = graph.arrays()
    hw, L = arr["half_width"], arr["length"]
    pts = np.asarray(points, float).reshape(-1, 2)
    out = np.empty(len(pts))
    for c0 in range(0, len(pts), chunk):
        d = pts[c0 : c0 + chunk, None, :] - arr["p0"][None]
        along = np.einsum("nej,ej->ne", d, arr["direction"])
        lateral = arr["direction"][:, 0] * d[..., 1] - arr["direction"][:, 1] * d[..., 0]
        da = np.maximum(0.0, np.maximum(-hw - along, along - L - hw))
        dl = np.maximum(0.0, np.abs(lateral) - hw)
        out[c0 : c0 + chunk] = np.hypot(da, dl).min(axis=1)
    return out


def start_points(
    tracks: Sequence[Track], config: EvaluationConfig, graph: WalkGraph | None = None
) -> StartPoints:
    """All start points of ``tracks`` with at least ``min(horizons)`` of future."""
    stride = max(1, round(config.stride_s / config.ts))
    first = round(config.min_history_s / config.ts)
    min_future = int(config.horizon_steps.min())
    ti, st = [], []
    for i, tr in enumerate(tracks):
        ks = np.arange(first, len(tr) - min_future, stride)
        ti.append(np.full(len(ks), i))
        st.append(ks)
    track = np.concatenate(ti).astype(int) if ti else np.zeros(0, int)
    step = np.concatenate(st).astype(int) if st else np.zeros(0, int)
    states = np.array([tracks[i].states[k] for i, k in zip(track, step, strict=True)]).reshape(-1, 4)
    future = np.array([len(tracks[i]) - 1 - k for i, k in zip(track, step, strict=True)], dtype=int)
    off = off_map_mask(graph, states) if graph is not None and len(states) else np.zeros(len(states), bool)
    return StartPoints(track, step, states, future, off)


def predict_batch(
    predictor: Predictor, states: np.ndarray, horizon: int, histories: Sequence[np.ndarray] | None = None
) -> list[Prediction]:
    """``predict_many`` of ``predictor`` as a batch predictor (:func:`as_batch_predictor`: its
    own, or a loop over ``predict``), passing each start point's observed past positions
    (``histories`` to ``predict_many``, ``history`` to ``predict``) when the predictor takes
    them (the RL baseline's goal filter, the IMM predictor's mode weights)."""
    batch = as_batch_predictor(predictor)
    if histories is not None:
        if batch is predictor and accepts_keyword(batch, "predict_many", "histories"):
            # a keyword beyond the BatchPredictor protocol, checked just above
            return list(batch.predict_many(states, horizon=horizon, histories=histories))  # type: ignore[call-arg]
        if batch is not predictor and accepts_keyword(predictor, "predict", "history"):
            return [
                predictor.predict(s, horizon=horizon, history=h)  # type: ignore[call-arg]
                for s, h in zip(states, histories, strict=True)
            ]
    return list(batch.predict_many(states, horizon=horizon))


def _mode_prediction(pred: Prediction, mode: str, future: np.ndarray, graph: WalkGraph | None) -> Prediction:
    if mode == "pruned":
        return prune_to_track(pred, future, graph)
    if mode == "most_likely":
        return Prediction(pred.ts, pred.horizon, (replace(pred.most_likely(), weight=1.0),))
    return pred


@dataclass
class Collected:
    """One predictor's branch Gaussians at the scored horizons, per start point (one mode).

    Attributes
    ----------
    means : ndarray (m, n_h, B, 2)
        Branch mean positions [m] at each horizon (B = ``max_branches``, zero-weight padding).
    covs : ndarray (m, n_h, B, 2, 2)
        Branch position covariances [m^2].
    weights : ndarray (m, B)
        Branch weights (sum 1 per start point).
    ade : ndarray (m, n_h)
        Euclidean error of the merged mean averaged over steps ``1..tau`` [m] (NaN: the track
        ends earlier).
    """

    means: np.ndarray
    covs: np.ndarray
    weights: np.ndarray
    ade: np.ndarray

    def subset(self, mask: np.ndarray) -> Collected:
        """The start points where ``mask`` is True."""
        return Collected(self.means[mask], self.covs[mask], self.weights[mask], self.ade[mask])

    @staticmethod
    def empty(m: int, like: Collected) -> Collected:
        """Uninitialised arrays for ``m`` start points, shaped and typed as ``like``'s."""
        return Collected(
            *(
                np.empty((m, *getattr(like, f).shape[1:]), getattr(like, f).dtype)
                for f in ("means", "covs", "weights", "ade")
            )
        )

    def fill(self, start: int, part: Collected) -> None:
        """Copy ``part`` into start points ``start .. start + len(part) - 1``."""
        stop = start + len(part.weights)
        for f in ("means", "covs", "weights", "ade"):
            getattr(self, f)[start:stop] = getattr(part, f)

    @staticmethod
    def concat(parts: Sequence[Collected]) -> Collected:
        """Stack the start points of several collections."""
        return Collected(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in ("means", "covs", "weights", "ade"))
        )


def collect(
    predictor: Predictor,
    tracks: Sequence[Track],
    sp: StartPoints,
    config: EvaluationConfig,
    graph: WalkGraph | None,
    progress: bool,
    desc: str = "predict",
) -> tuple[dict[str, Collected], float]:
    """Predict from every start point and keep, per mode, the branch Gaussians at the
    horizons (the ``max_branches`` most likely branches). Returns the collections and the
    prediction time [s]."""
    from tqdm.auto import tqdm

    hs = config.horizon_steps
    H = int(hs.max())
    history = max(1, round(getattr(predictor, "history_s", config.history_s) / config.ts))
    m, nh, B = len(sp), len(hs), config.max_branches
    out = {
        mode: Collected(
            np.zeros((m, nh, B, 2)),
            np.tile(np.eye(2), (m, nh, B, 1, 1)),
            np.zeros((m, B)),
            np.full((m, nh), np.nan),
        )
        for mode in config.modes
    }
    t_pred = 0.0
    with tqdm(total=m, desc=desc, disable=not progress, unit="start", leave=False) as bar:
        for c0 in range(0, m, config.chunk):
            sl = slice(c0, min(m, c0 + config.chunk))
            t0 = time.perf_counter()
            hist = [
                tracks[sp.track[j]].xy[max(0, sp.step[j] - history) : sp.step[j] + 1]
                for j in range(sl.start, sl.stop)
            ]
            preds = predict_batch(predictor, sp.states[sl], H, hist)
            t_pred += time.perf_counter() - t0
            for j, pred in zip(range(sl.start, sl.stop), preds, strict=True):
                tr = tracks[sp.track[j]]
                k = sp.step[j]
                n_fut = min(H, int(sp.future_steps[j]))
                future = tr.xy[k + 1 : k + 1 + n_fut]
                for mode in config.modes:
                    p = _mode_prediction(pred, mode, future, graph)
                    w = p.weights
                    order = np.argsort(-w, kind="stable")[:B]
                    nb = len(order)
                    means = p.means[order][:, :, :2]  # (nb, H+1, 2)
                    covs = p.covs[order][:, :, :2, :2]
                    wk = w[order] / w[order].sum()
                    col = out[mode]
                    col.weights[j, :nb] = wk
                    col.means[j, :, :nb] = means[:, hs].transpose(1, 0, 2)
                    col.covs[j, :, :nb] = covs[:, hs].transpose(1, 0, 2, 3)
                    merged = np.einsum("b,bkj->kj", wk, means[:, 1 : n_fut + 1])
                    d = np.hypot(*(future - merged).T)
                    csum = np.cumsum(d)
                    ok = hs <= n_fut
                    col.ade[j, ok] = csum[hs[ok] - 1] / hs[ok]
            bar.update(sl.stop - sl.start)
    return out, t_pred


@dataclass
class EvaluationResult:
    """Rows of scores and bookkeeping of one evaluation.

    Attributes
    ----------
    rows : list of dict
        One row per ``(predictor, mode, subset, horizon)``. When a predictor is capped
        (``max_start_points``), the uncapped predictors are also scored on its start points,
        in subsets named ``"<subset> [<capped name> starts]"`` (paired comparison). Fields: the
        :class:`~prediction.evaluation.metrics.HorizonScore` fields plus ``predictor``,
        ``mode``, ``subset``, ``n_off_map`` (off-map start points among the ``n``).
    n_tracks, n_start_points, n_off_map : int
        Tracks, all start points of the tracks, off-map start points within
        ``max_off_map_m`` (the details, and those beyond it, in ``start_report``).
    runtime_s : dict
        Prediction time per predictor [s] and per start point [ms] (``<name>_ms``).
    config : EvaluationConfig
    start_report : StartPointReport or None
        Which start points were scored and which excluded, and why.
    """

    rows: list[dict]
    n_tracks: int
    n_start_points: int
    n_off_map: int
    runtime_s: dict
    config: EvaluationConfig
    meta: dict = field(default_factory=dict)
    start_report: StartPointReport | None = None

    def select(
        self, *, mode: str = "pruned", subset: str = "all", predictor: str | None = None
    ) -> list[dict]:
        """Rows of one mode and subset (and predictor)."""
        return [
            r
            for r in self.rows
            if r["mode"] == mode
            and r["subset"] == subset
            and (predictor is None or r["predictor"] == predictor)
        ]

    def to_markdown(
        self,
        *,
        mode: str = "pruned",
        subset: str = "all",
        metrics: Sequence[str] = (
            "mean_euclidean",
            "l2",
            "ade",
            "delta_f",
            "delta_lambda",
            "nll",
            "coverage",
        ),
    ) -> str:
        """A markdown table: one row per predictor and horizon."""
        head = ["predictor", "tau [s]", "n", "off-map"] + list(metrics)
        lines = [
            f"**mode: {mode}, subset: {subset}**",
            "",
            "| " + " | ".join(head) + " |",
            "|" + "---|" * len(head),
        ]
        for r in self.select(mode=mode, subset=subset):
            vals = [r["predictor"], f"{r['horizon_s']:g}", str(r["n"]), str(r["n_off_map"])]
            vals += [_fmt(r[m]) for m in metrics]
            lines.append("| " + " | ".join(vals) + " |")
        return "\n".join(lines)

    def write_csv(self, path: str | Path) -> Path:
        """All rows as CSV."""
        p = Path(path)
        if not self.rows:
            p.write_text("")
            return p
        with open(p, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(self.rows[0]))
            w.writeheader()
            w.writerows(self.rows)
        return p

    def write_json(self, path: str | Path) -> Path:
        """Rows, counts, runtimes and configuration as JSON."""
        p = Path(path)
        data = {
            "n_tracks": self.n_tracks,
            "n_start_points": self.n_start_points,
            "n_off_map": self.n_off_map,
            "runtime_s": self.runtime_s,
            "config": asdict(self.config),
            "meta": self.meta,
            "start_points": asdict(self.start_report) if self.start_report else None,
            "rows": self.rows,
        }
        p.write_text(json.dumps(data, indent=1, default=_json_default) + "\n")
        return p


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _fmt(v: float) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 1000 else f"{v:.3g}"
    return str(v)


def default_subsets(tracks: Sequence[Track]) -> dict[str, Callable[[Track], bool] | None]:
    """``"all"`` and, for every label some track carries, that label's tracks
    (``"road_crossing"`` on DUT; the motion categories ``"waiting"``, ``"starting"``, ... on
    VRU)."""
    subsets: dict[str, Callable[[Track], bool] | None] = {"all": None}
    for label in sorted({lab for t in tracks for lab in t.labels}):
        subsets[label] = _has_label(label)
    return subsets


def _has_label(label: str) -> Callable[[Track], bool]:
    """The predicate: a track carries ``label``."""

    def has(track: Track) -> bool:
        return label in track.labels

    return has


STANDING_SPEED = 0.3
"""Start points slower than this are "standing" starts [m/s]."""
FAST_SPEED = 1.6
"""Start points faster than this are "fast" starts [m/s]."""


def start_subsets(sp: StartPoints, has_map: bool) -> dict[str, np.ndarray]:
    """Subsets of start points by the state at the start: ``standing`` (speed below
    :data:`STANDING_SPEED`), ``fast`` (above :data:`FAST_SPEED`) and, with a map,
    ``off_map`` (on no strip with an agreeing heading); masks of shape (m,)."""
    out = {"standing": sp.states[:, 2] < STANDING_SPEED, "fast": sp.states[:, 2] > FAST_SPEED}
    if has_map:
        out["off_map"] = sp.off_map.copy()
    return out


@dataclass(frozen=True)
class StartPointReport:
    """Where the start points of an evaluation went (:func:`evaluate`).

    Attributes
    ----------
    n_tracks : int
        Tracks passed.
    n_tracks_without_start : int
        Tracks too short for ``min_history_s`` plus the shortest horizon (no start point).
    n_start_points : int
        Start points of all tracks (before any exclusion).
    max_off_map_m : float or None
        The distance limit used (None: no limit or no map).
    n_far_off_map : int
        Start points farther than ``max_off_map_m`` from every strip: excluded, never scored.
    n_far_tracks : int
        Tracks every start point of which is that far (excluded entirely).
    far_tracks : tuple of str
        The first :data:`~prediction.evaluation.datasets.MAX_LISTED` of their ids.
    n_off_map : int
        Off-map start points within the limit (snapped with ``off_map="nearest"``).
    n_skipped_off_map : int
        Of those, dropped by ``off_map="skip"``.
    n_scored : int
        Start points predicted and scored (each horizon uses those with a sample at ``t + tau``).
    unscored_horizons_s : tuple of float
        Horizons [s] reached by fewer than 2 start points (no result rows).
    """

    n_tracks: int
    n_tracks_without_start: int
    n_start_points: int
    max_off_map_m: float | None
    n_far_off_map: int
    n_far_tracks: int
    far_tracks: tuple[str, ...]
    n_off_map: int
    n_skipped_off_map: int
    n_scored: int
    unscored_horizons_s: tuple[float, ...] = ()

    def summary(self) -> str:
        """One paragraph of counts (what was excluded, and why)."""
        text = (
            f"{self.n_tracks} tracks ({self.n_tracks_without_start} too short for a start "
            f"point), {self.n_start_points} start points, {self.n_scored} scored; "
            f"{self.n_off_map} off the map within the limit"
        )
        if self.n_skipped_off_map:
            text += f" ({self.n_skipped_off_map} skipped)"
        if self.max_off_map_m is not None:
            text += (
                f"; {self.n_far_off_map} farther than max_off_map_m = "
                f"{self.max_off_map_m:g} m from every strip excluded"
            )
        if self.n_far_tracks:
            more = self.n_far_tracks - len(self.far_tracks)
            text += (
                f", among them every start point of {self.n_far_tracks} tracks ("
                + ", ".join(self.far_tracks)
                + (f" and {more} more" if more else "")
                + ")"
            )
        if self.unscored_horizons_s:
            text += "; horizons reached by fewer than 2 start points (not scored): " + ", ".join(
                f"{h:g} s" for h in self.unscored_horizons_s
            )
        return text


def _check_inputs(
    tracks: Sequence[Track], predictors: dict[str, Predictor], config: EvaluationConfig
) -> None:
    """ParameterError for mismatched sampling or no predictor; DataError for no track or a
    track with non-finite values."""
    if not predictors:
        raise ParameterError("predictors must hold at least one predictor, got none")
    for name, p in predictors.items():
        if abs(float(p.ts) - config.ts) > 1e-9:
            raise ParameterError(f"predictor '{name}' has ts = {p.ts} s, the evaluation {config.ts} s")
    if not len(tracks):
        raise DataError("no track to evaluate: the track list is empty")
    for tr in tracks:
        if len(tr) > 1 and abs(tr.ts - config.ts) > 1e-6:
            raise ParameterError(
                f"tracks are sampled at {tr.ts} s (track '{tr.id}'), the "
                f"evaluation at {config.ts} s: load them with ts={config.ts}"
            )
        ok = (
            np.isfinite(tr.t)
            & np.isfinite(tr.xy).all(axis=1)
            & np.isfinite(tr.speed)
            & np.isfinite(tr.heading)
        )
        if not ok.all():
            k = int(np.argmin(ok))
            raise DataError(
                f"track '{tr.id}' sample {k} (t = {tr.t[k]:g} s) has a non-finite "
                f"time, position, speed or heading: expected finite values (the "
                f"loaders drop such samples)"
            )


def _no_start_error(tracks: Sequence[Track], config: EvaluationConfig) -> DataError:
    longest = max(tracks, key=lambda tr: tr.duration if len(tr) else -1.0)
    h = min(config.horizons_s)
    return DataError(
        f"no start point to score: the shortest horizon {h:g} s after min_history_s = "
        f"{config.min_history_s:g} s of past needs a track lasting at least "
        f"{h + config.min_history_s:g} s; the longest of the {len(tracks)} tracks, "
        f"'{longest.id}', lasts {longest.duration if len(longest) else 0.0:.2f} s"
    )


def _far_mask(
    sp: StartPoints, tracks: Sequence[Track], config: EvaluationConfig, graph: WalkGraph | None
) -> np.ndarray:
    """Start points beyond ``max_off_map_m`` of every strip; DataError when all are."""
    if graph is None or config.max_off_map_m is None:
        return np.zeros(len(sp), bool)
    dist = map_distance(graph, sp.states[:, :2])
    far = dist > config.max_off_map_m
    if far.all():
        j = int(np.argmin(dist))
        raise DataError(
            f"no start point to score: all {len(sp)} start points of {len(np.unique(sp.track))} "
            f"tracks lie farther than max_off_map_m = {config.max_off_map_m:g} m from every "
            f"strip of map '{graph.name}' (nearest: {dist[j]:.4g} m, track "
            f"'{tracks[sp.track[j]].id}'): expected tracks in the map's frame, in metres"
        )
    return far


def select_start_points(
    tracks: Sequence[Track], config: EvaluationConfig, graph: WalkGraph | None = None
) -> tuple[StartPoints, StartPointReport]:
    """The start points :func:`evaluate` scores, and the report of those it excludes.

    Raises
    ------
    DataError
        No start point left: every track too short for ``min_history_s`` plus the shortest
        horizon (the message names the horizon and the longest track's duration), every start
        point farther than ``max_off_map_m`` from the map, every one off the map with
        ``off_map="skip"``, or fewer than 2 start points at every horizon.
    """
    sp_all = start_points(tracks, config, graph)
    if not len(sp_all):
        raise _no_start_error(tracks, config)
    far = _far_mask(sp_all, tracks, config, graph)
    n_start = np.bincount(sp_all.track, minlength=len(tracks))
    n_far = np.bincount(sp_all.track[far], minlength=len(tracks))
    far_tracks = [tracks[int(i)].id for i in np.flatnonzero((n_start > 0) & (n_far == n_start))]
    sp = sp_all.subset(~far)
    n_off = int(sp.off_map.sum())
    if config.off_map == "skip":
        sp = sp.subset(~sp.off_map)
        if not len(sp):
            raise DataError(
                f"no start point to score: all {n_off} start points within "
                f"max_off_map_m are off the map and off_map='skip'"
            )
    reached = [(sp.future_steps >= k).sum() for k in config.horizon_steps]
    unscored = tuple(float(h) for h, n in zip(config.horizons_s, reached, strict=True) if n < 2)
    if len(unscored) == len(config.horizons_s):
        raise DataError(
            f"no start point to score: fewer than 2 of the {len(sp)} start points "
            f"have a sample at any horizon (horizons {list(config.horizons_s)} s, "
            f"longest future {sp.future_steps.max() * config.ts:.2f} s)"
        )
    report = StartPointReport(
        len(tracks),
        int((n_start == 0).sum()),
        len(sp_all),
        config.max_off_map_m if graph is not None else None,
        int(far.sum()),
        len(far_tracks),
        tuple(far_tracks[:MAX_LISTED]),
        n_off,
        n_off - int(sp.off_map.sum()),
        len(sp),
        unscored,
    )
    return sp, report


def evaluate(
    tracks: Sequence[Track],
    predictors: dict[str, Predictor],
    *,
    graph: WalkGraph | None = None,
    config: EvaluationConfig | None = None,
    subsets: dict[str, Callable[[Track], bool] | None] | None = None,
    progress: bool = True,
    executor: TaskExecutor | None = None,
) -> EvaluationResult:
    """Score predictors on real tracks at every horizon, in every mode and subset.

    Parameters
    ----------
    tracks : sequence of Track
        Sampled at ``config.ts``, finite values.
    predictors : dict name -> Predictor
        Each with ``ts == config.ts``.
    graph : WalkGraph, optional
        The map (off-map counting and the ``max_off_map_m`` limit, pruning of graph branches).
    subsets : dict name -> predicate on Track, optional
        Default :func:`default_subsets`.
    progress : bool
        Show a tqdm progress bar (start points predicted, fed by the finished tasks).
    executor : TaskExecutor, optional
        Where the predictions run (:func:`collect_all`: one task per predictor and chunk of
        ``config.chunk`` start points; default this process,
        :class:`~prediction.parallel.SerialExecutor`). The results do not depend on it.

    Raises
    ------
    ParameterError
        Mismatched ``ts``, no predictor.
    DataError
        No track, a track with non-finite values, or nothing left to score (see
        :func:`select_start_points`).
    """
    config = config or EvaluationConfig()
    _check_inputs(tracks, predictors, config)
    sp, report = select_start_points(tracks, config, graph)
    subsets = subsets if subsets is not None else default_subsets(tracks)
    sub_masks = {
        name: (
            np.ones(len(sp), bool) if f is None else np.array([bool(f(tracks[i])) for i in sp.track], bool)
        )
        for name, f in subsets.items()
    }
    if config.start_subsets:
        sub_masks.update(start_subsets(sp, graph is not None))
    scored = {name: _scored_indices(name, sp, config) for name in predictors}
    starts = {name: sp.subset(_mask(idx, len(sp))) for name, idx in scored.items()}
    collected = collect_all(tracks, predictors, starts, config, graph, progress=progress, executor=executor)
    runtime = {}
    for name, res in collected.items():
        runtime[name] = res.seconds
        runtime[f"{name}_ms"] = 1000.0 * res.seconds / max(1, len(starts[name]))
    fallbacks = {n: r.n_fallback for n, r in collected.items() if r.n_fallback is not None}
    rows = _score_all(tracks, sp, {n: (collected[n].modes, scored[n]) for n in predictors}, sub_masks, config)
    return EvaluationResult(
        rows,
        len(tracks),
        report.n_start_points,
        report.n_off_map,
        runtime,
        config,
        meta={"fallback_to_cv": fallbacks} if fallbacks else {},
        start_report=report,
    )


def _scored_indices(name: str, sp: StartPoints, config: EvaluationConfig) -> np.ndarray:
    """Indices of the start points ``name`` is scored on: all, or an evenly spaced subset of
    ``config.max_start_points[name]`` of them."""
    cap = config.max_start_points.get(name)
    if cap is not None and cap < len(sp):
        return np.unique(np.linspace(0, len(sp) - 1, int(cap)).round().astype(int))
    return np.arange(len(sp))


def _mask(idx: np.ndarray, n: int) -> np.ndarray:
    return np.isin(np.arange(n), idx)


def _score_all(
    tracks: Sequence[Track],
    sp: StartPoints,
    collected: dict[str, tuple[dict[str, Collected], np.ndarray]],
    sub_masks: dict[str, np.ndarray],
    config: EvaluationConfig,
) -> list[dict]:
    """Rows of every predictor (on its start points: ``collected`` holds its collections and
    their indices in ``sp``), then the paired rows: every full-size predictor on each capped
    predictor's start points."""
    rows: list[dict] = []
    for name, (cols, idx) in collected.items():
        sp_p = sp.subset(_mask(idx, len(sp)))
        for sub, smask in sub_masks.items():
            rows += score_rows(name, cols, tracks, sp_p, config, subset=sub, mask=smask[idx])
    full = [n for n, (_, i) in collected.items() if len(i) == len(sp)]
    for capped, (_, idx) in collected.items():
        if len(idx) == len(sp):
            continue
        sp_c = sp.subset(_mask(idx, len(sp)))
        for name in full:
            col = {m: c.subset(idx) for m, c in collected[name][0].items()}
            for sub, smask in sub_masks.items():
                rows += score_rows(
                    name, col, tracks, sp_c, config, subset=f"{sub} [{capped} starts]", mask=smask[idx]
                )
    return rows


@dataclass
class Collection:
    """One predictor's predictions at its start points (:func:`collect_all`).

    Attributes
    ----------
    modes : dict of str to Collected
        Per scoring mode, the branch Gaussians at every start point, in start-point order.
    seconds : float
        Prediction time [s], summed over the tasks (wherever they ran).
    n_fallback : int or None
        The predictor's ``n_fallback`` count after the evaluation (its value before plus the
        fallbacks of every task, wherever they ran; the caller's predictor is set to it; None
        for a predictor without one).
    """

    modes: dict[str, Collected]
    seconds: float
    n_fallback: int | None


@dataclass(frozen=True)
class _TaskData:
    """What every collection task reads (sent to each worker once)."""

    tracks: Sequence[Track]
    graph: WalkGraph | None
    config: EvaluationConfig
    predictors: dict[str, Predictor]
    starts: dict[str, StartPoints]


def _collect_task(
    item: tuple[str, int, int], data: _TaskData
) -> tuple[dict[str, Collected], float, int | None]:
    """One task of :func:`collect_all`: predictor ``name``'s start points ``start .. stop - 1``
    collected; the collections, the prediction time [s] and the fallbacks counted."""
    name, start, stop = item
    pred = data.predictors[name]
    before = getattr(pred, "n_fallback", None)
    sp = data.starts[name].subset(slice(start, stop))
    cols, seconds = collect(pred, data.tracks, sp, data.config, data.graph, False)
    after = getattr(pred, "n_fallback", None)
    return cols, seconds, None if before is None or after is None else int(after) - int(before)


def collect_all(
    tracks: Sequence[Track],
    predictors: dict[str, Predictor],
    starts: dict[str, StartPoints],
    config: EvaluationConfig,
    graph: WalkGraph | None,
    *,
    progress: bool = True,
    executor: TaskExecutor | None = None,
) -> dict[str, Collection]:
    """:func:`collect` of every predictor at its start points, split into independent tasks.

    One task per predictor and chunk of ``config.chunk`` start points (the chunks of
    :func:`collect`, so each ``predict_many`` call sees the same states wherever it runs); the
    tracks, map, configuration, predictors and start points are sent to each worker once
    (``shared``). The collections are put back in start-point order: the same arrays whatever
    the executor, its workers or the order in which the tasks finish.

    Parameters
    ----------
    starts : dict name -> StartPoints
        The start points of each predictor (the keys of ``predictors``).
    progress : bool
        One tqdm bar over every predictor's start points, advanced as tasks finish.
    executor : TaskExecutor, optional
        Default: this process (:class:`~prediction.parallel.SerialExecutor`).
    """
    from tqdm.auto import tqdm

    items = [
        (name, c0, min(len(starts[name]), c0 + config.chunk))
        for name in predictors
        for c0 in range(0, max(1, len(starts[name])), config.chunk)
    ]
    data = _TaskData(tracks, graph, config, dict(predictors), dict(starts))
    out = {name: Collection({}, 0.0, getattr(p, "n_fallback", None)) for name, p in predictors.items()}
    runner = executor if executor is not None else SerialExecutor()
    with tqdm(
        total=sum(len(s) for s in starts.values()),
        desc="predict",
        disable=not progress,
        unit="start",
        leave=False,
    ) as bar:
        for i, (cols, seconds, n_fallback) in runner.map_unordered(_collect_task, items, shared=data):
            name, start, stop = items[i]
            res = out[name]
            for mode, col in cols.items():
                if mode not in res.modes:
                    res.modes[mode] = Collected.empty(len(starts[name]), col)
                res.modes[mode].fill(start, col)
            res.seconds += seconds
            if res.n_fallback is not None:
                res.n_fallback += n_fallback or 0
            bar.set_postfix_str(name, refresh=False)
            bar.update(stop - start)
    for name, res in out.items():  # the caller's predictors count as if they had run here
        if res.n_fallback is not None:
            predictors[name].n_fallback = res.n_fallback  # type: ignore[attr-defined]
    return out


def measured_at(tracks: Sequence[Track], sp: StartPoints, steps: int) -> np.ndarray:
    """Measured positions ``steps`` after each start point, NaN past a track's end, (m, 2)."""
    out = np.full((len(sp), 2), np.nan)
    ok = sp.future_steps >= steps
    for j in np.flatnonzero(ok):
        out[j] = tracks[sp.track[j]].xy[sp.step[j] + steps]
    return out


def score_rows(
    name: str,
    collected: dict[str, Collected],
    tracks: Sequence[Track],
    sp: StartPoints,
    config: EvaluationConfig,
    *,
    subset: str = "all",
    mask: np.ndarray | None = None,
) -> list[dict]:
    """Result rows (every mode and horizon) of collected predictions at start points ``sp``."""
    rows = []
    mask = np.ones(len(sp), bool) if mask is None else mask
    for h_i, (h_s, k) in enumerate(zip(config.horizons_s, config.horizon_steps, strict=True)):
        ok = mask & (sp.future_steps >= k)
        if ok.sum() < 2:
            continue
        fut = measured_at(tracks, sp.subset(ok), int(k))
        for mode, col in collected.items():
            score = score_horizon(
                fut,
                col.means[ok, h_i],
                col.covs[ok, h_i],
                col.weights[ok],
                horizon_s=h_s,
                ade_errors=col.ade[ok, h_i],
                confidence=config.confidence,
                union_coverage=mode != "most_likely",
            )
            rows.append(
                {
                    "predictor": name,
                    "mode": mode,
                    "subset": subset,
                    **score.as_dict(),
                    "n_off_map": int(sp.off_map[ok].sum()),
                }
            )
    return rows


# ---------------------------------------------------------------------------- predictors
PROTOCOL_OFF_MAP: OffMapPolicy = "nearest"
"""The evaluation protocol's :attr:`~prediction.registry.PredictorOptions.off_map`: as in the
paper, an off-map start point is predicted by the LQR predictors from the nearest strip whose
heading agrees (and counted, :attr:`StartPointReport.n_off_map`) rather than handed to another
model, so the LQR rows score the LQR model at every start point; ``rl`` falls back to constant
velocity off its grid (counted in ``EvaluationResult.meta["fallback_to_cv"]``)."""


def build_predictors(
    names: Iterable[str],
    graph: WalkGraph | None,
    *,
    options: PredictorOptions | None = None,
    **overrides: Any,
) -> dict[str, Predictor]:
    """Predictors by name from :data:`prediction.registry.PREDICTORS` (``lqr``,
    ``lqr-relinearised``, ``cv``, ``imm``, ``rl``) with the evaluation protocol's options.

    Parameters
    ----------
    names : iterable of str
        Registry names.
    graph : WalkGraph or None
        The map (every predictor but ``cv`` needs one).
    options : PredictorOptions, optional
        Default: the registry's defaults with ``off_map=``:data:`PROTOCOL_OFF_MAP` (the
        registry's own default, ``"fallback"``, is the closed loop's).
    **overrides
        Fields of :class:`~prediction.registry.PredictorOptions` replacing those of
        ``options``, e.g. ``params=``, ``cv_accel_noise=`` [m^2/s^3], ``imm_set=``.

    Raises
    ------
    ParameterError
        Unknown name (listing the known ones), a predictor needing a map given none, an
        unknown or bad option.
    """
    base = options or PredictorOptions(off_map=PROTOCOL_OFF_MAP)
    known = [f.name for f in fields(PredictorOptions)]
    bad = sorted(set(overrides) - set(known))
    if bad:
        raise ParameterError(f"unknown predictor options {bad}: expected some of {known}")
    opts = replace(base, **overrides)
    return {name: make_predictor(name, graph, options=opts) for name in names}


# ---------------------------------------------------------------------------- ETH/UCY check
def constant_velocity_benchmark(
    root: str | Path | None = None, *, protocol: str = "schoeller"
) -> dict[str, tuple[float, float]]:
    """Constant-velocity ADE/FDE [m] on the five ETH/UCY test scenes (8 observed, 12
    predicted samples at 0.4 s, leave-one-scene-out test files), plus their mean (key
    ``"mean"``).

    The state at the last observation is ``[x, y, |d|/0.4, atan2(d)]`` with ``d`` the last
    observed displacement (Schoeller et al.'s CVM); the prediction is
    :class:`~prediction.baselines.constant_velocity.ConstantVelocityPredictor` at ``ts=0.4``.
    Published (Schoeller et al., after their data-loading fix): mean 0.39 / 0.83 m.
    """
    from prediction.baselines.constant_velocity import ConstantVelocityPredictor
    from prediction.evaluation.datasets import ETH_UCY_BENCHMARK_DT, ETH_UCY_SCENES, eth_ucy_windows
    from prediction.evaluation.metrics import ade_fde

    cv = ConstantVelocityPredictor(ETH_UCY_BENCHMARK_DT, 0.0)
    res: dict[str, tuple[float, float]] = {}
    for scene, files in ETH_UCY_SCENES.items():
        obs, fut = zip(*(eth_ucy_windows(f, root=root, protocol=protocol) for f in files), strict=True)
        obs, fut = np.concatenate(obs), np.concatenate(fut)
        d = obs[:, -1] - obs[:, -2]
        states = np.column_stack(
            [obs[:, -1], np.hypot(d[:, 0], d[:, 1]) / ETH_UCY_BENCHMARK_DT, np.arctan2(d[:, 1], d[:, 0])]
        )
        pred = np.array([cv.predict(s, horizon=fut.shape[1]).branches[0].means[1:, :2] for s in states])
        res[scene] = ade_fde(fut, pred)
    res["mean"] = tuple(np.mean([res[s] for s in ETH_UCY_SCENES], axis=0).tolist())
    return res
