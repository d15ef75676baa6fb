"""LQRPredictor: the paper's branching LQR pedestrian prediction (Batkovic et al., ECC 2018).

Fast path ("reference" model): every straight edge has the same closed-loop error dynamics in its
own path frame, so ``A_K^s`` and the noise sums ``sum_j A_K^j W A_K^jT`` are precomputed once per
``(v_ref, params)``. A prediction is a tree of *segments* (one per edge followed); each segment's
whole mean and covariance sequence is one matrix product against the precomputed tables, and all
segments of a tree level (across pedestrians, in :meth:`LQRPredictor.predict_many`) are done in
one batch. The relinearised variant (the paper's comparison model) steps the unicycle one step at
a time, relinearising about the predicted mean, and shares the branching rules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal

import numpy as np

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
from prediction.validation import check_finite, check_psd, check_shape, check_state

ModelVariant = Literal["reference", "relinearised"]
OffMapPolicy = Literal["error", "nearest"]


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
    means: np.ndarray | None = field(default=None, repr=False)
    covs: np.ndarray | None = field(default=None, repr=False)
    children: list[_Segment] = field(default_factory=list, repr=False)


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
    ) -> None:
        if not isinstance(graph, WalkGraph):
            raise InputError(f"graph must be a WalkGraph, got {type(graph).__name__}")
        if model not in ("reference", "relinearised"):
            raise ParameterError(f"model must be 'reference' or 'relinearised', got {model!r}")
        if not (off_map in ("error", "nearest") or hasattr(off_map, "predict")):
            raise ParameterError(
                f"off_map must be 'error', 'nearest' or a predictor, got {off_map!r}"
            )
        self.graph = graph
        self._stepwise = False  # True: the step-by-step reference implementation (tests)
        self.params = params or ModelParams()
        self.model = model
        self.off_map = off_map
        self.ts = self.params.ts
        self.name = name or ("lqr" if model == "reference" else "lqr-relinearised")
        P0 = self.params.W if initial_cov is None else initial_cov
        self.initial_cov = check_psd("initial_cov", check_shape("initial_cov", P0, (4, 4)))
        if not self.params.noise_isotropic and model == "reference":
            raise ParameterError(
                "the fast reference model needs W isotropic in (x, y) (W[0,0] == W[1,1], no "
                "position cross terms); use model='relinearised' for anisotropic noise"
            )
        arr = graph.arrays()
        self._p0, self._dir, self._len = arr["p0"], arr["direction"], arr["length"]
        self._heading = arr["heading"]
        self._vref = (
            np.full_like(arr["v_ref"], self.params.v_ref) if self.params.v_ref else arr["v_ref"]
        )
        ids = graph.edge_ids
        self._ids = ids
        self._succ = [
            [graph.edge_index(s.id) for s in graph.successors(i, allow_u_turn=self.params.allow_u_turn)]
            for i in ids
        ]
        self._has_succ = np.array([bool(s) for s in self._succ])

    # ------------------------------------------------------------------ public API
    def predict(
        self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None
    ) -> Prediction:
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
        return self.predict_many(np.asarray(state, float)[None] if np.ndim(state) == 1 else
                                 _bad_state(state), horizon=horizon,
                                 cov0=None if cov0 is None else np.asarray(cov0, float)[None])[0]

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
        if cov0 is None:
            covs0 = np.broadcast_to(self.initial_cov, (n, 4, 4))
        else:
            cov0 = check_finite("cov0", cov0)
            if cov0.shape == (4, 4):
                cov0 = np.broadcast_to(cov0, (n, 4, 4))
            check_shape("cov0", cov0, (n, 4, 4))
            for c in cov0:
                check_psd("cov0", c)
            covs0 = cov0
        roots: list[list[_Segment]] = []
        delegated: dict[int, Prediction] = {}
        for i in range(n):
            try:
                roots.append(self._initial_segments(i, states[i], covs0[i]))
            except MapError:
                if hasattr(self.off_map, "predict"):
                    delegated[i] = self.off_map.predict(states[i], horizon=horizon, cov0=covs0[i])
                    roots.append([])
                else:
                    raise
        if self.model == "reference" and not self._stepwise:
            self._grow_fast([s for r in roots for s in r], horizon)
        else:
            for r in roots:
                for s in r:
                    self._grow_stepwise(s, horizon, relinearise=self.model == "relinearised")
        out = []
        for i in range(n):
            out.append(delegated[i] if i in delegated else self._assemble(roots[i], horizon))
        return out

    # ------------------------------------------------------------------ tree construction
    def _initial_segments(self, ped: int, state: np.ndarray, P0: np.ndarray) -> list[_Segment]:
        nearest = self.off_map == "nearest"
        locs = self.graph.locate(state, nearest_if_off_map=nearest)
        idx = [self.graph.edge_index(loc.edge.id) for loc in locs]
        d = self.params.switch_distance
        remaining = {i: self._len[i] - loc.along for i, loc in zip(idx, locs, strict=True)}
        # an edge about to hand over to a located successor would only duplicate its branches
        keep = [i for i in idx if not (remaining[i] <= d and any(j in idx for j in self._succ[i]))]
        keep = keep or idx[:1]
        w = 1.0 / len(keep)
        return [
            _Segment(ped, i, 0, state.copy(), P0.copy(), w, stopped=self._dead_end_passed(i, state))
            for i in keep
        ]

    def _dead_end_passed(self, e: int, x: np.ndarray) -> bool:
        along = (x[:2] - self._p0[e]) @ self._dir[e]
        return (not self._succ[e]) and along >= self._len[e]

    def _children(self, seg: _Segment, k: int, x: np.ndarray, P: np.ndarray) -> list[_Segment]:
        """Segments that continue ``seg`` from step ``k`` (its switch or stop step)."""
        succ = self._succ[seg.edge]
        if not succ:  # dead end: the reference stops at the end node
            return [_Segment(seg.ped, seg.edge, k, x, P, seg.weight, True, seg)]
        w = seg.weight / len(succ)
        return [_Segment(seg.ped, j, k, x, P, w, False, seg) for j in succ]

    def _frame(self, e: int) -> tuple[float, float]:
        return math.cos(self._heading[e]), math.sin(self._heading[e])

    def _grow_fast(self, frontier: list[_Segment], horizon: int) -> None:
        """Breadth-first growth of all trees: one batched evaluation per tree level (and
        reference speed), in the shared path frame, rotated to the world frame elementwise."""
        d = self.params.switch_distance
        ts = self.params.ts
        S = horizon + 1
        steps = np.arange(S) * ts
        rel_steps = np.arange(S)
        while frontier:
            nxt: list[_Segment] = []
            groups: dict[float, list[_Segment]] = {}
            for seg in frontier:
                groups.setdefault(self._vref[seg.edge], []).append(seg)
            for v_edge, segs in groups.items():
                tab = _path_tables(edge_dynamics(float(v_edge), self.params, horizon))
                m = len(segs)
                e = np.array([seg.edge for seg in segs])
                x0 = np.array([seg.x0 for seg in segs])
                P0 = np.array([seg.P0 for seg in segs])
                stopped = np.array([seg.stopped for seg in segs])
                p0, u, L = self._p0[e], self._dir[e], self._len[e]
                c, sn = u[:, 0], u[:, 1]
                # path-frame error to the reference (a moving point on the centre line that
                # starts at the projection of x0, or the end node once stopped)
                rel = x0[:, :2] - p0
                along0 = rel[:, 0] * c + rel[:, 1] * sn
                v_r = np.where(stopped, 0.0, v_edge)
                along_r0 = np.where(stopped, L, along0)
                e0 = np.empty((m, 4))
                e0[:, 0] = along0 - along_r0
                e0[:, 1] = c * rel[:, 1] - sn * rel[:, 0]
                e0[:, 2] = x0[:, 2] - v_r
                e0[:, 3] = wrap_angle(x0[:, 3] - self._heading[e])
                err = (e0 @ tab.mean_table[:, : S * 4]).reshape(m, S, 4)
                along = along_r0[:, None] + v_r[:, None] * steps + err[:, :, 0]
                lat = err[:, :, 1]
                # where each segment ends (relative step), at most horizon - k0
                last = horizon - np.array([seg.k0 for seg in segs])
                has_succ = self._has_succ[e]
                cond = np.where(
                    has_succ[:, None],
                    (L[:, None] - along) <= d,
                    (along - err[:, :, 0]) >= L[:, None],  # dead end: the reference arrives
                )
                cond &= ~stopped[:, None] & (rel_steps >= 1) & (rel_steps <= last[:, None])
                hit = cond.any(axis=1)
                first = np.where(hit, cond.argmax(axis=1), last)
                n = int(first.max()) + 1
                means = np.empty((m, n, 4))
                cc, ss = c[:, None], sn[:, None]
                means[:, :, 0] = p0[:, 0, None] + cc * along[:, :n] - ss * lat[:, :n]
                means[:, :, 1] = p0[:, 1, None] + ss * along[:, :n] + cc * lat[:, :n]
                means[:, :, 2] = v_r[:, None] + err[:, :n, 2]
                means[:, :, 3] = self._heading[e][:, None] + err[:, :n, 3]
                T = np.zeros((m, 4, 4))
                T[:, 0, 0] = T[:, 1, 1] = c
                T[:, 0, 1], T[:, 1, 0] = sn, -sn
                T[:, 2, 2] = T[:, 3, 3] = 1.0
                Tt = T.transpose(0, 2, 1)
                P0p = T @ P0 @ Tt
                Pp = (P0p.reshape(m, 16) @ tab.kron_table[:, : n * 16]).reshape(m, n, 16)
                Pp += tab.noise_vec[:n]
                # back to the world frame: vec(T^T P T) = (T^T kron T^T) vec(P), one product
                rot = np.einsum("mji,mlk->mikjl", T, T).reshape(m, 16, 16)
                covs = (Pp @ rot.transpose(0, 2, 1)).reshape(m, n, 4, 4)
                for j, seg in enumerate(segs):
                    k = int(first[j])
                    seg.means = means[j, : k + 1]
                    seg.covs = covs[j, : k + 1]
                    if hit[j]:
                        seg.children = self._children(seg, seg.k0 + k, seg.means[-1], seg.covs[-1])
                        nxt.extend(seg.children)
            frontier = self._cap_branches(nxt)

    def _cap_branches(self, frontier: list[_Segment]) -> list[_Segment]:
        cap = self.params.max_branches
        by_ped: dict[int, list[_Segment]] = {}
        for s in frontier:
            by_ped.setdefault(s.ped, []).append(s)
        out = []
        for segs in by_ped.values():
            if len(segs) > cap:
                segs = sorted(segs, key=lambda s: -s.weight)
                for dropped in segs[cap:]:
                    dropped.parent.children.remove(dropped)
                segs = segs[:cap]
            out.extend(segs)
        return out

    # ------------------------------------------------------------------ step-by-step variant
    def _grow_stepwise(self, root: _Segment, horizon: int, *, relinearise: bool) -> None:
        """Depth-first growth, one time step at a time (relinearised model; also the reference
        implementation the fast path is tested against when ``relinearise`` is False)."""
        d = self.params.switch_distance
        ts = self.params.ts
        stack = [root]
        while stack:
            s = stack.pop()
            e = s.edge
            c, sn = self._frame(e)
            u = self._dir[e]
            L = self._len[e]
            v_r = 0.0 if s.stopped else float(self._vref[e])
            along_r0 = L if s.stopped else float((s.x0[:2] - self._p0[e]) @ u)
            n_max = horizon - s.k0
            means = [s.x0]
            covs = [s.P0]
            x, P = s.x0, s.P0
            stop_at = None
            for k in range(1, n_max + 1):
                ar = along_r0 + v_r * ts * (k - 1)
                r = np.array([self._p0[e][0] + c * ar, self._p0[e][1] + sn * ar, v_r,
                              self._heading[e]])
                err = x - r
                err[3] = wrap_angle(err[3])
                if relinearise:
                    A, B, K = _relinearised_gain(x, self.params)
                    uin = -K @ err
                    x = unicycle_rk4(x, uin, ts)
                    AK = A - B @ K
                else:
                    dyn = edge_dynamics(float(self._vref[e]), self.params, 1)
                    T = np.eye(4)
                    T[:2, :2] = [[c, sn], [-sn, c]]
                    AK = T.T @ dyn.A_K @ T
                    ar1 = ar + v_r * ts
                    r1 = np.array([self._p0[e][0] + c * ar1, self._p0[e][1] + sn * ar1, v_r,
                                   self._heading[e]])
                    x = r1 + AK @ err
                P = AK @ P @ AK.T + self.params.W
                P = 0.5 * (P + P.T)
                means.append(x)
                covs.append(P)
                if s.stopped:
                    continue
                if self._succ[e]:
                    if L - (x[:2] - self._p0[e]) @ u <= d:
                        stop_at = k
                        break
                elif along_r0 + v_r * ts * k >= L:
                    stop_at = k
                    break
            s.means, s.covs = np.array(means), np.array(covs)
            if stop_at is not None:
                s.children = self._children(s, s.k0 + stop_at, x, P)
                stack.extend(s.children)

    # ------------------------------------------------------------------ output
    def _assemble(self, roots: list[_Segment], horizon: int) -> Prediction:
        leaves: list[_Segment] = []
        stack = list(roots)
        while stack:
            s = stack.pop()
            if s.children:
                stack.extend(s.children)
            else:
                leaves.append(s)
        branches = []
        for leaf in leaves:
            chain = []
            s: _Segment | None = leaf
            while s is not None:
                chain.append(s)
                s = s.parent
            chain.reverse()
            means = np.concatenate([chain[0].means] + [c.means[1:] for c in chain[1:]])
            covs = np.concatenate([chain[0].covs] + [c.covs[1:] for c in chain[1:]])
            edges, switches = [], []
            for c in chain:
                if edges and edges[-1] == self._ids[c.edge]:
                    continue  # the reference stopping on a dead end is not a new edge
                if edges:
                    switches.append(int(c.k0))
                edges.append(self._ids[c.edge])
            branches.append(Branch(tuple(edges), means, covs, tuple(switches), leaf.weight))
        total = sum(b.weight for b in branches)
        branches = [
            Branch(b.edges, b.means, b.covs, b.switch_steps, b.weight / total) for b in branches
        ]
        branches.sort(key=lambda b: b.edges)
        return Prediction(self.ts, horizon, tuple(branches))

    def __repr__(self) -> str:
        return f"LQRPredictor({self.graph.name!r}, model={self.model!r})"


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


@lru_cache(maxsize=32)
def _path_tables(dyn: EdgeDynamics) -> _PathTables:
    Phi = dyn.powers
    S = Phi.shape[0]
    mean_table = Phi.transpose(2, 0, 1).reshape(4, S * 4).copy()
    kron = np.einsum("sij,slk->jksil", Phi, Phi)
    kron = 0.5 * (kron + kron.transpose(0, 1, 2, 4, 3))
    kron = 0.5 * (kron + kron.transpose(1, 0, 2, 3, 4))
    return _PathTables(mean_table, kron.reshape(16, S * 16).copy(), dyn.noise_sums.reshape(S, 16))


def _relinearised_gain(x: np.ndarray, params: ModelParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZOH linearisation about the current mean and its LQR gain (world frame).

    The unicycle linearised at ``(v, theta)`` is the rotation by ``theta`` of its linearisation
    at ``(v, 0)``, and ``Q``, ``R`` are rotation invariant, so the gain only depends on ``v``:
    it is computed once per speed on a 1 mm/s grid (cached) and rotated.
    """
    v = max(round(float(x[2]), 3), 0.05)  # at v = 0 the lateral position is not controllable
    A, B, K = _heading_free_gain(v, params)
    T = path_frame_transform(float(x[3]))
    return T.T @ A @ T, T.T @ B, K @ T


@lru_cache(maxsize=4096)
def _heading_free_gain(v: float, params: ModelParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    Ac, Bc = unicycle_jacobians(v, 0.0)
    A, B = discretize_zoh(Ac, Bc, params.ts)
    K, _ = dlqr_gain(A, B, params.Q, params.R)
    return A, B, K


def _check_horizon(horizon: int) -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise InputError(f"horizon must be a positive integer number of steps, got {horizon!r}")
    return int(horizon)


def _bad_state(state: object) -> np.ndarray:
    arr = np.asarray(state, dtype=float)
    raise InputError(f"state must have shape (4,) = [x, y, v, theta], got {arr.shape}")
