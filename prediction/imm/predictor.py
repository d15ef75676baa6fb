"""IMMPredictor: a multi-mode pedestrian predictor on a walk graph, weighted online.

Every prediction holds branches of three kinds (:attr:`Branch.mode`), whose weights sum to 1:

* ``graph``: the paper's branching LQR along the strips the pedestrian is likely on (their
  probabilities from :class:`~prediction.imm.evidence.ModeEvidence`), started
  heading-consistently and at the pedestrian's own reference speed (its observed speed shrunk
  towards the map's); at bifurcations the weight splits by turn probabilities (learned where
  training data exists, else uniform);
* ``free``: constant velocity at the observed velocity (off-graph and diagonal walkers);
* ``stand``: standing still, plus ``start`` branches that wait and then walk along a strip,
  weighted by a start-up rate.

The mode and strip probabilities come from the observed past: :meth:`IMMPredictor.predict`
takes a short ``history`` of positions (stateless), :class:`~prediction.imm.tracker.
PedestrianTracker` filters recursively (the closed loop's usage); both give the same prediction
for the same data. No history: the weights come from the priors and the current velocity.
Beyond ``snap_limit`` from every strip only the free and standing modes remain.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from prediction.contract import Branch, Prediction
from prediction.errors import InputError, ParameterError
from prediction.graph import Node, WalkGraph
from prediction.imm.evidence import FREE, GRAPH, STAND, EvidenceState, ModeEvidence
from prediction.imm.modes import (
    delayed_start,
    free_moments,
    stand_moments,
    startup_schedule,
)
from prediction.imm.params import IMMParams, replace_model
from prediction.lqr import Backend, LQRPredictor, _check_horizon
from prediction.validation import check_finite, check_psd, check_shape, check_state

if TYPE_CHECKING:
    from prediction.imm.tracker import PedestrianTracker

HISTORY_S = 2.0
"""Observed past [s] a stateless caller should pass (the evaluation does): the mode weights
forget older evidence anyway (``switch_prob``)."""

TurnPriors = Mapping[str, Mapping[str, float]]
"""``{edge id: {successor id: probability}}``: how often walkers at the end of an edge take
each successor (missing entries: uniform over the successors)."""


@dataclass
class _Candidate:
    """A branch before the weights are finalised."""

    mode: str
    edges: tuple[str, ...]
    means: np.ndarray
    covs: np.ndarray
    switches: tuple[int, ...]
    weight: float


class IMMPredictor:
    """Multi-mode prediction with online mode weights (see module docstring).

    Parameters
    ----------
    graph : WalkGraph
    params : IMMParams, optional
        Defaults: :class:`IMMParams` (use :func:`prediction.imm.imm_params` for a shipped,
        identified set).
    turn_priors : mapping, optional
        See :data:`TurnPriors`.
    name : str
    backend : {"auto", "numpy", "numba"}
        Compiled kernels (numba, when installed) or numpy for the mode filter, the free mode's
        moments and the graph mode's LQR (:class:`~prediction.LQRPredictor`); the same result.
    """

    def __init__(
        self,
        graph: WalkGraph,
        params: IMMParams | None = None,
        *,
        turn_priors: TurnPriors | None = None,
        name: str = "imm",
        backend: Backend = "auto",
    ) -> None:
        if not isinstance(graph, WalkGraph):
            raise InputError(f"graph must be a WalkGraph, got {type(graph).__name__}")
        self.graph = graph
        self.params = params or IMMParams()
        if not isinstance(self.params, IMMParams):
            raise ParameterError(f"params must be IMMParams, got {type(self.params).__name__}")
        self.name, self.ts, self.backend = name, self.params.ts, backend
        self.history_s = HISTORY_S
        self.evidence = ModeEvidence(graph, self.params, backend=backend)
        arr = graph.arrays()
        self._ids, self._heading = graph.edge_ids, arr["heading"]
        self._turn = _turn_table(graph, turn_priors or {})
        self._turn_cache: dict[tuple[str, ...], float] = {}
        self._lqr: dict[float, LQRPredictor] = {}
        self._walk_graph = extend_dead_ends(graph, self.params.extend_dead_ends)
        self._normal = np.column_stack([-np.sin(self._heading), np.cos(self._heading)])
        self._half_width, self._p0 = arr["half_width"], arr["p0"]
        self._dir, self._length = arr["direction"], arr["length"]
        self._succ_matrix = np.zeros((len(self._ids), len(self._ids)))  # [e, s]: s follows e
        for e in graph.edge_ids:
            for s in graph.successors(e):
                self._succ_matrix[graph.edge_index(e), graph.edge_index(s.id)] = 1.0
        self.turn_priors = turn_priors or {}

    # ------------------------------------------------------------------ public API
    def predict(
        self,
        state: np.ndarray,
        *,
        horizon: int,
        cov0: np.ndarray | None = None,
        history: np.ndarray | None = None,
    ) -> Prediction:
        """Predict ``horizon`` steps of one pedestrian.

        Parameters
        ----------
        state : array_like (4,)
            ``[x, y, v, theta]`` now [m, m, m/s, rad].
        horizon : int
            Steps of ``ts``.
        cov0 : array_like (4, 4), optional
            Covariance of ``state`` for the walking modes (default: ``free_initial_cov``).
        history : array_like (n, 2), optional
            Past positions [m] at ``ts`` spacing ending now (NaN rows: missing samples). None
            or too short for one velocity (``velocity_window``): priors and the current
            velocity only.
        """
        state = check_state("state", state)
        return self.predict_many(
            state[None],
            horizon=horizon,
            cov0=None if cov0 is None else np.asarray(cov0, float)[None],
            histories=[history],
        )[0]

    def predict_many(
        self,
        states: np.ndarray,
        *,
        horizon: int,
        cov0: np.ndarray | None = None,
        histories: Sequence[np.ndarray | None] | None = None,
    ) -> list[Prediction]:
        """Predict many pedestrians at once (batched); ``histories`` as in :meth:`predict`."""
        horizon = _check_horizon(horizon)
        states = check_shape("states", states, (None, 4))
        for i, s in enumerate(states):
            check_state(f"state[{i}]", s)
        m = len(states)
        if m == 0:
            return []
        histories = [None] * m if histories is None else list(histories)
        if len(histories) != m:
            raise InputError(f"histories: one per state expected, got {len(histories)} for {m}")
        hist = [_check_history(i, h) for i, h in enumerate(histories)]
        return self.predict_from_evidence(
            states, self.evidence.run(hist, states), horizon=horizon, cov0=self._covs0(cov0, m)
        )

    def tracker(self) -> PedestrianTracker:
        """A new :class:`~prediction.imm.tracker.PedestrianTracker` using this predictor."""
        from prediction.imm.tracker import PedestrianTracker

        return PedestrianTracker(self)

    # ------------------------------------------------------------------ assembly
    def predict_from_evidence(
        self, states: np.ndarray, st: EvidenceState, *, horizon: int, cov0: np.ndarray
    ) -> list[Prediction]:
        """Predictions from a filter state (one row per state)."""
        p = self.params
        w = st.weights
        dist = self.evidence.strip_distance(states[:, :2])
        moving = states[:, 2] >= p.moving_speed
        roots = self._graph_roots(states, st.q, dist, moving)
        cands: list[list[_Candidate]] = [[] for _ in states]
        q_free = p.free_accel_noise * self._noise_factor(states[:, 2])
        free_m, free_c = free_moments(states, cov0, q_free, p.ts, horizon, backend=self.evidence.backend)
        stand_m, stand_c = stand_moments(states, p, horizon)
        for i in range(len(states)):
            w_free = w[i, FREE] + (w[i, GRAPH] if not roots[i] else 0.0)
            cands[i].append(_Candidate("free", (), free_m[i], free_c[i], (), w_free))
        self._add_graph(cands, states, cov0, st, roots, w[:, GRAPH], moving, horizon)
        self._add_standing(cands, states, stand_m, stand_c, st.q, dist, w[:, STAND], horizon)
        return [self._finish(c, horizon) for c in cands]

    def _graph_roots(
        self, states: np.ndarray, q: np.ndarray, dist: np.ndarray, moving: np.ndarray
    ) -> list[list[tuple[int, float]]]:
        """Per pedestrian, the strips the graph mode starts on and their probabilities."""
        p = self.params
        agree = np.cos(states[:, 3:4] - self._heading[None]) >= 0.0
        ok = (dist <= p.snap_limit) & (agree | ~moving[:, None])
        r = np.where(ok, q, 0.0)
        # a strip about to hand over (within the switch distance of its end) to a successor
        # the pedestrian is already on is left to that successor (its evidence decides)
        d = states[:, None, :2] - self._p0[None]
        remaining = self._length[None] - np.einsum("mej,ej->me", d, self._dir)
        on_successor = (r > 0).astype(float) @ self._succ_matrix.T > 0  # (m, E)
        r[(remaining <= p.graph.switch_distance) & on_successor] = 0.0
        out = []
        for i in range(len(states)):
            order = np.argsort(-r[i], kind="stable")[: p.max_roots]
            best = r[i, order[0]]
            keep = [int(e) for e in order if r[i, e] > 0 and r[i, e] >= p.min_root_weight * best]
            tot = sum(r[i, e] for e in keep)
            out.append([(e, float(r[i, e] / tot)) for e in keep])
        return out

    def _speed_rows(self, v: np.ndarray) -> np.ndarray:
        p = self.params
        lo, hi = p.speed_bounds
        return np.clip(np.round(v / p.speed_quantum) * p.speed_quantum, lo, hi)

    def _reference_speeds(self, states: np.ndarray, st: EvidenceState, moving: np.ndarray) -> np.ndarray:
        p = self.params
        v_obs = np.where(np.isfinite(st.mean_speed), st.mean_speed, states[:, 2])
        v = np.where(moving, p.map_speed + p.speed_shrinkage * (v_obs - p.map_speed), p.map_speed)
        return self._speed_rows(v)

    def _noise_factor(self, speed: np.ndarray) -> np.ndarray:
        """Noise growth with the walking speed (``noise_speed_exponent``), shape of ``speed``."""
        p = self.params
        return (np.maximum(speed, p.map_speed) / p.map_speed) ** p.noise_speed_exponent

    def _lqr_for(self, v_ref: float) -> LQRPredictor:
        key = round(float(v_ref), 6)
        lqr = self._lqr.get(key)
        if lqr is None:
            W = self.params.graph.W * float(self._noise_factor(np.array(key)))
            params = replace_model(self.params.graph, v_ref=key, max_branches=64, W=W)
            lqr = LQRPredictor(
                self._walk_graph,
                params,
                backend=self.backend,
                name=f"{self.name}-graph",
                heading_consistent=True,
            )
            self._lqr[key] = lqr
        return lqr

    def _walk(
        self,
        rows: list[tuple[int, int, float]],
        states: np.ndarray,
        covs: np.ndarray,
        speeds: np.ndarray,
        horizon: int,
    ) -> list[Prediction]:
        """Graph predictions of rows ``(pedestrian, edge, weight)`` from ``states (r, 4)``,
        grouped by reference speed ``speeds (r,)``."""
        out: dict[int, Prediction] = {}
        for v in np.unique(speeds):
            sel = np.flatnonzero(speeds == v)
            preds = self._lqr_for(float(v)).predict_rooted(
                states[sel], [[(self._ids[rows[j][1]], 1.0)] for j in sel], horizon=horizon, cov0=covs[sel]
            )
            for j, pr in zip(sel, preds, strict=True):
                assert pr is not None  # every row has its root edge: predict_rooted gives a Prediction
                out[int(j)] = pr
        return [out[j] for j in range(len(rows))]

    def _add_graph(
        self,
        cands: list[list[_Candidate]],
        states: np.ndarray,
        cov0: np.ndarray,
        st: EvidenceState,
        roots: list[list[tuple[int, float]]],
        w_graph: np.ndarray,
        moving: np.ndarray,
        horizon: int,
    ) -> None:
        rows = [(i, e, wr) for i, r in enumerate(roots) for e, wr in r]
        if not rows:
            return
        ped = np.array([r[0] for r in rows])
        edge = np.array([r[1] for r in rows])
        v_ref = self._reference_speeds(states, st, moving)[ped]
        shift = self._lateral_shift(states[ped, :2], edge)
        x0 = states[ped].copy()
        x0[:, :2] -= shift
        walks = self._walk(rows, x0, cov0[ped], v_ref, horizon)
        for j, ((i, _, wr), pred) in enumerate(zip(rows, walks, strict=True)):
            tp = np.array([self._turn_prob(b.edges) for b in pred.branches])
            tp = tp / tp.sum()
            for b, pb in zip(pred.branches, tp, strict=True):
                means = b.means.copy()
                means[:, :2] += shift[j]
                cands[i].append(
                    _Candidate("graph", b.edges, means, b.covs, b.switch_steps, float(w_graph[i] * wr * pb))
                )

    def _lateral_shift(self, xy: np.ndarray, edge: np.ndarray) -> np.ndarray:
        """The part of each position's offset from its strip's centre line that the graph mode
        keeps (``lateral_keep``, at most half the strip's width), as vectors ``(r, 2)`` [m]."""
        d = xy - self._p0[edge]
        lat = np.einsum("rj,rj->r", d, self._normal[edge])
        hw = self._half_width[edge]
        return (self.params.lateral_keep * np.clip(lat, -hw, hw))[:, None] * self._normal[edge]

    def _add_standing(
        self,
        cands: list[list[_Candidate]],
        states: np.ndarray,
        stand_m: np.ndarray,
        stand_c: np.ndarray,
        q: np.ndarray,
        dist: np.ndarray,
        w_stand: np.ndarray,
        horizon: int,
    ) -> None:
        """The standing branch of every pedestrian and, where it is likely enough and a strip
        is near, its start-up branches (the standing branch keeps the probability of no
        start within the horizon)."""
        p = self.params
        onset, prob, stay = startup_schedule(p, horizon)
        rows = []
        for i in range(len(states)):
            near = np.flatnonzero(dist[i] <= p.snap_limit)
            near = near[np.argsort(-q[i, near], kind="stable")][: p.max_roots]
            tot = q[i, near].sum()
            starts = onset.size and tot > 0 and w_stand[i] * (1.0 - stay) >= p.weight_floor
            cands[i].append(
                _Candidate("stand", (), stand_m[i], stand_c[i], (), w_stand[i] * (stay if starts else 1.0))
            )
            if starts:
                rows += [(i, int(e), float(q[i, e] / tot)) for e in near]
        if rows:
            self._add_startups(cands, rows, states, stand_m, stand_c, w_stand, onset, prob, horizon)

    def _add_startups(
        self,
        cands: list[list[_Candidate]],
        rows: list[tuple[int, int, float]],
        states: np.ndarray,
        stand_m: np.ndarray,
        stand_c: np.ndarray,
        w_stand: np.ndarray,
        onset: np.ndarray,
        prob: np.ndarray,
        horizon: int,
    ) -> None:
        """Start-up branches: a walk along each row's strip, delayed to each onset."""
        p = self.params
        ped = np.array([r[0] for r in rows])
        x0 = states[ped].copy()
        x0[:, 2] = p.map_speed  # walking speed from the start (see modes.delayed_start)
        x0[:, 3] = self._heading[[r[1] for r in rows]]
        P0 = np.repeat(p.free_initial_cov[None], len(rows), axis=0)
        P0[:, :2, :2] = stand_c[ped, 0, :2, :2]
        speeds = self._speed_rows(np.full(len(rows), p.map_speed))
        for (i, _, wr), pred in zip(rows, self._walk(rows, x0, P0, speeds, horizon), strict=True):
            tp = np.array([self._turn_prob(b.edges) for b in pred.branches])
            tp = tp / tp.sum()
            for b, pb in zip(pred.branches, tp, strict=True):
                for k_on, pk in zip(onset.tolist(), prob.tolist(), strict=True):
                    mm, cc = delayed_start(stand_m[i], stand_c[i], b.means, b.covs, k_on, p.startup_bin)
                    cands[i].append(
                        _Candidate(
                            "start",
                            b.edges,
                            mm,
                            cc,
                            tuple(k_on + s for s in b.switch_steps),
                            float(w_stand[i] * wr * pb * pk),
                        )
                    )

    def _turn_prob(self, edges: tuple[str, ...]) -> float:
        """Product of the turn probabilities along an edge sequence (cached)."""
        prob = self._turn_cache.get(edges)
        if prob is None:
            prob = 1.0
            for a, b in zip(edges[:-1], edges[1:], strict=False):
                prob *= self._turn.get((a, b), 1.0)
            self._turn_cache[edges] = prob
        return prob

    def _finish(self, cands: list[_Candidate], horizon: int) -> Prediction:
        """Cap the branch count, normalise, apply the weight floor, order by mode."""
        p = self.params
        cands = [c for c in cands if c.weight > 0] or cands[:1]
        cands.sort(key=lambda c: -c.weight)
        cands = cands[: p.max_branches]
        w = np.array([c.weight for c in cands], float)
        w = w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / len(w))
        floor = min(p.weight_floor, 0.5 / len(w))
        w = floor + (1.0 - floor * len(w)) * w
        order = sorted(range(len(cands)), key=lambda j: (_MODE_ORDER[cands[j].mode], cands[j].edges, -w[j]))
        return Prediction(
            p.ts,
            horizon,
            tuple(
                Branch(
                    cands[j].edges,
                    cands[j].means,
                    cands[j].covs,
                    cands[j].switches,
                    float(w[j]),
                    mode=cands[j].mode,
                )
                for j in order
            ),
        )

    def _covs0(self, cov0: np.ndarray | None, m: int) -> np.ndarray:
        if cov0 is None:
            return np.repeat(self.params.free_initial_cov[None], m, axis=0)
        c = check_finite("cov0", cov0)
        if c.shape == (4, 4):
            c = np.broadcast_to(c, (m, 4, 4))
        c = check_shape("cov0", c, (m, 4, 4))
        for ci in c:
            check_psd("cov0", ci)
        return np.array(c)

    def __repr__(self) -> str:
        return f"IMMPredictor({self.graph.name!r})"


