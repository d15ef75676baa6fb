"""highway-env intersection with pedestrians, sidewalks and zebra crossings (``pedmpc-intersection-v0``).

A thin subclass of highway-env's ``IntersectionEnv``: its road network, IDM traffic, collision
checks and renderer are reused; this class adds

- a whole episode in the config: ``config={"scenario": name, .toml path, scenario-file dict or
  Scenario}`` sets highway-env's keys from ``Scenario.to_env_config()`` (explicit keys win), and
  ``reset(seed=s)`` spawns the pedestrians :func:`~scenarios.closed_loop.run_episode` would spawn
  for seed ``s``;
- a kinematic ego (highway-env's ``Vehicle``, ``ContinuousAction``) placed by the scenario;
- pedestrians: :class:`Pedestrian` obstacles moved along precomputed
  :class:`~scenarios.pedestrians.PedestrianTracks` every simulation frame (so they collide with
  the ego and IDM cars brake for them); the walk graph is *not* part of ``road.network``;
- only the traffic the scenario asks for (no "challenger" car);
- a cheap, bounded observation in the y-up world frame of :mod:`scenarios.geometry`:
  ``{"ego": [x, y, psi, v], "pedestrians": (16, 5) rows [present, x, y, v, theta],
  "vehicles": (8, 5) rows [present, x, y, psi, v]}`` (see :class:`PedestrianObservation`);
- :meth:`PedestrianIntersectionEnv.step_control` for a planner in the loop: a world-frame
  control in, the ego and car observations out, highway-env's simulation without the reward,
  info and pedestrian observation (the ego, :class:`EgoVehicle`, locates its lane lazily);
- a reward of progress along the ego's route, comfort, collision and goal terms
  (:data:`REWARD_WEIGHTS`), termination on collision, goal or leaving the map, truncation at the
  scenario's duration;
- rendering (``render_mode="rgb_array"``, headless with ``SDL_VIDEODRIVER=offscreen``) with the
  sidewalks, zebra crossings and pedestrians drawn between the road and the vehicles.

highway-env works in a y-down frame: positions are mirrored at this boundary
(``y_hw = -y``, ``psi_hw = -psi``, ``delta_hw = -delta``).

Given tracks replace the seeded ones: ``env.reset(seed=..., options={"pedestrians": tracks})``
(what the closed loop does). The closed loop takes its env from :func:`episode_env`, which
reuses the env of an earlier episode of the process (reconfigured, then reset and seeded by
the episode: the same simulation as a new env). Importing this module imports highway-env (and pygame) and
registers :data:`ENV_ID`; nothing else in the package imports highway-env at import time. See
``docs/env.md``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from gymnasium import spaces  # noqa: E402
from highway_env.envs.common.action import ContinuousAction  # noqa: E402
from highway_env.envs.common.graphics import EnvViewer  # noqa: E402
from highway_env.envs.common.observation import ObservationType  # noqa: E402
from highway_env.envs.intersection_env import IntersectionEnv  # noqa: E402
from highway_env.road.graphics import RoadGraphics  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402
from highway_env.vehicle.objects import Obstacle  # noqa: E402

from prediction.errors import ParameterError  # noqa: E402
from prediction.plotting import strips  # noqa: E402
from scenarios.closed_loop import ego_route, episode_tracks  # noqa: E402
from scenarios.geometry import ACCESS_LENGTH, BOX_HALF, body_clearance, walk_graph  # noqa: E402
from scenarios.pedestrians import PedestrianTracks  # noqa: E402
from scenarios.spec import SCHEMA, EgoSpec, Scenario, load_scenario, scenario_from_dict  # noqa: E402

ENV_ID = "pedmpc-intersection-v0"
ARM_INDEX = {"south": 0, "west": 1, "north": 2, "east": 3}
ROUTE_OF_DESTINATION = {"o2": "straight", "o1": "left", "o3": "right"}
"""The ego's route for highway-env's ``destination`` exit (``Scenario.to_env_config``)."""
MAX_VEHICLES = 8
PARKED = np.array([1.0e4, 1.0e4])
MAP_EXTENT = ACCESS_LENGTH + BOX_HALF
"""Half size [m] of the square holding the road network (111 m): observed positions are clipped
to ``[-MAP_EXTENT, MAP_EXTENT]`` and an ego beyond it ends the episode."""
SPEED_BOUND = float(Vehicle.MAX_SPEED)
"""Largest observed car speed magnitude [m/s] (highway-env's ``Vehicle.MAX_SPEED``, 40 m/s)."""
PEDESTRIAN_SPEED_BOUND = 10.0
"""Largest observed pedestrian speed [m/s] (walkers stay below 3 m/s; replays are clipped)."""
REWARD_WEIGHTS = {"progress": 1.0, "goal": 10.0, "collision": -100.0, "jerk": -0.01, "steering_rate": -0.1}
"""Default ``config["pedmpc"]["reward"]``: the reward is ``sum(weight * term)`` over the terms
of :meth:`PedestrianIntersectionEnv._rewards` (``progress`` [-] in [-1, 1], ``goal`` and
``collision`` in {0, 1}, ``jerk`` [m/s^3], ``steering_rate`` [rad/s]); weights per unit."""
PEDMPC_DEFAULTS = {
    "ego_start_distance": 35.0,
    "ego_speed": 8.0,
    "ego_ref_speed": 8.0,
    "ego_goal_distance": 20.0,
    "vehicles": [],
    "max_pedestrians": 16,
    "continuous_heading": False,
}
"""Default ``config["pedmpc"]`` (besides ``reward``), see :class:`PedestrianIntersectionEnv`."""


def register_env() -> str:
    """Register :data:`ENV_ID` with gymnasium (idempotent, done on import); returns the id."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="scenarios.env:PedestrianIntersectionEnv")
    return ENV_ID


def loop_config(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` with headings observed continuous unless it says otherwise
    (``config["pedmpc"]["continuous_heading"]``: no 2 pi jump when a left turn passes west, as
    a planner tracking its reference needs)."""
    return {**config, "pedmpc": {"continuous_heading": True, **config.get("pedmpc", {})}}


def make_env(config: dict[str, Any], *, render_mode: str | None = None) -> Any:
    """``gymnasium.make`` of :data:`ENV_ID` for a planner in the loop (``run_episode``).

    ``config`` is typically ``Scenario.to_env_config()``, applied through :func:`loop_config`.
    """
    import gymnasium as gym

    if render_mode == "rgb_array":
        os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    return gym.make(
        register_env(), config=loop_config(config), render_mode=render_mode, disable_env_checker=True
    )


MAX_IDLE_ENVS = 2
"""Envs of finished episodes a process keeps for the next ones (:func:`episode_env`)."""
_IDLE_ENVS: list[Any] = []


def episode_env(config: dict[str, Any], *, render_mode: str | None = None) -> Any:
    """An env for one closed-loop episode: what :func:`make_env` gives, reusing an env that an
    earlier episode of this process gave back (:func:`release_env`) when not rendering.

    A reused env is configured from highway-env's defaults with ``config`` alone
    (:meth:`PedestrianIntersectionEnv.reconfigure`, what a new env starts from); seeded by the
    episode's ``reset(seed=...)``, it then simulates what a new one would, bit for bit. It is
    the caller's alone until given back (an env is never shared by two running episodes).
    """
    if render_mode is None:
        try:
            env = _IDLE_ENVS.pop()
        except IndexError:
            pass
        else:
            env.unwrapped.reconfigure(loop_config(config))
            return env
    return make_env(config, render_mode=render_mode)


def release_env(env: Any) -> None:
    """Give back the env of a finished episode (:func:`episode_env`): kept for the next one
    when it does not render and fewer than :data:`MAX_IDLE_ENVS` are idle, else closed. An
    episode that raised closes its env instead (its state is not to be trusted)."""
    if env.unwrapped.render_mode is None and len(_IDLE_ENVS) < MAX_IDLE_ENVS and env not in _IDLE_ENVS:
        _IDLE_ENVS.append(env)
    else:
        env.close()


def clear_idle_envs() -> None:
    """Close and forget the idle envs (the next :func:`episode_env` makes a new one)."""
    while _IDLE_ENVS:
        _IDLE_ENVS.pop().close()


def to_hw(xy: np.ndarray) -> np.ndarray:
    """World (y-up) positions ``(..., 2)`` to highway-env's y-down frame."""
    return np.asarray(xy, float) * np.array([1.0, -1.0])


def resolve_scenario(value: Any) -> Scenario | None:
    """The :class:`Scenario` of ``config["scenario"]``.

    Parameters
    ----------
    value : None, str, Path, dict or Scenario
        A library name or ``.toml`` path (:func:`~scenarios.spec.load_scenario`), a scenario-file
        dictionary (``schema`` optional) or a scenario; None: no scenario.

    Raises
    ------
    ScenarioError
        An unknown name or an invalid scenario.
    ParameterError
        Any other type.
    """
    if value is None or isinstance(value, Scenario):
        return value
    if isinstance(value, str | Path):
        return load_scenario(value)
    if isinstance(value, dict):
        return scenario_from_dict(
            {"schema": SCHEMA, **value}, default_name=str(value.get("name", "scenario"))
        )
    raise ParameterError(
        f"config['scenario'] must be a library name, a .toml path, a scenario dict "
        f"or a Scenario, got {type(value).__name__}"
    )


def scenario_env_config(scenario: Scenario) -> dict[str, Any]:
    """``scenario.to_env_config()`` plus the ego's reference speed and goal distance."""
    config = scenario.to_env_config()
    config["pedmpc"].update(
        ego_ref_speed=scenario.ego.ref_speed, ego_goal_distance=scenario.ego.goal_distance
    )
    return config


def merge_pedmpc(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """``config["pedmpc"]`` ``base`` updated by ``update`` (``reward`` merged key by key).

    Raises
    ------
    ParameterError
        An unknown key or a non-finite reward weight (a typo must not pass silently).
    """
    unknown = set(update) - set(PEDMPC_DEFAULTS) - {"reward"}
    if unknown:
        raise ParameterError(
            f"unknown config['pedmpc'] keys {sorted(unknown)}; allowed: "
            f"{sorted([*PEDMPC_DEFAULTS, 'reward'])}"
        )
    reward = {**base.get("reward", REWARD_WEIGHTS), **update.get("reward", {})}
    bad = {
        k: v
        for k, v in reward.items()
        if k not in REWARD_WEIGHTS
        or isinstance(v, bool)
        or not isinstance(v, numbers.Real)
        or not math.isfinite(v)
    }
    if bad:
        raise ParameterError(
            f"config['pedmpc']['reward'] takes finite weights for {sorted(REWARD_WEIGHTS)}, got {bad}"
        )
    return {**base, **update, "reward": {k: float(v) for k, v in reward.items()}}


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles [rad] wrapped to ``[-pi, pi]``; those already in it are returned unchanged."""
    a = np.asarray(angle, float)
    return np.where(np.abs(a) > math.pi, (a + math.pi) % (2 * math.pi) - math.pi, a)


@dataclasses.dataclass
class EgoProgress:
    """The ego's state along its route at the last policy step (reward bookkeeping).

    Attributes
    ----------
    s : float
        Arc length along the route [m].
    speed : float
        [m/s].
    accel : float
        Speed change over the last policy step / dt [m/s^2] (0 at reset).
    steering : float
        Applied world-frame steering angle [rad].
    terms : dict of str to float
        The last step's reward terms (:meth:`PedestrianIntersectionEnv._rewards`).
    collision, goal, off_map : bool
    min_clearance : float
        Smallest ego-pedestrian body clearance [m] (inf without an active pedestrian).
    """

    s: float
    speed: float
    accel: float = 0.0
    steering: float = 0.0
    terms: dict[str, float] = dataclasses.field(default_factory=lambda: dict.fromkeys(REWARD_WEIGHTS, 0.0))
    collision: bool = False
    goal: bool = False
    off_map: bool = False
    min_clearance: float = math.inf


class EgoVehicle(Vehicle):
    """highway-env's kinematic ``Vehicle`` that looks up its lane only when asked for it.

    highway-env locates every vehicle on the road network after each simulation frame (a
    search over all lanes); the ego's lane is read only by other cars (IDM, right of way) and
    highway-env's own rewards. This ego keeps the pose of its last state update and locates
    the lane from it on first use, so every ``lane_index`` / ``lane`` read is the value
    highway-env would have computed eagerly. Its collision check skips pedestrians that are
    certainly out of reach (:meth:`handle_collisions`).
    """

    _pending_pose: tuple[np.ndarray, float] | None

    @property
    def lane_index(self) -> Any:
        """The closest lane's index at the last state update."""
        self._locate()
        return self._lane_index

    @lane_index.setter
    def lane_index(self, value: Any) -> None:
        self._lane_index = value
        self._pending_pose = None

    @property
    def lane(self) -> Any:
        """The closest lane at the last state update."""
        self._locate()
        return self._lane

    @lane.setter
    def lane(self, value: Any) -> None:
        self._lane = value

    def on_state_update(self) -> None:
        """Remember the pose for the lane (located lazily) and keep highway-env's history."""
        if self.road:
            self._pending_pose = (self.position.copy(), self.heading)
            if self.road.record_history:
                self.history.appendleft(self.create_from(self))

    def handle_collisions(self, other: Any, dt: float = 0) -> None:
        """highway-env's collision handling, returning at once for a pedestrian farther away
        along either axis than highway-env's own spherical pre-check admits (which would then
        return without effect)."""
        if isinstance(other, Pedestrian) and other.collidable:
            reach = (self.diagonal + other.diagonal) / 2 + self.speed * dt  # highway-env's bound
            p, q = other.position, self.position
            if max(abs(p[0] - q[0]), abs(p[1] - q[1])) * (1.0 - 1e-9) > reach:
                return
        super().handle_collisions(other, dt)

    def _locate(self) -> None:
        if self._pending_pose is not None:
            position, heading = self._pending_pose
            self._pending_pose = None
            self._lane_index = self.road.network.get_closest_lane_index(position, heading)
            self._lane = self.road.network.get_lane(self._lane_index)


@dataclasses.dataclass(frozen=True)
class _TracksHW:
    """Pedestrian tracks in highway-env's frame (converted once per episode).

    Attributes
    ----------
    position : ndarray (P, T, 2)
        ``[x, -y]`` [m].
    heading, speed : ndarray (P, T)
        ``-theta`` [rad] and ``v`` [m/s].
    """

    position: np.ndarray
    heading: np.ndarray
    speed: np.ndarray

    @classmethod
    def of(cls, tracks: PedestrianTracks | None) -> _TracksHW:
        if tracks is None:
            return cls(np.zeros((0, 0, 2)), np.zeros((0, 0)), np.zeros((0, 0)))
        st = tracks.states
        return cls(to_hw(st[..., :2]), -st[..., 3], st[..., 2].copy())


class Pedestrian(Obstacle):
    """A moving, collidable pedestrian, stepped by the env.

    highway-env checks collisions between rectangles: the pedestrian's is the square inscribed
    in its body disc of ``radius`` [m] (side ``sqrt(2) radius``), so a highway-env crash implies
    that the disc touches the ego (the disc model used by the clearance metric).
    """

    def __init__(self, road: Any, position: np.ndarray, radius: float = 0.3) -> None:
        self.LENGTH = self.WIDTH = math.sqrt(2.0) * float(radius)  # instance values
        super().__init__(road, position)
        self.radius = float(radius)
        self.active = True

    def place(self, state: np.ndarray, active: bool) -> None:
        """Move to the world-frame state ``[x, y, v, theta]`` (or park far away if inactive)."""
        self.place_hw(to_hw(state[:2]), -float(state[3]), float(state[2]), active)

    def place_hw(self, position: np.ndarray, heading: float, speed: float, active: bool) -> None:
        """Move to ``position`` [m] and ``heading`` [rad] in highway-env's frame at ``speed``
        [m/s] (or park far away if inactive); ``position`` is copied."""
        self.active = bool(active)
        self.collidable = self.active
        if self.active:
            self.position = np.array(position, dtype=float)
            self.heading = float(heading)
            self.speed = float(speed)
        else:
            self.position = PARKED.copy()
            self.speed = 0.0

    @property
    def velocity(self) -> np.ndarray:
        """Velocity in highway-env's frame [m/s]."""
        return self.speed * np.array([math.cos(self.heading), math.sin(self.heading)])


class PedestrianObservation(ObservationType):
    """Ego, pedestrian and vehicle states in the world (y-up) frame (no pandas, ~20 us).

    Bounds of the ``Dict`` space (every observation lies in it):

    - ``ego (4,)``: ``[x, y, psi, v]``, positions in ``[-MAP_EXTENT, MAP_EXTENT]`` [m], ``psi``
      in ``[-pi, pi]`` [rad], ``v`` in ``[-SPEED_BOUND, SPEED_BOUND]`` [m/s] (never negative:
      a brake does not reverse the car);
    - ``pedestrians (P, 5)``: ``[present, x, y, v, theta]``, ``present`` in {0, 1}, ``v`` in
      ``[0, PEDESTRIAN_SPEED_BOUND]``, ``theta`` in ``[-pi, pi]`` (rows beyond the active
      pedestrians are zero);
    - ``vehicles (8, 5)``: ``[present, x, y, psi, v]`` of the other cars, same bounds.

    Angles outside ``[-pi, pi]`` are wrapped (those inside are returned bit for bit), positions
    and speeds are clipped to the bounds (only an ego off the map, which ends the episode, or a
    recorded pedestrian outside it is ever clipped). With ``continuous_heading`` the angles are
    highway-env's integrated headings, neither wrapped nor bounded (``[-inf, inf]``): a left
    turn's heading goes past ``pi`` without a jump (what :func:`make_env` gives a planner).
    """

    def __init__(
        self, env: Any, max_pedestrians: int = 16, continuous_heading: bool = False, **kwargs: Any
    ) -> None:
        super().__init__(env)
        self.max_pedestrians = int(max_pedestrians)
        self.continuous_heading = bool(continuous_heading)
        e, v, vp = MAP_EXTENT, SPEED_BOUND, PEDESTRIAN_SPEED_BOUND
        pi = math.inf if self.continuous_heading else math.pi
        self._bounds = {
            "ego": (np.array([-e, -e, -pi, -v]), np.array([e, e, pi, v])),
            "pedestrians": (
                np.tile([0.0, -e, -e, 0.0, -pi], (self.max_pedestrians, 1)),
                np.tile([1.0, e, e, vp, pi], (self.max_pedestrians, 1)),
            ),
            "vehicles": (
                np.tile([0.0, -e, -e, -pi, -v], (MAX_VEHICLES, 1)),
                np.tile([1.0, e, e, pi, v], (MAX_VEHICLES, 1)),
            ),
        }

    def space(self) -> spaces.Space:
        """Dict space with ``ego (4,)``, ``pedestrians (P, 5)`` and ``vehicles (8, 5)``."""
        return spaces.Dict({k: spaces.Box(lo, hi, dtype=np.float64) for k, (lo, hi) in self._bounds.items()})

    def observe(self) -> dict[str, np.ndarray]:
        """The current observation (see the class docstring)."""
        return {
            "ego": self.observe_ego(),
            "pedestrians": self.observe_pedestrians(),
            "vehicles": self.observe_vehicles(),
        }

    def observe_ego(self) -> np.ndarray:
        """The observation's ``ego`` entry ``[x, y, psi, v]`` (a new array)."""
        ego = self.env.vehicle
        state = (
            np.zeros(4)
            if ego is None
            else np.array([ego.position[0], -ego.position[1], -ego.heading, ego.speed])
        )
        if not self.continuous_heading:
            state[2] = wrap_angle(state[2])
        return np.clip(state, *self._bounds["ego"])

    def observe_pedestrians(self) -> np.ndarray:
        """The observation's ``pedestrians`` entry ``(P, 5)`` (a new array)."""
        peds = np.zeros((self.max_pedestrians, 5))
        for i, p in enumerate(self.env.pedestrians[: self.max_pedestrians]):
            if p.active:
                peds[i] = [1.0, p.position[0], -p.position[1], p.speed, -p.heading]
        if not self.continuous_heading:
            peds[:, 4] = wrap_angle(peds[:, 4])
        return np.clip(peds, *self._bounds["pedestrians"])

    def observe_vehicles(self) -> np.ndarray:
        """The observation's ``vehicles`` entry ``(8, 5)`` (a new array)."""
        env = self.env
        cars = np.zeros((MAX_VEHICLES, 5))
        others = [v for v in env.road.vehicles if v is not env.vehicle][:MAX_VEHICLES]
        if not others:
            return cars
        for i, v in enumerate(others):
            cars[i] = [1.0, v.position[0], -v.position[1], -v.heading, v.speed]
        if not self.continuous_heading:
            cars[:, 3] = wrap_angle(cars[:, 3])
        return np.clip(cars, *self._bounds["vehicles"])


class PedestrianIntersectionEnv(IntersectionEnv):
    """highway-env intersection with pedestrians (see the module docstring and ``docs/env.md``).

    ``config["scenario"]`` (see :func:`resolve_scenario`) sets the other keys from the scenario;
    the extra configuration lives under ``config["pedmpc"]``: ``ego_start_distance`` [m] before
    the turning box, ``ego_speed`` [m/s], ``ego_ref_speed`` [m/s] (normalises the progress),
    ``ego_goal_distance`` [m] beyond the box, ``vehicles`` (list of ``[origin, destination,
    longitudinal, speed]``), ``max_pedestrians``, ``continuous_heading`` (see
    :class:`PedestrianObservation`) and ``reward`` (weights, :data:`REWARD_WEIGHTS`).

    Attributes
    ----------
    scenario : Scenario or None
        The episode's scenario (``duration`` and ``simulation_frequency`` from the config).
    tracks : PedestrianTracks or None
        The episode's pedestrians.
    episode_seed : int or None
        The seed the tracks were spawned from (None for given tracks or without a scenario).
    """

    viewer: Any  # highway-env's EnvViewer (None until rendered)

    @classmethod
    def default_config(cls) -> dict:
        """highway-env's intersection config with this env's defaults (``docs/env.md``)."""
        config = super().default_config()
        config.update(
            {
                "simulation_frequency": 20,
                "policy_frequency": 10,
                "initial_vehicle_count": 0,
                "spawn_probability": 0.0,
                "destination": "o2",
                "action": {"type": "ContinuousAction"},
                "scenario": None,
                "pedmpc": {**PEDMPC_DEFAULTS, "vehicles": [], "reward": dict(REWARD_WEIGHTS)},
            }
        )
        return config

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        self.pedestrians: list[Pedestrian] = []
        self.tracks: PedestrianTracks | None = None
        self.episode_seed: int | None = None
        self.scenario: Scenario | None = None
        self._base_scenario: Scenario | None = None
        self._route_cache: dict[tuple, tuple[Any, float]] = {}
        self._tracks_hw = _TracksHW.of(None)
        self._progress = EgoProgress(0.0, 0.0)
        self._k = 0
        super().__init__(config=config, render_mode=render_mode)

    def reconfigure(self, config: dict | None) -> None:
        """Replace the whole config by the defaults updated with ``config`` (:meth:`configure`):
        the config and scenario of an env made with ``config``, for the next ``reset``."""
        self._base_scenario = None
        self.config = self.default_config()
        self.configure(config)

    def configure(self, config: dict | None) -> None:
        """Update the config; ``config["scenario"]`` first sets every key from the scenario
        (:func:`scenario_env_config`), the other given keys then override it (``pedmpc`` and its
        ``reward`` key by key)."""
        update = dict(config or {})
        if "scenario" in update:
            self._base_scenario = resolve_scenario(update["scenario"])
            if self._base_scenario is not None:
                base = scenario_env_config(self._base_scenario)
                update = {**base, **update, "pedmpc": {**base["pedmpc"], **update.get("pedmpc", {})}}
        if "pedmpc" in update:
            update["pedmpc"] = merge_pedmpc(self.config["pedmpc"], update["pedmpc"])
        super().configure(update)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        """Reset.

        ``options["pedestrians"]`` (:class:`PedestrianTracks`) are the episode's pedestrians;
        without them and with a scenario, those of :func:`scenarios.closed_loop.episode_tracks`
        for ``seed`` (the ones ``run_episode(scenario, seed=seed)`` simulates) or, for
        ``seed=None``, for a seed drawn from the env's generator. ``options["config"]`` is
        applied first (:meth:`configure`).
        """
        options = dict(options or {})
        if "config" in options:
            self.configure(options.pop("config"))
        tracks = options.pop("pedestrians", None)
        if tracks is not None and not isinstance(tracks, PedestrianTracks):
            raise TypeError(f"options['pedestrians'] must be PedestrianTracks, got {type(tracks).__name__}")
        self.scenario = self._episode_scenario()
        self.episode_seed = None
        if tracks is None and self.scenario is not None:
            self.episode_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31 - 1))
            tracks = episode_tracks(self.scenario, self.episode_seed)
        self.tracks = tracks
        return super().reset(seed=seed, options=options or None)

    def _episode_scenario(self) -> Scenario | None:
        """The configured scenario with the config's ``duration`` and ``simulation_frequency``."""
        sc = self._base_scenario
        if sc is None:
            return None
        changes: dict[str, Any] = {
            "duration": float(self.config["duration"]),
            "simulation_frequency": int(self.config["simulation_frequency"]),
        }
        changes = {k: v for k, v in changes.items() if v != getattr(sc, k)}
        return dataclasses.replace(sc, **changes) if changes else sc

    def define_spaces(self) -> None:
        super().define_spaces()
        cfg = self.config["pedmpc"]
        self.observation_type = PedestrianObservation(
            self, cfg.get("max_pedestrians", 16), bool(cfg.get("continuous_heading", False))
        )
        self.observation_space = self.observation_type.space()

    @property
    def dt(self) -> float:
        """Policy step [s]."""
        return 1.0 / self.config["policy_frequency"]

    @property
    def max_steps(self) -> int:
        """Policy steps of an episode: ``round(duration / dt)`` (as ``run_episode``)."""
        return int(round(float(self.config["duration"]) / self.dt))

    def _is_terminated(self) -> bool:
        """A collision, the goal reached or the ego off the map."""
        p = self._progress
        return bool(p.collision or p.goal or p.off_map)

    def _is_truncated(self) -> bool:
        """The episode's duration is over (after :attr:`max_steps` policy steps)."""
        return self._k >= self.max_steps

    # ------------------------------------------------------------------ reward
    def _rewards(self, action: Any) -> dict[str, float]:
        """The last step's reward terms (unweighted).

        - ``progress``: arc length gained along the ego's route [m] over ``ego_ref_speed * dt``
          [m], clipped to [-1, 1] (1 per step at the reference speed, nothing for speeding);
        - ``goal``: 1 on the step the route's goal is reached (then the episode terminates);
        - ``collision``: 1 if highway-env reports a crash or the ego body touches a pedestrian
          body (clearance <= 0, as :class:`~scenarios.closed_loop.EpisodeMetrics`);
        - ``jerk``: ``|a_k - a_{k-1}| / dt`` [m/s^3], ``a`` the speed change per step / dt;
        - ``steering_rate``: ``|delta_k - delta_{k-1}| / dt`` [rad/s] of the applied steering.
        """
        return dict(self._progress.terms)

    def _reward(self, action: Any) -> float:
        """``sum(config["pedmpc"]["reward"][k] * term_k)`` over :meth:`_rewards`."""
        return float(sum(self._reward_components().values()))

    def _reward_components(self) -> dict[str, float]:
        """The weighted terms of the last step (their sum is the reward)."""
        weights = self.config["pedmpc"]["reward"]
        return {k: float(weights[k] * v) + 0.0 for k, v in self._progress.terms.items()}  # no -0.0

    def _ego_route(self) -> tuple[Any, float]:
        """The ego's :class:`planner.ReferencePath` and goal arc length [m] (cached)."""
        cfg = self.config["pedmpc"]
        dest = self.config["destination"]
        if dest not in ROUTE_OF_DESTINATION:
            raise ParameterError(
                f"config['destination'] must be one of "
                f"{sorted(ROUTE_OF_DESTINATION)} (the ego's exit), got {dest!r}"
            )
        key = (
            ROUTE_OF_DESTINATION[dest],
            float(cfg["ego_start_distance"]),
            float(cfg["ego_ref_speed"]),
            float(cfg["ego_goal_distance"]),
        )
        if key not in self._route_cache:
            ego = EgoSpec(route=key[0], start_distance=key[1], ref_speed=key[2], goal_distance=key[3])
            self._route_cache[key] = ego_route(Scenario(ego=ego))
        return self._route_cache[key]

    def _start_progress(self) -> None:
        """Reward bookkeeping at the episode's start (no step terms yet)."""
        self._k = 0
        path, _ = self._ego_route()
        xy = to_hw(self.vehicle.position)  # the mirror is its own inverse: world frame
        self._progress = EgoProgress(s=float(path.project(xy)), speed=float(self.vehicle.speed))

    def _measure_step(self) -> None:
        """The ego's progress, comfort, collision, goal and map terms after a policy step."""
        ego, prev, dt = self.vehicle, self._progress, self.dt
        path, goal_s = self._ego_route()
        xy = to_hw(ego.position)
        s = float(path.project(xy, s_hint=prev.s))
        speed = float(ego.speed)
        accel = (speed - prev.speed) / dt
        steering = -float((ego.action or {}).get("steering", 0.0))  # world frame
        clearance = self._min_clearance(np.array([xy[0], xy[1], -ego.heading]))
        collision = bool(ego.crashed) or clearance <= 0.0
        goal = s >= goal_s
        ref_step = float(self.config["pedmpc"]["ego_ref_speed"]) * dt
        terms = {
            "progress": float(np.clip((s - prev.s) / ref_step, -1.0, 1.0)),
            "goal": float(goal and not prev.goal),
            "collision": float(collision),
            "jerk": abs(accel - prev.accel) / dt,
            "steering_rate": abs(steering - prev.steering) / dt,
        }
        self._progress = EgoProgress(
            s=s,
            speed=speed,
            accel=accel,
            steering=steering,
            terms=terms,
            collision=collision,
            goal=goal,
            off_map=bool(np.any(np.abs(xy) > MAP_EXTENT)),
            min_clearance=clearance,
        )

    def _min_clearance(self, pose: np.ndarray) -> float:
        """Smallest clearance [m] between the ego body at ``pose`` ``[x, y, psi]`` and the
        active pedestrians' bodies now (inf without one)."""
        if self.tracks is None or not self.tracks.n:
            return math.inf
        states, active = self.tracks.at(self._k * self.dt)
        if not active.any():
            return math.inf
        return float(body_clearance(pose, states[active, :2], self.tracks.radius[active]).min())

    def _info(self, obs: Any, action: Any) -> dict:
        """Step information (see ``docs/env.md``); new objects on every call."""
        ego, p = self.vehicle, self._progress
        return {
            "time": self._k / self.config["policy_frequency"],
            "crashed": bool(ego is not None and ego.crashed),
            "collision": p.collision,
            "pedestrian_hit": any(q.crashed for q in self.pedestrians),
            "goal_reached": p.goal,
            "off_map": p.off_map,
            "route_s": p.s,
            "goal_s": float(self._ego_route()[1]),
            "min_clearance": p.min_clearance,
            "rewards": dict(p.terms),
            "reward_components": self._reward_components(),
            "episode_seed": self.episode_seed,
        }

    # ------------------------------------------------------------------ simulation
    def _simulate(self, action: Any = None) -> None:
        """One policy step: the action held over its frames, then the step's reward terms."""
        self._advance(action)
        self._measure_step()

    def _advance(self, action: Any = None) -> None:
        """The simulation of one policy step: the action held over its frames (a brake never
        reverses the car), the pedestrians moved along their tracks before every frame."""
        frequency = self.config["simulation_frequency"]
        frames = int(frequency // self.config["policy_frequency"])
        if action is not None:
            self.action_type.act(action)
        if self.vehicle is not None and self.vehicle.action:  # a brake cannot reverse the car
            dt_pol = 1.0 / self.config["policy_frequency"]
            a = float(self.vehicle.action.get("acceleration", 0.0))
            self.vehicle.action["acceleration"] = max(a, -max(self.vehicle.speed, 0.0) / dt_pol)
        for _ in range(frames):
            self._place_pedestrians((self.steps + 1) / frequency)
            self.road.act()
            self.road.step(1 / frequency)
            self.steps += 1
        self.enable_auto_render = False
        self._k += 1

    def step_control(self, acceleration: float, steering: float) -> tuple[np.ndarray, np.ndarray]:
        """One policy step with the world-frame control ``[a, delta]`` [m/s^2, rad], for a
        planner in the loop (what :func:`~scenarios.closed_loop.run_episode` drives).

        The simulation of :meth:`step` (the same states, traffic and random draws) without its
        reward, termination, info and pedestrian observation. The reward bookkeeping is not
        updated, so drive an episode with either this or :meth:`step`.

        Returns
        -------
        ego : ndarray, shape (4,)
            The observation's ``ego`` entry ``[x, y, psi, v]``.
        vehicles : ndarray, shape (8, 5)
            Its ``vehicles`` entry, taken where :meth:`step` observes: before highway-env
            removes the cars that left and spawns new ones (seen at the next step).
        """
        if self.road is None or self.vehicle is None:
            raise RuntimeError("step_control before reset: call reset() first")
        self.time += 1 / self.config["policy_frequency"]
        self._act(acceleration, steering)
        self._advance()
        observe = self.observation_type
        ego, vehicles = observe.observe_ego(), observe.observe_vehicles()
        if self.render_mode == "human":
            self.render()
        self._clear_vehicles()
        self._spawn_vehicle(spawn_probability=self.config["spawn_probability"])
        return ego, vehicles

    def _act(self, acceleration: float, steering: float) -> None:
        """Set the ego's action to what ``action_type.act(apply_control(a, delta))`` sets.

        For the closed loop's ``ContinuousAction`` (clipped, both axes, no speed range) the
        normalisation and highway-env's linear map back are done in floats (the same
        operations); any other action type gets them from highway-env itself.
        """
        at = self.action_type
        if not (
            type(at) is ContinuousAction
            and at.clip
            and at.longitudinal
            and at.lateral
            and at.speed_range is None
            and math.isfinite(acceleration)
            and math.isfinite(steering)
        ):
            at.act(self.apply_control(acceleration, steering))
            return
        (lo_a, hi_a), (lo_d, hi_d) = at.acceleration_range, at.steering_range
        a_n = min(max(2 * (acceleration - lo_a) / (hi_a - lo_a) - 1, -1.0), 1.0)
        d_n = min(max(2 * (-steering - lo_d) / (hi_d - lo_d) - 1, -1.0), 1.0)  # mirrored frame
        at.controlled_vehicle.act(
            {"acceleration": _lmap(a_n, at.acceleration_range), "steering": _lmap(d_n, at.steering_range)}
        )
        at.last_action = np.array([a_n, d_n])

    def _place_pedestrians(self, time: float) -> None:
        """Move the pedestrians to their tracks' sample nearest to ``time`` [s]."""
        if self.tracks is None or not self.pedestrians:
            return
        k = self.tracks.index_at(time)
        hw = self._tracks_hw
        active = self.tracks.active[:, k]
        for i, p in enumerate(self.pedestrians):
            if active[i] or p.active:  # a parked pedestrian stays parked
                p.place_hw(hw.position[i, k], hw.heading[i, k], hw.speed[i, k], active[i])

    def _reset(self) -> None:
        """Road, the scenario's cars, the ego and the pedestrians; reward bookkeeping."""
        self._make_road()
        self._make_vehicles(0)
        self._start_progress()

    def _make_vehicles(self, n_vehicles: int = 0) -> None:
        cfg = self.config["pedmpc"]
        self.road.vehicles.clear()
        self.road.objects.clear()
        vehicle_type = _idm_class(self.config["other_vehicles_type"])
        for origin, destination, longitudinal, speed in cfg.get("vehicles", []):
            o, d = ARM_INDEX[origin], ARM_INDEX[destination]
            lane = self.road.network.get_lane((f"o{o}", f"ir{o}", 0))
            car = vehicle_type(
                self.road,
                lane.position(float(longitudinal), 0.0),
                heading=lane.heading_at(float(longitudinal)),
                speed=float(speed),
            )
            car.plan_route_to(f"o{d}")
            car.randomize_behavior()
            self.road.vehicles.append(car)
        ego_lane = self.road.network.get_lane(("o0", "ir0", 0))
        s0 = ego_lane.length - float(cfg.get("ego_start_distance", 35.0))
        ego_class = self.action_type.vehicle_class
        ego = (EgoVehicle if ego_class is Vehicle else ego_class)(
            self.road,
            ego_lane.position(s0, 0.0),
            heading=ego_lane.heading_at(s0),
            speed=float(cfg.get("ego_speed", 8.0)),
        )
        ego.act({"acceleration": 0.0, "steering": 0.0})
        self.road.vehicles.append(ego)
        self.controlled_vehicles = [ego]
        self.pedestrians = []
        self._tracks_hw = _TracksHW.of(self.tracks)
        if self.tracks is not None:
            states, active = self.tracks.at(0.0)
            for s, a, r in zip(states, active, self.tracks.radius, strict=True):
                ped = Pedestrian(self.road, to_hw(s[:2]), radius=float(r))
                ped.place(s, a)
                self.pedestrians.append(ped)
                self.road.objects.append(ped)

    def apply_control(self, acceleration: float, steering: float) -> np.ndarray:
        """Normalised ``ContinuousAction`` for a world-frame control ``[a, delta]`` [m/s^2, rad]."""
        lo_a, hi_a = self.action_type.acceleration_range
        lo_d, hi_d = self.action_type.steering_range
        a_n = 2 * (acceleration - lo_a) / (hi_a - lo_a) - 1
        d_n = 2 * (-steering - lo_d) / (hi_d - lo_d) - 1  # mirrored frame
        return np.clip(np.array([a_n, d_n]), -1.0, 1.0)

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """Render with sidewalks, zebra crossings and pedestrians (see the module docstring)."""
        if self.render_mode is not None and self.viewer is None:
            self.viewer = _PedestrianViewer(self)
        return super().render()


def _lmap(v: float, y: Any) -> float:
    """highway-env's ``utils.lmap(v, [-1, 1], y)`` (the same operations, in floats)."""
    x0, x1 = -1, 1
    return y[0] + (v - x0) * (y[1] - y[0]) / (x1 - x0)


def _idm_class(path: str) -> Any:
    from highway_env import utils

    return utils.class_from_path(path)


class _PedestrianViewer(EnvViewer):
    """highway-env's viewer drawing the walkways and pedestrians between road and traffic."""

    def display(self) -> None:
        if not self.enabled:
            return
        surface = self.sim_surface
        surface.move_display_window_to(self.window_position())
        RoadGraphics.display(self.env.road, surface)
        _draw_walkways(surface)
        _draw_pedestrians(self.env.pedestrians, surface)
        RoadGraphics.display_traffic(
            self.env.road,
            surface,
            simulation_frequency=self.env.config["simulation_frequency"],
            offscreen=self.offscreen,
        )
        if not self.offscreen:
            import pygame

            self.screen.blit(surface, (0, 0))
            pygame.display.flip()


def _draw_walkways(surface: Any) -> None:
    """The walk graph's strips (:func:`prediction.plotting.strips`), zebra stripes on the
    crosswalks."""
    import pygame

    graph = walk_graph()
    for e, poly in strips(graph):
        colour = (242, 230, 160) if e.kind == "crosswalk" else (200, 200, 200)
        pygame.draw.polygon(surface, colour, [surface.pos2pix(*to_hw(p)) for p in poly])
        if e.kind == "crosswalk":  # zebra stripes along the walking direction
            g = graph.geometry(e.id)
            u = g.direction
            n = np.array([-u[1], u[0]]) * e.width / 2
            for s in np.arange(0.5, g.length, 1.0):
                c0 = g.p0 + u * s
                stripe = [c0 + n * 0.9, c0 + n * 0.9 + u * 0.5, c0 - n * 0.9 + u * 0.5, c0 - n * 0.9]
                pygame.draw.polygon(surface, (250, 250, 250), [surface.pos2pix(*to_hw(p)) for p in stripe])


def _draw_pedestrians(pedestrians: list[Pedestrian], surface: Any) -> None:
    import pygame

    for p in pedestrians:
        if p.active:
            colour = (220, 40, 40) if p.crashed else (30, 90, 200)
            pygame.draw.circle(surface, colour, surface.pos2pix(*p.position), max(2, surface.pix(p.radius)))


register_env()

__all__ = [
    "ENV_ID",
    "MAP_EXTENT",
    "PEDESTRIAN_SPEED_BOUND",
    "REWARD_WEIGHTS",
    "MAX_IDLE_ENVS",
    "SPEED_BOUND",
    "EgoProgress",
    "EgoVehicle",
    "Pedestrian",
    "PedestrianIntersectionEnv",
    "PedestrianObservation",
    "clear_idle_envs",
    "episode_env",
    "loop_config",
    "make_env",
    "merge_pedmpc",
    "register_env",
    "release_env",
    "resolve_scenario",
    "scenario_env_config",
    "to_hw",
    "wrap_angle",
]
