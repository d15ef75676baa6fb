"""Evaluation metrics: the paper's (Batkovic et al., ECC 2018, section IV, eqs. 6-10) and more.

Notation: for trajectory ``i`` and start time ``t``, the ``tau``-steps-ahead prediction has mean
position ``x_{t+tau}`` and position covariance ``P_i(t, tau)``; the measured position is
``x^meas_{t+tau}``.

* eq. 6, :func:`prediction_errors`: ``E_i(t, tau) = x^meas_{t+tau} - x_{t+tau}`` (signed, per axis).
* eq. 7, :func:`mean_error`: the signed errors averaged over all ``i`` and ``t``.
* eq. 8, :func:`l2_error`: ``sqrt(Ex_hat^2 + Ey_hat^2)``, the norm of the *mean signed error*
  (a bias measure: errors in opposite directions cancel). The mean Euclidean error
  (:func:`mean_euclidean_error`, the usual "displacement error") is reported next to it.
* :func:`measured_covariance`: the covariance of the errors ``E`` over all ``i, t`` (one 2x2
  matrix per horizon: "computed using E_x and E_y for all time steps t and trajectories i").
* eq. 9, :func:`delta_frobenius`: mean over ``i, t`` of ``||P^meas(tau) - P_i(t, tau)||_F``.
* eq. 10, :func:`delta_lambda`: mean over ``i, t`` of ``det P^meas(tau) - det P_i(t, tau)``
  (products of eigenvalues; negative = predicted covariances larger than measured).

Beyond the paper: ADE/FDE, Gaussian (mixture) negative log-likelihood and the coverage of the
``p`` confidence ellipses (fraction of measured positions inside).

Branching predictions are scored in three modes (:data:`MODES`):

* ``"pruned"``: the paper's; branches that take other turns than the measured track are dropped
  (:func:`prune_to_track`), the rest merged into their moment-matched Gaussian (usually one branch
  is left).
* ``"mixture"``: no pruning; mean and covariance of the weighted mixture of all branches; NLL is
  the mixture density's; coverage counts a point inside when it lies in *any* branch's ellipse
  (the region a planner that avoids every branch's ellipse keeps clear).
* ``"most_likely"``: no pruning; the branch of highest weight only.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from prediction.contract import Prediction
from prediction.gaussian import chi2_quantile, mahalanobis_sq
from prediction.graph import WalkGraph

MODES = ("pruned", "mixture", "most_likely")


# ---------------------------------------------------------------------------- the paper's
def prediction_errors(measured: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Eq. 6: signed errors ``measured - predicted`` [m], shape ``(..., 2)``."""
    return np.asarray(measured, float)[..., :2] - np.asarray(predicted, float)[..., :2]


def mean_error(errors: np.ndarray) -> np.ndarray:
    """Eq. 7: mean signed error ``[Ex_hat, Ey_hat]`` [m] over all samples, shape (2,)."""
    e = np.asarray(errors, float).reshape(-1, 2)
    return e.mean(axis=0)


def l2_error(errors: np.ndarray) -> float:
    """Eq. 8: ``sqrt(Ex_hat^2 + Ey_hat^2)`` [m], the norm of the mean signed error."""
    return float(np.hypot(*mean_error(errors)))


def measured_covariance(errors: np.ndarray) -> np.ndarray:
    """Covariance [m^2] of the errors over all samples (mean-centred, ``ddof=1``), (2, 2)."""
    e = np.asarray(errors, float).reshape(-1, 2)
    if len(e) < 2:
        return np.full((2, 2), np.nan)
    return np.cov(e, rowvar=False, ddof=1)


def delta_frobenius(errors: np.ndarray, predicted_covs: np.ndarray) -> float:
    """Eq. 9: mean Frobenius norm [m^2] of ``P^meas - P_i`` over the samples.

    Parameters
    ----------
    errors : ndarray (n, 2)
        Eq. 6 errors of the ``n`` samples of one horizon (they define ``P^meas``).
    predicted_covs : ndarray (n, 2, 2)
        Predicted position covariances of the same samples.
    """
    P = measured_covariance(errors)
    d = P[None] - np.asarray(predicted_covs, float)[..., :2, :2]
    return float(np.sqrt((d**2).sum(axis=(-2, -1))).mean())


def delta_lambda(errors: np.ndarray, predicted_covs: np.ndarray) -> float:
    """Eq. 10: mean of ``det P^meas - det P_i`` [m^4] (product of eigenvalues) over samples."""
    P = measured_covariance(errors)
    C = np.asarray(predicted_covs, float)
    det_pred = C[..., 0, 0] * C[..., 1, 1] - C[..., 0, 1] * C[..., 1, 0]
    return float(np.linalg.det(P) - det_pred.mean())


