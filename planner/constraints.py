"""Predicted ellipses -> fixed-size obstacle parameter arrays for the MPC.

The planner constrains, at every step ``k = 1..N`` and for every ego disc, a fixed number of
*slots* ``(p_disc - c)^T E (p_disc - c) >= 1``. This module turns the obstacle inputs into
per-step ellipses aligned with the MPC time grid, picks the nearest ones per step when there are
more than slots, inflates them by the disc radius and parks unused slots far away.

Two input forms are accepted by :func:`as_obstacle_tracks`:

- a list of predictions, each a :class:`prediction.contract.Prediction` (one pedestrian) or a
  :class:`prediction.arrays.PredictionArrays` (packed branches of several pedestrians, no
  per-branch object; any ``ts``, any horizon): every branch is one *track*; times are
  resampled onto ``k * dt`` by linear interpolation of the mean and covariance, the last
  ellipse is held beyond the prediction's horizon, and the ellipse at step ``k`` has the
  per-step confidence ``confidences[k]``; an optional body radius per pedestrian is added to
  its ellipses with the ego disc radius in one Minkowski step. Both forms of the same
  prediction give the same tracks, bit for bit;
- :class:`ObstacleArrays` (plain centres ``(M, N+1, 2)`` and shape matrices
  ``(M, N+1, 2, 2)``, already at the caller's confidence), mostly for tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal, get_args

import numpy as np
from scipy.special import ndtri

from planner import _kernels
from planner._kernels import PARK_OFFSET, PARK_RADIUS  # noqa: F401  (part of this module's API)
from prediction.arrays import PredictionArrays
from prediction.contract import Branch, Prediction
from prediction.errors import InputError, ParameterError
from prediction.gaussian import eig_sym2
from prediction.validation import check_finite, check_positive, check_probability, check_shape

ChanceForm = Literal["halfplane", "ellipse"]
#: How a per-step confidence becomes an ellipse scale, see :func:`mahalanobis_radius`.
CHANCE_FORMS: tuple[ChanceForm, ...] = get_args(ChanceForm)
RiskScheme = Literal["uniform", "linear"]
#: How :func:`risk_allocation` spreads the horizon risk over the steps.
RISK_SCHEMES: tuple[RiskScheme, ...] = get_args(RiskScheme)


def risk_allocation(horizon_risk: float, n_steps: int, scheme: RiskScheme = "uniform") -> np.ndarray:
    """Per-step risk levels ``delta_k`` whose sum is the whole-horizon risk bound.

    By Boole's inequality ``P(any step collides) <= sum_k P(step k collides) <= sum_k delta_k``,
    so constraining every step's ``1 - delta_k`` ellipse bounds the horizon risk per obstacle
    by ``horizon_risk`` (for a branch mixture, the ellipses of every branch at the same level
    bound the mixture's step risk by ``delta_k`` too).

    Parameters
    ----------
    horizon_risk : float
        Bound on the horizon collision probability, in (0, 1).
    n_steps : int
        Number of constrained steps (``N``).
    scheme : str
        ``"uniform"``: ``delta_k = horizon_risk / N``; ``"linear"``: ``delta_k`` proportional
        to ``k`` (tighter early, where the prediction is sharp and the plan is executed).

    Returns
    -------
    ndarray, shape (n_steps,)
        ``delta_k`` for steps ``1..N``, each in (0, 1), summing to ``horizon_risk`` (less a
        relative 1e-6 margin for rounding).
    """
    check_probability("horizon_risk", horizon_risk)
    if int(n_steps) != n_steps or n_steps < 1:
        raise ParameterError(f"n_steps must be a positive integer, got {n_steps!r}")
    if scheme == "uniform":
        w = np.ones(int(n_steps))
    elif scheme == "linear":
        w = np.arange(1, int(n_steps) + 1, dtype=float)
    else:
        raise ParameterError(f"scheme must be 'uniform' or 'linear', got {scheme!r}")
    # a relative margin of 1e-6 keeps the bound after rounding ``1 - (1 - delta)``
    return horizon_risk * (1.0 - 1e-6) * w / w.sum()


def mahalanobis_radius(confidence: float | np.ndarray, form: ChanceForm = "halfplane") -> np.ndarray:
    """Scale ``k`` (in standard deviations) of the ellipse kept clear at ``confidence``.

    The planner keeps the ego body (grown by the pedestrian body) out of the ellipse
    ``{mu + k Sigma^(1/2) u : |u| <= 1}`` of each predicted position ``N(mu, Sigma)``.

    - ``"halfplane"``: ``k = Phi^-1(confidence)``, the one-dimensional normal quantile. The
      collision set (car rectangle grown by the pedestrian disc) is convex, so when it misses
      the ``k``-ellipse a line separates the two; the pedestrian is on the car's side of that
      line with probability ``1 - Phi(k)``, so ``P(collision at the step) <= 1 - confidence``
      for a Gaussian position (the separating-hyperplane bound of chance-constrained planning;
      tight when the collision set is locally a half-plane). At 0.99, ``k = 2.326``.
    - ``"ellipse"``: ``k = sqrt(chi2_2(confidence))``, the ellipse holding ``confidence`` of the
      probability mass (``k = 3.035`` at 0.99). It bounds the same collision probability, but
      more loosely: its ellipses are 30 % larger than needed.

    Parameters
    ----------
    confidence : float or ndarray
        In (0, 1); above 0.5 for ``"halfplane"`` (a chance constraint below 50 % is not one).
    form : str
        One of :data:`CHANCE_FORMS`.

    Returns
    -------
    ndarray
        ``k``, the shape of ``confidence``.

    Raises
    ------
    ParameterError
        On an unknown ``form`` or a confidence outside its range.
    """
    conf = np.asarray(confidence, dtype=float)
    if form not in CHANCE_FORMS:
        raise ParameterError(f"chance form must be one of {CHANCE_FORMS}, got {form!r}")
    bad = ~(np.isfinite(conf) & (conf > 0.0) & (conf < 1.0))
    if np.any(bad):
        raise ParameterError(
            f"confidence must lie strictly between 0 and 1, got {float(conf[bad].ravel()[0])!r}"
        )
    if form == "ellipse":
        return np.sqrt(-2.0 * np.log1p(-conf))  # chi2 quantile, 2 dof (closed form)
    if np.any(conf <= 0.5):
        raise ParameterError(
            "a half-plane chance constraint needs a confidence above 0.5, got "
            f"{float(np.min(conf)):g} (use chance_form='ellipse' for lower levels)"
        )
    return ndtri(conf)


def check_levels(confidences: np.ndarray, form: ChanceForm, what: str) -> None:
    """Raise a ``ParameterError`` naming ``what`` if ``confidences`` do not suit ``form``."""
    try:
        mahalanobis_radius(confidences, form)
    except ParameterError as exc:
        raise ParameterError(f"{what}: {exc}") from None


def step_confidences(
    n_steps: int,
    *,
    confidence: float = 0.99,
    horizon_risk: float | None = None,
    scheme: RiskScheme = "uniform",
    far_confidence: float | None = None,
    near_steps: int | None = None,
) -> np.ndarray:
    """Confidence of the ellipse used at each step ``0..N`` (shape ``(N+1,)``).

    A fixed per-step ``confidence`` when ``horizon_risk`` is None, otherwise
    ``1 - delta_k`` from :func:`risk_allocation` (step 0 repeats step 1). With
    ``far_confidence`` (only with a fixed ``confidence``), the steps after ``near_steps``
    use that level instead (the nominal plan of :class:`planner.FailSafePlanner`).
    """
    if far_confidence is not None:
        if horizon_risk is not None:
            raise ParameterError("far_confidence cannot be combined with horizon_risk")
        check_probability("far_confidence", far_confidence)
        if near_steps is None or not 0 <= int(near_steps):
            raise ParameterError(
                f"near_steps must be an integer >= 0 with far_confidence, got {near_steps!r}"
            )
        levels = step_confidences(n_steps, confidence=confidence)
        levels[int(near_steps) + 1 :] = float(far_confidence)
        return levels
    if horizon_risk is None:
        check_probability("confidence", confidence)
        return np.full(n_steps + 1, float(confidence))
    delta = risk_allocation(horizon_risk, n_steps, scheme)
    return 1.0 - np.concatenate([delta[:1], delta])


@dataclass(frozen=True)
class ObstacleArrays:
    """Plain obstacle ellipses on the MPC time grid.

    Attributes
    ----------
    centers : ndarray, shape (M, N+1, 2)
        Ellipse centres per track and step [m].
    shape_matrices : ndarray, shape (M, N+1, 2, 2)
        Symmetric positive definite ``E`` with ``(z - c)^T E (z - c) <= 1`` inside [1/m^2],
        *not* inflated by the ego discs (the planner does that).
    """

    centers: np.ndarray
    shape_matrices: np.ndarray

    def __post_init__(self) -> None:
        c = check_finite("obstacles.centers", check_shape("obstacles.centers", self.centers, (None, None, 2)))
        m, k = c.shape[:2]
        E = check_finite(
            "obstacles.shape_matrices",
            check_shape("obstacles.shape_matrices", self.shape_matrices, (m, k, 2, 2)),
        )
        det = E[..., 0, 0] * E[..., 1, 1] - E[..., 0, 1] * E[..., 1, 0]
        if np.any(E[..., 0, 0] <= 0) or np.any(det <= 0) or not np.allclose(E[..., 0, 1], E[..., 1, 0]):
            raise InputError("obstacles.shape_matrices must be symmetric positive definite 2x2 matrices")
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "shape_matrices", E)

    @property
    def n_tracks(self) -> int:
        """Number of ellipse tracks ``M``."""
        return int(self.centers.shape[0])


@dataclass(frozen=True)
class ObstacleTracks:
    """Ellipse tracks on the MPC grid as centres, semi-axes and angles (internal form).

    Attributes
    ----------
    centers : ndarray, shape (T, N+1, 2) [m]
    semi_axes : ndarray, shape (T, N+1, 2) [m], major first
    angles : ndarray, shape (T, N+1) [rad]
    radii : ndarray, shape (T,) [m], optional
        Body radius of each track's obstacle, added with the ego disc radius (zeros if None).
    """

    centers: np.ndarray
    semi_axes: np.ndarray
    angles: np.ndarray
    radii: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def n_tracks(self) -> int:
        """Number of tracks ``T``."""
        return int(self.centers.shape[0])

    def __post_init__(self) -> None:
        radii = np.zeros(self.centers.shape[0]) if self.radii is None else np.asarray(self.radii, dtype=float)
        object.__setattr__(self, "radii", radii)

    @property
    def body_radii(self) -> np.ndarray:
        """Body radius [m] per track, shape ``(T,)`` (zeros when not given)."""
        return np.zeros(self.n_tracks) if self.radii is None else self.radii

    def growth(self, inflate: float = 0.0) -> np.ndarray:
        """Disc radius ``inflate + radii`` [m] per track, shape ``(T, 1)`` (broadcasts on steps)."""
        return (float(inflate) + self.body_radii)[:, None]

    def shape_params(self, inflate: float = 0.0) -> np.ndarray:
        """``(E11, E12, E22)`` ``(T, N+1, 3)`` [1/m^2] of the ellipses containing each ellipse
        grown by a disc of radius ``inflate + radii`` [m] (Minkowski sum, see
        :func:`prediction.gaussian.shape_matrix_from_axes`, whose arithmetic this is; cached
        per ``inflate``)."""
        key = float(inflate)
        if key not in self._cache:
            self._cache[key] = _shape_params(self.semi_axes, self.angles, self.growth(key))
        return self._cache[key]

    def shape_matrices(self, inflate: float = 0.0) -> np.ndarray:
        """Shape matrices ``(T, N+1, 2, 2)`` of :meth:`shape_params`."""
        e = self.shape_params(inflate)
        E = np.empty(e.shape[:-1] + (2, 2))
        E[..., 0, 0] = e[..., 0]
        E[..., 0, 1] = E[..., 1, 0] = e[..., 1]
        E[..., 1, 1] = e[..., 2]
        return E


def _shape_params(semi_axes: np.ndarray, angles: np.ndarray, growth: np.ndarray) -> np.ndarray:
    """``(E11, E12, E22)`` ``(T, K, 3)`` of ellipses ``semi_axes, angles`` grown by discs of
    radius ``growth`` ``(T, 1)`` [m] (see :func:`planner._kernels.shape_params`)."""
    out = np.empty(angles.shape + (3,))
    _kernels.shape_params(
        np.ascontiguousarray(semi_axes, dtype=float),
        np.ascontiguousarray(angles, dtype=float),
        np.ascontiguousarray(growth[:, 0], dtype=float),
        out,
    )
    return out


def _empty_tracks(n_steps: int) -> ObstacleTracks:
    return ObstacleTracks(
        np.zeros((0, n_steps + 1, 2)), np.zeros((0, n_steps + 1, 2)), np.zeros((0, n_steps + 1))
    )


def tracks_from_arrays(obstacles: ObstacleArrays, n_steps: int) -> ObstacleTracks:
    """Convert plain arrays (checked to have ``N + 1`` steps) to tracks."""
    if obstacles.centers.shape[1] != n_steps + 1:
        raise InputError(
            f"obstacles.centers must have shape (M, {n_steps + 1}, 2) for horizon N = {n_steps}, "
            f"got {obstacles.centers.shape}"
        )
    if obstacles.n_tracks == 0:
        return _empty_tracks(n_steps)
    E = obstacles.shape_matrices
    det = E[..., 0, 0] * E[..., 1, 1] - E[..., 0, 1] ** 2
    inv = np.empty_like(E)
    inv[..., 0, 0] = E[..., 1, 1] / det
    inv[..., 1, 1] = E[..., 0, 0] / det
    inv[..., 0, 1] = inv[..., 1, 0] = -E[..., 0, 1] / det
    lam, angle = eig_sym2(inv)
    return ObstacleTracks(obstacles.centers, np.sqrt(np.maximum(lam, 1e-18)), angle)


def _check_radii(radii: object, n: int, per: str) -> np.ndarray:
    """Body radii as a finite, non-negative ``(n,)`` array, one per ``per``."""
    try:
        r = np.asarray(radii, dtype=float) if not isinstance(radii, str) else np.array([np.nan])
    except (TypeError, ValueError):
        raise InputError(f"obstacle radii must be numbers [m], got {radii!r}") from None
    if r.ndim != 1 or r.shape[0] != n:
        raise InputError(
            f"obstacle radii must be a sequence of {n} radii [m], one per {per} (not per "
            f"branch), got shape {r.shape}"
        )
    values = r.tolist()
    if not all(math.isfinite(x) and x >= 0 for x in values):  # floats: a few, faster than numpy
        raise InputError(f"obstacle radii must be finite and >= 0 [m], got {values}")
    return r


@lru_cache(maxsize=64)
def _interpolation(
    time_offset: float, dt: float, n_steps: int, ts: float, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps ``j0, j1`` of a prediction (step ``ts`` [s], ``horizon`` steps) around each grid
    time ``time_offset + k dt`` [s] and the weight ``w`` of ``j1`` (shared between calls: not
    to be modified)."""
    t = time_offset + dt * np.arange(n_steps + 1)
    j = np.clip(t / ts, 0.0, float(horizon))
    j0 = np.minimum(np.floor(j).astype(np.int64), horizon)
    j1 = np.minimum(j0 + 1, horizon)
    return j0, j1, j - j0


_Item = tuple[Branch, float] | tuple[PredictionArrays, np.ndarray]
"""A group member: one branch with its body radius [m], or packed branches with one radius
per branch."""


def _stacked(items: list[_Item]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Means ``(B, H+1, 4)``, covariances ``(B, H+1, 4, 4)`` (or their position blocks
    ``(B, H+1, 2, 2)`` when packed branches are among ``items``) and body radii ``(B,)`` [m]
    of a group's branches, in order (float64, C order: one type for the kernels)."""
    if len(items) == 1 and isinstance(items[0][0], PredictionArrays):
        arr, rad = items[0]
        means = np.ascontiguousarray(arr.means, dtype=float)
        return means, np.ascontiguousarray(arr.pos_covs, dtype=float), np.asarray(rad, dtype=float)
    branches = [x for x, _ in items if isinstance(x, Branch)]
    if len(branches) == len(items):
        means = np.stack([b.means for b in branches]).astype(float, copy=False)
        covs = np.stack([b.covs for b in branches]).astype(float, copy=False)
        return means, covs, np.array([r for _, r in items], dtype=float)
    means_l, covs_l, rad_l = [], [], []
    for x, r in items:
        if isinstance(x, PredictionArrays):
            means_l.append(x.means)
            covs_l.append(x.pos_covs)
            rad_l.append(np.asarray(r, dtype=float))
        else:
            means_l.append(x.means[None])
            covs_l.append(x.covs[None, :, :2, :2])
            rad_l.append(np.array([r], dtype=float))
    return (
        np.concatenate(means_l).astype(float, copy=False),
        np.concatenate(covs_l).astype(float, copy=False),
        np.concatenate(rad_l),
    )


def _resample(
    means: np.ndarray,
    covs: np.ndarray,
    grid: tuple[np.ndarray, ...],
    scale: np.ndarray,
    growth: np.ndarray | None,
    out: tuple[np.ndarray, ...],
) -> None:
    """Ellipses (centres, semi-axes, angles and, with ``growth``, the shape parameters grown by
    it: ``out``) of branches ``means (B, H+1, 4)``, ``covs (B, H+1, >=2, >=2)`` of one time
    grid, their means and position covariances interpolated linearly in time."""
    j0, j1, w = grid
    if growth is None:
        ok = _kernels.positions_finite(means, covs)
        if ok:
            _kernels.resample(means, covs, j0, j1, w, scale, out[0], out[1], out[2])
    else:
        ok = _kernels.resample_tracks(means, covs, j0, j1, w, scale, growth, *out)
    if not ok:
        check_finite("predicted means", means[:, :, :2])
        check_finite("predicted covariances", covs[:, :, :2, :2])


def _n_pedestrians(obstacles: Sequence[Prediction | PredictionArrays]) -> int:
    """Pedestrians of a list of predictions (one per :class:`Prediction`, ``n_pedestrians``
    per :class:`PredictionArrays`): the length of its radii."""
    return sum(p.n_pedestrians if isinstance(p, PredictionArrays) else 1 for p in obstacles)


def _grouped(
    predictions: Sequence[Prediction | PredictionArrays], radii: np.ndarray
) -> dict[tuple[float, int], list[_Item]]:
    """The branches with their body radii (``radii``: one per pedestrian), grouped by time grid
    ``(ts, horizon)``."""
    groups: dict[tuple[float, int], list[_Item]] = {}
    rad = radii.tolist()
    j = 0  # the first pedestrian of the next prediction
    for i, pred in enumerate(predictions):
        packed = isinstance(pred, PredictionArrays)
        if not (packed or isinstance(pred, Prediction)):
            raise InputError(
                f"obstacles[{i}] must be a prediction.contract.Prediction or a "
                f"prediction.arrays.PredictionArrays, got {type(pred).__name__}"
            )
        ts = pred.ts
        if not (isinstance(ts, float) and 0.0 < ts < math.inf):  # the fast path: a valid float
            check_positive(f"obstacles[{i}].ts", ts)
        group = groups.setdefault((float(ts), int(pred.horizon)), [])
        if isinstance(pred, PredictionArrays):
            m = pred.n_pedestrians
            group.append((pred, np.repeat(radii[j : j + m], pred.branch_counts)))
            j += m
        else:
            group += [(b, rad[j]) for b in pred.branches]
            j += 1
    return groups


def tracks_from_predictions(
    predictions: Sequence[Prediction | PredictionArrays],
    *,
    dt: float,
    n_steps: int,
    confidences: np.ndarray,
    time_offset: float = 0.0,
    radii: Sequence[float] | np.ndarray | None = None,
    chance_form: ChanceForm = "halfplane",
    scale: np.ndarray | None = None,
    inflate: float | None = None,
) -> ObstacleTracks:
    """Resample predictions onto the MPC grid ``t_k = time_offset + k dt`` [s].

    Means and position covariances are interpolated linearly in time (a convex combination of
    covariances stays positive semi-definite); beyond a prediction's horizon its last step is
    held. Each branch becomes one track, in the order of ``predictions`` and their branches
    (a :class:`~prediction.arrays.PredictionArrays` gives the tracks of the
    :class:`~prediction.contract.Prediction` list it packs); the ellipse at step ``k`` has the
    scale :func:`mahalanobis_radius` ``(confidences[k], chance_form)`` (or ``scale[k]``, when
    given: the same, computed once by the caller) and every branch of pedestrian ``i`` carries
    the body radius ``radii[i]`` [m] (default 0; one per :class:`Prediction`, one per packed
    pedestrian of a :class:`PredictionArrays`). With ``inflate`` [m], the shape parameters for
    that disc radius (:meth:`ObstacleTracks.shape_params`) are computed in the same pass.
    """
    check_positive("dt", dt)
    check_positive("time_offset", time_offset, allow_zero=True)
    confidences = check_shape("confidences", confidences, (n_steps + 1,))
    if scale is None:
        scale = mahalanobis_radius(confidences, chance_form)
    n_ped = _n_pedestrians(predictions)
    per = "prediction" if n_ped == len(predictions) else "pedestrian of the predictions"
    radii = np.zeros(n_ped) if radii is None else _check_radii(radii, n_ped, per)
    stacks = [(key, _stacked(items)) for key, items in _grouped(predictions, radii).items() if items]
    T = sum(means.shape[0] for _, (means, _, _) in stacks)
    if T == 0:
        return _empty_tracks(n_steps)
    centers, axes = np.empty((T, n_steps + 1, 2)), np.empty((T, n_steps + 1, 2))
    angles = np.empty((T, n_steps + 1))
    params = None if inflate is None else np.empty((T, n_steps + 1, 3))
    scale = np.ascontiguousarray(scale, dtype=float)
    row = 0
    for (ts, horizon), (means, covs, rad) in stacks:
        grid = _interpolation(float(time_offset), float(dt), int(n_steps), ts, horizon)
        rows = slice(row, row + means.shape[0])
        if params is None or inflate is None:
            _resample(means, covs, grid, scale, None, (centers[rows], axes[rows], angles[rows]))
        else:  # the growth of ObstacleTracks.growth(inflate)
            out = (centers[rows], axes[rows], angles[rows], params[rows])
            _resample(means, covs, grid, scale, float(inflate) + rad, out)
        row = rows.stop
    rad_all = np.concatenate([rad for _, (_, _, rad) in stacks])
    tracks = ObstacleTracks(centers, axes, angles, rad_all)
    if params is not None and inflate is not None:
        tracks._cache[float(inflate)] = params
    return tracks


def as_obstacle_tracks(
    obstacles: object,
    *,
    dt: float,
    n_steps: int,
    confidences: np.ndarray,
    time_offset: float = 0.0,
    radii: Sequence[float] | np.ndarray | None = None,
    chance_form: ChanceForm = "halfplane",
    scale: np.ndarray | None = None,
    inflate: float | None = None,
) -> ObstacleTracks:
    """Normalise any accepted obstacle input (see the module docstring) to tracks.

    ``None`` or an empty sequence means no obstacle. ``radii`` (one body radius [m] per
    predicted pedestrian, or per track of an :class:`ObstacleArrays`) must match the obstacles;
    ``scale``, ``inflate``: see :func:`tracks_from_predictions`.
    """
    if obstacles is None:
        if radii is not None:
            _check_radii(radii, 0, "obstacle")
        return _empty_tracks(n_steps)
    if isinstance(obstacles, ObstacleArrays):
        tracks = tracks_from_arrays(obstacles, n_steps)
        if radii is None:
            return tracks
        r = _check_radii(radii, obstacles.n_tracks, "ObstacleArrays track")
        return ObstacleTracks(tracks.centers, tracks.semi_axes, tracks.angles, r)
    if isinstance(obstacles, Prediction | PredictionArrays):
        obstacles = [obstacles]
    if isinstance(obstacles, Sequence) and not isinstance(obstacles, str | bytes):
        return tracks_from_predictions(
            list(obstacles),
            dt=dt,
            n_steps=n_steps,
            confidences=confidences,
            time_offset=time_offset,
            radii=radii,
            chance_form=chance_form,
            scale=scale,
            inflate=inflate,
        )
    raise InputError(
        "obstacles must be None, an ObstacleArrays or a list of Prediction / PredictionArrays, "
        f"got {type(obstacles).__name__}"
    )


@dataclass(frozen=True)
class SlotArrays:
    """Obstacle parameters of the solver for steps ``1..N``.

    Attributes
    ----------
    centers : ndarray, shape (N, n_slots, 2) [m]
    shape_params : ndarray, shape (N, n_slots, 3)
        ``(E11, E12, E22)`` of the inflated shape matrices [1/m^2].
    active : ndarray of bool, shape (N, n_slots)
        False for parked slots.
    n_dropped : int
        Largest number of tracks left out at one step (0 when all fit).
    """

    centers: np.ndarray
    shape_params: np.ndarray
    active: np.ndarray
    n_dropped: int


def fill_slots(out: np.ndarray, tracks: ObstacleTracks, ego_positions: np.ndarray, inflate: float) -> int:
    """Write the solver's slot parameters for steps ``1..N`` into ``out``: the nearest
    ellipses per step, the rest parked.

    Parameters
    ----------
    out : ndarray, shape (N, n_slots, 5)
        Per slot ``[cx, cy, E11, E12, E22]`` [m, m, 1/m^2, 1/m^2, 1/m^2] (e.g. the slot block of
        the solver's parameter vector).
    tracks : ObstacleTracks
        On the grid ``0..N``.
    ego_positions : ndarray, shape (N+1, 2)
        Guess of the ego centre per step [m] (the warm start); distances are measured from it
        to the ellipse boundary (centre distance minus inflated major semi-axis).
    inflate : float
        Ego disc radius [m], grown with each track's body radius.

    Returns
    -------
    int
        Largest number of tracks left out at one step (0 when all fit).
    """
    n_slots = out.shape[1]
    _kernels.fill_slots(
        out,
        tracks.centers,
        tracks.semi_axes,
        tracks.growth(inflate)[:, 0],
        tracks.shape_params(inflate),
        np.ascontiguousarray(ego_positions),
    )
    return max(0, tracks.n_tracks - n_slots)


def assign_slots(
    tracks: ObstacleTracks, ego_positions: np.ndarray, n_slots: int, inflate: float
) -> SlotArrays:
    """Fill the solver's slots with the nearest ellipses per step, parking the rest (see
    :func:`fill_slots`).

    Parameters
    ----------
    tracks : ObstacleTracks
        On the grid ``0..N``.
    ego_positions : ndarray, shape (N+1, 2)
        Guess of the ego centre per step [m].
    n_slots : int
    inflate : float
        Ego disc radius [m], grown with each track's body radius.
    """
    out = np.empty((ego_positions.shape[0] - 1, n_slots, 5))
    n_dropped = fill_slots(out, tracks, ego_positions, inflate)
    active = np.zeros(out.shape[:2], dtype=bool)
    active[:, : min(tracks.n_tracks, n_slots)] = True
    return SlotArrays(out[..., :2], out[..., 2:], active, n_dropped)


def ellipse_values(disc_positions: np.ndarray, tracks: ObstacleTracks, inflate: float) -> np.ndarray:
    """``(p - c)^T E (p - c)`` for every track, step and disc: shape ``(T, K, n_discs)``.

    ``disc_positions`` is ``(K, n_discs, 2)`` on the same grid as the tracks.
    """
    if tracks.n_tracks == 0:
        return np.zeros((0,) + disc_positions.shape[:2])
    return _quadratic(
        disc_positions[..., 0], disc_positions[..., 1], tracks.centers, tracks.shape_params(inflate)
    )


def _quadratic(px: np.ndarray, py: np.ndarray, centers: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``(p - c)^T E (p - c)`` ``(T, K, D)`` of disc positions ``px, py`` ``(K, D)`` in
    ellipses ``centers`` ``(T, K, 2)``, ``e = (E11, E12, E22)`` ``(T, K, 3)``."""
    dx = px[None] - centers[:, :, None, 0]
    dy = py[None] - centers[:, :, None, 1]
    e11, e12, e22 = e[:, :, None, 0], e[:, :, None, 1], e[:, :, None, 2]
    return e11 * dx * dx + 2.0 * e12 * dx * dy + e22 * dy * dy


def min_ellipse_value(
    states: np.ndarray, offsets: np.ndarray, tracks: ObstacleTracks, inflate: float
) -> float:
    """Smallest ``(p - c)^T E (p - c)`` over every track, disc and step ``1..N`` of
    ``states`` ``(N+1, 4)`` (discs at ``offsets`` [m] along the heading; ``inf`` without
    tracks)."""
    if tracks.n_tracks == 0:
        return math.inf
    return float(
        _kernels.min_ellipse_value(
            np.ascontiguousarray(states, dtype=float), offsets, tracks.centers, tracks.shape_params(inflate)
        )
    )
