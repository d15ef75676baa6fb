"""Means and covariances of the map-free modes, start-up timing (all vectorised over pedestrians).

* Free walking: constant velocity with white-noise acceleration (the same moments as
  :class:`~prediction.baselines.constant_velocity.ConstantVelocityPredictor`).
* Standing: the position stays, its variance grows linearly (``stand_diffusion``).
* Start-up: a standing pedestrian starts at a random time with rate ``lambda``; start times
  are binned (``startup_bin``), each bin gives a branch that stands until the bin's middle
  and then walks along a strip at the map's speed (people reach walking speed within about a
  second), with the along-track variance of a start time spread over the bin.
(The heading-consistent start of the graph mode is the LQR's own option:
:func:`prediction.lqr.heading_consistent_states`.)
"""

from __future__ import annotations

import math

import numpy as np

from prediction._kernel import HAVE_NUMBA, njit
from prediction.imm.params import IMMParams


def free_moments(
    states: np.ndarray,
    cov0: np.ndarray,
    accel_noise: float | np.ndarray,
    ts: float,
    horizon: int,
    *,
    backend: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """Constant-velocity means ``(m, H+1, 4)`` and covariances ``(m, H+1, 4, 4)``.

    Parameters
    ----------
    states : ndarray (m, 4)
        ``[x, y, v, theta]`` [m, m, m/s, rad].
    cov0 : ndarray (m, 4, 4)
        Covariance of each state.
    accel_noise : float or ndarray (m,)
        White-noise acceleration intensity per axis [m^2/s^3] (per pedestrian).
    backend : {"auto", "numpy", "numba"}
        The compiled loop (numba, when installed) or numpy; the same result.
    """
    m = len(states)
    q_rows = np.ascontiguousarray(np.broadcast_to(np.asarray(accel_noise, float), (m,)))
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        return _free_kernel(
            np.ascontiguousarray(states, dtype=float),
            np.ascontiguousarray(cov0, dtype=float),
            q_rows,
            float(ts),
            int(horizon),
        )
    t = ts * np.arange(horizon + 1)
    v, th = states[:, 2], states[:, 3]
    c, s = np.cos(th), np.sin(th)
    means = np.empty((m, horizon + 1, 4))
    means[:, :, 0] = states[:, None, 0] + t * (v * c)[:, None]
    means[:, :, 1] = states[:, None, 1] + t * (v * s)[:, None]
    means[:, :, 2] = v[:, None]
    means[:, :, 3] = th[:, None]
    J = np.stack([np.stack([c, -v * s], -1), np.stack([s, v * c], -1)], -2)  # d vel/d(v, th)
    JT = np.swapaxes(J, 1, 2)
    Ppp = cov0[:, :2, :2]
    Ppv = cov0[:, :2, 2:] @ JT
    Pvv = J @ cov0[:, 2:, 2:] @ JT
    speed = np.maximum(np.abs(v), 0.1)  # below 0.1 m/s the heading is undetermined
    Jinv = np.stack([np.stack([c, s], -1), np.stack([-s / speed, c / speed], -1)], -2)
    JinvT = np.swapaxes(Jinv, 1, 2)
    # every block is a polynomial in t with per-pedestrian 2x2 coefficients
    t1, t2, t3 = (t[None, :, None, None] ** k for k in (1, 2, 3))
    eye = np.eye(2)
    q = q_rows[:, None, None, None]
    covs = np.empty((m, horizon + 1, 4, 4))
    covs[..., :2, :2] = (
        Ppp[:, None] + t1 * (Ppv + np.swapaxes(Ppv, 1, 2))[:, None] + t2 * Pvv[:, None] + (q / 3) * t3 * eye
    )
    covs[..., :2, 2:] = (Ppv @ JinvT)[:, None] + t1 * (Pvv @ JinvT)[:, None] + (q / 2) * t2 * JinvT[:, None]
    covs[..., 2:, :2] = np.swapaxes(covs[..., :2, 2:], -1, -2)
    covs[..., 2:, 2:] = (Jinv @ Pvv @ JinvT)[:, None] + q * t1 * (Jinv @ JinvT)[:, None]
    return means, 0.5 * (covs + np.swapaxes(covs, -1, -2))


@njit(cache=True, fastmath=False)
def _free_kernel(states, cov0, q, ts, horizon):  # pragma: no cover - compiled
    """:func:`free_moments` as scalar loops (same maths: 2x2 blocks polynomial in t)."""
    m = states.shape[0]
    S = horizon + 1
    means = np.empty((m, S, 4))
    covs = np.empty((m, S, 4, 4))
    for i in range(m):
        v, th = states[i, 2], states[i, 3]
        c, s = math.cos(th), math.sin(th)
        J = np.array([[c, -v * s], [s, v * c]])
        sp = max(abs(v), 0.1)
        Ji = np.array([[c, s], [-s / sp, c / sp]])
        JT, JiT = np.ascontiguousarray(J.T), np.ascontiguousarray(Ji.T)
        Ppp = cov0[i, :2, :2].copy()
        Ppv = np.ascontiguousarray(cov0[i, :2, 2:]) @ JT
        Pvv = J @ np.ascontiguousarray(cov0[i, 2:, 2:]) @ JT
        PpvJ = Ppv @ JiT
        PvvJ = Pvv @ JiT
        JPJ = Ji @ Pvv @ JiT
        JJ = Ji @ JiT
        for k in range(S):
            t = ts * k
            means[i, k, 0] = states[i, 0] + t * v * c
            means[i, k, 1] = states[i, 1] + t * v * s
            means[i, k, 2] = v
            means[i, k, 3] = th
            for a in range(2):
                for b in range(2):
                    eye = 1.0 if a == b else 0.0
                    covs[i, k, a, b] = (
                        Ppp[a, b] + t * (Ppv[a, b] + Ppv[b, a]) + t * t * Pvv[a, b] + q[i] / 3.0 * t**3 * eye
                    )
                    covs[i, k, a, 2 + b] = PpvJ[a, b] + t * PvvJ[a, b] + q[i] / 2.0 * t * t * Ji[b, a]
                    covs[i, k, 2 + a, 2 + b] = JPJ[a, b] + q[i] * t * JJ[a, b]
            for a in range(2):
                for b in range(2):
                    covs[i, k, 2 + b, a] = covs[i, k, a, 2 + b]
            for a in range(4):
                for b in range(a + 1, 4):
                    sym = 0.5 * (covs[i, k, a, b] + covs[i, k, b, a])
                    covs[i, k, a, b] = sym
                    covs[i, k, b, a] = sym
    return means, covs


def stand_moments(states: np.ndarray, params: IMMParams, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Standing mode: means ``(m, H+1, 4)`` (position held, speed 0, heading held) and
    covariances ``(m, H+1, 4, 4)`` (position variance ``s0^2 + stand_diffusion * t``)."""
    m = len(states)
    t = params.ts * np.arange(horizon + 1)
    means = np.repeat(states[:, None, :], horizon + 1, axis=1).copy()
    means[:, :, 2] = 0.0
    covs = np.zeros((m, horizon + 1, 4, 4))
    var = params.stand_initial_std**2 + params.stand_diffusion * t
    covs[:, :, 0, 0] = covs[:, :, 1, 1] = var
    covs[:, :, 2, 2] = params.stand_velocity_noise**2
    covs[:, :, 3, 3] = (math.pi / 2) ** 2
    return means, covs


def startup_schedule(params: IMMParams, horizon: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Start-up branches of a standing pedestrian within ``horizon`` steps.

    Returns
    -------
    onset_steps : ndarray (j,) int
        Step at which each start-up branch starts walking at the map's speed: the middle of
        its bin plus ``startup_lag`` (the time a walker needs to reach walking speed, folded
        into a later start at full speed).
    probabilities : ndarray (j,)
        ``P(start in bin j) = exp(-lambda t_j) - exp(-lambda t_{j+1})``.
    stay : float
        Probability of standing through the horizon (``1 - sum(probabilities)``): bins whose
        onset lies beyond the horizon stand within it, so they are merged into it.
    """
    lam, b = params.startup_rate, params.startup_bin
    if lam <= 0 or params.startup_bins == 0:
        return np.zeros(0, int), np.zeros(0), 1.0
    edges = b * np.arange(params.startup_bins + 1)
    prob = np.exp(-lam * edges[:-1]) - np.exp(-lam * edges[1:])
    onset = np.round((edges[:-1] + 0.5 * b + params.startup_lag) / params.ts).astype(int)
    keep = onset < horizon
    return onset[keep], prob[keep], float(1.0 - prob[keep].sum())


def delayed_start(
    stand_means: np.ndarray,
    stand_covs: np.ndarray,
    walk_means: np.ndarray,
    walk_covs: np.ndarray,
    onset: int,
    onset_spread_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A start-up branch: standing for ``onset`` steps, then the walk (computed from the start
    position at step 0) shifted to start there.

    The position variance gained while standing is added to the walk's covariance (a bound:
    the walk's feedback would shrink its lateral part), and so is the along-track variance of
    a start time spread uniformly over ``onset_spread_s`` seconds about the onset,
    ``(v onset_spread_s)^2 / 12`` along the walking direction.

    Parameters
    ----------
    stand_means, stand_covs : ndarray (H+1, 4), (H+1, 4, 4)
    walk_means, walk_covs : ndarray (H+1, 4), (H+1, 4, 4)
    onset : int
        ``0 <= onset <= H``.
    onset_spread_s : float
        Width of the start-time bin [s].
    """
    S = len(stand_means)
    means = np.empty_like(stand_means)
    covs = np.empty_like(stand_covs)
    means[:onset] = stand_means[:onset]
    covs[:onset] = stand_covs[:onset]
    walk = walk_means[: S - onset]
    means[onset:] = walk
    gained = np.zeros((4, 4))
    gained[:2, :2] = stand_covs[onset, :2, :2] - stand_covs[0, :2, :2]
    covs[onset:] = walk_covs[: S - onset] + gained
    if onset_spread_s > 0:
        u = np.column_stack([np.cos(walk[:, 3]), np.sin(walk[:, 3])])
        var = (walk[:, 2] * onset_spread_s) ** 2 / 12.0
        covs[onset:, :2, :2] += var[:, None, None] * u[:, :, None] * u[:, None, :]
    return means, covs
