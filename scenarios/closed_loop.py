"""One closed-loop episode: observe -> predict -> constraints -> MPC -> act, with a full log.

:func:`run_episode` builds the scenario's pedestrians from the seed (pure, see
:func:`scenarios.pedestrians.spawn_pedestrians`), runs highway-env at the scenario's simulation
frequency and the planner at 10 Hz, and returns an :class:`~scenarios.episode.Episode` holding
every state, plan, prediction (as flat ellipse arrays), solver statistic and the time spent per
phase (:data:`PHASES`). The log, its metrics and :func:`check_expectations` live in
:mod:`scenarios.episode` (re-exported here).

Per policy step the loop senses the pedestrians in range (with measurement noise), predicts
them and the other cars, solves the planner and advances the env by the applied control
(:meth:`scenarios.env.PedestrianIntersectionEnv.step_control`: highway-env's simulation
without the observation, reward and info the loop does not read), then records the new state.
The true pedestrian states at the policy steps are taken from the tracks once, before the loop.
A predictor with an array path (:class:`prediction.ArrayPredictor`, e.g. the LQR) predicts a
step's pedestrians into one :class:`prediction.PredictionArrays`, handed to the planner and the
log as it is (:class:`StepPredictor`; no per-branch object, the same values). The env of a
finished episode is reset for the next one of the process (:func:`scenarios.env.episode_env`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from prediction.arrays import PredictionArrays
from prediction.contract import ArrayPredictor, Prediction, as_batch_predictor
from scenarios.episode import (
    Episode,
    EpisodeMetrics,
    EpisodeRecorder,
    check_expectations,
    episode_metrics,
    load_episode,
)
from scenarios.geometry import (
    BOX_HALF,
    EGO_VEHICLE,
    LANE_WIDTH,
    LEFT_TURN_RADIUS,
    RIGHT_TURN_RADIUS,
    body_clearance,
    walk_graph,
)
from scenarios.pedestrians import PedestrianTracks, spawn_pedestrians
from scenarios.predictors import (
    OraclePredictor,
    array_path,
    make_predictor,
    planner_takes_packed,
    vehicle_prediction,
)
from scenarios.spec import Scenario

if TYPE_CHECKING:
    from planner.constraints import ChanceForm

__all__ = [
    "PATH_MARGIN_BEHIND",
    "PHASES",
    "TRACK_MARGIN",
    "VEHICLE_RANGE",
    "Episode",
    "EpisodeMetrics",
    "PhaseTimer",
    "StepPredictor",
    "check_expectations",
    "closed_loop_predictor",
    "default_planner",
    "ego_clearance",
    "ego_route",
    "episode_metrics",
    "episode_tracks",
    "load_episode",
    "run_episode",
]

PATH_MARGIN_BEHIND = 5.0  # [m] of reference path behind the ego's start
TRACK_MARGIN = 4.0
"""Pedestrian track generated beyond the episode's duration [s] (the oracle's look-ahead; past
it the last state is held). Fixed, not the planner's horizon: the random draws depend on the
track length, so a seed must give the same pedestrians whatever planner runs the episode."""
VEHICLE_RANGE = 60.0
"""Other cars closer than this to the ego [m] are predicted and constrain the planner."""
PHASES = ("setup", "sense", "predict", "plan", "simulate", "record", "render", "finish")
"""Phases of an episode's time log (``Episode.timing``): building the pedestrians, predictor
and env; sensing the pedestrians; predicting them and the cars (and logging the ellipses);
the planner's ``solve``; highway-env's step; reading and recording the new state; the
``frame_callback``; closing the env and assembling the log."""


# --------------------------------------------------------------------------- planner / route
def default_planner(horizon: int = 30, **options: Any) -> Any:
    """The planner used by the library scenarios (``MPCConfig`` defaults, RTI solver).

    ``options`` override further ``MPCConfig`` fields (e.g. ``confidence=0.95``,
    ``chance_form="ellipse"``); a bad one raises ``ParameterError`` naming it. With
    ``far_confidence`` the planner is a :class:`planner.FailSafePlanner` (same interface).
    """
    from planner import FailSafePlanner, MPCConfig, MPCPlanner
    from prediction.errors import ParameterError

    try:
        config = MPCConfig(**{"horizon": horizon, "n_slots": 8, "n_discs": 3, **options})
    except TypeError as exc:  # an unknown field name
        raise ParameterError(f"bad planner option: {exc}") from None
    return FailSafePlanner(config) if config.far_confidence is not None else MPCPlanner(config)


def ego_route(scenario: Scenario) -> tuple[Any, float]:
    """The ego's :class:`planner.ReferencePath` and the arc length of its goal [m]."""
    from scenarios.routes import intersection_paths

    ego = scenario.ego
    approach = ego.start_distance + PATH_MARGIN_BEHIND
    paths = intersection_paths(
        lane_width=LANE_WIDTH,
        right_turn_radius=RIGHT_TURN_RADIUS,
        left_turn_radius=LEFT_TURN_RADIUS,
        approach_length=approach,
        exit_length=ego.goal_distance + 60.0,
        speed=ego.ref_speed,
    )
    box = {
        "straight": 2 * BOX_HALF,
        "right": 0.5 * math.pi * RIGHT_TURN_RADIUS,
        "left": 0.5 * math.pi * LEFT_TURN_RADIUS,
    }[ego.route]
    return paths[ego.route], approach + box + ego.goal_distance


