"""Experiment runner: predictions from many start points of real tracks, scored per horizon.

A *start point* is a sample ``k`` of a track (every ``stride_s`` seconds, after
``min_history_s`` so that the speed/heading estimate is causal); the predictor gets the track's
estimated state ``[x, y, v, theta]`` at ``k`` and predicts ``max(horizons)`` ahead; each horizon
``tau`` is scored on the start points whose track still has a sample at ``t + tau`` (the
paper's sums over ``t = 1..T - tau``). Off-map start points (on no strip of the map, or on strips
whose heading disagrees by more than 90 deg) are counted; they are either predicted from the
nearest strip (``off_map="nearest"``, the default) or dropped for every predictor
(``off_map="skip"``).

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
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from prediction.contract import Prediction, Predictor
from prediction.errors import ParameterError
from prediction.evaluation.datasets import Track
from prediction.evaluation.metrics import MODES, prune_to_track, score_horizon
from prediction.graph import WalkGraph
from prediction.model import ModelParams

PREDICTOR_NAMES = ("lqr", "lqr-relinearised", "cv", "rl", "imm")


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

    def __post_init__(self) -> None:
        if not self.horizons_s:
            raise ParameterError("horizons_s must list at least one horizon [s]")
        for h in self.horizons_s:
            k = h / self.ts
            if h <= 0 or abs(k - round(k)) > 1e-6:
                raise ParameterError(f"horizon {h} s must be a positive multiple of ts = "
                                     f"{self.ts} s")
        if self.off_map not in ("nearest", "skip"):
            raise ParameterError(f"off_map must be 'nearest' or 'skip', got {self.off_map!r}")
        bad = set(self.modes) - set(MODES)
        if bad:
            raise ParameterError(f"unknown scoring modes {sorted(bad)}; expected {MODES}")

    @property
    def horizon_steps(self) -> np.ndarray:
        """Horizons in steps, shape (n_h,)."""
        return np.array([round(h / self.ts) for h in self.horizons_s])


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

    def subset(self, mask: np.ndarray) -> StartPoints:
        """The start points where ``mask`` is True."""
        return StartPoints(self.track[mask], self.step[mask], self.states[mask],
                           self.future_steps[mask], self.off_map[mask])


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


def start_points(tracks: Sequence[Track], config: EvaluationConfig,
                 graph: WalkGraph | None = None) -> StartPoints:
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
    states = (np.array([tracks[i].states[k] for i, k in zip(track, step, strict=True)])
              .reshape(-1, 4))
    future = np.array([len(tracks[i]) - 1 - k for i, k in zip(track, step, strict=True)],
                      dtype=int)
    off = off_map_mask(graph, states) if graph is not None and len(states) else np.zeros(
        len(states), bool)
    return StartPoints(track, step, states, future, off)


def _accepts_history(predictor: Predictor, method: str = "predict",
                     argument: str = "history") -> bool:
    """Whether ``predictor.<method>`` takes the keyword ``argument``."""
    import inspect

    try:
        return argument in inspect.signature(getattr(predictor, method)).parameters
    except (TypeError, ValueError, AttributeError):
        return False


def predict_batch(predictor: Predictor, states: np.ndarray, horizon: int,
                  histories: Sequence[np.ndarray] | None = None) -> list[Prediction]:
    """``predictor.predict_many`` when available, otherwise a loop over ``predict``, passing
    each start point's observed past positions (``history`` / ``histories``) when the predictor
    takes them (the RL baseline's goal filter, the IMM predictor's mode weights)."""
    if hasattr(predictor, "predict_many"):
        if histories is not None and _accepts_history(predictor, "predict_many", "histories"):
            return predictor.predict_many(states, horizon=horizon,  # type: ignore[call-arg]
                                          histories=histories)
        return predictor.predict_many(states, horizon=horizon)
    if histories is not None and _accepts_history(predictor):
        return [predictor.predict(s, horizon=horizon, history=h)  # type: ignore[call-arg]
                for s, h in zip(states, histories, strict=True)]
    return [predictor.predict(s, horizon=horizon) for s in states]


class OffGridFallback:
    """A predictor that delegates states it rejects with :class:`MapError` (e.g. off the RL
    baseline's grid) to a fallback predictor, counting them in ``n_fallback``.

    Parameters
    ----------
    primary, fallback : Predictor
        Same ``ts``.
    """

    def __init__(self, primary: Predictor, fallback: Predictor) -> None:
        self.primary, self.fallback = primary, fallback
        self.name, self.ts = primary.name, primary.ts
        self.n_fallback = 0

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None,
                history: np.ndarray | None = None) -> Prediction:
        """``primary.predict`` (with ``history`` if it takes one), else ``fallback.predict``."""
        from prediction.errors import MapError

        try:
            if history is not None and _accepts_history(self.primary):
                return self.primary.predict(state, horizon=horizon, cov0=cov0,  # type: ignore
                                            history=history)
            return self.primary.predict(state, horizon=horizon, cov0=cov0)
        except MapError:
            self.n_fallback += 1
            return self.fallback.predict(state, horizon=horizon, cov0=cov0)


def _mode_prediction(pred: Prediction, mode: str, future: np.ndarray,
                     graph: WalkGraph | None) -> Prediction:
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
    def concat(parts: Sequence[Collected]) -> Collected:
        """Stack the start points of several collections."""
        return Collected(*(np.concatenate([getattr(p, f) for p in parts])
                           for f in ("means", "covs", "weights", "ade")))


def collect(predictor: Predictor, tracks: Sequence[Track], sp: StartPoints,
             config: EvaluationConfig, graph: WalkGraph | None, progress: bool,
             desc: str = "predict") -> tuple[dict[str, Collected], float]:
    """Predict from every start point and keep, per mode, the branch Gaussians at the
    horizons (the ``max_branches`` most likely branches). Returns the collections and the
    prediction time [s]."""
    from tqdm.auto import tqdm

    hs = config.horizon_steps
    H = int(hs.max())
    history = max(1, round(getattr(predictor, "history_s", config.history_s) / config.ts))
    m, nh, B = len(sp), len(hs), config.max_branches
    out = {mode: Collected(np.zeros((m, nh, B, 2)), np.tile(np.eye(2), (m, nh, B, 1, 1)),
                            np.zeros((m, B)), np.full((m, nh), np.nan)) for mode in config.modes}
    t_pred = 0.0
    with tqdm(total=m, desc=desc, disable=not progress, unit="start", leave=False) as bar:
        for c0 in range(0, m, config.chunk):
            sl = slice(c0, min(m, c0 + config.chunk))
            t0 = time.perf_counter()
            hist = [tracks[sp.track[j]].xy[max(0, sp.step[j] - history): sp.step[j] + 1]
                    for j in range(sl.start, sl.stop)]
            preds = predict_batch(predictor, sp.states[sl], H, hist)
            t_pred += time.perf_counter() - t0
            for j, pred in zip(range(sl.start, sl.stop), preds, strict=True):
                tr = tracks[sp.track[j]]
                k = sp.step[j]
                n_fut = min(H, int(sp.future_steps[j]))
                future = tr.xy[k + 1: k + 1 + n_fut]
                for mode in config.modes:
                    p = _mode_prediction(pred, mode, future, graph)
                    w = p.weights
                    order = np.argsort(-w, kind="stable")[:B]
                    nb = len(order)
                    means = p.means[order][:, :, :2]          # (nb, H+1, 2)
                    covs = p.covs[order][:, :, :2, :2]
                    wk = w[order] / w[order].sum()
                    col = out[mode]
                    col.weights[j, :nb] = wk
                    col.means[j, :, :nb] = means[:, hs].transpose(1, 0, 2)
                    col.covs[j, :, :nb] = covs[:, hs].transpose(1, 0, 2, 3)
                    merged = np.einsum("b,bkj->kj", wk, means[:, 1: n_fut + 1])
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
    runtime_s : dict
        Prediction time per predictor [s] and per start point [ms] (``<name>_ms``).
    config : EvaluationConfig
    """

    rows: list[dict]
    n_tracks: int
    n_start_points: int
    n_off_map: int
    runtime_s: dict
    config: EvaluationConfig
    meta: dict = field(default_factory=dict)

    def select(self, *, mode: str = "pruned", subset: str = "all",
               predictor: str | None = None) -> list[dict]:
        """Rows of one mode and subset (and predictor)."""
        return [r for r in self.rows if r["mode"] == mode and r["subset"] == subset
                and (predictor is None or r["predictor"] == predictor)]

    def to_markdown(self, *, mode: str = "pruned", subset: str = "all",
                    metrics: Sequence[str] = ("mean_euclidean", "l2", "ade", "delta_f",
                                              "delta_lambda", "nll", "coverage")) -> str:
        """A markdown table: one row per predictor and horizon."""
        head = ["predictor", "tau [s]", "n", "off-map"] + list(metrics)
        lines = [f"**mode: {mode}, subset: {subset}**", "",
                 "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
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
        data = {"n_tracks": self.n_tracks, "n_start_points": self.n_start_points,
                "n_off_map": self.n_off_map, "runtime_s": self.runtime_s,
                "config": asdict(self.config), "meta": self.meta, "rows": self.rows}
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
        subsets[label] = lambda t, lab=label: lab in t.labels
    return subsets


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


def evaluate(
    tracks: Sequence[Track],
    predictors: dict[str, Predictor],
    *,
    graph: WalkGraph | None = None,
    config: EvaluationConfig | None = None,
    subsets: dict[str, Callable[[Track], bool] | None] | None = None,
    progress: bool = True,
) -> EvaluationResult:
    """Score predictors on real tracks at every horizon, in every mode and subset.

    Parameters
    ----------
    tracks : sequence of Track
        Sampled at ``config.ts``.
    predictors : dict name -> Predictor
        Each with ``ts == config.ts``.
    graph : WalkGraph, optional
        The map (off-map counting, pruning of graph branches).
    subsets : dict name -> predicate on Track, optional
        Default :func:`default_subsets`.
    progress : bool
        Show tqdm progress bars.
    """
    config = config or EvaluationConfig()
    for name, p in predictors.items():
        if abs(float(p.ts) - config.ts) > 1e-9:
            raise ParameterError(f"predictor '{name}' has ts = {p.ts} s, the evaluation "
                                 f"{config.ts} s")
    for tr in tracks[:1]:
        if len(tr) > 1 and abs(tr.ts - config.ts) > 1e-6:
            raise ParameterError(f"tracks are sampled at {tr.ts} s, the evaluation at "
                                 f"{config.ts} s: load them with ts={config.ts}")
    sp = start_points(tracks, config, graph)
    n_all, n_off = len(sp), int(sp.off_map.sum())
    if config.off_map == "skip":
        sp = sp.subset(~sp.off_map)
    subsets = subsets if subsets is not None else default_subsets(tracks)
    sub_masks = {name: (np.ones(len(sp), bool) if f is None else
                        np.array([bool(f(tracks[i])) for i in sp.track], bool))
                 for name, f in subsets.items()}
    if config.start_subsets:
        sub_masks.update(start_subsets(sp, graph is not None))
    rows: list[dict] = []
    runtime: dict = {}
    fallbacks: dict = {}
    store: dict[str, tuple[dict[str, Collected], np.ndarray]] = {}
    for name, pred in predictors.items():
        sp_p, idx = sp, np.arange(len(sp))
        cap = config.max_start_points.get(name)
        if cap is not None and cap < len(sp):
            idx = np.unique(np.linspace(0, len(sp) - 1, int(cap)).round().astype(int))
            sp_p = sp.subset(np.isin(np.arange(len(sp)), idx))
        collected, t_pred = collect(pred, tracks, sp_p, config, graph, progress, name)
        runtime[name] = t_pred
        if hasattr(pred, "n_fallback"):
            fallbacks[name] = int(pred.n_fallback)
        runtime[f"{name}_ms"] = 1000.0 * t_pred / max(1, len(sp_p))
        for sub, smask in sub_masks.items():
            rows += score_rows(name, collected, tracks, sp_p, config, subset=sub,
                               mask=smask[idx])
        store[name] = (collected, idx)
    # paired comparisons: every full-size predictor on each capped predictor's start points
    full = [n for n, (_, i) in store.items() if len(i) == len(sp)]
    for capped, (_, idx) in store.items():
        if len(idx) == len(sp):
            continue
        sp_c = sp.subset(np.isin(np.arange(len(sp)), idx))
        for name in full:
            col = {m: c.subset(idx) for m, c in store[name][0].items()}
            for sub, smask in sub_masks.items():
                rows += score_rows(name, col, tracks, sp_c, config,
                                   subset=f"{sub} [{capped} starts]", mask=smask[idx])
    return EvaluationResult(rows, len(tracks), n_all, n_off, runtime, config,
                            meta={"fallback_to_cv": fallbacks} if fallbacks else {})


def measured_at(tracks: Sequence[Track], sp: StartPoints, steps: int) -> np.ndarray:
    """Measured positions ``steps`` after each start point, NaN past a track's end, (m, 2)."""
    out = np.full((len(sp), 2), np.nan)
    ok = sp.future_steps >= steps
    for j in np.flatnonzero(ok):
        out[j] = tracks[sp.track[j]].xy[sp.step[j] + steps]
    return out


def score_rows(name: str, collected: dict[str, Collected], tracks: Sequence[Track],
               sp: StartPoints, config: EvaluationConfig, *, subset: str = "all",
               mask: np.ndarray | None = None) -> list[dict]:
    """Result rows (every mode and horizon) of collected predictions at start points ``sp``."""
    rows = []
    mask = np.ones(len(sp), bool) if mask is None else mask
    for h_i, (h_s, k) in enumerate(zip(config.horizons_s, config.horizon_steps, strict=True)):
        ok = mask & (sp.future_steps >= k)
        if ok.sum() < 2:
            continue
        fut = measured_at(tracks, sp.subset(ok), int(k))
        for mode, col in collected.items():
            score = score_horizon(fut, col.means[ok, h_i], col.covs[ok, h_i], col.weights[ok],
                                  horizon_s=h_s, ade_errors=col.ade[ok, h_i],
                                  confidence=config.confidence,
                                  union_coverage=mode != "most_likely")
            rows.append({"predictor": name, "mode": mode, "subset": subset, **score.as_dict(),
                         "n_off_map": int(sp.off_map[ok].sum())})
    return rows


# ---------------------------------------------------------------------------- predictors
def rl_available() -> bool:
    """True when the RL baseline module ``prediction.baselines.rl`` can be imported."""
    import importlib.util

    return importlib.util.find_spec("prediction.baselines.rl") is not None


def build_predictors(names: Iterable[str], graph: WalkGraph | None, *,
                     params: ModelParams | None = None, cv_accel_noise: float = 0.3,
                     ts: float = 0.1, off_map: str = "nearest",
                     lqr_initial_cov: np.ndarray | None = None,
                     cv_initial_cov: np.ndarray | None = None,
                     imm_set: str = "dut") -> dict[str, Predictor]:
    """Predictors by name: ``lqr``, ``lqr-relinearised``, ``cv``, ``rl``, ``imm``.

    ``imm`` is :class:`prediction.imm.IMMPredictor` with the shipped parameter set ``imm_set``
    (:func:`prediction.imm.imm_params`) and its turn probabilities when they were learned on
    ``graph`` (uniform otherwise).

    LQR predictors are built with ``off_map="nearest"`` (start points off the map are snapped
    to the nearest strip whose heading agrees; the runner counts them). ``rl`` is
    :class:`prediction.baselines.rl.RLPredictor` with its defaults (the paper's grid rewards,
    goals at the map's arm ends, 100 samples per goal; goal posterior from the past
    ``history_s`` of the track), wrapped in :class:`OffGridFallback` to constant velocity for
    states off its grid; it raises :class:`ParameterError` when the module is missing.
    """
    from prediction.baselines.constant_velocity import ConstantVelocityPredictor
    from prediction.lqr import LQRPredictor

    params = params or ModelParams(ts=ts)
    out: dict[str, Predictor] = {}
    for name in names:
        if name in ("lqr", "lqr-relinearised"):
            if graph is None:
                raise ParameterError(f"predictor '{name}' needs a map (graph)")
            out[name] = LQRPredictor(graph, params,
                                     model="reference" if name == "lqr" else "relinearised",
                                     off_map="nearest" if off_map == "nearest" else "error",
                                     initial_cov=lqr_initial_cov, name=name)
        elif name == "cv":
            out[name] = ConstantVelocityPredictor(ts, cv_accel_noise,
                                                  initial_cov=cv_initial_cov)
        elif name == "imm":
            if graph is None:
                raise ParameterError("predictor 'imm' needs a map (graph)")
            from prediction.imm import IMMPredictor, imm_params, imm_turn_priors

            ip = imm_params(imm_set)
            out[name] = IMMPredictor(graph, ip if abs(ip.ts - ts) < 1e-12 else ip.resampled(ts),
                                     turn_priors=imm_turn_priors(imm_set, graph), name="imm")
        elif name == "rl":
            if not rl_available():
                raise ParameterError("predictor 'rl' needs prediction.baselines.rl, which is not "
                                     "available in this build")
            from prediction.baselines.rl import RLParams, RLPredictor

            if graph is None:
                raise ParameterError("predictor 'rl' needs a map (graph)")
            out[name] = OffGridFallback(RLPredictor(graph, params=RLParams(ts=ts)),
                                        ConstantVelocityPredictor(ts, cv_accel_noise,
                                                                  initial_cov=cv_initial_cov))
        else:
            raise ParameterError(f"unknown predictor '{name}': expected one of "
                                 f"{PREDICTOR_NAMES}")
    return out


# ---------------------------------------------------------------------------- ETH/UCY check
def constant_velocity_benchmark(root: str | Path | None = None, *,
                                protocol: str = "schoeller") -> dict[str, tuple[float, float]]:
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
        obs, fut = zip(*(eth_ucy_windows(f, root=root, protocol=protocol) for f in files),
                       strict=True)
        obs, fut = np.concatenate(obs), np.concatenate(fut)
        d = obs[:, -1] - obs[:, -2]
        states = np.column_stack([obs[:, -1], np.hypot(d[:, 0], d[:, 1]) / ETH_UCY_BENCHMARK_DT,
                                  np.arctan2(d[:, 1], d[:, 0])])
        pred = np.array([cv.predict(s, horizon=fut.shape[1]).branches[0].means[1:, :2]
                         for s in states])
        res[scene] = ade_fde(fut, pred)
    res["mean"] = tuple(np.mean([res[s] for s in ETH_UCY_SCENES], axis=0).tolist())
    return res
