"""Gaussian helpers: chi-square quantiles, covariance -> ellipse, shape matrices, coverage.

All functions are vectorised over leading axes and use the closed form of the 2x2 symmetric
eigen-decomposition (about 20x faster than ``numpy.linalg.eigh`` on small batches).
"""

from __future__ import annotations

import math

import numpy as np

from prediction.validation import check_probability


def chi2_quantile(p: float, dof: int = 2) -> float:
    """Quantile of the chi-square distribution.

    Parameters
    ----------
    p : float
        Probability in (0, 1).
    dof : int
        Degrees of freedom; 2 has the closed form ``-2 ln(1 - p)`` (9.2103 for p = 0.99).
    """
    p = check_probability("confidence", p)
    if dof == 2:
        return -2.0 * math.log1p(-p)
    from scipy.stats import chi2

    return float(chi2.ppf(p, dof))


def eig_sym2(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (descending) and major-axis angle of symmetric 2x2 matrices.

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)

    Returns
    -------
    eigenvalues : ndarray, shape (..., 2)
        ``[lambda_max, lambda_min]``.
    angle : ndarray, shape (...)
        Angle of the eigenvector of ``lambda_max`` w.r.t. the x axis [rad], in (-pi/2, pi/2].
    """
    a = cov[..., 0, 0]
    b = 0.5 * (cov[..., 0, 1] + cov[..., 1, 0])
    c = cov[..., 1, 1]
    mid = 0.5 * (a + c)
    rad = np.hypot(0.5 * (a - c), b)
    lam = np.stack([mid + rad, np.maximum(mid - rad, 0.0)], axis=-1)
    angle = 0.5 * np.arctan2(2.0 * b, a - c)
    return lam, angle


def ellipse_axes(cov: np.ndarray, confidence: float = 0.99) -> tuple[np.ndarray, np.ndarray]:
    """Semi-axes [m] and orientation [rad] of the ``confidence`` ellipse of 2-D Gaussians.

    The semi-axes are ``sqrt(chi2_2(p) * eigenvalues)``, major first.
    """
    k = chi2_quantile(confidence, 2)
    lam, angle = eig_sym2(cov)
    return np.sqrt(k * lam), angle


def inflate_axes(semi_axes: np.ndarray, radius: float | np.ndarray) -> np.ndarray:
    """Semi-axes of an ellipse that contains the Minkowski sum of an ellipse and a disc.

    Growing both semi-axes by the radius is *not* enough for elongated ellipses (it misses the
    offset curve near the ends of the major axis, by up to 20 % in scale for a 10:1 ellipse).
    For shape matrices ``Q1 = diag(a^2, b^2)`` and ``Q2 = r^2 I`` and any ``p > 0`` the sum is
    contained in ``(1 + 1/p) Q1 + (1 + p) Q2``; ``p = sqrt(tr Q1 / tr Q2)`` minimises the trace,
    and the bound is exact (``a + r``) for circles. Orientation is unchanged.

    Parameters
    ----------
    semi_axes : ndarray, shape (..., 2)
        Semi-axes ``[a, b]`` [m].
    radius : float or ndarray
        Disc radius ``r >= 0`` [m] (broadcast over the leading axes).
    """
    ax = np.asarray(semi_axes, dtype=float)
    r = np.asarray(radius, dtype=float)[..., None] if np.ndim(radius) else float(radius)
    r2 = np.square(r)
    tiny = r2 < 1e-24  # no disc (and no 0 * inf below)
    if np.all(tiny):
        return ax.copy()
    r2s = np.where(tiny, 1.0, r2)
    p = np.maximum(np.sqrt(np.sum(ax**2, axis=-1, keepdims=True) / (2.0 * r2s)), 1e-12)
    grown = np.sqrt((1.0 + 1.0 / p) * ax**2 + (1.0 + p) * r2s)
    return np.where(tiny, ax, grown)


def shape_matrix_from_axes(
    semi_axes: np.ndarray, angle: np.ndarray, inflate: float | np.ndarray = 0.0
) -> np.ndarray:
    """Shape matrices ``E`` with ``(z - c)^T E (z - c) <= 1`` inside the ellipse.

    Parameters
    ----------
    semi_axes : ndarray, shape (..., 2)
    angle : ndarray, shape (...)
    inflate : float
        A disc radius [m] (e.g. an ego disc): the result then contains the Minkowski sum of the
        ellipse and the disc (see :func:`inflate_axes`).
    """
    ax = (
        inflate_axes(semi_axes, inflate)
        if np.any(np.asarray(inflate) != 0)
        else np.asarray(semi_axes, dtype=float)
    )
    ax = np.maximum(ax, 1e-9)
    ca, sa = np.cos(angle), np.sin(angle)
    i1 = 1.0 / ax[..., 0] ** 2
    i2 = 1.0 / ax[..., 1] ** 2
    E = np.empty(ax.shape[:-1] + (2, 2))
    E[..., 0, 0] = i1 * ca * ca + i2 * sa * sa
    E[..., 1, 1] = i1 * sa * sa + i2 * ca * ca
    E[..., 0, 1] = E[..., 1, 0] = (i1 - i2) * ca * sa
    return E


def mahalanobis_sq(points: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances of 2-D points, vectorised over leading axes."""
    d = np.asarray(points, float) - np.asarray(means, float)
    a, b, c = covs[..., 0, 0], covs[..., 0, 1], covs[..., 1, 1]
    det = a * c - b * b
    return (c * d[..., 0] ** 2 - 2 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / det


def inside_ellipse(
    points: np.ndarray, means: np.ndarray, covs: np.ndarray, confidence: float = 0.99
) -> np.ndarray:
    """Boolean mask: is each point inside its ``confidence`` ellipse (coverage tests)."""
    return mahalanobis_sq(points, means, covs) <= chi2_quantile(confidence, 2)


def gaussian_nll(points: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Negative log-likelihood of 2-D points under Gaussians [nats]."""
    det = covs[..., 0, 0] * covs[..., 1, 1] - covs[..., 0, 1] ** 2
    return 0.5 * (mahalanobis_sq(points, means, covs) + np.log(det)) + math.log(2 * math.pi)
