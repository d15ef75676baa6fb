"""Vectorised value iteration on a :class:`~prediction.baselines.grid.SemanticGrid`, per goal.

MDP (the planning-based predictor of Karasev et al., ICRA 2016, as described in the paper's
Section III): states are grid cells, actions are ``n_actions`` headings
``phi_a = 2 pi a / n_actions`` (24 by default), each action moves the pedestrian by one step of
``step_length`` [m] (one cell by default) along ``phi_a``. The reward of a step is the reward of
the cell it starts from; goal cells (within ``goal_radius`` of the goal) are terminal with value
``reward_goal``. Bellman equation with discount ``gamma``::

    V(s) = r(s) + gamma * max_a V(s + step * [cos phi_a, sin phi_a])        (s not a goal cell)

Transitions (``ValueIterationParams.transitions``):

- ``"bilinear"`` (default): the landing point is generally not a cell centre, and ``V`` there is
  the bilinear interpolation of the four surrounding cells (a semi-Lagrangian scheme). This keeps
  the 24 headings distinct: with one-cell steps, rounding to the nearest cell would collapse them
  to the 8 neighbours and give 8-connected, "Manhattan-like" paths.
- ``"nearest"``: the landing point is rounded to the nearest cell (a deterministic grid MDP);
  cheaper, but coarse in heading as explained above.

Because the step displacement is the same for every cell, each action's transition is a fixed
stencil of (at most) four shifted slices of the padded value array with constant weights: one
Bellman sweep is ``24 x 4`` whole-array multiply-adds. The iteration starts from the pessimistic
bound ``min(r) / (1 - gamma)`` and applies the actions one after another in place,
``V <- max(V, r + gamma T_a V)``, which stays a lower bound of ``V*``, increases monotonically and
propagates values several cells per sweep (an asynchronous, Gauss-Seidel-like value iteration
with the same fixed point). It stops when the sweep changes no value by more than ``tol``; the
reported Bellman residual ``max |T V - V|`` is then computed with one synchronous float64 backup.
Sweeps run in float32 when ``tol >= 1e-4`` (half the memory traffic; float32 rounding at values
of ~-100 is ~1e-5), in float64 otherwise.
Cells outside the grid have the pessimistic value, so moves leaving the grid are never chosen.

Value functions are cached on disk (see :func:`default_cache_dir` and :func:`clear_cache`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from prediction.baselines.grid import SemanticGrid
from prediction.errors import MapError, ParameterError
from prediction.validation import check_positive

CACHE_VERSION = 1
"""Bumped whenever the solver changes its results; old cache files are then ignored."""

Transitions = Literal["bilinear", "nearest"]


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/pedmpc/rl`` if ``XDG_CACHE_HOME`` is set, else ``~/.cache/pedmpc/rl``."""
    base = os.environ.get("XDG_CACHE_HOME")
    return (Path(base) if base else Path.home() / ".cache") / "pedmpc" / "rl"


def clear_cache(cache_dir: str | Path | None = None) -> int:
    """Delete the cached value functions in ``cache_dir`` (default :func:`default_cache_dir`).

    Returns
    -------
    int
        Number of files removed.
    """
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    n = 0
    if folder.is_dir():
        for f in folder.glob("vi-*.npz"):
            f.unlink(missing_ok=True)
            n += 1
    return n


