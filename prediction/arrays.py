"""Array-native predictions: one structure of arrays for one pedestrian or a batch.

:class:`PredictionArrays` holds every branch of every pedestrian in a few packed arrays
(branches of pedestrian ``i`` are rows ``offsets[i]:offsets[i+1]``), with no per-branch Python
object, for planners and batch evaluation. :class:`prediction.contract.Prediction` (a tuple of
:class:`~prediction.contract.Branch`) stays the friendly view; :meth:`PredictionArrays.to_prediction`
and :meth:`PredictionArrays.from_predictions` convert between the two without changing a value
(float64).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from prediction.contract import Branch, EllipseArrays, Prediction
from prediction.errors import InputError, ParameterError
from prediction.gaussian import chi2_quantile, ellipse_axes, shape_matrix_from_axes

_FLOATS = (np.dtype(np.float64), np.dtype(np.float32))
"""The float types of :class:`PredictionArrays`, the default (float64) first."""


def check_dtype(dtype: Any) -> np.dtype:
    """``dtype`` as float64 or float32, else :class:`ParameterError` naming ``dtype``."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        dt = None
    if dt is None or dt not in _FLOATS:
        raise ParameterError(f"dtype must be float64 or float32, got {dtype!r}")
    return dt


@dataclass(frozen=True, eq=False)
class PredictionArrays:
    """Packed prediction of ``m`` pedestrians, ``B`` branches in all.

    Attributes
    ----------
    ts : float
        Sampling time [s].
    horizon : int
        Number of predicted steps ``H``; arrays have ``H + 1`` steps (step 0: the start state).
    means : ndarray, shape (B, H+1, 4)
        Mean state ``[x, y, v, theta]`` per branch and step [m, m, m/s, rad].
    pos_covs : ndarray, shape (B, H+1, 2, 2)
        Position covariance per branch and step [m^2] (a view of ``covs`` when that is set).
    weights : ndarray, shape (B,), float64
        Branch probabilities; they sum to 1 over each pedestrian's branches.
    edges : ndarray, shape (B, D), int64
        Edges followed, as indices into ``edge_ids``, in order; -1 pads the shorter sequences
        (a map-free branch is all -1).
    switch_steps : ndarray, shape (B, D), int64
        Step at which ``edges[:, j]`` became the reference (0 for the first edge), -1 padded.
    offsets : ndarray, shape (m+1,), int64
        Branches of pedestrian ``i`` are rows ``offsets[i]:offsets[i+1]``, ordered by edge
        sequence as in :class:`~prediction.contract.Prediction`.
    edge_ids : tuple of str
        Names of the edge indices.
    covs : ndarray, shape (B, H+1, 4, 4), or None
        Full state covariances (``full_cov=True``); needed by :meth:`to_prediction`.
    modes : tuple of str
        :attr:`Branch.mode` per branch; empty when none is labelled.
    """

    ts: float
    horizon: int
    means: np.ndarray
    pos_covs: np.ndarray
    weights: np.ndarray
    edges: np.ndarray
    switch_steps: np.ndarray
    offsets: np.ndarray
    edge_ids: tuple[str, ...]
    covs: np.ndarray | None = None
    modes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        B, S = self.means.shape[0], self.horizon + 1
        if self.means.shape != (B, S, 4) or self.pos_covs.shape != (B, S, 2, 2):
            raise InputError(
                f"means/pos_covs must have shapes (B, {S}, 4) and (B, {S}, 2, 2), got "
                f"{self.means.shape} and {self.pos_covs.shape}"
            )
        if self.covs is not None and self.covs.shape != (B, S, 4, 4):
            raise InputError(f"covs must have shape ({B}, {S}, 4, 4), got {self.covs.shape}")
        if (
            self.weights.shape != (B,)
            or self.edges.shape[0] != B
            or self.switch_steps.shape != self.edges.shape
            or int(self.offsets[-1]) != B
        ):
            raise InputError(f"weights, edges, switch_steps and offsets must describe {B} branches")
        if self.modes and len(self.modes) != B:
            raise InputError(f"modes must be empty or have {B} entries, got {len(self.modes)}")

    @classmethod
    def trusted(
        cls,
        ts: float,
        horizon: int,
        means: np.ndarray,
        pos_covs: np.ndarray,
        weights: np.ndarray,
        edges: np.ndarray,
        switch_steps: np.ndarray,
        offsets: np.ndarray,
        edge_ids: tuple[str, ...],
        covs: np.ndarray | None,
        modes: tuple[str, ...] = (),
    ) -> PredictionArrays:
        """Construct without the shape checks (for producers that build consistent arrays,
        such as the compiled predictor)."""
        self = object.__new__(cls)
        object.__setattr__(
            self,
            "__dict__",
            {
                "ts": ts,
                "horizon": horizon,
                "means": means,
                "pos_covs": pos_covs,
                "weights": weights,
                "edges": edges,
                "switch_steps": switch_steps,
                "offsets": offsets,
                "edge_ids": edge_ids,
                "covs": covs,
                "modes": modes,
            },
        )
        return self

    # ------------------------------------------------------------------ shape
    @property
    def n_branches(self) -> int:
        """Number of branches ``B`` (all pedestrians)."""
        return int(self.means.shape[0])

    @property
    def n_pedestrians(self) -> int:
        """Number of pedestrians ``m``."""
        return int(self.offsets.shape[0] - 1)

    @property
    def branch_counts(self) -> np.ndarray:
        """Branches per pedestrian, shape (m,)."""
        return np.diff(self.offsets)

    @property
    def dtype(self) -> np.dtype:
        """Float type of the means and covariances."""
        return self.means.dtype

    @property
    def positions(self) -> np.ndarray:
        """Mean positions, shape (B, H+1, 2) [m] (a view)."""
        return self.means[:, :, :2]

    @property
    def times(self) -> np.ndarray:
        """Time of each step relative to the prediction start [s], shape (H+1,)."""
        return self.ts * np.arange(self.horizon + 1)

    def branches_of(self, i: int) -> slice:
        """Rows of pedestrian ``i``."""
        if not 0 <= i < self.n_pedestrians:
            raise InputError(f"pedestrian index must be in [0, {self.n_pedestrians}), got {i}")
        return slice(int(self.offsets[i]), int(self.offsets[i + 1]))

    def pedestrian(self, i: int) -> PredictionArrays:
        """The prediction of pedestrian ``i`` alone (views, no copy; edge columns trimmed to its
        longest branch, as a prediction of that pedestrian alone has them)."""
        sl = self.branches_of(i)
        edges = self.edges[sl]
        depth = max(1, int((edges >= 0).sum(axis=1).max())) if len(edges) else 1
        return PredictionArrays(
            self.ts,
            self.horizon,
            self.means[sl],
            self.pos_covs[sl],
            self.weights[sl],
            edges[:, :depth],
            self.switch_steps[sl, :depth],
            np.array([0, sl.stop - sl.start], np.int64),
            self.edge_ids,
            None if self.covs is None else self.covs[sl],
            self.modes[sl] if self.modes else (),
        )

    # ------------------------------------------------------------------ ellipses
    def ellipses(self, confidence: float = 0.99) -> EllipseArrays:
        """Per-branch, per-step ``confidence`` ellipses of the position (chi2, 2 dof),
        vectorised over all branches of all pedestrians (same values as
        :meth:`Prediction.ellipses`). Centres and semi-axes [m], angles [rad]."""
        chi2_quantile(confidence)  # validates
        axes, angles = ellipse_axes(self.pos_covs, confidence)
        return EllipseArrays(
            confidence=float(confidence),
            centers=self.means[:, :, :2].copy(),
            semi_axes=axes,
            angles=angles,
            shape_matrices=shape_matrix_from_axes(axes, angles),
            weights=self.weights.copy(),
        )

    def shape_matrices(self, confidence: float = 0.99, inflate: float = 0.0) -> np.ndarray:
        """Shape matrices ``E (B, H+1, 2, 2)`` [1/m^2] of the ``confidence`` ellipses, optionally
        containing each ellipse grown by a disc of radius ``inflate`` [m]."""
        chi2_quantile(confidence)
        axes, angles = ellipse_axes(self.pos_covs, confidence)
        return shape_matrix_from_axes(axes, angles, inflate=inflate)

    # ------------------------------------------------------------------ conversions
    def to_prediction(self, i: int = 0) -> Prediction:
        """The :class:`Prediction` view of pedestrian ``i`` (branch arrays are views, float64).

        Raises
        ------
        ParameterError
            Without full covariances (predict with ``full_cov=True``).
        InputError
            Bad index, or a pedestrian without branches.
        """
        if self.covs is None:
            raise ParameterError("to_prediction needs the full covariances: predict with full_cov=True")
        lo, hi = int(self.offsets[i]), int(self.offsets[i + 1])
        if not 0 <= i < self.n_pedestrians or hi == lo:
            self.branches_of(i)  # raises for a bad index
            raise InputError(f"pedestrian {i} has no branches")
        means = list(np.asarray(self.means[lo:hi], dtype=np.float64))
        covs = list(np.asarray(self.covs[lo:hi], dtype=np.float64))
        ids = self.edge_ids
        modes = self.modes[lo:hi] if self.modes else ("",) * (hi - lo)
        branches = []
        for b, (row, sw, w) in enumerate(
            zip(
                self.edges[lo:hi].tolist(),
                self.switch_steps[lo:hi].tolist(),
                self.weights[lo:hi].tolist(),
                strict=True,
            )
        ):
            n = row.index(-1) if -1 in row else len(row)
            branches.append(
                Branch.trusted(
                    tuple([ids[k] for k in row[:n]]), means[b], covs[b], tuple(sw[1:n]), w, modes[b]
                )
            )
        return Prediction.trusted(self.ts, self.horizon, tuple(branches))

    def to_predictions(self) -> list[Prediction]:
        """:meth:`to_prediction` of every pedestrian."""
        return [self.to_prediction(i) for i in range(self.n_pedestrians)]

    @classmethod
    def from_prediction(cls, prediction: Prediction, edge_ids: Sequence[str] = ()) -> PredictionArrays:
        """Pack one :class:`Prediction` (see :meth:`from_predictions`)."""
        return cls.from_predictions([prediction], edge_ids)

    @classmethod
    def from_predictions(
        cls,
        predictions: Sequence[Prediction],
        edge_ids: Sequence[str] = (),
        *,
        ts: float | None = None,
        horizon: int | None = None,
    ) -> PredictionArrays:
        """Pack predictions of several pedestrians (same ``ts`` and ``horizon``).

        Parameters
        ----------
        predictions : sequence of Prediction
        edge_ids : sequence of str
            Edge names to index first (e.g. the graph's ``edge_ids``); names met in the
            branches and missing here are appended.
        ts, horizon : optional
            Needed only for an empty ``predictions``.

        Samples of sample-based predictors are not kept.
        """
        preds = list(predictions)
        if not preds:
            if ts is None or horizon is None:
                raise InputError("an empty list of predictions needs ts and horizon")
            return _empty(float(ts), int(horizon), tuple(edge_ids))
        ts0, h0 = preds[0].ts, preds[0].horizon
        for p in preds:
            if p.ts != ts0 or p.horizon != h0:
                raise InputError(
                    f"predictions must share ts and horizon: got ({p.ts}, {p.horizon}) and ({ts0}, {h0})"
                )
        ids = list(edge_ids)
        index = {e: i for i, e in enumerate(ids)}
        branches = [b for p in preds for b in p.branches]
        depth = max(1, max(len(b.edges) for b in branches))
        edges = np.full((len(branches), depth), -1, np.int64)
        sw = np.full((len(branches), depth), -1, np.int64)
        for r, b in enumerate(branches):
            for j, e in enumerate(b.edges):
                if e not in index:
                    index[e] = len(ids)
                    ids.append(e)
                edges[r, j] = index[e]
            if b.edges:
                sw[r, 0] = 0
                sw[r, 1 : len(b.edges)] = b.switch_steps[: len(b.edges) - 1]
        covs = np.stack([b.covs for b in branches]).astype(np.float64, copy=False)
        modes = tuple(b.mode for b in branches)
        offsets = np.cumsum([0] + [p.n_branches for p in preds]).astype(np.int64)
        return cls(
            float(ts0),
            int(h0),
            np.stack([b.means for b in branches]).astype(np.float64, copy=False),
            covs[:, :, :2, :2],
            np.array([b.weight for b in branches], dtype=np.float64),
            edges,
            sw,
            offsets,
            tuple(ids),
            covs,
            modes if any(modes) else (),
        )

    def astype(self, dtype: object, *, full_cov: bool | None = None) -> PredictionArrays:
        """A copy in ``dtype`` (float64 or float32); ``full_cov=False`` drops the full
        covariances (keeping the position blocks), True requires them."""
        dt = check_dtype(dtype)
        keep = self.covs is not None if full_cov is None else bool(full_cov)
        if keep and self.covs is None:
            raise ParameterError("full_cov=True needs full covariances, and these arrays have none")
        covs = self.covs.astype(dt) if keep and self.covs is not None else None
        pos = covs[:, :, :2, :2] if covs is not None else np.ascontiguousarray(self.pos_covs, dtype=dt)
        return PredictionArrays(
            self.ts,
            self.horizon,
            self.means.astype(dt),
            pos,
            self.weights.copy(),
            self.edges.copy(),
            self.switch_steps.copy(),
            self.offsets.copy(),
            self.edge_ids,
            covs,
            self.modes,
        )

    @staticmethod
    def concatenate(parts: Sequence[PredictionArrays]) -> PredictionArrays:
        """Pedestrians of several packed predictions, in order, as one (same ``ts`` and
        ``horizon``; edge names merged; full covariances kept only when all parts have them)."""
        parts = list(parts)
        if not parts:
            raise InputError("concatenate needs at least one PredictionArrays")
        first = parts[0]
        if any(p.ts != first.ts or p.horizon != first.horizon for p in parts):
            raise InputError("PredictionArrays to concatenate must share ts and horizon")
        ids = list(first.edge_ids)
        index = {e: i for i, e in enumerate(ids)}
        depth = max(p.edges.shape[1] for p in parts)
        edges, sw = [], []
        for p in parts:
            remap = np.array([index.setdefault(e, len(index)) for e in p.edge_ids] + [-1], np.int64)
            pad = depth - p.edges.shape[1]
            edges.append(np.pad(remap[p.edges], ((0, 0), (0, pad)), constant_values=-1))
            sw.append(np.pad(p.switch_steps, ((0, 0), (0, pad)), constant_values=-1))
        ids = sorted(index, key=index.__getitem__)
        full_covs = [p.covs for p in parts if p.covs is not None]
        covs = np.concatenate(full_covs) if len(full_covs) == len(parts) else None
        counts = np.concatenate([p.branch_counts for p in parts])
        modes = sum((p.modes or ("",) * p.n_branches for p in parts), ())
        return PredictionArrays(
            first.ts,
            first.horizon,
            np.concatenate([p.means for p in parts]),
            covs[:, :, :2, :2] if covs is not None else np.concatenate([p.pos_covs for p in parts]),
            np.concatenate([p.weights for p in parts]),
            np.concatenate(edges),
            np.concatenate(sw),
            np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            tuple(ids),
            covs,
            modes if any(modes) else (),
        )


