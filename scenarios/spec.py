"""Scenario definitions: frozen dataclasses and the TOML scenario file format.

Scenario file schema (``pedmpc-scenario/1``)::

    schema = "pedmpc-scenario/1"     # required
    name = "crossing_straight"       # optional, defaults to the file stem
    description = "..."
    tags = ["crossing"]              # used to select scenarios for sweeps
    duration = 20.0                  # episode length [s]
    measurement_noise = 0.05         # std of the observed pedestrian position [m]
    random_traffic = 0.0             # optional: highway-env's random IDM cars, spawn prob./step

    [ego]
    route = "straight"               # "straight" | "left" | "right"
    start_distance = 35.0            # start this far before the turning box [m]
    speed = 8.0                      # initial speed [m/s]
    ref_speed = 8.0                  # reference speed of the planner [m/s]
    goal_distance = 20.0             # goal this far beyond the turning box on the exit [m]

    [[pedestrians]]                  # zero or more; keys of scenarios.pedestrians.PedestrianSpec
    route = ["S_w", "X_S_w", "X_S_e", "S_e"]
    start_s = 30.0
    delay = 1.0

    [[pedestrians]]                  # a replay of a real recorded crossing (needs the data)
    dataset = "dut"                  # scenarios.replays.DATASETS
    crosswalk = "S"                  # zebra crossed: "S" | "N" | "E" | "W"
    cross_time = 5.0                 # reaches the road's centre line at this time [s]
    cross_time_std = 1.0             # its spread [s]
    # track_index = 3                # optional; default: the episode seed's track
    # flip = true                    # optional: cross in the other direction

    [[vehicles]]                     # optional cross traffic (highway-env IDM cars)
    origin = "west"                  # "west" | "east" | "north"
    destination = "east"
    longitudinal = 60.0              # start [m] along its 100 m approach
    speed = 8.0                      # [m/s]

    [expect]                         # regression expectations
    collision = false
    min_clearance = 0.3              # [m], smallest pedestrian clearance allowed
    goal_within = 12.0               # [s], goal must be reached by then
    min_speed = 6.0                  # [m/s], optional: never slower (no needless stop)
    max_decel = 5.0                  # [m/s^2], optional

Unknown keys are errors (a typo must not pass silently).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from scenarios.errors import ScenarioError
from scenarios.geometry import ACCESS_LENGTH, walk_graph
from scenarios.pedestrians import PedestrianSpec, route_polyline

SCHEMA = "pedmpc-scenario/1"
ROUTES = ("straight", "left", "right")
ARMS = ("south", "west", "north", "east")


@dataclass(frozen=True)
class EgoSpec:
    """The ego car's task.

    Attributes
    ----------
    route : str
        ``"straight"``, ``"left"`` or ``"right"`` (approaching from the south).
    start_distance : float
        Initial distance to the turning box edge (``y = -11 m``) [m].
    speed : float
        Initial speed [m/s].
    ref_speed : float
        Planner reference speed [m/s].
    goal_distance : float
        Goal distance beyond the turning box along the exit lane [m].
    """

    route: str = "straight"
    start_distance: float = 35.0
    speed: float = 8.0
    ref_speed: float = 8.0
    goal_distance: float = 20.0

    def __post_init__(self) -> None:
        if self.route not in ROUTES:
            raise ScenarioError(f"ego route must be one of {ROUTES}, got {self.route!r}")
        if not 0 < self.start_distance < ACCESS_LENGTH:
            raise ScenarioError(
                f"ego start_distance must be in (0, {ACCESS_LENGTH}) m, got {self.start_distance!r}"
            )
        for name in ("speed", "ref_speed"):
            if not 0 <= getattr(self, name) <= 15:
                raise ScenarioError(f"ego {name} must be in [0, 15] m/s, got {getattr(self, name)!r}")
        if not 0 < self.goal_distance < ACCESS_LENGTH - 10:
            raise ScenarioError(
                f"ego goal_distance must be in (0, {ACCESS_LENGTH - 10}) m, got {self.goal_distance!r}"
            )


@dataclass(frozen=True)
class VehicleSpec:
    """A highway-env IDM car of the cross traffic.

    Attributes
    ----------
    origin, destination : str
        Arms ``"south"``, ``"west"``, ``"north"``, ``"east"``.
    longitudinal : float
        Start position along the 100 m approach lane, from its outer end [m].
    speed : float
        Initial speed [m/s].
    """

    origin: str = "west"
    destination: str = "east"
    longitudinal: float = 60.0
    speed: float = 8.0

    def __post_init__(self) -> None:
        for name in ("origin", "destination"):
            if getattr(self, name) not in ARMS:
                raise ScenarioError(f"vehicle {name} must be one of {ARMS}, got {getattr(self, name)!r}")
        if self.origin == self.destination:
            raise ScenarioError(f"vehicle origin and destination are both {self.origin!r}")
        if self.origin == "south":
            raise ScenarioError("vehicles from the south would share the ego's lane; use "
                                "'west', 'east' or 'north'")
        if not 0 <= self.longitudinal <= ACCESS_LENGTH:
            raise ScenarioError(f"vehicle longitudinal must be in [0, 100] m, got {self.longitudinal!r}")


@dataclass(frozen=True)
class Expectations:
    """Regression expectations of a scenario's closed-loop outcome.

    Attributes
    ----------
    collision : bool
        Whether a collision is expected (almost always False).
    min_clearance : float
        Smallest allowed clearance between the ego body and any pedestrian body [m].
    goal_within : float or None
        The goal must be reached within this time [s].
    min_speed : float or None
        The speed must never drop below this [m/s] (no needless stop).
    max_decel : float or None
        Largest allowed deceleration [m/s^2].
    """

    collision: bool = False
    min_clearance: float = 0.3
    goal_within: float | None = None
    min_speed: float | None = None
    max_decel: float | None = None


@dataclass(frozen=True)
class Scenario:
    """A closed-loop scenario (see the module docstring for the file format).

    Attributes
    ----------
    name, description : str
    tags : tuple of str
    duration : float
        Episode length [s].
    measurement_noise : float
        Std of the observed pedestrian position [m] (speed and heading noise scale with it).
    ego : EgoSpec
    pedestrians : tuple of PedestrianSpec
    vehicles : tuple of VehicleSpec
    expect : Expectations
    sensor_range : float
        Pedestrians farther than this from the ego are not observed [m].
    simulation_frequency : int
        highway-env frames per second [Hz]; a multiple of the 10 Hz policy.
    random_traffic : float
        Probability per policy step that highway-env spawns a random IDM car at the end of an
        approach (its own traffic model; 0: only the listed ``vehicles``).
    """

    name: str = "scenario"
    description: str = ""
    tags: tuple[str, ...] = ()
    duration: float = 20.0
    measurement_noise: float = 0.0
    ego: EgoSpec = field(default_factory=EgoSpec)
    pedestrians: tuple[PedestrianSpec, ...] = ()
    vehicles: tuple[VehicleSpec, ...] = ()
    expect: Expectations = field(default_factory=Expectations)
    sensor_range: float = 40.0
    simulation_frequency: int = 20
    random_traffic: float = 0.0

    POLICY_FREQUENCY = 10  # [Hz], the MPC rate (class constant, not a field)

    def __post_init__(self) -> None:
        if not 0 < self.duration <= 120:
            raise ScenarioError(f"scenario '{self.name}': duration must be in (0, 120] s, got "
                                f"{self.duration!r}")
        if self.measurement_noise < 0:
            raise ScenarioError(f"scenario '{self.name}': measurement_noise must be >= 0 m")
        if not 0.0 <= self.random_traffic <= 1.0:
            raise ScenarioError(f"scenario '{self.name}': random_traffic must be a probability "
                                f"in [0, 1], got {self.random_traffic!r}")
        if self.simulation_frequency % self.POLICY_FREQUENCY:
            raise ScenarioError(
                f"scenario '{self.name}': simulation_frequency {self.simulation_frequency} Hz must "
                f"be a multiple of the {self.POLICY_FREQUENCY} Hz policy (e.g. 10, 20, 30)"
            )

    @property
    def dt(self) -> float:
        """Policy (MPC) step [s]."""
        return 1.0 / self.POLICY_FREQUENCY

    @property
    def sim_dt(self) -> float:
        """Simulation step [s]."""
        return 1.0 / self.simulation_frequency

    def to_env_config(self) -> dict[str, Any]:
        """The highway-env configuration dictionary of this scenario (the only dict boundary)."""
        return {
            "simulation_frequency": self.simulation_frequency,
            "policy_frequency": self.POLICY_FREQUENCY,
            "duration": self.duration,
            "action": {
                "type": "ContinuousAction",
                "acceleration_range": [-5.0, 5.0],
                "steering_range": [-math.pi / 4, math.pi / 4],
                "clip": True,
            },
            "initial_vehicle_count": 0,
            "spawn_probability": float(self.random_traffic),
            "controlled_vehicles": 1,
            "destination": {"straight": "o2", "left": "o1", "right": "o3"}[self.ego.route],
            "screen_width": 600,
            "screen_height": 600,
            "scaling": 5.5,
            "centering_position": [0.5, 0.5],
            "offscreen_rendering": True,
            "pedmpc": {
                "ego_start_distance": self.ego.start_distance,
                "ego_speed": self.ego.speed,
                "vehicles": [
                    [v.origin, v.destination, v.longitudinal, v.speed] for v in self.vehicles
                ],
                "max_pedestrians": 16,
            },
        }


# --------------------------------------------------------------------------- file format
def _check_keys(where: str, data: dict[str, Any], allowed: set[str]) -> None:
    unknown = set(data) - allowed
    if unknown:
        raise ScenarioError(
            f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}"
        )


def _build(cls: type, where: str, data: Any, converters: dict[str, Any] | None = None) -> Any:
    if not isinstance(data, dict):
        raise ScenarioError(f"{where} must be a table, got {type(data).__name__}")
    names = {f.name for f in fields(cls)}
    _check_keys(where, data, names)
    kwargs = dict(data)
    for key, conv in (converters or {}).items():
        if key in kwargs:
            kwargs[key] = conv(kwargs[key])
    try:
        return cls(**kwargs)
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def _tuple_of_pairs(v: Any) -> tuple[tuple[float, float], ...]:
    try:
        out = tuple((float(p[0]), float(p[1])) for p in v)
    except (TypeError, IndexError, ValueError):
        raise ScenarioError(f"expected a list of [x, y] pairs, got {v!r}") from None
    return out


_PED_CONVERTERS = {
    "route": lambda v: tuple(str(x) for x in v),
    "waypoints": _tuple_of_pairs,
    "track_xy": _tuple_of_pairs,
    "track_t": lambda v: tuple(float(x) for x in v),
    "pause_duration": lambda v: (float(v[0]), float(v[1])),
}


def scenario_from_dict(data: dict[str, Any], *, default_name: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from a scenario-file dictionary (schema in the module doc)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"a scenario file must hold a table, got {type(data).__name__}")
    name = str(data.get("name", default_name))
    where = f"scenario '{name}'"
    if data.get("schema") != SCHEMA:
        raise ScenarioError(f"{where}: 'schema' must be '{SCHEMA}', got {data.get('schema')!r}")
    allowed = {"schema", "name", "description", "tags", "duration", "measurement_noise", "ego",
               "pedestrians", "vehicles", "expect", "sensor_range", "simulation_frequency",
               "random_traffic"}
    _check_keys(where, data, allowed)
    ego = _build(EgoSpec, f"{where} [ego]", data.get("ego", {}))
    peds = data.get("pedestrians", [])
    if not isinstance(peds, list):
        raise ScenarioError(f"{where}: 'pedestrians' must be an array of tables [[pedestrians]]")
    ped_specs = tuple(
        _build(PedestrianSpec, f"{where} [[pedestrians]] #{i}", p, _PED_CONVERTERS)
        for i, p in enumerate(peds)
    )
    vehicles = tuple(
        _build(VehicleSpec, f"{where} [[vehicles]] #{i}", v)
        for i, v in enumerate(data.get("vehicles", []))
    )
    expect = _build(Expectations, f"{where} [expect]", data.get("expect", {}))
    graph = walk_graph()
    for i, spec in enumerate(ped_specs):
        if spec.route or spec.waypoints:
            try:
                route_polyline(spec, graph)
            except ScenarioError as exc:
                raise ScenarioError(f"{where} [[pedestrians]] #{i}: {exc}") from None
    top = {k: data[k] for k in ("description", "duration", "measurement_noise", "sensor_range",
                                "simulation_frequency", "random_traffic") if k in data}
    if "tags" in data:
        top["tags"] = tuple(str(t) for t in data["tags"])
    try:
        return Scenario(name=name, ego=ego, pedestrians=ped_specs, vehicles=vehicles,
                        expect=expect, **top)
    except TypeError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def library_dir() -> Path:
    """Folder of the packaged scenario library."""
    return Path(str(resources.files("scenarios") / "library"))


def scenario_names() -> list[str]:
    """Names of the scenarios in the library (file stems), sorted."""
    return sorted(p.stem for p in library_dir().glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A library scenario by name, or a scenario file by path.

    Raises
    ------
    ScenarioError
        Unknown name, invalid TOML or an invalid scenario (with the key at fault).
    """
    key = str(name_or_path)
    path = library_dir() / f"{key}.toml"
    if not path.is_file():
        path = Path(key)
        if path.suffix != ".toml" or not path.is_file():
            raise ScenarioError(
                f"unknown scenario '{key}': library scenarios are {scenario_names()}, or give a "
                "path to a .toml scenario file"
            )
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file '{path}' is not valid TOML: {exc}") from None
    return scenario_from_dict(data, default_name=path.stem)


def load_library(tag: str | None = None) -> list[Scenario]:
    """Every library scenario (optionally only those carrying ``tag``)."""
    out = [load_scenario(n) for n in scenario_names()]
    return [s for s in out if tag is None or tag in s.tags]
