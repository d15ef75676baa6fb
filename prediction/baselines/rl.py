"""Planning-based RL pedestrian predictor: the baseline of the paper's Section III (its ref. [17],
Karasev et al., "Intent-aware long-term prediction of pedestrian motion", ICRA 2016).

Offline, per goal: the map is rasterised into a semantic grid (:mod:`.grid`) and value iteration
(:mod:`.value_iteration`) gives the action values ``Q_g(s, a)`` of 24 heading actions; the
stochastic (Boltzmann) policy is ``pi_g(a | s) ∝ exp(alpha Q_g(s, a))`` with inverse temperature
``alpha`` (the paper used 20, 50, 100 and 1000). Value functions are cached on disk.

Online (:meth:`RLPredictor.predict`): ``n_samples`` trajectories per goal of a unicycle pedestrian
``[x, y, v, theta]`` are simulated, vectorised over samples and goals: at every step each sample
draws an action ``a ~ pi_g(. | cell)`` of the cell it is in, turns towards ``phi_a`` (first-order
heading response, time constant ``heading_time_constant``, turn rate at most ``max_turn_rate``),
relaxes its speed towards ``speed`` (time constant ``speed_time_constant``, random-walk noise
``speed_noise``) and moves ``ts v`` along its new heading; a sample entering a goal cell stops
there. Each goal gives one :class:`~prediction.contract.Branch` (``edges = (goal_name,)``) with
the sample mean and covariance of the state per step (heading: circular mean, wrapped deviations;
``cov_floor`` added to the diagonal so every covariance is positive definite) and the sampled
positions attached. This is the "naive" single-Gaussian summary of the paper: when a goal is
reached by two paths the covariance spans both (the paper's Fig. 5).

Branch weights are the goal posterior of a Bayesian filter over the observed history (the
particle filter of [17] with the goal as its discrete particle, which makes it exact): every
observed displacement, with heading ``psi`` starting in cell ``s``, has the likelihood
``(1 - eps) sum_a pi_g(a | s) vM(psi - phi_a; kappa) + eps U`` under goal ``g`` (a von Mises
kernel of concentration ``observation_kappa`` accounts for heading noise and the 15 deg action
grid; the uniform part of weight ``eps = outlier_prob`` bounds the evidence of one observation);
with
``goal_switch_prob > 0`` the goal may change between observations (an HMM forward recursion).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from prediction.baselines.grid import GridParams, SemanticGrid, rasterise
from prediction.baselines.value_iteration import (
    ValueFunction,
    ValueIterationParams,
    action_headings,
    default_cache_dir,
    q_values,
    value_iteration,
)
from prediction.contract import Branch, Prediction
from prediction.errors import InputError, ParameterError
from prediction.graph import DEFAULT_V_REF, WalkGraph
from prediction.validation import (
    check_finite,
    check_positive,
    check_psd,
    check_shape,
    check_state,
)


class _Default(enum.Enum):
    """Sentinel for a keyword left at its default (None has a meaning of its own)."""

    CACHE_DIR = "default cache folder"


@dataclass(frozen=True)
class RLParams:
    """Online parameters of the RL predictor.

    Attributes
    ----------
    ts : float
        Sampling time [s].
    alpha : float
        Inverse temperature of the Boltzmann policy [1 / reward unit] (paper: 20, 50, 100,
        1000); larger is closer to the greedy shortest path.
    n_samples : int
        Sampled trajectories per goal (paper: 100).
    speed : float or None
        Preferred walking speed [m/s] the samples relax to; None keeps the state's speed.
    speed_time_constant : float
        Time constant of the speed relaxation [s].
    speed_noise : float
        Standard deviation of the speed random walk [m/s per sqrt(s)].
    heading_time_constant : float
        Time constant of the heading response to the sampled action heading [s]; ``<= ts``
        turns onto it in one step.
    max_turn_rate : float
        Largest turn rate [rad/s].
    observation_kappa : float
        Von Mises concentration of an observed heading around the action heading [1/rad^2]
        (8 is a standard deviation of about 20 deg).
    outlier_prob : float
        Probability in [0, 1) that an observed heading is unrelated to the goal (uniform over
        the actions); bounds the evidence of a single observation.
    min_displacement : float
        Observed displacements shorter than this are ignored by the goal filter [m].
    use_heading : bool
        Also use the current state's heading as an observation (if ``v >= 0.2`` m/s).
    goal_switch_prob : float
        Probability in [0, 1) that the goal changes between two observations.
    min_branch_weight : float
        Goals whose posterior is below this are not sampled (weights renormalised); the most
        likely goal is always kept.
    cov_floor : float
        Added to the diagonal of every covariance (units of the state squared) so that the
        covariances are positive definite even where all samples coincide.
    """

    ts: float = 0.1
    alpha: float = 100.0
    n_samples: int = 100
    speed: float | None = DEFAULT_V_REF
    speed_time_constant: float = 1.0
    speed_noise: float = 0.05
    heading_time_constant: float = 0.2
    max_turn_rate: float = 2.0 * math.pi
    observation_kappa: float = 8.0
    outlier_prob: float = 0.05
    min_displacement: float = 0.02
    use_heading: bool = True
    goal_switch_prob: float = 0.0
    min_branch_weight: float = 0.0
    cov_floor: float = 1e-6

    def __post_init__(self) -> None:
        for name in (
            "ts",
            "alpha",
            "speed_time_constant",
            "heading_time_constant",
            "max_turn_rate",
            "cov_floor",
        ):
            check_positive(name, getattr(self, name))
        for name in ("speed_noise", "observation_kappa", "min_displacement", "min_branch_weight"):
            check_positive(name, getattr(self, name), allow_zero=True)
        if self.speed is not None:
            check_positive("speed", self.speed)
        n = self.n_samples
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
            raise ParameterError(f"n_samples must be an integer >= 2, got {n!r}")
        if not 0.0 <= float(self.outlier_prob) < 1.0:
            raise ParameterError(f"outlier_prob must lie in [0, 1), got {self.outlier_prob!r}")
        if not 0.0 <= float(self.goal_switch_prob) < 1.0:
            raise ParameterError(f"goal_switch_prob must lie in [0, 1), got {self.goal_switch_prob!r}")
        if self.min_branch_weight >= 1.0:
            raise ParameterError(f"min_branch_weight must be < 1, got {self.min_branch_weight!r}")


def arm_end_goals(graph: WalkGraph) -> dict[str, tuple[float, float]]:
    """The default goals: nodes with exactly one neighbouring node (the ends of the arms).

    Returns
    -------
    dict
        Node name -> ``(x, y)`` [m], in the graph's node order.
    """
    neighbours: dict[str, set[str]] = {n: set() for n in graph.nodes}
    for e in graph.edges.values():
        neighbours[e.start].add(e.end)
        neighbours[e.end].add(e.start)
    nodes = graph.nodes
    return {n: (nodes[n].x, nodes[n].y) for n, nb in neighbours.items() if len(nb) == 1}


class RLPredictor:
    """Planning-based RL predictor (paper's ref. [17]) with the :class:`Predictor` interface.

    Parameters
    ----------
    graph : WalkGraph
        Map to rasterise.
    goals : mapping name -> (x, y), optional
        Goal positions [m] (default: :func:`arm_end_goals`), e.g. ``{"g": (10, 3.5)}``.
    params : RLParams, optional
        Online parameters.
    ts : float, optional
        Sampling time [s]; overrides ``params.ts`` (as the other predictors take it).
    grid_params : GridParams, optional
        Grid resolution and rewards (default: the paper's, 0.2 m, -3/-1/-1/0).
    vi_params : ValueIterationParams, optional
        Value-iteration parameters (default: the paper's, 24 actions, discount 0.99).
    cache_dir : str or Path or None
        Folder for cached value functions; default :func:`default_cache_dir`
        (``~/.cache/pedmpc/rl``); None disables caching.
    seed : int
        Seed of the ``numpy.random.Generator`` created by every :meth:`predict` call that is
        not given one (so predictions are reproducible and ``predict`` is pure).
    name : str

    Raises
    ------
    MapError
        A goal off the grid.
    ParameterError
        No goals, or bad parameters.
    """

    def __init__(
        self,
        graph: WalkGraph,
        *,
        goals: Mapping[str, tuple[float, float] | np.ndarray] | None = None,
        params: RLParams | None = None,
        ts: float | None = None,
        grid_params: GridParams | None = None,
        vi_params: ValueIterationParams | None = None,
        cache_dir: str | Path | None | Literal[_Default.CACHE_DIR] = _Default.CACHE_DIR,
        seed: int = 0,
        name: str = "rl",
    ) -> None:
        if not isinstance(graph, WalkGraph):
            raise InputError(f"graph must be a WalkGraph, got {type(graph).__name__}")
        self.graph = graph
        self.params = params or RLParams()
        if ts is not None:
            self.params = dataclasses.replace(self.params, ts=ts)
        self.vi_params = vi_params or ValueIterationParams()
        self.grid: SemanticGrid = rasterise(graph, grid_params)
        self.ts = float(self.params.ts)
        self.name = name
        self.seed = int(seed)
        self.cache_dir = default_cache_dir() if cache_dir is _Default.CACHE_DIR else cache_dir
        goals = arm_end_goals(graph) if goals is None else dict(goals)
        if not goals:
            raise ParameterError(f"map '{graph.name}' has no goals (no arm ends); pass goals=")
        self.goals: dict[str, np.ndarray] = {}
        for gname, pos in goals.items():
            p = check_shape(f"goal '{gname}'", pos, (2,))
            self.goals[str(gname)] = self.grid.check_inside(f"goal '{gname}'", p)
        self.goal_names = tuple(self.goals)
        self.value_functions: dict[str, ValueFunction] = {
            g: value_iteration(self.grid, p, self.vi_params, cache_dir=self.cache_dir)
            for g, p in self.goals.items()
        }
        self._phi = action_headings(int(self.vi_params.n_actions))
        self._build_policy_tables()

    # ------------------------------------------------------------------ policy tables
    def _build_policy_tables(self) -> None:
        """Cumulative Boltzmann policy per goal and cell, shape (G * ny * nx, A8), float32,
        padded with 2.0 to ``A8`` (a multiple of 8) columns so that sampling can count the
        entries below a uniform draw with a byte popcount."""
        alpha = float(self.params.alpha)
        ny, nx = self.grid.shape
        A = self._phi.size
        A8 = -(-A // 8) * 8
        cum = np.full((len(self.goals), ny * nx, A8), 2.0, np.float32)
        goal_flat = np.empty((len(self.goals), ny * nx), bool)
        for k, g in enumerate(self.goal_names):
            vf = self.value_functions[g]
            logits = alpha * q_values(self.grid, vf, self.vi_params).reshape(A, -1).T
            logits -= logits.max(axis=1, keepdims=True)
            w = np.exp(logits)
            c = np.cumsum(w, axis=1)
            c /= c[:, -1:]
            cum[k, :, :A] = c
            cum[k, :, A - 1] = 1.0
            goal_flat[k] = vf.goal_mask.ravel()
        self._cum = cum.reshape(-1, A8)
        self._goal_flat = goal_flat.ravel()
        self._ncell = ny * nx

    def policy(self, goal: str, points: np.ndarray) -> np.ndarray:
        """Action probabilities ``pi_g(a | cell)`` at points ``(n, 2)`` [m], shape (n, A)."""
        k = self._goal_index(goal)
        A = self._phi.size
        rows = self._cum[k * self._ncell + self._flat_cells(np.asarray(points, float)), :A]
        return np.diff(rows.astype(float), axis=-1, prepend=0.0)

    def _goal_index(self, goal: str) -> int:
        try:
            return self.goal_names.index(goal)
        except ValueError:
            raise InputError(f"unknown goal {goal!r}; goals are {list(self.goal_names)}") from None

    def _flat_cells(self, points: np.ndarray) -> np.ndarray:
        i, j = self.grid.cell_index(points)
        return i * self.grid.shape[1] + j

    # ------------------------------------------------------------------ goal filter
    def goal_posterior(
        self,
        state: np.ndarray,
        history: np.ndarray | None = None,
        *,
        prior: Mapping[str, float] | None = None,
    ) -> dict[str, float]:
        """Posterior probability of each goal given the observed track.

        Parameters
        ----------
        state : array_like (4,)
            Current ``[x, y, v, theta]`` [m, m, m/s, rad].
        history : array_like (T, 2) or (T, 4), optional
            Past positions [m], oldest first, one row per observation (``T >= 1``); the move
            from the last row to ``state`` is used too.
        prior : mapping goal -> probability, optional
            Default uniform.

        Returns
        -------
        dict
            Goal name -> probability (sums to 1).

        Raises
        ------
        InputError
            Bad shapes, non-finite values, empty history.
        MapError
            State or a history point off the grid.
        """
        x = check_state("state", state)
        self.grid.check_inside("state", x[:2])
        post = self._posterior(x, self._check_history(history), prior)
        return dict(zip(self.goal_names, post.tolist(), strict=True))

    def _check_history(self, history: np.ndarray | None) -> np.ndarray | None:
        if history is None:
            return None
        h = np.asarray(history, dtype=float)
        if h.ndim != 2 or h.shape[1] not in (2, 4):
            raise InputError(
                f"history must have shape (T, 2) or (T, 4) (past positions, oldest first), got {h.shape}"
            )
        if h.shape[0] == 0:
            raise InputError(
                "history is empty: pass at least one past position, or history=None for the prior"
            )
        h = check_finite("history", h)[:, :2]
        inside = self.grid.contains(h)
        if not inside.all():
            k = int(np.flatnonzero(~inside)[0])
            self.grid.check_inside(f"history[{k}]", h[k])
        return h

    def _posterior(
        self, x: np.ndarray, history: np.ndarray | None, prior: Mapping[str, float] | None
    ) -> np.ndarray:
        G = len(self.goals)
        if prior is None:
            logb = np.full(G, -math.log(G))
        else:
            unknown = set(prior) - set(self.goal_names)
            if unknown:
                raise InputError(
                    f"prior names unknown goals {sorted(unknown)}; goals are {list(self.goal_names)}"
                )
            pr = np.array([float(prior.get(g, 0.0)) for g in self.goal_names])
            if not np.all(np.isfinite(pr)) or pr.min() < 0 or pr.sum() <= 0:
                raise InputError(f"prior must be non-negative with a positive sum, got {prior}")
            with np.errstate(divide="ignore"):
                logb = np.log(pr / pr.sum())
        starts: list[np.ndarray] = []
        psi: list[np.ndarray] = []
        if history is not None:
            track = np.vstack([history, x[None, :2]])
            d = np.diff(track, axis=0)
            ok = np.hypot(d[:, 0], d[:, 1]) >= self.params.min_displacement
            starts.append(track[:-1][ok])
            psi.append(np.arctan2(d[ok, 1], d[ok, 0]))
        if self.params.use_heading and x[2] >= 0.2:
            starts.append(x[None, :2])
            psi.append(np.array([x[3]]))
        if sum(len(s) for s in starts) == 0:  # nothing observed: the prior
            b = np.exp(logb - logb.max())
            return b / b.sum()
        pts = np.concatenate(starts)
        psi_all = np.concatenate(psi)
        kern = np.exp(self.params.observation_kappa * (np.cos(psi_all[:, None] - self._phi) - 1.0))
        flat = self._flat_cells(pts)
        A = self._phi.size
        rows = self._cum[np.arange(G)[:, None] * self._ncell + flat[None, :], :A]  # (G, T, A)
        probs = np.diff(rows.astype(float), axis=-1, prepend=0.0)
        lik = np.einsum("gta,ta->gt", probs, kern) / kern.sum(axis=1)
        out = float(self.params.outlier_prob)
        lik = (1.0 - out) * lik + out / A
        loglik = np.log(np.maximum(lik, 1e-300))
        eps = float(self.params.goal_switch_prob)
        if eps == 0.0:
            logb = logb + loglik.sum(axis=1)
            b = np.exp(logb - logb.max())
            return b / b.sum()
        b = np.exp(logb - logb.max())
        b /= b.sum()
        for t in range(loglik.shape[1]):
            b = (1.0 - eps) * b + eps / G
            b = b * np.exp(loglik[:, t] - loglik[:, t].max())
            b /= b.sum()
        return b

    # ------------------------------------------------------------------ prediction
    def predict(
        self,
        state: np.ndarray,
        *,
        horizon: int,
        cov0: np.ndarray | None = None,
        history: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
    ) -> Prediction:
        """Predict ``horizon`` steps of a pedestrian at ``state = [x, y, v, theta]``.

        Parameters
        ----------
        state : array_like (4,)
            ``[x, y, v, theta]`` in [m, m, m/s, rad], world frame; must be on the grid.
        horizon : int
            Number of steps of ``ts`` (>= 1).
        cov0 : array_like (4, 4), optional
            Covariance of ``state``: the samples' initial states are drawn from
            ``N(state, cov0)``; default: all samples start at ``state``.
        history : array_like (T, 2) or (T, 4), optional
            Past positions [m], oldest first, for the goal filter (see :meth:`goal_posterior`).
        rng : numpy.random.Generator, optional
            Default: ``numpy.random.default_rng(self.seed)``.

        Returns
        -------
        Prediction
            One branch per goal (``edges = (goal_name,)``, weight = goal posterior), with the
            sampled positions in ``Branch.samples`` ``(n_samples, H+1, 2)``.

        Raises
        ------
        InputError
            Bad state, covariance, horizon or history.
        MapError
            State or history off the grid.
        """
        from prediction.lqr import _check_horizon

        horizon = _check_horizon(horizon)
        x = check_state("state", state)
        self.grid.check_inside("state", x[:2])
        if cov0 is not None:
            cov0 = check_psd("cov0", check_finite("cov0", check_shape("cov0", cov0, (4, 4))))
        hist = self._check_history(history)
        rng = np.random.default_rng(self.seed) if rng is None else rng
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        post = self._posterior(x, hist, None)
        keep = np.flatnonzero(post >= self.params.min_branch_weight)
        if keep.size == 0:
            keep = np.array([int(np.argmax(post))])
        weights = post[keep] / post[keep].sum()
        traj = self._simulate(x, cov0, keep, horizon, rng)  # (H+1, 4, G*N)
        return Prediction(self.ts, horizon, self._branches(traj, keep, weights))

    def _branches(self, traj: np.ndarray, goals: np.ndarray, weights: np.ndarray) -> tuple[Branch, ...]:
        """One branch per goal index of ``goals`` with weight ``weights`` from the sampled
        trajectories ``traj (H+1, 4, len(goals) * n_samples)`` (goal by goal)."""
        N = int(self.params.n_samples)
        branches = []
        for b, (gk, w) in enumerate(zip(goals, weights, strict=True)):
            S = traj[:, :, b * N : (b + 1) * N]  # (H+1, 4, N)
            means, covs = _sample_moments(S, float(self.params.cov_floor))
            samples = np.ascontiguousarray(S[:, :2, :].transpose(2, 0, 1))
            branches.append(Branch((self.goal_names[gk],), means, covs, (), float(w), samples))
        return tuple(branches)

    def _simulate(
        self,
        x: np.ndarray,
        cov0: np.ndarray | None,
        goals: np.ndarray,
        horizon: int,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Sampled unicycle trajectories, shape (H+1, 4, len(goals) * n_samples)."""
        p = self.params
        N = int(p.n_samples)
        M = goals.size * N
        ts = self.ts
        X0 = np.broadcast_to(x, (M, 4)).copy()
        if cov0 is not None:
            lam, U = np.linalg.eigh(cov0)
            X0 += rng.standard_normal((M, 4)) @ (U * np.sqrt(np.maximum(lam, 0.0))).T
        u = rng.random((horizon, M), dtype=np.float32)
        dv = rng.standard_normal((horizon, M)) * (p.speed_noise * math.sqrt(ts))
        out = np.empty((horizon + 1, 4, M))
        out[0] = X0.T
        px, py, v, th = (X0[:, k].copy() for k in range(4))
        base = np.repeat(goals * self._ncell, N)
        cum, goal_flat, phi = self._cum, self._goal_flat, self._phi
        A = phi.size
        n_words = cum.shape[1] // 8
        ox, oy = self.grid.origin
        inv_h = 1.0 / self.grid.resolution
        ny, nx = self.grid.shape
        gain = min(1.0, ts / p.heading_time_constant)
        max_turn = p.max_turn_rate * ts
        relax = min(1.0, ts / p.speed_time_constant)
        v_pref = p.speed
        two_pi = 2.0 * math.pi
        done = np.zeros(M, bool)
        for k in range(horizon):
            j = np.clip(((px - ox) * inv_h + 0.5).astype(np.intp), 0, nx - 1)
            i = np.clip(((py - oy) * inv_h + 0.5).astype(np.intp), 0, ny - 1)
            flat = base + i * nx + j
            done |= goal_flat[flat]
            # inverse-CDF sampling: the action is the number of cumulative probabilities below
            # the uniform draw, counted 8 at a time by a popcount of the comparison bytes
            below = np.less(np.take(cum, flat, axis=0), u[k, :, None]).view(np.uint64)
            counts = np.bitwise_count(below)
            a = counts[:, 0].astype(np.intp)
            for w in range(1, n_words):
                a += counts[:, w]
            np.minimum(a, A - 1, out=a)
            dth = (phi[a] - th + math.pi) % two_pi - math.pi
            dth = np.clip(gain * dth, -max_turn, max_turn)
            dth[done] = 0.0
            th += dth
            if v_pref is not None:
                v += relax * (v_pref - v)
            v += dv[k]
            np.maximum(v, 0.0, out=v)
            v[done] = 0.0
            step = ts * v
            px += step * np.cos(th)
            py += step * np.sin(th)
            o = out[k + 1]
            o[0], o[1], o[2], o[3] = px, py, v, th
        return out

    def __repr__(self) -> str:
        return f"RLPredictor({self.graph.name!r}, goals={list(self.goal_names)}, alpha={self.params.alpha})"


def _sample_moments(S: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-step mean ``(K, 4)`` and covariance ``(K, 4, 4)`` of samples ``S (K, 4, N)``; the
    heading uses the circular mean and wrapped deviations; ``floor`` is added to the diagonal."""
    N = S.shape[2]
    means = S.mean(axis=2)
    th = S[:, 3, :]
    means[:, 3] = np.arctan2(np.sin(th).mean(axis=1), np.cos(th).mean(axis=1))
    D = S - means[:, :, None]
    D[:, 3, :] = (D[:, 3, :] + np.pi) % (2 * np.pi) - np.pi
    covs = np.einsum("kin,kjn->kij", D, D) / (N - 1)
    covs = 0.5 * (covs + covs.transpose(0, 2, 1))
    covs[:, np.arange(4), np.arange(4)] += floor
    return means, covs
