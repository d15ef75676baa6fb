"""highway-env intersection with pedestrians, sidewalks and zebra crossings (``pedmpc-intersection-v0``).

A thin subclass of highway-env's ``IntersectionEnv``: its road network, IDM traffic, collision
checks and renderer are reused; this class adds

- a kinematic ego (highway-env's ``Vehicle``, ``ContinuousAction``) placed by the scenario;
- pedestrians: :class:`Pedestrian` obstacles moved along precomputed
  :class:`~scenarios.pedestrians.PedestrianTracks` every simulation frame (so they collide with
  the ego and IDM cars brake for them); the walk graph is *not* part of ``road.network``;
- only the traffic the scenario asks for (no random spawning, no "challenger" car);
- a cheap observation in the y-up world frame of :mod:`scenarios.geometry`:
  ``{"ego": [x, y, psi, v], "pedestrians": (16, 5) rows [present, x, y, v, theta],
  "vehicles": (8, 5) rows [present, x, y, psi, v]}``;
- rendering (``render_mode="rgb_array"``, headless with ``SDL_VIDEODRIVER=offscreen``) with the
  sidewalks, zebra crossings and pedestrians drawn between the road and the vehicles.

highway-env works in a y-down frame: positions are mirrored at this boundary
(``y_hw = -y``, ``psi_hw = -psi``, ``delta_hw = -delta``).

Pass the episode's pedestrians through ``env.reset(seed=..., options={"pedestrians": tracks})``.
Importing this module imports highway-env (and pygame); nothing else in the package does so at
import time.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from gymnasium import spaces  # noqa: E402
from highway_env.envs.common.graphics import EnvViewer  # noqa: E402
from highway_env.envs.common.observation import ObservationType  # noqa: E402
from highway_env.envs.intersection_env import IntersectionEnv  # noqa: E402
from highway_env.road.graphics import RoadGraphics  # noqa: E402
from highway_env.vehicle.objects import Obstacle  # noqa: E402

from scenarios.geometry import walk_graph  # noqa: E402
from scenarios.pedestrians import PedestrianTracks  # noqa: E402

ENV_ID = "pedmpc-intersection-v0"
ARM_INDEX = {"south": 0, "west": 1, "north": 2, "east": 3}
MAX_VEHICLES = 8
PARKED = np.array([1.0e4, 1.0e4])


def register_env() -> str:
    """Register :data:`ENV_ID` with gymnasium (idempotent); returns the id."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="scenarios.env:PedestrianIntersectionEnv")
    return ENV_ID


def make_env(config: dict[str, Any], *, render_mode: str | None = None) -> Any:
    """``gymnasium.make`` of :data:`ENV_ID` with a config from ``Scenario.to_env_config()``."""
    import gymnasium as gym

    if render_mode == "rgb_array":
        os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    return gym.make(register_env(), config=config, render_mode=render_mode,
                    disable_env_checker=True)


def to_hw(xy: np.ndarray) -> np.ndarray:
    """World (y-up) positions ``(..., 2)`` to highway-env's y-down frame."""
    return np.asarray(xy, float) * np.array([1.0, -1.0])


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
        self.active = bool(active)
        self.collidable = self.active
        if self.active:
            self.position = to_hw(state[:2])
            self.heading = -float(state[3])
            self.speed = float(state[2])
        else:
            self.position = PARKED.copy()
            self.speed = 0.0

    @property
    def velocity(self) -> np.ndarray:
        """Velocity in highway-env's frame [m/s]."""
        return self.speed * np.array([math.cos(self.heading), math.sin(self.heading)])


