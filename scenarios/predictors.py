"""Predictors for the closed loop, all obeying the prediction contract.

The closed loop's table :data:`CLOSED_LOOP_PREDICTORS` is the prediction registry
(:data:`prediction.registry.PREDICTORS`, one set of names, descriptions and defaults) extended
with what only a closed loop has; :func:`make_predictor` builds from it with the registry's
default ``off_map="fallback"`` (a pedestrian the predictor cannot place on the map, a jaywalker
or a heading against every strip, is predicted by constant velocity and never breaks the loop):

- ``lqr`` / ``lqr-relinearised``, ``cv``, ``rl``: as registered (``rl``: the paper's planning
  baseline on the scenario's walk graph with its eight arm-end goals, built once per process; its
  value functions are cached on disk, the first build runs value iteration, about 1-2 min);
- ``imm``: the registry's :class:`prediction.imm.IMMPredictor` (shipped ``"dut"`` set) run as a
  :class:`TrackingPredictor` (one recursive tracker per pedestrian id, fed every step);
- ``none``: :class:`StaticPredictor`, each pedestrian a static disc at its observed position;
- ``oracle``: :class:`OraclePredictor`, the true future positions from the simulation.

Also: :func:`vehicle_prediction` turns an observed car into a one-branch prediction whose
ellipse at the planner's level covers its body. (Pedestrian body radii go to the planner
separately, ``MPCPlanner.solve(..., obstacle_radii=)``.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.constraints import mahalanobis_radius
from prediction.contract import ArrayPredictor, Branch, Prediction
from prediction.graph import WalkGraph
from prediction.registry import PREDICTORS, PredictorOptions, PredictorSpec
from prediction.validation import check_state
from scenarios.errors import ScenarioError
from scenarios.geometry import EGO_VEHICLE
from scenarios.pedestrians import PedestrianTracks

if TYPE_CHECKING:
    from planner.constraints import ChanceForm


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
    chance_form : {"halfplane", "ellipse"}
        The planner's chance-constraint form (``MPCConfig.chance_form``).
    name : str
    """

    def __init__(
        self,
        ts: float = 0.1,
        radius: float = 0.3,
        *,
        confidence: float = 0.99,
        chance_form: ChanceForm = "halfplane",
        name: str = "none",
    ) -> None:
        self.ts = float(ts)
        self.name = name
        self._var = (radius / float(mahalanobis_radius(confidence, chance_form))) ** 2

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None) -> Prediction:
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

    def __init__(
        self, tracks: PedestrianTracks, ts: float = 0.1, *, sigma: float = 0.02, name: str = "oracle"
    ) -> None:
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
        return [self._prediction(self.tracks.future(i, time, horizon, self.ts), horizon) for i in ids]

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None) -> Prediction:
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

    def predict(self, state: np.ndarray, *, horizon: int, cov0: np.ndarray | None = None) -> Prediction:
        """Stateless prediction from a state alone (no history: prior mode weights)."""
        return self.predictor.predict(state, horizon=horizon, cov0=cov0)


@dataclass(frozen=True, eq=False)
class ClosedLoopOptions(PredictorOptions):
    """:class:`~prediction.registry.PredictorOptions` plus what only the closed loop knows.

    Attributes
    ----------
    tracks : PedestrianTracks or None
        The episode's true pedestrian tracks (``oracle`` needs them).
    confidence : float
        The planner's confidence level (sizes the ``none`` disc).
    chance_form : {"halfplane", "ellipse"}
        The planner's chance-constraint form (``MPCConfig.chance_form``).
    """

    tracks: PedestrianTracks | None = field(default=None, repr=False)
    confidence: float = 0.99
    chance_form: ChanceForm = "halfplane"


def _tracking_imm(graph: WalkGraph | None, o: ClosedLoopOptions) -> TrackingPredictor:
    return TrackingPredictor(PREDICTORS.make("imm", graph, options=o))


def _static(graph: WalkGraph | None, o: ClosedLoopOptions) -> StaticPredictor:
    return StaticPredictor(o.ts, confidence=o.confidence, chance_form=o.chance_form)


def _oracle(graph: WalkGraph | None, o: ClosedLoopOptions) -> OraclePredictor:
    if o.tracks is None:
        raise ScenarioError("the oracle predictor needs the episode's pedestrian tracks (tracks=)")
    return OraclePredictor(o.tracks, o.ts)


