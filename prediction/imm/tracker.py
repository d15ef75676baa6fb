"""Recursive per-pedestrian use of :class:`~prediction.imm.IMMPredictor`.

:class:`PedestrianTracker` takes one observation per time step (``update``) and predicts on
demand (``predict``); it runs the same filter step as the stateless
``IMMPredictor.predict(state, history=...)``, so fed the same positions from the same first
sample both give the same prediction. :class:`TrackerBank` keeps one tracker per pedestrian id
(the closed loop's usage) and forgets pedestrians not seen for a while.

Defined behaviour for imperfect input (never an exception for data inside a control loop):
a NaN observation is a missing sample (the mode probabilities only diffuse); a time gap of
more than 1.5 steps inserts missing samples; a gap longer than ``reset_after`` seconds
restarts the pedestrian from the prior.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np

from prediction.contract import Prediction
from prediction.errors import InputError
from prediction.imm.evidence import GROUPS, EvidenceState
from prediction.imm.predictor import IMMPredictor
from prediction.lqr import _check_horizon


class PedestrianTracker:
    """Mode filter and predictor of one pedestrian.

    Parameters
    ----------
    predictor : IMMPredictor
    reset_after : float
        A gap between observations longer than this restarts the filter [s].
    """

    def __init__(self, predictor: IMMPredictor, *, reset_after: float = 2.0) -> None:
        self.predictor = predictor
        self.ts = predictor.ts
        self.reset_after = float(reset_after)
        self.reset()

    def reset(self) -> None:
        """Forget everything observed."""
        w = self.predictor.params.window_steps
        self._buf: deque[np.ndarray] = deque(maxlen=w + 1)
        self._state: EvidenceState | None = None
        self._last_obs: np.ndarray | None = None
        self._last_xy: np.ndarray | None = None
        self._velocity = np.zeros(2)  # last backward-difference velocity [m/s]
        self._time: float | None = None
        self._heading = 0.0

    @property
    def n_updates(self) -> int:
        """Velocity observations used so far."""
        return 0 if self._state is None else int(self._state.n_obs[0])

    def mode_probabilities(self) -> dict[str, float]:
        """Current probabilities of the mode groups ``stand``, ``free``, ``graph``."""
        if self._state is None:
            p = self.predictor.params
            return dict(
                zip(GROUPS, (p.prior_stand, p.prior_free, 1 - p.prior_stand - p.prior_free), strict=True)
            )
        return dict(zip(GROUPS, self._state.weights[0].tolist(), strict=True))

    def update(self, observation: Sequence[float] | np.ndarray, t: float | None = None) -> None:
        """Add the observation of the next time step.

        Parameters
        ----------
        observation : array_like (2,) or (4,)
            Position ``[x, y]`` [m], or a state ``[x, y, v, theta]`` whose speed and heading are
            then used as the prediction's start (otherwise they are estimated from the
            positions). NaN entries: a missing sample.
        t : float, optional
            Time of the observation [s]; without it, observations are one ``ts`` apart.

        Raises
        ------
        InputError
            Only for a wrong shape (a programming error), never for the values.
        """
        obs = np.asarray(observation, dtype=float).reshape(-1)
        if obs.shape not in ((2,), (4,)):
            raise InputError(f"observation must be [x, y] or [x, y, v, theta], got shape {obs.shape}")
        missing = self._missing_steps(t)
        if missing is None:
            self.reset()
        else:
            for _ in range(missing):
                self._push(np.full(2, np.nan))
        self._push(obs[:2] if np.isfinite(obs).all() else np.full(2, np.nan))
        if np.isfinite(obs).all() and obs.size == 4:
            self._last_obs = obs.copy()
        if t is not None:
            self._time = float(t)
        elif self._time is not None:
            self._time += self.ts

    def _missing_steps(self, t: float | None) -> int | None:
        """Missing samples before an observation at ``t`` (None: restart)."""
        if t is None or self._time is None:
            return 0
        gap = float(t) - self._time
        if not np.isfinite(gap) or gap > self.reset_after or gap < -1e-9:
            return None
        return max(0, int(round(gap / self.ts)) - 1)

    def _push(self, xy: np.ndarray) -> None:
        ev = self.predictor.evidence
        if self._state is None:
            if not np.isfinite(xy).all():
                return  # nothing seen yet: a missing sample carries no information
            self._state = ev.initial(xy[None])
            self._buf.append(xy)
            self._last_xy = xy.copy()
            return
        self._buf.append(xy)
        w = self.predictor.params.window_steps
        vel = np.full((1, 2), np.nan)
        if len(self._buf) == w + 1:
            vel[0] = (self._buf[-1] - self._buf[0]) / (w * self.ts)
        if np.isfinite(vel).all():
            self._velocity = vel[0].copy()
        if np.isfinite(xy).all():
            self._last_xy = xy.copy()
        ev.step(self._state, np.array([0]), xy[None], vel)

    def current_state(self) -> np.ndarray | None:
        """``[x, y, v, theta]`` of the last finite observation: the observed state if it was
        one, else its position with the last backward-difference velocity (the velocity of the
        last complete window, kept through missing samples; None before any position)."""
        if self._last_xy is None:
            return None
        last = self._last_xy
        if self._last_obs is not None and np.allclose(self._last_obs[:2], last):
            return self._last_obs.copy()
        v = float(np.hypot(*self._velocity))
        if v >= 0.05:
            self._heading = float(np.arctan2(self._velocity[1], self._velocity[0]))
        return np.array([last[0], last[1], v, self._heading])

    def predict(self, horizon: int, cov0: np.ndarray | None = None) -> Prediction | None:
        """Predict ``horizon`` steps from the last finite observation (the mode weights are
        those of now: missing samples only diffuse them). None before the first finite
        observation."""
        horizon = _check_horizon(horizon)
        x = self.current_state()
        if x is None or self._state is None:
            return None
        st = self._state.copy()
        self.predictor.evidence.observe_state_if_blind(st, x[None])
        return self.predictor.predict_from_evidence(
            x[None], st, horizon=horizon, cov0=self.predictor._covs0(cov0, 1)
        )[0]


class TrackerBank:
    """One :class:`PedestrianTracker` per pedestrian id.

    Parameters
    ----------
    predictor : IMMPredictor
    forget_after : float
        A pedestrian not observed for this long is dropped [s].
    """

    def __init__(self, predictor: IMMPredictor, *, forget_after: float = 5.0) -> None:
        self.predictor = predictor
        self.forget_after = float(forget_after)
        self._trackers: dict[object, PedestrianTracker] = {}
        self._seen: dict[object, float] = {}

    def reset(self) -> None:
        """Forget every pedestrian."""
        self._trackers.clear()
        self._seen.clear()

    def update(self, ids: Sequence[object], observations: np.ndarray, t: float) -> None:
        """Observations ``(n, 2)`` or ``(n, 4)`` of pedestrians ``ids`` at time ``t`` [s]."""
        obs = np.asarray(observations, dtype=float)
        if obs.ndim != 2 or len(obs) != len(ids):
            raise InputError(f"observations must have one row per id ({len(ids)}), got {obs.shape}")
        for pid, o in zip(ids, obs, strict=True):
            tr = self._trackers.get(pid)
            if tr is None:
                tr = self._trackers[pid] = PedestrianTracker(self.predictor)
            tr.update(o, t)
            self._seen[pid] = float(t)
        for pid in [p for p, ts in self._seen.items() if t - ts > self.forget_after]:
            del self._trackers[pid], self._seen[pid]

    def predict(self, ids: Sequence[object], horizon: int) -> list[Prediction | None]:
        """Predictions of the tracked pedestrians ``ids`` (None: never observed)."""
        return [self._trackers[i].predict(horizon) if i in self._trackers else None for i in ids]
