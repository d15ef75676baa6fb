"""Parameter identification of the LQR model and the constant-velocity baseline (the paper's
stated future work), with clip-wise cross-validation.

What is fitted, on the training clips' start points (pruned predictions, horizons 1-5 s):

* LQR mean shaping: ``q/r`` (``r = 1``), ``v_ref`` and the switching distance ``d``, on a grid;
* LQR noise: ``W = s_pos * W_pos + s_vth * W_vth`` with ``W_pos`` the position part and
  ``W_vth`` the speed/heading part of the paper's ``W`` (initial covariance ``P_0 = W`` as in
  the predictor's default). Because the predicted covariances are linear in ``(W, P_0)``, one
  prediction pass per part gives the covariance for *every* ``(s_pos, s_vth)`` exactly, and a
  fine grid over the two scales is cheap.
* constant velocity: ``P = c * P_init + q * P_acc`` (initial-covariance scale ``c`` and white
  acceleration intensity ``q``), the same way.

Criterion ("likelihood with calibrated coverage"): among the noise scales whose training
coverage of the ``confidence`` ellipses is at least ``target_coverage`` at every fitting horizon,
the one of smallest mean negative log-likelihood; for the LQR, the grid point ``(q/r, v_ref, d)``
whose best scales give the smallest such NLL (if no scale is feasible: the largest worst-case
coverage). The parameters shipped as :func:`identified_params` (``"dut"``) were fitted on all 17
DUT clips by :func:`fit_dut` and are stored in ``identified_params.json``.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from prediction.baselines.constant_velocity import ConstantVelocityPredictor
from prediction.contract import Predictor
from prediction.errors import ParameterError
from prediction.evaluation.datasets import Track
from prediction.evaluation.metrics import gaussian_mixture_nll
from prediction.evaluation.runner import (
    Collected,
    EvaluationConfig,
    StartPoints,
    build_predictors,
    collect,
    measured_at,
    score_rows,
    start_points,
)
from prediction.gaussian import chi2_quantile, mahalanobis_sq
from prediction.graph import WalkGraph
from prediction.model import PAPER_W_DIAG, ModelParams
from prediction.parallel import TaskExecutor, local_executor, map_ordered

PARAMS_FILE = "identified_params.json"
DEFAULT_CV_INITIAL_COV = np.diag([0.05**2, 0.05**2, 0.1**2, math.radians(5.0) ** 2])
"""The constant-velocity predictor's default initial covariance."""


# ---------------------------------------------------------------------------- shipped sets
@dataclass(frozen=True, eq=False)
class IdentifiedSet:
    """A named, identified parameter set.

    Attributes
    ----------
    name : str
    params : ModelParams
        LQR parameters (``W`` identified, ``P_0 = W``).
    cv_accel_noise : float
        Constant-velocity white acceleration intensity [m^2/s^3].
    cv_initial_cov : ndarray (4, 4)
        Constant-velocity initial covariance.
    meta : dict
        Provenance (data, criterion, scales, training coverage).
    """

    name: str
    params: ModelParams
    cv_accel_noise: float
    cv_initial_cov: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def lqr_initial_cov(self) -> np.ndarray | None:
        """LQR initial covariance (None: the predictor's default, ``W``)."""
        return None

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        p = self.params
        return {
            "lqr": {
                "ts": p.ts,
                "q": p.q,
                "r": p.r,
                "W": np.asarray(p.W).tolist(),
                "switch_distance": p.switch_distance,
                "v_ref": p.v_ref,
            },
            "cv": {
                "accel_noise": self.cv_accel_noise,
                "initial_cov": np.asarray(self.cv_initial_cov).tolist(),
            },
            "meta": self.meta,
        }

    @staticmethod
    def from_dict(name: str, d: dict) -> IdentifiedSet:
        """Inverse of :meth:`to_dict`."""
        lq = d["lqr"]
        params = ModelParams(
            ts=lq["ts"],
            q=lq["q"],
            r=lq["r"],
            W=np.array(lq["W"]),
            switch_distance=lq["switch_distance"],
            v_ref=lq["v_ref"],
        )
        return IdentifiedSet(
            name, params, float(d["cv"]["accel_noise"]), np.array(d["cv"]["initial_cov"]), d.get("meta", {})
        )


def _sets_file() -> Path:
    return Path(str(resources.files("prediction.evaluation") / PARAMS_FILE))


