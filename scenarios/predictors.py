"""Predictors for the closed loop, all obeying the prediction contract.

- ``lqr`` / ``lqr-relinearised``: :class:`prediction.LQRPredictor` on the scenario's walk graph,
  with the constant-velocity predictor as its off-map model (a jaywalker never breaks the loop);
- ``cv``: :class:`prediction.baselines.constant_velocity.ConstantVelocityPredictor`;
- ``imm``: :class:`prediction.imm.IMMPredictor` (modes weighted online from each pedestrian's
  observed past) with the shipped ``"dut"`` parameters, run as a :class:`TrackingPredictor`
  (one recursive tracker per pedestrian id, fed every step);
- ``rl``: :class:`prediction.baselines.rl.RLPredictor` (the paper's planning baseline) on the
  scenario's walk graph with its eight arm-end goals, built once per process (the value
  functions are cached on disk: the first build runs value iteration, about 1-2 min);
- ``none``: :class:`StaticPredictor`, each pedestrian a static disc at its observed position;
- ``oracle``: :class:`OraclePredictor`, the true future positions from the simulation.

Also: :func:`vehicle_prediction` turns an observed car into a one-branch prediction whose
ellipse at the planner's level covers its body. (Pedestrian body radii go to the planner
separately, ``MPCPlanner.solve(..., obstacle_radii=)``.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from planner.constraints import mahalanobis_radius
from prediction.baselines.constant_velocity import ConstantVelocityPredictor
from prediction.contract import Branch, Prediction
from prediction.graph import WalkGraph
from prediction.lqr import LQRPredictor
from prediction.validation import check_state
from scenarios.errors import ScenarioError
from scenarios.pedestrians import PedestrianTracks

PREDICTOR_NAMES = ("lqr", "lqr-relinearised", "cv", "rl", "imm", "none", "oracle")


class StaticPredictor:
    """No prediction: the pedestrian stays where it is, a disc of ``radius`` [m] at the planner's
    ``confidence`` and ``chance_form`` (see :func:`planner.mahalanobis_radius`).

    Parameters
    ----------
    ts : float
        Sampling time [s].
    radius : float
        Radius of the ``confidence`` ellipse (a circle) [m].
    confidence : float
        Confidence at which the circle has that radius (planner's level).
    chance_form : str
        The planner's chance-constraint form (``MPCConfig.chance_form``).
    name : str
    """

    def __init__(self, ts: float = 0.1, radius: float = 0.3, *, confidence: float = 0.99,
                 chance_form: str = "halfplane", name: str = "none") -> None:
        self.ts = float(ts)
        self.name = name
        self._var = (radius / float(mahalanobis_radius(confidence, chance_form))) ** 2

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None
                ) -> Prediction:
        """``horizon + 1`` copies of ``state`` with a constant isotropic position covariance."""
        x = check_state("state", state)
        means = np.repeat(x[None], horizon + 1, axis=0)
        means[:, 2] = 0.0
        covs = np.zeros((horizon + 1, 4, 4))
        covs[:, 0, 0] = covs[:, 1, 1] = self._var
        covs[:, 2, 2] = covs[:, 3, 3] = 1e-6
        return Prediction(self.ts, horizon, (Branch((), means, covs, (), 1.0),))


class OraclePredictor:
    """Perfect prediction from the simulated pedestrian tracks (a reference, not a predictor).

    :meth:`predict_tracks` is used by the closed loop (pedestrian index and time known);
    :meth:`predict` finds the pedestrian and time whose true state matches ``state``.

    Parameters
    ----------
    tracks : PedestrianTracks
    ts : float
        Sampling time [s].
    sigma : float
        Position std of the returned (near-deterministic) Gaussians [m].
    """

    def __init__(self, tracks: PedestrianTracks, ts: float = 0.1, *, sigma: float = 0.02,
                 name: str = "oracle") -> None:
        self.tracks = tracks
        self.ts = float(ts)
        self.sigma = float(sigma)
        self.name = name

    def _prediction(self, future: np.ndarray, horizon: int) -> Prediction:
        covs = np.zeros((horizon + 1, 4, 4))
        covs[:, 0, 0] = covs[:, 1, 1] = self.sigma**2
        covs[:, 2, 2] = covs[:, 3, 3] = 1e-6
        return Prediction(self.ts, horizon, (Branch(("oracle",), future.copy(), covs, (), 1.0),))

    def predict_tracks(self, ids: Sequence[int], time: float, *, horizon: int) -> list[Prediction]:
        """True futures of pedestrians ``ids`` from ``time`` [s]."""
        return [self._prediction(self.tracks.future(i, time, horizon, self.ts), horizon)
                for i in ids]

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None
                ) -> Prediction:
        """The true future of the track sample nearest to ``state`` (position)."""
        x = check_state("state", state)
        d = np.hypot(*(self.tracks.states[..., :2] - x[:2]).transpose(2, 0, 1))
        d = np.where(self.tracks.active, d, np.inf)
        ped, k = np.unravel_index(int(np.argmin(d)), d.shape)
        return self.predict_tracks([int(ped)], float(self.tracks.t[k]), horizon=horizon)[0]


class TrackingPredictor:
    """A predictor that needs each pedestrian's past, run recursively in the closed loop.

    The closed loop calls :meth:`observe` with every visible pedestrian each step, then
    :meth:`predict_ids`; :meth:`reset` starts a new episode. :meth:`predict` (stateless, no
    history) serves callers that only have a state.

    Parameters
    ----------
    predictor : IMMPredictor
    """

    def __init__(self, predictor: Any) -> None:
        from prediction.imm import TrackerBank

        self.predictor = predictor
        self.bank = TrackerBank(predictor)
        self.name, self.ts = predictor.name, predictor.ts

    def reset(self) -> None:
        """Forget every pedestrian (a new episode)."""
        self.bank.reset()

    def observe(self, ids: Sequence[int], observations: np.ndarray, time_s: float) -> None:
        """Measured states ``[x, y, v, theta]`` of pedestrians ``ids`` at ``time_s`` [s]."""
        self.bank.update(list(ids), observations, time_s)

    def predict_ids(self, ids: Sequence[int], *, horizon: int) -> list[Prediction | None]:
        """Predictions of the observed pedestrians ``ids`` (None: never observed)."""
        return self.bank.predict(list(ids), horizon)

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None
                ) -> Prediction:
        """Stateless prediction from a state alone (no history: prior mode weights)."""
        return self.predictor.predict(state, horizon=horizon, cov0=cov0)


def make_predictor(name: str, graph: WalkGraph, *, tracks: PedestrianTracks | None = None,
                   ts: float = 0.1, confidence: float = 0.99,
                   chance_form: str = "halfplane") -> object:
    """A predictor by name (one of :data:`PREDICTOR_NAMES`).

    ``confidence`` and ``chance_form`` are the planner's (they size the ``"none"`` disc).

    Raises
    ------
    ScenarioError
        Unknown name, or ``"oracle"`` without ``tracks``.
    """
    if name == "lqr":
        return LQRPredictor(graph, off_map=ConstantVelocityPredictor(ts), name="lqr")
    if name == "lqr-relinearised":
        return LQRPredictor(graph, model="relinearised", off_map=ConstantVelocityPredictor(ts),
                            name="lqr-relinearised")
    if name == "cv":
        return ConstantVelocityPredictor(ts)
    if name == "imm":
        from prediction.imm import IMMPredictor, imm_params

        params = imm_params("dut")
        return TrackingPredictor(IMMPredictor(graph, params if abs(params.ts - ts) < 1e-12
                                              else params.resampled(ts), name="imm"))
    if name == "rl":
        return _rl_predictor(graph, float(ts))
    if name == "none":
        return StaticPredictor(ts, confidence=confidence, chance_form=chance_form)
    if name == "oracle":
        if tracks is None:
            raise ScenarioError("the oracle predictor needs the episode's pedestrian tracks")
        return OraclePredictor(tracks, ts)
    raise ScenarioError(f"unknown predictor {name!r}: choose from {PREDICTOR_NAMES}")


@lru_cache(maxsize=2)
def _rl_predictor(graph: WalkGraph, ts: float) -> object:
    """The RL baseline on ``graph`` (pure ``predict``: safe to share between episodes)."""
    from prediction.baselines.rl import RLPredictor

    return RLPredictor(graph, ts=ts, name="rl")


def vehicle_prediction(state: np.ndarray, *, horizon: int, ts: float = 0.1,
                       length: float = 5.0, width: float = 2.0, sigma_rate: float = 0.3,
                       confidence: float = 0.99, chance_form: str = "halfplane") -> Prediction:
    """Constant-velocity prediction of a car ``[x, y, psi, v]`` whose ellipse covers its body.

    The ellipse the planner keeps clear at ``confidence`` and ``chance_form`` (see
    :func:`planner.mahalanobis_radius`) has semi-axes ``(sqrt(2) L/2, sqrt(2) W/2)`` (the smallest
    aligned ellipse of that aspect containing the rectangle) plus ``sigma_rate * t`` [m].
    """
    x, y, psi, v = (float(s) for s in state)
    t = ts * np.arange(horizon + 1)
    c, s = math.cos(psi), math.sin(psi)
    means = np.column_stack([x + v * c * t, y + v * s * t, np.full_like(t, v), np.full_like(t, psi)])
    q = float(mahalanobis_radius(confidence, chance_form))
    a = (math.sqrt(2) * length / 2 + sigma_rate * t) / q
    b = (math.sqrt(2) * width / 2 + sigma_rate * t) / q
    covs = np.zeros((horizon + 1, 4, 4))
    covs[:, 0, 0] = a * a * c * c + b * b * s * s
    covs[:, 1, 1] = a * a * s * s + b * b * c * c
    covs[:, 0, 1] = covs[:, 1, 0] = (a * a - b * b) * c * s
    covs[:, 2, 2] = covs[:, 3, 3] = 1e-6
    return Prediction(ts, horizon, (Branch(("vehicle",), means, covs, (), 1.0),))