def ego_clearance(ego: np.ndarray, points: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distance [m] from the ego body (:data:`~scenarios.geometry.EGO_VEHICLE`'s rectangle) at
    ``ego`` ``[x, y, psi, ...]`` to discs ``(n, 2)`` of ``radii`` (negative: overlap), see
    :func:`scenarios.geometry.body_clearance`."""
    return body_clearance(ego, points, radii, EGO_VEHICLE)


class PhaseTimer:
    """Wall and CPU time [s] spent per phase (:data:`PHASES`), lap after lap.

    :meth:`lap` charges the time since the previous lap (or the start) to a phase.
    """

    def __init__(self) -> None:
        self.wall = dict.fromkeys(PHASES, 0.0)
        self.cpu = dict.fromkeys(PHASES, 0.0)
        self._wall, self._cpu = time.perf_counter(), time.process_time()

    def lap(self, phase: str) -> None:
        """Charge the time since the last lap to ``phase``."""
        wall, cpu = time.perf_counter(), time.process_time()
        self.wall[phase] += wall - self._wall
        self.cpu[phase] += cpu - self._cpu
        self._wall, self._cpu = wall, cpu

    def totals(self) -> dict[str, dict[str, float]]:
        """``{"wall_s": {phase: s}, "cpu_s": {phase: s}}``."""
        return {"wall_s": dict(self.wall), "cpu_s": dict(self.cpu)}


# --------------------------------------------------------------------------- the loop
def _episode_rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The pedestrians' and the measurement noise's generators of an episode's seed."""
    ped_rng, noise_rng = np.random.default_rng(seed).spawn(2)
    return ped_rng, noise_rng


def episode_tracks(scenario: Scenario, seed: int) -> PedestrianTracks:
    """The true pedestrian tracks of ``scenario``'s episode ``seed`` (what :func:`run_episode`
    simulates, whatever the predictor and planner), covering ``duration + TRACK_MARGIN`` s."""
    return spawn_pedestrians(
        scenario.pedestrians,
        walk_graph(),
        _episode_rngs(seed)[0],
        duration=scenario.duration + TRACK_MARGIN,
        dt=scenario.sim_dt,
        seed=int(seed),
    )


def closed_loop_predictor(
    predictor: Any, tracks: PedestrianTracks, dt: float, *, confidence: float, chance_form: ChanceForm
) -> Any:
    """The predictor an episode runs, reset when it has ``reset`` (a tracking predictor
    forgets the previous episode).

    A name is built by :func:`scenarios.predictors.make_predictor` (off the map: the
    registry's constant-velocity fallback). An object is used as given, wrapped in
    :class:`~prediction.fallback.FallbackPredictor` to constant velocity unless it tracks
    pedestrians itself (``observe``), is the oracle or is a fallback already: a pedestrian it
    cannot place on its map never ends the episode.

    Parameters
    ----------
    predictor : str or Predictor
    tracks : PedestrianTracks
        The episode's true tracks (``oracle``).
    dt : float
        Policy step [s].
    confidence, chance_form
        The planner's lowest per-step level and its chance-constraint form.
    """
    from prediction.fallback import FallbackPredictor, with_cv_fallback

    wrap = False
    if isinstance(predictor, str):
        predictor = make_predictor(
            predictor, walk_graph(), tracks=tracks, ts=dt, confidence=confidence, chance_form=chance_form
        )
    else:
        wrap = not (
            hasattr(predictor, "observe") or isinstance(predictor, OraclePredictor | FallbackPredictor)
        )
    if callable(getattr(predictor, "reset", None)):
        predictor.reset()
    return with_cv_fallback(predictor, ts=float(getattr(predictor, "ts", dt))) if wrap else predictor


def _predict(
    predictor: Any, states: np.ndarray, ids: list[int], time_s: float, horizon: int
) -> list[Prediction]:
    """Predictions of the pedestrians ``ids`` measured at ``states`` ``(n, 4)`` at ``time_s``
    [s]: the oracle's true futures, a tracker fed then asked by id, or the states predicted
    (in one batch, :func:`prediction.as_batch_predictor`)."""
    if not ids:
        return []
    if isinstance(predictor, OraclePredictor):
        return predictor.predict_tracks(ids, time_s, horizon=horizon)
    if hasattr(predictor, "observe"):  # a tracking predictor: observe, then predict
        predictor.observe(ids, states, time_s)
        preds = predictor.predict_ids(ids, horizon=horizon)
        return [
            p if p is not None else predictor.predict(s, horizon=horizon)
            for p, s in zip(preds, states, strict=True)
        ]
    return list(as_batch_predictor(predictor).predict_many(states, horizon=horizon))


@dataclass(frozen=True)
class StepPredictor:
    """An episode's prediction of the sensed pedestrians at each step, its path chosen once.

    With :attr:`packed` (the predictor's array path, :func:`~scenarios.predictors.array_path`)
    a step's states are predicted in one :meth:`~prediction.ArrayPredictor.predict_batch_arrays`
    call (:meth:`~prediction.ArrayPredictor.predict_arrays` for a single state: the same values)
    into one :class:`~prediction.PredictionArrays`, no per-branch object (what a planner
    accepting packed obstacles is given); a state that path rejects with one of :attr:`catch`
    sends the step through :func:`_predict` (the predictor's fallback). Otherwise every step
    goes through :func:`_predict`.

    Attributes
    ----------
    predictor : Predictor
        The episode's predictor (:func:`closed_loop_predictor`).
    packed : ArrayPredictor or None
    catch : tuple of exception types
    horizon : int
        Prediction steps.
    """

    predictor: Any
    packed: ArrayPredictor | None
    catch: tuple[type[Exception], ...]
    horizon: int

    @classmethod
    def of(cls, predictor: Any, horizon: int, *, packed: bool) -> StepPredictor:
        """The step predictor of ``predictor`` (the array path only with ``packed``)."""
        path, catch = array_path(predictor) if packed else (None, ())
        batch = predictor
        if path is None and not (isinstance(predictor, OraclePredictor) or hasattr(predictor, "observe")):
            batch = as_batch_predictor(predictor)  # checked once, not every step
        return cls(batch, path, catch, int(horizon))

    def __call__(
        self, states: np.ndarray, ids: list[int], time_s: float
    ) -> list[Prediction] | PredictionArrays:
        """Predictions of the pedestrians ``ids`` measured at ``states`` ``(n, 4)`` at
        ``time_s`` [s]: packed when the array path predicts every state, else a list."""
        if self.packed is not None and ids:
            try:
                if len(ids) == 1:  # the predictor's single-state path: a quarter of the batch's cost
                    return self.packed.predict_arrays(states[0], horizon=self.horizon)
                return self.packed.predict_batch_arrays(states, horizon=self.horizon)
            except self.catch:
                pass  # some state the array path cannot predict: the predictor's own fallback
        return _predict(self.predictor, states, ids, time_s, self.horizon)


@dataclass
class _Context:
    """What stays fixed during an episode.

    Attributes
    ----------
    scenario : Scenario
    planner : MPCPlanner-like
    predictor : Predictor
    predict : StepPredictor
        The pedestrians' prediction at each step (``predictor``'s path).
    tracks : PedestrianTracks
        True pedestrian tracks.
    path : planner.ReferencePath
    goal_s : float
        Arc length of the goal [m].
    noise_rng : numpy.random.Generator
        Measurement noise.
    pred_h, pred_ts : int, float
        Prediction steps and step [s] covering the planner's horizon.
    min_level : float
        The planner's lowest per-step confidence (sizes the cars' ellipses).
    n_steps : int
        Most policy steps.
    ped_states : ndarray (n_steps + 1, P, 4)
        True pedestrian states at the policy steps.
    ped_active : ndarray of bool (n_steps + 1, P)
    any_active : ndarray of bool (n_steps + 1,)
        Some pedestrian is active at the step.
    no_clearance : ndarray (P,)
        The clearances [m] of a step without an active pedestrian (all inf; not to be modified).
    """

    scenario: Scenario
    planner: Any
    predictor: Any
    predict: StepPredictor
    tracks: PedestrianTracks
    path: Any
    goal_s: float
    noise_rng: np.random.Generator
    pred_h: int
    pred_ts: float
    min_level: float
    n_steps: int
    ped_states: np.ndarray
    ped_active: np.ndarray
    any_active: np.ndarray = field(init=False)
    no_clearance: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.any_active = np.asarray(self.ped_active.any(axis=1))
        self.no_clearance = np.full(self.ped_active.shape[1], np.inf)

    @property
    def n_plan(self) -> int:
        """States per plan (the planner's horizon + 1)."""
        return int(self.planner.config.horizon) + 1


def _context(scenario: Scenario, predictor: Any, planner: Any, seed: int) -> _Context:
    """The episode's pedestrians, predictor (reset), planner (reset), route and noise."""
    noise_rng = _episode_rngs(seed)[1]
    planner = planner or default_planner()
    planner.reset()
    pc = planner.config
    # ellipses sized to cover a body (other cars, the "none" predictor's disc) must use the
    # planner's own level (the lowest per-step one under a risk allocation) and form
    min_level = float(np.min(pc.step_levels()[1:]))
    dt = scenario.dt
    tracks = episode_tracks(scenario, seed)
    predictor = closed_loop_predictor(predictor, tracks, dt, confidence=min_level, chance_form=pc.chance_form)
    pred_ts = float(getattr(predictor, "ts", dt))
    pred_h = max(1, int(math.ceil(pc.horizon * pc.dt / pred_ts - 1e-9)))
    path, goal_s = ego_route(scenario)
    n_steps = int(round(scenario.duration / dt))
    idx = tracks.indices_at(dt * np.arange(n_steps + 1))
    return _Context(
        scenario,
        planner,
        predictor,
        StepPredictor.of(predictor, pred_h, packed=planner_takes_packed(planner)),
        tracks,
        path,
        goal_s,
        noise_rng,
        pred_h,
        pred_ts,
        min_level,
        n_steps,
        np.ascontiguousarray(tracks.states[:, idx].swapaxes(0, 1)),
        np.ascontiguousarray(tracks.active[:, idx].T),
    )


def _sense(ctx: _Context, k: int, ego: np.ndarray) -> tuple[list[int], np.ndarray]:
    """The pedestrians in sensor range at step ``k`` and their measured states ``(n, 4)``
    (position, speed and heading noise scaled by ``measurement_noise``)."""
    states, active = ctx.ped_states[k], ctx.ped_active[k]
    if not len(active):
        return [], np.zeros((0, 4))
    d = states[:, :2] - ego[:2]
    visible = active & (np.hypot(d[:, 0], d[:, 1]) <= ctx.scenario.sensor_range)
    ids = [int(i) for i in np.flatnonzero(visible)]
    meas = states[ids]  # a copy
    noise = ctx.scenario.measurement_noise
    if ids and noise > 0:
        rng = ctx.noise_rng
        meas[:, :2] += rng.normal(0.0, noise, (len(ids), 2))
        meas[:, 2] = np.maximum(0.0, meas[:, 2] + rng.normal(0, noise, len(ids)))
        meas[:, 3] += rng.normal(0.0, 2 * noise, len(ids))
    return ids, meas


def _car_obstacles(ctx: _Context, vehicles: np.ndarray, ego: np.ndarray) -> list[Prediction]:
    """Predictions of the other cars within :data:`VEHICLE_RANGE` of the ego (rows
    ``[present, x, y, psi, v]``), each ellipse covering the car's body."""
    present = np.flatnonzero(vehicles[:, 0] > 0)
    if not present.size:
        return []
    near = present[np.hypot(vehicles[present, 1] - ego[0], vehicles[present, 2] - ego[1]) < VEHICLE_RANGE]
    return [
        vehicle_prediction(
            vehicles[i, 1:],
            horizon=ctx.pred_h,
            ts=ctx.pred_ts,
            confidence=ctx.min_level,
            chance_form=ctx.planner.config.chance_form,
        )
        for i in near
    ]


def _plan(
    ctx: _Context,
    rec: EpisodeRecorder,
    k: int,
    ego: np.ndarray,
    obstacles: list[Prediction | PredictionArrays],
    radii: list[float],
) -> tuple[float, float]:
    """Solve the planner at step ``k`` (a braking plan if it raises), record the plan and its
    statistics, and return the control ``(a, delta)`` [m/s^2, rad]."""
    from planner import braking_plan

    n_plan = ctx.n_plan
    t_plan = time.perf_counter()
    try:
        result = ctx.planner.solve(
            ego, obstacles, reference=ctx.path, speed_limit=ctx.scenario.ego.ref_speed, obstacle_radii=radii
        )
    except (RuntimeError, ValueError) as exc:  # never let the planner end the run
        config = ctx.planner.config
        plan, controls = braking_plan(ego, n_plan - 1, config.dt, config.vehicle)
        a, delta = (float(u) for u in controls[0])
        rec.plan(
            k,
            (a, delta),
            plan,
            fallback=True,
            max_violation=math.nan,
            status=f"planner error: {exc}",
            iterations=0,
            n_dropped=0,
            solve_time=time.perf_counter() - t_plan,
        )
        return a, delta
    a, delta = (float(u) for u in result.control)
    rec.plan(
        k,
        (a, delta),
        result.states[:n_plan],
        fallback=bool(result.used_fallback),
        max_violation=float(result.max_violation),
        status=str(result.status),
        iterations=int(result.iterations),
        n_dropped=int(result.n_dropped),
        solve_time=result.solve_time_s,
    )
    return a, delta


def _record_state(
    ctx: _Context,
    rec: EpisodeRecorder,
    k: int,
    ego: np.ndarray,
    vehicles: np.ndarray,
    crashed: bool,
    s_hint: float | None,
) -> tuple[float, bool]:
    """Record the state after ``k`` steps: the ego ``[x, y, psi, v]`` with its arc length and
    pedestrian clearances, the other cars ``(8, 5)`` and the crash flag; returns the arc length
    [m] and whether the episode is over (goal passed, crash or pedestrian touched)."""
    s = float(ctx.path.project(ego[:2], s_hint=s_hint))
    if ctx.any_active[k]:
        clear = np.where(
            ctx.ped_active[k], ego_clearance(ego, ctx.ped_states[k, :, :2], ctx.tracks.radius), np.inf
        )
    else:  # nobody there (the clearance is per pedestrian: the same values)
        clear = ctx.no_clearance
    rec.state(k, ego, s, clear, vehicles, crashed)
    done = s >= ctx.goal_s or crashed or bool(len(clear) and np.min(clear) <= 0.0)
    return s, done


def _run_steps(ctx: _Context, env: Any, rec: EpisodeRecorder, timer: PhaseTimer, frame_callback: Any) -> None:
    """The policy steps from the env's reset state until the goal, a collision or the end."""
    base = env.unwrapped
    observe = base.observation_type
    ego = observe.observe_ego()
    s, _ = _record_state(ctx, rec, 0, ego, observe.observe_vehicles(), bool(base.vehicle.crashed), None)
    radius = ctx.tracks.radius
    timer.lap("record")
    for k in range(ctx.n_steps):
        ids, meas = _sense(ctx, k, ego)
        rec.sensed(k, ids, meas)
        timer.lap("sense")
        preds = ctx.predict(meas, ids, k * ctx.scenario.dt)
        rec.predictions(k, ids, preds)
        cars = _car_obstacles(ctx, rec.vehicles[k], ego)
        timer.lap("predict")
        radii = [float(radius[i]) for i in ids] + [0.0] * len(cars)  # bodies: added by the planner
        peds = [preds] if isinstance(preds, PredictionArrays) else preds
        a, delta = _plan(ctx, rec, k, ego, [*peds, *cars], radii)
        timer.lap("plan")
        ego, vehicles = base.step_control(a, delta)
        timer.lap("simulate")
        s, done = _record_state(ctx, rec, k + 1, ego, vehicles, bool(base.vehicle.crashed), s)
        timer.lap("record")
        if frame_callback is not None:
            frame_callback(env, k)
            timer.lap("render")
        if done:
            break


def _drive(ctx: _Context, rec: EpisodeRecorder, timer: PhaseTimer, seed: int, frame_callback: Any) -> None:
    """Reset an env to the episode (seeded; the env of an earlier episode of this process when
    not rendering, :func:`scenarios.env.episode_env`) and run its steps; the env is given back
    after a normal end, closed after an error."""
    from scenarios.env import episode_env, release_env

    env = episode_env(ctx.scenario.to_env_config(), render_mode="rgb_array" if frame_callback else None)
    try:
        env.reset(seed=int(seed), options={"pedestrians": ctx.tracks})
        timer.lap("setup")
        _run_steps(ctx, env, rec, timer, frame_callback)
    except BaseException:
        env.close()
        raise
    release_env(env)


def run_episode(
    scenario: Scenario,
    predictor: Any = "lqr",
    planner: Any = None,
    *,
    seed: int,
    log_predictions: bool = True,
    frame_callback: Any = None,
) -> Episode:
    """Run one closed-loop episode.

    Parameters
    ----------
    scenario : Scenario
    predictor : str or Predictor
        A name from :data:`scenarios.predictors.PREDICTOR_NAMES` or any object with
        ``predict(state, *, horizon)`` (``predict_many`` used when present).
    planner : MPCPlanner or None
        Reused across episodes (it is reset here); None builds :func:`default_planner`.
    seed : int
        Seeds the pedestrians, the measurement noise and highway-env.
    log_predictions : bool
        Keep every prediction's ellipses in the log (needed for animations).
    frame_callback : callable or None
        Called as ``frame_callback(env, k)`` after every step (rendering).

    Returns
    -------
    Episode
        Never raises for solver failures (the planner's fallback is logged) or for pedestrians
        off the map (constant velocity predicts them, see :func:`closed_loop_predictor`).
        ``Episode.timing`` holds the wall and CPU time per phase (:data:`PHASES`).
    """
    wall0 = time.perf_counter()
    timer = PhaseTimer()
    ctx = _context(scenario, predictor, planner, seed)
    rec = EpisodeRecorder(ctx.n_steps, ctx.tracks.n, ctx.n_plan, log_predictions=log_predictions)
    _drive(ctx, rec, timer, seed, frame_callback)
    episode = rec.episode(
        scenario=scenario.name,
        predictor=str(getattr(ctx.predictor, "name", type(ctx.predictor).__name__)),
        seed=seed,
        dt=scenario.dt,
        goal_s=ctx.goal_s,
        route_points=ctx.path.points,
        tracks=ctx.tracks,
        ped_states=ctx.ped_states,
        ped_active=ctx.ped_active,
        pred_horizon=ctx.pred_h,
        wall_time_s=0.0,
        timing={},
    )
    timer.lap("finish")
    episode.timing = timer.totals()
    episode.wall_time_s = time.perf_counter() - wall0
    return episode