@dataclass(frozen=True)
class ValueIterationParams:
    """Value-iteration parameters (the paper's values by default).

    Attributes
    ----------
    n_actions : int
        Number of heading actions, evenly spaced over 360 deg (paper: 24, i.e. 15 deg).
    discount : float
        Discount factor ``gamma`` per step, in (0, 1) (paper: 0.99).
    step_length : float or None
        Length of one move [m]; None: one cell (the grid resolution). At most 3 cells.
    tol : float
        Convergence tolerance on the largest value change of a sweep [reward units].
    max_iter : int
        Maximum number of sweeps; not converging within it raises nothing but sets
        ``ValueFunction.converged = False``.
    goal_radius : float
        Cells whose centre is within this distance of the goal are goal cells [m]; the cell
        containing the goal always is.
    transitions : {"bilinear", "nearest"}
        How a move's landing point is mapped to cells (see the module docstring).
    """

    n_actions: int = 24
    discount: float = 0.99
    step_length: float | None = None
    tol: float = 1e-4
    max_iter: int = 5000
    goal_radius: float = 0.5
    transitions: Transitions = "bilinear"

    def __post_init__(self) -> None:
        if (
            isinstance(self.n_actions, bool)
            or not isinstance(self.n_actions, int | np.integer)
            or self.n_actions < 4
        ):
            raise ParameterError(f"n_actions must be an integer >= 4, got {self.n_actions!r}")
        if not (0.0 < float(self.discount) < 1.0):
            raise ParameterError(f"discount must lie strictly between 0 and 1, got {self.discount!r}")
        if self.step_length is not None:
            check_positive("step_length", self.step_length)
        check_positive("tol", self.tol)
        if (
            isinstance(self.max_iter, bool)
            or not isinstance(self.max_iter, int | np.integer)
            or self.max_iter < 1
        ):
            raise ParameterError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        check_positive("goal_radius", self.goal_radius, allow_zero=True)
        if self.transitions not in ("bilinear", "nearest"):
            raise ParameterError(f"transitions must be 'bilinear' or 'nearest', got {self.transitions!r}")

    def step_cells(self, resolution: float) -> float:
        """Step length in cells for a grid of ``resolution`` [m]."""
        cells = 1.0 if self.step_length is None else float(self.step_length) / resolution
        if cells > 3.0 + 1e-9:
            raise ParameterError(
                f"step_length {self.step_length} m is {cells:.1f} cells at resolution "
                f"{resolution} m; at most 3 cells are supported"
            )
        return cells


@dataclass(frozen=True, eq=False)
class ValueFunction:
    """Result of :func:`value_iteration` for one goal.

    Attributes
    ----------
    V : ndarray, shape (ny, nx)
        Optimal value of each cell [reward units].
    goal : ndarray, shape (2,)
        Goal position [m].
    goal_mask : ndarray of bool, shape (ny, nx)
        Goal (terminal) cells.
    n_iter : int
        Sweeps performed.
    residual : float
        Bellman residual ``max |T V - V|`` over non-goal cells [reward units].
    converged : bool
        Whether the sweep change fell below ``tol`` within ``max_iter`` sweeps.
    solve_time_s : float
        Wall time of the solve [s] (of the original solve when loaded from the cache).
    from_cache : bool
        Whether the result was loaded from the cache.
    """

    V: np.ndarray = field(repr=False)
    goal: np.ndarray
    goal_mask: np.ndarray = field(repr=False)
    n_iter: int
    residual: float
    converged: bool
    solve_time_s: float
    from_cache: bool = False


def action_headings(n_actions: int) -> np.ndarray:
    """Headings of the actions, ``2 pi a / n_actions`` [rad], shape (n_actions,)."""
    return 2.0 * np.pi * np.arange(n_actions) / n_actions


def goal_cells(grid: SemanticGrid, goal: np.ndarray, radius: float) -> np.ndarray:
    """Boolean mask of the cells within ``radius`` [m] of ``goal`` (at least its own cell).

    Raises
    ------
    MapError
        If the goal is outside the grid.
    """
    g = grid.check_inside("goal", goal)
    X, Y = grid.cell_centres()
    mask = np.hypot(X - g[0], Y - g[1]) <= radius + 1e-9
    i, j = grid.cell_index(g)
    mask[i, j] = True
    return mask


def _stencils(
    step_cells: float, n_actions: int, discount: float, transitions: Transitions
) -> list[list[tuple[int, int, float]]]:
    """Per action, the ``(row offset, column offset, weight * discount)`` terms."""
    out = []
    for phi in action_headings(n_actions):
        dx, dy = step_cells * math.cos(phi), step_cells * math.sin(phi)
        dx, dy = round(dx, 12), round(dy, 12)
        if transitions == "nearest":
            out.append([(int(round(dy)), int(round(dx)), discount)])
            continue
        ix, iy = math.floor(dx), math.floor(dy)
        fx, fy = dx - ix, dy - iy
        terms = []
        for oy, wy in ((iy, 1 - fy), (iy + 1, fy)):
            for ox, wx in ((ix, 1 - fx), (ix + 1, fx)):
                w = wy * wx
                if w > 1e-12:
                    terms.append((oy, ox, w * discount))
        out.append(terms)
    return out


