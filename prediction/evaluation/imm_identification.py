"""Identification of the IMM predictor's parameters on real tracks.

Three parts, each reproducible (no randomness; candidates visited in a fixed order):

1. **Closed-form estimates** from the tracks: the map speed (median speed of moving samples),
   the speed shrinkage (least-squares slope of the speed over the next 3 s on the observed
   speed, both relative to the map speed, clipped to [0, 1]), the start-up rate (maximum
   likelihood of an exponential waiting time with right censoring: starts / standing time) and
   the turn frequencies of the walk graph (transitions between the strips the samples lie on,
   with one pseudo-count per successor).
2. **Likelihood fit** of the mode noises and weights (graph-mode noise scale, free-mode
   acceleration noise and initial covariance, standing diffusion, mode priors, switching
   probability, heading concentration, evidence weight) by coordinate descent over fixed
   candidate values, two passes. Criterion ("likelihood with calibrated coverage"): the mean
   mixture NLL over the fitting horizons plus ``coverage_penalty`` times the shortfall of the
   training 99 % mixture coverage below ``target_coverage`` at each horizon.
3. **Provenance**: data, clips, start points, criterion and the trace of the fit.

:func:`fit_imm` returns all of it; :func:`cross_validate_imm` scores held-out clips.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from prediction.errors import DataError
from prediction.evaluation.datasets import Track
from prediction.evaluation.metrics import coverage, gaussian_mixture_nll
from prediction.evaluation.runner import (
    Collected,
    EvaluationConfig,
    StartPoints,
    collect,
    default_subsets,
    score_rows,
    start_points,
    start_subsets,
)
from prediction.graph import WalkGraph
from prediction.imm.params import DEFAULT_FREE_INITIAL_COV, IMMParams
from prediction.imm.predictor import IMMPredictor
from prediction.parallel import TaskExecutor

CANDIDATES: dict[str, tuple[float, ...]] = {
    "startup_rate": (0.03, 0.06, 0.12, 0.25, 0.5),
    "graph_noise": (0.1, 0.15, 0.25, 0.5, 1.0),
    "free_accel_noise": (0.04, 0.06, 0.08, 0.12, 0.16),
    "free_cov_scale": (0.5, 1.0, 2.0),
    "stand_diffusion": (0.003, 0.01, 0.03),
    "prior_free": (0.05, 0.1, 0.2, 0.35),
    "prior_stand": (0.02, 0.05, 0.1, 0.2),
    "switch_prob": (0.005, 0.01, 0.02, 0.05),
    "heading_concentration": (2.0, 4.0, 8.0, 16.0),
    "evidence_weight": (0.25, 0.5, 1.0),
}
"""Candidate values of the likelihood fit (``graph_noise`` and ``free_cov_scale`` multiply the
default graph-mode ``W`` and free-mode initial covariance)."""


@dataclass(frozen=True)
class IMMFitConfig:
    """Options of :func:`fit_imm`.

    Attributes
    ----------
    horizons_s : tuple of float
        Fitting horizons [s].
    stride_s : float
        Start-point spacing of the fit [s].
    history_s : float
        Observed past given to the predictor [s].
    target_coverage, confidence : float
        Calibration constraint: training ``confidence`` mixture coverage >= ``target_coverage``
        (0.995: a margin over the 0.99 aimed at, because coverage falls at intersections the
        set was not fitted on; fitted at 0.99 on DUT, the 99 % coverage on VRU was 0.95-0.97).
    coverage_penalty : float
        NLL units per unit of coverage shortfall.
    passes : int
        Coordinate-descent passes.
    candidates : dict
        Candidate values per parameter (default :data:`CANDIDATES`).
    """

    horizons_s: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
    stride_s: float = 1.0
    history_s: float = 2.0
    target_coverage: float = 0.995
    confidence: float = 0.99
    coverage_penalty: float = 50.0
    passes: int = 2
    candidates: dict = field(default_factory=lambda: dict(CANDIDATES))

    def eval_config(self) -> EvaluationConfig:
        """The evaluation configuration of the fit (mixture mode only)."""
        return EvaluationConfig(
            horizons_s=self.horizons_s,
            stride_s=self.stride_s,
            modes=("mixture",),
            history_s=self.history_s,
            confidence=self.confidence,
            start_subsets=False,
        )


@dataclass
class IMMFit:
    """Outcome of :func:`fit_imm`: parameters, turn priors, provenance and the fit's trace."""

    params: IMMParams
    turn_priors: dict[str, Any]
    provenance: dict[str, Any]
    trace: list[dict]