class ArrayWorkspace:
    """Output buffers reused across array predictions (a planner's loop): once the buffers are
    large enough, a prediction allocates no output memory (no page faults).

    The arrays of a :class:`PredictionArrays` made with a workspace are views of its buffers:
    the next prediction with the same workspace overwrites them (copy what must be kept).

    Parameters
    ----------
    headroom : float
        A buffer that is too small is replaced by one this factor larger than needed (>= 1).
    """

    def __init__(self, headroom: float = 1.25) -> None:
        if not headroom >= 1.0:
            raise ParameterError(f"headroom must be >= 1, got {headroom!r}")
        self.headroom = float(headroom)
        self._buffers: dict[tuple, np.ndarray] = {}

    def array(self, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
        """A C-contiguous ``shape`` view of the buffer for this trailing shape and dtype."""
        key = (shape[1:], np.dtype(dtype))
        buf = self._buffers.get(key)
        if buf is None or buf.shape[0] < shape[0]:
            buf = np.empty((int(shape[0] * self.headroom) + 1,) + shape[1:], dtype)
            self._buffers[key] = buf
        return buf[: shape[0]]

    @property
    def nbytes(self) -> int:
        """Memory held by the buffers [bytes]."""
        return sum(b.nbytes for b in self._buffers.values())


def _empty(
    ts: float, horizon: int, edge_ids: tuple[str, ...], dtype: np.dtype = _FLOATS[0], full_cov: bool = False
) -> PredictionArrays:
    """A prediction of no pedestrian."""
    S = horizon + 1
    covs = np.empty((0, S, 4, 4), dtype) if full_cov else None
    return PredictionArrays(
        ts,
        horizon,
        np.empty((0, S, 4), dtype),
        covs[:, :, :2, :2] if covs is not None else np.empty((0, S, 2, 2), dtype),
        np.empty(0),
        np.full((0, 1), -1, np.int64),
        np.full((0, 1), -1, np.int64),
        np.zeros(1, np.int64),
        edge_ids,
        covs,
    )