CLOSED_LOOP_PREDICTORS = PREDICTORS.extended(
    (
        PredictorSpec(
            "imm",
            "multi-mode predictor (shipped parameter set imm_set) run as one "
            "recursive tracker per pedestrian, fed every step",
            True,
            _tracking_imm,
        ),
        PredictorSpec("none", "no prediction: a static 0.3 m disc at the observed position", False, _static),
        PredictorSpec(
            "oracle",
            "the true future positions from the simulation (a reference, needs the episode's tracks)",
            False,
            _oracle,
        ),
    ),
    options_type=ClosedLoopOptions,
    error=ScenarioError,
)
"""The closed loop's predictors: :data:`prediction.registry.PREDICTORS` with ``imm`` run as a
tracker, plus ``none`` and ``oracle``."""

PREDICTOR_NAMES = CLOSED_LOOP_PREDICTORS.names()
"""The names of :data:`CLOSED_LOOP_PREDICTORS`, in table order."""


def make_predictor(
    name: str,
    graph: WalkGraph,
    *,
    tracks: PedestrianTracks | None = None,
    ts: float = 0.1,
    confidence: float = 0.99,
    chance_form: ChanceForm = "halfplane",
) -> object:
    """A closed-loop predictor by name (one of :data:`PREDICTOR_NAMES`), with the registry's
    defaults (``off_map="fallback"``).

    Parameters
    ----------
    name : str
    graph : WalkGraph
        The scenario's walk graph.
    tracks : PedestrianTracks, optional
        The episode's true tracks (``oracle``).
    ts : float
        Sampling time [s].
    confidence, chance_form
        The planner's (they size the ``none`` disc).

    Raises
    ------
    ScenarioError
        Unknown name (listing the known ones), or ``"oracle"`` without ``tracks``.
    """
    options = ClosedLoopOptions(ts=ts, tracks=tracks, confidence=confidence, chance_form=chance_form)
    return CLOSED_LOOP_PREDICTORS.make(name, graph, options=options)


def array_path(predictor: Any) -> tuple[ArrayPredictor | None, tuple[type[Exception], ...]]:
    """The array path of a closed-loop predictor and the errors that leave it.

    An :class:`~prediction.ArrayPredictor` (e.g. :class:`~prediction.LQRPredictor`) is its own
    path (no error leaves it: a state it cannot predict raises as from ``predict_many``); a
    :class:`~prediction.fallback.FallbackPredictor` around one (the registry's ``lqr``) has its
    primary's, left on the fallback's ``catch`` errors (a state for the fallback). Trackers, the
    oracle and other predictors have none: ``(None, ())``.
    """
    from prediction.fallback import FallbackPredictor

    if isinstance(predictor, OraclePredictor | TrackingPredictor) or hasattr(predictor, "observe"):
        return None, ()
    if isinstance(predictor, FallbackPredictor):
        primary = predictor.primary
        ok = isinstance(primary, ArrayPredictor) and not hasattr(primary, "observe")
        return (primary, tuple(predictor.catch)) if ok else (None, ())
    return (predictor, ()) if isinstance(predictor, ArrayPredictor) else (None, ())


def planner_takes_packed(planner: Any) -> bool:
    """Whether ``planner.solve`` takes packed predictions among its obstacles
    (:class:`prediction.PredictionArrays`, see :mod:`planner.constraints`): the planners of
    :mod:`planner` (:class:`~planner.MPCPlanner`, :class:`~planner.FailSafePlanner`)."""
    from planner import FailSafePlanner, MPCPlanner

    return isinstance(planner, MPCPlanner | FailSafePlanner)


def vehicle_prediction(
    state: np.ndarray,
    *,
    horizon: int,
    ts: float = 0.1,
    length: float = EGO_VEHICLE.length,
    width: float = EGO_VEHICLE.width,
    sigma_rate: float = 0.3,
    confidence: float = 0.99,
    chance_form: ChanceForm = "halfplane",
) -> Prediction:
    """Constant-velocity prediction of a car ``[x, y, psi, v]`` whose ellipse covers its body.

    The ellipse the planner keeps clear at ``confidence`` and ``chance_form`` (see
    :func:`planner.mahalanobis_radius`) has semi-axes ``(sqrt(2) L/2, sqrt(2) W/2)`` (the smallest
    aligned ellipse of that aspect containing the rectangle) plus ``sigma_rate * t`` [m]; the
    body ``length x width`` [m] defaults to highway-env's car (:data:`scenarios.geometry.EGO_VEHICLE`).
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
