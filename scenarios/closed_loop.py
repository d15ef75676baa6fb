"""One closed-loop episode: observe -> predict -> constraints -> MPC -> act, with a full log.

:func:`run_episode` builds the scenario's pedestrians from the seed (pure, see
:func:`scenarios.pedestrians.spawn_pedestrians`), runs highway-env at the scenario's simulation
frequency and the planner at 10 Hz, and returns an :class:`Episode` holding every state, plan,
prediction (as flat ellipse arrays) and solver statistic; :meth:`Episode.save` /
:func:`load_episode` write and read it (``.npz`` arrays plus JSON metadata). :attr:`Episode.metrics`
gives the outcome (:class:`EpisodeMetrics`), :func:`check_expectations` compares it with the
scenario's expectations.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prediction.contract import Prediction
from scenarios.geometry import BOX_HALF, LANE_WIDTH, LEFT_TURN_RADIUS, RIGHT_TURN_RADIUS, walk_graph
from scenarios.pedestrians import PedestrianTracks, spawn_pedestrians
from scenarios.predictors import (
    OraclePredictor,
    make_predictor,
    vehicle_prediction,
)
from scenarios.spec import Expectations, Scenario

EGO_LENGTH = 5.0  # [m], highway-env's Vehicle.LENGTH
EGO_WIDTH = 2.0  # [m]
PATH_MARGIN_BEHIND = 5.0  # [m] of reference path behind the ego's start
TRACK_MARGIN = 4.0
"""Pedestrian track generated beyond the episode's duration [s] (the oracle's look-ahead; past
it the last state is held). Fixed, not the planner's horizon: the random draws depend on the
track length, so a seed must give the same pedestrians whatever planner runs the episode."""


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
    from planner import intersection_paths

    ego = scenario.ego
    approach = ego.start_distance + PATH_MARGIN_BEHIND
    paths = intersection_paths(
        lane_width=LANE_WIDTH, right_turn_radius=RIGHT_TURN_RADIUS,
        left_turn_radius=LEFT_TURN_RADIUS, approach_length=approach,
        exit_length=ego.goal_distance + 60.0, speed=ego.ref_speed,
    )
    box = {"straight": 2 * BOX_HALF, "right": 0.5 * math.pi * RIGHT_TURN_RADIUS,
           "left": 0.5 * math.pi * LEFT_TURN_RADIUS}[ego.route]
    return paths[ego.route], approach + box + ego.goal_distance


def ego_clearance(ego: np.ndarray, points: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distance [m] from the ego body (a ``5 x 2`` m rectangle) to discs ``(n, 2)`` of ``radii``."""
    if len(points) == 0:
        return np.zeros(0)
    c, s = math.cos(ego[2]), math.sin(ego[2])
    d = points - ego[:2]
    lon = np.abs(c * d[:, 0] + s * d[:, 1]) - EGO_LENGTH / 2
    lat = np.abs(-s * d[:, 0] + c * d[:, 1]) - EGO_WIDTH / 2
    outside = np.hypot(np.maximum(lon, 0), np.maximum(lat, 0))
    inside = np.minimum(np.maximum(lon, lat), 0.0)
    return outside + inside - radii


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class EpisodeMetrics:
    """Outcome of an episode (units in brackets).

    Attributes
    ----------
    collision : bool
        The ego body touched a pedestrian body or highway-env reported a crash.
    min_clearance : float
        Smallest ego-pedestrian body clearance over the episode [m] (inf without pedestrians).
    min_clearance_per_pedestrian : list of float
        Per pedestrian [m] (inf for one never seen).
    goal_reached : bool
    time_to_goal : float
        First time the ego passed the goal [s] (NaN if never).
    max_decel : float
        Largest deceleration [m/s^2] (positive).
    max_jerk, rms_jerk : float
        Of the longitudinal acceleration [m/s^3].
    min_speed : float
        Smallest speed before the goal [m/s].
    stop_time : float
        Time spent below 0.5 m/s [s].
    solve_ms_mean, solve_ms_median, solve_ms_p95, solve_ms_max : float
        Planner wall time per step [ms].
    fallback_count : int
        Steps where the planner returned its braking fallback.
    n_steps : int
    wall_time_s : float
        Wall time of the whole episode [s].
    real_time_factor : float
        Simulated time / wall time.
    """

    collision: bool
    min_clearance: float
    min_clearance_per_pedestrian: list[float]
    goal_reached: bool
    time_to_goal: float
    max_decel: float
    max_jerk: float
    rms_jerk: float
    min_speed: float
    stop_time: float
    solve_ms_mean: float
    solve_ms_median: float
    solve_ms_p95: float
    solve_ms_max: float
    fallback_count: int
    n_steps: int
    wall_time_s: float
    real_time_factor: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dictionary (inf/NaN kept as floats)."""
        return asdict(self)


@dataclass
class Episode:
    """Full log of one closed-loop run (arrays indexed by policy step ``k``, ``t = k dt``).

    Attributes
    ----------
    scenario, predictor : str
    seed : int
    dt : float
        Policy step [s].
    goal_s : float
        Arc length of the goal along the reference path [m].
    route_points : ndarray (R, 2)
        Reference path polyline [m].
    t : ndarray (K+1,)
        Times [s].
    ego : ndarray (K+1, 4)
        Ego ``[x, y, psi, v]``.
    s : ndarray (K+1,)
        Ego arc length along the path [m].
    controls : ndarray (K, 2)
        Applied ``[a, delta]`` [m/s^2, rad].
    plans : ndarray (K, N+1, 4)
        Planned states.
    solve_time : ndarray (K,)
        Planner wall time [s].
    fallback : ndarray of bool (K,)
    max_violation : ndarray (K,)
    iterations : ndarray of int (K,)
        Solver iterations per step (0 when the planner raised).
    n_dropped : ndarray of int (K,)
        Ellipse tracks left out of the planner's slots per step (nearest first kept).
    status : list of str (K,)
    ped_states : ndarray (K+1, P, 4)
        True pedestrian states.
    ped_active : ndarray of bool (K+1, P)
    ped_observed : ndarray (K+1, P, 4)
        Observed (noisy) states, NaN when not observed.
    ped_radius : ndarray (P,)
    ped_behaviours : list of str
    clearance : ndarray (K+1, P)
        Ego-pedestrian body clearance [m] (inf when inactive).
    vehicles : ndarray (K+1, V, 5)
        Other cars ``[present, x, y, psi, v]``.
    crashed : ndarray of bool (K+1,)
        highway-env's crash flag of the ego.
    pred_step, pred_ped : ndarray of int (n,)
        Step and pedestrian of each logged prediction branch.
    pred_weight : ndarray (n,)
    pred_centers, pred_axes : ndarray (n, H+1, 2)
        99 % ellipse centres and semi-axes [m] (not inflated by the body radius).
    pred_angles : ndarray (n, H+1)
    """

    scenario: str
    predictor: str
    seed: int
    dt: float
    goal_s: float
    route_points: np.ndarray
    t: np.ndarray
    ego: np.ndarray
    s: np.ndarray
    controls: np.ndarray
    plans: np.ndarray
    solve_time: np.ndarray
    fallback: np.ndarray
    max_violation: np.ndarray
    iterations: np.ndarray
    n_dropped: np.ndarray
    status: list[str]
    ped_states: np.ndarray
    ped_active: np.ndarray
    ped_observed: np.ndarray
    ped_radius: np.ndarray
    ped_behaviours: list[str]
    clearance: np.ndarray
    vehicles: np.ndarray
    crashed: np.ndarray
    pred_step: np.ndarray
    pred_ped: np.ndarray
    pred_weight: np.ndarray
    pred_centers: np.ndarray
    pred_axes: np.ndarray
    pred_angles: np.ndarray
    wall_time_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    _ARRAYS = ("route_points", "t", "ego", "s", "controls", "plans", "solve_time", "fallback",
               "max_violation", "iterations", "n_dropped", "ped_states", "ped_active",
               "ped_observed", "ped_radius", "clearance", "vehicles", "crashed", "pred_step",
               "pred_ped", "pred_weight", "pred_centers", "pred_axes", "pred_angles")

    @property
    def metrics(self) -> EpisodeMetrics:
        """The episode's :class:`EpisodeMetrics`."""
        dt = self.dt
        reached = np.flatnonzero(self.s >= self.goal_s)
        goal = bool(reached.size)
        k_goal = int(reached[0]) if goal else len(self.t) - 1
        v = self.ego[: k_goal + 1, 3]
        acc = np.diff(self.ego[:, 3]) / dt if len(self.t) > 1 else np.zeros(1)
        jerk = np.diff(acc) / dt if len(acc) > 1 else np.zeros(1)
        clear = np.where(self.ped_active, self.clearance, np.inf)
        per_ped = [float(x) for x in (clear.min(axis=0) if clear.size else np.zeros(0))]
        ms = 1e3 * self.solve_time if len(self.solve_time) else np.zeros(1)
        sim_time = float(self.t[-1])
        collision = bool(self.crashed.any() or (clear.size and np.min(clear) <= 0.0))
        return EpisodeMetrics(
            collision=collision,
            min_clearance=float(min(per_ped)) if per_ped else math.inf,
            min_clearance_per_pedestrian=per_ped,
            goal_reached=goal,
            time_to_goal=float(self.t[k_goal]) if goal else math.nan,
            max_decel=float(max(0.0, -acc.min())),
            max_jerk=float(np.abs(jerk).max()),
            rms_jerk=float(np.sqrt(np.mean(jerk**2))),
            min_speed=float(v.min()),
            stop_time=float(np.sum(v < 0.5) * dt),
            solve_ms_mean=float(ms.mean()),
            solve_ms_median=float(np.median(ms)),
            solve_ms_p95=float(np.percentile(ms, 95)),
            solve_ms_max=float(ms.max()),
            fallback_count=int(self.fallback.sum()),
            n_steps=len(self.controls),
            wall_time_s=float(self.wall_time_s),
            real_time_factor=sim_time / self.wall_time_s if self.wall_time_s > 0 else math.inf,
        )

    def save(self, path: str | Path) -> Path:
        """Write the log to ``path`` (``.npz``; metadata and metrics as JSON inside)."""
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_suffix(".npz")
        p.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "schema": "pedmpc-episode/1", "scenario": self.scenario, "predictor": self.predictor,
            "seed": self.seed, "dt": self.dt, "goal_s": self.goal_s, "status": self.status,
            "ped_behaviours": self.ped_behaviours, "wall_time_s": self.wall_time_s,
            "extra": self.extra, "metrics": self.metrics.to_dict(),
        }
        arrays = {k: getattr(self, k) for k in self._ARRAYS}
        np.savez_compressed(p, meta=np.array(json.dumps(meta)), **arrays)
        return p


