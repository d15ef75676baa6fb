"""The one fallback mechanism: a predictor that hands the states its primary cannot predict to
another predictor, and counts them.

The map-based predictors raise :class:`~prediction.errors.MapError` for a state they cannot
place (:class:`~prediction.LQRPredictor` with ``off_map="error"``: on no walking strip or
heading against every strip; :class:`~prediction.baselines.rl.RLPredictor`: state or history
off its grid). :class:`FallbackPredictor` catches that error type only (a malformed state, an
:class:`~prediction.errors.InputError`, still raises) and predicts the state with the fallback,
usually constant velocity (:func:`with_cv_fallback`). The registry
(:mod:`prediction.registry`) builds its off-map fallbacks with it, and the closed loop wraps
any predictor object it is given in it, so a jaywalker never ends an episode.

Example::

    from prediction import LQRPredictor, get_map
    from prediction.fallback import with_cv_fallback
    graph = get_map("paper_intersection")
    pred = with_cv_fallback(LQRPredictor(graph), ts=0.1)
    pred.predict([30.0, 30.0, 1.0, 0.0], horizon=20)   # off the map: constant velocity
    pred.n_fallback                                    # 1
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any

import numpy as np

from prediction.contract import Prediction
from prediction.errors import MapError, ParameterError

CANNOT_PREDICT: tuple[type[Exception], ...] = (MapError,)
"""The documented "cannot predict this state" error types of the predictors (the fallback
catches these and nothing else)."""


def accepts_keyword(obj: Any, method: str, argument: str) -> bool:
    """Whether ``obj.<method>`` takes the keyword ``argument`` (e.g. ``history``)."""
    try:
        return argument in inspect.signature(getattr(obj, method)).parameters
    except (TypeError, ValueError, AttributeError):
        return False


class FallbackPredictor:
    """``primary``'s prediction, or ``fallback``'s for the states ``primary`` rejects with one
    of the ``catch`` error types (counted in :attr:`n_fallback`).

    Parameters
    ----------
    primary : Predictor
        Any object with ``predict(state, *, horizon)`` (``cov0``, ``history`` and
        ``predict_many`` are used when it has them).
    fallback : Predictor
        Predicts the rejected states; same sampling time ``ts`` [s] as ``primary``.
    name : str, optional
        Name in tables and logs (default: ``primary.name``, else its class name).
    catch : tuple of exception types
        The errors meaning "cannot predict this state" (default :data:`CANNOT_PREDICT`).

    Attributes
    ----------
    n_fallback : int
        States predicted by ``fallback`` so far.
    ts : float
        Sampling time [s] (``primary.ts``, else ``fallback.ts``).
    history_s : float
        ``primary.history_s`` (past [s] it uses), only when ``primary`` has one.

    Raises
    ------
    ParameterError
        ``primary`` and ``fallback`` have different ``ts``.
    """

    def __init__(
        self,
        primary: Any,
        fallback: Any,
        *,
        name: str | None = None,
        catch: tuple[type[Exception], ...] = CANNOT_PREDICT,
    ) -> None:
        ts_f = float(fallback.ts)
        ts_p = float(getattr(primary, "ts", ts_f))
        if abs(ts_p - ts_f) > 1e-12:
            raise ParameterError(
                f"the fallback predictor has ts = {ts_f:g} s, the primary "
                f"{ts_p:g} s: expected the same sampling time"
            )
        self.primary, self.fallback, self.catch = primary, fallback, tuple(catch)
        self.name = name or str(getattr(primary, "name", type(primary).__name__))
        self.ts = ts_p
        if hasattr(primary, "history_s"):
            self.history_s = float(primary.history_s)
        self.n_fallback = 0

    def predict(
        self,
        state: np.ndarray,
        *,
        horizon: int,
        cov0: np.ndarray | None = None,
        history: np.ndarray | None = None,
    ) -> Prediction:
        """``primary.predict`` (given ``cov0`` and ``history`` when it takes them), else
        ``fallback.predict`` (given ``cov0``; its own default covariance when None).

        Parameters
        ----------
        state : array_like (4,)
            ``[x, y, v, theta]`` [m, m, m/s, rad].
        horizon : int
            Steps of ``ts``.
        cov0 : array_like (4, 4), optional
            Covariance of ``state`` (default: each predictor's own).
        history : array_like (n, 2), optional
            Past positions [m], passed to a primary that takes ``history``.
        """
        kw: dict[str, Any] = {} if cov0 is None else {"cov0": cov0}
        try:
            if history is not None and accepts_keyword(self.primary, "predict", "history"):
                return self.primary.predict(state, horizon=horizon, history=history, **kw)
            return self.primary.predict(state, horizon=horizon, **kw)
        except self.catch:
            self.n_fallback += 1
            return self.fallback.predict(state, horizon=horizon, **kw)

    def predict_many(
        self,
        states: np.ndarray,
        *,
        horizon: int,
        cov0: np.ndarray | None = None,
        histories: Sequence[np.ndarray | None] | None = None,
    ) -> list[Prediction]:
        """One batched ``primary.predict_many`` call when every state can be predicted by it;
        otherwise :meth:`predict` state by state (the same per-state predictions).

        Parameters
        ----------
        states : array_like (n, 4)
        horizon : int
        cov0 : array_like (n, 4, 4) or (4, 4), optional
        histories : sequence of (n_i, 2) arrays or None, optional
            One past per state, passed to a primary that takes ``histories``/``history``.
        """
        states = np.asarray(states, float)
        if hasattr(self.primary, "predict_many"):
            kw: dict[str, Any] = {} if cov0 is None else {"cov0": cov0}
            if histories is not None and accepts_keyword(self.primary, "predict_many", "histories"):
                kw["histories"] = histories
            try:
                return list(self.primary.predict_many(states, horizon=horizon, **kw))
            except self.catch:
                pass  # some state it cannot predict: state by state, with the fallback
        n = len(states)
        c = np.asarray(cov0, float) if cov0 is not None else None
        covs = [None] * n if c is None else [c] * n if c.ndim == 2 else list(c)
        hist = [None] * n if histories is None else list(histories)
        return [
            self.predict(s, horizon=horizon, cov0=ci, history=h)
            for s, ci, h in zip(states, covs, hist, strict=True)
        ]

    def __repr__(self) -> str:
        return (
            f"FallbackPredictor({self.primary!r}, fallback={self.fallback!r}, n_fallback={self.n_fallback})"
        )


def with_cv_fallback(
    primary: Any,
    *,
    ts: float,
    accel_noise: float = 0.3,
    initial_cov: np.ndarray | None = None,
    name: str | None = None,
) -> FallbackPredictor:
    """``primary`` with the constant-velocity predictor as its fallback.

    Parameters
    ----------
    primary : Predictor
    ts : float
        Sampling time of the fallback [s] (that of ``primary``).
    accel_noise : float
        White-noise acceleration intensity of the fallback [m^2/s^3].
    initial_cov : ndarray (4, 4), optional
        Default state covariance of the fallback [m^2, m^2, (m/s)^2, rad^2] (None: the
        constant-velocity predictor's own default).
    name : str, optional
        See :class:`FallbackPredictor`.
    """
    from prediction.baselines.constant_velocity import ConstantVelocityPredictor

    cv = ConstantVelocityPredictor(ts, accel_noise, initial_cov=initial_cov)
    return FallbackPredictor(primary, cv, name=name)