def identified_set(name: str = "dut") -> IdentifiedSet:
    """The shipped parameter set ``name`` (LQR and constant velocity).

    Raises
    ------
    ParameterError
        Unknown name (the known ones are listed).
    """
    p = _sets_file()
    sets = json.loads(p.read_text()) if p.exists() else {}
    if name not in sets:
        raise ParameterError(f"no identified parameter set '{name}': known sets are {sorted(sets)} (in {p})")
    return IdentifiedSet.from_dict(name, sets[name])


def identified_params(name: str = "dut") -> ModelParams:
    """LQR :class:`ModelParams` identified on real data (``"dut"``: all 17 DUT clips)."""
    return identified_set(name).params


def save_identified_set(ident: IdentifiedSet, path: str | Path | None = None) -> Path:
    """Add or replace ``ident`` in the parameter-set JSON (default: the shipped file)."""
    p = Path(path) if path is not None else _sets_file()
    sets = json.loads(p.read_text()) if p.exists() else {}
    sets[ident.name] = ident.to_dict()
    p.write_text(json.dumps(sets, indent=2) + "\n")
    return p


# ---------------------------------------------------------------------------- fitting
@dataclass(frozen=True)
class IdentificationConfig:
    """Options of the fit.

    Attributes
    ----------
    horizons_s : tuple of float
        Fitting horizons [s].
    stride_s : float
        Start-point spacing on the training tracks [s].
    q_over_r, v_ref, switch_distance : tuple of float
        LQR grid (``r = 1``; ``v_ref`` [m/s]; ``d`` [m]).
    scales : tuple of float
        Candidate noise scales (both axes of the 2-D scale grid).
    target_coverage : float
        Required training coverage at every fitting horizon.
    confidence : float
        Ellipse probability.
    """

    horizons_s: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0)
    stride_s: float = 1.0
    q_over_r: tuple[float, ...] = (0.0001, 0.0003, 0.001, 0.003, 0.01)
    v_ref: tuple[float, ...] = (1.0, 1.1, 1.2)
    switch_distance: tuple[float, ...] = (0.5, 1.5)
    scales: tuple[float, ...] = tuple(float(x) for x in np.geomspace(0.01, 300.0, 16))
    target_coverage: float = 0.99
    confidence: float = 0.99

    def eval_config(self) -> EvaluationConfig:
        """The runner configuration of the fitting passes (pruned mode only)."""
        return EvaluationConfig(
            horizons_s=self.horizons_s, stride_s=self.stride_s, modes=("pruned",), confidence=self.confidence
        )


@dataclass(frozen=True)
class ScaleFit:
    """Best noise scales of one mean model: ``(a, b)`` multiply the two covariance parts."""

    a: float
    b: float
    nll: float
    coverage: tuple[float, ...]
    feasible: bool


def fit_scales(
    part_a: Collected,
    part_b: Collected,
    measured: list[np.ndarray],
    valid: list[np.ndarray],
    scales: Sequence[float],
    *,
    target_coverage: float = 0.99,
    confidence: float = 0.99,
    refine: int = 1,
) -> ScaleFit:
    """Grid search of ``P = a * P_a + b * P_b`` (same means and weights in both parts), then
    ``refine`` finer 9 x 9 grids spanning one coarse step around the best point.

    Parameters
    ----------
    part_a, part_b : Collected
        Collections with identical means/weights, covariances of the two parts.
    measured : list of (m, 2) arrays
        Measured positions per fitting horizon (rows with ``valid`` False ignored).
    valid : list of (m,) bool arrays
    """
    sc = np.asarray(scales, float)
    best = _scale_grid(part_a, part_b, measured, valid, sc, sc, target_coverage, confidence)
    step = float(np.exp(np.diff(np.log(sc)).mean())) if len(sc) > 1 else 2.0
    for _ in range(refine):
        fa = np.geomspace(best.a / step, best.a * step, 9)
        fb = np.geomspace(best.b / step, best.b * step, 9)
        best = _scale_grid(part_a, part_b, measured, valid, fa, fb, target_coverage, confidence)
        step = step**0.25
    return best