def load_episode(path: str | Path) -> Episode:
    """Read an episode written by :meth:`Episode.save`."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"episode file '{p}' does not exist")
    with np.load(p, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        if meta.get("schema") != "pedmpc-episode/1":
            raise ValueError(f"'{p}' is not a pedmpc episode (schema {meta.get('schema')!r})")
        # logs written before the solver iterations and dropped tracks were recorded
        k_steps = len(data["controls"])
        arrays = {k: data[k] if k in data.files else np.zeros(k_steps, int)
                  for k in Episode._ARRAYS}
    return Episode(
        scenario=meta["scenario"], predictor=meta["predictor"], seed=int(meta["seed"]),
        dt=float(meta["dt"]), goal_s=float(meta["goal_s"]), status=list(meta["status"]),
        ped_behaviours=list(meta["ped_behaviours"]), wall_time_s=float(meta["wall_time_s"]),
        extra=dict(meta.get("extra", {})), **arrays,
    )


def check_expectations(metrics: EpisodeMetrics, expect: Expectations) -> list[str]:
    """Failed expectations as messages (empty: the outcome is as expected)."""
    fails = []
    if metrics.collision != expect.collision:
        fails.append(f"collision {metrics.collision}, expected {expect.collision}")
    if not expect.collision and metrics.min_clearance < expect.min_clearance:
        fails.append(f"min clearance {metrics.min_clearance:.2f} m < {expect.min_clearance} m")
    if expect.goal_within is not None:
        if not metrics.goal_reached:
            fails.append(f"goal not reached (expected within {expect.goal_within} s)")
        elif metrics.time_to_goal > expect.goal_within:
            fails.append(f"goal reached at {metrics.time_to_goal:.1f} s > {expect.goal_within} s")
    if expect.min_speed is not None and metrics.min_speed < expect.min_speed:
        fails.append(f"speed dropped to {metrics.min_speed:.2f} m/s < {expect.min_speed} m/s "
                     "(needless stop)")
    if expect.max_decel is not None and metrics.max_decel > expect.max_decel + 1e-6:
        fails.append(f"max deceleration {metrics.max_decel:.2f} m/s^2 > {expect.max_decel}")
    return fails


# --------------------------------------------------------------------------- the loop
def _episode_rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The pedestrians' and the measurement noise's generators of an episode's seed."""
    ped_rng, noise_rng = np.random.default_rng(seed).spawn(2)
    return ped_rng, noise_rng