# ---------------------------------------------------------------------------- closed forms
def map_speed(tracks: Sequence[Track], moving_speed: float = 0.3) -> float:
    """Median speed [m/s] of the samples faster than ``moving_speed``."""
    v = np.concatenate([t.speed for t in tracks]) if tracks else np.zeros(0)
    v = v[v >= moving_speed]
    if v.size == 0:
        raise DataError("no moving samples to estimate the map speed from")
    return float(np.median(v))


def speed_shrinkage(
    tracks: Sequence[Track],
    v_map: float,
    *,
    ts: float = 0.1,
    ahead_s: float = 3.0,
    moving_speed: float = 0.3,
    stride_s: float = 0.5,
) -> float:
    """Least-squares slope of the mean speed over the next ``ahead_s`` seconds on the speed
    now (both minus ``v_map``), over moving start points; clipped to [0, 1]."""
    k_ahead, stride = round(ahead_s / ts), max(1, round(stride_s / ts))
    x, y = [], []
    for t in tracks:
        for k in range(4, len(t) - k_ahead, stride):
            if t.speed[k] < moving_speed:
                continue
            path = np.hypot(*np.diff(t.xy[k : k + k_ahead + 1], axis=0).T).sum()
            x.append(t.speed[k] - v_map)
            y.append(path / ahead_s - v_map)
    if len(x) < 10:
        return 1.0
    xa, ya = np.array(x), np.array(y)
    return float(np.clip((xa @ ya) / max(xa @ xa, 1e-12), 0.0, 1.0))


def startup_rate(
    tracks: Sequence[Track],
    *,
    standing_speed: float = 0.3,
    walking_speed: float = 0.5,
    min_standing_s: float = 0.5,
) -> dict[str, float]:
    """Maximum-likelihood start-up rate [1/s] of standing pedestrians.

    A standing spell is a run of samples slower than ``standing_speed`` lasting at least
    ``min_standing_s``; it ends in a start when the track next exceeds ``walking_speed``;
    spells cut by the end of the track are censored. Exponential waiting times: ``rate =
    starts / standing time``.
    """
    starts, exposure = 0, 0.0
    for t in tracks:
        slow = t.speed < standing_speed
        k = 0
        n = len(t)
        while k < n:
            if not slow[k]:
                k += 1
                continue
            j = k
            while j < n and slow[j]:
                j += 1
            dur = (j - k) * t.ts if n > 1 else 0.0
            if dur >= min_standing_s:
                exposure += dur
                starts += int(j < n and np.any(t.speed[j:] > walking_speed))
            k = j
    rate = starts / exposure if exposure > 0 else 0.0
    return {"rate": float(rate), "starts": int(starts), "standing_s": float(exposure)}


def turn_frequencies(
    tracks: Sequence[Track], graph: WalkGraph, *, moving_speed: float = 0.3
) -> dict[str, Any]:
    """Turn probabilities ``{edge: {successor: p}}`` from the strip sequences of the tracks
    (each moving sample on the strip of best agreeing heading; one pseudo-count per
    successor)."""
    arr = graph.arrays()
    counts: dict[str, dict[str, float]] = {
        e: {s.id: 1.0 for s in graph.successors(e)} for e in graph.edge_ids
    }
    ids = graph.edge_ids
    for t in tracks:
        seq: list[str] = []
        for xy, v, th in zip(t.xy, t.speed, t.heading, strict=True):
            if v < moving_speed:
                continue
            on = graph.on_strip_mask(xy) & (np.cos(th - arr["heading"]) > 0.5)
            if not on.any():
                continue
            _, lat = graph.project(xy)
            e = ids[int(np.flatnonzero(on)[np.argmin(np.abs(lat[on]))])]
            if not seq or seq[-1] != e:
                seq.append(e)
        for a, b in zip(seq[:-1], seq[1:], strict=False):
            if b in counts.get(a, {}):
                counts[a][b] += 1.0
    priors = {a: {b: c / sum(succ.values()) for b, c in succ.items()} for a, succ in counts.items() if succ}
    return {
        "map": graph.name,
        "priors": priors,
        "counts": {a: {b: c - 1.0 for b, c in s.items()} for a, s in counts.items() if s},
    }


# ---------------------------------------------------------------------------- likelihood fit
@dataclass
class _Prepared:
    tracks: Sequence[Track]
    sp: StartPoints
    cfg: EvaluationConfig
    measured: list[np.ndarray]
    valid: list[np.ndarray]


def _prepare(tracks: Sequence[Track], graph: WalkGraph, config: IMMFitConfig) -> _Prepared:
    cfg = config.eval_config()
    sp = start_points(tracks, cfg, graph)
    if len(sp) == 0:
        raise DataError(
            "no start points to fit on: tracks are shorter than the smallest "
            f"horizon {min(config.horizons_s)} s plus the history"
        )
    measured, valid = [], []
    for k in cfg.horizon_steps:
        ok = sp.future_steps >= k
        z = np.full((len(sp), 2), np.nan)
        for j in np.flatnonzero(ok):
            z[j] = tracks[sp.track[j]].xy[sp.step[j] + k]
        measured.append(z)
        valid.append(ok)
    return _Prepared(tracks, sp, cfg, measured, valid)