class PedestrianObservation(ObservationType):
    """Ego, pedestrian and vehicle states in the world (y-up) frame (no pandas, ~20 us)."""

    def __init__(self, env: Any, max_pedestrians: int = 16, **kwargs: Any) -> None:
        super().__init__(env)
        self.max_pedestrians = int(max_pedestrians)

    def space(self) -> spaces.Space:
        """Dict space with ``ego (4,)``, ``pedestrians (P, 5)`` and ``vehicles (8, 5)``."""
        box = lambda *shape: spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float64)  # noqa: E731
        return spaces.Dict({"ego": box(4), "pedestrians": box(self.max_pedestrians, 5),
                            "vehicles": box(MAX_VEHICLES, 5)})

    def observe(self) -> dict[str, np.ndarray]:
        """The current observation (see the module docstring)."""
        env = self.env
        ego = env.vehicle
        peds = np.zeros((self.max_pedestrians, 5))
        for i, p in enumerate(env.pedestrians[: self.max_pedestrians]):
            if p.active:
                peds[i] = [1.0, p.position[0], -p.position[1], p.speed, -p.heading]
        cars = np.zeros((MAX_VEHICLES, 5))
        others = [v for v in env.road.vehicles if v is not ego][:MAX_VEHICLES]
        for i, v in enumerate(others):
            cars[i] = [1.0, v.position[0], -v.position[1], -v.heading, v.speed]
        ego_state = np.zeros(4) if ego is None else np.array(
            [ego.position[0], -ego.position[1], -ego.heading, ego.speed])
        return {"ego": ego_state, "pedestrians": peds, "vehicles": cars}