class _Backup:
    """The Bellman backup of one grid and parameter set, on a padded value array."""

    def __init__(self, grid: SemanticGrid, goal_mask: np.ndarray, params: ValueIterationParams) -> None:
        self.ny, self.nx = grid.shape
        self.gamma = float(params.discount)
        step = params.step_cells(grid.resolution)
        self.pad = int(math.ceil(step)) + 1
        self.stencils = _stencils(step, int(params.n_actions), self.gamma, params.transitions)
        self.r = np.asarray(grid.rewards, float)
        self.goal = goal_mask
        self.r_goal = float(grid.params.reward_goal)
        self.v_low = float(min(self.r.min(), self.r_goal)) / (1.0 - self.gamma)
        p = self.pad
        self.P = np.full((self.ny + 2 * p, self.nx + 2 * p), self.v_low)
        self.inner = self.P[p : p + self.ny, p : p + self.nx]

    def _slice(self, oy: int, ox: int) -> np.ndarray:
        p = self.pad
        return self.P[p + oy : p + oy + self.ny, p + ox : p + ox + self.nx]

    def shifted(self, terms: list[tuple[int, int, float]], out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
        """``gamma * (T_a V)`` into ``out`` for one action's stencil ``terms``."""
        oy, ox, w = terms[0]
        np.multiply(self._slice(oy, ox), w, out=out)
        for oy, ox, w in terms[1:]:
            np.multiply(self._slice(oy, ox), w, out=tmp)
            out += tmp
        return out

    def q_values(self) -> np.ndarray:
        """``Q(s, a) = r(s) + gamma (T_a V)(s)`` of the current values, shape (A, ny, nx)."""
        Q = np.empty((len(self.stencils), self.ny, self.nx))
        tmp = np.empty((self.ny, self.nx))
        for a, terms in enumerate(self.stencils):
            self.shifted(terms, Q[a], tmp)
            Q[a] += self.r
        return Q

    def residual(self) -> float:
        """Bellman residual ``max |T V - V|`` over non-goal cells (synchronous backup)."""
        TV = self.q_values().max(axis=0)
        d = np.abs(TV - self.inner)
        d[self.goal] = 0.0
        return float(d.max())

    def solve(self, tol: float, max_iter: int) -> tuple[int, bool]:
        """In-place asynchronous value iteration from the pessimistic bound. Sweeps run in
        float32 (twice as fast) when ``tol >= 1e-4``, else in float64."""
        dt = np.float32 if tol >= 1e-4 else np.float64
        P = self.P.astype(dt)
        p = self.pad
        inner = P[p : p + self.ny, p : p + self.nx]
        inner[:] = self.v_low
        inner[self.goal] = self.r_goal
        # goal cells keep their terminal value: a hugely negative reward there makes every
        # candidate lose the max against it
        r = self.r.astype(dt)
        r[self.goal] = -1e30
        shape = (self.ny, self.nx)
        cand, tmp, before = (np.empty(shape, dt) for _ in range(3))
        stencils = [[(oy, ox, dt(w)) for oy, ox, w in terms] for terms in self.stencils]
        views = [
            [(P[p + oy : p + oy + self.ny, p + ox : p + ox + self.nx], w) for oy, ox, w in terms]
            for terms in stencils
        ]
        n_done, converged = max_iter, False
        for it in range(1, max_iter + 1):
            before[:] = inner
            for terms in views:
                src, w = terms[0]
                np.multiply(src, w, out=cand)
                for src, w in terms[1:]:
                    np.multiply(src, w, out=tmp)
                    cand += tmp
                cand += r
                np.maximum(inner, cand, out=inner)
            np.subtract(inner, before, out=tmp)
            if float(tmp.max()) < tol:
                n_done, converged = it, True
                break
        self.inner[:] = inner
        return n_done, converged


def _cache_key(grid: SemanticGrid, goal: np.ndarray, params: ValueIterationParams) -> str:
    payload = {
        "version": CACHE_VERSION,
        "grid": grid.digest(),
        "goal": [round(float(goal[0]), 6), round(float(goal[1]), 6)],
        "params": {k: v for k, v in dataclasses.asdict(params).items()},
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def value_iteration(
    grid: SemanticGrid,
    goal: np.ndarray | tuple[float, float],
    params: ValueIterationParams | None = None,
    *,
    cache_dir: str | Path | None = None,
) -> ValueFunction:
    """Solve the goal-reaching MDP of ``grid`` for one ``goal`` (see the module docstring).

    Parameters
    ----------
    grid : SemanticGrid
    goal : array_like, shape (2,)
        Goal position [m]; must lie on the grid.
    params : ValueIterationParams, optional
    cache_dir : str or Path or None
        Folder of cached value functions (e.g. :func:`default_cache_dir`); the file name is a
        SHA-256 of the grid (labels, rewards, geometry), the goal, the parameters and
        :data:`CACHE_VERSION`. None: no caching.

    Returns
    -------
    ValueFunction

    Raises
    ------
    MapError
        If the goal is off the grid.
    """
    params = params or ValueIterationParams()
    g = grid.check_inside("goal", goal)
    mask = goal_cells(grid, g, params.goal_radius)
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"vi-{_cache_key(grid, g, params)[:32]}.npz"
        if path.is_file():
            try:
                with np.load(path) as data:
                    V = np.array(data["V"])
                    meta = json.loads(str(data["meta"]))
                if V.shape == grid.shape:
                    return ValueFunction(
                        V,
                        g,
                        mask,
                        int(meta["n_iter"]),
                        float(meta["residual"]),
                        bool(meta["converged"]),
                        float(meta["solve_time_s"]),
                        True,
                    )
            except (OSError, ValueError, KeyError):
                pass  # unreadable cache file: solve again and overwrite it
    t0 = time.perf_counter()
    backup = _Backup(grid, mask, params)
    n_iter, converged = backup.solve(float(params.tol), int(params.max_iter))
    residual = backup.residual()
    elapsed = time.perf_counter() - t0
    V = backup.inner.copy()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "n_iter": n_iter,
            "residual": residual,
            "converged": converged,
            "solve_time_s": elapsed,
            "map": grid.map_name,
        }
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez_compressed(tmp, V=V, meta=np.array(json.dumps(meta)))
        os.replace(tmp, path)
    return ValueFunction(V, g, mask, n_iter, residual, converged, elapsed, False)


def q_values(grid: SemanticGrid, vf: ValueFunction, params: ValueIterationParams | None = None) -> np.ndarray:
    """Action values ``Q(s, a) = r(s) + gamma V(s + step u_a)``, shape (n_actions, ny, nx).

    Goal cells get ``Q = reward_goal`` for every action.
    """
    params = params or ValueIterationParams()
    if vf.V.shape != grid.shape:
        raise MapError(f"value function of shape {vf.V.shape} does not match the grid {grid.shape}")
    backup = _Backup(grid, vf.goal_mask, params)
    backup.inner[:] = vf.V
    Q = backup.q_values()
    Q[:, vf.goal_mask] = grid.params.reward_goal
    return Q


def bellman_residual(
    grid: SemanticGrid, vf: ValueFunction, params: ValueIterationParams | None = None
) -> float:
    """``max |T V - V|`` over non-goal cells [reward units] (recomputed, not the stored one)."""
    params = params or ValueIterationParams()
    backup = _Backup(grid, vf.goal_mask, params)
    backup.inner[:] = vf.V
    return backup.residual()


def greedy_rollout(
    grid: SemanticGrid,
    vf: ValueFunction,
    starts: np.ndarray,
    params: ValueIterationParams | None = None,
    *,
    max_steps: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Follow the greedy policy on the grid MDP from many start points, vectorised.

    Each step takes the best action of the cell containing the point and moves one step along
    it (continuous positions, as in the MDP's transitions).

    Parameters
    ----------
    starts : ndarray, shape (n, 2)
        Start positions [m].
    max_steps : int, optional
        Default: four times the number of cells along the grid's diagonal.

    Returns
    -------
    reached : ndarray of bool, shape (n,)
        Whether each rollout entered a goal cell.
    steps : ndarray of int, shape (n,)
        Steps taken until then (``max_steps`` if not reached).
    """
    params = params or ValueIterationParams()
    Q = q_values(grid, vf, params)
    best = np.argmax(Q, axis=0)
    phi = action_headings(int(params.n_actions))
    step = params.step_cells(grid.resolution) * grid.resolution
    ny, nx = grid.shape
    max_steps = max_steps or int(4 * math.hypot(ny, nx))
    p = np.array(starts, float).reshape(-1, 2)
    n = p.shape[0]
    reached = np.zeros(n, bool)
    steps = np.full(n, max_steps)
    for k in range(max_steps):
        i, j = grid.cell_index(p)
        now = vf.goal_mask[i, j] & ~reached
        steps[now] = k
        reached |= now
        if reached.all():
            break
        a = best[i, j]
        move = ~reached
        p[move, 0] += step * np.cos(phi[a[move]])
        p[move, 1] += step * np.sin(phi[a[move]])
    return reached, steps
