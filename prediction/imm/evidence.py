"""Online mode and strip probabilities from an observed track (an IMM-style Bayesian filter).

Three mode groups, with a Markov chain between them (stay with ``1 - switch_prob``). Each
velocity observation ``z`` (speed ``s``, heading ``phi``) is scored by

* ``stand``: the speed is half-normal with scale ``s_S`` (a standing pedestrian's measured
  speed is noise), the heading uniform;
* ``free``: the speed is ``N(map_speed, s_W^2)`` (a walker), the heading uniform;
* ``graph``: the speed as ``free``, the heading von Mises about the heading of the strip ``e``
  the pedestrian walks on (concentration ``kappa``), and leaving the strip is penalised by
  ``exp(-d_out^2 / (2 g^2))`` (``d_out``: distance outside the strip). Within the graph mode a
  distribution ``q_e`` over the strips is filtered too; each step a share ``edge_mixing`` of it
  moves to the strips the pedestrian is on now (so walkers can enter new strips).

Below ``moving_speed`` the heading carries no evidence. Observations are velocities
``z_k = (p_k - p_{k-w}) / (w ts)`` from positions ``p`` sampled at ``ts``; measurement noise
``s_m`` adds ``2 s_m^2 / (w ts)^2`` to the standing variance. Consecutive windows overlap, so
every log-likelihood is multiplied by ``evidence_weight``. A missing position (NaN) makes the
steps whose window needs it prediction-only (the Markov chain still runs). With no velocity at
all the caller may pass the current state's velocity as the only observation.

The filter is vectorised over pedestrians; :class:`EvidenceState` holds one row per pedestrian,
so the recursive tracker and the stateless call on a history share every line of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import i0e

from prediction.errors import ParameterError
from prediction.graph import WalkGraph
from prediction.imm.params import IMMParams

GROUPS = ("stand", "free", "graph")
"""Column order of the mode-group weights."""
STAND, FREE, GRAPH = 0, 1, 2
GATE_CUT = 8.0
"""A strip farther than ``GATE_CUT * strip_gate`` outside contributes no location prior."""
Q_CUT = 1e-15
"""Strip probabilities below this are set to 0 (the filter then skips those strips)."""
SPEED_TIME_CONSTANT = 1.0
"""Time constant of the exponentially weighted mean speed of a track [s]."""


@dataclass
class EvidenceState:
    """Filter state of ``m`` pedestrians.

    Attributes
    ----------
    log_w : ndarray (m, 3)
        Log-probabilities of the mode groups (:data:`GROUPS`), normalised per row.
    q : ndarray (m, E)
        Probability of each strip within the graph mode (rows sum to 1).
    mean_speed : ndarray (m,)
        Exponentially weighted mean observed speed [m/s] (NaN: no observation yet).
    n_obs : ndarray (m,) int
        Velocity observations used.
    """

    log_w: np.ndarray
    q: np.ndarray
    mean_speed: np.ndarray
    n_obs: np.ndarray

    @property
    def weights(self) -> np.ndarray:
        """Mode-group probabilities, shape (m, 3)."""
        return np.exp(self.log_w)

    def copy(self) -> EvidenceState:
        """An independent copy."""
        return EvidenceState(self.log_w.copy(), self.q.copy(), self.mean_speed.copy(), self.n_obs.copy())


class ModeEvidence:
    """The mode/strip filter of one walk graph (see module docstring).

    Parameters
    ----------
    graph : WalkGraph
    params : IMMParams
    backend : {"auto", "numpy", "numba"}
        The compiled filter (numba, when installed) or numpy; both give the same result.
    """

    def __init__(self, graph: WalkGraph, params: IMMParams, *, backend: str = "auto") -> None:
        from prediction.imm import _evidence_kernel as kern

        if backend not in ("auto", "numpy", "numba"):
            raise ParameterError(f"backend must be 'auto', 'numpy' or 'numba', got {backend!r}")
        if backend == "numba" and not kern.HAVE_NUMBA:
            raise ParameterError("backend='numba' needs numba: pip install 'pedmpc[fast]'")
        self.backend = ("numba" if kern.HAVE_NUMBA else "numpy") if backend == "auto" else backend
        self._kern = kern
        self.graph, self.params = graph, params
        arr = graph.arrays()
        self._p0, self._dir, self._len = arr["p0"], arr["direction"], arr["length"]
        self._hw, self._heading = arr["half_width"], arr["heading"]
        p = params
        scale = 1.0 / (p.window_steps * p.ts) ** 2
        self._var_stand = p.stand_velocity_noise**2 + 2.0 * p.position_noise**2 * scale
        self._log_half_normal = math.log(2.0 / math.sqrt(2 * math.pi * self._var_stand))
        k = p.heading_concentration
        self._log_vm_norm = math.log(2 * math.pi) + math.log(i0e(k)) + k  # log(2 pi I0(k))
        stay = 1.0 - p.switch_prob
        self._transition = np.full((3, 3), p.switch_prob / 2.0) + np.eye(3) * (stay - p.switch_prob / 2)
        self._log_prior = np.log([p.prior_stand, p.prior_free, 1.0 - p.prior_stand - p.prior_free])
        self._consts = np.array(
            [
                p.evidence_weight,
                self._log_half_normal,
                self._var_stand,
                p.map_speed,
                p.walking_speed_spread,
                p.moving_speed,
                p.heading_concentration,
                self._log_vm_norm,
                p.strip_gate,
                p.edge_mixing,
                min(1.0, p.ts / SPEED_TIME_CONSTANT),
                GATE_CUT,
                Q_CUT,
            ]
        )
        self._geometry = (
            np.ascontiguousarray(self._p0),
            np.ascontiguousarray(self._dir),
            np.ascontiguousarray(self._len),
            np.ascontiguousarray(self._hw),
            np.ascontiguousarray(self._heading),
        )

    # ------------------------------------------------------------------ geometry
    def strip_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance [m] of points ``(m, 2)`` outside every strip (0 inside), shape (m, E)."""
        d = points[:, None, :] - self._p0[None]
        along = np.einsum("mej,ej->me", d, self._dir)
        lateral = self._dir[:, 0] * d[..., 1] - self._dir[:, 1] * d[..., 0]
        da = np.maximum(0.0, np.maximum(-self._hw - along, along - self._len - self._hw))
        dl = np.maximum(0.0, np.abs(lateral) - self._hw)
        return np.hypot(da, dl)

    def _location_prior(self, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strip distribution of a pedestrian at distances ``dist (m, E)`` and whether any
        strip is near (gate above 1e-9)."""
        z = dist / self.params.strip_gate
        gate = np.where(z < GATE_CUT, np.exp(-0.5 * z**2), 0.0)
        tot = gate.sum(axis=1, keepdims=True)
        near = tot[:, 0] > 1e-9
        q = np.where(near[:, None], gate / np.maximum(tot, 1e-300), 1.0 / gate.shape[1])
        return q, near

    # ------------------------------------------------------------------ filter
    def initial(self, positions: np.ndarray) -> EvidenceState:
        """Prior state of pedestrians first seen at ``positions (m, 2)`` [m]."""
        m = len(positions)
        q, _ = self._location_prior(self.strip_distance(positions))
        return EvidenceState(
            np.tile(self._log_prior, (m, 1)), q, np.full(m, np.nan), np.zeros(m, dtype=np.int64)
        )

    def step(
        self, st: EvidenceState, rows: np.ndarray, positions: np.ndarray, velocities: np.ndarray
    ) -> None:
        """One time step, in place, for the pedestrians ``rows`` with positions ``(r, 2)`` and
        velocity observations ``(r, 2)`` (NaN: no observation, prediction only)."""
        if self.backend == "numba":
            self._kern.filter_step(
                st.log_w,
                st.q,
                st.mean_speed,
                st.n_obs,
                np.asarray(rows, np.int64),
                np.asarray(positions, float),
                np.asarray(velocities, float),
                self._transition,
                self._consts,
                *self._geometry,
            )
            return
        w = np.exp(st.log_w[rows]) @ self._transition
        ok = np.isfinite(velocities).all(axis=1) & np.isfinite(positions).all(axis=1)
        log_w = np.log(w)
        if ok.any():
            log_w[ok] = self._update(st, rows[ok], log_w[ok], positions[ok], velocities[ok])
        st.log_w[rows] = log_w - logsumexp(log_w, axis=1, keepdims=True)

    def _update(
        self, st: EvidenceState, rows: np.ndarray, log_w: np.ndarray, pos: np.ndarray, z: np.ndarray
    ) -> np.ndarray:
        """Bayes' rule for one velocity observation ``z (r, 2)`` at positions ``pos (r, 2)``:
        returns the updated (unnormalised) log-weights and updates ``q`` in place."""
        p = self.params
        g = p.evidence_weight
        speed = np.hypot(z[:, 0], z[:, 1])
        ll_stand = self._log_half_normal - 0.5 * speed**2 / self._var_stand
        ll_walk = -0.5 * ((speed - p.map_speed) / p.walking_speed_spread) ** 2 - math.log(
            math.sqrt(2 * math.pi) * p.walking_speed_spread
        )
        moving = speed >= p.moving_speed
        phi = np.arctan2(z[:, 1], z[:, 0])
        uniform = -math.log(2 * math.pi)
        ll_dir = np.where(
            moving[:, None],
            p.heading_concentration * np.cos(phi[:, None] - self._heading[None]) - self._log_vm_norm,
            uniform,
        )
        dist = self.strip_distance(pos)
        ll_edge = ll_walk[:, None] + ll_dir - 0.5 * (dist / p.strip_gate) ** 2
        q_loc, near = self._location_prior(dist)
        q = st.q[rows]
        q_pred = np.where(near[:, None], (1 - p.edge_mixing) * q + p.edge_mixing * q_loc, q)
        with np.errstate(divide="ignore"):
            a = np.log(q_pred) + g * ll_edge
        ll_graph = logsumexp(a, axis=1)
        q_new = np.exp(a - ll_graph[:, None])
        st.q[rows] = np.where(q_new < Q_CUT, 0.0, q_new)
        ms = st.mean_speed[rows]
        alpha = min(1.0, p.ts / SPEED_TIME_CONSTANT)
        st.mean_speed[rows] = np.where(np.isfinite(ms), ms + alpha * (speed - ms), speed)
        st.n_obs[rows] += 1
        return log_w + np.column_stack([g * (ll_stand + uniform), g * (ll_walk + uniform), ll_graph])

    # ------------------------------------------------------------------ whole histories
    def run(self, histories: Sequence[np.ndarray | None], states: np.ndarray) -> EvidenceState:
        """The filter over each pedestrian's history, from its first sample to its last.

        Parameters
        ----------
        histories : sequence of ndarray (n_i, 2) or None
            Past positions [m] at ``ts`` spacing, the last row at the prediction time (NaN
            rows: missing samples). None or fewer than ``window + 1`` samples: no velocity
            can be formed and the current state's velocity is used as the only observation.
        states : ndarray (m, 4)
            Current states ``[x, y, v, theta]`` (the start of an empty history, and the
            fallback observation).
        """
        m = len(histories)
        w = self.params.window_steps
        hist = [np.empty((0, 2)) if h is None else np.asarray(h, float).reshape(-1, 2) for h in histories]
        n = max([len(h) for h in hist] + [1])
        pos = np.full((m, n, 2), np.nan)
        for i, h in enumerate(hist):
            if len(h):
                pos[i, n - len(h) :] = h
        first = np.array([n - len(h) + _first_finite_row(h) for h in hist])
        states = np.asarray(states, float)
        start_xy = np.array([_first_finite(h) for h in hist]).reshape(m, 2)
        st = self.initial(np.where(np.isfinite(start_xy), start_xy, states[:, :2]))
        if self.backend == "numba":
            self._kern.filter_history(
                st.log_w,
                st.q,
                st.mean_speed,
                st.n_obs,
                pos,
                first.astype(np.int64),
                w,
                self.params.ts,
                self._transition,
                self._consts,
                *self._geometry,
            )
            self.observe_state_if_blind(st, states)
            return st
        for k in range(1, n):
            rows = np.flatnonzero(first <= k - 1)
            if rows.size == 0:
                continue
            vel = np.full((rows.size, 2), np.nan)
            ok = k - w >= first[rows]
            if ok.any():
                vel[ok] = (pos[rows[ok], k] - pos[rows[ok], k - w]) / (w * self.params.ts)
            self.step(st, rows, pos[rows, k], vel)
        self.observe_state_if_blind(st, states)
        return st

    def observe_state_if_blind(self, st: EvidenceState, states: np.ndarray) -> None:
        """For the pedestrians with no velocity observation yet, one step that observes the
        current state's velocity ``v [cos theta, sin theta]`` (in place)."""
        rows = np.flatnonzero(st.n_obs == 0)
        if rows.size:
            s = states[rows]
            vel = s[:, 2:3] * np.column_stack([np.cos(s[:, 3]), np.sin(s[:, 3])])
            self.step(st, rows, s[:, :2], vel)


def _first_finite_row(h: np.ndarray) -> int:
    """Index of the first finite row of ``h`` (``len(h)`` if none)."""
    ok = np.flatnonzero(np.isfinite(h).all(axis=1)) if len(h) else np.zeros(0, int)
    return int(ok[0]) if ok.size else len(h)


def _first_finite(h: np.ndarray) -> np.ndarray:
    ok = np.flatnonzero(np.isfinite(h).all(axis=1)) if len(h) else np.zeros(0, int)
    return h[ok[0]] if ok.size else np.full(2, np.nan)


def logsumexp(a: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """``log(sum(exp(a)))`` along ``axis``, stable for ``-inf`` entries (numpy only; scipy's
    version costs more than the whole filter step on these small arrays)."""
    amax = np.max(a, axis=axis, keepdims=True)
    amax = np.where(np.isfinite(amax), amax, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - amax), axis=axis, keepdims=True)) + amax
    return out if keepdims else np.squeeze(out, axis=axis)