# ---------------------------------------------------------------------------- beyond the paper
def mean_euclidean_error(errors: np.ndarray) -> float:
    """Mean Euclidean norm of the errors [m] (the displacement error at one horizon)."""
    e = np.asarray(errors, float).reshape(-1, 2)
    return float(np.hypot(e[:, 0], e[:, 1]).mean())


def ade_fde(measured: np.ndarray, predicted: np.ndarray) -> tuple[float, float]:
    """Average and final displacement error [m] of trajectories.

    Parameters
    ----------
    measured, predicted : ndarray (n, H, 2)
        Future positions (step 1..H). NaN rows in ``measured`` mark missing samples: the ADE
        of a trajectory averages its valid steps, its FDE is the error at its last valid step.
    """
    m = np.asarray(measured, float)
    d = np.hypot(*(m - np.asarray(predicted, float)).transpose(2, 0, 1))
    valid = np.isfinite(d)
    n_valid = valid.sum(axis=1)
    keep = n_valid > 0
    ade = np.where(valid, d, 0.0).sum(axis=1)[keep] / n_valid[keep]
    last = n_valid[keep] - 1
    fde = d[keep][np.arange(keep.sum()), last]
    return float(ade.mean()), float(fde.mean())


def gaussian_mixture_nll(
    points: np.ndarray, means: np.ndarray, covs: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """Negative log-likelihood [nats] of 2-D points under Gaussian mixtures.

    Parameters
    ----------
    points : (n, 2)
    means : (n, B, 2)
    covs : (n, B, 2, 2)
    weights : (n, B)
        Zero weights mark padding branches.
    """
    pts = np.asarray(points, float)[:, None, :]
    c = np.asarray(covs, float)
    det = c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] * c[..., 1, 0]
    det = np.where(weights > 0, det, 1.0)
    c_safe = np.where((weights > 0)[..., None, None], c, np.eye(2))
    logp = -0.5 * (mahalanobis_sq(pts, means, c_safe) + np.log(det)) - math.log(2 * math.pi)
    with np.errstate(divide="ignore"):
        logw = np.log(np.asarray(weights, float))
    z = logp + logw
    zmax = z.max(axis=1, keepdims=True)
    return -(zmax[:, 0] + np.log(np.exp(z - zmax).sum(axis=1)))


def coverage(
    points: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    confidence: float = 0.99,
    weights: np.ndarray | None = None,
) -> float:
    """Fraction of points inside their ``confidence`` ellipse (chi2, 2 dof).

    With ``means (n, B, 2)``, ``covs (n, B, 2, 2)`` and ``weights (n, B)`` a point counts as
    inside when it lies in the ellipse of any branch of positive weight.
    """
    k = chi2_quantile(confidence, 2)
    pts = np.asarray(points, float)
    means = np.asarray(means, float)
    if means.ndim == 2:
        return float((mahalanobis_sq(pts, means, covs) <= k).mean())
    inside = mahalanobis_sq(pts[:, None, :], means, covs) <= k
    if weights is not None:
        inside &= np.asarray(weights) > 0
    return float(inside.any(axis=1).mean())


# ---------------------------------------------------------------------------- pruning
def strip_distances(graph: WalkGraph, points: np.ndarray) -> np.ndarray:
    """Distance [m] of every point to every edge's strip (0 inside), shape (n, E)."""
    arr = graph.arrays()
    d = np.asarray(points, float)[:, None, :2] - arr["p0"][None]
    along = np.einsum("nej,ej->ne", d, arr["direction"])
    lateral = arr["direction"][:, 0] * d[..., 1] - arr["direction"][:, 1] * d[..., 0]
    hw, L = arr["half_width"], arr["length"]
    da = np.maximum(0.0, np.maximum(-hw - along, along - L - hw))
    dl = np.maximum(0.0, np.abs(lateral) - hw)
    return np.hypot(da, dl)


