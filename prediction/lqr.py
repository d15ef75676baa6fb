"""LQRPredictor: the paper's branching LQR pedestrian prediction (Batkovic et al., ECC 2018).

Fast path ("reference" model): every straight edge has the same closed-loop error dynamics in its
own path frame, so ``A_K^s`` and the noise sums ``sum_j A_K^j W A_K^jT`` are precomputed once per
``(v_ref, params)``. A prediction is a tree of *segments* (one per edge followed); each segment's
whole mean and covariance sequence is one matrix product against the precomputed tables, and all
segments of a tree level (across pedestrians, in :meth:`LQRPredictor.predict_many`) are done in
one batch. The relinearised variant (the paper's comparison model) steps the unicycle one step at
a time, relinearising about the predicted mean, and shares the branching rules.

With numba the whole prediction is one compiled call (:func:`prediction._kernel.predict_filled`;
for one state with the defaults, :func:`prediction._kernel.predict_state` called without type
dispatch once the horizon is prepared) that returns packed arrays (:meth:`LQRPredictor.predict_arrays`,
:meth:`LQRPredictor.predict_batch_arrays`); :meth:`LQRPredictor.predict` wraps the same arrays
as a :class:`Prediction`. The numpy path pins BLAS to one thread around its small products
(:func:`set_blas_threads` to fix the pools once instead).
"""

from __future__ import annotations

import math
from collections import deque
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Literal, NamedTuple

import numpy as np

from prediction._kernel import (
    DONE,
    HAVE_NUMBA,
    INLINE_FILL_BYTES,
    TOO_LARGE,
    entry_point,
    fill_branches,
    index_roots,
    index_states,
    kernel_tables,
    pack_topology,
    predict_filled,
    predict_state,
)
from prediction.arrays import ArrayWorkspace, PredictionArrays, _empty, check_dtype
from prediction.contract import Branch, Prediction, Predictor
from prediction.errors import InputError, MapError, ParameterError
from prediction.graph import WalkGraph
from prediction.model import (
    EdgeDynamics,
    ModelParams,
    discretize_zoh,
    dlqr_gain,
    edge_dynamics,
    path_frame_transform,
    unicycle_jacobians,
    unicycle_rk4,
)
from prediction.validation import as_float_array, check_finite, check_psd, check_shape, check_state

try:  # pragma: no cover - threadpoolctl is a dependency; without it BLAS is left alone
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover
    ThreadpoolController = None

ModelVariant = Literal["reference", "relinearised"]
OffMapPolicy = Literal["error", "nearest"]
Backend = Literal["auto", "numpy", "numba"]


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class _Segment:
    """One edge followed by one branch of the tree, from step ``k0`` to ``k0 + len(means) - 1``."""

    ped: int
    edge: int
    k0: int
    x0: np.ndarray
    P0: np.ndarray
    weight: float
    stopped: bool = False
    parent: _Segment | None = None
    end: int = 0  # last relative step of the segment
    row: int = -1  # row of the segment in the batched result arrays
    means: np.ndarray | None = field(default=None, repr=False)
    covs: np.ndarray | None = field(default=None, repr=False)
    children: list[_Segment] = field(default_factory=list, repr=False)


class _Roots(NamedTuple):
    """Root segments as arrays (the compiled kernels' input): pedestrian, edge, weight,
    stopped reference, start mean ``(r, 4)`` and covariance ``(r, 16)``."""

    ped: np.ndarray
    edge: np.ndarray
    weight: np.ndarray
    stopped: np.ndarray
    x0: np.ndarray
    P0: np.ndarray

    @classmethod
    def of(cls, segs: list[_Segment]) -> _Roots:
        """The roots ``segs`` as arrays."""
        return cls(
            np.array([s.ped for s in segs], dtype=np.int64),
            np.array([s.edge for s in segs], dtype=np.int64),
            np.array([s.weight for s in segs], dtype=float),
            np.array([s.stopped for s in segs], dtype=np.bool_),
            np.array([s.x0 for s in segs], dtype=float).reshape(-1, 4),
            np.array([s.P0 for s in segs], dtype=float).reshape(-1, 16),
        )


class _Level(NamedTuple):
    """The segments of one reference speed in one tree level of the numpy path, with what
    phase 2 needs: path-frame start errors ``e0 (m, 4)``, start covariances in the path frame
    ``P0p (m, 16)``, the reference's start ``along_r0 (m,)`` [m] and speed ``v_r (m,)``
    [m/s], and the edges ``e (m,)``."""

    v_ref: float
    segs: list[_Segment]
    e0: np.ndarray
    P0p: np.ndarray
    along_r0: np.ndarray
    v_r: np.ndarray
    e: np.ndarray


class _Out(NamedTuple):
    """Output options of the array path."""

    full_cov: bool
    dtype: np.dtype
    workspace: ArrayWorkspace | None
    fill_limit: int  # kernel fills outputs up to this size [bytes] itself (-1: never)


class _Hot(NamedTuple):
    """A prepared hot path: the compiled entry and its arguments after the state."""

    entry: Any
    args: tuple


def _out_options(full_cov: bool, dtype: Any, workspace: ArrayWorkspace | None) -> _Out:
    """Checked output options (cached for the common ones)."""
    if workspace is None and (full_cov is True or full_cov is False):
        try:
            return _OUTS[full_cov, dtype]
        except (KeyError, TypeError):
            pass
    dt = check_dtype(dtype)
    if workspace is not None and not isinstance(workspace, ArrayWorkspace):
        raise ParameterError(f"workspace must be an ArrayWorkspace, got {type(workspace).__name__}")
    inline = workspace is None and dt == np.float64
    return _Out(bool(full_cov), dt, workspace, INLINE_FILL_BYTES if inline else -1)


_FLOAT_NAMES: tuple[Any, ...] = (
    np.float64,
    np.float32,
    "float64",
    "float32",
    float,
    np.dtype(np.float64),
    np.dtype(np.float32),
)
_OUTS: dict[tuple[bool, Any], _Out] = {}
_OUTS.update({(f, t): _out_options(f, t, None) for f in (False, True) for t in _FLOAT_NAMES})
_FULL64 = _OUTS[True, np.float64]

_F8 = np.dtype(np.float64)
_NO_STATE = np.empty(0)  # the hot path's stand-in for a state that is not numeric


def _entry_type(state: Any) -> bool:
    """Whether ``state`` is an ndarray of the type the hot path's entry is compiled for when it
    has shape ``(4,)`` (float64, C order, aligned, writeable; the kernel only reads it), so that
    it is passed without a copy."""
    if type(state) is not np.ndarray or state.dtype is not _F8:
        return False
    flags = state.flags
    return bool(flags.carray and flags.writeable)


_BLAS: dict[str, Any] = {"controller": None, "fixed": False}


def _blas_single_thread() -> AbstractContextManager:
    """Context that pins the BLAS thread pools to one thread for the numpy path's small
    products (a second thread only adds contention on them; ~10 us per call), unless
    :func:`set_blas_threads` fixed the pools or threadpoolctl is missing."""
    if _BLAS["fixed"] or ThreadpoolController is None:
        return nullcontext()
    if _BLAS["controller"] is None:
        _BLAS["controller"] = ThreadpoolController()  # scans the loaded libraries once
    return _BLAS["controller"].limit(limits=1, user_api="blas")