def episode_tracks(scenario: Scenario, seed: int) -> PedestrianTracks:
    """The true pedestrian tracks of ``scenario``'s episode ``seed`` (what :func:`run_episode`
    simulates, whatever the predictor and planner), covering ``duration + TRACK_MARGIN`` s."""
    return spawn_pedestrians(
        scenario.pedestrians, walk_graph(), _episode_rngs(seed)[0],
        duration=scenario.duration + TRACK_MARGIN, dt=scenario.sim_dt, seed=int(seed),
    )


def closed_loop_predictor(predictor: Any, tracks: PedestrianTracks, dt: float, *,
                          confidence: float, chance_form: str) -> Any:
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
        predictor = make_predictor(predictor, walk_graph(), tracks=tracks, ts=dt,
                                   confidence=confidence, chance_form=chance_form)
    else:
        wrap = not (hasattr(predictor, "observe")
                    or isinstance(predictor, OraclePredictor | FallbackPredictor))
    if callable(getattr(predictor, "reset", None)):
        predictor.reset()
    return with_cv_fallback(predictor, ts=float(getattr(predictor, "ts", dt))) if wrap \
        else predictor


def _predict(predictor: Any, states: np.ndarray, ids: list[int], time_s: float,
             horizon: int) -> list[Prediction]:
    if not ids:
        return []
    if isinstance(predictor, OraclePredictor):
        return predictor.predict_tracks(ids, time_s, horizon=horizon)
    if hasattr(predictor, "observe"):  # a tracking predictor: observe, then predict
        predictor.observe(ids, states, time_s)
        preds = predictor.predict_ids(ids, horizon=horizon)
        return [p if p is not None else predictor.predict(s, horizon=horizon)
                for p, s in zip(preds, states, strict=True)]
    if hasattr(predictor, "predict_many"):
        return list(predictor.predict_many(states, horizon=horizon))
    return [predictor.predict(s, horizon=horizon) for s in states]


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
    """
    from planner import braking_plan
    from scenarios.env import make_env

    wall0 = time.perf_counter()
    noise_rng = _episode_rngs(seed)[1]
    planner = planner or default_planner()
    planner.reset()
    horizon_s = planner.config.horizon * planner.config.dt
    # ellipses sized to cover a body (other cars, the "none" predictor's disc) must use the
    # planner's own level (the lowest per-step one under a risk allocation) and form
    pc = planner.config
    min_level = float(np.min(pc.step_levels()[1:]))
    dt = scenario.dt
    tracks = episode_tracks(scenario, seed)
    predictor = closed_loop_predictor(predictor, tracks, dt, confidence=min_level,
                                      chance_form=pc.chance_form)
    pred_ts = float(getattr(predictor, "ts", dt))
    pred_h = max(1, int(math.ceil(horizon_s / pred_ts - 1e-9)))
    path, goal_s = ego_route(scenario)
    env = make_env(scenario.to_env_config(),
                   render_mode="rgb_array" if frame_callback else None)
    try:
        obs, _ = env.reset(seed=int(seed), options={"pedestrians": tracks})
        base = env.unwrapped
        n_steps = int(round(scenario.duration / dt))
        P = tracks.n
        n_plan = planner.config.horizon + 1
        log: dict[str, list[Any]] = {k: [] for k in (
            "ego", "s", "controls", "plans", "solve_time", "fallback", "viol", "iters", "dropped", "status",
            "ped_states", "ped_active", "ped_obs", "clearance", "vehicles", "crashed")}
        preds_log: list[tuple[int, int, float, np.ndarray, np.ndarray, np.ndarray]] = []
        noise = scenario.measurement_noise
        s_hint = None

        def record(obs: dict[str, np.ndarray], time_s: float) -> tuple[np.ndarray, np.ndarray,
                                                                        np.ndarray]:
            nonlocal s_hint
            ego = obs["ego"].copy()
            states, active = tracks.at(time_s)
            s_now = float(path.project(ego[:2], s_hint=s_hint))
            s_hint = s_now
            clear = np.full(P, np.inf)
            if P:
                clear[active] = ego_clearance(ego, states[active, :2], tracks.radius[active])
            log["ego"].append(ego)
            log["s"].append(s_now)
            log["ped_states"].append(states.copy())
            log["ped_active"].append(active.copy())
            log["clearance"].append(clear)
            log["vehicles"].append(obs["vehicles"].copy())
            log["crashed"].append(bool(base.vehicle.crashed))
            return ego, states, active

        ego, states, active = record(obs, 0.0)
        for k in range(n_steps):
            t_now = k * dt
            # observe
            visible = active & (np.hypot(*(states[:, :2] - ego[:2]).T) <= scenario.sensor_range) \
                if P else np.zeros(0, bool)
            ids = [int(i) for i in np.flatnonzero(visible)]
            observed = np.full((P, 4), np.nan)
            if ids:
                meas = states[ids].copy()
                if noise > 0:
                    meas[:, :2] += noise_rng.normal(0.0, noise, (len(ids), 2))
                    meas[:, 2] = np.maximum(0.0, meas[:, 2] + noise_rng.normal(0, noise, len(ids)))
                    meas[:, 3] += noise_rng.normal(0.0, 2 * noise, len(ids))
                observed[ids] = meas
            log["ped_obs"].append(observed)
            # predict
            preds = _predict(predictor, observed[ids], ids, t_now, pred_h)
            if log_predictions:
                for i, pr in zip(ids, preds, strict=True):
                    ell = pr.ellipses(0.99)
                    for b in range(pr.n_branches):
                        preds_log.append((k, i, float(ell.weights[b]), ell.centers[b],
                                          ell.semi_axes[b], ell.angles[b]))
            # constraints
            obstacles = list(preds)
            radii = [float(tracks.radius[i]) for i in ids]  # bodies: added by the planner
            for row in obs["vehicles"]:
                if row[0] > 0 and np.hypot(*(row[1:3] - ego[:2])) < 60.0:
                    obstacles.append(vehicle_prediction(
                        row[1:], horizon=pred_h, ts=pred_ts, confidence=min_level,
                        chance_form=pc.chance_form))
                    radii.append(0.0)
            # plan
            t_plan = time.perf_counter()
            try:
                result = planner.solve(ego, obstacles, reference=path,
                                       speed_limit=scenario.ego.ref_speed, obstacle_radii=radii)
                a, delta = (float(u) for u in result.control)
                plan, fell_back = result.states[:n_plan], bool(result.used_fallback)
                viol, status = float(result.max_violation), str(result.status)
                iters, dropped = int(result.iterations), int(result.n_dropped)
                solve_s = result.solve_time_s
            except (RuntimeError, ValueError) as exc:  # never let the planner end the run
                plan, controls = braking_plan(ego, n_plan - 1, planner.config.dt,
                                              planner.config.vehicle)
                a, delta = (float(u) for u in controls[0])
                fell_back, viol, status = True, math.nan, f"planner error: {exc}"
                iters, dropped = 0, 0
                solve_s = time.perf_counter() - t_plan
            log["controls"].append(np.array([a, delta]))
            log["plans"].append(plan)
            log["solve_time"].append(solve_s)
            log["fallback"].append(fell_back)
            log["viol"].append(viol)
            log["iters"].append(iters)
            log["dropped"].append(dropped)
            log["status"].append(status)
            # act
            obs, _, _, _, _ = env.step(base.apply_control(a, delta))
            ego, states, active = record(obs, (k + 1) * dt)
            if frame_callback is not None:
                frame_callback(env, k)
            if log["s"][-1] >= goal_s or log["crashed"][-1] or (
                    P and np.min(log["clearance"][-1]) <= 0.0):
                break
    finally:
        env.close()
    K = len(log["controls"])
    if preds_log:
        p_step, p_ped, p_w, p_c, p_a, p_ang = (np.array(x) for x in zip(*preds_log, strict=True))
    else:
        H1 = pred_h + 1
        p_step = p_ped = np.zeros(0, int)
        p_w = np.zeros(0)
        p_c = p_a = np.zeros((0, H1, 2))
        p_ang = np.zeros((0, H1))
    observed_end = np.full((P, 4), np.nan)
    return Episode(
        scenario=scenario.name,
        predictor=str(getattr(predictor, "name", type(predictor).__name__)),
        seed=int(seed), dt=dt, goal_s=float(goal_s), route_points=path.points.copy(),
        t=dt * np.arange(K + 1), ego=np.array(log["ego"]), s=np.array(log["s"]),
        controls=np.array(log["controls"]).reshape(K, 2),
        plans=np.array(log["plans"]).reshape(K, n_plan, 4),
        solve_time=np.array(log["solve_time"]), fallback=np.array(log["fallback"], bool),
        max_violation=np.array(log["viol"]), status=log["status"],
        iterations=np.array(log["iters"], int), n_dropped=np.array(log["dropped"], int),
        ped_states=np.array(log["ped_states"]).reshape(K + 1, P, 4),
        ped_active=np.array(log["ped_active"]).reshape(K + 1, P),
        ped_observed=np.array(log["ped_obs"] + [observed_end]).reshape(K + 1, P, 4),
        ped_radius=tracks.radius.copy(), ped_behaviours=list(tracks.behaviours),
        clearance=np.array(log["clearance"]).reshape(K + 1, P),
        vehicles=np.array(log["vehicles"]), crashed=np.array(log["crashed"], bool),
        pred_step=p_step.astype(int), pred_ped=p_ped.astype(int), pred_weight=p_w,
        pred_centers=p_c, pred_axes=p_a, pred_angles=p_ang,
        wall_time_s=time.perf_counter() - wall0,
        extra={"pedestrian_sources": list(tracks.sources)} if any(tracks.sources) else {},
    )