def _scale_grid(
    part_a: Collected,
    part_b: Collected,
    measured: list[np.ndarray],
    valid: list[np.ndarray],
    sa: np.ndarray,
    sb: np.ndarray,
    target_coverage: float,
    confidence: float,
) -> ScaleFit:
    k = chi2_quantile(confidence, 2)
    nb = max(1, int((part_a.weights > 0).sum(axis=1).max()))
    w = part_a.weights[:, :nb]
    A, B = np.meshgrid(sa, sb, indexing="ij")
    nll_sum = np.zeros(A.shape)
    cov_min = np.ones(A.shape)
    covs_h = []
    for h, (z, ok) in enumerate(zip(measured, valid, strict=True)):
        mu = part_a.means[ok, h, :nb]
        Pa = part_a.covs[ok, h, :nb]
        Pb = part_b.covs[ok, h, :nb]
        wh = w[ok]
        cov_grid = np.empty(A.shape)
        for i, j in itertools.product(range(len(sa)), range(len(sb))):
            P = A[i, j] * Pa + B[i, j] * Pb + 1e-9 * np.eye(2)
            m2 = mahalanobis_sq(z[ok][:, None, :], mu, P)
            m2 = np.where(wh > 0, m2, np.inf)
            cov_grid[i, j] = (m2.min(axis=1) <= k).mean()
            nll_sum[i, j] += gaussian_mixture_nll(z[ok], mu, P, wh).mean()
        cov_min = np.minimum(cov_min, cov_grid)
        covs_h.append(cov_grid)
    nll = nll_sum / len(measured)
    feasible = cov_min >= target_coverage
    if feasible.any():
        score = np.where(feasible, nll, np.inf)
    else:
        score = -cov_min + 1e-6 * nll
    bi, bj = np.unravel_index(int(np.argmin(score)), score.shape)
    return ScaleFit(
        float(A[bi, bj]),
        float(B[bi, bj]),
        float(nll[bi, bj]),
        tuple(float(c[bi, bj]) for c in covs_h),
        bool(feasible[bi, bj]),
    )


