"""The prediction contract consumed by planners and evaluation (``docs/prediction.md``, "Output contract").

Every predictor returns a :class:`Prediction`: a tuple of :class:`Branch` objects, each with
per-step means ``(H+1, 4)`` and covariances ``(H+1, 4, 4)`` of the pedestrian state
``[x, y, v, theta]``, the edge sequence it follows, the steps where it switched reference and
a probability ``weight``. :meth:`Prediction.ellipses` gives flat arrays for constraints.

What callers may rely on, as protocols: :class:`Predictor` (``predict``),
:class:`BatchPredictor` (also ``predict_many``: what the closed loop, the evaluation runner
and :class:`~prediction.fallback.FallbackPredictor` call when a predictor has it) and
:class:`ArrayPredictor` (also the packed arrays of :mod:`prediction.arrays`, a planner's
path without per-branch objects). :func:`as_batch_predictor` gives any predictor the batch
method.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from prediction.errors import InputError
from prediction.gaussian import chi2_quantile, ellipse_axes, shape_matrix_from_axes

if TYPE_CHECKING:  # arrays.py builds on this module
    from prediction.arrays import ArrayWorkspace, PredictionArrays

BRANCH_MODES = ("", "graph", "free", "stand", "start")
"""Values of :attr:`Branch.mode`."""


@dataclass(frozen=True, eq=False)
class Branch:
    """One mode of a prediction.

    Attributes
    ----------
    edges : tuple of str
        Ids of the graph edges followed, in order (empty for map-free predictors; for goal-based
        predictors such as the RL baseline, the goal name).
    means : ndarray, shape (H+1, 4)
        Mean state per step, ``[x, y, v, theta]`` in [m, m, m/s, rad]; row 0 is the initial state.
    covs : ndarray, shape (H+1, 4, 4)
        State covariance per step.
    switch_steps : tuple of int
        Step index at which each edge after the first became the reference
        (``len(switch_steps) == len(edges) - 1``).
    weight : float
        Branch probability; the weights of a prediction sum to 1.
    samples : ndarray or None, shape (S, H+1, 2)
        Sampled positions, for sample-based predictors (plots only).
    mode : str
        Which behaviour the branch stands for, for predictors that mix modes (see
        :data:`BRANCH_MODES`): ``"graph"`` (follows ``edges``), ``"free"`` (free walking at the
        observed velocity, no edges), ``"stand"`` (standing or waiting, no edges), ``"start"``
        (waits, then starts to walk along ``edges``). ``""``: not labelled.
    """

    edges: tuple[str, ...]
    means: np.ndarray
    covs: np.ndarray
    switch_steps: tuple[int, ...] = ()
    weight: float = 1.0
    samples: np.ndarray | None = field(default=None, repr=False)
    mode: str = ""

    @classmethod
    def trusted(
        cls,
        edges: tuple[str, ...],
        means: np.ndarray,
        covs: np.ndarray,
        switch_steps: tuple[int, ...],
        weight: float,
        mode: str = "",
    ) -> Branch:
        """Construct without the dataclass machinery (same object; for producers of many
        branches, e.g. :meth:`prediction.arrays.PredictionArrays.to_prediction`)."""
        self = object.__new__(cls)
        self.__dict__.update(
            edges=edges,
            means=means,
            covs=covs,
            switch_steps=switch_steps,
            weight=weight,
            samples=None,
            mode=mode,
        )
        return self

    @property
    def positions(self) -> np.ndarray:
        """Mean positions, shape (H+1, 2) [m]."""
        return self.means[:, :2]

    @property
    def position_covs(self) -> np.ndarray:
        """Position covariances, shape (H+1, 2, 2) [m^2]."""
        return self.covs[:, :2, :2]


@dataclass(frozen=True)
class EllipseArrays:
    """Flat per-branch, per-step confidence ellipses of a prediction.

    Attributes
    ----------
    confidence : float
        Probability mass inside each ellipse (marginal, per step).
    centers : ndarray, shape (n_branches, H+1, 2) [m]
    semi_axes : ndarray, shape (n_branches, H+1, 2) [m], major axis first
    angles : ndarray, shape (n_branches, H+1) [rad], orientation of the major axis
    shape_matrices : ndarray, shape (n_branches, H+1, 2, 2)
        ``E`` such that ``(z - c)^T E (z - c) <= 1`` is the inside.
    weights : ndarray, shape (n_branches,)
    """

    confidence: float
    centers: np.ndarray
    semi_axes: np.ndarray
    angles: np.ndarray
    shape_matrices: np.ndarray
    weights: np.ndarray

    def inflated_shape_matrices(self, radius: float) -> np.ndarray:
        """Shape matrices of ellipses that contain each ellipse grown by a disc of ``radius``
        [m] (Minkowski sum; see :func:`prediction.gaussian.inflate_axes`)."""
        return shape_matrix_from_axes(self.semi_axes, self.angles, inflate=radius)


@dataclass(frozen=True)
class Prediction:
    """Output of :meth:`Predictor.predict` for one pedestrian.

    Attributes
    ----------
    ts : float
        Sampling time [s].
    horizon : int
        Number of predicted steps ``H``; arrays have ``H + 1`` rows.
    branches : tuple of Branch
    """

    ts: float
    horizon: int
    branches: tuple[Branch, ...]

    def __post_init__(self) -> None:
        if not self.branches:
            raise InputError("a Prediction needs at least one branch")
        for b in self.branches:
            if b.means.shape != (self.horizon + 1, 4) or b.covs.shape != (self.horizon + 1, 4, 4):
                raise InputError(
                    f"branch {b.edges}: means/covs must have shapes ({self.horizon + 1}, 4) and "
                    f"({self.horizon + 1}, 4, 4), got {b.means.shape} and {b.covs.shape}"
                )

    @classmethod
    def trusted(cls, ts: float, horizon: int, branches: tuple[Branch, ...]) -> Prediction:
        """Construct without the shape checks (for producers whose branches have the right
        shapes by construction)."""
        self = object.__new__(cls)
        self.__dict__.update(ts=ts, horizon=horizon, branches=branches)
        return self

    @property
    def n_branches(self) -> int:
        """Number of branches."""
        return len(self.branches)

    @property
    def weights(self) -> np.ndarray:
        """Branch probabilities, shape (n_branches,)."""
        return np.array([b.weight for b in self.branches])

    @property
    def means(self) -> np.ndarray:
        """Stacked means, shape (n_branches, H+1, 4)."""
        return np.stack([b.means for b in self.branches])

    @property
    def covs(self) -> np.ndarray:
        """Stacked covariances, shape (n_branches, H+1, 4, 4)."""
        return np.stack([b.covs for b in self.branches])

    @property
    def times(self) -> np.ndarray:
        """Time of each step relative to the prediction start [s], shape (H+1,)."""
        return self.ts * np.arange(self.horizon + 1)

    def ellipses(self, confidence: float = 0.99) -> EllipseArrays:
        """Per-branch, per-step ``confidence`` ellipses of the position (chi2, 2 dof)."""
        chi2_quantile(confidence)  # validates
        covs = self.covs[:, :, :2, :2]
        axes, angles = ellipse_axes(covs, confidence)
        return EllipseArrays(
            confidence=float(confidence),
            centers=self.means[:, :, :2].copy(),
            semi_axes=axes,
            angles=angles,
            shape_matrices=shape_matrix_from_axes(axes, angles),
            weights=self.weights,
        )

    def prune(self, edges_taken: tuple[str, ...] | list[str]) -> Prediction:
        """Keep the branches consistent with a known sequence of edges (the paper's pruning).

        A branch is consistent when its edge sequence and ``edges_taken`` agree on their common
        prefix. Weights are renormalised. If no branch is consistent, the prediction is
        returned unchanged rather than empty (a mismatch is the evaluation's business).
        """
        taken = tuple(edges_taken)
        keep = [b for b in self.branches if b.edges[: len(taken)] == taken[: len(b.edges)]]
        if not keep or len(keep) == len(self.branches):
            return self
        total = sum(b.weight for b in keep)
        if total <= 0:
            total = float(len(keep))
            keep = [_reweight(b, 1.0) for b in keep]
        return Prediction(self.ts, self.horizon, tuple(_reweight(b, b.weight / total) for b in keep))

    def most_likely(self) -> Branch:
        """The branch with the highest weight (first one on ties)."""
        return self.branches[int(np.argmax(self.weights))]

    def mixture_moments(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(H+1, 4)`` and covariance ``(H+1, 4, 4)`` of the weighted branch mixture."""
        w = self.weights / self.weights.sum()
        m = self.means
        mean = np.einsum("b,bkn->kn", w, m)
        d = m - mean
        cov = np.einsum("b,bkij->kij", w, self.covs) + np.einsum("b,bki,bkj->kij", w, d, d)
        return mean, cov


def _reweight(branch: Branch, weight: float) -> Branch:
    return replace(branch, weight=weight)


@runtime_checkable
class Predictor(Protocol):
    """Anything with ``predict(state, *, horizon, cov0=None) -> Prediction``.

    Implementations must be pure (no state changed by ``predict``) and deterministic for a
    fixed seed. ``ts`` is the sampling time of the returned prediction [s].
    """

    name: str
    ts: float

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None) -> Prediction:
        """Predict ``horizon`` steps from ``state = [x, y, v, theta]``."""
        ...


@runtime_checkable
class BatchPredictor(Predictor, Protocol):
    """A :class:`Predictor` that predicts many pedestrians in one call.

    ``predict_many(states, *, horizon, cov0=None)`` takes ``states (n, 4)`` (rows
    ``[x, y, v, theta]`` [m, m, m/s, rad]) and ``cov0`` ``(n, 4, 4)`` or ``(4, 4)`` (None:
    the predictor's default), and returns ``n`` predictions, the ``i``-th equal to
    ``predict(states[i], horizon=horizon, cov0=cov0[i])``. Implementations may take more
    keywords with defaults (e.g. ``histories``). Shipped: :class:`~prediction.LQRPredictor`,
    :class:`~prediction.imm.IMMPredictor`, :class:`~prediction.fallback.FallbackPredictor`;
    :func:`as_batch_predictor` adds the method to any other predictor.
    """

    def predict_many(
        self, states: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None
    ) -> Sequence[Prediction]:
        """Predict ``horizon`` steps from every row of ``states``."""
        ...


@runtime_checkable
class ArrayPredictor(BatchPredictor, Protocol):
    """A :class:`BatchPredictor` whose predictions also come as packed arrays
    (:class:`~prediction.arrays.PredictionArrays`, no per-branch Python object): the array
    path of :class:`~prediction.LQRPredictor`.

    ``predict_arrays(state, ...)`` is one pedestrian (the values of ``predict``),
    ``predict_batch_arrays(states, ...)`` many (the values of ``predict_many``; pedestrian
    ``i``: rows ``offsets[i]:offsets[i+1]``). ``full_cov``: also the full covariances;
    ``dtype``: float64 or float32; ``workspace``: reused output buffers (the result is then
    overwritten by the next call with the same workspace).
    """

    def predict_arrays(
        self,
        state: np.ndarray,
        *,
        horizon: int,
        cov0: np.ndarray | None = None,
        full_cov: bool = False,
        dtype: Any = np.float64,
        workspace: ArrayWorkspace | None = None,
    ) -> PredictionArrays:
        """Predict ``horizon`` steps of one pedestrian as packed arrays."""
        ...

    def predict_batch_arrays(
        self,
        states: np.ndarray,
        *,
        horizon: int,
        cov0: np.ndarray | None = None,
        full_cov: bool = False,
        dtype: Any = np.float64,
        workspace: ArrayWorkspace | None = None,
    ) -> PredictionArrays:
        """Predict ``horizon`` steps of every row of ``states`` as one packed structure."""
        ...


class _LoopBatch:
    """A :class:`Predictor` given ``predict_many`` as a loop over its ``predict``."""

    def __init__(self, predictor: Predictor) -> None:
        self.predictor = predictor
        self.name, self.ts = predictor.name, predictor.ts

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None) -> Prediction:
        """The wrapped predictor's ``predict``."""
        return self.predictor.predict(state, horizon=horizon, cov0=cov0)

    def predict_many(
        self, states: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None
    ) -> list[Prediction]:
        """``predict`` of every row of ``states`` (``cov0``: ``(n, 4, 4)``, ``(4, 4)`` or
        None)."""
        states = np.asarray(states, dtype=float)
        if states.ndim != 2 or states.shape[1] != 4:
            raise InputError(f"states must have shape (n, 4), got {states.shape}")
        c = None if cov0 is None else np.asarray(cov0, dtype=float)
        covs = [None] * len(states) if c is None else [c] * len(states) if c.ndim == 2 else list(c)
        if len(covs) != len(states):
            raise InputError(f"cov0: one (4, 4) covariance per state expected, got {len(covs)}")
        return [self.predict(s, horizon=horizon, cov0=ci) for s, ci in zip(states, covs, strict=True)]

    def __repr__(self) -> str:
        return f"as_batch_predictor({self.predictor!r})"


def as_batch_predictor(predictor: Predictor) -> BatchPredictor:
    """``predictor`` itself when it is a :class:`BatchPredictor`, else ``predictor`` with a
    ``predict_many`` that loops over its ``predict`` (same name, ``ts`` and predictions)."""
    if isinstance(predictor, BatchPredictor):
        return predictor
    return _LoopBatch(predictor)