def set_blas_threads(n: int | None) -> None:
    """Fix the BLAS thread pools of the whole process at ``n`` threads (``1`` suits the numpy
    path of the predictor), instead of pinning them around each numpy-path prediction.

    ``None`` goes back to the per-call pin (the pools keep their current size). Needs
    ``threadpoolctl``.

    Raises
    ------
    ParameterError
        ``n`` not None nor a positive integer, or threadpoolctl missing.
    """
    if n is None:
        _BLAS["fixed"] = False
        return
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ParameterError(f"n must be a positive number of threads or None, got {n!r}")
    if ThreadpoolController is None:
        raise ParameterError("set_blas_threads needs threadpoolctl: pip install threadpoolctl")
    ThreadpoolController().limit(limits=int(n), user_api="blas")
    _BLAS["fixed"] = True


_COS_REVERSAL = math.cos(math.radians(135.0))
"""A successor more than 135 deg from the pedestrian's heading would reverse it (a U-turn)."""


def _check_options(
    graph: object, model: object, off_map: object, backend: object, heading_consistent: bool
) -> None:
    """The constructor's argument checks (see :class:`LQRPredictor`)."""
    if not isinstance(graph, WalkGraph):
        raise InputError(f"graph must be a WalkGraph, got {type(graph).__name__}")
    if model not in ("reference", "relinearised"):
        raise ParameterError(f"model must be 'reference' or 'relinearised', got {model!r}")
    if not (off_map in ("error", "nearest") or hasattr(off_map, "predict")):
        raise ParameterError(f"off_map must be 'error', 'nearest' or a predictor, got {off_map!r}")
    if backend not in ("auto", "numpy", "numba"):
        raise ParameterError(f"backend must be 'auto', 'numpy' or 'numba', got {backend!r}")
    if backend == "numba" and not HAVE_NUMBA:
        raise ParameterError("backend='numba' needs numba: pip install 'pedmpc[fast]'")
    if heading_consistent and model != "reference":
        raise ParameterError("heading_consistent applies to the reference model only")