def _measured(
    tracks: Sequence[Track], sp: StartPoints, cfg: EvaluationConfig
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    zs, oks = [], []
    for k in cfg.horizon_steps:
        z = measured_at(tracks, sp, int(k))
        oks.append(np.isfinite(z).all(axis=1))
        zs.append(np.nan_to_num(z))
    return zs, oks


def _w_parts(scale_pos: float = 1.0, scale_vth: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    d = np.array(PAPER_W_DIAG)
    return np.diag([d[0], d[1], 0.0, 0.0]) * scale_pos, np.diag([0.0, 0.0, d[2], d[3]]) * scale_vth


def _lqr_parts(
    graph: WalkGraph,
    tracks: Sequence[Track],
    sp: StartPoints,
    cfg: EvaluationConfig,
    q: float,
    v_ref: float,
    d: float,
) -> tuple[Collected, Collected]:
    Wp, Wv = _w_parts()
    out = []
    for W in (Wp, Wv):
        params = ModelParams(ts=cfg.ts, q=q, r=1.0, W=W, switch_distance=d, v_ref=v_ref)
        pred = build_predictors(["lqr"], graph, ts=cfg.ts, params=params)["lqr"]
        col, _ = collect(pred, tracks, sp, cfg, graph, False)
        out.append(col["pruned"])
    return out[0], out[1]


def _cv_parts(tracks: Sequence[Track], sp: StartPoints, cfg: EvaluationConfig) -> tuple[Collected, Collected]:
    """The two covariance parts of the constant-velocity prediction: the initial covariance
    alone (no acceleration noise) and a unit acceleration noise alone."""
    a = _cv(cfg.ts, 0.0, DEFAULT_CV_INITIAL_COV)
    b = _cv(cfg.ts, 1.0, np.zeros((4, 4)))
    return collect(a, tracks, sp, cfg, None, False)[0]["pruned"], collect(b, tracks, sp, cfg, None, False)[0][
        "pruned"
    ]


def _cv(ts: float, accel_noise: float, initial_cov: np.ndarray) -> ConstantVelocityPredictor:
    """The registry's ``cv`` with these options."""
    cv = build_predictors(["cv"], None, ts=ts, cv_accel_noise=accel_noise, cv_initial_cov=initial_cov)["cv"]
    assert isinstance(cv, ConstantVelocityPredictor)
    return cv


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit`: the identified set and the LQR grid's scores."""

    ident: IdentifiedSet
    grid: list[dict]


def fit(
    tracks: Sequence[Track],
    graph: WalkGraph,
    *,
    config: IdentificationConfig | None = None,
    name: str = "fit",
    progress: bool = True,
) -> FitResult:
    """Identify LQR and constant-velocity parameters on ``tracks`` (see module docstring)."""
    from tqdm.auto import tqdm

    config = config or IdentificationConfig()
    cfg = config.eval_config()
    sp = start_points(tracks, cfg, graph)
    zs, oks = _measured(tracks, sp, cfg)
    grid = []
    best: tuple | None = None
    combos = list(itertools.product(config.q_over_r, config.v_ref, config.switch_distance))
    for q, v, d in tqdm(combos, desc=f"identify {name}", disable=not progress, leave=False):
        pa, pb = _lqr_parts(graph, tracks, sp, cfg, q, v, d)
        sf = fit_scales(
            pa,
            pb,
            zs,
            oks,
            config.scales,
            target_coverage=config.target_coverage,
            confidence=config.confidence,
        )
        grid.append(_grid_row(q, v, d, sf, _merged_error(pa, zs, oks)))
        key = (not sf.feasible, sf.nll if sf.feasible else -min(sf.coverage))
        if best is None or key < best[0]:
            best = (key, q, v, d, sf)
    assert best is not None
    _, q, v, d, sf = best
    Wp, Wv = _w_parts(sf.a, sf.b)
    params = ModelParams(q=q, r=1.0, W=Wp + Wv, switch_distance=d, v_ref=v)
    ca, cb = _cv_parts(tracks, sp, cfg)
    cvf = fit_scales(
        ca, cb, zs, oks, config.scales, target_coverage=config.target_coverage, confidence=config.confidence
    )
    meta = _fit_meta(tracks, sp, config, sf, cvf)
    return FitResult(IdentifiedSet(name, params, cvf.b, DEFAULT_CV_INITIAL_COV * cvf.a, meta=meta), grid)


def _merged_error(pa: Collected, zs: list[np.ndarray], oks: list[np.ndarray]) -> float:
    """Mean Euclidean error [m] of the weight-merged mean over the horizons."""
    merged_err = []
    for h, (z, ok) in enumerate(zip(zs, oks, strict=True)):
        mu = np.einsum("nb,nbj->nj", pa.weights[ok], pa.means[ok, h])
        merged_err.append(float(np.hypot(*(z[ok] - mu).T).mean()))
    return float(np.mean(merged_err))


def _grid_row(q: float, v: float, d: float, sf: ScaleFit, mean_euclidean: float) -> dict:
    """One row of the LQR grid's scores."""
    return {
        "q_over_r": q,
        "v_ref": v,
        "switch_distance": d,
        "s_pos": sf.a,
        "s_vth": sf.b,
        "nll": sf.nll,
        "min_coverage": min(sf.coverage),
        "feasible": sf.feasible,
        "mean_euclidean": mean_euclidean,
    }


def _fit_meta(
    tracks: Sequence[Track], sp: StartPoints, config: IdentificationConfig, sf: ScaleFit, cvf: ScaleFit
) -> dict:
    """What an identified set records of its fit: data, criterion, both fits, the config."""
    return {
        "n_tracks": len(tracks),
        "n_start_points": len(sp),
        "clips": sorted({t.clip for t in tracks}),
        "criterion": f"min mean NLL s.t. {config.confidence:.0%} coverage >= "
        f"{config.target_coverage} at horizons {list(config.horizons_s)} s "
        "(pruned, training start points)",
        "lqr": {
            "s_pos": sf.a,
            "s_vth": sf.b,
            "nll": sf.nll,
            "train_coverage": list(sf.coverage),
            "feasible": sf.feasible,
        },
        "cv": {
            "initial_cov_scale": cvf.a,
            "accel_noise": cvf.b,
            "nll": cvf.nll,
            "train_coverage": list(cvf.coverage),
            "feasible": cvf.feasible,
        },
        "config": asdict(config) | {"scales": [min(config.scales), max(config.scales), len(config.scales)]},
    }


def fit_constant_velocity(
    tracks: Sequence[Track], *, config: IdentificationConfig | None = None
) -> ConstantVelocityPredictor:
    """The constant-velocity baseline with its noise identified on ``tracks`` alone (the same
    criterion as :func:`fit`: smallest mean NLL with calibrated training coverage)."""
    config = config or IdentificationConfig()
    cfg = config.eval_config()
    sp = start_points(tracks, cfg, None)
    zs, oks = _measured(tracks, sp, cfg)
    ca, cb = _cv_parts(tracks, sp, cfg)
    f = fit_scales(
        ca, cb, zs, oks, config.scales, target_coverage=config.target_coverage, confidence=config.confidence
    )
    return _cv(cfg.ts, f.b, DEFAULT_CV_INITIAL_COV * f.a)


# ---------------------------------------------------------------------------- cross-validation
def clip_folds(tracks: Sequence[Track], n_folds: int = 4) -> list[list[str]]:
    """Clips split into ``n_folds`` folds, round robin over the sorted clip names."""
    clips = sorted({t.clip for t in tracks})
    if n_folds < 2 or n_folds > len(clips):
        raise ParameterError(f"n_folds must lie in [2, {len(clips)}] (number of clips), got {n_folds}")
    return [clips[i::n_folds] for i in range(n_folds)]


@dataclass
class CrossValidation:
    """Held-out scores before and after identification, pooled over the folds.

    Attributes
    ----------
    rows : list of dict
        Result rows (as :class:`~prediction.evaluation.runner.EvaluationResult`), predictors
        ``lqr (paper)``, ``lqr (identified)``, ``cv (default)``, ``cv (identified)``.
    folds : list of dict
        Per fold: held-out clips and the identified parameters.
    """

    rows: list[dict]
    folds: list[dict]
    config: EvaluationConfig

    def to_markdown(
        self,
        *,
        subset: str = "all",
        mode: str = "pruned",
        metrics: Sequence[str] = ("mean_euclidean", "l2", "nll", "coverage", "delta_f", "delta_lambda"),
    ) -> str:
        """Before/after table: one row per horizon, one column group per predictor."""
        rows = [r for r in self.rows if r["subset"] == subset and r["mode"] == mode]
        names = list(dict.fromkeys(r["predictor"] for r in rows))
        hs = sorted({r["horizon_s"] for r in rows})
        head = ["tau [s]", "n"] + [f"{m}: {n}" for m in metrics for n in names]
        lines = [
            f"**held-out clips, {mode}, subset {subset}**",
            "",
            "| " + " | ".join(head) + " |",
            "|" + "---|" * len(head),
        ]
        for h in hs:
            by = {r["predictor"]: r for r in rows if r["horizon_s"] == h}
            vals = [f"{h:g}", str(next(iter(by.values()))["n"])]
            for m in metrics:
                vals += [f"{by[n][m]:.3g}" if n in by else "" for n in names]
            lines.append("| " + " | ".join(vals) + " |")
        return "\n".join(lines)


def fit_folds(
    fit_fn: Callable[..., Any],
    jobs: Sequence[tuple],
    *,
    n_jobs: int = 1,
    progress: bool = True,
    executor: TaskExecutor | None = None,
) -> list:
    """``fit_fn(train, graph, config=..., name=..., progress=...)`` for every job
    ``(train, graph, config, name)``, in job order.

    One task per job; the distinct tracks and graphs of all jobs (the folds' training sets
    overlap) are the executor's shared data, sent to each worker once, and each task receives
    the indices of its own. The fits are the same wherever they run.

    Parameters
    ----------
    fit_fn : callable
        A module-level function when the fits run elsewhere (``n_jobs > 1``, another executor).
    jobs : sequence of tuple
        ``(train tracks, walk graph, config, name)``.
    n_jobs : int
        Without ``executor``: 1 fits here (with progress bars), more on that many worker
        processes of this machine (:func:`prediction.parallel.local_executor`).
    progress : bool
        Progress bars (only when the executor runs the fits in this process).
    executor : TaskExecutor, optional
        Where the fits run (:class:`prediction.parallel.TaskExecutor`), e.g. a Ray cluster's:
        ``scenarios.backends.map_executor("ray", address="auto")``.
    """
    runner = executor if executor is not None else local_executor(n_jobs)
    shared, items = _shared_jobs(fit_fn, jobs, progress=progress and runner.serial)
    return map_ordered(runner, _fit_shared, items, shared=shared)


def _shared_jobs(
    fit_fn: Callable[..., Any], jobs: Sequence[tuple], *, progress: bool
) -> tuple[dict[str, list], list[tuple]]:
    """The distinct tracks and graphs of ``jobs`` (shared once) and one small item per job:
    ``(fit_fn, track indices, graph index, config, name, progress)``."""
    tracks: dict[int, int] = {}
    graphs: dict[int, int] = {}
    shared: dict[str, list] = {"tracks": [], "graphs": []}
    items = []
    for train, graph, config, name in jobs:
        idx = []
        for t in train:
            if id(t) not in tracks:
                tracks[id(t)] = len(shared["tracks"])
                shared["tracks"].append(t)
            idx.append(tracks[id(t)])
        if id(graph) not in graphs:
            graphs[id(graph)] = len(shared["graphs"])
            shared["graphs"].append(graph)
        items.append((fit_fn, idx, graphs[id(graph)], config, name, progress))
    return shared, items


def _fit_shared(item: tuple, shared: dict[str, list]) -> Any:
    """Task body of :func:`fit_folds`: one job's fit on the shared tracks and graphs."""
    fit_fn, idx, g, config, name, progress = item
    train = [shared["tracks"][i] for i in idx]
    return fit_fn(train, shared["graphs"][g], config=config, name=name, progress=progress)


def cross_validate(
    tracks: Sequence[Track],
    graph: WalkGraph,
    *,
    n_folds: int = 4,
    config: IdentificationConfig | None = None,
    eval_config: EvaluationConfig | None = None,
    progress: bool = True,
    n_jobs: int = 1,
    executor: TaskExecutor | None = None,
) -> CrossValidation:
    """Clip-wise ``n_folds`` cross-validation: fit on the other folds' clips, score the
    held-out clips with the paper's / default and the identified parameters.

    The folds are fitted by :func:`fit_folds` (here, on ``n_jobs`` processes, or on
    ``executor``, e.g. a Ray cluster's); the predictors are built by name from the registry
    (:func:`~prediction.evaluation.runner.build_predictors`: ``lqr`` and ``cv``, with the
    default and with the identified options). The scores do not depend on where the folds
    were fitted.
    """
    from prediction.evaluation.runner import default_subsets

    config = config or IdentificationConfig()
    ecfg = eval_config or EvaluationConfig(horizons_s=tuple(float(h) for h in range(1, 11)))
    folds = clip_folds(tracks, n_folds)
    jobs = [
        ([t for t in tracks if t.clip not in held], graph, config, f"fold {i + 1}/{n_folds}")
        for i, held in enumerate(folds)
    ]
    fits = fit_folds(fit, jobs, n_jobs=n_jobs, progress=progress, executor=executor)
    parts: dict[str, list] = {}
    sps: list[StartPoints] = []
    trks: list[Track] = []
    fold_info: list[dict] = []
    for i, (held, res) in enumerate(zip(folds, fits, strict=True)):
        test = [t for t in tracks if t.clip in held]
        fold_info.append({"held_out": held, **res.ident.to_dict()})
        sp = start_points(test, ecfg, graph)
        for name, p in _fold_predictors(graph, res.ident, ecfg.ts).items():
            col, _ = collect(p, test, sp, ecfg, graph, progress, f"{name} fold {i + 1}")
            parts.setdefault(name, []).append(col)
        sps.append(StartPoints(sp.track + len(trks), sp.step, sp.states, sp.future_steps, sp.off_map))
        trks += test
    sp_all = StartPoints(
        *(
            np.concatenate([getattr(s, f) for s in sps])
            for f in ("track", "step", "states", "future_steps", "off_map")
        )
    )
    rows = []
    subsets = default_subsets(trks)
    for name, cols in parts.items():
        merged = {mode: Collected.concat([c[mode] for c in cols]) for mode in cols[0]}
        for sub, f in subsets.items():
            mask = (
                np.ones(len(sp_all), bool)
                if f is None
                else np.array([bool(f(trks[j])) for j in sp_all.track])
            )
            rows += score_rows(name, merged, trks, sp_all, ecfg, subset=sub, mask=mask)
    return CrossValidation(rows, fold_info, ecfg)


def _fold_predictors(graph: WalkGraph, ident: IdentifiedSet, ts: float) -> dict[str, Predictor]:
    """The four predictors a fold scores, from the registry: ``lqr`` and ``cv`` with the
    paper's / default options and with ``ident``'s (off-map start points from the nearest
    strip, as in the evaluation protocol)."""
    default = build_predictors(["lqr", "cv"], graph, ts=ts)
    fitted = build_predictors(
        ["lqr", "cv"],
        graph,
        ts=ts,
        params=ident.params,
        cv_accel_noise=ident.cv_accel_noise,
        cv_initial_cov=ident.cv_initial_cov,
    )
    return {
        "lqr (paper)": default["lqr"],
        "lqr (identified)": fitted["lqr"],
        "cv (default)": default["cv"],
        "cv (identified)": fitted["cv"],
    }


def fit_dut(
    root: str | Path | None = None,
    *,
    save: bool = False,
    config: IdentificationConfig | None = None,
    progress: bool = True,
) -> FitResult:
    """Fit the ``"dut"`` set on all 17 DUT clips (and optionally ship it)."""
    from prediction.evaluation.datasets import load_dut
    from prediction.maps import get_map

    res = fit(load_dut(root), get_map("dut_intersection"), config=config, name="dut", progress=progress)
    if save:
        save_identified_set(res.ident)
    return res