_MODE_ORDER = {"graph": 0, "free": 1, "stand": 2, "start": 3}


def extend_dead_ends(graph: WalkGraph, length: float) -> WalkGraph:
    """A copy of ``graph`` whose dead-end nodes (nodes with a single neighbour) are moved
    ``length`` [m] outward along their strip; edge ids, widths and speeds are unchanged."""
    if length <= 0:
        return graph
    nodes = graph.nodes
    neighbours: dict[str, set[str]] = {n: set() for n in nodes}
    for e in graph.edges.values():
        neighbours[e.start].add(e.end)
        neighbours[e.end].add(e.start)
    moved = {}
    for name, nb in neighbours.items():
        if len(nb) != 1:
            continue
        other = nodes[next(iter(nb))].xy
        d = nodes[name].xy - other
        xy = nodes[name].xy + length * d / np.hypot(*d)
        moved[name] = Node(name, float(xy[0]), float(xy[1]))
    if not moved:
        return graph
    return WalkGraph(
        [moved.get(n, node) for n, node in nodes.items()],
        graph.edges.values(),
        name=graph.name,
        allow_disconnected=True,
    )


def _turn_table(graph: WalkGraph, priors: TurnPriors) -> dict[tuple[str, str], float]:
    """Turn probabilities per (edge, successor), validated and normalised over successors."""
    table: dict[tuple[str, str], float] = {}
    for a in graph.edge_ids:
        succ = [s.id for s in graph.successors(a)]
        given = dict(priors.get(a, {}))
        unknown = sorted(set(given) - set(succ))
        if unknown:
            raise ParameterError(
                f"turn priors of edge '{a}' name {unknown}, which are not its successors {succ}"
            )
        if not succ:
            continue
        raw = np.array([float(given.get(s, 1.0 / len(succ))) for s in succ])
        if not np.all(np.isfinite(raw)) or raw.min() < 0 or raw.sum() <= 0:
            raise ParameterError(f"turn priors of edge '{a}' must be non-negative and finite")
        for s, v in zip(succ, raw / raw.sum(), strict=True):
            table[(a, s)] = float(v)
    unknown_edges = sorted(set(priors) - set(graph.edge_ids))
    if unknown_edges:
        raise ParameterError(f"turn priors name edges {unknown_edges} that map '{graph.name}' does not have")
    return table


def _check_history(i: int, h: np.ndarray | None) -> np.ndarray | None:
    if h is None:
        return None
    try:
        arr = np.asarray(h, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"history[{i}] must be numeric positions (n, 2): {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"history[{i}] must have shape (n, 2), got {arr.shape}")
    arr = arr.copy()
    arr[~np.isfinite(arr).all(axis=1)] = np.nan
    return arr