class PedestrianIntersectionEnv(IntersectionEnv):
    """highway-env intersection with pedestrians (see the module docstring).

    The extra configuration lives under ``config["pedmpc"]``: ``ego_start_distance`` [m] before
    the turning box, ``ego_speed`` [m/s], ``vehicles`` (list of ``[origin, destination,
    longitudinal, speed]``), ``max_pedestrians``.
    """

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update({
            "simulation_frequency": 20,
            "policy_frequency": 10,
            "initial_vehicle_count": 0,
            "spawn_probability": 0.0,
            "action": {"type": "ContinuousAction"},
            "pedmpc": {"ego_start_distance": 35.0, "ego_speed": 8.0, "vehicles": [],
                       "max_pedestrians": 16},
        })
        return config

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        self.pedestrians: list[Pedestrian] = []
        self._tracks: PedestrianTracks | None = None
        super().__init__(config=config, render_mode=render_mode)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        """Reset; ``options["pedestrians"]`` is the episode's :class:`PedestrianTracks`."""
        options = dict(options or {})
        tracks = options.pop("pedestrians", None)
        if tracks is not None and not isinstance(tracks, PedestrianTracks):
            raise TypeError(f"options['pedestrians'] must be PedestrianTracks, got {type(tracks).__name__}")
        self._tracks = tracks
        return super().reset(seed=seed, options=options or None)

    def define_spaces(self) -> None:
        super().define_spaces()
        self.observation_type = PedestrianObservation(
            self, self.config["pedmpc"].get("max_pedestrians", 16))
        self.observation_space = self.observation_type.space()

    def step(self, action: Any) -> tuple:
        """One 10 Hz policy step (``simulation_frequency / policy_frequency`` frames)."""
        obs, reward, terminated, truncated, info = super().step(action)
        info["pedestrian_hit"] = any(p.crashed for p in self.pedestrians)
        return obs, reward, terminated, truncated, info

    def _is_terminated(self) -> bool:
        return bool(self.vehicle is not None and self.vehicle.crashed)

    def _info(self, obs: Any, action: Any) -> dict:
        ego = self.vehicle
        return {"time": self.time, "crashed": bool(ego is not None and ego.crashed)}

    def _reward(self, action: Any) -> float:
        return 0.0

    # ------------------------------------------------------------------ simulation
    def _simulate(self, action: Any = None) -> None:
        frames = int(self.config["simulation_frequency"] // self.config["policy_frequency"])
        if action is not None:
            self.action_type.act(action)
        if self.vehicle is not None and self.vehicle.action:  # a brake cannot reverse the car
            dt_pol = 1.0 / self.config["policy_frequency"]
            a = float(self.vehicle.action.get("acceleration", 0.0))
            self.vehicle.action["acceleration"] = max(a, -max(self.vehicle.speed, 0.0) / dt_pol)
        for _ in range(frames):
            self._place_pedestrians((self.steps + 1) / self.config["simulation_frequency"])
            self.road.act()
            self.road.step(1 / self.config["simulation_frequency"])
            self.steps += 1
        self.enable_auto_render = False

    def _place_pedestrians(self, time: float) -> None:
        if self._tracks is None or not self.pedestrians:
            return
        states, active = self._tracks.at(time)
        for p, s, a in zip(self.pedestrians, states, active, strict=True):
            p.place(s, a)

    def _reset(self) -> None:
        self._make_road()
        self._make_vehicles(0)

    def _make_vehicles(self, n_vehicles: int = 0) -> None:
        cfg = self.config["pedmpc"]
        self.road.vehicles.clear()
        self.road.objects.clear()
        vehicle_type = _idm_class(self.config["other_vehicles_type"])
        for origin, destination, longitudinal, speed in cfg.get("vehicles", []):
            o, d = ARM_INDEX[origin], ARM_INDEX[destination]
            lane = self.road.network.get_lane((f"o{o}", f"ir{o}", 0))
            car = vehicle_type(self.road, lane.position(float(longitudinal), 0.0),
                               heading=lane.heading_at(float(longitudinal)), speed=float(speed))
            car.plan_route_to(f"o{d}")
            car.randomize_behavior()
            self.road.vehicles.append(car)
        ego_lane = self.road.network.get_lane(("o0", "ir0", 0))
        s0 = ego_lane.length - float(cfg.get("ego_start_distance", 35.0))
        ego = self.action_type.vehicle_class(
            self.road, ego_lane.position(s0, 0.0), heading=ego_lane.heading_at(s0),
            speed=float(cfg.get("ego_speed", 8.0)),
        )
        ego.act({"acceleration": 0.0, "steering": 0.0})
        self.road.vehicles.append(ego)
        self.controlled_vehicles = [ego]
        self.pedestrians = []
        if self._tracks is not None:
            states, active = self._tracks.at(0.0)
            for s, a, r in zip(states, active, self._tracks.radius, strict=True):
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
        RoadGraphics.display_traffic(self.env.road, surface,
                                     simulation_frequency=self.env.config["simulation_frequency"],
                                     offscreen=self.offscreen)
        if not self.offscreen:
            import pygame

            self.screen.blit(surface, (0, 0))
            pygame.display.flip()


def _draw_walkways(surface: Any) -> None:
    import pygame

    graph = walk_graph()
    drawn: set[frozenset[str]] = set()
    for e in graph.edges.values():
        if frozenset((e.start, e.end)) in drawn:
            continue
        drawn.add(frozenset((e.start, e.end)))
        g = graph.geometry(e.id)
        u = g.direction
        n = np.array([-u[1], u[0]]) * e.width / 2
        ext = u * e.width / 2
        a, b = g.p0 - ext, g.p1 + ext
        poly = [surface.pos2pix(*to_hw(p)) for p in (a + n, b + n, b - n, a - n)]
        colour = (242, 230, 160) if e.kind == "crosswalk" else (200, 200, 200)
        pygame.draw.polygon(surface, colour, poly)
        if e.kind == "crosswalk":  # zebra stripes along the walking direction
            length = g.length
            for s in np.arange(0.5, length, 1.0):
                c0 = g.p0 + u * s
                stripe = [c0 + n * 0.9, c0 + n * 0.9 + u * 0.5, c0 - n * 0.9 + u * 0.5,
                          c0 - n * 0.9]
                pygame.draw.polygon(surface, (250, 250, 250),
                                    [surface.pos2pix(*to_hw(p)) for p in stripe])


def _draw_pedestrians(pedestrians: list[Pedestrian], surface: Any) -> None:
    import pygame

    for p in pedestrians:
        if p.active:
            colour = (220, 40, 40) if p.crashed else (30, 90, 200)
            pygame.draw.circle(surface, colour, surface.pos2pix(*p.position),
                               max(2, surface.pix(p.radius)))


__all__ = ["ENV_ID", "Pedestrian", "PedestrianIntersectionEnv", "PedestrianObservation",
           "make_env", "register_env", "to_hw"]
