"""The log of a closed-loop episode, its outcome metrics and the recorder that fills it.

:class:`EpisodeRecorder` is what :func:`scenarios.closed_loop.run_episode` writes into while an
episode runs (arrays preallocated for the whole episode); :meth:`EpisodeRecorder.episode` turns
it into an :class:`Episode`, the full log: every state, plan, prediction (as flat ellipse
arrays), solver statistic and the time spent per phase. :meth:`Episode.save` /
:func:`load_episode` write and read it (``.npz`` arrays plus JSON metadata).
:attr:`Episode.metrics` gives the outcome (:class:`EpisodeMetrics`, :func:`episode_metrics`),
:func:`check_expectations` compares it with the scenario's expectations.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prediction.arrays import PredictionArrays
from prediction.contract import Prediction
from prediction.gaussian import ellipse_axes
from scenarios.pedestrians import PedestrianTracks
from scenarios.spec import Expectations

N_VEHICLE_ROWS = 8
"""Rows of the other cars' log (``Episode.vehicles``), as the env's observation."""
LOG_CONFIDENCE = 0.99
"""Confidence of the logged prediction ellipses (``Episode.pred_axes``)."""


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
    wall_time_s : float
        Wall time of the whole run [s].
    extra : dict
        ``pedestrian_sources`` (replayed recordings' ids) when there are any.
    timing : dict
        Time spent per phase of the run, ``{"wall_s": {phase: s}, "cpu_s": {phase: s}}``
        (phases of :data:`scenarios.closed_loop.PHASES`; empty for logs without it).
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
    timing: dict[str, dict[str, float]] = field(default_factory=dict)

    _ARRAYS = (
        "route_points",
        "t",
        "ego",
        "s",
        "controls",
        "plans",
        "solve_time",
        "fallback",
        "max_violation",
        "iterations",
        "n_dropped",
        "ped_states",
        "ped_active",
        "ped_observed",
        "ped_radius",
        "clearance",
        "vehicles",
        "crashed",
        "pred_step",
        "pred_ped",
        "pred_weight",
        "pred_centers",
        "pred_axes",
        "pred_angles",
    )

    @property
    def metrics(self) -> EpisodeMetrics:
        """The episode's :class:`EpisodeMetrics` (:func:`episode_metrics`)."""
        return episode_metrics(self)

    def save(self, path: str | Path) -> Path:
        """Write the log to ``path`` (``.npz``; metadata and metrics as JSON inside)."""
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_suffix(".npz")
        p.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "schema": "pedmpc-episode/1",
            "scenario": self.scenario,
            "predictor": self.predictor,
            "seed": self.seed,
            "dt": self.dt,
            "goal_s": self.goal_s,
            "status": self.status,
            "ped_behaviours": self.ped_behaviours,
            "wall_time_s": self.wall_time_s,
            "extra": self.extra,
            "timing": self.timing,
            "metrics": self.metrics.to_dict(),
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
        arrays = {k: data[k] if k in data.files else np.zeros(k_steps, int) for k in Episode._ARRAYS}
    return Episode(
        scenario=meta["scenario"],
        predictor=meta["predictor"],
        seed=int(meta["seed"]),
        dt=float(meta["dt"]),
        goal_s=float(meta["goal_s"]),
        status=list(meta["status"]),
        ped_behaviours=list(meta["ped_behaviours"]),
        wall_time_s=float(meta["wall_time_s"]),
        extra=dict(meta.get("extra", {})),
        timing=dict(meta.get("timing", {})),
        **arrays,
    )


# --------------------------------------------------------------------------- metrics
def episode_metrics(ep: Episode) -> EpisodeMetrics:
    """The outcome of an episode: safety, progress, comfort and planner statistics."""
    reached = np.flatnonzero(ep.s >= ep.goal_s)
    goal = bool(reached.size)
    k_goal = int(reached[0]) if goal else len(ep.t) - 1
    per_ped, collision = _clearance_outcome(ep)
    max_decel, max_jerk, rms_jerk, min_speed, stop_time = _comfort(ep, k_goal)
    ms = 1e3 * ep.solve_time if len(ep.solve_time) else np.zeros(1)  # planner time [ms]
    sim_time = float(ep.t[-1])
    return EpisodeMetrics(
        collision=collision,
        min_clearance=float(min(per_ped)) if per_ped else math.inf,
        min_clearance_per_pedestrian=per_ped,
        goal_reached=goal,
        time_to_goal=float(ep.t[k_goal]) if goal else math.nan,
        max_decel=max_decel,
        max_jerk=max_jerk,
        rms_jerk=rms_jerk,
        min_speed=min_speed,
        stop_time=stop_time,
        solve_ms_mean=float(ms.mean()),
        solve_ms_median=float(np.median(ms)),
        solve_ms_p95=float(np.percentile(ms, 95)),
        solve_ms_max=float(ms.max()),
        fallback_count=int(ep.fallback.sum()),
        n_steps=len(ep.controls),
        wall_time_s=float(ep.wall_time_s),
        real_time_factor=sim_time / ep.wall_time_s if ep.wall_time_s > 0 else math.inf,
    )