def prune_to_track(
    prediction: Prediction, future: np.ndarray, graph: WalkGraph | None = None, *, tolerance: float = 0.25
) -> Prediction:
    """The paper's pruning: drop the branches that take other turns than the measured track.

    Every branch gets a mismatch score, the mean over the measured future positions of the
    distance [m] to the union of the strips of the edges the branch follows (graph-based
    branches), or, for branches without graph edges (constant velocity; goal-based RL
    branches), the mean distance between the measured and the branch's mean positions at the
    same steps. The branches scoring within ``tolerance`` [m] of the best are kept, with
    renormalised weights (branches that differ only after the measured future are all kept).

    Parameters
    ----------
    future : ndarray (m, 2)
        Measured positions at steps ``1..m`` after the prediction start (NaN allowed).
    """
    if prediction.n_branches == 1:
        return prediction
    fut = np.asarray(future, float)[:, :2]
    fut_ok = np.isfinite(fut).all(axis=1)
    if not fut_ok.any():
        return prediction
    ids = set(graph.edge_ids) if graph is not None else set()
    if graph is not None and all(b.edges and set(b.edges) <= ids for b in prediction.branches):
        dist = strip_distances(graph, fut[fut_ok])
        cols = {e: i for i, e in enumerate(graph.edge_ids)}
        scores = np.array(
            [dist[:, [cols[e] for e in b.edges]].min(axis=1).mean() for b in prediction.branches]
        )
    else:
        m = min(len(fut), prediction.horizon)
        steps = np.arange(1, m + 1)[fut_ok[:m]]
        pos = prediction.means[:, steps, :2]
        scores = np.hypot(*(pos - fut[steps - 1][None]).transpose(2, 0, 1)).mean(axis=1)
    keep = scores <= scores.min() + tolerance
    if keep.all():
        return prediction
    kept = [b for b, k in zip(prediction.branches, keep, strict=True) if k]
    w = np.array([b.weight for b in kept], float)
    w = w / w.sum() if w.sum() > 0 else np.full(len(kept), 1.0 / len(kept))
    return Prediction(
        prediction.ts,
        prediction.horizon,
        tuple(replace(b, weight=float(wi)) for b, wi in zip(kept, w, strict=True)),
    )


# ---------------------------------------------------------------------------- per-horizon score
@dataclass(frozen=True)
class HorizonScore:
    """All metrics of one predictor, one mode and one horizon.

    Attributes
    ----------
    horizon_s : float
        Prediction horizon ``tau`` [s].
    n : int
        Number of (trajectory, start time) samples.
    mean_error_x, mean_error_y : float
        Eq. 7 [m].
    l2 : float
        Eq. 8 [m] (norm of the mean signed error).
    mean_euclidean : float
        Mean Euclidean error at ``tau`` [m] (= FDE over a horizon ``tau``).
    ade : float
        Mean over samples of the Euclidean error averaged over steps ``1..tau`` [m].
    delta_f : float
        Eq. 9 [m^2].
    delta_lambda : float
        Eq. 10 [m^4].
    nll : float
        Mean negative log-likelihood of the measured position [nats].
    coverage : float
        Fraction of measured positions inside the ``confidence`` ellipses.
    confidence : float
    """

    horizon_s: float
    n: int
    mean_error_x: float
    mean_error_y: float
    l2: float
    mean_euclidean: float
    ade: float
    delta_f: float
    delta_lambda: float
    nll: float
    coverage: float
    confidence: float = 0.99

    def as_dict(self) -> dict:
        """Plain dictionary (JSON/CSV rows)."""
        return asdict(self)


def score_horizon(
    measured: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    weights: np.ndarray,
    *,
    horizon_s: float,
    ade_errors: np.ndarray | None = None,
    confidence: float = 0.99,
    union_coverage: bool = False,
) -> HorizonScore:
    """Score the samples of one horizon.

    Parameters
    ----------
    measured : (n, 2)
        Measured positions at ``t + tau`` [m].
    means, covs, weights : (n, B, 2), (n, B, 2, 2), (n, B)
        Branch (or merged) Gaussians at ``t + tau``; zero weight marks padding.
    ade_errors : (n,), optional
        Per-sample Euclidean error averaged over steps ``1..tau`` (for the ADE column).
    union_coverage : bool
        Count coverage over the union of the branch ellipses (mixture mode); otherwise the
        moment-matched Gaussian is used (with one branch both agree).
    """
    w = np.asarray(weights, float)
    wn = w / w.sum(axis=1, keepdims=True)
    mean = np.einsum("nb,nbj->nj", wn, means)
    d = means - mean[:, None]
    cov = np.einsum("nb,nbij->nij", wn, covs) + np.einsum("nb,nbi,nbj->nij", wn, d, d)
    err = prediction_errors(measured, mean)
    me = mean_error(err)
    if union_coverage:
        cov_frac = coverage(measured, means, covs, confidence, weights=w)
    else:
        cov_frac = coverage(measured, mean, cov, confidence)
    return HorizonScore(
        horizon_s=float(horizon_s),
        n=int(len(err)),
        mean_error_x=float(me[0]),
        mean_error_y=float(me[1]),
        l2=l2_error(err),
        mean_euclidean=mean_euclidean_error(err),
        ade=float(np.mean(ade_errors)) if ade_errors is not None else float("nan"),
        delta_f=delta_frobenius(err, cov),
        delta_lambda=delta_lambda(err, cov),
        nll=float(gaussian_mixture_nll(measured, means, covs, wn).mean()),
        coverage=cov_frac,
        confidence=float(confidence),
    )