def score_imm(
    params: IMMParams, graph: WalkGraph, prep: _Prepared, *, turn_priors: dict | None = None
) -> dict[str, Any]:
    """Mixture NLL, coverage and mean error per fitting horizon of ``params``."""
    pred = IMMPredictor(graph, params, turn_priors=turn_priors)
    pred.history_s = prep.cfg.history_s
    col = collect(pred, prep.tracks, prep.sp, prep.cfg, graph, False)[0]["mixture"]
    nll, cov, err = [], [], []
    for h, (z, ok) in enumerate(zip(prep.measured, prep.valid, strict=True)):
        if ok.sum() < 2:
            continue
        m, c, w = col.means[ok, h], col.covs[ok, h], col.weights[ok]
        nll.append(float(gaussian_mixture_nll(z[ok], m, c, w).mean()))
        cov.append(coverage(z[ok], m, c, prep.cfg.confidence, weights=w))
        mu = np.einsum("nb,nbj->nj", w / w.sum(axis=1, keepdims=True), m)
        err.append(float(np.hypot(*(z[ok] - mu).T).mean()))
    return {"nll": nll, "coverage": cov, "mean_euclidean": err}


def _objective(score: dict[str, Any], config: IMMFitConfig) -> float:
    short = sum(max(0.0, config.target_coverage - c) for c in score["coverage"])
    return float(np.mean(score["nll"]) + config.coverage_penalty * short)


def _apply(params: IMMParams, key: str, value: float, base: IMMParams) -> IMMParams:
    if key == "graph_noise":
        return replace(params, graph=replace(params.graph, W=base.graph.W * value))
    if key == "free_cov_scale":
        return replace(params, free_initial_cov=DEFAULT_FREE_INITIAL_COV * value)
    change: dict[str, Any] = {key: value}
    return replace(params, **change)


def fit_imm(
    tracks: Sequence[Track],
    graph: WalkGraph,
    *,
    config: IMMFitConfig | None = None,
    base: IMMParams | None = None,
    name: str = "fit",
    progress: bool = True,
) -> IMMFit:
    """Identify the IMM predictor on ``tracks`` and ``graph`` (see module docstring)."""
    from tqdm.auto import tqdm

    config = config or IMMFitConfig()
    base = base or IMMParams()
    v_map = map_speed(tracks, base.moving_speed)
    rho = speed_shrinkage(tracks, v_map, ts=base.ts)
    start = startup_rate(tracks, standing_speed=base.moving_speed)
    turns = turn_frequencies(tracks, graph, moving_speed=base.moving_speed)
    params = replace(
        base, map_speed=round(v_map, 3), speed_shrinkage=round(rho, 3), startup_rate=round(start["rate"], 4)
    )
    prep = _prepare(tracks, graph, config)
    priors = turns["priors"]
    chosen: dict[str, float] = {"graph_noise": 1.0, "free_cov_scale": 1.0}
    best_score = score_imm(params, graph, prep, turn_priors=priors)
    best = _objective(best_score, config)
    trace = [{"step": "start", "objective": best, **best_score}]
    steps = [(p, k) for p in range(config.passes) for k in config.candidates]
    for pass_no, key in tqdm(steps, desc=f"fit imm {name}", disable=not progress, leave=False):
        for value in config.candidates[key]:
            if chosen.get(key, getattr(params, key, None)) == value:
                continue
            cand = _apply(params, key, value, base)
            sc = score_imm(cand, graph, prep, turn_priors=priors)
            obj = _objective(sc, config)
            trace.append({"step": f"pass {pass_no + 1}: {key}={value}", "objective": obj, **sc})
            if obj < best - 1e-6:
                best, best_score, params = obj, sc, cand
                if key in chosen:
                    chosen[key] = value
    provenance = {
        "fitted_on": sorted({t.dataset for t in tracks}),
        "map": graph.name,
        "clips": sorted({t.clip for t in tracks}),
        "n_tracks": len(tracks),
        "n_start_points": len(prep.sp),
        "date": _dt.date.today().isoformat(),
        "criterion": (
            f"min mean mixture NLL over horizons {list(config.horizons_s)} s + "
            f"{config.coverage_penalty} x shortfall of training "
            f"{config.confidence:.0%} mixture coverage below "
            f"{config.target_coverage}"
        ),
        "closed_form": {"map_speed": v_map, "speed_shrinkage": rho, "startup": start},
        "scales": chosen,
        "objective": best,
        "train_nll": best_score["nll"],
        "train_coverage": best_score["coverage"],
        "train_mean_euclidean": best_score["mean_euclidean"],
        "config": asdict(config) | {"candidates": {k: list(v) for k, v in config.candidates.items()}},
    }
    return IMMFit(params, turns, provenance, trace)