class LQRPredictor(Predictor):
    """Branching LQR prediction of a pedestrian on a :class:`WalkGraph`.

    Parameters
    ----------
    graph : WalkGraph
        The map's walking strips.
    params : ModelParams
        Model parameters (defaults: the paper's).
    model : {"reference", "relinearised"}
        ``"reference"``: linearised about each edge's moving reference (the paper's model, fast
        path). ``"relinearised"``: the unicycle relinearised about the current predicted mean at
        every step (the paper's comparison variant; much slower).
    off_map : {"error", "nearest"} or Predictor
        What to do with a state on no strip: raise :class:`MapError`, snap to the nearest strip
        whose heading agrees, or delegate to another predictor (e.g. constant velocity).
    initial_cov : ndarray (4, 4) or None
        Default ``cov0`` of :meth:`predict` (None: one step of process noise, ``params.W``).
    name : str
        Name used in tables and plots.
    backend : {"auto", "numpy", "numba"}
        Implementation of the fast reference model: vectorised numpy, or a compiled kernel
        (needs ``numba``: ``pip install 'pedmpc[fast]'``); ``"auto"`` takes numba when it is
        installed. Both give the same result (tested).
    heading_consistent : bool
        False (default): the paper's model. True: every segment (the roots given to
        :meth:`predict_rooted` and every branch after a switch) starts from the state whose
        linearised along-strip and lateral speeds equal the velocity it arrives with
        (:func:`heading_consistent_state`), instead of taking the speed state as the along-strip
        speed and ``v_ref * (theta - theta_ref)`` as the lateral speed, which overshoots at
        large heading differences (turns). Reference model only.
    """

    def __init__(
        self,
        graph: WalkGraph,
        params: ModelParams | None = None,
        *,
        model: ModelVariant = "reference",
        off_map: OffMapPolicy | Predictor = "error",
        initial_cov: np.ndarray | None = None,
        name: str | None = None,
        backend: Backend = "auto",
        heading_consistent: bool = False,
    ) -> None:
        _check_options(graph, model, off_map, backend, heading_consistent)
        self.graph = graph
        self.params = params or ModelParams()
        self.model = model
        self.off_map = off_map
        self.backend = ("numba" if HAVE_NUMBA else "numpy") if backend == "auto" else backend
        self.heading_consistent = bool(heading_consistent)
        self.ts = self.params.ts
        self.name = name or ("lqr" if model == "reference" else "lqr-relinearised")
        P0 = self.params.W if initial_cov is None else initial_cov
        self.initial_cov = check_psd("initial_cov", check_shape("initial_cov", P0, (4, 4)))
        if not self.params.noise_isotropic and model == "reference":
            raise ParameterError(
                "the fast reference model needs W isotropic in (x, y) (W[0,0] == W[1,1], no "
                "position cross terms); use model='relinearised' for anisotropic noise"
            )
        self._stepwise_flag = False
        self._edge_tables(graph)
        self._kernel_inputs(graph.arrays()["half_width"])

    def __getstate__(self) -> dict[str, Any]:
        """The state to pickle (process and Ray workers), without the hot path's compiled
        entries (not picklable; the first call of each horizon prepares them again)."""
        state = self.__dict__.copy()
        state["_hot"] = ({}, {})
        return state

    @property
    def _stepwise(self) -> bool:
        """True: the step-by-step reference implementation instead of the fast paths (tests)."""
        return self._stepwise_flag

    @_stepwise.setter
    def _stepwise(self, value: bool) -> None:
        self._stepwise_flag = bool(value)
        for plans in self._hot:  # the compiled hot path is off while stepping
            plans.clear()

    def _edge_tables(self, graph: WalkGraph) -> None:
        """Per-edge data of the numpy path (computed once): geometry, reference speeds,
        successors (indices, in the graph's order), path-frame rotations and speed tables."""
        arr = graph.arrays()
        self._p0, self._dir, self._len = arr["p0"], arr["direction"], arr["length"]
        self._heading = hd = arr["heading"]
        self._vref = np.full_like(arr["v_ref"], self.params.v_ref) if self.params.v_ref else arr["v_ref"]
        self._ids = ids = graph.edge_ids
        u_turn = self.params.allow_u_turn
        self._succ = [[graph.edge_index(s.id) for s in graph.successors(i, allow_u_turn=u_turn)] for i in ids]
        self._has_succ = np.array([bool(s) for s in self._succ])
        # (E, 6): p0x, p0y, cos, sin, length, heading
        self._edata = np.column_stack([self._p0, np.cos(hd), np.sin(hd), self._len, hd])
        T = np.zeros((len(ids), 4, 4))
        T[:, 0, 0] = T[:, 1, 1] = np.cos(hd)
        T[:, 0, 1], T[:, 1, 0] = np.sin(hd), -np.sin(hd)
        T[:, 2, 2] = T[:, 3, 3] = 1.0
        # vec(T X T^T) = kron(T, T) vec(X): row-major vec, one 16x16 matrix per edge
        self._rot = np.einsum("eij,ekl->eikjl", T, T).reshape(len(ids), 16, 16)
        self._table_cache: dict[tuple[float, int], _PathTables] = {}
        self._speeds = speeds = sorted(set(self._vref.tolist()))
        self._table_of_edge = np.array([speeds.index(v) for v in self._vref], dtype=np.int64)

    def _kernel_inputs(self, half_width: np.ndarray) -> None:
        """What the compiled kernels need that depends on the graph and parameters only
        (computed once): edge data ``geo`` (:data:`prediction._kernel.GEO_COLUMNS`), ``topo``
        (the table of each edge, the rank of each edge id, i.e. the branch order, and the
        successors in CSR form; :func:`prediction._kernel.topology`), the default start
        covariance, and caches per horizon."""
        self._geo = np.ascontiguousarray(
            np.column_stack([self._edata, self._vref, self._has_succ.astype(float), self._dir, half_width])
        )
        self._ids_t = tuple(self._ids)
        order = np.argsort(np.array(self._ids, dtype=object), kind="stable")
        self._topo = pack_topology(
            self._table_of_edge,
            np.argsort(order),
            np.cumsum([0] + [len(x) for x in self._succ]),
            np.array([j for x in self._succ for j in x], dtype=np.int64),
        )
        self._P0s = np.array(self.initial_cov, dtype=float).reshape(1, 16)  # writeable: one type
        # per horizon (and per horizon bucket, keyed -bucket): the tables of every speed
        self._kernel_tables: dict[int, np.ndarray] = {}
        self._kernel_args_cache: dict[int, tuple] = {}
        # per full_cov (index 0: position covariances, 1: full), per horizon: the hot path's
        # compiled entry and its arguments after the state (:meth:`_prepare_hot`)
        self._hot: tuple[dict[int, _Hot], dict[int, _Hot]] = ({}, {})

    # ------------------------------------------------------------------ public API
    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None) -> Prediction:
        """Predict ``horizon`` steps of a pedestrian at ``state = [x, y, v, theta]``.

        Parameters
        ----------
        state : array_like (4,)
            ``[x, y, v, theta]`` in [m, m, m/s, rad], world frame.
        horizon : int
            Number of steps of ``params.ts`` (>= 1).
        cov0 : array_like (4, 4), optional
            Covariance of ``state`` (default: ``initial_cov``).

        Returns
        -------
        Prediction
            One branch per path through the graph, weights uniform over successors at every
            bifurcation.

        Raises
        ------
        InputError
            Wrong shape or non-finite state / covariance, bad horizon.
        MapError
            State on no strip (with ``off_map="error"``).
        """
        if cov0 is None:
            arr = self._hot_arrays(state, horizon, True)
            if arr is None and self._uses_kernel() and type(horizon) is int and horizon >= 1:
                x = np.array(as_float_array("state", state))
                arr = self._single(x, horizon, self._P0s, _FULL64) if x.shape == (4,) else None
            if arr is not None:  # None: off the map or not finite (handled below)
                return arr.to_prediction(0)
        return self.predict_many(
            np.asarray(state, float)[None] if np.ndim(state) == 1 else _bad_state(state),
            horizon=horizon,
            cov0=None if cov0 is None else np.asarray(cov0, float)[None],
        )[0]

    def predict_many(
        self, states: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None
    ) -> list[Prediction]:
        """Predict many pedestrians at once (batched over the segment tree; much faster than a
        loop over :meth:`predict`).

        Parameters
        ----------
        states : array_like (n, 4)
        horizon : int
        cov0 : array_like (n, 4, 4) or (4, 4), optional
        """
        horizon = _check_horizon(horizon)
        states = check_shape("states", states, (None, 4))
        if states.shape[0] == 0:
            return []
        for i, s in enumerate(states):
            check_state(f"state[{i}]" if states.shape[0] > 1 else "state", s)
        n = states.shape[0]
        covs0 = self._check_cov0(cov0, n)
        if self._uses_kernel():
            arr, delegated = self._kernel_run(states, covs0, horizon, _FULL64)
            return [delegated[i] if i in delegated else arr.to_prediction(i) for i in range(n)]
        segs, delegated = self._python_roots(states, covs0, horizon)
        return self._grow(segs, horizon, delegated)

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
        """:meth:`predict` as packed arrays (no per-branch Python object; the planner's path).

        Parameters
        ----------
        state : array_like (4,)
            ``[x, y, v, theta]`` in [m, m, m/s, rad], world frame.
        horizon : int
            Number of steps of ``params.ts`` (>= 1).
        cov0 : array_like (4, 4), optional
            Covariance of ``state`` (default: ``initial_cov``).
        full_cov : bool
            Also return the full ``(4, 4)`` covariances (needed for
            :meth:`PredictionArrays.to_prediction`); default: the position blocks only.
        dtype : float64 or float32
            Float type of the returned means and covariances (computed in float64).
        workspace : ArrayWorkspace, optional
            Buffers for the result (compiled path; no allocation once they are large enough):
            the result is overwritten by the next call with the same workspace.

        Returns
        -------
        PredictionArrays
            One pedestrian; the same values as :meth:`predict` (branches in the same order).
            The arrays are the result's own (no other result shares them) unless ``workspace``
            is given.

        Raises
        ------
        InputError
            Wrong shape or non-finite ``state`` / ``cov0``, bad ``horizon``.
        ParameterError
            Bad ``dtype``.
        MapError
            State on no strip (with ``off_map="error"``).
        """
        if (
            (full_cov is False or full_cov is True)
            and cov0 is None
            and workspace is None
            and dtype is np.float64
            and type(horizon) is int
        ):
            hot = self._hot[full_cov].get(horizon)
            if hot is not None:  # the steps of _hot_arrays, inlined (the planner's hot path)
                try:  # passed as is when of the entry's type (the kernel only reads it)
                    x = state if _entry_type(state) else np.array(state, dtype=float)
                except (TypeError, ValueError):  # not numeric: the general path names the problem
                    x = _NO_STATE
                if x.shape == (4,):  # the entry takes exactly this type: no dispatch
                    code, offsets, weights, edges, switches, means, cov = hot.entry(x, *hot.args)
                    if code == DONE:
                        return PredictionArrays.trusted(
                            self.ts,
                            horizon,
                            means,
                            cov[:, :, :2, :2] if full_cov else cov,
                            weights,
                            edges,
                            switches,
                            offsets,
                            self._ids_t,
                            cov if full_cov else None,
                        )
        return self._one_arrays(state, horizon, cov0, full_cov, dtype, workspace)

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
        """:meth:`predict_many` as one packed structure (pedestrian ``i``: rows
        ``offsets[i]:offsets[i+1]``).

        Parameters
        ----------
        states : array_like (m, 4)
            ``[x, y, v, theta]`` per pedestrian [m, m, m/s, rad].
        horizon : int
            Number of steps of ``params.ts`` (>= 1).
        cov0 : array_like (m, 4, 4) or (4, 4), optional
            Covariances of the states (default: ``initial_cov``).
        full_cov, dtype, workspace
            As in :meth:`predict_arrays`.

        Raises
        ------
        InputError
            Wrong shape or non-finite ``states`` / ``cov0``, bad ``horizon``.
        ParameterError
            Bad ``dtype``.
        MapError
            A state on no strip (with ``off_map="error"``).
        """
        states = np.array(check_finite("states", check_shape("states", states, (None, 4))))
        horizon = _check_horizon(horizon)
        out = _out_options(full_cov, dtype, workspace)
        covs0 = None if cov0 is None else self._check_cov0(cov0, len(states))
        return self._arrays(states, covs0, horizon, out)

    def predict_rooted(
        self,
        states: np.ndarray,
        roots: list[list[tuple[str, float]]],
        *,
        horizon: int,
        cov0: np.ndarray,
    ) -> list[Prediction | None]:
        """Predict from given root edges instead of locating the states (for predictors that
        choose the edges themselves, e.g. from an observed history).

        Parameters
        ----------
        states : ndarray (n, 4)
            Start states ``[x, y, v, theta]`` (validated by the caller; they need not lie on
            their root strips: the reference starts at the projection).
        roots : list of list of (edge id, weight)
            Per state, the edges to start on and their (unnormalised) weights; an empty list
            gives ``None`` for that state.
        horizon : int
        cov0 : ndarray (n, 4, 4)

        Returns
        -------
        list of Prediction or None
            Branch weights normalised per state (a root's weight split uniformly over the
            successors at every bifurcation, as in :meth:`predict`).
        """
        horizon = _check_horizon(horizon)
        ped = np.array([i for i, r in enumerate(roots) for _ in r], dtype=np.intp)
        edge = np.array([self.graph.edge_index(e) for r in roots for e, _ in r], dtype=np.intp)
        x0, P0 = states[ped].copy(), cov0[ped].copy()
        if self.heading_consistent and len(ped):
            x0, P0 = heading_consistent_states(x0, P0, self._heading[edge], self._vref[edge])
        segs: list[list[_Segment]] = [[] for _ in roots]
        weights = [w for r in roots for _, w in r]
        for j, (i, k) in enumerate(zip(ped.tolist(), edge.tolist(), strict=True)):
            segs[i].append(
                _Segment(i, k, 0, x0[j], P0[j], weights[j], stopped=self._dead_end_passed(k, states[i]))
            )
        empty: dict[int, Prediction | None] = {i: None for i, r in enumerate(segs) if not r}
        return self._grow(segs, horizon, empty)

    def _grow(
        self,
        roots: list[list[_Segment]],
        horizon: int,
        delegated: dict[int, Prediction | None] | dict[int, Prediction],
    ) -> list:
        """Grow every pedestrian's segment tree (compiled, fast numpy or step-by-step path)."""
        n = len(roots)
        if self._uses_kernel():
            arr = self._kernel_arrays(_Roots.of([s for r in roots for s in r]), n, horizon, _FULL64)
            return [delegated[i] if i in delegated else arr.to_prediction(i) for i in range(n)]
        if self.model == "reference" and not self._stepwise:
            with _blas_single_thread():
                means, covs = self._grow_fast([s for r in roots for s in r], horizon)
        else:
            for r in roots:
                self._grow_stepwise(r, horizon, relinearise=self.model == "relinearised")
            means, covs = _pack_segments(roots, horizon)
        return [
            delegated[i] if i in delegated else self._assemble(roots[i], horizon, means, covs)
            for i in range(n)
        ]

    # ------------------------------------------------------------------ array path
    def _uses_kernel(self) -> bool:
        return self.backend == "numba" and self.model == "reference" and not self._stepwise

    def _check_cov0(self, cov0: np.ndarray | None, n: int) -> np.ndarray:
        """``cov0`` as ``(n, 4, 4)`` (default ``initial_cov``), each finite, symmetric PSD."""
        if cov0 is None:
            return np.broadcast_to(self.initial_cov, (n, 4, 4))
        cov0 = check_finite("cov0", cov0)
        if cov0.shape == (4, 4):
            cov0 = np.broadcast_to(cov0, (n, 4, 4))
        check_shape("cov0", cov0, (n, 4, 4))
        for c in cov0[: 1 if cov0.strides[0] == 0 else n]:
            check_psd("cov0", c)
        return cov0

    def _arrays(
        self, states: np.ndarray, covs0: np.ndarray | None, horizon: int, out: _Out
    ) -> PredictionArrays:
        """Packed prediction of validated ``states (n, 4)``."""
        n = states.shape[0]
        if n == 0:
            return _empty(self.ts, horizon, self._ids_t, out.dtype, out.full_cov)
        if covs0 is None:
            covs0 = np.broadcast_to(self.initial_cov, (n, 4, 4))
        if not self._uses_kernel():
            preds = self.predict_many(states, horizon=horizon, cov0=covs0)
            return PredictionArrays.from_predictions(preds, self._ids_t).astype(
                out.dtype, full_cov=out.full_cov
            )
        arr, delegated = self._kernel_run(states, covs0, horizon, out)
        if not delegated:
            return arr
        # off-map states predicted by the delegate, spliced in pedestrian order
        parts = [
            PredictionArrays.from_prediction(delegated[i], self._ids_t)
            if i in delegated
            else arr.pedestrian(i)
            for i in range(n)
        ]
        return PredictionArrays.concatenate(parts).astype(out.dtype, full_cov=out.full_cov)

    def _one_arrays(
        self, state: Any, horizon: Any, cov0: Any, full_cov: Any, dtype: Any, workspace: Any
    ) -> PredictionArrays:
        """:meth:`predict_arrays` with every argument checked (the general path)."""
        x = np.array(as_float_array("state", state))  # a writeable copy (one kernel type)
        if x.shape != (4,):
            _bad_state(state)
        horizon = _check_horizon(horizon)
        out = _out_options(full_cov, dtype, workspace)
        if cov0 is None:
            P0s = self._P0s
        else:
            cov0 = check_psd("cov0", check_shape("cov0", cov0, (4, 4)))
            P0s = np.array(cov0, dtype=float).reshape(1, 16)
        if self._uses_kernel():
            arr = self._single(x, horizon, P0s, out)
            if arr is not None:
                return arr
        check_state("state", x)
        return self._arrays(x[None], P0s.reshape(1, 4, 4), horizon, out)

    def _hot_arrays(self, state: Any, horizon: Any, full_cov: bool) -> PredictionArrays | None:
        """The compiled prediction with the default covariance and float64 outputs filled in
        the kernel, once a call has prepared ``horizon`` (:meth:`_prepare_hot`): no validation
        beyond the shape (the kernel reports a state off the map or not finite). None: any
        other case, left to the general path. (:meth:`predict_arrays` has these steps inlined:
        each Python call costs about 0.3 us there.)"""
        hot = self._hot[full_cov].get(horizon) if type(horizon) is int else None
        if hot is None:
            return None
        try:
            x = state if _entry_type(state) else np.array(state, dtype=float)
        except (TypeError, ValueError):  # not numeric: the general path names the problem
            return None
        if x.shape != (4,):  # the entry takes exactly this type: no dispatch
            return None
        res = hot.entry(x, *hot.args)
        return self._packed(res, horizon, full_cov) if res[0] == DONE else None

    def _single(self, x: np.ndarray, horizon: int, P0s: np.ndarray, out: _Out) -> PredictionArrays | None:
        """One compiled prediction of one state ``x (4,)``; None when the state is off the map
        or not finite (the general path handles these)."""
        return self._compiled(x[None], P0s, horizon, out)

    def _compiled(
        self, states: np.ndarray, P0s: np.ndarray, horizon: int, out: _Out
    ) -> PredictionArrays | None:
        """Compiled prediction of ``states (m, 4)`` (float64, C order, writeable) with start
        covariances ``P0s (m, 16)``: outputs filled in the kernel when small enough
        (``out.fill_limit``), else allocated here. None when a state is off the map or not
        finite."""
        args = self._kernel_args(horizon)
        if len(states) * (horizon + 1) * (160 if out.full_cov else 64) <= out.fill_limit:
            res = predict_filled(states, P0s, *(args + (out.full_cov, out.fill_limit)))
            if res[0] == DONE:
                return self._packed(res, horizon, out.full_cov)
            if res[0] != TOO_LARGE:
                return None
        res = index_states(states, P0s, *args)
        return self._fill(res, horizon, out) if res[0] == DONE else None

    def _python_roots(
        self, states: np.ndarray, covs0: np.ndarray, horizon: int
    ) -> tuple[list[list[_Segment]], dict[int, Prediction]]:
        """Root segments per state (:meth:`_initial_segments`); a state on no strip follows the
        off-map policy: error, nearest strip, or the delegate predictor's prediction."""
        segs: list[list[_Segment]] = []
        delegated: dict[int, Prediction] = {}
        for i in range(states.shape[0]):
            try:
                segs.append(self._initial_segments(i, states[i], covs0[i]))
            except MapError:
                if isinstance(self.off_map, str):
                    raise
                delegated[i] = self.off_map.predict(states[i], horizon=horizon, cov0=covs0[i])
                segs.append([])
        return segs, delegated

    def _kernel_args(self, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Arguments of the compiled kernels that depend on the graph, the parameters and the
        horizon only, ``(cfg, geo, tables, topo)`` (see :mod:`prediction._kernel`; cached per
        horizon; also prepares the hot path for this horizon, :meth:`_prepare_hot`)."""
        args = self._kernel_args_cache.get(horizon)
        if args is None:
            cfg = np.array(
                [
                    horizon,
                    self.params.switch_distance,
                    self.params.ts,
                    _COS_REVERSAL,
                    self.heading_consistent,
                    self.params.max_branches,
                ],
                dtype=float,
            )
            args = (cfg, self._geo, self._kernel_tables_for(horizon), self._topo)
            self._kernel_args_cache[horizon] = args
        if self._uses_kernel() and horizon not in self._hot[0]:
            self._prepare_hot(horizon, args)
        return args

    def _prepare_hot(self, horizon: int, args: tuple) -> None:
        """The hot path's entries for ``horizon`` (both covariance options): the compiled
        :func:`~prediction._kernel.predict_state` for a state of type float64 ``(4,)`` in C
        order, writeable (:func:`~prediction._kernel.entry_point`: no type dispatch per call),
        with its other arguments."""
        for full in (False, True):
            hot_args = (self._P0s, *args, full, INLINE_FILL_BYTES)
            entry = entry_point(predict_state, (np.zeros(4), *hot_args))
            self._hot[full][horizon] = _Hot(entry, hot_args)

    def _kernel_run(
        self, states: np.ndarray, covs0: np.ndarray, horizon: int, out: _Out
    ) -> tuple[PredictionArrays, dict[int, Prediction]]:
        """Compiled prediction of validated ``states``: ``(arrays, delegated)``, ``delegated``
        holding the off-map states' predictions by the off-map policy (no rows in
        ``arrays``)."""
        states = np.array(states, dtype=float)  # writeable, C order: one kernel type
        P0s = np.array(covs0, dtype=float).reshape(-1, 16)
        arr = self._compiled(states, P0s, horizon, out)
        if arr is not None:
            return arr, {}
        check_finite("states", states)  # raises for a state not finite
        segs, delegated = self._python_roots(states, covs0, horizon)  # some state on no strip
        roots = _Roots.of([s for r in segs for s in r])
        return self._kernel_arrays(roots, len(states), horizon, out), delegated

    def _kernel_arrays(self, roots: _Roots, n_ped: int, horizon: int, out: _Out) -> PredictionArrays:
        """Grow the trees of ``roots`` with the compiled kernels into packed arrays."""
        res = index_roots(*roots, n_ped, *self._kernel_args(horizon))
        return self._fill(res, horizon, out)

    def _packed(self, res: tuple, horizon: int, full_cov: bool) -> PredictionArrays:
        """Packed arrays from a :func:`~prediction._kernel.predict_filled` result."""
        _, offsets, weights, edges, switches, means, cov = res
        if full_cov:
            return PredictionArrays.trusted(
                self.ts,
                horizon,
                means,
                cov[:, :, :2, :2],
                weights,
                edges,
                switches,
                offsets,
                self._ids_t,
                cov,
            )
        return PredictionArrays.trusted(
            self.ts, horizon, means, cov, weights, edges, switches, offsets, self._ids_t, None
        )

    def _fill(self, res: tuple, horizon: int, out: _Out) -> PredictionArrays:
        """Packed arrays from an :func:`~prediction._kernel.index_states` result, allocated here
        (numpy's allocator: huge pages for large outputs; float32; or the workspace)."""
        _, offsets, weights, edges, switches, chains, segi, segf = res
        shape = (len(weights), horizon + 1)
        new = np.empty if out.workspace is None else out.workspace.array
        means = new(shape + (4,), out.dtype)
        cov = new(shape + ((4, 4) if out.full_cov else (2, 2)), out.dtype)
        fill_branches(chains, segi, segf, *self._kernel_args(horizon), means, cov, out.full_cov)
        return self._packed((DONE, offsets, weights, edges, switches, means, cov), horizon, out.full_cov)

    def _kernel_tables_for(self, horizon: int) -> np.ndarray:
        """``tables (speeds, S, 9, 4)`` for ``horizon``: ``A_K^s``, the noise sums and the
        along-track envelope of every reference speed (:func:`prediction._kernel.kernel_tables`;
        cached per horizon bucket)."""
        tabs = self._kernel_tables.get(horizon)
        if tabs is None:
            bucket = edge_dynamics(self._speeds[0], self.params, horizon).horizon
            tabs = self._kernel_tables.get(-bucket)
            if tabs is None:
                dyns = [edge_dynamics(v, self.params, horizon) for v in self._speeds]
                tabs = kernel_tables(
                    np.stack([dy.powers for dy in dyns]), np.stack([dy.noise_sums for dy in dyns])
                )
                self._kernel_tables[-bucket] = tabs
            self._kernel_tables[horizon] = tabs
        return tabs

    # ------------------------------------------------------------------ tree construction
    def _initial_segments(self, ped: int, state: np.ndarray, P0: np.ndarray) -> list[_Segment]:
        nearest = self.off_map == "nearest"
        locs = self.graph.locate(state, nearest_if_off_map=nearest)
        idx = [self.graph.edge_index(loc.edge.id) for loc in locs]
        d = self.params.switch_distance
        remaining = {i: self._len[i] - loc.along for i, loc in zip(idx, locs, strict=True)}
        # An edge about to hand over (within the switch distance of its end) to a located
        # successor is replaced by its successors: the located ones are roots already; the
        # others (e.g. the turn onto a crosswalk at a corner, more than 90 deg from the
        # pedestrian's heading, so not located) are added unless they would reverse the
        # pedestrian's direction (more than 135 deg from its heading: a U-turn).
        handing = [i for i in idx if remaining[i] <= d and any(j in idx for j in self._succ[i])]
        keep = [i for i in idx if i not in handing]
        for i in handing:
            keep.extend(
                j
                for j in self._succ[i]
                if j not in idx and j not in keep and math.cos(state[3] - self._heading[j]) > _COS_REVERSAL
            )
        keep = keep or idx[:1]
        w = 1.0 / len(keep)
        return [
            _Segment(ped, i, 0, state.copy(), P0.copy(), w, stopped=self._dead_end_passed(i, state))
            for i in keep
        ]

    def _dead_end_passed(self, e: int, x: np.ndarray) -> bool:
        along = (x[:2] - self._p0[e]) @ self._dir[e]
        return (not self._succ[e]) and along >= self._len[e]

    def _children(
        self, seg: _Segment, k: int, x: np.ndarray, P: np.ndarray, n_branches: dict[int, int]
    ) -> list[_Segment]:
        """Segments that continue ``seg`` from step ``k`` (its switch or stop step).

        ``n_branches`` counts each pedestrian's branches; a split that would take it past
        ``params.max_branches`` follows only the first successor, which keeps its share
        ``1 / n_successors`` of the weight (the weights are renormalised at the end), so every
        branch still reaches the horizon. Callers decide the splits of each pedestrian in
        breadth-first order (see :attr:`ModelParams.max_branches`).
        """
        succ = self._succ[seg.edge]
        if not succ:  # dead end: the reference stops at the end node
            return [_Segment(seg.ped, seg.edge, k, x, P, seg.weight, True, seg)]
        w = seg.weight / len(succ)
        count = n_branches.get(seg.ped, 1)
        if count + len(succ) - 1 > self.params.max_branches:
            succ = succ[:1]
        n_branches[seg.ped] = count + len(succ) - 1
        out = []
        for j in succ:
            xj, Pj = x, P
            if self.heading_consistent:
                xj, Pj = switch_state(
                    x,
                    P,
                    self._heading[seg.edge],
                    float(self._vref[seg.edge]),
                    self._heading[j],
                    float(self._vref[j]),
                )
            out.append(_Segment(seg.ped, j, k, xj, Pj, w, False, seg))
        return out

    def _frame(self, e: int) -> tuple[float, float]:
        return math.cos(self._heading[e]), math.sin(self._heading[e])

    def _tables(self, v_ref: float, horizon: int) -> _PathTables:
        key = (v_ref, horizon)
        tab = self._table_cache.get(key)
        if tab is None:
            tab = _path_tables(edge_dynamics(v_ref, self.params, horizon))
            self._table_cache[key] = tab
        return tab

    # ------------------------------------------------------------------ numpy fast path
    def _grow_fast(self, roots: list[_Segment], horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """Grow all trees level by level, then evaluate every segment in one batch.

        Phase 1 (:meth:`_grow_level`, sequential over tree levels, batched over segments):
        only the along-track position of each segment's mean (to find its switch step) and the
        state and covariance at that step (to start the children). Phase 2
        (:meth:`_evaluate_segments`, one batch per reference speed): the full mean and
        covariance sequences, in the shared path frame, rotated to the world frame.

        Returns
        -------
        means : ndarray (n_segments, H+1, 4)
        covs : ndarray (n_segments, H+1, 16)
            Row ``seg.row`` holds the segment's relative steps ``0..H`` (valid up to its end).
        """
        n_branches: dict[int, int] = {}
        for seg in roots:
            n_branches[seg.ped] = n_branches.get(seg.ped, 0) + 1
        levels: list[_Level] = []
        queue = batched = roots
        while queue:
            queue, batched = self._grow_level(queue, batched, horizon, n_branches, levels)
        return self._evaluate_segments(levels, horizon)

    def _grow_level(
        self,
        queue: list[_Segment],
        batched: list[_Segment],
        horizon: int,
        n_branches: dict[int, int],
        levels: list[_Level],
    ) -> tuple[list[_Segment], list[_Segment]]:
        """One tree level: every segment's end step (:meth:`_level_ends`, batched per
        reference speed, appended to ``levels``), then the children of those that switch.

        ``queue`` holds the level in breadth-first order, the order in which the children are
        decided (the compiled kernel's, in which the branch cap applies); ``batched`` holds it
        in batch order (by speed, each batch in the order of the parents' batches), which fixes
        the rows of the batched products and so their rounding. Returns the next level in both
        orders."""
        groups: dict[float, list[_Segment]] = {}
        for seg in batched:
            groups.setdefault(float(self._vref[seg.edge]), []).append(seg)
        switches: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        for v_edge, segs in groups.items():
            levels.append(self._level_ends(v_edge, segs, horizon, switches))
        nxt: list[_Segment] = []
        for seg in queue:
            hit = switches.get(id(seg))
            if hit is not None:
                k, x_k, P_k = hit
                seg.children = self._children(seg, seg.k0 + k, x_k, P_k, n_branches)
                nxt.extend(seg.children)
        return nxt, [child for segs in groups.values() for seg in segs for child in seg.children]

    def _level_ends(
        self,
        v_edge: float,
        segs: list[_Segment],
        horizon: int,
        switches: dict[int, tuple[int, np.ndarray, np.ndarray]],
    ) -> _Level:
        """End steps of segments ``segs`` of reference speed ``v_edge`` [m/s] (``seg.end``):
        where the mean comes within the switch distance of the edge's end or (dead end) the
        reference reaches the end node, at the latest at the horizon. The switching ones get
        ``switches[id(seg)] = (step, mean, covariance)`` at their switch step."""
        tab = self._tables(v_edge, horizon)
        S = horizon + 1
        e = np.array([seg.edge for seg in segs])
        k0 = np.array([seg.k0 for seg in segs])
        stopped = np.array([seg.stopped for seg in segs], dtype=bool)
        x0 = np.array([seg.x0 for seg in segs])
        P0 = np.array([seg.P0 for seg in segs]).reshape(-1, 16)
        p0x, p0y, c, sn, L, hd = self._edata[e].T
        # path-frame error to the reference (a moving point on the centre line that starts at
        # the projection of x0, or the end node once stopped)
        rx, ry = x0[:, 0] - p0x, x0[:, 1] - p0y
        along0 = rx * c + ry * sn
        v_r = np.where(stopped, 0.0, v_edge)
        along_r0 = np.where(stopped, L, along0)
        e0 = np.stack(
            [along0 - along_r0, c * ry - sn * rx, x0[:, 2] - v_r, wrap_angle(x0[:, 3] - hd)], axis=1
        )
        ref = along_r0[:, None] + v_r[:, None] * (np.arange(S) * self.params.ts)
        along = ref + e0 @ tab.along_table[:, :S]
        last = horizon - k0
        rel = np.arange(S)
        cond = np.where(
            self._has_succ[e][:, None], along >= (L - self.params.switch_distance)[:, None], ref >= L[:, None]
        )
        cond &= (rel >= 1) & (rel <= last[:, None])
        cond[stopped] = False
        hit = cond.any(axis=1)
        first = np.where(hit, cond.argmax(axis=1), last)
        P0p = np.einsum("mij,mj->mi", self._rot[e], P0)  # vec(X) -> vec(T X T^T)
        for seg, end in zip(segs, first.tolist(), strict=True):
            seg.end = end
        if hit.any():
            h = np.flatnonzero(hit)
            x_k, P_k = self._switch_moments(tab, e[h], first[h], e0[h], ref[h, first[h]], v_r[h], P0p[h])
            for j, i in enumerate(h.tolist()):
                switches[id(segs[i])] = (int(first[i]), x_k[j], P_k[j])
        return _Level(v_edge, segs, e0, P0p, along_r0, v_r, e)

    def _switch_moments(
        self,
        tab: _PathTables,
        e: np.ndarray,
        k: np.ndarray,
        e0: np.ndarray,
        ref_k: np.ndarray,
        v_r: np.ndarray,
        P0p: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """World mean ``(h, 4)`` and covariance ``(h, 4, 4)`` at relative steps ``k`` of
        segments on edges ``e`` (path-frame start errors ``e0``, start covariances ``P0p``,
        reference along-track position ``ref_k`` [m] at ``k`` and speed ``v_r`` [m/s])."""
        p0x, p0y, c, sn, _, hd = self._edata[e].T
        err_k = np.einsum("mij,mj->mi", tab.powers[k], e0)
        along_k = ref_k + err_k[:, 0]
        x_k = np.stack(
            [
                p0x + c * along_k - sn * err_k[:, 1],
                p0y + sn * along_k + c * err_k[:, 1],
                v_r + err_k[:, 2],
                hd + err_k[:, 3],
            ],
            axis=1,
        )
        Pk = np.einsum("mi,imj->mj", P0p, tab.kron_cube[:, k]) + tab.noise_vec[k]
        return x_k, np.einsum("mi,mij->mj", Pk, self._rot[e]).reshape(-1, 4, 4)

    def _evaluate_segments(self, levels: list[_Level], horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """Phase 2 of :meth:`_grow_fast`: every segment's whole mean and covariance sequence,
        one batch per reference speed; sets ``seg.row``."""
        S = horizon + 1
        steps = np.arange(S) * self.params.ts
        by_speed: dict[float, list[_Level]] = {}
        for part in levels:
            by_speed.setdefault(part.v_ref, []).append(part)
        n_seg = sum(len(part.segs) for part in levels)
        means = np.empty((n_seg, S, 4))
        covs = np.empty((n_seg, S, 16))
        row = 0
        for v_edge, parts in by_speed.items():
            tab = self._tables(v_edge, horizon)
            e0, P0p, along_r0, v_r, e = (
                np.concatenate([getattr(p, f) for p in parts]) for f in ("e0", "P0p", "along_r0", "v_r", "e")
            )
            m = len(e)
            rows = slice(row, row + m)
            for j, seg in enumerate(seg for p in parts for seg in p.segs):
                seg.row = row + j
            row += m
            p0x, p0y, c, sn, _, hd = self._edata[e].T
            err = (e0 @ tab.mean_table[:, : S * 4]).reshape(m, S, 4)
            along = along_r0[:, None] + v_r[:, None] * steps + err[:, :, 0]
            cc, ss = c[:, None], sn[:, None]
            lat = err[:, :, 1]
            means[rows, :, 0] = p0x[:, None] + cc * along - ss * lat
            means[rows, :, 1] = p0y[:, None] + ss * along + cc * lat
            means[rows, :, 2] = v_r[:, None] + err[:, :, 2]
            means[rows, :, 3] = hd[:, None] + err[:, :, 3]
            Pp = (P0p @ tab.kron_table[:, : S * 16]).reshape(m, S, 16)
            Pp += tab.noise_vec[:S]
            np.matmul(Pp, self._rot[e], out=covs[rows])  # rot^T is the inverse rotation
        return means, covs

    # ------------------------------------------------------------------ step-by-step variant
    def _grow_stepwise(self, roots: list[_Segment], horizon: int, *, relinearise: bool) -> None:
        """Breadth-first growth of one pedestrian's trees (the order of the fast paths, in
        which the branch cap applies), one time step at a time (:meth:`_step_segment`): the
        relinearised model, and the reference implementation the fast path is tested against
        when ``relinearise`` is False."""
        n_branches = {roots[0].ped: len(roots)} if roots else {}
        queue = deque(roots)
        while queue:
            s = queue.popleft()
            stop_at, x, P = self._step_segment(s, horizon, relinearise)
            if stop_at is not None:
                s.children = self._children(s, s.k0 + stop_at, x, P, n_branches)
                queue.extend(s.children)

    def _step_segment(
        self, s: _Segment, horizon: int, relinearise: bool
    ) -> tuple[int | None, np.ndarray, np.ndarray]:
        """Step segment ``s`` from its start until it switches (or stops on a dead end) or
        reaches the horizon; sets ``s.means``/``s.covs``. Returns the switch step (None at the
        horizon) and the mean and covariance there."""
        e = s.edge
        c, sn = self._frame(e)
        u = self._dir[e]
        L = self._len[e]
        ts = self.params.ts
        v_r = 0.0 if s.stopped else float(self._vref[e])
        along_r0 = L if s.stopped else float((s.x0[:2] - self._p0[e]) @ u)
        means, covs = [s.x0], [s.P0]
        x, P = s.x0, s.P0
        stop_at = None
        for k in range(1, horizon - s.k0 + 1):
            ar = along_r0 + v_r * ts * (k - 1)
            r = np.array([self._p0[e][0] + c * ar, self._p0[e][1] + sn * ar, v_r, self._heading[e]])
            err = x - r
            err[3] = wrap_angle(err[3])
            if relinearise:
                A, B, K = _relinearised_gain(x, self.params)
                x = unicycle_rk4(x, -K @ err, ts)
                AK = A - B @ K
            else:
                T = np.eye(4)
                T[:2, :2] = [[c, sn], [-sn, c]]
                AK = T.T @ edge_dynamics(float(self._vref[e]), self.params, 1).A_K @ T
                ar1 = ar + v_r * ts
                x = (
                    np.array([self._p0[e][0] + c * ar1, self._p0[e][1] + sn * ar1, v_r, self._heading[e]])
                    + AK @ err
                )
            P = AK @ P @ AK.T + self.params.W
            P = 0.5 * (P + P.T)
            means.append(x)
            covs.append(P)
            if s.stopped:
                continue
            if (
                L - (x[:2] - self._p0[e]) @ u <= self.params.switch_distance
                if self._succ[e]
                else along_r0 + v_r * ts * k >= L
            ):
                stop_at = k
                break
        s.means, s.covs = np.array(means), np.array(covs)
        return stop_at, x, P

    # ------------------------------------------------------------------ output
    def _assemble(
        self, roots: list[_Segment], horizon: int, means: np.ndarray, covs: np.ndarray
    ) -> Prediction:
        """Gather each leaf's chain of segments into flat per-branch arrays (one fancy index)."""
        S = horizon + 1
        leaves: list[_Segment] = []
        stack = list(roots)
        while stack:
            s = stack.pop()
            if s.children:
                stack.extend(s.children)
            else:
                leaves.append(s)
        chains: list[list[_Segment]] = []
        for leaf in leaves:
            chain: list[_Segment] = []
            node: _Segment | None = leaf
            while node is not None:
                chain.append(node)
                node = node.parent
            chains.append(chain[::-1])
        rows = np.empty((len(chains), S), dtype=np.intp)
        rel = np.empty((len(chains), S), dtype=np.intp)
        ar = np.arange(S)
        for b, chain in enumerate(chains):
            for seg in chain:  # a child's step 0 is its parent's switch step: keep the parent's
                k = seg.k0 + (seg.parent is not None)
                rows[b, k:] = seg.row
                rel[b, k:] = ar[k - seg.k0 : S - seg.k0]
        bm = means[rows, rel]
        bc = covs[rows, rel].reshape(len(chains), S, 4, 4)
        branches = []
        for b, chain in enumerate(chains):
            edges: list[str] = []
            switches: list[int] = []
            for seg in chain:
                eid = self._ids[seg.edge]
                if edges and edges[-1] == eid:
                    continue  # the reference stopping on a dead end is not a new edge
                if edges:
                    switches.append(int(seg.k0))
                edges.append(eid)
            branches.append(Branch(tuple(edges), bm[b], bc[b], tuple(switches), chain[-1].weight))
        return self._prediction(branches, horizon)

    def _prediction(self, branches: list[Branch], horizon: int) -> Prediction:
        """Normalise the weights, order the branches by edge sequence, wrap them up."""
        total = sum(b.weight for b in branches)
        out = [
            Branch(b.edges, b.means, b.covs, b.switch_steps, b.weight / total)
            for b in sorted(branches, key=lambda br: br.edges)
        ]
        return Prediction(self.ts, horizon, tuple(out))

    def __repr__(self) -> str:
        return f"LQRPredictor({self.graph.name!r}, model={self.model!r})"


def _pack_segments(roots: list[list[_Segment]], horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Batched result arrays from segments that hold their own ``means``/``covs``."""
    segs = []
    stack = [s for r in roots for s in r]
    while stack:
        s = stack.pop()
        segs.append(s)
        stack.extend(s.children)
    S = horizon + 1
    means = np.zeros((max(len(segs), 1), S, 4))
    covs = np.zeros((max(len(segs), 1), S, 16))
    for i, s in enumerate(segs):
        assert s.means is not None and s.covs is not None  # stepped by _step_segment
        s.row = i
        n = len(s.means)
        means[i, :n] = s.means
        covs[i, :n] = s.covs.reshape(n, 16)
    return means, covs


@dataclass(frozen=True)
class _PathTables:
    """Path-frame closed loop of one reference speed, ``s = 0..H``, as matrix products.

    ``mean_table (4, S*4)``: ``e0 @ mean_table`` stacks ``A_K^s e0``; ``kron_table (16, S*16)``:
    ``vec(P0) @ kron_table`` stacks ``vec(A_K^s P0 A_K^sT)`` (columns symmetrised so results are
    exactly symmetric); ``noise_vec (S, 16)``: the noise sums, flattened.
    """

    mean_table: np.ndarray
    kron_table: np.ndarray
    noise_vec: np.ndarray
    along_table: np.ndarray
    powers: np.ndarray

    @property
    def kron_cube(self) -> np.ndarray:
        """``kron_table`` as ``(16, S, 16)``."""
        return self.kron_table.reshape(16, -1, 16)


@lru_cache(maxsize=32)
def _path_tables(dyn: EdgeDynamics) -> _PathTables:
    Phi = dyn.powers
    S = Phi.shape[0]
    mean_table = Phi.transpose(2, 0, 1).reshape(4, S * 4).copy()
    kron = np.einsum("sij,slk->jksil", Phi, Phi)
    kron = 0.5 * (kron + kron.transpose(0, 1, 2, 4, 3))
    kron = 0.5 * (kron + kron.transpose(1, 0, 2, 3, 4))
    along_table = Phi[:, 0, :].T.copy()  # (4, S): along-track row of A_K^s
    return _PathTables(
        mean_table, kron.reshape(16, S * 16).copy(), dyn.noise_sums.reshape(S, 16), along_table, Phi
    )


def _relinearised_gain(x: np.ndarray, params: ModelParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZOH linearisation about the current mean and its LQR gain (world frame).

    The unicycle linearised at ``(v, theta)`` is the rotation by ``theta`` of its linearisation
    at ``(v, 0)``, and ``Q``, ``R`` are rotation invariant, so the gain only depends on ``v``:
    it is computed once per speed on a 1 mm/s grid (cached) and rotated.
    """
    v = max(round(float(x[2]), 3), 0.05)  # at v = 0 the lateral position is not controllable
    A, B, K = _heading_free_gain(v, params.ts, params.q, params.r)
    T = path_frame_transform(float(x[3]))
    return T.T @ A @ T, T.T @ B, K @ T


@lru_cache(maxsize=4096)
def _heading_free_gain(v: float, ts: float, q: float, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZOH linearisation at speed ``v`` [m/s], heading 0, and its LQR gain (cached on what it
    depends on: ``ts`` [s] and the weights ``Q = q I4``, ``R = r I2``)."""
    Ac, Bc = unicycle_jacobians(v, 0.0)
    A, B = discretize_zoh(Ac, Bc, ts)
    K, _ = dlqr_gain(A, B, q * np.eye(4), r * np.eye(2))
    return A, B, K


MAX_HEADING_ERROR = math.pi / 2
"""Largest heading error [rad] a heading-consistent segment starts with: its lateral speed
``v_ref * (theta - theta_ref)`` is capped at ``v_ref * pi / 2`` (the linearisation means little
beyond, and past ``pi`` the wrapped error would reverse the lateral direction)."""


def heading_consistent_state(
    x: np.ndarray, P: np.ndarray, heading: float, v_ref: float
) -> tuple[np.ndarray, np.ndarray]:
    """The state (and covariance) from which the model linearised about a strip of heading
    ``heading`` and speed ``v_ref`` starts with the true velocity ``v [cos theta, sin theta]``:
    ``[x, y, v cos(dth), heading + v sin(dth) / v_ref]``, ``dth = theta - heading``, the last
    term capped at :data:`MAX_HEADING_ERROR` (its derivative then 0)."""
    out, Pn = heading_consistent_states(
        np.asarray(x, float)[None], np.asarray(P, float)[None], np.array([heading]), np.array([v_ref])
    )
    return out[0], Pn[0]


def heading_consistent_states(
    x: np.ndarray, P: np.ndarray, heading: np.ndarray, v_ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`heading_consistent_state` of many rows: ``x (r, 4)``, ``P (r, 4, 4)``,
    ``heading (r,)`` [rad], ``v_ref (r,)`` [m/s]; the covariance is mapped through the Jacobian
    of the state map."""
    v = x[:, 2]
    dth = wrap_angle(x[:, 3] - heading)
    c, s = np.cos(dth), np.sin(dth)
    out = x.copy()
    out[:, 2] = v * c
    lat = v * s / v_ref
    free = np.abs(lat) <= MAX_HEADING_ERROR  # beyond it the lateral speed is capped
    out[:, 3] = heading + np.clip(lat, -MAX_HEADING_ERROR, MAX_HEADING_ERROR)
    J = np.zeros((len(x), 4, 4))
    J[:, 0, 0] = J[:, 1, 1] = 1.0
    J[:, 2, 2], J[:, 2, 3] = c, -v * s
    J[:, 3, 2], J[:, 3, 3] = free * s / v_ref, free * v * c / v_ref
    Pn = J @ P @ np.swapaxes(J, 1, 2)
    return out, 0.5 * (Pn + np.swapaxes(Pn, 1, 2))


def switch_state(
    x: np.ndarray, P: np.ndarray, heading_from: float, v_from: float, heading_to: float, v_to: float
) -> tuple[np.ndarray, np.ndarray]:
    """Hand a heading-consistent state over from one strip's linearisation to the next.

    ``x = [x, y, v, theta]`` in the linearised semantics of the strip left (along-strip speed
    ``v``, lateral speed ``v_from * (theta - heading_from)``); the result has the same world
    velocity in the semantics of the strip entered (see :func:`heading_consistent_state`).
    """
    u1 = np.array([math.cos(heading_from), math.sin(heading_from)])
    n1 = np.array([-u1[1], u1[0]])
    u2 = np.array([math.cos(heading_to), math.sin(heading_to)])
    n2 = np.array([-u2[1], u2[0]])
    vel = x[2] * u1 + v_from * float(wrap_angle(x[3] - heading_from)) * n1
    lat = (vel @ n2) / v_to
    free = float(abs(lat) <= MAX_HEADING_ERROR)  # beyond it the lateral speed is capped
    out = np.array([x[0], x[1], vel @ u2, heading_to + min(max(lat, -MAX_HEADING_ERROR), MAX_HEADING_ERROR)])
    J = np.eye(4)
    J[2, 2], J[2, 3] = u1 @ u2, v_from * (n1 @ u2)
    J[3, 2], J[3, 3] = free * (u1 @ n2) / v_to, free * v_from * (n1 @ n2) / v_to
    Pn = J @ P @ J.T
    return out, 0.5 * (Pn + Pn.T)


def _check_horizon(horizon: int) -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise InputError(f"horizon must be a positive integer number of steps, got {horizon!r}")
    return int(horizon)


def _bad_state(state: object) -> np.ndarray:
    arr = as_float_array("state", state)
    raise InputError(f"state must have shape (4,) = [x, y, v, theta], got {arr.shape}")