def _clearance_outcome(ep: Episode) -> tuple[list[float], bool]:
    """Smallest clearance per pedestrian [m] and whether the ego hit anything."""
    clear = np.where(ep.ped_active, ep.clearance, np.inf)
    per_ped = [float(x) for x in (clear.min(axis=0) if clear.size else np.zeros(0))]
    collision = bool(ep.crashed.any() or (clear.size and np.min(clear) <= 0.0))
    return per_ped, collision


def _comfort(ep: Episode, k_goal: int) -> tuple[float, float, float, float, float]:
    """Largest deceleration [m/s^2], largest and RMS jerk [m/s^3], lowest speed before the
    goal [m/s] and time below 0.5 m/s [s]."""
    dt = ep.dt
    v = ep.ego[: k_goal + 1, 3]
    acc = np.diff(ep.ego[:, 3]) / dt if len(ep.t) > 1 else np.zeros(1)
    jerk = np.diff(acc) / dt if len(acc) > 1 else np.zeros(1)
    return (
        float(max(0.0, -acc.min())),
        float(np.abs(jerk).max()),
        float(np.sqrt(np.mean(jerk**2))),
        float(v.min()),
        float(np.sum(v < 0.5) * dt),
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
        fails.append(f"speed dropped to {metrics.min_speed:.2f} m/s < {expect.min_speed} m/s (needless stop)")
    if expect.max_decel is not None and metrics.max_decel > expect.max_decel + 1e-6:
        fails.append(f"max deceleration {metrics.max_decel:.2f} m/s^2 > {expect.max_decel}")
    return fails


# --------------------------------------------------------------------------- the recorder
class EpisodeRecorder:
    """The log of a running episode, preallocated for ``n_steps`` policy steps.

    :meth:`state` records the state after ``k`` steps (``k = 0 .. n_steps``), :meth:`sensed`,
    :meth:`predictions` and :meth:`plan` what step ``k`` saw, predicted and planned; the
    episode may end early (:attr:`steps` says how many steps ran). :meth:`episode` returns the
    :class:`Episode`.

    Parameters
    ----------
    n_steps : int
        Most policy steps of the episode.
    n_pedestrians : int
    n_plan : int
        States per plan (horizon + 1).
    log_predictions : bool
        Keep every prediction's 99 % ellipses.
    """

    def __init__(
        self, n_steps: int, n_pedestrians: int, n_plan: int, *, log_predictions: bool = True
    ) -> None:
        k1, p = n_steps + 1, n_pedestrians
        self.ego = np.zeros((k1, 4))
        self.s = np.zeros(k1)
        self.clearance = np.full((k1, p), np.inf)
        self.vehicles = np.zeros((k1, N_VEHICLE_ROWS, 5))
        self.crashed = np.zeros(k1, bool)
        self.observed = np.full((k1, p, 4), np.nan)
        self.controls = np.zeros((n_steps, 2))
        self.plans = np.zeros((n_steps, n_plan, 4))
        self.solve_time = np.zeros(n_steps)
        self.fallback = np.zeros(n_steps, bool)
        self.max_violation = np.zeros(n_steps)
        self.iterations = np.zeros(n_steps, int)
        self.n_dropped = np.zeros(n_steps, int)
        self.status: list[str] = []
        self.steps = 0
        self.log_predictions = log_predictions
        self._preds: list[tuple[np.ndarray, ...]] = []  # per step: the columns of its branches

    def state(
        self, k: int, ego: np.ndarray, s: float, clearance: np.ndarray, vehicles: np.ndarray, crashed: bool
    ) -> None:
        """The state after ``k`` steps: ego ``[x, y, psi, v]``, its arc length [m], the
        pedestrian clearances ``(P,)`` [m], the other cars ``(8, 5)`` and the crash flag."""
        self.ego[k] = ego
        self.s[k] = s
        self.clearance[k] = clearance
        self.vehicles[k] = vehicles
        self.crashed[k] = crashed

    def sensed(self, k: int, ids: Sequence[int], measured: np.ndarray) -> None:
        """The measured states ``(len(ids), 4)`` of the pedestrians ``ids`` seen at step ``k``."""
        if len(ids):
            self.observed[k, ids] = measured

    def predictions(self, k: int, ids: Sequence[int], preds: Sequence[Prediction] | PredictionArrays) -> None:
        """Step ``k``'s predictions of pedestrians ``ids`` (kept with ``log_predictions``): one
        :class:`Prediction` per pedestrian, or all of them packed (the same log)."""
        if not self.log_predictions or not len(ids):
            return
        if isinstance(preds, PredictionArrays):
            counts, weights = preds.branch_counts, preds.weights
            axes, angles = ellipse_axes(preds.pos_covs, LOG_CONFIDENCE)
            centres = preds.means[:, :, :2]
        else:
            ells = [pr.ellipses(LOG_CONFIDENCE) for pr in preds]
            counts = np.array([pr.n_branches for pr in preds])
            weights = np.concatenate([e.weights for e in ells])
            axes = np.concatenate([e.semi_axes for e in ells])
            angles = np.concatenate([e.angles for e in ells])
            centres = np.concatenate([e.centers for e in ells])
        ped = np.repeat(np.asarray(ids, dtype=int), counts)
        step = np.full(len(ped), k, dtype=int)
        self._preds.append(
            (step, ped, np.array(weights, dtype=float), np.array(centres, dtype=float), axes, angles)
        )

    def plan(
        self,
        k: int,
        control: tuple[float, float],
        plan: np.ndarray,
        *,
        fallback: bool,
        max_violation: float,
        status: str,
        iterations: int,
        n_dropped: int,
        solve_time: float,
    ) -> None:
        """Step ``k``'s applied control ``(a, delta)``, planned states and solver statistics."""
        self.controls[k] = control
        self.plans[k] = plan
        self.fallback[k] = fallback
        self.max_violation[k] = max_violation
        self.status.append(status)
        self.iterations[k] = iterations
        self.n_dropped[k] = n_dropped
        self.solve_time[k] = solve_time
        self.steps = k + 1

    def _prediction_arrays(self, horizon: int) -> tuple[np.ndarray, ...]:
        """Step, pedestrian, weight, centres, semi-axes and angles of the logged branches."""
        if not self._preds:
            h1 = horizon + 1
            return (
                np.zeros(0, int),
                np.zeros(0, int),
                np.zeros(0),
                np.zeros((0, h1, 2)),
                np.zeros((0, h1, 2)),
                np.zeros((0, h1)),
            )
        return tuple(np.concatenate(column) for column in zip(*self._preds, strict=True))

    def episode(
        self,
        *,
        scenario: str,
        predictor: str,
        seed: int,
        dt: float,
        goal_s: float,
        route_points: np.ndarray,
        tracks: PedestrianTracks,
        ped_states: np.ndarray,
        ped_active: np.ndarray,
        pred_horizon: int,
        wall_time_s: float,
        timing: dict[str, dict[str, float]],
    ) -> Episode:
        """The :class:`Episode` of the :attr:`steps` steps recorded.

        ``ped_states`` ``(>= K+1, P, 4)`` and ``ped_active`` ``(>= K+1, P)`` are the true
        pedestrians at the policy steps; ``pred_horizon`` the prediction steps (shapes of an
        empty prediction log).
        """
        k, k1 = self.steps, self.steps + 1
        p_step, p_ped, p_weight, p_centres, p_axes, p_angles = self._prediction_arrays(pred_horizon)
        return Episode(
            scenario=scenario,
            predictor=predictor,
            seed=int(seed),
            dt=dt,
            goal_s=float(goal_s),
            route_points=route_points.copy(),
            t=dt * np.arange(k1),
            ego=self.ego[:k1],
            s=self.s[:k1],
            controls=self.controls[:k],
            plans=self.plans[:k],
            solve_time=self.solve_time[:k],
            fallback=self.fallback[:k],
            max_violation=self.max_violation[:k],
            iterations=self.iterations[:k],
            n_dropped=self.n_dropped[:k],
            status=self.status,
            ped_states=np.ascontiguousarray(ped_states[:k1]),
            ped_active=np.ascontiguousarray(ped_active[:k1]),
            ped_observed=self.observed[:k1],
            ped_radius=tracks.radius.copy(),
            ped_behaviours=list(tracks.behaviours),
            clearance=self.clearance[:k1],
            vehicles=self.vehicles[:k1],
            crashed=self.crashed[:k1],
            pred_step=p_step,
            pred_ped=p_ped,
            pred_weight=p_weight,
            pred_centers=p_centres,
            pred_axes=p_axes,
            pred_angles=p_angles,
            wall_time_s=wall_time_s,
            extra={"pedestrian_sources": list(tracks.sources)} if any(tracks.sources) else {},
            timing=timing,
        )