# ---------------------------------------------------------------------------- cross-validation
def cross_validate_imm(
    tracks: Sequence[Track],
    graph: WalkGraph,
    *,
    n_folds: int = 4,
    config: IMMFitConfig | None = None,
    eval_config: EvaluationConfig | None = None,
    baselines: dict | None = None,
    n_jobs: int = 1,
    progress: bool = True,
    executor: TaskExecutor | None = None,
) -> dict[str, Any]:
    """Clip-wise cross-validation: fit on the other folds' clips, predict the held-out clips.

    The folds are fitted by :func:`~prediction.evaluation.identification.fit_folds`: in this
    process, on ``n_jobs`` processes, or on ``executor`` (a
    :class:`~prediction.parallel.TaskExecutor`, e.g. a Ray cluster's from
    ``scenarios.backends.map_executor("ray")``); the same fits wherever they run.

    ``baselines`` (name -> predictor, e.g. constant velocity) are scored on the same held-out
    start points. Returns ``{"rows": [...], "folds": [...]}`` with rows as
    :func:`~prediction.evaluation.runner.evaluate` gives them (every subset and mode), pooled
    over the folds.
    """
    from prediction.evaluation.identification import clip_folds, fit_folds

    config = config or IMMFitConfig()
    ecfg = eval_config or EvaluationConfig(
        horizons_s=tuple(float(h) for h in range(1, 11)), history_s=config.history_s
    )
    folds = clip_folds(tracks, n_folds)
    jobs = [
        ([t for t in tracks if t.clip not in held], graph, config, f"fold {i + 1}")
        for i, held in enumerate(folds)
    ]
    fits = fit_folds(fit_imm, jobs, n_jobs=n_jobs, progress=progress, executor=executor)
    parts: dict[str, list] = {}
    sps: list[StartPoints] = []
    trks: list[Track] = []
    fold_info: list[dict] = []
    for held, res in zip(folds, fits, strict=True):
        test = [t for t in tracks if t.clip in held]
        fold_info.append({"held_out": held, "params": res.params.to_dict(), "provenance": res.provenance})
        preds = {
            "imm": IMMPredictor(graph, res.params, turn_priors=res.turn_priors.get("priors", {})),
            **(baselines or {}),
        }
        sp = start_points(test, ecfg, graph)
        for name, pr in preds.items():
            parts.setdefault(name, []).append(collect(pr, test, sp, ecfg, graph, progress, name)[0])
        sps.append(StartPoints(sp.track + len(trks), sp.step, sp.states, sp.future_steps, sp.off_map))
        trks += test
    sp_all = StartPoints(
        *(
            np.concatenate([getattr(q, f) for q in sps])
            for f in ("track", "step", "states", "future_steps", "off_map")
        )
    )
    masks = {
        name: (
            np.ones(len(sp_all), bool) if f is None else np.array([bool(f(trks[j])) for j in sp_all.track])
        )
        for name, f in default_subsets(trks).items()
    }
    masks.update(start_subsets(sp_all, True))
    rows = []
    for name, cols in parts.items():
        merged = {mode: Collected.concat([c[mode] for c in cols]) for mode in cols[0]}
        for sub, mask in masks.items():
            rows += score_rows(name, merged, trks, sp_all, ecfg, subset=sub, mask=mask)
    return {"rows": rows, "folds": fold_info, "n_start_points": len(sp_all)}


def fit_imm_set(
    dataset: str = "dut",
    *,
    map_name: str | None = None,
    save: bool = False,
    root: str | None = None,
    config: IMMFitConfig | None = None,
    progress: bool = True,
) -> IMMFit:
    """Fit the IMM predictor on a whole dataset (``"dut"`` with ``dut_intersection``,
    ``"vru"`` with ``vru_intersection``) and optionally ship it as the set ``dataset``."""
    from prediction.evaluation.datasets import load_dataset
    from prediction.imm.sets import save_imm_set
    from prediction.maps import get_map

    graph = get_map(map_name or f"{dataset}_intersection")
    res = fit_imm(load_dataset(dataset, root), graph, config=config, name=dataset, progress=progress)
    if save:
        save_imm_set(
            dataset,
            res.params,
            provenance=res.provenance,
            turn_priors={"map": res.turn_priors["map"], "priors": res.turn_priors["priors"]},
        )
    return res
